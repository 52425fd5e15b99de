//! Properties of the nonlinear disturbance observer of docs/model.md §9, measured on the running
//! plant: a known disturbance is injected with `Plant::sample_with_disturbance` (wind off,
//! ground effect off, sensors perfect, 100 m up so that the ground is never reached) and the
//! observer's estimate is compared with it tick by tick.
//!
//! The disturbance the observer can have seen at tick k is the one the plant held over
//! [t_{k-1}, t_k] (zero-order hold, docs/model.md §4): d(t_{k-1}). That staircase is the smooth d(t)
//! delayed by dt/2 plus a zero-mean sawtooth of amplitude |d'| dt/2 at the tick rate, far above
//! the observer's bandwidth; the observer follows the smooth part, so d_hat_k is compared with
//! d(t_k - dt/2). (Against d(t_{k-1}) a harmonic leaves a floor of |d'| dt/2, 1e-3 m/s^2 here,
//! which would hide the transient after a few ticks.) For a constant d both are the same.

use nalgebra::Vector3;
use observer::{DisturbanceObserver, ObserverConfig, ObserverMode};
use plant::{mix, Disturbance, GroundEffectMode, Plant, PlantConfig, SensorNoiseParams, State, VehicleParams, WindParams, Wrench};
use vehicle::NominalModel;

const DT: f64 = 0.001;
const ALTITUDE: f64 = 100.0;

/// Which channel a test disturbs: index into the observer's (z, phi, theta, psi).
#[derive(Clone, Copy, Debug)]
enum Channel {
    Z = 0,
    Phi = 1,
}

/// What drives the rotors while the observer watches.
#[derive(Clone, Copy, Debug)]
enum Drive {
    /// Hover thrust on every rotor, no feedback: the velocity of the disturbed channel drifts.
    OpenLoop,
    /// A PD hold (acceleration -6 (y - y_0) - 5 v on every controlled channel, y_0 the start)
    /// from the measured state, without the observer: under a constant disturbance the state
    /// settles and every velocity goes to zero.
    Damped,
}

/// The disturbance acceleration `value` on `channel` alone.
fn disturbance(channel: Channel, value: f64) -> Disturbance {
    match channel {
        Channel::Z => Disturbance { translational: Vector3::new(0.0, 0.0, value), angular: Vector3::zeros() },
        Channel::Phi => Disturbance { translational: Vector3::zeros(), angular: Vector3::new(value, 0.0, 0.0) },
    }
}

/// One trace: tick times, the estimate on the disturbed channel, the disturbance it should
/// match (d(t_k - dt/2), see the module comment), and the estimate at the first update.
struct Trace {
    time: Vec<f64>,
    estimate: Vec<f64>,
    actual: Vec<f64>,
    first_estimate: [f64; 4],
}

impl Trace {
    fn error(&self) -> Vec<f64> {
        self.estimate.iter().zip(&self.actual).map(|(e, d)| e - d).collect()
    }
}

/// Run `ticks` ticks of plant and observer with the disturbance d(t) on `channel`.
fn run(config: &ObserverConfig, channel: Channel, drive: Drive, ticks: usize, d: impl Fn(f64) -> f64) -> Trace {
    let vehicle = VehicleParams::default();
    let plant_config = PlantConfig { dt: DT, substeps: 1, ground_effect: GroundEffectMode::Off };
    let still_air = WindParams { w20: 0.0, ..WindParams::default() };
    let hover = vehicle.hover_thrust(1.0);
    let mut plant = Plant::new(
        vehicle,
        plant_config,
        &still_air,
        &SensorNoiseParams::default(),
        State::at_rest(Vector3::new(0.0, 0.0, ALTITUDE), 0.0),
        [hover; 4],
        7,
    )
    .expect("wind off at 100 m");
    let model = NominalModel { params: vehicle, ground_effect: GroundEffectMode::Off };
    let mut observer = DisturbanceObserver::new(config, model, DT);
    let mut trace = Trace { time: Vec::new(), estimate: Vec::new(), actual: Vec::new(), first_estimate: [f64::NAN; 4] };
    for k in 0..ticks {
        let t = k as f64 * DT;
        let sample = plant.sample_with_disturbance(disturbance(channel, d(t))).expect("wind off");
        let estimate = observer.update(&sample.measured, &sample.applied_thrusts);
        if k == 0 {
            trace.first_estimate = estimate;
        } else {
            trace.time.push(t);
            trace.estimate.push(estimate[channel as usize]);
            trace.actual.push(d(t - 0.5 * DT));
        }
        let thrusts = match drive {
            Drive::OpenLoop => [hover; 4],
            Drive::Damped => {
                let m = &sample.measured;
                let tilt = m.attitude.x.cos() * m.attitude.y.cos();
                let hold = |y: f64, v: f64| -6.0 * y - 5.0 * v;
                let wrench = Wrench {
                    thrust: vehicle.mass * (vehicle.gravity + hold(m.position.z - ALTITUDE, m.velocity.z)) / tilt,
                    roll_torque: vehicle.inertia_x * hold(m.attitude.x, m.attitude_rate.x),
                    pitch_torque: vehicle.inertia_y * hold(m.attitude.y, m.attitude_rate.y),
                    yaw_torque: vehicle.inertia_z * hold(m.attitude.z, m.attitude_rate.z),
                };
                mix(&wrench, &vehicle)
            }
        };
        plant.apply(&thrusts);
    }
    trace
}

/// Least-squares fit of y = c1 + c2 t; returns the residual norm relative to |y|.
fn linear_fit_relative_residual(t: &[f64], y: &[f64]) -> f64 {
    let n = t.len() as f64;
    let (st, sy) = (t.iter().sum::<f64>(), y.iter().sum::<f64>());
    let stt = t.iter().map(|t| t * t).sum::<f64>();
    let sty = t.iter().zip(y).map(|(t, y)| t * y).sum::<f64>();
    let c2 = (n * sty - st * sy) / (n * stt - st * st);
    let c1 = (sy - c2 * st) / n;
    let residual = t.iter().zip(y).map(|(t, y)| (y - c1 - c2 * t).powi(2)).sum::<f64>().sqrt();
    residual / y.iter().map(|y| y * y).sum::<f64>().sqrt()
}

/// The decay rate lambda of a double pole, e(t) = (c1 + c2 t) e^{-lambda t}: the lambda that
/// makes e(t) e^{lambda t} closest (relative least-squares residual) to a straight line,
/// searched by golden section on [lo, hi]. The window runs from the first tick to the last
/// tick at which |e| is still above `100 * floor`, where the floor is the largest |e| over the
/// final `tail` of the trace (the transient is gone there: what is left is the discretisation
/// residual).
fn fitted_double_pole_rate(trace: &Trace, tail: f64, lo: f64, hi: f64) -> (f64, f64, usize) {
    let error = trace.error();
    let end_time = *trace.time.last().unwrap();
    let floor = trace.time.iter().zip(&error).filter(|(t, _)| **t >= end_time - tail).map(|(_, e)| e.abs()).fold(0.0, f64::max).max(1e-300);
    let last = error.iter().rposition(|e| e.abs() > 1e2 * floor).expect("a transient above the floor");
    let (t, e) = (&trace.time[..=last], &error[..=last]);
    let cost = |lambda: f64| {
        let y: Vec<f64> = t.iter().zip(e).map(|(t, e)| e * (lambda * t).exp()).collect();
        linear_fit_relative_residual(t, &y)
    };
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (lo, hi);
    while b - a > 1e-6 {
        let c = b - ratio * (b - a);
        let d = a + ratio * (b - a);
        if cost(c) < cost(d) {
            b = d;
        } else {
            a = c;
        }
    }
    let lambda = 0.5 * (a + b);
    (lambda, floor, last + 1)
}

/// docs/model.md §9: with the disturbance inside the observer's model (a harmonic at w0, here
/// d = 2 cos(w0 t) m/s^2 on the z channel, open loop at hover thrust), the estimation error
/// obeys e' = (A - L C) e, whose characteristic polynomial s^2 + l1 s + w0 (w0 + l2) has the
/// double root -eta with the default gains. The error's envelope, fitted as
/// (c1 + c2 t) e^{-lambda t}, decays at lambda within 10% of eta = 30 rad/s.
#[test]
fn harmonic_error_decays_at_eta_on_z() {
    let config = ObserverConfig::default();
    let w0 = config.w0;
    let trace = run(&config, Channel::Z, Drive::Damped, 1500, |t| 2.0 * (w0 * t).cos());
    let (lambda, floor, points) = fitted_double_pole_rate(&trace, 0.5, 5.0, 100.0);
    println!("z channel, eta = 30: fitted rate {lambda:.3} rad/s over {points} ticks, error floor {floor:.2e}");
    assert!((lambda - 30.0).abs() < 3.0, "fitted decay rate {lambda} rad/s, expected eta = 30 within 10%");
}

/// docs/model.md §9: the same on an angular channel (d_phi = 3 cos(w0 t) rad/s^2, open loop: no
/// torque), and the rate follows the configured eta: with eta = 15 the fitted rate is within
/// 10% of 15, with the default 30 within 10% of 30.
#[test]
fn harmonic_error_decays_at_configured_eta_on_roll() {
    for eta in [30.0, 15.0] {
        let config = ObserverConfig { eta: [eta; 4], ..ObserverConfig::default() };
        let w0 = config.w0;
        let trace = run(&config, Channel::Phi, Drive::Damped, 2500, |t| 3.0 * (w0 * t).cos());
        let (lambda, floor, points) = fitted_double_pole_rate(&trace, 0.5, 0.2 * eta, 4.0 * eta);
        println!("phi channel, eta = {eta}: fitted rate {lambda:.3} rad/s over {points} ticks, error floor {floor:.2e}");
        assert!((lambda - eta).abs() < 0.1 * eta, "fitted decay rate {lambda} rad/s, expected eta = {eta} within 10%");
    }
    // The z channel at eta = 15 too, so that each channel is seen at two gains.
    let config = ObserverConfig { eta: [15.0; 4], ..ObserverConfig::default() };
    let trace = run(&config, Channel::Z, Drive::Damped, 2500, |t| 2.0 * t.cos());
    let (lambda, _, _) = fitted_double_pole_rate(&trace, 0.5, 3.0, 60.0);
    println!("z channel, eta = 15: fitted rate {lambda:.3} rad/s");
    assert!((lambda - 15.0).abs() < 1.5, "fitted decay rate {lambda} rad/s, expected eta = 15 within 10%");
}

/// Mean of the estimate over the last second of a trace, divided by the constant disturbance.
fn steady_ratio(trace: &Trace, value: f64) -> f64 {
    let end = *trace.time.last().unwrap();
    let tail: Vec<f64> = trace.time.iter().zip(&trace.estimate).filter(|(t, _)| **t > end - 1.0).map(|(_, e)| *e).collect();
    tail.iter().sum::<f64>() / tail.len() as f64 / value
}

/// docs/model.md §9: a constant disturbance is outside the harmonic model, and the observer's DC gain
/// d_hat/d = -C F^{-1} L = l2 / (w0 + l2) = 899/900 with the default eta = 30, w0 = 1 — not 1.
/// Measured in steady state (the rotors damp the velocities so that the loop settles): the
/// ratio matches 899/900 to 2e-5, which tells it from 1 (1.1e-3 away) by a factor of 50, on the
/// z and the roll channels. In `first-order` mode (constant-disturbance model) the DC gain is 1.
#[test]
fn dc_gain_is_l2_over_w0_plus_l2_and_one_in_first_order_mode() {
    let harmonic = ObserverConfig::default();
    let gains = harmonic.gains(30.0);
    let expected = gains.y / (harmonic.w0 + gains.y);
    assert!((expected - 899.0 / 900.0).abs() < 1e-15);
    let first_order = ObserverConfig { mode: ObserverMode::FirstOrder, ..ObserverConfig::default() };
    for (channel, value) in [(Channel::Z, 0.8), (Channel::Phi, -1.5)] {
        let ratio = steady_ratio(&run(&harmonic, channel, Drive::Damped, 8000, |_| value), value);
        println!("{channel:?}: harmonic DC gain {ratio:.9} (expected {expected:.9})");
        assert!((ratio - expected).abs() < 2e-5, "{channel:?}: DC gain {ratio}, expected {expected}");
        let ratio = steady_ratio(&run(&first_order, channel, Drive::Damped, 8000, |_| value), value);
        println!("{channel:?}: first-order DC gain {ratio:.9}");
        assert!((ratio - 1.0).abs() < 2e-5, "{channel:?}: first-order DC gain {ratio}, expected 1");
    }
}

/// docs/model.md §9: the observer starts from z_o[0] = -L v_0, so its first estimate is exactly zero
/// on every channel, here with a vehicle already moving (vz = 0.7 m/s, phidot = 0.3 rad/s) and
/// a disturbance acting.
#[test]
fn first_estimate_is_zero() {
    let vehicle = VehicleParams::default();
    for mode in [ObserverMode::Harmonic, ObserverMode::FirstOrder] {
        let config = ObserverConfig { mode, ..ObserverConfig::default() };
        let model = NominalModel { params: vehicle, ground_effect: GroundEffectMode::Off };
        let mut observer = DisturbanceObserver::new(&config, model, DT);
        let mut state = State::at_rest(Vector3::new(1.0, 2.0, 3.0), 0.2);
        state.velocity = Vector3::new(0.1, -0.2, 0.7);
        state.attitude_rate = Vector3::new(0.3, -0.1, 0.05);
        let estimate = observer.update(&state, &[3.0, 7.0, 5.0, 9.0]);
        assert_eq!(estimate, [0.0; 4], "{mode:?}");
    }
    // And through the plant, under a harmonic disturbance.
    let trace = run(&ObserverConfig::default(), Channel::Z, Drive::OpenLoop, 2, |t| 2.0 * t.cos());
    assert_eq!(trace.first_estimate, [0.0; 4]);
}

/// docs/model.md §9: the exact discretisation with the step-mean velocity vbar leaks only a
/// second-order fraction of the channel acceleration into d_hat (holding v_k instead would leak
/// about l1 dt / 2 = 3%). Open loop at hover thrust under a constant d_z, the channel
/// acceleration is d itself and grows the velocity without bound; the steady ratio d_hat/d still
/// sits within 1e-3 of the DC gain 899/900, and its offset is the leading-order residual of
/// evaluating the input at vbar, (l1^2 - w0 l2) dt^2 / 12 (= 2.25e-4; derived from
/// z_o' = F z_o + F L v - L (f + b u) with v linear over the step), within 10%.
#[test]
fn step_mean_velocity_leaks_only_second_order() {
    let config = ObserverConfig::default();
    let gains = config.gains(30.0);
    let dc_gain = gains.y / (config.w0 + gains.y);
    let predicted = (gains.x * gains.x - config.w0 * gains.y) * DT * DT / 12.0;
    let ratio = steady_ratio(&run(&config, Channel::Z, Drive::OpenLoop, 4000, |_| 0.8), 0.8);
    let offset = ratio - dc_gain;
    println!("open loop: d_hat/d = {ratio:.9}, offset from 899/900 {offset:.3e}, predicted {predicted:.3e}");
    assert!(offset.abs() < 1e-3, "open-loop leak {offset}");
    assert!((offset - predicted).abs() < 0.1 * predicted, "offset {offset:e}, predicted {predicted:e}");
}
