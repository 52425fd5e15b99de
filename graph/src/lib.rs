//! Kestrel's quadrotor process graph: everything that makes the generic runtime
//! (`kestrel-runtime`) fly S. Jung's DSMNDOBC quadrotor.
//!
//! - [`config`]: the one configuration file of a run; [`scenario`]: the paper's scenarios.
//! - [`inprocess`]: the in-process mode, in which the same step functions run in one thread,
//!   and the rules that end a run; [`metrics`]: tracking and observer figures.
//! - [`channels`]: the graph's channels; [`roles`]: the plant, observer and controller
//!   processes, each a loop over its runtime endpoint; [`monitor`]: the monitor process.
//! - [`replay`]: a flight re-run in process from its log.
//! - [`flight_log`]: the MCAP flight log, of the protobuf [`messages`]; [`trajectory`]: the per-tick CSV; [`version`]: the
//!   program that writes them.

pub mod channels;
pub mod config;
pub mod flight_log;
pub mod held_command;
pub mod inprocess;
pub mod live;
pub mod live_control;
pub mod messages;
pub mod metrics;
pub mod monitor;
pub mod replay;
pub mod roles;
pub mod scenario;
pub mod trajectory;
pub mod version;

pub use config::{Config, ConfigError, ResolvedConfig};
pub use inprocess::{
    run_batch, run_inprocess, run_inprocess_with_swaps, Divergence, Job, LawChange, RunError, RunOutcome, Scoring, TickRecord,
};
pub use scenario::{Scenario, ScenarioId};
