//! The supervisor's one event loop (docs/architecture.md, "The supervisor"). Everything that
//! can happen to a flight is an event of [`runtime::supervise::EventLoop`]: a line from a child
//! (ready, status, report, or garbage), a child's exit (through its pidfd), an acknowledgement
//! from the plant or a swap request (its channel's wake-up descriptor, and a read of every
//! channel on each pass, at least every [`WATCHED_POLL`]), a signal, or a deadline passing (a
//! child's readiness, the end grace). The loop never waits on any one
//! of them: a child that prints garbage, never becomes ready, or exits at once is dealt with at
//! its deadline, and a death is stamped with the plant's tick as soon as its exit is seen.
//!
//! The supervisor alone changes which controller generation the plant follows: scheduled swaps
//! (`--swap-at`), swaps requested from another program (`kestrel swap`), a standby and its
//! replacement (`--restart`).
//!
//! Here are the loop itself, its state and the bounds its jobs share; each job is a module of
//! its own: [`members`] (the processes as the supervisor sees them), [`launch`] (starting
//! them), [`children`] (their lines, exits, stops, and deaths), [`stall`] (lockstep hangs),
//! [`failover`] (the plant's acknowledgements, retirements and standbys), [`swaps`] (requested
//! swaps), [`parameters`] (requested sets), [`operations`] (requested stops and faults), [`monitor`] (its arguments and restarts), [`pauses`], [`readings`] (memory and
//! descriptors), [`housekeeping`] (the deadlines) and [`finish`] (the report).

mod children;
mod failover;
mod finish;
mod housekeeping;
mod launch;
mod members;
mod monitor;
mod operations;
mod parameters;
mod pauses;
mod readings;
mod stall;
mod swaps;

use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use graph::channels::{COMMAND, ESTIMATE, SENSORS, TRUTH};
use graph::monitor::Status;
use runtime::channel::{Delivery, HeldChannel, Namespace, Node, Receiver, Sender};
use runtime::pipeline::{TickReader, FIRST_GENERATION};
use runtime::placement::Role;
use runtime::protocol::{
    ControlAck, ControlRequest, OperateRequest, SetRequest, SwapReply, SwapRequest, CONTROL, CONTROL_ACK, OPERATE_REPLY, OPERATE_REQUEST,
    SET_REPLY, SET_REQUEST, SWAP_REPLY, SWAP_REQUEST,
};
use runtime::supervise::{ChildProcess, Event, EventLoop};
use runtime::wire::Header;

use self::members::{Launch, Member};
use self::readings::end_reading_tick;
use super::resources::ResourceLog;
use super::{Death, FaultRole, FlightEvent, FlightPlan, FlightReport};

/// The longest the loop waits without reading its channels ([`Supervisor::read_channels`]),
/// whatever their descriptors say: what a lost wake-up can delay an acknowledgement or a request.
const WATCHED_POLL: Duration = Duration::from_millis(50);

/// How long a started process has to confirm it is ready.
const READY_TIMEOUT: Duration = Duration::from_secs(10);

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

/// The channels the supervisor holds in a run.
struct Ports {
    control: Sender<ControlRequest>,
    acks: Receiver<ControlAck>,
    requests: Receiver<SwapRequest>,
    replies: Sender<SwapReply>,
    /// `kestrel set` from another terminal, and the answers.
    set_requests: Receiver<SetRequest>,
    set_replies: Sender<SwapReply>,
    /// `kestrel stop` and `kestrel fault`, and the answers.
    operate_requests: Receiver<OperateRequest>,
    operate_replies: Sender<SwapReply>,
    ticks: TickReader,
    /// The flight's tick channels, created before any process starts, so that those started
    /// together find them whatever their order (docs/protocol.md).
    _channels: [HeldChannel; 4],
    node: Node,
}

struct Supervisor<'a> {
    plan: &'a FlightPlan,
    /// The cores the supervisor was given before its placement pinned it: the processes of the
    /// start-up start there, so that their starts run side by side; a process started once the
    /// clock runs starts on the supervisor's own core, away from the real-time pipeline's, as
    /// before.
    start_cores: Option<runtime::placement::CoreSet>,
    run_id: &'a str,
    run_dir: &'a Path,
    ports: Ports,
    members: Vec<Member>,
    children: Vec<ChildProcess>,
    launches: VecDeque<Launch>,
    start_failure: Option<String>,
    /// When the plant was told to start the clock (the start-up was ready).
    clock_started: Option<Instant>,
    active: u64,
    standby: Option<u64>,
    next_generation: u64,
    /// The `kestrel swap` requests being carried out: generation -> request id.
    pending: BTreeMap<u64, u64>,
    /// Requests waiting for the one being carried out to be decided, oldest first (one shadow
    /// at a time: each is compared with the active controller it would replace).
    queued_swaps: VecDeque<SwapRequest>,
    /// The parameter set the plant is applying (`kestrel set`), and those waiting their turn.
    set_in_flight: Option<parameters::SetInFlight>,
    queued_sets: VecDeque<SetRequest>,
    next_set: u64,
    /// Every parameter change the plant acknowledged, in order: the setup of a controller
    /// started later carries them.
    tuned: Vec<controller::Change>,
    /// Replacement standbys held back while a set was in flight (program, generation replaced).
    deferred_standbys: Vec<(super::Program, Option<u64>)>,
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
    /// The plant's tick at which the end reading is taken:
    /// [`END_SAMPLE_BEFORE`](super::resources::END_SAMPLE_BEFORE) before the planned end.
    end_reading_tick: u64,
}

/// Supervise the flight of `plan` as run `run_id` in `run_dir` (its `config.toml` written), to
/// its end. Every child is reaped when this returns, and the supervisor's ports are gone.
pub fn supervise(
    plan: &FlightPlan,
    run_id: &str,
    run_dir: &Path,
    start_cores: Option<runtime::placement::CoreSet>,
) -> anyhow::Result<FlightReport> {
    let node = Namespace::new(run_id)?.node("supervisor")?;
    let ports = Ports {
        control: node.sender(&CONTROL, Delivery::Lossy)?,
        acks: node.watched_receiver(&CONTROL_ACK)?,
        // `kestrel swap` from another terminal: requests are buffered from now on.
        requests: node.watched_receiver(&SWAP_REQUEST)?,
        replies: node.sender(&SWAP_REPLY, Delivery::Lossy)?,
        set_requests: node.watched_receiver(&SET_REQUEST)?,
        set_replies: node.sender(&SET_REPLY, Delivery::Lossy)?,
        operate_requests: node.watched_receiver(&OPERATE_REQUEST)?,
        operate_replies: node.sender(&OPERATE_REPLY, Delivery::Lossy)?,
        ticks: TickReader::create(&node)?,
        _channels: [node.hold(&SENSORS)?, node.hold(&TRUTH)?, node.hold(&ESTIMATE)?, node.hold(&COMMAND)?],
        node,
    };
    let signals = if plan.handle_signals { vec![libc::SIGINT, libc::SIGTERM] } else { Vec::new() };
    let mut events = EventLoop::new(&signals).context("cannot set up the supervisor's event loop")?;
    for receiver in [ports.acks.wakeup_fd(), ports.requests.wakeup_fd(), ports.set_requests.wakeup_fd(), ports.operate_requests.wakeup_fd()]
    {
        events.watch(receiver);
    }
    let pause_token = plan.pauses.as_ref().map(|p| events.watch(std::os::fd::AsRawFd::as_raw_fd(p.link())));
    let mut supervisor = Supervisor {
        plan,
        run_id,
        run_dir,
        start_cores,
        ports,
        members: Vec::new(),
        children: Vec::new(),
        launches: VecDeque::new(),
        start_failure: None,
        clock_started: None,
        active: FIRST_GENERATION,
        standby: None,
        next_generation: FIRST_GENERATION + 1,
        pending: BTreeMap::new(),
        queued_swaps: VecDeque::new(),
        set_in_flight: None,
        queued_sets: VecDeque::new(),
        next_set: 1,
        tuned: Vec::new(),
        deferred_standbys: Vec::new(),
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
    supervisor.launch_start_up();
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
                Event::Readable(token) if Some(token) == supervisor.pause_token => {
                    if !supervisor.resumes() {
                        supervisor.pause_token = None;
                        events.unwatch(token);
                    }
                }
                // The channels' wake-ups: read below, as on every pass.
                Event::Readable(_) => {}
            }
        }
        supervisor.read_channels()?;
        supervisor.housekeeping()?;
    }
    if plan.live {
        note!();
    }
    supervisor.finish()
}

impl Supervisor<'_> {
    /// Read every channel the supervisor watches: the plant's acknowledgements and the
    /// requests of other programs. On every pass of the loop, not only when a channel's
    /// descriptor woke it: under load an iceoryx2 notification was seen never to arrive (a
    /// safe-command acknowledgement the monitor recorded and the supervisor never heard of),
    /// and a sample that waits is lost to nobody once the loop passes again, at the latest
    /// [`WATCHED_POLL`] later.
    fn read_channels(&mut self) -> anyhow::Result<()> {
        self.acknowledgements()?;
        self.swap_requests()?;
        self.set_requests()?;
        self.operate_requests()
    }

    /// Whether the plant was told to start the clock (every process of the start-up was
    /// ready).
    fn flying(&self) -> bool {
        self.clock_started.is_some()
    }

    fn plant_index(&self) -> Option<usize> {
        self.members.iter().position(|m| m.role == Role::Plant)
    }

    fn alive(&self, i: usize) -> bool {
        self.children[i].exit().is_none()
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
}
