//! From gusts to disturbance accelerations (docs/model.md §6).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dryden::{DrydenTurbulence, Gust, TurbulenceError};
use crate::dynamics::Disturbance;
use vehicle::bounds::Range;
use vehicle::params::{InvalidParameter, VehicleParams};
use vehicle::state::State;

/// How the Dryden outputs become disturbance accelerations (docs/model.md §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CouplingMode {
    /// Only where the paper's P-11..P-14 put them: d_z = -K_t w_g, d_rot = K_r (p, q, r).
    #[default]
    Paper,
    /// Linear drag on the air-relative velocity, with a mean wind that ramps in.
    Drag,
}

/// The `[wind]` section of the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindParams {
    /// W20, wind speed at 6 m (20 ft), m/s; 0 turns the wind off. Not a key of `[wind]`: a
    /// run's W20 belongs to its scenario (`[scenario] wind`, or `--wind`), so it has one home.
    #[serde(skip)]
    pub w20: f64,
    /// Mean-wind direction, rad from +x towards +y.
    pub direction: f64,
    pub coupling: CouplingMode,
    /// With `paper` coupling, also push sideways with K_t (u_g, v_g).
    pub horizontal_gusts: bool,
    /// K_t, 1/s.
    pub translational_gain: f64,
    /// K_r, 1/s.
    pub rotational_gain: f64,
    /// k_d, N s/m (`drag` coupling).
    pub drag_coefficient: f64,
    /// k_tau, N m s (`drag` coupling).
    pub rotational_drag_coefficient: f64,
    /// Time over which the mean wind ramps in, s (`drag` coupling).
    pub ramp_time: f64,
    /// z0, surface roughness of the log wind profile, m (`drag` coupling).
    pub roughness_length: f64,
    /// Ts, how long each noise sample is held, s; 0 means one plant step.
    pub noise_sample_time: f64,
}

impl Default for WindParams {
    fn default() -> Self {
        Self {
            w20: 10.0,
            direction: 0.0,
            coupling: CouplingMode::Paper,
            horizontal_gusts: false,
            translational_gain: 1.0,
            rotational_gain: 1.0,
            drag_coefficient: 0.8,
            rotational_drag_coefficient: 0.01,
            ramp_time: 5.0,
            roughness_length: 0.046,
            noise_sample_time: 0.0,
        }
    }
}

/// Height of the W20 reference, 20 ft in metres.
const REFERENCE_HEIGHT: f64 = 6.096;

impl WindParams {
    /// W20: still air to a hurricane's wind at 6 m (the sweep's default ends at 80 m/s).
    pub const W20: Range = Range::new(0.0, 100.0, "m/s");
    /// chi: one turn either way.
    pub const DIRECTION: Range = Range::new(-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI, "rad");
    /// K_t.
    pub const TRANSLATIONAL_GAIN: Range = Range::new(0.0, 10.0, "1/s");
    /// K_r.
    pub const ROTATIONAL_GAIN: Range = Range::new(0.0, 10.0, "1/s");
    /// k_d.
    pub const DRAG_COEFFICIENT: Range = Range::new(0.0, 10.0, "N s/m");
    /// k_tau.
    pub const ROTATIONAL_DRAG_COEFFICIENT: Range = Range::new(0.0, 0.1, "N m s");
    /// T_ramp: 0 (at once) to an hour.
    pub const RAMP_TIME: Range = Range::new(0.0, 3600.0, "s");
    /// z0: open sea (2e-4 m) to a forest; at most the 0.5 m floor of the profile's height, so
    /// that the log profile never turns negative.
    pub const ROUGHNESS_LENGTH: Range = Range::new(1e-5, crate::dryden::MINIMUM_ALTITUDE, "m");
    /// Ts: 0 (one plant step) to a second.
    pub const NOISE_SAMPLE_TIME: Range = Range::new(0.0, 1.0, "s");

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::W20.check("w20", self.w20)?;
        Self::DIRECTION.check("direction", self.direction)?;
        Self::TRANSLATIONAL_GAIN.check("translational_gain", self.translational_gain)?;
        Self::ROTATIONAL_GAIN.check("rotational_gain", self.rotational_gain)?;
        Self::DRAG_COEFFICIENT.check("drag_coefficient", self.drag_coefficient)?;
        Self::ROTATIONAL_DRAG_COEFFICIENT.check("rotational_drag_coefficient", self.rotational_drag_coefficient)?;
        Self::RAMP_TIME.check("ramp_time", self.ramp_time)?;
        Self::ROUGHNESS_LENGTH.check("roughness_length", self.roughness_length)?;
        Self::NOISE_SAMPLE_TIME.check("noise_sample_time", self.noise_sample_time)?;
        Ok(())
    }

    /// Number of plant steps of `dt` that one noise sample is held.
    pub fn noise_hold_steps(&self, dt: f64) -> u32 {
        if self.noise_sample_time <= 0.0 {
            1
        } else {
            ((self.noise_sample_time / dt).round() as u32).max(1)
        }
    }
}

/// The wind acting on the vehicle: turbulence plus the chosen coupling.
#[derive(Debug, Clone)]
pub struct Wind {
    params: WindParams,
    turbulence: DrydenTurbulence,
    /// The true vehicle, for the drag coupling's mass and inertia.
    vehicle: VehicleParams,
}

impl Wind {
    pub fn new(params: WindParams, vehicle: &VehicleParams, dt: f64, z: f64, seed: u64) -> Result<Self, TurbulenceError> {
        let turbulence = DrydenTurbulence::new(params.w20, vehicle.span, dt, params.noise_hold_steps(dt), z, seed)?;
        Ok(Self { params, turbulence, vehicle: *vehicle })
    }

    pub fn params(&self) -> &WindParams {
        &self.params
    }

    /// The gust and the disturbance held over the step that starts at time `t` in `state`.
    pub fn step(&mut self, t: f64, state: &State) -> Result<(Gust, Disturbance), TurbulenceError> {
        let gust = self.turbulence.step(state.position.z)?;
        let p = &self.params;
        let (sin_dir, cos_dir) = p.direction.sin_cos();
        // Gust frame (u downwind, v to its left, w down) to the z-up inertial frame.
        let gust_inertial = Vector3::new(gust.u * cos_dir - gust.v * sin_dir, gust.u * sin_dir + gust.v * cos_dir, -gust.w);
        let rates = Vector3::new(gust.p, gust.q, gust.r);
        let disturbance = match p.coupling {
            CouplingMode::Paper => {
                let mut translational = Vector3::new(0.0, 0.0, p.translational_gain * gust_inertial.z);
                if p.horizontal_gusts {
                    translational.x = p.translational_gain * gust_inertial.x;
                    translational.y = p.translational_gain * gust_inertial.y;
                }
                Disturbance { translational, angular: p.rotational_gain * rates }
            }
            CouplingMode::Drag => {
                let height = state.position.z.max(crate::dryden::MINIMUM_ALTITUDE);
                let profile = (height / p.roughness_length).ln() / (REFERENCE_HEIGHT / p.roughness_length).ln();
                let ramp = if p.ramp_time > 0.0 { (t / p.ramp_time).clamp(0.0, 1.0) } else { 1.0 };
                let mean = ramp * p.w20 * profile * Vector3::new(cos_dir, sin_dir, 0.0);
                let air_relative = mean + gust_inertial - state.velocity;
                let v = &self.vehicle;
                Disturbance {
                    translational: air_relative * (p.drag_coefficient / v.mass),
                    angular: Vector3::new(rates.x / v.inertia_x, rates.y / v.inertia_y, rates.z / v.inertia_z)
                        * p.rotational_drag_coefficient,
                }
            }
        };
        Ok((gust, disturbance))
    }
}
