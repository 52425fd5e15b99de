//! The graph's placement, one [`RolePlacement`] per role: the default and the two command-line
//! overrides (`--placement`, `--priority`) applied on top of it.

use serde::{Deserialize, Serialize};

use super::apply::available_cores;
use super::parse::{parse_core, parse_fifo, parse_on_off, spec_items, split_item, PlacementError};
use super::role::target_roles;
use super::role::{Priority, Role, RolePlacement};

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
