//! The plant's command inbox (ARCHITECTURE 3, 6): which command the plant applies at a tick.
//! It applies only the active generation's command for the current tick and refuses every other
//! (non-finite, wrong tick, inactive generation), counting each refusal; it accounts a shadow
//! generation's commands (consecutive on-time commands, largest disagreement with the active
//! one) and decides the switch at the tick the supervisor named. Pure logic, allocation-free:
//! the plant role feeds it what it receives.

use crate::messages::{CommandMessage, Control, Header};
use crate::roles::{Refusals, SequenceCounts};

/// Ticks of active-command thrusts kept to compare a shadow's commands with.
const HISTORY: usize = 1024;

/// A controller generation shadowing the active one until its switch tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shadow {
    pub generation: u64,
    pub switch_tick: u64,
    /// Consecutive on-time, finite shadow commands ending at `next_tick - 1`.
    pub consecutive: u64,
    pub next_tick: u64,
    /// Largest thrust difference from the active generation over the shadow window (set at
    /// the decision).
    pub max_difference: f64,
    /// The shadow's command for the switch tick, once it arrived.
    pub candidate: Option<CommandMessage>,
    pub non_finite: bool,
}

/// What the plant applies at a tick whose wait is over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Resolution {
    /// The active generation's command.
    Served(CommandMessage),
    /// The standby's command: it is the active generation from now on.
    FailedOver { command: CommandMessage, generation: u64 },
    /// Missed: hold the last command.
    Hold,
    /// Missed more than allowed with no standby to take over: the safe command.
    Safe,
}

/// What the plant does at the switch tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwapDecision {
    /// `Control::SWAPPED` or one of the `ROLLED_BACK_*` kinds.
    pub outcome: u64,
    pub generation: u64,
    pub tick: u64,
    pub max_difference: f64,
    pub consecutive: u64,
}

#[derive(Debug, Clone)]
pub struct Inbox {
    pub active: u64,
    pub shadow: Option<Shadow>,
    /// Shadow commands that must come before a switch.
    pub required: u64,
    /// Largest tolerated thrust difference between the generations, N.
    pub tolerance: f64,
    pub refused: Refusals,
    pub sequence: SequenceCounts,
    /// A permanent shadow that takes over by itself (ARCHITECTURE 6, failover).
    pub standby: Option<u64>,
    /// The standby's on-time command of the current tick, once it arrived.
    standby_current: Option<CommandMessage>,
    /// Consecutive ticks the active generation missed.
    pub active_misses: u64,
    /// The active command of the current tick, once it arrived.
    current: Option<CommandMessage>,
    current_tick: u64,
    active_thrusts: [[f64; 4]; HISTORY],
    active_ticks: [u64; HISTORY],
    shadow_thrusts: [[f64; 4]; HISTORY],
    shadow_ticks: [u64; HISTORY],
}

fn max_difference(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

impl Inbox {
    pub fn new(active: u64, required: u64, tolerance: f64) -> Self {
        Self {
            active,
            shadow: None,
            required,
            tolerance,
            refused: Refusals::default(),
            sequence: SequenceCounts::default(),
            standby: None,
            standby_current: None,
            active_misses: 0,
            current: None,
            current_tick: 0,
            active_thrusts: [[0.0; 4]; HISTORY],
            active_ticks: [u64::MAX; HISTORY],
            shadow_thrusts: [[0.0; 4]; HISTORY],
            shadow_ticks: [u64::MAX; HISTORY],
        }
    }

    /// A new tick begins: nothing has arrived for it yet.
    pub fn begin(&mut self, tick: u64) {
        self.current_tick = tick;
        self.current = None;
        self.standby_current = None;
        if let Some(shadow) = &mut self.shadow {
            if shadow.switch_tick == tick {
                shadow.candidate = None;
            }
        }
    }

    /// A `SWAP_AT` request from the supervisor.
    pub fn schedule(&mut self, request: &Control) {
        self.shadow = Some(Shadow {
            generation: request.generation,
            switch_tick: request.tick,
            consecutive: 0,
            next_tick: 0,
            max_difference: 0.0,
            candidate: None,
            non_finite: false,
        });
    }

    /// Take one received command; `on_time` says whether it was published before its own tick's
    /// deadline (always, in lockstep).
    pub fn receive(&mut self, header: &Header, command: &CommandMessage, on_time: bool) {
        if header.is_warmup() {
            return;
        }
        let slot = (header.tick % HISTORY as u64) as usize;
        if let Some(shadow) = self.shadow.as_mut().filter(|s| s.generation == header.generation) {
            let finite = command.is_finite();
            shadow.non_finite |= !finite;
            if header.tick == shadow.switch_tick {
                shadow.candidate = Some(*command);
            } else if header.tick < shadow.switch_tick {
                let good = on_time && finite;
                shadow.consecutive = match (good, header.tick == shadow.next_tick) {
                    (true, true) => shadow.consecutive + 1,
                    (true, false) => 1,
                    (false, _) => 0,
                };
                shadow.next_tick = header.tick + 1;
                self.shadow_thrusts[slot] = command.thrusts;
                self.shadow_ticks[slot] = header.tick;
            }
            return;
        }
        if Some(header.generation) == self.standby {
            if header.tick == self.current_tick && on_time && command.is_finite() {
                self.standby_current = Some(*command);
            }
            return;
        }
        if header.generation != self.active {
            self.refused.inactive_generation += 1;
        } else if !self.sequence.account(header.tick, self.current_tick) {
            self.refused.wrong_tick += 1;
        } else if !command.is_finite() {
            self.refused.non_finite += 1;
        } else {
            self.current = Some(*command);
            self.active_thrusts[slot] = command.thrusts;
            self.active_ticks[slot] = header.tick;
        }
    }

    /// Whether the standby's command for this tick is there (a failover could use it).
    pub fn standby_ready(&self) -> bool {
        self.standby_current.is_some()
    }

    /// The end of the tick's wait: a command arrived (`Served`), or the active generation
    /// missed. On its `allowed`-th consecutive miss with the standby's command there, the
    /// standby takes over at once (`FailedOver`); without a standby the plant holds for
    /// `allowed` misses and then applies its safe command.
    pub fn resolve(&mut self, allowed: u64) -> Resolution {
        if let Some(command) = self.current {
            self.active_misses = 0;
            return Resolution::Served(command);
        }
        self.active_misses += 1;
        match (self.standby, self.standby_current) {
            (Some(standby), Some(command)) if self.active_misses >= allowed => {
                self.active = standby;
                self.standby = None;
                self.active_misses = 0;
                self.current = Some(command);
                Resolution::FailedOver { command, generation: standby }
            }
            // With a standby the plant holds until the standby answers: the safe command is for
            // a flight with no controller left to take over.
            _ if self.active_misses > allowed && self.standby.is_none() => Resolution::Safe,
            _ => Resolution::Hold,
        }
    }

    /// The active command of the current tick, if it has arrived.
    pub fn current(&self) -> Option<CommandMessage> {
        self.current
    }

    /// Whether the current tick is a switch tick (then the shadow's candidate matters too).
    pub fn switching(&self) -> bool {
        self.shadow.is_some_and(|s| s.switch_tick == self.current_tick)
    }

    /// Whether the current tick has all it waits for: the active command, and at a switch tick
    /// also the shadow's candidate.
    pub fn complete(&self) -> bool {
        self.current.is_some() && (!self.switching() || self.shadow.is_some_and(|s| s.candidate.is_some()))
    }

    /// At the switch tick: decide, and return the command to apply now with the decision.
    /// Without a candidate or with too few on-time shadow commands the swap is rolled back.
    pub fn decide(&mut self) -> Option<(Option<CommandMessage>, SwapDecision)> {
        let mut shadow = self.shadow.filter(|s| s.switch_tick == self.current_tick)?;
        self.shadow = None;
        // The disagreement over the shadow window: the N ticks before the switch.
        let window = shadow.switch_tick.saturating_sub(self.required)..shadow.switch_tick;
        shadow.max_difference = window
            .filter_map(|tick| {
                let slot = (tick % HISTORY as u64) as usize;
                (self.active_ticks[slot] == tick && self.shadow_ticks[slot] == tick)
                    .then(|| max_difference(&self.active_thrusts[slot], &self.shadow_thrusts[slot]))
            })
            .fold(0.0, f64::max);
        let ready = shadow.consecutive >= self.required && shadow.next_tick == shadow.switch_tick;
        let outcome = match shadow.candidate {
            _ if shadow.non_finite => Control::ROLLED_BACK_NON_FINITE,
            Some(_) if !ready => Control::ROLLED_BACK_NOT_READY,
            None => Control::ROLLED_BACK_NOT_READY,
            Some(_) if shadow.max_difference > self.tolerance => Control::ROLLED_BACK_DISAGREED,
            Some(_) => Control::SWAPPED,
        };
        let decision = SwapDecision {
            outcome,
            generation: shadow.generation,
            tick: self.current_tick,
            max_difference: shadow.max_difference,
            consecutive: shadow.consecutive,
        };
        if outcome == Control::SWAPPED {
            self.active = shadow.generation;
            self.current = shadow.candidate;
        }
        Some((self.current, decision))
    }
}
