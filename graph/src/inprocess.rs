//! The `inprocess` execution mode (docs/architecture.md, "The tick"): no processes and no
//! shared memory; the step functions of the plant, the observer and the controller called in
//! tick order in one thread. It computes the same truth digest as the multi-process modes,
//! which build their parts with the same functions ([`build_plant`], [`build_observer`],
//! `Config::controller_setup`).

use std::sync::atomic::{AtomicUsize, Ordering};

use controller::{Command, Controller, LawKind};
use observer::DisturbanceObserver;
use plant::{ground_effect_factor, Digest, Plant, State, StepSample, Touchdown, TurbulenceError};
use serde::{Deserialize, Serialize};
use vehicle::NominalModel;

use crate::config::Config;
use crate::metrics::{tracking_errors, EstimateStats, TrackingMetrics};
use crate::scenario::{Scenario, LAND_AFTER_TOUCHDOWN};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error("the wind model cannot continue: {0}")]
    Turbulence(#[from] TurbulenceError),
}

/// Why and when a run stopped early (docs/model.md, section 15).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Divergence {
    pub tick: u64,
    pub time: f64,
    pub cause: String,
}

/// Everything one tick produced, for recorders (trajectory CSV, plots).
#[derive(Debug, Clone, Copy)]
pub struct TickRecord<'a> {
    pub sample: &'a StepSample,
    pub estimate: &'a [f64; 4],
    pub command: &'a Command,
    /// The controller's shared state after this step (what `command` messages carry).
    pub shared: &'a controller::SharedState,
    /// [`tracking_errors`] of the tick's truth against `command`: what the divergence rule
    /// checks, and what the in-process loop scores.
    pub errors: &'a [f64; 7],
}

/// The figures of one run (docs/model.md §16).
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    pub law: LawKind,
    pub seed: u64,
    /// Ticks run (ticks scored: `tracking.ticks`).
    pub ticks: u64,
    pub tracking: TrackingMetrics,
    /// d_hat_k against the injected disturbance held over the step that led to tick k,
    /// d_{k-1}, per channel z, phi, theta, psi: corr(d̂_k, d_{k-1}), the pairing the
    /// observer can be asked for (the scoring in this module says why).
    pub observer_injected: [EstimateStats; 4],
    /// d_hat_k against the injected disturbance drawn at the same tick, d_k (held over the
    /// step after tick k, which the observer has not seen yet): corr(d̂_k, d_k), shown beside
    /// the causal pairing because it is how a same-index comparison reads a log.
    pub observer_same_tick: [EstimateStats; 4],
    /// d_hat against the lumped disturbance (true channel acceleration minus the nominal model).
    pub observer_lumped: [EstimateStats; 4],
    pub divergence: Option<Divergence>,
    pub touchdown: Option<Touchdown>,
    pub truth_digest: Digest,
    pub command_digest: Digest,
}

/// When a run ends and when it diverges (docs/model.md §14), the same in every execution mode.
#[derive(Debug, Clone)]
pub struct RunRules {
    max_tilt: f64,
    max_position_error: f64,
    landing: bool,
    dt: f64,
    ticks: u64,
    end_tick: u64,
}

impl RunRules {
    pub fn new(config: &Config, scenario: &Scenario) -> Self {
        let ticks = scenario.ticks(config.plant.dt);
        Self {
            max_tilt: config.scenario.max_tilt,
            max_position_error: config.scenario.max_position_error,
            landing: scenario.landing,
            dt: config.plant.dt,
            ticks,
            end_tick: ticks,
        }
    }

    /// The tick at which the run ends (it moves earlier once a landing touches down).
    pub fn end_tick(&self) -> u64 {
        self.end_tick
    }

    /// Before sampling tick `tick`: a non-finite state ends the run (the wind model refuses a
    /// non-finite altitude, so this is checked before the sample is drawn).
    pub fn check_state(&self, plant: &Plant) -> Option<Divergence> {
        (!plant.state().is_finite()).then(|| Divergence { tick: plant.tick(), time: plant.time(), cause: "non-finite state".into() })
    }

    /// The docs/model.md §14 divergence rule for the truth at one tick and the command built for it.
    pub fn check(&self, sample: &StepSample, command: &Command) -> Option<Divergence> {
        self.check_with_errors(sample, &tracking_errors(&sample.truth, command))
    }

    /// [`RunRules::check`] with the tick's [`tracking_errors`] already computed (the in-process
    /// loop scores them too).
    pub fn check_with_errors(&self, sample: &StepSample, errors: &[f64; 7]) -> Option<Divergence> {
        let truth = &sample.truth;
        let diverged = |cause: String| Some(Divergence { tick: sample.tick, time: sample.time, cause });
        if !truth.is_finite() {
            return diverged("non-finite state".into());
        }
        let limit = self.max_tilt;
        if truth.attitude.x.abs() > limit || truth.attitude.y.abs() > limit {
            return diverged(format!("tilt above {limit} rad (phi {:.3}, theta {:.3})", truth.attitude.x, truth.attitude.y));
        }
        let position_error = errors[6];
        if position_error > self.max_position_error {
            return diverged(format!("position error {position_error:.2} m above {} m", self.max_position_error));
        }
        if sample.on_ground && !self.landing {
            return diverged("fell to the ground".into());
        }
        None
    }

    /// After the plant applied a tick: `land` ends two seconds after touchdown.
    pub fn after_apply(&mut self, plant: &Plant) {
        if self.landing && self.end_tick == self.ticks {
            if let Some(touchdown) = plant.touchdown() {
                let after = (LAND_AFTER_TOUCHDOWN / self.dt).round() as u64;
                self.end_tick = (touchdown.tick + after).min(self.ticks);
            }
        }
    }
}

/// The plant of a run, at rest in hover at the reference's start: the true vehicle (the
/// scenario's model uncertainty applied), the scenario's wind and sensors, the run's seed.
pub fn build_plant(config: &Config, scenario: &Scenario) -> Result<Plant, RunError> {
    let (mass_error, inertia_error) = scenario.uncertainty;
    let true_vehicle = config.vehicle.with_uncertainty(mass_error, inertia_error);
    let (start, yaw) = scenario.trajectory.start();
    let delta = ground_effect_factor(config.plant.ground_effect, start.z, true_vehicle.rotor_radius, true_vehicle.rotor_spacing);
    let wind = plant::WindParams { w20: scenario.wind_speed, ..config.wind };
    let plant = Plant::new(
        true_vehicle,
        config.plant,
        &wind,
        &scenario.noise,
        State::at_rest(start, yaw),
        [true_vehicle.hover_thrust(delta); 4],
        config.seed,
    )?;
    Ok(plant.latch_on_touchdown(scenario.landing))
}

/// The observer of a run.
pub fn build_observer(config: &Config) -> DisturbanceObserver {
    DisturbanceObserver::new(&config.observer, config.nominal_model(), config.plant.dt)
}

/// Kestrel's simulated quadrotor under the run's rules (docs/model.md §14): the plant's half of
/// a tick, as the plant role, the in-process loop and the replay all take it. Before the sample,
/// the state is checked; before the step, the divergence rule is checked against the command
/// built for the tick; after it, the end moves on a touchdown. A divergence ends the run and is
/// kept in `divergence`.
pub struct SimulatedPlant {
    pub plant: Plant,
    pub rules: RunRules,
    /// Why and when the run ended early, once it has.
    pub divergence: Option<Divergence>,
}

impl SimulatedPlant {
    /// The plant of a run ([`build_plant`]) and its rules.
    pub fn new(config: &Config, scenario: &Scenario) -> Result<Self, RunError> {
        Ok(Self { plant: build_plant(config, scenario)?, rules: RunRules::new(config, scenario), divergence: None })
    }

    /// The next tick's sample; None when the state diverged before it (a non-finite state,
    /// which the wind model would refuse).
    pub fn sample(&mut self) -> Result<Option<StepSample>, RunError> {
        if let Some(diverged) = self.rules.check_state(&self.plant) {
            self.divergence = Some(diverged);
            return Ok(None);
        }
        Ok(Some(self.plant.sample()?))
    }

    /// Integrate the step after `sample` with `thrusts`, unless the divergence rule ends the
    /// run at it (`errors`: [`tracking_errors`] of the tick's truth against the command built
    /// for it). The thrusts applied, after the clamp; None when the run ended, nothing applied.
    pub fn apply(&mut self, sample: &StepSample, errors: &[f64; 7], thrusts: &[f64; 4]) -> Option<[f64; 4]> {
        if let Some(diverged) = self.rules.check_with_errors(sample, errors) {
            self.divergence = Some(diverged);
            return None;
        }
        let applied = self.plant.apply(thrusts);
        self.rules.after_apply(&self.plant);
        Some(applied)
    }
}

/// The plant, observer and controller of a run, built from a validated configuration.
pub struct Loop {
    pub scenario: Scenario,
    pub sim: SimulatedPlant,
    pub observer: DisturbanceObserver,
    pub controller: Controller,
    pub model: NominalModel,
}

impl Loop {
    pub fn new(config: &Config, law: LawKind) -> Result<Self, RunError> {
        let scenario = config.scenario();
        Ok(Self {
            sim: SimulatedPlant::new(config, &scenario)?,
            observer: build_observer(config),
            controller: config.controller_setup(law).controller(),
            scenario,
            model: config.nominal_model(),
        })
    }

    /// One tick as the three roles run it (docs/architecture.md §4): the plant draws its sample,
    /// the observer updates on it, the controller steps, and — unless `before_apply`, shown the
    /// tick, says no, or the divergence rule ends the run ([`SimulatedPlant::apply`]) — the
    /// plant applies the command over the step. Whether it applied (false also when the state
    /// diverged before the sample). `kestrel sim` and `kestrel sweep` (through
    /// [`run_inprocess`]), the loop bench, benches/tick.rs and the allocation test all fly this
    /// one tick; the plant role and the replay take its plant's half, [`SimulatedPlant`].
    pub fn step(&mut self, before_apply: impl FnOnce(&TickRecord) -> bool) -> Result<bool, RunError> {
        let Some(sample) = self.sim.sample()? else { return Ok(false) };
        let estimate = self.observer.update(&sample.measured, &sample.applied_thrusts);
        let command = self.controller.step(sample.time, &sample.measured, &estimate);
        let shared = self.controller.shared_state();
        let errors = tracking_errors(&sample.truth, &command);
        if !before_apply(&TickRecord { sample: &sample, estimate: &estimate, command: &command, shared: &shared, errors: &errors }) {
            return Ok(false);
        }
        Ok(self.sim.apply(&sample, &errors, &command.thrusts).is_some())
    }
}

/// Run one configuration with one law to its end, calling `record` at every tick.
pub fn run_inprocess(config: &Config, law: LawKind, record: impl FnMut(&TickRecord)) -> Result<RunOutcome, RunError> {
    run_inprocess_with_swaps(config, law, &[], record)
}

/// What an in-process run scores beside its truth: the observer's scores only for whoever shows
/// them (docs/model.md §16), so that a sweep does not pay for figures it never prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scoring {
    /// The tracking figures and the observer's three scores (`kestrel sim`).
    All,
    /// The tracking figures only; the observer's scores are left empty (`kestrel sweep`).
    Tracking,
}

/// A law change at a tick: from `tick` on, the controller carries `law` (docs/architecture.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LawChange {
    pub tick: u64,
    pub law: LawKind,
}

/// As [`run_inprocess`], changing law at the given ticks (in tick order): what a multi-process
/// flight with scheduled swaps must reproduce.
pub fn run_inprocess_with_swaps(
    config: &Config,
    law: LawKind,
    changes: &[LawChange],
    record: impl FnMut(&TickRecord),
) -> Result<RunOutcome, RunError> {
    run_scored(config, law, changes, Scoring::All, record)
}

/// The in-process loop, scoring as asked.
fn run_scored(
    config: &Config,
    law: LawKind,
    changes: &[LawChange],
    scoring: Scoring,
    mut record: impl FnMut(&TickRecord),
) -> Result<RunOutcome, RunError> {
    let score_observer_too = scoring == Scoring::All;
    let mut changes = changes.iter().peekable();
    let mut flight = Loop::new(config, law)?;
    let dt = config.plant.dt;
    let mut tracking = TrackingMetrics::default();
    let mut observer_injected = [EstimateStats::default(); 4];
    let mut observer_lumped = [EstimateStats::default(); 4];
    let mut observer_same_tick = [EstimateStats::default(); 4];
    let mut previous: Option<Scored> = None;
    let delta_is_the_plants = nominal_delta_is_the_plants(&flight.model, &flight.sim.plant);
    let model = config.nominal_model();
    let mut tick = 0;
    while tick < flight.sim.rules.end_tick() {
        // The plant's next sample is of tick `tick`: a change at it applies to its step.
        while let Some(change) = changes.next_if(|c| c.tick <= tick) {
            flight.controller.set_law(config.controller.law(change.law));
        }
        // Touchdown is latched by an apply: as it stands now, it is the tick's.
        let landed = flight.sim.plant.touchdown().is_some();
        let applied = flight.step(|t| {
            record(t);
            let errors = t.errors;
            let scored = Scored::of(t.sample, delta_is_the_plants.then_some(t.sample.ground_effect));
            if !landed {
                tracking.record_errors(errors, t.command.saturated);
                if let Some(previous) = previous.as_ref().filter(|_| score_observer_too) {
                    let scores = ObserverScores {
                        injected: &mut observer_injected,
                        same_tick: &mut observer_same_tick,
                        lumped: &mut observer_lumped,
                    };
                    score_observer(&model, previous, &scored, &t.sample.applied_thrusts, t.estimate, dt, scores);
                }
            }
            previous = Some(scored);
            true
        })?;
        if !applied {
            break;
        }
        tick += 1;
    }
    let plant = &flight.sim.plant;
    let divergence = flight.sim.divergence.clone();
    Ok(RunOutcome {
        law,
        seed: config.seed,
        ticks: tick,
        tracking,
        observer_injected,
        observer_same_tick,
        observer_lumped,
        divergence,
        touchdown: plant.touchdown().copied(),
        truth_digest: plant.truth_digest(),
        command_digest: plant.command_digest(),
    })
}

/// What [`score_observer`] needs of a tick: its truth, the disturbance drawn at it (z, phi, theta,
/// psi), and the nominal model's ground-effect factor at its truth if the plant's is it.
struct Scored {
    truth: plant::State,
    disturbance: [f64; 4],
    delta: Option<f64>,
}

impl Scored {
    fn of(sample: &StepSample, delta: Option<f64>) -> Self {
        let d = &sample.disturbance;
        Self { truth: sample.truth, disturbance: [d.translational.z, d.angular.x, d.angular.y, d.angular.z], delta }
    }
}

/// The nominal model's ground-effect factor is the plant's (`StepSample::ground_effect`) at every
/// state: the same law and the same rotor geometry (model uncertainty changes mass and inertia
/// only). Then the lumped score takes the plant's, computed once per tick already, bit for bit
/// the value the model would compute.
fn nominal_delta_is_the_plants(model: &NominalModel, plant: &Plant) -> bool {
    let true_vehicle = plant.vehicle();
    model.ground_effect == plant.config().ground_effect
        && model.params.rotor_radius.to_bits() == true_vehicle.rotor_radius.to_bits()
        && model.params.rotor_spacing.to_bits() == true_vehicle.rotor_spacing.to_bits()
}

/// Where [`score_observer`] accumulates one tick's scores.
struct ObserverScores<'a> {
    injected: &'a mut [EstimateStats; 4],
    same_tick: &'a mut [EstimateStats; 4],
    lumped: &'a mut [EstimateStats; 4],
}

/// Score d_hat_k two ways against the injected disturbance, and once against the lumped one.
///
/// Both pairings are kept, each labelled wherever it is printed, because each answers a
/// different question and neither alone tells the whole truth:
/// - corr(d̂_k, d_{k-1}): against the disturbance held over [t_{k-1}, t_k]. The estimate at
///   tick k is built from the measurements of tick k, which the disturbance of that step moved;
///   this is the disturbance the observer could have seen, so it is the score of the
///   observer's quality (docs/model.md §16).
/// - corr(d̂_k, d_k): against the disturbance drawn at tick k, held over [t_k, t_{k+1}], which
///   no causal observer has seen. It is what a same-index comparison of a log gives; a slowly
///   varying disturbance scores about the same, a fast one lower.
///
/// The lumped disturbance (true channel acceleration minus the nominal model) is taken over
/// [t_{k-1}, t_k], the same step as d_{k-1}.
///
/// `applied_thrusts`: the thrusts applied over [t_{k-1}, t_k], as tick k's sample carries them.
fn score_observer(
    model: &NominalModel,
    previous: &Scored,
    sample: &Scored,
    applied_thrusts: &plant::Thrusts,
    estimate: &[f64; 4],
    dt: f64,
    scores: ObserverScores,
) {
    let (held, drawn) = (previous.disturbance, sample.disturbance);
    let before = NominalModel::channel_velocities(&previous.truth);
    let after = NominalModel::channel_velocities(&sample.truth);
    let drift = model.drift(&previous.truth);
    let gain = match previous.delta {
        Some(delta) => model.input_gain_with(&previous.truth, delta),
        None => model.input_gain(&previous.truth),
    };
    let inputs = NominalModel::channel_inputs(&plant::Wrench::from_thrusts(applied_thrusts, &model.params));
    for i in 0..4 {
        scores.injected[i].record(estimate[i], held[i]);
        scores.same_tick[i].record(estimate[i], drawn[i]);
        let acceleration = (after[i] - before[i]) / dt;
        scores.lumped[i].record(estimate[i], acceleration - drift[i] - gain[i] * inputs[i]);
    }
}

/// One run of a batch.
#[derive(Debug, Clone)]
pub struct Job {
    pub config: Config,
    pub law: LawKind,
}

/// Run `jobs` on `threads` worker threads (one run per thread at a time), in any order, each
/// scored as `scoring` says; the results come back in job order and do not depend on the number
/// of threads. `progress` is told of every 10,000 ticks done.
pub fn run_batch(jobs: &[Job], threads: usize, scoring: Scoring, progress: &(dyn Fn(u64) + Sync)) -> Vec<Result<RunOutcome, RunError>> {
    const REPORT_EVERY: u64 = 10_000;
    let next = AtomicUsize::new(0);
    let mut results: Vec<Option<Result<RunOutcome, RunError>>> = vec![None; jobs.len()];
    let slots: Vec<std::sync::Mutex<&mut Option<Result<RunOutcome, RunError>>>> = results.iter_mut().map(std::sync::Mutex::new).collect();
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1).min(jobs.len().max(1)) {
            scope.spawn(|| loop {
                let index = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(index) else { break };
                let mut counted = 0u64;
                let outcome = run_scored(&job.config, job.law, &[], scoring, |tick| {
                    if tick.sample.tick % REPORT_EVERY == REPORT_EVERY - 1 {
                        progress(REPORT_EVERY);
                        counted += REPORT_EVERY;
                    }
                });
                if let Ok(outcome) = &outcome {
                    progress(outcome.ticks.saturating_sub(counted));
                }
                **slots[index].lock().expect("no worker panics while holding a result slot") = Some(outcome);
            });
        }
    });
    drop(slots);
    results.into_iter().map(|r| r.expect("every job ran")).collect()
}
