//! The pipeline every Kestrel flight runs (docs/architecture.md, "The tick"): a plant that owns
//! time publishes `sensors[k]`; an observer answers with `estimate[k]`; the active controller
//! answers with `command[k]`, which the plant applies if it arrived by the deadline. This module
//! holds the pipeline's channels, generic over the application's payload types, and one
//! endpoint per role, which speaks the protocol — warm-up rounds, the stop, generations,
//! reading by tick, the deadline — so that a role's own loop only steps and moves data.
//!
//! A controller of one's own is a [`ControllerEndpoint`] and a step function:
//!
//! ```no_run
//! # use runtime::pipeline::ControllerEndpoint;
//! # use runtime::role::RoleArgs;
//! # #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)] #[repr(C)] struct S([f64; 2]);
//! # #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)] #[repr(C)] struct E([f64; 1]);
//! # #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)] #[repr(C)] struct C([f64; 1]);
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let (args, _own_arguments) = RoleArgs::from_env()?;
//! let mut endpoint = ControllerEndpoint::<S, E, C>::open(&args)?;
//! endpoint.ready();
//! while let Some(input) = endpoint.next_tick()? {
//!     let command = C([-input.sensors.0[0]]);
//!     endpoint.publish(&input, command)?;
//! }
//! endpoint.finish();
//! # Ok(()) }
//! ```

use std::fmt::Debug;
use std::time::Duration;

use bytemuck::Pod;
use iceoryx2::port::reader::Reader;
use iceoryx2::port::writer::Writer;
use serde::{Deserialize, Serialize};

use crate::channel::{Channel, Delivery, IpcError, Node, Receiver, Sender, WaitLimit, MAX_PORTS};
pub use crate::clock::Mode;
use crate::clock::{monotonic_ns, periodic_start_ns, sleep_until_ns};
use crate::fault::FaultSchedule;
use crate::inbox::{Inbox, SwapDecision};
use crate::placement::{self, Granted};
use crate::protocol::{AckKind, ControlAck, ControlRequest, Loss, RequestKind, CONTROL, CONTROL_ACK};
use crate::role::{say_ready, say_report, HotPath, RoleArgs, RoleError};
use crate::service::KestrelService;
use crate::wire::{Flag, Header, SequenceCounts};

/// `sensors`: plant to observer, controllers, monitor and supervisor.
pub const fn sensors<S>() -> Channel<S> {
    Channel::new("sensors", 2, 2 * MAX_PORTS)
}

/// `estimate`: observer to controllers and monitor.
pub const fn estimate<E>() -> Channel<E> {
    Channel::new("estimate", 2, 2 * MAX_PORTS)
}

/// `command`: every controller generation to the plant and the monitor. It admits the active
/// controller, the shadows of pending swaps, a standby and a replacement; its readers are only
/// the plant, the monitor and a spare, since the plant maps each new controller's segment when
/// it connects mid-flight.
pub const fn command<C>() -> Channel<C> {
    Channel::new("command", MAX_PORTS, 4)
}

/// The generation of the first controller.
pub const FIRST_GENERATION: u64 = 1;

/// How long the plant waits for the warm-up's answers before it gives up: the warm-up runs
/// before the clock starts, when every role has just confirmed it is ready.
pub const WARMUP_WATCHDOG: Duration = Duration::from_secs(30);

/// Lockstep: the slice a wait lasts before the plant looks at the supervisor's requests again
/// (a stop, a controller lost or back, a new standby). Lockstep has no other timeout: a slow
/// process is waited for, and only the supervisor, which sees a process stop, die or hang,
/// tells the plant to stop waiting.
const POLL_SLICE: Duration = Duration::from_millis(20);

/// A paused plant sleeps on `control`'s wake-ups (the supervisor notifies with every request),
/// looking at its requests at least this often in case a wake-up was lost. Long, and so rare:
/// the bench runs its floors on the plant's core meanwhile, and a periodic poll would land in
/// the same phase of their ticks every time.
const PAUSE_WAIT: Duration = Duration::from_secs(1);

/// How long a realtime controller waits for `sensors[k]` once `estimate[k]` is in (the plant
/// is writing it: microseconds, unless the host steals the core).
const SENSORS_PATIENCE: Duration = Duration::from_millis(1);

/// Rounds of the warm-up before the clock starts.
pub const WARMUP_ROUNDS: u64 = 10;

/// How long the plant keeps its ports after the STOP, at most, for the controllers to end.
pub const END_LINGER: Duration = Duration::from_secs(1);

/// How long the plant waits for a warm-up round's answer before it sends the round again.
const WARMUP_RESEND: Duration = Duration::from_millis(200);

/// The budget B of a tick of `period_ns`: command[k] counts only if it reaches the plant by
/// t0 + k P + B, B = 0.8 P, leaving the rest for the plant's step before the next wake.
pub fn budget_ns(period_ns: u64) -> u64 {
    period_ns * 8 / 10
}

// ---------------------------------------------------------------------------------------------
// Progress boards: how far each role has come, readable at any moment
// ---------------------------------------------------------------------------------------------

/// The plant's board: the tick it is at (set at every wake).
const TICK_KEY: u64 = 0;
/// The plant's board: the ticks whose sensors it has published (k + 1 once `sensors[k]` is out).
const PUBLISHED_KEY: u64 = 1;
/// A role's board: the ticks it has answered (k + 1 once its output of tick k is out).
const ANSWERED_KEY: u64 = 0;

/// The board `board` of the run: `tick` (the plant's), `progress/observer`,
/// `progress/controller-N`.
fn board_name(run_id: &str, board: &str) -> Result<iceoryx2::prelude::ServiceName, IpcError> {
    let name = format!("kestrel/{run_id}/{board}");
    iceoryx2::prelude::ServiceName::new(&name).map_err(|e| IpcError::new(format!("service name {name}"), format!("{e:?}")))
}

fn board_error(context: &str) -> impl FnOnce(&dyn Debug) -> IpcError + '_ {
    move |detail| IpcError::new(context, format!("{detail:?}"))
}

/// The board of a role's progress: the observer's, or controller generation `generation`'s.
pub fn progress_board(role: ProgressOf) -> String {
    match role {
        ProgressOf::Observer => "progress/observer".to_string(),
        ProgressOf::Controller(generation) => format!("progress/controller-{generation}"),
    }
}

/// Whose progress a board holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressOf {
    /// The observer: the estimates it has published.
    Observer,
    /// Controller generation N: the commands it has published.
    Controller(u64),
}

/// A blackboard of `u64` entries that the supervisor creates and reads, and one role writes (a
/// plain memory store, no syscall: the supervisor sees where every role is without reading a
/// stream). The supervisor reads them to stamp a death with the plant's tick, and in lockstep
/// to name the role a stalled flight waits for (docs/architecture.md §7).
pub struct BoardReader {
    entries: Vec<iceoryx2::port::reader::EntryHandle<KestrelService, u64, u64>>,
    _reader: Reader<KestrelService, u64>,
    factory: iceoryx2::service::port_factory::blackboard::PortFactory<KestrelService, u64>,
}

impl Debug for BoardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BoardReader").field("answered", &self.answered()).field("written", &self.written()).finish()
    }
}

impl BoardReader {
    fn create(node: &Node, board: &str, keys: &[u64]) -> Result<Self, IpcError> {
        let mut creator = node.iceoryx2().service_builder(&board_name(node.run_id(), board)?).blackboard_creator::<u64>();
        for &key in keys {
            creator = creator.add::<u64>(key, 0);
        }
        let factory = creator.create().map_err(|e| board_error("create a progress board")(&e))?;
        let reader = factory.reader_builder().create().map_err(|e| board_error("reader of a progress board")(&e))?;
        let entries = keys
            .iter()
            .map(|key| reader.entry::<u64>(key).map_err(|e| board_error("entry of a progress board")(&e)))
            .collect::<Result<_, _>>()?;
        Ok(Self { entries, _reader: reader, factory })
    }

    /// A role's progress board (the supervisor makes it before it starts the role).
    pub fn create_progress(node: &Node, of: ProgressOf) -> Result<Self, IpcError> {
        Self::create(node, &progress_board(of), &[ANSWERED_KEY])
    }

    /// The ticks the role has answered (0 before the first).
    pub fn answered(&self) -> u64 {
        *self.entries[0].get()
    }

    /// Whether a role holds the board's writing end: a role on another host holds none here.
    pub fn written(&self) -> bool {
        use iceoryx2::service::port_factory::PortFactory;
        self.factory.dynamic_config().number_of_writers() > 0
    }
}

/// The plant's current tick as the supervisor reads it, and the ticks whose sensors it has
/// published: a blackboard the plant updates at every wake and publish, so that the supervisor
/// can stamp a death with the tick it happened at without reading the plant's stream.
pub struct TickReader {
    board: BoardReader,
}

impl TickReader {
    /// Create the run's tick board (the supervisor does, before the plant starts).
    pub fn create(node: &Node) -> Result<Self, IpcError> {
        Ok(Self { board: BoardReader::create(node, "tick", &[TICK_KEY, PUBLISHED_KEY])? })
    }

    /// The plant's tick now (0 before the clock starts).
    pub fn tick(&self) -> u64 {
        *self.board.entries[0].get()
    }

    /// The ticks whose sensors the plant has published.
    pub fn published(&self) -> u64 {
        *self.board.entries[1].get()
    }
}

/// A role's end of a board.
struct BoardWriter {
    entries: Vec<iceoryx2::port::writer::EntryHandleMut<KestrelService, u64, u64>>,
    _writer: Writer<KestrelService, u64>,
}

impl BoardWriter {
    /// Open `board`, which the supervisor created; `None` where there is none (a role on
    /// another host, whose supervisor is not here).
    fn open(node: &Node, board: &str, keys: &[u64]) -> Result<Option<Self>, IpcError> {
        let opened = node.iceoryx2().service_builder(&board_name(node.run_id(), board)?).blackboard_opener::<u64>().open();
        let factory = match opened {
            Ok(factory) => factory,
            Err(iceoryx2::service::builder::blackboard::BlackboardOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(board_error("open a progress board")(&e)),
        };
        let writer = factory.writer_builder().create().map_err(|e| board_error("writer of a progress board")(&e))?;
        let entries = keys
            .iter()
            .map(|key| writer.entry::<u64>(key).map_err(|e| board_error("entry of a progress board")(&e)))
            .collect::<Result<_, _>>()?;
        Ok(Some(Self { entries, _writer: writer }))
    }

    fn set(&self, index: usize, value: u64) {
        self.entries[index].update_with_copy(value);
    }
}

/// The plant's end of the tick board.
pub struct TickWriter {
    board: BoardWriter,
}

impl TickWriter {
    /// Open the run's tick board, which the supervisor created.
    pub fn open(node: &Node) -> Result<Self, IpcError> {
        let board = BoardWriter::open(node, "tick", &[TICK_KEY, PUBLISHED_KEY])?
            .ok_or_else(|| IpcError::new("open the tick board", "the supervisor has not made it"))?;
        Ok(Self { board })
    }

    /// The plant is at `tick`.
    pub fn set(&self, tick: u64) {
        self.board.set(0, tick);
    }

    /// `sensors[tick]` is out.
    pub fn published(&self, tick: u64) {
        self.board.set(1, tick + 1);
    }
}

/// A role's end of its progress board: where the supervisor sees it answer.
pub struct ProgressWriter {
    board: Option<BoardWriter>,
}

impl ProgressWriter {
    /// Open the board of `of`, if the supervisor made one on this host.
    pub fn open(node: &Node, of: ProgressOf) -> Result<Self, IpcError> {
        Ok(Self { board: BoardWriter::open(node, &progress_board(of), &[ANSWERED_KEY])? })
    }

    /// The role's output of `tick` is out.
    pub fn answered(&self, tick: u64) {
        if let Some(board) = &self.board {
            board.set(0, tick + 1);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The controller's endpoint
// ---------------------------------------------------------------------------------------------

/// What a controller steps on at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerInput<S, E> {
    /// The header of `sensors[k]`: the tick and its simulated time.
    pub header: Header,
    /// When the controller received its inputs, CLOCK_MONOTONIC ns.
    pub receive_ns: u64,
    /// `sensors[k]`.
    pub sensors: S,
    /// `estimate[k]`.
    pub estimate: E,
    /// Whether this controller follows another (a shadow or a standby) at this tick: it should
    /// adopt the applied state from the sensors before it steps.
    pub following: bool,
}

/// A controller process's side of the protocol: it waits for `estimate[k]` (which follows
/// `sensors[k]`), finds `sensors[k]`, answers warm-up rounds, stops on the plant's STOP or on
/// the supervisor's request, knows whether it follows or leads, and publishes its command with
/// its generation.
pub struct ControllerEndpoint<S: Pod + Debug, E: Pod + Debug, C: Pod + Debug> {
    args: RoleArgs,
    following: bool,
    sensors: Receiver<S>,
    estimates: Receiver<E>,
    commands: Sender<C>,
    control: Receiver<ControlRequest>,
    acks: Receiver<ControlAck>,
    latest_sensors: Option<(Header, S)>,
    /// The last warm-up round answered.
    warmups_answered: Option<u64>,
    counts: SequenceCounts,
    faults: FaultSchedule,
    hot: Option<HotPath>,
    /// Where the supervisor sees which ticks it has answered.
    progress: ProgressWriter,
    _node: Node,
}

impl<S: Pod + Debug, E: Pod + Debug, C: Pod + Debug> ControllerEndpoint<S, E, C> {
    /// Join the run `args` names, as generation `args.generation`, and connect every port: a
    /// controller joining a running flight maps its writers' segments here, on the core it
    /// started on, before [`ControllerEndpoint::ready`] moves it to the real-time core.
    pub fn open(args: &RoleArgs) -> Result<Self, RoleError> {
        let namespace = crate::channel::Namespace::new(&args.run_id)?;
        let node = namespace.node(&format!("controller-{}", args.generation))?;
        let endpoint = Self {
            args: args.clone(),
            following: args.following,
            // Woken by estimate[k], which follows sensors[k]: sensors is only polled.
            sensors: node.polling_receiver(&sensors::<S>())?,
            estimates: node.receiver(&estimate::<E>())?,
            commands: node.sender(&command::<C>(), Delivery::of(args.mode))?,
            control: node.polling_receiver(&CONTROL)?,
            acks: node.polling_receiver(&CONTROL_ACK)?,
            latest_sensors: None,
            warmups_answered: None,
            counts: SequenceCounts::default(),
            faults: FaultSchedule::new(&args.faults),
            hot: None,
            progress: ProgressWriter::open(&node, ProgressOf::Controller(args.generation))?,
            _node: node,
        };
        endpoint.connect()?;
        Ok(endpoint)
    }

    /// This controller's generation.
    pub fn generation(&self) -> u64 {
        self.args.generation
    }

    fn connect(&self) -> Result<(), IpcError> {
        self.commands.update_connections()?;
        self.estimates.update_connections()?;
        self.sensors.update_connections()?;
        self.control.update_connections()?;
        self.acks.update_connections()
    }

    /// Apply the placement on this thread, once the ports exist (so that their memory is
    /// locked too), and tell the supervisor it is ready (the `ready` line). Returns what was
    /// granted.
    pub fn ready(&mut self) -> Granted {
        let granted = self.apply_placement();
        say_ready(&granted);
        granted
    }

    /// [`ControllerEndpoint::ready`] without the `ready` line, for a caller that announces
    /// itself another way (a test running roles as threads).
    pub fn apply_placement(&mut self) -> Granted {
        placement::apply(&self.args.placement)
    }

    /// Whether the supervisor asked this generation to stop.
    fn stop_requested(&self) -> Result<bool, IpcError> {
        while let Some((_, request)) = self.control.try_receive()? {
            if request.kind() == Ok(RequestKind::StopController) && request.generation == self.args.generation {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Wait for the next tick's inputs. `None`: the run is over for this controller (the
    /// plant's STOP, or the supervisor retired it — then it has already left the real-time
    /// core, so that its teardown does not delay the pipeline).
    pub fn next_tick(&mut self) -> Result<Option<ControllerInput<S, E>>, RoleError> {
        loop {
            if self.stop_requested()? {
                // Leave the real-time core and its priority before tearing down: unmapping and
                // freeing locked memory is kernel work that the pipeline on that core would
                // otherwise wait for.
                placement::leave_current_cores();
                return Ok(None);
            }
            while let Some((header, estimate)) = self.estimates.try_receive()? {
                if header.is_stop() {
                    return Ok(None);
                }
                if header.is_warmup() {
                    // Each round once: the plant sends a round again when its answer is slow,
                    // and a copy may come after the clock has started.
                    if self.warmups_answered.is_none_or(|last| header.tick > last) {
                        self.warmups_answered = Some(header.tick);
                        self.commands.send(Header { generation: self.args.generation, ..header }, C::zeroed())?;
                        // The polled ports too, whose first receive would otherwise map the
                        // plant's segments inside tick 0's deadline.
                        self.connect()?;
                    }
                    continue;
                }
                // The plant acknowledged a switch at tick k before it published sensors[k+1]:
                // the ack is in its buffer before estimate[k+1] is in ours.
                while let Some((_, ack)) = self.acks.try_receive()? {
                    if ack.kind().is_ok_and(AckKind::activates) && ack.generation == self.args.generation {
                        self.following = false;
                    }
                }
                let Some((sensor_header, sensors)) = self.sensors_of(header.tick)? else {
                    self.counts.gaps += 1;
                    continue;
                };
                self.faults.at_tick(header.tick, !self.following);
                return Ok(Some(ControllerInput {
                    header: sensor_header,
                    receive_ns: monotonic_ns(),
                    sensors,
                    estimate,
                    following: self.following,
                }));
            }
            self.estimates.wait_for_input(self.args.wait, WaitLimit::Forever)?;
        }
    }

    /// `sensors[k]`, which the plant published before the observer could publish
    /// `estimate[k]`. Not always in this buffer yet: the plant writes a sample into its readers'
    /// buffers one after another, and under the normal scheduler (lockstep) it can be preempted
    /// between the observer's and this one, while the observer already answers. So it is
    /// waited for, yielding: in lockstep until it comes (lockstep delivers every sample), in
    /// realtime at most [`SENSORS_PATIENCE`] (a sample dropped is a gap). `None`: a gap. (A
    /// plant that dies mid-write ends the flight: the supervisor then ends this process.)
    fn sensors_of(&mut self, tick: u64) -> Result<Option<(Header, S)>, IpcError> {
        // Read the clock only once the sample is found missing: the usual tick finds it at once.
        let mut patience_end = None;
        loop {
            while self.latest_sensors.is_none_or(|(h, _)| h.tick < tick) {
                match self.sensors.try_receive()? {
                    Some((h, _)) if h.is_warmup() => {}
                    Some(received) => self.latest_sensors = Some(received),
                    None => break,
                }
            }
            match self.latest_sensors {
                Some((h, sensors)) if h.tick == tick => return Ok(Some((h, sensors))),
                Some((h, _)) if h.tick > tick => return Ok(None),
                _ if self.args.mode != Mode::Lockstep
                    && monotonic_ns() >= *patience_end.get_or_insert_with(|| monotonic_ns() + SENSORS_PATIENCE.as_nanos() as u64) =>
                {
                    return Ok(None)
                }
                _ => std::thread::yield_now(),
            }
        }
    }

    /// Publish the command for `input`'s tick, with this generation, then connect newcomers in
    /// the slack.
    pub fn publish(&mut self, input: &ControllerInput<S, E>, mut command: C) -> Result<(), RoleError> {
        let header = Header { receive_ns: input.receive_ns, generation: self.args.generation, ..input.header };
        if self.faults.non_finite_at(header.tick) {
            // Every f64 of the command a NaN: a controller gone wrong, as the plant must refuse.
            bytemuck::bytes_of_mut(&mut command).fill(0xFF);
        }
        self.commands.send(header, command)?;
        self.progress.answered(header.tick);
        self.commands.update_connections()?;
        self.estimates.update_connections()?;
        self.hot.get_or_insert_with(HotPath::enter);
        Ok(())
    }

    /// The inputs that were not of the expected tick.
    pub fn counts(&self) -> SequenceCounts {
        self.counts
    }

    /// End: leave the per-tick path and print the final report (the sequence counts with the
    /// generation), which it returns.
    pub fn finish(mut self) -> ControllerReport {
        self.hot = None;
        let report = ControllerReport { generation: self.args.generation, counts: self.counts, pid: std::process::id() };
        say_report(&report);
        report
    }
}

/// Run this process as one controller generation of a flight around `step` (docs/architecture.md
/// §10): the whole protocol of a controller of one's own but its law. It prepares the process
/// (signals are the supervisor's; it dies with its supervisor), reads the protocol's flags, calls
/// `build` with them and the program's own arguments before it joins (nothing slow may happen
/// once the flight counts on it), joins the flight's shared memory as its generation, takes the
/// placement it was given and says `ready`, answers every tick with `step`'s command, and gives
/// its final report when the plant's STOP or the supervisor's retirement ends it. The exit code:
/// success at the flight's end; 2, with one line on stderr naming `program`, if it could not
/// start or lost its ports.
pub fn run_controller_process<S, E, C, T>(
    program: &str,
    build: impl FnOnce(&RoleArgs, &[String]) -> Result<T, Box<dyn std::error::Error>>,
    mut step: impl FnMut(&mut T, &ControllerInput<S, E>) -> C,
) -> std::process::ExitCode
where
    S: Pod + Debug,
    E: Pod + Debug,
    C: Pod + Debug,
{
    let run = || -> Result<(), Box<dyn std::error::Error>> {
        crate::role::prepare_role_process();
        let (args, own) = RoleArgs::from_env()?;
        let mut state = build(&args, &own)?;
        let mut endpoint = ControllerEndpoint::<S, E, C>::open(&args)?;
        endpoint.ready();
        while let Some(input) = endpoint.next_tick()? {
            let command = step(&mut state, &input);
            endpoint.publish(&input, command)?;
        }
        endpoint.finish();
        Ok(())
    };
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // The supervisor shows a role's stderr: one line says what went wrong.
            eprintln!("{program}: {error}");
            std::process::ExitCode::from(2)
        }
    }
}

/// What a controller process reports at its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ControllerReport {
    /// Its generation.
    pub generation: u64,
    /// Inputs not of the expected tick.
    #[serde(flatten)]
    pub counts: SequenceCounts,
    /// Its process id.
    pub pid: u32,
}

// ---------------------------------------------------------------------------------------------
// The observer's endpoint
// ---------------------------------------------------------------------------------------------

/// What an observer steps on at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverInput<S> {
    /// The header of `sensors[k]`.
    pub header: Header,
    /// When the observer received it, CLOCK_MONOTONIC ns.
    pub receive_ns: u64,
    /// `sensors[k]`.
    pub sensors: S,
}

/// An observer process's side of the protocol: `sensors[k]` in, `estimate[k]` out, warm-up
/// rounds and the STOP passed on down the chain.
pub struct ObserverEndpoint<S: Pod + Debug, E: Pod + Debug> {
    args: RoleArgs,
    sensors: Receiver<S>,
    estimates: Sender<E>,
    expected: u64,
    /// The last warm-up round passed on.
    warmups_passed: Option<u64>,
    counts: SequenceCounts,
    faults: FaultSchedule,
    hot: Option<HotPath>,
    /// Where the supervisor sees which ticks it has answered.
    progress: ProgressWriter,
    _node: Node,
}

impl<S: Pod + Debug, E: Pod + Debug> ObserverEndpoint<S, E> {
    /// Join the run `args` names.
    pub fn open(args: &RoleArgs) -> Result<Self, RoleError> {
        let node = crate::channel::Namespace::new(&args.run_id)?.node("observer")?;
        Ok(Self {
            args: args.clone(),
            sensors: node.receiver(&sensors::<S>())?,
            estimates: node.sender(&estimate::<E>(), Delivery::of(args.mode))?,
            expected: 0,
            warmups_passed: None,
            counts: SequenceCounts::default(),
            faults: FaultSchedule::new(&args.faults),
            hot: None,
            progress: ProgressWriter::open(&node, ProgressOf::Observer)?,
            _node: node,
        })
    }

    /// Apply the placement on this thread, once the ports exist, and tell the supervisor it is
    /// ready (the `ready` line). Returns what was granted.
    pub fn ready(&mut self) -> Granted {
        let granted = self.apply_placement();
        say_ready(&granted);
        granted
    }

    /// `ready` without the `ready` line, for a caller that announces itself another way.
    pub fn apply_placement(&mut self) -> Granted {
        placement::apply(&self.args.placement)
    }

    fn connect(&self) -> Result<(), IpcError> {
        self.estimates.update_connections()?;
        self.sensors.update_connections()
    }

    /// Wait for the next tick's sensors; `None` once the plant's STOP has passed through.
    pub fn next_tick(&mut self) -> Result<Option<ObserverInput<S>>, RoleError> {
        loop {
            while let Some((header, sensors)) = self.sensors.try_receive()? {
                if header.is_stop() {
                    // Passed on down the chain: the controllers end on it.
                    self.estimates.send(header, E::zeroed())?;
                    return Ok(None);
                }
                if header.is_warmup() {
                    // Passed on for the controllers to answer, each round once (the plant sends
                    // a round again when its answer is slow).
                    if self.warmups_passed.is_none_or(|last| header.tick > last) {
                        self.warmups_passed = Some(header.tick);
                        self.estimates.send(header, E::zeroed())?;
                        self.connect()?;
                    }
                    continue;
                }
                let receive_ns = monotonic_ns();
                self.counts.account(header.tick, self.expected);
                self.expected = header.tick + 1;
                self.faults.at_tick(header.tick, false);
                return Ok(Some(ObserverInput { header, receive_ns, sensors }));
            }
            self.sensors.wait_for_input(self.args.wait, WaitLimit::Forever)?;
        }
    }

    /// Publish the estimate for `input`'s tick, then connect newcomers in the slack.
    pub fn publish(&mut self, input: &ObserverInput<S>, estimate: E) -> Result<(), RoleError> {
        if self.args.mode == Mode::Lockstep {
            // A controller that joined since the last estimate (a replacement the plant waits
            // for) must have this one: lockstep has no later tick to catch up with.
            self.estimates.update_connections()?;
        }
        self.estimates.send(Header { receive_ns: input.receive_ns, ..input.header }, estimate)?;
        self.progress.answered(input.header.tick);
        self.connect()?;
        self.hot.get_or_insert_with(HotPath::enter);
        Ok(())
    }

    /// End, with the sequence counts.
    pub fn finish(mut self) -> SequenceCounts {
        self.hot = None;
        self.counts
    }
}

// ---------------------------------------------------------------------------------------------
// The plant's endpoint
// ---------------------------------------------------------------------------------------------

/// When the plant woke for a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// The tick.
    pub tick: u64,
    /// When it should have woken (0 in lockstep).
    pub scheduled_ns: u64,
    /// When it woke.
    pub wake_ns: u64,
    /// The command deadline of the tick (0 in lockstep).
    pub deadline_ns: u64,
}

impl Wake {
    /// The plant itself woke after the budget: no controller had its chance (a platform miss).
    pub fn late(&self) -> bool {
        self.deadline_ns != 0 && self.wake_ns > self.deadline_ns
    }
}

/// What the supervisor asked of the plant before a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Requests {
    /// Stop the clock.
    pub stop: bool,
}

/// The plant process's side of the protocol: the clock, the control requests, the command
/// inbox fed by tick and deadline, the acknowledgements, the warm-up and the STOP. Generic over
/// the sensors `S` it publishes and the commands `C` it applies.
pub struct PlantEndpoint<S: Pod + Debug, C: Pod + Debug + Default> {
    args: RoleArgs,
    period_ns: u64,
    start_ns: u64,
    sensors: Sender<S>,
    commands: Receiver<C>,
    control: Receiver<ControlRequest>,
    acks: Sender<ControlAck>,
    tick: TickWriter,
    /// The supervisor asked for the stop.
    stop: bool,
    /// Lockstep: the supervisor holds the clock while a controller joins.
    held: bool,
    /// Pause before every tick that is a multiple of this (0: never), until `Resume`.
    pause_every: u64,
    /// A `Resume` has come since the last pause began.
    resume: bool,
    /// Pauses so far, and how long they held, ns.
    pauses: u64,
    paused_ns: u64,
    faults: FaultSchedule,
    hot: Option<HotPath>,
    node: Node,
}

impl<S: Pod + Debug, C: Pod + Debug + Default> PlantEndpoint<S, C> {
    /// Join the run `args` names; a tick lasts `period_ns`.
    pub fn open(args: &RoleArgs, period_ns: u64) -> Result<Self, RoleError> {
        let node = crate::channel::Namespace::new(&args.run_id)?.node("plant")?;
        crate::clock::set_minimal_timer_slack();
        Ok(Self {
            args: args.clone(),
            period_ns,
            start_ns: 0,
            sensors: node.sender(&sensors::<S>(), Delivery::of(args.mode))?,
            commands: node.receiver(&command::<C>())?,
            // Waiting: a paused plant sleeps on it; otherwise it is only polled, once a tick.
            control: node.receiver(&CONTROL)?,
            acks: node.sender(&CONTROL_ACK, Delivery::Lossy)?,
            tick: TickWriter::open(&node)?,
            stop: false,
            held: false,
            pause_every: 0,
            resume: false,
            pauses: 0,
            paused_ns: 0,
            faults: FaultSchedule::new(&args.faults),
            hot: None,
            node,
        })
    }

    /// Pause before tick 0 and every `ticks` ticks after it (0: never), each time until the
    /// supervisor's `Resume` (docs/architecture.md §5: the bench's interleaved slices). Set
    /// before the clock starts, like a scheduled switch, so that no message races the loop and
    /// the slices are exact in every mode.
    pub fn pause_every(&mut self, ticks: u64) {
        self.pause_every = ticks;
    }

    /// The pauses held so far, and how long they held in all, ns.
    pub fn pauses(&self) -> (u64, u64) {
        (self.pauses, self.paused_ns)
    }

    /// The run's node, for the application's own channels (the monitor's `truth`).
    pub fn node(&self) -> &Node {
        &self.node
    }

    /// Whether the plant waits for every command.
    pub fn lockstep(&self) -> bool {
        self.args.mode == Mode::Lockstep
    }

    /// Apply the placement on this thread, once the ports exist, and tell the supervisor it is
    /// ready (the `ready` line). Returns what was granted.
    pub fn ready(&mut self) -> Granted {
        let granted = self.apply_placement();
        say_ready(&granted);
        granted
    }

    /// `ready` without the `ready` line, for a caller that announces itself another way.
    pub fn apply_placement(&mut self) -> Granted {
        placement::apply(&self.args.placement)
    }

    /// Connect every port to processes that came or went: before the clock starts, so that
    /// tick 0 maps no one's memory, and in each tick's slack before the next wake (a controller
    /// joining or leaving mid-flight), so that no deadline pays for it.
    pub fn connect(&self) -> Result<(), IpcError> {
        self.sensors.update_connections()?;
        self.acks.update_connections()?;
        self.commands.update_connections()?;
        self.control.update_connections()
    }

    /// Send warm-up sensors through the chain and wait for each warm-up command: the whole
    /// graph is connected before the clock starts. Each role updates all its ports' connections
    /// while it answers, so that tick 0 maps nothing. False: the supervisor asked for the stop
    /// meanwhile (the flight ends before its first tick).
    pub fn warm_up(&mut self) -> Result<bool, RoleError> {
        let started = monotonic_ns();
        for round in 0..WARMUP_ROUNDS {
            let mut sent_ns = 0;
            'wait: loop {
                // A peer that connected after the last send never saw it: send the round again
                // until it is answered (a late answer to an earlier send is ignored below).
                if monotonic_ns() - sent_ns >= WARMUP_RESEND.as_nanos() as u64 {
                    self.sensors.update_connections()?;
                    self.sensors.send(Header::warmup(round), S::zeroed())?;
                    sent_ns = monotonic_ns();
                }
                while let Some((header, _)) = self.commands.try_receive()? {
                    if header.is_warmup() && header.tick == round {
                        break 'wait;
                    }
                }
                if self.stop_requested()? {
                    return Ok(false);
                }
                self.commands.wait_for_input(self.args.wait, WaitLimit::For(WARMUP_RESEND))?;
                if monotonic_ns() - started >= WARMUP_WATCHDOG.as_nanos() as u64 {
                    return Err(RoleError::Watchdog { what: "warm-up command", tick: round, seconds: WARMUP_WATCHDOG.as_secs() });
                }
            }
        }
        self.connect()?;
        // The clock starts two periods from now (time for every role to be back asleep), at the
        // phase every periodic clock of a flight shares.
        self.start_ns = periodic_start_ns(monotonic_ns() + 2 * self.period_ns, self.period_ns);
        Ok(true)
    }

    /// Whether a STOP is among the requests waiting (before the clock starts, nothing else is
    /// the plant's to take).
    fn stop_requested(&mut self) -> Result<bool, IpcError> {
        while let Some((_, request)) = self.control.try_receive()? {
            self.stop |= request.kind() == Ok(RequestKind::Stop);
        }
        Ok(self.stop)
    }

    /// Acknowledge `ack` to the supervisor, the controllers and the monitor.
    pub fn ack(&self, tick: u64, ack: ControlAck) -> Result<(), RoleError> {
        self.acks.send(Header { tick, ..Header::default() }, ack)?;
        Ok(())
    }

    /// Take the supervisor's requests (a shared-memory read, no syscall) into the inbox before
    /// `tick` begins, acknowledging each. Returns whether the flight is to stop (now or at an
    /// earlier call).
    pub fn take_requests(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<Requests, RoleError> {
        while let Some((_, request)) = self.control.try_receive()? {
            let answer = match request.kind() {
                Ok(RequestKind::Stop) => {
                    self.stop = true;
                    None
                }
                Ok(RequestKind::SwapAt) => match inbox.schedule(&request, tick) {
                    Ok(Some(switch_tick)) => Some(ControlAck::new(AckKind::Scheduled, request.generation, switch_tick)),
                    // Acknowledged once the shadow is ready and its tick is named.
                    Ok(None) => None,
                    Err(_) => Some(ControlAck::new(AckKind::Refused, request.generation, tick)),
                },
                Ok(RequestKind::ControllerLost) => {
                    // An unknown way of being lost is the final one: nothing is waited for.
                    inbox.controller_lost(request.generation, Loss::try_from(request.count).unwrap_or(Loss::Died));
                    None
                }
                Ok(RequestKind::ControllerBack) => {
                    inbox.controller_back(request.generation);
                    None
                }
                Ok(RequestKind::HoldClock) => {
                    self.held = true;
                    None
                }
                Ok(RequestKind::ReleaseClock) => {
                    self.held = false;
                    None
                }
                Ok(RequestKind::Resume) => {
                    self.resume = true;
                    None
                }
                Ok(RequestKind::SetStandby) => Some(match inbox.set_standby(request.generation) {
                    Ok(()) => ControlAck::new(AckKind::StandbySet, request.generation, tick),
                    Err(_) => ControlAck::new(AckKind::Refused, request.generation, tick),
                }),
                // Another generation's stop, the plant's own notice, or a code of no kind: not
                // the plant's.
                Ok(RequestKind::StopController | RequestKind::FlightEnded) | Err(_) => None,
            };
            if let Some(answer) = answer {
                self.ack(tick, answer)?;
            }
        }
        Ok(Requests { stop: self.stop })
    }

    /// Lockstep, before `tick`: wait while the supervisor holds the clock (a controller is
    /// joining: it must connect while nothing is in flight, since a backlog of ticks in its
    /// buffers would turn back-pressure into a cycle of full buffers) or the active
    /// controller's replacement is starting (so that it sees this tick's inputs, and the
    /// failover tick is fixed by the rules). Then connect to whoever joined. Realtime never
    /// waits: its clock goes on, and its writers drop rather than wait.
    ///
    /// Before that, in every mode: a pause due at `tick` ([`PlantEndpoint::pause_every`]).
    pub fn hold(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<Requests, RoleError> {
        if self.pause_every > 0 && tick.is_multiple_of(self.pause_every) && !self.stop {
            self.pause(inbox, tick)?;
        }
        let waiting = |plant: &Self, inbox: &Inbox<C>| plant.lockstep() && !plant.stop && (plant.held || inbox.awaiting_replacement());
        if !waiting(self, inbox) {
            return Ok(Requests { stop: self.stop });
        }
        while waiting(self, inbox) {
            std::thread::sleep(POLL_SLICE);
            self.take_requests(inbox, tick)?;
        }
        self.connect()?;
        Ok(Requests { stop: self.stop })
    }

    /// A cooperative pause at a tick boundary: tick `tick - 1` is done, `tick` not begun. The
    /// plant acknowledges `Paused`, then sleeps on `control`'s wake-ups (at most [`PAUSE_WAIT`]
    /// at a time), taking the supervisor's requests, until its `Resume` (or a stop). Nothing
    /// else notices: no tick passes, so no deadline is missed, no controller misses a command,
    /// no failover counts; the other roles wait for `sensors` as between any two ticks. In realtime the clock is
    /// then re-anchored, `tick` due two periods after the resume as tick 0 is after the
    /// warm-up, so that the pause is no lateness of the next wake-up. Allocation-free: the
    /// acknowledgements are fixed-size sends, the requests shared-memory reads.
    fn pause(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<(), RoleError> {
        let began_ns = monotonic_ns();
        self.pauses += 1;
        self.resume = false;
        self.ack(tick, ControlAck { count: self.pauses, ..ControlAck::new(AckKind::Paused, 0, tick) })?;
        // The requests before the pause have notified too: their wake-ups go now, so that the
        // wait below sleeps until the next request.
        self.control.drain_wakeups()?;
        self.take_requests(inbox, tick)?;
        while !self.resume && !self.stop {
            self.control.wait(Some(PAUSE_WAIT))?;
            self.take_requests(inbox, tick)?;
        }
        self.resume = false;
        // Whoever came or went meanwhile is connected now, not in the next tick's deadline.
        self.connect()?;
        let resumed_ns = monotonic_ns();
        self.paused_ns += resumed_ns - began_ns;
        if !self.lockstep() {
            // start + tick P = now + 2 P (at the shared phase); now exceeds tick P, which the
            // flight has lived through.
            self.start_ns = periodic_start_ns(resumed_ns + 2 * self.period_ns, self.period_ns) - tick * self.period_ns;
        }
        let held_us = (resumed_ns - began_ns) / 1000;
        self.ack(tick, ControlAck { count: held_us, ..ControlAck::new(AckKind::Resumed, 0, tick) })?;
        Ok(())
    }

    /// Wait for `tick`: in realtime sleep to its absolute deadline; in lockstep go on at once.
    /// The tick board says the plant is there; a fault of the plant's due at the tick happens
    /// then.
    pub fn wake(&mut self, tick: u64) -> Wake {
        if self.lockstep() {
            self.tick.set(tick);
            self.faults.at_tick(tick, false);
            return Wake { tick, scheduled_ns: 0, wake_ns: monotonic_ns(), deadline_ns: 0 };
        }
        let scheduled_ns = self.start_ns + tick * self.period_ns;
        sleep_until_ns(scheduled_ns);
        self.tick.set(tick);
        self.faults.at_tick(tick, false);
        let wake_ns = monotonic_ns();
        Wake { tick, scheduled_ns, wake_ns, deadline_ns: scheduled_ns + budget_ns(self.period_ns) }
    }

    /// Publish `sensors[k]` with `header`.
    pub fn publish(&self, header: Header, sensors: S) -> Result<(), RoleError> {
        self.sensors.send(header, sensors)?;
        if !header.is_warmup() {
            self.tick.published(header.tick);
        }
        Ok(())
    }

    /// Receive until the inbox has what the tick waits for ([`Inbox::complete`]). Realtime
    /// waits until the deadline with `ppoll` on the listener and leaves a miss to the caller.
    /// Lockstep waits as long as it takes, looking at the supervisor's requests every
    /// [`POLL_SLICE`]: a slow process is waited for, and the tick ends early only on what the
    /// supervisor reports (a controller lost, a stop). Returns whether the flight is to stop.
    pub fn collect(&mut self, inbox: &mut Inbox<C>, wake: &Wake) -> Result<Requests, RoleError> {
        let lockstep = self.lockstep();
        let (start_ns, period_ns) = (self.start_ns, self.period_ns);
        let deadline_of = |k: u64| start_ns + k * period_ns + budget_ns(period_ns);
        loop {
            while let Some((header, command)) = self.commands.try_receive()? {
                let on_time = lockstep || header.publish_ns <= deadline_of(header.tick);
                inbox.receive(&header, &command, on_time);
            }
            if inbox.complete() {
                return Ok(Requests { stop: self.stop });
            }
            if !lockstep {
                if monotonic_ns() >= wake.deadline_ns {
                    return Ok(Requests { stop: self.stop });
                }
                self.commands.wait_for_input(self.args.wait, WaitLimit::UntilNs(wake.deadline_ns))?;
                continue;
            }
            // Requests taken now are about the ticks after this one.
            if self.take_requests(inbox, wake.tick + 1)?.stop {
                return Ok(Requests { stop: true });
            }
            self.commands.wait_for_input(self.args.wait, WaitLimit::For(POLL_SLICE))?;
        }
    }

    /// After [`PlantEndpoint::collect`]: acknowledge a shadow that just became ready, and
    /// decide a switch due at this tick, acknowledging it. Returns the decision.
    pub fn decide(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<Option<SwapDecision>, RoleError> {
        if let Some((generation, switch_tick)) = inbox.take_newly_scheduled() {
            self.ack(tick, ControlAck::new(AckKind::Scheduled, generation, switch_tick))?;
        }
        if !inbox.switching() {
            return Ok(None);
        }
        let Some((_, decision)) = inbox.decide() else { return Ok(None) };
        let ack = ControlAck {
            kind: decision.outcome.code(),
            generation: decision.generation,
            tick: decision.tick,
            value: decision.max_difference,
            count: decision.consecutive,
        };
        self.ack(tick, ack)?;
        Ok(Some(decision))
    }

    /// The tick's work is done: connect newcomers in the slack, and from the first tick on,
    /// mark the per-tick path.
    pub fn end_tick(&mut self) -> Result<(), RoleError> {
        self.connect()?;
        self.hot.get_or_insert_with(HotPath::enter);
        Ok(())
    }

    /// The run is over after `ticks` ticks: leave the per-tick path and send the STOP down the
    /// chain with the last `sensors` (the inputs applied over the last step). Then keep the
    /// ports until every controller has closed its end of `command` (or [`END_LINGER`] has
    /// passed): a controller still working through its last ticks must not see the plant's ports
    /// vanish, which would make it rebuild its connections inside its per-tick path.
    pub fn stop(&mut self, header: Header, last: S) -> Result<(), RoleError> {
        self.hot = None;
        self.sensors.send(header.with(Flag::Stop), last)?;
        let until = monotonic_ns() + END_LINGER.as_nanos() as u64;
        while self.commands.writers() > 0 && monotonic_ns() < until {
            while self.commands.try_receive()?.is_some() {}
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}
