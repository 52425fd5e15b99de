//! A channel's doorbell: how a writer wakes the readers that sleep on the channel
//! (docs/protocol.md, "Namespace and services"). One page of the run's shared memory,
//! `/dev/shm/kestrel_<run-id>_doorbell.<channel>`, holds two words: `rings`, which every
//! writer increments after each publish, and `sleepers`, the readers asleep on it. A reader
//! sleeps with a futex on `rings`; a writer makes the wake syscall only when one sleeps.
//!
//! Why not iceoryx2's event service: on Linux it is a unix datagram per listener, and each hop
//! then costs a `sendto`, a `ppoll` and a `recvfrom`, 15 of the graph's 45 µs end to end
//! (docs/benchmarks/2026-12-24-hop.md, "Where a hop's time goes"); iceoryx2-cal's semaphore
//! event has no timed wait on the monotonic clock but a polling one. The event service stays
//! for readers that wait in an event loop on a file descriptor (the supervisor, a link's
//! bridge: [`super::Node::watched_receiver`]).
//!
//! Every value of the words is valid: a writer that dies between its increment and its wake,
//! or a process that writes garbage into the page, costs a sleeper at most a spurious wake-up
//! or a sleep to its deadline, which every wait has.

use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, Ordering};

use super::error::IpcError;

/// The words of a doorbell's page.
#[repr(C)]
struct Words {
    /// Incremented by every writer after each publish (wrapping).
    rings: AtomicU32,
    /// Readers asleep on `rings`, or about to be.
    sleepers: AtomicU32,
}

/// The size of a doorbell's file: one page.
const PAGE: usize = 4096;

/// A mapping of one channel's doorbell.
pub(super) struct Doorbell {
    words: NonNull<Words>,
}

// SAFETY: the mapping is shared memory that only atomics touch; it is unmapped once, on drop.
unsafe impl Send for Doorbell {}
// SAFETY: as above: every access is atomic.
unsafe impl Sync for Doorbell {}

impl Doorbell {
    /// The file of `channel`'s doorbell in run `run_id`.
    pub(super) fn path(run_id: &str, channel: &str) -> PathBuf {
        PathBuf::from(format!("/dev/shm/{}doorbell.{channel}", super::Namespace::prefix(run_id)))
    }

    /// Open `channel`'s doorbell, making it if it does not exist. A file that is not a regular
    /// file of this process's effective user that no one else may read or write (another user
    /// made it under the run's name) is refused, as iceoryx2's own files are
    /// ([`crate::service::untrusted_shm_file`]); a symbolic link is not followed.
    pub(super) fn open(run_id: &str, channel: &str) -> Result<Self, IpcError> {
        use std::os::unix::fs::OpenOptionsExt;
        let path = Self::path(run_id, channel);
        let refuse = |why: String| IpcError::kestrel(format!("the doorbell of channel {channel}: {why}"));
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
            .map_err(|e| refuse(format!("{}: {e}", path.display())))?;
        let metadata = file.metadata().map_err(|e| refuse(format!("{}: {e}", path.display())))?;
        if let Some(why) = crate::service::untrusted_metadata(&path, &metadata) {
            return Err(refuse(format!(
                "{why}: it is not the run's own, and is not trusted (remove it, as root if need be, and fly again)"
            )));
        }
        // Whoever opens first sizes it; a second `set_len` to the same size changes nothing, and
        // a new page reads as zeros, a valid state.
        if metadata.len() < PAGE as u64 {
            file.set_len(PAGE as u64).map_err(|e| refuse(format!("{}: size it: {e}", path.display())))?;
        }
        // SAFETY: a shared read-write mapping of the first page of a file at least a page long;
        // the descriptor may close afterwards, the mapping stays.
        let address =
            unsafe { libc::mmap(std::ptr::null_mut(), PAGE, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, file.as_raw_fd(), 0) };
        if address == libc::MAP_FAILED {
            return Err(refuse(format!("{}: map it: {}", path.display(), std::io::Error::last_os_error())));
        }
        let words = NonNull::new(address.cast::<Words>()).expect("mmap returns no null mapping");
        let doorbell = Self { words };
        // Touched now, so that the first ring or sleep of a tick takes no page fault.
        doorbell.rings();
        Ok(doorbell)
    }

    fn words(&self) -> &Words {
        // SAFETY: the mapping is valid, aligned and a page long for as long as `self` lives.
        unsafe { self.words.as_ref() }
    }

    /// The rings so far (wrapping): what a reader compares before it sleeps.
    pub(super) fn rings(&self) -> u32 {
        self.words().rings.load(Ordering::SeqCst)
    }

    /// Ring: every sleeper wakes. Called after a publish, so that a reader that sees the new
    /// count finds the sample. The wake syscall is made only when a reader sleeps.
    pub(super) fn ring(&self) {
        let words = self.words();
        // SeqCst on both sides (here and in `sleep`): either the sleeper's register is seen
        // here, or the sleeper sees this increment and does not sleep.
        words.rings.fetch_add(1, Ordering::SeqCst);
        if words.sleepers.load(Ordering::SeqCst) != 0 {
            crate::futex::wake_all(&words.rings);
        }
    }

    /// Sleep until a ring after `seen` (the count the reader last saw), at most until
    /// CLOCK_MONOTONIC reaches `deadline_ns` (None: until rung). Spurious returns happen (a
    /// signal, a ring of another writer); the caller looks for its sample again.
    pub(super) fn sleep(&self, seen: u32, deadline_ns: Option<u64>) {
        let words = self.words();
        words.sleepers.fetch_add(1, Ordering::SeqCst);
        if words.rings.load(Ordering::SeqCst) == seen {
            crate::futex::wait(&words.rings, seen, deadline_ns);
        }
        words.sleepers.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        // SAFETY: the page mapped in `open`, unmapped once.
        unsafe { libc::munmap(self.words.as_ptr().cast(), PAGE) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_id(name: &str) -> String {
        format!("doorbell-test-{name}-{}", std::process::id())
    }

    #[test]
    fn a_ring_wakes_a_sleeper_and_a_sleep_without_one_ends_at_its_deadline() {
        let run = run_id("wake");
        let reader = Doorbell::open(&run, "c").expect("open");
        let writer = Doorbell::open(&run, "c").expect("open again");
        let seen = reader.rings();
        // Nobody rings: the sleep ends at its deadline, not before.
        let start = crate::clock::monotonic_ns();
        reader.sleep(seen, Some(start + 20_000_000));
        assert!(crate::clock::monotonic_ns() >= start + 20_000_000);
        assert_eq!(reader.rings(), seen);
        // A ring from another mapping ends a sleep long before its deadline (10 s: a lost
        // wake-up would sleep to it).
        let ringer = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(20));
            writer.ring();
        });
        let start = crate::clock::monotonic_ns();
        reader.sleep(seen, Some(start + 10_000_000_000));
        ringer.join().expect("ringer");
        assert_eq!(reader.rings(), seen.wrapping_add(1));
        assert!(crate::clock::monotonic_ns() < start + 9_000_000_000, "the ring did not wake the sleeper");
        // A ring the reader has not seen yet: no sleep at all.
        reader.sleep(seen, None);
        assert_eq!(reader.words().sleepers.load(Ordering::SeqCst), 0);
        let _ = std::fs::remove_file(Doorbell::path(&run, "c"));
    }

    #[test]
    fn a_doorbell_file_that_is_not_private_or_is_a_link_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let run = run_id("refuse");
        let path = Doorbell::path(&run, "open");
        std::fs::write(&path, []).expect("make it");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).expect("chmod");
        let error = Doorbell::open(&run, "open").err().expect("a file others may write is refused").to_string();
        assert!(error.contains("doorbell of channel open") && error.contains("0666"), "{error}");
        std::fs::remove_file(&path).expect("remove");
        let link = Doorbell::path(&run, "link");
        std::os::unix::fs::symlink("/dev/null", &link).expect("symlink");
        let error = Doorbell::open(&run, "link").err().expect("a link is not followed").to_string();
        assert!(error.contains("doorbell of channel link"), "{error}");
        std::fs::remove_file(&link).expect("remove");
    }
}
