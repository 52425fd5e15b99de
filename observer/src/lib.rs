//! The nonlinear disturbance observer (NDOB) of docs/model.md §9: from the measured state and the
//! thrusts applied over the previous step, estimate the disturbance acceleration on each of the
//! four controlled channels (z, phi, theta, psi).
//!
//! Pure and allocation-free: [`DisturbanceObserver::update`] is the whole per-tick work of the
//! `observer` role (docs/architecture.md §2).

use nalgebra::{Matrix2, Matrix4, Vector2};
use serde::{Deserialize, Serialize};
use vehicle::NominalModel;
use vehicle::{InvalidParameter, Range, State, Thrusts, Wrench};

/// The disturbance model the observer assumes (docs/model.md §9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ObserverMode {
    /// xi' = A xi with A = [[0, w0], [-w0, 0]]: a harmonic of frequency w0 (P-24).
    #[default]
    Harmonic,
    /// The constant-disturbance limit: d' = 0.
    FirstOrder,
}

/// The `[observer]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverConfig {
    pub mode: ObserverMode,
    /// eta per channel (z, phi, theta, psi), rad/s: the double pole of the error dynamics.
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub eta: [f64; 4],
    /// w0 of the harmonic model, rad/s. Not given by the paper.
    pub w0: f64,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self { mode: ObserverMode::Harmonic, eta: [30.0; 4], w0: 1.0 }
    }
}

impl ObserverConfig {
    /// eta: the poles are placed exactly (docs/model.md §9), at any rate.
    pub const ETA: Range = Range::new(0.1, 1000.0, "rad/s");
    /// w0: l2 = eta^2/w0 - w0 grows without bound as w0 -> 0 (docs/model.md §9).
    pub const W0: Range = Range::new(0.01, 100.0, "rad/s");

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::ETA.check_each("eta", &self.eta)?;
        Self::W0.check("w0", self.w0)
    }

    /// Observer gains L = (l1, l2) for one channel. Harmonic: the double pole at -eta of
    /// s^2 + l1 s + w0 (w0 + l2), i.e. l1 = 2 eta, l2 = eta^2/w0 - w0 (docs/model.md §18.4). First order:
    /// L = (eta, 0).
    pub fn gains(&self, eta: f64) -> Vector2<f64> {
        match self.mode {
            ObserverMode::Harmonic => Vector2::new(2.0 * eta, eta * eta / self.w0 - self.w0),
            ObserverMode::FirstOrder => Vector2::new(eta, 0.0),
        }
    }

    /// The disturbance model matrix A.
    pub fn model_matrix(&self) -> Matrix2<f64> {
        match self.mode {
            ObserverMode::Harmonic => Matrix2::new(0.0, self.w0, -self.w0, 0.0),
            ObserverMode::FirstOrder => Matrix2::zeros(),
        }
    }
}

/// One channel's observer with its exact discretisation (docs/model.md §9).
#[derive(Debug, Clone, Copy, PartialEq)]
struct ChannelObserver {
    model: Matrix2<f64>,
    gain: Vector2<f64>,
    /// Phi = exp(F dt), F = A - L C.
    transition: Matrix2<f64>,
    /// Gamma = integral of exp(F s) over [0, dt] (= F^-1 (Phi - I) where F is invertible).
    input: Matrix2<f64>,
    state: Vector2<f64>,
}

impl ChannelObserver {
    fn new(model: Matrix2<f64>, gain: Vector2<f64>, dt: f64) -> Self {
        // F = A - L C with C = [1, 0]: only the first column changes.
        let mut error_dynamics = model;
        error_dynamics[(0, 0)] -= gain.x;
        error_dynamics[(1, 0)] -= gain.y;
        // Phi and Gamma together from exp([[F, I], [0, 0]] dt): this also covers the singular F
        // of the first-order mode, whose second state is inert.
        let mut augmented = Matrix4::zeros();
        augmented.fixed_view_mut::<2, 2>(0, 0).copy_from(&error_dynamics);
        augmented.fixed_view_mut::<2, 2>(0, 2).copy_from(&Matrix2::identity());
        let discrete = (augmented * dt).exp();
        Self {
            model,
            gain,
            transition: discrete.fixed_view::<2, 2>(0, 0).into_owned(),
            input: discrete.fixed_view::<2, 2>(0, 2).into_owned(),
            state: Vector2::zeros(),
        }
    }

    /// z_o[0] = -L v_0, so that d_hat_0 = 0.
    fn start(&mut self, velocity: f64) {
        self.state = -self.gain * velocity;
    }

    /// One exact step: `model_acceleration` is f_a(x_{k-1}) + b_a(x_{k-1}) u_{k-1}.
    fn update(&mut self, previous_velocity: f64, velocity: f64, model_acceleration: f64) -> f64 {
        let mean_velocity = 0.5 * (previous_velocity + velocity);
        let l_vbar = self.gain * mean_velocity;
        let forcing = self.model * l_vbar - self.gain * (l_vbar.x + model_acceleration);
        self.state = self.transition * self.state + self.input * forcing;
        self.estimate(velocity)
    }

    /// d_hat = C (z_o + L v).
    fn estimate(&self, velocity: f64) -> f64 {
        self.state.x + self.gain.x * velocity
    }
}

/// The four-channel NDOB, driven tick by tick.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver {
    model: NominalModel,
    channels: [ChannelObserver; 4],
    /// The measured state of the previous tick; `None` before the first update.
    previous: Option<State>,
}

impl DisturbanceObserver {
    pub fn new(config: &ObserverConfig, model: NominalModel, dt: f64) -> Self {
        let a = config.model_matrix();
        Self { model, channels: config.eta.map(|eta| ChannelObserver::new(a, config.gains(eta), dt)), previous: None }
    }

    /// Tick k: the measured state x_k and the thrusts applied over [t_{k-1}, t_k]; returns
    /// d_hat_k for (z, phi, theta, psi). The first call initialises the observer (d_hat_0 = 0).
    pub fn update(&mut self, measured: &State, applied_thrusts: &Thrusts) -> [f64; 4] {
        let velocities = NominalModel::channel_velocities(measured);
        let mut estimate = [0.0; 4];
        match self.previous {
            None => {
                for (channel, &v) in self.channels.iter_mut().zip(&velocities) {
                    channel.start(v);
                }
            }
            Some(previous) => {
                // f and b at the previous state, with the input held over the step (docs/model.md §9).
                let previous_velocities = NominalModel::channel_velocities(&previous);
                let drift = self.model.drift(&previous);
                let input_gain = self.model.input_gain(&previous);
                let inputs = NominalModel::channel_inputs(&Wrench::from_thrusts(applied_thrusts, &self.model.params));
                for (i, channel) in self.channels.iter_mut().enumerate() {
                    let model_acceleration = drift[i] + input_gain[i] * inputs[i];
                    estimate[i] = channel.update(previous_velocities[i], velocities[i], model_acceleration);
                }
            }
        }
        self.previous = Some(*measured);
        estimate
    }
}
