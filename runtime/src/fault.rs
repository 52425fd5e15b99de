//! Faults a role injects into itself at a tick (`kestrel fly --fault TIME:ACTION:ROLE[:DURATION]`,
//! docs/architecture.md, "Faults"): the supervisor hands each role its own faults as protocol
//! flags, and the role's endpoint carries them out at exactly that tick, so that in lockstep the
//! same fault at the same tick gives the same flight every run.
//!
//! - `kill`: the process sends itself SIGKILL (no cleanup, as any crash).
//! - `stop`: the process sends itself SIGSTOP; the supervisor, which planned it, continues it
//!   after the fault's duration.
//! - `stall`: the process busy-waits the fault's duration inside the tick, before it publishes.
//! - `nan`: a controller's commands are all ones (every `f64` a NaN) from the tick on, for a
//!   number of ticks or to the end.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::clock::monotonic_ns;

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultAction {
    /// SIGKILL.
    Kill,
    /// SIGSTOP, continued by the supervisor after `ns` nanoseconds.
    Stop {
        /// How long the process stays stopped, ns.
        ns: u64,
    },
    /// A busy wait of `ns` nanoseconds inside the tick.
    Stall {
        /// How long, ns.
        ns: u64,
    },
    /// Non-finite commands for `ticks` ticks (`None`: to the end).
    NonFinite {
        /// For how many ticks.
        ticks: Option<u64>,
    },
}

impl FaultAction {
    /// The action's name: kill, stop, stall or nan.
    pub fn name(self) -> &'static str {
        match self {
            FaultAction::Kill => "kill",
            FaultAction::Stop { .. } => "stop",
            FaultAction::Stall { .. } => "stall",
            FaultAction::NonFinite { .. } => "nan",
        }
    }
}

/// A fault at a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fault {
    /// The tick it happens at.
    pub tick: u64,
    /// What happens.
    pub action: FaultAction,
    /// Only if the controller is the active one at that tick (every controller of the flight
    /// is given the fault; the one the plant applies carries it out).
    pub if_active: bool,
}

/// A protocol `--fault` value that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the protocol flag --fault {0:?} is not TICK:kill, TICK:stop:NS, TICK:stall:NS, TICK:nan or TICK:nan:TICKS, each optionally followed by :if-active")]
pub struct BadFault(pub String);

impl fmt::Display for Fault {
    /// The protocol flag's form: `TICK:kill`, `TICK:stop:NS`, `TICK:stall:NS`, `TICK:nan[:TICKS]`,
    /// then `:if-active` for a fault of whichever controller is active.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.action {
            FaultAction::Kill => write!(f, "{}:kill", self.tick)?,
            FaultAction::Stop { ns } => write!(f, "{}:stop:{ns}", self.tick)?,
            FaultAction::Stall { ns } => write!(f, "{}:stall:{ns}", self.tick)?,
            FaultAction::NonFinite { ticks: None } => write!(f, "{}:nan", self.tick)?,
            FaultAction::NonFinite { ticks: Some(ticks) } => write!(f, "{}:nan:{ticks}", self.tick)?,
        }
        if self.if_active {
            write!(f, ":{IF_ACTIVE}")?;
        }
        Ok(())
    }
}

impl Fault {
    /// Read what [`Fault`]'s `Display` wrote.
    pub fn parse(text: &str) -> Result<Fault, BadFault> {
        let bad = || BadFault(text.to_string());
        let (text_of_fault, if_active) = match text.strip_suffix(IF_ACTIVE).and_then(|t| t.strip_suffix(':')) {
            Some(rest) => (rest, true),
            None => (text, false),
        };
        let mut parts = text_of_fault.split(':');
        let tick = parts.next().and_then(|t| t.parse().ok()).ok_or_else(bad)?;
        let action = parts.next().ok_or_else(bad)?;
        let parameter = parts.next().map(|p| p.parse::<u64>().map_err(|_| bad())).transpose()?;
        if parts.next().is_some() {
            return Err(bad());
        }
        let action = match (action, parameter) {
            ("kill", None) => FaultAction::Kill,
            ("stop", Some(ns)) => FaultAction::Stop { ns },
            ("stall", Some(ns)) => FaultAction::Stall { ns },
            ("nan", ticks) => FaultAction::NonFinite { ticks },
            _ => return Err(bad()),
        };
        Ok(Fault { tick, action, if_active })
    }
}

/// The suffix of a fault of whichever controller is active.
const IF_ACTIVE: &str = "if-active";

/// A role's faults as it carries them out: each once, at the first tick from its own on that the
/// role steps (a role that never sees the exact tick, as a controller that joined later or
/// skipped a tick, still does it). Allocation-free once built: the per-tick check is a
/// comparison with the next fault's tick.
#[derive(Debug, Clone, Default)]
pub struct FaultSchedule {
    /// In tick order.
    faults: Vec<Fault>,
    /// The first fault not yet due.
    next: usize,
    /// A non-finite fault this process took on: from which tick, until which (None: the end).
    non_finite: Option<(u64, Option<u64>)>,
}

impl FaultSchedule {
    /// The schedule of `faults`.
    pub fn new(faults: &[Fault]) -> Self {
        let mut faults = faults.to_vec();
        faults.sort_by_key(|f| f.tick);
        Self { faults, next: 0, non_finite: None }
    }

    /// The role steps `tick`; `active` says whether it is the active controller now (a fault
    /// `if_active` is carried out only by the active one, and a non-finite fault stays with the
    /// controller that was active at its tick). Kills, stops and stalls due happen here.
    pub fn at_tick(&mut self, tick: u64, active: bool) {
        while let Some(fault) = self.faults.get(self.next).copied().filter(|f| f.tick <= tick) {
            self.next += 1;
            if fault.if_active && !active {
                continue;
            }
            match fault.action {
                // SAFETY: raising a signal on this process has no memory effects; SIGKILL and
                // SIGSTOP cannot be caught, which is the point.
                FaultAction::Kill => unsafe {
                    libc::raise(libc::SIGKILL);
                },
                FaultAction::Stop { .. } => unsafe {
                    libc::raise(libc::SIGSTOP);
                },
                FaultAction::Stall { ns } => {
                    let until = monotonic_ns() + ns;
                    while monotonic_ns() < until {
                        std::hint::spin_loop();
                    }
                }
                FaultAction::NonFinite { ticks } => self.non_finite = Some((tick, ticks.map(|n| tick.saturating_add(n)))),
            }
        }
    }

    /// Whether this process's output at `tick` is to be non-finite.
    pub fn non_finite_at(&self, tick: u64) -> bool {
        self.non_finite.is_some_and(|(from, until)| tick >= from && until.is_none_or(|until| tick < until))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_round_trips_through_its_flag() {
        for action in [
            FaultAction::Kill,
            FaultAction::Stop { ns: 50_000_000 },
            FaultAction::Stall { ns: 3_000_000 },
            FaultAction::NonFinite { ticks: None },
            FaultAction::NonFinite { ticks: Some(20) },
        ] {
            for if_active in [false, true] {
                let fault = Fault { tick: 3000, action, if_active };
                assert_eq!(Fault::parse(&fault.to_string()), Ok(fault));
            }
        }
        for bad in ["", "3000", "x:kill", "3000:kill:1", "3000:stop", "3000:stall:x", "3000:jump", "3000:kill:if-active:1", "if-active"] {
            assert!(Fault::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_non_finite_fault_covers_its_ticks_and_stays_with_the_controller_active_at_its_tick() {
        let nan = |ticks, if_active| Fault { tick: 10, action: FaultAction::NonFinite { ticks }, if_active };
        let mut schedule = FaultSchedule::new(&[nan(Some(3), false)]);
        let covered: Vec<bool> = (9..15)
            .map(|t| {
                schedule.at_tick(t, false);
                schedule.non_finite_at(t)
            })
            .collect();
        assert_eq!(covered, [false, true, true, true, false, false]);
        // Of the active controller: the standby (not active at tick 10) never takes it on, even
        // once it is active; the active one keeps it to the end.
        let (mut standby, mut active) = (FaultSchedule::new(&[nan(None, true)]), FaultSchedule::new(&[nan(None, true)]));
        standby.at_tick(10, false);
        active.at_tick(10, true);
        standby.at_tick(11, true);
        assert!(!standby.non_finite_at(11) && active.non_finite_at(1_000_000));
        // A tick it never saw: taken on at the first tick after.
        let mut late = FaultSchedule::new(&[nan(None, false)]);
        late.at_tick(12, false);
        assert!(late.non_finite_at(12));
    }
}
