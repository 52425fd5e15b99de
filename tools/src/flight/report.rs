//! `report.json`: what a flight's supervisor knows at its end, as one typed structure that
//! `kestrel fly` writes and `kestrel report`, `kestrel bench` and the tests read back with the
//! same type.

use std::collections::BTreeMap;

use graph::monitor::MonitorReport;
use graph::roles::{ObserverReport, PlantReport};
use runtime::pipeline::{ControllerReport, Mode};
use runtime::placement::{Environment, Granted};
use serde::{Deserialize, Serialize};

use super::resources::ProcessResources;
use super::PlannedFault;

/// A flight's report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightReport {
    /// The run's id (seconds since the epoch and the supervisor's pid).
    pub run_id: String,
    /// The scenario flown.
    pub scenario: String,
    /// The first controller: a law's name, or `exec PATH ARGS`.
    pub controller: String,
    /// W20, m/s.
    pub wind: f64,
    /// The run's seed.
    pub seed: u64,
    /// The flight's planned length, s (for `land`, its limit: it stops two seconds after
    /// touchdown).
    pub duration: f64,
    /// The plant's step, s, to tell the length flown from the ticks (absent from reports
    /// written before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dt: Option<f64>,
    /// How the plant kept time.
    pub mode: Mode,
    /// The supervisor's process id.
    pub supervisor_pid: u32,
    /// A signal (Ctrl-C, SIGTERM) stopped the flight.
    pub interrupted: bool,
    /// Processes that ended without their report, or with a failure.
    pub deaths: Vec<Death>,
    /// Of them, those the plant could not carry on without.
    pub unhandled_deaths: u64,
    /// The plant's report, if it gave one.
    pub plant: Option<PlantReport>,
    /// The observer's report, if it gave one.
    pub observer: Option<ObserverReport>,
    /// The first controller's report, if it gave one.
    pub controller_process: Option<ControllerReport>,
    /// Every controller process of the flight, in generation order.
    pub controllers: Vec<ControllerRecord>,
    /// The generation the plant applied at the end.
    pub active_generation: u64,
    /// Swaps, rollbacks, failovers, the safe command, standbys, refusals, in order.
    pub events: Vec<FlightEvent>,
    /// The monitor's report, if it gave one.
    pub monitor: Option<MonitorReport>,
    /// What each role was granted, as it read it back: plant, observer, the first controller,
    /// monitor, supervisor.
    pub placement: BTreeMap<String, Granted>,
    /// What the run left in `/dev/shm` (empty after a clean end).
    pub namespace_leftovers: Vec<String>,
    /// The platform the flight ran on.
    pub environment: Environment,
    /// The faults planned with `--fault` (what became of each is in `deaths` and `events`).
    pub faults: Vec<PlannedFault>,
    /// The monitor's log segments: one, unless the monitor was lost and restarted.
    pub monitor_segments: Vec<MonitorSegment>,
    /// Every process's resident memory and open descriptors over the flight, as the supervisor
    /// read them (`flight::resources`): plant, observer, the controllers, the monitors and
    /// the supervisor itself (empty in reports written before they were read).
    #[serde(default)]
    pub resources: Vec<ProcessResources>,
    /// How the flight started: when each process of the start-up was started and said it was
    /// ready, and when the clock started (absent from reports written before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_up: Option<StartUp>,
    /// How the flight ended, which its exit status says.
    pub outcome: Outcome,
}

/// The start-up (docs/architecture.md §8): every process is started at once, the plant first,
/// and the plant starts the clock once they are all ready. Times are wall-clock ms after the
/// supervisor started the first process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartUp {
    /// Every process was ready: the supervisor told the plant to start the clock (its warm-up
    /// follows), ms.
    pub clock_started_ms: Option<f64>,
    /// The processes of the start-up, in the order they were started.
    pub processes: Vec<StartedProcess>,
}

/// One process of the start-up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartedProcess {
    /// Its label: `monitor`, `controller (generation 1, active)`, ...
    pub process: String,
    /// When it was started (spawned), ms.
    pub started_ms: f64,
    /// When it said it was ready, ms; None if it never did.
    pub ready_ms: Option<f64>,
}

/// How a flight ended (docs/architecture.md, "Exit status").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Flown to its end, every record whole.
    Completed,
    /// The state left its bounds: the flight stopped at the divergence.
    Diverged,
    /// A process the flight could not do without was lost (the plant, the observer), or no
    /// controller was left and the vehicle ended on the safe command.
    LostProcess,
    /// Flown to its end, but a record is incomplete or could not be written (the monitor was
    /// lost, or its disk was full).
    RecordsIncomplete,
    /// A signal (Ctrl-C, SIGTERM) or a stop request (`kestrel stop`) stopped it before its end.
    Interrupted,
}

impl Outcome {
    /// The exit status of a flight that ended so (README, "Exit status").
    pub fn exit_status(self) -> crate::exit::Exit {
        use crate::exit::Exit;
        match self {
            Outcome::Completed => Exit::Completed,
            Outcome::Diverged => Exit::Diverged,
            Outcome::LostProcess => Exit::LostProcess,
            Outcome::RecordsIncomplete => Exit::RecordsNotWritten,
            Outcome::Interrupted => Exit::Interrupted,
        }
    }
}

impl Outcome {
    /// The outcome in words.
    pub fn describe(self) -> &'static str {
        match self {
            Outcome::Completed => "completed",
            Outcome::Diverged => "diverged",
            Outcome::LostProcess => "lost a process it could not do without",
            Outcome::RecordsIncomplete => "completed, but a record is incomplete",
            Outcome::Interrupted => "interrupted",
        }
    }
}

/// One segment of the monitor's records: the first covers the flight from tick 0; a restarted
/// monitor writes the next, from the first tick it sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MonitorSegment {
    /// Its flight log, relative to the run directory.
    pub flight_log: String,
    /// The plant's tick when it started (0 for the first).
    pub started_at_tick: u64,
    /// How it ended: its report, or how it was lost.
    pub ended: String,
    /// Its report, if it gave one.
    pub report: Option<MonitorReport>,
}

/// A process that ended without its report, or with a failure.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Death {
    /// Its role.
    pub role: String,
    /// A controller's generation.
    pub generation: Option<u64>,
    /// The plant's tick when the supervisor saw it end.
    pub tick: u64,
    /// Its exit status, as the operating system gives it.
    pub status: String,
    /// The plant carries on without it (a controller: failover, or hold and the safe command).
    pub handled: bool,
    /// Its own last words: the `failed` line it printed before it ended (a step that raised:
    /// the last lines of a Python traceback).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}

/// What a controller process was started as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Duty {
    /// The first controller, applied from tick 0.
    Active,
    /// A new controller, shadowing until its switch.
    Shadow,
    /// A permanent shadow that takes over when the active one fails.
    Standby,
}

impl Duty {
    /// "active", "shadow" or "standby".
    pub fn name(self) -> &'static str {
        match self {
            Duty::Active => "active",
            Duty::Shadow => "shadow",
            Duty::Standby => "standby",
        }
    }
}

/// One controller process of the flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerRecord {
    /// Its generation.
    pub generation: u64,
    /// What it was started as.
    pub started_as: Duty,
    /// A law's name, or `exec PATH ARGS`.
    pub program: String,
    /// The host it ran on when that was another host's, over the link (its program here is the
    /// stand-in, `kestrel link serve`, and its pid the stand-in's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remote_host: Option<String>,
    /// Its process id.
    pub pid: u32,
    /// Its exit status.
    pub exit: Option<String>,
    /// The supervisor killed it after the plant ended, because nothing could tell it to stop.
    pub killed_after_the_plant_ended: bool,
    /// Lines it printed that were not of the role protocol.
    pub garbage_lines: u64,
    /// Its report, if it gave one.
    pub report: Option<ControllerReport>,
}

/// What an event was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A switch changed the active generation.
    Swap,
    /// A switch was decided against.
    Rollback,
    /// The standby took over.
    Failover,
    /// No controller answered: the safe command.
    SafeCommand,
    /// A standby was set.
    Standby,
    /// The plant refused a request.
    Refused,
    /// A replacement standby did not start.
    RestartFailed,
    /// A process was stopped (SIGSTOP, a debugger).
    Stopped,
    /// A stopped process was continued.
    Continued,
    /// A process was judged hung and killed.
    Hung,
    /// A retired controller did not end in time and was killed.
    RetiredKilled,
    /// The monitor was lost and a new one started, writing a new log segment.
    MonitorRestarted,
    /// Parameters changed in flight (`kestrel set`), from this tick.
    ParametersSet,
    /// A stop was requested (`kestrel stop`, the live view's `stop`): the clock stopped.
    StopRequested,
    /// A fault was requested of the running flight (`kestrel fault`, the live view's `fault`)
    /// and the supervisor carried it out.
    FaultRequested,
}

impl EventKind {
    /// Whether the event changes what flies (its report shows the second before and after).
    pub fn changes_what_flies(self) -> bool {
        matches!(self, EventKind::Swap | EventKind::Rollback | EventKind::Failover | EventKind::SafeCommand | EventKind::ParametersSet)
    }
}

/// A swap, rollback, failover, safe command, standby or refusal, as the plant acknowledged it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightEvent {
    /// The tick it is about.
    pub tick: u64,
    /// What it was.
    pub kind: EventKind,
    /// It, in words.
    pub event: String,
    /// The generation it is about.
    pub generation: u64,
    /// The generation active before it (a switch or a failover).
    pub previous_generation: Option<u64>,
    /// A switch decision: the largest thrust difference over the shadow window, N.
    pub max_command_difference: Option<f64>,
    /// A switch decision: consecutive on-time shadow commands before the switch tick.
    pub consecutive_shadow_commands: Option<u64>,
    /// A failover or the safe command: the misses that led to it.
    pub consecutive_misses: Option<u64>,
    /// Position error RMS over the second before the event, m.
    pub position_error_rms_before: Option<f64>,
    /// Position error RMS over the second from the event, m.
    pub position_error_rms_after: Option<f64>,
    /// The misses within 100 ticks of it.
    pub misses_within_100_ticks: Option<Vec<u64>>,
}

impl FlightEvent {
    /// An event with nothing but its tick, kind, words and generation.
    pub fn new(tick: u64, kind: EventKind, event: impl Into<String>, generation: u64) -> Self {
        Self {
            tick,
            kind,
            event: event.into(),
            generation,
            previous_generation: None,
            max_command_difference: None,
            consecutive_shadow_commands: None,
            consecutive_misses: None,
            position_error_rms_before: None,
            position_error_rms_after: None,
            misses_within_100_ticks: None,
        }
    }
}

impl FlightReport {
    /// What a run's flight log alone says of its flight, for a run without `report.json`: its
    /// run id, mode, scenario, seed, length and controllers, and nothing the supervisor and the
    /// roles would have reported (no role report, no deaths known, the platform unknown). Its
    /// outcome is "records incomplete": the report is missing.
    pub fn of_log(info: &graph::flight_log::FlightInfo, log: &graph::flight_log::FlightRecord) -> anyhow::Result<Self> {
        let config = graph::Config::from_toml(&info.config, "the configuration in the flight log")?;
        let scenario = config.scenario();
        let mode = match info.mode.as_str() {
            "lockstep" => Mode::Lockstep,
            _ => Mode::Realtime,
        };
        let controllers: Vec<ControllerRecord> = graph::flight_log::ControllerInfo::all(log)
            .map_err(|e| anyhow::anyhow!(e))?
            .into_iter()
            .map(|c| ControllerRecord {
                generation: c.generation,
                started_as: if c.generation == runtime::pipeline::FIRST_GENERATION { Duty::Active } else { Duty::Shadow },
                program: c.program,
                remote_host: None,
                pid: 0,
                exit: None,
                killed_after_the_plant_ended: false,
                garbage_lines: 0,
                report: None,
            })
            .collect();
        Ok(FlightReport {
            run_id: info.run_id.clone(),
            scenario: config.scenario.name.clone(),
            controller: controllers.first().map_or_else(|| "unknown".to_string(), |c| c.program.clone()),
            wind: scenario.wind_speed,
            seed: info.seed,
            duration: scenario.duration,
            dt: Some(config.plant.dt),
            mode,
            supervisor_pid: 0,
            interrupted: false,
            deaths: Vec::new(),
            unhandled_deaths: 0,
            plant: None,
            observer: None,
            controller_process: None,
            controllers,
            active_generation: runtime::pipeline::FIRST_GENERATION,
            events: Vec::new(),
            monitor: None,
            placement: BTreeMap::new(),
            namespace_leftovers: Vec::new(),
            environment: Environment::unknown(),
            faults: Vec::new(),
            monitor_segments: Vec::new(),
            resources: Vec::new(),
            start_up: None,
            outcome: Outcome::RecordsIncomplete,
        })
    }

    /// How the flight went, in words, for the top of every report: the outcome, and beside a
    /// flight that completed, how often and how long the plant held a command (a miss) or flew
    /// on the safe command, so that a flight that leaned on them never reads as clean. The
    /// second is whether it is clean: completed, nothing held, no safe command.
    pub fn verdict(&self) -> (String, bool) {
        let mut verdict = self.outcome.describe().to_string();
        let plant = self.plant.as_ref();
        let held = plant.map_or(0, |p| p.held_ticks);
        let safe = plant.map_or(0, |p| p.safe_command_ticks);
        let safe_episodes = self.events.iter().filter(|e| e.kind == EventKind::SafeCommand).count();
        // A miss episode: consecutive missed ticks (the monitor's miss ticks, in order).
        let miss_episodes = self.monitor.as_ref().map(|m| {
            let ticks = &m.miss_ticks;
            ticks.iter().enumerate().filter(|(i, tick)| *i == 0 || **tick > ticks[i - 1] + 1).count()
        });
        let mut episodes = Vec::new();
        if safe > 0 || safe_episodes > 0 {
            episodes.push(format!(
                "{safe_episodes} episode{} on the safe command ({safe} tick{})",
                if safe_episodes == 1 { "" } else { "s" },
                if safe == 1 { "" } else { "s" }
            ));
        }
        if held > 0 {
            let episodes_text =
                miss_episodes.map_or(String::new(), |n| format!("; the misses in {n} episode{}", if n == 1 { "" } else { "s" }));
            episodes
                .push(format!("{held} held tick{} (the last command held after a miss{episodes_text})", if held == 1 { "" } else { "s" }));
        }
        if !episodes.is_empty() {
            verdict += &format!(", with {}", episodes.join(" and "));
        }
        (verdict, self.outcome == Outcome::Completed && episodes.is_empty())
    }

    /// Read a run directory's `report.json`.
    pub fn read(path: &std::path::Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{} is not a Kestrel flight report", path.display()))
    }

    /// The flight's ticks (the plant's count; 0 if the plant gave no report).
    pub fn ticks(&self) -> u64 {
        self.plant.as_ref().map_or(0, |p| p.ticks)
    }
}
