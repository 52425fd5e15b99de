//! The monitor role (ARCHITECTURE 4, 8): subscribes to every channel, joins the messages by
//! tick, and keeps the deadline ledger in HDR histograms — plant wake-up lateness, each hop,
//! each stage, end to end and data age — with misses split into platform and runtime misses,
//! the tracking error of SPEC 8 from `truth`, and digests of the truth and applied-command
//! streams. It polls the channels off the real-time core and never waits on the loop: in
//! `realtime` the publishers drop what it cannot take and it counts the gaps; in `lockstep`
//! back-pressure keeps its record complete.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Duration;

use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use controller::Command;
use hdrhistogram::Histogram;
use plant::{Digest, State};
use serde::{Deserialize, Serialize};

use crate::flight_log::{FinishedTick, FlightLog, FlightLogError, Source};
use crate::ipc::{IpcError, Namespace, Receiver};
use crate::messages::{CommandMessage, Control, Estimate, Header, Sensors, Truth};
use crate::metrics::{tracking_errors, TrackingMetrics, TRACKED};
use crate::trajectory;

/// The ledger's distributions, in report order.
pub const LEDGER: [&str; 10] = [
    "plant_wake_lateness",
    "hop_plant_to_observer",
    "hop_observer_to_controller",
    "hop_controller_to_plant",
    "stage_plant",
    "stage_observer",
    "stage_controller",
    "end_to_end",
    "data_age",
    "monitor_lag",
];

/// Ticks the join ring holds; far more than any consumer lags in practice.
const RING: usize = 4096;
/// Ticks the monitor waits for a late message of a tick before it counts it as dropped.
const GRACE: u64 = 50;
/// How often the monitor drains the channels.
const POLL: Duration = Duration::from_millis(1);

/// One distribution's summary, ns.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Percentiles {
    pub count: u64,
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub p9999: u64,
    pub max: u64,
}

impl Percentiles {
    pub fn of(h: &Histogram<u64>) -> Self {
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }
}

/// What the monitor saw, for the report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MonitorReport {
    pub ticks: u64,
    pub ledger: Vec<(String, Percentiles)>,
    pub misses: u64,
    pub platform_misses: u64,
    pub runtime_misses: u64,
    /// Ticks of every miss, in order.
    pub miss_ticks: Vec<u64>,
    /// Samples the monitor never received, per channel (sensors, truth, estimate, command).
    pub dropped: [u64; 4],
    pub tracking_rms: Vec<(String, f64)>,
    pub tracking_max: Vec<(String, f64)>,
    pub saturation: f64,
    pub truth_digest: String,
    pub command_digest: String,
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
const COMMAND_GENERATIONS: usize = crate::inbox::MAX_SHADOWS + 2;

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

/// A ledger histogram: the bounds and precision of every distribution the monitor keeps.
pub fn histogram() -> Histogram<u64> {
    // 1 ns .. 100 s at 3 significant digits: allocated once, recording never allocates.
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds")
}

struct Ledger {
    histograms: Vec<Histogram<u64>>,
    /// The values of the tick being finished (0: none), for the flight log's ledger row.
    this_tick: [u64; LEDGER.len()],
}

impl Ledger {
    fn record(&mut self, index: usize, later_ns: u64, earlier_ns: u64) {
        if later_ns != 0 && earlier_ns != 0 {
            // Saturate at the histogram's bounds rather than lose an outlier.
            let value = later_ns.saturating_sub(earlier_ns).clamp(1, 100_000_000_000);
            self.histograms[index].saturating_record(value);
            self.this_tick[index] = value;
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
    dropped: [u64; 4],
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
                && (slot.command.is_some() || !next_header.has(Header::MISSED_PREVIOUS));
            if !complete && self.stop.is_none() && self.latest_sensors_tick < k + GRACE {
                return Ok(());
            }
            self.finish(k, if slot.tick == k { slot } else { Slot { tick: k, ..Slot::default() } }, &next_header, &applied)?;
            self.next_to_finish += 1;
        }
    }

    fn finish(&mut self, k: u64, slot: Slot, next: &Header, applied: &[f64; 4]) -> std::io::Result<()> {
        let missing = [slot.sensors.is_none(), slot.truth.is_none(), slot.estimate.is_none(), slot.command.is_none()];
        let missed = next.has(Header::MISSED_PREVIOUS);
        self.ledger.this_tick = [0; LEDGER.len()];
        let mut tracked = false;
        for (channel, absent) in missing.iter().enumerate() {
            // A missed command may simply never have been sent; that is a miss, not a drop.
            if *absent && !(channel == 3 && missed) {
                self.dropped[channel] += 1;
            }
        }
        if missed {
            self.misses += 1;
            self.miss_ticks.push(k);
            if next.has(Header::PLATFORM_MISS_PREVIOUS) {
                self.platform_misses += 1;
            }
        }
        self.command_digest.u64(k);
        self.command_digest.f64s(applied);
        let ledger = &mut self.ledger;
        if let Some((sensors, _)) = &slot.sensors {
            ledger.record(0, sensors.wake_ns, sensors.scheduled_ns);
            ledger.record(4, sensors.publish_ns, sensors.wake_ns);
            if !missed {
                ledger.record(7, next.previous_receive_ns, sensors.publish_ns);
                ledger.record(8, next.previous_receive_ns, sensors.wake_ns);
            }
            if let Some((estimate, _)) = &slot.estimate {
                ledger.record(1, estimate.receive_ns, sensors.publish_ns);
                ledger.record(5, estimate.publish_ns, estimate.receive_ns);
                if let Some((command, _)) = &slot.command {
                    ledger.record(2, command.receive_ns, estimate.publish_ns);
                }
            }
        }
        if let Some((command, _)) = &slot.command {
            ledger.record(6, command.publish_ns, command.receive_ns);
            if !missed {
                ledger.record(3, next.previous_receive_ns, command.publish_ns);
            }
        }
        ledger.record(9, crate::clock::monotonic_ns(), slot.sensors.map_or(0, |(h, _)| h.publish_ns));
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
                platform_miss: next.has(Header::PLATFORM_MISS_PREVIOUS),
                applied_generation: if missed { None } else { slot.command.map(|(h, _)| h.generation) },
                tracked,
                saturated: applied_command.is_some_and(|c| c.saturated != 0),
                latency_ns: &self.ledger.this_tick,
            });
        }
        Ok(())
    }

    fn truth_arrived(&mut self, header: &Header, truth: &Truth) {
        // The same bytes in the same order as the plant's own digest (plant::Plant::publish).
        let d = &mut self.truth_digest;
        d.u64(header.tick);
        d.f64(header.sim_time);
        d.f64s(&truth.state);
        d.f64s(&truth.disturbance);
        d.f64(truth.ground_effect);
        d.u64(truth.on_ground);
    }

    /// The generation whose commands the plant applied at tick `k`.
    fn active_generation_at(&self, k: u64) -> u64 {
        self.activations[..self.activation_count].iter().rev().find(|(tick, _)| *tick <= k).map_or(1, |(_, g)| *g)
    }

    fn status(&self) -> Status {
        Status {
            tick: self.next_to_finish,
            misses: self.misses,
            platform_misses: self.platform_misses,
            runtime_misses: self.misses - self.platform_misses,
            end_to_end_p99_ns: self.ledger.histograms[7].value_at_quantile(0.99),
            position_error: self.position_error,
        }
    }
}

/// Run the monitor until the plant's STOP; write the trajectory CSV, the flight log
/// (`flight.mcap`, [`crate::flight_log`]) and the histogram log into `run_dir`, call
/// `status` about every `status_every`.
pub fn run_monitor(
    run_id: &str,
    run_dir: &Path,
    status_every: Duration,
    ready: impl FnOnce(),
    mut status: impl FnMut(&Status),
) -> Result<MonitorReport, MonitorError> {
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node("monitor")?;
    let sensors = Receiver::<Sensors>::polling(&node, run_id, "sensors")?;
    let truth = Receiver::<Truth>::polling(&node, run_id, "truth")?;
    let estimates = Receiver::<Estimate>::polling(&node, run_id, "estimate")?;
    let commands = Receiver::<CommandMessage>::polling(&node, run_id, "command")?;
    let acks = Receiver::<Control>::polling(&node, run_id, "control_ack")?;
    let csv_path = run_dir.join("trajectory.csv");
    let mut csv = BufWriter::new(File::create(&csv_path).map_err(|e| MonitorError::io(&csv_path, e))?);
    writeln!(csv, "{}", trajectory::HEADER).map_err(|e| MonitorError::io(&csv_path, e))?;
    let flight_log = FlightLog::create(&run_dir.join("flight.mcap"), Source::Monitor)?;
    let mut monitor = Monitor {
        ring: vec![Slot { tick: u64::MAX, ..Slot::default() }; RING],
        next_to_finish: 0,
        ledger: Ledger { histograms: LEDGER.iter().map(|_| histogram()).collect(), this_tick: [0; LEDGER.len()] },
        tracking: TrackingMetrics::default(),
        truth_digest: Digest::new(),
        command_digest: Digest::new(),
        misses: 0,
        platform_misses: 0,
        miss_ticks: Vec::with_capacity(1024),
        dropped: [0; 4],
        position_error: 0.0,
        trajectory: Some(csv),
        flight_log: Some(flight_log),
        last_applied_command: None,
        activations: [(0, crate::roles::FIRST_GENERATION); 8],
        activation_count: 1,
        latest_sensors_tick: 0,
        stop: None,
    };
    let start = std::time::Instant::now();
    let mut last_status = start;
    ready();
    loop {
        // Sensors first: everything of tick k was published before sensors[k+1], so once
        // sensors[k+1] is seen here, the drains below find the rest of tick k.
        while let Some((header, message)) = sensors.try_receive()? {
            if header.is_warmup() {
                continue;
            }
            if header.is_stop() {
                monitor.stop = Some((header, message.applied_thrusts));
            } else {
                monitor.latest_sensors_tick = monitor.latest_sensors_tick.max(header.tick);
                if let Some(log) = &mut monitor.flight_log { log.sensors(&header, &message) }
                monitor.slot(header.tick).sensors = Some((header, message));
            }
        }
        // Acknowledged switches: the plant sends each before sensors[K+1], so after the sensors.
        while let Some((header, ack)) = acks.try_receive()? {
            if let Some(log) = &mut monitor.flight_log {
                log.event(&header, &ack);
            }
            if ack.kind == Control::SWAPPED || ack.kind == Control::FAILED_OVER {
                // Only the latest switches matter to ticks still to finish: when full, the
                // oldest goes (a flight may swap any number of times).
                if monitor.activation_count == monitor.activations.len() {
                    monitor.activations.rotate_left(1);
                    monitor.activation_count -= 1;
                }
                monitor.activations[monitor.activation_count] = (ack.tick, ack.generation);
                monitor.activation_count += 1;
            }
        }
        while let Some((header, message)) = truth.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                monitor.truth_arrived(&header, &message);
                if let Some(log) = &mut monitor.flight_log { log.truth(&header, &message) }
                monitor.slot(header.tick).truth = Some((header, message));
            }
        }
        while let Some((header, message)) = estimates.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                if let Some(log) = &mut monitor.flight_log { log.estimate(&header, &message) }
                monitor.slot(header.tick).estimate = Some((header, message));
            }
        }
        while let Some((header, message)) = commands.try_receive()? {
            if !header.is_warmup() {
                if let Some(log) = &mut monitor.flight_log { log.command(&header, &message) }
                monitor.slot(header.tick).store_command(header, message);
            }
        }
        monitor.finish_ready().map_err(|e| MonitorError::io(&csv_path, e))?;
        if last_status.elapsed() >= status_every {
            status(&monitor.status());
            last_status = std::time::Instant::now();
        }
        if let Some((stop, _)) = monitor.stop {
            if monitor.next_to_finish >= stop.tick {
                break;
            }
        }
        std::thread::sleep(POLL);
    }
    if let Some(mut csv) = monitor.trajectory.take() {
        csv.flush().map_err(|e| MonitorError::io(&csv_path, e))?;
    }
    if let Some(log) = monitor.flight_log.take() {
        log.finish()?;
    }
    write_histogram_log(&run_dir.join("histograms.hlog"), &monitor.ledger.histograms, start.elapsed())?;
    let rms = monitor.tracking.rms();
    let max = monitor.tracking.max();
    Ok(MonitorReport {
        ticks: monitor.next_to_finish,
        ledger: LEDGER.iter().zip(&monitor.ledger.histograms).map(|(n, h)| (n.to_string(), Percentiles::of(h))).collect(),
        misses: monitor.misses,
        platform_misses: monitor.platform_misses,
        runtime_misses: monitor.misses - monitor.platform_misses,
        miss_ticks: monitor.miss_ticks,
        dropped: monitor.dropped,
        tracking_rms: TRACKED.iter().zip(rms).map(|(n, v)| (n.to_string(), v)).collect(),
        tracking_max: TRACKED.iter().zip(max).map(|(n, v)| (n.to_string(), v)).collect(),
        saturation: monitor.tracking.saturation(),
        truth_digest: monitor.truth_digest.hex(),
        command_digest: monitor.command_digest.hex(),
    })
}

/// HdrHistogram's interval-log format: one interval over the whole run per distribution,
/// tagged with its name (readable by HdrHistogram's own tools and plotters).
fn write_histogram_log(path: &Path, histograms: &[Histogram<u64>], length: Duration) -> Result<(), MonitorError> {
    let mut file = BufWriter::new(File::create(path).map_err(|e| MonitorError::io(path, e))?);
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut writer = IntervalLogWriterBuilder::new()
            .add_comment("Kestrel deadline ledger, values in ns")
            .with_max_value_divisor(1.0)
            .begin_log_with(&mut file, &mut serializer)
            .map_err(|e| MonitorError::io(path, std::io::Error::other(format!("{e:?}"))))?;
        for (name, histogram) in LEDGER.iter().zip(histograms) {
            writer
                .write_histogram(histogram, Duration::ZERO, length, Tag::new(name))
                .map_err(|e| MonitorError::io(path, std::io::Error::other(format!("{e:?}"))))?;
        }
    }
    file.flush().map_err(|e| MonitorError::io(path, e))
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
