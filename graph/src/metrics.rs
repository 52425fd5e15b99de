//! Tracking and observer figures (docs/model.md §16), accumulated tick by tick without allocation.

use controller::Command;
use plant::State;
use serde::{Deserialize, Serialize};

/// The tracked quantities, in report order.
pub const TRACKED: [&str; 7] = ["z", "phi", "theta", "psi", "x", "y", "position"];

/// E_RMS and E_MAX of one error signal (serialised whole, so that a run's figures travel
/// between machines exactly: `kestrel sweep --shard`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ErrorStats {
    sum_of_squares: f64,
    max_abs: f64,
    count: u64,
}

impl ErrorStats {
    pub fn record(&mut self, error: f64) {
        self.sum_of_squares += error * error;
        self.max_abs = self.max_abs.max(error.abs());
        self.count += 1;
    }

    pub fn rms(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum_of_squares / self.count as f64).sqrt()
        }
    }

    pub fn max(&self) -> f64 {
        self.max_abs
    }
}

/// Tracking errors e = reference - truth (never the measured state) of every tracked channel,
/// and rotor saturation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackingMetrics {
    pub channels: [ErrorStats; 7],
    pub saturated_ticks: u64,
    pub ticks: u64,
}

/// The tracking errors at one tick, in [`TRACKED`] order.
pub fn tracking_errors(truth: &State, command: &Command) -> [f64; 7] {
    let [x_ref, y_ref, z_ref] = command.position_reference;
    let ex = x_ref - truth.position.x;
    let ey = y_ref - truth.position.y;
    let ez = z_ref - truth.position.z;
    [
        ez,
        command.attitude_reference[0] - truth.attitude.x,
        command.attitude_reference[1] - truth.attitude.y,
        command.yaw_reference - truth.attitude.z,
        ex,
        ey,
        (ex * ex + ey * ey + ez * ez).sqrt(),
    ]
}

impl TrackingMetrics {
    pub fn record(&mut self, truth: &State, command: &Command) {
        self.record_errors(&tracking_errors(truth, command), command.saturated);
    }

    /// [`TrackingMetrics::record`] with the tick's [`tracking_errors`] already computed.
    pub fn record_errors(&mut self, errors: &[f64; 7], saturated: bool) {
        for (stats, error) in self.channels.iter_mut().zip(errors) {
            stats.record(*error);
        }
        self.saturated_ticks += u64::from(saturated);
        self.ticks += 1;
    }

    pub fn rms(&self) -> [f64; 7] {
        self.channels.map(|c| c.rms())
    }

    pub fn max(&self) -> [f64; 7] {
        self.channels.map(|c| c.max())
    }

    /// Fraction of ticks at which the mixer asked for a thrust outside [0, T_max].
    pub fn saturation(&self) -> f64 {
        if self.ticks == 0 {
            0.0
        } else {
            self.saturated_ticks as f64 / self.ticks as f64
        }
    }
}

/// RMS of (estimate - actual) and the Pearson correlation of estimate with actual.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EstimateStats {
    n: f64,
    sum_estimate: f64,
    sum_actual: f64,
    sum_estimate2: f64,
    sum_actual2: f64,
    sum_product: f64,
    sum_difference2: f64,
}

impl EstimateStats {
    pub fn record(&mut self, estimate: f64, actual: f64) {
        self.n += 1.0;
        self.sum_estimate += estimate;
        self.sum_actual += actual;
        self.sum_estimate2 += estimate * estimate;
        self.sum_actual2 += actual * actual;
        self.sum_product += estimate * actual;
        self.sum_difference2 += (estimate - actual) * (estimate - actual);
    }

    pub fn rms_error(&self) -> f64 {
        if self.n == 0.0 {
            0.0
        } else {
            (self.sum_difference2 / self.n).sqrt()
        }
    }

    /// NaN when either signal is constant (no correlation is defined).
    pub fn correlation(&self) -> f64 {
        let n = self.n;
        let cov = self.sum_product / n - (self.sum_estimate / n) * (self.sum_actual / n);
        let var_e = self.sum_estimate2 / n - (self.sum_estimate / n).powi(2);
        let var_a = self.sum_actual2 / n - (self.sum_actual / n).powi(2);
        if var_e <= 0.0 || var_a <= 0.0 {
            f64::NAN
        } else {
            cov / (var_e * var_a).sqrt()
        }
    }
}

/// One figure per tracked channel ([`TRACKED`]), by name.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackedErrors {
    /// Altitude, m.
    pub z: f64,
    /// Roll, rad.
    pub phi: f64,
    /// Pitch, rad.
    pub theta: f64,
    /// Yaw, rad.
    pub psi: f64,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// 3-D position, m.
    pub position: f64,
}

impl TrackedErrors {
    /// The figures in [`TRACKED`] order.
    pub fn from_array(v: [f64; 7]) -> Self {
        let [z, phi, theta, psi, x, y, position] = v;
        Self { z, phi, theta, psi, x, y, position }
    }

    /// The figures in [`TRACKED`] order.
    pub fn to_array(&self) -> [f64; 7] {
        [self.z, self.phi, self.theta, self.psi, self.x, self.y, self.position]
    }
}
