//! Rotor thrusts, the wrench they produce and the mixer that inverts it (docs/model.md §4, P-1..P-4).

use crate::params::VehicleParams;

/// Thrusts T1..T4 of the four rotors, N.
pub type Thrusts = [f64; 4];

/// Total thrust and body torques: U1 (N), U2 roll, U3 pitch, U4 yaw (N m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    pub thrust: f64,
    pub roll_torque: f64,
    pub pitch_torque: f64,
    pub yaw_torque: f64,
}

impl Wrench {
    /// P-1..P-4: the wrench that the rotor thrusts produce.
    pub fn from_thrusts(thrusts: &Thrusts, params: &VehicleParams) -> Self {
        let [t1, t2, t3, t4] = *thrusts;
        Self {
            thrust: t1 + t2 + t3 + t4,
            roll_torque: params.arm_length * (t2 - t4),
            pitch_torque: params.arm_length * (t3 - t1),
            yaw_torque: params.drag_torque_ratio * (-t1 + t2 - t3 + t4),
        }
    }
}

/// The mixer: rotor thrusts that produce `wrench` exactly (docs/model.md §4, inverse of P-1..P-4).
pub fn mix(wrench: &Wrench, params: &VehicleParams) -> Thrusts {
    let collective = wrench.thrust / 4.0;
    let roll = wrench.roll_torque / (2.0 * params.arm_length);
    let pitch = wrench.pitch_torque / (2.0 * params.arm_length);
    let yaw = wrench.yaw_torque / (4.0 * params.drag_torque_ratio);
    [collective - pitch - yaw, collective + roll + yaw, collective + pitch - yaw, collective - roll + yaw]
}

/// Clamp each thrust to [0, thrust_max] (`thrust_max == 0` means no upper limit). Returns the
/// clamped thrusts and whether any thrust had to be clamped (rotor saturation, docs/model.md §16).
/// A non-finite thrust is treated as saturated and replaced by 0.
pub fn clamp_thrusts(thrusts: &Thrusts, thrust_max: f64) -> (Thrusts, bool) {
    let upper = if thrust_max > 0.0 { thrust_max } else { f64::INFINITY };
    let mut clamped = [0.0; 4];
    let mut saturated = false;
    for (out, &t) in clamped.iter_mut().zip(thrusts) {
        *out = if t.is_nan() { 0.0 } else { t.clamp(0.0, upper) };
        saturated |= *out != t;
    }
    (clamped, saturated)
}
