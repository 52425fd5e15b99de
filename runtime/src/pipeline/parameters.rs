//! Parameters changed in flight (`kestrel set`, docs/architecture.md §7): the plant gathers a
//! set's changes and applies them all at one tick boundary, acknowledging each
//! (`ParameterSet`: from `tick`, index `count` is `value`); every controller holds the changes
//! it has been told of until its step reaches their tick, then hands them to its step as
//! [`Parameters`]. The runtime knows the parameters only by index: what an index means is the
//! controller's table (`controller::TUNABLE` for Kestrel's pipeline). Fixed-size throughout, so
//! that nothing on the real-time path allocates.

use crate::protocol::{AckKind, ControlAck, ControlRequest, MAX_CHANGES};

/// Indices a controller's table may have: the width of [`Parameters::changed`].
pub const MAX_PARAMETERS: usize = 64;

/// Changes a controller holds for ticks it has not stepped yet; one more is applied at once.
const PENDING: usize = 256;

/// The changes due at a tick: bit i of `changed` set means parameter i is `values[i]` from this
/// tick's step on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parameters {
    /// Bit i: parameter i changed.
    pub changed: u64,
    /// The new values, by index (only those whose bit is set mean anything).
    pub values: [f64; MAX_PARAMETERS],
}

impl Default for Parameters {
    fn default() -> Self {
        Self { changed: 0, values: [0.0; MAX_PARAMETERS] }
    }
}

impl Parameters {
    /// Parameter `index` is `value` (a later change of the same index wins).
    pub fn set(&mut self, index: u64, value: f64) {
        if let Ok(i @ 0..MAX_PARAMETERS) = usize::try_from(index) {
            self.changed |= 1 << i;
            self.values[i] = value;
        }
    }

    /// The changes, lowest index first.
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..MAX_PARAMETERS).filter(|i| self.changed & (1 << i) != 0).map(|i| (i, self.values[i]))
    }
}

/// One change a controller was told of: from `tick`, `index` is `value`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Pending {
    tick: u64,
    index: u64,
    value: f64,
}

/// A controller's changes not yet due, oldest first.
#[derive(Debug, Clone)]
pub(super) struct PendingParameters {
    pending: [Pending; PENDING],
    len: usize,
    /// Changes that found the queue full, applied at the next step instead of at their tick.
    early: Parameters,
}

impl Default for PendingParameters {
    fn default() -> Self {
        Self { pending: [Pending::default(); PENDING], len: 0, early: Parameters::default() }
    }
}

impl PendingParameters {
    /// Take `ack` if it is a `ParameterSet`.
    pub(super) fn take(&mut self, ack: &ControlAck) {
        if ack.kind() != Ok(AckKind::ParameterSet) {
            return;
        }
        let change = Pending { tick: ack.tick, index: ack.count, value: ack.value };
        if self.len < PENDING {
            self.pending[self.len] = change;
            self.len += 1;
        } else {
            self.early.set(change.index, change.value);
        }
    }

    /// The changes due at `tick` (in the order they came), out of the queue.
    pub(super) fn due(&mut self, tick: u64) -> Parameters {
        if self.len == 0 && self.early.changed == 0 {
            // Nearly every tick: nothing to take out or put back.
            return Parameters::default();
        }
        let mut due = std::mem::take(&mut self.early);
        if self.len == 0 {
            return due;
        }
        let mut kept = 0;
        for i in 0..self.len {
            let change = self.pending[i];
            if change.tick <= tick {
                due.set(change.index, change.value);
            } else {
                self.pending[kept] = change;
                kept += 1;
            }
        }
        self.len = kept;
        due
    }
}

/// The set of changes the plant is gathering.
#[derive(Debug, Clone)]
pub(super) struct ParameterBatch {
    set: u64,
    changes: [(u64, f64); MAX_CHANGES],
    len: usize,
    overflow: bool,
}

impl Default for ParameterBatch {
    fn default() -> Self {
        Self { set: 0, changes: [(0, 0.0); MAX_CHANGES], len: 0, overflow: false }
    }
}

impl ParameterBatch {
    /// A `SetParameter` request: one change of set `request.generation` (a new set forgets an
    /// unfinished one).
    pub(super) fn add(&mut self, request: &ControlRequest) {
        if request.generation != self.set {
            *self = Self { set: request.generation, ..Self::default() };
        }
        if self.len < MAX_CHANGES {
            self.changes[self.len] = (request.tick, f64::from_bits(request.count));
            self.len += 1;
        } else {
            self.overflow = true;
        }
    }

    /// An `ApplyParameters` request: the acknowledgements that apply set `request.generation`
    /// from `tick` (one `ParameterSet` per change), or its refusal if it is not whole.
    pub(super) fn apply(self, request: &ControlRequest, tick: u64) -> impl Iterator<Item = ControlAck> {
        let set = request.generation;
        let whole = set == self.set && !self.overflow && self.len as u64 == request.count && self.len > 0;
        let batch = self;
        let refused = (!whole).then(|| ControlAck::new(AckKind::ParametersRefused, set, tick));
        let applied = batch.changes.into_iter().take(if whole { batch.len } else { 0 });
        applied
            .map(move |(index, value)| ControlAck { value, count: index, ..ControlAck::new(AckKind::ParameterSet, set, tick) })
            .chain(refused)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_is_applied_whole_at_one_tick_or_refused() {
        let mut batch = ParameterBatch::default();
        batch.add(&ControlRequest::set_parameter(7, 12, 30.0));
        batch.add(&ControlRequest::set_parameter(7, 40, 0.5));
        let acks: Vec<_> = std::mem::take(&mut batch).apply(&ControlRequest::apply_parameters(7, 2), 500).collect();
        assert_eq!(acks.len(), 2);
        assert!(acks.iter().all(|a| a.kind() == Ok(AckKind::ParameterSet) && a.tick == 500 && a.generation == 7));
        assert_eq!((acks[0].count, acks[0].value, acks[1].count, acks[1].value), (12, 30.0, 40, 0.5));
        // A change lost on the way: the set is refused, nothing applied.
        batch.add(&ControlRequest::set_parameter(8, 12, 31.0));
        let acks: Vec<_> = std::mem::take(&mut batch).apply(&ControlRequest::apply_parameters(8, 2), 600).collect();
        assert_eq!(acks.len(), 1);
        assert_eq!(acks[0].kind(), Ok(AckKind::ParametersRefused));
    }

    #[test]
    fn a_controller_applies_a_change_at_its_tick_not_before() {
        let mut pending = PendingParameters::default();
        pending.take(&ControlAck { value: 30.0, count: 12, ..ControlAck::new(AckKind::ParameterSet, 1, 10) });
        pending.take(&ControlAck { value: 31.0, count: 12, ..ControlAck::new(AckKind::ParameterSet, 2, 12) });
        pending.take(&ControlAck::new(AckKind::Swapped, 2, 11));
        assert_eq!(pending.due(9).changed, 0);
        let at_10 = pending.due(10);
        assert_eq!(at_10.iter().collect::<Vec<_>>(), vec![(12, 30.0)]);
        assert_eq!(pending.due(11).changed, 0);
        // Behind: a controller stepping tick 20 next takes what was due meanwhile, the later
        // change of an index winning.
        pending.take(&ControlAck { value: 5.0, count: 3, ..ControlAck::new(AckKind::ParameterSet, 3, 15) });
        assert_eq!(pending.due(20).iter().collect::<Vec<_>>(), vec![(3, 5.0), (12, 31.0)]);
        assert_eq!(pending.due(21).changed, 0);
    }
}
