//! Dryden turbulence (docs/model.md §6): the simulated gusts have the variances and the spectra of
//! the continuous MIL-F-8785C filters, and the scales follow W20 and the altitude.
//!
//! Everything the tests compare against is recomputed here from the formulas of docs/model.md §6
//! (scales and transfer functions), independently of `plant::dryden`.

use std::f64::consts::PI;

use plant::dryden::{DrydenTurbulence, TurbulenceScales, MAXIMUM_ALTITUDE};
use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

const FEET: f64 = 0.3048;
/// b = 2 l, the default span (docs/model.md §2).
const SPAN: f64 = 0.45;
const CHANNELS: [&str; 6] = ["u", "v", "w", "p", "q", "r"];

/// The docs/model.md §6 scales and the continuous shaping filters, recomputed from the formulas.
#[derive(Debug, Clone, Copy)]
struct Model {
    sigma_u: f64,
    sigma_v: f64,
    sigma_w: f64,
    length_u: f64,
    length_v: f64,
    length_w: f64,
    airspeed: f64,
    span: f64,
}

impl Model {
    fn new(w20: f64, z: f64, span: f64) -> Self {
        let h = z.max(0.5);
        let h_ft = h / FEET;
        let k = 0.177 + 0.000823 * h_ft;
        let sigma_w = 0.1 * w20;
        let sigma_horizontal = sigma_w / k.powf(0.4);
        let length_horizontal = h_ft / k.powf(1.2) * FEET;
        Self {
            sigma_u: sigma_horizontal,
            sigma_v: sigma_horizontal,
            sigma_w,
            length_u: length_horizontal,
            length_v: length_horizontal,
            length_w: h,
            airspeed: w20.max(1.0),
            span,
        }
    }

    /// |H(j omega)|^2 of the second-order (v, w) form with scale sigma and length L.
    fn second_order(&self, sigma: f64, length: f64, omega: f64) -> f64 {
        let a = length / self.airspeed * omega;
        sigma * sigma * length / (PI * self.airspeed) * (1.0 + 3.0 * a * a) / (1.0 + a * a).powi(2)
    }

    /// |H_c(j omega)|^2 of docs/model.md §6 for channel `c` (0..6 = u, v, w, p, q, r).
    fn gain_squared(&self, channel: usize, omega: f64) -> f64 {
        let v = self.airspeed;
        let b = self.span;
        match channel {
            0 => {
                let a = self.length_u / v * omega;
                self.sigma_u.powi(2) * 2.0 * self.length_u / (PI * v) / (1.0 + a * a)
            }
            1 => self.second_order(self.sigma_v, self.length_v, omega),
            2 => self.second_order(self.sigma_w, self.length_w, omega),
            3 => {
                let a = 4.0 * b / (PI * v) * omega;
                self.sigma_w.powi(2) * (0.8 / v) * (PI / (4.0 * b)).powf(1.0 / 3.0) / (self.length_w.powf(2.0 / 3.0) * (1.0 + a * a))
            }
            4 => {
                let a = 4.0 * b / (PI * v) * omega;
                (omega / v).powi(2) / (1.0 + a * a) * self.second_order(self.sigma_w, self.length_w, omega)
            }
            5 => {
                let a = 3.0 * b / (PI * v) * omega;
                (omega / v).powi(2) / (1.0 + a * a) * self.second_order(self.sigma_v, self.length_v, omega)
            }
            _ => unreachable!("six channels"),
        }
    }

    /// Two-sided spectrum in the docs/model.md §6 convention: white noise of power pi through H,
    /// S(omega) = pi |H(j omega)|^2, variance = (1/2pi) * integral over all omega of S.
    fn spectrum(&self, channel: usize, omega: f64) -> f64 {
        PI * self.gain_squared(channel, omega)
    }

    /// One-sided PSD in Hz, G(f) = 2 pi |H(j 2 pi f)|^2 (its integral over f >= 0 is the variance).
    fn one_sided_psd(&self, channel: usize, f: f64) -> f64 {
        2.0 * PI * self.gain_squared(channel, 2.0 * PI * f)
    }

    /// sigma^2 = (1/2pi) * integral of S over (-inf, inf), by quadrature.
    fn variance(&self, channel: usize) -> f64 {
        integrate_positive_axis(|w| self.spectrum(channel, w)) / PI
    }

    /// Var(s^2) of the sample variance about the known (zero) mean over a record of T seconds:
    /// (2/T) (1/2pi) * integral of S^2 over (-inf, inf) (Parseval on the autocovariance of x^2,
    /// which is 2 R(tau)^2 for a Gaussian process).
    fn variance_of_sample_variance(&self, channel: usize, duration: f64) -> f64 {
        2.0 / duration * integrate_positive_axis(|w| self.spectrum(channel, w).powi(2)) / PI
    }

    /// The slowest and the fastest time constants of the six filters, s.
    fn time_constants(&self) -> (f64, f64) {
        let v = self.airspeed;
        let all = [self.length_u / v, self.length_v / v, self.length_w / v, 4.0 * self.span / (PI * v), 3.0 * self.span / (PI * v)];
        (all.iter().cloned().fold(0.0, f64::max), all.iter().cloned().fold(f64::INFINITY, f64::min))
    }
}

/// integral over omega in (0, inf) of an even spectrum, by Simpson's rule in ln(omega) from
/// 1e-9 to 1e9 rad/s. Every integrand here is flat or rising at the low end and falls at least as
/// 1/omega^2 at the high end, so the truncated tails are below 1e-8 of the total.
fn integrate_positive_axis(f: impl Fn(f64) -> f64) -> f64 {
    let (lo, hi) = ((1e-9f64).ln(), (1e9f64).ln());
    let n = 18 * 400;
    let h = (hi - lo) / n as f64;
    let mut sum = 0.0;
    for i in 0..=n {
        let x = lo + i as f64 * h;
        let w = x.exp();
        let weight = if i == 0 || i == n {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        sum += weight * f(w) * w;
    }
    sum * h / 3.0
}

fn gust_array(turbulence: &mut DrydenTurbulence, z: f64) -> [f64; 6] {
    turbulence.step(z).expect("altitude inside the low-altitude model").to_array()
}

/// The reference the statistical tests below rely on (not the plant): the quadrature of
/// pi |H|^2 recovers sigma_u^2, sigma_v^2 and sigma_w^2, the closed forms of docs/model.md §6 ("this
/// scaling makes the output variance equal sigma^2", docs/model.md §6). q and r have no closed form.
#[test]
fn reference_quadrature_recovers_the_closed_form_variances() {
    for &(w20, z) in &[(10.0, 2.0), (20.0, 0.3), (5.0, 40.0)] {
        let model = Model::new(w20, z, SPAN);
        for (channel, sigma) in [(0, model.sigma_u), (1, model.sigma_v), (2, model.sigma_w)] {
            let relative = model.variance(channel).sqrt() / sigma - 1.0;
            assert!(relative.abs() < 1e-7, "W20 {w20}, z {z}, channel {}: {relative:e}", CHANNELS[channel]);
        }
    }
}

/// docs/model.md §6: over long seeded runs the sample standard deviation s of every channel is
/// sigma, the model's (from the quadrature of pi |H|^2), within 4 standard deviations of the
/// estimator itself. For a Gaussian process observed for T seconds the variance of s^2 (about the
/// known zero mean) is (2/T)(1/2pi) * integral of S(omega)^2, so std(s) = sqrt(Var(s^2)) / (2 sigma).
/// The allowance for the exact zero-order-hold discretisation is (dt / tau_min)^2 of sigma: the
/// discrete Lyapunov equation matches the continuous one through second order in dt, so the
/// stationary variance differs from sigma^2 by O((dt / tau)^2).
///
/// Numbers: T = 2400 s per run after a warm-up of 20 slowest time constants (the filters start at
/// rest), dt = 1 ms, 3 seeds at each of (W20, h) = (10 m/s, 2 m) and (20 m/s, 5 m). For u at
/// 10 m/s, 2 m the estimator's relative std is about sqrt(L_u / (2 V T)) = 1.8 %, so the bound is
/// about 7 %; the fast channels (w, p, q, r) are far tighter.
#[test]
fn sample_standard_deviations_match_the_model() {
    let dt = 0.001;
    let duration = 2400.0;
    for &(w20, z) in &[(10.0, 2.0), (20.0, 5.0)] {
        let model = Model::new(w20, z, SPAN);
        let (slowest, fastest) = model.time_constants();
        let warm_up = (20.0 * slowest / dt).ceil() as usize;
        let steps = (duration / dt) as usize;
        for seed in 1..=3u64 {
            let mut turbulence = DrydenTurbulence::new(w20, SPAN, dt, 1, z, seed).expect("valid altitude");
            for _ in 0..warm_up {
                gust_array(&mut turbulence, z);
            }
            let mut sum_squares = [0.0f64; 6];
            for _ in 0..steps {
                let g = gust_array(&mut turbulence, z);
                for (acc, x) in sum_squares.iter_mut().zip(g) {
                    *acc += x * x;
                }
            }
            for channel in 0..6 {
                let sigma = model.variance(channel).sqrt();
                let s = (sum_squares[channel] / steps as f64).sqrt();
                let estimator_std = model.variance_of_sample_variance(channel, duration).sqrt() / (2.0 * sigma);
                let allowance = 4.0 * estimator_std + (dt / fastest).powi(2) * sigma;
                assert!(
                    (s - sigma).abs() <= allowance,
                    "W20 {w20}, z {z}, seed {seed}, {}: s = {s}, sigma = {sigma}, allowed {allowance}",
                    CHANNELS[channel]
                );
            }
        }
    }
}

/// Welch estimate (Hann window, 50 % overlap, one-sided) of six channels at once, streamed so
/// that only one segment per channel is held.
struct Welch {
    segment: usize,
    buffers: Vec<Vec<f64>>,
    filled: usize,
    sums: Vec<Vec<f64>>,
    segments: usize,
    window: Vec<f64>,
    window_power: f64,
    fft: std::sync::Arc<dyn rustfft::Fft<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl Welch {
    fn new(channels: usize, segment: usize) -> Self {
        let window: Vec<f64> = (0..segment).map(|n| 0.5 - 0.5 * (2.0 * PI * n as f64 / segment as f64).cos()).collect();
        let window_power = window.iter().map(|w| w * w).sum();
        Self {
            segment,
            buffers: vec![vec![0.0; segment]; channels],
            filled: 0,
            sums: vec![vec![0.0; segment / 2 + 1]; channels],
            segments: 0,
            window,
            window_power,
            fft: FftPlanner::new().plan_fft_forward(segment),
            scratch: vec![Complex::default(); segment],
        }
    }

    fn push(&mut self, values: &[f64]) {
        for (buffer, &v) in self.buffers.iter_mut().zip(values) {
            buffer[self.filled] = v;
        }
        self.filled += 1;
        if self.filled == self.segment {
            for c in 0..self.buffers.len() {
                for ((out, &x), &w) in self.scratch.iter_mut().zip(&self.buffers[c]).zip(&self.window) {
                    *out = Complex::new(x * w, 0.0);
                }
                self.fft.process(&mut self.scratch);
                for (acc, x) in self.sums[c].iter_mut().zip(&self.scratch) {
                    *acc += x.norm_sqr();
                }
                self.buffers[c].copy_within(self.segment / 2.., 0);
            }
            self.segments += 1;
            self.filled = self.segment / 2;
        }
    }

    /// One-sided PSD of channel `c` at bin k (f = k fs / segment), units^2 / Hz.
    fn psd(&self, c: usize, k: usize, dt: f64) -> f64 {
        let edge = k == 0 || k == self.segment / 2;
        let one_sided = if edge { 1.0 } else { 2.0 };
        one_sided * self.sums[c][k] * dt / (self.window_power * self.segments as f64)
    }
}

/// docs/model.md §6 "discretise exactly ... so that the output spectrum matches the continuous one": the
/// Welch PSD of each of the six channels, averaged in octave bands from 0.1 Hz to 51.2 Hz, is the
/// continuous one-sided G(f) = 2 pi |H(j 2 pi f)|^2 (averaged over the same bins) within 1 dB.
///
/// Numbers: W20 = 10 m/s, h = 2 m, dt = 1 ms (Nyquist 500 Hz, ten times the top band), segments
/// of 2^17 samples (131 s, bin width 7.6 mHz), 8192 s of data after a 60 s warm-up, so 124 Hann
/// segments at 50 % overlap. The lowest band [0.1, 0.2) Hz holds 13 bins, so the estimator's
/// relative spread there is about 1/sqrt(13 * 124) = 2.5 % (0.11 dB; Hann's correlated bins and
/// overlapping segments raise it by at most ~1.3x); every higher band has more bins. 1 dB is
/// thus about 7 spreads at the worst band. The zero-order hold costs at most sinc^2(pi f dt),
/// 0.04 dB at 51 Hz.
#[test]
fn welch_spectra_match_the_continuous_filters() {
    let (w20, z, dt) = (10.0, 2.0, 0.001);
    let segment = 1usize << 17;
    let warm_up = (60.0 / dt) as usize;
    let steps = (8192.0 / dt) as usize;
    let model = Model::new(w20, z, SPAN);
    let mut turbulence = DrydenTurbulence::new(w20, SPAN, dt, 1, z, 7).expect("valid altitude");
    for _ in 0..warm_up {
        gust_array(&mut turbulence, z);
    }
    let mut welch = Welch::new(6, segment);
    for _ in 0..steps {
        welch.push(&gust_array(&mut turbulence, z));
    }
    let bin_width = 1.0 / (segment as f64 * dt);
    let mut band_low = 0.1;
    // Nine octaves: [0.1, 0.2), [0.2, 0.4), ..., [25.6, 51.2) Hz.
    while band_low * 2.0 <= 52.0 {
        let band_high = band_low * 2.0;
        let bins: Vec<usize> = ((band_low / bin_width).ceil() as usize..).take_while(|&k| (k as f64) * bin_width < band_high).collect();
        for (c, name) in CHANNELS.iter().enumerate() {
            let measured: f64 = bins.iter().map(|&k| welch.psd(c, k, dt)).sum::<f64>() / bins.len() as f64;
            let expected: f64 = bins.iter().map(|&k| model.one_sided_psd(c, k as f64 * bin_width)).sum::<f64>() / bins.len() as f64;
            let error_db = 10.0 * (measured / expected).log10();
            assert!(
                error_db.abs() < 1.0,
                "{name} in [{band_low}, {band_high}) Hz ({} bins): Welch {measured:e}, model {expected:e}, {error_db:+.3} dB",
                bins.len()
            );
        }
        band_low = band_high;
    }
}

/// docs/model.md §6 scales, recomputed independently over a grid of W20 and altitudes: sigmas are linear
/// in W20 (sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / k^0.4), the lengths follow the
/// altitude (L_w = h_w, L_u = L_v = h_ft / k^1.2 ft), h_w = max(z, 0.5 m), V = max(W20, 1 m/s),
/// and altitudes at or above 1000 ft are refused.
#[test]
fn scales_follow_w20_and_altitude() {
    for &w20 in &[0.0, 0.5, 3.0, 10.0, 20.0, 80.0] {
        for &z in &[-1.0, 0.0, 0.2, 0.5, 1.0, 2.0, 7.5, 50.0, 300.0] {
            let scales = TurbulenceScales::new(w20, z).expect("below 1000 ft");
            let model = Model::new(w20, z, SPAN);
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-300);
            assert!(close(scales.sigma_u, model.sigma_u), "sigma_u at W20 {w20}, z {z}");
            assert!(close(scales.sigma_v, model.sigma_v), "sigma_v at W20 {w20}, z {z}");
            assert!(close(scales.sigma_w, model.sigma_w), "sigma_w at W20 {w20}, z {z}");
            assert!(close(scales.length_u, model.length_u), "L_u at W20 {w20}, z {z}");
            assert!(close(scales.length_v, model.length_v), "L_v at W20 {w20}, z {z}");
            assert!(close(scales.length_w, model.length_w), "L_w at W20 {w20}, z {z}");
            assert_eq!(scales.altitude, z.max(0.5));
            assert_eq!(scales.airspeed, w20.max(1.0));
            let doubled = TurbulenceScales::new(2.0 * w20, z).expect("below 1000 ft");
            assert!(close(doubled.sigma_u, 2.0 * scales.sigma_u) && close(doubled.sigma_w, 2.0 * scales.sigma_w));
            assert_eq!(doubled.length_u, scales.length_u, "lengths do not depend on W20");
        }
    }
    assert!(TurbulenceScales::new(10.0, MAXIMUM_ALTITUDE).is_err());
    assert!(TurbulenceScales::new(10.0, 1000.0).is_err());
    assert!(TurbulenceScales::new(10.0, f64::NAN).is_err());
    assert!(TurbulenceScales::new(10.0, MAXIMUM_ALTITUDE - 0.01).is_ok());
}

/// docs/model.md §6 "the filters' coefficients follow the current altitude" (recomputed when it has moved
/// by more than 1 cm): the running turbulence adopts the scales of the altitude it is stepped at.
#[test]
fn running_turbulence_follows_the_altitude() {
    let mut turbulence = DrydenTurbulence::new(10.0, SPAN, 0.001, 1, 2.0, 3).expect("valid altitude");
    assert_eq!(turbulence.scales().altitude, 2.0);
    turbulence.step(2.005).expect("valid altitude");
    assert_eq!(turbulence.scales().altitude, 2.0, "within 1 cm the coefficients are kept");
    turbulence.step(40.0).expect("valid altitude");
    let expected = Model::new(10.0, 40.0, SPAN);
    assert_eq!(turbulence.scales().altitude, 40.0);
    assert!((turbulence.scales().length_u / expected.length_u - 1.0).abs() < 1e-12);
    assert!((turbulence.scales().sigma_u / expected.sigma_u - 1.0).abs() < 1e-12);
    turbulence.step(0.1).expect("below 0.5 m the filters hold h_w = 0.5 m");
    assert_eq!(turbulence.scales().altitude, 0.5);
    assert!(turbulence.step(MAXIMUM_ALTITUDE + 1.0).is_err(), "above 1000 ft the low-altitude model refuses");
}

/// docs/model.md §6: with V fixed (V = max(W20, 1 m/s) is pinned at 1 m/s for W20 <= 1 m/s) every filter
/// is linear in its gain, which is proportional to W20; so with the same seed, doubling W20
/// doubles every output sample of all six channels (to rounding).
#[test]
fn same_seed_doubled_w20_doubles_every_output() {
    let (dt, z) = (0.001, 3.0);
    let mut single = DrydenTurbulence::new(0.4, SPAN, dt, 1, z, 11).expect("valid altitude");
    let mut double = DrydenTurbulence::new(0.8, SPAN, dt, 1, z, 11).expect("valid altitude");
    let mut largest = [0.0f64; 6];
    let mut worst = [0.0f64; 6];
    for _ in 0..200_000 {
        let a = gust_array(&mut single, z);
        let b = gust_array(&mut double, z);
        for c in 0..6 {
            largest[c] = largest[c].max(a[c].abs());
            worst[c] = worst[c].max((b[c] - 2.0 * a[c]).abs());
        }
    }
    for c in 0..6 {
        assert!(largest[c] > 0.0, "{} is not identically zero", CHANNELS[c]);
        assert!(worst[c] <= 1e-12 * largest[c], "{}: deviation {:e} of {:e}", CHANNELS[c], worst[c], largest[c]);
    }
}

/// docs/model.md §6 with V = W20 (the usual case): doubling W20 from 10 to 20 m/s doubles the standard
/// deviations of u, v, w and p, whose variances do not depend on V (sigma^2 is set by sigma_u,
/// sigma_v, sigma_w and, for p, V cancels), measured on the simulation with the same seed.
/// Tolerance: 4 estimator standard deviations of each run, as in the test above, combined.
#[test]
fn simulated_std_scales_with_w20() {
    let (dt, z, duration) = (0.001, 2.0, 1200.0);
    let steps = (duration / dt) as usize;
    let rms = |w20: f64| {
        let model = Model::new(w20, z, SPAN);
        let warm_up = (20.0 * model.time_constants().0 / dt).ceil() as usize;
        let mut turbulence = DrydenTurbulence::new(w20, SPAN, dt, 1, z, 5).expect("valid altitude");
        for _ in 0..warm_up {
            gust_array(&mut turbulence, z);
        }
        let mut sums = [0.0f64; 4];
        for _ in 0..steps {
            let g = gust_array(&mut turbulence, z);
            for c in 0..4 {
                sums[c] += g[c] * g[c];
            }
        }
        sums.map(|s| (s / steps as f64).sqrt())
    };
    let (slow, fast) = (rms(10.0), rms(20.0));
    for c in 0..4 {
        let model_slow = Model::new(10.0, z, SPAN);
        let model_fast = Model::new(20.0, z, SPAN);
        let relative_std = |m: &Model| {
            let sigma = m.variance(c).sqrt();
            m.variance_of_sample_variance(c, duration).sqrt() / (2.0 * sigma * sigma)
        };
        let combined = (relative_std(&model_slow).powi(2) + relative_std(&model_fast).powi(2)).sqrt();
        let ratio = fast[c] / slow[c];
        assert!((ratio - 2.0).abs() <= 2.0 * 4.0 * combined, "{}: ratio {ratio}, allowed {}", CHANNELS[c], 8.0 * combined);
    }
}
