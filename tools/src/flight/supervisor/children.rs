//! What a child's events mean: its lines (ready, status, report, garbage), the closing of its
//! output, its exit, a stop and a continue; and the judgement of a process that has ended
//! (a death, or not).

use std::time::{Duration, Instant};

use runtime::placement::Role;
use runtime::protocol::{ControlRequest, Loss, RequestKind};
use runtime::role::RoleLine;
use runtime::supervise::ChildLine;

use super::members::RoleReport;
use super::{Supervisor, RETIRE_GRACE};
use crate::flight::{Death, EventKind, FlightEvent};

impl Supervisor<'_> {
    pub(super) fn line(&mut self, i: usize, line: ChildLine) {
        let awaiting_ready = self.members[i].ready_by.is_some();
        match line {
            ChildLine::Role(RoleLine::Failed(text)) => self.failed(i, text),
            ChildLine::Role(RoleLine::Ready(granted)) if awaiting_ready => self.became_ready(i, *granted),
            ChildLine::Role(other) if awaiting_ready => {
                let what = match other {
                    RoleLine::Status(_) => "a status line",
                    _ => "its report",
                };
                self.start_failed(i, format!("printed {what} before it was ready"));
            }
            // The live figures are the monitor's: another role's `status` line is not believed.
            ChildLine::Role(RoleLine::Status(text)) if self.members[i].role == Role::Monitor => {
                self.status = serde_json::from_str(&text).ok()
            }
            ChildLine::Role(RoleLine::Status(text)) => self.garbage(i, &format!("status {text}")),
            ChildLine::Role(RoleLine::Report(text)) => {
                let member = &mut self.members[i];
                match RoleReport::parse(member.role, &text) {
                    Ok(report) => member.report = Some(report),
                    Err(e) => {
                        let shown: String = text.chars().take(200).collect();
                        let why = format!("its report does not parse as a {} report ({e}): {shown:?}", member.role);
                        let label = member.label();
                        member.report_refused = Some(why.clone());
                        self.note(&format!("the {label} process: {why}"));
                    }
                }
            }
            ChildLine::Role(RoleLine::Ready(_)) => {}
            ChildLine::Garbage(text) => self.garbage(i, &text),
        }
    }

    /// A line that is not the role protocol, or not this role's: told once, never believed.
    fn garbage(&mut self, i: usize, text: &str) {
        let member = &mut self.members[i];
        if !member.garbage_told {
            member.garbage_told = true;
            let label = member.label();
            let shown: String = text.chars().take(60).collect();
            self.note(&format!("the {label} process printed a line that is not Kestrel's role protocol (ignored): {shown:?}"));
        }
    }

    /// Its `failed` line: kept as its last words, and put beside its death when it has already
    /// been judged (a failure is judged at its exit, which may come before its last line is read).
    fn failed(&mut self, i: usize, text: String) {
        let label = self.members[i].label();
        self.note(&format!("the {label} process failed: {text}"));
        let member = &mut self.members[i];
        let (role, generation) = (member.role.to_string(), member.generation);
        member.failure = Some(text.clone());
        if let Some(death) = self.deaths.iter_mut().rev().find(|d| d.role == role && d.generation == generation && d.failure.is_none()) {
            death.failure = Some(text);
        }
    }

    pub(super) fn closed(&mut self, i: usize) {
        if self.children[i].exit().is_some() {
            if self.members[i].exited_at.is_none() {
                // Its output closed before its exit was taken: the exit is handled first (a
                // process that ended before it was ready failed to start; it did not die).
                self.exited(i);
            } else {
                self.judge(i);
            }
        }
    }

    pub(super) fn exited(&mut self, i: usize) {
        if self.members[i].exited_at.is_some() {
            return;
        }
        self.members[i].exited_at = Some(Instant::now());
        self.release_clock(i);
        // A process it left behind in its group goes with it.
        self.children[i].kill_group();
        let status = self.children[i].exit().expect("an exited child has a status");
        if self.members[i].ready_by.is_some() && self.stop_sent && !self.flying() {
            // Killed by the supervisor itself, which is ending a start-up (a signal, or another
            // process's failure): not a failure of its own.
            self.members[i].ready_by = None;
            self.members[i].judged = true;
        } else if self.members[i].ready_by.is_some() {
            self.start_failed(i, format!("ended before it was ready ({status})"));
        } else if self.members[i].role == Role::Plant && !self.flying() && !self.stop_sent {
            // Ready, waiting for the rest of the start-up: its end is the start-up's failure.
            self.start_failed(i, format!("ended before the clock started ({status})"));
        } else if !status.success() || self.children[i].closed() {
            // A failure is a death at once; a clean exit is judged once its last line is in.
            self.judge(i);
        }
    }

    /// A process was stopped. The active controller is reported lost (with a standby, the plant
    /// fails over at once; without one, realtime holds and then applies the safe command, and
    /// lockstep waits for it). A planned stop is continued after its duration.
    pub(super) fn stopped(&mut self, i: usize) {
        let tick = self.ports.ticks.tick();
        let member = &mut self.members[i];
        let label = member.label();
        // The requested stop the supervisor sent, or the planned stop it carried out (the first
        // one due by now).
        let requested = member.requested_stop.take();
        let planned = requested.is_none().then(|| member.planned_stops.front().copied().filter(|(at, _)| *at <= tick + 1)).flatten();
        if planned.is_some() {
            member.planned_stops.pop_front();
        }
        if let Some(ns) = requested.or(planned.map(|(_, ns)| ns)) {
            member.resume_at = Some(Instant::now() + Duration::from_nanos(ns));
        }
        let (generation, role) = (member.generation, member.role);
        let how = match (requested, planned) {
            (Some(_), _) => "a requested fault",
            (None, Some(_)) => "a planned fault",
            (None, None) => "a signal from outside",
        };
        self.note(&format!("tick {tick}: the {label} process was stopped ({how})"));
        self.events.push(FlightEvent::new(
            tick,
            EventKind::Stopped,
            format!("the {role} process was stopped ({how})"),
            generation.unwrap_or(0),
        ));
        if let Some(generation) = generation.filter(|g| *g == self.active) {
            self.send(ControlRequest::lost(generation, Loss::Stopped));
        }
    }

    /// A stopped process was continued: the active controller is waited for again; a retired
    /// one has its grace from now.
    pub(super) fn continued(&mut self, i: usize) {
        let tick = self.ports.ticks.tick();
        let member = &mut self.members[i];
        member.resume_at = None;
        if member.retire_by.is_some() {
            member.retire_by = Some(Instant::now() + RETIRE_GRACE);
        }
        let (label, generation, role) = (member.label(), member.generation, member.role);
        self.note(&format!("tick {tick}: the {label} process was continued"));
        self.events.push(FlightEvent::new(
            tick,
            EventKind::Continued,
            format!("the {role} process was continued"),
            generation.unwrap_or(0),
        ));
        if let Some(generation) = generation {
            self.send(ControlRequest::new(RequestKind::ControllerBack, generation));
        }
    }

    /// A process has ended: without its report, or with a failure, it is a death.
    pub(super) fn judge(&mut self, i: usize) {
        let monitor_replaceable = self.flying() && !self.stop_sent && self.plant_ended.is_none();
        // A joining controller that held the clock holds it no longer.
        self.release_clock(i);
        let member = &mut self.members[i];
        if member.judged {
            return;
        }
        member.judged = true;
        let status = self.children[i].exit().expect("judged after its exit");
        if status.success() && member.report.is_some() {
            return;
        }
        // The tick first, then the plant told, then the cleaning: iceoryx2's dead-node cleanup
        // takes milliseconds, which the failover must not wait for.
        let tick = self.ports.ticks.tick();
        // A retired controller killed for not ending is not a loss: it had been replaced.
        let replaced = member.retire_by.is_some() && member.killed_because.is_some();
        // The plant handles a controller's death (failover to the standby, or hold and then the
        // safe command); the supervisor a monitor's (a new one, with a new log segment).
        let generation = member.generation;
        let role = member.role;
        let monitor_replaced = role == Role::Monitor && monitor_replaceable;
        let status = match member.killed_because.as_ref().or(member.report_refused.as_ref()) {
            Some(why) => format!("{status}: {why}"),
            None => status.to_string(),
        };
        let segment = member.segment;
        if !replaced {
            let handled = generation.is_some() || monitor_replaced;
            let failure = member.failure.clone();
            self.deaths.push(Death { role: role.to_string(), generation, tick, status: status.clone(), handled, failure });
            if let Some(generation) = generation {
                self.controller_lost(generation);
            }
        }
        // Its ports go from every channel: a writer that delivers to every reader (lockstep)
        // must not wait on the dead one's full buffer (the cleanup also ends a send that is
        // already waiting on it).
        self.ports.node.clean_dead_nodes();
        // A reader killed in its sleep would have every writer of its channels wake it.
        self.ports.node.release_doorbell_slots(self.children[i].pid());
        if monitor_replaced && !replaced {
            self.restart_monitor(&format!("segment {segment}: {status}"));
        }
    }
}
