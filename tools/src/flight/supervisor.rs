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
use runtime::pipeline::{ControllerReport, TickReader, FIRST_GENERATION};
use runtime::placement::{Environment, Granted, Role};
use runtime::protocol::{
    AckKind, ControlAck, ControlRequest, ReplyKind, RequestKind, SwapReply, SwapRequest, AS_SOON_AS_READY, CONTROL, CONTROL_ACK,
    SWAP_REPLY, SWAP_REQUEST,
};
use runtime::role::{RoleArgs, RoleLine};
use runtime::supervise::{ChildLine, ChildProcess, Event, EventLoop};
use runtime::wire::Header;

use super::{ControllerRecord, Death, Duty, EventKind, FlightEvent, FlightPlan, FlightReport, Program};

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

/// What to do once a started process confirms it is ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OnReady {
    /// Part of the start-up: start the next in line.
    StartNext,
    /// A requested swap's shadow: ask the plant to switch as soon as it is ready.
    RequestSwap { request_id: u64 },
    /// A replacement standby: tell the plant.
    SetStandby,
}

/// A process to start.
#[derive(Debug, Clone)]
enum Launch {
    /// Monitor, observer or plant, with the role's own arguments.
    Role(Role, Vec<String>),
    /// A controller of a generation.
    Controller { generation: u64, program: Program, duty: Duty },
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
    report: Option<String>,
    exited_at: Option<Instant>,
    judged: bool,
    killed_after_the_plant: bool,
    garbage_told: bool,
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
    deaths: Vec<Death>,
    events: Vec<FlightEvent>,
    stop_sent: bool,
    interrupted: bool,
    plant_ended: Option<Instant>,
    status: Option<Status>,
    last_live: Instant,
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
        deaths: Vec::new(),
        events: Vec::new(),
        stop_sent: false,
        interrupted: false,
        plant_ended: None,
        status: None,
        last_live: Instant::now(),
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
                Event::Signal(_) => supervisor.interrupted = true,
                Event::Readable(token) if token == acks_token => supervisor.acknowledgements()?,
                Event::Readable(token) if token == requests_token => supervisor.swap_requests()?,
                Event::Readable(_) => {}
            }
        }
        supervisor.housekeeping()?;
    }
    if plan.live {
        eprintln!();
    }
    supervisor.finish()
}

impl Supervisor<'_> {
    // -----------------------------------------------------------------------------------------
    // Starting processes
    // -----------------------------------------------------------------------------------------

    /// The start-up, in dependency order: monitor, observer, the controllers, then the plant,
    /// which starts the clock.
    fn plan_start_up(&mut self) {
        let plan = self.plan;
        self.launches.push_back(Launch::Role(Role::Monitor, Vec::new()));
        self.launches.push_back(Launch::Role(Role::Observer, Vec::new()));
        self.launches.push_back(Launch::Controller { generation: FIRST_GENERATION, program: plan.controller.clone(), duty: Duty::Active });
        let mut plant = PlantArgs::default();
        if let Some(standby) = plan.standby {
            let generation = self.take_generation();
            self.launches.push_back(Launch::Controller { generation, program: Program::Law(standby), duty: Duty::Standby });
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

    /// The role arguments of a process of this run.
    fn role_args(&self, role: Role, config: &Path, generation: u64, following: bool) -> RoleArgs {
        RoleArgs {
            run_id: self.run_id.to_string(),
            mode: self.plan.mode,
            wait: self.plan.config.runtime.wait,
            config: config.to_path_buf(),
            run_dir: self.run_dir.to_path_buf(),
            placement: *self.plan.placement.get(role),
            generation,
            following,
        }
    }

    fn start_role(&mut self, role: Role, extra: &[String]) -> anyhow::Result<()> {
        let args = self.role_args(role, &self.run_dir.join("config.toml"), 0, false);
        let mut command = Command::new(&self.plan.executable);
        command.args(["role", role.name()]).args(args.to_args()).args(extra);
        self.spawn(command, Member::new(role, None, None, None, OnReady::StartNext))
    }

    /// Write the setup of controller `generation` running `program` from `config`: what it
    /// builds itself from (an executable of one's own is told the flight's law).
    fn write_setup(&self, generation: u64, program: &Program, config: &Config) -> anyhow::Result<PathBuf> {
        let path = self.run_dir.join(format!("controller-{generation}.toml"));
        let law = match program {
            Program::Law(law) => *law,
            Program::Exec(_) => self.plan.law,
        };
        std::fs::write(&path, config.controller_setup(law).to_toml()).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }

    fn start_controller(&mut self, generation: u64, program: &Program, duty: Duty, setup: &Path, on_ready: OnReady) -> anyhow::Result<()> {
        let args = self.role_args(Role::Controller, setup, generation, duty != Duty::Active);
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
        self.spawn(command, Member::new(Role::Controller, Some(generation), Some(duty), Some(program.clone()), on_ready))
    }

    fn spawn(&mut self, mut command: Command, member: Member) -> anyhow::Result<()> {
        let label = member.label();
        let child = ChildProcess::spawn(&mut command).with_context(|| format!("cannot start the {label} process"))?;
        self.members.push(member);
        self.children.push(child);
        Ok(())
    }

    /// A started process did not become ready: it is killed; what follows depends on why it was
    /// started.
    fn start_failed(&mut self, i: usize, why: String) {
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
            }
            OnReady::SetStandby => {
                let tick = self.ports.ticks.tick();
                self.note(&format!("tick {tick}: the replacement standby did not start: {message}"));
                self.events.push(FlightEvent::new(tick, EventKind::RestartFailed, message, generation));
            }
        }
    }

    fn became_ready(&mut self, i: usize, granted: Granted) {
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
            }
            OnReady::StartNext => self.launch_next(),
            OnReady::RequestSwap { request_id } => {
                self.send(ControlRequest::swap_at(generation, AS_SOON_AS_READY, 0));
                self.pending.insert(generation, request_id);
            }
            OnReady::SetStandby => {
                let program = member.program.as_ref().map_or_else(String::new, Program::describe);
                self.send(ControlRequest::new(RequestKind::SetStandby, generation));
                self.note(&format!("tick {}: restarting {program} as the standby, generation {generation}", self.ports.ticks.tick()));
            }
        }
    }

    /// Bring a controller running `program` up as the new standby; the plant is told once it is
    /// ready.
    fn bring_up_standby(&mut self, program: Program) {
        let generation = self.take_generation();
        let started = self
            .write_setup(generation, &program, &self.plan.config)
            .and_then(|setup| self.start_controller(generation, &program, Duty::Standby, &setup, OnReady::SetStandby));
        if let Err(error) = started {
            let tick = self.ports.ticks.tick();
            self.note(&format!("tick {tick}: the replacement standby did not start: {error:#}"));
            self.events.push(FlightEvent::new(tick, EventKind::RestartFailed, format!("{error:#}"), generation));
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
            ChildLine::Role(RoleLine::Report(text)) => self.members[i].report = Some(text),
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
            self.judge(i);
        }
    }

    fn exited(&mut self, i: usize) {
        self.members[i].exited_at = Some(Instant::now());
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

    /// A process has ended: without its report, or with a failure, it is a death.
    fn judge(&mut self, i: usize) {
        let member = &mut self.members[i];
        if member.judged {
            return;
        }
        member.judged = true;
        let status = self.children[i].exit().expect("judged after its exit");
        if status.success() && member.report.is_some() {
            return;
        }
        // The plant handles a controller's death: failover to the standby, or hold and then the
        // safe command.
        let generation = member.generation;
        let death = Death {
            role: member.role.to_string(),
            generation,
            tick: self.ports.ticks.tick(),
            status: status.to_string(),
            handled: generation.is_some(),
        };
        self.deaths.push(death);
        // Its ports go from every channel: a writer that delivers to every reader (lockstep)
        // must not wait on the dead one's full buffer.
        self.ports.node.clean_dead_nodes();
        if let Some(generation) = generation {
            self.controller_lost(generation);
        }
    }

    /// A controller process ended without its report.
    fn controller_lost(&mut self, generation: u64) {
        // The plant fails over at once on a death it is told of; it ignores the notice for a
        // generation that is not active.
        self.send(ControlRequest::new(RequestKind::ControllerDied, generation));
        let program = self.program_of(generation);
        let restart = self.plan.restart && !self.stop_sent;
        if self.standby == Some(generation) {
            // A dead standby cannot take over: the plant must not wait for it.
            self.standby = None;
            self.send(ControlRequest::new(RequestKind::SetStandby, 0));
            if let (true, Some(program)) = (restart, program) {
                self.bring_up_standby(program);
            }
        } else if generation == self.active && self.standby.is_none() && restart {
            // No standby: the replacement becomes the standby, and the plant, on the safe
            // command by then, fails over to it as soon as it answers.
            if let Some(program) = program {
                self.bring_up_standby(program);
            }
        }
    }

    fn program_of(&self, generation: u64) -> Option<Program> {
        self.members.iter().find(|m| m.generation == Some(generation)).and_then(|m| m.program.clone())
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
            AckKind::RolledBackNotReady | AckKind::RolledBackDisagreed | AckKind::RolledBackNonFinite => Some(EventKind::Rollback),
            AckKind::FailedOver => Some(EventKind::Failover),
            AckKind::SafeCommand => Some(EventKind::SafeCommand),
            AckKind::StandbySet => Some(EventKind::Standby),
            AckKind::Refused => Some(EventKind::Refused),
        };
        let mut event = event_kind.map(|k| FlightEvent::new(ack.tick, k, name, generation));
        match kind {
            AckKind::Swapped | AckKind::RolledBackNotReady | AckKind::RolledBackDisagreed | AckKind::RolledBackNonFinite => {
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
                self.send(ControlRequest::new(RequestKind::StopController, retired));
            }
            AckKind::FailedOver => {
                if let Some(event) = &mut event {
                    event.previous_generation = Some(previous);
                    event.consecutive_misses = Some(ack.count);
                }
                self.active = generation;
                self.standby = None;
                // The old active controller, if it still runs, is retired.
                self.send(ControlRequest::new(RequestKind::StopController, previous));
            }
            AckKind::SafeCommand => {
                if let Some(event) = &mut event {
                    event.consecutive_misses = Some(ack.count);
                }
            }
            AckKind::StandbySet => self.standby = (generation != 0).then_some(generation),
            AckKind::Refused => self.send(ControlRequest::new(RequestKind::StopController, generation)),
            AckKind::Scheduled => {}
        }
        if kind != AckKind::Scheduled {
            let of = if generation > 0 { format!(" (generation {generation})") } else { String::new() };
            self.note(&format!("tick {}: {name}{of}", ack.tick));
        }
        if let Some(&request_id) = self.pending.get(&generation) {
            if let Some(reply) = ReplyKind::of_ack(kind) {
                let _ =
                    self.ports.replies.send(Header::default(), SwapReply::new(request_id, reply, generation, ack.tick, ack.value, name));
                if kind != AckKind::Scheduled {
                    self.pending.remove(&generation);
                }
            }
        }
        if kind == AckKind::FailedOver && self.plan.restart {
            // The dead one's program comes back as the new standby.
            if let Some(program) = self.program_of(previous) {
                self.bring_up_standby(program);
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
                continue;
            }
            self.start_requested_swap(&request)?;
        }
        Ok(())
    }

    /// Carry out a swap request: check it, start the new controller as a shadow; once it is
    /// ready the plant is asked to switch as soon as the shadow can be. What cannot start is
    /// answered at once and changes nothing.
    fn start_requested_swap(&mut self, request: &SwapRequest) -> anyhow::Result<()> {
        let generation = self.take_generation();
        let fail = |message: &str| SwapReply::new(request.request_id, ReplyKind::FailedToStart, generation, 0, 0.0, message);
        let (law, exec) = (request.law(), request.exec());
        let program = match (LawKind::parse(&law), exec.is_empty()) {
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
        for i in 0..self.members.len() {
            if self.members[i].ready_by.is_some_and(|by| now >= by) {
                self.start_failed(i, format!("did not confirm it was ready within {} s", READY_TIMEOUT.as_secs()));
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
            self.stop_sent = true;
            self.launches.clear();
            if plant_flying {
                // Stop the clock first; the plant's STOP then ends every other role.
                self.send(ControlRequest::new(RequestKind::Stop, 0));
            } else {
                // Nothing is flying yet: nothing could tell the others to end.
                for child in &mut self.children {
                    child.kill();
                }
            }
        }
        if let Some(p) = plant.filter(|p| !self.alive(*p)) {
            self.after_the_plant(p, now);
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
            if !self.alive(i) {
                continue;
            }
            let member = &self.members[i];
            let unreachable = now.duration_since(ended) >= END_GRACE
                || (observer_failed && member.generation.is_some())
                || (self.members[plant].judged && !plant_reported);
            if unreachable {
                eprintln!(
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
    fn next_deadline(&self) -> Option<Instant> {
        let ready = self.members.iter().filter_map(|m| m.ready_by);
        let grace = self.plant_ended.map(|at| at + END_GRACE);
        let output = self
            .members
            .iter()
            .zip(&self.children)
            .filter(|(_, child)| !child.closed())
            .filter_map(|(m, _)| m.exited_at.map(|at| at + OUTPUT_AFTER_EXIT));
        let live = self.plan.live.then(|| self.last_live + LIVE_EVERY);
        ready.chain(grace).chain(output).chain(live).min()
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
            eprintln!();
        }
        eprintln!("{text}");
    }

    fn show_status(&self) {
        if let Some(s) = &self.status {
            eprint!(
                "\rtick {:>7}  misses {} (platform {}, runtime {})  end-to-end p99 {:>7.1} µs  position error {:.4} m   ",
                s.tick,
                s.misses,
                s.platform_misses,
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
                    pid: child.pid(),
                    exit: child.exit().map(|s| s.to_string()),
                    killed_after_the_plant_ended: m.killed_after_the_plant,
                    garbage_lines: child.garbage(),
                    report: m.report.as_deref().and_then(|r| serde_json::from_str(r).ok()),
                })
            })
            .collect();
        let placement = self
            .members
            .iter()
            .filter(|m| m.generation.is_none_or(|g| g == FIRST_GENERATION))
            .filter_map(|m| Some((m.role.to_string(), m.granted.clone()?)))
            .collect();
        fn parse<T: serde::de::DeserializeOwned>(text: Option<String>) -> Option<T> {
            text.and_then(|text| serde_json::from_str(&text).ok())
        }
        let scenario = self.plan.config.scenario();
        Ok(FlightReport {
            run_id: self.run_id.to_string(),
            scenario: self.plan.config.scenario.name.clone(),
            controller: self.plan.controller.describe(),
            wind: scenario.wind_speed,
            seed: self.plan.config.seed,
            duration: scenario.duration,
            mode: self.plan.mode,
            supervisor_pid: std::process::id(),
            interrupted: self.interrupted,
            unhandled_deaths: self.deaths.iter().filter(|d| !d.handled).count() as u64,
            deaths: self.deaths,
            plant: parse::<PlantReport>(report_of(Role::Plant)),
            observer: parse::<ObserverReport>(report_of(Role::Observer)),
            controller_process: parse::<ControllerReport>(report_of(Role::Controller)),
            controllers,
            active_generation: self.active,
            events: self.events,
            monitor: parse::<MonitorReport>(report_of(Role::Monitor)),
            placement,
            namespace_leftovers: Vec::new(),
            environment: Environment::capture(),
        })
    }
}

impl Member {
    fn new(role: Role, generation: Option<u64>, duty: Option<Duty>, program: Option<Program>, on_ready: OnReady) -> Self {
        Self {
            role,
            generation,
            duty,
            program,
            ready_by: Some(Instant::now() + READY_TIMEOUT),
            on_ready,
            granted: None,
            report: None,
            exited_at: None,
            judged: false,
            killed_after_the_plant: false,
            garbage_told: false,
        }
    }
}
