//! The plant's command inbox (docs/architecture.md, "The tick", "Swap and failover"): which
//! command the plant applies at a tick. It applies only the active generation's command for
//! the current tick and refuses every other (non-finite, wrong tick, inactive generation),
//! counting each refusal; it accounts each shadow generation's commands (consecutive on-time
//! commands, largest disagreement with the active one) and decides each switch at the tick the
//! supervisor named, up to [`MAX_SHADOWS`] pending at once; it fails over to a standby. Pure
//! logic, allocation-free after construction: the plant role feeds it what it receives.
//!
//! The inbox is generic over the command type `C`: it needs only the command's actuator values
//! (a function given at construction), which it checks for finiteness and compares between
//! generations.

use serde::{Deserialize, Serialize};

use crate::protocol::{AckKind, ControlRequest, Loss, AS_SOON_AS_READY, READY_WITHIN, SWAP_LEAD};
use crate::wire::{Header, SequenceCounts};

/// Ticks of active commands kept to compare a shadow's commands with.
const HISTORY: usize = 1024;

/// Swaps that can be pending at once (`--swap-at` repeated, `kestrel swap` mid-flight).
pub const MAX_SHADOWS: usize = 4;

/// Commands the plant refused, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refusals {
    /// A non-finite actuator value.
    pub non_finite: u64,
    /// Of a generation that is neither active, standby nor shadowing.
    pub inactive_generation: u64,
    /// Of the active generation, but not for the current tick.
    pub wrong_tick: u64,
}

impl Refusals {
    /// All refusals.
    pub fn total(&self) -> u64 {
        self.non_finite + self.inactive_generation + self.wrong_tick
    }
}

/// The actuator values of a command: what the inbox checks and compares.
pub type Actuators<C> = fn(&C) -> &[f64];

/// A controller generation shadowing the active one until its switch tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shadow<C> {
    /// The shadow's generation.
    pub generation: u64,
    /// The next tick at which it may switch. A shadow not ready then is given the next tick,
    /// up to its `deadline`.
    pub switch_tick: u64,
    /// The last tick it may switch at; a shadow not ready by then is rolled back.
    pub deadline: u64,
    /// The supervisor reported it lost (died or stopped): rolled back at its next decision.
    pub lost: bool,
    /// Consecutive on-time, finite shadow commands ending at `next_tick - 1`.
    pub consecutive: u64,
    /// The tick after the shadow's last command.
    pub next_tick: u64,
    /// Largest actuator difference from the active generation over the shadow window (set at
    /// the decision).
    pub max_difference: f64,
    /// The shadow's command for the switch tick, once it arrived, and whether it was on time.
    pub candidate: Option<(C, bool)>,
    /// It sent a non-finite command.
    pub non_finite: bool,
    /// Switch as soon as ready: no switch tick is named yet (`switch_tick` is the deadline
    /// until N commands are in, and the tick the plant names then is acknowledged).
    pub when_ready: bool,
}

/// What the plant applies at a tick whose wait is over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Resolution<C> {
    /// The active generation's command.
    Served(C),
    /// The standby's command: it is the active generation from now on.
    FailedOver {
        /// The standby's command for this tick.
        command: C,
        /// The standby's generation, active from now on.
        generation: u64,
        /// The active's misses that counted against it (fewer than allowed if the supervisor
        /// reported it lost).
        misses: u64,
    },
    /// Missed: hold the last command.
    Hold,
    /// Missed more than allowed with no standby to take over: the safe command.
    Safe,
}

/// What the plant does at the switch tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SwapDecision {
    /// `Swapped` or one of the rollbacks.
    pub outcome: AckKind,
    /// The shadow's generation.
    pub generation: u64,
    /// The generation that was active until the decision.
    pub previous: u64,
    /// The switch tick.
    pub tick: u64,
    /// Largest actuator difference over the shadow window.
    pub max_difference: f64,
    /// Consecutive on-time shadow commands before the switch tick.
    pub consecutive: u64,
}

/// Why a swap or standby request was refused: nothing changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The switch tick is not in the future.
    TickPassed,
    /// Another swap is due at the same tick.
    TickTaken,
    /// The generation is already active, standby or shadowing.
    GenerationInUse,
    /// [`MAX_SHADOWS`] swaps are pending.
    TooManyPending,
}

/// The plant's command inbox.
#[derive(Debug, Clone)]
pub struct Inbox<C> {
    /// The generation whose commands the plant applies.
    pub active: u64,
    /// The pending swaps.
    pub shadows: [Option<Shadow<C>>; MAX_SHADOWS],
    /// Shadow commands that must come before a switch.
    pub required: u64,
    /// Largest tolerated actuator difference between the generations.
    pub tolerance: f64,
    /// Commands refused so far.
    pub refused: Refusals,
    /// The active generation's commands that were not of the current tick.
    pub sequence: SequenceCounts,
    /// A permanent shadow that takes over by itself (docs/architecture.md §7, failover).
    pub standby: Option<u64>,
    /// The standby's on-time command of the current tick, once it arrived.
    standby_current: Option<C>,
    /// The standby answered the current tick (with a command it may have refused).
    standby_answered: bool,
    /// The active generation's misses in a row that count against it (see [`Inbox::resolve`]).
    pub active_misses: u64,
    /// Ticks in a row at which no controller answered (neither the active one nor the standby).
    pub unanswered: u64,
    /// The supervisor reported the active controller lost, and how.
    active_lost: Option<Loss>,
    /// The active command of the current tick, once it arrived.
    current: Option<C>,
    /// The active generation answered the current tick with a command it refused (non-finite):
    /// answered, but missed.
    refused_current: bool,
    current_tick: u64,
    /// (generation, switch tick) of an as-soon-as-ready shadow that just became ready.
    newly_scheduled: Option<(u64, u64)>,
    actuators: Actuators<C>,
    active_history: Box<[C; HISTORY]>,
    active_ticks: Box<[u64; HISTORY]>,
    shadow_history: Box<[[C; HISTORY]; MAX_SHADOWS]>,
    shadow_ticks: Box<[[u64; HISTORY]; MAX_SHADOWS]>,
}

fn max_difference(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// A boxed array built on the heap, never on the stack (the histories are large).
fn boxed<T: Copy, const N: usize>(value: T) -> Box<[T; N]> {
    vec![value; N].into_boxed_slice().try_into().unwrap_or_else(|_| unreachable!("a vector of N elements"))
}

impl<C: Copy + Default> Inbox<C> {
    /// An inbox applying `active`'s commands, switching after `required` consecutive on-time
    /// shadow commands that agree within `tolerance`, reading each command's actuator values
    /// with `actuators`.
    pub fn new(active: u64, required: u64, tolerance: f64, actuators: Actuators<C>) -> Self {
        Self {
            active,
            shadows: [None; MAX_SHADOWS],
            required,
            tolerance,
            refused: Refusals::default(),
            sequence: SequenceCounts::default(),
            standby: None,
            standby_current: None,
            standby_answered: false,
            active_misses: 0,
            unanswered: 0,
            active_lost: None,
            current: None,
            refused_current: false,
            current_tick: 0,
            newly_scheduled: None,
            actuators,
            active_history: boxed(C::default()),
            active_ticks: boxed(u64::MAX),
            shadow_history: boxed([C::default(); HISTORY]),
            shadow_ticks: boxed([u64::MAX; HISTORY]),
        }
    }

    fn finite(&self, command: &C) -> bool {
        (self.actuators)(command).iter().all(|v| v.is_finite())
    }

    /// A new tick begins: nothing has arrived for it yet.
    pub fn begin(&mut self, tick: u64) {
        self.current_tick = tick;
        self.current = None;
        self.refused_current = false;
        self.standby_answered = false;
        self.standby_current = None;
        for shadow in self.shadows.iter_mut().flatten().filter(|s| s.switch_tick == tick) {
            shadow.candidate = None;
        }
    }

    fn in_use(&self, generation: u64) -> bool {
        generation == self.active || self.standby == Some(generation) || self.shadows.iter().flatten().any(|s| s.generation == generation)
    }

    /// A `SwapAt` request from the supervisor, received before tick `next_tick` begins:
    /// returns the first switch tick, or None for [`AS_SOON_AS_READY`] (the tick is named once
    /// the shadow is ready: [`Inbox::take_newly_scheduled`]). A swap at a tick switches at the
    /// first tick from there on at which the shadow is ready, and gives up (rolls back)
    /// `request.count` ticks later ([`READY_WITHIN`] for 0).
    pub fn schedule(&mut self, request: &ControlRequest, next_tick: u64) -> Result<Option<u64>, Refusal> {
        let when_ready = request.tick == AS_SOON_AS_READY;
        let within = if request.count == 0 { READY_WITHIN } else { request.count };
        let (switch_tick, deadline) = if when_ready {
            let deadline = next_tick + within.max(self.required + SWAP_LEAD);
            (deadline, deadline)
        } else {
            (request.tick, request.tick.saturating_add(within))
        };
        if switch_tick < next_tick {
            return Err(Refusal::TickPassed);
        }
        if self.shadows.iter().flatten().any(|s| s.switch_tick == switch_tick) {
            return Err(Refusal::TickTaken);
        }
        if self.in_use(request.generation) {
            return Err(Refusal::GenerationInUse);
        }
        let slot = self.shadows.iter().position(Option::is_none).ok_or(Refusal::TooManyPending)?;
        self.shadows[slot] = Some(Shadow {
            generation: request.generation,
            switch_tick,
            deadline,
            lost: false,
            consecutive: 0,
            next_tick: 0,
            max_difference: 0.0,
            candidate: None,
            non_finite: false,
            when_ready,
        });
        self.shadow_ticks[slot] = [u64::MAX; HISTORY];
        Ok((!when_ready).then_some(switch_tick))
    }

    /// The first tick from `tick` on that no pending swap is due at.
    fn free_tick_from(&self, mut tick: u64) -> u64 {
        while self.shadows.iter().flatten().any(|s| s.switch_tick == tick) {
            tick += 1;
        }
        tick
    }

    /// The switch tick an as-soon-as-ready shadow was given this tick, once (the plant
    /// acknowledges it).
    pub fn take_newly_scheduled(&mut self) -> Option<(u64, u64)> {
        self.newly_scheduled.take()
    }

    /// A `SetStandby` request: `generation` takes over by itself from now on; generation 0:
    /// there is no standby any more (it was lost), so a miss ends in the safe command again.
    pub fn set_standby(&mut self, generation: u64) -> Result<(), Refusal> {
        if generation == 0 {
            self.standby = None;
            self.standby_current = None;
            return Ok(());
        }
        if self.in_use(generation) {
            return Err(Refusal::GenerationInUse);
        }
        self.standby = Some(generation);
        self.standby_current = None;
        Ok(())
    }

    /// Take one received command; `on_time` says whether it was published before its own tick's
    /// deadline (always, in lockstep).
    pub fn receive(&mut self, header: &Header, command: &C, on_time: bool) {
        if header.is_warmup() {
            return;
        }
        let slot = (header.tick % HISTORY as u64) as usize;
        if let Some(index) = self.shadows.iter().position(|s| s.is_some_and(|s| s.generation == header.generation)) {
            let finite = self.finite(command);
            let shadow = self.shadows[index].as_mut().expect("found above");
            shadow.non_finite |= !finite;
            if !finite {
                // It can never switch: decided (rolled back) at the next free tick.
                shadow.when_ready = false;
                let switch_tick = shadow.switch_tick;
                let tick = self.free_tick_from(self.current_tick + 1).min(switch_tick);
                self.shadows[index].as_mut().expect("found above").switch_tick = tick;
                return;
            }
            if header.tick == shadow.switch_tick {
                shadow.candidate = Some((*command, on_time));
            } else if header.tick < shadow.switch_tick {
                self.account_shadow(index, header.tick, command, on_time);
            }
            return;
        }
        if Some(header.generation) == self.standby {
            if header.tick == self.current_tick {
                self.standby_answered = true;
                if on_time && self.finite(command) {
                    self.standby_current = Some(*command);
                }
            }
            return;
        }
        if header.generation != self.active {
            self.refused.inactive_generation += 1;
        } else if !self.sequence.account(header.tick, self.current_tick) {
            self.refused.wrong_tick += 1;
        } else if !self.finite(command) {
            self.refused.non_finite += 1;
            self.refused_current = true;
        } else {
            self.current = Some(*command);
            self.active_history[slot] = *command;
            self.active_ticks[slot] = header.tick;
        }
    }

    /// One command of shadow `index` for a tick before its switch tick: its run of consecutive
    /// on-time commands, its history, and — for an as-soon-as-ready shadow that has just become
    /// ready — the switch tick it is given.
    fn account_shadow(&mut self, index: usize, tick: u64, command: &C, on_time: bool) {
        let slot = (tick % HISTORY as u64) as usize;
        let required = self.required;
        let shadow = self.shadows[index].as_mut().expect("a shadow");
        shadow.consecutive = match (on_time, tick == shadow.next_tick) {
            (true, true) => shadow.consecutive + 1,
            (true, false) => 1,
            (false, _) => 0,
        };
        shadow.next_tick = tick + 1;
        self.shadow_history[index][slot] = *command;
        self.shadow_ticks[index][slot] = tick;
        if shadow.when_ready && shadow.consecutive >= required {
            // Ready: the switch a few ticks ahead, on a tick no other swap holds, and never later
            // than the deadline it had.
            let named = self.free_tick_from(tick.max(self.current_tick) + SWAP_LEAD);
            let shadow = self.shadows[index].as_mut().expect("a shadow");
            if named < shadow.switch_tick {
                shadow.switch_tick = named;
                shadow.when_ready = false;
                self.newly_scheduled = Some((shadow.generation, named));
            }
        }
    }

    /// The supervisor reports that the controller of `generation` will not answer
    /// (`ControllerLost`): it died, hung, or is stopped. The active one is failed over at the
    /// first tick the standby's command is there, without waiting for M misses; a lost standby
    /// is no standby; a lost shadow is rolled back at once (at the next tick).
    pub fn controller_lost(&mut self, generation: u64, loss: Loss) {
        if generation == self.active {
            self.active_lost = Some(loss);
        }
        if self.standby == Some(generation) {
            self.standby = None;
            self.standby_current = None;
        }
        let next = self.free_tick_from(self.current_tick + 1);
        for shadow in self.shadows.iter_mut().flatten().filter(|s| s.generation == generation) {
            shadow.lost = true;
            shadow.when_ready = false;
            shadow.switch_tick = shadow.switch_tick.min(next);
        }
    }

    /// The stopped controller of `generation` goes on again (`ControllerBack`): if it is still
    /// the active one, it is waited for again.
    pub fn controller_back(&mut self, generation: u64) {
        if generation == self.active && self.active_lost == Some(Loss::Stopped) {
            self.active_lost = None;
        }
    }

    /// How the supervisor reported the active controller lost, if it did.
    pub fn active_lost(&self) -> Option<Loss> {
        self.active_lost
    }

    /// The active controller died and a replacement is starting, which is not yet the standby:
    /// a lockstep plant waits for it before the next tick (so that the replacement sees that
    /// tick's inputs and the failover tick is fixed by the rules, not by how fast it starts).
    pub fn awaiting_replacement(&self) -> bool {
        self.active_lost == Some(Loss::Replaced) && self.standby.is_none()
    }

    /// Whether the standby's command for this tick is there (a failover could use it).
    pub fn standby_ready(&self) -> bool {
        self.standby_current.is_some()
    }

    /// The end of the tick's wait: a command arrived (`Served`), or the active generation
    /// missed. With a standby, the active's miss counts toward failover only when the standby's
    /// command for the same tick arrived on time, and on the `allowed`-th such miss in a row the
    /// standby takes over at once (`FailedOver`), or on the first one once the supervisor has
    /// reported the active lost; without a standby the plant holds for `allowed` misses and
    /// then applies its safe command. Ticks at which neither the active controller nor the
    /// standby answered (a frozen observer, a stall of the core) are held, and after `allowed`
    /// of them in a row the safe command is applied until a controller answers again.
    ///
    /// What is not counted against the active controller (docs/architecture.md §7 says "misses M
    /// consecutive deadlines"; these are deadlines no controller could meet, so failing over
    /// for them would swap a healthy controller for one just as late):
    /// - a `platform` miss: the plant itself woke after the budget, and no controller had its
    ///   chance (held, and counted as unanswered: after `allowed` of them in a row, the safe
    ///   command);
    /// - a miss the standby shared: both late on the same tick means a cause they share (the
    ///   core, the host's stall, the observer), not a failing active controller. Such a tick
    ///   is held and leaves the count as it was; only a command from the active resets it.
    pub fn resolve(&mut self, allowed: u64, platform: bool) -> Resolution<C> {
        if let Some(command) = self.current {
            self.active_misses = 0;
            self.unanswered = 0;
            return Resolution::Served(command);
        }
        if platform {
            // Not the active controller's miss, so it counts toward no failover. But when no
            // controller answered either (a plant that resumes after a stall and flies the ticks
            // it missed back to back, before anyone could answer them), the vehicle flies on the
            // held command all the same: after `allowed` such ticks in a row, the safe command,
            // as for any run of unanswered ticks. A standby that answered is a controller that
            // did: held, never the safe command while a standby stands by.
            match self.standby_current {
                Some(_) => self.unanswered = 0,
                None => self.unanswered += 1,
            }
            return if self.unanswered > allowed { Resolution::Safe } else { Resolution::Hold };
        }
        match (self.standby, self.standby_current) {
            (Some(standby), Some(command)) => {
                self.unanswered = 0;
                self.active_misses += 1;
                if self.active_misses < allowed && self.active_lost.is_none() {
                    return Resolution::Hold;
                }
                let misses = self.active_misses;
                self.activate(standby);
                self.standby = None;
                self.current = Some(command);
                let slot = (self.current_tick % HISTORY as u64) as usize;
                self.active_history[slot] = command;
                self.active_ticks[slot] = self.current_tick;
                Resolution::FailedOver { command, generation: standby, misses }
            }
            // Neither answered: a cause they share (the observer, the core). Held, and after M
            // such ticks the safe command, until a controller answers again.
            (Some(_), None) => {
                self.unanswered += 1;
                if self.unanswered > allowed {
                    Resolution::Safe
                } else {
                    Resolution::Hold
                }
            }
            (None, _) => {
                self.active_misses += 1;
                self.unanswered += 1;
                // Counted from the last command, whoever missed the ticks since (a platform miss
                // holds too).
                if self.unanswered > allowed {
                    Resolution::Safe
                } else {
                    Resolution::Hold
                }
            }
        }
    }

    /// `generation` is the active one from now on.
    fn activate(&mut self, generation: u64) {
        self.active = generation;
        self.active_lost = None;
        self.active_misses = 0;
        self.unanswered = 0;
    }

    /// The active command of the current tick, if it has arrived.
    pub fn current(&self) -> Option<C> {
        self.current
    }

    fn switching_index(&self) -> Option<usize> {
        self.shadows.iter().position(|s| s.is_some_and(|s| s.switch_tick == self.current_tick))
    }

    /// Whether the current tick is a switch tick (then the shadow's candidate matters too).
    pub fn switching(&self) -> bool {
        self.switching_index().is_some()
    }

    /// Whether the current tick has all it waits for; lockstep waits for exactly this. The
    /// active command; or, the active controller lost or its command refused (non-finite): with
    /// a standby, the standby's command;
    /// without one, nothing if it died (the plant holds, then applies the safe command), or its
    /// return if it is only stopped (a lockstep flight pauses). At a switch tick also the
    /// shadow's candidate, unless the shadow is lost.
    pub fn complete(&self) -> bool {
        let active_done = self.current.is_some()
            || match self.active_lost {
                // Answered with a refused command: a miss, decided once the standby (if any)
                // has answered too, as for a lost controller.
                None if self.refused_current => self.standby.is_none() || self.standby_answered,
                None => false,
                Some(_) if self.standby.is_some() => self.standby_answered,
                Some(Loss::Died | Loss::Replaced) => true,
                Some(Loss::Stopped) => false,
            };
        // A shadow that sent a non-finite command is decided (rolled back) without waiting for
        // another command from it: it may never send one.
        let switch_done =
            self.switching_index().is_none_or(|i| self.shadows[i].is_some_and(|s| s.lost || s.non_finite || s.candidate.is_some()));
        active_done && switch_done
    }

    /// At a switch tick: decide, and return the command to apply now with the decision. A shadow
    /// that is not ready (too few consecutive on-time commands, or no on-time command for this
    /// tick) is given the next tick, up to its deadline, and then rolled back; one that sent a
    /// non-finite command, disagreed beyond the tolerance, or was lost is rolled back at once.
    /// None: no decision at this tick.
    pub fn decide(&mut self) -> Option<(Option<C>, SwapDecision)> {
        let index = self.switching_index()?;
        let mut shadow = self.shadows[index]?;
        let tick = self.current_tick;
        let ready = shadow.consecutive >= self.required && shadow.next_tick == tick && matches!(shadow.candidate, Some((_, true)));
        if !ready && !shadow.lost && !shadow.non_finite && tick < shadow.deadline {
            // Not ready yet: this tick's command counts like any other, and the next tick is
            // the next chance.
            match shadow.candidate {
                Some((command, on_time)) => self.account_shadow(index, tick, &command, on_time),
                None => {
                    let s = self.shadows[index].as_mut().expect("switching");
                    s.consecutive = 0;
                    s.next_tick = tick + 1;
                }
            }
            let next = self.free_tick_from(tick + 1);
            let s = self.shadows[index].as_mut().expect("switching");
            if !s.when_ready || next < s.switch_tick {
                s.switch_tick = next;
            }
            s.candidate = None;
            return None;
        }
        self.shadows[index] = None;
        // The disagreement over the shadow window: the N ticks before the switch.
        let window = tick.saturating_sub(self.required)..tick;
        shadow.max_difference = window
            .filter_map(|t| {
                let slot = (t % HISTORY as u64) as usize;
                (self.active_ticks[slot] == t && self.shadow_ticks[index][slot] == t).then(|| {
                    max_difference((self.actuators)(&self.active_history[slot]), (self.actuators)(&self.shadow_history[index][slot]))
                })
            })
            .fold(0.0, f64::max);
        let outcome = match shadow.candidate {
            _ if shadow.non_finite => AckKind::RolledBackNonFinite,
            _ if shadow.lost => AckKind::RolledBackLost,
            _ if !ready => AckKind::RolledBackNotReady,
            Some(_) if shadow.max_difference > self.tolerance => AckKind::RolledBackDisagreed,
            Some(_) => AckKind::Swapped,
            None => AckKind::RolledBackNotReady,
        };
        let decision = SwapDecision {
            outcome,
            generation: shadow.generation,
            previous: self.active,
            tick,
            max_difference: shadow.max_difference,
            consecutive: shadow.consecutive,
        };
        if outcome == AckKind::Swapped {
            self.activate(shadow.generation);
            self.current = shadow.candidate.map(|(command, _)| command);
        }
        Some((self.current, decision))
    }
}
