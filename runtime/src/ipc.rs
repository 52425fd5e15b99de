//! Channels over iceoryx2 (ARCHITECTURE 2): each publish-subscribe service paired with an event
//! service for wake-ups, all under one namespace per run (iceoryx2 prefix and root path), and
//! the namespace's cleanup.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::messages::Header;
use crate::service::KestrelService;

/// Any iceoryx2 failure, with what Kestrel was doing.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {context}: {detail}")]
pub struct IpcError {
    pub context: String,
    pub detail: String,
}

fn ipc_error(context: impl Into<String>) -> impl FnOnce(&dyn Debug) -> IpcError {
    let context = context.into();
    move |detail| IpcError { context, detail: format!("{detail:?}") }
}

macro_rules! ipc {
    ($expr:expr, $($context:tt)*) => {
        $expr.map_err(|e| ipc_error(format!($($context)*))(&e))
    };
}

/// How a role waits for its input (`[runtime] wait`; ARCHITECTURE 4, IceoryxNotes "Latency
/// by waiting strategy"). Measured against each other by `kestrel bench`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitStrategy {
    /// Sleep on the channel's event service until the writer notifies (the default).
    #[default]
    Event,
    /// Poll the subscriber, yielding the CPU between polls; for the normal scheduler only.
    Busy,
}

impl WaitStrategy {
    /// Every strategy, as written in the configuration.
    pub const ALL: [WaitStrategy; 2] = [WaitStrategy::Event, WaitStrategy::Busy];

    /// What a configuration or a flag may say.
    pub const ALLOWED: &'static str =
        "\"event\" (sleep until the writer notifies) or \"busy\" (poll and yield; under the normal scheduler only)";

    /// "event" or "busy".
    pub fn name(self) -> &'static str {
        match self {
            WaitStrategy::Event => "event",
            WaitStrategy::Busy => "busy",
        }
    }

    /// The strategy named `text`, if any.
    pub fn parse(text: &str) -> Option<WaitStrategy> {
        Self::ALL.into_iter().find(|s| s.name() == text)
    }
}

/// How long [`Receiver::wait_for_input`] may wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitLimit {
    /// Until input comes.
    Forever,
    /// At most this long (watchdogs, in whole milliseconds at best with events: IceoryxNotes).
    For(Duration),
    /// Until CLOCK_MONOTONIC reaches this, ns (a command deadline).
    UntilNs(u64),
}

/// Subscriber buffer: deep enough that a monitor in lockstep never drops (back-pressure
/// applies there), and that a realtime consumer one tick behind still finds its sample.
pub const BUFFER: usize = 1024;

/// Writers or readers a channel admits at most. The command channel has the active
/// controller, the shadows of pending swaps, a standby and a replacement, and a dead controller
/// holds its slot until iceoryx2 cleans dead nodes (IceoryxNotes); each controller reads
/// sensors, estimate, control and control_ack.
pub const MAX_PORTS: usize = 8;

/// (writers, readers) of a channel. A publisher's data segment holds readers x [`BUFFER`]
/// samples, and every reader maps it: the plant maps each new controller's command segment
/// when it connects, mid-flight for a swap, so the command channel admits only the readers it
/// has (plant, monitor) and a spare — a quarter of the memory to map and lock.
fn ports(channel: &str) -> (usize, usize) {
    match channel {
        "command" => (MAX_PORTS, 4),
        "swap_request" => (MAX_PORTS, 2),
        _ => (2, 2 * MAX_PORTS),
    }
}

/// The shared-memory namespace of one run.
#[derive(Debug, Clone)]
pub struct Namespace {
    pub run_id: String,
    config: iceoryx2::config::Config,
}

impl Namespace {
    /// The iceoryx2 prefix of a run: `kestrel_<run-id>_`.
    pub fn prefix(run_id: &str) -> String {
        format!("kestrel_{run_id}_")
    }

    /// The iceoryx2 root path of a run.
    pub fn root(run_id: &str) -> std::path::PathBuf {
        std::env::temp_dir().join("kestrel-iceoryx2").join(run_id)
    }

    pub fn new(run_id: &str) -> Result<Self, IpcError> {
        // Kestrel configures iceoryx2 in code; its notice about a missing config file is noise.
        set_log_level(LogLevel::Error);
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix = ipc!(FileName::new(Self::prefix(run_id).as_bytes()), "prefix for run {run_id}")?;
        let root = Self::root(run_id);
        let root_text = format!("{}/", root.display());
        config.global.set_root_path(&ipc!(Path::new(root_text.as_bytes()), "root path {root_text}")?);
        Ok(Self { run_id: run_id.to_string(), config })
    }

    /// A node of this namespace that leaves signals to Kestrel.
    pub fn node(&self, name: &str) -> Result<Node<KestrelService>, IpcError> {
        let node_name = ipc!(NodeName::new(name), "node name {name}")?;
        ipc!(
            NodeBuilder::new()
                .name(&node_name)
                .config(&self.config)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<KestrelService>(),
            "create node {name} in run {}",
            self.run_id
        )
    }

    /// Remove everything the run left in `/dev/shm` and its root path. Call it when no process
    /// of the run is alive.
    pub fn cleanup(run_id: &str) {
        let prefix = Self::prefix(run_id);
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for entry in entries.flatten() {
                if entry.file_name().to_string_lossy().starts_with(&prefix) {
                    let _ = std::fs::remove_file(entry.path());
                }
            }
        }
        let root = Self::root(run_id);
        let _ = std::fs::remove_dir_all(&root);
        // The parent holds every run's root; it goes with the last one.
        if let Some(parent) = root.parent() {
            let _ = std::fs::remove_dir(parent);
        }
    }

    /// Whether a run's `channel` exists, without creating it: how `kestrel swap` tells a running
    /// flight from an unknown run id.
    pub fn has_channel(&self, channel: &str) -> Result<bool, IpcError> {
        let name = service_name(&self.run_id, channel)?;
        ipc!(
            <KestrelService as iceoryx2::service::Service>::does_exist(
                &name,
                &self.config,
                iceoryx2::service::messaging_pattern::MessagingPattern::PublishSubscribe
            ),
            "look up channel {channel} of run {}",
            self.run_id
        )
    }

    /// What the run still holds in `/dev/shm` (empty after a clean exit).
    pub fn leftovers(run_id: &str) -> Vec<String> {
        let prefix = Self::prefix(run_id);
        std::fs::read_dir("/dev/shm")
            .map(|entries| {
                entries
                    .flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&prefix))
                    .collect()
            })
            .unwrap_or_default()
    }
}

fn service_name(run_id: &str, channel: &str) -> Result<ServiceName, IpcError> {
    let name = format!("kestrel/{run_id}/{channel}");
    ipc!(ServiceName::new(&name), "service name {name}")
}

/// The writing end of a channel.
pub struct Sender<T: Debug + ZeroCopySend + Copy + 'static> {
    publisher: Publisher<KestrelService, T, Header>,
    notifier: Notifier<KestrelService>,
}

/// The reading end of a channel. A waiting receiver has a listener on the channel's event
/// service; a polling one (monitor, supervisor, a second input read after the first) has none,
/// so that the writer's notify wakes only those who wait.
pub struct Receiver<T: Debug + ZeroCopySend + Copy + 'static> {
    subscriber: Subscriber<KestrelService, T, Header>,
    listener: Option<Listener<KestrelService>>,
}

/// Open (or create) the publish-subscribe service of `channel` and its event service.
fn services<T: Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<KestrelService>,
    run_id: &str,
    channel: &str,
) -> Result<
    (
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<KestrelService, T, Header>,
        iceoryx2::service::port_factory::event::PortFactory<KestrelService>,
    ),
    IpcError,
> {
    let data = ipc!(
        node.service_builder(&service_name(run_id, channel)?)
            .publish_subscribe::<T>()
            .user_header::<Header>()
            .max_publishers(ports(channel).0)
            .max_subscribers(ports(channel).1)
            .subscriber_max_buffer_size(BUFFER)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create(),
        "channel {channel}"
    )?;
    let event = ipc!(
        node.service_builder(&service_name(run_id, &format!("{channel}.event"))?)
            .event()
            .max_notifiers(ports(channel).0)
            .max_listeners(ports(channel).1)
            .disable_notifier_created_event()
            .disable_notifier_dropped_event()
            .open_or_create(),
        "event of channel {channel}"
    )?;
    Ok((data, event))
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Sender<T> {
    /// `blocking`: wait for a full subscriber buffer to drain (lockstep back-pressure) rather
    /// than drop the sample for it (realtime).
    pub fn new(node: &Node<KestrelService>, run_id: &str, channel: &str, blocking: bool) -> Result<Self, IpcError> {
        let (data, event) = services::<T>(node, run_id, channel)?;
        let strategy = if blocking { BackpressureStrategy::RetryUntilDelivered } else { BackpressureStrategy::DiscardData };
        let publisher = ipc!(data.publisher_builder().backpressure_strategy(strategy).create(), "publisher of {channel}")?;
        let notifier = ipc!(event.notifier_builder().create(), "notifier of {channel}")?;
        Ok(Self { publisher, notifier })
    }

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

    /// [`Sender::send`], returning the `publish_ns` it stamped: for a writer that measures its
    /// own round trip (the transport floor of `kestrel bench`, ARCHITECTURE 4).
    pub fn send_stamped(&self, mut header: Header, payload: T) -> Result<u64, IpcError> {
        let mut sample = ipc!(self.publisher.loan_uninit(), "loan")?;
        header.publish_ns = crate::clock::monotonic_ns();
        *sample.user_header_mut() = header;
        let sample = sample.write_payload(payload);
        ipc!(sample.send(), "send")?;
        ipc!(self.notifier.notify(), "notify")?;
        Ok(header.publish_ns)
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Receiver<T> {
    /// A receiver that waits for the writer's wake-ups.
    pub fn new(node: &Node<KestrelService>, run_id: &str, channel: &str) -> Result<Self, IpcError> {
        let (data, event) = services::<T>(node, run_id, channel)?;
        let subscriber = ipc!(data.subscriber_builder().create(), "subscriber of {channel}")?;
        let listener = ipc!(event.listener_builder().create(), "listener of {channel}")?;
        Ok(Self { subscriber, listener: Some(listener) })
    }

    /// A receiver that only polls: it never waits, and no writer wakes it.
    pub fn polling(node: &Node<KestrelService>, run_id: &str, channel: &str) -> Result<Self, IpcError> {
        let (data, _) = services::<T>(node, run_id, channel)?;
        let subscriber = ipc!(data.subscriber_builder().create(), "subscriber of {channel}")?;
        Ok(Self { subscriber, listener: None })
    }

    fn listener(&self) -> &Listener<KestrelService> {
        self.listener.as_ref().expect("only a waiting receiver (Receiver::new) waits")
    }

    /// Connect to writers that came or went since the last call (see
    /// [`Sender::update_connections`]).
    pub fn update_connections(&self) -> Result<(), IpcError> {
        ipc!(self.subscriber.update_connections(), "update connections")?;
        Ok(())
    }

    /// The next sample, if one is there.
    pub fn try_receive(&self) -> Result<Option<(Header, T)>, IpcError> {
        let sample = ipc!(self.subscriber.receive(), "receive")?;
        Ok(sample.map(|s| (*s.user_header(), *s.payload())))
    }

    /// Wait for a wake-up until CLOCK_MONOTONIC reaches `deadline_ns`, with `ppoll` on the
    /// listener's file descriptor: iceoryx2's own timed waits cannot wait less than a few
    /// milliseconds (IceoryxNotes).
    pub fn wait_until_ns(&self, deadline_ns: u64) -> Result<(), IpcError> {
        let now = crate::clock::monotonic_ns();
        let remaining = deadline_ns.saturating_sub(now);
        let timeout = libc::timespec {
            tv_sec: (remaining / 1_000_000_000) as libc::time_t,
            tv_nsec: (remaining % 1_000_000_000) as libc::c_long,
        };
        let mut poll = libc::pollfd {
            fd: unsafe { self.listener().file_descriptor().native_handle() },
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd and a valid timeout; no signal mask change.
        let ready = unsafe { libc::ppoll(&mut poll, 1, &timeout, std::ptr::null()) };
        if ready > 0 {
            // Consume the notifications so the next poll waits again.
            ipc!(self.listener().try_wait(|_| {}), "wait")?;
        }
        Ok(())
    }

    /// Wait for input by `strategy`, at most until `limit`: the one waiting helper of the role
    /// loops (`[runtime] wait`, ARCHITECTURE 4). Returns on a wake-up, on a sample, or at the
    /// limit; spurious returns are fine, since every caller receives by tick and checks its own
    /// deadline or watchdog.
    ///
    /// - [`WaitStrategy::Event`]: sleep on the listener ([`Receiver::wait_until_ns`] for a
    ///   deadline, [`Receiver::wait`] otherwise).
    /// - [`WaitStrategy::Busy`]: poll the subscriber and yield the CPU between polls. The yield
    ///   is what lets a peer on the same core run: a pure spin starves it (IceoryxNotes:
    ///   "unusable, p50 8 ms"), a `yield_now` loop hands over in about 2 µs. Only under the normal
    ///   scheduler: a SCHED_FIFO spinner yields only to its own priority, and the kernel
    ///   throttles it (`sched_rt_runtime_us`). The writer still notifies; the notifications are
    ///   drained when a sample is found, so that the listener's socket never fills.
    pub fn wait_for_input(&self, strategy: WaitStrategy, limit: WaitLimit) -> Result<(), IpcError> {
        match (strategy, limit) {
            (WaitStrategy::Event, WaitLimit::Forever) => self.wait(None),
            (WaitStrategy::Event, WaitLimit::For(timeout)) => self.wait(Some(timeout)),
            (WaitStrategy::Event, WaitLimit::UntilNs(deadline_ns)) => self.wait_until_ns(deadline_ns),
            (WaitStrategy::Busy, limit) => {
                let end_ns = match limit {
                    WaitLimit::Forever => u64::MAX,
                    WaitLimit::For(timeout) => {
                        crate::clock::monotonic_ns().saturating_add(timeout.as_nanos().min(u64::MAX as u128) as u64)
                    }
                    WaitLimit::UntilNs(deadline_ns) => deadline_ns,
                };
                loop {
                    if ipc!(self.subscriber.has_samples(), "poll")? {
                        if let Some(listener) = &self.listener {
                            ipc!(listener.try_wait(|_| {}), "drain notifications")?;
                        }
                        return Ok(());
                    }
                    if crate::clock::monotonic_ns() >= end_ns {
                        return Ok(());
                    }
                    std::thread::yield_now();
                }
            }
        }
    }

    /// Wait for a wake-up, at most `timeout` (None: forever). Spurious wake-ups are fine: the
    /// caller receives by tick.
    pub fn wait(&self, timeout: Option<Duration>) -> Result<(), IpcError> {
        match timeout {
            Some(timeout) => ipc!(self.listener().timed_wait(|_| {}, timeout), "wait")?,
            None => ipc!(self.listener().blocking_wait(|_| {}), "wait")?,
        };
        Ok(())
    }
}
