//! The kernel's futex on a word of shared memory: the cheapest wake-up between two processes on
//! Linux (docs/benchmarks/2026-12-24-hop.md measures it against an eventfd and a unix
//! datagram). Shared, not private, futexes: the word lives in a page several processes map.
//! What the word means is the caller's; [`crate::channel`]'s doorbells and the bench's machine
//! floor are the two callers.

use std::sync::atomic::AtomicU32;

/// Sleep while `word` holds `expected`, at most until CLOCK_MONOTONIC reaches `deadline_ns`
/// (None: until woken). It returns at once if the word no longer holds `expected`, and on a
/// wake, at the deadline or when a signal interrupts it: a caller looks at the word again and
/// treats every return as possibly spurious.
pub fn wait(word: &AtomicU32, expected: u32, deadline_ns: Option<u64>) {
    let deadline = deadline_ns.map(crate::clock::timespec_of_ns);
    let timeout = deadline.as_ref().map_or(std::ptr::null(), |t| t as *const libc::timespec);
    // SAFETY: FUTEX_WAIT_BITSET on a valid, aligned u32 with an absolute CLOCK_MONOTONIC
    // deadline (or none) and the match-any bitset: it only reads the word. Its result (woken,
    // EAGAIN for a word that moved, ETIMEDOUT, EINTR) needs no handling: every return is
    // looked at by the caller.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word as *const AtomicU32,
            libc::FUTEX_WAIT_BITSET,
            expected,
            timeout,
            std::ptr::null::<u32>(),
            libc::FUTEX_BITSET_MATCH_ANY,
        );
    }
}

/// Wake every process sleeping on `word` ([`wait`]). Returns whether the kernel took the call.
pub fn wake_all(word: &AtomicU32) -> bool {
    // SAFETY: FUTEX_WAKE on a valid, aligned u32; it reads nothing and writes nothing.
    unsafe { libc::syscall(libc::SYS_futex, word as *const AtomicU32, libc::FUTEX_WAKE, i32::MAX) >= 0 }
}
