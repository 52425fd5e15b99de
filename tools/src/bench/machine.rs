//! The machine floor (docs/architecture.md §5): the graph's three-hop chain with nothing but the
//! machine's own wake-ups in it. Three `kestrel bench-role machine-*` processes, placed as plant,
//! observer and controller, pass each tick's message through a page of anonymous shared memory
//! (a `memfd`) and wake the next with one of three mechanisms, taken in turn tick by tick so
//! that each meets the same host weather:
//!
//! - **futex**: the mailbox's sequence word itself, `FUTEX_WAIT` / `FUTEX_WAKE` (shared, not
//!   private: the page is mapped by three processes);
//! - **eventfd**: one eventfd per hop, written once per message;
//! - **unix datagram**: one `socketpair(AF_UNIX, SOCK_DGRAM)` per hop, one 8-byte datagram per
//!   message, the notification iceoryx2's `event::recommended::Ipc` sends on Linux.
//!
//! The plant-like end wakes at the rate (`clock_nanosleep`, as the plant), writes a message the
//! size of `sensors` and waits for the reply until the budget (`futex` with an absolute
//! deadline, `ppoll` for the descriptors); the middle two block in the mechanism's own wait and
//! forward at once, writing a message the size of `estimate` and `command`. Nothing is computed,
//! no iceoryx2 is involved: what is left is what the kernel and the scheduler cost. The
//! descriptors are made by the bench and inherited (`ChildProcess::spawn_keeping`), so no file
//! is named anywhere. Recording allocates nothing: the histograms are sized before the loop.
//! This module is the processes' side; the bench's (making the descriptors, starting the three,
//! reading their logs back) is `floors::machine_floor`.

use std::os::fd::RawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use controller::wire::{CommandMessage, Estimate, Sensors};
use hdrhistogram::Histogram;
use runtime::clock::{monotonic_ns, periodic_start_ns, sleep_until_ns};
use runtime::ledger::histogram;
use runtime::pipeline::budget_ns;
use runtime::placement::RolePlacement;
use serde::{Deserialize, Serialize};

use super::process::{period_ns, ready, record, write_log, HopReport};

/// A machine floor process's arguments (`kestrel bench-role machine-*`).
pub(super) struct MachineArgs {
    pub(super) placement: RolePlacement,
    pub(super) rate: u32,
    pub(super) ticks: u64,
    pub(super) out: PathBuf,
    /// The inherited descriptors: the page, three eventfds, three writer and three reader
    /// sockets.
    pub(super) fds: Vec<RawFd>,
}

/// The three wake-up mechanisms, in the order ticks take them (tick k uses `ALL[k % 3]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    Futex,
    Eventfd,
    UnixDatagram,
}

impl Wake {
    pub const ALL: [Wake; 3] = [Wake::Futex, Wake::Eventfd, Wake::UnixDatagram];

    /// The mechanism of tick `tick`.
    fn of(tick: u64) -> Wake {
        Wake::ALL[(tick % 3) as usize]
    }

    /// Its name in logs and bench.json.
    pub fn name(self) -> &'static str {
        match self {
            Wake::Futex => "futex",
            Wake::Eventfd => "eventfd",
            Wake::UnixDatagram => "unix_dgram",
        }
    }
}

/// Warm-up ticks before the clock starts, unrecorded: every path of every mechanism touched.
const WARMUP_TICKS: u64 = 30;
/// The STOP: the tick value that ends the middle hops.
const STOP: u64 = u64::MAX;
/// Room for a message: the largest of the graph's (`sensors`).
const PAYLOAD: usize = 1024;
/// The page: three mailboxes, one a hop.
pub(super) const PAGE: usize = 3 * std::mem::size_of::<Mailbox>();

/// One hop's mailbox in the shared page. The writer writes the payload, the tick and its
/// publish stamp, then bumps `sequence` (release); the reader sees a new sequence (acquire),
/// then reads the rest. `sequence` is also the futex word.
#[repr(C, align(64))]
struct Mailbox {
    sequence: AtomicU32,
    tick: AtomicU64,
    publish_ns: AtomicU64,
    payload: std::cell::UnsafeCell<[u8; PAYLOAD]>,
}

const _: () = assert!(std::mem::size_of::<Sensors>() <= PAYLOAD && std::mem::size_of::<CommandMessage>() <= PAYLOAD);

/// The descriptors of a machine floor, as each process holds them.
struct Ends {
    page: *mut Mailbox,
    /// One eventfd a hop (both ends hold it).
    eventfds: [RawFd; 3],
    /// One socket pair a hop: the writer's end and the reader's.
    sockets: [(RawFd, RawFd); 3],
}

/// Hop 0: plant → observer, 1: observer → controller, 2: controller → plant.
pub(super) const HOP_NAMES: [&str; 3] = ["hop_plant_to_observer", "hop_observer_to_controller", "hop_controller_to_plant"];

impl Ends {
    /// The ends from `--fds`: the page, three eventfds, three writer sockets, three reader
    /// sockets.
    fn from_fds(fds: &[RawFd]) -> anyhow::Result<Ends> {
        let [page, e0, e1, e2, w0, w1, w2, r0, r1, r2] = fds else {
            bail!("--fds: 10 descriptors (page, 3 eventfds, 3 writer and 3 reader sockets), not {}", fds.len());
        };
        // SAFETY: the bench made the descriptor a memfd of PAGE bytes; mapping it shared is
        // what every process of the floor does, and the page outlives every use (the process).
        let page = unsafe { libc::mmap(std::ptr::null_mut(), PAGE, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, *page, 0) };
        if page == libc::MAP_FAILED {
            bail!("cannot map the machine floor's page: {}", std::io::Error::last_os_error());
        }
        Ok(Ends { page: page.cast(), eventfds: [*e0, *e1, *e2], sockets: [(*w0, *r0), (*w1, *r1), (*w2, *r2)] })
    }

    fn mailbox(&self, hop: usize) -> &Mailbox {
        // SAFETY: the page holds three mailboxes, zeroed by ftruncate (a valid bit pattern for
        // atomics and bytes), shared by design: every access is atomic or to bytes nobody reads.
        unsafe { &*self.page.add(hop) }
    }

    /// Write a message of `size` bytes for `tick` into `hop`'s mailbox and wake its reader.
    fn publish(&self, hop: usize, tick: u64, size: usize, wake: Wake) -> anyhow::Result<u64> {
        let mailbox = self.mailbox(hop);
        // SAFETY: the payload is bytes in the shared page; nobody reads them (the message's
        // writing is what is measured, as a publisher writes its loan).
        unsafe { std::ptr::write_bytes(mailbox.payload.get().cast::<u8>(), (tick & 0xff) as u8, size) };
        mailbox.tick.store(tick, Ordering::Relaxed);
        let publish_ns = monotonic_ns();
        mailbox.publish_ns.store(publish_ns, Ordering::Relaxed);
        mailbox.sequence.fetch_add(1, Ordering::Release);
        let done = match wake {
            Wake::Futex => runtime::futex::wake_all(&mailbox.sequence),
            // SAFETY: an 8-byte write of a counter to an eventfd.
            Wake::Eventfd => unsafe { libc::write(self.eventfds[hop], (&1u64 as *const u64).cast(), 8) == 8 },
            // SAFETY: an 8-byte datagram from a local buffer.
            Wake::UnixDatagram => unsafe { libc::send(self.sockets[hop].0, (&tick as *const u64).cast(), 8, 0) == 8 },
        };
        if !done {
            bail!("machine floor: cannot wake hop {hop} by {}: {}", wake.name(), std::io::Error::last_os_error());
        }
        Ok(publish_ns)
    }

    /// Wait, by `wake`, until `hop`'s mailbox holds a message after `seen` (the last sequence
    /// read), at most until `deadline_ns` (None: as long as it takes). The new sequence, or None
    /// at the deadline.
    fn wait(&self, hop: usize, seen: u32, wake: Wake, deadline_ns: Option<u64>) -> anyhow::Result<Option<u32>> {
        let mailbox = self.mailbox(hop);
        loop {
            let sequence = mailbox.sequence.load(Ordering::Acquire);
            if sequence != seen {
                return Ok(Some(sequence));
            }
            if deadline_ns.is_some_and(|d| monotonic_ns() >= d) {
                return Ok(None);
            }
            match wake {
                // It returns at once if the word moved.
                Wake::Futex => runtime::futex::wait(&mailbox.sequence, seen, deadline_ns),
                Wake::Eventfd | Wake::UnixDatagram => {
                    let fd = if wake == Wake::Eventfd { self.eventfds[hop] } else { self.sockets[hop].1 };
                    if let Some(deadline_ns) = deadline_ns {
                        let left = deadline_ns.saturating_sub(monotonic_ns());
                        let timeout = runtime::clock::timespec_of_ns(left);
                        let mut poll = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
                        // SAFETY: one pollfd, a relative timeout, no signal mask.
                        let ready = unsafe { libc::ppoll(&mut poll, 1, &timeout, std::ptr::null()) };
                        if ready <= 0 {
                            continue;
                        }
                    }
                    let mut buffer = 0u64;
                    // SAFETY: an 8-byte read into a local; blocking when nothing is there (the
                    // middle hops' wait), at once after ppoll said it is readable.
                    let n = unsafe { libc::read(fd, (&mut buffer as *mut u64).cast(), 8) };
                    if n < 0 && std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted {
                        bail!("machine floor: cannot read hop {hop}'s {}: {}", wake.name(), std::io::Error::last_os_error());
                    }
                }
            }
        }
    }
}

/// A histogram per mechanism.
fn per_wake() -> [Histogram<u64>; 3] {
    [histogram(), histogram(), histogram()]
}

fn tagged<'a>(what: &str, histograms: &'a [Histogram<u64>; 3]) -> Vec<(String, &'a Histogram<u64>)> {
    Wake::ALL.iter().zip(histograms).map(|(wake, h)| (format!("machine_{}_{what}", wake.name()), h)).collect()
}

fn write_tagged(args: &MachineArgs, comment: &str, sets: &[(&str, &[Histogram<u64>; 3])], started: Instant) -> anyhow::Result<()> {
    let tagged: Vec<(String, &Histogram<u64>)> = sets.iter().flat_map(|(what, h)| tagged(what, h)).collect();
    let refs: Vec<(&str, &Histogram<u64>)> = tagged.iter().map(|(t, h)| (t.as_str(), *h)).collect();
    write_log(&args.out, comment, &refs, started.elapsed())
}

/// The `report` line of the machine floor's plant-like end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MachinePlantReport {
    /// Ticks published (after the warm-up).
    pub ticks: u64,
    /// Ticks whose reply did not come by the budget, per mechanism.
    pub misses: [u64; 3],
    /// Replies of an earlier tick, skipped.
    pub stale_replies: u64,
}

/// The plant-like end: `--ticks` at the rate after the warm-up, the STOP after them.
pub(super) fn plant(args: &MachineArgs) -> anyhow::Result<MachinePlantReport> {
    let ends = Ends::from_fds(&args.fds)?;
    let (mut end_to_end, mut hop_in) = (per_wake(), per_wake());
    let sensors = std::mem::size_of::<Sensors>();
    ready(&args.placement);
    let mut seen = 0u32;
    // The warm-up: as fast as the replies come, none recorded.
    for tick in 0..WARMUP_TICKS {
        ends.publish(0, tick, sensors, Wake::of(tick))?;
        let deadline = monotonic_ns() + Duration::from_secs(10).as_nanos() as u64;
        loop {
            seen =
                ends.wait(2, seen, Wake::of(tick), Some(deadline))?.ok_or_else(|| anyhow!("machine floor warm-up: no reply to {tick}"))?;
            if ends.mailbox(2).tick.load(Ordering::Relaxed) == tick {
                break;
            }
        }
    }
    let period = period_ns(args.rate);
    let budget = budget_ns(period);
    let started = Instant::now();
    let start_ns = periodic_start_ns(monotonic_ns() + 2 * period, period);
    let (mut misses, mut stale) = ([0u64; 3], 0u64);
    for k in 0..args.ticks {
        let tick = WARMUP_TICKS + k;
        let wake = Wake::of(tick);
        let m = (tick % 3) as usize;
        let scheduled_ns = start_ns + k * period;
        sleep_until_ns(scheduled_ns);
        let publish_ns = ends.publish(0, tick, sensors, wake)?;
        let deadline_ns = scheduled_ns + budget;
        loop {
            match ends.wait(2, seen, wake, Some(deadline_ns))? {
                Some(sequence) => {
                    let receive_ns = monotonic_ns();
                    seen = sequence;
                    let mailbox = ends.mailbox(2);
                    if mailbox.tick.load(Ordering::Relaxed) != tick {
                        stale += 1;
                        continue;
                    }
                    record(&mut end_to_end[m], receive_ns, publish_ns);
                    record(&mut hop_in[m], receive_ns, mailbox.publish_ns.load(Ordering::Relaxed));
                }
                None => misses[m] += 1,
            }
            break;
        }
    }
    ends.publish(0, STOP, sensors, Wake::of(WARMUP_TICKS + args.ticks))?;
    write_tagged(
        args,
        "Kestrel machine floor (plant end): ns",
        &[("end_to_end", &end_to_end), ("hop_controller_to_plant", &hop_in)],
        started,
    )?;
    Ok(MachinePlantReport { ticks: args.ticks, misses, stale_replies: stale })
}

/// A middle hop: `from` in, `from + 1` out at once with the same tick, as long as it takes;
/// forwards the STOP and ends.
pub(super) fn forward(args: &MachineArgs, from: usize) -> anyhow::Result<HopReport> {
    let ends = Ends::from_fds(&args.fds)?;
    let size = if from == 0 { std::mem::size_of::<Estimate>() } else { std::mem::size_of::<CommandMessage>() };
    let mut hop_in = per_wake();
    ready(&args.placement);
    let started = Instant::now();
    let (mut seen, mut next) = (0u32, 0u64);
    loop {
        let wake = Wake::of(next);
        let Some(sequence) = ends.wait(from, seen, wake, None)? else { continue };
        let receive_ns = monotonic_ns();
        seen = sequence;
        let mailbox = ends.mailbox(from);
        let tick = mailbox.tick.load(Ordering::Relaxed);
        if tick == STOP {
            ends.publish(from + 1, STOP, size, wake)?;
            break;
        }
        if tick >= WARMUP_TICKS {
            record(&mut hop_in[(tick % 3) as usize], receive_ns, mailbox.publish_ns.load(Ordering::Relaxed));
        }
        ends.publish(from + 1, tick, size, Wake::of(tick))?;
        next = tick + 1;
    }
    write_tagged(args, "Kestrel machine floor (middle hop): ns", &[(HOP_NAMES[from], &hop_in)], started)?;
    Ok(HopReport { recorded: hop_in.iter().map(Histogram::len).sum() })
}
