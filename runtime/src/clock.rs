//! CLOCK_MONOTONIC time and the absolute-deadline sleep of the plant's clock (ARCHITECTURE 3).

/// The budget B of a tick of `period_ns` (ARCHITECTURE 3: command[k] counts only if it reaches
/// the plant by t0 + k P + B, B = 0.8 P): the part of the period the chain may use, leaving
/// the rest for the plant's integration step before the next wake.
pub fn budget_ns(period_ns: u64) -> u64 {
    period_ns * 8 / 10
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
    let deadline = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: the deadline is a valid timespec; the remainder is unused with TIMER_ABSTIME.
        let result = unsafe {
            libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &deadline, std::ptr::null_mut())
        };
        if result != libc::EINTR {
            break;
        }
    }
}

/// Set this thread's timer slack to 1 ns so that wake-ups are not batched (ARCHITECTURE 3).
/// Returns whether the kernel accepted it.
pub fn set_minimal_timer_slack() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}
