//! Equations of motion (docs/model.md §4, corrected P-5..P-14) and their RK4 integration.

use nalgebra::Vector3;

use vehicle::ground_effect::{ground_effect_factor, GroundEffectMode};
use vehicle::params::VehicleParams;
use vehicle::rotors::Wrench;
use vehicle::state::State;

/// Disturbance accelerations added to the equations of motion (docs/model.md §6): translational
/// (d_x, d_y, d_z) in m/s^2 and angular (d_phi, d_theta, d_psi) in rad/s^2.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Disturbance {
    pub translational: Vector3<f64>,
    pub angular: Vector3<f64>,
}

impl Disturbance {
    /// d_x, d_y, d_z, d_phi, d_theta, d_psi: the order of the `truth` message and the digest.
    pub fn to_array(&self) -> [f64; 6] {
        let (t, a) = (&self.translational, &self.angular);
        [t.x, t.y, t.z, a.x, a.y, a.z]
    }
}

/// The state derivative of docs/model.md §4 for a held wrench and disturbance. `ground_effect` is
/// evaluated from this state's altitude, so each RK4 stage sees its own delta(z).
pub fn state_derivative(
    params: &VehicleParams,
    ground_effect: GroundEffectMode,
    state: &State,
    wrench: &Wrench,
    disturbance: &Disturbance,
) -> State {
    let (phi, theta, psi) = (state.attitude.x, state.attitude.y, state.attitude.z);
    let (phidot, thetadot, psidot) = (state.attitude_rate.x, state.attitude_rate.y, state.attitude_rate.z);
    let (sin_phi, cos_phi) = phi.sin_cos();
    let (sin_theta, cos_theta) = theta.sin_cos();
    let (sin_psi, cos_psi) = psi.sin_cos();
    let delta = ground_effect_factor(ground_effect, state.position.z, params.rotor_radius, params.rotor_spacing);
    let specific_thrust = delta * wrench.thrust / params.mass;
    let (ix, iy, iz) = (params.inertia_x, params.inertia_y, params.inertia_z);
    // docs/model.md §18: torques enter as U/I, and the x/y rows are the rotation matrix's own rows.
    let acceleration = Vector3::new(
        specific_thrust * (cos_phi * sin_theta * cos_psi + sin_phi * sin_psi),
        specific_thrust * (cos_phi * sin_theta * sin_psi - sin_phi * cos_psi),
        specific_thrust * cos_phi * cos_theta - params.gravity,
    ) + disturbance.translational;
    let angular_acceleration = Vector3::new(
        (iy - iz) / ix * thetadot * psidot + wrench.roll_torque / ix,
        (iz - ix) / iy * phidot * psidot + wrench.pitch_torque / iy,
        (ix - iy) / iz * phidot * thetadot + wrench.yaw_torque / iz,
    ) + disturbance.angular;
    State { position: state.velocity, velocity: acceleration, attitude: state.attitude_rate, attitude_rate: angular_acceleration }
}

/// Classical RK4 over one plant step with the wrench and disturbance held (zero-order hold),
/// split into `substeps` equal RK4 steps (docs/model.md §4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrator {
    pub step: f64,
    pub substeps: u32,
}

impl Integrator {
    pub fn step(
        &self,
        params: &VehicleParams,
        ground_effect: GroundEffectMode,
        state: &State,
        wrench: &Wrench,
        disturbance: &Disturbance,
    ) -> State {
        let h = self.step / f64::from(self.substeps.max(1));
        let f = |s: &State| state_derivative(params, ground_effect, s, wrench, disturbance);
        let mut x = *state;
        for _ in 0..self.substeps.max(1) {
            let k1 = f(&x);
            let k2 = f(&x.advanced(&k1, 0.5 * h));
            let k3 = f(&x.advanced(&k2, 0.5 * h));
            let k4 = f(&x.advanced(&k3, h));
            x = State {
                position: x.position + (k1.position + 2.0 * k2.position + 2.0 * k3.position + k4.position) * (h / 6.0),
                velocity: x.velocity + (k1.velocity + 2.0 * k2.velocity + 2.0 * k3.velocity + k4.velocity) * (h / 6.0),
                attitude: x.attitude + (k1.attitude + 2.0 * k2.attitude + 2.0 * k3.attitude + k4.attitude) * (h / 6.0),
                attitude_rate: x.attitude_rate
                    + (k1.attitude_rate + 2.0 * k2.attitude_rate + 2.0 * k3.attitude_rate + k4.attitude_rate) * (h / 6.0),
            };
        }
        x
    }
}
