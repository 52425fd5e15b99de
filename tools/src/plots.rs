//! PNG figures of one run (plotters): tracking as the paper's Figures 5-6 and 8-9, the 3-D path
//! (Figures 7, 10), and the disturbance with its estimate (Figure 4).

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use crate::record::PlotPoint;

const CHANNELS: [&str; 4] = ["z (m)", "phi (rad)", "theta (rad)", "psi (rad)"];
const DISTURBANCES: [&str; 4] = ["d_z (m/s^2)", "d_phi (rad/s^2)", "d_theta (rad/s^2)", "d_psi (rad/s^2)"];

fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad)..(hi + pad)
}

/// Four stacked panels, each with two series over time.
fn panels(
    path: &Path,
    title: &str,
    labels: [&str; 4],
    names: (&str, &str),
    series: &[PlotPoint],
    first: impl Fn(&PlotPoint, usize) -> f64,
    second: impl Fn(&PlotPoint, usize) -> f64,
) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1200, 1400)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 24))?;
    let t_end = series.last().map_or(1.0, |p| p.t.max(1e-3));
    for (i, area) in root.split_evenly((4, 1)).iter().enumerate() {
        let y = range(series.iter().flat_map(|p| [first(p, i), second(p, i)]));
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..t_end, y)?;
        chart.configure_mesh().x_desc("t (s)").y_desc(labels[i]).draw()?;
        chart
            .draw_series(LineSeries::new(series.iter().map(|p| (p.t, first(p, i))), &BLACK))?
            .label(names.0)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
        chart
            .draw_series(LineSeries::new(series.iter().map(|p| (p.t, second(p, i))), &RED))?
            .label(names.1)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    }
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn path_3d(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let all = |axis: usize| series.iter().flat_map(move |p| [p.position[axis], p.position_reference[axis]]);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(20)
        .build_cartesian_3d(range(all(0)), range(all(2)), range(all(1)))?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.6;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().draw()?;
    chart
        .draw_series(LineSeries::new(
            series.iter().map(|p| (p.position_reference[0], p.position_reference[2], p.position_reference[1])),
            &BLACK,
        ))?
        .label("reference")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    chart
        .draw_series(LineSeries::new(series.iter().map(|p| (p.position[0], p.position[2], p.position[1])), &RED))?
        .label("actual (x, z up, y)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Write `tracking.png`, `path3d.png` and `disturbance.png` into `dir`; returns the file names.
pub fn write_run_plots(dir: &Path, series: &[PlotPoint], title: &str) -> anyhow::Result<Vec<String>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create --plot folder {}", dir.display()))?;
    panels(
        &dir.join("tracking.png"),
        &format!("{title}: reference and actual"),
        CHANNELS,
        ("reference", "actual"),
        series,
        |p, i| p.reference[i],
        |p, i| p.actual[i],
    )?;
    path_3d(&dir.join("path3d.png"), &format!("{title}: 3-D path"), series)?;
    panels(
        &dir.join("disturbance.png"),
        &format!("{title}: disturbance and its estimate"),
        DISTURBANCES,
        ("d (injected)", "d_hat (observer)"),
        series,
        |p, i| p.disturbance[i],
        |p, i| p.estimate[i],
    )?;
    Ok(vec!["tracking.png".into(), "path3d.png".into(), "disturbance.png".into()])
}

/// One distribution of a percentile plot: its label and its (percentile, µs) points.
pub struct PercentileSeries {
    pub label: String,
    /// (percentile in [0, 1), latency µs), increasing in percentile.
    pub points: Vec<(f64, f64)>,
}

/// The (percentile, µs) points of an HDR histogram of ns values, as HdrHistogram's plotter
/// samples them: quantile iteration, 5 ticks per half distance, up to the largest value.
pub fn percentile_points(histogram: &hdrhistogram::Histogram<u64>) -> Vec<(f64, f64)> {
    let mut points: Vec<(f64, f64)> = histogram
        .iter_quantiles(5)
        .map(|v| (v.quantile_iterated_to(), histogram.highest_equivalent(v.value_iterated_to()) as f64 / 1000.0))
        .filter(|(q, _)| *q < 1.0)
        .collect();
    // The maximum, at the last percentile the count can resolve (1 - 1/count).
    if histogram.len() > 0 {
        let last = 1.0 - 1.0 / histogram.len() as f64;
        points.push((last.max(points.last().map_or(0.0, |p| p.0)), histogram.max() as f64 / 1000.0));
    }
    points
}

/// A percentile plot as HdrHistogram's plotter draws it (ARCHITECTURE 4): latency against
/// 1/(1 - percentile) on a logarithmic x axis labelled in percentiles. The latency axis is
/// logarithmic too (HdrHistogram's is linear), so that a median of tens of µs stays readable
/// beside a host preemption of milliseconds; nothing is trimmed.
pub fn percentile_plot(path: &Path, title: &str, series: &[PercentileSeries]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let x_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|(q, _)| 1.0 / (1.0 - q)))
        .fold(10.0f64, f64::max)
        .max(10.0);
    let values = || series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let y_max = values().fold(1.0f64, f64::max) * 1.2;
    let y_min = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min).min(y_max / 10.0) * 0.8;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d((1.0f64..x_max).log_scale(), (y_min..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency (µs)")
        .x_label_formatter(&|x| {
            let percentile = 100.0 * (1.0 - 1.0 / x);
            if percentile < 99.0 {
                format!("{percentile:.0}%")
            } else {
                let digits = (-(1.0 - percentile / 100.0).log10()).round() as usize;
                format!("{percentile:.*}%", digits.saturating_sub(2))
            }
        })
        .draw()?;
    let colours = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK, RGBColor(255, 140, 0), RGBColor(128, 0, 128)];
    for (i, s) in series.iter().enumerate() {
        let colour = colours[i % colours.len()];
        chart
            .draw_series(LineSeries::new(s.points.iter().map(|(q, v)| (1.0 / (1.0 - q), *v)), colour.stroke_width(2)))?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
