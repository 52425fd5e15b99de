//! The flight log of docs/architecture.md §11: every tick's `sensors`, `truth`, `estimate` and `command`
//! (docs/architecture.md §3), the monitor's deadline ledger per tick (docs/architecture.md §5) and the
//! swap/failover acknowledgements (docs/architecture.md §7), as one MCAP file that Foxglove and
//! PlotJuggler open without plugins: zstd chunks of one simulated second each, one channel per
//! topic, protobuf messages (message encoding `protobuf`) each with its schema as a
//! FileDescriptorSet (schema encoding `protobuf`): Kestrel's own of `graph/proto/kestrel.proto`
//! ([`crate::messages`]) and the Foxglove SDK's well-known `foxglove.FrameTransform`,
//! `foxglove.SceneUpdate` and `foxglove.PosesInFrame`. Log time is the simulated time, publish time the writer's
//! CLOCK_MONOTONIC stamp, both in nanoseconds.
//!
//! This module writes the log (the monitor of `kestrel fly`, and `kestrel sim --flight-log` from
//! the in-process loop) and reads it back for `kestrel report`, naming the file and the byte
//! offset of whatever it cannot read: whole ([`read`]), or checked whole and then streamed chunk
//! by chunk in bounded memory ([`index`], [`Chunks`]) for `kestrel replay`. Writing reuses one buffer and never blocks on the loop:
//! the monitor logs each message as it drains it and each ledger row as it finishes a tick,
//! off the real-time core. Each chunk is closed, pushed to the file and synced to the disk when
//! its last tick is logged, so a log whose writer died reads up to its last complete chunk
//! ([`Partial`]).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use foxglove::messages::{
    line_primitive, log, ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, LinePrimitive, Log, Point3,
    Pose, PosesInFrame, Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3,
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

mod digests;
mod mcap_writer;
mod metadata;
mod reader;
mod scene;
mod stream;
#[cfg(test)]
mod tests;
mod validate;
mod writer;

pub use digests::*;
pub use metadata::*;
pub use reader::*;
use scene::*;
pub use stream::*;
use validate::*;
pub use writer::*;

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
/// locked to `body`, an arrow along body +x marking its front) and the landing pad (in `world`,
/// under the start), at tick 0 and again at the start of every chunk, so that a client joining
/// late or seeking has it.
pub const SCENE_TOPIC: &str = "/scene";
/// The vehicle's trail in Foxglove's 3D panel: a `foxglove.PosesInFrame` in `world` of the body
/// poses flown so far ([`TRAIL_SPACING`] apart, at most [`TRAIL_POSES`], the latest last), every
/// [`TRAIL_PERIOD`]. Each message holds the whole trail: the panel draws a topic's latest message
/// only, and a reader seeking into the log has it from one message.
pub const TRAIL_TOPIC: &str = "/vehicle/trail";
/// The reference path in Foxglove's 3D panel: a `foxglove.SceneUpdate` with one line strip in
/// `world` through the positions the applied commands tracked so far (every `kestrel set` offset
/// included), kept and sent as the trail is.
pub const REFERENCE_PATH_TOPIC: &str = "/reference/path";
/// Simulated seconds between two poses the trail keeps (and two points of the reference path)
/// before it is first thinned: at the default `[record] sample_every` of 10 ms, one sample in ten.
pub const TRAIL_SPACING: f64 = 0.1;
/// The most poses the trail (and points the reference path) keeps, besides the latest. When it is
/// full, every other one is dropped and the spacing doubles, so that it always spans the whole
/// flight in a message of bounded size: 300 poses are about 21 KB of protobuf, 30 s of flight at
/// [`TRAIL_SPACING`] before the first thinning.
pub const TRAIL_POSES: usize = 300;
/// Simulated seconds between two messages of the trail and of the reference path (2 Hz): the path
/// grows by a few centimetres in that time, and every message repeats the whole of it.
pub const TRAIL_PERIOD: f64 = 0.5;
/// The channel slot of [`POSE_TOPIC`], after the six of [`TOPICS`]; the 3D panel's others follow.
const POSE: usize = 6;
const REFERENCE: usize = 7;
const SCENE: usize = 8;
const TRAIL: usize = 9;
const REFERENCE_PATH: usize = 10;
/// The slot of [`LOG_TOPIC`] (a monitor's log only).
const LOG: usize = 11;
/// Slots of the channels every log has room for (a later generation's commands get one more
/// each, [`generation_command_topic`]).
const FIXED_CHANNELS: usize = 12;

/// Events (and their Log lines) a live client that subscribes late is sent at once.
pub const LATCHED_EVENTS: usize = 64;

/// How many of a channel's last messages a live client that subscribes late is sent: the
/// scene's, the trail's and the reference path's last (each is whole), the last
/// [`LATCHED_EVENTS`] events and Log lines; nothing of a per-tick topic.
fn latched_messages(slot: usize) -> usize {
    match slot {
        SCENE | TRAIL | REFERENCE_PATH => 1,
        EVENTS | LOG => LATCHED_EVENTS,
        _ => 0,
    }
}

/// Every event of `/events` again as a `foxglove.Log` (the name of the event, its tick and
/// generation), for Foxglove's Log panel: a swap, a rollback, a failover, a refusal, a parameter
/// set at info or warning level, the safe command as an error.
pub const LOG_TOPIC: &str = "/log";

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
        Ok(AckKind::ParameterSet) => "parameter set".into(),
        Ok(AckKind::ParametersRefused) => "parameters refused".into(),
        Err(unknown) => format!("kind {}", unknown.code),
    }
}

/// The schema of each topic, in [`TOPICS`] order: its message of `graph/proto/kestrel.proto`,
/// with the compiled file as its data.
pub fn schemas() -> [Schema; 6] {
    ["kestrel.Sensors", "kestrel.Truth", "kestrel.Estimate", "kestrel.Command", "kestrel.DeadlineLedger", "kestrel.Event"]
        .map(|name| Schema::new(name, pb::ENCODING, pb::DESCRIPTOR_SET))
}
