//! The flight log of docs/architecture.md §11: every tick's `sensors`, `truth`, `estimate` and `command`
//! (docs/architecture.md §3), the monitor's deadline ledger per tick (docs/architecture.md §5) and the
//! swap/failover acknowledgements (docs/architecture.md §7), as one MCAP file that Foxglove and
//! PlotJuggler open without plugins: zstd chunks of one simulated second each, one channel per
//! topic, protobuf messages (message encoding `protobuf`) each with its schema as a
//! FileDescriptorSet (schema encoding `protobuf`): Kestrel's own of `graph/proto/kestrel.proto`
//! ([`crate::messages`]) and the Foxglove SDK's well-known `foxglove.FrameTransform` and
//! `foxglove.SceneUpdate`. Log time is the simulated time, publish time the writer's
//! CLOCK_MONOTONIC stamp, both in nanoseconds.
//!
//! This module writes the log (the monitor of `kestrel fly`, and `kestrel sim --flight-log` from
//! the in-process loop) and reads it back for `kestrel report`, naming the file and the byte
//! offset of whatever it cannot read. Writing reuses one buffer and never blocks on the loop:
//! the monitor logs each message as it drains it and each ledger row as it finishes a tick,
//! off the real-time core. Each chunk is closed, pushed to the file and synced to the disk when
//! its last tick is logged, so a log whose writer died reads up to its last complete chunk
//! ([`Partial`]).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, Pose, Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3,
};
use foxglove::{Encode, Schema};
use mcap::records::{op, Record};
use prost::Message;

use controller::wire::{CommandMessage, Estimate, Sensors};
use runtime::ledger::Stage;
use runtime::protocol::{AckKind, ControlAck};
use runtime::wire::Header;

use crate::channels::Truth;
use crate::live::{Live, LiveError};
use crate::messages as pb;
use mcap_writer::{McapWriter, MAGIC};

mod mcap_writer;

/// The topics, in channel order.
pub const TOPICS: [&str; 6] = ["/sensors", "/truth", "/estimate", "/command", "/deadline_ledger", "/events"];
const SENSORS: usize = 0;
const TRUTH: usize = 1;
const ESTIMATE: usize = 2;
const COMMAND: usize = 3;
const LEDGER_TOPIC: usize = 4;
const EVENTS: usize = 5;

/// The vehicle's pose as Foxglove's 3D panel reads it: a `foxglove.FrameTransform` from
/// `world` to `body` per truth sample.
pub const POSE_TOPIC: &str = "/vehicle/pose";
/// The reference the applied command tracks, as Foxglove's 3D panel reads it: a
/// `foxglove.FrameTransform` from `world` to `reference` (position and yaw references) per tick.
pub const REFERENCE_TOPIC: &str = "/reference/pose";
/// The scene of Foxglove's 3D panel: a `foxglove.SceneUpdate` with the vehicle (arms and rotors,
/// locked to `body`) and the landing pad (in `world`, under the start), at tick 0 and again at
/// the start of every chunk, so that a client joining late or seeking has it.
pub const SCENE_TOPIC: &str = "/scene";
/// The schema name Foxglove's 3D panel knows a transform by.
/// The channel slot of [`POSE_TOPIC`], after the six of [`TOPICS`].
const POSE: usize = 6;
const REFERENCE: usize = 7;
const SCENE: usize = 8;
/// Slots of the channels every log has room for (a later generation's commands get one more
/// each, [`generation_command_topic`]).
const FIXED_CHANNELS: usize = 9;

/// The topic of generation `generation`'s commands: `/command` for the first, `/command/N` for
/// each later one, so that no topic's log time ever goes backwards (generations answer the
/// same ticks at different moments).
pub fn generation_command_topic(generation: u64) -> String {
    if generation <= runtime::pipeline::FIRST_GENERATION {
        TOPICS[COMMAND].to_string()
    } else {
        format!("{}/{generation}", TOPICS[COMMAND])
    }
}

/// How many acknowledgements may wait for their tick's ledger row (a flight has a handful).
const PENDING_EVENTS: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum FlightLogError {
    #[error("cannot write the flight log {path}: {message}")]
    Write { path: String, message: String },
    #[error("cannot read the flight log {path}: {source}")]
    Open { path: String, source: std::io::Error },
    #[error("cannot read the flight log {path}: {problem}")]
    Refused { path: String, problem: String },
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

/// The kind of a fault planned with `kestrel fly --fault` in `/events` (no acknowledgement has
/// this code): its name says what and whom, its value the duration in seconds (0 for none),
/// its count the ticks of non-finite commands (0 for to the end).
pub const FAULT_EVENT: u64 = 100;

/// The name of the metadata record that makes a log enough to reproduce its flight
/// ([`FlightInfo`]).
pub const FLIGHT_METADATA: &str = "kestrel.flight";

/// The name of the metadata record of controller generation `generation` ([`ControllerInfo`]).
pub fn controller_metadata(generation: u64) -> String {
    format!("kestrel.controller.{generation}")
}

/// What reproduces a flight (docs/architecture.md §11), in its log's [`FLIGHT_METADATA`]
/// record, written before the first message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FlightInfo {
    /// The writer's crate version ([`crate::version::VERSION`]).
    pub version: String,
    /// The git commit it was built from ([`crate::version::COMMIT`]); empty outside a checkout.
    pub commit: String,
    pub run_id: String,
    /// lockstep, realtime or inprocess.
    pub mode: String,
    /// The one seed of every random stream (also in `config`).
    pub seed: u64,
    /// The resolved configuration, as the run's `config.toml` holds it.
    pub config: String,
}

impl FlightInfo {
    /// This program's record of a flight.
    pub fn new(run_id: &str, mode: &str, seed: u64, config: String) -> Self {
        FlightInfo {
            version: crate::version::VERSION.into(),
            commit: crate::version::COMMIT.into(),
            run_id: run_id.into(),
            mode: mode.into(),
            seed,
            config,
        }
    }

    pub fn to_entries(&self) -> BTreeMap<String, String> {
        [
            ("version", self.version.clone()),
            ("commit", self.commit.clone()),
            ("run_id", self.run_id.clone()),
            ("mode", self.mode.clone()),
            ("seed", self.seed.to_string()),
            ("config", self.config.clone()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// The record of `log`: None when it has none (a log of a Kestrel before 0.1.0's replay),
    /// an error naming the entry that is missing or not what it should be.
    pub fn of(log: &FlightRecord) -> Result<Option<Self>, String> {
        let Some(entries) = log.metadata.get(FLIGHT_METADATA) else { return Ok(None) };
        let entry =
            |key: &str| entries.get(key).cloned().ok_or_else(|| format!("the metadata record {FLIGHT_METADATA:?} has no {key:?} entry"));
        let seed = entry("seed")?;
        Ok(Some(FlightInfo {
            version: entry("version")?,
            commit: entry("commit")?,
            run_id: entry("run_id")?,
            mode: entry("mode")?,
            seed: seed.parse().map_err(|_| format!("the metadata record {FLIGHT_METADATA:?} has seed {seed:?}, not a whole number"))?,
            config: entry("config")?,
        }))
    }

    /// `0.1.0 (commit 0123…)`: the program that wrote the log, as [`crate::version::program`] names this one.
    pub fn program(&self) -> String {
        crate::version::describe(&self.version, &self.commit)
    }
}

/// What controller generation `generation` ran, in its log's [`controller_metadata`] record,
/// written when its first command is logged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControllerInfo {
    pub generation: u64,
    /// A built-in law's name (`dsmndobc`), or `exec PATH ARGS` for a program of one's own.
    pub program: String,
    /// Its setup (`controller-N.toml`): law, reference, nominal model and gains.
    pub setup: String,
}

impl ControllerInfo {
    pub fn to_entries(&self) -> BTreeMap<String, String> {
        [("generation", self.generation.to_string()), ("program", self.program.clone()), ("setup", self.setup.clone())]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect()
    }

    /// Every generation's record in `log`, in generation order.
    pub fn all(log: &FlightRecord) -> Result<Vec<Self>, String> {
        let mut all = Vec::new();
        for (name, entries) in &log.metadata {
            let Some(generation) = name.strip_prefix("kestrel.controller.") else { continue };
            let generation: u64 = generation.parse().map_err(|_| format!("a metadata record named {name:?}: not a generation"))?;
            let entry = |key: &str| entries.get(key).cloned().ok_or_else(|| format!("the metadata record {name:?} has no {key:?} entry"));
            all.push(ControllerInfo { generation, program: entry("program")?, setup: entry("setup")? });
        }
        all.sort_by_key(|c| c.generation);
        Ok(all)
    }
}

/// The name of an acknowledgement kind as the log writes it; a code of no kind reads as
/// `kind N`.
pub fn event_name(kind: u64) -> String {
    if kind == FAULT_EVENT {
        return "fault".into();
    }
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
        Ok(AckKind::Paused) => "paused".into(),
        Ok(AckKind::Resumed) => "resumed".into(),
        Err(unknown) => format!("kind {}", unknown.code),
    }
}

/// The schema of each topic, in [`TOPICS`] order: its message of `graph/proto/kestrel.proto`,
/// with the compiled file as its data.
pub fn schemas() -> [Schema; 6] {
    ["kestrel.Sensors", "kestrel.Truth", "kestrel.Estimate", "kestrel.Command", "kestrel.DeadlineLedger", "kestrel.Event"]
        .map(|name| Schema::new(name, pb::ENCODING, pb::DESCRIPTOR_SET))
}

/// A well-known Foxglove message's schema (the SDK's own FileDescriptorSet).
fn foxglove_schema<T: Encode>() -> Schema {
    T::get_schema().expect("the SDK's well-known messages have a schema")
}

/// `world` to `body` at simulated time `t` for a state in `State::to_array` order: the
/// position, and the Z-Y-X Euler angles (psi, theta, phi: docs/model.md §3) as a quaternion.
fn body_transform(t: f64, state: &[f64; 12]) -> FrameTransform {
    pose_transform(t, "body", &[state[0], state[1], state[2], state[6], state[7], state[8]])
}

/// `world` to `child` at simulated time `t` for a pose x, y, z, phi, theta, psi.
fn pose_transform(t: f64, child: &str, pose: &[f64; 6]) -> FrameTransform {
    let (phi, theta, psi) = (pose[3] / 2.0, pose[4] / 2.0, pose[5] / 2.0);
    let (sr, cr, sp, cp, sy, cy) = (phi.sin(), phi.cos(), theta.sin(), theta.cos(), psi.sin(), psi.cos());
    FrameTransform {
        timestamp: Some(timestamp(t)),
        parent_frame_id: "world".into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: pose[0], y: pose[1], z: pose[2] }),
        rotation: Some(Quaternion {
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
            w: cr * cp * cy + sr * sp * sy,
        }),
    }
}

/// Simulated time `t`, s, as Foxglove's time (whole seconds saturate at `u32::MAX`).
fn timestamp(t: f64) -> Timestamp {
    let ns = nanoseconds(t);
    Timestamp::new(u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX), (ns % 1_000_000_000) as u32)
}

/// The scene at simulated time `t`: the vehicle, locked to `body` (two crossed arms of
/// 2 `arm_length` and a rotor disc at each end), and the landing pad on the ground in `world`
/// at `pad`. A lifetime of zero keeps each until the next update replaces it.
fn scene_update(t: f64, arm_length: f64, pad: [f64; 2]) -> SceneUpdate {
    let pose = |[x, y, z]: [f64; 3]| {
        Some(Pose { position: Some(Vector3 { x, y, z }), orientation: Some(Quaternion { w: 1.0, ..Quaternion::default() }) })
    };
    let size = |[x, y, z]: [f64; 3]| Some(Vector3 { x, y, z });
    let color = |[r, g, b, a]: [f64; 4]| Some(Color { r, g, b, a });
    let cube = |position, extent, rgba| CubePrimitive { pose: pose(position), size: size(extent), color: color(rgba) };
    let cylinder = |position, extent, rgba| CylinderPrimitive {
        pose: pose(position),
        size: size(extent),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: color(rgba),
    };
    let (arm, rotor) = ([0.2, 0.2, 0.25, 1.0], [0.1, 0.45, 0.9, 0.7]);
    let span = 2.0 * arm_length;
    let rotors = [[arm_length, 0.0], [0.0, arm_length], [-arm_length, 0.0], [0.0, -arm_length]]
        .iter()
        .map(|[x, y]| cylinder([*x, *y, 0.02], [0.8 * arm_length, 0.8 * arm_length, 0.01], rotor))
        .collect();
    let entity = |frame: &str, id: &str, cubes, cylinders| SceneEntity {
        timestamp: Some(timestamp(t)),
        frame_id: frame.into(),
        id: id.into(),
        lifetime: Some(Duration::default()),
        frame_locked: true,
        cubes,
        cylinders,
        ..SceneEntity::default()
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            entity("body", "vehicle", vec![cube([0.0; 3], [span, 0.03, 0.02], arm), cube([0.0; 3], [0.03, span, 0.02], arm)], rotors),
            entity("world", "landing pad", Vec::new(), vec![cylinder([pad[0], pad[1], 0.0], [1.0, 1.0, 0.01], [0.95, 0.6, 0.1, 0.8])]),
        ],
    }
}

/// What stands in a ledger row for the samples of its tick the log does not hold
/// (`[record] sample_every`, docs/architecture.md §11): a replay recomputes them and checks each
/// against these. All absent for a tick the log holds whole.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TickDigests {
    /// [`truth_digest_of`] the tick's truth.
    pub truth: Option<u64>,
    /// [`SignalDigest`] of the tick's estimate and commands.
    pub signals: Option<u64>,
    /// The estimate is in `signals`.
    pub estimated: bool,
    /// Bit g-1: generation g's command is in `signals`.
    pub answered: u64,
}

impl TickDigests {
    /// The digests a ledger row carries.
    pub fn of(row: &pb::DeadlineLedger) -> Self {
        Self { truth: row.truth_digest, signals: row.signal_digest, estimated: row.estimated(), answered: row.answered() }
    }

    /// Generation `generation`'s command of the tick is in the signal digest.
    pub fn answered_by(&self, generation: u64) -> bool {
        (1..=SignalDigest::GENERATIONS).contains(&generation) && self.answered & (1 << (generation - 1)) != 0
    }
}

/// The digest of one tick's truth that a ledger row carries in its place: the truth digest's
/// own feed ([`plant::digest::Digest::record_truth`]) of that tick alone.
pub fn truth_digest_of(record: &plant::TruthRecord) -> u64 {
    let mut digest = plant::digest::Digest::new();
    digest.record_truth(record);
    digest.value()
}

/// The digest of a tick's estimate and commands that a ledger row carries in their place
/// (`signal_digest`): the one definition the monitor that writes it and the replay that checks
/// it share. Fed the tick, then the estimate, then the commands in generation order: the values
/// a replay sets against logged ones (the four thrusts and the four filter states).
#[derive(Debug, Clone, Copy)]
pub struct SignalDigest {
    digest: plant::digest::Digest,
    estimated: bool,
    answered: u64,
}

impl SignalDigest {
    /// Generations 1 to this fit the row's `answered` bits; a later one's commands are logged.
    pub const GENERATIONS: u64 = 64;

    pub fn new(tick: u64) -> Self {
        let mut digest = plant::digest::Digest::new();
        digest.u64(tick);
        Self { digest, estimated: false, answered: 0 }
    }

    pub fn estimate(&mut self, disturbance: &[f64; 4]) {
        self.digest.f64s(disturbance);
        self.estimated = true;
    }

    /// Feed generation `generation`'s command (generations in ascending order).
    pub fn command(&mut self, generation: u64, thrusts: &[f64; 4], filter_state: &[f64; 4]) {
        debug_assert!((1..=Self::GENERATIONS).contains(&generation), "a generation the row's bits hold");
        self.digest.u64(generation);
        self.digest.f64s(thrusts);
        self.digest.f64s(filter_state);
        self.answered |= 1 << (generation - 1);
    }

    /// The row's fields, with `truth` its truth digest; no signal digest when it was fed nothing.
    pub fn finish(self, truth: Option<u64>) -> TickDigests {
        let fed = self.estimated || self.answered != 0;
        TickDigests { truth, signals: fed.then_some(self.digest.value()), estimated: self.estimated, answered: self.answered }
    }
}

/// The monitor's ledger of one finished tick.
#[derive(Debug, Clone, Copy)]
pub struct FinishedTick<'a> {
    pub tick: u64,
    /// The tick's simulated time, from any of its messages that arrived.
    pub sim_time: Option<f64>,
    pub missed: bool,
    pub platform_miss: bool,
    pub host_miss: bool,
    pub applied_generation: Option<u64>,
    pub tracked: bool,
    pub saturated: bool,
    pub latency_ns: &'a [u64; Stage::COUNT],
    /// What stands for the samples of the tick the log does not hold.
    pub digests: TickDigests,
}

fn nanoseconds(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

/// Simulated seconds a chunk of the log spans at most. Each chunk is closed and pushed to the
/// file when its last tick is logged, so a log whose writer dies (a SIGKILL, a full disk, a
/// power cut) reads up to its last closed chunk: at most this much of the flight is lost.
pub const CHUNK_SECONDS: f64 = 1.0;

/// Pushes what the writer has written from the page cache to the disk (`fdatasync`) on a
/// thread of its own, so that the writer never waits for the disk (a sync takes milliseconds,
/// tens on a busy disk); a request made while another waits is the same request.
struct Syncer {
    request: Option<std::sync::mpsc::SyncSender<()>>,
    thread: Option<std::thread::JoinHandle<Option<String>>>,
}

impl Syncer {
    fn start(file: File) -> std::io::Result<Self> {
        let (request, requests) = std::sync::mpsc::sync_channel::<()>(1);
        let thread = std::thread::Builder::new().name("flight-log-sync".into()).spawn(move || {
            let mut error = None;
            for () in requests {
                if let Err(e) = file.sync_data() {
                    error.get_or_insert_with(|| format!("cannot push it to the disk: {e}"));
                }
            }
            error
        })?;
        Ok(Self { request: Some(request), thread: Some(thread) })
    }

    fn sync(&self) {
        if let Some(request) = &self.request {
            // Full: a sync is already waiting to start, and it covers what was written since.
            let _ = request.try_send(());
        }
    }

    /// Wait for the syncs asked for; the first error.
    fn stop(&mut self) -> Option<String> {
        self.request = None;
        let thread = self.thread.take()?;
        thread.join().unwrap_or_else(|_| Some("its sync thread panicked".into()))
    }
}

/// An MCAP flight log being written.
pub struct FlightLog {
    path: PathBuf,
    writer: Option<McapWriter>,
    source: Source,
    /// The longest a chunk spans, simulated seconds.
    chunk_seconds: f64,
    /// Ticks per chunk, from `chunk_seconds` and the tick length once it is known (0 before).
    ticks_per_chunk: u64,
    /// Each closed chunk goes to the disk, so that a power cut loses at most the open one.
    syncer: Syncer,
    /// Per channel slot ([`TOPICS`] order, then [`POSE`], then later generations' commands):
    /// its id and its next sequence number; None for a topic this source has no channel of.
    channels: Vec<Option<(u16, u32)>>,
    /// The schema of commands, for a later generation's channel.
    command_schema: u16,
    /// (generation, slot) of every generation after the first whose commands have a channel.
    generation_slots: Vec<(u64, usize)>,
    /// One message's encoding, reused for every message.
    buffer: Vec<u8>,
    pending: [Option<(Header, ControlAck)>; PENDING_EVENTS],
    /// A message went into the open chunk since it began.
    chunk_has_messages: bool,
    /// Metadata records waiting for the open chunk to close ([`FlightLog::metadata`]).
    pending_metadata: Vec<mcap::records::Metadata>,
    /// Simulated seconds per tick, learnt from the first message past tick 0 (to time an event
    /// whose tick has no message).
    seconds_per_tick: f64,
    /// The first write error; later writes are skipped and `finish` reports it.
    error: Option<String>,
    /// What each channel slot carries (topic, schema), for the live view.
    descriptors: Vec<Option<ChannelDescriptor>>,
    /// The live view, when the flight serves one: every message goes to it too (throttled).
    live: Option<Live>,
    /// The vehicle's arm length, m, for the scene's model ([`FlightLog::set_vehicle`]); no
    /// scene is written without it.
    arm_length: Option<f64>,
    /// The landing pad's x and y: under the first position logged.
    pad: Option<[f64; 2]>,
    /// Every this many ticks the log holds a tick whole ([`FlightLog::set_sample_every`]).
    sample_every: u64,
}

/// A channel of the log, as the live view advertises it.
#[derive(Debug, Clone)]
struct ChannelDescriptor {
    topic: String,
    schema: Schema,
}

impl FlightLog {
    /// Create the log at `path` with the channels of `source`; a chunk spans [`CHUNK_SECONDS`].
    pub fn create(path: &Path, source: Source) -> Result<Self, FlightLogError> {
        Self::with_chunk_seconds(path, source, CHUNK_SECONDS)
    }

    /// [`FlightLog::create`] with chunks of at most `chunk_seconds` of simulated time (at least
    /// one tick each).
    pub fn with_chunk_seconds(path: &Path, source: Source, chunk_seconds: f64) -> Result<Self, FlightLogError> {
        let fail = |message: String| FlightLogError::Write { path: path.display().to_string(), message };
        let file = File::create(path).map_err(|e| fail(e.to_string()))?;
        let syncer = Syncer::start(file.try_clone().map_err(|e| fail(e.to_string()))?).map_err(|e| fail(e.to_string()))?;
        let spill_dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        // zstd level 1, compressed on the monitor's own thread (no helper threads beside the
        // real-time core): measured on a 30 s lockstep flight, both faster and smaller than
        // level 3 (15.8 MB against 18.1 MB; the full-precision digits barely compress).
        let mut writer = McapWriter::create(file, spill_dir, "", concat!("kestrel ", env!("CARGO_PKG_VERSION")), 1)
            .map_err(|e| fail(format!("cannot start it: {e}")))?;
        let count = match source {
            Source::Monitor => TOPICS.len(),
            Source::InProcess => 4,
        };
        let mut channels = vec![None; FIXED_CHANNELS];
        let mut descriptors = vec![None; FIXED_CHANNELS];
        let mut command_schema = 0;
        let fixed = schemas().into_iter().take(count).enumerate().map(|(i, schema)| (i, TOPICS[i], schema));
        let foxglove = [
            (POSE, POSE_TOPIC, foxglove_schema::<FrameTransform>()),
            (REFERENCE, REFERENCE_TOPIC, foxglove_schema::<FrameTransform>()),
            (SCENE, SCENE_TOPIC, foxglove_schema::<SceneUpdate>()),
        ];
        // One schema record per schema name: the pose and the reference share theirs.
        let mut schema_ids: BTreeMap<String, u16> = BTreeMap::new();
        for (slot, topic, schema) in fixed.chain(foxglove) {
            let schema_id = match schema_ids.get(&schema.name) {
                Some(&id) => id,
                None => {
                    let id = writer.add_schema(&schema.name, &schema.encoding, &schema.data).map_err(|e| fail(e.to_string()))?;
                    *schema_ids.entry(schema.name.clone()).or_insert(id)
                }
            };
            let channel = writer.add_channel(schema_id, topic, pb::ENCODING, &BTreeMap::new()).map_err(|e| fail(e.to_string()))?;
            channels[slot] = Some((channel, 0));
            descriptors[slot] = Some(ChannelDescriptor { topic: topic.to_string(), schema });
            if slot == COMMAND {
                command_schema = schema_id;
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            source,
            chunk_seconds,
            ticks_per_chunk: 0,
            syncer,
            channels,
            command_schema,
            generation_slots: Vec::with_capacity(16),
            buffer: Vec::with_capacity(4096),
            pending: [None; PENDING_EVENTS],
            chunk_has_messages: false,
            pending_metadata: Vec::new(),
            seconds_per_tick: f64::NAN,
            error: None,
            descriptors,
            live: None,
            arm_length: None,
            pad: None,
            sample_every: 1,
        })
    }

    /// Hold whole only every `ticks`-th tick (`[record] sample_every`): the samples a replay
    /// recomputes go to the log at those ticks alone, and digests in the ledger stand for them
    /// at the others (the writer's caller decides which it logs, [`FlightLog::holds_whole`]).
    pub fn set_sample_every(&mut self, ticks: u64) {
        self.sample_every = ticks.max(1);
    }

    /// Whether the log holds tick `tick` whole.
    pub fn holds_whole(&self, tick: u64) -> bool {
        tick.is_multiple_of(self.sample_every)
    }

    /// The vehicle the scene draws: arms of `arm_length` m from the centre to each rotor.
    pub fn set_vehicle(&mut self, arm_length: f64) {
        self.arm_length = Some(arm_length);
    }

    /// The reference the applied command tracks at simulated time `sim_time` (its position and
    /// yaw references), as a transform from `world` to `reference`.
    pub fn reference(&mut self, sim_time: f64, publish_ns: u64, position_reference: &[f64; 3], yaw_reference: f64) {
        let [x, y, z] = *position_reference;
        let pose = pose_transform(sim_time, "reference", &[x, y, z, 0.0, 0.0, yaw_reference]);
        self.write(REFERENCE, sim_time, publish_ns, &pose);
    }

    /// Serve the log's messages live as well (throttled, [`Live::log`]): every channel it has
    /// now and every one it makes later is advertised.
    pub fn attach_live(&mut self, mut live: Live) -> Result<(), LiveError> {
        for (slot, descriptor) in self.descriptors.iter().enumerate() {
            if let Some(d) = descriptor {
                live.add_channel(slot, &d.topic, &d.schema, slot != EVENTS)?;
            }
        }
        self.live = Some(live);
        Ok(())
    }

    fn write<M: Message>(&mut self, channel: usize, sim_time: f64, publish_ns: u64, message: &M) {
        // A log that can no longer be written still feeds the live view.
        if self.error.is_some() && self.live.is_none() {
            return;
        }
        let Some(Some((channel_id, sequence))) = self.channels.get_mut(channel) else { return };
        self.buffer.clear();
        message.encode(&mut self.buffer).expect("a Vec grows to hold any message");
        let log_time = nanoseconds(sim_time);
        if let Some(live) = &mut self.live {
            live.log(channel, log_time, &self.buffer);
        }
        let Some(writer) = self.writer.as_mut().filter(|_| self.error.is_none()) else { return };
        let written = writer.write_message(*channel_id, *sequence, log_time, publish_ns, &self.buffer);
        *sequence = sequence.wrapping_add(1);
        if let Err(e) = written {
            self.error = Some(e.to_string());
        }
        self.chunk_has_messages = true;
    }

    fn learn_tick_length(&mut self, header: &Header) {
        if self.seconds_per_tick.is_nan() && header.tick > 0 && header.sim_time.is_finite() && header.sim_time > 0.0 {
            self.seconds_per_tick = header.sim_time / header.tick as f64;
            self.ticks_per_chunk = ((self.chunk_seconds / self.seconds_per_tick + 1e-9).floor() as u64).max(1);
        }
    }

    /// Everything of `tick` is logged: close the chunk when the tick is its last, push it to
    /// the file (the writer writes the chunk and its message indexes and flushes its buffer)
    /// and have it synced to the disk.
    fn tick_logged(&mut self, tick: u64) {
        if self.ticks_per_chunk == 0 || !(tick + 1).is_multiple_of(self.ticks_per_chunk) || self.error.is_some() {
            return;
        }
        if let Some(writer) = &mut self.writer {
            match writer.close_chunk() {
                Ok(()) => {
                    self.chunk_has_messages = false;
                    // Metadata that came while the chunk was open goes between it and the
                    // next, pushed to the file with it.
                    if !self.pending_metadata.is_empty() {
                        self.write_pending_metadata();
                        if let Some(Err(e)) = self.writer.as_mut().map(|w| w.close_chunk()) {
                            self.error.get_or_insert(e.to_string());
                        }
                    }
                    self.syncer.sync()
                }
                Err(e) => self.error = Some(e.to_string()),
            }
        }
    }

    fn write_pending_metadata(&mut self) {
        let Some(writer) = &mut self.writer else { return };
        for metadata in self.pending_metadata.drain(..) {
            if self.error.is_some() {
                break;
            }
            if let Err(e) = writer.write_metadata(&metadata.name, &metadata.metadata) {
                self.error = Some(e.to_string());
            }
        }
    }

    pub fn sensors(&mut self, header: &Header, sensors: &Sensors) {
        self.learn_tick_length(header);
        let message = pb::Sensors::of(header, sensors);
        self.write(SENSORS, header.sim_time, header.publish_ns, &message);
    }

    pub fn truth(&mut self, header: &Header, truth: &Truth) {
        let message = pb::Truth::of(header, truth);
        self.write(TRUTH, header.sim_time, header.publish_ns, &message);
        let pose = body_transform(header.sim_time, &truth.state);
        self.write(POSE, header.sim_time, header.publish_ns, &pose);
        let pad = *self.pad.get_or_insert([truth.state[0], truth.state[1]]);
        let chunk_starts = header.tick == 0 || (self.ticks_per_chunk > 0 && header.tick.is_multiple_of(self.ticks_per_chunk));
        if let (Some(arm_length), true) = (self.arm_length, chunk_starts) {
            self.write(SCENE, header.sim_time, header.publish_ns, &scene_update(header.sim_time, arm_length, pad));
        }
    }

    /// The channel slot of `generation`'s commands, made when its first command comes.
    fn command_slot(&mut self, generation: u64) -> usize {
        if generation <= runtime::pipeline::FIRST_GENERATION {
            return COMMAND;
        }
        if let Some(&(_, slot)) = self.generation_slots.iter().find(|(g, _)| *g == generation) {
            return slot;
        }
        let slot = self.channels.len();
        let added = match &mut self.writer {
            Some(writer) if self.error.is_none() => {
                writer.add_channel(self.command_schema, &generation_command_topic(generation), pb::ENCODING, &BTreeMap::new())
            }
            _ => return COMMAND,
        };
        match added {
            Ok(id) => self.channels.push(Some((id, 0))),
            Err(e) => {
                self.error = Some(e.to_string());
                self.channels.push(None);
            }
        }
        let descriptor = self.descriptors[COMMAND].clone().map(|d| ChannelDescriptor { topic: generation_command_topic(generation), ..d });
        if let (Some(live), Some(d)) = (&mut self.live, &descriptor) {
            // A channel the live view cannot make is only missing there; the log has it.
            let _ = live.add_channel(slot, &d.topic, &d.schema, true);
        }
        self.descriptors.push(descriptor);
        self.generation_slots.push((generation, slot));
        slot
    }

    pub fn estimate(&mut self, header: &Header, estimate: &Estimate) {
        let message = pb::Estimate::of(header, estimate);
        self.write(ESTIMATE, header.sim_time, header.publish_ns, &message);
    }

    pub fn command(&mut self, header: &Header, command: &CommandMessage) {
        let message = pb::Command::of(header, command);
        let slot = self.command_slot(header.generation);
        self.write(slot, header.sim_time, header.publish_ns, &message);
        // In process, the command is a tick's last message; the monitor's last is the ledger row.
        if self.source == Source::InProcess {
            self.tick_logged(header.tick);
        }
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
        let message = pb::Event {
            tick: control.tick,
            sim_time,
            kind: control.kind,
            name: event_name(control.kind),
            generation: control.generation,
            value: control.value,
            count: control.count,
            sent_at_tick: header.tick,
        };
        self.write(EVENTS, sim_time, header.publish_ns, &message);
    }

    /// A planned fault, at its tick: `what` says what and whom (`fault: kill the controller`),
    /// `seconds` its duration (0 for none), `ticks` those of non-finite commands (0: to the end).
    pub fn fault(&mut self, tick: u64, what: String, seconds: f64, ticks: u64) {
        let sim_time = self.seconds_per_tick * tick as f64;
        let message =
            pb::Event { tick, sim_time, kind: FAULT_EVENT, name: what, generation: 0, value: seconds, count: ticks, sent_at_tick: tick };
        self.write(EVENTS, sim_time, runtime::clock::monotonic_ns(), &message);
    }

    /// An event as another log holds it (a replay's counterfactual keeps the flight's swaps,
    /// failovers and faults at their ticks).
    pub fn logged_event(&mut self, event: &pb::Event) {
        self.write(EVENTS, event.sim_time, 0, event);
    }

    /// An MCAP attachment: a file, as Foxglove lists it beside the log (`config.toml`).
    pub fn attachment(&mut self, name: &str, media_type: &str, data: &[u8]) {
        if self.error.is_some() {
            return;
        }
        let Some(writer) = &mut self.writer else { return };
        if let Err(e) = writer.attach(0, 0, name, media_type, data) {
            self.error = Some(e.to_string());
        }
    }

    /// An MCAP metadata record named `name`, written between chunks: at once when the open
    /// chunk holds no message yet (the writer closes it first), else after the chunk
    /// closes at its last tick — closing it early would start the next chunk while messages of
    /// its ticks still come (a shadow's command, logged as it arrives), and the two chunks'
    /// time ranges would overlap. Write errors are kept for `finish`, as a message's are.
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) {
        if self.error.is_some() || self.writer.is_none() {
            return;
        }
        self.pending_metadata.push(mcap::records::Metadata { name: name.to_string(), metadata: entries });
        if !self.chunk_has_messages {
            self.write_pending_metadata();
        }
    }

    /// The ledger row of a tick the monitor has finished, and the acknowledgements about it or
    /// earlier ticks. (The channel messages are logged as they arrive, every generation's
    /// command included, whether or not it came before its tick was finished.)
    pub fn finished_tick(&mut self, tick: &FinishedTick) {
        let sim_time = tick.sim_time.unwrap_or(self.seconds_per_tick * tick.tick as f64);
        let row = pb::DeadlineLedger {
            tick: tick.tick,
            sim_time,
            missed: tick.missed,
            platform_miss: tick.platform_miss,
            applied_generation: tick.applied_generation,
            tracked: tick.tracked,
            saturated: tick.saturated,
            latency_ns: pb::Latencies::from_array(tick.latency_ns),
            host_miss: tick.host_miss,
            truth_digest: tick.digests.truth,
            signal_digest: tick.digests.signals,
            estimated: tick.digests.signals.is_some().then_some(tick.digests.estimated),
            answered: (tick.digests.answered != 0).then_some(tick.digests.answered),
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
        self.tick_logged(tick.tick);
    }

    /// Write the rest (acknowledgements of ticks never finished, the summary), close the file
    /// and sync it to the disk; the first write error, if there was one.
    pub fn finish(mut self) -> Result<(), FlightLogError> {
        for i in 0..PENDING_EVENTS {
            if let Some((header, control)) = self.pending[i].take() {
                let at = self.seconds_per_tick * control.tick as f64;
                self.write_event(&header, &control, at);
            }
        }
        self.write_pending_metadata();
        let fail = |message: String| FlightLogError::Write { path: self.path.display().to_string(), message };
        if let Some(message) = self.error.take().or_else(|| self.syncer.stop()) {
            return Err(fail(message));
        }
        if let Some(writer) = self.writer.take() {
            let file = writer.finish().map_err(|e| fail(e.to_string()))?;
            file.sync_data().map_err(|e| fail(format!("cannot push it to the disk: {e}")))?;
        }
        Ok(())
    }
}

/// A flight log's messages as read back, per topic in file order.
#[derive(Debug, Clone, Default)]
pub struct FlightRecord {
    pub sensors: Vec<pb::Sensors>,
    pub truth: Vec<pb::Truth>,
    pub estimate: Vec<pb::Estimate>,
    pub command: Vec<pb::Command>,
    pub ledger: Vec<pb::DeadlineLedger>,
    pub events: Vec<pb::Event>,
    /// The topics the file declared.
    pub topics: Vec<String>,
    /// The MCAP metadata records, by name: [`FLIGHT_METADATA`] (what reproduces the flight) and
    /// one [`controller_metadata`] record per controller generation.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The attachments, by name: their media type and bytes (`config.toml`).
    pub attachments: BTreeMap<String, (String, Vec<u8>)>,
    /// Set when the log is not whole (its writer never finished it: a crash, a full disk, a
    /// power cut): what it holds is every tick up to its last complete chunk, and nothing after.
    pub partial: Option<Partial>,
}

impl FlightRecord {
    /// Some ledger row stands for samples the log does not hold ([`TickDigests`]): the record
    /// is whole only once [`crate::replay::restore`]d.
    pub fn holds_digests(&self) -> bool {
        self.ledger.iter().any(|row| row.truth_digest.is_some() || row.signal_digest.is_some())
    }
}

/// Where a log that is not whole ends, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partial {
    /// The last tick the log holds (its ledger row, or in a log without a ledger, its every
    /// message); None when it holds no whole tick. Messages of later ticks are left out.
    pub last_tick: Option<u64>,
    /// The byte offset at which the readable part ends: the first record not read whole.
    pub offset: u64,
    /// Why it ends there: "the writer did not finish (the log ends inside the data section)",
    /// "cut inside a chunk", ...
    pub why: String,
}

/// The largest flight log read: a second of a monitor's log takes about 0.75 MB, so the longest
/// scenario (s2, 2100 s, about 1.6 GB) stays below.
pub const MAX_LOG_BYTES: u64 = 4 << 30;

/// The largest chunk (compressed or inflated) or record a reader accepts: Kestrel's chunks hold
/// one simulated second (a few megabytes); a damaged size field must not become an allocation
/// of exabytes.
const MAX_CHUNK: u64 = 256 << 20;

/// A record's opcode and length.
const RECORD_HEADER: usize = 1 + 8;

/// What a file that is not a regular file is.
fn file_kind(file_type: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if file_type.is_fifo() {
        "a FIFO (named pipe)"
    } else if file_type.is_char_device() {
        "a character device"
    } else if file_type.is_block_device() {
        "a block device"
    } else if file_type.is_socket() {
        "a socket"
    } else if file_type.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Read a flight log whole, checking every record and every index against what it indexes.
/// Only a regular file of at most [`MAX_LOG_BYTES`] is read: a FIFO, a device or a directory is
/// refused before it is opened (and the file opened is checked again), so that nothing blocks
/// on a pipe or reads a device without end. See [`parse`] for what is checked.
pub fn read(path: &Path) -> Result<FlightRecord, FlightLogError> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let open = |source: std::io::Error| FlightLogError::Open { path: path.display().to_string(), source };
    let refuse = |problem: String| FlightLogError::Refused { path: path.display().to_string(), problem };
    let check = |meta: &std::fs::Metadata| {
        if !meta.is_file() {
            return Err(refuse(format!(
                "it is {}, not a regular file: a flight log is a file its writer wrote",
                file_kind(meta.file_type())
            )));
        }
        if meta.len() > MAX_LOG_BYTES {
            return Err(refuse(format!(
                "it is {} bytes long, more than any flight log Kestrel writes ({MAX_LOG_BYTES} bytes)",
                meta.len()
            )));
        }
        Ok(())
    };
    check(&std::fs::metadata(path).map_err(open)?)?;
    // Non-blocking and no controlling terminal, in case the path was replaced since.
    let file = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY).open(path).map_err(open)?;
    let meta = file.metadata().map_err(open)?;
    check(&meta)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(MAX_LOG_BYTES + 1).read_to_end(&mut bytes).map_err(open)?;
    if bytes.len() as u64 > MAX_LOG_BYTES {
        return Err(refuse(format!("it grew past {MAX_LOG_BYTES} bytes while being read")));
    }
    parse(path, &bytes)
}

/// [`read`] of a log already in memory; `path` names it in errors.
///
/// The file's structure is walked with the `mcap` crate's reader (`mcap::sans_io::LinearReader`),
/// which checks the data section's CRC (in the data end record), the summary's CRC (in the
/// footer), the closing magic bytes and that nothing follows them; each chunk is inflated and
/// its CRC checked by the same reader before any of its records is parsed. On top of that,
/// every message index must list exactly the messages of the chunk before it, every chunk index
/// must describe its chunk (offset, length, times, sizes, compression, where its message
/// indexes are), the summary's schemas, channels, statistics and group offsets must equal what
/// the data section holds, and the footer must point at the summary. Every CRC must be present.
///
/// Whatever cannot be read is named with the file and the byte offset of the record (for a
/// record inside a compressed chunk, the chunk's offset and the record's place in the chunk's
/// data). A log that simply stops — its writer never finished, so it does not end with the
/// closing magic bytes — reads as [`Partial`] up to its last complete chunk; a finished log
/// (one that ends with the closing magic) with anything missing or different is damaged.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<FlightRecord, FlightLogError> {
    let reading = Reading::new(path, bytes);
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(reading.damaged(0, "it does not start with the MCAP magic bytes: not an MCAP file (or empty)".into()));
    }
    reading.walk()
}

/// The facts of a schema as the data section declared it: name, encoding, data.
type SchemaFacts = (String, String, Vec<u8>);

/// Where the file-level walk is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Section {
    /// Before the header record.
    Start,
    /// The data section, after the header.
    Data,
    /// After the data end record.
    Summary,
}

/// The order of the summary's groups as Kestrel's writer writes them.
fn summary_rank(opcode: u8) -> Option<u8> {
    match opcode {
        op::SCHEMA => Some(0),
        op::CHANNEL => Some(1),
        op::STATISTICS => Some(2),
        op::CHUNK_INDEX => Some(3),
        op::ATTACHMENT_INDEX => Some(4),
        op::METADATA_INDEX => Some(5),
        op::SUMMARY_OFFSET => Some(6),
        _ => None,
    }
}

/// The message indexes a chunk just read still owes: per channel, the log time and offset of
/// each of its messages, as the chunk holds them.
struct Owed {
    chunk: usize,
    expected: BTreeMap<u16, Vec<mcap::records::MessageIndexEntry>>,
    last_channel: Option<u16>,
}

/// The state of one walk over a log.
struct Reading<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    /// The file ends with MCAP's closing magic bytes: its writer finished it, so a record that
    /// runs past the end is damage, not a cut.
    finished: bool,
    reader: mcap::sans_io::LinearReader,
    /// Bytes handed to the reader.
    fed: usize,
    section: Section,
    into: FlightRecord,
    topic_of: BTreeMap<u16, usize>,
    schemas: BTreeMap<u16, SchemaFacts>,
    channels: BTreeMap<u16, mcap::records::Channel>,
    /// What each chunk read is, as its chunk index must say.
    chunks: Vec<mcap::records::ChunkIndex>,
    owed: Option<Owed>,
    message_counts: BTreeMap<u16, u64>,
    message_bounds: Option<(u64, u64)>,
    /// Where the data section ends (and the summary starts).
    data_end: usize,
    /// The summary's groups read so far, as (opcode, start, length): what its summary offsets
    /// must say.
    groups: Vec<(u8, u64, u64)>,
    summary_schemas: BTreeSet<u16>,
    summary_channels: BTreeSet<u16>,
    statistics: bool,
    chunk_indexes: usize,
    summary_offsets: usize,
    summary_offset_start: Option<usize>,
    /// The metadata records of the data section, as the summary's metadata indexes must list them.
    metadata_indexes: Vec<mcap::records::MetadataIndex>,
    /// The summary's metadata indexes read so far.
    summary_metadata_indexes: usize,
    /// The attachments of the data section, as the summary's attachment indexes must list them.
    attachment_indexes: Vec<mcap::records::AttachmentIndex>,
    summary_attachment_indexes: usize,
}

impl<'a> Reading<'a> {
    fn new(path: &'a Path, bytes: &'a [u8]) -> Self {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true)
            .with_record_length_limit(bytes.len());
        Self {
            path,
            bytes,
            finished: bytes.len() > MAGIC.len() && bytes.ends_with(MAGIC),
            reader: mcap::sans_io::LinearReader::new_with_options(options),
            fed: 0,
            section: Section::Start,
            into: FlightRecord::default(),
            topic_of: BTreeMap::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            owed: None,
            message_counts: BTreeMap::new(),
            message_bounds: None,
            data_end: 0,
            groups: Vec::new(),
            summary_schemas: BTreeSet::new(),
            summary_channels: BTreeSet::new(),
            statistics: false,
            chunk_indexes: 0,
            summary_offsets: 0,
            summary_offset_start: None,
            metadata_indexes: Vec::new(),
            summary_metadata_indexes: 0,
            attachment_indexes: Vec::new(),
            summary_attachment_indexes: 0,
        }
    }

    fn damaged(&self, offset: usize, problem: String) -> FlightLogError {
        FlightLogError::Damaged { path: self.path.display().to_string(), offset: offset as u64, problem }
    }

    /// The reader's next record (opcode and length), feeding it the file as it asks.
    fn next_record(&mut self) -> Option<Result<(u8, usize), mcap::McapError>> {
        loop {
            match self.reader.next_event()? {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.bytes.len() - self.fed);
                    self.reader.insert(n).copy_from_slice(&self.bytes[self.fed..self.fed + n]);
                    self.reader.notify_read(n);
                    self.fed += n;
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => return Some(Ok((opcode, data.len()))),
                Err(e) => return Some(Err(e)),
            }
        }
    }

    /// The file ends at `at`, before a whole file's end (`what` says how): a partial log when
    /// the writer did not finish it (`why` says where it stopped), damage when it did.
    fn ran_out(mut self, at: usize, why: String, what: String) -> Result<FlightRecord, FlightLogError> {
        if self.finished {
            return Err(self.damaged(
                at,
                format!("{what}; the file ends with the closing magic bytes, as only a finished log does: damaged, not cut short"),
            ));
        }
        // A cut may leave the chunk before it owing some of its message indexes: what it holds
        // is whole (its CRC was checked), so it counts.
        self.owed = None;
        let into = &mut self.into;
        let last_tick = if into.topics.iter().any(|t| t == TOPICS[LEDGER_TOPIC]) {
            into.ledger.iter().map(|r| r.tick).max()
        } else {
            // Without a ledger, the last tick of which every declared topic has its message.
            [
                into.sensors.iter().map(|m| m.header.tick).max(),
                into.truth.iter().map(|m| m.header.tick).max(),
                into.estimate.iter().map(|m| m.header.tick).max(),
                into.command.iter().map(|m| m.header.tick).max(),
            ]
            .into_iter()
            .zip(TOPICS)
            .filter(|(_, topic)| into.topics.iter().any(|t| t == topic))
            .map(|(tick, _)| tick)
            .min()
            .flatten()
        };
        let held = |tick: u64| last_tick.is_some_and(|last| tick <= last);
        into.sensors.retain(|m| held(m.header.tick));
        into.truth.retain(|m| held(m.header.tick));
        into.estimate.retain(|m| held(m.header.tick));
        into.command.retain(|m| held(m.header.tick));
        into.ledger.retain(|m| held(m.tick));
        into.events.retain(|m| held(m.tick));
        into.partial = Some(Partial { last_tick, offset: at as u64, why });
        Ok(self.into)
    }

    /// Why a file ends inside the record at `at` (of kind `opcode`, `length` bytes long).
    fn cut_inside(&self, opcode: u8, length: u64) -> String {
        match (self.section, opcode) {
            (Section::Start, _) => "cut inside the header record: the log holds nothing".into(),
            (Section::Data, op::CHUNK) if length == u64::MAX => {
                "the writer did not finish (the log ends inside a chunk it never closed)".into()
            }
            (Section::Data, op::CHUNK) => "cut inside a chunk".into(),
            (Section::Data, op::MESSAGE_INDEX) => "cut inside the message indexes after a chunk".into(),
            (Section::Data, op::DATA_END) => "cut inside the data end record (the data section is whole, but its CRC is lost)".into(),
            (Section::Data, _) => "cut inside a record of the data section".into(),
            (Section::Summary, op::FOOTER) => "cut inside the footer (the data section is whole, its CRC checked)".into(),
            (Section::Summary, _) => "cut inside the summary (the data section is whole, its CRC checked)".into(),
        }
    }

    fn walk(mut self) -> Result<FlightRecord, FlightLogError> {
        let mut offset = MAGIC.len();
        loop {
            let left = self.bytes.len() - offset;
            // A file system's unwritten blocks after a power cut read as zeros; MCAP has no
            // record of kind 0.
            if left > 0 && self.bytes[offset] == 0 && self.bytes[offset..].iter().all(|b| *b == 0) {
                let why = format!("the writer did not finish (the log ends in {left} zero bytes, blocks never written)");
                return self.ran_out(offset, why, format!("{left} zero bytes where a record starts"));
            }
            if left == 0 {
                let why = match self.section {
                    Section::Start => "the writer did not finish (the log holds only the magic bytes)".to_string(),
                    Section::Data => "the writer did not finish (the log ends inside the data section)".to_string(),
                    Section::Summary => "cut inside the summary (the data section is whole, its CRC checked)".to_string(),
                };
                return self.ran_out(offset, why, "the file ends before its footer".into());
            }
            if left < RECORD_HEADER {
                let why = format!("cut inside a record's header: {left} of its 9 bytes are in the file");
                return self.ran_out(offset, why, format!("only {left} bytes left where a record header takes 9"));
            }
            let opcode = self.bytes[offset];
            let length = u64::from_le_bytes(self.bytes[offset + 1..offset + RECORD_HEADER].try_into().expect("8 bytes"));
            let available = (left - RECORD_HEADER) as u64;
            if length > available {
                let mut why = self.cut_inside(opcode, length);
                if length != u64::MAX {
                    why += &format!(": {available} of its {length} bytes are in the file");
                }
                let what = format!("a record of kind {opcode:#04x} says it is {length} bytes long but only {available} follow");
                return self.ran_out(offset, why, what);
            }
            let length = length as usize;
            // The records whose kind no Kestrel log has are refused before the reader sees them.
            self.expect_kind(offset, opcode)?;
            match self.next_record() {
                Some(Ok((o, l))) if o == opcode && l == length => {}
                Some(Ok((o, l))) => {
                    return Err(self.damaged(offset, format!("the reader found a record of kind {o:#04x}, {l} bytes long, where one of kind {opcode:#04x}, {length} bytes long, starts")))
                }
                Some(Err(e)) => return Err(self.damaged(offset, explain(opcode, offset, e))),
                None => return Err(self.damaged(offset, "the reader found no record where one starts".into())),
            }
            let body = &self.bytes[offset + RECORD_HEADER..offset + RECORD_HEADER + length];
            let end = offset + RECORD_HEADER + length;
            self.take_record(offset, opcode, body)?;
            offset = end;
            if opcode == op::FOOTER {
                break;
            }
        }
        // The closing magic bytes, and nothing after them.
        let left = self.bytes.len() - offset;
        if left < MAGIC.len() && MAGIC.starts_with(&self.bytes[offset..]) {
            let why = format!(
                "cut inside the closing magic bytes, {left} of 8 in the file (the data section and the summary are whole, their CRCs checked)"
            );
            return self.ran_out(offset, why, format!("only {left} of the 8 closing magic bytes"));
        }
        match self.next_record() {
            None => Ok(self.into),
            Some(Ok((opcode, _))) => {
                Err(self.damaged(offset + MAGIC.len(), format!("a record of kind {opcode:#04x} after the closing magic bytes")))
            }
            Some(Err(mcap::McapError::BytesAfterEndMagic)) => Err(self.damaged(
                offset + MAGIC.len(),
                format!(
                    "{} bytes follow the closing magic bytes (a log written twice, or appended to)",
                    self.bytes.len() - offset - MAGIC.len()
                ),
            )),
            Some(Err(e)) => Err(self.damaged(offset, format!("where the closing magic bytes belong: {e}"))),
        }
    }

    /// Refuse a record of a kind a Kestrel log never holds where it stands.
    fn expect_kind(&self, offset: usize, opcode: u8) -> Result<(), FlightLogError> {
        let allowed = match self.section {
            Section::Start => opcode == op::HEADER,
            Section::Data => matches!(opcode, op::CHUNK | op::MESSAGE_INDEX | op::METADATA | op::ATTACHMENT | op::DATA_END),
            Section::Summary => summary_rank(opcode).is_some() || opcode == op::FOOTER,
        };
        if allowed {
            return Ok(());
        }
        let where_ = match self.section {
            Section::Start => "where the header record belongs",
            Section::Data => "in the data section",
            Section::Summary => "in the summary",
        };
        Err(self.damaged(offset, format!("a record of kind {opcode:#04x} {where_}, which a Kestrel flight log never has there")))
    }

    /// Check one record of the file and take what it holds.
    fn take_record(&mut self, offset: usize, opcode: u8, body: &[u8]) -> Result<(), FlightLogError> {
        let parsed = mcap::parse_record(opcode, body)
            .map_err(|e| self.damaged(offset, format!("a record of kind {opcode:#04x} cannot be parsed: {e}")))?;
        if opcode != op::MESSAGE_INDEX {
            self.settle_owed(offset)?;
        }
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, problem));
        match parsed {
            Record::Header(_) => self.section = Section::Data,
            Record::Chunk { header, data } => {
                let records = self.chunk(offset, &header, data.len(), body.len())?;
                self.chunks.push(records);
            }
            Record::MessageIndex(index) => {
                let Some(owed) = &mut self.owed else {
                    return fail(self, format!("a message index (channel {}) that follows no chunk", index.channel_id));
                };
                if owed.last_channel.is_some_and(|c| c >= index.channel_id) {
                    return fail(self, format!("a message index of channel {} out of order", index.channel_id));
                }
                owed.last_channel = Some(index.channel_id);
                let chunk = owed.chunk;
                match owed.expected.remove(&index.channel_id) {
                    Some(expected) if expected == index.records => {}
                    Some(expected) => {
                        return fail(
                            self,
                            format!(
                                "the message index of channel {} does not list the messages of the chunk at byte offset {} ({} entries against {} messages, or other times or offsets)",
                                index.channel_id,
                                self.chunks[chunk].chunk_start_offset,
                                index.records.len(),
                                expected.len()
                            ),
                        )
                    }
                    None => {
                        return fail(
                            self,
                            format!(
                                "a message index of channel {}, which has no message in the chunk at byte offset {}",
                                index.channel_id, self.chunks[chunk].chunk_start_offset
                            ),
                        )
                    }
                }
                let facts = &mut self.chunks[chunk];
                facts.message_index_offsets.insert(index.channel_id, offset as u64);
                facts.message_index_length += (RECORD_HEADER + body.len()) as u64;
            }
            Record::Metadata(metadata) => {
                if self.into.metadata.contains_key(&metadata.name) {
                    return fail(self, format!("a second metadata record named {:?}", metadata.name));
                }
                self.metadata_indexes.push(mcap::records::MetadataIndex {
                    offset: offset as u64,
                    length: (RECORD_HEADER + body.len()) as u64,
                    name: metadata.name.clone(),
                });
                self.into.metadata.insert(metadata.name, metadata.metadata);
            }
            Record::Attachment { header, data, crc } => {
                if crc == 0 {
                    return fail(self, format!("the attachment {:?} has no CRC (a Kestrel flight log always has one)", header.name));
                }
                if crc32fast::hash(&body[..body.len() - 4]) != crc {
                    return fail(self, format!("the attachment {:?} does not match its CRC", header.name));
                }
                if self.into.attachments.contains_key(&header.name) {
                    return fail(self, format!("a second attachment named {:?}", header.name));
                }
                self.attachment_indexes.push(mcap::records::AttachmentIndex {
                    offset: offset as u64,
                    length: (RECORD_HEADER + body.len()) as u64,
                    log_time: header.log_time,
                    create_time: header.create_time,
                    data_size: data.len() as u64,
                    name: header.name.clone(),
                    media_type: header.media_type.clone(),
                });
                self.into.attachments.insert(header.name, (header.media_type, data.into_owned()));
            }
            Record::AttachmentIndex(index) => {
                let (records, read) = (&self.attachment_indexes, &mut self.summary_attachment_indexes);
                if let Err(problem) = next_summary_index(records, read, index, ("attachment index", "attachments", "its attachment")) {
                    return fail(self, problem);
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::MetadataIndex(index) => {
                let (records, read) = (&self.metadata_indexes, &mut self.summary_metadata_indexes);
                if let Err(problem) = next_summary_index(records, read, index, ("metadata index", "metadata records", "its record")) {
                    return fail(self, problem);
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::DataEnd(end) => {
                if body.len() != 4 {
                    return fail(self, format!("the data end record is {} bytes long where it takes 4", body.len()));
                }
                if end.data_section_crc == 0 {
                    return fail(self, "the data end record has no CRC (a Kestrel flight log always has one)".into());
                }
                self.section = Section::Summary;
                self.data_end = offset + RECORD_HEADER + body.len();
            }
            Record::Schema { header, data } => {
                let known = self.schemas.get(&header.id);
                if known != Some(&(header.name.clone(), header.encoding.clone(), data.to_vec())) {
                    return fail(self, format!("the summary's schema {} ({:?}) is not the data section's", header.id, header.name));
                }
                if !self.summary_schemas.insert(header.id) {
                    return fail(self, format!("the summary repeats schema {} twice", header.id));
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::Channel(channel) => {
                if self.channels.get(&channel.id) != Some(&channel) {
                    return fail(self, format!("the summary's channel {} ({:?}) is not the data section's", channel.id, channel.topic));
                }
                if !self.summary_channels.insert(channel.id) {
                    return fail(self, format!("the summary repeats channel {} twice", channel.id));
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::Statistics(statistics) => {
                let (start, end) = self.message_bounds.unwrap_or((0, 0));
                let expected = mcap::records::Statistics {
                    message_count: self.message_counts.values().sum(),
                    schema_count: self.schemas.len() as u16,
                    channel_count: self.channels.len() as u32,
                    attachment_count: self.attachment_indexes.len() as u32,
                    metadata_count: self.metadata_indexes.len() as u32,
                    chunk_count: self.chunks.len() as u32,
                    message_start_time: start,
                    message_end_time: end,
                    channel_message_counts: self.message_counts.clone(),
                };
                if self.statistics {
                    return fail(self, "a second statistics record".into());
                }
                if statistics != expected {
                    return fail(
                        self,
                        format!("the statistics do not count what the data section holds ({statistics:?} against {expected:?})"),
                    );
                }
                self.statistics = true;
                self.group(offset, opcode, body.len())?;
            }
            Record::ChunkIndex(index) => {
                let Some(chunk) = self.chunks.get(self.chunk_indexes) else {
                    return fail(self, format!("chunk index {} of only {} chunks", self.chunk_indexes + 1, self.chunks.len()));
                };
                if index != *chunk {
                    return fail(
                        self,
                        format!(
                            "chunk index {} does not describe the chunk at byte offset {}: {index:?} against {chunk:?}",
                            self.chunk_indexes + 1,
                            chunk.chunk_start_offset
                        ),
                    );
                }
                self.chunk_indexes += 1;
                self.group(offset, opcode, body.len())?;
            }
            Record::SummaryOffset(summary_offset) => {
                self.summary_offset_start.get_or_insert(offset);
                let Some(&(group_opcode, group_start, group_length)) = self.groups.get(self.summary_offsets) else {
                    return fail(self, format!("summary offset {} of only {} groups", self.summary_offsets + 1, self.groups.len()));
                };
                let expected = mcap::records::SummaryOffset { group_opcode, group_start, group_length };
                if summary_offset != expected {
                    return fail(self, format!("a summary offset does not point at its group: {summary_offset:?} against {expected:?}"));
                }
                self.summary_offsets += 1;
            }
            Record::Footer(footer) => {
                if body.len() != 20 {
                    return fail(self, format!("the footer is {} bytes long where it takes 20", body.len()));
                }
                let missing = [
                    (self.summary_schemas.len() != self.schemas.len(), "a schema"),
                    (self.summary_channels.len() != self.channels.len(), "a channel"),
                    (!self.statistics, "the statistics"),
                    (self.chunk_indexes != self.chunks.len(), "a chunk index"),
                    (self.summary_metadata_indexes != self.metadata_indexes.len(), "a metadata index"),
                    (self.summary_attachment_indexes != self.attachment_indexes.len(), "an attachment index"),
                    (self.summary_offsets != self.groups.len(), "a summary offset"),
                ];
                if let Some((_, what)) = missing.iter().find(|(missing, _)| *missing) {
                    return fail(self, format!("the summary lacks {what}"));
                }
                let expected = mcap::records::Footer {
                    summary_start: self.data_end as u64,
                    summary_offset_start: self.summary_offset_start.unwrap_or(0) as u64,
                    summary_crc: footer.summary_crc,
                };
                if footer.summary_crc == 0 {
                    return fail(self, "the footer has no summary CRC (a Kestrel flight log always has one)".into());
                }
                if footer != expected {
                    return fail(self, format!("the footer does not point at the summary: {footer:?} against {expected:?}"));
                }
            }
            _ => return fail(self, format!("a record of kind {opcode:#04x}, which a Kestrel flight log never has")),
        }
        Ok(())
    }

    /// A summary record of `opcode` at `offset`: its group must come in the writer's order, and
    /// its extent is added to the group's.
    fn group(&mut self, offset: usize, opcode: u8, length: usize) -> Result<(), FlightLogError> {
        let rank = summary_rank(opcode).expect("a summary group");
        let extent = (RECORD_HEADER + length) as u64;
        match self.groups.last_mut() {
            Some((last, start, group_length)) if *last == opcode && *start + *group_length == offset as u64 => *group_length += extent,
            Some((last, ..)) if summary_rank(*last).is_some_and(|r| r >= rank) => {
                return Err(self.damaged(offset, format!("a record of kind {opcode:#04x} out of the summary's order")))
            }
            _ => self.groups.push((opcode, offset as u64, extent)),
        }
        Ok(())
    }

    /// The chunk before `offset`'s record has had all its message indexes.
    fn settle_owed(&mut self, offset: usize) -> Result<(), FlightLogError> {
        if let Some(owed) = self.owed.take() {
            if let Some(channel) = owed.expected.keys().next() {
                let chunk = self.chunks[owed.chunk].chunk_start_offset;
                return Err(self.damaged(offset, format!("the chunk at byte offset {chunk} has no message index for channel {channel}")));
            }
        }
        Ok(())
    }

    /// Inflate the chunk at `offset` (its CRC checked before any record is parsed) and take its
    /// records; what its chunk index must say about it.
    fn chunk(
        &mut self,
        offset: usize,
        header: &mcap::records::ChunkHeader,
        data_length: usize,
        body_length: usize,
    ) -> Result<mcap::records::ChunkIndex, FlightLogError> {
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, format!("chunk: {problem}")));
        if header.uncompressed_crc == 0 {
            return fail(self, "it has no CRC (a Kestrel flight log always has one)".into());
        }
        if header.compression != "zstd" && !header.compression.is_empty() {
            return fail(self, format!("it is compressed with {:?}, which a Kestrel flight log never is", header.compression));
        }
        if body_length != 40 + header.compression.len() + data_length {
            return fail(
                self,
                format!(
                    "its record is {body_length} bytes long where its header and its {data_length} bytes of data take {}",
                    40 + header.compression.len() + data_length
                ),
            );
        }
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_CHUNK as usize);
        let mut inner = mcap::sans_io::LinearReader::new_with_options(options);
        let mut source = &self.bytes[offset..offset + RECORD_HEADER + body_length];
        let mut at = 0u64;
        let mut expected: BTreeMap<u16, Vec<mcap::records::MessageIndexEntry>> = BTreeMap::new();
        let mut bounds: Option<(u64, u64)> = None;
        let path = self.path;
        while let Some(event) = inner.next_event() {
            let inside = |problem: String| FlightLogError::Damaged {
                path: path.display().to_string(),
                offset: offset as u64,
                problem: format!("inside the chunk, at byte {at} of its data: {problem}"),
            };
            match event {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(source.len());
                    inner.insert(n).copy_from_slice(&source[..n]);
                    inner.notify_read(n);
                    source = &source[n..];
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => {
                    if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                        return Err(inside(format!("a record of kind {opcode:#04x}, which a chunk of a Kestrel flight log never holds")));
                    }
                    let record = mcap::parse_record(opcode, data)
                        .map_err(|e| inside(format!("a record of kind {opcode:#04x} cannot be parsed: {e}")))?;
                    if let Record::Message { header, .. } = &record {
                        expected
                            .entry(header.channel_id)
                            .or_default()
                            .push(mcap::records::MessageIndexEntry { log_time: header.log_time, offset: at });
                        let t = header.log_time;
                        bounds = Some(bounds.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                    }
                    take(record, &mut self.into, &mut self.topic_of, &mut self.schemas, &mut self.channels, &mut self.message_counts)
                        .map_err(inside)?;
                    at += (RECORD_HEADER + data.len()) as u64;
                }
                Err(e) => return fail(self, e.to_string()),
            }
        }
        let (start, end) = bounds.unwrap_or((0, 0));
        if (header.message_start_time, header.message_end_time) != (start, end) {
            return fail(
                self,
                format!(
                    "its header says its messages span log times {}..{} where they span {start}..{end}",
                    header.message_start_time, header.message_end_time
                ),
            );
        }
        if let Some((a, b)) = bounds {
            self.message_bounds = Some(self.message_bounds.map_or((a, b), |(x, y)| (x.min(a), y.max(b))));
        }
        self.owed = Some(Owed { chunk: self.chunks.len(), expected, last_channel: None });
        Ok(mcap::records::ChunkIndex {
            message_start_time: start,
            message_end_time: end,
            chunk_start_offset: offset as u64,
            chunk_length: (RECORD_HEADER + body_length) as u64,
            message_index_offsets: BTreeMap::new(),
            message_index_length: 0,
            compression: header.compression.clone(),
            compressed_size: header.compressed_size,
            uncompressed_size: header.uncompressed_size,
        })
    }
}

/// What the `mcap` reader's error at the record of kind `opcode` at `offset` means.
fn explain(opcode: u8, offset: usize, e: mcap::McapError) -> String {
    match e {
        mcap::McapError::BadDataCrc { saved, calculated } => format!(
            "the data section's CRC does not match (stored {saved:08x}, computed {calculated:08x}): damaged somewhere before this data end record"
        ),
        mcap::McapError::BadSummaryCrc { saved, calculated } => format!(
            "the summary's CRC does not match (stored {saved:08x}, computed {calculated:08x}): damaged between the data end record and byte {}",
            offset + RECORD_HEADER + 16
        ),
        other => format!("a record of kind {opcode:#04x} cannot be read: {other}"),
    }
}

/// The summary's next index of a kind (`read` of them so far) must describe the data section's
/// record of the same place: `what` names (the index, the records, what it points at).
fn next_summary_index<T: PartialEq + std::fmt::Debug>(
    records: &[T],
    read: &mut usize,
    index: T,
    (index_name, records_name, pointee): (&str, &str, &str),
) -> Result<(), String> {
    let Some(expected) = records.get(*read) else {
        return Err(format!("{index_name} {} of only {} {records_name}", *read + 1, records.len()));
    };
    if index != *expected {
        return Err(format!("{index_name} {} does not point at {pointee}: {index:?} against {expected:?}", *read + 1));
    }
    *read += 1;
    Ok(())
}

/// A schema, channel or message record of a chunk, decoded into the record of the flight.
fn take(
    record: Record<'_>,
    into: &mut FlightRecord,
    topic_of: &mut BTreeMap<u16, usize>,
    schemas: &mut BTreeMap<u16, SchemaFacts>,
    channels: &mut BTreeMap<u16, mcap::records::Channel>,
    message_counts: &mut BTreeMap<u16, u64>,
) -> Result<(), String> {
    match record {
        Record::Schema { header, data } => {
            let facts = (header.name.clone(), header.encoding.clone(), data.to_vec());
            if header.id == 0 || schemas.get(&header.id).is_some_and(|known| *known != facts) {
                return Err(format!("schema {} ({:?}) declared twice, or with id 0", header.id, header.name));
            }
            schemas.insert(header.id, facts);
        }
        Record::Channel(channel) => {
            if !schemas.contains_key(&channel.schema_id) {
                return Err(format!(
                    "channel {} ({:?}) of schema {}, which was never declared",
                    channel.id, channel.topic, channel.schema_id
                ));
            }
            if channels.get(&channel.id).is_some_and(|known| *known != channel) {
                return Err(format!("channel {} declared twice, differently", channel.id));
            }
            let later_generation = channel.topic.strip_prefix("/command/").is_some_and(|g| g.parse::<u64>().is_ok());
            if let Some(index) = TOPICS.iter().position(|t| *t == channel.topic).or(later_generation.then_some(COMMAND)) {
                if channel.message_encoding != pb::ENCODING {
                    return Err(format!(
                        "channel {} ({:?}) has message encoding {:?}, where Kestrel's log is {:?} (a log of an earlier Kestrel, in JSON, is not read)",
                        channel.id, channel.topic, channel.message_encoding, pb::ENCODING
                    ));
                }
                if topic_of.insert(channel.id, index).is_none() && !later_generation {
                    into.topics.push(channel.topic.clone());
                }
            }
            channels.insert(channel.id, channel);
        }
        Record::Message { header, data } => {
            if !channels.contains_key(&header.channel_id) {
                return Err(format!("a message of channel {}, which was never declared", header.channel_id));
            }
            *message_counts.entry(header.channel_id).or_insert(0) += 1;
            let Some(&topic) = topic_of.get(&header.channel_id) else { return Ok(()) };
            fn decode<T: Message + Default>(data: &[u8], target: &mut Vec<T>) -> Result<(), prost::DecodeError> {
                target.push(T::decode(data)?);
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

    /// Ticks of the small log, and ticks per chunk (a chunk of 0.01 s at dt = 0.001 s).
    const SMALL_TICKS: u64 = 40;
    const SMALL_CHUNK_TICKS: u64 = 10;

    fn temp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("kestrel-flight-log-{name}-{}.mcap", std::process::id()))
    }

    /// Log `ticks` ticks of every channel (an event at tick 3) into `log`.
    fn log_ticks(log: &mut FlightLog, ticks: std::ops::Range<u64>) {
        for tick in ticks {
            let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, publish_ns: 1000 + tick, ..Header::default() };
            log.sensors(&header, &Sensors { measured: [tick as f64 * 0.1; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
            log.truth(&header, &Truth { state: [tick as f64 / 3.0; 12], ..Truth::default() });
            log.estimate(&header, &Estimate { disturbance: [tick as f64 * 0.01; 4] });
            log.command(&header, &CommandMessage { thrusts: [tick as f64; 4], ..CommandMessage::default() });
            if tick == 3 {
                log.event(&header, &ControlAck { kind: AckKind::Swapped as u64, tick, generation: 2, ..ControlAck::default() });
            }
            log.finished_tick(&FinishedTick {
                tick,
                sim_time: Some(header.sim_time),
                missed: tick == 5,
                platform_miss: false,
                host_miss: false,
                applied_generation: Some(1),
                tracked: true,
                saturated: false,
                latency_ns: &[tick + 1; Stage::COUNT],
                digests: TickDigests::default(),
            });
        }
    }

    fn flight_info() -> FlightInfo {
        FlightInfo::new("1-abc", "realtime", 7, "seed = 7\n".into())
    }

    fn controller_info() -> ControllerInfo {
        ControllerInfo { generation: 1, program: "dsmndobc".into(), setup: "law = \"dsmndobc\"\n".into() }
    }

    /// A monitor log with its metadata records, as the monitor begins one.
    fn monitor_log(path: &Path) -> FlightLog {
        let mut log = FlightLog::with_chunk_seconds(path, Source::Monitor, SMALL_CHUNK_TICKS as f64 * 0.001).expect("created");
        log.metadata(FLIGHT_METADATA, flight_info().to_entries());
        log.metadata(&controller_metadata(1), controller_info().to_entries());
        log.attachment("config.toml", "application/toml", b"seed = 7\n");
        log
    }

    /// A finished monitor log of [`SMALL_TICKS`] ticks in chunks of [`SMALL_CHUNK_TICKS`].
    fn small_log(path: &Path) -> Vec<u8> {
        let mut log = monitor_log(path);
        log_ticks(&mut log, 0..SMALL_TICKS);
        log.finish().expect("finished");
        let bytes = std::fs::read(path).expect("written");
        let _ = std::fs::remove_file(path);
        bytes
    }

    /// The record of the file, whichever kind, that holds byte `at`.
    fn record_holding(bytes: &[u8], at: usize) -> String {
        let mut offset = MAGIC.len();
        while offset + RECORD_HEADER <= bytes.len() {
            let length = u64::from_le_bytes(bytes[offset + 1..offset + 9].try_into().unwrap()) as usize;
            if at < offset + RECORD_HEADER + length {
                return format!("record of kind {:#04x} at {offset}", bytes[offset]);
            }
            offset += RECORD_HEADER + length;
        }
        "the magic bytes".into()
    }

    /// A generation that appears mid-chunk (its first command) has its metadata written when
    /// that chunk closes, not at once: the chunks still end at their last ticks and their time
    /// ranges do not overlap, and the metadata is in the log.
    #[test]
    fn metadata_that_comes_mid_chunk_waits_for_the_chunk_to_close() {
        let path = temp("metadata-mid-chunk");
        let mut log = monitor_log(&path);
        log_ticks(&mut log, 0..3);
        log.metadata(&controller_metadata(2), ControllerInfo { generation: 2, ..controller_info() }.to_entries());
        log_ticks(&mut log, 3..SMALL_TICKS);
        log.finish().expect("finished");
        let bytes = std::fs::read(&path).expect("written");
        let _ = std::fs::remove_file(&path);
        let summary = mcap::Summary::read(&bytes).expect("the summary reads").expect("there is one");
        let chunks: Vec<_> = summary.chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty()).collect();
        assert_eq!(chunks.len() as u64, SMALL_TICKS / SMALL_CHUNK_TICKS, "a chunk per {SMALL_CHUNK_TICKS} ticks, none split");
        for pair in chunks.windows(2) {
            assert!(pair[1].message_start_time > pair[0].message_end_time, "overlapping chunks: {pair:?}");
        }
        let record = parse(Path::new("mid.mcap"), &bytes).expect("reads");
        assert!(record.metadata.contains_key(&controller_metadata(2)), "{:?}", record.metadata.keys());
        assert_eq!(record.ledger.len() as u64, SMALL_TICKS);
    }

    /// A flipped byte at every position of a small log — every record of the data section, every
    /// chunk, message index, chunk index, schema, channel, statistics and summary offset, the
    /// footer and both magics — is refused with the file and an offset inside it. No flip is
    /// accepted: every byte of a finished log is covered by a CRC (a chunk's, the data
    /// section's or the summary's) or is itself compared (a CRC, the magic bytes).
    #[test]
    fn every_flipped_byte_anywhere_is_refused_with_file_and_offset() {
        let good = small_log(&temp("flips"));
        let named = Path::new("damaged.mcap");
        let record = parse(named, &good).expect("the intact log reads");
        assert!(record.partial.is_none(), "the intact log is whole");
        assert_eq!(record.ledger.len() as u64, SMALL_TICKS);
        let summary = mcap::Summary::read(&good).expect("the summary reads").expect("there is one");
        // The metadata records close the chunk of the schemas and channels: it holds no message.
        let message_chunks = summary.chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty()).count();
        assert_eq!(summary.chunk_indexes.len(), message_chunks + 1, "the first chunk holds the declarations alone");
        assert_eq!(message_chunks as u64, SMALL_TICKS / SMALL_CHUNK_TICKS, "a chunk per {SMALL_CHUNK_TICKS} ticks");
        let mut accepted = Vec::new();
        for pattern in [0xa5u8, 0x01, 0x80] {
            for at in 0..good.len() {
                let mut bytes = good.clone();
                bytes[at] ^= pattern;
                match parse(named, &bytes) {
                    Err(FlightLogError::Damaged { path, offset, problem }) => {
                        assert_eq!(path, "damaged.mcap");
                        assert!(offset <= bytes.len() as u64, "byte {at} ^ {pattern:#04x}: offset {offset} inside the file: {problem}");
                    }
                    Err(other) => panic!("byte {at} ^ {pattern:#04x}: {other}"),
                    Ok(_) => accepted.push(format!("byte {at} ^ {pattern:#04x} ({})", record_holding(&good, at))),
                }
            }
        }
        assert!(accepted.is_empty(), "{} flips accepted: {}", accepted.len(), accepted.join(", "));
    }

    /// A log cut at every length is either refused (shorter than the magic bytes) or a partial
    /// record of every tick of its complete chunks, and of nothing after; never a panic.
    #[test]
    fn a_cut_at_any_length_is_an_error_or_a_partial_record_up_to_the_last_complete_chunk() {
        let good = small_log(&temp("cuts"));
        let named = Path::new("cut.mcap");
        let summary = mcap::Summary::read(&good).expect("the summary reads").expect("there is one");
        // The chunks of messages (the first holds only the declarations: the metadata closed it).
        let message_chunks: Vec<_> = summary.chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty()).collect();
        let chunk_ends: Vec<usize> = message_chunks.iter().map(|c| (c.chunk_start_offset + c.chunk_length) as usize).collect();
        // The data section ends with the data end record, 13 bytes before the summary.
        let data_end = mcap::read::footer(&good).expect("footer").summary_start as usize - 13;
        let full = parse(named, &good).expect("whole");
        for cut in 0..good.len() {
            let bytes = &good[..cut];
            match parse(named, bytes) {
                Err(FlightLogError::Damaged { offset, .. }) => {
                    assert!(cut < MAGIC.len(), "a cut at {cut}, past the magic bytes, is partial, not refused");
                    assert_eq!(offset, 0);
                }
                Err(other) => panic!("cut at {cut}: {other}"),
                Ok(record) => {
                    let partial = record.partial.clone().unwrap_or_else(|| panic!("cut at {cut}: read as whole"));
                    let chunks = chunk_ends.iter().filter(|end| **end <= cut).count() as u64;
                    let expected =
                        if cut >= data_end { Some(SMALL_TICKS - 1) } else { (chunks > 0).then(|| chunks * SMALL_CHUNK_TICKS - 1) };
                    assert_eq!(partial.last_tick, expected, "cut at {cut}: {}", partial.why);
                    assert!(partial.offset <= cut as u64, "cut at {cut}: read up to {}", partial.offset);
                    let held = expected.map_or(0, |t| t as usize + 1);
                    assert_eq!(record.ledger, full.ledger[..held], "cut at {cut}: the ledger rows of the ticks held");
                    assert_eq!(record.truth, full.truth[..held], "cut at {cut}: the truth of the ticks held");
                    assert_eq!(record.sensors, full.sensors[..held], "cut at {cut}: the sensors of the ticks held");
                    assert_eq!(record.command, full.command[..held], "cut at {cut}");
                    assert_eq!(record.estimate, full.estimate[..held], "cut at {cut}");
                    assert_eq!(record.events.len(), usize::from(held > 3), "cut at {cut}: the event of tick 3 with its tick");
                    if cut > MAGIC.len() && cut < data_end {
                        assert!(
                            partial.why.contains("the writer did not finish") || partial.why.contains("cut inside"),
                            "cut at {cut}: {}",
                            partial.why
                        );
                    }
                }
            }
        }
        let at_a_chunk_end = parse(named, &good[..chunk_ends[1] + 100]).expect("partial");
        let partial = at_a_chunk_end.partial.expect("partial");
        assert!(partial.why.starts_with("cut inside"), "{}", partial.why);
        // Right after a chunk and its message indexes: the writer stopped between chunks.
        let between = message_chunks[1].chunk_start_offset as usize;
        let partial = parse(named, &good[..between]).expect("partial").partial.expect("partial");
        assert_eq!(partial.why, "the writer did not finish (the log ends inside the data section)");
        assert_eq!(partial.last_tick, Some(SMALL_CHUNK_TICKS - 1));
    }

    /// The log of a writer that died (a SIGKILL: nothing flushed after its last closed chunk; a
    /// power cut: the blocks after it read as zeros) reads up to its last closed chunk.
    #[test]
    fn a_log_whose_writer_died_reads_up_to_its_last_closed_chunk() {
        let path = temp("died");
        let mut log = monitor_log(&path);
        log_ticks(&mut log, 0..25);
        // Killed: no destructor runs, so the writer neither flushes nor finishes.
        std::mem::forget(log);
        let bytes = std::fs::read(&path).expect("the log");
        let record = read(&path).expect("a partial log reads");
        let partial = record.partial.clone().expect("partial");
        assert_eq!(partial.last_tick, Some(19), "the ticks of the two closed chunks: {}", partial.why);
        assert_eq!(record.ledger.len(), 20);
        assert_eq!(record.truth.len(), 20);
        assert!(partial.why.starts_with("the writer did not finish"), "{}", partial.why);
        // What reproduces the flight is written before its first message, and stays.
        assert_eq!(FlightInfo::of(&record), Ok(Some(flight_info())));
        assert_eq!(ControllerInfo::all(&record), Ok(vec![controller_info()]));
        assert_eq!(record.attachments.get("config.toml"), Some(&("application/toml".to_string(), b"seed = 7\n".to_vec())));
        let mut zeros = bytes.clone();
        zeros.extend_from_slice(&[0; 4096]);
        let power_cut = parse(&path, &zeros).expect("a partial log reads");
        assert_eq!(power_cut.partial.as_ref().and_then(|p| p.last_tick), Some(19));
        let mut zeros = bytes[..partial.offset as usize].to_vec();
        zeros.extend_from_slice(&[0; 5000]);
        let power_cut = parse(&path, &zeros).expect("a partial log reads").partial.expect("partial");
        assert!(power_cut.why.contains("zero bytes"), "{}", power_cut.why);
        assert_eq!(power_cut.last_tick, Some(19));
        // In process (`kestrel sim --flight-log`) a tick ends with its command.
        let mut log = FlightLog::with_chunk_seconds(&path, Source::InProcess, SMALL_CHUNK_TICKS as f64 * 0.001).expect("created");
        for tick in 0..25u64 {
            let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, ..Header::default() };
            log.sensors(&header, &Sensors::default());
            log.truth(&header, &Truth::default());
            log.estimate(&header, &Estimate::default());
            log.command(&header, &CommandMessage::default());
        }
        std::mem::forget(log);
        let record = read(&path).expect("a partial log reads");
        assert_eq!(record.partial.and_then(|p| p.last_tick), Some(19));
        assert_eq!((record.sensors.len(), record.truth.len(), record.estimate.len(), record.command.len()), (20, 20, 20, 20));
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_doubled_log_is_refused_at_the_end_of_its_first_copy() {
        let good = small_log(&temp("doubled"));
        let doubled = [good.clone(), good.clone()].concat();
        match parse(Path::new("doubled.mcap"), &doubled) {
            Err(FlightLogError::Damaged { offset, problem, .. }) => {
                assert_eq!(offset, good.len() as u64, "{problem}");
                assert!(problem.contains("follow the closing magic"), "{problem}");
            }
            other => panic!("a doubled log: {other:?}"),
        }
        let appended = [good.as_slice(), b"x"].concat();
        assert!(parse(Path::new("appended.mcap"), &appended).is_err(), "one byte after the closing magic is refused");
    }

    /// A log of an earlier Kestrel (JSON messages of JSON Schemas) is refused, naming the
    /// channel's encoding, not read as damaged protobuf.
    #[test]
    fn a_json_log_of_an_earlier_kestrel_is_refused_naming_its_encoding() {
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .compression(Some(mcap::Compression::Zstd))
            .create(std::io::Cursor::new(Vec::new()))
            .expect("a writer");
        let schema = writer.add_schema("kestrel.Truth", "jsonschema", b"{}").expect("a schema");
        let channel = writer.add_channel(schema, "/truth", "json", &BTreeMap::new()).expect("a channel");
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: 0, publish_time: 0 };
        writer.write_to_known_channel(&header, br#"{"header": {"tick": 0}}"#).expect("a message");
        writer.finish().expect("finished");
        let bytes = writer.into_inner().into_inner();
        match parse(Path::new("old.mcap"), &bytes) {
            Err(FlightLogError::Damaged { path, problem, .. }) => {
                assert_eq!(path, "old.mcap");
                assert!(problem.contains("message encoding \"json\"") && problem.contains("earlier Kestrel"), "{problem}");
            }
            other => panic!("a JSON log: {other:?}"),
        }
    }

    /// A FIFO is refused without blocking (nobody writes into it), a device without being read,
    /// each named by its path.
    #[test]
    fn a_fifo_or_a_device_is_refused_at_once() {
        let dir = std::env::temp_dir().join(format!("kestrel-flight-log-fifo-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let fifo = dir.join("flight.mcap");
        let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo with a NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0, "mkfifo");
        let link = dir.join("zero.mcap");
        std::os::unix::fs::symlink("/dev/zero", &link).expect("symlink");
        for (path, kind) in [
            (fifo.as_path(), "a FIFO"),
            (Path::new("/dev/zero"), "a character device"),
            (link.as_path(), "a character device"),
            (dir.as_path(), "a directory"),
        ] {
            let started = std::time::Instant::now();
            match read(path) {
                Err(e @ FlightLogError::Refused { .. }) => {
                    let message = e.to_string();
                    assert!(message.contains(&path.display().to_string()) && message.contains(kind), "{message}");
                }
                other => panic!("{}: {other:?}", path.display()),
            }
            assert!(started.elapsed() < std::time::Duration::from_secs(1), "{} refused at once", path.display());
        }
        // A (sparse) file larger than any flight log is refused before it is read.
        let large = dir.join("large.mcap");
        File::create(&large).and_then(|f| f.set_len(MAX_LOG_BYTES + 1)).expect("a sparse file");
        match read(&large) {
            Err(e @ FlightLogError::Refused { .. }) => assert!(e.to_string().contains("more than any flight log"), "{e}"),
            other => panic!("a file too large: {other:?}"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Every channel's schema is a FileDescriptorSet that holds the message it names, and the
    /// channel's messages decode as that message (the Foxglove ones as the SDK's types); a NaN
    /// reads back as the NaN written.
    #[test]
    fn every_message_reads_back_bit_for_bit_and_its_schema_names_a_message_of_its_descriptor_set() {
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
            host_miss: false,
            applied_generation: Some(1),
            tracked: true,
            saturated: false,
            latency_ns: &[7; Stage::COUNT],
            digests: TickDigests::default(),
        });
        log.finish().expect("finished");
        let record = read(&path).expect("reads back");
        let bytes = std::fs::read(&path).expect("written");
        let _ = std::fs::remove_file(&path);
        assert_eq!(record.topics, TOPICS.map(String::from).to_vec());
        assert!(record.truth[0].disturbance.x.is_nan(), "a NaN reads back as NaN");
        assert_eq!(record.truth[0].disturbance_array()[1..], [1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(record.truth[0].state.to_array(), [0.25; 12]);
        assert_eq!(record.sensors[0].measured.to_array(), [0.5; 12]);
        assert_eq!(record.events[0].name, "kind 99", "an unknown kind is named by its number");
        assert_eq!(record.ledger[0].latency_ns.to_array(), [7; Stage::COUNT]);
        assert_eq!(record.ledger[0].applied_generation, Some(1));
        let summary = mcap::Summary::read(&bytes).expect("a summary").expect("one");
        let mut topics_seen = BTreeSet::new();
        for channel in summary.channels.values() {
            let schema = channel.schema.as_ref().expect("a schema");
            assert_eq!((schema.encoding.as_str(), channel.message_encoding.as_str()), ("protobuf", "protobuf"), "{}", channel.topic);
            let set = prost_types::FileDescriptorSet::decode(&schema.data[..]).expect("a FileDescriptorSet");
            let (package, message) = schema.name.rsplit_once('.').expect("a full name");
            assert!(
                set.file.iter().any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == message)),
                "{}: the descriptor set holds {}",
                channel.topic,
                schema.name
            );
            topics_seen.insert(channel.topic.clone());
        }
        assert_eq!(topics_seen.len(), FIXED_CHANNELS, "every channel has its schema");
        for message in mcap::MessageStream::new(&bytes).expect("a stream") {
            let message = message.expect("a message");
            let topic = message.channel.topic.as_str();
            let data = &message.data[..];
            match message.channel.schema.as_ref().expect("a schema").name.as_str() {
                "foxglove.FrameTransform" => {
                    let pose = FrameTransform::decode(data).expect("a FrameTransform");
                    assert_eq!(pose.parent_frame_id, "world", "{topic}");
                    if topic == POSE_TOPIC {
                        assert_eq!(pose.translation.map(|t| t.z), Some(0.25));
                    }
                }
                "foxglove.SceneUpdate" => panic!("no scene without a vehicle (set_vehicle)"),
                // Bit for bit, the NaN too (a NaN is not equal to itself: compare the encodings).
                "kestrel.Truth" => assert_eq!(pb::Truth::decode(data).expect("a Truth").encode_to_vec(), data),
                _ => {}
            }
        }
    }
}
