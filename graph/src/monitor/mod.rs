//! The monitor role (docs/architecture.md, "Timing and the deadline ledger", "What a run leaves
//! behind"): subscribes to every channel, joins the messages by tick, and hands each finished
//! tick's headers to the runtime's [`TickTiming`] — the deadline ledger (plant wake-up lateness,
//! each hop, each stage, end to end and data age) with misses split into platform, host and
//! runtime misses — while it keeps the tracking error of docs/model.md, section 16, from
//! `truth`, digests of the truth and applied-command streams, and the records. It polls the channels
//! off the real-time core and never waits on the loop: in `realtime` the publishers drop what
//! it cannot take and it counts the gaps; in `lockstep` back-pressure keeps its record complete.

use std::fs::File;
use std::path::Path;
use std::time::Duration;

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::Command;
use plant::{Digest, State};
use runtime::channel::{IpcError, Namespace, Node, Receiver};
use runtime::fault::{Fault, FaultAction, FaultSchedule};
use runtime::ledger::{LedgerSummary, Stage};
use runtime::pipeline::FIRST_GENERATION;
use runtime::placement::RolePlacement;
use runtime::protocol::{AckKind, ControlAck, ControlRequest, RequestKind, CONTROL, CONTROL_ACK};
use runtime::role::{say_ready, say_status, RoleArgs};
use runtime::tick_timing::{ChainEnd, TickHeaders, TickTiming};
use runtime::wire::{Flag, Header};
use serde::{Deserialize, Serialize};

use crate::channels::{Truth, COMMAND, ESTIMATE, SENSORS, TRUTH};
use crate::config::RecordConfig;
use crate::flight_log::{
    controller_metadata, truth_digest_of, ControllerInfo, FinishedTick, FlightInfo, FlightLog, FlightLogError, SignalDigest, Source,
    TickDigests, FLIGHT_METADATA,
};
use crate::live::Live;
use crate::live_control::LiveControl;
use crate::metrics::{tracking_errors, TrackedErrors, TrackingMetrics};
use crate::trajectory;

/// Ticks the join ring holds; far more than any consumer lags in practice.
const RING: usize = 4096;
/// Ticks the monitor waits for a late message of a tick before it counts it as dropped.
const GRACE: u64 = 50;
/// How often the monitor drains the channels.
const POLL: Duration = Duration::from_millis(1);

mod report;
mod ring;
mod role;
#[cfg(test)]
mod tests;
mod ticks;

pub use report::*;
use ring::*;
pub use role::*;
pub use ticks::*;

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
    pub(super) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.display().to_string(), source }
    }
}
