//! The end of the flight: the swap requests still open answered, and the [`FlightReport`]
//! assembled (the controllers' records, the monitor's log segments, the outcome).

use anyhow::{anyhow, Context};
use graph::roles::PlantReport;
use runtime::pipeline::FIRST_GENERATION;
use runtime::placement::{Environment, Role};
use runtime::protocol::{ReplyKind, SwapReply};
use runtime::wire::Header;

use super::members::RoleReport;
use super::Supervisor;
use crate::flight::{ControllerRecord, FlightReport, MonitorSegment, Outcome, Program};

impl Supervisor<'_> {
    /// The flight is over: answer the requests still open, and assemble the report.
    pub(super) fn finish(self) -> anyhow::Result<FlightReport> {
        self.answer_open_requests()?;
        self.write_tuned_config()?;
        if let Some(failure) = &self.start_failure {
            return Err(anyhow!("{failure}"));
        }
        if !self.flying() {
            return Err(anyhow!("the flight was interrupted by a signal before its plant started"));
        }
        let report_of = |role: Role| {
            self.members
                .iter()
                .find(|m| m.role == role && m.generation.is_none_or(|g| g == FIRST_GENERATION))
                .and_then(|m| m.report.clone())
        };
        let controllers = self.controller_records();
        let placement = self
            .members
            .iter()
            .filter(|m| m.generation.is_none_or(|g| g == FIRST_GENERATION))
            .filter_map(|m| Some((m.role.to_string(), m.granted.clone()?)))
            .collect();
        let monitor_segments = self.monitor_segments();
        let plant = report_of(Role::Plant).and_then(RoleReport::into_plant);
        let unhandled_deaths = self.deaths.iter().filter(|d| !d.handled).count() as u64;
        let outcome = self.outcome(plant.as_ref(), unhandled_deaths, &monitor_segments);
        let start_up = self.start_up();
        let scenario = self.plan.config.scenario();
        Ok(FlightReport {
            run_id: self.run_id.to_string(),
            scenario: self.plan.config.scenario.name.clone(),
            controller: self.plan.controller.describe(),
            wind: scenario.wind_speed,
            seed: self.plan.config.seed,
            duration: scenario.duration,
            dt: Some(self.plan.config.plant.dt),
            mode: self.plan.mode,
            supervisor_pid: std::process::id(),
            interrupted: self.interrupted,
            unhandled_deaths,
            deaths: self.deaths,
            plant,
            observer: report_of(Role::Observer).and_then(RoleReport::into_observer),
            controller_process: report_of(Role::Controller).and_then(RoleReport::into_controller),
            controllers,
            active_generation: self.active,
            events: self.events,
            monitor: report_of(Role::Monitor).and_then(RoleReport::into_monitor),
            placement,
            namespace_leftovers: Vec::new(),
            environment: Environment::capture(),
            faults: self.plan.faults.clone(),
            monitor_segments,
            resources: self.resources.into_processes(),
            start_up,
            outcome,
        })
    }

    /// Answer the swap requests still open: the one under way was not switched to, and the
    /// queued ones never had their turn.
    fn answer_open_requests(&self) -> anyhow::Result<()> {
        let tick = self.ports.ticks.tick();
        for (generation, &request_id) in &self.pending {
            let reply =
                SwapReply::new(request_id, ReplyKind::RolledBackNotReady, *generation, tick, 0.0, "the flight ended before the switch");
            self.ports.replies.send(Header::default(), reply)?;
        }
        for request in &self.queued_swaps {
            let reply = SwapReply::new(request.request_id, ReplyKind::FailedToStart, 0, tick, 0.0, "the flight ended before its turn");
            self.ports.replies.send(Header::default(), reply)?;
        }
        self.answer_open_sets()
    }

    /// A flight whose parameters were changed (`kestrel set`) leaves the configuration they
    /// make, `tuned.toml`: `kestrel fly --config RUN/tuned.toml` starts where this one ended.
    fn write_tuned_config(&self) -> anyhow::Result<()> {
        if self.tuned.is_empty() {
            return Ok(());
        }
        let mut config = self.plan.config.clone();
        config.controller = self.tuned_gains(&config.controller)?;
        let path = self.run_dir.join("tuned.toml");
        std::fs::write(&path, config.to_toml()).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }

    /// The record of every controller generation started in the flight.
    fn controller_records(&self) -> Vec<ControllerRecord> {
        self.members
            .iter()
            .zip(&self.children)
            .filter_map(|(m, child)| {
                Some(ControllerRecord {
                    generation: m.generation?,
                    started_as: m.duty?,
                    program: m.program.as_ref().map_or_else(String::new, Program::describe),
                    remote_host: self
                        .plan
                        .remote
                        .as_ref()
                        .filter(|r| m.program.as_ref() == Some(&r.stand_in(&self.plan.executable)))
                        .map(|_| m.granted.as_ref().map_or_else(|| "another host (it never joined)".to_string(), |g| g.host.clone())),
                    pid: child.pid(),
                    exit: child.exit().map(|s| s.to_string()),
                    killed_after_the_plant_ended: m.killed_after_the_plant,
                    garbage_lines: child.garbage(),
                    report: m.report.clone().and_then(RoleReport::into_controller),
                })
            })
            .collect()
    }

    /// The flight log's segments, one for each monitor started.
    fn monitor_segments(&self) -> Vec<MonitorSegment> {
        self.members
            .iter()
            .zip(&self.children)
            .filter(|(m, _)| m.role == Role::Monitor)
            .map(|(m, child)| MonitorSegment {
                flight_log: graph::monitor::segment_files(m.segment)[1].clone(),
                started_at_tick: m.started_at_tick,
                ended: match (&m.report, child.exit()) {
                    (Some(_), _) => "with its report".to_string(),
                    (None, Some(status)) => match &m.killed_because {
                        Some(why) => format!("lost ({status}: {why})"),
                        None => format!("lost ({status})"),
                    },
                    (None, None) => "still running".to_string(),
                },
                report: m.report.clone().and_then(RoleReport::into_monitor),
            })
            .collect()
    }

    /// Whether the controller active at the end is one that died (killed, crashed, or given up
    /// as hung): no controller was left to answer.
    fn active_controller_died(&self) -> bool {
        self.deaths.iter().any(|d| d.role == "controller" && d.generation == Some(self.active))
    }

    /// How the flight ended, from the plant's report, the deaths nobody handled and whether the
    /// records are whole.
    fn outcome(&self, plant: Option<&PlantReport>, unhandled_deaths: u64, monitor_segments: &[MonitorSegment]) -> Outcome {
        // Whole: one segment, written without error, holding every sample of the plant's own
        // topics (the plant publishes `sensors` and `truth` every tick; a monitor that fell more
        // than its buffers behind lost some, which its report counts).
        let records_whole = monitor_segments.len() == 1
            && monitor_segments[0]
                .report
                .as_ref()
                .is_some_and(|r| r.record_error.is_none() && r.dropped.sensors == 0 && r.dropped.truth == 0);
        match plant {
            _ if self.interrupted => Outcome::Interrupted,
            None => Outcome::LostProcess,
            Some(_) if unhandled_deaths > 0 => Outcome::LostProcess,
            // Left on the safe command with no controller (the active one died and nothing took
            // over), the vehicle comes down and may leave its bounds: the cause is the controller
            // lost, not the control law. A live controller that missed the last ticks (a host
            // stall at the end) lost nothing: the verdict names the safe-command episode.
            Some(p) if p.ended_on_safe_command && self.active_controller_died() => Outcome::LostProcess,
            Some(p) if p.divergence.is_some() => Outcome::Diverged,
            Some(_) if !records_whole => Outcome::RecordsIncomplete,
            Some(_) => Outcome::Completed,
        }
    }
}
