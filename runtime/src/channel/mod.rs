//! Typed channels over iceoryx2 (docs/architecture.md, "Channels"). A [`Channel`] declares a
//! channel once — its name, its payload type and how many writers and readers it admits — and
//! every process opens it from that declaration. Each channel is a publish-subscribe service
//! with two ways to wake its readers: a doorbell, a futex word in the run's shared memory that
//! the roles sleep on, and an event service whose listeners an event loop waits on by file
//! descriptor. All of it lives under one [`Namespace`] per run (an iceoryx2 prefix and root
//! path), which is removed when the run ends, and by
//! [`Namespace::reclaim_dead_runs`] when its supervisor died without removing it.
//!
//! Payloads are plain old data ([`bytemuck::Pod`]): fixed size, no pointers, every bit pattern
//! valid, so that a process can map another's memory and read it safely. The header
//! ([`Header`](crate::wire::Header)) travels as iceoryx2's user header.

mod declare;
mod doorbell;
mod error;
mod namespace;
mod node;
mod policy;
mod ports;

pub use declare::{Channel, BUFFER, MAX_NODES, MAX_PORTS};
pub use error::IpcError;
pub use namespace::{Leftovers, Namespace, RunFate, RunReport};
pub use node::{HeldChannel, Node};
pub use policy::{Delivery, WaitLimit, WaitStrategy, BUSY_PATIENCE, HYBRID_SPIN, READER_PATIENCE};
pub use ports::{Receiver, Sender};

use bytemuck::Pod;
use iceoryx2::prelude::ZeroCopySend;

/// A payload as iceoryx2 carries it: any plain-old-data type, under the type name of this
/// wrapper and the payload's own (unique per payload type, and the same in every process built
/// from the same definitions).
#[derive(Debug, Clone, Copy)]
#[repr(transparent)]
pub struct Wire<T>(pub T);

// SAFETY: `T: Pod` has no pointers, no padding and accepts every bit pattern; `Wire` is
// `repr(transparent)` over it, so its bytes mean the same in every process. Its type name (what
// iceoryx2 compares when a process opens a channel) is `runtime::channel::Wire<payload
// type>`: it is part of the protocol, so `Wire` stays here, in this module, for a program built
// before a move to keep opening the channels (docs/protocol.md lists them, graph/tests/protocol_layout.rs pins them).
unsafe impl<T: Pod> ZeroCopySend for Wire<T> {}
