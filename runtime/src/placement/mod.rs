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

mod apply;
mod environment;
mod graph;
mod parse;
mod role;

pub use apply::{apply, available_cores, host_name, leave_current_cores, vmlck_kb, CoreSet, Granted};
pub use environment::{config_hz, cpu_model, preempt_mode, preemption_from_uname, Environment};
pub use graph::GraphPlacement;
pub use parse::PlacementError;
pub use role::{Priority, Role, RolePlacement};
