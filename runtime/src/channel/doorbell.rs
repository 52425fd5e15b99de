//! A channel's doorbell: how a writer wakes the readers that sleep on the channel
//! (docs/protocol.md, "Namespace and services"). One page of the run's shared memory,
//! `/dev/shm/kestrel_<run-id>_doorbell.<channel>`, holds `rings`, which every writer
//! increments after each publish, and `sleeping`, one bit per reader asleep on it. A reader
//! sleeps with a futex on `rings`; a writer makes the wake syscall only when one sleeps.
//!
//! Each reader holds a slot of the page, its bit in `sleeping` and its process id in
//! `owners`, so that the bit of a reader killed in its sleep can be cleared by whoever sees the
//! death (the supervisor, [`release_slots_of`]): a count of sleepers could never be told which
//! of its sleepers had died, and every writer would make a wake syscall for a dead one on
//! every publish to the end of the flight.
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
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use super::error::IpcError;

/// How many readers a doorbell holds at once: a channel has at most 16 (iceoryx2's subscriber
/// limit, [`super::Channel`]); the rest is room for slots of the dead not yet released.
const SLOTS: usize = 64;

/// The words of a doorbell's page.
#[repr(C)]
struct Words {
    /// Incremented by every writer after each publish (wrapping).
    rings: AtomicU32,
    /// Unused (0).
    _unused: AtomicU32,
    /// Bit `i`: the reader of slot `i` is asleep on `rings`, or about to be.
    sleeping: AtomicU64,
    /// Slot `i`'s reader's process id; 0 for a free slot.
    owners: [AtomicU32; SLOTS],
}

/// The size of a doorbell's file: one page.
const PAGE: usize = 4096;

/// A mapping of one channel's doorbell; a reader's holds a slot.
pub(super) struct Doorbell {
    words: NonNull<Words>,
    slot: Option<usize>,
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

    /// Open `channel`'s doorbell for a writer (or a reader that never sleeps on it), making it
    /// if it does not exist. A file that is not a regular file of this process's effective user
    /// that no one else may read or write (another user made it under the run's name) is
    /// refused, as iceoryx2's own files are ([`crate::service::untrusted_shm_file`]); a symbolic
    /// link is not followed.
    pub(super) fn open(run_id: &str, channel: &str) -> Result<Self, IpcError> {
        Self::map(run_id, channel, true)
    }

    /// [`Doorbell::open`] for a reader that sleeps on it: with a slot of its own, taken from
    /// the free ones, else from a reader whose process has ended; none left is an error
    /// naming the channel.
    pub(super) fn open_reader(run_id: &str, channel: &str) -> Result<Self, IpcError> {
        let mut doorbell = Self::open(run_id, channel)?;
        let pid = std::process::id();
        let words = doorbell.words();
        let free = (0..SLOTS).find(|&i| words.owners[i].compare_exchange(0, pid, Ordering::SeqCst, Ordering::SeqCst).is_ok());
        let slot = free.or_else(|| {
            (0..SLOTS).find(|&i| {
                let owner = words.owners[i].load(Ordering::SeqCst);
                owner != pid
                    && !process_lives(owner)
                    && words.owners[i].compare_exchange(owner, pid, Ordering::SeqCst, Ordering::SeqCst).is_ok()
            })
        });
        let Some(slot) = slot else {
            return Err(IpcError::kestrel(format!(
                "the doorbell of channel {channel}: its {SLOTS} reader slots are all held by live processes"
            )));
        };
        // A slot taken from the dead may still say its reader sleeps.
        words.sleeping.fetch_and(!(1u64 << slot), Ordering::SeqCst);
        doorbell.slot = Some(slot);
        Ok(doorbell)
    }

    fn map(run_id: &str, channel: &str, create: bool) -> Result<Self, IpcError> {
        use std::os::unix::fs::OpenOptionsExt;
        let path = Self::path(run_id, channel);
        let refuse = |why: String| IpcError::kestrel(format!("the doorbell of channel {channel}: {why}"));
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(create)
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
        let doorbell = Self { words, slot: None };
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
        // SeqCst on both sides (here and in `sleep`): either the sleeper's bit is seen here,
        // or the sleeper sees this increment and does not sleep.
        words.rings.fetch_add(1, Ordering::SeqCst);
        if words.sleeping.load(Ordering::SeqCst) != 0 {
            crate::futex::wake_all(&words.rings);
        }
    }

    /// Sleep until a ring after `seen` (the count the reader last saw), at most until
    /// CLOCK_MONOTONIC reaches `deadline_ns` (None: until rung). Spurious returns happen (a
    /// signal, a ring of another writer); the caller looks for its sample again. Only a
    /// reader's doorbell ([`Doorbell::open_reader`]) sleeps.
    pub(super) fn sleep(&self, seen: u32, deadline_ns: Option<u64>) {
        let words = self.words();
        let bit = 1u64 << self.slot.expect("only a reader's doorbell (Doorbell::open_reader) sleeps");
        words.sleeping.fetch_or(bit, Ordering::SeqCst);
        if words.rings.load(Ordering::SeqCst) == seen {
            crate::futex::wait(&words.rings, seen, deadline_ns);
        }
        words.sleeping.fetch_and(!bit, Ordering::SeqCst);
    }

    /// Free the slots process `pid` held (it has ended: it sleeps no more), so that no writer
    /// wakes it again; how many.
    fn release(&self, pid: u32) -> usize {
        let words = self.words();
        let mut released = 0;
        for i in 0..SLOTS {
            if pid != 0 && words.owners[i].load(Ordering::SeqCst) == pid {
                // The bit first: a slot is free only once it says nobody sleeps.
                words.sleeping.fetch_and(!(1u64 << i), Ordering::SeqCst);
                if words.owners[i].compare_exchange(pid, 0, Ordering::SeqCst, Ordering::SeqCst).is_ok() {
                    released += 1;
                }
            }
        }
        released
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        if let Some(slot) = self.slot {
            let words = self.words();
            words.sleeping.fetch_and(!(1u64 << slot), Ordering::SeqCst);
            let _ = words.owners[slot].compare_exchange(std::process::id(), 0, Ordering::SeqCst, Ordering::SeqCst);
        }
        // SAFETY: the page mapped in `open`, unmapped once.
        unsafe { libc::munmap(self.words.as_ptr().cast(), PAGE) };
    }
}

/// Whether process `pid` exists (a zombie counts until it is reaped).
fn process_lives(pid: u32) -> bool {
    // SAFETY: signal 0 checks that the process exists and sends nothing.
    let sent = unsafe { libc::kill(pid as libc::pid_t, 0) };
    sent == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// Free every doorbell slot of run `run_id` that process `pid` held: call it when the process
/// has ended (the supervisor, as it handles a death), so that a reader killed in its sleep costs
/// the writers no wake syscall from then on. How many slots were freed. The doorbells are not
/// created here; one that cannot be opened (another user's) is passed over.
pub(super) fn release_slots_of(run_id: &str, pid: u32) -> usize {
    let prefix = format!("{}doorbell.", super::Namespace::prefix(run_id));
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return 0 };
    entries
        .flatten()
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_prefix(&prefix)).map(str::to_string))
        .filter_map(|channel| Doorbell::map(run_id, &channel, false).ok())
        .map(|doorbell| doorbell.release(pid))
        .sum()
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
        let reader = Doorbell::open_reader(&run, "c").expect("open");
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
        assert_eq!(reader.words().sleeping.load(Ordering::SeqCst), 0);
        let _ = std::fs::remove_file(Doorbell::path(&run, "c"));
    }

    /// A process that ended: its pid, reaped (nobody may reuse it while the test looks, in
    /// all likelihood).
    fn ended_process() -> u32 {
        let mut child = std::process::Command::new("true").spawn().expect("spawn true");
        let pid = child.id();
        child.wait().expect("reap");
        pid
    }

    #[test]
    fn a_reader_that_died_asleep_is_released_and_costs_the_writers_nothing_after() {
        let run = run_id("dead");
        let writer = Doorbell::open(&run, "c").expect("open");
        // A reader killed in its sleep, as the page holds it: slot 0, its bit still set.
        let dead = ended_process();
        let words = writer.words();
        words.owners[0].store(dead, Ordering::SeqCst);
        words.sleeping.fetch_or(1, Ordering::SeqCst);
        let live = Doorbell::open_reader(&run, "c").expect("a live reader");
        assert_eq!(live.slot, Some(1), "the dead reader's slot is not free yet");
        assert_ne!(words.sleeping.load(Ordering::SeqCst), 0, "every ring would wake the dead reader");
        assert_eq!(release_slots_of(&run, dead), 1);
        assert_eq!(words.sleeping.load(Ordering::SeqCst), 0, "nobody sleeps: a ring makes no wake syscall");
        assert_eq!(words.owners[0].load(Ordering::SeqCst), 0);
        assert_eq!(release_slots_of(&run, dead), 0, "released once");
        // A live reader's slot is its own; dropped, it is free again.
        assert_eq!(release_slots_of(&run, 0), 0);
        drop(live);
        assert_eq!(words.owners[1].load(Ordering::SeqCst), 0);
        let _ = std::fs::remove_file(Doorbell::path(&run, "c"));
    }

    #[test]
    fn slots_of_ended_processes_are_taken_when_none_is_free() {
        let run = run_id("full");
        let writer = Doorbell::open(&run, "c").expect("open");
        let dead = ended_process();
        let words = writer.words();
        for owner in &words.owners {
            owner.store(dead, Ordering::SeqCst);
        }
        words.sleeping.store(u64::MAX, Ordering::SeqCst);
        let reader = Doorbell::open_reader(&run, "c").expect("a dead reader's slot is taken");
        let slot = reader.slot.expect("a slot");
        assert_eq!(words.owners[slot].load(Ordering::SeqCst), std::process::id());
        assert_eq!(words.sleeping.load(Ordering::SeqCst) & (1 << slot), 0, "its bit cleared");
        // Every slot held by a live process: refused, naming the channel.
        for owner in &words.owners {
            owner.store(std::process::id(), Ordering::SeqCst);
        }
        let error = Doorbell::open_reader(&run, "c").err().expect("no slot left").to_string();
        assert!(error.contains("channel c") && error.contains("slots"), "{error}");
        for owner in &words.owners {
            owner.store(0, Ordering::SeqCst);
        }
        drop(reader);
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
