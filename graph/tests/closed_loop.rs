//! Closed-loop properties of Kestrel: plant, observer and controller run together.
//!
//! - each law's error decays at the rate its nominal poles predict (docs/model.md §12, 6.5), and the
//!   printed sliding surface is unstable (docs/model.md §18.5);
//! - every scenario runs to its end with every law and ends on its reference (docs/model.md §14);
//! - `land` touches down on the pad at the descent rate and stays down (docs/model.md §14);
//! - the method's claim: DSMNDOBC's altitude error is below both baselines' in `s1`, and its
//!   observer tracks the injected disturbance (docs/model.md §16);
//! - runs are deterministic, whatever the number of threads (docs/model.md §6);
//! - a bad configuration is refused with a message naming the key (docs/architecture.md §9).
//!
//! Nothing here asserts the paper's numbers (docs/model.md §16): every bound is a property of the model.

use std::sync::OnceLock;

use controller::{ChannelError, ControlLaw, Controller, Dsmndobc, LawInput, LawKind, Trajectory};
use graph::config::ScenarioConfig;
use graph::inprocess::Loop;
use graph::{run_batch, run_inprocess, Config, ConfigError, Job, RunOutcome, Scoring};
use nalgebra::Vector3;
use plant::{GroundEffectMode, Plant, State, WindParams, Wrench};

// ---------------------------------------------------------------------------------------------
// Error decay rates
// ---------------------------------------------------------------------------------------------

/// The channel a decay test offsets and watches.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Channel {
    Z,
    Phi,
    Theta,
    Psi,
}

impl Channel {
    fn index(self) -> usize {
        self as usize
    }
}

/// The roots (slow, fast) of s^2 + a1 s + a0, both real and negative for the gains used here.
fn roots(a1: f64, a0: f64) -> (f64, f64) {
    let disc = (a1 * a1 - 4.0 * a0).sqrt();
    ((-a1 + disc) / 2.0, (-a1 - disc) / 2.0)
}

/// The nominal error poles (slow, fast) of `law` on `channel` from the configuration's gains
/// (docs/model.md §12: e'' + (k1 + k2 + sigma) e' + k1 k2 e = 0; docs/model.md §13: PD with kd, kp; SMC inside
/// its boundary layer e'' + (k1 + k2 + K/Phi) e' + k1 (k2 + K/Phi) e = 0, poles -k1 and
/// -(k2 + K/Phi)).
fn nominal_poles(config: &Config, law: LawKind, channel: usize) -> (f64, f64) {
    let c = &config.controller;
    match law {
        LawKind::Dsmndobc => {
            let d = &c.dsmndobc;
            roots(d.k1[channel] + d.k2[channel] + d.sigma[channel], d.k1[channel] * d.k2[channel])
        }
        LawKind::Pd => roots(c.pd.kd[channel], c.pd.kp[channel]),
        LawKind::Smc => {
            let s = &c.smc;
            let stiff = s.k2[channel] + s.switching_gain[channel] / s.boundary_layer;
            roots(s.k1[channel] + stiff, s.k1[channel] * stiff)
        }
    }
}

/// DSMNDOBC with the sliding surface as the paper prints it, s = edot - k1 e (docs/model.md
/// §18.5): a law of this test's own, flown by Kestrel's controller like any other. Kestrel's
/// feedback k1 edot + k2 (edot + k1 e) + sigma edot given -e for e is, bit for bit,
/// k1 edot + k2 (edot - k1 e) + sigma edot; nothing else in the law reads e.
struct PrintedSurface(Dsmndobc);

/// The channel error with e negated (the rate and the feed-forward as they are).
fn negated(e: &ChannelError) -> ChannelError {
    ChannelError { error: -e.error, ..*e }
}

impl ControlLaw for PrintedSurface {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        self.0.vertical_feedback(&negated(z))
    }

    fn wrench(&mut self, input: &LawInput) -> Wrench {
        self.0.wrench(&LawInput { errors: input.errors.map(|e| negated(&e)), ..*input })
    }
}

/// A configuration for the decay tests: `s1`'s vehicle and gains, wind off, ground effect off
/// (PD has no ground-effect compensation, which would leave a steady offset of about 1e-4 m at
/// 2 m and bend the tail of the fit).
fn still_config() -> Config {
    let mut config = Config::default();
    config.scenario.wind = Some(0.0);
    config.plant.ground_effect = GroundEffectMode::Off;
    config
}

/// Run `law` from hover at (0, 0, 2) with `offset` added to `channel` (the reference stays at
/// the hover point: `Trajectory::Hold`), for `seconds`; returns (t, e) of the channel's
/// tracking error e = reference - truth at every tick. With `hold_attitude` the outer loop is
/// replaced by a fixed level attitude reference (the controller in attitude mode).
fn offset_response(config: &Config, law: LawKind, channel: Channel, offset: f64, hold_attitude: bool, seconds: f64) -> Vec<(f64, f64)> {
    offset_response_of(config, law, config.controller.law(law), channel, offset, hold_attitude, seconds)
}

/// [`offset_response`] with any control law in the controller, on the parts built for `kind`.
fn offset_response_of<L: ControlLaw>(
    config: &Config,
    kind: LawKind,
    law: L,
    channel: Channel,
    offset: f64,
    hold_attitude: bool,
    seconds: f64,
) -> Vec<(f64, f64)> {
    let hover = Vector3::new(0.0, 0.0, 2.0);
    let mut parts = Loop::new(config, kind).expect("wind off");
    let mut initial = State::at_rest(hover, 0.0);
    match channel {
        Channel::Z => initial.position.z += offset,
        Channel::Phi => initial.attitude.x += offset,
        Channel::Theta => initial.attitude.y += offset,
        Channel::Psi => initial.attitude.z += offset,
    }
    let vehicle = *parts.sim.plant.vehicle();
    let wind = WindParams { w20: 0.0, ..config.wind };
    parts.sim.plant = Plant::new(vehicle, config.plant, &wind, &parts.scenario.noise, initial, [vehicle.hover_thrust(1.0); 4], config.seed)
        .expect("wind off");
    let dt = config.plant.dt;
    let mut controller = Controller::new(law, &config.controller, Trajectory::Hold { position: hover, yaw: 0.0 }, parts.model, dt);
    let ticks = (seconds / dt).round() as usize;
    let mut out = Vec::with_capacity(ticks);
    for _ in 0..ticks {
        let sample = parts.sim.plant.sample().expect("wind off");
        let estimate = parts.observer.update(&sample.measured, &sample.applied_thrusts);
        let command = if hold_attitude {
            controller.step_attitude(sample.time, &sample.measured, &estimate, [0.0, 0.0])
        } else {
            controller.step(sample.time, &sample.measured, &estimate)
        };
        let truth = &sample.truth;
        let error = match channel {
            Channel::Z => command.position_reference[2] - truth.position.z,
            Channel::Phi => command.attitude_reference[0] - truth.attitude.x,
            Channel::Theta => command.attitude_reference[1] - truth.attitude.y,
            Channel::Psi => command.yaw_reference - truth.attitude.z,
        };
        out.push((sample.time, error));
        if !error.is_finite() || error.abs() > 1.0 {
            break;
        }
        parts.sim.plant.apply(&command.thrusts);
    }
    out
}

/// Least-squares slope of log|e| against t over the ticks with `from <= t` and `|e|` between
/// `low` and `high` (up to the first tick that leaves that band); returns (slope, ticks used).
fn log_slope(response: &[(f64, f64)], from: f64, low: f64, high: f64) -> (f64, usize) {
    let points: Vec<(f64, f64)> = response
        .iter()
        .skip_while(|(t, _)| *t < from)
        .take_while(|(_, e)| e.abs() > low && e.abs() < high)
        .map(|&(t, e)| (t, e.abs().ln()))
        .collect();
    let n = points.len() as f64;
    let (st, sy) = points.iter().fold((0.0, 0.0), |(a, b), (t, y)| (a + t, b + y));
    let (stt, sty) = points.iter().fold((0.0, 0.0), |(a, b), (t, y)| (a + t * t, b + t * y));
    ((n * sty - st * sy) / (n * stt - st * st), points.len())
}

/// The fitted slow rate of one offset response and the rate the nominal poles predict: the fit
/// starts at 5 / |fast pole| (the fast mode has decayed by e^-5 relative to its start) and ends
/// where |e| falls below 1e-3 of the offset.
fn decay_case(law: LawKind, channel: Channel, hold_attitude: bool) -> (f64, f64) {
    let config = still_config();
    let (slow, fast) = nominal_poles(&config, law, channel.index());
    // Small offsets keep SMC inside its boundary layer |s| < Phi (s_0 = k1 e_0 = 0.025).
    let offset = 0.005;
    let response = offset_response(&config, law, channel, offset, hold_attitude, 5.0);
    let (rate, points) = log_slope(&response, 5.0 / fast.abs(), 1e-3 * offset, 10.0 * offset);
    println!(
        "{:>9} {channel:?}{}: fitted rate {:.4} 1/s over {points} ticks, predicted {:.4} (fast pole {fast:.2})",
        law.name(),
        if hold_attitude { " (attitude held)" } else { "" },
        -rate,
        -slow,
    );
    assert!(points > 500, "{law:?} {channel:?}: only {points} ticks to fit");
    (-rate, -slow)
}

/// docs/model.md §12, 6.5: with the wind off and the model exact, each law's tracking error after an
/// offset from hover (5 mm on z, 5 mrad on an angle; small enough for SMC to stay inside its
/// boundary layer) decays as its nominal error poles predict: the least-squares slope of
/// log|e| after the fast mode has died is within 15% of the slow pole — DSMNDOBC and PD
/// (same nominal poles) 1.80 1/s on z (s^2 + 85 s + 150) and 2.19 1/s on the angles
/// (s^2 + 25 s + 50), SMC k1 = 5 1/s on every channel. z and psi are run with the whole loop
/// closed (outer loop included); phi and theta with the outer loop replaced by a fixed level
/// attitude reference (`Controller::step_attitude`), since the outer loop would
/// otherwise move their reference.
#[test]
fn error_decays_at_the_nominal_slow_pole() {
    let (dsm_z, _) = nominal_poles(&still_config(), LawKind::Dsmndobc, 0);
    let (dsm_phi, _) = nominal_poles(&still_config(), LawKind::Dsmndobc, 1);
    assert!((dsm_z + 1.80).abs() < 0.01 && (dsm_phi + 2.19).abs() < 0.01, "{dsm_z} {dsm_phi}");
    for law in LawKind::ALL {
        for (channel, hold) in [(Channel::Z, false), (Channel::Psi, false), (Channel::Phi, true), (Channel::Theta, true)] {
            let (fitted, predicted) = decay_case(law, channel, hold);
            assert!(
                (fitted - predicted).abs() < 0.15 * predicted,
                "{law:?} {channel:?}: fitted decay rate {fitted}, nominal slow pole {predicted}"
            );
        }
    }
}

/// docs/model.md §18.5 (negative test): the printed surface s = edot - k1 e turns DSMNDOBC's z error
/// dynamics into e'' + 85 e' - 150 e = 0, with a root at +1.73. The same fit as above, on the
/// same 5 mm offset with the attitude held level, finds the error growing at a positive rate
/// within 15% of that root, up to 100 times the offset (or the run leaves the 1 m band).
#[test]
fn printed_surface_is_detected_as_unstable() {
    let config = still_config();
    let d = config.controller.dsmndobc;
    // e'' + (k1 + k2 + sigma) e' - k1 k2 e = 0.
    let (unstable, fast) = roots(d.k1[0] + d.k2[0] + d.sigma[0], -d.k1[0] * d.k2[0]);
    assert!((unstable - 1.73).abs() < 0.01, "{unstable}");
    let offset = 0.005;
    let response = offset_response_of(&config, LawKind::Dsmndobc, PrintedSurface(d), Channel::Z, offset, true, 5.0);
    let last = response.last().unwrap();
    let (rate, points) = log_slope(&response, 5.0 / fast.abs(), 0.1 * offset, 100.0 * offset);
    println!(
        "printed surface, z: fitted rate {rate:.4} 1/s over {points} ticks (root +{unstable:.4}); |e| = {:.3} m at {:.2} s",
        last.1.abs(),
        last.0
    );
    assert!(last.1.abs() > 10.0 * offset, "the error did not grow: {last:?}");
    assert!(rate > 0.0 && (rate - unstable).abs() < 0.15 * unstable, "fitted rate {rate}, unstable root {unstable}");
}

// ---------------------------------------------------------------------------------------------
// Scenarios
// ---------------------------------------------------------------------------------------------

/// What a scenario run leaves: the outcome, the truth and command at the last tick, and for
/// every tick at or after touchdown whether the truth was on the ground at z = 0.
struct Finished {
    outcome: RunOutcome,
    last_truth: State,
    last_reference: [f64; 3],
    last_time: f64,
    /// (tick, on the ground with z == 0 and at rest).
    grounded: Vec<(u64, bool)>,
}

fn run_scenario(config: &Config, law: LawKind) -> Finished {
    let mut last = None;
    let mut grounded = Vec::new();
    let outcome = run_inprocess(config, law, |tick| {
        last = Some((tick.sample.truth, tick.command.position_reference, tick.sample.time));
        let truth = &tick.sample.truth;
        let down = tick.sample.on_ground && truth.position.z == 0.0 && truth.velocity == Vector3::zeros();
        grounded.push((tick.sample.tick, down));
    })
    .expect("the wind model runs");
    let (last_truth, last_reference, last_time) = last.expect("at least one tick");
    Finished { outcome, last_truth, last_reference, last_time, grounded }
}

fn scenario_config(name: &str, duration: Option<f64>) -> Config {
    let scenario = ScenarioConfig { name: name.into(), wind: Some(0.0), duration, ..ScenarioConfig::default() };
    Config { scenario, ..Config::default() }
}

/// docs/model.md §14: every scenario — `s1`, `s2` (shortened to its first 100 s: the full 2100 s is
/// 2.1 M ticks per law), `s3+`, `s3-`, `land` and `sweep` — runs to its end with the wind off
/// for every law without diverging (docs/model.md §14's rule: tilt, 5 m position error, ground, non-finite
/// state), for exactly the scenario's number of ticks (`land`: until touchdown + 2 s), and ends
/// on its final reference: the 3-D position error at the last tick is below 1 cm without
/// sensor noise (s1, s2 at 100 s, sweep) and below 10 cm in s3, where the GPS-like position
/// noise (sigma 2.5 cm, docs/model.md §7) and the 50% mass error are on. The scenarios run as one batch
/// on two threads.
#[test]
fn every_scenario_runs_to_its_end_for_every_law() {
    let scenarios = [("s1", None, 0.01), ("s2", Some(100.0), 0.01), ("s3+", None, 0.10), ("s3-", None, 0.10), ("sweep", None, 0.01)];
    let cases: Vec<(&str, Option<f64>, f64, LawKind)> =
        scenarios.iter().flat_map(|&(name, duration, bound)| LawKind::ALL.map(|law| (name, duration, bound, law))).collect();
    let results = parallel(&cases, |&(name, duration, _, law)| run_scenario(&scenario_config(name, duration), law));
    for (&(name, duration, bound, law), finished) in cases.iter().zip(&results) {
        let config = scenario_config(name, duration);
        let scenario = config.scenario();
        let outcome = &finished.outcome;
        assert!(outcome.divergence.is_none(), "{name} {law:?} diverged: {:?}", outcome.divergence);
        assert_eq!(outcome.ticks, scenario.ticks(config.plant.dt), "{name} {law:?} stopped early");
        let p = finished.last_truth.position;
        let r = finished.last_reference;
        let error = ((r[0] - p.x).powi(2) + (r[1] - p.y).powi(2) + (r[2] - p.z).powi(2)).sqrt();
        println!(
            "{name:>5} {:>9}: {} ticks, final position error {error:.5} m at t = {:.3} s, E_RMS z {:.5} m",
            law.name(),
            outcome.ticks,
            finished.last_time,
            outcome.tracking.rms()[0]
        );
        assert!(error < bound, "{name} {law:?}: final position error {error} m (bound {bound} m)");
    }
    // `land` runs to touchdown + 2 s: checked in detail by `land_touches_down_on_the_pad`.
}

/// docs/model.md §14 `s2` at full length (2100 s, one whole circle of radius 20 m, 2.1 M ticks per law),
/// wind off: every law goes all the way round without diverging and ends on the reference,
/// back at (0, 20, 1.9), within 1 cm.
#[test]
fn full_circle_of_s2_for_every_law() {
    let results = parallel(&LawKind::ALL, |&law| run_scenario(&scenario_config("s2", None), law));
    for (law, finished) in LawKind::ALL.iter().zip(&results) {
        let outcome = &finished.outcome;
        assert!(outcome.divergence.is_none(), "{law:?} diverged: {:?}", outcome.divergence);
        assert_eq!(outcome.ticks, 2_100_000, "{law:?}");
        let p = finished.last_truth.position;
        let r = finished.last_reference;
        assert!(r[0].abs() < 0.01 && (r[1] - 20.0).abs() < 1e-3 && r[2] == 1.9, "{law:?}: reference {r:?}");
        let error = ((r[0] - p.x).powi(2) + (r[1] - p.y).powi(2) + (r[2] - p.z).powi(2)).sqrt();
        println!(
            "s2 (2100 s) {:>9}: final position error {error:.5} m, E_RMS x {:.5} m, y {:.5} m, z {:.6} m",
            law.name(),
            outcome.tracking.rms()[4],
            outcome.tracking.rms()[5],
            outcome.tracking.rms()[0]
        );
        assert!(error < 0.01, "{law:?}: final position error {error} m");
    }
}

/// docs/model.md §14 `land`, wind off: every controller touches down (the reference goes on below the pad,
/// so even PD without ground-effect compensation reaches it) within 5 cm of the pad
/// horizontally, with a vertical speed within 0.03 m/s of the reference's -0.1 m/s, does not
/// diverge, runs until touchdown + 2 s (within the 40 s limit), and stays down: the truth is on
/// the ground, at z = 0 and at rest, at every tick from touchdown on.
#[test]
fn land_touches_down_on_the_pad() {
    let results = parallel(&LawKind::ALL, |&law| run_scenario(&scenario_config("land", None), law));
    for (law, finished) in LawKind::ALL.iter().zip(&results) {
        let outcome = &finished.outcome;
        assert!(outcome.divergence.is_none(), "{law:?} diverged: {:?}", outcome.divergence);
        let touchdown = outcome.touchdown.unwrap_or_else(|| panic!("{law:?} never touched down"));
        let distance = touchdown.position.x.hypot(touchdown.position.y);
        println!(
            "land {:>9}: touchdown at {:.3} s, {distance:.5} m from the pad, vertical speed {:.4} m/s",
            law.name(),
            touchdown.time,
            touchdown.vertical_speed
        );
        assert!(distance < 0.05, "{law:?} touched down {distance} m from the pad");
        assert!((touchdown.vertical_speed + 0.1).abs() < 0.03, "{law:?} vertical speed {} m/s", touchdown.vertical_speed);
        assert_eq!(outcome.ticks, touchdown.tick + 2000, "{law:?} should run touchdown + 2 s");
        let after: Vec<_> = finished.grounded.iter().filter(|(tick, _)| *tick >= touchdown.tick).collect();
        assert_eq!(after.len(), 2000, "{law:?}");
        assert!(after.iter().all(|(_, down)| *down), "{law:?} left the ground after touchdown");
        assert!(!finished.grounded.iter().any(|(tick, down)| *tick < touchdown.tick && *down), "{law:?}");
    }
}

/// Run `f` over `items` on two threads; results in item order.
fn parallel<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<R>>> = items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                *slots[i].lock().unwrap() = Some(f(item));
            });
        }
    });
    slots.into_iter().map(|s| s.into_inner().unwrap().expect("every item ran")).collect()
}

// ---------------------------------------------------------------------------------------------
// The method's claim (docs/model.md §16)
// ---------------------------------------------------------------------------------------------

const SEEDS: [u64; 3] = [1, 2, 3];
const WINDS: [f64; 2] = [10.0, 20.0];

/// `s1` at W20 = 10 and 20 m/s, seeds 1-3, every law: 18 full 80 s runs, once per test binary,
/// with `run_batch` on two threads. Returned in the order wind, seed, law.
fn s1_batch() -> &'static [(f64, u64, LawKind, RunOutcome)] {
    static BATCH: OnceLock<Vec<(f64, u64, LawKind, RunOutcome)>> = OnceLock::new();
    BATCH.get_or_init(|| {
        let mut keys = Vec::new();
        let mut jobs = Vec::new();
        for wind in WINDS {
            for seed in SEEDS {
                for law in LawKind::ALL {
                    let config =
                        Config { seed, scenario: ScenarioConfig { wind: Some(wind), ..ScenarioConfig::default() }, ..Config::default() };
                    keys.push((wind, seed, law));
                    jobs.push(Job { config, law });
                }
            }
        }
        let results = run_batch(&jobs, 2, Scoring::All, &|_| {});
        keys.into_iter().zip(results).map(|((wind, seed, law), result)| (wind, seed, law, result.expect("the wind model runs"))).collect()
    })
}

fn s1_outcome(wind: f64, seed: u64, law: LawKind) -> &'static RunOutcome {
    s1_batch().iter().find(|(w, s, l, _)| *w == wind && *s == seed && *l == law).map(|(_, _, _, o)| o).expect("in the batch")
}

/// docs/model.md §16, the method's claim: in `s1` at W20 = 10 and 20 m/s, with the same seed for every law
/// (seeds 1, 2, 3), no run diverges and DSMNDOBC's altitude E_RMS is below both PD's and
/// SMC's, seed by seed.
#[test]
fn dsmndobc_altitude_error_is_below_both_baselines_in_s1() {
    for wind in WINDS {
        for seed in SEEDS {
            let rms = LawKind::ALL.map(|law| {
                let outcome = s1_outcome(wind, seed, law);
                assert!(outcome.divergence.is_none(), "W20 {wind}, seed {seed}, {law:?} diverged: {:?}", outcome.divergence);
                outcome.tracking.rms()[0]
            });
            println!("s1 W20 = {wind}, seed {seed}: altitude E_RMS DSMNDOBC {:.6} m, PD {:.6} m, SMC {:.6} m", rms[0], rms[1], rms[2]);
            assert!(rms[0] < rms[1] && rms[0] < rms[2], "W20 {wind}, seed {seed}: E_RMS z (DSMNDOBC, PD, SMC) = {rms:?}");
        }
    }
}

/// docs/model.md §16 (observer figures) and docs/model.md §9: in `s1` under DSMNDOBC the observer tracks the
/// injected altitude disturbance d_z = -K_t w_g: the correlation of d_hat_z with d_z over the
/// run is at least 0.9 at W20 = 10 m/s and at least 0.85 at W20 = 20 m/s, on seeds 1 and 2
/// (and 3, which the batch has anyway). (Kept here rather than in `observer/tests`, which cannot
/// depend on `runtime` without a cycle.)
#[test]
fn observer_tracks_the_injected_disturbance_in_s1() {
    for (wind, bound) in [(10.0, 0.9), (20.0, 0.85)] {
        for seed in SEEDS {
            let outcome = s1_outcome(wind, seed, LawKind::Dsmndobc);
            let stats = outcome.observer_injected;
            println!(
                "s1 W20 = {wind}, seed {seed}: corr(d_hat, d) z {:.4}, phi {:.4}, theta {:.4}, psi {:.4}; RMS(d_hat - d) z {:.4} m/s^2",
                stats[0].correlation(),
                stats[1].correlation(),
                stats[2].correlation(),
                stats[3].correlation(),
                stats[0].rms_error()
            );
            let correlation = stats[0].correlation();
            assert!(correlation >= bound, "W20 {wind}, seed {seed}: corr(d_hat_z, d_z) = {correlation} < {bound}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Determinism (docs/model.md §6)
// ---------------------------------------------------------------------------------------------

fn short_windy(seed: u64) -> Config {
    Config { seed, scenario: ScenarioConfig { wind: Some(20.0), duration: Some(5.0), ..ScenarioConfig::default() }, ..Config::default() }
}

/// docs/model.md §6: all randomness derives from the seed through portable streams, so the same
/// configuration and seed give the same truth and command digests on repeated runs; a batch
/// gives exactly the same outcomes (digests and every figure) on one thread as on two, and as
/// the runs made one by one; and different seeds give different truth digests (W20 = 20 m/s,
/// 5 s of `s1`).
#[test]
fn runs_are_deterministic_and_seeded() {
    let first = run_inprocess(&short_windy(11), LawKind::Dsmndobc, |_| {}).unwrap();
    let again = run_inprocess(&short_windy(11), LawKind::Dsmndobc, |_| {}).unwrap();
    assert_eq!(first.truth_digest, again.truth_digest);
    assert_eq!(first.command_digest, again.command_digest);
    assert_eq!(first, again);

    let jobs: Vec<Job> = [11, 12].into_iter().flat_map(|seed| LawKind::ALL.map(|law| Job { config: short_windy(seed), law })).collect();
    let one: Vec<RunOutcome> = run_batch(&jobs, 1, Scoring::All, &|_| {}).into_iter().map(Result::unwrap).collect();
    let two: Vec<RunOutcome> = run_batch(&jobs, 2, Scoring::All, &|_| {}).into_iter().map(Result::unwrap).collect();
    assert_eq!(one, two, "a batch must not depend on its number of threads");
    assert_eq!(one[0], first, "a batch run must equal the same run made alone");
    for (job, outcome) in jobs.iter().zip(&one) {
        assert_eq!((outcome.law, outcome.seed), (job.law, job.config.seed));
    }
    // Seeds 11 and 12, same law: different turbulence, different truth.
    for i in 0..3 {
        assert_ne!(one[i].truth_digest, one[i + 3].truth_digest, "{:?}", one[i].law);
    }
    // Scoring the tracking only (a sweep) changes nothing that flies or is tracked, and leaves
    // the observer's scores empty.
    let tracked: Vec<RunOutcome> = run_batch(&jobs, 2, Scoring::Tracking, &|_| {}).into_iter().map(Result::unwrap).collect();
    for (all, tracked) in one.iter().zip(&tracked) {
        let empty = RunOutcome {
            observer_injected: Default::default(),
            observer_same_tick: Default::default(),
            observer_lumped: Default::default(),
            ..all.clone()
        };
        assert_eq!(*tracked, empty, "{:?} seed {}", all.law, all.seed);
        assert_ne!(all.observer_injected, empty.observer_injected, "the full run scored its observer");
    }
    println!("truth digests: seed 11 {}, seed 12 {}", one[0].truth_digest.hex(), one[3].truth_digest.hex());
}

// ---------------------------------------------------------------------------------------------
// Configuration (docs/architecture.md §9)
// ---------------------------------------------------------------------------------------------

/// docs/architecture.md §9: a mistyped key is refused at parse time with a message that names it
/// (`[vehicle] mas = 2.7` names `mas`), and a bad value is refused by validation with a
/// message naming the full key, the value and what is allowed: `vehicle.mass = -1`,
/// `observer.w0 = 0` (docs/model.md §9: w0 must be > 0; §2 gives every range), `scenario.name = "s9"`. The defaults are
/// accepted.
#[test]
fn bad_configuration_is_refused_with_the_key_named() {
    assert_eq!(Config::from_toml("", "defaults").unwrap(), Config::default());

    let error = Config::from_toml("[vehicle]\nmas = 2.7\n", "test.toml").unwrap_err();
    let message = error.to_string();
    println!("{message}");
    assert!(matches!(error, ConfigError::Parse { .. }), "{error:?}");
    assert!(message.contains("mas") && message.contains("test.toml"), "{message}");

    let cases = [
        ("[vehicle]\nmass = -1\n", "vehicle.mass", "-1", "[0.01, 100] kg"),
        ("[observer]\nw0 = 0\n", "observer.w0", "0", "[0.01, 100] rad/s"),
        ("[scenario]\nname = \"s9\"\n", "scenario.name", "s9", "s1"),
    ];
    for (text, key, value, allowed) in cases {
        let error = Config::from_toml(text, "test.toml").unwrap_err();
        let message = error.to_string();
        println!("{message}");
        match &error {
            ConfigError::Invalid { key: k, value: v, allowed: a } => {
                assert_eq!(k, key, "{message}");
                assert!(v.contains(value), "{message}");
                assert!(a.contains(allowed), "{message}");
            }
            other => panic!("{text:?}: expected an invalid value, got {other:?}"),
        }
        assert!(message.contains(key) && message.contains(value) && message.contains(allowed), "{message}");
    }
}
