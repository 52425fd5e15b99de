//! A user's runs on this machine (docs/architecture.md, "Lifecycle"): the private directories
//! their locks and iceoryx2 roots live in, run ids nobody can guess, and the lock by which a
//! run's supervisor says it is alive.
//!
//! - [`base`]: where a user's runs keep their locks: `$XDG_RUNTIME_DIR/kestrel`, else
//!   `$HOME/.cache/kestrel`, else `/tmp/kestrel-$UID` — the first that is the user's own and
//!   passes [`fits`], a length rule from when the roots lived in the base, kept so that every
//!   process, old or new, looks for a run's lock in one place. [`ensure_base`] creates it 0700
//!   and refuses it, with one message naming it, if it is not a directory of the user's own
//!   that nobody else may enter (another user made it, it is a symbolic link, or its mode lets
//!   others in).
//! - [`root`]: a run's iceoryx2 root, `/dev/shm/kestrel-$UID-<hash of the run id>`, made 0700
//!   and checked as the base is ([`ensure_root`]).
//! - [`new_run_id`]: `<seconds>-<8 random hex digits>`, so that nobody can create a run's files
//!   in `/dev/shm` before it does.
//! - [`RunLock`]: `<base>/<run-id>.lock`, held (`flock`) by the run's supervisor for its life.
//!   A run whose lock can be taken has no supervisor: what it left may be removed (the
//!   namespace's reclaim, which builds on this module).

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// A unix socket path's longest length: `sun_path` holds 108 bytes with the NUL.
const MAX_SOCKET_PATH: usize = 107;

/// What iceoryx2 puts after a run's root in an event socket's path: `/`, the prefix
/// `kestrel_<run-id>_`, a port's unique id, `.event`. The id is a u128 whose top 32 bits count
/// the ids its process made: 33 digits hold the first 8192.
fn socket_path_len(root: &Path, run_id: &str) -> usize {
    root.as_os_str().len() + 1 + "kestrel_".len() + run_id.len() + 1 + 33 + ".event".len()
}

/// The run id a base must leave room for: `kestrel fly`'s are 19 bytes, a joining host's part
/// of a run (`<run>-j<generation>`) a few more.
const RUN_ID_ROOM: &str = "1797439632-0123456789-j99";

/// The effective user id: whose files a process creates.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() }
}

/// A candidate for the base: the directory and the parent it is made in.
#[derive(Debug, Clone)]
enum Base {
    /// `$XDG_RUNTIME_DIR/kestrel`: the parent is the user's private runtime directory.
    Runtime(PathBuf),
    /// `$HOME/.cache/kestrel`: `.cache` is made if missing.
    Home(PathBuf),
    /// `/tmp/kestrel-$UID`.
    Temp(PathBuf),
}

impl Base {
    fn path(&self) -> &Path {
        match self {
            Base::Runtime(p) | Base::Home(p) | Base::Temp(p) => p,
        }
    }
}

/// Whether `base` would be short enough for the socket paths iceoryx2 makes under a run's root
/// if the root were in it (as it was); a candidate that is not is passed over.
pub fn fits(base: &Path) -> bool {
    socket_path_len(&base.join("01234567"), RUN_ID_ROOM) <= MAX_SOCKET_PATH
}

fn owned_dir(path: &Path) -> bool {
    fs::metadata(path).is_ok_and(|m| m.is_dir() && m.uid() == euid())
}

/// Which base this process uses: decided from the environment and what exists, without
/// creating anything, so that every process of a run (which inherit one environment) agrees.
fn choose() -> Base {
    if let Some(runtime) = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        let private = fs::symlink_metadata(&runtime).is_ok_and(|m| m.is_dir() && m.uid() == euid() && m.mode() & 0o077 == 0);
        let base = runtime.join("kestrel");
        if runtime.is_absolute() && private && fits(&base) {
            return Base::Runtime(base);
        }
    }
    if let Some(home) = std::env::var_os("HOME").map(PathBuf::from) {
        let base = home.join(".cache").join("kestrel");
        if home.is_absolute() && owned_dir(&home) && fits(&base) {
            return Base::Home(base);
        }
    }
    let name = format!("kestrel-{}", euid());
    let temp = std::env::temp_dir().join(&name);
    Base::Temp(if fits(&temp) { temp } else { Path::new("/tmp").join(name) })
}

/// The directory this user's runs keep their iceoryx2 roots and locks in (see the module
/// docs); [`ensure_base`] makes it.
pub fn base() -> PathBuf {
    choose().path().to_path_buf()
}

/// Why `path` is not a private directory of this user's; None if it is.
fn not_private(path: &Path) -> Option<String> {
    match fs::symlink_metadata(path) {
        Err(error) => Some(format!("cannot be read ({error})")),
        Ok(m) if m.file_type().is_symlink() => Some("is a symbolic link".into()),
        Ok(m) if !m.is_dir() => Some("is not a directory".into()),
        Ok(m) if m.uid() != euid() => Some(format!("belongs to uid {}, not to you (uid {})", m.uid(), euid())),
        Ok(m) if m.mode() & 0o077 != 0 => Some(format!("has mode {:04o}, which lets others in", m.mode() & 0o7777)),
        Ok(_) => None,
    }
}

fn refused(path: &Path, why: &str) -> io::Error {
    not_yours(path, why, "its shared memory", "your flights", "or set XDG_RUNTIME_DIR to a private directory of yours, and try again")
}

/// The refusal of a directory at `path` that is not private (`why`): Kestrel keeps `what` only
/// in a directory of the user's that nobody else may enter; another user may have made it to
/// watch or stop `whose`. How to go on: remove it, or `otherwise`.
fn not_yours(path: &Path, why: &str, what: &str, whose: &str, otherwise: &str) -> io::Error {
    io::Error::other(format!(
        "{} {why}: Kestrel keeps {what} only in a directory of yours that nobody else may enter, and another user may have made this one to watch or stop {whose}. Remove it (`rm -rf {}`, as its owner or root), {otherwise}",
        path.display(),
        path.display()
    ))
}

fn make_private_dir(path: &Path) -> io::Result<()> {
    match fs::DirBuilder::new().mode(0o700).create(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))),
    }
}

/// Make the base if it is missing (0700) and check it: a directory of this user's, not a
/// symbolic link, that nobody else may enter. Its path, or one message naming the path and
/// what to do.
pub fn ensure_base() -> io::Result<PathBuf> {
    let base = choose();
    let path = base.path().to_path_buf();
    if let Base::Home(_) = base {
        let cache = path.parent().expect("$HOME/.cache/kestrel has a parent");
        make_private_dir(cache)?;
        if !owned_dir(cache) {
            return Err(refused(cache, "is not a directory of yours"));
        }
    }
    make_private_dir(&path)?;
    match not_private(&path) {
        None => Ok(path),
        Some(why) => Err(refused(&path, &why)),
    }
}

/// Where the runs' iceoryx2 roots are: memory, whatever the base is. iceoryx2 syncs every
/// static file it writes there (about 150 `fsync`s to start a flight, 25-45 ms of a lockstep
/// flight's start-up under `$HOME/.cache` on this machine's disk); on tmpfs a sync costs
/// nothing.
const ROOTS: &str = "/dev/shm";

/// The iceoryx2 root directory of `run_id`: `/dev/shm/kestrel-<euid>-<dir_name>`. Its name
/// follows from the run id, which nobody knows before the run starts, and [`ensure_root`]
/// makes it 0700 and refuses one that is not this user's private directory.
pub fn root(run_id: &str) -> PathBuf {
    Path::new(ROOTS).join(format!("kestrel-{}-{}", euid(), dir_name(run_id)))
}

/// Make `run_id`'s root if it is missing (0700) and check it as [`ensure_base`] checks the
/// base: its path, or one message naming it and what to do.
pub fn ensure_root(run_id: &str) -> io::Result<PathBuf> {
    make_private_dir(&root(run_id))?;
    check_root(run_id)
}

/// Check `run_id`'s root as [`ensure_root`] does, without making it: one that does not exist
/// passes (a process that only looks a run up makes nothing).
pub fn check_root(run_id: &str) -> io::Result<PathBuf> {
    let path = root(run_id);
    if fs::symlink_metadata(&path).is_err_and(|e| e.kind() == io::ErrorKind::NotFound) {
        return Ok(path);
    }
    match not_private(&path) {
        None => Ok(path),
        Some(why) => Err(not_yours(&path, &why, "a run's iceoryx2 files", "the run", "or start a new run, whose root is another")),
    }
}

/// A run's iceoryx2 root directory's hash part: 8 hex digits of the run id's hash, since its
/// path is part of every socket path of the run.
pub fn dir_name(run_id: &str) -> String {
    // FNV-1a, 64 bits, folded to 32.
    let hash = run_id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
    format!("{:08x}", (hash ^ (hash >> 32)) as u32)
}

/// Whether iceoryx2's socket paths for `run_id` under `root` fit; a message if not.
pub fn check_socket_paths(root: &Path, run_id: &str) -> Result<(), String> {
    let len = socket_path_len(root, run_id);
    if len <= MAX_SOCKET_PATH {
        Ok(())
    } else {
        Err(format!(
            "run {run_id:?} under {}: its socket paths would be {len} bytes, more than the {MAX_SOCKET_PATH} a unix socket allows; use a shorter run id, or set XDG_RUNTIME_DIR to a shorter private directory",
            root.display()
        ))
    }
}

/// `bytes` random bytes from the kernel, as hex.
pub fn random_hex(bytes: usize) -> String {
    let mut buffer = vec![0u8; bytes];
    let mut filled = 0;
    while filled < bytes {
        // SAFETY: getrandom writes at most the given length into the buffer.
        let n = unsafe { libc::getrandom(buffer[filled..].as_mut_ptr().cast(), bytes - filled, 0) };
        if n > 0 {
            filled += n as usize;
        } else if io::Error::last_os_error().kind() != io::ErrorKind::Interrupted {
            // No getrandom (a kernel before 3.17): the device.
            let mut urandom = File::open("/dev/urandom").expect("/dev/urandom is readable");
            io::Read::read_exact(&mut urandom, &mut buffer[filled..]).expect("/dev/urandom gives bytes");
            filled = bytes;
        }
    }
    buffer.iter().map(|b| format!("{b:02x}")).collect()
}

/// A fresh run id: seconds since the epoch and 8 random hex digits. Nobody can know it before
/// the run starts, so nobody can make the run's files in `/dev/shm` ahead of it.
pub fn new_run_id() -> String {
    let seconds = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("{seconds}-{}", random_hex(4))
}

/// Whether `run_id` can name files: not empty, of letters, digits, `-` and `_`, at most 64
/// bytes.
pub fn valid_run_id(run_id: &str) -> bool {
    !run_id.is_empty() && run_id.len() <= 64 && run_id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// The lock file of `run_id`.
pub fn lock_path(run_id: &str) -> PathBuf {
    base().join(format!("{run_id}.lock"))
}

fn try_flock(file: &File) -> io::Result<bool> {
    // SAFETY: flock on a descriptor this process owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let error = io::Error::last_os_error();
    if error.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(error)
    }
}

/// A run's lock, held by its supervisor for its life (an exclusive `flock` on
/// `<base>/<run-id>.lock`, close-on-exec, so that no child holds it). The kernel releases it
/// whatever ends the process. Dropping it ends the run: `release` (given by its taker: the
/// namespace's cleanup, so that this module needs none of the transport) removes what is left
/// of the run, then the lock file goes.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    path: PathBuf,
    run_id: String,
    release: fn(&str),
}

impl RunLock {
    /// Take the lock of a new run `run_id`. The file appears locked: it is made and locked
    /// under a temporary name and then linked into place, so that no one ever sees it
    /// unlocked while its run lives. Fails with `AlreadyExists` if the run id is taken.
    pub fn acquire(run_id: &str, release: fn(&str)) -> io::Result<Self> {
        if !valid_run_id(run_id) {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, format!("run id {run_id:?}: expected letters, digits, - and _")));
        }
        let base = ensure_base()?;
        let path = base.join(format!("{run_id}.lock"));
        let temporary = base.join(format!(".{run_id}.lock.{}", std::process::id()));
        let _ = fs::remove_file(&temporary);
        let mut file = OpenOptions::new().write(true).create_new(true).mode(0o600).custom_flags(libc::O_NOFOLLOW).open(&temporary)?;
        let placed = (|| {
            if !try_flock(&file)? {
                return Err(io::Error::other("a fresh lock file is locked"));
            }
            writeln!(file, "{}", std::process::id())?;
            fs::hard_link(&temporary, &path)
        })();
        let _ = fs::remove_file(&temporary);
        placed?;
        Ok(Self { _file: file, path, run_id: run_id.to_string(), release })
    }

    /// The run's id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Still locked while the files go: no one can take it for a dead run's.
        (self.release)(&self.run_id);
        let _ = fs::remove_file(&self.path);
    }
}

/// What a run's lock says.
#[derive(Debug)]
pub enum LockState {
    /// Its supervisor holds it.
    Held,
    /// Nobody held it: its supervisor is dead. The lock is now the caller's, for as long as it
    /// keeps this file.
    Free(File),
    /// There is no lock file: the run ended cleanly, or never was.
    Missing,
}

/// Look at `run_id`'s lock. A lock that cannot be read counts as held: a run is never taken
/// for dead on a doubt.
pub fn lock_state(run_id: &str) -> LockState {
    if !valid_run_id(run_id) {
        return LockState::Missing;
    }
    let path = lock_path(run_id);
    let file = match OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(&path) {
        Ok(file) => file,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return LockState::Missing,
        Err(_) => return LockState::Held,
    };
    match try_flock(&file) {
        Ok(true) => {
            // Still the file at the path? Another cleaner may have removed it meanwhile.
            let same = match (file.metadata(), fs::symlink_metadata(&path)) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if same {
                LockState::Free(file)
            } else {
                LockState::Missing
            }
        }
        Ok(false) | Err(_) => LockState::Held,
    }
}

/// Whether `run_id`'s supervisor is alive (it holds the run's lock).
pub fn is_running(run_id: &str) -> bool {
    matches!(lock_state(run_id), LockState::Held)
}

/// The run ids that have a lock file in the base, oldest first; and the temporary lock files
/// of supervisors that died while taking their lock.
pub fn locked_runs() -> (Vec<String>, Vec<PathBuf>) {
    let mut runs = Vec::new();
    let mut temporaries = Vec::new();
    if let Ok(entries) = fs::read_dir(base()) {
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && name.contains(".lock.") {
                temporaries.push(entry.path());
            } else if let Some(run_id) = name.strip_suffix(".lock").filter(|id| valid_run_id(id)) {
                runs.push(run_id.to_string());
            }
        }
    }
    runs.sort();
    (runs, temporaries)
}

/// Remove the temporary lock file at `path` if no process holds it and it is older than a
/// minute (a supervisor takes its lock within microseconds of making the file).
pub fn remove_stale_temporary(path: &Path) -> bool {
    let old = fs::symlink_metadata(path).and_then(|m| m.modified()).is_ok_and(|t| t.elapsed().is_ok_and(|age| age.as_secs() >= 60));
    let Ok(file) = OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(path) else { return false };
    old && try_flock(&file).unwrap_or(false) && fs::remove_file(path).is_ok()
}

/// Set this process's file-creation mask to 0077: everything it creates is its owner's alone.
/// Every Kestrel process does it first thing (and every process that opens a run's namespace),
/// so that no file or directory of a run is ever readable by another user, whatever iceoryx2
/// or a library asks for.
pub fn owner_only_files() {
    // SAFETY: umask only changes this process's file-creation mask.
    unsafe { libc::umask(0o077) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_unpredictable_and_name_files() {
        let a = new_run_id();
        let b = new_run_id();
        assert_ne!(a, b);
        assert!(valid_run_id(&a), "{a}");
        assert_eq!(a.len(), 19, "{a}");
        assert!(!valid_run_id("../x") && !valid_run_id("") && !valid_run_id("a/b"));
    }

    #[test]
    fn root_directory_names_are_short_and_stable() {
        assert_eq!(dir_name("1797439632-0a1b2c3d"), dir_name("1797439632-0a1b2c3d"));
        assert_ne!(dir_name("1797439632-0a1b2c3d"), dir_name("1797439632-0a1b2c3e"));
        assert_eq!(dir_name("x").len(), 8);
    }

    #[test]
    fn roots_are_in_memory_and_fit_the_socket_paths() {
        let root = root(RUN_ID_ROOM);
        assert!(root.starts_with(ROOTS) && root.to_string_lossy().contains(&format!("-{}-", euid())), "{}", root.display());
        assert!(check_socket_paths(&root, RUN_ID_ROOM).is_ok(), "{}", root.display());
    }

    #[test]
    fn socket_paths_are_checked() {
        assert!(check_socket_paths(Path::new("/tmp/kestrel-0/01234567"), "1797439632-0a1b2c3d").is_ok());
        assert!(check_socket_paths(Path::new(&"/x".repeat(40)), "1797439632-0a1b2c3d").is_err());
    }
}
