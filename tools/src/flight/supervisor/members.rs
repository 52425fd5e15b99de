//! The supervisor's view of the flight's processes: a [`Member`] for each one started, what
//! to do once it is ready ([`OnReady`]), a process still to start ([`Launch`]), and a role's
//! final report parsed into its role's type ([`RoleReport`]).

use std::collections::VecDeque;
use std::time::Instant;

use graph::monitor::MonitorReport;
use graph::roles::{ObserverReport, PlantReport};
use runtime::fault::{Fault, FaultAction};
use runtime::pipeline::{BoardReader, ControllerReport};
use runtime::placement::{Granted, Role};

use super::READY_TIMEOUT;
use crate::flight::{Duty, Program};

/// What to do once a started process confirms it is ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum OnReady {
    /// Part of the start-up: start the next in line.
    StartNext,
    /// A requested swap's shadow: ask the plant to switch as soon as it is ready.
    RequestSwap { request_id: u64 },
    /// A replacement standby (of the active generation `replacing`, if it died without a
    /// standby): tell the plant.
    SetStandby { replacing: Option<u64> },
    /// A replacement monitor: nothing to do but note it.
    Nothing,
}

/// A process to start.
#[derive(Debug, Clone)]
pub(super) enum Launch {
    /// Monitor, observer or plant, with the role's own arguments.
    Role(Role, Vec<String>),
    /// A controller of a generation.
    Controller { generation: u64, program: Program, duty: Duty },
}

/// A role's final report (`report {json}`, docs/architecture.md §2), parsed once, as its line
/// arrives, into its role's type.
#[derive(Debug, Clone)]
pub(super) enum RoleReport {
    Plant(Box<PlantReport>),
    Observer(Box<ObserverReport>),
    Controller(Box<ControllerReport>),
    Monitor(Box<MonitorReport>),
}

impl RoleReport {
    pub(super) fn parse(role: Role, text: &str) -> Result<Self, serde_json::Error> {
        Ok(match role {
            Role::Plant => Self::Plant(serde_json::from_str(text)?),
            Role::Observer => Self::Observer(serde_json::from_str(text)?),
            Role::Controller => Self::Controller(serde_json::from_str(text)?),
            Role::Monitor => Self::Monitor(serde_json::from_str(text)?),
            Role::Supervisor => return Err(serde::de::Error::custom("the supervisor's own role gives no report")),
        })
    }

    pub(super) fn plant(&self) -> Option<&PlantReport> {
        match self {
            Self::Plant(report) => Some(report),
            _ => None,
        }
    }

    pub(super) fn into_plant(self) -> Option<PlantReport> {
        self.plant().cloned()
    }

    pub(super) fn into_observer(self) -> Option<ObserverReport> {
        match self {
            Self::Observer(report) => Some(*report),
            _ => None,
        }
    }

    pub(super) fn into_controller(self) -> Option<ControllerReport> {
        match self {
            Self::Controller(report) => Some(*report),
            _ => None,
        }
    }

    pub(super) fn into_monitor(self) -> Option<MonitorReport> {
        match self {
            Self::Monitor(report) => Some(*report),
            _ => None,
        }
    }
}

/// A process of the flight, as the supervisor sees it (its
/// [`ChildProcess`](runtime::supervise::ChildProcess) is at the same
/// index of `children`).
#[derive(Debug)]
pub(super) struct Member {
    pub(super) role: Role,
    pub(super) generation: Option<u64>,
    pub(super) duty: Option<Duty>,
    pub(super) program: Option<Program>,
    /// Until when it may take to confirm it is ready; None once it has, or has failed to.
    pub(super) ready_by: Option<Instant>,
    pub(super) on_ready: OnReady,
    pub(super) granted: Option<Granted>,
    pub(super) report: Option<RoleReport>,
    /// Why the report line it printed was refused (it did not parse as its role's report).
    pub(super) report_refused: Option<String>,
    /// What its `failed` line said (why it ended before its flight did).
    pub(super) failure: Option<String>,
    pub(super) exited_at: Option<Instant>,
    pub(super) judged: bool,
    pub(super) killed_after_the_plant: bool,
    pub(super) garbage_told: bool,
    /// The stop faults planned for it, (tick, how long in ns), in tick order: when it stops,
    /// the first is the one it carried out, and it is continued after its duration.
    pub(super) planned_stops: VecDeque<(u64, u64)>,
    /// A stop asked of the flight (`kestrel fault stop:...`), sent and not yet seen: for how
    /// long, ns.
    pub(super) requested_stop: Option<u64>,
    /// When to continue it (a planned stop).
    pub(super) resume_at: Option<Instant>,
    /// A retired controller: until when it may take to end.
    pub(super) retire_by: Option<Instant>,
    /// Killed by the supervisor: why (hung, or retired and not ending).
    pub(super) killed_because: Option<String>,
    /// The observer's or a controller's progress board: the ticks it has answered.
    pub(super) board: Option<BoardReader>,
    /// A monitor's segment number (1 for the first).
    pub(super) segment: u32,
    /// Lockstep: a controller joining the running flight, for which the clock is held until it
    /// is ready (or has failed to be).
    pub(super) holds_clock: bool,
    /// The plant's tick when it was started.
    pub(super) started_at_tick: u64,
    /// When it was started, and when it said it was ready (the report's start-up).
    pub(super) spawned_at: Instant,
    pub(super) ready_at: Option<Instant>,
}

impl Member {
    pub(super) fn new(
        role: Role,
        generation: Option<u64>,
        duty: Option<Duty>,
        program: Option<Program>,
        on_ready: OnReady,
        faults: &[Fault],
    ) -> Self {
        let planned_stops = faults
            .iter()
            .filter_map(|f| match f.action {
                FaultAction::Stop { ns } => Some((f.tick, ns)),
                _ => None,
            })
            .collect();
        Self {
            role,
            generation,
            duty,
            program,
            ready_by: Some(Instant::now() + READY_TIMEOUT),
            on_ready,
            granted: None,
            report: None,
            report_refused: None,
            failure: None,
            exited_at: None,
            judged: false,
            killed_after_the_plant: false,
            garbage_told: false,
            planned_stops,
            requested_stop: None,
            resume_at: None,
            retire_by: None,
            killed_because: None,
            board: None,
            segment: 0,
            holds_clock: false,
            started_at_tick: 0,
            spawned_at: Instant::now(),
            ready_at: None,
        }
    }

    pub(super) fn label(&self) -> String {
        match (self.generation, self.duty) {
            (Some(generation), Some(duty)) => format!("{} (generation {generation}, {})", self.role, duty.name()),
            _ => self.role.to_string(),
        }
    }
}
