//! What no event says: the deadlines of the event loop, and what is done when they pass
//! (readiness, planned stops, retirement, a frozen kill, output left open, the stop of the
//! flight, the roles left after the plant, the stall check, the live line).

use std::time::{Duration, Instant};

use runtime::clock::Mode;
use runtime::placement::Role;
use runtime::protocol::{ControlRequest, RequestKind};
use runtime::supervise::ChildProcess;

use super::members::RoleReport;
use super::{Supervisor, READY_TIMEOUT, RETIRE_GRACE, WATCHED_POLL};
use crate::flight::{EventKind, FlightEvent};

/// How long the other roles have to end after the plant has: the STOP passes down the chain in
/// milliseconds, and the monitor writes its files in well under this.
const END_GRACE: Duration = Duration::from_secs(10);

/// How often the live line is redrawn.
const LIVE_EVERY: Duration = Duration::from_millis(250);

/// How long a child's output may stay open after it ended (a process it left behind holds the
/// pipe) before the supervisor stops reading it.
const OUTPUT_AFTER_EXIT: Duration = Duration::from_secs(2);

/// Lockstep: how often the supervisor looks at the tick for a stall.
const HANG_CHECK: Duration = Duration::from_secs(1);

/// How often the supervisor reads the tick while a fault of its own is due.
const OWN_FAULT_POLL: Duration = Duration::from_millis(1);

impl Supervisor<'_> {
    /// What no event says: stop the clock on a signal or a lost process, end the roles the
    /// chain no longer reaches, kill a process that missed its readiness deadline, redraw the
    /// live line.
    pub(super) fn housekeeping(&mut self) -> anyhow::Result<()> {
        let now = Instant::now();
        // A set that waited for a controller to finish starting goes now.
        self.start_queued_set()?;
        if self.own_fault.is_some_and(|tick| self.flying() && self.ports.ticks.tick() >= tick) {
            // The planned fault of the supervisor itself: every child dies with it (its
            // parent-death signal), and the next flight cleans what the run left.
            // SAFETY: raising SIGKILL on this process, which is the point.
            unsafe { libc::raise(libc::SIGKILL) };
        }
        for i in 0..self.members.len() {
            if self.members[i].ready_by.is_some_and(|by| now >= by) {
                self.start_failed(i, format!("did not confirm it was ready within {} s", READY_TIMEOUT.as_secs()));
            }
            if self.members[i].resume_at.is_some_and(|at| now >= at) {
                self.members[i].resume_at = None;
                self.children[i].signal(libc::SIGCONT);
            }
            let retire_overdue = self.members[i].retire_by.is_some_and(|by| now >= by);
            if retire_overdue && self.alive(i) && !self.children[i].stopped() && self.members[i].killed_because.is_none() {
                let member = &mut self.members[i];
                let why = format!("retired, and still running {} s later", RETIRE_GRACE.as_secs());
                let (label, generation) = (member.label(), member.generation.unwrap_or(0));
                member.killed_because = Some(why.clone());
                self.children[i].kill();
                let tick = self.ports.ticks.tick();
                self.note(&format!("tick {tick}: the {label} process was {why}: killed"));
                self.events.push(FlightEvent::new(
                    tick,
                    EventKind::RetiredKilled,
                    format!("the {label} process was {why}: killed"),
                    generation,
                ));
            }
            if self.children[i].kill_overdue_at().is_some_and(|at| now >= at) {
                // Frozen (the cgroup freezer): it takes the SIGKILL only once thawed. Nobody
                // waits for it, nor for its report; its death is handled now.
                let pid = self.children[i].pid();
                self.children[i].abandon();
                let label = self.members[i].label();
                self.note(&format!(
                    "the {label} process (pid {pid}) did not end within {} s of SIGKILL (frozen?): no longer waited for; it ends when it is thawed",
                    runtime::supervise::KILLED_EXIT_WAIT.as_secs()
                ));
                self.exited(i);
            }
            // A process it left behind holds the pipe: its last lines have had their time.
            if self.members[i].exited_at.is_some_and(|at| now.duration_since(at) >= OUTPUT_AFTER_EXIT) && !self.children[i].closed() {
                self.children[i].close_output();
                self.judge(i);
            }
        }
        let plant = self.plant_index();
        let plant_flying = self.flying() && plant.is_some_and(|p| self.alive(p));
        let unhandled = self.deaths.iter().any(|d| !d.handled);
        let must_stop = self.interrupted || unhandled || self.start_failure.is_some();
        if must_stop && !self.stop_sent {
            if plant_flying {
                // The last reading, while every role still flies.
                self.read_resources(now, true);
            }
            self.stop_sent = true;
            self.launches.clear();
            let plant_flew = self.flying() && plant.is_some_and(|p| !self.alive(p));
            if plant_flying {
                // Stop the clock first; the plant's STOP then ends every other role.
                self.send(ControlRequest::new(RequestKind::Stop, 0));
            } else if plant_flew {
                // The plant flew and is gone: what follows it is `after_the_plant`'s (the
                // monitor told the flight ended, so that its log keeps every tick).
            } else {
                // Nothing is flying yet: nothing could tell the others to end.
                for child in &mut self.children {
                    child.kill();
                }
            }
        }
        if self.reading_resources() {
            // Lockstep flies its last second in milliseconds: by the time the supervisor sees
            // the tick there, the roles are ending. Its last periodic reading is its last.
            let end = self.plan.mode == Mode::Realtime && self.ports.ticks.tick() >= self.end_reading_tick;
            if end || self.resources.next_at().is_some_and(|at| now >= at) {
                self.read_resources(now, end);
            }
        }
        if self.plan.mode == Mode::Lockstep && plant_flying && now >= self.next_hang_check {
            self.next_hang_check = now + HANG_CHECK;
            self.look_for_a_stall(now);
        }
        // A plant gone before the clock started is the start-up's failure: everything was
        // killed with it above, and there is no flight to end.
        if let Some(p) = plant.filter(|p| self.flying() && !self.alive(*p)) {
            self.after_the_plant(p, now);
            if !self.end_told {
                // A monitor that missed the plant's STOP (dropped, or started after it) ends on
                // this, at the plant's last tick.
                self.end_told = true;
                let ticks = self.members[p].report.as_ref().and_then(RoleReport::plant).map(|r| r.ticks);
                let tick = ticks.unwrap_or_else(|| self.ports.ticks.tick());
                self.send(ControlRequest { tick, ..ControlRequest::new(RequestKind::FlightEnded, 0) });
            }
        }
        if self.plan.live && now.duration_since(self.last_live) >= LIVE_EVERY {
            self.show_status();
            self.last_live = now;
        }
        Ok(())
    }

    /// The plant is gone. With its STOP, every role ends as it passes down the chain; a role
    /// the chain no longer reaches is killed: a controller at once if the observer, which passes
    /// the STOP on to it, failed; any role once the rest have had their time. Without its STOP
    /// (the plant died), nobody will ever be told to end: all are killed.
    fn after_the_plant(&mut self, plant: usize, now: Instant) {
        self.stop_sent = true;
        let ended = *self.plant_ended.get_or_insert(now);
        let plant_reported = self.members[plant].report.is_some();
        let observer_failed =
            self.members.iter().zip(&self.children).any(|(m, c)| m.role == Role::Observer && c.exit().is_some_and(|s| !s.success()));
        for i in 0..self.members.len() {
            // Killed already and not yet reaped: said once.
            if !self.alive(i) || self.members[i].killed_after_the_plant {
                continue;
            }
            let member = &self.members[i];
            // A plant that died without its report sent no STOP: nobody tells the observer or a
            // controller to end. The monitor is told by the supervisor (FlightEnded) and keeps
            // its grace, so that its log keeps every tick it has.
            let unreachable = now.duration_since(ended) >= END_GRACE
                || (observer_failed && member.generation.is_some())
                || (self.members[plant].judged && !plant_reported && member.role != Role::Monitor);
            if unreachable {
                note!(
                    "the {} process (pid {}) was still running {:.1} s after the plant ended, and nothing can tell it to stop: killed",
                    member.label(),
                    self.children[i].pid(),
                    now.duration_since(ended).as_secs_f64()
                );
                let member = &mut self.members[i];
                member.judged = true;
                member.killed_after_the_plant = true;
                self.children[i].kill();
            }
        }
    }

    /// The earliest moment something must happen without an event.
    pub(super) fn next_deadline(&self) -> Option<Instant> {
        let ready = self.members.iter().filter_map(|m| m.ready_by);
        let resume = self.members.iter().filter_map(|m| m.resume_at);
        let retire = self.members.iter().zip(&self.children).filter(|(_, c)| c.exit().is_none()).filter_map(|(m, _)| m.retire_by);
        let hang = (self.plan.mode == Mode::Lockstep && self.flying()).then_some(self.next_hang_check);
        let own = self.own_fault.is_some().then(|| Instant::now() + OWN_FAULT_POLL);
        let killed = self.children.iter().filter_map(ChildProcess::kill_overdue_at);
        let grace = self.plant_ended.map(|at| at + END_GRACE);
        let output = self
            .members
            .iter()
            .zip(&self.children)
            .filter(|(_, child)| !child.closed())
            .filter_map(|(m, _)| m.exited_at.map(|at| at + OUTPUT_AFTER_EXIT));
        let live = self.plan.live.then(|| self.last_live + LIVE_EVERY);
        let resources = self.resource_deadline();
        let channels = self.children.iter().any(|c| c.exit().is_none()).then(|| Instant::now() + WATCHED_POLL);
        ready
            .chain(channels)
            .chain(grace)
            .chain(output)
            .chain(live)
            .chain(resume)
            .chain(retire)
            .chain(hang)
            .chain(own)
            .chain(killed)
            .chain(resources)
            .min()
    }

    fn show_status(&self) {
        if let Some(s) = &self.status {
            note_text!(
                "\rtick {:>7}  misses {} (platform {}, host {}, runtime {})  end-to-end p99 {:>7.1} µs  position error {:.4} m   ",
                s.tick,
                s.misses,
                s.platform_misses,
                s.host_misses,
                s.runtime_misses,
                s.end_to_end_p99_ns as f64 / 1000.0,
                s.position_error
            );
        }
    }
}
