//! The bridge (docs/architecture.md §13): which channels of a run leave this host and which come
//! in ([`Routes`]), and the two threads that carry them ([`Bridge`]).
//!
//! - **Out**: one thread with a waiting receiver per outgoing channel; it sleeps in one `poll` on
//!   their wake-up descriptors and, when any fires, drains every channel in the order the routes
//!   were given, each message put on the channel's key ([`crate::channel_key`]) as it is
//!   ([`crate::frame`]: the writer's header, stamps included, and payload).
//! - **In**: one Zenoh subscriber on all of the run's channel keys, so that messages come out of
//!   one queue in the order the other host put them; one thread publishes each into the local
//!   channel of its key with the header unchanged ([`runtime::channel::Sender::forward`]).
//!
//! Lockstep (blocking delivery) loses nothing: Zenoh blocks the putter when its queue is full and
//! the local writer waits for its readers. Realtime drops, as a local realtime writer does, and
//! the reader counts the gap by tick.
//!
//! Allocation: the bridge's own per-message path reuses one buffer, but Zenoh 1.10 takes a put's
//! payload as owned bytes (a `&[u8]` is copied into a new `Vec`) and allocates each received
//! sample; neither is avoidable through its public API without its shared-memory feature, which
//! is for one host. The bridge's threads are not the roles' real-time path: a role on either side
//! still reads and writes only its host's shared memory.

use std::fmt::Debug;
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use bytemuck::Pod;
use runtime::channel::{Channel, Delivery, Namespace, Node, Receiver, Sender};
use runtime::clock::ClockOffset;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::{channel_key, frame, zenoh_error, Link, LinkError};

/// How often the bridge's threads look at the stop flag while nothing comes.
const STOP_POLL: Duration = Duration::from_millis(50);

/// Messages the in-thread's Zenoh queue holds: lockstep's back-pressure reaches the other
/// host once it is full.
const IN_QUEUE: usize = 4096;

trait Outbound {
    fn wakeup_fd(&self) -> RawFd;
    fn pump(&mut self, clock: Option<&ClockOffset>) -> Result<u64, LinkError>;
}

trait Inbound {
    fn deliver(&mut self, bytes: &[u8]) -> Result<bool, LinkError>;
}

type OutOpener = Box<dyn FnOnce(&Node, &zenoh::Session, &str, Delivery) -> Result<Box<dyn Outbound>, LinkError> + Send>;
type InOpener = Box<dyn FnOnce(&Node, Delivery) -> Result<Box<dyn Inbound>, LinkError> + Send>;

struct Out<T: Pod + Debug> {
    receiver: Receiver<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
    buffer: Vec<u8>,
}

impl<T: Pod + Debug> Outbound for Out<T> {
    fn wakeup_fd(&self) -> RawFd {
        self.receiver.wakeup_fd()
    }

    fn pump(&mut self, clock: Option<&ClockOffset>) -> Result<u64, LinkError> {
        // Wake-ups first: one that comes after this drain wakes the next poll.
        self.receiver.drain_wakeups()?;
        let mut sent = 0;
        while let Some((mut header, payload)) = self.receiver.try_receive()? {
            if let Some(clock) = clock {
                // What a role on this host stamped: its receive of its input and its publish.
                // The rest of the header is the input's, stamped on the other host already.
                header.receive_ns = clock.to_reference(header.receive_ns);
                header.publish_ns = clock.to_reference(header.publish_ns);
            }
            frame::encode(&header, &payload, &mut self.buffer);
            self.publisher.put(&self.buffer[..]).wait().map_err(zenoh_error(format!("put on {}", self.publisher.key_expr())))?;
            sent += 1;
        }
        Ok(sent)
    }
}

struct In<T: Pod + Debug> {
    sender: Sender<T>,
}

impl<T: Pod + Debug> Inbound for In<T> {
    fn deliver(&mut self, bytes: &[u8]) -> Result<bool, LinkError> {
        match frame::decode::<T>(bytes) {
            Some((header, payload)) => {
                self.sender.forward(header, payload)?;
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

/// Which channels of a run leave this host (`outbound`) and which come in from the other
/// (`inbound`). The other host's routes are the mirror image.
#[derive(Default)]
pub struct Routes {
    outbound: Vec<(&'static str, OutOpener)>,
    inbound: Vec<(&'static str, InOpener)>,
}

impl Routes {
    /// No channel yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Carry `channel`'s messages written on this host to the other.
    pub fn outbound<T: Pod + Debug + 'static>(mut self, channel: Channel<T>) -> Self {
        let opener: OutOpener = Box::new(move |node: &Node, session: &zenoh::Session, run_id: &str, delivery: Delivery| {
            let receiver = node.watched_receiver(&channel)?;
            let key = channel_key(run_id, channel.name());
            let congestion = match delivery {
                Delivery::Blocking => zenoh::qos::CongestionControl::Block,
                Delivery::Lossy => zenoh::qos::CongestionControl::Drop,
            };
            let publisher = session
                .declare_publisher(key.clone())
                .congestion_control(congestion)
                .express(true)
                .priority(zenoh::qos::Priority::RealTime)
                .allowed_destination(zenoh::sample::Locality::Remote)
                .wait()
                .map_err(zenoh_error(format!("declare a publisher on {key}")))?;
            let out: Box<dyn Outbound> = Box::new(Out { receiver, publisher, buffer: Vec::with_capacity(frame::frame_len::<T>()) });
            Ok(out)
        });
        self.outbound.push((channel.name(), opener));
        self
    }

    /// Carry `channel`'s messages written on the other host into this host's channel.
    pub fn inbound<T: Pod + Debug + 'static>(mut self, channel: Channel<T>) -> Self {
        let opener: InOpener = Box::new(move |node: &Node, delivery: Delivery| {
            let inbound: Box<dyn Inbound> = Box::new(In { sender: node.sender(&channel, delivery)? });
            Ok(inbound)
        });
        self.inbound.push((channel.name(), opener));
        self
    }
}

/// Messages per channel, in route order.
type PerChannel = Vec<(String, u64)>;

/// What a bridge carried, per channel.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BridgeCounts {
    /// Messages put on the link, per outgoing channel.
    pub sent: Vec<(String, u64)>,
    /// Messages published here, per incoming channel.
    pub received: Vec<(String, u64)>,
    /// Messages that were not a message of their channel, or came on a key of no channel.
    pub refused: u64,
}

/// The two threads that carry a run's [`Routes`] over a [`Link`]. Dropping it stops them;
/// [`Bridge::stop`] also says what they carried.
pub struct Bridge {
    stop: Arc<AtomicBool>,
    out: Option<JoinHandle<Result<PerChannel, LinkError>>>,
    into: Option<JoinHandle<Result<(PerChannel, u64), LinkError>>>,
}

impl Bridge {
    /// Open every route (each thread its own node of `namespace`, named `<label>-out` and
    /// `<label>-in`) and start carrying. Returns once every port exists, or the first error.
    ///
    /// `clock`: this host's clock against the other's, on the side whose roles' stamps must go
    /// out on the other's clock (the joining host's); None on the flight's host. `flight` is the
    /// flight's run id, which names the link's keys (the joining host's namespace is its own).
    pub fn start(
        link: &Link,
        namespace: &Namespace,
        flight: &str,
        routes: Routes,
        delivery: Delivery,
        label: &str,
        clock: Option<ClockOffset>,
    ) -> Result<Bridge, LinkError> {
        let stop = Arc::new(AtomicBool::new(false));
        let run_id = flight.to_string();
        let (opened_tx, opened) = std::sync::mpsc::sync_channel::<Result<(), LinkError>>(2);

        let out = {
            let (stop, session, run_id) = (stop.clone(), link.session().clone(), run_id.clone());
            let openers = routes.outbound;
            spawn_carrier(
                format!("{label}-out"),
                namespace.clone(),
                opened_tx.clone(),
                move |node| {
                    openers.into_iter().map(|(channel, opener)| Ok((channel, opener(node, &session, &run_id, delivery)?))).collect()
                },
                move |ports| carry_out(&stop, ports, clock.as_ref()),
            )?
        };

        let into = {
            let key = channel_key(&run_id, "*");
            let subscriber = link
                .session()
                .declare_subscriber(key.clone())
                .with(zenoh::handlers::FifoChannel::new(IN_QUEUE))
                .allowed_origin(zenoh::sample::Locality::Remote)
                .wait()
                .map_err(zenoh_error(format!("declare a subscriber on {key}")))?;
            let (stop, openers) = (stop.clone(), routes.inbound);
            spawn_carrier(
                format!("{label}-in"),
                namespace.clone(),
                opened_tx,
                move |node| openers.into_iter().map(|(channel, opener)| Ok((channel, opener(node, delivery)?))).collect(),
                move |ports| carry_in(&stop, &subscriber, ports),
            )?
        };

        let mut bridge = Bridge { stop, out: Some(out), into: Some(into) };
        for _ in 0..2 {
            match opened.recv() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    bridge.halt();
                    return Err(e);
                }
                Err(_) => {
                    bridge.halt();
                    return Err(LinkError::Peer("a bridge thread ended while opening its ports".into()));
                }
            }
        }
        Ok(bridge)
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(out) = self.out.take() {
            let _ = out.join();
        }
        if let Some(into) = self.into.take() {
            let _ = into.join();
        }
    }

    /// Stop carrying (what is queued locally is carried first) and say what was carried.
    pub fn stop(mut self) -> Result<BridgeCounts, LinkError> {
        self.stop.store(true, Ordering::Relaxed);
        let thread_died = || LinkError::Peer("a bridge thread panicked".into());
        let sent = self.out.take().map(|t| t.join().map_err(|_| thread_died())).transpose()?.transpose()?.unwrap_or_default();
        let (received, refused) =
            self.into.take().map(|t| t.join().map_err(|_| thread_died())).transpose()?.transpose()?.unwrap_or_default();
        Ok(BridgeCounts { sent, received, refused })
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        self.halt();
    }
}

/// A bridge thread named `name`: its own node of `namespace`, the ports `open` makes on it
/// (whether they opened goes to `opened`), then `carry` over them until the bridge stops. A
/// thread whose ports did not open carries nothing.
fn spawn_carrier<P: 'static, R: Default + Send + 'static>(
    name: String,
    namespace: Namespace,
    opened: std::sync::mpsc::SyncSender<Result<(), LinkError>>,
    open: impl FnOnce(&Node) -> Result<Vec<(&'static str, P)>, LinkError> + Send + 'static,
    carry: impl FnOnce(&mut [(&'static str, P)]) -> Result<R, LinkError> + Send + 'static,
) -> Result<JoinHandle<Result<R, LinkError>>, LinkError> {
    let node_name = name.clone();
    std::thread::Builder::new()
        .name(name.clone())
        .spawn(move || {
            let ports = namespace.node(&node_name).map_err(LinkError::from).and_then(|node| open(&node).map(|ports| (node, ports)));
            match ports {
                Ok((_node, mut ports)) => {
                    let _ = opened.send(Ok(()));
                    carry(&mut ports)
                }
                Err(e) => {
                    let _ = opened.send(Err(e));
                    Ok(R::default())
                }
            }
        })
        .map_err(|source| LinkError::Io { context: format!("start the bridge's thread {name}"), source })
}

fn carry_out(
    stop: &AtomicBool,
    ports: &mut [(&'static str, Box<dyn Outbound>)],
    clock: Option<&ClockOffset>,
) -> Result<PerChannel, LinkError> {
    let mut counts = vec![0u64; ports.len()];
    let mut fds: Vec<libc::pollfd> =
        ports.iter().map(|(_, p)| libc::pollfd { fd: p.wakeup_fd(), events: libc::POLLIN, revents: 0 }).collect();
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        // Drain in route order until a whole pass finds nothing: a message that arrives during a
        // pass is carried in the next.
        loop {
            let mut any = 0;
            for (i, (_, port)) in ports.iter_mut().enumerate() {
                let sent = port.pump(clock)?;
                counts[i] += sent;
                any += sent;
            }
            if any == 0 {
                break;
            }
        }
        if stopping {
            break;
        }
        for fd in &mut fds {
            fd.revents = 0;
        }
        // SAFETY: `fds` is a valid array of pollfd whose descriptors the ports own.
        unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, STOP_POLL.as_millis() as libc::c_int) };
    }
    Ok(ports.iter().zip(counts).map(|((name, _), n)| (name.to_string(), n)).collect())
}

fn carry_in(
    stop: &AtomicBool,
    subscriber: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    ports: &mut [(&'static str, Box<dyn Inbound>)],
) -> Result<(PerChannel, u64), LinkError> {
    let mut counts = vec![0u64; ports.len()];
    let mut refused = 0;
    loop {
        // The stop is looked at before every sample, not only when the link is quiet: a realtime
        // flight sends every millisecond, and a bridge that waited for a quiet moment would
        // outlive its role until the flight ended (a retired remote controller whose
        // `kestrel join` hung on in its bridge until the supervisor killed the stand-in).
        let sample = if stop.load(Ordering::Relaxed) {
            // What is queued is carried, without waiting for more.
            match subscriber.try_recv() {
                Ok(Some(sample)) => sample,
                _ => break,
            }
        } else {
            match subscriber.recv_timeout(STOP_POLL) {
                Ok(Some(sample)) => sample,
                Ok(None) => continue,
                // The session is closed.
                Err(_) => break,
            }
        };
        let key = sample.key_expr().as_str();
        let channel = key.rsplit('/').next().unwrap_or("");
        let Some(i) = ports.iter().position(|(name, _)| *name == channel) else {
            refused += 1;
            continue;
        };
        let bytes = sample.payload().to_bytes();
        if ports[i].1.deliver(&bytes)? {
            counts[i] += 1;
        } else {
            refused += 1;
        }
    }
    Ok((ports.iter().zip(counts).map(|((name, _), n)| (name.to_string(), n)).collect(), refused))
}
