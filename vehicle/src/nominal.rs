//! The channel model that the observer and the controllers assume (docs/model.md §8):
//! vdot_a = f_a(x) + b_a(x) u_a + d_a for a in {z, phi, theta, psi}, with nominal parameters.

use serde::{Deserialize, Serialize};

use crate::ground_effect::{ground_effect_factor, GroundEffectMode};
use crate::params::VehicleParams;
use crate::rotors::Wrench;
use crate::state::State;

/// The four controlled channels, in the order z, phi, theta, psi.
pub const CHANNELS: [&str; 4] = ["z", "phi", "theta", "psi"];

/// The nominal model of docs/model.md, section 8.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalModel {
    /// The vehicle the observer and the controllers assume.
    pub params: VehicleParams,
    /// The ground-effect model they assume (the plant's own mode).
    pub ground_effect: GroundEffectMode,
}

impl NominalModel {
    /// Channel velocities (vz, phidot, thetadot, psidot).
    pub fn channel_velocities(state: &State) -> [f64; 4] {
        [state.velocity.z, state.attitude_rate.x, state.attitude_rate.y, state.attitude_rate.z]
    }

    /// Channel positions (z, phi, theta, psi).
    pub fn channel_positions(state: &State) -> [f64; 4] {
        [state.position.z, state.attitude.x, state.attitude.y, state.attitude.z]
    }

    /// The controller's delta, from the measured altitude (docs/model.md §5, last paragraph).
    pub fn ground_effect_factor(&self, state: &State) -> f64 {
        ground_effect_factor(self.ground_effect, state.position.z, self.params.rotor_radius, self.params.rotor_spacing)
    }

    /// f_a for each channel.
    pub fn drift(&self, state: &State) -> [f64; 4] {
        let p = &self.params;
        let (ix, iy, iz) = (p.inertia_x, p.inertia_y, p.inertia_z);
        let rate = &state.attitude_rate;
        [-p.gravity, (iy - iz) / ix * rate.y * rate.z, (iz - ix) / iy * rate.x * rate.z, (ix - iy) / iz * rate.x * rate.y]
    }

    /// b_a for each channel.
    pub fn input_gain(&self, state: &State) -> [f64; 4] {
        self.input_gain_with(state, self.ground_effect_factor(state))
    }

    /// b_a for each channel with the ground-effect factor `delta` already known: the same value
    /// as [`NominalModel::input_gain`] when `delta` is [`NominalModel::ground_effect_factor`] of
    /// `state` (a scorer that holds the plant's own factor of the same state and geometry).
    pub fn input_gain_with(&self, state: &State, delta: f64) -> [f64; 4] {
        let p = &self.params;
        let tilt = state.attitude.x.cos() * state.attitude.y.cos();
        [delta * tilt / p.mass, 1.0 / p.inertia_x, 1.0 / p.inertia_y, 1.0 / p.inertia_z]
    }

    /// u_a for each channel: (U1, U2, U3, U4).
    pub fn channel_inputs(wrench: &Wrench) -> [f64; 4] {
        [wrench.thrust, wrench.roll_torque, wrench.pitch_torque, wrench.yaw_torque]
    }
}
