//! Stop and fault requests of a running flight (`kestrel stop`, `kestrel fault`, the live view's
//! `stop` and `fault` services; docs/architecture.md §7, "Operating a running flight"). A stop
//! is what Ctrl-C on the supervisor does: the plant is told to stop the clock, every role ends
//! and the report says the flight was interrupted, at whose request. A fault is done by the
//! supervisor to the process at once — SIGKILL, or SIGSTOP continued after its duration — and
//! from there it is a death or a stop like any other: the same failover, the same events. Each
//! request is answered on `operate_reply` with what was done and at which tick, or why nothing
//! was.

use runtime::fault::FaultAction;
use runtime::placement::Role;
use runtime::protocol::{OperateRequest, Operation, ReplyKind, SwapReply};
use runtime::wire::Header;

use super::Supervisor;
use crate::flight::{EventKind, FaultRole, FlightEvent, RequestedFault};

impl Supervisor<'_> {
    /// Take the stop and fault requests that arrived. Before the clock starts they wait in the
    /// channel's buffer, and are taken once the plant is ready.
    pub(super) fn operate_requests(&mut self) -> anyhow::Result<()> {
        self.ports.operate_requests.drain_wakeups()?;
        if !self.flying() && !self.stop_sent {
            return Ok(());
        }
        while let Some((_, request)) = self.ports.operate_requests.try_receive()? {
            let tick = self.ports.ticks.tick();
            let reply = match self.operate(&request, tick) {
                Ok((kind, message)) => SwapReply::new(request.request_id, kind, 0, tick, 0.0, &message),
                Err(why) => SwapReply::new(request.request_id, ReplyKind::OperationRefused, 0, tick, 0.0, &why),
            };
            self.ports.operate_replies.send(Header::default(), reply)?;
        }
        Ok(())
    }

    /// Carry out `request` at the plant's `tick`: the reply's kind and words, or why not.
    fn operate(&mut self, request: &OperateRequest, tick: u64) -> Result<(ReplyKind, String), String> {
        if self.stop_sent {
            return Err("the flight is ending".into());
        }
        match request.operation() {
            Ok(Operation::Stop) => {
                // Housekeeping stops the clock, as on a signal; the report names the request.
                self.interrupted = true;
                let message = format!("the clock stops at the next tick boundary (the plant was at tick {tick})");
                self.note(&format!("tick {tick}: a stop was requested: {message}"));
                self.events.push(FlightEvent::new(tick, EventKind::StopRequested, "a stop was requested: the clock stopped", 0));
                Ok((ReplyKind::Stopping, message))
            }
            Ok(Operation::Fault) => {
                let fault = RequestedFault::parse(&request.text())?;
                let i = self.target(fault.role).ok_or_else(|| format!("the flight has no {} process running now", fault.role.name()))?;
                let member = &mut self.members[i];
                let label = member.label();
                match fault.action {
                    FaultAction::Stop { ns } => {
                        // Continued after its duration, as a planned stop is, once `stopped`
                        // sees it.
                        member.requested_stop = Some(ns);
                        self.children[i].signal(libc::SIGSTOP);
                    }
                    _ => {
                        member.killed_because = Some("killed on request (a fault asked of the flight)".into());
                        self.children[i].kill();
                    }
                }
                let what = fault.describe();
                self.note(&format!("tick {tick}: fault requested: {what} ({label}, pid {})", self.children[i].pid()));
                let generation = self.members[i].generation.unwrap_or(0);
                self.events.push(FlightEvent::new(
                    tick,
                    EventKind::FaultRequested,
                    format!("fault requested: {what} ({label})"),
                    generation,
                ));
                Ok((ReplyKind::FaultInjected, format!("{what}: the {label} process, at tick {tick}")))
            }
            Err(error) => Err(format!("{error}: expected {} (stop) or {} (fault)", Operation::Stop.code(), Operation::Fault.code())),
        }
    }

    /// The member a requested fault is for: the running process of that role (the active
    /// controller, the standby), if there is one.
    fn target(&self, role: FaultRole) -> Option<usize> {
        let running = |i: &usize| self.alive(*i) && self.members[*i].ready_by.is_none() && !self.children[*i].stopped();
        let of_role = |role: Role| (0..self.members.len()).filter(running).find(|&i| self.members[i].role == role);
        match role {
            FaultRole::Plant => of_role(Role::Plant),
            FaultRole::Observer => of_role(Role::Observer),
            FaultRole::Monitor => of_role(Role::Monitor),
            FaultRole::Controller => (0..self.members.len()).filter(running).find(|&i| self.members[i].generation == Some(self.active)),
            FaultRole::Standby => {
                let standby = self.standby?;
                (0..self.members.len()).filter(running).find(|&i| self.members[i].generation == Some(standby))
            }
            FaultRole::Supervisor => None,
        }
    }
}
