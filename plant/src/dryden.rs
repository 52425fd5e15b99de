//! Dryden turbulence, MIL-F-8785C low altitude, six channels (docs/model.md §6).
//!
//! Each shaping filter is discretised exactly (zero-order hold of its state-space form driven by
//! noise held for Ts), so that the sampled output spectrum is that of the continuous filter.
//! The coefficients follow the altitude; they are recomputed only when the altitude has moved
//! by more than [`ALTITUDE_RECOMPUTE`] since the last computation (docs/model.md §6 allows 1 cm): the
//! scales change by far less than a percent over 1 cm, and recomputing costs a 4x4 matrix
//! exponential per filter.

use std::f64::consts::PI;

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::rng::Stream;

const FEET: f64 = 0.3048;
/// Lowest altitude of the filters, m: h_w = max(z, 0.5 m) (docs/model.md §6).
pub const MINIMUM_ALTITUDE: f64 = 0.5;
/// The low-altitude model holds below 1000 ft.
pub const MAXIMUM_ALTITUDE: f64 = 1000.0 * FEET;
/// Lowest airspeed carrying the frozen turbulence, m/s: V = max(W20, 1 m/s).
pub const MINIMUM_AIRSPEED: f64 = 1.0;
/// How far the altitude may move before the filter coefficients are recomputed, m.
pub const ALTITUDE_RECOMPUTE: f64 = 0.01;

/// Gust velocities (m/s; u downwind, v 90 degrees left of it, w positive *down*) and gust
/// angular rates (rad/s), as the spec's Dryden block outputs them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gust {
    pub u: f64,
    pub v: f64,
    pub w: f64,
    pub p: f64,
    pub q: f64,
    pub r: f64,
}

impl Gust {
    pub const COLUMNS: [&'static str; 6] = ["u", "v", "w", "p", "q", "r"];

    pub fn to_array(&self) -> [f64; 6] {
        [self.u, self.v, self.w, self.p, self.q, self.r]
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TurbulenceError {
    #[error("altitude {0} m is above the low-altitude Dryden model (valid below {MAXIMUM_ALTITUDE} m = 1000 ft)")]
    AltitudeAboveModel(f64),
}

/// The MIL-F-8785C low-altitude scales at one altitude (docs/model.md §6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurbulenceScales {
    /// h_w = max(z, 0.5 m), m.
    pub altitude: f64,
    /// V, m/s.
    pub airspeed: f64,
    pub sigma_u: f64,
    pub sigma_v: f64,
    pub sigma_w: f64,
    pub length_u: f64,
    pub length_v: f64,
    pub length_w: f64,
}

impl TurbulenceScales {
    /// The scales for wind speed `w20` (at 6 m) at altitude `z`.
    pub fn new(w20: f64, z: f64) -> Result<Self, TurbulenceError> {
        let altitude = z.max(MINIMUM_ALTITUDE);
        // `max` drops a NaN operand, so the NaN check must look at `z` itself.
        if z.is_nan() || altitude >= MAXIMUM_ALTITUDE {
            return Err(TurbulenceError::AltitudeAboveModel(z));
        }
        let altitude_ft = altitude / FEET;
        let k = 0.177 + 0.000823 * altitude_ft;
        let sigma_w = 0.1 * w20;
        let sigma_u = sigma_w / k.powf(0.4);
        let length_u = altitude_ft / k.powf(1.2) * FEET;
        Ok(Self {
            altitude,
            airspeed: w20.max(MINIMUM_AIRSPEED),
            sigma_u,
            sigma_v: sigma_u,
            sigma_w,
            length_u,
            length_v: length_u,
            length_w: altitude,
        })
    }
}

/// Exact zero-order-hold discretisation of a first-order lag y = gain / (1 + time_constant s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct FirstOrder {
    decay: f64,
    input_gain: f64,
    state: f64,
}

impl FirstOrder {
    fn set(&mut self, gain: f64, time_constant: f64, dt: f64) {
        self.decay = (-dt / time_constant).exp();
        self.input_gain = (1.0 - self.decay) * gain;
    }

    fn output(&self) -> f64 {
        self.state
    }

    fn advance(&mut self, noise: f64) {
        self.state = self.decay * self.state + self.input_gain * noise;
    }
}

/// The second-order Dryden filter (v or w) cascaded with its angular-rate filter (r or q):
/// gust = gain (1 + sqrt(3) a s)/(1 + a s)^2 n, rate = (s/V)/(1 + c s) gust.
/// States: x1 = n/(1 + a s)^2, x2 = x1', x3 = gust/(1 + c s); the rate is (gust - x3)/(c V).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct GustWithRate {
    transition: Matrix3<f64>,
    input: Vector3<f64>,
    gust_output: Vector3<f64>,
    rate_output: Vector3<f64>,
    state: Vector3<f64>,
}

impl GustWithRate {
    fn set(&mut self, gain: f64, length: f64, rate_time_constant: f64, airspeed: f64, dt: f64) {
        let a = length / airspeed;
        let c = rate_time_constant;
        let root3a = 3f64.sqrt() * a;
        let gust_output = Vector3::new(gain, gain * root3a, 0.0);
        let mut augmented = Matrix4::zeros();
        augmented[(0, 1)] = 1.0;
        augmented[(1, 0)] = -1.0 / (a * a);
        augmented[(1, 1)] = -2.0 / a;
        augmented[(1, 3)] = 1.0 / (a * a);
        augmented[(2, 0)] = gust_output.x / c;
        augmented[(2, 1)] = gust_output.y / c;
        augmented[(2, 2)] = -1.0 / c;
        let discrete = (augmented * dt).exp();
        self.transition = discrete.fixed_view::<3, 3>(0, 0).into_owned();
        self.input = discrete.fixed_view::<3, 1>(0, 3).into_owned();
        self.gust_output = gust_output;
        self.rate_output = Vector3::new(gust_output.x, gust_output.y, -1.0) / (c * airspeed);
    }

    fn gust(&self) -> f64 {
        self.gust_output.dot(&self.state)
    }

    fn rate(&self) -> f64 {
        self.rate_output.dot(&self.state)
    }

    fn advance(&mut self, noise: f64) {
        self.state = self.transition * self.state + self.input * noise;
    }
}

/// Six-channel Dryden turbulence driven by four seeded noise streams (docs/model.md §6).
#[derive(Debug, Clone)]
pub struct DrydenTurbulence {
    w20: f64,
    span: f64,
    dt: f64,
    /// Noise held for this many steps (Ts = hold * dt).
    noise_hold: u32,
    step_in_hold: u32,
    noise: [f64; 4],
    noise_scale: f64,
    streams: [Stream; 4],
    scales: TurbulenceScales,
    u: FirstOrder,
    p: FirstOrder,
    v_r: GustWithRate,
    w_q: GustWithRate,
}

impl DrydenTurbulence {
    /// Names of the four noise streams (docs/model.md §6), in the order u, v, w, p.
    pub const STREAMS: [&'static str; 4] = ["wind.u", "wind.v", "wind.w", "wind.p"];

    /// Turbulence for wind speed `w20` (m/s at 6 m), wing span `span` (m), filter step `dt` (s),
    /// noise held for `noise_hold` steps, starting at altitude `z` with the filters at rest.
    pub fn new(w20: f64, span: f64, dt: f64, noise_hold: u32, z: f64, seed: u64) -> Result<Self, TurbulenceError> {
        let scales = TurbulenceScales::new(w20, z)?;
        let noise_hold = noise_hold.max(1);
        let mut turbulence = Self {
            w20,
            span,
            dt,
            noise_hold,
            step_in_hold: 0,
            noise: [0.0; 4],
            // White noise of power pi held for Ts: samples N(0, pi / Ts) (docs/model.md §6).
            noise_scale: (PI / (dt * f64::from(noise_hold))).sqrt(),
            streams: Self::STREAMS.map(|name| Stream::new(seed, name)),
            scales,
            u: FirstOrder::default(),
            p: FirstOrder::default(),
            v_r: GustWithRate::default(),
            w_q: GustWithRate::default(),
        };
        turbulence.set_coefficients(scales);
        Ok(turbulence)
    }

    pub fn scales(&self) -> &TurbulenceScales {
        &self.scales
    }

    fn set_coefficients(&mut self, scales: TurbulenceScales) {
        let v = scales.airspeed;
        let b = self.span;
        let dt = self.dt;
        let length_u = scales.length_u;
        self.u.set(scales.sigma_u * (2.0 * length_u / (PI * v)).sqrt(), length_u / v, dt);
        let p_gain = scales.sigma_w * (0.8 / v).sqrt() * (PI / (4.0 * b)).powf(1.0 / 6.0) / scales.length_w.cbrt();
        self.p.set(p_gain, 4.0 * b / (PI * v), dt);
        let v_gain = scales.sigma_v * (scales.length_v / (PI * v)).sqrt();
        self.v_r.set(v_gain, scales.length_v, 3.0 * b / (PI * v), v, dt);
        let w_gain = scales.sigma_w * (scales.length_w / (PI * v)).sqrt();
        self.w_q.set(w_gain, scales.length_w, 4.0 * b / (PI * v), v, dt);
        self.scales = scales;
    }

    /// The gust at the current step (the filters' outputs), then the filters advance over the
    /// step with the held noise. `z` is the vehicle's altitude at the start of the step.
    pub fn step(&mut self, z: f64) -> Result<Gust, TurbulenceError> {
        if (z.max(MINIMUM_ALTITUDE) - self.scales.altitude).abs() > ALTITUDE_RECOMPUTE {
            let scales = TurbulenceScales::new(self.w20, z)?;
            self.set_coefficients(scales);
        }
        let gust =
            Gust { u: self.u.output(), v: self.v_r.gust(), w: self.w_q.gust(), p: self.p.output(), q: self.w_q.rate(), r: self.v_r.rate() };
        if self.step_in_hold == 0 {
            for (noise, stream) in self.noise.iter_mut().zip(self.streams.iter_mut()) {
                *noise = self.noise_scale * stream.standard_normal();
            }
        }
        self.step_in_hold = (self.step_in_hold + 1) % self.noise_hold;
        let [n_u, n_v, n_w, n_p] = self.noise;
        self.u.advance(n_u);
        self.v_r.advance(n_v);
        self.w_q.advance(n_w);
        self.p.advance(n_p);
        Ok(gust)
    }
}
