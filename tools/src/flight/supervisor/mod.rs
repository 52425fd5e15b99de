//! The supervisor's one event loop (docs/architecture.md, "The supervisor"). Everything that
//! can happen to a flight is an event of [`runtime::supervise::EventLoop`]: a line from a child
//! (ready, status, report, or garbage), a child's exit (through its pidfd), an acknowledgement
//! from the plant or a swap request (through their channels' wake-up descriptors), a signal,
//! or a deadline passing (a child's readiness, the end grace). The loop never waits on any one
//! of them: a child that prints garbage, never becomes ready, or exits at once is dealt with at
//! its deadline, and a death is stamped with the plant's tick as soon as its exit is seen.
//!
//! The supervisor alone changes which controller generation the plant follows: scheduled swaps
//! (`--swap-at`), swaps requested from another program (`kestrel swap`), a standby and its
//! replacement (`--restart`).

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use controller::LawKind;
use graph::monitor::{MonitorReport, Status};
use graph::roles::{ObserverReport, PlantArgs, PlantReport, ScheduledSwitch};
use graph::Config;
use runtime::channel::{Delivery, Namespace, Node, Receiver, Sender};
use runtime::clock::Mode;
use runtime::fault::{Fault, FaultAction};
use runtime::pipeline::{BoardReader, ControllerReport, ProgressOf, TickReader, FIRST_GENERATION};
use runtime::placement::{Environment, Granted, Role};
use runtime::protocol::{
    AckKind, ControlAck, ControlRequest, Loss, ReplyKind, RequestKind, SwapReply, SwapRequest, AS_SOON_AS_READY, CONTROL, CONTROL_ACK,
    SWAP_REPLY, SWAP_REQUEST,
};
use runtime::role::{RoleArgs, RoleLine};
use runtime::supervise::{ChildLine, ChildProcess, Event, EventLoop};
use runtime::wire::Header;

use super::resources::{ResourceLog, Subject, END_SAMPLE_BEFORE};
use super::{ControllerRecord, Death, Duty, EventKind, FaultRole, FlightEvent, FlightPlan, FlightReport, MonitorSegment, Outcome, Program};

/// How long a started process has to confirm it is ready.
const READY_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the other roles have to end after the plant has: the STOP passes down the chain in
/// milliseconds, and the monitor writes its files in well under this.
const END_GRACE: Duration = Duration::from_secs(10);

/// How often the live line is redrawn.
const LIVE_EVERY: Duration = Duration::from_millis(250);

/// How long a child's output may stay open after it ended (a process it left behind holds the
/// pipe) before the supervisor stops reading it.
const OUTPUT_AFTER_EXIT: Duration = Duration::from_secs(2);

/// How long a retired controller (asked to stop after a swap, a rollback or a failover) has to
/// end while it runs; then it is killed (a hung one never reads the request). A stopped one is
/// given this from when it continues.
const RETIRE_GRACE: Duration = Duration::from_secs(5);

/// Lockstep: how long the plant's tick may stand still, wall clock, before the process the
/// flight waits for is judged hung and killed (its death then handled as any other: a standby
/// takes over at the tick it did not answer, or the safe command follows). A tick takes
/// microseconds, and milliseconds on a loaded machine; a process that answers nothing for this
/// long is stopped, frozen, blocked or deadlocked, with or without CPU, under every wait
/// strategy. Longer than a blocking writer's patience with a full reader
/// (`runtime::channel::READER_PATIENCE`), so that a writer held by a stuck reader has moved on
/// before anyone is blamed. Pauses and a held clock do not count; a planned stop longer than
/// this is a hang like any other.
pub const LOCKSTEP_STALL: Duration = Duration::from_secs(10);

/// Lockstep: how often the supervisor looks at the tick for a stall.
const HANG_CHECK: Duration = Duration::from_secs(1);

/// Monitors started in one flight, at most: the first and its replacements.
const MAX_MONITORS: u32 = 4;

/// Swap requests that may wait their turn behind the one being carried out; one more is
/// answered at once (the requester can ask again).
const MAX_QUEUED_SWAPS: usize = 16;

/// How often the supervisor reads the tick while a fault of its own is due.
const OWN_FAULT_POLL: Duration = Duration::from_millis(1);

/// Realtime: the soonest the supervisor wakes for the end reading of memory and descriptors,
/// however close the tick it waits for (no busy wait in the last ticks, nor during a pause).
const END_READING_POLL: Duration = Duration::from_millis(5);

/// What to do once a started process confirms it is ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OnReady {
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
enum Launch {
    /// Monitor, observer or plant, with the role's own arguments.
    Role(Role, Vec<String>),
    /// A controller of a generation.
    Controller { generation: u64, program: Program, duty: Duty },
}

/// A role's final report (`report {json}`, docs/architecture.md §2), parsed once, as its line
/// arrives, into its role's type.
#[derive(Debug, Clone)]
enum RoleReport {
    Plant(Box<PlantReport>),
    Observer(Box<ObserverReport>),
    Controller(Box<ControllerReport>),
    Monitor(Box<MonitorReport>),
}

impl RoleReport {
    fn parse(role: Role, text: &str) -> Result<Self, serde_json::Error> {
        Ok(match role {
            Role::Plant => Self::Plant(serde_json::from_str(text)?),
            Role::Observer => Self::Observer(serde_json::from_str(text)?),
            Role::Controller => Self::Controller(serde_json::from_str(text)?),
            Role::Monitor => Self::Monitor(serde_json::from_str(text)?),
            Role::Supervisor => return Err(serde::de::Error::custom("the supervisor's own role gives no report")),
        })
    }

    fn plant(&self) -> Option<&PlantReport> {
        match self {
            Self::Plant(report) => Some(report),
            _ => None,
        }
    }

    fn into_plant(self) -> Option<PlantReport> {
        self.plant().cloned()
    }

    fn into_observer(self) -> Option<ObserverReport> {
        match self {
            Self::Observer(report) => Some(*report),
            _ => None,
        }
    }

    fn into_controller(self) -> Option<ControllerReport> {
        match self {
            Self::Controller(report) => Some(*report),
            _ => None,
        }
    }

    fn into_monitor(self) -> Option<MonitorReport> {
        match self {
            Self::Monitor(report) => Some(*report),
            _ => None,
        }
    }
}

/// A process of the flight, as the supervisor sees it (its [`ChildProcess`] is at the same
/// index of `children`).
#[derive(Debug)]
struct Member {
    role: Role,
    generation: Option<u64>,
    duty: Option<Duty>,
    program: Option<Program>,
    /// Until when it may take to confirm it is ready; None once it has, or has failed to.
    ready_by: Option<Instant>,
    on_ready: OnReady,
    granted: Option<Granted>,
    report: Option<RoleReport>,
    /// Why the report line it printed was refused (it did not parse as its role's report).
    report_refused: Option<String>,
    exited_at: Option<Instant>,
    judged: bool,
    killed_after_the_plant: bool,
    garbage_told: bool,
    /// The stop faults planned for it, (tick, how long in ns), in tick order: when it stops,
    /// the first is the one it carried out, and it is continued after its duration.
    planned_stops: VecDeque<(u64, u64)>,
    /// When to continue it (a planned stop).
    resume_at: Option<Instant>,
    /// A retired controller: until when it may take to end.
    retire_by: Option<Instant>,
    /// Killed by the supervisor: why (hung, or retired and not ending).
    killed_because: Option<String>,
    /// The observer's or a controller's progress board: the ticks it has answered.
    board: Option<BoardReader>,
    /// A monitor's segment number (1 for the first).
    segment: u32,
    /// Lockstep: a controller joining the running flight, for which the clock is held until it
    /// is ready (or has failed to be).
    holds_clock: bool,
    /// The plant's tick when it was started.
    started_at_tick: u64,
}

impl Member {
    fn label(&self) -> String {
        match (self.generation, self.duty) {
            (Some(generation), Some(duty)) => format!("{} (generation {generation}, {})", self.role, duty.name()),
            _ => self.role.to_string(),
        }
    }
}

/// The channels the supervisor holds in a run.
struct Ports {
    control: Sender<ControlRequest>,
    acks: Receiver<ControlAck>,
    requests: Receiver<SwapRequest>,
    replies: Sender<SwapReply>,
    ticks: TickReader,
    node: Node,
}

struct Supervisor<'a> {
    plan: &'a FlightPlan,
    run_id: &'a str,
    run_dir: &'a Path,
    ports: Ports,
    members: Vec<Member>,
    children: Vec<ChildProcess>,
    launches: VecDeque<Launch>,
    start_failure: Option<String>,
    active: u64,
    standby: Option<u64>,
    next_generation: u64,
    /// The `kestrel swap` requests being carried out: generation -> request id.
    pending: BTreeMap<u64, u64>,
    /// Requests waiting for the one being carried out to be decided, oldest first (one shadow
    /// at a time: each is compared with the active controller it would replace).
    queued_swaps: VecDeque<SwapRequest>,
    deaths: Vec<Death>,
    events: Vec<FlightEvent>,
    stop_sent: bool,
    interrupted: bool,
    plant_ended: Option<Instant>,
    status: Option<Status>,
    last_live: Instant,
    /// The plant's tick at the last hang check, and when it last changed (or a wait by design
    /// last went on).
    progress: (u64, Instant),
    /// The plant is paused (the bench's slices), between its Paused and Resumed.
    plant_paused: bool,
    next_hang_check: Instant,
    /// The supervisor's own kill, if one is planned: its tick.
    own_fault: Option<u64>,
    /// The monitors told that the plant has ended.
    end_told: bool,
    monitors_started: u32,
    /// The pause link's token in the event loop, while it is open.
    pause_token: Option<usize>,
    /// Every process's memory and descriptors, read at the start, every
    /// [`super::resources::SAMPLE_EVERY`] and at the end.
    resources: ResourceLog,
    /// The plant's tick at which the end reading is taken: [`END_SAMPLE_BEFORE`] before the
    /// planned end.
    end_reading_tick: u64,
}

/// Supervise the flight of `plan` as run `run_id` in `run_dir` (its `config.toml` written), to
/// its end. Every child is reaped when this returns, and the supervisor's ports are gone.
pub fn supervise(plan: &FlightPlan, run_id: &str, run_dir: &Path) -> anyhow::Result<FlightReport> {
    let node = Namespace::new(run_id)?.node("supervisor")?;
    let ports = Ports {
        control: node.sender(&CONTROL, Delivery::Lossy)?,
        acks: node.receiver(&CONTROL_ACK)?,
        // `kestrel swap` from another terminal: requests are buffered from now on.
        requests: node.receiver(&SWAP_REQUEST)?,
        replies: node.sender(&SWAP_REPLY, Delivery::Lossy)?,
        ticks: TickReader::create(&node)?,
        node,
    };
    let signals = if plan.handle_signals { vec![libc::SIGINT, libc::SIGTERM] } else { Vec::new() };
    let mut events = EventLoop::new(&signals).context("cannot set up the supervisor's event loop")?;
    let acks_token = events.watch(ports.acks.wakeup_fd());
    let requests_token = events.watch(ports.requests.wakeup_fd());
    let pause_token = plan.pauses.as_ref().map(|p| events.watch(std::os::fd::AsRawFd::as_raw_fd(p.link())));
    let mut supervisor = Supervisor {
        plan,
        run_id,
        run_dir,
        ports,
        members: Vec::new(),
        children: Vec::new(),
        launches: VecDeque::new(),
        start_failure: None,
        active: FIRST_GENERATION,
        standby: None,
        next_generation: FIRST_GENERATION + 1,
        pending: BTreeMap::new(),
        queued_swaps: VecDeque::new(),
        deaths: Vec::new(),
        events: Vec::new(),
        stop_sent: false,
        interrupted: false,
        plant_ended: None,
        status: None,
        last_live: Instant::now(),
        progress: (0, Instant::now()),
        plant_paused: false,
        next_hang_check: Instant::now(),
        own_fault: plan.faults.iter().find(|f| f.role == FaultRole::Supervisor).map(|f| f.fault.tick),
        end_told: false,
        monitors_started: 0,
        pause_token,
        resources: ResourceLog::default(),
        end_reading_tick: end_reading_tick(plan),
    };
    supervisor.plan_start_up();
    supervisor.launch_next();
    while !supervisor.finished() {
        let until = supervisor.next_deadline();
        for event in events.wait(&mut supervisor.children, until)? {
            match event {
                Event::Line(i, line) => supervisor.line(i, line),
                Event::Closed(i) => supervisor.closed(i),
                Event::Exited(i, _) => supervisor.exited(i),
                Event::Stopped(i) => supervisor.stopped(i),
                Event::Continued(i) => supervisor.continued(i),
                Event::Signal(_) => supervisor.interrupted = true,
                Event::Readable(token) if token == acks_token => supervisor.acknowledgements()?,
                Event::Readable(token) if token == requests_token => supervisor.swap_requests()?,
                Event::Readable(token) if Some(token) == supervisor.pause_token => {
                    if !supervisor.resumes() {
                        supervisor.pause_token = None;
                        events.unwatch(token);
                    }
                }
                Event::Readable(_) => {}
            }
        }
        supervisor.housekeeping()?;
    }
    if plan.live {
        note!();
    }
    supervisor.finish()
}

/// The plant's tick of the end reading: [`END_SAMPLE_BEFORE`] before the planned end, or, in a
/// flight shorter than four of those, three quarters of the way.
fn end_reading_tick(plan: &FlightPlan) -> u64 {
    let dt = plan.config.plant.dt;
    let planned = plan.config.scenario().ticks(dt);
    planned - ((END_SAMPLE_BEFORE.as_secs_f64() / dt).round() as u64).min(planned / 4)
}

impl Supervisor<'_> {
    // -----------------------------------------------------------------------------------------
    // Starting processes
    // -----------------------------------------------------------------------------------------

    /// The start-up, in dependency order: monitor, observer, the controllers, then the plant,
    /// which starts the clock.
    fn plan_start_up(&mut self) {
        let plan = self.plan;
        let monitor = self.monitor_args();
        self.launches.push_back(Launch::Role(Role::Monitor, monitor));
        let observer = match &plan.play {
            Some(play) => vec!["--play".to_string(), play.log.display().to_string()],
            None => Vec::new(),
        };
        self.launches.push_back(Launch::Role(Role::Observer, observer));
        self.launches.push_back(Launch::Controller { generation: FIRST_GENERATION, program: plan.controller.clone(), duty: Duty::Active });
        let mut plant = PlantArgs { play: plan.play.clone(), pause_every: plan.pauses.as_ref().map(|p| p.every), ..PlantArgs::default() };
        if let Some(standby) = &plan.standby {
            let generation = self.take_generation();
            let program = match &plan.remote {
                Some(remote) if remote.role == "standby" => remote.stand_in(&plan.executable),
                _ => standby.clone(),
            };
            self.launches.push_back(Launch::Controller { generation, program, duty: Duty::Standby });
            self.standby = Some(generation);
            plant.standby = Some(generation);
        }
        for swap in &plan.swaps {
            let generation = self.take_generation();
            self.launches.push_back(Launch::Controller { generation, program: Program::Law(swap.law), duty: Duty::Shadow });
            plant.switches.push(ScheduledSwitch { generation, tick: swap.tick });
        }
        self.launches.push_back(Launch::Role(Role::Plant, plant.to_args()));
    }

    fn take_generation(&mut self) -> u64 {
        let generation = self.next_generation;
        self.next_generation += 1;
        generation
    }

    /// Start the next process of the start-up, if any is left and nothing failed.
    fn launch_next(&mut self) {
        if self.start_failure.is_some() || self.interrupted {
            self.launches.clear();
            return;
        }
        let Some(launch) = self.launches.pop_front() else { return };
        let started = match launch {
            Launch::Role(role, extra) => self.start_role(role, &extra),
            Launch::Controller { generation, program, duty } => {
                let setup = self.write_setup(generation, &program, &self.plan.config);
                setup.and_then(|setup| self.start_controller(generation, &program, duty, &setup, OnReady::StartNext))
            }
        };
        if let Err(error) = started {
            self.start_failure = Some(format!("{error:#}"));
        }
    }

    /// The role arguments of a process of this run, with the faults planned for it.
    fn role_args(&self, role: Role, config: &Path, generation: u64, following: bool, faults: Vec<Fault>) -> RoleArgs {
        RoleArgs {
            run_id: self.run_id.to_string(),
            mode: self.plan.mode,
            wait: self.plan.config.runtime.wait_in(self.plan.mode),
            config: config.to_path_buf(),
            run_dir: self.run_dir.to_path_buf(),
            placement: *self.plan.placement.get(role),
            generation,
            following,
            faults,
        }
    }

    /// The faults planned for `role` (the first monitor's only: a replacement is not killed
    /// again).
    fn faults_of(&self, role: FaultRole) -> Vec<Fault> {
        self.plan.faults.iter().filter(|f| f.role == role).map(|f| f.fault).collect()
    }

    /// The faults a controller of `generation` started as `duty` carries: every controller
    /// carries those of "the active controller", and does them if it is active at the tick; the
    /// first standby those of the standby.
    fn controller_faults(&self, generation: u64, duty: Duty) -> Vec<Fault> {
        let mut faults: Vec<Fault> = self.faults_of(FaultRole::Controller).into_iter().map(|f| Fault { if_active: true, ..f }).collect();
        if duty == Duty::Standby && self.plan.standby.is_some() && generation == FIRST_GENERATION + 1 {
            faults.extend(self.faults_of(FaultRole::Standby));
        }
        faults.sort_by_key(|f| f.tick);
        faults
    }

    /// The next monitor's own arguments: its segment and the generation active now.
    fn monitor_args(&mut self) -> Vec<String> {
        self.monitors_started += 1;
        let mut args = vec!["--segment".into(), self.monitors_started.to_string(), "--active-generation".into(), self.active.to_string()];
        for planned in &self.plan.faults {
            args.extend(["--planned-fault".to_string(), format!("{}={}", planned.role.name(), planned.fault)]);
        }
        if let Some(address) = self.plan.live_view {
            args.extend(["--live".to_string(), address.to_string()]);
        }
        if let Some(probe) = self.noise_probe_placement() {
            args.extend(["--noise-probe".to_string(), probe.to_arg()]);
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

    fn start_role(&mut self, role: Role, extra: &[String]) -> anyhow::Result<()> {
        let faults = match role {
            Role::Plant => self.faults_of(FaultRole::Plant),
            Role::Observer => self.faults_of(FaultRole::Observer),
            Role::Monitor if self.monitors_started == 1 => self.faults_of(FaultRole::Monitor),
            _ => Vec::new(),
        };
        let args = self.role_args(role, &self.run_dir.join("config.toml"), 0, false, faults);
        let remote = self.plan.remote.as_ref().filter(|r| r.role == role.name());
        let mut command = match remote.map(|r| r.stand_in(&self.plan.executable)) {
            // A role on another host: its stand-in here, with the role's own flags.
            Some(Program::Exec(argv)) => {
                let mut command = Command::new(&argv[0]);
                command.args(&argv[1..]);
                command
            }
            _ => {
                let mut command = Command::new(&self.plan.executable);
                command.args(["role", role.name()]);
                command
            }
        };
        command.args(args.to_args()).args(extra);
        let on_ready = if role == Role::Monitor && self.monitors_started > 1 { OnReady::Nothing } else { OnReady::StartNext };
        let mut member = Member::new(role, None, None, None, on_ready, &args.faults);
        if let Some(remote) = remote {
            // Ready once the other host has joined and the role is ready there.
            member.ready_by = Some(Instant::now() + READY_TIMEOUT + remote.join_timeout);
        }
        member.segment = if role == Role::Monitor { self.monitors_started } else { 0 };
        if role == Role::Observer {
            member.board = Some(BoardReader::create_progress(&self.ports.node, ProgressOf::Observer)?);
        }
        self.spawn(command, member)
    }

    /// Write the setup of controller `generation` running `program` from `config`: what it
    /// builds itself from (an executable of one's own is told the flight's law), and beside it
    /// what the program is.
    fn write_setup(&self, generation: u64, program: &Program, config: &Config) -> anyhow::Result<PathBuf> {
        let path = self.run_dir.join(format!("controller-{generation}.toml"));
        let law = match (program, &self.plan.remote) {
            (Program::Law(law), _) => *law,
            // The remote standby's stand-in offers the standby's law to the other host.
            (_, Some(remote)) if remote.role == "standby" && *program == remote.stand_in(&self.plan.executable) => {
                match &self.plan.standby {
                    Some(Program::Law(law)) => *law,
                    _ => self.plan.law,
                }
            }
            (Program::Exec(_), _) => self.plan.law,
        };
        std::fs::write(&path, config.controller_setup(law).to_toml()).with_context(|| format!("cannot write {}", path.display()))?;
        // What ran with the setup, for the flight log's record of the generation (an executable
        // of one's own is not its setup's law; `kestrel replay` takes its commands as logged).
        let program_path = graph::monitor::program_file(self.run_dir, generation);
        std::fs::write(&program_path, program.describe()).with_context(|| format!("cannot write {}", program_path.display()))?;
        Ok(path)
    }

    fn start_controller(&mut self, generation: u64, program: &Program, duty: Duty, setup: &Path, on_ready: OnReady) -> anyhow::Result<()> {
        let args = self.role_args(Role::Controller, setup, generation, duty != Duty::Active, self.controller_faults(generation, duty));
        let mut command = match program {
            Program::Law(_) => {
                let mut command = Command::new(&self.plan.executable);
                command.args(["role", "controller"]);
                command
            }
            Program::Exec(argv) => {
                let mut command = Command::new(&argv[0]);
                command.args(&argv[1..]);
                command
            }
        };
        command.args(args.to_args());
        let mut member = Member::new(Role::Controller, Some(generation), Some(duty), Some(program.clone()), on_ready, &args.faults);
        member.board = Some(BoardReader::create_progress(&self.ports.node, ProgressOf::Controller(generation))?);
        if let Some(remote) = self.plan.remote.as_ref().filter(|r| *program == r.stand_in(&self.plan.executable)) {
            // Its stand-in is ready once the other host has joined and its role is ready there.
            member.ready_by = Some(Instant::now() + READY_TIMEOUT + remote.join_timeout);
        }
        // Lockstep: a controller joining a running flight connects while the clock is held, so
        // that no backlog of ticks waits in its buffers (back-pressure would make a cycle of it).
        member.holds_clock = self.flying() && self.plan.mode == Mode::Lockstep;
        if member.holds_clock {
            self.send(ControlRequest::new(RequestKind::HoldClock, generation));
        }
        let holds_clock = member.holds_clock;
        let spawned = self.spawn(command, member);
        if spawned.is_err() && holds_clock && !self.members.iter().any(|m| m.holds_clock) {
            self.send(ControlRequest::new(RequestKind::ReleaseClock, generation));
        }
        spawned
    }

    fn spawn(&mut self, mut command: Command, mut member: Member) -> anyhow::Result<()> {
        member.started_at_tick = self.ports.ticks.tick();
        let label = member.label();
        let child = ChildProcess::spawn(&mut command).with_context(|| format!("cannot start the {label} process"))?;
        self.members.push(member);
        self.children.push(child);
        Ok(())
    }

    /// The clock goes on once no joining controller holds it.
    fn release_clock(&mut self, i: usize) {
        if std::mem::take(&mut self.members[i].holds_clock) && !self.members.iter().any(|m| m.holds_clock) {
            self.send(ControlRequest::new(RequestKind::ReleaseClock, self.members[i].generation.unwrap_or(0)));
        }
    }

    /// A started process did not become ready: it is killed; what follows depends on why it was
    /// started.
    fn start_failed(&mut self, i: usize, why: String) {
        self.release_clock(i);
        let member = &mut self.members[i];
        member.ready_by = None;
        member.judged = true;
        self.children[i].kill();
        let label = member.label();
        let generation = member.generation.unwrap_or(0);
        let message = format!("the {label} process {why}");
        match member.on_ready {
            OnReady::StartNext => {
                self.start_failure.get_or_insert(message);
            }
            OnReady::RequestSwap { request_id } => {
                let message = format!("{message}; the active controller (generation {}) stays", self.active);
                self.note(&format!("swap to generation {generation} abandoned: {message}"));
                let reply = SwapReply::new(request_id, ReplyKind::FailedToStart, generation, self.ports.ticks.tick(), 0.0, &message);
                let _ = self.ports.replies.send(Header::default(), reply);
                if let Err(error) = self.start_queued_swap() {
                    self.note(&format!("the next swap request could not be started: {error:#}"));
                }
            }
            OnReady::SetStandby { replacing } => {
                let tick = self.ports.ticks.tick();
                self.note(&format!("tick {tick}: the replacement standby did not start: {message}"));
                self.events.push(FlightEvent::new(tick, EventKind::RestartFailed, message, generation));
                if let Some(replacing) = replacing {
                    // Nothing will take over: the plant stops waiting for a replacement.
                    self.send(ControlRequest::lost(replacing, Loss::Died));
                }
            }
            OnReady::Nothing => {
                let tick = self.ports.ticks.tick();
                self.note(&format!("tick {tick}: the replacement monitor did not start: {message}"));
                self.events.push(FlightEvent::new(tick, EventKind::RestartFailed, message, 0));
            }
        }
    }

    fn became_ready(&mut self, i: usize, granted: Granted) {
        // After what follows (a new standby is set before the clock goes on).
        let release = self.members[i].holds_clock;
        let member = &mut self.members[i];
        member.ready_by = None;
        member.granted = Some(granted);
        let generation = member.generation.unwrap_or(0);
        match member.on_ready {
            OnReady::StartNext if member.role == Role::Plant => {
                // The clock starts: requests that came during the start-up are taken now.
                if let Err(error) = self.swap_requests() {
                    self.note(&format!("the swap requests could not be read: {error:#}"));
                }
                self.read_resources(Instant::now(), false);
            }
            OnReady::StartNext => self.launch_next(),
            OnReady::RequestSwap { request_id } => {
                self.send(ControlRequest::swap_at(generation, AS_SOON_AS_READY, 0));
                self.pending.insert(generation, request_id);
            }
            OnReady::Nothing => {}
            OnReady::SetStandby { .. } => {
                let program = member.program.as_ref().map_or_else(String::new, Program::describe);
                self.send(ControlRequest::new(RequestKind::SetStandby, generation));
                self.note(&format!("tick {}: restarting {program} as the standby, generation {generation}", self.ports.ticks.tick()));
            }
        }
        if release {
            self.release_clock(i);
        }
    }

    /// Bring a controller running `program` up as the new standby (replacing the active
    /// generation `replacing`, which died without a standby); the plant is told once it is
    /// ready. Whether it started.
    fn bring_up_standby(&mut self, program: Program, replacing: Option<u64>) -> bool {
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

    /// Start a new monitor after the last one was lost: it writes the next log segment.
    fn restart_monitor(&mut self, why: &str) {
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

    // -----------------------------------------------------------------------------------------
    // Events
    // -----------------------------------------------------------------------------------------

    fn line(&mut self, i: usize, line: ChildLine) {
        let awaiting_ready = self.members[i].ready_by.is_some();
        match line {
            ChildLine::Role(RoleLine::Ready(granted)) if awaiting_ready => self.became_ready(i, *granted),
            ChildLine::Role(other) if awaiting_ready => {
                let what = match other {
                    RoleLine::Status(_) => "a status line",
                    _ => "its report",
                };
                self.start_failed(i, format!("printed {what} before it was ready"));
            }
            ChildLine::Role(RoleLine::Status(text)) => self.status = serde_json::from_str(&text).ok(),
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
            ChildLine::Garbage(text) => {
                let member = &mut self.members[i];
                if !member.garbage_told {
                    member.garbage_told = true;
                    let label = member.label();
                    self.note(&format!("the {label} process printed a line that is not Kestrel's role protocol (ignored): {text:?}"));
                }
            }
        }
    }

    fn closed(&mut self, i: usize) {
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

    fn exited(&mut self, i: usize) {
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
        } else if !status.success() || self.children[i].closed() {
            // A failure is a death at once; a clean exit is judged once its last line is in.
            self.judge(i);
        }
    }

    /// A process was stopped. The active controller is reported lost (with a standby, the plant
    /// fails over at once; without one, realtime holds and then applies the safe command, and
    /// lockstep waits for it). A planned stop is continued after its duration.
    fn stopped(&mut self, i: usize) {
        let tick = self.ports.ticks.tick();
        let member = &mut self.members[i];
        let label = member.label();
        // The planned stop it carried out: the first one due by now.
        let planned = member.planned_stops.front().copied().filter(|(at, _)| *at <= tick + 1);
        if let Some((_, ns)) = planned {
            member.planned_stops.pop_front();
            member.resume_at = Some(Instant::now() + Duration::from_nanos(ns));
        }
        let (generation, role) = (member.generation, member.role);
        let how = if planned.is_some() { "a planned fault" } else { "a signal from outside" };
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
    fn continued(&mut self, i: usize) {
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
    fn judge(&mut self, i: usize) {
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
            self.deaths.push(Death { role: role.to_string(), generation, tick, status: status.clone(), handled });
            if let Some(generation) = generation {
                self.controller_lost(generation);
            }
        }
        // Its ports go from every channel: a writer that delivers to every reader (lockstep)
        // must not wait on the dead one's full buffer (the cleanup also ends a send that is
        // already waiting on it).
        self.ports.node.clean_dead_nodes();
        if monitor_replaced && !replaced {
            self.restart_monitor(&format!("segment {segment}: {status}"));
        }
    }

    /// A controller process ended without its report (or hung and was killed). The plant is
    /// told (docs/architecture.md, "Faults"): the active one fails over to the standby at
    /// once; a lost standby is none; a lost shadow is rolled back.
    fn controller_lost(&mut self, generation: u64) {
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

    fn program_of(&self, generation: u64) -> Option<Program> {
        self.members.iter().find(|m| m.generation == Some(generation)).and_then(|m| m.program.clone())
    }

    /// The pause link's holder said to resume (a byte per resume): the plant goes on. False
    /// once the holder has gone; then every pause from now on is resumed at once, so that no
    /// flight waits for a holder that is no more.
    fn resumes(&mut self) -> bool {
        use std::io::Read;
        let plan = self.plan;
        let Some(pauses) = &plan.pauses else { return false };
        let mut bytes = [0u8; 64];
        loop {
            match pauses.link().read(&mut bytes) {
                Ok(0) => {
                    self.send(ControlRequest::new(RequestKind::Resume, 0));
                    return false;
                }
                Ok(_) => self.send(ControlRequest::new(RequestKind::Resume, 0)),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return true,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => {
                    self.send(ControlRequest::new(RequestKind::Resume, 0));
                    return false;
                }
            }
        }
    }

    /// The plant paused before `tick`: tell the pause link's holder, or, if it has gone, resume.
    fn paused(&mut self, tick: u64) {
        use std::io::Write;
        let plan = self.plan;
        let Some(pauses) = &plan.pauses else { return };
        let told = self.pause_token.is_some() && pauses.link().write_all(&tick.to_le_bytes()).is_ok();
        if !told {
            self.send(ControlRequest::new(RequestKind::Resume, 0));
        }
    }

    fn acknowledgements(&mut self) -> anyhow::Result<()> {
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
            // A pause changes nothing that flies: the plant's report counts them.
            AckKind::Paused | AckKind::Resumed => None,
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
            AckKind::Scheduled => {}
        }
        if !matches!(kind, AckKind::Scheduled | AckKind::Paused | AckKind::Resumed) {
            let of = if generation > 0 { format!(" (generation {generation})") } else { String::new() };
            self.note(&format!("tick {}: {name}{of}", ack.tick));
        }
        if let Some(&request_id) = self.pending.get(&generation) {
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

    /// Whether the plant has started the clock (it confirmed it is ready).
    fn flying(&self) -> bool {
        self.plant_index().is_some_and(|p| self.members[p].granted.is_some())
    }

    /// Carry out the swap requests that arrived. Before the clock starts they wait in the
    /// channel's buffer, and are taken once the plant is ready.
    fn swap_requests(&mut self) -> anyhow::Result<()> {
        self.ports.requests.drain_wakeups()?;
        if !self.flying() && !self.stop_sent {
            return Ok(());
        }
        while let Some((_, request)) = self.ports.requests.try_receive()? {
            if self.stop_sent {
                let reply =
                    SwapReply::new(request.request_id, ReplyKind::FailedToStart, 0, self.ports.ticks.tick(), 0.0, "the flight is ending");
                self.ports.replies.send(Header::default(), reply)?;
            } else if self.queued_swaps.len() >= MAX_QUEUED_SWAPS {
                let message = format!("{MAX_QUEUED_SWAPS} swap requests are already waiting; ask again once one is answered");
                let reply = SwapReply::new(request.request_id, ReplyKind::FailedToStart, 0, self.ports.ticks.tick(), 0.0, &message);
                self.ports.replies.send(Header::default(), reply)?;
            } else {
                self.queued_swaps.push_back(request);
            }
        }
        self.start_queued_swap()
    }

    /// Whether a requested swap is under way: its shadow starting, or started and not yet
    /// decided by the plant.
    fn requested_swap_under_way(&self) -> bool {
        !self.pending.is_empty()
            || self.members.iter().any(|m| matches!(m.on_ready, OnReady::RequestSwap { .. }) && m.ready_by.is_some() && !m.judged)
    }

    /// Start the oldest queued request once no other is under way (a request that cannot
    /// start is answered at once, and the next one is taken).
    fn start_queued_swap(&mut self) -> anyhow::Result<()> {
        while !self.stop_sent && !self.requested_swap_under_way() {
            let Some(request) = self.queued_swaps.pop_front() else { break };
            self.start_requested_swap(&request)?;
        }
        Ok(())
    }

    /// Carry out a swap request: check it, start the new controller as a shadow; once it is
    /// ready the plant is asked to switch as soon as the shadow can be. What cannot start is
    /// answered at once and changes nothing.
    fn start_requested_swap(&mut self, request: &SwapRequest) -> anyhow::Result<()> {
        // The ports of controllers already gone must not count against the channels' limits.
        self.ports.node.clean_dead_nodes();
        let generation = self.take_generation();
        let fail = |message: &str| SwapReply::new(request.request_id, ReplyKind::FailedToStart, generation, 0, 0.0, message);
        let (law, exec) = (request.law(), request.exec());
        if law == runtime::protocol::SWAP_TO_REMOTE && exec.is_empty() {
            // Back to the other host: a new stand-in on the flight's endpoint, once the one
            // before it is gone (it holds the endpoint while it lives).
            let message = match &self.plan.remote {
                None => Some("this flight has no remote controller (kestrel fly --listen ... --remote controller)".to_string()),
                Some(remote) if remote.role != "controller" => Some(format!(
                    "this flight's remote role is its {}: a swap brings back a remote controller (--remote controller)",
                    remote.role
                )),
                Some(remote) => {
                    let stand_in = remote.stand_in(&self.plan.executable);
                    let live = (0..self.members.len()).find(|&i| self.members[i].program.as_ref() == Some(&stand_in) && self.alive(i));
                    live.map(|i| format!("the remote controller (generation {}) still runs", self.members[i].generation.unwrap_or(0)))
                }
            };
            if let Some(message) = message {
                self.ports.replies.send(Header::default(), fail(&message))?;
                return Ok(());
            }
        }
        let program = match (LawKind::parse(&law), exec.is_empty()) {
            (None, true) if law == runtime::protocol::SWAP_TO_REMOTE => {
                self.plan.remote.as_ref().expect("checked above").stand_in(&self.plan.executable)
            }
            (Some(law), true) => Program::Law(law),
            (None, false) if law.is_empty() => Program::Exec(exec),
            (None, true) if !law.is_empty() => {
                let message = format!("{law:?} is not a controller: expected {}", LawKind::ALLOWED);
                self.ports.replies.send(Header::default(), fail(&message))?;
                return Ok(());
            }
            _ => {
                self.ports.replies.send(Header::default(), fail("the request names neither a law nor an executable"))?;
                return Ok(());
            }
        };
        // The new controller's gains from the file; everything else stays the flight's.
        let mut config = self.plan.config.clone();
        let gains = request.config();
        if !gains.is_empty() {
            match Config::from_file(Path::new(&gains)) {
                Ok(file) => config.controller = file.controller,
                Err(error) => {
                    self.ports.replies.send(Header::default(), fail(&error.to_string()))?;
                    return Ok(());
                }
            }
        }
        let path = self.write_setup(generation, &program, &config)?;
        self.note(&format!("swap requested: {} as generation {generation}", program.describe()));
        if let Err(error) =
            self.start_controller(generation, &program, Duty::Shadow, &path, OnReady::RequestSwap { request_id: request.request_id })
        {
            let message = format!("{error:#}; the active controller (generation {}) stays", self.active);
            self.note(&format!("swap to generation {generation} abandoned: {message}"));
            self.ports.replies.send(Header::default(), fail(&message))?;
        }
        Ok(())
    }

    // -----------------------------------------------------------------------------------------
    // Deadlines and the end of the flight
    // -----------------------------------------------------------------------------------------

    fn plant_index(&self) -> Option<usize> {
        self.members.iter().position(|m| m.role == Role::Plant)
    }

    fn alive(&self, i: usize) -> bool {
        self.children[i].exit().is_none()
    }

    /// What no event says: stop the clock on a signal or a lost process, end the roles the
    /// chain no longer reaches, kill a process that missed its readiness deadline, redraw the
    /// live line.
    fn housekeeping(&mut self) -> anyhow::Result<()> {
        let now = Instant::now();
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
        let plant_flying = plant.is_some_and(|p| self.alive(p) && self.members[p].ready_by.is_none());
        let unhandled = self.deaths.iter().any(|d| !d.handled);
        let must_stop = self.interrupted || unhandled || self.start_failure.is_some();
        if must_stop && !self.stop_sent {
            if plant_flying {
                // The last reading, while every role still flies.
                self.read_resources(now, true);
            }
            self.stop_sent = true;
            self.launches.clear();
            let plant_flew = plant.is_some_and(|p| !self.alive(p) && self.members[p].ready_by.is_none());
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
        if let Some(p) = plant.filter(|p| !self.alive(*p)) {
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

    /// Lockstep: the plant's tick has stood still for [`LOCKSTEP_STALL`] of wall clock, with no
    /// wait by design (a pause, a held clock): the process the flight waits for
    /// is hung. It is killed, and its death is handled as any other (a standby takes over from a
    /// controller at the tick it hung at). Whether it burns CPU, sleeps in a system call, is
    /// stopped or frozen makes no difference, nor does the wait strategy.
    fn look_for_a_stall(&mut self, now: Instant) {
        let tick = self.ports.ticks.tick();
        let by_design = self.plant_paused || self.members.iter().any(|m| m.holds_clock);
        if tick != self.progress.0 || by_design {
            self.progress = (tick, now);
            return;
        }
        let stood = now.duration_since(self.progress.1);
        if stood < LOCKSTEP_STALL {
            return;
        }
        // The next one, if any, only after another whole bound.
        self.progress = (tick, now);
        let Some(i) = self.waited_for(tick) else { return };
        let why = format!("hung: the flight stood at tick {tick} for {:.1} s waiting for it", stood.as_secs_f64());
        let member = &mut self.members[i];
        let (label, generation) = (member.label(), member.generation.unwrap_or(0));
        member.killed_because = Some(why.clone());
        self.children[i].kill();
        self.note(&format!("tick {tick}: the {label} process {why}: killed"));
        self.events.push(FlightEvent::new(tick, EventKind::Hung, format!("the {label} process {why}: killed"), generation));
    }

    /// The process a lockstep flight standing at `tick` waits for: the first along the chain
    /// that has not answered the tick, by the progress boards — the plant (its sensors not
    /// out), the observer, the active controller, then every other controller the plant waits
    /// for. A role on another host keeps no board here: it is the one waited for only if every
    /// role that keeps one has answered. The plant itself if nobody is behind.
    fn waited_for(&self, tick: u64) -> Option<usize> {
        let answered = tick + 1;
        let plant = self.plant_index()?;
        if self.ports.ticks.published() < answered {
            return Some(plant);
        }
        let waiting = |i: &usize| {
            let m = &self.members[*i];
            self.alive(*i) && !m.judged && m.killed_because.is_none() && m.retire_by.is_none() && m.board.is_some()
        };
        let mut chain: Vec<usize> = (0..self.members.len()).filter(|i| self.members[*i].role == Role::Observer).filter(waiting).collect();
        let mut controllers: Vec<usize> =
            (0..self.members.len()).filter(|i| self.members[*i].role == Role::Controller).filter(waiting).collect();
        controllers.sort_by_key(|i| (self.members[*i].generation != Some(self.active), self.members[*i].generation));
        chain.extend(controllers);
        let board = |i: &usize| self.members[*i].board.as_ref().expect("filtered");
        chain
            .iter()
            .find(|i| board(i).written() && board(i).answered() < answered)
            .or_else(|| chain.iter().find(|i| !board(i).written()))
            .copied()
            .or(Some(plant))
    }

    /// The earliest moment something must happen without an event.
    fn next_deadline(&self) -> Option<Instant> {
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
        ready.chain(grace).chain(output).chain(live).chain(resume).chain(retire).chain(hang).chain(own).chain(killed).chain(resources).min()
    }

    /// Whether memory and descriptors are still read: the plant flies, nothing has stopped it,
    /// and the end reading is not taken.
    fn reading_resources(&self) -> bool {
        !self.stop_sent && !self.resources.ended() && self.plant_index().is_some_and(|p| self.alive(p) && self.members[p].granted.is_some())
    }

    /// When the next reading of memory and descriptors is due: the periodic one, or, in
    /// realtime, the end reading when the plant's tick gets there (re-estimated at every wake:
    /// a pause moves it on).
    fn resource_deadline(&self) -> Option<Instant> {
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
    fn read_resources(&mut self, now: Instant, end: bool) {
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

    /// Every process has ended and every line it printed has been read.
    fn finished(&self) -> bool {
        self.launches.is_empty() && self.children.iter().all(|c| c.exit().is_some() && c.closed())
    }

    fn send(&self, request: ControlRequest) {
        // The control channel drops for a full reader rather than block the loop; the plant
        // reads it every tick.
        let _ = self.ports.control.send(Header::default(), request);
    }

    fn note(&self, text: &str) {
        if self.plan.live {
            note!();
        }
        note!("{text}");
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

    /// The flight is over: answer the requests still open, and assemble the report.
    fn finish(self) -> anyhow::Result<FlightReport> {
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
        let controllers: Vec<ControllerRecord> = self
            .members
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
            .collect();
        let placement = self
            .members
            .iter()
            .filter(|m| m.generation.is_none_or(|g| g == FIRST_GENERATION))
            .filter_map(|m| Some((m.role.to_string(), m.granted.clone()?)))
            .collect();
        let monitor_segments: Vec<MonitorSegment> = self
            .members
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
            .collect();
        let plant = report_of(Role::Plant).and_then(RoleReport::into_plant);
        let unhandled_deaths = self.deaths.iter().filter(|d| !d.handled).count() as u64;
        // Whole: one segment, written without error, holding every sample of the plant's own
        // topics (the plant publishes `sensors` and `truth` every tick; a monitor that fell more
        // than its buffers behind lost some, which its report counts).
        let records_whole = monitor_segments.len() == 1
            && monitor_segments[0]
                .report
                .as_ref()
                .is_some_and(|r| r.record_error.is_none() && r.dropped.sensors == 0 && r.dropped.truth == 0);
        let outcome = match &plant {
            _ if self.interrupted => Outcome::Interrupted,
            None => Outcome::LostProcess,
            Some(_) if unhandled_deaths > 0 => Outcome::LostProcess,
            // Left on the safe command, the vehicle comes down and may leave its bounds: the
            // cause is the controller lost, not the control law.
            Some(p) if p.ended_on_safe_command => Outcome::LostProcess,
            Some(p) if p.divergence.is_some() => Outcome::Diverged,
            Some(_) if !records_whole => Outcome::RecordsIncomplete,
            Some(_) => Outcome::Completed,
        };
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
            outcome,
        })
    }
}

impl Member {
    fn new(role: Role, generation: Option<u64>, duty: Option<Duty>, program: Option<Program>, on_ready: OnReady, faults: &[Fault]) -> Self {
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
            exited_at: None,
            judged: false,
            killed_after_the_plant: false,
            garbage_told: false,
            planned_stops,
            resume_at: None,
            retire_by: None,
            killed_because: None,
            board: None,
            segment: 0,
            holds_clock: false,
            started_at_tick: 0,
        }
    }
}
