//! What the tick timing reports beside the ledger: the unexplained misses, whether host noise
//! was measured, and the ledger of each slice between pauses. A monitor's report carries them
//! as they are (their JSON is the report's).

use serde::{Deserialize, Serialize};

use crate::ledger::LedgerSummary;

/// A runtime miss that neither a late plant nor the host explains: the tick and what each hop
/// and stage of its chain took, ns (0: not stamped — the message never came).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct UnexplainedMiss {
    /// The tick.
    pub tick: u64,
    /// The plant's wake-up lateness.
    pub plant_wake_lateness_ns: u64,
    /// The plant's stage.
    pub stage_plant_ns: u64,
    /// The hop plant to observer.
    pub hop_plant_to_observer_ns: u64,
    /// The observer's stage.
    pub stage_observer_ns: u64,
    /// The hop observer to controller.
    pub hop_observer_to_controller_ns: u64,
    /// The controller's stage.
    pub stage_controller_ns: u64,
    /// The scheduled wake-up to the active command's publish (0: never published).
    pub command_published_after_ns: u64,
    /// The host noise within the chain.
    pub host_noise_ns: u64,
}

/// Whether the monitor measured host noise on the plant's core ([`crate::host_noise`]).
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
    /// Those the host explains ([`super::TickOutcome::host_miss`]).
    #[serde(default)]
    pub host_misses: u64,
    /// Its distributions.
    pub ledger: LedgerSummary,
}
