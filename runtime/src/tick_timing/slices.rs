//! The ledger of each slice of a flight between the plant's pauses, so that a paused flight's
//! figures are those of the time it flew (docs/architecture.md §5).

use super::SliceLedger;
use crate::ledger::{Ledger, LedgerSummary, Stage};

/// The slice being recorded, and the pauses the plant has announced.
pub(super) struct Slices {
    /// The ticks the plant paused before, in order (from its `Paused` acknowledgements, which
    /// it sends before the tick's sensors: known here before the tick is finished).
    pub(super) starts: Vec<u64>,
    pub(super) ledger: Ledger,
    pub(super) current: Option<SliceLedger>,
    pub(super) done: Vec<SliceLedger>,
}

impl Slices {
    pub(super) fn new() -> Self {
        Self { starts: Vec::with_capacity(1024), ledger: Ledger::new(), current: None, done: Vec::with_capacity(1024) }
    }

    /// A pause before `tick`.
    pub(super) fn paused(&mut self, tick: u64) {
        if !self.starts.contains(&tick) {
            self.starts.push(tick);
            self.starts.sort_unstable();
        }
    }

    /// Tick `k` is finished with the ledger's `values` and its miss flags.
    pub(super) fn finished(&mut self, k: u64, values: &[u64; Stage::COUNT], missed: bool, platform: bool, host: bool) {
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
    pub(super) fn close(&mut self) {
        if let Some(mut slice) = self.current.take() {
            slice.ledger = self.ledger.summary();
            self.done.push(slice);
        }
        self.ledger.reset();
    }
}
