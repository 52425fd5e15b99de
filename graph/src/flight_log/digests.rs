//! What stands in a ledger row for the samples the log does not hold at that tick
//! (`[record] sample_every`): the digests of its truth and of its estimate and commands, one
//! definition for the monitor that writes them and the replay that checks them.

use super::*;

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
