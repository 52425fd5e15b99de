//! CLOCK_MONOTONIC time, the absolute-deadline sleep of the plant's clock, and the two ways
//! the plant keeps time (docs/architecture.md, "The tick").

use serde::{Deserialize, Serialize};

/// How the plant keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// On the wall clock with a command deadline.
    Realtime,
    /// As fast as the loop allows; the plant waits for every command.
    Lockstep,
}

impl Mode {
    /// The mode named `text`.
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "realtime" => Some(Self::Realtime),
            "lockstep" => Some(Self::Lockstep),
            _ => None,
        }
    }

    /// "realtime" or "lockstep".
    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// This host's CLOCK_MONOTONIC against a reference host's (the supervisor's), from exchanges
/// over a link (docs/architecture.md §13): a time `t` read here is `t + offset_ns` there, give
/// or take `bound_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ClockOffset {
    /// Add to this host's time to get the reference host's.
    pub offset_ns: i64,
    /// The true offset is within this of `offset_ns`: half the round trip of the exchange it
    /// came from.
    pub bound_ns: u64,
    /// Exchanges made; the one with the shortest round trip gave the estimate.
    pub exchanges: u32,
}

impl ClockOffset {
    /// From one exchange: asked at `sent_ns` and answered at `received_ns` on this host's clock,
    /// the answer read `reference_ns` on the reference host's. That clock was read between the
    /// two, so the true offset lies within half the round trip of the midpoint's, whatever each
    /// direction took (the bound assumes no symmetry; only the estimate does).
    pub fn from_exchange(sent_ns: u64, reference_ns: u64, received_ns: u64) -> ClockOffset {
        let round_trip = received_ns.saturating_sub(sent_ns);
        let midpoint = sent_ns as i128 + round_trip as i128 / 2;
        ClockOffset { offset_ns: (reference_ns as i128 - midpoint) as i64, bound_ns: round_trip.div_ceil(2), exchanges: 1 }
    }

    /// A time read on this host, on the reference host's clock (a stamp of 0, never taken,
    /// stays 0).
    pub fn to_reference(&self, here_ns: u64) -> u64 {
        if here_ns == 0 {
            return 0;
        }
        (here_ns as i128 + self.offset_ns as i128).max(0) as u64
    }
}

/// The start of a periodic clock of `period_ns` that starts at `earliest_ns` or within a period
/// after: the first instant there half a period past a whole multiple of the period. Every
/// periodic clock of a flight and of its floors starts so (the plant's ticks, the bench's timer
/// and transport floors, the network floor), so that they share one phase and a floor meets
/// what the machine does on a fixed phase as the graph does, where before each clock drew a
/// phase of its own at every start (docs/benchmarks/2026-12-22-probe-phase.md). Half a period
/// rather than a whole multiple: the kernel aligns its own periodic tick to whole multiples of
/// its period (HZ 250: every 4 ms, on both CPUs at once, as /proc/timer_list shows here), and a
/// whole millisecond would meet it every fourth tick.
pub fn periodic_start_ns(earliest_ns: u64, period_ns: u64) -> u64 {
    if period_ns == 0 {
        return earliest_ns;
    }
    let start = earliest_ns - earliest_ns % period_ns + period_ns / 2;
    if start >= earliest_ns {
        start
    } else {
        start + period_ns
    }
}

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    now.tv_sec as u64 * 1_000_000_000 + now.tv_nsec as u64
}

/// `ns` nanoseconds as the kernel's `timespec` (a time on a clock, or a span).
pub fn timespec_of_ns(ns: u64) -> libc::timespec {
    libc::timespec { tv_sec: (ns / 1_000_000_000) as libc::time_t, tv_nsec: (ns % 1_000_000_000) as libc::c_long }
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (TIMER_ABSTIME: no drift), retrying after
/// a signal interrupts the sleep.
pub fn sleep_until_ns(deadline_ns: u64) {
    let deadline = timespec_of_ns(deadline_ns);
    loop {
        // SAFETY: the deadline is a valid timespec; the remainder is unused with TIMER_ABSTIME.
        let result = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &deadline, std::ptr::null_mut()) };
        if result != libc::EINTR {
            break;
        }
    }
}

/// Set this thread's timer slack to 1 ns so that wake-ups are not batched (docs/architecture.md §4).
/// Returns whether the kernel accepted it.
pub fn set_minimal_timer_slack() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

#[cfg(test)]
mod offset_tests {
    use super::ClockOffset;

    #[test]
    fn an_exchange_bounds_the_offset_by_half_its_round_trip() {
        // The reference runs 1 s ahead; the question takes 30 µs there, the answer 10 µs back.
        let (sent, reference_at) = (5_000_000_000u64, 5_000_030_000u64 + 1_000_000_000);
        let received = 5_000_040_000u64;
        let offset = ClockOffset::from_exchange(sent, reference_at, received);
        assert_eq!(offset.bound_ns, 20_000);
        let truth: i64 = 1_000_000_000;
        assert!((offset.offset_ns - truth).unsigned_abs() <= offset.bound_ns, "{offset:?}");
        assert_eq!(offset.offset_ns, truth + 10_000, "asymmetry moves the estimate, within the bound");
        assert_eq!(offset.to_reference(sent), sent + (truth + 10_000) as u64);
        assert_eq!(offset.to_reference(0), 0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_periodic_clock_starts_half_a_period_past_a_whole_multiple() {
        const MS: u64 = 1_000_000;
        assert_eq!(periodic_start_ns(7 * MS, MS), 7 * MS + MS / 2);
        assert_eq!(periodic_start_ns(7 * MS + 1, MS), 7 * MS + MS / 2);
        assert_eq!(periodic_start_ns(7 * MS + MS / 2, MS), 7 * MS + MS / 2);
        assert_eq!(periodic_start_ns(7 * MS + MS / 2 + 1, MS), 8 * MS + MS / 2);
        assert_eq!(periodic_start_ns(3, 0), 3);
        for earliest in (0..20 * MS).step_by(77_777) {
            for period in [MS, 2 * MS, 3_333_333, 4 * MS] {
                let start = periodic_start_ns(earliest, period);
                assert!(start >= earliest && start - earliest < period, "{earliest} {period} -> {start}");
                assert_eq!(start % period, period / 2, "{earliest} {period} -> {start}");
            }
        }
    }
}
