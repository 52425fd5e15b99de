//! Placement and priority of the role processes, reported as granted, not as asked
//! (docs/architecture.md §5).
//!
//! The default puts plant, observer and controller on one core under SCHED_FIFO in pipeline order
//! (80, 79, 78) with memory locked, and the monitor and supervisor on the other core under the
//! normal scheduler. Two command-line overrides change it (`--placement`, `--priority`), the
//! supervisor hands each child its resolved [`RolePlacement`] as one argument
//! ([`RolePlacement::to_arg`] / [`RolePlacement::from_arg`]), and each role calls [`apply`] once
//! at start-up — never in the per-tick path. [`apply`] never fails: where the kernel refuses a
//! request (no privilege), the process runs on, and the [`Granted`] it returns says what the
//! kernel reports *after* the requests, read back, with one line per refusal.
//!
//! [`Environment::capture`] records the platform facts a latency report depends on.

use std::fmt;
use std::io;

use serde::{Deserialize, Serialize};
use thread_priority::unix::{set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadSchedulePolicy};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

// ---------------------------------------------------------------------------------------------
// Roles and requests
// ---------------------------------------------------------------------------------------------

/// A process of the graph (docs/architecture.md §2), as far as placement is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Owns time and the physical truth.
    Plant,
    /// Estimates the disturbances.
    Observer,
    /// Computes the commands (every generation).
    Controller,
    /// Records every tick, off the critical path.
    Monitor,
    /// Launches, watches and ends the others.
    Supervisor,
}

impl Role {
    /// Every role, pipeline first.
    pub const ALL: [Role; 5] = [Role::Plant, Role::Observer, Role::Controller, Role::Monitor, Role::Supervisor];

    /// The real-time pipeline (docs/architecture.md §4): the roles whose memory `lock=on|off` controls.
    pub const PIPELINE: [Role; 3] = [Role::Plant, Role::Observer, Role::Controller];

    /// The name used on the command line and in reports: "plant", "observer", ...
    pub fn name(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Observer => "observer",
            Role::Controller => "controller",
            Role::Monitor => "monitor",
            Role::Supervisor => "supervisor",
        }
    }

    /// The role named `name` (ASCII case-insensitive), if any.
    pub fn parse(name: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|role| role.name().eq_ignore_ascii_case(name.trim()))
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The scheduling policy a role asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Priority {
    /// SCHED_OTHER, the normal time-sharing scheduler.
    Normal,
    /// SCHED_FIFO at this priority, 1..=99 (higher runs first).
    Fifo(u8),
}

impl fmt::Display for Priority {
    /// `normal` or `fifo:N`, the form [`RolePlacement::to_arg`] writes.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Priority::Normal => f.write_str("normal"),
            Priority::Fifo(n) => write!(f, "fifo:{n}"),
        }
    }
}

/// What one role asks of the kernel at start-up (docs/architecture.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RolePlacement {
    /// The one core to pin to; `None` lets the process run on every core the kernel allows.
    pub core: Option<usize>,
    /// The scheduling policy.
    pub priority: Priority,
    /// `mlockall`: every page mapped when the role starts is faulted in and locked, so that the
    /// loop takes no major fault; later mappings are locked as they are touched (see [`apply`]).
    pub lock_memory: bool,
}

/// The flag name [`RolePlacement::from_arg`] errors carry.
const ROLE_ARG: &str = "role placement argument";
const ROLE_ARG_ALLOWED: &str = "core=<N|any>,priority=<fifo:N|normal>,lock=<on|off>, each key once";

impl RolePlacement {
    /// One command-line argument that [`RolePlacement::from_arg`] reads back, e.g.
    /// `core=0,priority=fifo:80,lock=on`: how the supervisor hands a child its placement.
    pub fn to_arg(&self) -> String {
        let core = self.core.map_or_else(|| "any".to_string(), |c| c.to_string());
        let lock = if self.lock_memory { "on" } else { "off" };
        format!("core={core},priority={},lock={lock}", self.priority)
    }

    /// Read what [`RolePlacement::to_arg`] wrote. The core is *not* checked against this
    /// process's cores: a child inherits its parent's affinity (the supervisor's own core), so
    /// the child's view is narrower than the machine; [`apply`] reports a core it cannot use.
    pub fn from_arg(arg: &str) -> Result<RolePlacement, PlacementError> {
        let (mut core, mut priority, mut lock) = (None, None, None);
        for item in arg.split(',') {
            let invalid = |problem: String| PlacementError::invalid(ROLE_ARG, item, problem, ROLE_ARG_ALLOWED);
            let (key, value) = split_item(item).ok_or_else(|| invalid("not a key=value pair".into()))?;
            let duplicate = || invalid(format!("`{key}` is given twice"));
            match key.to_ascii_lowercase().as_str() {
                "core" if core.is_some() => return Err(duplicate()),
                "core" => {
                    core = Some(match parse_core(value) {
                        Some(core) => core,
                        None => return Err(invalid(format!("`{value}` is neither a core number nor `any`"))),
                    })
                }
                "priority" if priority.is_some() => return Err(duplicate()),
                "priority" => {
                    let fifo = value.strip_prefix("fifo:");
                    priority = Some(if value.eq_ignore_ascii_case("normal") {
                        Priority::Normal
                    } else if let Some(n) = fifo.and_then(|n| parse_fifo(n).ok()) {
                        Priority::Fifo(n)
                    } else {
                        return Err(invalid(format!("`{value}` is neither fifo:N with N in 1..=99 nor normal")));
                    })
                }
                "lock" if lock.is_some() => return Err(duplicate()),
                "lock" => lock = Some(parse_on_off(value).ok_or_else(|| invalid(format!("`{value}` is neither on nor off")))?),
                _ => return Err(invalid(format!("unknown key `{key}`"))),
            }
        }
        match (core, priority, lock) {
            (Some(core), Some(priority), Some(lock_memory)) => Ok(RolePlacement { core, priority, lock_memory }),
            _ => Err(PlacementError::invalid(ROLE_ARG, arg, "a key is missing".into(), ROLE_ARG_ALLOWED)),
        }
    }
}

impl fmt::Display for RolePlacement {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_arg())
    }
}

// ---------------------------------------------------------------------------------------------
// The graph's placement and its two overrides
// ---------------------------------------------------------------------------------------------

/// One [`RolePlacement`] per role. `Default` is docs/architecture.md §5's, for the cores this process
/// may use ([`available_cores`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraphPlacement {
    /// The plant's.
    pub plant: RolePlacement,
    /// The observer's.
    pub observer: RolePlacement,
    /// Every controller generation's.
    pub controller: RolePlacement,
    /// The monitor's.
    pub monitor: RolePlacement,
    /// The supervisor's own.
    pub supervisor: RolePlacement,
}

impl Default for GraphPlacement {
    fn default() -> Self {
        Self::defaults_for(&available_cores())
    }
}

const PLACEMENT_FLAG: &str = "--placement";
const PLACEMENT_ALLOWED: &str =
    "comma-separated role=core or role=any items, role one of plant, observer, controller, monitor, supervisor or all, \
     each role once and all first (e.g. plant=0,observer=1 or all=0,monitor=1)";
const PRIORITY_FLAG: &str = "--priority";
const PRIORITY_ALLOWED: &str =
    "comma-separated role=N (SCHED_FIFO priority N in 1..=99) or role=normal items, role one of plant, observer, \
     controller, monitor, supervisor or all, plus lock=on or lock=off (mlockall for plant, observer and controller), \
     or the single word none (everyone under the normal scheduler, no memory locking)";

impl GraphPlacement {
    /// docs/architecture.md §5's default on a machine whose usable cores are `cores`: plant, observer
    /// and controller on the first (core 0 on the development machines) under SCHED_FIFO 80,
    /// 79, 78 with memory locked; monitor and supervisor on the second (the first if there is
    /// only one) under the normal scheduler, memory not locked. No core at all: nobody pinned.
    pub fn defaults_for(cores: &[usize]) -> Self {
        let rt_core = cores.first().copied();
        let other_core = cores.get(1).copied().or(rt_core);
        let rt = |priority| RolePlacement { core: rt_core, priority: Priority::Fifo(priority), lock_memory: true };
        let normal = RolePlacement { core: other_core, priority: Priority::Normal, lock_memory: false };
        Self { plant: rt(80), observer: rt(79), controller: rt(78), monitor: normal, supervisor: normal }
    }

    /// The placement of `role`.
    pub fn get(&self, role: Role) -> &RolePlacement {
        match role {
            Role::Plant => &self.plant,
            Role::Observer => &self.observer,
            Role::Controller => &self.controller,
            Role::Monitor => &self.monitor,
            Role::Supervisor => &self.supervisor,
        }
    }

    /// The placement of `role`, to change.
    pub fn get_mut(&mut self, role: Role) -> &mut RolePlacement {
        match role {
            Role::Plant => &mut self.plant,
            Role::Observer => &mut self.observer,
            Role::Controller => &mut self.controller,
            Role::Monitor => &mut self.monitor,
            Role::Supervisor => &mut self.supervisor,
        }
    }

    /// Apply a `--placement` spec on top of what is there, checking each core against
    /// [`available_cores`]. Parse it before this process [`apply`]s its own placement: pinning
    /// narrows what `available_cores` sees.
    pub fn with_placement(&mut self, spec: &str) -> Result<(), PlacementError> {
        self.with_placement_among(spec, &available_cores())
    }

    /// [`GraphPlacement::with_placement`] against an explicit list of usable cores. Items apply
    /// in order: `all` first, then the roles that differ (`all=0,monitor=1`). Each role is named
    /// once, and `all` once and before any role: a later item that would silently override an
    /// earlier one (`plant=0,plant=1`, `plant=0,all=1`) is refused. On an error nothing is
    /// changed.
    pub fn with_placement_among(&mut self, spec: &str, cores: &[usize]) -> Result<(), PlacementError> {
        let mut next = self.clone();
        // The item that named each role, and the `all` item, so far.
        let mut named: Vec<(Role, &str)> = Vec::new();
        let mut all: Option<&str> = None;
        for item in spec_items(PLACEMENT_FLAG, spec, PLACEMENT_ALLOWED)? {
            let invalid = |problem: String| PlacementError::invalid(PLACEMENT_FLAG, item, problem, PLACEMENT_ALLOWED);
            let (key, value) = split_item(item).ok_or_else(|| invalid("not a role=core pair".into()))?;
            let roles = target_roles(key).ok_or_else(|| invalid(format!("unknown role `{key}`")))?;
            if key.eq_ignore_ascii_case("all") {
                if let Some(earlier) = all.or(named.first().map(|&(_, item)| item)) {
                    return Err(invalid(format!("it would override `{}`: give `all` once, before any role", earlier.trim())));
                }
                all = Some(item);
            } else if let Some(&(role, earlier)) = named.iter().find(|(role, _)| roles.contains(role)) {
                return Err(invalid(format!("role `{role}` is already placed by `{}`: give each role once", earlier.trim())));
            } else {
                named.extend(roles.iter().map(|&role| (role, item)));
            }
            let core = parse_core(value).ok_or_else(|| invalid(format!("`{value}` is neither a core number nor `any`")))?;
            if let Some(core) = core {
                if !cores.contains(&core) {
                    return Err(PlacementError::NoSuchCore {
                        flag: PLACEMENT_FLAG,
                        item: item.trim().to_string(),
                        core,
                        available: cores.to_vec(),
                    });
                }
            }
            for role in roles {
                next.get_mut(role).core = core;
            }
        }
        *self = next;
        Ok(())
    }

    /// Apply a `--priority` spec on top of what is there. Items apply in order (`none,plant=80`
    /// puts only the plant under SCHED_FIFO); on an error nothing is changed.
    pub fn with_priority(&mut self, spec: &str) -> Result<(), PlacementError> {
        let mut next = self.clone();
        for item in spec_items(PRIORITY_FLAG, spec, PRIORITY_ALLOWED)? {
            let invalid = |problem: String| PlacementError::invalid(PRIORITY_FLAG, item, problem, PRIORITY_ALLOWED);
            if item.trim().eq_ignore_ascii_case("none") {
                for role in Role::ALL {
                    let placement = next.get_mut(role);
                    placement.priority = Priority::Normal;
                    placement.lock_memory = false;
                }
                continue;
            }
            let (key, value) = split_item(item).ok_or_else(|| invalid("not a role=priority pair nor `none`".into()))?;
            if key.eq_ignore_ascii_case("lock") {
                let lock = parse_on_off(value).ok_or_else(|| invalid(format!("`{value}` is neither on nor off")))?;
                for role in Role::PIPELINE {
                    next.get_mut(role).lock_memory = lock;
                }
                continue;
            }
            let roles = target_roles(key).ok_or_else(|| invalid(format!("unknown role `{key}`")))?;
            let priority =
                if value.eq_ignore_ascii_case("normal") { Priority::Normal } else { Priority::Fifo(parse_fifo(value).map_err(invalid)?) };
            for role in roles {
                next.get_mut(role).priority = priority;
            }
        }
        *self = next;
        Ok(())
    }

    /// The `--placement` and `--priority` specs that rebuild this placement from any other on
    /// the same machine (for the report and for repeating a run).
    pub fn to_spec_strings(&self) -> (String, String) {
        let placement = Role::ALL
            .iter()
            .map(|&role| format!("{role}={}", self.get(role).core.map_or_else(|| "any".into(), |c| c.to_string())))
            .collect::<Vec<_>>()
            .join(",");
        let mut priority: Vec<String> = Role::ALL
            .iter()
            .map(|&role| match self.get(role).priority {
                Priority::Normal => format!("{role}=normal"),
                Priority::Fifo(n) => format!("{role}={n}"),
            })
            .collect();
        // `lock` covers the whole pipeline; a graph built otherwise is written as the pipeline's
        // first role says, which is all `--priority` can express.
        priority.push(format!("lock={}", if self.plant.lock_memory { "on" } else { "off" }));
        (placement, priority.join(","))
    }
}

/// A `--placement`, `--priority` or role-argument item that cannot be used, naming the flag, the
/// item and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlacementError {
    /// A core this process may not use.
    #[error(
        "{flag} `{item}`: core {core} is not available on this machine; cores available: {}, or `any` for no pinning",
        list(.available)
    )]
    NoSuchCore {
        /// The flag.
        flag: &'static str,
        /// The item that names the core.
        item: String,
        /// The core.
        core: usize,
        /// The cores this process may use.
        available: Vec<usize>,
    },
    /// An item that cannot be read.
    #[error("{flag} `{item}`: {problem}; expected {allowed}")]
    Invalid {
        /// The flag.
        flag: &'static str,
        /// The item.
        item: String,
        /// What is wrong with it.
        problem: String,
        /// What is allowed.
        allowed: &'static str,
    },
}

impl PlacementError {
    fn invalid(flag: &'static str, item: &str, problem: String, allowed: &'static str) -> Self {
        Self::Invalid { flag, item: item.trim().to_string(), problem, allowed }
    }
}

fn list(cores: &[usize]) -> String {
    if cores.is_empty() {
        return "none readable".into();
    }
    cores.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
}

/// The items of a comma-separated spec; an empty spec or an empty item is an error.
fn spec_items<'a>(flag: &'static str, spec: &'a str, allowed: &'static str) -> Result<Vec<&'a str>, PlacementError> {
    if spec.trim().is_empty() {
        return Err(PlacementError::invalid(flag, spec, "the spec is empty".into(), allowed));
    }
    let items: Vec<&str> = spec.split(',').collect();
    if items.iter().any(|item| item.trim().is_empty()) {
        return Err(PlacementError::invalid(flag, spec, "an item is empty (two commas in a row, or a trailing comma)".into(), allowed));
    }
    Ok(items)
}

fn split_item(item: &str) -> Option<(&str, &str)> {
    let (key, value) = item.split_once('=')?;
    let (key, value) = (key.trim(), value.trim());
    (!key.is_empty() && !value.is_empty()).then_some((key, value))
}

fn target_roles(key: &str) -> Option<Vec<Role>> {
    if key.eq_ignore_ascii_case("all") {
        Some(Role::ALL.to_vec())
    } else {
        Role::parse(key).map(|role| vec![role])
    }
}

/// `Some(None)` for `any`, `Some(Some(n))` for a core number, `None` otherwise.
fn parse_core(value: &str) -> Option<Option<usize>> {
    if value.eq_ignore_ascii_case("any") {
        Some(None)
    } else {
        value.parse().ok().map(Some)
    }
}

fn parse_fifo(value: &str) -> Result<u8, String> {
    match value.parse::<u64>() {
        Ok(n @ 1..=99) => Ok(n as u8),
        Ok(n) => Err(format!("SCHED_FIFO priority {n} is outside 1..=99")),
        Err(_) => Err(format!("`{value}` is neither a priority 1..=99 nor normal")),
    }
}

fn parse_on_off(value: &str) -> Option<bool> {
    match value.to_ascii_lowercase().as_str() {
        "on" => Some(true),
        "off" => Some(false),
        _ => None,
    }
}

/// The cores the calling thread may run on (`core_affinity::get_core_ids`, which reads the
/// thread's affinity mask): the machine's cores as far as this process can use them, until it
/// pins itself.
pub fn available_cores() -> Vec<usize> {
    core_affinity::get_core_ids().map(|ids| ids.into_iter().map(|id| id.id).collect()).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// Applying a placement and reading back what was granted
// ---------------------------------------------------------------------------------------------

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

// ---------------------------------------------------------------------------------------------
// The platform a report was measured on
// ---------------------------------------------------------------------------------------------

/// The platform facts a latency report depends on (docs/architecture.md §5, 8). A value that cannot be
/// read is "unknown", never an error.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Environment {
    /// `uname -r`.
    pub kernel: String,
    /// The preemption model: the current mode from `/sys/kernel/debug/sched/preempt` (e.g.
    /// "none (dynamic)"), else PREEMPT_RT, PREEMPT_DYNAMIC or PREEMPT from `uname -v`.
    pub preemption: String,
    /// `model name` of `/proc/cpuinfo`.
    pub cpu_model: String,
    /// cpufreq governor of cpu0 (virtual machines often have none: "unknown").
    pub governor: String,
    /// `/sys/devices/system/cpu/cpuidle/current_driver`.
    pub cpuidle_driver: String,
    /// `/sys/devices/system/cpu/isolated`; "none" when the kernel isolates no core.
    pub isolated_cores: String,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (950000: real-time threads lose 50 ms a second).
    pub sched_rt_runtime_us: String,
    /// Cores online (`sysconf(_SC_NPROCESSORS_ONLN)`).
    pub cores: usize,
    /// The kernel's tick rate, `CONFIG_HZ` of `/boot/config-<release>` or `/proc/config.gz`
    /// (250 on the development machines: a jiffy is 4 ms, which is what iceoryx2's timed waits
    /// round to).
    #[serde(default = "unknown")]
    pub hz: String,
    /// The timer slack of the capturing thread, ns (`PR_GET_TIMERSLACK`): what a process under
    /// the normal scheduler gets unless it asks (50000 by default). The roles ask for 1 ns
    /// ([`apply`]); their [`Granted::timer_slack_ns`] says what they got.
    #[serde(default = "unknown")]
    pub timer_slack_ns: String,
}

fn unknown() -> String {
    UNKNOWN.into()
}

const UNKNOWN: &str = "unknown";

impl Environment {
    /// Every value "unknown": a platform nobody recorded (a run rebuilt from its flight log).
    pub fn unknown() -> Environment {
        let unknown = || "unknown".to_string();
        Environment {
            kernel: unknown(),
            preemption: unknown(),
            cpu_model: unknown(),
            governor: unknown(),
            cpuidle_driver: unknown(),
            isolated_cores: unknown(),
            sched_rt_runtime_us: unknown(),
            cores: 0,
            hz: unknown(),
            timer_slack_ns: unknown(),
        }
    }

    /// Read every value now.
    pub fn capture() -> Environment {
        let (release, version) = uname();
        let preemption = read_trimmed("/sys/kernel/debug/sched/preempt")
            .and_then(|text| preempt_mode(&text))
            .or_else(|| version.as_deref().and_then(preemption_from_uname))
            .unwrap_or_else(|| UNKNOWN.into());
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|text| cpu_model(&text));
        // SAFETY: sysconf takes a name only.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
        Environment {
            kernel: release.clone().unwrap_or_else(|| UNKNOWN.into()),
            preemption,
            cpu_model: cpu_model.unwrap_or_else(|| UNKNOWN.into()),
            governor: known(read_trimmed("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")),
            cpuidle_driver: known(read_trimmed("/sys/devices/system/cpu/cpuidle/current_driver")),
            isolated_cores: match std::fs::read_to_string("/sys/devices/system/cpu/isolated") {
                Ok(text) if text.trim().is_empty() => "none".into(),
                Ok(text) => text.trim().to_string(),
                Err(_) => UNKNOWN.into(),
            },
            sched_rt_runtime_us: known(read_trimmed("/proc/sys/kernel/sched_rt_runtime_us")),
            cores: if online >= 1 { online as usize } else { available_cores().len().max(1) },
            hz: release.as_deref().and_then(kernel_hz).unwrap_or_else(|| UNKNOWN.into()),
            // SAFETY: PR_GET_TIMERSLACK takes no argument and returns the calling thread's slack.
            timer_slack_ns: match unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) } {
                slack if slack >= 0 => slack.to_string(),
                _ => UNKNOWN.into(),
            },
        }
    }
}

/// `CONFIG_HZ` of the running kernel (`release` is `uname -r`): from `/boot/config-<release>`,
/// else from `/proc/config.gz`; `None` if neither is readable.
fn kernel_hz(release: &str) -> Option<String> {
    let text = std::fs::read_to_string(format!("/boot/config-{release}")).ok().or_else(|| {
        use std::io::Read;
        let file = std::fs::File::open("/proc/config.gz").ok()?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(file).read_to_string(&mut text).ok()?;
        Some(text)
    })?;
    config_hz(&text)
}

/// The `CONFIG_HZ=` value of a kernel configuration text.
pub fn config_hz(kernel_config: &str) -> Option<String> {
    kernel_config.lines().find_map(|line| line.strip_prefix("CONFIG_HZ=")).map(|hz| hz.trim().to_string())
}

fn known(value: Option<String>) -> String {
    value.unwrap_or_else(|| UNKNOWN.into())
}

/// A file's trimmed text, `None` if unreadable or empty.
fn read_trimmed(path: &str) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.to_string())
}

/// `uname -r` and `uname -v`.
fn uname() -> (Option<String>, Option<String>) {
    // SAFETY: an all-zero utsname is valid; uname fills it with NUL-terminated strings.
    let mut names: libc::utsname = unsafe { std::mem::zeroed() };
    if unsafe { libc::uname(&mut names) } != 0 {
        return (None, None);
    }
    let field = |chars: &[libc::c_char]| {
        let bytes: Vec<u8> = chars.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
        let text = String::from_utf8_lossy(&bytes).trim().to_string();
        (!text.is_empty()).then_some(text)
    };
    (field(&names.release), field(&names.version))
}

/// The current mode of `/sys/kernel/debug/sched/preempt` ("none voluntary (full) lazy" →
/// "full (dynamic)").
pub fn preempt_mode(text: &str) -> Option<String> {
    let start = text.find('(')?;
    let end = start + text[start..].find(')')?;
    let mode = text[start + 1..end].trim();
    (!mode.is_empty()).then(|| format!("{mode} (dynamic)"))
}

/// The preemption model named in `uname -v` (e.g. "#1 SMP PREEMPT_DYNAMIC ..."), if any.
pub fn preemption_from_uname(version: &str) -> Option<String> {
    let words: Vec<&str> = version.split_whitespace().collect();
    ["PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT"].into_iter().find(|model| words.contains(model)).map(str::to_string)
}

/// `model name` of a `/proc/cpuinfo` text.
pub fn cpu_model(cpuinfo: &str) -> Option<String> {
    cpuinfo.lines().find_map(|line| {
        let (key, value) = line.split_once(':')?;
        (key.trim() == "model name" && !value.trim().is_empty()).then(|| value.trim().to_string())
    })
}
