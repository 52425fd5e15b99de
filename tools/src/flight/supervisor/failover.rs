//! Which controller generation the plant follows, from its acknowledgements: a swap done or
//! rolled back, a failover, the safe command, a standby set, a request refused, a pause. The
//! generation that lost is retired; a lost controller is reported to the plant, and its program
//! brought up again as the standby (`--restart`).

use std::time::Instant;

use runtime::clock::Mode;
use runtime::protocol::{AckKind, ControlAck, ControlRequest, Loss, ReplyKind, RequestKind, SwapReply};
use runtime::wire::Header;

use super::members::OnReady;
use super::{Supervisor, RETIRE_GRACE};
use crate::flight::{Duty, EventKind, FlightEvent, Program};

impl Supervisor<'_> {
    pub(super) fn acknowledgements(&mut self) -> anyhow::Result<()> {
        self.ports.acks.drain_wakeups()?;
        while let Some((_, ack)) = self.ports.acks.try_receive()? {
            match ack.kind() {
                Ok(kind) => self.acknowledged(kind, &ack),
                Err(unknown) => self.note(&format!("the plant acknowledged something unknown: {unknown}")),
            }
        }
        Ok(())
    }

    fn acknowledged(&mut self, kind: AckKind, ack: &ControlAck) {
        let generation = ack.generation;
        let previous = self.active;
        let name = kind.description();
        let event_kind = match kind {
            AckKind::Scheduled => None,
            AckKind::Swapped => Some(EventKind::Swap),
            AckKind::RolledBackNotReady | AckKind::RolledBackDisagreed | AckKind::RolledBackNonFinite | AckKind::RolledBackLost => {
                Some(EventKind::Rollback)
            }
            AckKind::FailedOver => Some(EventKind::Failover),
            AckKind::SafeCommand => Some(EventKind::SafeCommand),
            AckKind::StandbySet => Some(EventKind::Standby),
            AckKind::Refused => Some(EventKind::Refused),
            // A pause changes nothing that flies: the plant's report counts them. A set's
            // changes are one event once all are acknowledged.
            AckKind::Paused | AckKind::Resumed | AckKind::ParameterSet | AckKind::ParametersRefused => None,
        };
        let mut event = event_kind.map(|k| FlightEvent::new(ack.tick, k, name, generation));
        match kind {
            AckKind::Swapped
            | AckKind::RolledBackNotReady
            | AckKind::RolledBackDisagreed
            | AckKind::RolledBackNonFinite
            | AckKind::RolledBackLost => {
                if let Some(event) = &mut event {
                    event.previous_generation = Some(previous);
                    event.max_command_difference = Some(ack.value);
                    event.consecutive_shadow_commands = Some(ack.count);
                }
                // The switch is done or abandoned: the generation that lost stops cleanly.
                let retired = if kind == AckKind::Swapped { previous } else { generation };
                if kind == AckKind::Swapped {
                    self.active = generation;
                }
                self.retire(retired);
            }
            AckKind::FailedOver => {
                if let Some(event) = &mut event {
                    event.previous_generation = Some(previous);
                    event.consecutive_misses = Some(ack.count);
                }
                self.active = generation;
                self.standby = None;
                // The old active controller, if it still runs (or runs again, once continued),
                // is retired.
                self.retire(previous);
            }
            AckKind::SafeCommand => {
                if let Some(event) = &mut event {
                    event.consecutive_misses = Some(ack.count);
                }
            }
            AckKind::StandbySet => self.standby = (generation != 0).then_some(generation),
            AckKind::Refused => self.retire(generation),
            AckKind::Paused => {
                self.plant_paused = true;
                self.paused(ack.tick);
            }
            AckKind::Resumed => self.plant_paused = false,
            AckKind::ParameterSet => self.parameter_set(generation, ack.tick),
            AckKind::ParametersRefused => self.parameters_refused(generation, ack.tick),
            AckKind::Scheduled => {}
        }
        if !matches!(kind, AckKind::Scheduled | AckKind::Paused | AckKind::Resumed | AckKind::ParameterSet | AckKind::ParametersRefused) {
            let of = if generation > 0 { format!(" (generation {generation})") } else { String::new() };
            self.note(&format!("tick {}: {name}{of}", ack.tick));
        }
        if let Some(&request_id) =
            self.pending.get(&generation).filter(|_| !matches!(kind, AckKind::ParameterSet | AckKind::ParametersRefused))
        {
            if let Some(reply) = ReplyKind::of_ack(kind) {
                let _ =
                    self.ports.replies.send(Header::default(), SwapReply::new(request_id, reply, generation, ack.tick, ack.value, name));
                if kind != AckKind::Scheduled {
                    self.pending.remove(&generation);
                    if let Err(error) = self.start_queued_swap() {
                        self.note(&format!("the next swap request could not be started: {error:#}"));
                    }
                }
            }
        }
        if kind == AckKind::FailedOver && self.plan.restart {
            // The dead one's program comes back as the new standby.
            if let Some(program) = self.program_of(previous) {
                self.bring_up_standby(program, None);
            }
        }
        self.events.extend(event);
    }

    /// Ask controller `generation` to stop; if it runs on for [`RETIRE_GRACE`], it is killed.
    fn retire(&mut self, generation: u64) {
        self.send(ControlRequest::new(RequestKind::StopController, generation));
        let now = Instant::now();
        let lockstep = self.plan.mode == Mode::Lockstep;
        for (member, child) in self.members.iter_mut().zip(&mut self.children) {
            if member.generation == Some(generation) && child.exit().is_none() && member.retire_by.is_none() {
                member.retire_by = Some(now + RETIRE_GRACE);
                if lockstep && child.stopped() {
                    // A stopped reader's full buffers would hold the lockstep clock once it is
                    // a second behind: a stopped controller that is no longer needed goes now.
                    member.killed_because = Some("retired while stopped".to_string());
                    child.kill();
                }
            }
        }
    }

    /// A controller process ended without its report (or hung and was killed). The plant is
    /// told (docs/architecture.md, "Faults"): the active one fails over to the standby at
    /// once; a lost standby is none; a lost shadow is rolled back.
    pub(super) fn controller_lost(&mut self, generation: u64) {
        let program = self.program_of(generation);
        let restart = self.plan.restart && !self.stop_sent;
        if self.standby == Some(generation) {
            // A dead standby cannot take over: the plant must not wait for it.
            self.send(ControlRequest::lost(generation, Loss::Died));
            self.standby = None;
            self.send(ControlRequest::new(RequestKind::SetStandby, 0));
            if let (true, Some(program)) = (restart, program) {
                self.bring_up_standby(program, None);
            }
        } else if generation == self.active && self.standby.is_none() && restart && program.is_some() {
            // No standby: the replacement becomes the standby, and the plant fails over to it
            // as soon as it answers (lockstep waits for it, at the tick after the death).
            self.send(ControlRequest::lost(generation, Loss::Replaced));
            if !self.bring_up_standby(program.expect("checked"), Some(generation)) {
                self.send(ControlRequest::lost(generation, Loss::Died));
            }
        } else {
            self.send(ControlRequest::lost(generation, Loss::Died));
        }
    }

    /// Bring a controller running `program` up as the new standby (replacing the active
    /// generation `replacing`, which died without a standby); the plant is told once it is
    /// ready. Whether it started.
    pub(super) fn bring_up_standby(&mut self, program: Program, replacing: Option<u64>) -> bool {
        if self.set_in_flight() {
            // Its setup must hold the set or it must hear of it; the set is decided within
            // a tick or two.
            self.defer_standby(program, replacing);
            return true;
        }
        let generation = self.take_generation();
        let started = self
            .write_setup(generation, &program, &self.plan.config)
            .and_then(|setup| self.start_controller(generation, &program, Duty::Standby, &setup, OnReady::SetStandby { replacing }));
        if let Err(error) = &started {
            let tick = self.ports.ticks.tick();
            self.note(&format!("tick {tick}: the replacement standby did not start: {error:#}"));
            self.events.push(FlightEvent::new(tick, EventKind::RestartFailed, format!("{error:#}"), generation));
        }
        started.is_ok()
    }

    fn program_of(&self, generation: u64) -> Option<Program> {
        self.members.iter().find(|m| m.generation == Some(generation)).and_then(|m| m.program.clone())
    }
}
