//! The 12-element vehicle state of docs/model.md §4.

use nalgebra::Vector3;

/// Position, velocity, Z-Y-X Euler attitude (phi, theta, psi) and the Euler-angle rates, in
/// the z-up inertial frame (docs/model.md §4). The rates are Euler-angle rates, as in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub attitude: Vector3<f64>,
    pub attitude_rate: Vector3<f64>,
}

impl State {
    /// At rest at `position`, level, heading `yaw`.
    pub fn at_rest(position: Vector3<f64>, yaw: f64) -> Self {
        Self { position, attitude: Vector3::new(0.0, 0.0, yaw), ..Self::default() }
    }

    /// `self + step * rate`, the combination RK4 needs.
    pub fn advanced(&self, rate: &State, step: f64) -> Self {
        Self {
            position: self.position + rate.position * step,
            velocity: self.velocity + rate.velocity * step,
            attitude: self.attitude + rate.attitude * step,
            attitude_rate: self.attitude_rate + rate.attitude_rate * step,
        }
    }

    /// The state in the column order `x,y,z,vx,vy,vz,phi,theta,psi,phidot,thetadot,psidot`.
    pub fn to_array(&self) -> [f64; 12] {
        let mut out = [0.0; 12];
        out[0..3].copy_from_slice(self.position.as_slice());
        out[3..6].copy_from_slice(self.velocity.as_slice());
        out[6..9].copy_from_slice(self.attitude.as_slice());
        out[9..12].copy_from_slice(self.attitude_rate.as_slice());
        out
    }

    pub fn from_array(values: &[f64; 12]) -> Self {
        Self {
            position: Vector3::new(values[0], values[1], values[2]),
            velocity: Vector3::new(values[3], values[4], values[5]),
            attitude: Vector3::new(values[6], values[7], values[8]),
            attitude_rate: Vector3::new(values[9], values[10], values[11]),
        }
    }

    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }

    /// The CSV column names of [`State::to_array`].
    pub const COLUMNS: [&'static str; 12] = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "phidot", "thetadot", "psidot"];
}
