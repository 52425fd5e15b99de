//! Sensor noise (docs/model.md §7): Gauss-Markov position and velocity errors, white attitude and rate
//! errors, each channel on its own named stream.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::rng::Stream;
use vehicle::bounds::Range;
use vehicle::params::InvalidParameter;
use vehicle::state::State;

/// The `[noise]` section: standard deviations per channel group (0 = perfect sensor).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorNoiseParams {
    /// sigma_pos, m.
    pub position: f64,
    /// sigma_vel, m/s.
    pub velocity: f64,
    /// sigma_att, rad.
    pub attitude: f64,
    /// sigma_rate, rad/s.
    pub rate: f64,
    /// tau, correlation time of the position and velocity errors, s.
    pub correlation_time: f64,
}

impl Default for SensorNoiseParams {
    fn default() -> Self {
        Self { position: 0.0, velocity: 0.0, attitude: 0.0, rate: 0.0, correlation_time: 0.5 }
    }
}

impl SensorNoiseParams {
    /// Scenario 3's sensors (docs/model.md §7): GPS-like 2.5 cm position accuracy.
    pub fn scenario3() -> Self {
        Self { position: 0.025, velocity: 0.05, attitude: 0.005, rate: 0.01, ..Self::default() }
    }

    /// sigma_pos: GPS-grade to a poor fix.
    pub const POSITION: Range = Range::new(0.0, 1.0, "m");
    /// sigma_vel.
    pub const VELOCITY: Range = Range::new(0.0, 1.0, "m/s");
    /// sigma_att: up to about 6 degrees.
    pub const ATTITUDE: Range = Range::new(0.0, 0.1, "rad");
    /// sigma_rate.
    pub const RATE: Range = Range::new(0.0, 1.0, "rad/s");
    /// tau: from a millisecond to an hour.
    pub const CORRELATION_TIME: Range = Range::new(1e-3, 3600.0, "s");

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::POSITION.check("position", self.position)?;
        Self::VELOCITY.check("velocity", self.velocity)?;
        Self::ATTITUDE.check("attitude", self.attitude)?;
        Self::RATE.check("rate", self.rate)?;
        Self::CORRELATION_TIME.check("correlation_time", self.correlation_time)
    }
}

/// One group of three channels (x, y, z or the three angles), each on its own stream.
#[derive(Debug, Clone)]
struct ChannelGroup {
    sigma: f64,
    /// a = exp(-dt/tau) for Gauss-Markov errors, 0 for white ones.
    correlation: f64,
    error: Vector3<f64>,
    streams: [Stream; 3],
}

impl ChannelGroup {
    fn new(seed: u64, names: [&str; 3], sigma: f64, correlation: f64) -> Self {
        let mut streams = names.map(|name| Stream::new(seed, name));
        // n_0 ~ N(0, sigma^2): the process starts in its stationary distribution.
        let error = if sigma > 0.0 { Vector3::from_fn(|i, _| sigma * streams[i].standard_normal()) } else { Vector3::zeros() };
        Self { sigma, correlation, error, streams }
    }

    /// The error to add at this tick; then the process advances to the next one.
    fn sample(&mut self) -> Vector3<f64> {
        if self.sigma == 0.0 {
            return Vector3::zeros();
        }
        let current = self.error;
        let innovation = self.sigma * (1.0 - self.correlation * self.correlation).sqrt();
        for (i, stream) in self.streams.iter_mut().enumerate() {
            self.error[i] = self.correlation * self.error[i] + innovation * stream.standard_normal();
        }
        current
    }
}

/// The sensor model: measured = true + noise (docs/model.md §7).
#[derive(Debug, Clone)]
pub struct SensorNoise {
    position: ChannelGroup,
    velocity: ChannelGroup,
    attitude: ChannelGroup,
    rate: ChannelGroup,
}

impl SensorNoise {
    pub fn new(params: &SensorNoiseParams, dt: f64, seed: u64) -> Self {
        let a = (-dt / params.correlation_time).exp();
        Self {
            position: ChannelGroup::new(seed, ["sensor.x", "sensor.y", "sensor.z"], params.position, a),
            velocity: ChannelGroup::new(seed, ["sensor.vx", "sensor.vy", "sensor.vz"], params.velocity, a),
            attitude: ChannelGroup::new(seed, ["sensor.phi", "sensor.theta", "sensor.psi"], params.attitude, 0.0),
            rate: ChannelGroup::new(seed, ["sensor.phidot", "sensor.thetadot", "sensor.psidot"], params.rate, 0.0),
        }
    }

    /// The measured state for the true state `truth` at this tick.
    pub fn measure(&mut self, truth: &State) -> State {
        State {
            position: truth.position + self.position.sample(),
            velocity: truth.velocity + self.velocity.sample(),
            attitude: truth.attitude + self.attitude.sample(),
            attitude_rate: truth.attitude_rate + self.rate.sample(),
        }
    }
}
