//! The readings of every process's memory and descriptors: when they are due, the end reading's
//! tick, and taking one.

use std::time::{Duration, Instant};

use runtime::clock::Mode;
use runtime::placement::Role;

use super::Supervisor;
use crate::flight::resources::{Subject, END_SAMPLE_BEFORE};
use crate::flight::FlightPlan;

/// Realtime: the soonest the supervisor wakes for the end reading of memory and descriptors,
/// however close the tick it waits for (no busy wait in the last ticks, nor during a pause).
const END_READING_POLL: Duration = Duration::from_millis(5);

/// The plant's tick of the end reading: [`END_SAMPLE_BEFORE`] before the planned end, or, in a
/// flight shorter than four of those, three quarters of the way.
pub(super) fn end_reading_tick(plan: &FlightPlan) -> u64 {
    let dt = plan.config.plant.dt;
    let planned = plan.config.scenario().ticks(dt);
    planned - ((END_SAMPLE_BEFORE.as_secs_f64() / dt).round() as u64).min(planned / 4)
}

impl Supervisor<'_> {
    /// Whether memory and descriptors are still read: the plant flies, nothing has stopped it,
    /// and the end reading is not taken.
    pub(super) fn reading_resources(&self) -> bool {
        !self.stop_sent && !self.resources.ended() && self.flying() && self.plant_index().is_some_and(|p| self.alive(p))
    }

    /// When the next reading of memory and descriptors is due: the periodic one, or, in
    /// realtime, the end reading when the plant's tick gets there (re-estimated at every wake:
    /// a pause moves it on).
    pub(super) fn resource_deadline(&self) -> Option<Instant> {
        if !self.reading_resources() {
            return None;
        }
        let end = (self.plan.mode == Mode::Realtime).then(|| {
            let left = self.end_reading_tick.saturating_sub(self.ports.ticks.tick());
            Instant::now() + Duration::from_secs_f64(left as f64 * self.plan.config.plant.dt).max(END_READING_POLL)
        });
        self.resources.next_at().into_iter().chain(end).min()
    }

    /// Read the memory and descriptors of every process alive and of the supervisor itself;
    /// `end`: the last reading.
    pub(super) fn read_resources(&mut self, now: Instant, end: bool) {
        let mut subjects: Vec<Subject> = self
            .members
            .iter()
            .zip(&self.children)
            .filter(|(_, child)| child.exit().is_none())
            .map(|(m, child)| Subject {
                process: match (m.role, m.generation, m.duty) {
                    (Role::Controller, Some(generation), Some(duty)) => format!("controller {generation} ({})", duty.name()),
                    (Role::Monitor, _, _) if m.segment > 1 => format!("monitor {}", m.segment),
                    (role, _, _) => role.name().to_string(),
                },
                role: m.role.name(),
                generation: m.generation,
                pid: child.pid(),
            })
            .collect();
        subjects.push(Subject { process: "supervisor".into(), role: "supervisor", generation: None, pid: std::process::id() });
        if let Some(error) = self.resources.take(now, self.ports.ticks.tick(), &subjects, end, self.run_dir) {
            self.note(&format!("the readings of memory and descriptors go into the report only: {error}"));
        }
    }
}
