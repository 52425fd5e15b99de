//! The role processes' loops (ARCHITECTURE 1, 3): plant, observer and controller, each in its
//! own process, exchanging `sensors`, `truth`, `estimate` and `command` over iceoryx2. The
//! step functions are the same as `inprocess`, so `lockstep` reproduces its truth digest bit
//! for bit. The per-tick code here only moves data: it receives by tick, steps, publishes.

use std::time::Duration;

use controller::{Controller, LawKind};
use observer::DisturbanceObserver;
use plant::State;

use crate::clock::{monotonic_ns, set_minimal_timer_slack, sleep_until_ns};
use crate::config::Config;
use crate::inbox::{Inbox, Resolution, SwapDecision};
use crate::inprocess::{nominal_model, Divergence, Loop, RunError, RunRules};
use crate::scenario::Scenario;
use crate::ipc::{IpcError, Namespace, Receiver, Sender, WaitLimit, WaitStrategy};
use crate::messages::{CommandMessage, Control, Estimate, Header, Sensors, Truth};

/// How the plant keeps time (ARCHITECTURE 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// On the wall clock with a command deadline.
    Realtime,
    /// As fast as the loop allows; the plant waits for every command.
    Lockstep,
}

impl Mode {
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "realtime" => Some(Self::Realtime),
            "lockstep" => Some(Self::Lockstep),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// A role could not continue.
#[derive(Debug, thiserror::Error)]
pub enum RoleError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("lockstep watchdog: no {what} for tick {tick} within {seconds} s (is a peer hung or dead?)")]
    Watchdog { what: &'static str, tick: u64, seconds: u64 },
    #[error("the swap to generation {generation} at tick {tick} cannot be scheduled: another swap is due at that tick, the generation is in use, or more than {max} are pending", max = crate::inbox::MAX_SHADOWS)]
    Schedule { generation: u64, tick: u64 },
}

thread_local! {
    static HOT_PATH: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether this thread is inside a role's per-tick loop. A counting allocator reads it to prove
/// that the real-time path allocates nothing (tests/tests/allocation.rs).
pub fn in_hot_path() -> bool {
    HOT_PATH.with(|h| h.get())
}

/// Marks the per-tick loop of a role for as long as it lives.
struct HotPath;

impl HotPath {
    fn enter() -> Self {
        HOT_PATH.with(|h| h.set(true));
        Self
    }
}

impl Drop for HotPath {
    fn drop(&mut self) {
        HOT_PATH.with(|h| h.set(false));
    }
}

/// Lockstep: a peer silent this long is an error, not a wait.
pub const WATCHDOG: Duration = Duration::from_secs(5);

/// Counts of inputs that were not the expected tick (ARCHITECTURE 2: read by tick).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceCounts {
    /// Ticks skipped.
    pub gaps: u64,
    /// The same tick twice.
    pub duplicates: u64,
    /// A tick older than the one expected.
    pub stale: u64,
}

impl SequenceCounts {
    /// Account `tick` against `expected`; true when it is the expected one.
    pub(crate) fn account(&mut self, tick: u64, expected: u64) -> bool {
        if tick == expected {
            true
        } else if tick + 1 == expected {
            self.duplicates += 1;
            false
        } else if tick < expected {
            self.stale += 1;
            false
        } else {
            self.gaps += tick - expected;
            false
        }
    }
}

/// Commands the plant refused, by reason (ARCHITECTURE 6).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Refusals {
    pub non_finite: u64,
    pub inactive_generation: u64,
    /// Of the active generation, but not for the current tick.
    pub wrong_tick: u64,
}

impl Refusals {
    pub fn total(&self) -> u64 {
        self.non_finite + self.inactive_generation + self.wrong_tick
    }
}

/// The generation whose commands the plant applies; the supervisor alone changes it
/// (ARCHITECTURE 6). This is the first controller's.
pub const FIRST_GENERATION: u64 = 1;

/// What the plant process reports at the end of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantReport {
    pub ticks: u64,
    pub truth_digest: String,
    pub command_digest: String,
    pub divergence: Option<Divergence>,
    /// Realtime: ticks whose command was not there by the budget (the last one was held).
    pub misses: u64,
    /// Misses whose plant wake-up was already later than the budget.
    pub platform_misses: u64,
    /// Commands refused at the plant, never applied (ARCHITECTURE 6).
    pub refused: Refusals,
    pub sequence: SequenceCounts,
    /// The supervisor asked the plant to stop the clock early (Ctrl-C, SIGTERM, a dead peer).
    pub stopped_early: bool,
    /// Every switch decision, in order (at most [`MAX_SWAPS`]).
    pub swaps: [Option<SwapDecision>; MAX_SWAPS],
    /// (tick, generation) of the first failover to a standby, if one happened (every one is
    /// acknowledged on `control_ack`).
    pub failover: Option<(u64, u64)>,
    /// Ticks on which the last command was held after a miss.
    pub held_ticks: u64,
    /// Ticks on which the safe command was applied, and the first of them.
    pub safe_command_ticks: u64,
    pub safe_command_from: Option<u64>,
}

/// Swap decisions a plant report holds.
pub const MAX_SWAPS: usize = 8;

/// A switch the plant knows before it starts the clock (`kestrel fly --swap-at`): exact in
/// every mode, since no message has to race the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScheduledSwitch {
    pub generation: u64,
    pub tick: u64,
}

/// The plant role: owns time and the truth.
pub fn run_plant(
    config: &Config,
    law: LawKind,
    scheduled: &[ScheduledSwitch],
    standby: Option<u64>,
    run_id: &str,
    mode: Mode,
    ready: impl FnOnce(),
) -> Result<PlantReport, RoleError> {
    let swap = config.swap;
    let Loop { scenario, mut plant, .. } = Loop::new(config, law)?;
    let mut rules = RunRules::new(config, &scenario);
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node("plant")?;
    let lockstep = mode == Mode::Lockstep;
    let sensors = Sender::<Sensors>::new(&node, run_id, "sensors", lockstep)?;
    let truth = Sender::<Truth>::new(&node, run_id, "truth", lockstep)?;
    let commands = Receiver::<CommandMessage>::new(&node, run_id, "command")?;
    let control = Receiver::<Control>::polling(&node, run_id, "control")?;
    let acks = Sender::<Control>::new(&node, run_id, "control_ack", false)?;
    set_minimal_timer_slack();
    let period_ns = (config.plant.dt * 1e9).round() as u64;
    let budget_ns = crate::clock::budget_ns(period_ns);
    let mut report = PlantReport {
        ticks: 0,
        truth_digest: String::new(),
        command_digest: String::new(),
        divergence: None,
        misses: 0,
        platform_misses: 0,
        refused: Refusals::default(),
        sequence: SequenceCounts::default(),
        stopped_early: false,
        swaps: [None; MAX_SWAPS],
        failover: None,
        held_ticks: 0,
        safe_command_ticks: 0,
        safe_command_from: None,
    };
    let mut inbox = Inbox::new(FIRST_GENERATION, swap.shadow_commands, swap.tolerance);
    inbox.standby = standby;
    let allowed_misses = config.failover.misses;
    let safe = CommandMessage {
        thrusts: [if config.failover.safe_thrust > 0.0 {
            config.failover.safe_thrust
        } else {
            config.vehicle.hover_thrust(1.0)
        }; 4],
        ..CommandMessage::default()
    };
    let mut on_safe_command = false;
    for switch in scheduled {
        let request = Control { kind: Control::SWAP_AT, generation: switch.generation, tick: switch.tick, ..Control::default() };
        if inbox.schedule(&request, 0).is_err() {
            return Err(RoleError::Schedule { generation: switch.generation, tick: switch.tick });
        }
    }
    let mut swaps = 0;
    // Connect every port to processes that came or went: before the clock starts, so that tick
    // 0 maps no one's memory, and in each tick's slack before the next wake (a controller
    // joining or leaving mid-flight), so that no deadline pays for it.
    let connect = || -> Result<(), RoleError> {
        for port in [sensors.update_connections(), truth.update_connections(), acks.update_connections()] {
            port?;
        }
        commands.update_connections()?;
        control.update_connections()?;
        Ok(())
    };
    ready();
    warm_up(&sensors, &commands, config.runtime.wait)?;
    connect()?;
    let start_ns = monotonic_ns() + 2 * period_ns;
    let mut last_command: Option<CommandMessage> = None;
    let mut last_applied = [0.0; 4];
    let mut applied_filter_state = [0.0; 4];
    let mut previous_receive_ns = 0;
    let mut previous_flags = 0;
    let mut tick = 0;
    // Start-up ends with the first tick: by then every port has connected.
    let mut hot: Option<HotPath> = None;
    while tick < rules.end_tick() {
        // A shared-memory read, no syscall: the supervisor's stop request (ARCHITECTURE 7).
        while let Some((_, request)) = control.try_receive()? {
            let answer = match request.kind {
                Control::STOP => {
                    report.stopped_early = true;
                    None
                }
                Control::SWAP_AT => match inbox.schedule(&request, tick) {
                    Ok(Some(switch_tick)) => Some(Control { kind: Control::SCHEDULED, tick: switch_tick, ..request }),
                    // Acknowledged once the shadow is ready and its tick is named.
                    Ok(None) => None,
                    Err(_) => Some(Control { kind: Control::REFUSED, tick, ..request }),
                },
                Control::CONTROLLER_DIED => {
                    inbox.controller_died(request.generation);
                    None
                }
                Control::SET_STANDBY => Some(match inbox.set_standby(request.generation) {
                    Ok(()) => Control { kind: Control::STANDBY_SET, tick, ..request },
                    Err(_) => Control { kind: Control::REFUSED, tick, ..request },
                }),
                _ => None,
            };
            if let Some(answer) = answer {
                acks.send(Header { tick, ..Header::default() }, answer)?;
            }
        }
        inbox.begin(tick);
        if report.stopped_early {
            break;
        }
        let scheduled_ns = if lockstep { 0 } else { start_ns + tick * period_ns };
        if !lockstep {
            sleep_until_ns(scheduled_ns);
        }
        let wake_ns = monotonic_ns();
        if let Some(diverged) = rules.check_state(&plant) {
            report.divergence = Some(diverged);
            break;
        }
        let sample = plant.sample().map_err(RunError::from)?;
        let header = Header {
            tick,
            sim_time: sample.time,
            flags: previous_flags,
            scheduled_ns,
            wake_ns,
            previous_receive_ns,
            ..Header::default()
        };
        let d = &sample.disturbance;
        truth.send(
            header,
            Truth {
                state: sample.truth.to_array(),
                disturbance: [d.translational.x, d.translational.y, d.translational.z, d.angular.x, d.angular.y, d.angular.z],
                ground_effect: sample.ground_effect,
                on_ground: u64::from(sample.on_ground),
            },
        )?;
        sensors.send(
            header,
            Sensors { measured: sample.measured.to_array(), applied_thrusts: sample.applied_thrusts, applied_filter_state },
        )?;
        let deadline_ns = scheduled_ns + budget_ns;
        let deadline_of = |k: u64| start_ns + k * period_ns + budget_ns;
        receive_command(&commands, config.runtime.wait, &mut inbox, tick, lockstep, deadline_ns, deadline_of)?;
        if let Some((generation, switch_tick)) = inbox.take_newly_scheduled() {
            let ack = Control { kind: Control::SCHEDULED, generation, tick: switch_tick, ..Control::default() };
            acks.send(Header { tick, ..Header::default() }, ack)?;
        }
        if inbox.switching() {
            if let Some((_, decision)) = inbox.decide() {
                let ack = Control {
                    kind: decision.outcome,
                    generation: decision.generation,
                    tick: decision.tick,
                    value: decision.max_difference,
                    count: decision.consecutive,
                };
                acks.send(Header { tick, ..Header::default() }, ack)?;
                if swaps < MAX_SWAPS {
                    report.swaps[swaps] = Some(decision);
                    swaps += 1;
                }
            }
        }
        let receive_ns = monotonic_ns();
        let mut flags = 0;
        // After a switch decision the inbox's current command is the chosen one. A plant that
        // woke after the budget gave no controller its chance: that miss is the platform's.
        let resolution = inbox.resolve(allowed_misses, wake_ns > deadline_ns);
        let command = match resolution {
            Resolution::Served(command) => {
                on_safe_command = false;
                last_command = Some(command);
                command
            }
            Resolution::FailedOver { command, generation, misses } => {
                // ARCHITECTURE 6: on the M-th consecutive miss, or once the active is reported
                // dead, the standby takes over at once.
                let ack = Control { kind: Control::FAILED_OVER, generation, tick, count: misses, ..Control::default() };
                acks.send(Header { tick, ..Header::default() }, ack)?;
                report.failover.get_or_insert((tick, generation));
                on_safe_command = false;
                last_command = Some(command);
                command
            }
            Resolution::Hold | Resolution::Safe => {
                report.misses += 1;
                flags |= Header::MISSED_PREVIOUS;
                if wake_ns > deadline_ns {
                    report.platform_misses += 1;
                    flags |= Header::PLATFORM_MISS_PREVIOUS;
                }
                if resolution == Resolution::Safe {
                    if !on_safe_command {
                        let ack = Control { kind: Control::SAFE_COMMAND, tick, count: allowed_misses, ..Control::default() };
                        acks.send(Header { tick, ..Header::default() }, ack)?;
                        report.safe_command_from.get_or_insert(tick);
                    }
                    on_safe_command = true;
                    report.safe_command_ticks += 1;
                    // The safe thrusts with the last command's references and filter state: the
                    // references are still what the flight tracks (and what the divergence rule
                    // and the monitor measure against), not the origin.
                    CommandMessage { thrusts: safe.thrusts, saturated: 0, ..last_command.unwrap_or(safe) }
                } else {
                    report.held_ticks += 1;
                    // Hold command[k-1] (ARCHITECTURE 3); before any command, hover as started.
                    last_command.unwrap_or(CommandMessage { thrusts: sample.applied_thrusts, ..CommandMessage::default() })
                }
            }
        };
        if let Some(diverged) = rules.check(&sample, &command.to_command()) {
            report.divergence = Some(diverged);
            break;
        }
        last_applied = plant.apply(&command.thrusts);
        applied_filter_state = command.filter_state;
        rules.after_apply(&plant);
        connect()?;
        // What only the plant knows of command[k] travels in its next message.
        previous_flags = flags;
        previous_receive_ns = receive_ns;
        tick += 1;
        hot.get_or_insert_with(HotPath::enter);
    }
    drop(hot);
    let stop = Header {
        tick,
        sim_time: plant.time(),
        flags: Header::STOP | previous_flags,
        previous_receive_ns,
        ..Header::default()
    };
    sensors.send(stop, Sensors { applied_thrusts: last_applied, ..Sensors::default() })?;
    truth.send(stop, Truth::default())?;
    report.refused = inbox.refused;
    report.sequence = inbox.sequence;
    report.ticks = tick;
    report.truth_digest = plant.truth_digest().hex();
    report.command_digest = plant.command_digest().hex();
    Ok(report)
}

/// Rounds of the warm-up before the clock starts.
const WARMUP_ROUNDS: u64 = 10;

/// Send warm-up sensors through the chain and wait for each warm-up command (ARCHITECTURE 7:
/// the whole graph confirms it is connected before the plant starts the clock). Each role
/// updates the connections of all its ports while it answers the warm-up: a port first used at
/// tick 0 (a polled one) would otherwise connect, and map its writer's segments, in tick 0.
fn warm_up(sensors: &Sender<Sensors>, commands: &Receiver<CommandMessage>, wait: WaitStrategy) -> Result<(), RoleError> {
    for round in 0..WARMUP_ROUNDS {
        sensors.send(Header { tick: round, flags: Header::WARMUP, ..Header::default() }, Sensors::default())?;
        let started = monotonic_ns();
        'wait: loop {
            while let Some((header, _)) = commands.try_receive()? {
                if header.is_warmup() && header.tick == round {
                    break 'wait;
                }
            }
            commands.wait_for_input(wait, WaitLimit::For(WATCHDOG))?;
            if monotonic_ns() - started >= WATCHDOG.as_nanos() as u64 {
                return Err(RoleError::Watchdog { what: "warm-up command", tick: round, seconds: WATCHDOG.as_secs() });
            }
        }
    }
    Ok(())
}

/// Receive until the inbox has command[k] (and, at a switch tick, the shadow's): lockstep
/// waits for it (with the watchdog; a missing shadow candidate only waits [`CANDIDATE_WAIT`]
/// and then rolls the swap back); realtime waits until the deadline with `ppoll` on the
/// listener and leaves the miss to the caller.
fn receive_command(
    commands: &Receiver<CommandMessage>,
    wait: WaitStrategy,
    inbox: &mut Inbox,
    tick: u64,
    lockstep: bool,
    deadline_ns: u64,
    deadline_of: impl Fn(u64) -> u64,
) -> Result<(), RoleError> {
    let started = monotonic_ns();
    loop {
        while let Some((header, command)) = commands.try_receive()? {
            let on_time = lockstep || header.publish_ns <= deadline_of(header.tick);
            inbox.receive(&header, &command, on_time);
        }
        if inbox.complete() {
            return Ok(());
        }
        if lockstep {
            let waited = monotonic_ns() - started;
            if inbox.current().is_some() && waited >= CANDIDATE_WAIT.as_nanos() as u64 {
                return Ok(());
            }
            // A standby answered and the active did not: count a miss (M of them fail over).
            if inbox.current().is_none() && inbox.standby_ready() && waited >= FAILOVER_WAIT.as_nanos() as u64 {
                return Ok(());
            }
            if waited >= WATCHDOG.as_nanos() as u64 {
                return Err(RoleError::Watchdog { what: "command", tick, seconds: WATCHDOG.as_secs() });
            }
            commands.wait_for_input(wait, WaitLimit::For(if inbox.current().is_some() || inbox.standby_ready() { POLL_SLICE } else { WATCHDOG }))?;
        } else {
            if monotonic_ns() >= deadline_ns {
                return Ok(());
            }
            commands.wait_for_input(wait, WaitLimit::UntilNs(deadline_ns))?;
        }
    }
}

/// Lockstep: how long the plant waits for the active controller when the standby has answered
/// before it counts a miss. Lockstep promises the in-process digest, so a slow machine must
/// never pass for a dead controller: a full second (20 ms was seen to be crossed under a
/// loaded test run, which held a tick and changed the digest).
pub const FAILOVER_WAIT: Duration = Duration::from_secs(1);

/// Lockstep: the slice a wait lasts while a shadow's or the active controller's command is
/// still due and another has arrived.
const POLL_SLICE: Duration = Duration::from_millis(20);

/// Lockstep: how long the plant waits for a shadow's command at its switch tick.
pub const CANDIDATE_WAIT: Duration = Duration::from_secs(1);

/// The observer role: sensors in, estimate out.
pub fn run_observer(config: &Config, run_id: &str, mode: Mode, ready: impl FnOnce()) -> Result<SequenceCounts, RoleError> {
    let mut observer = DisturbanceObserver::new(&config.observer, nominal_model(config), config.plant.dt);
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node("observer")?;
    let sensors = Receiver::<Sensors>::new(&node, run_id, "sensors")?;
    let estimates = Sender::<Estimate>::new(&node, run_id, "estimate", mode == Mode::Lockstep)?;
    let mut counts = SequenceCounts::default();
    let mut expected = 0;
    // In each warm-up round, so that tick 0 maps nothing (see `warm_up`), and in each tick's
    // slack, so that a newcomer's connection costs no deadline (see the plant).
    let connect = || -> Result<(), RoleError> {
        estimates.update_connections()?;
        sensors.update_connections()?;
        Ok(())
    };
    ready();
    let mut hot: Option<HotPath> = None;
    loop {
        while let Some((header, message)) = sensors.try_receive()? {
            if header.is_stop() {
                estimates.send(header, Estimate::default())?;
                return Ok(counts);
            }
            if header.is_warmup() {
                estimates.send(header, Estimate::default())?;
                connect()?;
                continue;
            }
            let receive_ns = monotonic_ns();
            counts.account(header.tick, expected);
            let estimate = observer.update(&State::from_array(&message.measured), &message.applied_thrusts);
            estimates.send(Header { receive_ns, ..header }, Estimate { disturbance: estimate })?;
            connect()?;
            expected = header.tick + 1;
            hot.get_or_insert_with(HotPath::enter);
        }
        sensors.wait_for_input(config.runtime.wait, WaitLimit::Forever)?;
    }
}

/// The controller role: sensors and estimate in, command out, with its generation.
/// A controller started as a shadow or standby (`following`) is not the one the plant applies:
/// before each step it adopts the shared state of the command the plant applied over the
/// previous step (carried in `sensors`), so that whenever it takes over it starts exactly where
/// the controller the plant followed stands (ARCHITECTURE 6). It stops following when the
/// plant acknowledges that its generation is active (a switch or a failover).
pub fn run_controller(
    config: &Config,
    law: LawKind,
    generation: u64,
    following: bool,
    fault: Option<Fault>,
    run_id: &str,
    mode: Mode,
    ready: impl FnOnce(),
) -> Result<SequenceCounts, RoleError> {
    let trajectory = Scenario::resolve(config).trajectory;
    let mut controller =
        Controller::new(config.controller.law(law), &config.controller, trajectory, nominal_model(config), config.plant.dt);
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node(&format!("controller-{generation}"))?;
    // Woken by estimate[k], which follows sensors[k]: sensors is only polled.
    let sensors = Receiver::<Sensors>::polling(&node, run_id, "sensors")?;
    let estimates = Receiver::<Estimate>::new(&node, run_id, "estimate")?;
    let commands = Sender::<CommandMessage>::new(&node, run_id, "command", mode == Mode::Lockstep)?;
    let control = Receiver::<Control>::polling(&node, run_id, "control")?;
    let acks = Receiver::<Control>::polling(&node, run_id, "control_ack")?;
    // Connect every port: before `ready` (which moves the process to the real-time core) for a
    // controller joining a running flight, whose writers exist already, so that mapping their
    // segments is done on the core it started on; and in each warm-up round for the first
    // ones, whose writers come after them, so that tick 0 maps nothing.
    let connect = || -> Result<(), RoleError> {
        for port in [commands.update_connections(), estimates.update_connections(), sensors.update_connections()] {
            port?;
        }
        for port in [control.update_connections(), acks.update_connections()] {
            port?;
        }
        Ok(())
    };
    connect()?;
    let mut following = following;
    let mut counts = SequenceCounts::default();
    let mut latest_sensors: Option<(Header, Sensors)> = None;
    ready();
    let mut hot: Option<HotPath> = None;
    loop {
        while let Some((_, request)) = control.try_receive()? {
            if request.kind == Control::STOP_CONTROLLER && request.generation == generation {
                // Leave the real-time core and its priority before tearing down: unmapping and
                // freeing locked memory is kernel work that the pipeline on that core would
                // otherwise wait for (a retiring controller cost the plant 3-4 deadlines).
                crate::placement::leave_current_cores();
                return Ok(counts);
            }
        }
        while let Some((header, estimate)) = estimates.try_receive()? {
            if header.is_stop() {
                return Ok(counts);
            }
            if header.is_warmup() {
                commands.send(Header { generation, ..header }, CommandMessage::default())?;
                // The polled ports too, whose first receive would otherwise map the plant's
                // segments (7 MB, populated under mlockall) inside tick 0's deadline.
                connect()?;
                continue;
            }
            // The plant acknowledged a switch at tick k before it published sensors[k+1]: the
            // ack is in its buffer before estimate[k+1] is in ours.
            while let Some((_, ack)) = acks.try_receive()? {
                if (ack.kind == Control::SWAPPED || ack.kind == Control::FAILED_OVER) && ack.generation == generation {
                    following = false;
                }
            }
            // sensors[k] was published before estimate[k]: it is already in the buffer.
            while latest_sensors.is_none_or(|(h, _)| h.tick < header.tick) {
                match sensors.try_receive()? {
                    Some((h, _)) if h.is_warmup() => {}
                    Some(received) => latest_sensors = Some(received),
                    None => break,
                }
            }
            let Some((sensor_header, measured)) = latest_sensors.filter(|(h, _)| h.tick == header.tick) else {
                counts.gaps += 1;
                continue;
            };
            let receive_ns = monotonic_ns();
            // sensors[0] follows no applied command: every controller starts at rest.
            if following && sensor_header.tick > 0 {
                controller.set_shared_state(&crate::messages::shared_state_of(&measured.applied_filter_state));
            }
            let command =
                controller.step(sensor_header.sim_time, &State::from_array(&measured.measured), &estimate.disturbance);
            let mut message = CommandMessage::from_command(&command, &controller.shared_state());
            if fault == Some(Fault::NonFinite) {
                message.thrusts = [f64::NAN; 4];
            }
            commands.send(Header { receive_ns, generation, ..sensor_header }, message)?;
            // In the slack: a newcomer's connection costs no deadline (see the plant).
            commands.update_connections()?;
            estimates.update_connections()?;
            hot.get_or_insert_with(HotPath::enter);
        }
        estimates.wait_for_input(config.runtime.wait, WaitLimit::Forever)?;
    }
}

/// A fault a controller process can be started with, to prove that the plant refuses what it
/// should (`kestrel role controller --fault ...`; the rollback tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Every command's thrusts are NaN.
    NonFinite,
}

impl Fault {
    pub fn parse(text: &str) -> Option<Self> {
        (text == "non-finite").then_some(Self::NonFinite)
    }
}

/// Process hygiene for a role started by the supervisor: signals belong to the supervisor,
/// which stops the clock through the `control` channel (ARCHITECTURE 7), so a terminal's
/// Ctrl-C reaching the whole process group does not tear a role down mid-tick; and a role dies
/// with its supervisor rather than outliving it.
pub fn prepare_role_process() {
    // SAFETY: installing SIG_IGN and setting the parent-death signal have no memory effects.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
        libc::signal(libc::SIGTERM, libc::SIG_IGN);
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0, 0, 0);
    }
}
