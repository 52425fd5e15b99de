//! Aggregation of in-process runs over seeds, and the paper-layout tables (docs/model.md §16).

use controller::LawKind;
use graph::metrics::TRACKED;
use graph::{RunOutcome, ScenarioId};

/// Mean and sample standard deviation, and how many values they summarise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanSd {
    pub mean: f64,
    /// NaN for fewer than two values: one seed has no spread (JSON shows it as null).
    pub sd: f64,
    pub count: usize,
}

impl MeanSd {
    /// "mean ± sd" over several values; the value alone for one (a single seed has no spread,
    /// and "± 0" would claim one was measured).
    pub fn text(&self, mean: impl Fn(f64) -> String, sd: impl Fn(f64) -> String) -> String {
        if self.count > 1 {
            format!("{} ± {}", mean(self.mean), sd(self.sd))
        } else {
            mean(self.mean)
        }
    }

    /// [`MeanSd::text`] with mean and sd to [`SIGNIFICANT_DIGITS`] each: the cells of
    /// `kestrel sim`'s tables.
    pub fn significant(&self) -> String {
        self.text(significant, significant)
    }
}

/// How many significant digits `kestrel sim`'s figures show.
pub const SIGNIFICANT_DIGITS: usize = 3;

/// `x` to [`SIGNIFICANT_DIGITS`] significant digits: in plain decimals from 0.001 to 999
/// (0.00261, 0.0132, 1.23, 123), in scientific notation outside (2.61e-4, 1.23e4), so that a
/// cell stays narrow and never ends in zeros that are not digits. A fixed count of decimals
/// showed a millimetre figure as one or two digits. 0 is "0"; NaN and infinities as Rust
/// writes them.
pub fn significant(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    let digits = SIGNIFICANT_DIGITS as i32;
    // The exponent after rounding to the digits (0.0009996 is 1.00e-3): the one rounding that
    // decides the notation and the decimals.
    let scientific = format!("{:.*e}", SIGNIFICANT_DIGITS - 1, x);
    let (_, exponent) = scientific.split_once('e').expect("a number in scientific notation has an exponent");
    let exponent: i32 = exponent.parse().expect("an exponent is an integer");
    if (-3..digits).contains(&exponent) {
        format!("{:.*}", (digits - 1 - exponent) as usize, x)
    } else {
        scientific
    }
}

pub fn mean_sd(values: impl IntoIterator<Item = f64>) -> MeanSd {
    let values: Vec<f64> = values.into_iter().collect();
    let n = values.len() as f64;
    if values.is_empty() {
        return MeanSd { mean: f64::NAN, sd: f64::NAN, count: 0 };
    }
    let mean = values.iter().sum::<f64>() / n;
    let sd = if values.len() > 1 { (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { f64::NAN };
    MeanSd { mean, sd, count: values.len() }
}

/// Units of the tracked channels, in [`TRACKED`] order.
pub const UNITS: [&str; 7] = ["m", "rad", "rad", "rad", "m", "m", "m"];

/// Units of the observer's channels' disturbance accelerations d and their estimates d_hat, in
/// [`TRACKED`] order (z, phi, theta, psi; docs/model.md §8-9).
pub const DISTURBANCE_UNITS: [&str; 4] = ["m/s^2", "rad/s^2", "rad/s^2", "rad/s^2"];

/// The paper's published E_RMS (DSMNDOBC, PD, SMC) for z, phi, theta, psi (docs/model.md §16), where the
/// paper has a matching experiment.
pub fn paper_rms(scenario: ScenarioId, wind: f64) -> Option<[[f64; 3]; 4]> {
    let table = match (scenario, wind) {
        (ScenarioId::S1, 10.0) => [[0.0009, 0.0345, 0.0574], [0.0093, 0.0397, 0.0087], [0.0150, 0.0708, 0.0159], [0.0007, 0.0149, 0.0021]],
        (ScenarioId::S1, 20.0) => [[0.0011, 0.0499, 0.0932], [0.0163, 0.0488, 0.0171], [0.0228, 0.0752, 0.0234], [0.0014, 0.0201, 0.0033]],
        (ScenarioId::S2, 10.0) => [[0.0006, 0.0374, 0.0606], [0.0215, 0.0313, 0.0490], [0.0146, 0.0408, 0.0278], [0.0007, 0.0186, 0.0209]],
        (ScenarioId::S2, 20.0) => [[0.0009, 0.0541, 0.0936], [0.0235, 0.0364, 0.0609], [0.0223, 0.0465, 0.0364], [0.0013, 0.0241, 0.0265]],
        (ScenarioId::S3Plus, 20.0) => {
            [[0.0011, 0.0504, 0.0905], [0.0154, 0.0530, 0.0163], [0.0141, 0.0810, 0.0157], [0.0014, 0.0240, 0.0033]]
        }
        (ScenarioId::S3Minus, 20.0) => {
            [[0.0011, 0.0510, 0.0905], [0.0152, 0.0444, 0.0162], [0.0141, 0.0681, 0.0158], [0.0014, 0.0162, 0.0033]]
        }
        _ => return None,
    };
    Some(table)
}

/// Index of a law in the paper's column order (DSMNDOBC, PD, SMC).
pub fn paper_column(law: LawKind) -> usize {
    match law {
        LawKind::Dsmndobc => 0,
        LawKind::Pd => 1,
        LawKind::Smc => 2,
    }
}

/// Runs of one law over several seeds.
pub struct LawRuns<'a> {
    pub law: LawKind,
    pub runs: Vec<&'a RunOutcome>,
}

impl LawRuns<'_> {
    pub fn rms(&self, channel: usize) -> MeanSd {
        mean_sd(self.runs.iter().map(|r| r.tracking.rms()[channel]))
    }

    pub fn max(&self, channel: usize) -> MeanSd {
        mean_sd(self.runs.iter().map(|r| r.tracking.max()[channel]))
    }

    pub fn saturation(&self) -> MeanSd {
        mean_sd(self.runs.iter().map(|r| r.tracking.saturation()))
    }

    pub fn diverged(&self) -> usize {
        self.runs.iter().filter(|r| r.divergence.is_some()).count()
    }
}

/// One table in the layout of the paper's Tables 1-6: channels as rows, controllers side by
/// side, and the paper's published figures to the right, labelled as the paper's.
pub fn tracking_table(title: &str, laws: &[LawRuns], figure: impl Fn(&LawRuns, usize) -> MeanSd, paper: Option<[[f64; 3]; 4]>) -> String {
    let mut out = String::new();
    out += &format!("{title:<16}");
    for law in laws {
        out += &format!("{:>24}", law.law.label());
    }
    if paper.is_some() {
        out += "  | paper's published:";
        for law in laws {
            out += &format!("{:>10}", law.law.name().to_uppercase());
        }
    }
    out += "\n";
    for (channel, name) in TRACKED.iter().enumerate() {
        out += &format!("  {:<14}", format!("{name} ({})", UNITS[channel]));
        for law in laws {
            out += &format!("{:>24}", figure(law, channel).significant());
        }
        if let Some(paper) = paper {
            out += "  |                   ";
            for law in laws {
                match paper.get(channel) {
                    Some(row) => out += &format!("{:>10.4}", row[paper_column(law.law)]),
                    None => out += &format!("{:>10}", "—"),
                }
            }
        }
        out += "\n";
    }
    out
}

/// A touchdown's horizontal distance from the pad, sqrt(x^2 + y^2), m (docs/model.md §16).
pub fn pad_distance(touchdown: &plant::Touchdown) -> f64 {
    (touchdown.position.x.powi(2) + touchdown.position.y.powi(2)).sqrt()
}

/// The touchdowns of a controller's runs that touched down, over its seeds (text and JSON).
pub struct Touchdowns {
    pub time: MeanSd,
    pub distance: MeanSd,
    pub vertical_speed: MeanSd,
    /// The length those runs flew, s.
    pub flown: MeanSd,
}

impl Touchdowns {
    pub fn of(law: &LawRuns, dt: f64) -> Self {
        let landed: Vec<(f64, plant::Touchdown)> = law.runs.iter().filter_map(|r| r.touchdown.map(|t| (r.ticks as f64 * dt, t))).collect();
        Self {
            time: mean_sd(landed.iter().map(|(_, t)| t.time)),
            distance: mean_sd(landed.iter().map(|(_, t)| pad_distance(t))),
            vertical_speed: mean_sd(landed.iter().map(|(_, t)| t.vertical_speed)),
            flown: mean_sd(landed.iter().map(|(flown, _)| *flown)),
        }
    }

    /// How many runs touched down.
    pub fn count(&self) -> usize {
        self.time.count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_seed_shows_its_value_alone_and_several_their_spread() {
        let percent = |x: f64| format!("{:.2}%", 100.0 * x);
        let one = mean_sd([0.25]);
        assert_eq!(one.count, 1);
        assert!(one.sd.is_nan(), "one value has no sample standard deviation");
        assert_eq!(one.text(percent, percent), "25.00%");
        assert_eq!(one.significant(), "0.250");
        let two = mean_sd([0.25, 0.25]);
        assert_eq!(two.text(percent, percent), "25.00% ± 0.00%");
        assert_eq!(mean_sd([1.0, 3.0]).significant(), "2.00 ± 1.41");
    }

    #[test]
    fn figures_show_three_significant_digits_whatever_their_size() {
        for (x, text) in [
            (0.000261234, "2.61e-4"),
            (0.00261234, "0.00261"),
            (0.0132449, "0.0132"),
            (-0.0132449, "-0.0132"),
            (1.23456, "1.23"),
            (0.99951, "1.00"),
            (0.0009996, "0.00100"),
            (0.00099949, "9.99e-4"),
            (9.996, "10.0"),
            (123.456, "123"),
            (999.6, "1.00e3"),
            (12345.6, "1.23e4"),
            (0.5, "0.500"),
            (0.0, "0"),
            (-0.0, "0"),
        ] {
            assert_eq!(significant(x), text, "{x}");
        }
        assert_eq!(significant(f64::NAN), "NaN");
        assert_eq!(significant(f64::INFINITY), "inf");
    }
}
