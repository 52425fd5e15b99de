//! The pipeline every Kestrel flight runs (docs/architecture.md, "The tick"): a plant that owns
//! time publishes `sensors[k]`; an observer answers with `estimate[k]`; the active controller
//! answers with `command[k]`, which the plant applies if it arrived by the deadline. This module
//! holds the pipeline's channels, generic over the application's payload types, and one
//! endpoint per role, which speaks the protocol — warm-up rounds, the stop, generations,
//! reading by tick, the deadline — so that a role's own loop only steps and moves data.
//!
//! A controller of one's own is a [`ControllerEndpoint`] and a step function:
//!
//! ```no_run
//! # use runtime::pipeline::ControllerEndpoint;
//! # use runtime::role::RoleArgs;
//! # #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)] #[repr(C)] struct S([f64; 2]);
//! # #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)] #[repr(C)] struct E([f64; 1]);
//! # #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)] #[repr(C)] struct C([f64; 1]);
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let (args, _own_arguments) = RoleArgs::from_env()?;
//! let mut endpoint = ControllerEndpoint::<S, E, C>::open(&args)?;
//! endpoint.ready();
//! while let Some(input) = endpoint.next_tick()? {
//!     let command = C([-input.sensors.0[0]]);
//!     endpoint.publish(&input, command)?;
//! }
//! endpoint.finish();
//! # Ok(()) }
//! ```

use std::fmt::Debug;
use std::time::Duration;

use bytemuck::Pod;
use iceoryx2::port::reader::Reader;
use iceoryx2::port::writer::Writer;
use serde::{Deserialize, Serialize};

use crate::channel::{Channel, Delivery, IpcError, Node, Receiver, Sender, WaitLimit, MAX_PORTS};
pub use crate::clock::Mode;
use crate::clock::{monotonic_ns, periodic_start_ns, sleep_until_ns};
use crate::fault::FaultSchedule;
use crate::inbox::{Inbox, SwapDecision};
use crate::placement::{self, Granted};
use crate::protocol::{AckKind, ControlAck, ControlRequest, Loss, RequestKind, CONTROL, CONTROL_ACK};
use crate::role::{say_ready, say_report, HotPath, RoleArgs, RoleError};
use crate::service::KestrelService;
use crate::wire::{Flag, Header, SequenceCounts};

/// `sensors`: plant to observer, controllers, monitor and supervisor.
pub const fn sensors<S>() -> Channel<S> {
    Channel::new("sensors", 2, 2 * MAX_PORTS)
}

/// `estimate`: observer to controllers and monitor.
pub const fn estimate<E>() -> Channel<E> {
    Channel::new("estimate", 2, 2 * MAX_PORTS)
}

/// `command`: every controller generation to the plant and the monitor. It admits the active
/// controller, the shadows of pending swaps, a standby and a replacement; its readers are only
/// the plant, the monitor and a spare, since the plant maps each new controller's segment when
/// it connects mid-flight.
pub const fn command<C>() -> Channel<C> {
    Channel::new("command", MAX_PORTS, 4)
}

/// The generation of the first controller.
pub const FIRST_GENERATION: u64 = 1;

/// How long the plant waits for the warm-up's answers before it gives up: the warm-up runs
/// before the clock starts, when every role has just confirmed it is ready.
pub const WARMUP_WATCHDOG: Duration = Duration::from_secs(30);

/// Lockstep: the slice a wait lasts before the plant looks at the supervisor's requests again
/// (a stop, a controller lost or back, a new standby). Lockstep has no other timeout: a slow
/// process is waited for, and only the supervisor, which sees a process stop, die or hang,
/// tells the plant to stop waiting.
const POLL_SLICE: Duration = Duration::from_millis(20);

/// A paused plant sleeps on `control`'s wake-ups (the supervisor notifies with every request),
/// looking at its requests at least this often in case a wake-up was lost. Long, and so rare:
/// the bench runs its floors on the plant's core meanwhile, and a periodic poll would land in
/// the same phase of their ticks every time.
const PAUSE_WAIT: Duration = Duration::from_secs(1);

/// How long a realtime controller waits for `sensors[k]` once `estimate[k]` is in (the plant
/// is writing it: microseconds, unless the host steals the core).
const SENSORS_PATIENCE: Duration = Duration::from_millis(1);

/// Rounds of the warm-up before the clock starts.
pub const WARMUP_ROUNDS: u64 = 10;

/// How long the plant keeps its ports after the STOP, at most, for the controllers to end.
pub const END_LINGER: Duration = Duration::from_secs(1);

/// How long the plant waits for a warm-up round's answer before it sends the round again.
const WARMUP_RESEND: Duration = Duration::from_millis(200);

/// The budget B of a tick of `period_ns`: command[k] counts only if it reaches the plant by
/// t0 + k P + B, B = 0.8 P, leaving the rest for the plant's step before the next wake.
pub fn budget_ns(period_ns: u64) -> u64 {
    period_ns * 8 / 10
}

mod boards;
mod controller;
mod observer;
mod parameters;
mod plant;

pub use boards::*;
pub use controller::*;
pub use observer::*;
use parameters::{ParameterBatch, PendingParameters};
pub use parameters::{Parameters, MAX_PARAMETERS};
pub use plant::*;
