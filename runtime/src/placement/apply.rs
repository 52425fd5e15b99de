//! Applying a placement — affinity, scheduling policy and priority, timer slack, memory locking —
//! and reading back what the kernel granted ([`Granted`]).

use std::fmt;
use std::io;

use serde::{Deserialize, Serialize};
use thread_priority::unix::{set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadSchedulePolicy};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

use super::parse::list;
use super::role::{Priority, RolePlacement};

/// The cores the calling thread may run on (`core_affinity::get_core_ids`, which reads the
/// thread's affinity mask): the machine's cores as far as this process can use them, until it
/// pins itself.
pub fn available_cores() -> Vec<usize> {
    core_affinity::get_core_ids().map(|ids| ids.into_iter().map(|id| id.id).collect()).unwrap_or_default()
}

/// What the kernel reports after [`apply`], read back rather than assumed (docs/architecture.md §5).
/// Affinity, policy and timer slack are the calling thread's; memory locking is the process's.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Granted {
    /// The cores the thread may run on (`sched_getaffinity`).
    pub cores: Vec<usize>,
    /// "SCHED_FIFO", "SCHED_OTHER", "SCHED_RR", ... (`sched_getscheduler`).
    pub policy: String,
    /// The static priority (`sched_getparam`); 0 under the normal scheduler.
    pub priority: i32,
    /// Whether any memory is locked (`VmLck` of `/proc/self/status` is nonzero).
    pub memory_locked: bool,
    /// `VmLck`, kB.
    pub locked_kb: u64,
    /// `PR_GET_TIMERSLACK`, ns. The kernel gives real-time threads 0 whatever was asked.
    pub timer_slack_ns: u64,
    /// `None` if memory locking was not asked; `Some(0)` if `mlockall` succeeded, else
    /// `Some(errno)`.
    pub mlockall_result: Option<i32>,
    /// What was asked.
    pub requested: RolePlacement,
    /// One line per request that was not granted, with the OS error or what was read back.
    pub refused: Vec<String>,
    /// The host the process runs on (its host name): a flight's roles may span hosts
    /// (docs/architecture.md §13). Empty in a report written before hosts were named.
    #[serde(default)]
    pub host: String,
    /// For a process on another host than the supervisor's: its host's CLOCK_MONOTONIC against
    /// the supervisor's host's, as measured over the link (docs/architecture.md §13). None on
    /// the supervisor's host.
    #[serde(default)]
    pub clock: Option<crate::clock::ClockOffset>,
}

impl Granted {
    /// Whether every request was granted.
    pub fn is_complete(&self) -> bool {
        self.refused.is_empty()
    }
}

impl fmt::Display for Granted {
    /// One line for the live view: what the process got, then what it did not.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "cores [{}], {}", list(&self.cores), self.policy)?;
        if self.priority != 0 {
            write!(f, " {}", self.priority)?;
        }
        if self.memory_locked {
            write!(f, ", memory locked ({} kB)", self.locked_kb)?;
        } else {
            write!(f, ", memory not locked")?;
        }
        write!(f, ", timer slack {} ns", self.timer_slack_ns)?;
        for refusal in &self.refused {
            write!(f, "; refused: {refusal}")?;
        }
        Ok(())
    }
}

/// Pin the calling thread, set its scheduling policy and priority and a 1 ns timer slack, lock
/// the process's memory if asked, and read back what was granted (docs/architecture.md §4, 4).
///
/// Never fails: a refused request (no privilege, a core this process may not use) is listed in
/// [`Granted::refused`] and the process runs on with what it has. `core: None` widens the
/// affinity to every core the kernel allows (a child inherits its parent's pinning otherwise);
/// `Priority::Normal` sets SCHED_OTHER (a child inherits SCHED_FIFO otherwise).
///
/// Call it at start-up on the thread that runs the loop, before that thread spawns others (they
/// inherit affinity, policy and slack), and after opening the channels, so that `MCL_CURRENT`
/// also locks and faults in the shared memory. Never in the per-tick path.
pub fn apply(requested: &RolePlacement) -> Granted {
    let mut refused = Vec::new();

    // Memory is locked first, where the process still runs (the supervisor's core, the normal
    // scheduler): faulting in every page takes milliseconds, and on the real-time core at a
    // real-time priority it would hold off a running pipeline — a controller joining mid-flight
    // made the active one miss four deadlines in a row before this order.
    //
    // Two steps. Every page mapped now (the role's ports included: `apply` runs once they
    // exist) is faulted in and locked. Pages mapped later are locked as they are first touched
    // (MCL_ONFAULT), not faulted in whole at the mmap: iceoryx2 maps a peer's segments when it
    // connects to a process that joined mid-flight, implicitly inside a `receive` or `send` if
    // the peer came after the slack's `update_connections`, and populating a megabyte-sized
    // segment there held the plant for 0.77 ms with the observer waiting (measured with `perf
    // sched` at a requested swap). A few minor faults on already-resident shared pages cost
    // microseconds instead.
    let mlockall_result = requested.lock_memory.then(|| {
        // SAFETY: mlockall takes flags only.
        let locked = unsafe { libc::mlockall(libc::MCL_CURRENT) } == 0
            && unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) } == 0;
        if locked {
            0
        } else {
            io::Error::last_os_error().raw_os_error().unwrap_or(-1)
        }
    });

    let affinity_error = match requested.core {
        Some(core) if core >= libc::CPU_SETSIZE as usize => {
            Some(format!("pin to core {core}: beyond the {} cores a CPU set can name", libc::CPU_SETSIZE))
        }
        Some(core) => (!core_affinity::set_for_current(core_affinity::CoreId { id: core }))
            .then(|| format!("pin to core {core}: {}", io::Error::last_os_error())),
        None => allow_every_core().err().map(|e| format!("allow every core: {e}")),
    };

    // The policy goes before the timer slack: the kernel resets the slack when the policy changes.
    let policy_error = match requested.priority {
        Priority::Fifo(n) => set_fifo(n).err().map(|e| format!("SCHED_FIFO priority {n}: {e}")),
        Priority::Normal => set_normal().err().map(|e| format!("SCHED_OTHER: {e}")),
    };

    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and affects only the calling thread.
    let slack_error = (unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } != 0)
        .then(|| format!("timer slack 1 ns: {}", io::Error::last_os_error()));

    let cores = current_cores().unwrap_or_else(|e| {
        refused.push(format!("read back the affinity: {e}"));
        Vec::new()
    });
    let (policy, priority) = current_policy().unwrap_or_else(|e| {
        refused.push(format!("read back the policy: {e}"));
        ("unknown".into(), -1)
    });
    // SAFETY: PR_GET_TIMERSLACK takes no argument and returns the calling thread's slack.
    let timer_slack_ns = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) }.max(0) as u64;
    let locked_kb = match std::fs::read_to_string("/proc/self/status") {
        Ok(status) => vmlck_kb(&status).unwrap_or(0),
        Err(e) => {
            if requested.lock_memory {
                refused.push(format!("read back VmLck from /proc/self/status: {e}"));
            }
            0
        }
    };

    // Each request: the OS error if it was refused, else a mismatch between asked and read back.
    if let Some(error) = affinity_error {
        refused.push(error);
    } else if let Some(core) = requested.core {
        if cores != [core] {
            refused.push(format!("pin to core {core}: accepted, but the thread may run on cores [{}]", list(&cores)));
        }
    }
    let (want_policy, want_priority) = match requested.priority {
        Priority::Fifo(n) => ("SCHED_FIFO", i32::from(n)),
        Priority::Normal => ("SCHED_OTHER", 0),
    };
    if let Some(error) = policy_error {
        refused.push(error);
    } else if policy != want_policy || priority != want_priority {
        refused.push(format!("{want_policy} {want_priority}: accepted, but read back {policy} {priority}"));
    }
    if let Some(error) = slack_error {
        refused.push(error);
    } else if timer_slack_ns > 1 {
        refused.push(format!("timer slack 1 ns: accepted, but read back {timer_slack_ns} ns"));
    }
    match mlockall_result {
        Some(0) if locked_kb == 0 => refused.push("mlockall: accepted, but VmLck reads 0 kB".into()),
        Some(0) | None => {}
        Some(errno) => {
            refused.push(format!("mlockall(MCL_CURRENT, then MCL_FUTURE | MCL_ONFAULT): {}", io::Error::from_raw_os_error(errno)))
        }
    }

    Granted {
        cores,
        policy,
        priority,
        memory_locked: locked_kb > 0,
        locked_kb,
        timer_slack_ns,
        mlockall_result,
        requested: *requested,
        refused,
        host: host_name(),
        clock: None,
    }
}

/// This host's name (`gethostname`), or `unknown`.
pub fn host_name() -> String {
    let mut buffer = [0u8; 256];
    // SAFETY: a valid buffer and its length; gethostname writes at most that many bytes.
    let ok = unsafe { libc::gethostname(buffer.as_mut_ptr().cast(), buffer.len()) } == 0;
    let end = buffer.iter().position(|&b| b == 0).unwrap_or(buffer.len());
    if ok && end > 0 {
        String::from_utf8_lossy(&buffer[..end]).into_owned()
    } else {
        "unknown".into()
    }
}

fn set_fifo(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|_| format!("{priority} is outside 1..=99"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(errno) => io::Error::from_raw_os_error(errno).to_string(),
        other => other.to_string(),
    })
}

/// SCHED_OTHER at static priority 0; the nice value is left as it is.
fn set_normal() -> io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; the parameter is a valid sched_param.
    match unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } {
        0 => Ok(()),
        _ => Err(io::Error::last_os_error()),
    }
}

/// A process leaving the graph (a retired controller): the normal scheduler, and every core but
/// the ones it ran on, so that its teardown — unmapping and freeing locked memory, kernel work
/// that is not preempted on a non-RT kernel — happens beside the real-time pipeline, not on its
/// core. Best effort: with a single core allowed, it stays where it is.
pub fn leave_current_cores() {
    let _ = set_normal();
    let Ok(current) = current_cores() else { return };
    // SAFETY: sysconf takes a name only.
    let configured = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) }.clamp(1, libc::CPU_SETSIZE as libc::c_long);
    // SAFETY: an all-zero cpu_set_t is an empty set; CPU_SET is given indices below CPU_SETSIZE.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let mut any = false;
    for cpu in (0..configured as usize).filter(|cpu| !current.contains(cpu)) {
        unsafe { libc::CPU_SET(cpu, &mut set) };
        any = true;
    }
    if any {
        // SAFETY: pid 0 is the calling thread; the set is valid for its size.
        unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    }
}

/// A set of cores a thread may run on, as the kernel's affinity mask holds it.
#[derive(Clone, Copy)]
pub struct CoreSet(libc::cpu_set_t);

impl std::fmt::Debug for CoreSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // SAFETY: CPU_ISSET reads an index below CPU_SETSIZE of a valid set.
        let cores: Vec<usize> = (0..libc::CPU_SETSIZE as usize).filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &self.0) }).collect();
        f.debug_tuple("CoreSet").field(&cores).finish()
    }
}

impl CoreSet {
    /// The calling thread's (`sched_getaffinity(0, ..)`).
    pub fn current() -> io::Result<Self> {
        // SAFETY: an all-zero cpu_set_t is valid; sched_getaffinity writes at most its size.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        if unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) } != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(Self(set))
    }

    /// Make it the calling thread's: one system call and nothing else, so that it may run in a
    /// child between fork and exec.
    pub fn make_current(&self) -> io::Result<()> {
        // SAFETY: pid 0 is the calling thread; the set is valid for its size.
        match unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0) } {
            0 => Ok(()),
            _ => Err(io::Error::last_os_error()),
        }
    }
}

/// Set the calling thread's affinity to every configured CPU; the kernel keeps those it allows.
fn allow_every_core() -> io::Result<()> {
    // SAFETY: sysconf takes a name only.
    let configured = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) }.clamp(1, libc::CPU_SETSIZE as libc::c_long);
    // SAFETY: an all-zero cpu_set_t is an empty set; CPU_SET is given indices below CPU_SETSIZE.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for cpu in 0..configured as usize {
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: pid 0 is the calling thread; the set is valid for its size.
    match unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) } {
        0 => Ok(()),
        _ => Err(io::Error::last_os_error()),
    }
}

/// The calling thread's affinity (`sched_getaffinity(0, ..)`) as a list of CPUs.
fn current_cores() -> io::Result<Vec<usize>> {
    // SAFETY: an all-zero cpu_set_t is valid; sched_getaffinity writes at most its size.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    if unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) } != 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: CPU_ISSET reads an index below CPU_SETSIZE of a valid set.
    Ok((0..libc::CPU_SETSIZE as usize).filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) }).collect())
}

/// The calling thread's policy name and static priority (`sched_getscheduler(0)`,
/// `sched_getparam(0, ..)`).
fn current_policy() -> io::Result<(String, i32)> {
    // SAFETY: pid 0 is the calling thread.
    let policy = unsafe { libc::sched_getscheduler(0) };
    if policy < 0 {
        return Err(io::Error::last_os_error());
    }
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; sched_getparam writes one sched_param.
    if unsafe { libc::sched_getparam(0, &mut param) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok((policy_name(policy & !libc::SCHED_RESET_ON_FORK), param.sched_priority))
}

fn policy_name(policy: libc::c_int) -> String {
    match policy {
        libc::SCHED_OTHER => "SCHED_OTHER".into(),
        libc::SCHED_FIFO => "SCHED_FIFO".into(),
        libc::SCHED_RR => "SCHED_RR".into(),
        libc::SCHED_BATCH => "SCHED_BATCH".into(),
        libc::SCHED_IDLE => "SCHED_IDLE".into(),
        6 => "SCHED_DEADLINE".into(),
        other => format!("policy {other}"),
    }
}

/// The `VmLck:` value of a `/proc/<pid>/status` text, kB; `None` if the line is absent or
/// unreadable.
pub fn vmlck_kb(status: &str) -> Option<u64> {
    let line = status.lines().find_map(|line| line.strip_prefix("VmLck:"))?;
    line.trim().strip_suffix("kB")?.trim().parse().ok()
}
