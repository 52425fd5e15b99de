//! Kestrel's runtime: a real-time shared-memory control runtime, and nothing of any vehicle.
//!
//! A flight is a pipeline of processes — a plant that owns time, an observer, one active
//! controller and any number of shadows or a standby, a monitor — exchanging fixed-size
//! messages over zero-copy iceoryx2 shared memory at a fixed rate, under a supervisor. This
//! crate is what every such pipeline needs, whatever it controls:
//!
//! - [`channel`]: typed channels, declared once (name, payload, port counts), in a namespace per
//!   run; [`wire`]: the header every message carries; [`protocol`]: the requests and
//!   acknowledgements between supervisor, plant and controllers, as enums; [`runs`]: where a
//!   user's runs keep their shared memory, unguessable run ids, and the lock that says a run's
//!   supervisor is alive.
//! - [`pipeline`]: the pipeline's channels and one endpoint per role, which speaks the protocol
//!   (warm-up, the clock and its deadline, generations, the stop), so that a role's loop only
//!   steps; [`inbox`]: which command the plant applies at a tick, swaps and failover.
//! - [`clock`], [`placement`], [`futex`]: absolute-deadline sleeps, the futex wake-up, cores, priorities, locked memory, and
//!   what the kernel granted; [`ledger`]: the deadline ledger's histograms; [`host_noise`]: a
//!   probe of the time the host takes the real-time core, which tells the host's misses apart;
//!   [`tick_timing`]: a finished tick's ledger stages from its headers, its miss's class and
//!   the ledger per slice between pauses, as a monitor keeps them.
//! - [`role`]: a role process's side of its lifecycle; [`supervise`]: child processes and the
//!   supervisor's one event loop; [`fault`]: faults a role injects into itself at a tick.
//! - [`service`]: the iceoryx2 service type every process of a run uses.
//!
//! docs/architecture.md describes the contract these implement.

#![deny(missing_docs)]

pub mod channel;
pub mod clock;
pub mod fault;
pub mod futex;
pub mod host_noise;
pub mod inbox;
pub mod ledger;
pub mod pipeline;
pub mod placement;
pub mod plant_loop;
pub mod protocol;
pub mod request;
pub mod role;
pub mod runs;
pub mod service;
pub mod supervise;
pub mod tick_timing;
pub mod wire;
