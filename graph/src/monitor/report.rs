//! What the monitor reports: its final report (the ledger's summary, misses by kind, drops,
//! the slices between pauses, the unexplained misses) and the live view's status figures.

use super::*;

pub use runtime::tick_timing::{HostNoiseFacts, SliceLedger, UnexplainedMiss};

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
