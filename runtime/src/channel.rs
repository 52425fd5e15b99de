//! Typed channels over iceoryx2 (docs/architecture.md, "Channels"). A [`Channel`] declares a
//! channel once — its name, its payload type and how many writers and readers it admits — and
//! every process opens it from that declaration. Each channel is a publish-subscribe service
//! paired with an event service for wake-ups, all under one [`Namespace`] per run (an iceoryx2
//! prefix and root path), which is removed when the run ends, and by
//! [`Namespace::reclaim_dead_runs`] when its supervisor died without removing it.
//!
//! Payloads are plain old data ([`bytemuck::Pod`]): fixed size, no pointers, every bit pattern
//! valid, so that a process can map another's memory and read it safely. The header
//! ([`Header`]) travels as iceoryx2's user header.

use std::fmt::Debug;
use std::marker::PhantomData;
use std::os::fd::RawFd;
use std::time::Duration;

use bytemuck::Pod;
use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError};
use iceoryx2_cal::event::ListenerWaitError;
use serde::{Deserialize, Serialize};

use crate::service::KestrelService;
use crate::wire::Header;

/// Any iceoryx2 failure, with what Kestrel was doing. An empty `context` marks a failure of
/// Kestrel's own around iceoryx2 (an unsafe root directory, a file another user made), whose
/// `detail` is the whole message.
#[derive(Debug, thiserror::Error)]
#[error("{}", render(.context, .detail))]
pub struct IpcError {
    /// What was being done.
    pub context: String,
    /// iceoryx2's own error.
    pub detail: String,
    /// iceoryx2 said the channel has as many ports (or nodes) as it admits ([`Capacity`]).
    full: bool,
}

fn render(context: &str, detail: &str) -> String {
    if context.is_empty() {
        detail.to_string()
    } else {
        format!("iceoryx2: {context}: {detail}")
    }
}

impl IpcError {
    /// A failure in doing `context`, iceoryx2's `detail` (not one of a full channel).
    pub fn new(context: impl Into<String>, detail: impl Into<String>) -> Self {
        Self { context: context.into(), detail: detail.into(), full: false }
    }

    /// A failure of Kestrel's own, `message` the whole of it.
    pub fn kestrel(message: impl Into<String>) -> Self {
        Self { context: String::new(), detail: message.into(), full: false }
    }

    /// Whether a port could not be made because the channel has as many as it admits: a
    /// requester may wait for one to go and try again.
    pub fn is_full(&self) -> bool {
        self.full
    }
}

/// iceoryx2's errors of opening a service or making a port, and which of their variants say
/// the service has as many ports or nodes as it admits (read from the enums, not their text).
trait Capacity: Debug {
    fn exceeded(&self) -> bool;
}

impl Capacity for PublishSubscribeOpenOrCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::PublishSubscribeOpenError(PublishSubscribeOpenError::ExceedsMaxNumberOfNodes))
    }
}

impl Capacity for EventOpenOrCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::EventOpenError(EventOpenError::ExceedsMaxNumberOfNodes))
    }
}

impl Capacity for PublisherCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedPublishers)
    }
}

impl Capacity for SubscriberCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedSubscribers)
    }
}

impl Capacity for NotifierCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedNotifiers)
    }
}

impl Capacity for ListenerCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedListeners)
    }
}

fn ipc_error(context: impl Into<String>) -> impl FnOnce(&dyn Debug) -> IpcError {
    let context = context.into();
    move |detail| IpcError { context, detail: format!("{detail:?}"), full: false }
}

fn port_error<E: Capacity>(context: String) -> impl FnOnce(E) -> IpcError {
    move |error| IpcError { context, detail: format!("{error:?}"), full: error.exceeded() }
}

macro_rules! ipc {
    ($expr:expr, $($context:tt)*) => {
        $expr.map_err(|e| ipc_error(format!($($context)*))(&e))
    };
}

/// [`ipc!`] for opening a service or making a port: the error says whether the service was full.
macro_rules! port {
    ($expr:expr, $($context:tt)*) => {
        $expr.map_err(port_error(format!($($context)*)))
    };
}

/// Subscriber buffer of a channel of the tick: deep enough that a monitor in lockstep never
/// drops (back-pressure applies there), and that a realtime consumer one tick behind still
/// finds its sample. A channel that carries a few messages a flight has a buffer of its own
/// ([`Channel::buffer`]).
pub const BUFFER: usize = 1024;

/// Writers or readers a busy channel admits at most. The command channel has the active
/// controller, the shadows of pending swaps, a standby and a replacement, and a dead
/// controller holds its slot until iceoryx2 cleans dead nodes.
pub const MAX_PORTS: usize = 8;

/// Processes that may have one channel open at once.
pub const MAX_NODES: usize = 64;

/// A channel: its name, its payload type and its port counts, declared once.
pub struct Channel<T> {
    name: &'static str,
    writers: usize,
    readers: usize,
    buffer: usize,
    payload: PhantomData<fn() -> T>,
}

impl<T> Clone for Channel<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Channel<T> {}

impl<T> Debug for Channel<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "channel {} ({} writers, {} readers, {} samples a reader)", self.name, self.writers, self.readers, self.buffer)
    }
}

impl<T> Channel<T> {
    /// A channel named `name` with at most `writers` publishers and `readers` subscribers, each
    /// reader buffering [`BUFFER`] samples. A publisher's data segment holds readers x buffer
    /// samples, and every reader maps it: give a channel the readers it has, and a spare.
    pub const fn new(name: &'static str, writers: usize, readers: usize) -> Self {
        Self { name, writers, readers, buffer: BUFFER, payload: PhantomData }
    }

    /// The same channel with `samples` buffered per reader: for a channel of a few messages a
    /// flight (`swap_request`, `swap_reply`), whose writers would otherwise each map megabytes.
    pub const fn buffer(self, samples: usize) -> Self {
        Self { buffer: samples, ..self }
    }

    /// The channel's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// The samples each reader buffers.
    pub fn buffer_size(&self) -> usize {
        self.buffer
    }
}

/// A payload as iceoryx2 carries it: any plain-old-data type, under the type name of this
/// wrapper and the payload's own (unique per payload type, and the same in every process built
/// from the same definitions).
#[derive(Debug, Clone, Copy)]
#[repr(transparent)]
pub struct Wire<T>(pub T);

// SAFETY: `T: Pod` has no pointers, no padding and accepts every bit pattern; `Wire` is
// `repr(transparent)` over it, so its bytes mean the same in every process. Its type name (what
// iceoryx2 compares when a process opens a channel) is `Wire<payload type>`.
unsafe impl<T: Pod> ZeroCopySend for Wire<T> {}

/// How long a blocking writer waits for one reader whose buffer stays full before it gives up
/// on that reader: the sample is dropped for it (it counts the gap), and so is every later one
/// that finds its buffer full, without waiting again. A reader in lockstep takes its samples
/// within milliseconds, even on a loaded machine; one that takes none for this long is stopped,
/// frozen or hung, and must not hold the flight (a retired controller that was frozen, a
/// stopped monitor). The supervisor's stall bound is longer (docs/architecture.md §7).
pub const READER_PATIENCE: Duration = Duration::from_secs(5);

/// Readers a blocking writer remembers having given up on.
const GIVEN_UP_READERS: usize = 2 * MAX_PORTS;

/// The back-pressure rule of a blocking writer: wait for a full reader up to
/// [`READER_PATIENCE`], then drop for it, now and whenever it is full again. Called by iceoryx2
/// only while a reader's buffer is full, so never on a tick that flows.
fn patient_backpressure() -> impl Fn(&iceoryx2::port::BackpressureInfo) -> iceoryx2::port::BackpressureAction + Send + 'static {
    use iceoryx2::port::BackpressureAction;
    // The readers given up on, by port id (0: a free slot), and the next slot to fill. `Cell`:
    // the handler is called by this writer's thread only.
    let given_up = std::cell::Cell::new([0u128; GIVEN_UP_READERS]);
    let next = std::cell::Cell::new(0usize);
    move |info| {
        let mut readers = given_up.get();
        if readers.contains(&info.receiver_port_id) {
            return BackpressureAction::DiscardData;
        }
        if info.elapsed_time < READER_PATIENCE {
            return BackpressureAction::Retry;
        }
        readers[next.get()] = info.receiver_port_id;
        given_up.set(readers);
        next.set((next.get() + 1) % GIVEN_UP_READERS);
        BackpressureAction::DiscardData
    }
}

/// What a writer does when a reader's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Wait until the reader takes a sample (lockstep: back-pressure keeps records complete),
    /// for [`READER_PATIENCE`] at most.
    Blocking,
    /// Drop the sample for that reader, who counts the gap (realtime: nobody slows the loop).
    Lossy,
}

impl Delivery {
    /// How the pipeline's writers deliver in `mode`: in lockstep nothing may be lost
    /// (back-pressure), in realtime nobody may slow the loop.
    pub fn of(mode: crate::clock::Mode) -> Self {
        match mode {
            crate::clock::Mode::Realtime => Delivery::Lossy,
            crate::clock::Mode::Lockstep => Delivery::Blocking,
        }
    }
}

/// How a role waits for its input (`[runtime] wait` of a flight's configuration). Measured
/// against each other by `kestrel bench`, which recommends the default (docs/architecture.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Sleep on the channel's event service until the writer notifies (the default).
    #[default]
    Event,
    /// Poll the subscriber, yielding the CPU between polls; for the normal scheduler only.
    Busy,
    /// Poll and yield for up to [`HYBRID_SPIN`], then sleep on the event service: a hand-off
    /// that comes soon is caught without a wake-up, a long wait costs no CPU. For the normal
    /// scheduler only, as `busy`.
    Hybrid,
}

/// How long a `hybrid` wait polls before it sleeps on the event: about the graph's end-to-end
/// tail on the development machines (p99 150-200 µs), so that the plant's wait for its command
/// and the controller's for its estimate are caught polling, while the observer's wait of most
/// of a period for the next `sensors` sleeps after it.
pub const HYBRID_SPIN: Duration = Duration::from_micros(200);

/// How long a `busy` wait without a limit (the observer's and the controllers' for `sensors`)
/// polls before it sleeps on the event: longer than any period (20 ms at 50 Hz), so a flying
/// graph always polls, while one whose plant pauses or stops (the bench's slices, a stopped
/// process) gives the core back instead of spinning through it.
pub const BUSY_PATIENCE: Duration = Duration::from_millis(100);

impl WaitStrategy {
    /// Every strategy.
    pub const ALL: [WaitStrategy; 3] = [WaitStrategy::Event, WaitStrategy::Busy, WaitStrategy::Hybrid];

    /// What a configuration or a flag may say.
    pub const ALLOWED: &'static str = "\"event\" (sleep until the writer notifies), \"busy\" (poll and yield; under the normal scheduler only) or \"hybrid\" (poll and yield up to 200 µs, then sleep until the writer notifies; under the normal scheduler only)";

    /// "event", "busy" or "hybrid".
    pub fn name(self) -> &'static str {
        match self {
            WaitStrategy::Event => "event",
            WaitStrategy::Busy => "busy",
            WaitStrategy::Hybrid => "hybrid",
        }
    }

    /// The strategy named `text`, if any.
    pub fn parse(text: &str) -> Option<WaitStrategy> {
        Self::ALL.into_iter().find(|s| s.name() == text)
    }

    /// Whether it polls (and so belongs under the normal scheduler).
    pub fn polls(self) -> bool {
        self != WaitStrategy::Event
    }
}

/// How long [`Receiver::wait_for_input`] may wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitLimit {
    /// Until input comes.
    Forever,
    /// At most this long (watchdogs; whole milliseconds at best with events).
    For(Duration),
    /// Until CLOCK_MONOTONIC reaches this, ns (a command deadline).
    UntilNs(u64),
}

/// The shared-memory namespace of one run.
#[derive(Debug, Clone)]
pub struct Namespace {
    run_id: String,
    config: iceoryx2::config::Config,
}

/// What a run left behind: its files in `/dev/shm` and under its iceoryx2 root.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Leftovers {
    /// Files of its prefix in `/dev/shm`.
    pub shm_files: usize,
    /// Their size, bytes.
    pub shm_bytes: u64,
    /// Its iceoryx2 root.
    pub root: std::path::PathBuf,
    /// Files under it (directories not counted).
    pub root_files: usize,
    /// Its dead iceoryx2 nodes, whose resources iceoryx2's dead-node cleanup removed first.
    pub dead_nodes: usize,
}

/// What [`Namespace::reclaim_dead_runs`] found a run to be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunFate {
    /// Its supervisor is alive: left alone.
    Alive,
    /// Its supervisor is dead, but these processes still use its namespace (a `kestrel swap`
    /// waiting for an answer): left alone; the last of them removes it.
    InUse(Vec<u32>),
    /// Its supervisor is dead: what it left was removed (in a dry run: would be).
    Reclaimed(Leftovers),
}

/// A run [`Namespace::reclaim_dead_runs`] looked at.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunReport {
    /// Its id.
    pub run_id: String,
    /// What it was found to be, and what was done.
    pub fate: RunFate,
}

impl Namespace {
    /// The iceoryx2 prefix of a run: `kestrel_<run-id>_`.
    pub fn prefix(run_id: &str) -> String {
        format!("kestrel_{run_id}_")
    }

    /// The iceoryx2 root path of a run: a directory of its own in this user's private base
    /// ([`crate::runs::base`]).
    pub fn root(run_id: &str) -> std::path::PathBuf {
        crate::runs::base().join(crate::runs::dir_name(run_id))
    }

    /// The namespace of `run_id`. Every file the process creates from now on is its owner's
    /// alone ([`crate::runs::owner_only_files`]); the base is made if missing and refused if it
    /// is not a private directory of this user's.
    pub fn new(run_id: &str) -> Result<Self, IpcError> {
        crate::runs::owner_only_files();
        // Kestrel configures iceoryx2 in code; its notice about a missing config file is noise.
        set_log_level(LogLevel::Error);
        if !crate::runs::valid_run_id(run_id) {
            return Err(IpcError::kestrel(format!("run id {run_id:?}: expected up to 64 letters, digits, - and _")));
        }
        let base = crate::runs::ensure_base().map_err(|e| IpcError::kestrel(e.to_string()))?;
        let root = base.join(crate::runs::dir_name(run_id));
        crate::runs::check_socket_paths(&root, run_id).map_err(IpcError::kestrel)?;
        let mut config = iceoryx2::config::Config::default();
        // Processes that may open one channel: every role, every controller generation, every
        // `kestrel swap` waiting (iceoryx2's defaults are 20 and 36).
        config.defaults.publish_subscribe.max_nodes = MAX_NODES;
        config.defaults.event.max_nodes = MAX_NODES;
        config.global.prefix = ipc!(FileName::new(Self::prefix(run_id).as_bytes()), "prefix for run {run_id}")?;
        let root_text = format!("{}/", root.display());
        config.global.set_root_path(&ipc!(Path::new(root_text.as_bytes()), "root path {root_text}")?);
        Ok(Self { run_id: run_id.to_string(), config })
    }

    /// The run's id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// A node of this namespace that leaves signals to Kestrel.
    pub fn node(&self, name: &str) -> Result<Node, IpcError> {
        let node_name = ipc!(NodeName::new(name), "node name {name}")?;
        let inner = NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<KestrelService>()
            .map_err(|e| {
                let mut error = ipc_error(format!("create node {name} in run {}", self.run_id))(&e);
                let untrusted = Self::untrusted(&self.run_id);
                if !untrusted.is_empty() {
                    error.detail = format!(
                        "{}; another user made files of this run, which it refuses: {} (remove them as root, and fly again)",
                        error.detail,
                        untrusted.join("; ")
                    );
                }
                error
            })?;
        Ok(Node { inner, run_id: self.run_id.clone() })
    }

    /// The run's files in `/dev/shm` that are not its owner's alone, and why.
    pub fn untrusted(run_id: &str) -> Vec<String> {
        Self::shm_files(run_id).iter().filter_map(|(path, _)| crate::service::untrusted_shm_file(path)).collect()
    }

    /// The run's files in `/dev/shm`, with their sizes.
    fn shm_files(run_id: &str) -> Vec<(std::path::PathBuf, u64)> {
        let prefix = Self::prefix(run_id);
        let Ok(entries) = std::fs::read_dir("/dev/shm") else { return Vec::new() };
        entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| {
                let size = e.metadata().map_or(0, |m| m.len());
                (e.path(), size)
            })
            .collect()
    }

    /// Take run id `run_id` for a new run: its lock ([`crate::runs::RunLock`]), whose release
    /// removes what is left of the run's namespace ([`Namespace::cleanup`]).
    pub fn take_run(run_id: &str) -> std::io::Result<crate::runs::RunLock> {
        crate::runs::RunLock::acquire(run_id, Self::cleanup)
    }

    /// Remove everything the run left in `/dev/shm` and its root path. Call it when no process
    /// of the run is alive. The base the roots are in stays: it is this user's, and empty.
    pub fn cleanup(run_id: &str) {
        use std::os::unix::fs::MetadataExt;
        let euid = crate::runs::euid();
        for (path, _) in Self::shm_files(run_id) {
            // Only this user's own: another user's file is theirs to remove.
            if std::fs::symlink_metadata(&path).is_ok_and(|m| m.uid() == euid) {
                let _ = std::fs::remove_file(path);
            }
        }
        let _ = std::fs::remove_dir_all(Self::root(run_id));
    }

    /// Whether the run's `channel` exists, without creating it: how a requester tells a
    /// running flight from an unknown run id.
    pub fn has_channel<T>(&self, channel: &Channel<T>) -> Result<bool, IpcError> {
        let name = service_name(&self.run_id, channel.name)?;
        ipc!(
            <KestrelService as iceoryx2::service::Service>::does_exist(
                &name,
                &self.config,
                iceoryx2::service::messaging_pattern::MessagingPattern::PublishSubscribe
            ),
            "look up channel {} of run {}",
            channel.name,
            self.run_id
        )
    }

    /// What the run still holds in `/dev/shm` (empty after a clean exit).
    pub fn leftovers(run_id: &str) -> Vec<String> {
        Self::shm_files(run_id).into_iter().filter_map(|(path, _)| path.file_name().map(|n| n.to_string_lossy().into_owned())).collect()
    }

    /// The processes of the run whose iceoryx2 nodes are alive (or cannot be judged), and the
    /// dead nodes.
    fn nodes(&self) -> (Vec<u32>, Vec<iceoryx2::node::DeadNodeView<KestrelService>>) {
        use iceoryx2::node::{NodeState, NodeView};
        let mut alive = Vec::new();
        let mut dead = Vec::new();
        let _ = iceoryx2::node::Node::<KestrelService>::list(&self.config, |state| {
            match state {
                NodeState::Alive(view) => alive.push(view.details().as_ref().map_or(0, |d| d.process_id().value() as u32)),
                NodeState::Inaccessible(_) => alive.push(0),
                NodeState::Dead(view) => dead.push(view),
                // Half made or half removed: what the prefix and root hold goes anyway.
                NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        });
        (alive, dead)
    }

    /// What run `run_id` holds now in `/dev/shm` and under its iceoryx2 root: after its flight
    /// has ended, what it left behind (nothing, after a clean end).
    pub fn left_behind(run_id: &str) -> Leftovers {
        fn count(dir: &std::path::Path) -> usize {
            std::fs::read_dir(dir).map_or(0, |entries| {
                entries.flatten().map(|e| if e.file_type().is_ok_and(|t| t.is_dir()) { count(&e.path()) } else { 1 }).sum()
            })
        }
        let shm = Self::shm_files(run_id);
        let root = Self::root(run_id);
        Leftovers { shm_files: shm.len(), shm_bytes: shm.iter().map(|(_, size)| size).sum(), root_files: count(&root), root, dead_nodes: 0 }
    }

    /// Remove what run `run_id` left, its supervisor being dead (the caller holds its lock, or
    /// the lock is gone), unless a process still uses it: iceoryx2's dead-node cleanup for its
    /// nodes, then whatever else its prefix and root hold.
    fn reclaim_run(run_id: &str, dry_run: bool) -> RunFate {
        let Ok(namespace) = Self::new(run_id) else { return RunFate::InUse(Vec::new()) };
        let (alive, dead) = namespace.nodes();
        if !alive.is_empty() {
            return RunFate::InUse(alive);
        }
        let mut leftovers = Self::left_behind(run_id);
        leftovers.dead_nodes = dead.len();
        if !dry_run {
            for node in dead {
                let _ = node.try_remove_stale_resources();
            }
            Self::cleanup(run_id);
        }
        RunFate::Reclaimed(leftovers)
    }

    /// Find this user's runs whose supervisor is dead (their lock can be taken,
    /// [`crate::runs::RunLock`]) and remove what each left — its namespace's files in
    /// `/dev/shm` and its iceoryx2 root, then its lock — unless a process still uses it. A run
    /// whose supervisor lives is never touched. `dry_run`: only say what would go. Every run
    /// that has a lock is reported.
    pub fn reclaim_dead_runs(dry_run: bool) -> Vec<RunReport> {
        use crate::runs::{lock_path, lock_state, locked_runs, remove_stale_temporary, LockState};
        let (runs, temporaries) = locked_runs();
        if !dry_run {
            for temporary in &temporaries {
                remove_stale_temporary(temporary);
            }
        }
        let mut reports = Vec::new();
        for run_id in runs {
            let fate = match lock_state(&run_id) {
                LockState::Held => RunFate::Alive,
                // Removed meanwhile by another cleaner, or the run just ended.
                LockState::Missing => continue,
                LockState::Free(lock) => {
                    let fate = Self::reclaim_run(&run_id, dry_run);
                    if !dry_run && matches!(fate, RunFate::Reclaimed(_)) {
                        // The lock goes last, while still held: a cleaner that dies half-way
                        // leaves the run for the next one.
                        let _ = std::fs::remove_file(lock_path(&run_id));
                    }
                    drop(lock);
                    fate
                }
            };
            reports.push(RunReport { run_id, fate });
        }
        reports
    }

    /// After a process of run `run_id` has closed its own node (a `kestrel swap` that outlived
    /// its flight): if the flight is over, remove what is left of its namespace, unless another
    /// process still uses it. None if the flight still runs.
    pub fn reclaim_ended(run_id: &str) -> Option<RunFate> {
        use crate::runs::{lock_path, lock_state, LockState};
        match lock_state(run_id) {
            LockState::Held => None,
            LockState::Missing => Some(Self::reclaim_run(run_id, false)),
            LockState::Free(lock) => {
                let fate = Self::reclaim_run(run_id, false);
                if matches!(fate, RunFate::Reclaimed(_)) {
                    let _ = std::fs::remove_file(lock_path(run_id));
                }
                drop(lock);
                Some(fate)
            }
        }
    }
}

fn service_name(run_id: &str, channel: &str) -> Result<ServiceName, IpcError> {
    let name = format!("kestrel/{run_id}/{channel}");
    ipc!(ServiceName::new(&name), "service name {name}")
}

/// A process's membership of a run: it opens the run's channels.
pub struct Node {
    inner: iceoryx2::node::Node<KestrelService>,
    run_id: String,
}

type DataFactory<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<KestrelService, Wire<T>, Header>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<KestrelService>;

impl Node {
    /// The run this node belongs to.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The iceoryx2 node, for what the typed API does not cover.
    pub fn iceoryx2(&self) -> &iceoryx2::node::Node<KestrelService> {
        &self.inner
    }

    /// Remove the ports of dead processes from every channel of the run, so that no writer
    /// waits on a dead reader's full buffer and no slot stays taken. It takes milliseconds:
    /// call it from a supervisor when a process has died, never on the real-time path. Returns
    /// how many dead nodes were cleaned.
    pub fn clean_dead_nodes(&self) -> u64 {
        self.inner.try_cleanup_dead_nodes().cleanups
    }

    fn services<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<(DataFactory<T>, EventFactory), IpcError> {
        let name = channel.name;
        let data = port!(
            self.inner
                .service_builder(&service_name(&self.run_id, name)?)
                .publish_subscribe::<Wire<T>>()
                .user_header::<Header>()
                .max_publishers(channel.writers)
                .max_subscribers(channel.readers)
                .subscriber_max_buffer_size(channel.buffer)
                .history_size(0)
                .enable_safe_overflow(false)
                .open_or_create(),
            "channel {name}"
        )?;
        let event = port!(
            self.inner
                .service_builder(&service_name(&self.run_id, &format!("{name}.event"))?)
                .event()
                .max_notifiers(channel.writers)
                .max_listeners(channel.readers)
                .disable_notifier_created_event()
                .disable_notifier_dropped_event()
                .open_or_create(),
            "event of channel {name}"
        )?;
        Ok((data, event))
    }

    /// The writing end of `channel`.
    pub fn sender<T: Pod + Debug>(&self, channel: &Channel<T>, delivery: Delivery) -> Result<Sender<T>, IpcError> {
        let (data, event) = self.services(channel)?;
        let name = channel.name;
        let publisher = match delivery {
            Delivery::Blocking => data
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(patient_backpressure())
                .create(),
            Delivery::Lossy => data.publisher_builder().backpressure_strategy(BackpressureStrategy::DiscardData).create(),
        };
        let publisher = port!(publisher, "publisher of {name}")?;
        let notifier = port!(event.notifier_builder().create(), "notifier of {name}")?;
        Ok(Sender { publisher, notifier })
    }

    /// A reading end of `channel` that waits for the writers' wake-ups.
    pub fn receiver<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<Receiver<T>, IpcError> {
        let (data, event) = self.services(channel)?;
        let name = channel.name;
        let subscriber = port!(data.subscriber_builder().create(), "subscriber of {name}")?;
        let listener = port!(event.listener_builder().create(), "listener of {name}")?;
        Ok(Receiver { subscriber, listener: Some(listener), data })
    }

    /// A reading end of `channel` that only polls: it never waits, and no writer wakes it (the
    /// monitor, a second input read after the first).
    pub fn polling_receiver<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<Receiver<T>, IpcError> {
        let (data, _) = self.services(channel)?;
        let subscriber = port!(data.subscriber_builder().create(), "subscriber of {}", channel.name)?;
        Ok(Receiver { subscriber, listener: None, data })
    }
}

/// The writing end of a channel.
pub struct Sender<T: Pod + Debug> {
    publisher: Publisher<KestrelService, Wire<T>, Header>,
    notifier: Notifier<KestrelService>,
}

/// The reading end of a channel. A waiting receiver has a listener on the channel's event
/// service; a polling one has none, so that the writer's notify wakes only those who wait.
pub struct Receiver<T: Pod + Debug> {
    subscriber: Subscriber<KestrelService, Wire<T>, Header>,
    listener: Option<Listener<KestrelService>>,
    data: DataFactory<T>,
}

impl<T: Pod + Debug> Sender<T> {
    /// Connect to readers that came or went since the last call. `send` does it too, but a
    /// role calls this in its slack after the tick's work, so that mapping a newcomer's memory
    /// (a controller joining mid-flight) never delays a deadline.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        ipc!(self.publisher.update_connections(), "update connections")?;
        ipc!(self.notifier.update_connections(), "update connections")?;
        Ok(())
    }

    /// Publish `payload` with `header` (its `publish_ns` stamped now) and wake the readers.
    pub fn send(&self, header: Header, payload: T) -> Result<(), IpcError> {
        self.send_stamped(header, payload).map(|_| ())
    }

    /// Publish `payload` with `header` as it is and wake the readers: for a bridge that carries
    /// another host's message (docs/architecture.md §13), whose stamps are its writer's.
    #[inline]
    pub fn forward(&self, header: Header, payload: T) -> Result<(), IpcError> {
        let mut sample = ipc!(self.publisher.loan_uninit(), "loan")?;
        *sample.user_header_mut() = header;
        let sample = sample.write_payload(Wire(payload));
        ipc!(sample.send(), "send")?;
        ipc!(self.notifier.notify(), "notify")?;
        Ok(())
    }

    /// [`Sender::send`], returning the `publish_ns` it stamped: for a writer that measures its
    /// own round trip.
    pub fn send_stamped(&self, mut header: Header, payload: T) -> Result<u64, IpcError> {
        // Stamped just before the loan: the loan (a few ns from the pool) counts to the hop.
        header.publish_ns = crate::clock::monotonic_ns();
        self.forward(header, payload)?;
        Ok(header.publish_ns)
    }
}

impl<T: Pod + Debug> Receiver<T> {
    fn listener(&self) -> &Listener<KestrelService> {
        self.listener.as_ref().expect("only a waiting receiver (Node::receiver) waits")
    }

    /// Connect to writers that came or went since the last call (see
    /// [`Sender::update_connections`]).
    pub fn update_connections(&self) -> Result<(), IpcError> {
        ipc!(self.subscriber.update_connections(), "update connections")?;
        Ok(())
    }

    /// How many writers the channel has now (a writer of a dead process counts until the dead
    /// are cleaned).
    pub fn writers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory;
        self.data.dynamic_config().number_of_publishers()
    }

    /// The next sample, if one is there.
    pub fn try_receive(&self) -> Result<Option<(Header, T)>, IpcError> {
        let sample = ipc!(self.subscriber.receive(), "receive")?;
        Ok(sample.map(|s| (*s.user_header(), s.payload().0)))
    }

    /// The file descriptor that becomes readable when a writer notifies: for an event loop
    /// that waits on many things at once (the supervisor). Call [`Receiver::drain_wakeups`]
    /// when it fires.
    pub fn wakeup_fd(&self) -> RawFd {
        // SAFETY: the descriptor stays owned by the listener, which outlives every use here.
        unsafe { self.listener().file_descriptor().native_handle() }
    }

    /// Consume the pending wake-ups, so that the next wait waits again.
    pub fn drain_wakeups(&self) -> Result<(), IpcError> {
        woken(self.listener().try_wait(|_| {}))
    }

    /// Wait for a wake-up until CLOCK_MONOTONIC reaches `deadline_ns`, with `ppoll` on the
    /// listener's file descriptor: iceoryx2's own timed waits cannot wait less than a few
    /// milliseconds.
    pub fn wait_until_ns(&self, deadline_ns: u64) -> Result<(), IpcError> {
        let now = crate::clock::monotonic_ns();
        let remaining = deadline_ns.saturating_sub(now);
        let timeout =
            libc::timespec { tv_sec: (remaining / 1_000_000_000) as libc::time_t, tv_nsec: (remaining % 1_000_000_000) as libc::c_long };
        let mut poll = libc::pollfd { fd: self.wakeup_fd(), events: libc::POLLIN, revents: 0 };
        // SAFETY: one valid pollfd and a valid timeout; no signal mask change.
        let ready = unsafe { libc::ppoll(&mut poll, 1, &timeout, std::ptr::null()) };
        if ready > 0 {
            // Consume the notifications so the next poll waits again.
            woken(self.listener().try_wait(|_| {}))?;
        }
        Ok(())
    }

    /// Wait for input by `strategy`, at most until `limit`: the one waiting helper of the role
    /// loops. Returns on a wake-up, on a sample, or at the limit; spurious returns are fine,
    /// since every caller receives by tick and checks its own deadline or watchdog.
    ///
    /// - [`WaitStrategy::Event`]: sleep on the listener ([`Receiver::wait_until_ns`] for a
    ///   deadline, [`Receiver::wait`] otherwise).
    /// - [`WaitStrategy::Busy`]: poll the subscriber and yield the CPU between polls. The yield
    ///   is what lets a peer on the same core run: a pure spin starves it, a `yield_now` loop
    ///   hands over in about 2 µs. Only under the normal scheduler: a SCHED_FIFO spinner yields
    ///   only to its own priority, and the kernel throttles it. The writer still notifies, but a
    ///   notification is drained only before a sleep: while one is pending, iceoryx2 signals the
    ///   listener no more, so a hand-off caught by polling costs no syscall on either side. A
    ///   wait without a limit polls for [`BUSY_PATIENCE`], then sleeps on the listener.
    /// - [`WaitStrategy::Hybrid`]: as `Busy` for up to [`HYBRID_SPIN`], then as `Event` until
    ///   the limit.
    pub fn wait_for_input(&self, strategy: WaitStrategy, limit: WaitLimit) -> Result<(), IpcError> {
        match (strategy, limit) {
            (WaitStrategy::Event, WaitLimit::Forever) => self.wait(None),
            (WaitStrategy::Event, WaitLimit::For(timeout)) => self.wait(Some(timeout)),
            (WaitStrategy::Event, WaitLimit::UntilNs(deadline_ns)) => self.wait_until_ns(deadline_ns),
            (strategy, limit) => {
                let now = crate::clock::monotonic_ns();
                let end_ns = match limit {
                    WaitLimit::Forever => u64::MAX,
                    WaitLimit::For(timeout) => now.saturating_add(timeout.as_nanos().min(u64::MAX as u128) as u64),
                    WaitLimit::UntilNs(deadline_ns) => deadline_ns,
                };
                let spin = match (strategy, limit) {
                    // A receiver without a listener has nothing to sleep on: it polls to the end.
                    _ if self.listener.is_none() => u64::MAX,
                    (WaitStrategy::Hybrid, _) => HYBRID_SPIN.as_nanos() as u64,
                    (_, WaitLimit::Forever) => BUSY_PATIENCE.as_nanos() as u64,
                    _ => u64::MAX,
                };
                let spin_end_ns = now.saturating_add(spin).min(end_ns);
                loop {
                    // A sample found by polling leaves its notification pending, undrained: while
                    // one is pending, iceoryx2's notifier does not signal the listener again (its
                    // `notify` only sets the event's counter), so neither side makes a syscall
                    // per hand-off. Draining here cost a receive on this side and a send on the
                    // writer's, about half of a polled hop (docs/architecture.md §5).
                    if ipc!(self.subscriber.has_samples(), "poll")? {
                        return Ok(());
                    }
                    let now = crate::clock::monotonic_ns();
                    if now >= end_ns {
                        return Ok(());
                    }
                    if now >= spin_end_ns {
                        break;
                    }
                    std::thread::yield_now();
                }
                // Polled long enough: sleep on the writer's notification for the rest. First the
                // notification left pending is taken, so that the sleep is a real one, and the
                // subscriber looked at once more: a sample published while that notification was
                // pending signalled nothing of its own. After the drain every publish signals,
                // so a sample that comes now ends the sleep at once.
                if let Some(listener) = &self.listener {
                    woken(listener.try_wait(|_| {}))?;
                }
                if ipc!(self.subscriber.has_samples(), "poll")? {
                    return Ok(());
                }
                match limit {
                    WaitLimit::Forever => self.wait(None),
                    _ => self.wait_until_ns(end_ns),
                }
            }
        }
    }

    /// Wait for a wake-up, at most `timeout` (None: forever). Spurious wake-ups are fine: the
    /// caller receives by tick.
    pub fn wait(&self, timeout: Option<Duration>) -> Result<(), IpcError> {
        match timeout {
            Some(timeout) => woken(self.listener().timed_wait(|_| {}, timeout)),
            None => woken(self.listener().blocking_wait(|_| {})),
        }
    }
}

/// A wait's outcome: a signal that interrupts it (SIGSTOP and SIGCONT, a debugger attaching, a
/// timer) is a spurious wake-up, never an error — the caller receives by tick and checks its
/// own deadline, and a role must survive being stopped and continued.
fn woken(result: Result<u64, ListenerWaitError>) -> Result<(), IpcError> {
    match result {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ipc_error("wait")(&e)),
    }
}
