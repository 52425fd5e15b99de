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

/// The flight's timing as its log holds it, what is flight-wide of it: how many ticks replay,
/// the generations, the parameter changes and the ticks where the safe command began. What
/// each tick holds (its ledger row, so what the plant applied; its logged samples) a replay
/// reads tick by tick from a [`TickSource`].
#[derive(Debug, Clone)]
pub struct Pattern {
    /// Ticks the log lets replay: each has its ledger row and its truth (or the truth's digest).
    pub ticks: u64,
    pub generations: Vec<Generation>,
    /// Why the log does not let the whole flight replay, if it does not.
    pub short: Option<String>,
    /// The parameters changed in flight (`kestrel set`), in tick order: each generation takes
    /// those due at a tick before it steps it, as its process did.
    pub parameters: Vec<ParameterChange>,
    /// The ticks at which the plant said the safe command began.
    safe_starts: Vec<u64>,
    /// The log holds the truth message of tick `ticks`: the sample the plant drew and found
    /// diverged (docs/model.md §14), if the flight ended so.
    truth_at_end: bool,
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
    /// The pattern of `log` (a record read whole, or a [`crate::flight_log::LogIndex`]'s facts:
    /// what it needs is the events, the metadata and the coverage), whose flight ran
    /// `flight_ticks` ticks (the plant's report; None when there is none).
    pub fn of(log: &FlightRecord, flight_ticks: Option<u64>) -> Result<Self, ReplayError> {
        let infos = ControllerInfo::all(log).map_err(ReplayError::Unreplayable)?;
        let coverage = &log.coverage;
        // A tick's truth is in the log as a message, or as its digest in the ledger row.
        let logged_ticks = coverage.last_truth().map_or(0, |k| k + 1);
        let mut ticks = flight_ticks.unwrap_or(logged_ticks).min(logged_ticks);
        let mut short = match (&log.partial, flight_ticks) {
            (Some(partial), _) => Some(format!("the log ends at tick {} ({})", ticks.saturating_sub(1), partial.why)),
            (None, None) => Some(format!("the plant gave no report; the log holds {logged_ticks} ticks")),
            (None, Some(flown)) if logged_ticks < flown => Some(format!("the log holds {logged_ticks} of the {flown} ticks flown")),
            _ => None,
        };
        if let Some(k) = (0..ticks).find(|k| !coverage.ledger.contains(*k)) {
            short = Some(format!("the log has no ledger row of tick {k} (the monitor did not finish it)"));
            ticks = k;
        }
        // The plant publishes its truth every tick: one the log lacks is a hole the monitor left
        // (it fell more than its buffers behind), and the replay ends there as at a log's end.
        if let Some(k) = (0..ticks).find(|k| !coverage.holds_truth(*k)) {
            short = Some(format!("the log has no truth of tick {k} (the monitor lost it: a hole in the record)"));
            ticks = k;
        }
        let safe_starts: Vec<u64> =
            log.events.iter().filter(|e| AckKind::try_from(e.kind) == Ok(AckKind::SafeCommand)).map(|e| e.tick).collect();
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
        let mut parameters: Vec<ParameterChange> = log
            .events
            .iter()
            .filter(|e| AckKind::try_from(e.kind) == Ok(AckKind::ParameterSet))
            .map(|e| ParameterChange { tick: e.tick, index: e.count, value: e.value })
            .collect();
        // A set's changes share their tick and never an index; sets never share a tick.
        parameters.sort_by_key(|c| c.tick);
        let truth_at_end = short.is_none() && coverage.truth.contains(ticks);
        Ok(Pattern { ticks, generations, short, parameters, safe_starts, truth_at_end })
    }

    /// What the plant applied at a tick, by its ledger row and the events.
    pub fn applied(&self, logged: &LoggedTick) -> Result<Ledgered, ReplayError> {
        let Some(row) = &logged.row else {
            return Err(ReplayError::Unreplayable(format!("the log has no ledger row of tick {}", logged.tick)));
        };
        match row.applied_generation {
            Some(generation) if !row.missed => {
                if !self.generations.iter().any(|g| g.generation == generation) {
                    return Err(ReplayError::Unreplayable(format!(
                        "the plant applied generation {generation}'s command at tick {}, and the log has no record of generation {generation}",
                        logged.tick
                    )));
                }
                Ok(Ledgered::Served(generation))
            }
            _ => Ok(Ledgered::Missed { safe_begins: self.safe_starts.contains(&logged.tick) }),
        }
    }
}

/// What the log holds of one tick, as a replay reads it.
#[derive(Debug, Clone, Default)]
pub struct LoggedTick {
    pub tick: u64,
    /// Its ledger row (every tick a [`Pattern`] lets replay has one).
    pub row: Option<pb::DeadlineLedger>,
    pub sensors: Option<pb::Sensors>,
    pub truth: Option<pb::Truth>,
    pub estimate: Option<pb::Estimate>,
    /// Every command of the tick the log holds, in file order.
    pub commands: Vec<pb::Command>,
}

impl LoggedTick {
    /// What the ledger row carries for the samples the log does not hold.
    pub fn digests(&self) -> TickDigests {
        self.row.as_ref().map(TickDigests::of).unwrap_or_default()
    }

    /// The observer published the tick's estimate (the log holds it, or its digest).
    pub fn observer_stepped(&self) -> bool {
        self.estimate.is_some() || self.digests().estimated
    }

    /// The logged command of `generation` (the last, should the log hold two).
    pub fn command(&self, generation: u64) -> Option<&pb::Command> {
        self.commands.iter().rev().find(|c| c.header.generation == generation)
    }
}

/// The ticks of a flight's log, one at a time, in increasing order: from a record read whole
/// ([`RecordTicks`]) or streamed from the file in bounded memory ([`StreamedTicks`]).
pub trait TickSource {
    /// What the log holds of `tick`: ticks are asked in increasing order (the same one again
    /// is allowed, an earlier one is not).
    fn logged(&mut self, tick: u64) -> Result<&LoggedTick, ReplayError>;
}

/// The ticks of a record read whole.
pub struct RecordTicks<'a> {
    log: &'a FlightRecord,
    /// Per tick, the index of its message in the record's list of each single-message topic
    /// (ledger, sensors, truth, estimate; the last one when there are two), or `NONE`.
    index: Vec<[u32; 4]>,
    /// The record's commands, by tick (file order within a tick), and how far the ticks asked
    /// so far have taken them.
    commands: Vec<u32>,
    next_command: usize,
    current: LoggedTick,
    asked: Option<u64>,
}

impl<'a> RecordTicks<'a> {
    const NONE: u32 = u32::MAX;

    pub fn new(log: &'a FlightRecord) -> Self {
        let ticks = [
            log.ledger.iter().map(|m| m.tick).max(),
            log.sensors.iter().map(|m| m.header.tick).max(),
            log.truth.iter().map(|m| m.header.tick).max(),
            log.estimate.iter().map(|m| m.header.tick).max(),
        ]
        .into_iter()
        .flatten()
        .max()
        .map_or(0, |k| k + 1);
        let mut index = vec![[Self::NONE; 4]; ticks as usize];
        let mut put = |slot: usize, each: &mut dyn Iterator<Item = u64>| {
            for (i, tick) in each.enumerate() {
                index[tick as usize][slot] = i as u32;
            }
        };
        put(0, &mut log.ledger.iter().map(|m| m.tick));
        put(1, &mut log.sensors.iter().map(|m| m.header.tick));
        put(2, &mut log.truth.iter().map(|m| m.header.tick));
        put(3, &mut log.estimate.iter().map(|m| m.header.tick));
        let mut commands: Vec<u32> = (0..log.command.len() as u32).collect();
        commands.sort_by_key(|i| log.command[*i as usize].header.tick);
        Self { log, index, commands, next_command: 0, current: LoggedTick::default(), asked: None }
    }
}

impl TickSource for RecordTicks<'_> {
    fn logged(&mut self, tick: u64) -> Result<&LoggedTick, ReplayError> {
        if self.asked == Some(tick) {
            return Ok(&self.current);
        }
        debug_assert!(self.asked.is_none_or(|asked| asked < tick), "ticks are asked in increasing order");
        self.asked = Some(tick);
        let log = self.log;
        let at = self.index.get(tick as usize).copied().unwrap_or([Self::NONE; 4]);
        let pick = |i: u32| (i != Self::NONE).then_some(i as usize);
        self.current.tick = tick;
        self.current.row = pick(at[0]).map(|i| log.ledger[i]);
        self.current.sensors = pick(at[1]).map(|i| log.sensors[i]);
        self.current.truth = pick(at[2]).map(|i| log.truth[i]);
        self.current.estimate = pick(at[3]).map(|i| log.estimate[i]);
        self.current.commands.clear();
        while let Some(&i) = self.commands.get(self.next_command) {
            let command = &log.command[i as usize];
            if command.header.tick > tick {
                break;
            }
            if command.header.tick == tick {
                self.current.commands.push(*command);
            }
            self.next_command += 1;
        }
        Ok(&self.current)
    }
}

/// The ticks of a log streamed from its file: a thread reads and decodes its chunks in order
/// and hands them over a few hundred ticks at a time, a chunk or two ahead of the replay, so
/// that what is held at once is a few chunks (a chunk is one simulated second) whatever the
/// flight's length. Tick k is handed over once every chunk whose least tick is k or less has
/// been read ([`crate::flight_log::ChunkSpan`]): all of its messages, however late the monitor
/// logged them.
pub struct StreamedTicks {
    batches: Option<std::sync::mpsc::Receiver<Result<TickBatch, ReplayError>>>,
    reader: Option<std::thread::JoinHandle<()>>,
    /// The ticks handed over last, from `batch.first`.
    batch: TickBatch,
    /// A tick after every tick the reader hands over.
    empty: LoggedTick,
}

/// Consecutive ticks, from `first`.
#[derive(Default)]
struct TickBatch {
    first: u64,
    ticks: Vec<LoggedTick>,
}

impl StreamedTicks {
    /// Batches handed over ahead of the replay.
    const AHEAD: usize = 2;

    /// The ticks of the log `index` checked, up to `last` (later messages are left unread).
    pub fn new(index: &crate::flight_log::LogIndex, last: u64) -> Result<Self, ReplayError> {
        let chunks = index.chunks().map_err(|e| ReplayError::Unreplayable(e.to_string()))?;
        let spans = index.chunks.clone();
        let (send, receive) = std::sync::mpsc::sync_channel(Self::AHEAD);
        let reader = std::thread::Builder::new()
            .name("log-reader".into())
            .spawn(move || {
                if let Err(e) = Self::read(chunks, &spans, last, &send) {
                    let _ = send.send(Err(e));
                }
            })
            .map_err(|e| ReplayError::Unreplayable(format!("cannot start the thread that reads the log: {e}")))?;
        Ok(Self { batches: Some(receive), reader: Some(reader), batch: TickBatch::default(), empty: LoggedTick::default() })
    }

    /// The reader's thread: each chunk's messages put in their ticks' places, and the ticks no
    /// later chunk has a message of sent. Stops when nobody receives.
    fn read(
        mut chunks: crate::flight_log::Chunks,
        spans: &[crate::flight_log::ChunkSpan],
        last: u64,
        send: &std::sync::mpsc::SyncSender<Result<TickBatch, ReplayError>>,
    ) -> Result<(), ReplayError> {
        let mut window = TickBatch::default();
        let mut read = 0;
        while let Some((_, messages)) = chunks.next_chunk().map_err(|e| ReplayError::Unreplayable(e.to_string()))? {
            read += 1;
            window.take(messages, last);
            // Every tick before the next chunk's least is whole.
            let whole = spans[read..].iter().find_map(|span| span.least_tick).unwrap_or(u64::MAX);
            let n = whole.saturating_sub(window.first).min(window.ticks.len() as u64) as usize;
            if n > 0 {
                let rest = TickBatch { first: window.first + n as u64, ticks: window.ticks.split_off(n) };
                if send.send(Ok(std::mem::replace(&mut window, rest))).is_err() {
                    return Ok(());
                }
            }
        }
        Ok(())
    }
}

impl TickBatch {
    /// A chunk's messages into their ticks' places, up to tick `last`.
    fn take(&mut self, messages: FlightRecord, last: u64) {
        for m in messages.ledger {
            if let Some(t) = self.at(m.tick, last) {
                t.row = Some(m);
            }
        }
        for m in messages.sensors {
            if let Some(t) = self.at(m.header.tick, last) {
                t.sensors = Some(m);
            }
        }
        for m in messages.truth {
            if let Some(t) = self.at(m.header.tick, last) {
                t.truth = Some(m);
            }
        }
        for m in messages.estimate {
            if let Some(t) = self.at(m.header.tick, last) {
                t.estimate = Some(m);
            }
        }
        for m in messages.command {
            if let Some(t) = self.at(m.header.tick, last) {
                t.commands.push(m);
            }
        }
    }

    /// The place of `tick`, made if it is not yet (None before the batch or after `last`).
    fn at(&mut self, tick: u64, last: u64) -> Option<&mut LoggedTick> {
        if tick < self.first || tick > last {
            return None;
        }
        let i = (tick - self.first) as usize;
        while self.ticks.len() <= i {
            let tick = self.first + self.ticks.len() as u64;
            self.ticks.push(LoggedTick { tick, ..LoggedTick::default() });
        }
        Some(&mut self.ticks[i])
    }
}

impl TickSource for StreamedTicks {
    fn logged(&mut self, tick: u64) -> Result<&LoggedTick, ReplayError> {
        if tick < self.batch.first {
            return Err(ReplayError::Unreplayable(format!("tick {tick} asked after tick {}", self.batch.first)));
        }
        while tick >= self.batch.first + self.batch.ticks.len() as u64 {
            match self.batches.as_ref().and_then(|batches| batches.recv().ok()) {
                Some(batch) => self.batch = batch?,
                None => {
                    // The reader has ended: it read the whole log, or it panicked.
                    if let Some(reader) = self.reader.take() {
                        if reader.join().is_err() {
                            return Err(ReplayError::Unreplayable("the thread reading the log ended abnormally".into()));
                        }
                    }
                    // The log holds nothing of this tick or after.
                    self.empty = LoggedTick { tick, ..LoggedTick::default() };
                    return Ok(&self.empty);
                }
            }
        }
        Ok(&self.batch.ticks[(tick - self.batch.first) as usize])
    }
}

impl Drop for StreamedTicks {
    fn drop(&mut self) {
        // The reader stops at its next send once nobody receives.
        drop(self.batches.take());
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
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
    /// What the log holds of the tick.
    pub logged: &'a LoggedTick,
}

/// What a replay found.
#[derive(Debug, Clone)]
pub struct ReplayOutcome {
    /// Ticks replayed.
    pub ticks: u64,
    /// The truth of the sample the plant drew after the last tick replayed and found diverged,
    /// as the log writes it, when the flight ended so; the log's own is [`Self::logged_end_truth`].
    pub end_truth: Option<pb::Truth>,
    pub logged_end_truth: Option<pb::Truth>,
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

/// Re-run the flight whose log `ticks` reads (`config` its configuration) with the timing of
/// `pattern`, calling `record` at every tick. Without a substitute, every recomputed estimate
/// and command is set against the logged one (and each truth the log holds as a digest against
/// it); with one, it is a counterfactual. Either ends where the plant's divergence rule ends the
/// run.
pub fn replay(
    config: &Config,
    pattern: &Pattern,
    ticks: &mut impl TickSource,
    substitute: Option<&Substitute>,
    mut record: impl FnMut(&ReplayTick),
) -> Result<ReplayOutcome, ReplayError> {
    let mut sim = SimulatedPlant::new(config, &config.scenario())?;
    let mut observer = build_observer(config);
    let mut controllers = controllers(pattern, substitute);
    let mut held = HeldCommand::new(config);
    let mut applied_filter_state = [0.0; 4];
    let mut estimate = [0.0; 4];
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
        let logged = ticks.logged(tick)?;
        let header = Header { tick, sim_time: sample.time, ..Header::default() };
        let truth_sample = Truth::of(&sample);
        let digests = logged.digests();
        // Where the log holds the tick's samples as digests, each recomputed one is checked
        // against its digest; a logged sample, against itself.
        if let Some(logged) = digests.truth.filter(|_| substitute.is_none()) {
            if truth_digest_of(&truth_sample.record(tick, sample.time)) != logged {
                differs(tick, "the truth differs from the digest the log holds of it".into());
            }
        }
        let mut signals = SignalDigest::new(tick);
        let sensors = Sensors { measured: sample.measured.to_array(), applied_thrusts: sample.applied_thrusts, applied_filter_state };
        let stepped = logged.observer_stepped();
        if stepped {
            estimate = observer.update(&sample.measured, &sample.applied_thrusts);
            let logged_estimate = logged.estimate.map(|e| e.to_array());
            check_estimate(tick, logged_estimate.as_ref(), &estimate, substitute.is_some(), &mut signals, &mut differs);
        }
        let at = TickInputs { tick, sim_time: sample.time, sensors: &sensors, estimate: &estimate, logged, digests: &digests };
        generation_commands(pattern, &mut controllers, substitute.is_some(), &at, &mut signals, &mut differs, &mut commands)?;
        if substitute.is_none() {
            check_signals(tick, &digests, signals, &mut differs);
        }
        let (applied, how) = match pattern.applied(logged)? {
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
            logged,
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
    let ended_diverged = divergence.is_none() && pattern.truth_at_end;
    let (mut end_truth, mut logged_end_truth) = (None, None);
    if ended_diverged {
        match sim.sample()? {
            None => divergence = sim.divergence.take(),
            Some(sample) => {
                let header = Header { tick, sim_time: sample.time, ..Header::default() };
                end_truth = Some(pb::Truth::of(&header, &Truth::of(&sample)));
                logged_end_truth = ticks.logged(tick)?.truth;
                let last = held.last().copied();
                let thrusts = last.map_or(sample.applied_thrusts, |c| c.thrusts);
                divergence = sim.rules.check(&sample, &CommandMessage { thrusts, ..last.unwrap_or_default() }.to_command());
            }
        }
    }
    Ok(ReplayOutcome {
        ticks: tick,
        end_truth,
        logged_end_truth,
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
    logged: &'a LoggedTick,
    digests: &'a TickDigests,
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
    for (g, controller) in pattern.generations.iter().zip(controllers.iter_mut()) {
        let logged = at.logged.command(g.generation);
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
pub fn controller_side(config: &Config, pattern: &Pattern, ticks: &mut impl TickSource) -> Result<ControllerSide, ReplayError> {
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
        let logged = ticks.logged(tick)?;
        let Some(sensors) = &logged.sensors else {
            return Err(ReplayError::Unreplayable(format!(
                "the log has no sensors of tick {tick}: a flight whose plant cannot be re-run replays from its logged sensors, and the monitor lost these"
            )));
        };
        let wire = Sensors {
            measured: sensors.measured.to_array(),
            applied_thrusts: sensors.applied_thrusts.to_array(),
            applied_filter_state: sensors.applied_filter_state.to_array(),
        };
        let digests = logged.digests();
        let mut signals = SignalDigest::new(tick);
        if logged.observer_stepped() {
            estimate = observer.update(&wire.state(), &wire.applied_thrusts);
            let logged_estimate = logged.estimate.map(|e| e.to_array());
            check_estimate(tick, logged_estimate.as_ref(), &estimate, false, &mut signals, &mut differs);
            side.estimates += 1;
        }
        let at = TickInputs { tick, sim_time: sensors.header.sim_time, sensors: &wire, estimate: &estimate, logged, digests: &digests };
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
    let (mut sensors, mut truth, mut estimates, mut commands) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let outcome = replay(config, &pattern, &mut RecordTicks::new(log), None, |t| {
        each(t);
        if t.logged.sensors.is_none() {
            sensors.push(pb::Sensors::of(&t.header, t.sensors));
        }
        if t.logged.truth.is_none() {
            truth.push(pb::Truth::of(&t.header, &Truth::of(t.sample)));
        }
        if let (Some(disturbance), None) = (t.estimate, t.logged.estimate) {
            estimates.push(pb::Estimate::of(&t.header, &controller::wire::Estimate { disturbance }));
        }
        for (generation, command) in t.commands {
            if t.logged.command(*generation).is_none() {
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
pub fn against_applied(
    pattern: &Pattern,
    ticks: &mut impl TickSource,
    mut commands: impl FnMut(u64, u64) -> Option<[f64; 4]>,
) -> Result<OpenLoop, ReplayError> {
    let mut result = OpenLoop { compared: 0, differing: 0, largest_difference: 0.0, first: None };
    for tick in 0..pattern.ticks {
        let logged_tick = ticks.logged(tick)?;
        let Ledgered::Served(generation) = pattern.applied(logged_tick)? else { continue };
        let Some(logged) = logged_tick.command(generation) else { continue };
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
    Ok(result)
}

/// Drive `substitute`'s law, in every generation's place and on the ticks it stepped, with the
/// logged sensors and estimates (no plant), and set its commands against the commands the
/// plant applied on time.
pub fn open_loop(log: &FlightRecord, pattern: &Pattern, substitute: &Substitute) -> Result<OpenLoop, ReplayError> {
    let mut controllers = controllers(pattern, Some(substitute));
    let mut computed: HashMap<(u64, u64), [f64; 4]> = HashMap::with_capacity(pattern.ticks as usize);
    let mut ticks = RecordTicks::new(log);
    for tick in 0..pattern.ticks {
        let logged = ticks.logged(tick)?;
        let Some(s) = &logged.sensors else {
            return Err(ReplayError::Unreplayable(format!("the log lacks sensors[{tick}]")));
        };
        let f = &s.applied_filter_state;
        let wire =
            Sensors { measured: s.measured.to_array(), applied_thrusts: s.applied_thrusts.to_array(), applied_filter_state: f.to_array() };
        for (g, controller) in pattern.generations.iter().zip(controllers.iter_mut()) {
            if logged.command(g.generation).is_none() {
                continue;
            }
            let Some(controller) = controller else { continue };
            let Some(estimate) = logged.estimate.map(|e| e.to_array()) else {
                return Err(ReplayError::Unreplayable(format!(
                    "the log lacks estimate[{tick}], which generation {} stepped on",
                    g.generation
                )));
            };
            let command = controller.answer(&pattern.parameters, g, tick, s.header.sim_time, &wire, &estimate);
            computed.insert((tick, g.generation), command.thrusts);
        }
    }
    against_applied(pattern, &mut RecordTicks::new(log), |tick, generation| computed.get(&(tick, generation)).copied())
}
