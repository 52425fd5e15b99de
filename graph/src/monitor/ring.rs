//! The join ring: each tick's messages as they arrive, from every channel and generation, and
//! where the tick's command chain ended.

use super::*;

/// Controller generations publishing at once: the active one, the pending swaps' shadows and a
/// standby.
pub(super) const COMMAND_GENERATIONS: usize = runtime::inbox::MAX_SHADOWS + 2;

/// One tick's messages as they arrive.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Slot {
    pub(super) tick: u64,
    pub(super) sensors: Option<(Header, Sensors)>,
    pub(super) truth: Option<(Header, Truth)>,
    pub(super) estimate: Option<(Header, Estimate)>,
    /// Commands of up to [`COMMAND_GENERATIONS`] generations (the active one, shadows, a standby).
    pub(super) commands: [Option<(Header, CommandMessage)>; COMMAND_GENERATIONS],
    /// The active generation's command, chosen when the tick is finished.
    pub(super) command: Option<(Header, CommandMessage)>,
}

impl Slot {
    pub(super) fn command_of(&self, generation: u64) -> Option<(Header, CommandMessage)> {
        self.commands.iter().flatten().find(|(h, _)| h.generation == generation).copied()
    }

    /// Keep the command; false when the slot already holds as many generations as it can.
    pub(super) fn store_command(&mut self, header: Header, command: CommandMessage) -> bool {
        let free = self.commands.iter().position(|c| c.is_none_or(|(h, _)| h.generation == header.generation));
        if let Some(i) = free {
            self.commands[i] = Some((header, command));
        }
        free.is_some()
    }
}

/// Where a tick's chain ends ([`Monitor::chain_end`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct ChainEnd {
    pub(super) scheduled_ns: u64,
    pub(super) end_ns: u64,
    /// False when no command told where it ended (the deadline stands in).
    pub(super) measured: bool,
}

/// The window a tick's host noise is measured over ([`Monitor::chain_window`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct ChainWindow {
    pub(super) start_ns: u64,
    pub(super) end_ns: u64,
    pub(super) measured: bool,
}

impl ChainWindow {
    /// The window of a tick whose chain is `chain`, after the previous tick's window
    /// `previous` (start, end): from the tick's scheduled wake-up, or from where the previous
    /// one began when that one was still running then (the roles take ticks in order).
    pub(super) fn after(previous: (u64, u64), chain: ChainEnd) -> ChainWindow {
        let start_ns = if previous.1 > chain.scheduled_ns { previous.0 } else { chain.scheduled_ns };
        ChainWindow { start_ns, end_ns: chain.end_ns, measured: chain.measured }
    }

    /// Whether a miss with this window is the host's: its end was measured, and the chain's own
    /// time — the window less `host_at_most_ns`, the most the host can have held the core in
    /// it — fits between the window's start and `deadline_ns`.
    pub(super) fn explained_by_host(&self, deadline_ns: u64, host_at_most_ns: u64) -> bool {
        self.measured && (self.end_ns - self.start_ns).saturating_sub(host_at_most_ns) <= deadline_ns.saturating_sub(self.start_ns)
    }
}

/// The end of tick `slot`'s chain (docs/architecture.md §5): the active command's publish;
/// when it never came, the publish of the next command of `generation` (the one active at the
/// tick) that `ring` holds up to `latest_tick` — the controller takes ticks in order, so it was
/// done with this one by then: a later bound than the true end, which only adds to the chain's
/// own time — or, when none came either, the deadline, not measured.
pub(super) fn chain_end(ring: &[Slot], slot: &Slot, generation: u64, latest_tick: u64, budget_ns: u64) -> Option<ChainEnd> {
    let (sensors, _) = slot.sensors?;
    let next_command = || {
        let k = slot.tick;
        (k + 1..=latest_tick.min(k + ring.len() as u64 - 1))
            .map(|tick| (tick, &ring[(tick % ring.len() as u64) as usize]))
            .filter(|(tick, held)| held.tick == *tick)
            .find_map(|(_, held)| held.command_of(generation))
    };
    let (end_ns, measured) = match slot.command.or_else(next_command) {
        Some((command, _)) => (command.publish_ns.max(sensors.scheduled_ns), true),
        None => (sensors.scheduled_ns + budget_ns, false),
    };
    Some(ChainEnd { scheduled_ns: sensors.scheduled_ns, end_ns, measured })
}
