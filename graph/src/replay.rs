//! A flight re-run in this process from its log (docs/architecture.md §11, "Replay"): the plant
//! built from the log's configuration and seed, the observer and every controller generation
//! stepped on the ticks the processes stepped them, and at every tick the command the flight's
//! plant applied — a generation's on time, the held one after a miss, the safe command — chosen
//! by the log's deadline ledger and acknowledgements. The processes' timing is thus taken from
//! the log and everything else is recomputed, so a realtime flight, misses, swaps, failovers and
//! faults included, replays bit for bit; and the same pattern can carry another law
//! ([`Substitute`]) for a counterfactual, or drive the controllers alone on the logged sensors
//! and estimates ([`open_loop`]).
//!
//! Why each generation's ticks come from the log: a controller process steps on every estimate
//! that reaches it, in order, and keeps its own state; a shadow or a standby adopts the applied
//! shared state before each step until the plant's acknowledgement makes it the active one
//! (`roles::controller`). A held command leaves the active controller's state where its late
//! step put it, which is why the replay steps it there too.

use std::collections::HashMap;

use controller::wire::{CommandMessage, Sensors};
use controller::{Controller, ControllerConfig, ControllerSetup, LawKind};
use plant::{Digest, StepSample};
use runtime::pipeline::{Parameters, FIRST_GENERATION};
use runtime::protocol::AckKind;
use runtime::wire::Header;

use crate::channels::Truth;
use crate::config::Config;
use crate::flight_log::{truth_digest_of, ControllerInfo, FlightRecord, SignalDigest, TickDigests};
use crate::held_command::HeldCommand;
use crate::inprocess::{build_observer, Divergence, SimulatedPlant};
use crate::messages as pb;
use crate::metrics::tracking_errors;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("the log cannot be replayed: {0}")]
    Unreplayable(String),
    #[error("the log's configuration: {0}")]
    Config(#[from] crate::ConfigError),
    #[error("the setup of controller generation {generation}: {reason}")]
    Setup { generation: u64, reason: String },
    #[error(transparent)]
    Run(#[from] crate::RunError),
}

pub use crate::held_command::Applied;

/// What the ledger and the events say of a tick's applied command; what flies then is
/// [`HeldCommand`]'s to decide, as in the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ledgered {
    /// The command of this generation was applied (on time, or failed over to).
    Served(u64),
    /// None was: held, or the safe command (`safe_begins`: the plant said it began here).
    Missed { safe_begins: bool },
}

/// The words after the program in a remote role's stand-in (`exec KESTREL link serve ...`,
/// docs/architecture.md §13): the role on the other host runs its setup's law.
pub const STAND_IN: [&str; 2] = ["link", "serve"];

/// The law a generation ran, from its recorded program: a built-in law's name, or a remote
/// role's stand-in, whose role runs its setup's law on the other host. None for a program of
/// one's own, whose commands a replay takes as logged.
pub(crate) fn law_of(program: &str, setup: &ControllerSetup) -> Option<LawKind> {
    let program = program.trim();
    if let Some(law) = LawKind::parse(program) {
        return Some(law);
    }
    let stand_in = format!(" {} {} ", STAND_IN[0], STAND_IN[1]);
    program.strip_prefix("exec ").is_some_and(|argv| argv.contains(&stand_in)).then_some(setup.law)
}

/// One controller generation as the flight ran it.
#[derive(Debug, Clone)]
pub struct Generation {
    pub generation: u64,
    /// A law's name, or `exec PATH ARGS`.
    pub program: String,
    /// The law and gains it was set up with.
    pub setup: ControllerSetup,
    /// The law it ran, when it is a built-in one (an executable's commands are taken as logged).
    pub law: Option<LawKind>,
    /// The plant's acknowledgement that made it the active one (swap or failover), at this tick.
    pub activated_at: Option<u64>,
}

impl Generation {
    /// It follows the applied state (a shadow or standby) when it steps tick `tick`: the first
    /// generation is active from the start; any other until the tick after its activation (the
    /// acknowledgement reaches it before the next estimate).
    fn follows_at(&self, tick: u64) -> bool {
        self.generation != FIRST_GENERATION && self.activated_at.is_none_or(|at| tick <= at)
    }
}

/// The flight's timing as its log holds it: what the plant applied at each tick, and which
/// ticks each process stepped.
#[derive(Debug, Clone)]
pub struct Pattern {
    /// Ticks the log lets replay.
    pub ticks: u64,
    pub applied: Vec<Ledgered>,
    /// The observer published `estimate[k]`.
    pub observer_steps: Vec<bool>,
    pub generations: Vec<Generation>,
    /// The logged commands, per generation (in `generations` order) and tick.
    commands: Vec<Vec<Option<pb::Command>>>,
    /// Per tick, what the ledger row carries for the samples the log does not hold.
    pub digests: Vec<TickDigests>,
    /// Why the log does not let the whole flight replay, if it does not.
    pub short: Option<String>,
    /// The parameters changed in flight (`kestrel set`), in tick order: each generation takes
    /// those due at a tick before it steps it, as its process did.
    pub parameters: Vec<ParameterChange>,
}

/// A parameter changed in flight: from `tick`, parameter `index` of the flight's tunables
/// (`controller::ControllerConfig::tunables`) is `value` (the plant's `ParameterSet`
/// acknowledgement, as the log holds it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterChange {
    pub tick: u64,
    pub index: u64,
    pub value: f64,
}

/// A generation's controller as replay re-runs it, with how many of the flight's parameter
/// changes it has taken.
struct ReplayedController {
    controller: Controller,
    changes_taken: usize,
}

impl ReplayedController {
    /// Its command at `tick`: the changes due by then first (every one of a tick at once, the
    /// later of one index winning, as `runtime::pipeline`'s controller endpoint hands them to
    /// a step), then [`Controller::answer`].
    fn answer(
        &mut self,
        changes: &[ParameterChange],
        g: &Generation,
        tick: u64,
        sim_time: f64,
        sensors: &Sensors,
        estimate: &[f64; 4],
    ) -> CommandMessage {
        let mut due = Parameters::default();
        while let Some(change) = changes.get(self.changes_taken).filter(|c| c.tick <= tick) {
            due.set(change.index, change.value);
            self.changes_taken += 1;
        }
        self.controller.retune(due.changed, &due.values);
        self.controller.answer(tick, g.follows_at(tick), sim_time, sensors, estimate)
    }
}

impl Pattern {
    /// The pattern of `log`, whose flight ran `flight_ticks` ticks (the plant's report; None
    /// when there is none), with each generation's record.
    pub fn of(log: &FlightRecord, flight_ticks: Option<u64>) -> Result<Self, ReplayError> {
        let infos = ControllerInfo::all(log).map_err(ReplayError::Unreplayable)?;
        // A tick's truth is in the log as a message, or as its digest in the ledger row.
        let digested_truth = log.ledger.iter().filter(|row| row.truth_digest.is_some()).map(|row| row.tick);
        let logged_ticks = log.truth.iter().map(|t| t.header.tick).chain(digested_truth).map(|k| k + 1).max().unwrap_or(0);
        let mut ledger: Vec<Option<&pb::DeadlineLedger>> = vec![None; logged_ticks as usize];
        for row in &log.ledger {
            if let Some(slot) = ledger.get_mut(row.tick as usize) {
                *slot = Some(row);
            }
        }
        let mut ticks = flight_ticks.unwrap_or(logged_ticks).min(logged_ticks);
        let mut short = match (&log.partial, flight_ticks) {
            (Some(partial), _) => Some(format!("the log ends at tick {} ({})", ticks.saturating_sub(1), partial.why)),
            (None, None) => Some(format!("the plant gave no report; the log holds {logged_ticks} ticks")),
            (None, Some(flown)) if logged_ticks < flown => Some(format!("the log holds {logged_ticks} of the {flown} ticks flown")),
            _ => None,
        };
        if let Some(k) = (0..ticks).find(|k| ledger[*k as usize].is_none()) {
            short = Some(format!("the log has no ledger row of tick {k} (the monitor did not finish it)"));
            ticks = k;
        }
        // The plant publishes its truth every tick: one the log lacks is a hole the monitor left
        // (it fell more than its buffers behind), and the replay ends there as at a log's end.
        let mut has_truth = vec![false; ticks as usize];
        let digests: Vec<TickDigests> = (0..ticks).map(|k| ledger[k as usize].map(TickDigests::of).unwrap_or_default()).collect();
        for t in log.truth.iter().map(|t| t.header.tick).chain((0..ticks).filter(|k| digests[*k as usize].truth.is_some())) {
            if let Some(slot) = has_truth.get_mut(t as usize) {
                *slot = true;
            }
        }
        if let Some(k) = has_truth.iter().position(|held| !held) {
            short = Some(format!("the log has no truth of tick {k} (the monitor lost it: a hole in the record)"));
            ticks = k as u64;
        }
        let safe_starts: Vec<u64> =
            log.events.iter().filter(|e| AckKind::try_from(e.kind) == Ok(AckKind::SafeCommand)).map(|e| e.tick).collect();
        let mut applied = Vec::with_capacity(ticks as usize);
        for k in 0..ticks {
            let row = ledger[k as usize].expect("every tick up to `ticks` has its row");
            applied.push(match row.applied_generation {
                Some(generation) if !row.missed => Ledgered::Served(generation),
                _ => Ledgered::Missed { safe_begins: safe_starts.contains(&k) },
            });
        }
        let mut observer_steps: Vec<bool> = digests.iter().take(ticks as usize).map(|d| d.estimated).collect();
        for e in &log.estimate {
            if let Some(step) = observer_steps.get_mut(e.header.tick as usize) {
                *step = true;
            }
        }
        let mut generations = Vec::with_capacity(infos.len());
        for info in infos {
            let setup: ControllerSetup = toml::from_str(&info.setup)
                .map_err(|e| ReplayError::Setup { generation: info.generation, reason: format!("not a controller setup: {e}") })?;
            let law = law_of(&info.program, &setup);
            let activated_at = log
                .events
                .iter()
                .filter(|e| e.generation == info.generation && AckKind::try_from(e.kind).is_ok_and(AckKind::activates))
                .map(|e| e.tick)
                .min();
            generations.push(Generation {
                generation: info.generation,
                program: info.program.trim().to_string(),
                setup,
                law,
                activated_at,
            });
        }
        for (k, a) in applied.iter().enumerate() {
            if let Ledgered::Served(g) = a {
                if !generations.iter().any(|x| x.generation == *g) {
                    return Err(ReplayError::Unreplayable(format!(
                        "the plant applied generation {g}'s command at tick {k}, and the log has no record of generation {g}"
                    )));
                }
            }
        }
        // Indexed by tick: the replay looks each up once per tick and generation.
        let mut commands = vec![vec![None; ticks as usize]; generations.len()];
        for c in log.command.iter().filter(|c| c.header.tick < ticks) {
            if let Some(g) = generations.iter().position(|g| g.generation == c.header.generation) {
                commands[g][c.header.tick as usize] = Some(*c);
            }
        }
        let mut digests = digests;
        digests.truncate(ticks as usize);
        let mut parameters: Vec<ParameterChange> = log
            .events
            .iter()
            .filter(|e| AckKind::try_from(e.kind) == Ok(AckKind::ParameterSet))
            .map(|e| ParameterChange { tick: e.tick, index: e.count, value: e.value })
            .collect();
        // A set's changes share their tick and never an index; sets never share a tick.
        parameters.sort_by_key(|c| c.tick);
        Ok(Pattern { ticks, applied, observer_steps, generations, commands, digests, short, parameters })
    }

    /// The logged command of `generation` at `tick`.
    pub fn command(&self, tick: u64, generation: u64) -> Option<&pb::Command> {
        let g = self.generations.iter().position(|g| g.generation == generation)?;
        self.commands[g].get(tick as usize)?.as_ref()
    }
}

/// Another law, or other gains, in every generation's place: a counterfactual of the flight.
#[derive(Debug, Clone)]
pub struct Substitute {
    pub law: LawKind,
    pub gains: ControllerConfig,
}

/// One replayed tick, for a recorder.
pub struct ReplayTick<'a> {
    pub header: Header,
    pub sample: &'a StepSample,
    pub sensors: &'a Sensors,
    /// The observer's estimate, if it stepped at this tick.
    pub estimate: Option<[f64; 4]>,
    /// Every generation's command of this tick, in generation order.
    pub commands: &'a [(u64, CommandMessage)],
    /// What the plant applied over the step, and why.
    pub applied: &'a CommandMessage,
    /// The thrusts the plant applied over the step, after its clamp (the command's own at a
    /// tick where the divergence rule ends the run: nothing was applied).
    pub applied_thrusts: [f64; 4],
    pub how: Applied,
}

/// What a replay found.
#[derive(Debug, Clone)]
pub struct ReplayOutcome {
    /// Ticks replayed.
    pub ticks: u64,
    /// Every replayed truth sample, as the log writes it.
    pub truth: Vec<pb::Truth>,
    pub truth_digest: Digest,
    pub command_digest: Digest,
    /// A counterfactual diverged (docs/model.md §14) before the pattern ended.
    pub divergence: Option<Divergence>,
    /// The first tick at which a replayed estimate or command differs from the logged one, and
    /// how (a faithful replay only).
    pub first_difference: Option<(u64, String)>,
}

/// The value that differs first between two lists of floats, bit for bit.
fn differing(names: &[&str], logged: &[f64], replayed: &[f64]) -> Option<String> {
    let i = logged.iter().zip(replayed).position(|(a, b)| a.to_bits() != b.to_bits())?;
    Some(format!("{} is {:?} in the flight and {:?} in the replay", names[i], logged[i], replayed[i]))
}

const THRUSTS: [&str; 8] = ["T1", "T2", "T3", "T4", "filter roll", "filter roll rate", "filter pitch", "filter pitch rate"];

/// A command's thrusts and shared state, the values that decide what the plant does.
fn command_values(thrusts: &[f64; 4], filter_state: &[f64; 4]) -> [f64; 8] {
    let mut v = [0.0; 8];
    v[..4].copy_from_slice(thrusts);
    v[4..].copy_from_slice(filter_state);
    v
}

/// The logged command as the wire carries it.
pub fn command_message(logged: &pb::Command) -> CommandMessage {
    let f = &logged.filter_state;
    CommandMessage::from_command(&logged.to_command(), &controller::SharedState::from_array(&f.to_array()))
}

/// The controller of each generation: its law (or the substitute), or None for one whose
/// commands are taken as logged.
fn controllers(pattern: &Pattern, substitute: Option<&Substitute>) -> Vec<Option<ReplayedController>> {
    pattern
        .generations
        .iter()
        .map(|g| match substitute {
            Some(s) => Some(ControllerSetup { gains: s.gains.clone(), ..g.setup }.controller_with(s.law)),
            None => g.law.map(|law| g.setup.controller_with(law)),
        })
        .map(|controller| controller.map(|controller| ReplayedController { controller, changes_taken: 0 }))
        .collect()
}

/// Re-run the flight of `log` (`config` its configuration) with the timing of `pattern`,
/// calling `record` at every tick. Without a substitute, every recomputed estimate and command
/// is set against the logged one; with one, it is a counterfactual. Either ends where the
/// plant's divergence rule ends the run.
pub fn replay(
    config: &Config,
    log: &FlightRecord,
    pattern: &Pattern,
    substitute: Option<&Substitute>,
    mut record: impl FnMut(&ReplayTick),
) -> Result<ReplayOutcome, ReplayError> {
    let mut sim = SimulatedPlant::new(config, &config.scenario())?;
    let mut observer = build_observer(config);
    let mut controllers = controllers(pattern, substitute);
    let estimates = logged_estimates(log, pattern.ticks);
    let mut held = HeldCommand::new(config);
    let mut applied_filter_state = [0.0; 4];
    let mut estimate = [0.0; 4];
    let mut truth = Vec::with_capacity(pattern.ticks as usize);
    let mut first_difference: Option<(u64, String)> = None;
    let mut commands: Vec<(u64, CommandMessage)> = Vec::with_capacity(pattern.generations.len());
    let mut differs = |tick: u64, how: String| {
        if first_difference.is_none() {
            first_difference = Some((tick, how));
        }
    };
    let mut tick = 0;
    // The divergence rule as the plant applies it (docs/model.md §14): a flight that ended
    // diverged replays to the same end, and a counterfactual ends where it diverges.
    while tick < pattern.ticks {
        let Some(sample) = sim.sample()? else { break };
        let header = Header { tick, sim_time: sample.time, ..Header::default() };
        let truth_sample = Truth::of(&sample);
        let digests = pattern.digests[tick as usize];
        // Where the log holds the tick's samples as digests, each recomputed one is checked
        // against its digest; a logged sample, against itself.
        if let Some(logged) = digests.truth.filter(|_| substitute.is_none()) {
            if truth_digest_of(&truth_sample.record(tick, sample.time)) != logged {
                differs(tick, "the truth differs from the digest the log holds of it".into());
            }
        }
        let mut signals = SignalDigest::new(tick);
        truth.push(pb::Truth::of(&header, &truth_sample));
        let sensors = Sensors { measured: sample.measured.to_array(), applied_thrusts: sample.applied_thrusts, applied_filter_state };
        let stepped = pattern.observer_steps[tick as usize];
        if stepped {
            estimate = observer.update(&sample.measured, &sample.applied_thrusts);
            check_estimate(tick, estimates[tick as usize].as_ref(), &estimate, substitute.is_some(), &mut signals, &mut differs);
        }
        let at = TickInputs { tick, sim_time: sample.time, sensors: &sensors, estimate: &estimate, digests: &digests };
        generation_commands(pattern, &mut controllers, substitute.is_some(), &at, &mut signals, &mut differs, &mut commands)?;
        if substitute.is_none() {
            check_signals(tick, &digests, signals, &mut differs);
        }
        let (applied, how) = match pattern.applied[tick as usize] {
            Ledgered::Served(generation) => {
                let Some((_, command)) = commands.iter().find(|(g, _)| *g == generation) else {
                    return Err(ReplayError::Unreplayable(format!(
                        "the plant applied generation {generation}'s command at tick {tick}, which the log does not hold"
                    )));
                };
                (held.served(*command), Applied::Served(generation))
            }
            Ledgered::Missed { safe_begins } => {
                let missed = held.missed(safe_begins, sample.applied_thrusts);
                (missed.command, missed.how)
            }
        };
        let flown = sim.apply(&sample, &tracking_errors(&sample.truth, &applied.to_command()), &applied.thrusts);
        record(&ReplayTick {
            header,
            sample: &sample,
            sensors: &sensors,
            estimate: stepped.then_some(estimate),
            commands: &commands,
            applied: &applied,
            applied_thrusts: flown.unwrap_or(applied.thrusts),
            how,
        });
        if flown.is_none() {
            break;
        }
        applied_filter_state = applied.filter_state;
        tick += 1;
    }
    let mut divergence = sim.divergence.take();
    // A flight the divergence rule ended at tick N: its plant drew tick N's sample (logged, and
    // in the truth digest), found the run diverged and applied nothing, so N ticks were flown.
    let ended_diverged = divergence.is_none() && pattern.short.is_none() && log.truth.iter().any(|t| t.header.tick == pattern.ticks);
    if ended_diverged {
        match sim.sample()? {
            None => divergence = sim.divergence.take(),
            Some(sample) => {
                let header = Header { tick, sim_time: sample.time, ..Header::default() };
                truth.push(pb::Truth::of(&header, &Truth::of(&sample)));
                let last = held.last().copied();
                let thrusts = last.map_or(sample.applied_thrusts, |c| c.thrusts);
                divergence = sim.rules.check(&sample, &CommandMessage { thrusts, ..last.unwrap_or_default() }.to_command());
            }
        }
    }
    Ok(ReplayOutcome {
        ticks: tick,
        truth,
        truth_digest: sim.plant.truth_digest(),
        command_digest: sim.plant.command_digest(),
        divergence,
        first_difference,
    })
}

/// What a replayed tick's commands are computed from.
struct TickInputs<'a> {
    tick: u64,
    sim_time: f64,
    sensors: &'a Sensors,
    estimate: &'a [f64; 4],
    digests: &'a TickDigests,
}

/// The logged estimate of every tick up to `ticks`.
fn logged_estimates(log: &FlightRecord, ticks: u64) -> Vec<Option<[f64; 4]>> {
    let mut estimates = vec![None; ticks as usize];
    for e in log.estimate.iter().filter(|e| e.header.tick < ticks) {
        estimates[e.header.tick as usize] = Some(e.to_array());
    }
    estimates
}

/// The observer's recomputed estimate of `tick` set against the logged one, or fed to
/// `signals` where the log holds only its digest (in a counterfactual, neither).
fn check_estimate(
    tick: u64,
    logged: Option<&[f64; 4]>,
    estimate: &[f64; 4],
    counterfactual: bool,
    signals: &mut SignalDigest,
    differs: &mut impl FnMut(u64, String),
) {
    match logged {
        Some(logged) if !counterfactual => {
            if let Some(how) = differing(&["d_hat z", "d_hat phi", "d_hat theta", "d_hat psi"], logged, estimate) {
                differs(tick, format!("the observer's estimate: {how}"));
            }
        }
        Some(_) => {}
        None => signals.estimate(estimate),
    }
}

/// The digest of `tick`'s recomputed estimate and commands (`signals`) against the one the
/// ledger row holds of those the log does not, if it holds one.
fn check_signals(tick: u64, digests: &TickDigests, signals: SignalDigest, differs: &mut impl FnMut(u64, String)) {
    if let Some(logged) = digests.signals {
        let recomputed = signals.finish(None);
        if recomputed.signals != Some(logged) || recomputed.answered != digests.answered || recomputed.estimated != digests.estimated {
            differs(tick, "the estimate or a command differs from the digest the log holds of them".into());
        }
    }
}

/// Every generation's command at a tick, into `commands`: re-run where its law is known (set
/// against the logged command, or fed to `signals` where the log holds only its digest; in a
/// counterfactual, neither), else taken as logged. Returns how many were re-run.
fn generation_commands(
    pattern: &Pattern,
    controllers: &mut [Option<ReplayedController>],
    counterfactual: bool,
    at: &TickInputs,
    signals: &mut SignalDigest,
    differs: &mut impl FnMut(u64, String),
    commands: &mut Vec<(u64, CommandMessage)>,
) -> Result<usize, ReplayError> {
    commands.clear();
    let mut rerun = 0;
    for ((g, controller), logged) in pattern.generations.iter().zip(controllers.iter_mut()).zip(&pattern.commands) {
        let logged = logged[at.tick as usize].as_ref();
        if logged.is_none() && !at.digests.answered_by(g.generation) {
            continue;
        }
        let command = match (controller, logged) {
            (Some(controller), _) => {
                let message = controller.answer(&pattern.parameters, g, at.tick, at.sim_time, at.sensors, at.estimate);
                match logged {
                    // A command a `nan` fault poisoned is logged non-finite: it was
                    // refused, which the ledger says; there is nothing to set it against.
                    Some(logged) if !counterfactual && logged.thrusts.to_array().iter().all(|t| t.is_finite()) => {
                        let f = &logged.filter_state;
                        let logged_values = command_values(&logged.thrusts.to_array(), &f.to_array());
                        if let Some(how) = differing(&THRUSTS, &logged_values, &command_values(&message.thrusts, &message.filter_state)) {
                            differs(at.tick, format!("the command of generation {} ({}): {how}", g.generation, g.program));
                        }
                    }
                    Some(_) => {}
                    None => signals.command(g.generation, &message.thrusts, &message.filter_state),
                }
                rerun += 1;
                message
            }
            (None, Some(logged)) => command_message(logged),
            (None, None) => {
                return Err(ReplayError::Unreplayable(format!(
                    "the log holds only a digest of generation {}'s command at tick {}, and its program ({}) is not one a replay re-runs",
                    g.generation, at.tick, g.program
                )))
            }
        };
        commands.push((g.generation, command));
    }
    Ok(rerun)
}

/// What a replay on the controller side checked ([`controller_side`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerSide {
    /// Ticks replayed.
    pub ticks: u64,
    /// Estimates the observer recomputed, each set against the logged one.
    pub estimates: u64,
    /// Commands the controller generations recomputed, each set against the logged one.
    pub commands: u64,
    /// The first tick at which a recomputed estimate or command differs from the logged one,
    /// and how.
    pub first_difference: Option<(u64, String)>,
}

/// Replay the flight of `log` (`config` its configuration) on its controller side, for a plant
/// no replay can re-run (a program of one's own, `kestrel fly --plant-exec`): the logged
/// sensors go to the observer and to every controller generation, on the ticks the pattern
/// says each stepped, and every recomputed estimate and command is set against the logged one,
/// bit for bit. What the plant did — its truth, what it applied — is the log's and is not
/// checked; a generation that is a program of one's own is taken as logged, as in [`replay`].
pub fn controller_side(config: &Config, log: &FlightRecord, pattern: &Pattern) -> Result<ControllerSide, ReplayError> {
    let mut sensors: Vec<Option<&pb::Sensors>> = vec![None; pattern.ticks as usize];
    for s in log.sensors.iter().filter(|s| s.header.tick < pattern.ticks) {
        sensors[s.header.tick as usize] = Some(s);
    }
    let estimates = logged_estimates(log, pattern.ticks);
    let mut observer = build_observer(config);
    let mut controllers = controllers(pattern, None);
    let mut side = ControllerSide { ticks: pattern.ticks, estimates: 0, commands: 0, first_difference: None };
    let mut first_difference = None;
    let mut differs = |tick: u64, how: String| {
        first_difference.get_or_insert((tick, how));
    };
    let mut estimate = [0.0; 4];
    let mut commands = Vec::with_capacity(pattern.generations.len());
    for tick in 0..pattern.ticks {
        let Some(logged) = sensors[tick as usize] else {
            return Err(ReplayError::Unreplayable(format!(
                "the log has no sensors of tick {tick}: a flight whose plant cannot be re-run replays from its logged sensors, and the monitor lost these"
            )));
        };
        let wire = Sensors {
            measured: logged.measured.to_array(),
            applied_thrusts: logged.applied_thrusts.to_array(),
            applied_filter_state: logged.applied_filter_state.to_array(),
        };
        let digests = pattern.digests[tick as usize];
        let mut signals = SignalDigest::new(tick);
        if pattern.observer_steps[tick as usize] {
            estimate = observer.update(&wire.state(), &wire.applied_thrusts);
            check_estimate(tick, estimates[tick as usize].as_ref(), &estimate, false, &mut signals, &mut differs);
            side.estimates += 1;
        }
        let at = TickInputs { tick, sim_time: logged.header.sim_time, sensors: &wire, estimate: &estimate, digests: &digests };
        side.commands += generation_commands(pattern, &mut controllers, false, &at, &mut signals, &mut differs, &mut commands)? as u64;
        check_signals(tick, &digests, signals, &mut differs);
    }
    side.first_difference = first_difference;
    Ok(side)
}

/// The samples `log` holds only as digests (`[record] sample_every`), restored: the flight is
/// re-run with its own configuration (`config`), laws and timing, every recomputed sample is
/// checked against the logged one or its digest, and each the log lacks is put in, so that the
/// record holds sensors, truth, estimates and commands at every tick it covers, as if the log
/// had held them all. `each` sees every re-run tick. A log whose re-run differs from it anywhere
/// is refused, naming the tick: its digests do not stand for anything this program computes.
/// Restored messages carry no wall-clock stamps (their headers' times are 0).
pub fn restore(config: &Config, log: &mut FlightRecord, mut each: impl FnMut(&ReplayTick)) -> Result<(), ReplayError> {
    let pattern = Pattern::of(log, None)?;
    let ticks_of = |ticks: &mut dyn Iterator<Item = u64>| -> Vec<bool> {
        let mut held = vec![false; pattern.ticks as usize];
        for k in ticks.filter(|k| *k < pattern.ticks) {
            held[k as usize] = true;
        }
        held
    };
    let held_sensors = ticks_of(&mut log.sensors.iter().map(|m| m.header.tick));
    let held_truth = ticks_of(&mut log.truth.iter().map(|m| m.header.tick));
    let held_estimate = ticks_of(&mut log.estimate.iter().map(|m| m.header.tick));
    let (mut sensors, mut truth, mut estimates, mut commands) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let outcome = replay(config, log, &pattern, None, |t| {
        each(t);
        let k = t.header.tick as usize;
        if !held_sensors[k] {
            sensors.push(pb::Sensors::of(&t.header, t.sensors));
        }
        if !held_truth[k] {
            truth.push(pb::Truth::of(&t.header, &Truth::of(t.sample)));
        }
        if let (Some(disturbance), false) = (t.estimate, held_estimate[k]) {
            estimates.push(pb::Estimate::of(&t.header, &controller::wire::Estimate { disturbance }));
        }
        for (generation, command) in t.commands {
            if pattern.command(t.header.tick, *generation).is_none() {
                commands.push(pb::Command::of(&Header { generation: *generation, ..t.header }, command));
            }
        }
    })?;
    if let Some((tick, how)) = outcome.first_difference {
        return Err(ReplayError::Unreplayable(format!(
            "its re-run differs from it at tick {tick} ({how}), so the samples it holds as digests cannot be restored"
        )));
    }
    fn merge<M>(logged: &mut Vec<M>, restored: Vec<M>, key: impl Fn(&M) -> (u64, u64)) {
        logged.extend(restored);
        logged.sort_by_key(key);
    }
    merge(&mut log.sensors, sensors, |m| (m.header.tick, 0));
    merge(&mut log.truth, truth, |m| (m.header.tick, 0));
    merge(&mut log.estimate, estimates, |m| (m.header.tick, 0));
    merge(&mut log.command, commands, |m| (m.header.tick, m.header.generation));
    Ok(())
}

/// The flight log at `path` with every tick's samples: read, and where it holds some as digests
/// (`[record] sample_every`), [`restore`]d with the configuration it carries. What every
/// reader that needs each tick's samples reads (`kestrel report`, `--play`).
pub fn read_each_tick(path: &std::path::Path) -> Result<FlightRecord, ReplayError> {
    read_whole(path, false, |_| {})
}

/// The flight log at `path` read, and re-run (always, or only where it holds digests unless
/// `rerun`) to [`restore`] its samples; `each` sees every re-run tick.
pub fn read_whole(path: &std::path::Path, rerun: bool, each: impl FnMut(&ReplayTick)) -> Result<FlightRecord, ReplayError> {
    let mut log = crate::flight_log::read(path).map_err(|e| ReplayError::Unreplayable(e.to_string()))?;
    if rerun || log.holds_digests() {
        restore_by_its_config(&mut log, each)
            .map_err(|e| ReplayError::Unreplayable(format!("{}: cannot restore its samples: {e}", path.display())))?;
    }
    Ok(log)
}

/// [`restore`] `log` with the configuration it carries, which it returns: what `kestrel
/// report`, `--play` and an open-loop replay read, each tick's samples.
pub fn restore_by_its_config(log: &mut FlightRecord, each: impl FnMut(&ReplayTick)) -> Result<Config, ReplayError> {
    let info = crate::flight_log::FlightInfo::of(log)
        .map_err(ReplayError::Unreplayable)?
        .ok_or_else(|| ReplayError::Unreplayable("the log carries no configuration to re-run it with".into()))?;
    let config = Config::from_toml(&info.config, "the configuration in the flight log")?;
    restore(&config, log, each)?;
    Ok(config)
}

/// What a controller did on the logged streams alone, against what the flight applied.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoop {
    /// Ticks at which the plant applied a generation's command on time: the ones compared.
    pub compared: u64,
    /// Of them, those where the law's command differs from the applied one.
    pub differing: u64,
    /// The largest thrust difference, N.
    pub largest_difference: f64,
    /// The first differing tick, and how.
    pub first: Option<(u64, String)>,
}

/// Set each tick's command of `commands` (None: the controller gave none) against the command
/// the plant applied on time at that tick, if it applied one.
pub fn against_applied(pattern: &Pattern, mut commands: impl FnMut(u64, u64) -> Option<[f64; 4]>) -> OpenLoop {
    let mut result = OpenLoop { compared: 0, differing: 0, largest_difference: 0.0, first: None };
    for (tick, how) in (0..pattern.ticks).zip(&pattern.applied) {
        let Ledgered::Served(generation) = *how else { continue };
        let Some(logged) = pattern.command(tick, generation) else { continue };
        let logged_thrusts = logged.thrusts.to_array();
        result.compared += 1;
        let Some(thrusts) = commands(tick, generation) else {
            result.differing += 1;
            result.first.get_or_insert((tick, "no command".into()));
            continue;
        };
        if let Some(how) = differing(&THRUSTS[..4], &logged_thrusts, &thrusts) {
            result.differing += 1;
            let largest = logged_thrusts.iter().zip(&thrusts).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            result.largest_difference = result.largest_difference.max(largest);
            result.first.get_or_insert((tick, how));
        }
    }
    result
}

/// Drive `substitute`'s law, in every generation's place and on the ticks it stepped, with the
/// logged sensors and estimates (no plant), and set its commands against the commands the
/// plant applied on time.
pub fn open_loop(log: &FlightRecord, pattern: &Pattern, substitute: &Substitute) -> Result<OpenLoop, ReplayError> {
    let sensors: HashMap<u64, &pb::Sensors> = log.sensors.iter().map(|s| (s.header.tick, s)).collect();
    let estimates: HashMap<u64, [f64; 4]> = log.estimate.iter().map(|e| (e.header.tick, e.to_array())).collect();
    let mut controllers = controllers(pattern, Some(substitute));
    let mut computed: HashMap<(u64, u64), [f64; 4]> = HashMap::with_capacity(pattern.ticks as usize);
    for tick in 0..pattern.ticks {
        let Some(s) = sensors.get(&tick) else {
            return Err(ReplayError::Unreplayable(format!("the log lacks sensors[{tick}]")));
        };
        let f = &s.applied_filter_state;
        let wire =
            Sensors { measured: s.measured.to_array(), applied_thrusts: s.applied_thrusts.to_array(), applied_filter_state: f.to_array() };
        for (g, controller) in pattern.generations.iter().zip(controllers.iter_mut()) {
            if pattern.command(tick, g.generation).is_none() {
                continue;
            }
            let Some(controller) = controller else { continue };
            let Some(estimate) = estimates.get(&tick) else {
                return Err(ReplayError::Unreplayable(format!(
                    "the log lacks estimate[{tick}], which generation {} stepped on",
                    g.generation
                )));
            };
            let command = controller.answer(&pattern.parameters, g, tick, s.header.sim_time, &wire, estimate);
            computed.insert((tick, g.generation), command.thrusts);
        }
    }
    Ok(against_applied(pattern, |tick, generation| computed.get(&(tick, generation)).copied()))
}
