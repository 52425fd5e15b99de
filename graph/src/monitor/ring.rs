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

    /// The headers of the tick's chain (the active generation's command: [`Slot::command`]).
    pub(super) fn headers(&self) -> TickHeaders {
        TickHeaders {
            tick: self.tick,
            sensors: self.sensors.map(|(h, _)| h),
            estimate: self.estimate.map(|(h, _)| h),
            command: self.command.map(|(h, _)| h),
        }
    }
}

/// The end of tick `slot`'s chain (docs/architecture.md §5, [`ChainEnd::of`]): the active
/// command's publish; when it never came, the publish of the next command of `generation` (the
/// one active at the tick) that `ring` holds up to `latest_tick`; when none came either, the
/// deadline, not measured.
pub(super) fn chain_end(ring: &[Slot], slot: &Slot, generation: u64, latest_tick: u64, budget_ns: u64) -> Option<ChainEnd> {
    let (sensors, _) = slot.sensors?;
    let next_command = || {
        let k = slot.tick;
        (k + 1..=latest_tick.min(k + ring.len() as u64 - 1))
            .map(|tick| (tick, &ring[(tick % ring.len() as u64) as usize]))
            .filter(|(tick, held)| held.tick == *tick)
            .find_map(|(_, held)| held.command_of(generation))
    };
    Some(ChainEnd::of(&sensors, slot.command.or_else(next_command).map(|(h, _)| h).as_ref(), budget_ns))
}
