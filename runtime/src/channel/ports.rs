//! The ends of a channel: [`Sender`] publishes and wakes the readers, [`Receiver`] takes samples
//! and waits for input by a [`WaitStrategy`].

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

use super::error::{ipc, ipc_error, IpcError};
use super::policy::{WaitLimit, WaitStrategy, BUSY_PATIENCE, HYBRID_SPIN};
use super::Wire;
use crate::service::KestrelService;
use crate::wire::Header;

pub(super) type DataFactory<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<KestrelService, Wire<T>, Header>;

/// The writing end of a channel.
pub struct Sender<T: Pod + Debug> {
    pub(super) publisher: Publisher<KestrelService, Wire<T>, Header>,
    pub(super) notifier: Notifier<KestrelService>,
}

/// The reading end of a channel. A waiting receiver has a listener on the channel's event
/// service; a polling one has none, so that the writer's notify wakes only those who wait.
pub struct Receiver<T: Pod + Debug> {
    pub(super) subscriber: Subscriber<KestrelService, Wire<T>, Header>,
    pub(super) listener: Option<Listener<KestrelService>>,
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

    /// Wait for a wake-up until CLOCK_MONOTONIC reaches `deadline_ns`.
    pub fn wait_until_ns(&self, deadline_ns: u64) -> Result<(), IpcError> {
        let remaining = deadline_ns.saturating_sub(crate::clock::monotonic_ns());
        self.poll_wakeup(Some(remaining))
    }

    /// Wait for a wake-up, at most `timeout_ns` (None: forever), with `ppoll` on the listener's
    /// file descriptor, then take the notifications so that the next wait waits again. Every
    /// wait of a receiver goes here, never through the listener's own waits: those cannot wait
    /// less than a few milliseconds (a socket timeout counts jiffies), and each costs seven
    /// syscalls where this costs three (iceoryx2 0.10 sets the socket blocking and its timeout
    /// before the receive and non-blocking again to drain it: four `fcntl` and a `setsockopt`
    /// a wait; left non-blocking, the drain needs none). docs/benchmarks/2026-12-24-hop.md.
    fn poll_wakeup(&self, timeout_ns: Option<u64>) -> Result<(), IpcError> {
        let timeout = timeout_ns
            .map(|ns| libc::timespec { tv_sec: (ns / 1_000_000_000) as libc::time_t, tv_nsec: (ns % 1_000_000_000) as libc::c_long });
        let mut poll = libc::pollfd { fd: self.wakeup_fd(), events: libc::POLLIN, revents: 0 };
        let timeout = timeout.as_ref().map_or(std::ptr::null(), |t| t as *const libc::timespec);
        // SAFETY: one valid pollfd and a valid timeout (or none: wait forever); no signal mask
        // change. An interrupted wait (EINTR: SIGSTOP and SIGCONT, a debugger) is a spurious
        // wake-up, which every caller allows.
        let ready = unsafe { libc::ppoll(&mut poll, 1, timeout, std::ptr::null()) };
        if ready > 0 {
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
        self.poll_wakeup(timeout.map(|t| t.as_nanos().min(u128::from(u64::MAX)) as u64))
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
