//! Host noise on the real-time core (docs/architecture.md §5, "Which misses are whose"): a timer
//! probe that sees when the core was taken from the graph, so that a miss can be told apart as
//! the host's rather than the graph's own.
//!
//! The probe is a thread on the plant's core at a SCHED_FIFO priority just above the pipeline's.
//! It sleeps to an absolute deadline every `period` and notes each wake-up later than
//! [`GAP_MIN_NS`] as a gap: from the deadline to the wake-up, the core did not run the probe.
//! Its period is a prime number of microseconds, so that its phase against the tick walks
//! evenly through every value: it lands on the plant's wake-up, on the chain, and on a floor of
//! `kestrel bench` alike in every stretch of a hundred ticks. A probe of a period that divides
//! the tick (100 µs at 1 kHz) kept one phase against the ticks until a stall moved it, so in
//! one 5 s slice of the bench it met the plant's wake-up every tick and in the next never, and a
//! slice pair's wake-up ratio swung from 0.3 to 3.6 with that phase alone
//! (docs/benchmarks/2026-12-22-probe-phase.md).
//! The pipeline cannot delay it (it runs first, for about a microsecond per period, which is
//! what measuring costs the pipeline); what can is what the graph does not own: the guest
//! kernel (interrupts, softirqs, its own real-time threads) and the hypervisor (a vCPU
//! descheduled by the host, or slow to resume from halt). A gap is therefore time the host —
//! the machine under the graph — held the core.
//!
//! A probe below the pipeline was measured first and is wrong: it cannot run during the
//! chain's hops (the kernel's wake-ups of the next role), so every hop read as host noise —
//! 67 µs of a 75 µs chain at the median.
//!
//! Why a probe of our own: on the machines measured (KVM guests, no osnoise or timerlat tracer
//! in the kernel, function tracing and kprobes refused), per-CPU steal time in `/proc/stat`
//! counts in 10 ms units and, in a burst on 2026-12-21, accounted for 1690 ms of the 2076 ms
//! by which a bare 1 kHz timer woke late — it sees bursts, not ticks. The probe sees every
//! stall longer than its period, to the microsecond, at a cost of one wake-up per period.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;

use crate::clock::{monotonic_ns, sleep_until_ns};
use crate::placement::{apply, Granted, Priority, RolePlacement};

/// A wake-up of the probe later than this is a gap; shorter ones are the timer's own latency
/// (in the guests measured, a vCPU resuming from halt wakes a timer 27-39 µs late at the
/// median: with 20 µs, 80 % of ticks read as noisy).
pub const GAP_MIN_NS: u64 = 50_000;

/// The probe's period when nothing else is asked: about 100 µs resolves a stall well inside a
/// 1 ms tick and costs the core about 1 % (one wake-up of a few microseconds per period). 97 µs
/// is prime: against any tick of a whole number of microseconds that is not a multiple of
/// 97 µs, the probe's phase steps through all 97 whole microseconds of its period, one tick
/// after another (at 1 kHz, 30 µs a tick, every phase in 97 ticks).
pub const DEFAULT_PERIOD_NS: u64 = 97_000;

/// Gaps the probe can hold before the monitor takes them: far more than one poll's worth.
const QUEUE: usize = 8192;

/// A stretch of CLOCK_MONOTONIC in which the probe's core did not run the probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gap {
    /// The probe's deadline.
    pub from_ns: u64,
    /// Its wake-up.
    pub to_ns: u64,
}

/// Why the probe cannot run.
#[derive(Debug, thiserror::Error)]
pub enum HostNoiseError {
    /// The thread could not be created.
    #[error("cannot start the host-noise probe thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// The thread could not get its core or priority.
    #[error("the host-noise probe was refused its placement ({0}); no host noise is measured")]
    Refused(String),
}

/// The probe's thread and the gaps it found.
pub struct NoiseProbe {
    gaps: Receiver<Gap>,
    stop: Arc<AtomicBool>,
    lost: Arc<AtomicU64>,
    seen_until: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl NoiseProbe {
    /// The priority of a probe above a pipeline whose highest real-time priority is
    /// `highest`: one above it (nothing of the pipeline delays it), None when the pipeline is
    /// not real-time (under the normal scheduler the probe would measure the scheduler's
    /// sharing, not the host) or already at the top.
    pub fn priority_above(highest: Priority) -> Option<Priority> {
        match highest {
            Priority::Fifo(n) if n < 99 => Some(Priority::Fifo(n + 1)),
            _ => None,
        }
    }

    /// Start the probe on `core` at `priority`, waking every `period_ns`. Returns once the
    /// thread has its placement (or was refused it).
    pub fn start(core: usize, priority: Priority, period_ns: u64) -> Result<NoiseProbe, HostNoiseError> {
        let (sender, gaps) = sync_channel(QUEUE);
        let (stop, lost) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
        let (placed_tx, placed_rx) = sync_channel::<Granted>(1);
        let placement = RolePlacement { core: Some(core), priority, lock_memory: false };
        let seen_until = Arc::new(AtomicU64::new(0));
        let (thread_stop, thread_lost, thread_seen) = (stop.clone(), lost.clone(), seen_until.clone());
        let thread = std::thread::Builder::new()
            .name("host-noise".into())
            .spawn(move || {
                let granted = apply(&placement);
                let refused = !granted.is_complete();
                let _ = placed_tx.send(granted);
                if !refused {
                    probe(period_ns, &sender, &thread_stop, &thread_lost, &thread_seen);
                }
            })
            .map_err(HostNoiseError::Spawn)?;
        let granted = placed_rx.recv().map_err(|_| HostNoiseError::Refused("the probe thread ended".into()))?;
        let probe = NoiseProbe { gaps, stop, lost, seen_until, thread: Some(thread) };
        if !granted.is_complete() {
            return Err(HostNoiseError::Refused(granted.refused.join("; ")));
        }
        Ok(probe)
    }

    /// Move every gap found so far, in time order, to the end of `into`.
    pub fn take(&self, into: &mut Vec<Gap>) {
        into.extend(self.gaps.try_iter());
    }

    /// The probe's latest wake-up (CLOCK_MONOTONIC, ns): every gap that ends before it has
    /// been handed over. A tick's noise is known once the probe has woken after the tick.
    pub fn seen_until(&self) -> u64 {
        self.seen_until.load(Ordering::Acquire)
    }

    /// Gaps the probe found while its queue was full (the monitor stalled): the measure is
    /// short of them.
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }
}

impl Drop for NoiseProbe {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The probe's loop: an absolute-deadline sleep per period; a late wake-up is a gap, and the
/// next deadline is a period after the wake-up (a stall is one gap, not a burst of catch-ups).
fn probe(period_ns: u64, gaps: &SyncSender<Gap>, stop: &AtomicBool, lost: &AtomicU64, seen_until: &AtomicU64) {
    let mut deadline = monotonic_ns() + period_ns;
    while !stop.load(Ordering::Relaxed) {
        sleep_until_ns(deadline);
        let woke = monotonic_ns();
        if woke.saturating_sub(deadline) > GAP_MIN_NS {
            if let Err(TrySendError::Full(_)) = gaps.try_send(Gap { from_ns: deadline, to_ns: woke }) {
                lost.fetch_add(1, Ordering::Relaxed);
            }
            deadline = woke;
        }
        seen_until.store(woke, Ordering::Release);
        deadline += period_ns;
    }
}

/// How long the host held the core during a window, as the probe saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HostTime {
    /// The time the gaps cover within the window: at least this long.
    pub seen_ns: u64,
    /// Gaps that reach into the window. Each stall began somewhere in the period before the
    /// probe's deadline (the probe was asleep when the core went), so the host held the core
    /// at most `seen_ns + gaps × period`.
    pub gaps: u64,
}

impl HostTime {
    /// The most the host can have held the core, for a probe of `period_ns`.
    pub fn at_most_ns(&self, period_ns: u64) -> u64 {
        self.seen_ns + self.gaps * period_ns
    }
}

/// The time within `window` that `gaps` cover. `gaps` are in time order and do not overlap,
/// as the probe finds them.
pub fn host_time(gaps: &[Gap], window: (u64, u64)) -> HostTime {
    let mut time = HostTime::default();
    for gap in gaps {
        let overlap = gap.to_ns.min(window.1).saturating_sub(gap.from_ns.max(window.0));
        if overlap > 0 {
            time.seen_ns += overlap;
            time.gaps += 1;
        }
    }
    time
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gap(from_ns: u64, to_ns: u64) -> Gap {
        Gap { from_ns, to_ns }
    }

    #[test]
    fn a_gap_counts_where_the_window_holds_it() {
        let seen = |gaps: &[Gap], window| host_time(gaps, window).seen_ns;
        assert_eq!(seen(&[gap(100, 200)], (0, 1000)), 100);
        assert_eq!(seen(&[gap(100, 200)], (150, 1000)), 50);
        assert_eq!(seen(&[gap(100, 200)], (0, 120)), 20);
        assert_eq!(seen(&[gap(100, 200)], (300, 400)), 0);
        assert_eq!(seen(&[gap(100, 200)], (200, 400)), 0);
        assert_eq!(seen(&[gap(100, 200), gap(300, 350)], (0, 1000)), 150);
        assert_eq!(seen(&[], (0, 1000)), 0);
    }

    #[test]
    fn each_gap_may_have_begun_a_period_before_the_probe_saw_it() {
        let time = host_time(&[gap(100, 200), gap(300, 350), gap(2000, 2100)], (0, 1000));
        assert_eq!(time, HostTime { seen_ns: 150, gaps: 2 });
        assert_eq!(time.at_most_ns(100), 350);
    }

    #[test]
    fn the_probe_meets_every_phase_of_the_tick() {
        // The phase of the probe's wake-ups against the ticks, in whole microseconds, over the
        // first period's worth of ticks, at the rates people fly.
        let period_us = DEFAULT_PERIOD_NS / 1000;
        for rate_hz in [1000u64, 500, 400, 250, 200, 100] {
            let tick_us = 1_000_000 / rate_hz;
            let mut phases: Vec<u64> = (0..period_us).map(|k| (k * tick_us) % period_us).collect();
            phases.sort_unstable();
            phases.dedup();
            assert_eq!(phases.len() as u64, period_us, "{rate_hz} Hz");
        }
    }

    #[test]
    fn a_pipeline_under_the_normal_scheduler_has_no_probe() {
        assert_eq!(NoiseProbe::priority_above(Priority::Fifo(80)), Some(Priority::Fifo(81)));
        assert_eq!(NoiseProbe::priority_above(Priority::Fifo(99)), None);
        assert_eq!(NoiseProbe::priority_above(Priority::Normal), None);
    }
}
