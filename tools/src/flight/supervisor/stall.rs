//! Lockstep hangs: a plant's tick that stands still for [`LOCKSTEP_STALL`], and the process
//! the flight waits for, which is killed.

use std::time::Instant;

use runtime::placement::Role;

use super::{Supervisor, LOCKSTEP_STALL};
use crate::flight::{EventKind, FlightEvent};

impl Supervisor<'_> {
    /// Lockstep: the plant's tick has stood still for [`LOCKSTEP_STALL`] of wall clock, with no
    /// wait by design (a pause, a held clock): the process the flight waits for
    /// is hung. It is killed, and its death is handled as any other (a standby takes over from a
    /// controller at the tick it hung at). Whether it burns CPU, sleeps in a system call, is
    /// stopped or frozen makes no difference, nor does the wait strategy.
    pub(super) fn look_for_a_stall(&mut self, now: Instant) {
        let tick = self.ports.ticks.tick();
        let by_design = self.plant_paused || self.members.iter().any(|m| m.holds_clock);
        if tick != self.progress.0 || by_design {
            self.progress = (tick, now);
            return;
        }
        let stood = now.duration_since(self.progress.1);
        if stood < LOCKSTEP_STALL {
            return;
        }
        // The next one, if any, only after another whole bound.
        self.progress = (tick, now);
        let Some(i) = self.waited_for(tick) else { return };
        let why = format!("hung: the flight stood at tick {tick} for {:.1} s waiting for it", stood.as_secs_f64());
        let member = &mut self.members[i];
        let (label, generation) = (member.label(), member.generation.unwrap_or(0));
        member.killed_because = Some(why.clone());
        self.children[i].kill();
        self.note(&format!("tick {tick}: the {label} process {why}: killed"));
        self.events.push(FlightEvent::new(tick, EventKind::Hung, format!("the {label} process {why}: killed"), generation));
    }

    /// The process a lockstep flight standing at `tick` waits for: the first along the chain
    /// that has not answered the tick, by the progress boards — the plant (its sensors not
    /// out), the observer, the active controller, then every other controller the plant waits
    /// for. A role on another host keeps no board here: it is the one waited for only if every
    /// role that keeps one has answered. The plant itself if nobody is behind.
    fn waited_for(&self, tick: u64) -> Option<usize> {
        let answered = tick + 1;
        let plant = self.plant_index()?;
        if self.ports.ticks.published() < answered {
            return Some(plant);
        }
        let waiting = |i: &usize| {
            let m = &self.members[*i];
            self.alive(*i) && !m.judged && m.killed_because.is_none() && m.retire_by.is_none() && m.board.is_some()
        };
        let mut chain: Vec<usize> = (0..self.members.len()).filter(|i| self.members[*i].role == Role::Observer).filter(waiting).collect();
        let mut controllers: Vec<usize> =
            (0..self.members.len()).filter(|i| self.members[*i].role == Role::Controller).filter(waiting).collect();
        controllers.sort_by_key(|i| (self.members[*i].generation != Some(self.active), self.members[*i].generation));
        chain.extend(controllers);
        let board = |i: &usize| self.members[*i].board.as_ref().expect("filtered");
        chain
            .iter()
            .find(|i| board(i).written() && board(i).answered() < answered)
            .or_else(|| chain.iter().find(|i| !board(i).written()))
            .copied()
            .or(Some(plant))
    }
}
