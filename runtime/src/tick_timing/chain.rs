//! Where a tick's chain ends and the window its host noise is measured over
//! (docs/architecture.md §5, "Which misses are whose").

use crate::wire::Header;

/// Where a tick's chain ends ([`ChainEnd::of`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChainEnd {
    /// The tick's scheduled wake-up.
    pub scheduled_ns: u64,
    /// The chain's end.
    pub end_ns: u64,
    /// False when no command told where it ended (the deadline stands in).
    pub measured: bool,
}

impl ChainEnd {
    /// The end of the chain of the tick whose sensors are `sensors` (docs/architecture.md §5):
    /// the publish of `command` — the tick's active command or, when it never came, the next
    /// command of the generation active at the tick (the controller takes ticks in order, so
    /// it was done with this one by then: a later bound than the true end, which only adds to
    /// the chain's own time) — or, when none came either, the deadline (a budget of
    /// `budget_ns` after the scheduled wake-up), not measured.
    pub fn of(sensors: &Header, command: Option<&Header>, budget_ns: u64) -> ChainEnd {
        let (end_ns, measured) = match command {
            Some(command) => (command.publish_ns.max(sensors.scheduled_ns), true),
            None => (sensors.scheduled_ns + budget_ns, false),
        };
        ChainEnd { scheduled_ns: sensors.scheduled_ns, end_ns, measured }
    }
}

/// The window a tick's host noise is measured over ([`ChainWindow::after`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChainWindow {
    /// Its start: the tick's scheduled wake-up, or the previous window's start.
    pub start_ns: u64,
    /// Its end: the chain's.
    pub end_ns: u64,
    /// Whether the chain's end was measured ([`ChainEnd::measured`]).
    pub measured: bool,
}

impl ChainWindow {
    /// The window of a tick whose chain is `chain`, after the previous tick's window
    /// `previous` (start, end): from the tick's scheduled wake-up, or from where the previous
    /// one began when that one was still running then (the roles take ticks in order).
    pub fn after(previous: (u64, u64), chain: ChainEnd) -> ChainWindow {
        let start_ns = if previous.1 > chain.scheduled_ns { previous.0 } else { chain.scheduled_ns };
        ChainWindow { start_ns, end_ns: chain.end_ns, measured: chain.measured }
    }

    /// Whether a miss with this window is the host's: its end was measured, and the chain's own
    /// time — the window less `host_at_most_ns`, the most the host can have held the core in
    /// it — fits between the window's start and `deadline_ns`.
    pub fn explained_by_host(&self, deadline_ns: u64, host_at_most_ns: u64) -> bool {
        self.measured && (self.end_ns - self.start_ns).saturating_sub(host_at_most_ns) <= deadline_ns.saturating_sub(self.start_ns)
    }
}
