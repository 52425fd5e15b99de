//! Declaring a channel once: [`Channel`] (its name, payload type and port counts) and its
//! limits.

use std::fmt::Debug;
use std::marker::PhantomData;

use bytemuck::Pod;
use iceoryx2::prelude::ServiceName;

use super::error::{ipc, ipc_error, IpcError};

/// Subscriber buffer of a channel of the tick: deep enough that a monitor in lockstep never
/// drops (back-pressure applies there), and that a realtime consumer one tick behind still
/// finds its sample. A channel that carries a few messages a flight has a buffer of its own
/// ([`Channel::buffer`]).
pub const BUFFER: usize = 1024;

/// Writers or readers a busy channel admits at most. The command channel has the active
/// controller, the shadows of pending swaps, a standby and a replacement, and a dead
/// controller holds its slot until iceoryx2 cleans dead nodes.
pub const MAX_PORTS: usize = 8;

/// Processes that may have one channel open at once.
pub const MAX_NODES: usize = 64;

/// A channel: its name, its payload type and its port counts, declared once.
pub struct Channel<T> {
    pub(super) name: &'static str,
    pub(super) writers: usize,
    pub(super) readers: usize,
    pub(super) buffer: usize,
    payload: PhantomData<fn() -> T>,
}

impl<T> Clone for Channel<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Channel<T> {}

impl<T> Debug for Channel<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "channel {} ({} writers, {} readers, {} samples a reader)", self.name, self.writers, self.readers, self.buffer)
    }
}

impl<T> Channel<T> {
    /// A channel named `name` with at most `writers` publishers and `readers` subscribers, each
    /// reader buffering [`BUFFER`] samples. A publisher's data segment holds readers x buffer
    /// samples, and every reader maps it: give a channel the readers it has, and a spare.
    pub const fn new(name: &'static str, writers: usize, readers: usize) -> Self {
        Self { name, writers, readers, buffer: BUFFER, payload: PhantomData }
    }

    /// The same channel with `samples` buffered per reader: for a channel of a few messages a
    /// flight (`swap_request`, `swap_reply`), whose writers would otherwise each map megabytes.
    pub const fn buffer(self, samples: usize) -> Self {
        Self { buffer: samples, ..self }
    }

    /// The channel's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// The samples each reader buffers.
    pub fn buffer_size(&self) -> usize {
        self.buffer
    }
}

impl<T: Pod> Channel<T> {
    /// The payload's type name as iceoryx2 compares it when a process opens the channel
    /// (`runtime::channel::Wire<PAYLOAD>`, each crate under its library name): a program of one's own, in any language,
    /// must give the same.
    pub fn type_name(&self) -> &'static str {
        // SAFETY: only reads the name `ZeroCopySend` gives the wrapper.
        unsafe { <super::Wire<T> as iceoryx2::prelude::ZeroCopySend>::type_name() }
    }
}

/// The iceoryx2 service of channel `channel` of run `run_id`.
pub(super) fn service_name(run_id: &str, channel: &str) -> Result<ServiceName, IpcError> {
    let name = format!("kestrel/{run_id}/{channel}");
    ipc!(ServiceName::new(&name), "service name {name}")
}
