//! The ends of a channel: [`Sender`] publishes and wakes the readers, [`Receiver`] takes samples
//! and waits for input by a [`WaitStrategy`].

use std::cell::Cell;
use std::fmt::Debug;
use std::os::fd::RawFd;
use std::time::Duration;

use bytemuck::Pod;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2_cal::event::ListenerWaitError;

use super::doorbell::Doorbell;
use super::error::{ipc, ipc_error, IpcError};
use super::policy::{WaitLimit, WaitStrategy, BUSY_PATIENCE, HYBRID_SPIN};
use super::Wire;
use crate::service::KestrelService;
use crate::wire::Header;

pub(super) type DataFactory<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<KestrelService, Wire<T>, Header>;

/// The writing end of a channel: after each publish it rings the channel's doorbell and
/// notifies its event service (which costs nothing while no event loop listens).
pub struct Sender<T: Pod + Debug> {
    pub(super) publisher: Publisher<KestrelService, Wire<T>, Header>,
    pub(super) notifier: Notifier<KestrelService>,
    pub(super) doorbell: Doorbell,
}

/// The reading end of a channel. A waiting receiver sleeps on the channel's doorbell, and a
/// watched one also has a listener on its event service for an event loop's file descriptor;
/// a polling one has neither and never sleeps.
pub struct Receiver<T: Pod + Debug> {
    pub(super) subscriber: Subscriber<KestrelService, Wire<T>, Header>,
    pub(super) listener: Option<Listener<KestrelService>>,
    pub(super) doorbell: Option<Doorbell>,
    /// The doorbell's rings when this receiver last looked: a sleep ends at once if a ring came
    /// since, so that no wake-up between a look for a sample and the sleep is lost.
    pub(super) seen: Cell<u32>,
    pub(super) data: DataFactory<T>,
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
        self.doorbell.ring();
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
        self.listener.as_ref().expect("only a watched receiver (Node::watched_receiver) has a file descriptor")
    }

    fn doorbell(&self) -> &Doorbell {
        self.doorbell.as_ref().expect("only a waiting receiver (Node::receiver) waits")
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

    /// Consume the pending wake-ups, so that the next wait waits again: the listener's
    /// notifications (a watched receiver's event loop) and the doorbell's rings.
    pub fn drain_wakeups(&self) -> Result<(), IpcError> {
        if let Some(doorbell) = &self.doorbell {
            self.seen.set(doorbell.rings());
        }
        match &self.listener {
            Some(listener) => woken(listener.try_wait(|_| {})),
            None => Ok(()),
        }
    }

    /// Wait for a wake-up until CLOCK_MONOTONIC reaches `deadline_ns`.
    pub fn wait_until_ns(&self, deadline_ns: u64) -> Result<(), IpcError> {
        self.sleep(Some(deadline_ns));
        Ok(())
    }

    /// Sleep on the doorbell until a ring this receiver has not seen, at most until
    /// CLOCK_MONOTONIC reaches `deadline_ns` (None: until rung). Every wait of a receiver goes
    /// here: a futex wait, one syscall, and on the writer's side one wake, made only while a
    /// reader sleeps (docs/benchmarks/, the hop before and after the doorbell). A ring that
    /// came since the last look ends it at once; a spurious return (a signal, another writer's
    /// ring) is fine, since every caller receives by tick.
    fn sleep(&self, deadline_ns: Option<u64>) {
        let doorbell = self.doorbell();
        let seen = self.seen.get();
        if doorbell.rings() == seen {
            doorbell.sleep(seen, deadline_ns);
        }
        self.seen.set(doorbell.rings());
    }

    /// Wait for input by `strategy`, at most until `limit`: the one waiting helper of the role
    /// loops. Returns on a wake-up, on a sample, or at the limit; spurious returns are fine,
    /// since every caller receives by tick and checks its own deadline or watchdog.
    ///
    /// - [`WaitStrategy::Event`]: sleep on the doorbell ([`Receiver::wait_until_ns`] for a
    ///   deadline, [`Receiver::wait`] otherwise).
    /// - [`WaitStrategy::Busy`]: poll the subscriber and yield the CPU between polls. The yield
    ///   is what lets a peer on the same core run: a pure spin starves it, a `yield_now` loop
    ///   hands over in about 2 µs. Only under the normal scheduler: a SCHED_FIFO spinner yields
    ///   only to its own priority, and the kernel throttles it. The writer still rings, but no
    ///   reader sleeps, so a hand-off caught by polling costs no syscall on either side. A wait
    ///   without a limit polls for [`BUSY_PATIENCE`], then sleeps on the doorbell.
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
                    // A receiver without a doorbell has nothing to sleep on: it polls to the end.
                    _ if self.doorbell.is_none() => u64::MAX,
                    (WaitStrategy::Hybrid, _) => HYBRID_SPIN.as_nanos() as u64,
                    (_, WaitLimit::Forever) => BUSY_PATIENCE.as_nanos() as u64,
                    _ => u64::MAX,
                };
                let spin_end_ns = now.saturating_add(spin).min(end_ns);
                loop {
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
                // Polled long enough: sleep on the doorbell for the rest. The rings the polling
                // saw are taken as seen first, so that the sleep is a real one, and the
                // subscriber is looked at once more: a sample published before that look rang
                // before it, one published after it rings a count the sleep has not seen and
                // ends it at once.
                if let Some(doorbell) = &self.doorbell {
                    self.seen.set(doorbell.rings());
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
        let deadline_ns = timeout.map(|t| crate::clock::monotonic_ns().saturating_add(t.as_nanos().min(u128::from(u64::MAX)) as u64));
        self.sleep(deadline_ns);
        Ok(())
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
