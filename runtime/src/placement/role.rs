//! The roles of the graph, the scheduling policy one asks for, and [`RolePlacement`]: what one
//! role asks of the kernel, with the one-argument form the supervisor hands a child.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::parse::{parse_core, parse_fifo, parse_on_off, split_item, PlacementError};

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

/// The roles a placement key names: `all`, or one role.
pub(super) fn target_roles(key: &str) -> Option<Vec<Role>> {
    if key.eq_ignore_ascii_case("all") {
        Some(Role::ALL.to_vec())
    } else {
        Role::parse(key).map(|role| vec![role])
    }
}
