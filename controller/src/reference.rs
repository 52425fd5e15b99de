//! Analytic references with first and second derivatives (docs/model.md, sections 10 and 14).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// A reference value with its first and second time derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    pub value: f64,
    pub rate: f64,
    pub acceleration: f64,
}

impl Setpoint {
    pub const fn constant(value: f64) -> Self {
        Self { value, rate: 0.0, acceleration: 0.0 }
    }
}

/// The reference at one instant: x, y, z and yaw.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReferenceSample {
    pub position: [Setpoint; 3],
    pub yaw: Setpoint,
}

/// A polynomial c0 + c1 t + ... + c5 t^5 over [0, duration], held at its end value afterwards
/// with its end rate (so a descent can continue "straight on").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quintic {
    coefficients: [f64; 6],
    duration: f64,
}

impl Quintic {
    /// The quintic from (p0, v0, a0) at t = 0 to (p1, v1, a1) at t = duration.
    pub fn new(start: Setpoint, end: Setpoint, duration: f64) -> Self {
        let (p0, v0, a0) = (start.value, start.rate, start.acceleration);
        let t = duration;
        let rhs = Vector3::new(end.value - (p0 + v0 * t + 0.5 * a0 * t * t), end.rate - (v0 + a0 * t), end.acceleration - a0);
        let system = Matrix3::new(
            t.powi(3),
            t.powi(4),
            t.powi(5),
            3.0 * t * t,
            4.0 * t.powi(3),
            5.0 * t.powi(4),
            6.0 * t,
            12.0 * t * t,
            20.0 * t.powi(3),
        );
        let high = system.lu().solve(&rhs).expect("a quintic over a positive duration is always solvable");
        Self { coefficients: [p0, v0, 0.5 * a0, high.x, high.y, high.z], duration }
    }

    /// The polynomial and its derivatives at `t`, clamped into [0, duration]; after the end the
    /// reference goes on at the end rate with zero acceleration.
    pub fn sample(&self, t: f64) -> Setpoint {
        let tau = t.clamp(0.0, self.duration);
        let c = &self.coefficients;
        let value = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))));
        let rate = c[1] + tau * (2.0 * c[2] + tau * (3.0 * c[3] + tau * (4.0 * c[4] + tau * 5.0 * c[5])));
        let acceleration = 2.0 * c[2] + tau * (6.0 * c[3] + tau * (12.0 * c[4] + tau * 20.0 * c[5]));
        if t > self.duration {
            Setpoint { value: value + rate * (t - self.duration), rate, acceleration: 0.0 }
        } else {
            Setpoint { value, rate, acceleration }
        }
    }
}

/// The scenario references of docs/model.md §14.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trajectory {
    /// Hold a point at a heading.
    Hold { position: Vector3<f64>, yaw: f64 },
    /// `s1`, `s3`, `sweep`: one rest-to-rest quintic per axis over `duration`.
    Line { axes: [Quintic; 3], yaw: f64 },
    /// `s2`: x = R sin(w t), y = R cos(w t), z constant.
    Circle { radius: f64, angular_rate: f64, altitude: f64, yaw: f64 },
    /// `land`: hold, then a quintic descent arriving at the pad with the final descent rate,
    /// then straight on down at that rate.
    Land { position: Vector3<f64>, hold: f64, descent: Quintic, yaw: f64 },
}

impl Trajectory {
    /// A rest-to-rest line (zero end velocity and acceleration).
    pub fn line(from: Vector3<f64>, to: Vector3<f64>, duration: f64, yaw: f64) -> Self {
        let axis = |i: usize| Quintic::new(Setpoint::constant(from[i]), Setpoint::constant(to[i]), duration);
        Self::Line { axes: [axis(0), axis(1), axis(2)], yaw }
    }

    /// docs/model.md §14 `land`: from hover at `position`, hold `hold` s, descend to z = 0 over `descent`
    /// s arriving at `-descent_rate` with zero acceleration, then continue at that rate.
    pub fn land(position: Vector3<f64>, hold: f64, descent: f64, descent_rate: f64, yaw: f64) -> Self {
        let profile =
            Quintic::new(Setpoint::constant(position.z), Setpoint { value: 0.0, rate: -descent_rate, acceleration: 0.0 }, descent);
        Self::Land { position, hold, descent: profile, yaw }
    }

    /// The reference at time `t`.
    pub fn sample(&self, t: f64) -> ReferenceSample {
        match *self {
            Self::Hold { position, yaw } => {
                ReferenceSample { position: [0, 1, 2].map(|i| Setpoint::constant(position[i])), yaw: Setpoint::constant(yaw) }
            }
            Self::Line { axes, yaw } => ReferenceSample { position: axes.map(|axis| axis.sample(t)), yaw: Setpoint::constant(yaw) },
            Self::Circle { radius, angular_rate: w, altitude, yaw } => {
                let (sin, cos) = (w * t).sin_cos();
                ReferenceSample {
                    position: [
                        Setpoint { value: radius * sin, rate: radius * w * cos, acceleration: -radius * w * w * sin },
                        Setpoint { value: radius * cos, rate: -radius * w * sin, acceleration: -radius * w * w * cos },
                        Setpoint::constant(altitude),
                    ],
                    yaw: Setpoint::constant(yaw),
                }
            }
            Self::Land { position, hold, descent, yaw } => {
                let z = if t < hold { Setpoint::constant(position.z) } else { descent.sample(t - hold) };
                ReferenceSample {
                    position: [Setpoint::constant(position.x), Setpoint::constant(position.y), z],
                    yaw: Setpoint::constant(yaw),
                }
            }
        }
    }

    /// Where the reference starts (the scenario's initial hover point) and its heading.
    pub fn start(&self) -> (Vector3<f64>, f64) {
        let s = self.sample(0.0);
        (Vector3::new(s.position[0].value, s.position[1].value, s.position[2].value), s.yaw.value)
    }
}

/// A reference as a scenario defines it: the few numbers [`Trajectory`] is built from. This is
/// what travels to a controller process in its [`crate::ControllerSetup`]: each process builds
/// its trajectory from the same definition with the same arithmetic, so that every controller
/// of a flight tracks bit-identical references.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Reference {
    /// Hold `position` (m) at heading `yaw` (rad).
    Hold {
        #[serde(deserialize_with = "vehicle::bounds::position")]
        position: [f64; 3],
        yaw: f64,
    },
    /// A rest-to-rest line from `from` to `to` (m) over `duration` s at heading `yaw`.
    Line {
        #[serde(deserialize_with = "vehicle::bounds::position")]
        from: [f64; 3],
        #[serde(deserialize_with = "vehicle::bounds::position")]
        to: [f64; 3],
        duration: f64,
        yaw: f64,
    },
    /// x = R sin(w t), y = R cos(w t), z = `altitude`.
    Circle { radius: f64, angular_rate: f64, altitude: f64, yaw: f64 },
    /// Hover at `position`, hold `hold` s, descend over `descent` s to the pad arriving at
    /// `descent_rate` m/s, then straight on down.
    Land {
        #[serde(deserialize_with = "vehicle::bounds::position")]
        position: [f64; 3],
        hold: f64,
        descent: f64,
        descent_rate: f64,
        yaw: f64,
    },
}

impl Reference {
    /// The trajectory this definition describes.
    pub fn trajectory(&self) -> Trajectory {
        let v = |p: [f64; 3]| Vector3::new(p[0], p[1], p[2]);
        match *self {
            Self::Hold { position, yaw } => Trajectory::Hold { position: v(position), yaw },
            Self::Line { from, to, duration, yaw } => Trajectory::line(v(from), v(to), duration, yaw),
            Self::Circle { radius, angular_rate, altitude, yaw } => Trajectory::Circle { radius, angular_rate, altitude, yaw },
            Self::Land { position, hold, descent, descent_rate, yaw } => Trajectory::land(v(position), hold, descent, descent_rate, yaw),
        }
    }
}
