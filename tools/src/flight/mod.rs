//! A flight of the quadrotor process graph, as a library: [`Flight::prepare`] makes the run
//! directory for a [`FlightPlan`], [`Flight::fly`] supervises the processes from one event loop
//! (monitor, observer, controllers, then the plant, each confirming it is ready), cleans the
//! run's shared memory and writes `report.json` and `report.txt`, each atomically. `kestrel fly` is a thin
//! command line around it; `kestrel bench` and the tests call it directly and read the typed
//! [`FlightReport`].

mod report;
pub mod resources;
mod supervisor;
pub mod text;

use std::path::{Path, PathBuf};

use anyhow::Context;
use controller::LawKind;
use graph::Config;
use runtime::channel::{Namespace, RunFate};
use runtime::fault::Fault;
use runtime::pipeline::Mode;
use runtime::placement::{self, Environment, GraphPlacement, Role};
use runtime::runs::RunLock;
use serde::{Deserialize, Serialize};

pub use report::{ControllerRecord, Death, Duty, EventKind, FlightEvent, FlightReport, MonitorSegment, Outcome, StartUp, StartedProcess};

/// What a controller process runs: a law of `kestrel role controller`, or an executable of
/// one's own that speaks the runtime's protocol (`examples/external_pd`).
#[derive(Debug, Clone, PartialEq)]
pub enum Program {
    /// A built-in law.
    Law(LawKind),
    /// An executable and its arguments; the supervisor appends the protocol's flags.
    Exec(Vec<String>),
}

impl Program {
    /// The program in words: a law's name, or `exec PATH ARGS`.
    pub fn describe(&self) -> String {
        match self {
            Program::Law(law) => law.name().to_string(),
            Program::Exec(argv) => format!("exec {}", argv.join(" ")),
        }
    }
}

/// A swap known before the flight: from `tick` on, a new generation carrying `law`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScheduledSwap {
    /// The switch tick.
    pub tick: u64,
    /// The new controller's law.
    pub law: LawKind,
}

/// Whom a fault of `kestrel fly --fault` is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultRole {
    /// The plant process.
    Plant,
    /// The observer process.
    Observer,
    /// Whichever controller is active at the fault's tick.
    Controller,
    /// The standby controller started with `--standby`.
    Standby,
    /// The monitor process.
    Monitor,
    /// The supervisor itself (kill only).
    Supervisor,
}

impl FaultRole {
    /// Every role, in the order of the fault matrix.
    pub const ALL: [FaultRole; 6] =
        [FaultRole::Plant, FaultRole::Observer, FaultRole::Controller, FaultRole::Standby, FaultRole::Monitor, FaultRole::Supervisor];
    /// The roles in words, for messages.
    pub const ALLOWED: &'static str = "plant, observer, controller (the active one), standby, monitor, supervisor";

    /// The role's name.
    pub fn name(self) -> &'static str {
        match self {
            FaultRole::Plant => "plant",
            FaultRole::Observer => "observer",
            FaultRole::Controller => "controller",
            FaultRole::Standby => "standby",
            FaultRole::Monitor => "monitor",
            FaultRole::Supervisor => "supervisor",
        }
    }

    /// The role named `text`.
    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == text)
    }
}

/// A fault planned for a flight (`kestrel fly --fault`): what happens to whom, at which tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlannedFault {
    /// Whom it is for.
    pub role: FaultRole,
    /// What happens, at which tick.
    pub fault: Fault,
}

/// A fault asked of a running flight (`kestrel fault`, the live view's `fault` service): what
/// the supervisor does to whom, at once. Only what it can do from outside the process: SIGKILL,
/// or SIGSTOP continued after a duration. A stall inside a tick and non-finite commands are the
/// role's own doing at a tick it is told beforehand: those are planned (`kestrel fly --fault`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RequestedFault {
    /// Whom: any role but the supervisor.
    pub role: FaultRole,
    /// `Kill` or `Stop`.
    pub action: runtime::fault::FaultAction,
}

impl RequestedFault {
    /// What a requested fault may be, for messages.
    pub const ALLOWED: &'static str = "ACTION:ROLE[:DURATION] with ACTION kill or stop, ROLE one of plant, observer, controller (the active one), standby, monitor, and DURATION (stop only) as 50ms, 2s or 300us; stall and nan are planned with `kestrel fly --fault`";

    /// Read `ACTION:ROLE[:DURATION]`; what is wrong, naming the field, its value and what is
    /// allowed.
    pub fn parse(text: &str) -> Result<Self, String> {
        use runtime::fault::FaultAction;
        let bad = |why: String| format!("fault {text:?}: {why}; expected {}", Self::ALLOWED);
        let parts: Vec<&str> = text.split(':').collect();
        let (action, role, duration) = match parts[..] {
            [action, role] => (action, role, None),
            [action, role, duration] => (action, role, Some(duration)),
            _ => return Err(bad("not two fields or three".into())),
        };
        let role = FaultRole::parse(role).filter(|r| *r != FaultRole::Supervisor).ok_or_else(|| bad(format!("{role:?} is not a role")))?;
        let ns = duration
            .map(|d| crate::checks::parse_duration(d).ok_or_else(|| bad(format!("{d:?} is not a duration from 1us to 3600s"))))
            .transpose()?;
        let action = match (action, ns) {
            ("kill", None) => FaultAction::Kill,
            ("kill", Some(_)) => return Err(bad("kill takes no duration".into())),
            ("stop", Some(ns)) => FaultAction::Stop { ns },
            ("stop", None) => return Err(bad("stop needs a duration".into())),
            ("stall" | "nan", _) => return Err(bad(format!("{action} is the role's own doing at a planned tick"))),
            _ => return Err(bad(format!("{action:?} is not an action"))),
        };
        Ok(Self { role, action })
    }

    /// The fault in words: "kill the controller", "stop the observer for 30 ms".
    pub fn describe(&self) -> String {
        match self.action {
            runtime::fault::FaultAction::Stop { ns } => format!("stop the {} for {} ms", self.role.name(), ns as f64 * 1e-6),
            action => format!("{} the {}", action.name(), self.role.name()),
        }
    }
}

/// Everything a flight needs, checked before anything starts.
#[derive(Debug, Clone)]
pub struct FlightPlan {
    /// The resolved configuration (scenario, wind, duration and seed included).
    pub config: Config,
    /// How the plant keeps time.
    pub mode: Mode,
    /// The law the flight is named by: the first controller's, and the one a built-in
    /// controller's setup carries.
    pub law: LawKind,
    /// The first controller (generation 1).
    pub controller: Program,
    /// Swaps at fixed ticks, in tick order.
    pub swaps: Vec<ScheduledSwap>,
    /// A standby controller: a built-in law or an executable of one's own.
    pub standby: Option<Program>,
    /// A plant program of one's own (`--plant-exec`) in place of Kestrel's.
    pub plant: Option<Program>,
    /// Bring a replacement up as the new standby whenever the standby is used up or lost.
    pub restart: bool,
    /// Where each role runs and at what priority.
    pub placement: GraphPlacement,
    /// The directory the run directory goes into.
    pub run_root: PathBuf,
    /// The `kestrel` executable that runs the built-in roles.
    pub executable: PathBuf,
    /// Show the live line on stderr and tell of events there.
    pub live: bool,
    /// Serve the live view (the Foxglove WebSocket protocol) from the monitor at this address.
    pub live_view: Option<std::net::SocketAddr>,
    /// The live view's clients may set parameters and swap (`--live-control`).
    pub live_control: bool,
    /// Handle SIGINT and SIGTERM (stop the clock, end cleanly) while flying.
    pub handle_signals: bool,
    /// Faults to inject (`--fault`), in tick order.
    pub faults: Vec<PlannedFault>,
    /// Play a recording instead of simulating: the plant publishes its truth and sensors, the
    /// observer its estimates (`kestrel replay --open-loop --exec`).
    pub play: Option<graph::roles::Play>,
    /// Cooperative pauses at tick boundaries, each held until its [`PauseHandle`] resumes it
    /// (`kestrel bench`'s interleaved slices).
    pub pauses: Option<Pauses>,
    /// The role that runs on another host, if any (docs/architecture.md §13).
    pub remote: Option<RemoteRole>,
}

/// A role of the flight on another host (docs/architecture.md §13): the supervisor starts its
/// stand-in (`kestrel link serve`, the first controller's program) in its place, which waits for
/// `kestrel join` on the other host at most `join_timeout` before it is ready.
#[derive(Debug, Clone)]
pub struct RemoteRole {
    /// The role (`controller`, `standby` or `observer`).
    pub role: &'static str,
    /// Where this host listens for the other.
    pub endpoint: link::Endpoint,
    /// How long the other host may take to join.
    pub join_timeout: std::time::Duration,
}

impl RemoteRole {
    /// The stand-in's program: `executable link serve --listen ENDPOINT --role ROLE
    /// --join-timeout S` (the supervisor appends the protocol's flags).
    pub fn stand_in(&self, executable: &std::path::Path) -> Program {
        let [link, serve] = graph::replay::STAND_IN;
        Program::Exec(vec![
            executable.display().to_string(),
            link.into(),
            serve.into(),
            "--listen".into(),
            self.endpoint.to_string(),
            "--role".into(),
            self.role.into(),
            "--join-timeout".into(),
            self.join_timeout.as_secs().to_string(),
        ])
    }
}

/// The supervisor's end of cooperative pauses (docs/architecture.md §5, "the interleaved
/// bench"): the plant, started with `--pause-every`, pauses before tick 0 and every `every`
/// ticks after it and acknowledges each pause; the supervisor tells the [`PauseHandle`] the
/// tick, and on its word sends the plant `Resume`. A pause happens between two ticks, so no
/// tick is missed or late for it, and nothing else in the flight waits on it.
#[derive(Debug, Clone)]
pub struct Pauses {
    /// Ticks between pauses.
    pub every: u64,
    /// One end of a socket pair: the pause ticks go out on it, the resumes come in.
    link: std::sync::Arc<std::os::unix::net::UnixStream>,
}

/// Whoever holds this decides when a paused flight goes on: [`PauseHandle::paused`] waits for
/// the next pause, [`PauseHandle::resume`] ends it. Dropping it resumes any pause and lets the
/// flight run to its end without pausing for long.
#[derive(Debug)]
pub struct PauseHandle {
    stream: std::os::unix::net::UnixStream,
}

impl Pauses {
    /// Pauses every `every` ticks (> 0), and the handle that resumes them.
    pub fn new(every: u64) -> std::io::Result<(Pauses, PauseHandle)> {
        let (supervisor, handle) = std::os::unix::net::UnixStream::pair()?;
        // The supervisor's loop never blocks on it.
        supervisor.set_nonblocking(true)?;
        Ok((Pauses { every, link: std::sync::Arc::new(supervisor) }, PauseHandle { stream: handle }))
    }

    /// The supervisor's end.
    pub(crate) fn link(&self) -> &std::os::unix::net::UnixStream {
        &self.link
    }
}

impl PauseHandle {
    /// Wait at most `timeout` for the plant's next pause: Some(the tick it paused before), or
    /// None once the flight has ended (the supervisor's end is closed).
    pub fn paused(&mut self, timeout: std::time::Duration) -> anyhow::Result<Option<u64>> {
        use std::io::Read;
        self.stream.set_read_timeout(Some(timeout))?;
        let mut tick = [0u8; 8];
        match self.stream.read_exact(&mut tick) {
            Ok(()) => Ok(Some(u64::from_le_bytes(tick))),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Ok(None),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                anyhow::bail!("the flight did not pause within {:.0} s", timeout.as_secs_f64())
            }
            Err(e) => Err(anyhow::Error::new(e).context("cannot read the flight's pauses")),
        }
    }

    /// The paused flight goes on.
    pub fn resume(&mut self) -> anyhow::Result<()> {
        use std::io::Write;
        // The flight may have ended meanwhile (a stop): nothing to resume then.
        match self.stream.write_all(&[1]) {
            Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(anyhow::Error::new(e).context("cannot resume the flight")),
            _ => Ok(()),
        }
    }
}

impl FlightPlan {
    /// A plain flight of `controller` (carrying `law`'s setup): no swaps, standby, restarts,
    /// faults or playback, no live line, no signal handling, the built-in roles run by this
    /// executable. The benches and `kestrel replay --exec` start from it.
    pub fn plain(
        config: Config,
        mode: Mode,
        law: LawKind,
        controller: Program,
        placement: GraphPlacement,
        run_root: PathBuf,
    ) -> anyhow::Result<Self> {
        Ok(FlightPlan {
            config,
            mode,
            law,
            controller,
            swaps: Vec::new(),
            standby: None,
            plant: None,
            restart: false,
            placement,
            run_root,
            executable: std::env::current_exe().context("cannot find the kestrel executable")?,
            live: false,
            live_view: None,
            live_control: false,
            handle_signals: false,
            faults: Vec::new(),
            play: None,
            pauses: None,
            remote: None,
        })
    }
}

/// A prepared flight: its run id is taken (its lock held), its run directory exists and its
/// configuration is written.
#[derive(Debug)]
pub struct Flight {
    plan: FlightPlan,
    run_id: String,
    run_dir: PathBuf,
    lock: RunLock,
}

/// Take a fresh run id ([`runtime::runs::new_run_id`]: nobody can guess it) and its lock: the
/// supervisor holds it for its life, and a run whose lock is free is a dead one's.
fn take_run_id() -> anyhow::Result<RunLock> {
    loop {
        match Namespace::take_run(&runtime::runs::new_run_id()) {
            Ok(lock) => return Ok(lock),
            // Drawn twice (one chance in 2^32 within a second): draw again.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(anyhow::Error::new(e).context("cannot take a run id")),
        }
    }
}

/// Write `bytes` to `path` atomically: into a temporary file in the same directory, flushed,
/// then renamed over `path`, so that a reader sees the old file or the new, never a part.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    use std::io::Write;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temporary = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let written = (|| {
        let mut file = std::fs::File::create(&temporary)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&temporary, path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    written.with_context(|| format!("cannot write {}", path.display()))
}

/// Remove what runs whose supervisor died left in shared memory, and tell of it on stderr. A
/// live run is never touched.
pub fn reclaim_dead_runs() {
    for report in Namespace::reclaim_dead_runs(false) {
        if let RunFate::Reclaimed(left) = &report.fate {
            note!(
                "removed what run {} left when its supervisor died: {} files ({:.1} MB) in /dev/shm, {} under {}",
                report.run_id,
                left.shm_files,
                left.shm_bytes as f64 / 1e6,
                left.root_files,
                left.root.display()
            );
        }
    }
}

impl Flight {
    /// Take a run id, make the run directory (mode 0750) and write the resolved configuration
    /// into it.
    pub fn prepare(plan: FlightPlan) -> anyhow::Result<Self> {
        use std::os::unix::fs::PermissionsExt;
        let lock = take_run_id()?;
        let run_id = lock.run_id().to_string();
        // The one file of the run whose name follows from its id, iceoryx2's management
        // segment in /dev/shm, is made now, before the id is shown anywhere: nobody can make it
        // first. (Every other name holds a process id and a time in nanoseconds.)
        Namespace::new(&run_id)?.node("kestrel")?;
        let run_dir = plan.run_root.join(&run_id);
        std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
        // The group may look, nobody else; what is inside is its owner's (umask 0077).
        std::fs::set_permissions(&run_dir, std::fs::Permissions::from_mode(0o750))
            .with_context(|| format!("cannot set the mode of run directory {}", run_dir.display()))?;
        let config_path = run_dir.join("config.toml");
        // Resolved: the file tells what the roles fly (the scenario's noise and true vehicle),
        // and they read it back unchanged ([resolved] is checked, never applied).
        std::fs::write(&config_path, plan.config.with_resolved().to_toml())
            .with_context(|| format!("cannot write {}", config_path.display()))?;
        Ok(Self { plan, run_id, run_dir, lock })
    }

    /// The run's id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The run directory.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// The plan.
    pub fn plan(&self) -> &FlightPlan {
        &self.plan
    }

    /// Fly: remove what dead runs left, supervise the graph to its end, clean the run's shared
    /// memory, and write `report.json` and `report.txt` into the run directory (each into a
    /// temporary file, then renamed). The run's lock is released last.
    pub fn fly(self) -> anyhow::Result<FlightReport> {
        // The run id is fresh and locked: nothing of it can be stale. Dead runs' leftovers go.
        reclaim_dead_runs();
        // The cores the supervisor may use before its placement pins it: where the start-up's
        // processes start (each pins itself where its placement says once it is ready).
        let start_cores = placement::CoreSet::current().ok();
        let supervisor_placement = placement::apply(self.plan.placement.get(Role::Supervisor));
        let outcome = supervisor::supervise(&self.plan, &self.run_id, &self.run_dir, start_cores);
        // Every child is reaped and the supervisor's own ports are gone: nothing of the run is
        // alive, so its namespace can go.
        Namespace::cleanup(&self.run_id);
        let mut report = outcome?;
        report.namespace_leftovers = Namespace::leftovers(&self.run_id);
        report.placement.insert(Role::Supervisor.name().to_string(), supervisor_placement);
        report.environment = Environment::capture();
        text::add_event_windows(&mut report, &self.run_dir.join("flight.mcap"), self.plan.config.plant.dt);
        let text = text::render(&report);
        let json = serde_json::to_string_pretty(&report)? + "\n";
        let written = write_atomically(&self.run_dir.join("report.json"), json.as_bytes())
            .and_then(|()| write_atomically(&self.run_dir.join("report.txt"), text.as_bytes()));
        if let Err(error) = written {
            // A full disk: the report is not lost, it goes where the user sees it.
            note_text!("{text}");
            return Err(crate::exit::records_not_written(error.context("the flight's report is printed above instead")));
        }
        drop(self.lock);
        Ok(report)
    }
}
