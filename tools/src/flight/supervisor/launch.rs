//! Starting processes: the start-up plan in dependency order, the arguments and faults each
//! process is started with, its controller setup, spawning it, and what follows once it
//! confirms it is ready or fails to (the lockstep clock held for a joining controller
//! included).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use graph::roles::{PlantArgs, ScheduledSwitch};
use graph::Config;
use runtime::clock::Mode;
use runtime::fault::Fault;
use runtime::pipeline::{BoardReader, ProgressOf, FIRST_GENERATION};
use runtime::placement::{Granted, Role};
use runtime::protocol::{ControlRequest, Loss, ReplyKind, RequestKind, SwapReply, AS_SOON_AS_READY};
use runtime::role::RoleArgs;
use runtime::supervise::ChildProcess;
use runtime::wire::Header;

use super::members::{Launch, Member, OnReady};
use super::{Supervisor, READY_TIMEOUT};
use crate::flight::{Duty, EventKind, FaultRole, FlightEvent, Program};

impl Supervisor<'_> {
    /// The start-up: the plant, which starts the clock once every other one is ready, the
    /// monitor, the observer and the controllers ([`Self::launch_start_up`] starts them,
    /// [`Self::start_clock_when_ready`] tells the plant).
    pub(super) fn plan_start_up(&mut self) {
        let plan = self.plan;
        let monitor = self.monitor_args();
        self.launches.push_back(Launch::Role(Role::Monitor, monitor));
        let observer = match &plan.play {
            Some(play) => vec!["--play".to_string(), play.log.display().to_string()],
            None => Vec::new(),
        };
        self.launches.push_back(Launch::Role(Role::Observer, observer));
        self.launches.push_back(Launch::Controller { generation: FIRST_GENERATION, program: plan.controller.clone(), duty: Duty::Active });
        let mut plant = PlantArgs {
            play: plan.play.clone(),
            pause_every: plan.pauses.as_ref().map(|p| p.every),
            // A lockstep flight watched live goes at the pace of its clock, so a viewer can follow.
            paced: plan.live_view.is_some() && plan.mode == runtime::clock::Mode::Lockstep,
            ..PlantArgs::default()
        };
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
        // Started first: its start (its simulator, its placement) is the longest of the
        // start-up's but the monitor's, and the clock waits for it.
        self.launches.push_front(Launch::Role(Role::Plant, plant.to_args()));
    }

    pub(super) fn take_generation(&mut self) -> u64 {
        let generation = self.next_generation;
        self.next_generation += 1;
        generation
    }

    /// Start the start-up's processes, if nothing failed: all at once, since none waits for
    /// another to start (each opens or creates the channels it uses, and iceoryx2 settles a
    /// creation raced by another process's). The plant, whose warm-up needs them all, opens its
    /// ports, says it is ready and waits for the supervisor's `StartClock`
    /// ([`Self::start_clock_when_ready`]).
    pub(super) fn launch_start_up(&mut self) {
        while let Some(launch) = self.launches.pop_front() {
            if self.start_failure.is_some() || self.interrupted {
                self.launches.clear();
                return;
            }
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
    }

    /// The clock starts once every process of the start-up, the plant included, has said it is
    /// ready (each subscribed to what it reads, so that tick 0 is everyone's) and nothing has
    /// failed or asked for the stop: the plant is told `StartClock`, and the requests that came
    /// during the start-up are taken now.
    pub(super) fn start_clock_when_ready(&mut self) {
        let start_up = || self.members.iter().filter(|m| m.on_ready == OnReady::StartNext);
        let ready = start_up().all(|m| m.ready_at.is_some()) && start_up().any(|m| m.role == Role::Plant);
        if self.clock_started.is_some() || !ready || !self.launches.is_empty() {
            return;
        }
        if self.start_failure.is_some() || self.interrupted || self.stop_sent {
            return;
        }
        self.clock_started = Some(Instant::now());
        self.send(ControlRequest::new(RequestKind::StartClock, 0));
        if let Err(error) = self.swap_requests() {
            self.note(&format!("the swap requests could not be read: {error:#}"));
        }
        if let Err(error) = self.set_requests() {
            self.note(&format!("the set requests could not be read: {error:#}"));
        }
        if let Err(error) = self.operate_requests() {
            self.note(&format!("the stop and fault requests could not be read: {error:#}"));
        }
        self.read_resources(Instant::now(), false);
    }

    /// The start-up as it went: when each of its processes was started and said it was ready,
    /// from the first one's start; None before anything was started.
    pub(super) fn start_up(&self) -> Option<crate::flight::StartUp> {
        let start_up: Vec<&super::members::Member> = self.members.iter().filter(|m| m.on_ready == OnReady::StartNext).collect();
        let began = start_up.first()?.spawned_at;
        let ms = |at: Instant| (at.duration_since(began).as_secs_f64() * 1e4).round() / 10.0;
        let processes: Vec<crate::flight::StartedProcess> = start_up
            .iter()
            .map(|m| crate::flight::StartedProcess { process: m.label(), started_ms: ms(m.spawned_at), ready_ms: m.ready_at.map(ms) })
            .collect();
        let clock_started_ms = self.clock_started.map(ms);
        Some(crate::flight::StartUp { clock_started_ms, processes })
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

    pub(super) fn start_role(&mut self, role: Role, extra: &[String]) -> anyhow::Result<()> {
        let faults = match role {
            Role::Plant => self.faults_of(FaultRole::Plant),
            Role::Observer => self.faults_of(FaultRole::Observer),
            Role::Monitor if self.monitors_started == 1 => self.faults_of(FaultRole::Monitor),
            _ => Vec::new(),
        };
        let args = self.role_args(role, &self.run_dir.join("config.toml"), 0, false, faults);
        let remote = self.plan.remote.as_ref().filter(|r| r.role == role.name());
        let own_plant = self.plan.plant.clone().filter(|_| role == Role::Plant);
        let mut command = match remote.map(|r| r.stand_in(&self.plan.executable)).or(own_plant) {
            // A role on another host: its stand-in here, with the role's own flags; or a plant
            // program of one's own.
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
    pub(super) fn write_setup(&self, generation: u64, program: &Program, config: &Config) -> anyhow::Result<PathBuf> {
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
        // Every change made in flight so far, on top of its gains (`kestrel set`).
        let mut setup = config.controller_setup(law);
        setup.gains = self.tuned_gains(&setup.gains)?;
        std::fs::write(&path, setup.to_toml()).with_context(|| format!("cannot write {}", path.display()))?;
        // What ran with the setup, for the flight log's record of the generation (an executable
        // of one's own is not its setup's law; `kestrel replay` takes its commands as logged).
        let program_path = graph::monitor::program_file(self.run_dir, generation);
        std::fs::write(&program_path, program.describe()).with_context(|| format!("cannot write {}", program_path.display()))?;
        Ok(path)
    }

    pub(super) fn start_controller(
        &mut self,
        generation: u64,
        program: &Program,
        duty: Duty,
        setup: &Path,
        on_ready: OnReady,
    ) -> anyhow::Result<()> {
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
        member.spawned_at = Instant::now();
        let label = member.label();
        let cores = self.start_cores.filter(|_| !self.flying());
        let child = ChildProcess::spawn_on(&mut command, &[], cores).with_context(|| format!("cannot start the {label} process"))?;
        self.members.push(member);
        self.children.push(child);
        Ok(())
    }

    /// The clock goes on once no joining controller holds it.
    pub(super) fn release_clock(&mut self, i: usize) {
        if std::mem::take(&mut self.members[i].holds_clock) && !self.members.iter().any(|m| m.holds_clock) {
            self.send(ControlRequest::new(RequestKind::ReleaseClock, self.members[i].generation.unwrap_or(0)));
        }
    }

    /// A started process did not become ready: it is killed; what follows depends on why it was
    /// started.
    pub(super) fn start_failed(&mut self, i: usize, why: String) {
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

    pub(super) fn became_ready(&mut self, i: usize, granted: Granted) {
        // After what follows (a new standby is set before the clock goes on).
        let release = self.members[i].holds_clock;
        let member = &mut self.members[i];
        member.ready_by = None;
        member.ready_at = Some(Instant::now());
        member.granted = Some(granted);
        let generation = member.generation.unwrap_or(0);
        match member.on_ready {
            OnReady::StartNext => self.start_clock_when_ready(),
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
}
