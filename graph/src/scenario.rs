//! The scenarios of docs/model.md, section 14, made definite: reference, wind, sensors, model
//! uncertainty, duration and end condition.

use controller::{Reference, Trajectory};
use plant::SensorNoiseParams;

/// A scenario of docs/model.md §14. `s3` comes in both uncertainty signs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ScenarioId {
    S1,
    S2,
    /// `s3+`: true M = M_nom (1 + 0.5), true I = I_nom (1 + 0.2).
    S3Plus,
    /// `s3-`: true M = M_nom (1 - 0.5), true I = I_nom (1 - 0.2).
    S3Minus,
    Land,
    Sweep,
}

impl ScenarioId {
    pub const ALL: [ScenarioId; 6] = [Self::S1, Self::S2, Self::S3Plus, Self::S3Minus, Self::Land, Self::Sweep];
    pub const ALLOWED: &'static str = "one of s1, s2, s3+, s3-, land, sweep";

    pub fn name(self) -> &'static str {
        match self {
            Self::S1 => "s1",
            Self::S2 => "s2",
            Self::S3Plus => "s3+",
            Self::S3Minus => "s3-",
            Self::Land => "land",
            Self::Sweep => "sweep",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == text)
    }

    /// The scenario's own W20, m/s (docs/model.md §14).
    pub fn default_wind(self) -> f64 {
        match self {
            Self::S1 | Self::S2 | Self::Land => 10.0,
            Self::S3Plus | Self::S3Minus | Self::Sweep => 20.0,
        }
    }

    /// The scenario's own length, s (for `land`, the limit).
    pub fn default_duration(self) -> f64 {
        match self {
            Self::S1 | Self::S3Plus | Self::S3Minus | Self::Sweep => 80.0,
            Self::S2 => 2100.0,
            Self::Land => 40.0,
        }
    }

    /// Relative model errors (mass, inertia) of the true vehicle against the nominal one.
    pub fn uncertainty(self) -> (f64, f64) {
        match self {
            Self::S3Plus => (0.5, 0.2),
            Self::S3Minus => (-0.5, -0.2),
            _ => (0.0, 0.0),
        }
    }

    /// The analytic reference, as its definition.
    pub fn reference(self) -> Reference {
        match self {
            Self::S1 | Self::S3Plus | Self::S3Minus | Self::Sweep => {
                Reference::Line { from: [0.0, 0.0, 2.0], to: [10.0, 10.0, 2.0], duration: 80.0, yaw: 0.0 }
            }
            Self::S2 => Reference::Circle { radius: 20.0, angular_rate: 2.0 * std::f64::consts::PI / 2100.0, altitude: 1.9, yaw: 0.0 },
            Self::Land => Reference::Land {
                position: [0.0, 0.0, 2.0],
                hold: LAND_HOLD,
                descent: LAND_DESCENT,
                descent_rate: LAND_DESCENT_RATE,
                yaw: 0.0,
            },
        }
    }

    /// The analytic reference.
    pub fn trajectory(self) -> Trajectory {
        self.reference().trajectory()
    }
}

/// `land`: hover before the descent, s.
pub const LAND_HOLD: f64 = 5.0;
/// `land`: length of the quintic descent, s.
pub const LAND_DESCENT: f64 = 15.0;
/// `land`: descent rate at and below the pad, m/s.
pub const LAND_DESCENT_RATE: f64 = 0.1;
/// `land`: how long the run goes on after touchdown, s.
pub const LAND_AFTER_TOUCHDOWN: f64 = 2.0;

/// A configuration resolved against its scenario: everything a run needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub id: ScenarioId,
    /// The reference's definition (what a controller process is handed).
    pub reference: Reference,
    pub trajectory: Trajectory,
    pub wind_speed: f64,
    pub duration: f64,
    /// (mass, inertia) relative errors of the true vehicle.
    pub uncertainty: (f64, f64),
    pub noise: SensorNoiseParams,
    /// `land`: latch on the ground at touchdown and stop two seconds later.
    pub landing: bool,
}

impl Scenario {
    /// Resolve scenario `id` with the configuration's wind, duration (None: the scenario's
    /// own) and sensor noise.
    pub fn resolve(id: ScenarioId, wind: Option<f64>, duration: Option<f64>, noise: SensorNoiseParams) -> Self {
        let mut noise = noise;
        if matches!(id, ScenarioId::S3Plus | ScenarioId::S3Minus) {
            // docs/model.md, section 7: scenario 3 uses the GPS-like sensors; only tau stays
            // configurable.
            noise = SensorNoiseParams { correlation_time: noise.correlation_time, ..SensorNoiseParams::scenario3() };
        }
        Self {
            id,
            reference: id.reference(),
            trajectory: id.trajectory(),
            wind_speed: wind.unwrap_or(id.default_wind()),
            duration: duration.unwrap_or(id.default_duration()),
            uncertainty: id.uncertainty(),
            noise,
            landing: id == ScenarioId::Land,
        }
    }

    /// Number of ticks the run lasts at most.
    pub fn ticks(&self, dt: f64) -> u64 {
        (self.duration / dt).round() as u64
    }
}
