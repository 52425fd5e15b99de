//! The x/y outer loop (docs/model.md §11): position PD, then the exact inversion of the translational
//! equations into roll and pitch references.

use serde::{Deserialize, Serialize};

use vehicle::{InvalidParameter, Range};

/// The `[controller.outer_loop]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OuterLoopConfig {
    /// kp for x and y.
    #[serde(deserialize_with = "vehicle::bounds::horizontal")]
    pub kp: [f64; 2],
    /// kd for x and y (on the velocity error, docs/model.md §18.8).
    #[serde(deserialize_with = "vehicle::bounds::horizontal")]
    pub kd: [f64; 2],
    /// Clamp of phi_d and theta_d, rad (30 degrees).
    pub max_tilt: f64,
    /// Floor of the vertical specific force a_z, in units of g (keeps the inversion away from
    /// its singularity).
    pub min_vertical_acceleration: f64,
}

impl Default for OuterLoopConfig {
    fn default() -> Self {
        Self { kp: [3.5, 4.0], kd: [4.0, 3.5], max_tilt: 0.52, min_vertical_acceleration: 0.3 }
    }
}

impl OuterLoopConfig {
    /// kp, 1/s^2.
    pub const KP: Range = Range::new(0.0, 100.0, "1/s^2");
    /// kd, 1/s.
    pub const KD: Range = Range::new(0.0, 100.0, "1/s");
    /// The tilt clamp: short of the 90 degrees at which the thrust has no vertical part.
    pub const MAX_TILT: Range = Range::new(0.01, 1.5, "rad");
    /// The floor of a_z, in g: above 1 g it would lift the vehicle whatever the reference.
    pub const MIN_VERTICAL_ACCELERATION: Range = Range::new(0.01, 1.0, "g");

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::KP.check_each("kp", &self.kp)?;
        Self::KD.check_each("kd", &self.kd)?;
        Self::MAX_TILT.check("max_tilt", self.max_tilt)?;
        Self::MIN_VERTICAL_ACCELERATION.check("min_vertical_acceleration", self.min_vertical_acceleration)
    }

    /// U_x, U_y: the requested horizontal accelerations.
    pub fn horizontal_acceleration(&self, error: [f64; 2], error_rate: [f64; 2], feed_forward: [f64; 2]) -> [f64; 2] {
        [0, 1].map(|i| self.kp[i] * error[i] + self.kd[i] * error_rate[i] + feed_forward[i])
    }
}

/// Roll and pitch that point the thrust along (U_x, U_y, a_z) at yaw `psi` (docs/model.md §11),
/// unclamped: phi = asin((U_x sin psi - U_y cos psi)/a), theta = atan2(U_x cos psi + U_y sin
/// psi, a_z), the exact inverse of the translational rows of docs/model.md §4.
pub fn attitude_for_acceleration(horizontal: [f64; 2], vertical: f64, psi: f64) -> (f64, f64) {
    let [ux, uy] = horizontal;
    let magnitude = (ux * ux + uy * uy + vertical * vertical).sqrt();
    let (sin_psi, cos_psi) = psi.sin_cos();
    let phi = ((ux * sin_psi - uy * cos_psi) / magnitude).clamp(-1.0, 1.0).asin();
    let theta = (ux * cos_psi + uy * sin_psi).atan2(vertical);
    (phi, theta)
}
