//! The monitor role (docs/architecture.md, "Timing and the deadline ledger", "What a run leaves
//! behind"): subscribes to every channel, joins the messages by tick, and keeps the deadline
//! ledger — plant wake-up lateness, each hop, each stage, end to end and data age — with misses
//! split into platform and runtime misses, the tracking error of docs/model.md, section 16,
//! from `truth`, and digests of the truth and applied-command streams. It polls the channels
//! off the real-time core and never waits on the loop: in `realtime` the publishers drop what
//! it cannot take and it counts the gaps; in `lockstep` back-pressure keeps its record complete.

use std::fs::File;
use std::path::Path;
use std::time::Duration;

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::Command;
use plant::{Digest, State};
use runtime::channel::{IpcError, Namespace, Node, Receiver};
use runtime::clock::Mode;
use runtime::fault::{Fault, FaultAction, FaultSchedule};
use runtime::host_noise::{host_time, Gap, HostTime, NoiseProbe};
use runtime::ledger::{Ledger, LedgerSummary, Stage};
use runtime::pipeline::{budget_ns, FIRST_GENERATION};
use runtime::placement::RolePlacement;
use runtime::protocol::{AckKind, ControlAck, ControlRequest, RequestKind, CONTROL, CONTROL_ACK};
use runtime::role::{say_ready, say_status, RoleArgs};
use runtime::wire::{Flag, Header};
use serde::{Deserialize, Serialize};

use crate::channels::{Truth, COMMAND, ESTIMATE, SENSORS, TRUTH};
use crate::config::RecordConfig;
use crate::flight_log::{
    controller_metadata, truth_digest_of, ControllerInfo, FinishedTick, FlightInfo, FlightLog, FlightLogError, SignalDigest, Source,
    TickDigests, FLIGHT_METADATA,
};
use crate::live::Live;
use crate::metrics::{tracking_errors, TrackedErrors, TrackingMetrics};
use crate::trajectory;

/// Ticks the join ring holds; far more than any consumer lags in practice.
const RING: usize = 4096;
/// Ticks the monitor waits for a late message of a tick before it counts it as dropped.
const GRACE: u64 = 50;
/// How often the monitor drains the channels.
const POLL: Duration = Duration::from_millis(1);
/// How long a finished tick waits for the host-noise probe to wake after it (a probe starved
/// that long by the pipeline is itself the news: the tick is finished with what it saw).
const PROBE_PATIENCE_NS: u64 = 20_000_000;
/// Unexplained runtime misses the report lists one by one (the count has them all).
const UNEXPLAINED_LISTED: usize = 1000;

/// Samples the monitor never received, per channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dropped {
    /// Of `sensors`.
    pub sensors: u64,
    /// Of `truth`.
    pub truth: u64,
    /// Of `estimate`.
    pub estimate: u64,
    /// Of `command` (a command never sent for a missed tick is a miss, not a drop).
    pub command: u64,
}

impl Dropped {
    /// Every sample dropped.
    pub fn total(&self) -> u64 {
        self.sensors + self.truth + self.estimate + self.command
    }
}

/// What the monitor saw, for the report.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MonitorReport {
    /// Ticks finished.
    pub ticks: u64,
    /// The deadline ledger.
    pub ledger: LedgerSummary,
    /// Ticks whose command missed its deadline.
    pub misses: u64,
    /// Of them, those whose plant woke after the budget (docs/architecture.md §5).
    pub platform_misses: u64,
    /// Those the host explains: the chain, less the time the host held the plant's core,
    /// would have met the deadline ([`runtime::host_noise`]).
    #[serde(default)]
    pub host_misses: u64,
    /// The others: the graph's own (unexplained).
    pub runtime_misses: u64,
    /// The first unexplained runtime misses, with the tick's per-hop breakdown.
    #[serde(default)]
    pub unexplained: Vec<UnexplainedMiss>,
    /// Whether host noise was measured, and how.
    #[serde(default)]
    pub host_noise: HostNoiseFacts,
    /// Ticks of every miss, in order.
    pub miss_ticks: Vec<u64>,
    /// Samples never received.
    pub dropped: Dropped,
    /// E_RMS per tracked channel.
    pub tracking_rms: TrackedErrors,
    /// E_MAX per tracked channel.
    pub tracking_max: TrackedErrors,
    /// Fraction of tracked ticks at which the applied command's mixer saturated.
    pub saturation: f64,
    /// The digest of every truth sample received.
    pub truth_digest: String,
    /// The digest of every applied command as the monitor reconstructs it.
    pub command_digest: String,
    /// Its segment of the flight's records (1 for the first; a restarted monitor writes the
    /// next).
    pub segment: u32,
    /// The first tick it finished (0 for the first segment).
    pub first_tick: u64,
    /// It saw the plant's STOP (otherwise it ended on the supervisor's notice, and the last
    /// tick's applied thrusts are unknown).
    pub stop_seen: bool,
    /// The first error writing its records (a full disk): the records end there, the flight
    /// went on.
    pub record_error: Option<String>,
    /// The deadline ledger of each slice between the plant's pauses (`--pause-every`: the
    /// bench's interleaved slices, docs/architecture.md §5), in tick order; empty when the
    /// plant never paused.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub slices: Vec<SliceLedger>,
    /// Its process id.
    pub pid: u32,
}

/// A runtime miss that neither a late plant nor the host explains: the tick and what each hop
/// and stage of its chain took, ns (0: not stamped — the message never came).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct UnexplainedMiss {
    pub tick: u64,
    /// The plant's wake-up lateness.
    pub plant_wake_lateness_ns: u64,
    pub stage_plant_ns: u64,
    pub hop_plant_to_observer_ns: u64,
    pub stage_observer_ns: u64,
    pub hop_observer_to_controller_ns: u64,
    pub stage_controller_ns: u64,
    /// The scheduled wake-up to the active command's publish (0: never published).
    pub command_published_after_ns: u64,
    /// The host noise within the chain.
    pub host_noise_ns: u64,
}

/// Whether the monitor measured host noise on the plant's core ([`runtime::host_noise`]).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct HostNoiseFacts {
    /// The probe ran for the whole flight.
    pub measured: bool,
    /// Why not, when it did not.
    pub why_not: Option<String>,
    /// Its core and priority, as `--placement`/`--priority` name them.
    pub placement: Option<String>,
    /// Its period, ns.
    pub period_ns: u64,
    /// Gaps it lost to a full queue (the measure is short of them).
    pub lost_gaps: u64,
}

/// The deadline ledger of one slice of a flight: the ticks from one pause of the plant to the
/// next (or to the end).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct SliceLedger {
    /// Its first tick (the tick the plant paused before).
    pub first_tick: u64,
    /// Ticks finished in it.
    pub ticks: u64,
    /// Its misses.
    pub misses: u64,
    /// Of them, those whose plant woke after the budget.
    pub platform_misses: u64,
    /// Those the host explains ([`MonitorReport::host_misses`]).
    #[serde(default)]
    pub host_misses: u64,
    /// Its distributions.
    pub ledger: LedgerSummary,
}

/// The slice being recorded, and the pauses the plant has announced.
struct Slices {
    /// The ticks the plant paused before, in order (from its `Paused` acknowledgements, which
    /// it sends before the tick's sensors: known here before the tick is finished).
    starts: Vec<u64>,
    ledger: Ledger,
    current: Option<SliceLedger>,
    done: Vec<SliceLedger>,
}

impl Slices {
    fn new() -> Self {
        Self { starts: Vec::with_capacity(1024), ledger: Ledger::new(), current: None, done: Vec::with_capacity(1024) }
    }

    /// A pause before `tick`.
    fn paused(&mut self, tick: u64) {
        if !self.starts.contains(&tick) {
            self.starts.push(tick);
            self.starts.sort_unstable();
        }
    }

    /// Tick `k` is finished with the ledger's `values` and its miss flags.
    fn finished(&mut self, k: u64, values: &[u64; Stage::COUNT], missed: bool, platform: bool, host: bool) {
        // The latest pause at or before k begins k's slice.
        let Some(&start) = self.starts.iter().rev().find(|&&s| s <= k) else { return };
        if self.current.is_none_or(|c| c.first_tick != start) {
            self.close();
            self.current = Some(SliceLedger {
                first_tick: start,
                ticks: 0,
                misses: 0,
                platform_misses: 0,
                host_misses: 0,
                ledger: LedgerSummary::default(),
            });
        }
        if let Some(current) = &mut self.current {
            current.ticks += 1;
            current.misses += u64::from(missed);
            current.platform_misses += u64::from(missed && platform);
            current.host_misses += u64::from(host);
        }
        self.ledger.record_tick(values);
    }

    /// The slice being recorded is over.
    fn close(&mut self) {
        if let Some(mut slice) = self.current.take() {
            slice.ledger = self.ledger.summary();
            self.done.push(slice);
        }
        self.ledger.reset();
    }
}

/// The live view's figures.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Status {
    pub tick: u64,
    pub misses: u64,
    pub platform_misses: u64,
    #[serde(default)]
    pub host_misses: u64,
    pub runtime_misses: u64,
    pub end_to_end_p99_ns: u64,
    pub position_error: f64,
}

/// Controller generations publishing at once: the active one, the pending swaps' shadows and a
/// standby.
const COMMAND_GENERATIONS: usize = runtime::inbox::MAX_SHADOWS + 2;

/// One tick's messages as they arrive.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    tick: u64,
    sensors: Option<(Header, Sensors)>,
    truth: Option<(Header, Truth)>,
    estimate: Option<(Header, Estimate)>,
    /// Commands of up to [`COMMAND_GENERATIONS`] generations (the active one, shadows, a standby).
    commands: [Option<(Header, CommandMessage)>; COMMAND_GENERATIONS],
    /// The active generation's command, chosen when the tick is finished.
    command: Option<(Header, CommandMessage)>,
}

impl Slot {
    fn command_of(&self, generation: u64) -> Option<(Header, CommandMessage)> {
        self.commands.iter().flatten().find(|(h, _)| h.generation == generation).copied()
    }

    /// Keep the command; false when the slot already holds as many generations as it can.
    fn store_command(&mut self, header: Header, command: CommandMessage) -> bool {
        let free = self.commands.iter().position(|c| c.is_none_or(|(h, _)| h.generation == header.generation));
        if let Some(i) = free {
            self.commands[i] = Some((header, command));
        }
        free.is_some()
    }
}

/// Where a tick's chain ends ([`Monitor::chain_end`]).
#[derive(Debug, Clone, Copy)]
struct ChainEnd {
    scheduled_ns: u64,
    end_ns: u64,
    /// False when no command told where it ended (the deadline stands in).
    measured: bool,
}

/// The window a tick's host noise is measured over ([`Monitor::chain_window`]).
#[derive(Debug, Clone, Copy)]
struct ChainWindow {
    start_ns: u64,
    end_ns: u64,
    measured: bool,
}

impl ChainWindow {
    /// The window of a tick whose chain is `chain`, after the previous tick's window
    /// `previous` (start, end): from the tick's scheduled wake-up, or from where the previous
    /// one began when that one was still running then (the roles take ticks in order).
    fn after(previous: (u64, u64), chain: ChainEnd) -> ChainWindow {
        let start_ns = if previous.1 > chain.scheduled_ns { previous.0 } else { chain.scheduled_ns };
        ChainWindow { start_ns, end_ns: chain.end_ns, measured: chain.measured }
    }

    /// Whether a miss with this window is the host's: its end was measured, and the chain's own
    /// time — the window less `host_at_most_ns`, the most the host can have held the core in
    /// it — fits between the window's start and `deadline_ns`.
    fn explained_by_host(&self, deadline_ns: u64, host_at_most_ns: u64) -> bool {
        self.measured && (self.end_ns - self.start_ns).saturating_sub(host_at_most_ns) <= deadline_ns.saturating_sub(self.start_ns)
    }
}

/// The end of tick `slot`'s chain (docs/architecture.md §5): the active command's publish;
/// when it never came, the publish of the next command of `generation` (the one active at the
/// tick) that `ring` holds up to `latest_tick` — the controller takes ticks in order, so it was
/// done with this one by then: a later bound than the true end, which only adds to the chain's
/// own time — or, when none came either, the deadline, not measured.
fn chain_end(ring: &[Slot], slot: &Slot, generation: u64, latest_tick: u64, budget_ns: u64) -> Option<ChainEnd> {
    let (sensors, _) = slot.sensors?;
    let next_command = || {
        let k = slot.tick;
        (k + 1..=latest_tick.min(k + ring.len() as u64 - 1))
            .map(|tick| (tick, &ring[(tick % ring.len() as u64) as usize]))
            .filter(|(tick, held)| held.tick == *tick)
            .find_map(|(_, held)| held.command_of(generation))
    };
    let (end_ns, measured) = match slot.command.or_else(next_command) {
        Some((command, _)) => (command.publish_ns.max(sensors.scheduled_ns), true),
        None => (sensors.scheduled_ns + budget_ns, false),
    };
    Some(ChainEnd { scheduled_ns: sensors.scheduled_ns, end_ns, measured })
}

/// The monitor's state between polls.
struct Monitor {
    ring: Vec<Slot>,
    next_to_finish: u64,
    ledger: Ledger,
    tracking: TrackingMetrics,
    truth_digest: Digest,
    command_digest: Digest,
    misses: u64,
    platform_misses: u64,
    host_misses: u64,
    unexplained: Vec<UnexplainedMiss>,
    miss_ticks: Vec<u64>,
    /// The host-noise probe on the plant's core, where it runs, and the gaps it handed over
    /// that later ticks may still need.
    probe: Option<NoiseProbe>,
    gaps: Vec<Gap>,
    host_noise: HostNoiseFacts,
    /// The budget B of a tick (docs/architecture.md §5).
    budget_ns: u64,
    /// The window of the last finished tick's chain ([`Monitor::chain_window`]).
    previous_chain: (u64, u64),
    dropped: Dropped,
    position_error: f64,
    trajectory: Option<csv::Writer<File>>,
    trajectory_path: std::path::PathBuf,
    histogram_path: std::path::PathBuf,
    flight_log: Option<FlightLog>,
    /// (tick, generation) of the latest switches the plant acknowledged, in order.
    activations: [(u64, u64); 8],
    activation_count: usize,
    /// The newest tick whose sensors arrived.
    latest_sensors_tick: u64,
    /// The command the plant applied last (held on a miss).
    last_applied_command: Option<CommandMessage>,
    /// The plant's STOP (its tick is the number of ticks applied) with the last applied thrusts.
    stop: Option<(Header, [f64; 4])>,
    /// The STOP came through the channels (not from the supervisor's notice).
    stop_seen: bool,
    /// A restarted monitor begins at the first tick it sees.
    waiting_for_first_tick: bool,
    first_tick: u64,
    segment: u32,
    /// The first error writing a record; nothing more is written after it.
    record_error: Option<String>,
    /// The faults planned for the monitor itself, done as it finishes their ticks.
    faults: FaultSchedule,
    /// Every planned fault of the flight, by tick, to log at its tick; the next one to log.
    planned_faults: Vec<(String, Fault)>,
    next_planned: usize,
    /// Where the supervisor writes each controller's setup and program.
    run_dir: std::path::PathBuf,
    /// The generations whose record ([`ControllerInfo`]) the log has, each with whether a
    /// replay recomputes its commands (a built-in law, or a remote role's stand-in).
    described: Vec<(u64, bool)>,
    /// The ledger by slice between the plant's pauses.
    slices: Slices,
}

/// The file beside `controller-N.toml` naming what ran with it: a law, or `exec PATH ARGS`.
pub fn program_file(run_dir: &Path, generation: u64) -> std::path::PathBuf {
    run_dir.join(format!("controller-{generation}.program"))
}

/// The record of controller `generation` from the files the supervisor wrote before it started.
fn controller_info(run_dir: &Path, generation: u64) -> ControllerInfo {
    let read = |path: std::path::PathBuf| {
        std::fs::read_to_string(&path).unwrap_or_else(|e| format!("unknown (cannot read {}: {e})", path.display()))
    };
    ControllerInfo {
        generation,
        program: read(program_file(run_dir, generation)),
        setup: read(run_dir.join(format!("controller-{generation}.toml"))),
    }
}

impl Monitor {
    fn slot(&mut self, tick: u64) -> &mut Slot {
        let index = (tick % RING as u64) as usize;
        let held = self.ring[index];
        if held.tick != tick {
            // A tick RING ahead of one never finished (a monitor far behind): the old tick's
            // messages go to the log now rather than never.
            if held.tick != u64::MAX && held.tick >= self.next_to_finish {
                self.log_messages(&held, true);
            }
            self.ring[index] = Slot { tick, ..Slot::default() };
        }
        &mut self.ring[index]
    }

    /// Whether a message of `tick` goes to the log as it comes: its tick is finished already
    /// (it came later than the grace the monitor gives).
    fn logs_on_arrival(&self, tick: u64) -> bool {
        tick < self.next_to_finish
    }

    /// A tick's messages into the flight log, in one order — sensors, truth, estimate, each
    /// generation's command — so that the log's chunks, which end at a tick's end, hold whole
    /// ticks and never overlap in time (docs/architecture.md §11). A generation's record goes
    /// first with its first command.
    ///
    /// Not `whole` (a finished tick between the log's samples, `[record] sample_every`): what a
    /// replay recomputes goes in as digests for the tick's ledger row instead — the truth, the
    /// estimate, and each command of a built-in law's generation. What it cannot recompute is
    /// logged all the same: an outside program's commands, a non-finite (refused) command, a
    /// generation past the row's bits.
    fn log_messages(&mut self, slot: &Slot, whole: bool) -> TickDigests {
        let Some(log) = &mut self.flight_log else { return TickDigests::default() };
        let mut signals = SignalDigest::new(slot.tick);
        let mut truth_digest = None;
        if whole {
            if let Some((header, sensors)) = &slot.sensors {
                log.sensors(header, sensors);
            }
            if let Some((header, truth)) = &slot.truth {
                log.truth(header, truth);
            }
            if let Some((header, estimate)) = &slot.estimate {
                log.estimate(header, estimate);
            }
        } else {
            truth_digest = slot.truth.map(|(header, truth)| truth_digest_of(&truth.record(header.tick, header.sim_time)));
            if let Some((_, estimate)) = &slot.estimate {
                signals.estimate(&estimate.disturbance);
            }
        }
        let mut commands: [Option<(Header, CommandMessage)>; COMMAND_GENERATIONS] = slot.commands;
        commands.sort_by_key(|c| c.map_or(u64::MAX, |(h, _)| h.generation));
        for (header, command) in commands.iter().flatten() {
            let generation = header.generation;
            if !self.described.iter().any(|(g, _)| *g == generation) {
                let info = controller_info(&self.run_dir, generation);
                let recomputed = toml::from_str(&info.setup).ok().and_then(|setup| crate::replay::law_of(&info.program, &setup)).is_some();
                self.described.push((generation, recomputed));
                log.metadata(&controller_metadata(generation), info.to_entries());
            }
            let recomputed = self.described.iter().any(|&(g, recomputed)| g == generation && recomputed);
            let finite = command.thrusts.iter().chain(&command.filter_state).all(|v| v.is_finite());
            if !whole && recomputed && finite && generation <= SignalDigest::GENERATIONS {
                signals.command(generation, &command.thrusts, &command.filter_state);
            } else {
                log.command(header, command);
            }
        }
        signals.finish(truth_digest)
    }

    /// Every tick of `ticks` the monitor holds and will never finish, in tick order: nothing
    /// that came is left out of the log. At the flight's end, those from the next to finish on
    /// (a shadow's command for the STOP's tick, say); for a restarted monitor, those before the
    /// first tick it finishes.
    fn log_held(&mut self, ticks: std::ops::Range<u64>) {
        let mut held: Vec<Slot> = self.ring.iter().filter(|s| s.tick != u64::MAX && ticks.contains(&s.tick)).copied().collect();
        held.sort_by_key(|s| s.tick);
        for slot in &held {
            self.log_messages(slot, true);
        }
    }

    /// Finish every tick whose successor's sensors (or the STOP) has arrived.
    fn finish_ready(&mut self) {
        loop {
            let k = self.next_to_finish;
            if self.waiting_for_first_tick || self.stop.is_some_and(|(stop, _)| k >= stop.tick) {
                return;
            }
            let next = self.ring[((k + 1) % RING as u64) as usize];
            let after = if next.tick == k + 1 { next.sensors } else { None };
            // sensors[k+1] was dropped (realtime, a monitor that fell behind): once later ticks
            // are in, or the flight has ended, tick k is finished without what only it carried
            // (the miss flags, the thrusts applied over k) instead of never.
            let given_up = self.stop.is_some() || self.latest_sensors_tick > k + 1 + GRACE;
            let applied_over_k = match (after, self.stop) {
                (Some((header, sensors)), _) => Some((header, sensors.applied_thrusts)),
                (None, Some((stop, thrusts))) if stop.tick == k + 1 => Some((stop, thrusts)),
                (None, _) if given_up => Some((Header { tick: k + 1, ..Header::default() }, [f64::NAN; 4])),
                _ => None,
            };
            let Some((next_header, applied)) = applied_over_k else { return };
            let mut slot = self.ring[(k % RING as u64) as usize];
            slot.command = slot.command_of(self.active_generation_at(k));
            // A late estimate or command of a missed tick still arrives after sensors[k+1]:
            // give it GRACE ticks before counting it as dropped (the STOP ends the wait).
            let complete = slot.tick == k
                && slot.sensors.is_some()
                && slot.truth.is_some()
                && slot.estimate.is_some()
                && (slot.command.is_some() || !next_header.has(Flag::MissedPrevious));
            if !complete && self.stop.is_none() && self.latest_sensors_tick < k + GRACE {
                return;
            }
            if slot.tick == k && self.stop.is_none() && self.waits_for_probe(&slot) {
                return;
            }
            self.finish(k, if slot.tick == k { slot } else { Slot { tick: k, ..Slot::default() } }, &next_header, &applied);
            self.next_to_finish += 1;
        }
    }

    /// Log the planned faults due by tick `k` (a restarted monitor skips those before its
    /// first tick: the report has them).
    fn log_planned_faults(&mut self, k: u64) {
        while let Some((role, fault)) = self.planned_faults.get(self.next_planned).cloned().filter(|(_, f)| f.tick <= k) {
            self.next_planned += 1;
            if fault.tick < self.first_tick {
                continue;
            }
            let (seconds, ticks) = match fault.action {
                FaultAction::Kill => (0.0, 0),
                FaultAction::Stop { ns } | FaultAction::Stall { ns } => (ns as f64 * 1e-9, 0),
                FaultAction::NonFinite { ticks } => (0.0, ticks.unwrap_or(0)),
            };
            if let Some(log) = &mut self.flight_log {
                log.fault(fault.tick, format!("fault: {} the {role}", fault.action.name()), seconds, ticks);
            }
        }
    }

    /// Note the first error writing a record; that record is closed (nothing more is written
    /// to it), and the monitor goes on with the others and its report.
    fn record_failed(&mut self, what: &str, error: impl std::fmt::Display) {
        self.record_error.get_or_insert_with(|| format!("{what}: {error}"));
    }

    fn finish(&mut self, k: u64, slot: Slot, next: &Header, applied: &[f64; 4]) {
        let whole = self.flight_log.as_ref().is_none_or(|log| log.holds_whole(k));
        let digests = self.log_messages(&slot, whole);
        self.log_planned_faults(k);
        self.faults.at_tick(k, false);
        let missed = next.has(Flag::MissedPrevious);
        self.ledger.begin_tick();
        let mut tracked = false;
        self.dropped.sensors += u64::from(slot.sensors.is_none());
        self.dropped.truth += u64::from(slot.truth.is_none());
        self.dropped.estimate += u64::from(slot.estimate.is_none());
        // A missed command may simply never have been sent; that is a miss, not a drop.
        self.dropped.command += u64::from(slot.command.is_none() && !missed);
        if missed {
            self.misses += 1;
            self.miss_ticks.push(k);
        }
        self.command_digest.record_command(k, applied);
        let ledger = &mut self.ledger;
        if let Some((sensors, _)) = &slot.sensors {
            ledger.record(Stage::PlantWakeLateness, sensors.wake_ns, sensors.scheduled_ns);
            ledger.record(Stage::StagePlant, sensors.publish_ns, sensors.wake_ns);
            if !missed {
                ledger.record(Stage::EndToEnd, next.previous_receive_ns, sensors.publish_ns);
                ledger.record(Stage::DataAge, next.previous_receive_ns, sensors.wake_ns);
            }
            if let Some((estimate, _)) = &slot.estimate {
                ledger.record(Stage::HopPlantToObserver, estimate.receive_ns, sensors.publish_ns);
                ledger.record(Stage::StageObserver, estimate.publish_ns, estimate.receive_ns);
                if let Some((command, _)) = &slot.command {
                    ledger.record(Stage::HopObserverToController, command.receive_ns, estimate.publish_ns);
                }
            }
        }
        if let Some((command, _)) = &slot.command {
            ledger.record(Stage::StageController, command.publish_ns, command.receive_ns);
            if !missed {
                ledger.record(Stage::HopControllerToPlant, next.previous_receive_ns, command.publish_ns);
            }
        }
        // The tick before a pause is finished only once sensors[k+1] comes after it: its lag
        // would be the pause's length, not the monitor's.
        if !self.slices.starts.contains(&(k + 1)) {
            ledger.record(Stage::MonitorLag, runtime::clock::monotonic_ns(), slot.sensors.map_or(0, |(h, _)| h.publish_ns));
        }
        let window = self.chain_window(&slot);
        let host_noise = window.as_ref().and_then(|w| self.host_noise_in(w));
        if let Some(time) = host_noise {
            self.ledger.record_duration(Stage::HostNoise, time.seen_ns);
        }
        let host_miss = missed
            && !next.has(Flag::PlatformMissPrevious)
            && window.as_ref().zip(host_noise).is_some_and(|(w, noise)| self.explained_by_host(&slot, w, noise));
        if missed {
            self.classify_miss(k, &slot, next.has(Flag::PlatformMissPrevious), host_miss, host_noise);
        }
        // On a miss the plant held command[k-1]: its references are what was tracked.
        let applied_command = if missed { self.last_applied_command } else { slot.command.map(|(_, c)| c) };
        self.last_applied_command = applied_command.or(self.last_applied_command);
        if let Some((truth_header, truth)) = &slot.truth {
            let state = State::from_array(&truth.state);
            // Before any command was applied (misses from tick 0) there is no reference to
            // score against: the row says so with NaN references.
            let command = applied_command.map_or(
                Command {
                    position_reference: [f64::NAN; 3],
                    yaw_reference: f64::NAN,
                    attitude_reference: [f64::NAN; 2],
                    ..Command::default()
                },
                |c| c.to_command(),
            );
            if applied_command.is_some() {
                if truth.on_ground == 0 || k == 0 {
                    self.tracking.record(&state, &command);
                    tracked = true;
                }
                self.position_error = tracking_errors(&state, &command)[6];
                if let Some(log) = self.flight_log.as_mut().filter(|_| whole) {
                    log.reference(truth_header.sim_time, truth_header.publish_ns, &command.position_reference, command.yaw_reference);
                }
            }
            // An estimate that never came is written as NaN, so that every flown tick has its row.
            let estimate = slot.estimate.map_or([f64::NAN; 4], |(_, e)| e.disturbance);
            if let (Some(out), Some((_, sensors))) = (&mut self.trajectory, &slot.sensors) {
                let written = trajectory::write_row(
                    out,
                    &trajectory::Row {
                        time: truth_header.sim_time,
                        command: &command,
                        truth: &state,
                        measured: &State::from_array(&sensors.measured),
                        disturbance: &truth.disturbance,
                        estimate: &estimate,
                        applied,
                        ground_effect: truth.ground_effect,
                        touched_down: truth.on_ground != 0,
                    },
                );
                if let Err(error) = written {
                    self.trajectory = None;
                    self.record_failed(&format!("cannot write {}", self.trajectory_path.display()), error);
                }
            }
        }
        self.slices.finished(k, self.ledger.this_tick(), missed, next.has(Flag::PlatformMissPrevious), host_miss);
        if let Some(log) = &mut self.flight_log {
            log.finished_tick(&FinishedTick {
                tick: k,
                sim_time: slot.truth.map(|(h, _)| h.sim_time).or(slot.sensors.map(|(h, _)| h.sim_time)),
                missed,
                platform_miss: next.has(Flag::PlatformMissPrevious),
                host_miss,
                applied_generation: if missed { None } else { slot.command.map(|(h, _)| h.generation) },
                tracked,
                saturated: applied_command.is_some_and(|c| c.saturated != 0),
                latency_ns: self.ledger.this_tick(),
                digests,
            });
        }
    }

    fn truth_arrived(&mut self, header: &Header, truth: &Truth) {
        // The plant's own digest, over the same record.
        self.truth_digest.record_truth(&truth.record(header.tick, header.sim_time));
    }

    /// The generation whose commands the plant applied at tick `k`.
    fn active_generation_at(&self, k: u64) -> u64 {
        self.activations[..self.activation_count].iter().rev().find(|(tick, _)| *tick <= k).map_or(FIRST_GENERATION, |(_, g)| *g)
    }

    fn ack_arrived(&mut self, header: &Header, ack: &ControlAck) {
        let kind = ack.kind();
        if kind == Ok(AckKind::Paused) {
            self.slices.paused(ack.tick);
        }
        // A pause changes no tick's outcome: the flight log's events are those that do.
        let timing_only = matches!(kind, Ok(AckKind::Paused | AckKind::Resumed));
        if let Some(log) = self.flight_log.as_mut().filter(|_| !timing_only) {
            log.event(header, ack);
        }
        if ack.kind().is_ok_and(AckKind::activates) {
            // Only the latest switches matter to ticks still to finish: when full, the oldest
            // goes (a flight may swap any number of times).
            if self.activation_count == self.activations.len() {
                self.activations.rotate_left(1);
                self.activation_count -= 1;
            }
            self.activations[self.activation_count] = (ack.tick, ack.generation);
            self.activation_count += 1;
        }
    }

    /// The end of tick `slot`'s chain: [`chain_end`] in this monitor's ring.
    fn chain_end(&self, slot: &Slot) -> Option<ChainEnd> {
        chain_end(&self.ring, slot, self.active_generation_at(slot.tick), self.latest_sensors_tick, self.budget_ns)
    }

    /// Whether tick `slot` must wait for the probe: the probe has not yet woken after the
    /// tick's chain, and it is not long overdue.
    fn waits_for_probe(&self, slot: &Slot) -> bool {
        let (Some(probe), Some(chain)) = (&self.probe, self.chain_end(slot)) else { return false };
        probe.seen_until() < chain.end_ns && runtime::clock::monotonic_ns() < chain.end_ns + PROBE_PATIENCE_NS
    }

    /// Tick `slot`'s chain as the host noise is measured over (docs/architecture.md §5): from
    /// its scheduled wake-up — or, when the previous tick's chain was still running then, from
    /// where that one's began (the roles take ticks in order, so a tick queued behind a late
    /// one is late for the same cause) — to its [`Monitor::chain_end`].
    fn chain_window(&mut self, slot: &Slot) -> Option<ChainWindow> {
        let window = ChainWindow::after(self.previous_chain, self.chain_end(slot)?);
        self.previous_chain = (window.start_ns, window.end_ns);
        Some(window)
    }

    /// The host noise within `window`: the probe's gaps there. None where no probe runs.
    fn host_noise_in(&mut self, window: &ChainWindow) -> Option<HostTime> {
        let probe = self.probe.as_ref()?;
        probe.take(&mut self.gaps);
        let time = host_time(&self.gaps, (window.start_ns, window.end_ns));
        // Ticks finish in order and their windows start no earlier: gaps ended before this one
        // are done with.
        let done = self.gaps.partition_point(|g| g.to_ns <= window.start_ns);
        self.gaps.drain(..done);
        Some(time)
    }

    /// A miss is the host's when the chain, less the time the host held the core, would have
    /// met the deadline: the chain's end was measured (a command of the active generation came,
    /// for this tick or a later one), and the chain's own time — its window less the most the
    /// host can have held the core in it — fits between the window's start and the deadline.
    /// What is left unexplained is then the graph's own beyond doubt.
    fn explained_by_host(&self, slot: &Slot, window: &ChainWindow, noise: HostTime) -> bool {
        let Some((sensors, _)) = slot.sensors else { return false };
        window.explained_by_host(sensors.scheduled_ns + self.budget_ns, noise.at_most_ns(self.host_noise.period_ns))
    }

    /// Count a miss by kind; an unexplained one is listed with its chain.
    fn classify_miss(&mut self, k: u64, slot: &Slot, platform: bool, host: bool, host_noise: Option<HostTime>) {
        if platform {
            self.platform_misses += 1;
        } else if host {
            self.host_misses += 1;
        } else if self.unexplained.len() < UNEXPLAINED_LISTED {
            let at = |stage: Stage| self.ledger.this_tick()[stage.index()];
            let published = match (slot.sensors, slot.command) {
                (Some((s, _)), Some((c, _))) => c.publish_ns.saturating_sub(s.scheduled_ns),
                _ => 0,
            };
            self.unexplained.push(UnexplainedMiss {
                tick: k,
                plant_wake_lateness_ns: at(Stage::PlantWakeLateness),
                stage_plant_ns: at(Stage::StagePlant),
                hop_plant_to_observer_ns: at(Stage::HopPlantToObserver),
                stage_observer_ns: at(Stage::StageObserver),
                hop_observer_to_controller_ns: at(Stage::HopObserverToController),
                stage_controller_ns: at(Stage::StageController),
                command_published_after_ns: published,
                host_noise_ns: host_noise.map_or(0, |t| t.seen_ns),
            });
        }
    }

    /// Start the host-noise probe where it can measure (docs/architecture.md §5): a realtime
    /// flight whose pipeline runs under SCHED_FIFO (`probe`: the core and priority the
    /// supervisor chose for it). Otherwise say why not.
    fn start_probe(&mut self, args: &RoleArgs, probe: Option<&RolePlacement>, period_ns: u64) {
        let why_not = match (args.mode, probe) {
            (Mode::Lockstep, _) => Some("a lockstep flight keeps no wall-clock deadline".to_string()),
            (_, None) => Some("the plant is not pinned under SCHED_FIFO below priority 99".to_string()),
            (_, Some(placement)) => match placement.core {
                None => Some("the plant is not pinned to a core".to_string()),
                Some(core) => match NoiseProbe::start(core, placement.priority, runtime::host_noise::DEFAULT_PERIOD_NS) {
                    Ok(started) => {
                        self.probe = Some(started);
                        self.host_noise.placement = Some(format!("core {core}, {}", placement.priority));
                        self.host_noise.period_ns = runtime::host_noise::DEFAULT_PERIOD_NS;
                        None
                    }
                    Err(error) => Some(error.to_string()),
                },
            },
        };
        self.budget_ns = budget_ns(period_ns);
        self.host_noise.measured = why_not.is_none();
        self.host_noise.why_not = why_not;
    }

    fn status(&self) -> Status {
        Status {
            tick: self.next_to_finish,
            misses: self.misses,
            platform_misses: self.platform_misses,
            host_misses: self.host_misses,
            runtime_misses: self.misses - self.platform_misses - self.host_misses,
            end_to_end_p99_ns: self.ledger.histogram(Stage::EndToEnd).value_at_quantile(0.99),
            position_error: self.position_error,
        }
    }
}

/// How often the monitor prints its status line.
const STATUS_EVERY: Duration = Duration::from_millis(250);

/// The monitor's subscriptions: every channel of the run, polled.
struct Ports {
    sensors: Receiver<Sensors>,
    truth: Receiver<Truth>,
    estimates: Receiver<Estimate>,
    commands: Receiver<CommandMessage>,
    acks: Receiver<ControlAck>,
    /// The supervisor's notice that the plant has ended.
    control: Receiver<ControlRequest>,
    _node: Node,
}

impl Ports {
    fn open(args: &RoleArgs) -> Result<Self, IpcError> {
        let node = Namespace::new(&args.run_id)?.node("monitor")?;
        Ok(Self {
            sensors: node.polling_receiver(&SENSORS)?,
            truth: node.polling_receiver(&TRUTH)?,
            estimates: node.polling_receiver(&ESTIMATE)?,
            commands: node.polling_receiver(&COMMAND)?,
            acks: node.polling_receiver(&CONTROL_ACK)?,
            control: node.polling_receiver(&CONTROL)?,
            _node: node,
        })
    }
}

/// The monitor's own flags: `--segment N` (1 for the first monitor of a flight; a restarted
/// one writes segment N's files) and `--active-generation G` (the controller generation the
/// plant applies as it starts).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MonitorArgs {
    /// Its segment.
    pub segment: u32,
    /// The generation active when it starts.
    pub active_generation: u64,
    /// The flight's planned faults (`--planned-fault ROLE=FAULT`), which it logs at their ticks.
    pub planned_faults: Vec<(String, Fault)>,
    /// Serve the live view there (`--live ADDR`, [`crate::live`]).
    pub live: Option<std::net::SocketAddr>,
    /// Where the host-noise probe runs (`--noise-probe core=N,priority=fifo:M,lock=off`): the
    /// plant's core, above the pipeline's priority ([`runtime::host_noise`]).
    pub noise_probe: Option<RolePlacement>,
}

impl MonitorArgs {
    /// Read the monitor's own flags.
    pub fn parse(args: &[String]) -> Result<Self, String> {
        let mut parsed =
            MonitorArgs { segment: 1, active_generation: FIRST_GENERATION, planned_faults: Vec::new(), live: None, noise_probe: None };
        let mut args = args.iter();
        while let Some(flag) = args.next() {
            let value = args.next().ok_or_else(|| format!("the monitor's {flag} needs a value"))?;
            let number = || {
                value
                    .parse::<u64>()
                    .ok()
                    .filter(|n| *n >= 1)
                    .ok_or_else(|| format!("the monitor's {flag} {value:?}: expected a number from 1"))
            };
            match flag.as_str() {
                "--segment" => {
                    parsed.segment = u32::try_from(number()?).map_err(|_| format!("the monitor's --segment {value:?} is too large"))?
                }
                "--active-generation" => parsed.active_generation = number()?,
                "--planned-fault" => {
                    let planned = value.split_once('=').and_then(|(role, fault)| Some((role.to_string(), Fault::parse(fault).ok()?)));
                    parsed
                        .planned_faults
                        .push(planned.ok_or_else(|| format!("the monitor's --planned-fault {value:?}: expected ROLE=FAULT"))?);
                }
                "--live" => {
                    parsed.live = Some(
                        value.parse().map_err(|_| format!("the monitor's --live {value:?}: expected an address such as 127.0.0.1:8765"))?,
                    )
                }
                "--noise-probe" => {
                    parsed.noise_probe =
                        Some(RolePlacement::from_arg(value).map_err(|e| format!("the monitor's --noise-probe {value:?}: {e}"))?)
                }
                other => return Err(format!("unexpected argument {other:?} for the monitor")),
            }
        }
        Ok(parsed)
    }
}

/// The names of segment `segment`'s files: the trajectory, the flight log and the histogram
/// log (`trajectory.csv`, `flight.mcap`, `histograms.hlog` for the first; `-N` before the
/// extension for the others).
pub fn segment_files(segment: u32) -> [String; 3] {
    let suffix = if segment <= 1 { String::new() } else { format!("-{segment}") };
    [format!("trajectory{suffix}.csv"), format!("flight{suffix}.mcap"), format!("histograms{suffix}.hlog")]
}

/// The monitor role of the run `args` names, until the plant's STOP (or the supervisor's notice
/// that the plant has ended): the trajectory CSV, the flight log and the histogram log of its
/// segment go into the run directory; a status line is printed about every quarter second. A
/// record that cannot be written (a full disk) is closed and the monitor goes on: the flight
/// never depends on it.
pub fn run_monitor(args: &RoleArgs, own: &MonitorArgs) -> Result<MonitorReport, MonitorError> {
    let ports = Ports::open(args)?;
    let flown = crate::Config::from_file(&args.config)?;
    let mut monitor = Monitor::create(&args.run_dir, own, &flown.record)?;
    let period_ns = (flown.plant.dt * 1e9).round() as u64;
    if let Some(log) = &mut monitor.flight_log {
        // What reproduces the flight, before its first message (`kestrel replay`).
        let seed = flown.seed;
        log.set_vehicle(flown.vehicle.arm_length);
        let config = std::fs::read_to_string(&args.config).map_err(|e| MonitorError::io(&args.config, e))?;
        log.attachment("config.toml", "application/toml", config.as_bytes());
        log.metadata(FLIGHT_METADATA, FlightInfo::new(&args.run_id, args.mode.name(), seed, config).to_entries());
    }
    monitor.faults = FaultSchedule::new(&args.faults);
    let start = std::time::Instant::now();
    let mut last_status = start;
    say_ready(&runtime::placement::apply(&args.placement));
    // After the placement, which the probe thread does not inherit: it takes its own.
    monitor.start_probe(args, own.noise_probe.as_ref(), period_ns);
    // After the placement: the live view's threads inherit the monitor's core, never the loop's.
    if let (Some(address), Some(log)) = (own.live, &mut monitor.flight_log) {
        // The flight never depends on its live view: one that cannot start is told of, not fatal.
        if let Err(error) = Live::start(address, &format!("kestrel {}", args.run_id)).and_then(|live| log.attach_live(live)) {
            // Nor on its stderr: a reader that has gone loses the line (no panic).
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "kestrel monitor: {error}; the flight goes on without it");
        }
    }
    loop {
        monitor.drain(&ports)?;
        monitor.finish_ready();
        if last_status.elapsed() >= STATUS_EVERY {
            say_status(&monitor.status());
            last_status = std::time::Instant::now();
        }
        if monitor.stop.is_some_and(|(stop, _)| monitor.next_to_finish >= stop.tick || monitor.waiting_for_first_tick) {
            break;
        }
        std::thread::sleep(POLL);
    }
    monitor.close(start.elapsed())
}

impl Monitor {
    /// A monitor writing segment `own.segment`'s records into `run_dir`.
    fn create(run_dir: &Path, own: &MonitorArgs, record: &RecordConfig) -> Result<Self, MonitorError> {
        let [csv_name, log_name, hlog_name] = segment_files(own.segment);
        let csv_path = run_dir.join(csv_name);
        let csv = match record.trajectory {
            true => Some(trajectory::create(&csv_path).map_err(|e| MonitorError::io(&csv_path, e.into()))?),
            false => None,
        };
        let mut flight_log = FlightLog::create(&run_dir.join(log_name), Source::Monitor)?;
        flight_log.set_sample_every(record.sample_every);
        Ok(Monitor {
            ring: vec![Slot { tick: u64::MAX, ..Slot::default() }; RING],
            next_to_finish: 0,
            ledger: Ledger::new(),
            tracking: TrackingMetrics::default(),
            truth_digest: Digest::new(),
            command_digest: Digest::new(),
            misses: 0,
            platform_misses: 0,
            host_misses: 0,
            unexplained: Vec::new(),
            miss_ticks: Vec::with_capacity(1024),
            probe: None,
            gaps: Vec::with_capacity(4096),
            host_noise: HostNoiseFacts::default(),
            budget_ns: 0,
            previous_chain: (0, 0),
            dropped: Dropped::default(),
            position_error: 0.0,
            trajectory: csv,
            trajectory_path: csv_path,
            histogram_path: run_dir.join(hlog_name),
            flight_log: Some(flight_log),
            last_applied_command: None,
            activations: [(0, own.active_generation); 8],
            activation_count: 1,
            latest_sensors_tick: 0,
            stop: None,
            stop_seen: false,
            waiting_for_first_tick: own.segment > 1,
            first_tick: 0,
            segment: own.segment,
            record_error: None,
            faults: FaultSchedule::default(),
            planned_faults: {
                let mut planned = own.planned_faults.clone();
                planned.sort_by_key(|(_, f)| f.tick);
                planned
            },
            next_planned: 0,
            run_dir: run_dir.to_path_buf(),
            described: Vec::with_capacity(16),
            slices: Slices::new(),
        })
    }

    /// The supervisor's notice that the plant has ended after `ticks` ticks: the STOP, if the
    /// channels never brought it (dropped, or sent before this monitor started).
    fn flight_ended(&mut self, ticks: u64) {
        if self.stop.is_none() {
            self.stop = Some((Header { tick: ticks, ..Header::default() }, [f64::NAN; 4]));
        }
    }

    /// Take everything the channels hold, logging each message as it comes.
    fn drain(&mut self, ports: &Ports) -> Result<(), IpcError> {
        self.drain_data(ports)?;
        let mut ended = None;
        while let Some((_, request)) = ports.control.try_receive()? {
            if request.kind() == Ok(RequestKind::FlightEnded) {
                ended = Some(request.tick);
            }
        }
        if let Some(ticks) = ended {
            // The supervisor sends FlightEnded after the plant has exited, so whatever the
            // plant published (its last sensors, its STOP) is in the buffers by now, possibly
            // after the drain above: take it before ending without it.
            self.drain_data(ports)?;
            self.flight_ended(ticks);
        }
        Ok(())
    }

    /// Take everything the data channels hold.
    fn drain_data(&mut self, ports: &Ports) -> Result<(), IpcError> {
        // Sensors first: everything of tick k was published before sensors[k+1], so once
        // sensors[k+1] is seen here, the drains below find the rest of tick k.
        while let Some((header, message)) = ports.sensors.try_receive()? {
            if header.is_warmup() {
                continue;
            }
            if header.is_stop() {
                self.stop = Some((header, message.applied_thrusts));
                self.stop_seen = true;
            } else {
                if self.waiting_for_first_tick {
                    // A restarted monitor: its records begin here.
                    self.waiting_for_first_tick = false;
                    (self.next_to_finish, self.first_tick) = (header.tick, header.tick);
                    self.log_held(0..header.tick);
                }
                self.latest_sensors_tick = self.latest_sensors_tick.max(header.tick);
                if self.logs_on_arrival(header.tick) {
                    self.log_messages(&Slot { sensors: Some((header, message)), ..Slot::default() }, true);
                } else {
                    self.slot(header.tick).sensors = Some((header, message));
                }
            }
        }
        // Acknowledged switches: the plant sends each before sensors[K+1], so after the sensors.
        while let Some((header, ack)) = ports.acks.try_receive()? {
            self.ack_arrived(&header, &ack);
        }
        while let Some((header, message)) = ports.truth.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                self.truth_arrived(&header, &message);
                if self.logs_on_arrival(header.tick) {
                    self.log_messages(&Slot { truth: Some((header, message)), ..Slot::default() }, true);
                } else {
                    self.slot(header.tick).truth = Some((header, message));
                }
            }
        }
        while let Some((header, message)) = ports.estimates.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                if self.logs_on_arrival(header.tick) {
                    self.log_messages(&Slot { estimate: Some((header, message)), ..Slot::default() }, true);
                } else {
                    self.slot(header.tick).estimate = Some((header, message));
                }
            }
        }
        while let Some((header, message)) = ports.commands.try_receive()? {
            if !header.is_warmup() {
                // A command the tick has no room for is logged at once: out of order, not lost.
                if self.logs_on_arrival(header.tick) || !self.slot(header.tick).store_command(header, message) {
                    let mut single = Slot::default();
                    single.store_command(header, message);
                    self.log_messages(&single, true);
                }
            }
        }
        Ok(())
    }

    /// Close the records and give the report (with the first error writing them, if any).
    fn close(mut self, length: Duration) -> Result<MonitorReport, MonitorError> {
        self.log_held(self.next_to_finish..u64::MAX);
        self.slices.close();
        if let Some(mut csv) = self.trajectory.take() {
            if let Err(error) = csv.flush() {
                self.record_failed(&format!("cannot write {}", self.trajectory_path.display()), error);
            }
        }
        if let Some(log) = self.flight_log.take() {
            if let Err(error) = log.finish() {
                self.record_failed("the flight log", error);
            }
        }
        if let Err(error) = self.ledger.write_log(&self.histogram_path, length) {
            self.record_failed(&format!("cannot write {}", self.histogram_path.display()), error);
        }
        Ok(MonitorReport {
            ticks: self.next_to_finish,
            ledger: self.ledger.summary(),
            misses: self.misses,
            platform_misses: self.platform_misses,
            host_misses: self.host_misses,
            runtime_misses: self.misses - self.platform_misses - self.host_misses,
            unexplained: self.unexplained,
            host_noise: HostNoiseFacts { lost_gaps: self.probe.as_ref().map_or(0, NoiseProbe::lost), ..self.host_noise },
            miss_ticks: self.miss_ticks,
            dropped: self.dropped,
            tracking_rms: TrackedErrors::from_array(self.tracking.rms()),
            tracking_max: TrackedErrors::from_array(self.tracking.max()),
            saturation: self.tracking.saturation(),
            truth_digest: self.truth_digest.hex(),
            command_digest: self.command_digest.hex(),
            segment: self.segment,
            first_tick: self.first_tick,
            stop_seen: self.stop_seen,
            record_error: self.record_error,
            slices: self.slices.done,
            pid: std::process::id(),
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    FlightLog(#[from] FlightLogError),
    #[error("cannot write {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error(transparent)]
    Config(#[from] crate::ConfigError),
}

impl MonitorError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.display().to_string(), source }
    }
}

#[cfg(test)]
mod tests {
    use runtime::host_noise::{host_time, Gap};

    use super::*;

    const MS: u64 = 1_000_000;
    const BUDGET: u64 = 800_000;
    /// The probe's period.
    const PROBE: u64 = 100_000;

    /// A ring holding ticks 10 to 15 of generation 1: sensors on time at k ms, a command for
    /// each of `commands` (tick, publish time).
    fn ring_with(commands: &[(u64, u64)]) -> Vec<Slot> {
        let mut ring = vec![Slot { tick: u64::MAX, ..Slot::default() }; 64];
        for k in 10..=15 {
            let sensors = Header { tick: k, scheduled_ns: k * MS, publish_ns: k * MS + 10_000, ..Header::default() };
            let mut slot = Slot { tick: k, sensors: Some((sensors, Sensors::default())), ..Slot::default() };
            if let Some(&(_, publish_ns)) = commands.iter().find(|(tick, _)| *tick == k) {
                let header = Header { tick: k, generation: FIRST_GENERATION, publish_ns, ..Header::default() };
                slot.store_command(header, CommandMessage::default());
                slot.command = slot.command_of(FIRST_GENERATION);
            }
            ring[(k % 64) as usize] = slot;
        }
        ring
    }

    /// Judge ticks 10 to 14 in order as the monitor does, with the host holding the core over
    /// `gaps`: which of them the host explains.
    fn judged(ring: &[Slot], gaps: &[Gap]) -> Vec<(u64, bool)> {
        let mut previous = (0, 0);
        (10..=14)
            .map(|k| {
                let slot = &ring[(k % 64) as usize];
                let chain = chain_end(ring, slot, FIRST_GENERATION, 15, BUDGET).expect("sensors came");
                let window = ChainWindow::after(previous, chain);
                previous = (window.start_ns, window.end_ns);
                let noise = host_time(gaps, (window.start_ns, window.end_ns));
                (k, window.explained_by_host(k * MS + BUDGET, noise.at_most_ns(PROBE)))
            })
            .collect()
    }

    #[test]
    fn ticks_skipped_behind_a_host_stall_are_the_hosts() {
        // The host takes the core from 10.2 ms to 14.0 ms, in tick 10's chain: its command comes
        // at 14.05 ms, the controller skips 11 to 13 (their sensors overwritten behind it) and
        // publishes 14's at 14.3 ms.
        let ring = ring_with(&[(10, 14 * MS + 50_000), (14, 14 * MS + 300_000)]);
        let stall = [Gap { from_ns: 10 * MS + 200_000, to_ns: 14 * MS }];
        assert_eq!(judged(&ring, &stall), vec![(10, true), (11, true), (12, true), (13, true), (14, true)]);
    }

    #[test]
    fn a_backlog_of_the_graphs_own_is_never_the_hosts() {
        // The same commands with no host noise: the graph itself took 4 ms.
        let ring = ring_with(&[(10, 14 * MS + 50_000), (14, 14 * MS + 300_000)]);
        assert_eq!(judged(&ring, &[]), vec![(10, false), (11, false), (12, false), (13, false), (14, true)]);
        // A stall of 1 ms of the 4 excuses only the ticks whose deadline the chain, less that
        // stall (at most 1.1 ms), would have met: 13 (due at 13.8 ms, done by 13.2 ms), not 10
        // to 12.
        let short = [Gap { from_ns: 10 * MS + 200_000, to_ns: 11 * MS + 200_000 }];
        assert_eq!(judged(&ring, &short), vec![(10, false), (11, false), (12, false), (13, true), (14, true)]);
    }

    #[test]
    fn a_skipped_tick_with_no_later_command_stays_unexplained() {
        // The controller published tick 10's command and nothing after (it died): the end of
        // 11's chain is unknown, whatever the host did.
        let ring = ring_with(&[(10, 10 * MS + 100_000)]);
        let stall = [Gap { from_ns: 10 * MS + 200_000, to_ns: 15 * MS }];
        let chain = chain_end(&ring, &ring[11], FIRST_GENERATION, 15, BUDGET).expect("sensors came");
        assert!(!chain.measured);
        assert_eq!(chain.end_ns, 11 * MS + BUDGET, "the deadline stands in");
        assert_eq!(judged(&ring, &stall)[1..], [(11, false), (12, false), (13, false), (14, false)]);
        // Another generation's command is not this one's end.
        let mut ring = ring;
        let other = Header { tick: 13, generation: FIRST_GENERATION + 1, publish_ns: 13 * MS, ..Header::default() };
        ring[13].store_command(other, CommandMessage::default());
        assert!(!chain_end(&ring, &ring[11], FIRST_GENERATION, 15, BUDGET).expect("sensors").measured);
    }
}
