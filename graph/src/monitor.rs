//! The monitor role (docs/architecture.md, "Timing and the deadline ledger", "What a run leaves
//! behind"): subscribes to every channel, joins the messages by tick, and keeps the deadline
//! ledger — plant wake-up lateness, each hop, each stage, end to end and data age — with misses
//! split into platform and runtime misses, the tracking error of docs/model.md, section 16,
//! from `truth`, and digests of the truth and applied-command streams. It polls the channels
//! off the real-time core and never waits on the loop: in `realtime` the publishers drop what
//! it cannot take and it counts the gaps; in `lockstep` back-pressure keeps its record complete.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Duration;

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::Command;
use plant::{Digest, State};
use runtime::channel::{IpcError, Namespace, Node, Receiver};
use runtime::ledger::{Ledger, LedgerSummary, Stage};
use runtime::pipeline::FIRST_GENERATION;
use runtime::protocol::{AckKind, ControlAck, CONTROL_ACK};
use runtime::role::{say_ready, say_status, RoleArgs};
use runtime::wire::{Flag, Header};
use serde::{Deserialize, Serialize};

use crate::channels::{Truth, COMMAND, ESTIMATE, SENSORS, TRUTH};
use crate::flight_log::{FinishedTick, FlightLog, FlightLogError, Source};
use crate::metrics::{tracking_errors, TrackedErrors, TrackingMetrics};
use crate::trajectory;

/// Ticks the join ring holds; far more than any consumer lags in practice.
const RING: usize = 4096;
/// Ticks the monitor waits for a late message of a tick before it counts it as dropped.
const GRACE: u64 = 50;
/// How often the monitor drains the channels.
const POLL: Duration = Duration::from_millis(1);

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
    /// Of them, those whose plant woke after the budget.
    pub platform_misses: u64,
    /// The others.
    pub runtime_misses: u64,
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
    /// Its process id.
    pub pid: u32,
}

/// The live view's figures.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Status {
    pub tick: u64,
    pub misses: u64,
    pub platform_misses: u64,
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

    fn store_command(&mut self, header: Header, command: CommandMessage) {
        let free = self.commands.iter().position(|c| c.is_none_or(|(h, _)| h.generation == header.generation));
        if let Some(i) = free {
            self.commands[i] = Some((header, command));
        }
    }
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
    miss_ticks: Vec<u64>,
    dropped: Dropped,
    position_error: f64,
    trajectory: Option<BufWriter<File>>,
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
}

impl Monitor {
    fn slot(&mut self, tick: u64) -> &mut Slot {
        let slot = &mut self.ring[(tick % RING as u64) as usize];
        if slot.tick != tick {
            *slot = Slot { tick, ..Slot::default() };
        }
        slot
    }

    /// Finish every tick whose successor's sensors (or the STOP) has arrived.
    fn finish_ready(&mut self) -> std::io::Result<()> {
        loop {
            let k = self.next_to_finish;
            let next = self.ring[((k + 1) % RING as u64) as usize];
            let after = if next.tick == k + 1 { next.sensors } else { None };
            let applied_over_k = match (after, self.stop) {
                (Some((header, sensors)), _) => Some((header, sensors.applied_thrusts)),
                (None, Some((stop, thrusts))) if stop.tick == k + 1 => Some((stop, thrusts)),
                _ => None,
            };
            let Some((next_header, applied)) = applied_over_k else { return Ok(()) };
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
                return Ok(());
            }
            self.finish(k, if slot.tick == k { slot } else { Slot { tick: k, ..Slot::default() } }, &next_header, &applied)?;
            self.next_to_finish += 1;
        }
    }

    fn finish(&mut self, k: u64, slot: Slot, next: &Header, applied: &[f64; 4]) -> std::io::Result<()> {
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
            if next.has(Flag::PlatformMissPrevious) {
                self.platform_misses += 1;
            }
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
        ledger.record(Stage::MonitorLag, runtime::clock::monotonic_ns(), slot.sensors.map_or(0, |(h, _)| h.publish_ns));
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
            }
            // An estimate that never came is written as NaN, so that every flown tick has its row.
            let estimate = slot.estimate.map_or([f64::NAN; 4], |(_, e)| e.disturbance);
            if let (Some(out), Some((_, sensors))) = (&mut self.trajectory, &slot.sensors) {
                trajectory::write_row(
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
                    },
                )?;
            }
        }
        if let Some(log) = &mut self.flight_log {
            log.finished_tick(&FinishedTick {
                tick: k,
                sim_time: slot.truth.map(|(h, _)| h.sim_time).or(slot.sensors.map(|(h, _)| h.sim_time)),
                missed,
                platform_miss: next.has(Flag::PlatformMissPrevious),
                applied_generation: if missed { None } else { slot.command.map(|(h, _)| h.generation) },
                tracked,
                saturated: applied_command.is_some_and(|c| c.saturated != 0),
                latency_ns: self.ledger.this_tick(),
            });
        }
        Ok(())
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
        if let Some(log) = &mut self.flight_log {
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

    fn status(&self) -> Status {
        Status {
            tick: self.next_to_finish,
            misses: self.misses,
            platform_misses: self.platform_misses,
            runtime_misses: self.misses - self.platform_misses,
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
            _node: node,
        })
    }
}

/// The monitor role of the run `args` names, until the plant's STOP: the trajectory CSV, the
/// flight log (`flight.mcap`) and the histogram log go into the run directory; a status line is
/// printed about every quarter second.
pub fn run_monitor(args: &RoleArgs) -> Result<MonitorReport, MonitorError> {
    let ports = Ports::open(args)?;
    let mut monitor = Monitor::create(&args.run_dir)?;
    let start = std::time::Instant::now();
    let mut last_status = start;
    say_ready(&runtime::placement::apply(&args.placement));
    loop {
        monitor.drain(&ports)?;
        monitor.finish_ready().map_err(|e| MonitorError::io(&args.run_dir.join("trajectory.csv"), e))?;
        if last_status.elapsed() >= STATUS_EVERY {
            say_status(&monitor.status());
            last_status = std::time::Instant::now();
        }
        if monitor.stop.is_some_and(|(stop, _)| monitor.next_to_finish >= stop.tick) {
            break;
        }
        std::thread::sleep(POLL);
    }
    monitor.close(&args.run_dir, start.elapsed())
}

impl Monitor {
    /// A monitor writing its records into `run_dir`.
    fn create(run_dir: &Path) -> Result<Self, MonitorError> {
        let csv_path = run_dir.join("trajectory.csv");
        let mut csv = BufWriter::new(File::create(&csv_path).map_err(|e| MonitorError::io(&csv_path, e))?);
        writeln!(csv, "{}", trajectory::HEADER).map_err(|e| MonitorError::io(&csv_path, e))?;
        Ok(Monitor {
            ring: vec![Slot { tick: u64::MAX, ..Slot::default() }; RING],
            next_to_finish: 0,
            ledger: Ledger::new(),
            tracking: TrackingMetrics::default(),
            truth_digest: Digest::new(),
            command_digest: Digest::new(),
            misses: 0,
            platform_misses: 0,
            miss_ticks: Vec::with_capacity(1024),
            dropped: Dropped::default(),
            position_error: 0.0,
            trajectory: Some(csv),
            flight_log: Some(FlightLog::create(&run_dir.join("flight.mcap"), Source::Monitor)?),
            last_applied_command: None,
            activations: [(0, FIRST_GENERATION); 8],
            activation_count: 1,
            latest_sensors_tick: 0,
            stop: None,
        })
    }

    /// Take everything the channels hold, logging each message as it comes.
    fn drain(&mut self, ports: &Ports) -> Result<(), IpcError> {
        // Sensors first: everything of tick k was published before sensors[k+1], so once
        // sensors[k+1] is seen here, the drains below find the rest of tick k.
        while let Some((header, message)) = ports.sensors.try_receive()? {
            if header.is_warmup() {
                continue;
            }
            if header.is_stop() {
                self.stop = Some((header, message.applied_thrusts));
            } else {
                self.latest_sensors_tick = self.latest_sensors_tick.max(header.tick);
                if let Some(log) = &mut self.flight_log {
                    log.sensors(&header, &message)
                }
                self.slot(header.tick).sensors = Some((header, message));
            }
        }
        // Acknowledged switches: the plant sends each before sensors[K+1], so after the sensors.
        while let Some((header, ack)) = ports.acks.try_receive()? {
            self.ack_arrived(&header, &ack);
        }
        while let Some((header, message)) = ports.truth.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                self.truth_arrived(&header, &message);
                if let Some(log) = &mut self.flight_log {
                    log.truth(&header, &message)
                }
                self.slot(header.tick).truth = Some((header, message));
            }
        }
        while let Some((header, message)) = ports.estimates.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                if let Some(log) = &mut self.flight_log {
                    log.estimate(&header, &message)
                }
                self.slot(header.tick).estimate = Some((header, message));
            }
        }
        while let Some((header, message)) = ports.commands.try_receive()? {
            if !header.is_warmup() {
                if let Some(log) = &mut self.flight_log {
                    log.command(&header, &message)
                }
                self.slot(header.tick).store_command(header, message);
            }
        }
        Ok(())
    }

    /// Close the records and give the report.
    fn close(mut self, run_dir: &Path, length: Duration) -> Result<MonitorReport, MonitorError> {
        if let Some(mut csv) = self.trajectory.take() {
            csv.flush().map_err(|e| MonitorError::io(&run_dir.join("trajectory.csv"), e))?;
        }
        if let Some(log) = self.flight_log.take() {
            log.finish()?;
        }
        let hlog = run_dir.join("histograms.hlog");
        self.ledger.write_log(&hlog, length).map_err(|e| MonitorError::io(&hlog, e))?;
        Ok(MonitorReport {
            ticks: self.next_to_finish,
            ledger: self.ledger.summary(),
            misses: self.misses,
            platform_misses: self.platform_misses,
            runtime_misses: self.misses - self.platform_misses,
            miss_ticks: self.miss_ticks,
            dropped: self.dropped,
            tracking_rms: TrackedErrors::from_array(self.tracking.rms()),
            tracking_max: TrackedErrors::from_array(self.tracking.max()),
            saturation: self.tracking.saturation(),
            truth_digest: self.truth_digest.hex(),
            command_digest: self.command_digest.hex(),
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
}

impl MonitorError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.display().to_string(), source }
    }
}
