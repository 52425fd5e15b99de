//! The monitor's arguments (its log segment, the planned faults, its host-noise probe's
//! placement), and a new monitor when the last one was lost.

use runtime::placement::Role;

use super::Supervisor;
use crate::flight::{EventKind, FlightEvent};

/// Monitors started in one flight, at most: the first and its replacements.
const MAX_MONITORS: u32 = 4;

impl Supervisor<'_> {
    /// The next monitor's own arguments: its segment and the generation active now.
    pub(super) fn monitor_args(&mut self) -> Vec<String> {
        self.monitors_started += 1;
        let mut args = vec!["--segment".into(), self.monitors_started.to_string(), "--active-generation".into(), self.active.to_string()];
        for planned in &self.plan.faults {
            args.extend(["--planned-fault".to_string(), format!("{}={}", planned.role.name(), planned.fault)]);
        }
        if let Some(address) = self.plan.live_view {
            args.extend(["--live".to_string(), address.to_string()]);
            if self.plan.live_control {
                args.extend(["--live-control".to_string(), "on".to_string()]);
            }
        }
        if let Some(probe) = self.noise_probe_placement() {
            args.extend(["--noise-probe".to_string(), probe.to_arg()]);
        }
        if let Some(plant) = &self.plan.plant {
            args.extend(["--plant-program".to_string(), plant.describe()]);
        }
        args
    }

    /// Where the monitor's host-noise probe runs (docs/architecture.md §5): the plant's core,
    /// one priority above the highest SCHED_FIFO priority of the pipeline's roles there, so
    /// that nothing of the pipeline delays it; None when the plant is not pinned under
    /// SCHED_FIFO.
    fn noise_probe_placement(&self) -> Option<runtime::placement::RolePlacement> {
        use runtime::placement::Priority;
        let placement = &self.plan.placement;
        let plant = placement.get(Role::Plant);
        let core = plant.core?;
        if plant.priority == Priority::Normal {
            return None;
        }
        let highest = [Role::Plant, Role::Observer, Role::Controller]
            .iter()
            .map(|&role| placement.get(role))
            .filter(|p| p.core == Some(core))
            .map(|p| p.priority)
            .max_by_key(|p| match p {
                Priority::Fifo(n) => *n,
                Priority::Normal => 0,
            })?;
        let priority = runtime::host_noise::NoiseProbe::priority_above(highest)?;
        Some(runtime::placement::RolePlacement { core: Some(core), priority, lock_memory: false })
    }

    /// Start a new monitor after the last one was lost: it writes the next log segment.
    pub(super) fn restart_monitor(&mut self, why: &str) {
        let tick = self.ports.ticks.tick();
        if self.monitors_started >= MAX_MONITORS {
            self.note(&format!("tick {tick}: the monitor was lost ({why}); {MAX_MONITORS} monitors were started already: the flight goes on without records"));
            return;
        }
        let extra = self.monitor_args();
        let segment = self.monitors_started;
        let log = graph::monitor::segment_files(segment)[1].clone();
        let message = format!("the monitor was lost ({why}); a new monitor writes {log} from the first tick it sees");
        self.note(&format!("tick {tick}: {message}"));
        self.events.push(FlightEvent::new(tick, EventKind::MonitorRestarted, message, 0));
        if let Err(error) = self.start_role(Role::Monitor, &extra) {
            self.note(&format!("tick {tick}: the replacement monitor did not start: {error:#}"));
            self.events.push(FlightEvent::new(tick, EventKind::RestartFailed, format!("{error:#}"), 0));
        }
    }
}
