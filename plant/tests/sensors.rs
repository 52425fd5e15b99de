//! Sensor noise (docs/model.md §7): Gauss-Markov position and velocity errors, white attitude and rate
//! errors. Tolerances are 4 standard deviations of each estimator for the sample size used.

use nalgebra::Vector3;
use plant::{Plant, PlantConfig, SensorNoise, SensorNoiseParams, State, VehicleParams, WindParams};

/// The errors of `samples` consecutive measurements of a vehicle at rest at the origin, as 12
/// channels in `State::to_array` order.
fn errors(params: &SensorNoiseParams, dt: f64, seed: u64, samples: usize) -> Vec<[f64; 12]> {
    let mut sensors = SensorNoise::new(params, dt, seed);
    let truth = State::default();
    (0..samples).map(|_| sensors.measure(&truth).to_array()).collect()
}

/// Sample variance about the known zero mean, and lag-1 autocorrelation, of channel `c`.
fn statistics(series: &[[f64; 12]], c: usize) -> (f64, f64) {
    let power: f64 = series.iter().map(|e| e[c] * e[c]).sum();
    let lagged: f64 = series.windows(2).map(|w| w[0][c] * w[1][c]).sum();
    (power / series.len() as f64, lagged / power)
}

/// docs/model.md §7 "n_{k+1} = a n_k + sigma sqrt(1 - a^2) w_k, a = exp(-dt / tau)": each position and
/// velocity channel has standard deviation sigma and lag-1 correlation a. For an AR(1) series of
/// N samples, Var(s^2) = (2 sigma^4 / N)(1 + a^2)/(1 - a^2) and Var(r_1) = (1 - a^2)/N.
/// Numbers: dt = 10 ms, tau = 0.5 s (a = 0.980), N = 10^6: s within 2 % of sigma, r_1 within
/// 8e-4 of a (a correlation time off by 5 % would move a by 1e-3).
#[test]
fn gauss_markov_errors_have_the_configured_std_and_correlation() {
    let params = SensorNoiseParams::scenario3();
    let dt = 0.01;
    let a = (-dt / params.correlation_time).exp();
    let n = 1_000_000;
    let series = errors(&params, dt, 9, n);
    let relative_std_of_s = ((2.0 / n as f64) * (1.0 + a * a) / (1.0 - a * a)).sqrt() / 2.0;
    let std_of_r1 = ((1.0 - a * a) / n as f64).sqrt();
    for (c, sigma) in
        [(0, params.position), (1, params.position), (2, params.position), (3, params.velocity), (4, params.velocity), (5, params.velocity)]
    {
        let (variance, r1) = statistics(&series, c);
        let s = variance.sqrt();
        assert!((s / sigma - 1.0).abs() <= 4.0 * relative_std_of_s, "channel {}: s = {s}, sigma = {sigma}", State::COLUMNS[c]);
        assert!((r1 - a).abs() <= 4.0 * std_of_r1, "channel {}: r1 = {r1}, a = {a}", State::COLUMNS[c]);
    }
}

/// docs/model.md §7 "n_0 drawn from N(0, sigma^2)": the Gauss-Markov process starts stationary, so across
/// 4000 seeds the first error of each position channel has standard deviation sigma (4 estimator
/// standard deviations, sqrt(1 / (2 N)) = 1.1 % relative, allowed). Starting at n_0 = 0 instead
/// would give 0, and starting from the innovation alone sigma sqrt(1 - a^2).
#[test]
fn gauss_markov_errors_start_stationary() {
    let params = SensorNoiseParams { position: 0.1, ..SensorNoiseParams::default() };
    let seeds = 4000;
    let mut power = [0.0; 3];
    for seed in 0..seeds {
        let first = errors(&params, 0.001, seed, 1)[0];
        for c in 0..3 {
            power[c] += first[c] * first[c];
        }
    }
    for (c, p) in power.iter().enumerate() {
        let s = (p / seeds as f64).sqrt();
        assert!((s / 0.1 - 1.0).abs() <= 4.0 * (0.5 / seeds as f64).sqrt(), "channel {c}: s = {s}");
    }
}

/// docs/model.md §7 "Attitude and rate errors are white": each of the six channels has the configured
/// standard deviation (N = 10^6: relative std of s is sqrt(1 / (2N)) = 0.07 %) and no lag-1
/// correlation (std 1/sqrt(N) = 0.001).
#[test]
fn attitude_and_rate_errors_are_white_with_the_configured_std() {
    let params = SensorNoiseParams::scenario3();
    let n = 1_000_000;
    let series = errors(&params, 0.001, 4, n);
    for (c, sigma) in
        [(6, params.attitude), (7, params.attitude), (8, params.attitude), (9, params.rate), (10, params.rate), (11, params.rate)]
    {
        let (variance, r1) = statistics(&series, c);
        let s = variance.sqrt();
        assert!((s / sigma - 1.0).abs() <= 4.0 * (0.5 / n as f64).sqrt(), "channel {}: s = {s}, sigma = {sigma}", State::COLUMNS[c]);
        assert!(r1.abs() <= 4.0 / (n as f64).sqrt(), "channel {}: r1 = {r1}", State::COLUMNS[c]);
    }
}

/// docs/model.md §7 through the plant at its 1 kHz step: the measured state is the true state plus the
/// noise, with the position errors' lag-1 correlation exp(-1 ms / 0.5 s) and std sigma_pos, and
/// the default sensors are perfect (measured == truth).
#[test]
fn plant_publishes_truth_plus_noise() {
    let vehicle = VehicleParams::default();
    let config = PlantConfig { ground_effect: plant::GroundEffectMode::Off, ..PlantConfig::default() };
    let still = WindParams { w20: 0.0, ..WindParams::default() };
    let start = State::at_rest(Vector3::new(0.0, 0.0, 2.0), 0.0);
    let hover = [vehicle.mass * vehicle.gravity / 4.0; 4];
    let mut noisy = Plant::new(vehicle, config, &still, &SensorNoiseParams::scenario3(), start, hover, 2).expect("valid");
    let mut perfect = Plant::new(vehicle, config, &still, &SensorNoiseParams::default(), start, hover, 2).expect("valid");
    let n = 400_000;
    let mut series = Vec::with_capacity(n);
    for _ in 0..n {
        let sample = noisy.sample().expect("valid");
        let reference = perfect.sample().expect("valid");
        assert_eq!(reference.measured, reference.truth);
        let mut error = [0.0; 12];
        for (e, (m, t)) in error.iter_mut().zip(sample.measured.to_array().iter().zip(sample.truth.to_array())) {
            *e = m - t;
        }
        series.push(error);
        noisy.apply(&hover);
        perfect.apply(&hover);
    }
    let a = (-config.dt / SensorNoiseParams::scenario3().correlation_time).exp();
    let sigma = SensorNoiseParams::scenario3().position;
    for c in 0..3 {
        let (variance, r1) = statistics(&series, c);
        let relative_std_of_s = ((2.0 / n as f64) * (1.0 + a * a) / (1.0 - a * a)).sqrt() / 2.0;
        assert!((variance.sqrt() / sigma - 1.0).abs() <= 4.0 * relative_std_of_s, "channel {c}: s = {}", variance.sqrt());
        assert!((r1 - a).abs() <= 4.0 * ((1.0 - a * a) / n as f64).sqrt(), "channel {c}: r1 = {r1}, a = {a}");
    }
}
