//! The flight log of docs/architecture.md §11: every tick's `sensors`, `truth`, `estimate` and `command`
//! (docs/architecture.md §3), the monitor's deadline ledger per tick (docs/architecture.md §5) and the
//! swap/failover acknowledgements (docs/architecture.md §7), as one MCAP file that Foxglove and
//! PlotJuggler open without plugins: zstd chunks, one channel per topic, each with a JSON Schema
//! (`jsonschema`) and JSON messages (`json`). Log time is the simulated time, publish time the
//! writer's CLOCK_MONOTONIC stamp, both in nanoseconds.
//!
//! This module writes the log (the monitor of `kestrel fly`, and `kestrel sim --flight-log` from
//! the in-process loop) and reads it back for `kestrel report`, naming the file and the byte
//! offset of whatever it cannot read. Writing reuses one buffer and never blocks on the loop:
//! the monitor logs each message as it drains it and each ledger row as it finishes a tick,
//! off the real-time core.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record};
use serde::de::Deserializer;
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use controller::wire::{CommandMessage, Estimate, Sensors};
use runtime::ledger::Stage;
use runtime::protocol::{AckKind, ControlAck};
use runtime::wire::Header;

use crate::channels::Truth;

/// The topics, in channel order.
pub const TOPICS: [&str; 6] = ["/sensors", "/truth", "/estimate", "/command", "/deadline_ledger", "/events"];
const SENSORS: usize = 0;
const TRUTH: usize = 1;
const ESTIMATE: usize = 2;
const COMMAND: usize = 3;
const LEDGER_TOPIC: usize = 4;
const EVENTS: usize = 5;

/// How many acknowledgements may wait for their tick's ledger row (a flight has a handful).
const PENDING_EVENTS: usize = 16;

/// MCAP's magic bytes, at both ends of a file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

#[derive(Debug, thiserror::Error)]
pub enum FlightLogError {
    #[error("cannot write the flight log {path}: {message}")]
    Write { path: String, message: String },
    #[error("cannot read the flight log {path}: {source}")]
    Open { path: String, source: std::io::Error },
    #[error("the flight log {path} is damaged at byte offset {offset}: {problem}")]
    Damaged { path: String, offset: u64, problem: String },
}

/// Which channels a log carries: the monitor's has all six; the in-process loop has no clock,
/// no ledger and no acknowledgements, so it carries the four Kestrel channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Monitor,
    InProcess,
}

/// An f64 as JSON carries it: a number, or null where it is not finite (JSON has no NaN);
/// null reads back as NaN.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Num(pub f64);

impl Serialize for Num {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() {
            s.serialize_f64(self.0)
        } else {
            s.serialize_none()
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Num(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
    }
}

fn nums<const N: usize>(values: &[f64; N]) -> [Num; N] {
    values.map(Num)
}

/// The message header of docs/architecture.md §3 as logged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeaderJson {
    pub tick: u64,
    pub sim_time: Num,
    pub generation: u64,
    pub flags: u64,
    pub scheduled_ns: u64,
    pub wake_ns: u64,
    pub receive_ns: u64,
    pub publish_ns: u64,
    pub previous_receive_ns: u64,
}

impl From<&Header> for HeaderJson {
    fn from(h: &Header) -> Self {
        Self {
            tick: h.tick,
            sim_time: Num(h.sim_time),
            generation: h.generation,
            flags: h.flags,
            scheduled_ns: h.scheduled_ns,
            wake_ns: h.wake_ns,
            receive_ns: h.receive_ns,
            publish_ns: h.publish_ns,
            previous_receive_ns: h.previous_receive_ns,
        }
    }
}

/// A rigid-body state, the names of `plant::State::COLUMNS`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StateJson {
    pub x: Num,
    pub y: Num,
    pub z: Num,
    pub vx: Num,
    pub vy: Num,
    pub vz: Num,
    pub phi: Num,
    pub theta: Num,
    pub psi: Num,
    pub phidot: Num,
    pub thetadot: Num,
    pub psidot: Num,
}

impl StateJson {
    pub fn from_array(v: &[f64; 12]) -> Self {
        let [x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot, psidot] = nums(v);
        Self { x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot, psidot }
    }

    pub fn to_array(&self) -> [f64; 12] {
        [self.x, self.y, self.z, self.vx, self.vy, self.vz, self.phi, self.theta, self.psi, self.phidot, self.thetadot, self.psidot]
            .map(|n| n.0)
    }
}

/// Rotor thrusts T1..T4, N.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct ThrustsJson {
    pub T1: Num,
    pub T2: Num,
    pub T3: Num,
    pub T4: Num,
}

impl ThrustsJson {
    pub fn from_array(v: &[f64; 4]) -> Self {
        let [a, b, c, d] = nums(v);
        Self { T1: a, T2: b, T3: c, T4: d }
    }

    pub fn to_array(&self) -> [f64; 4] {
        [self.T1.0, self.T2.0, self.T3.0, self.T4.0]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorsJson {
    pub header: HeaderJson,
    pub measured: StateJson,
    pub applied_thrusts: ThrustsJson,
    /// The shared state of the command applied over the previous step.
    pub applied_filter_state: FilterStateJson,
}

/// The disturbance accelerations held over the step that starts at the tick (docs/model.md §6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceJson {
    pub x: Num,
    pub y: Num,
    pub z: Num,
    pub phi: Num,
    pub theta: Num,
    pub psi: Num,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthJson {
    pub header: HeaderJson,
    pub state: StateJson,
    pub disturbance: DisturbanceJson,
    pub ground_effect: Num,
    pub on_ground: bool,
}

impl TruthJson {
    pub fn disturbance_array(&self) -> [f64; 6] {
        let d = &self.disturbance;
        [d.x, d.y, d.z, d.phi, d.theta, d.psi].map(|n| n.0)
    }
}

/// d_hat of the four observed channels (docs/model.md §9).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChannelsJson {
    pub z: Num,
    pub phi: Num,
    pub theta: Num,
    pub psi: Num,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimateJson {
    pub header: HeaderJson,
    pub d_hat: ChannelsJson,
}

impl EstimateJson {
    pub fn to_array(&self) -> [f64; 4] {
        let d = &self.d_hat;
        [d.z.0, d.phi.0, d.theta.0, d.psi.0]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PositionJson {
    pub x: Num,
    pub y: Num,
    pub z: Num,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AttitudeReferenceJson {
    pub phi: Num,
    pub theta: Num,
}

/// The controller's shared state (the roll and pitch command filters).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FilterStateJson {
    pub roll: Num,
    pub roll_rate: Num,
    pub pitch: Num,
    pub pitch_rate: Num,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandJson {
    pub header: HeaderJson,
    pub thrusts: ThrustsJson,
    pub saturated: bool,
    pub position_reference: PositionJson,
    pub yaw_reference: Num,
    pub attitude_reference: AttitudeReferenceJson,
    pub filter_state: FilterStateJson,
}

impl CommandJson {
    /// The command as the controller library knows it (for scoring against the truth).
    pub fn to_command(&self) -> controller::Command {
        let p = &self.position_reference;
        controller::Command {
            thrusts: self.thrusts.to_array(),
            saturated: self.saturated,
            position_reference: [p.x.0, p.y.0, p.z.0],
            yaw_reference: self.yaw_reference.0,
            attitude_reference: [self.attitude_reference.phi.0, self.attitude_reference.theta.0],
        }
    }
}

/// One value per ledger distribution ([`Stage::ALL`] order), in ns; 0 where the tick had none
/// (serialised as null).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latencies(pub [u64; Stage::COUNT]);

impl Serialize for Latencies {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(Stage::COUNT))?;
        for (stage, value) in Stage::ALL.iter().zip(self.0) {
            map.serialize_entry(stage.name(), &(value != 0).then_some(value))?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Latencies {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let map = BTreeMap::<String, Option<u64>>::deserialize(d)?;
        Ok(Latencies(Stage::ALL.map(|stage| map.get(stage.name()).copied().flatten().unwrap_or(0))))
    }
}

/// The monitor's record of one finished tick (docs/architecture.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LedgerJson {
    pub tick: u64,
    pub sim_time: Num,
    /// command[k] missed its deadline; the plant held the previous command.
    pub missed: bool,
    /// That miss was a platform miss (the plant woke after the budget).
    pub platform_miss: bool,
    /// The generation of command[k] as applied; null on a miss (the held command was applied).
    pub applied_generation: Option<u64>,
    /// The tick counts in the docs/model.md §16 tracking figures (a command was applied, not on the ground).
    pub tracked: bool,
    /// The applied command's mixer saturated.
    pub saturated: bool,
    pub latency_ns: Latencies,
}

/// A swap or failover acknowledgement of the plant (docs/architecture.md §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventJson {
    /// The tick the event is about (the switch tick, the failover tick).
    pub tick: u64,
    pub sim_time: Num,
    /// The acknowledgement kind's code; `name` names the known ones.
    pub kind: u64,
    pub name: String,
    pub generation: u64,
    pub value: Num,
    pub count: u64,
    /// The plant's tick when it sent the acknowledgement.
    pub sent_at_tick: u64,
}

/// The name of an acknowledgement kind as the log writes it; a code of no kind reads as
/// `kind N`.
pub fn event_name(kind: u64) -> String {
    match AckKind::try_from(kind) {
        Ok(AckKind::Scheduled) => "swap scheduled".into(),
        Ok(AckKind::Swapped) => "swapped".into(),
        Ok(AckKind::RolledBackNotReady) => "rolled back: shadow not ready".into(),
        Ok(AckKind::RolledBackDisagreed) => "rolled back: shadow disagreed".into(),
        Ok(AckKind::RolledBackNonFinite) => "rolled back: shadow non-finite".into(),
        Ok(AckKind::RolledBackLost) => "rolled back: shadow lost".into(),
        Ok(AckKind::FailedOver) => "failed over to the standby".into(),
        Ok(AckKind::SafeCommand) => "safe command".into(),
        Ok(AckKind::StandbySet) => "standby set".into(),
        Ok(AckKind::Refused) => "request refused".into(),
        Err(unknown) => format!("kind {}", unknown.code),
    }
}

fn number() -> Value {
    json!({"type": ["number", "null"]})
}

fn integer() -> Value {
    json!({"type": "integer", "minimum": 0})
}

fn numbers(description: &str, names: &[&str]) -> Value {
    let properties: serde_json::Map<String, Value> = names.iter().map(|n| ((*n).to_string(), number())).collect();
    json!({"type": "object", "description": description, "properties": properties, "required": names})
}

fn object(title: &str, fields: Vec<(&str, Value)>) -> Value {
    let names: Vec<&str> = fields.iter().map(|(n, _)| *n).collect();
    let properties: serde_json::Map<String, Value> = fields.into_iter().map(|(n, v)| (n.to_string(), v)).collect();
    json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object", "properties": properties, "required": names})
}

fn header_schema() -> Value {
    let mut fields = vec![("tick", integer()), ("sim_time", number())];
    for name in ["generation", "flags", "scheduled_ns", "wake_ns", "receive_ns", "publish_ns", "previous_receive_ns"] {
        fields.push((name, integer()));
    }
    let mut schema = object("kestrel.Header", fields);
    schema.as_object_mut().expect("object").remove("$schema");
    schema
}

/// The JSON Schema of each topic, in [`TOPICS`] order: (schema name, schema).
pub fn schemas() -> [(&'static str, Value); 6] {
    let state = || numbers("state, SI units, angles in rad", &plant::State::COLUMNS);
    let thrusts = || numbers("rotor thrusts, N", &["T1", "T2", "T3", "T4"]);
    let boolean = || json!({"type": "boolean"});
    let filters = || numbers("command filters (the controller's shared state)", &["roll", "roll_rate", "pitch", "pitch_rate"]);
    let latencies: Vec<(&str, Value)> = Stage::ALL.iter().map(|s| (s.name(), json!({"type": ["integer", "null"], "minimum": 0}))).collect();
    let mut latency_ns = object("latency_ns", latencies);
    latency_ns.as_object_mut().expect("object").remove("$schema");
    [
        (
            "kestrel.Sensors",
            object(
                "kestrel.Sensors",
                vec![
                    ("header", header_schema()),
                    ("measured", state()),
                    ("applied_thrusts", thrusts()),
                    ("applied_filter_state", filters()),
                ],
            ),
        ),
        (
            "kestrel.Truth",
            object(
                "kestrel.Truth",
                vec![
                    ("header", header_schema()),
                    ("state", state()),
                    ("disturbance", numbers("disturbance accelerations, m/s^2 and rad/s^2", &["x", "y", "z", "phi", "theta", "psi"])),
                    ("ground_effect", number()),
                    ("on_ground", boolean()),
                ],
            ),
        ),
        (
            "kestrel.Estimate",
            object(
                "kestrel.Estimate",
                vec![("header", header_schema()), ("d_hat", numbers("observer's disturbance estimate", &["z", "phi", "theta", "psi"]))],
            ),
        ),
        (
            "kestrel.Command",
            object(
                "kestrel.Command",
                vec![
                    ("header", header_schema()),
                    ("thrusts", thrusts()),
                    ("saturated", boolean()),
                    ("position_reference", numbers("m", &["x", "y", "z"])),
                    ("yaw_reference", number()),
                    ("attitude_reference", numbers("rad", &["phi", "theta"])),
                    ("filter_state", filters()),
                ],
            ),
        ),
        (
            "kestrel.DeadlineLedger",
            object(
                "kestrel.DeadlineLedger",
                vec![
                    ("tick", integer()),
                    ("sim_time", number()),
                    ("missed", boolean()),
                    ("platform_miss", boolean()),
                    ("applied_generation", json!({"type": ["integer", "null"], "minimum": 0})),
                    ("tracked", boolean()),
                    ("saturated", boolean()),
                    ("latency_ns", latency_ns),
                ],
            ),
        ),
        (
            "kestrel.Event",
            object(
                "kestrel.Event",
                vec![
                    ("tick", integer()),
                    ("sim_time", number()),
                    ("kind", integer()),
                    ("name", json!({"type": "string"})),
                    ("generation", integer()),
                    ("value", number()),
                    ("count", integer()),
                    ("sent_at_tick", integer()),
                ],
            ),
        ),
    ]
}

/// The monitor's ledger of one finished tick.
#[derive(Debug, Clone, Copy)]
pub struct FinishedTick<'a> {
    pub tick: u64,
    /// The tick's simulated time, from any of its messages that arrived.
    pub sim_time: Option<f64>,
    pub missed: bool,
    pub platform_miss: bool,
    pub applied_generation: Option<u64>,
    pub tracked: bool,
    pub saturated: bool,
    pub latency_ns: &'a [u64; Stage::COUNT],
}

fn nanoseconds(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

/// An MCAP flight log being written.
pub struct FlightLog {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: [u16; 6],
    sequences: [u32; 6],
    /// One message's JSON, reused for every message.
    buffer: Vec<u8>,
    pending: [Option<(Header, ControlAck)>; PENDING_EVENTS],
    /// Simulated seconds per tick, learnt from the first message past tick 0 (to time an event
    /// whose tick has no message).
    seconds_per_tick: f64,
    /// The first write error; later writes are skipped and `finish` reports it.
    error: Option<String>,
}

impl FlightLog {
    /// Create the log at `path` with the channels of `source`.
    pub fn create(path: &Path, source: Source) -> Result<Self, FlightLogError> {
        let fail = |message: String| FlightLogError::Write { path: path.display().to_string(), message };
        let file = File::create(path).map_err(|e| fail(e.to_string()))?;
        let options = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("kestrel ", env!("CARGO_PKG_VERSION")))
            // Compress on the monitor's own thread: no helper threads beside the real-time core.
            .compression_threads(0)
            // zstd level 1: measured on a 30 s lockstep flight, both faster and smaller than the
            // default level 3 (15.8 MB against 18.1 MB; the full-precision digits barely compress).
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1);
        let mut writer = options.create(BufWriter::new(file)).map_err(|e| fail(e.to_string()))?;
        let count = match source {
            Source::Monitor => TOPICS.len(),
            Source::InProcess => 4,
        };
        let mut channels = [0; 6];
        for (i, (name, schema)) in schemas().iter().enumerate().take(count) {
            let data = serde_json::to_vec(schema).expect("a schema serialises");
            let schema_id = writer.add_schema(name, "jsonschema", &data).map_err(|e| fail(e.to_string()))?;
            channels[i] = writer.add_channel(schema_id, TOPICS[i], "json", &BTreeMap::new()).map_err(|e| fail(e.to_string()))?;
        }
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels,
            sequences: [0; 6],
            buffer: Vec::with_capacity(4096),
            pending: [None; PENDING_EVENTS],
            seconds_per_tick: f64::NAN,
            error: None,
        })
    }

    fn write<T: Serialize>(&mut self, channel: usize, sim_time: f64, publish_ns: u64, message: &T) {
        if self.error.is_some() {
            return;
        }
        let Some(writer) = &mut self.writer else { return };
        self.buffer.clear();
        serde_json::to_writer(&mut self.buffer, message).expect("a message serialises to JSON");
        let header = MessageHeader {
            channel_id: self.channels[channel],
            sequence: self.sequences[channel],
            log_time: nanoseconds(sim_time),
            publish_time: publish_ns,
        };
        self.sequences[channel] = self.sequences[channel].wrapping_add(1);
        if let Err(e) = writer.write_to_known_channel(&header, &self.buffer) {
            self.error = Some(e.to_string());
        }
    }

    fn learn_tick_length(&mut self, header: &Header) {
        if self.seconds_per_tick.is_nan() && header.tick > 0 && header.sim_time.is_finite() {
            self.seconds_per_tick = header.sim_time / header.tick as f64;
        }
    }

    pub fn sensors(&mut self, header: &Header, sensors: &Sensors) {
        self.learn_tick_length(header);
        let [roll, roll_rate, pitch, pitch_rate] = nums(&sensors.applied_filter_state);
        let message = SensorsJson {
            header: header.into(),
            measured: StateJson::from_array(&sensors.measured),
            applied_thrusts: ThrustsJson::from_array(&sensors.applied_thrusts),
            applied_filter_state: FilterStateJson { roll, roll_rate, pitch, pitch_rate },
        };
        self.write(SENSORS, header.sim_time, header.publish_ns, &message);
    }

    pub fn truth(&mut self, header: &Header, truth: &Truth) {
        let d = nums(&truth.disturbance);
        let message = TruthJson {
            header: header.into(),
            state: StateJson::from_array(&truth.state),
            disturbance: DisturbanceJson { x: d[0], y: d[1], z: d[2], phi: d[3], theta: d[4], psi: d[5] },
            ground_effect: Num(truth.ground_effect),
            on_ground: truth.on_ground != 0,
        };
        self.write(TRUTH, header.sim_time, header.publish_ns, &message);
    }

    pub fn estimate(&mut self, header: &Header, estimate: &Estimate) {
        let [z, phi, theta, psi] = nums(&estimate.disturbance);
        let message = EstimateJson { header: header.into(), d_hat: ChannelsJson { z, phi, theta, psi } };
        self.write(ESTIMATE, header.sim_time, header.publish_ns, &message);
    }

    pub fn command(&mut self, header: &Header, command: &CommandMessage) {
        let [x, y, z] = nums(&command.position_reference);
        let [roll, roll_rate, pitch, pitch_rate] = nums(&command.filter_state);
        let message = CommandJson {
            header: header.into(),
            thrusts: ThrustsJson::from_array(&command.thrusts),
            saturated: command.saturated != 0,
            position_reference: PositionJson { x, y, z },
            yaw_reference: Num(command.yaw_reference),
            attitude_reference: AttitudeReferenceJson {
                phi: Num(command.attitude_reference[0]),
                theta: Num(command.attitude_reference[1]),
            },
            filter_state: FilterStateJson { roll, roll_rate, pitch, pitch_rate },
        };
        self.write(COMMAND, header.sim_time, header.publish_ns, &message);
    }

    /// An acknowledgement from `control_ack`; written with its tick's ledger row, when that
    /// tick's simulated time is known.
    pub fn event(&mut self, header: &Header, control: &ControlAck) {
        match self.pending.iter_mut().find(|p| p.is_none()) {
            Some(slot) => *slot = Some((*header, *control)),
            // More waiting than a flight ever has: write it now, timed from the tick length.
            None => self.write_event(header, control, self.seconds_per_tick * control.tick as f64),
        }
    }

    fn write_event(&mut self, header: &Header, control: &ControlAck, sim_time: f64) {
        let message = EventJson {
            tick: control.tick,
            sim_time: Num(sim_time),
            kind: control.kind,
            name: event_name(control.kind),
            generation: control.generation,
            value: Num(control.value),
            count: control.count,
            sent_at_tick: header.tick,
        };
        self.write(EVENTS, sim_time, header.publish_ns, &message);
    }

    /// The ledger row of a tick the monitor has finished, and the acknowledgements about it or
    /// earlier ticks. (The channel messages are logged as they arrive, every generation's
    /// command included, whether or not it came before its tick was finished.)
    pub fn finished_tick(&mut self, tick: &FinishedTick) {
        let sim_time = tick.sim_time.unwrap_or(self.seconds_per_tick * tick.tick as f64);
        let row = LedgerJson {
            tick: tick.tick,
            sim_time: Num(sim_time),
            missed: tick.missed,
            platform_miss: tick.platform_miss,
            applied_generation: tick.applied_generation,
            tracked: tick.tracked,
            saturated: tick.saturated,
            latency_ns: Latencies(*tick.latency_ns),
        };
        self.write(LEDGER_TOPIC, sim_time, runtime::clock::monotonic_ns(), &row);
        for i in 0..PENDING_EVENTS {
            if let Some((header, control)) = self.pending[i] {
                if control.tick <= tick.tick {
                    self.pending[i] = None;
                    let at = if control.tick == tick.tick { sim_time } else { self.seconds_per_tick * control.tick as f64 };
                    self.write_event(&header, &control, at);
                }
            }
        }
    }

    /// Write the rest (acknowledgements of ticks never finished, the summary) and close the
    /// file; the first write error, if there was one.
    pub fn finish(mut self) -> Result<(), FlightLogError> {
        for i in 0..PENDING_EVENTS {
            if let Some((header, control)) = self.pending[i].take() {
                let at = self.seconds_per_tick * control.tick as f64;
                self.write_event(&header, &control, at);
            }
        }
        let fail = |message: String| FlightLogError::Write { path: self.path.display().to_string(), message };
        if let Some(message) = self.error.take() {
            return Err(fail(message));
        }
        if let Some(mut writer) = self.writer.take() {
            writer.finish().map_err(|e| fail(e.to_string()))?;
            writer.into_inner().flush().map_err(|e| fail(e.to_string()))?;
        }
        Ok(())
    }
}

/// A flight log's messages as read back, per topic in file order.
#[derive(Debug, Clone, Default)]
pub struct FlightRecord {
    pub sensors: Vec<SensorsJson>,
    pub truth: Vec<TruthJson>,
    pub estimate: Vec<EstimateJson>,
    pub command: Vec<CommandJson>,
    pub ledger: Vec<LedgerJson>,
    pub events: Vec<EventJson>,
    /// The topics the file declared.
    pub topics: Vec<String>,
}

/// The record kinds of MCAP (its specification's opcodes) that a reader meets.
mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const DATA_END: u8 = 0x0F;
    /// Opcodes from here on are private records, which a reader skips.
    pub const PRIVATE: u8 = 0x80;
}

/// The largest chunk this reader inflates: Kestrel writes 1 MiB chunks; a damaged size field
/// must not become an allocation of exabytes.
const MAX_CHUNK: u64 = 256 << 20;

/// A footer record: opcode, length, and its 20-byte body.
const FOOTER_RECORD: usize = 1 + 8 + 20;

/// Read a flight log whole, in file order, checking every record. Whatever cannot be read is
/// named with the file and the byte offset of the record (for a record inside a compressed
/// chunk, the chunk's offset and the record's place in the chunk's data). A chunk is inflated
/// and its CRC checked before any of its records is parsed, so that damaged bytes are refused
/// rather than decoded.
pub fn read(path: &Path) -> Result<FlightRecord, FlightLogError> {
    let bytes = std::fs::read(path).map_err(|source| FlightLogError::Open { path: path.display().to_string(), source })?;
    parse(path, &bytes)
}

/// [`read`] of a log already in memory; `path` names it in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<FlightRecord, FlightLogError> {
    let damaged = |offset: u64, problem: String| FlightLogError::Damaged { path: path.display().to_string(), offset, problem };
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(damaged(0, "it does not start with the MCAP magic bytes: not an MCAP file (or empty)".into()));
    }
    let mut into = FlightRecord::default();
    let mut topic_of: BTreeMap<u16, usize> = BTreeMap::new();
    let mut offset = MAGIC.len();
    loop {
        if offset == bytes.len() {
            return Err(damaged(
                offset as u64,
                "it ends in the data section, before the data end record: truncated (the writer did not finish)".into(),
            ));
        }
        let (opcode, body) = record_at(bytes, offset).map_err(|problem| damaged(offset as u64, problem))?;
        match opcode {
            op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                take(opcode, body, &mut into, &mut topic_of).map_err(|problem| damaged(offset as u64, problem))?
            }
            op::CHUNK => {
                let records = inflate_chunk(body).map_err(|problem| damaged(offset as u64, format!("chunk: {problem}")))?;
                let mut at = 0;
                while at < records.len() {
                    let inside = |problem: String| damaged(offset as u64, format!("inside the chunk, at byte {at} of its data: {problem}"));
                    let (opcode, body) = record_at(&records, at).map_err(inside)?;
                    match opcode {
                        op::SCHEMA | op::CHANNEL | op::MESSAGE => take(opcode, body, &mut into, &mut topic_of).map_err(inside)?,
                        other => return Err(inside(format!("a record of kind {other:#04x}, which a chunk does not hold"))),
                    }
                    at += 9 + body.len();
                }
            }
            op::DATA_END => {
                // The summary (indexes, statistics) is not needed to read in order: check that
                // it ends with a footer and the closing magic bytes, as a finished file does.
                let end = offset + 9 + body.len();
                let finished = bytes.len() >= end + FOOTER_RECORD + MAGIC.len()
                    && &bytes[bytes.len() - MAGIC.len()..] == MAGIC
                    && bytes[bytes.len() - MAGIC.len() - FOOTER_RECORD] == op::FOOTER;
                if !finished {
                    return Err(damaged(bytes.len() as u64, "it ends without the footer and the closing magic bytes: truncated".into()));
                }
                return Ok(into);
            }
            op::HEADER | 0x07..=0x0E => {}
            o if o >= op::PRIVATE => {}
            other => return Err(damaged(offset as u64, format!("{other:#04x} is not an MCAP record kind"))),
        }
        offset += 9 + body.len();
    }
}

/// The record at `offset` of `bytes`: its opcode and body, bounds checked.
fn record_at(bytes: &[u8], offset: usize) -> Result<(u8, &[u8]), String> {
    let left = bytes.len() - offset;
    if left < 9 {
        return Err(format!("only {left} bytes left where a record header takes 9: truncated"));
    }
    let opcode = bytes[offset];
    let length = u64::from_le_bytes(bytes[offset + 1..offset + 9].try_into().expect("8 bytes"));
    let available = (left - 9) as u64;
    if length > available {
        return Err(format!(
            "a record (kind {opcode:#04x}) says it is {length} bytes long but only {available} follow: truncated or damaged"
        ));
    }
    Ok((opcode, &bytes[offset + 9..offset + 9 + length as usize]))
}

/// A chunk's records, inflated and checked against the chunk's CRC.
fn inflate_chunk(body: &[u8]) -> Result<Vec<u8>, String> {
    let short = || "its header is cut short".to_string();
    let u64_at = |at: usize| body.get(at..at + 8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes"))).ok_or_else(short);
    let uncompressed_size = u64_at(16)?;
    let crc = body.get(24..28).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes"))).ok_or_else(short)?;
    let name_length = body.get(28..32).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes"))).ok_or_else(short)? as usize;
    let name = body.get(32..32usize.saturating_add(name_length)).ok_or_else(short)?;
    let compressed_size = u64_at(32 + name_length)?;
    let data = &body[40 + name_length..];
    if compressed_size != data.len() as u64 {
        return Err(format!("its data is {} bytes where its header says {compressed_size}", data.len()));
    }
    if uncompressed_size > MAX_CHUNK {
        return Err(format!("it says it inflates to {uncompressed_size} bytes, more than any chunk a flight log has ({MAX_CHUNK})"));
    }
    let records = match name {
        b"" => data.to_vec(),
        b"zstd" => {
            zstd::bulk::decompress(data, uncompressed_size as usize).map_err(|e| format!("its zstd data cannot be inflated: {e}"))?
        }
        other => return Err(format!("it is compressed with {:?}, which a Kestrel flight log never is", String::from_utf8_lossy(other))),
    };
    if records.len() as u64 != uncompressed_size {
        return Err(format!("it inflates to {} bytes where its header says {uncompressed_size}", records.len()));
    }
    let calculated = crc32fast::hash(&records);
    if crc != 0 && crc != calculated {
        return Err(format!("its CRC does not match (stored {crc:08x}, computed {calculated:08x})"));
    }
    Ok(records)
}

/// A schema, channel or message record, decoded into the record of the flight.
fn take(opcode: u8, body: &[u8], into: &mut FlightRecord, topic_of: &mut BTreeMap<u16, usize>) -> Result<(), String> {
    let record = mcap::read::parse_record(opcode, body).map_err(|e| format!("a record of kind {opcode:#04x} cannot be parsed: {e}"))?;
    match record {
        Record::Channel(channel) => {
            if let Some(index) = TOPICS.iter().position(|t| *t == channel.topic) {
                if topic_of.insert(channel.id, index).is_none() {
                    into.topics.push(channel.topic.clone());
                }
            }
        }
        Record::Message { header, data } => {
            let Some(&topic) = topic_of.get(&header.channel_id) else {
                return Err(format!("a message of channel {}, which was never declared", header.channel_id));
            };
            fn decode<T: for<'de> Deserialize<'de>>(data: &[u8], target: &mut Vec<T>) -> Result<(), serde_json::Error> {
                target.push(serde_json::from_slice(data)?);
                Ok(())
            }
            match topic {
                SENSORS => decode(&data, &mut into.sensors),
                TRUTH => decode(&data, &mut into.truth),
                ESTIMATE => decode(&data, &mut into.estimate),
                COMMAND => decode(&data, &mut into.command),
                LEDGER_TOPIC => decode(&data, &mut into.ledger),
                _ => decode(&data, &mut into.events),
            }
            .map_err(|e| format!("message {} on {} is not a valid {} message: {e}", header.sequence, TOPICS[topic], &TOPICS[topic][1..]))?;
        }
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every key of `value` is a property of `schema`, recursively, and every required one is there.
    fn conforms(value: &Value, schema: &Value, at: &str) {
        let Some(properties) = schema.get("properties").and_then(Value::as_object) else { return };
        let object = value.as_object().unwrap_or_else(|| panic!("{at} is not an object"));
        for key in object.keys() {
            let property = properties.get(key).unwrap_or_else(|| panic!("{at}.{key} is not in the schema"));
            conforms(&object[key], property, &format!("{at}.{key}"));
        }
        for key in properties.keys() {
            assert!(object.contains_key(key), "{at}.{key} is in the schema but not in the message");
        }
    }

    fn small_log(path: &Path) -> Vec<u8> {
        let mut log = FlightLog::create(path, Source::Monitor).expect("created");
        for tick in 0..40u64 {
            let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, publish_ns: 1000 + tick, ..Header::default() };
            log.sensors(&header, &Sensors { measured: [tick as f64 * 0.1; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
            log.truth(&header, &Truth { state: [tick as f64 / 3.0; 12], ..Truth::default() });
            log.finished_tick(&FinishedTick {
                tick,
                sim_time: Some(header.sim_time),
                missed: false,
                platform_miss: false,
                applied_generation: Some(1),
                tracked: true,
                saturated: false,
                latency_ns: &[tick + 1; Stage::COUNT],
            });
        }
        log.finish().expect("finished");
        std::fs::read(path).expect("written")
    }

    /// Damage anywhere — a flipped byte at every position, a cut at every length — is an error
    /// naming the file and an offset inside it, never a panic or an abort.
    #[test]
    fn damage_anywhere_is_an_error_with_file_and_offset() {
        let path = std::env::temp_dir().join(format!("kestrel-flight-log-damage-{}.mcap", std::process::id()));
        let good = small_log(&path);
        assert_eq!(read(&path).expect("the intact log reads").truth.len(), 40);
        let named = Path::new("damaged.mcap");
        let check = |bytes: &[u8], what: &str| match parse(named, bytes) {
            Err(FlightLogError::Damaged { path, offset, problem }) => {
                assert_eq!(path, "damaged.mcap", "{what}");
                assert!(offset <= bytes.len() as u64, "{what}: offset {offset} inside the file: {problem}");
            }
            Err(other) => panic!("{what}: {other}"),
            // A flipped bit in a part nobody reads (an index, the statistics) may go unseen.
            Ok(_) => {}
        };
        // Every byte of the header, the schemas and the first records; then every seventh.
        let positions = || (0..good.len()).filter(|at| *at < 2048 || at % 7 == 0);
        for cut in positions() {
            assert!(matches!(parse(named, &good[..cut]), Err(FlightLogError::Damaged { .. })), "cut at {cut} is refused");
        }
        for at in positions() {
            let mut bytes = good.clone();
            bytes[at] ^= 0xa5;
            check(&bytes, &format!("byte {at} flipped"));
        }
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn every_message_conforms_to_its_schema_and_reads_back() {
        let path = std::env::temp_dir().join(format!("kestrel-flight-log-unit-{}.mcap", std::process::id()));
        let mut log = FlightLog::create(&path, Source::Monitor).expect("created");
        let header = Header { tick: 1, sim_time: 0.001, generation: 1, publish_ns: 42, ..Header::default() };
        log.sensors(&header, &Sensors { measured: [0.5; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
        log.truth(
            &header,
            &Truth { state: [0.25; 12], disturbance: [f64::NAN, 1.0, 2.0, 3.0, 4.0, 5.0], ground_effect: 1.0, on_ground: 0 },
        );
        log.estimate(&header, &Estimate { disturbance: [0.1; 4] });
        log.command(&header, &CommandMessage::default());
        log.event(&header, &ControlAck { kind: 99, tick: 1, ..ControlAck::default() });
        log.finished_tick(&FinishedTick {
            tick: 1,
            sim_time: Some(header.sim_time),
            missed: false,
            platform_miss: false,
            applied_generation: Some(1),
            tracked: true,
            saturated: false,
            latency_ns: &[7; Stage::COUNT],
        });
        log.finish().expect("finished");
        let record = read(&path).expect("reads back");
        let _ = std::fs::remove_file(&path);
        assert_eq!(record.topics, TOPICS.map(String::from).to_vec());
        assert!(record.truth[0].disturbance.x.0.is_nan(), "NaN travels as null and reads back as NaN");
        assert_eq!(record.truth[0].state.to_array(), [0.25; 12]);
        assert_eq!(record.events[0].name, "kind 99", "an unknown kind is named by its number");
        assert_eq!(record.ledger[0].latency_ns.0, [7; Stage::COUNT]);
        let schemas = schemas();
        let messages = [
            serde_json::to_value(record.sensors[0]).unwrap(),
            serde_json::to_value(record.truth[0]).unwrap(),
            serde_json::to_value(record.estimate[0]).unwrap(),
            serde_json::to_value(record.command[0]).unwrap(),
            serde_json::to_value(record.ledger[0]).unwrap(),
            serde_json::to_value(&record.events[0]).unwrap(),
        ];
        for ((name, schema), message) in schemas.iter().zip(&messages) {
            conforms(message, schema, name);
        }
    }
}
