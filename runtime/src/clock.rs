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

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    now.tv_sec as u64 * 1_000_000_000 + now.tv_nsec as u64
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (TIMER_ABSTIME: no drift), retrying after
/// a signal interrupts the sleep.
pub fn sleep_until_ns(deadline_ns: u64) {
    let deadline =
        libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t, tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long };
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
