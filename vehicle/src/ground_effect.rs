//! Ground effect: the thrust gain delta(h) near the ground (docs/model.md §5).

use serde::{Deserialize, Serialize};

/// Which ground-effect model the plant (and the controller's own estimate) uses (docs/model.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum GroundEffectMode {
    /// delta = 1.
    Off,
    /// Sanchez-Cuevas, Heredia and Ollero 2017, eq. (3), with the rotor height (default).
    #[default]
    SanchezCuevas,
    /// P-15 as printed, with d_v = 0.65 m in place of the height inside the square roots
    /// (docs/model.md §18.3: it grows with altitude; kept only to compare).
    Paper,
}

impl GroundEffectMode {
    pub const ALLOWED: &'static str = "off, sanchez-cuevas or paper";

    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "off" => Some(Self::Off),
            "sanchez-cuevas" => Some(Self::SanchezCuevas),
            "paper" => Some(Self::Paper),
            _ => None,
        }
    }
}

/// The printed paper's constant vertical distance d_v in P-15, m.
const PAPER_VERTICAL_DISTANCE: f64 = 0.65;

/// delta(z) of docs/model.md §5 for rotor radius `rotor_radius` and adjacent-rotor distance
/// `rotor_spacing`. The height is clamped to h = max(z, r/2): the formula is singular near
/// h = r/4 and only valid for h/r >= 0.5, which caps delta at about 1.39 and keeps it finite
/// for every z (including z < 0 and NaN-free inputs below the ground).
pub fn ground_effect_factor(mode: GroundEffectMode, z: f64, rotor_radius: f64, rotor_spacing: f64) -> f64 {
    let r = rotor_radius;
    let d2 = rotor_spacing * rotor_spacing;
    let h = z.max(0.5 * r);
    let square_root_height = match mode {
        GroundEffectMode::Off => return 1.0,
        GroundEffectMode::SanchezCuevas => h,
        // docs/model.md §18.3: the printed P-15 holds d_v constant where its source has the height.
        GroundEffectMode::Paper => PAPER_VERTICAL_DISTANCE,
    };
    let four_s2 = 4.0 * square_root_height * square_root_height;
    let own_rotor = (r / (4.0 * h)).powi(2);
    // x^(3/2) as x sqrt(x): the same value as powf(1.5) to rounding, at a fraction of the cost
    // (delta is evaluated in each of the four RK4 stages of every step).
    let three_halves = |x: f64| x * x.sqrt();
    let adjacent = r * r * h / three_halves(d2 + four_s2);
    let diagonal = 0.5 * r * r * h / three_halves(2.0 * d2 + four_s2);
    1.0 / (1.0 - own_rotor - adjacent - diagonal)
}
