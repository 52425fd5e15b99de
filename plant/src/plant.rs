//! The plant as one object: state, rotors, ground, wind and sensors, advanced one tick at a
//! time in the order of docs/architecture.md §4 (sample, then apply the command over the step).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::digest::{Digest, TruthRecord};
use crate::dryden::{Gust, TurbulenceError};
use crate::dynamics::{Disturbance, Integrator};
use crate::sensors::{SensorNoise, SensorNoiseParams};
use crate::wind::{Wind, WindParams};
use vehicle::bounds::Range;
use vehicle::ground_effect::{ground_effect_factor, GroundEffectMode};
use vehicle::params::{InvalidParameter, VehicleParams};
use vehicle::rotors::{clamp_thrusts, Thrusts, Wrench};
use vehicle::state::State;

/// The `[plant]` section: integration and ground settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Plant step dt = control period, s.
    pub dt: f64,
    /// RK4 substeps per plant step.
    pub substeps: u32,
    pub ground_effect: GroundEffectMode,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self { dt: 0.001, substeps: 1, ground_effect: GroundEffectMode::SanchezCuevas }
    }
}

impl PlantConfig {
    /// dt: from 10 kHz to 100 Hz.
    pub const DT: Range = Range::new(1e-4, 0.02, "s");
    /// RK4 substeps per plant step.
    pub const SUBSTEPS: std::ops::RangeInclusive<u32> = 1..=1000;

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::DT.check("dt", self.dt)?;
        if !Self::SUBSTEPS.contains(&self.substeps) {
            return Err(InvalidParameter::new("substeps", self.substeps, "an integer from 1 to 1000"));
        }
        Ok(())
    }
}

/// The first contact with the ground (docs/model.md §4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touchdown {
    pub tick: u64,
    /// Simulated time at the end of the step that reached the ground, s.
    pub time: f64,
    pub position: Vector3<f64>,
    /// Vertical speed just before contact, m/s (negative: descending).
    pub vertical_speed: f64,
}

/// What the plant publishes at tick k (the `sensors` and `truth` messages of docs/architecture.md §3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSample {
    pub tick: u64,
    pub time: f64,
    pub truth: State,
    pub measured: State,
    /// Thrusts applied over the previous step [t_{k-1}, t_k], after the plant's clamp.
    pub applied_thrusts: Thrusts,
    /// Disturbance held over the step that starts now.
    pub disturbance: Disturbance,
    pub gust: Gust,
    /// The true ground-effect factor at this state.
    pub ground_effect: f64,
    pub on_ground: bool,
}

/// The simulated quadrotor.
#[derive(Debug, Clone)]
pub struct Plant {
    vehicle: VehicleParams,
    config: PlantConfig,
    integrator: Integrator,
    wind: Wind,
    sensors: SensorNoise,
    tick: u64,
    state: State,
    applied_thrusts: Thrusts,
    disturbance: Disturbance,
    on_ground: bool,
    /// After touchdown, hold the vehicle on the ground with the motors cut (docs/model.md §14, `land`).
    latch_on_touchdown: bool,
    latched: bool,
    touchdown: Option<Touchdown>,
    truth_digest: Digest,
    command_digest: Digest,
}

impl Plant {
    /// A plant with the *true* vehicle `vehicle`, starting in `initial` with `initial_thrusts`
    /// taken as applied over the step before tick 0.
    pub fn new(
        vehicle: VehicleParams,
        config: PlantConfig,
        wind: &WindParams,
        noise: &SensorNoiseParams,
        initial: State,
        initial_thrusts: Thrusts,
        seed: u64,
    ) -> Result<Self, TurbulenceError> {
        Ok(Self {
            vehicle,
            config,
            integrator: Integrator { step: config.dt, substeps: config.substeps },
            wind: Wind::new(*wind, &vehicle, config.dt, initial.position.z, seed)?,
            sensors: SensorNoise::new(noise, config.dt, seed),
            tick: 0,
            state: initial,
            applied_thrusts: initial_thrusts,
            disturbance: Disturbance::default(),
            on_ground: false,
            latch_on_touchdown: false,
            latched: false,
            touchdown: None,
            truth_digest: Digest::new(),
            command_digest: Digest::new(),
        })
    }

    /// Latch the vehicle on the ground with the motors cut at touchdown (docs/model.md §14, `land`).
    pub fn latch_on_touchdown(mut self, latch: bool) -> Self {
        self.latch_on_touchdown = latch;
        self
    }

    pub fn vehicle(&self) -> &VehicleParams {
        &self.vehicle
    }

    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    pub fn state(&self) -> &State {
        &self.state
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn time(&self) -> f64 {
        self.tick as f64 * self.config.dt
    }

    pub fn touchdown(&self) -> Option<&Touchdown> {
        self.touchdown.as_ref()
    }

    /// Digest of every truth sample so far (docs/architecture.md §6).
    pub fn truth_digest(&self) -> Digest {
        self.truth_digest
    }

    /// Digest of every command applied so far (docs/architecture.md §6).
    pub fn command_digest(&self) -> Digest {
        self.command_digest
    }

    /// Step 1 of the tick: draw the disturbance for the coming step and measure the state.
    pub fn sample(&mut self) -> Result<StepSample, TurbulenceError> {
        let time = self.time();
        let (gust, disturbance) = self.wind.step(time, &self.state)?;
        self.disturbance = if self.latched { Disturbance::default() } else { disturbance };
        Ok(self.publish(gust))
    }

    /// Step 1 of the tick with a disturbance chosen by the caller instead of the wind: a known
    /// input, for identifying an observer or a law against it (the observer's tests do). The
    /// wind still advances, so that the streams stay aligned with an ordinary run. No flight
    /// calls it.
    pub fn sample_with_disturbance(&mut self, disturbance: Disturbance) -> Result<StepSample, TurbulenceError> {
        let time = self.time();
        let (gust, _) = self.wind.step(time, &self.state)?;
        self.disturbance = disturbance;
        Ok(self.publish(gust))
    }

    fn publish(&mut self, gust: Gust) -> StepSample {
        let ground_effect =
            ground_effect_factor(self.config.ground_effect, self.state.position.z, self.vehicle.rotor_radius, self.vehicle.rotor_spacing);
        let sample = StepSample {
            tick: self.tick,
            time: self.time(),
            truth: self.state,
            measured: self.sensors.measure(&self.state),
            applied_thrusts: self.applied_thrusts,
            disturbance: self.disturbance,
            gust,
            ground_effect,
            on_ground: self.on_ground,
        };
        self.truth_digest.record_truth(&TruthRecord {
            tick: sample.tick,
            time: sample.time,
            state: sample.truth.to_array(),
            disturbance: sample.disturbance.to_array(),
            ground_effect,
            on_ground: sample.on_ground,
        });
        sample
    }

    /// Step 4 of the tick: clamp the commanded thrusts, integrate [t_k, t_{k+1}] with them and
    /// the disturbance held, resolve ground contact. Returns the thrusts actually applied.
    pub fn apply(&mut self, requested: &Thrusts) -> Thrusts {
        let (thrusts, _) = if self.latched { ([0.0; 4], true) } else { clamp_thrusts(requested, self.vehicle.thrust_max) };
        self.command_digest.record_command(self.tick, &thrusts);
        if !self.latched {
            let wrench = Wrench::from_thrusts(&thrusts, &self.vehicle);
            let next = self.integrator.step(&self.vehicle, self.config.ground_effect, &self.state, &wrench, &self.disturbance);
            self.state = next;
            self.on_ground = false;
            if next.position.z < 0.0 {
                self.land_on_ground(next);
            }
        }
        self.applied_thrusts = thrusts;
        self.tick += 1;
        thrusts
    }

    /// docs/model.md §4: a step that ends below the ground plane ends on it, at rest, attitude held.
    fn land_on_ground(&mut self, next: State) {
        if self.touchdown.is_none() {
            self.touchdown = Some(Touchdown {
                tick: self.tick + 1,
                time: (self.tick + 1) as f64 * self.config.dt,
                position: Vector3::new(next.position.x, next.position.y, 0.0),
                vertical_speed: next.velocity.z,
            });
        }
        self.state = State {
            position: Vector3::new(next.position.x, next.position.y, 0.0),
            velocity: Vector3::zeros(),
            attitude: next.attitude,
            attitude_rate: Vector3::zeros(),
        };
        self.on_ground = true;
        if self.latch_on_touchdown {
            self.latched = true;
        }
    }
}
