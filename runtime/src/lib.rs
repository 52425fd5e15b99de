//! What Kestrel's roles share (ARCHITECTURE 1): the run configuration, the scenarios, the
//! metrics, and the execution modes that drive the pure `plant`, `observer` and `controller`
//! step functions. This crate is the glue; it holds no physics and no control math.

pub mod clock;
pub mod config;
pub mod flight_log;
pub mod inbox;
pub mod inprocess;
pub mod ipc;
pub mod messages;
pub mod roles;
pub mod metrics;
pub mod monitor;
pub mod placement;
pub mod scenario;
pub mod service;
pub mod trajectory;

pub use config::{Config, ConfigError};
pub use inprocess::{run_batch, run_inprocess, run_inprocess_with_swaps, LawChange, Divergence, Job, RunError, RunOutcome, TickRecord};
pub use scenario::{Scenario, ScenarioId};
