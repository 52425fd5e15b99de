//! What every `kestrel bench-role` process shares (the transport floor's, the machine floor's,
//! the timer's): its readiness with what it was granted, recording an interval, writing its
//! histograms, its period, and a middle hop's report.

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use hdrhistogram::Histogram;
use runtime::ledger::HISTOGRAM_MAX_NS;
use runtime::placement::{self, RolePlacement};
use runtime::role::say_ready;
use serde::{Deserialize, Serialize};

/// The `report` line of a middle hop of the transport floor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HopReport {
    /// Inbound hops recorded.
    pub recorded: u64,
}

/// Record `later - earlier`, clamped into the histogram's bounds rather than lost.
pub(super) fn record(histogram: &mut Histogram<u64>, later_ns: u64, earlier_ns: u64) {
    histogram.saturating_record(later_ns.saturating_sub(earlier_ns).clamp(1, HISTOGRAM_MAX_NS));
}

/// Write the process's histograms to `path` (an HdrHistogram interval log, ns).
pub(super) fn write_log(path: &Path, comment: &str, histograms: &[(&str, &Histogram<u64>)], length: Duration) -> anyhow::Result<()> {
    runtime::ledger::write_log(path, comment, histograms, length).with_context(|| format!("cannot write {}", path.display()))
}

/// Apply the placement on the loop's thread and confirm readiness with what was granted. Called
/// once the ports exist, so that locking the memory also locks and faults in the shared memory.
pub(super) fn ready(placement: &RolePlacement) {
    say_ready(&placement::apply(placement));
}

pub(super) fn period_ns(rate: u32) -> u64 {
    (1e9 / f64::from(rate)).round() as u64
}
