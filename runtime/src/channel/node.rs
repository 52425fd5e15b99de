//! A process's [`Node`] of a run, which opens the run's channels and makes their ports: the
//! writing end ([`Sender`]) and the reading ends ([`Receiver`]).

use std::cell::Cell;
use std::fmt::Debug;

use bytemuck::Pod;
use iceoryx2::prelude::*;

use super::declare::{service_name, Channel};
use super::doorbell::Doorbell;
use super::error::{port, port_error, IpcError};
use super::policy::{patient_backpressure, Delivery};
use super::ports::{DataFactory, Receiver, Sender};
use super::Wire;
use crate::service::KestrelService;
use crate::wire::Header;

/// A process's membership of a run: it opens the run's channels.
pub struct Node {
    pub(super) inner: iceoryx2::node::Node<KestrelService>,
    pub(super) run_id: String,
}

type EventFactory = iceoryx2::service::port_factory::event::PortFactory<KestrelService>;

/// A channel's two services (publish-subscribe and event) kept in existence without a port
/// ([`Node::hold`]), for as long as this lives.
pub struct HeldChannel {
    _data: Box<dyn std::any::Any>,
    _event: EventFactory,
}

impl Node {
    /// The run this node belongs to.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The iceoryx2 node, for what the typed API does not cover.
    pub fn iceoryx2(&self) -> &iceoryx2::node::Node<KestrelService> {
        &self.inner
    }

    /// Remove the ports of dead processes from every channel of the run, so that no writer
    /// waits on a dead reader's full buffer and no slot stays taken. It takes milliseconds:
    /// call it from a supervisor when a process has died, never on the real-time path. Returns
    /// how many dead nodes were cleaned.
    pub fn clean_dead_nodes(&self) -> u64 {
        self.inner.try_cleanup_dead_nodes().cleanups
    }

    /// Free the doorbell slots that process `pid`, which has ended, held in every channel of
    /// the run, so that no writer wakes a reader killed in its sleep again (a syscall on every
    /// publish otherwise): the supervisor's, beside [`Node::clean_dead_nodes`]. How many.
    pub fn release_doorbell_slots(&self, pid: u32) -> usize {
        super::doorbell::release_slots_of(&self.run_id, pid)
    }

    fn services<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<(DataFactory<T>, EventFactory), IpcError> {
        let name = channel.name;
        let data = port!(
            self.inner
                .service_builder(&service_name(&self.run_id, name)?)
                .publish_subscribe::<Wire<T>>()
                .user_header::<Header>()
                .max_publishers(channel.writers)
                .max_subscribers(channel.readers)
                .subscriber_max_buffer_size(channel.buffer)
                .history_size(0)
                .enable_safe_overflow(false)
                .open_or_create(),
            "channel {name}"
        )?;
        let event = port!(
            self.inner
                .service_builder(&service_name(&self.run_id, &format!("{name}.event"))?)
                .event()
                .max_notifiers(channel.writers)
                .max_listeners(channel.readers)
                .disable_notifier_created_event()
                .disable_notifier_dropped_event()
                .open_or_create(),
            "event of channel {name}"
        )?;
        Ok((data, event))
    }

    /// Create (or open) `channel`'s services and keep them while the result lives, without a
    /// port: what a supervisor does for every channel before it starts the processes of a run,
    /// which may then start together and simply open them, in whatever order they come
    /// (docs/protocol.md: every service a controller opens exists already).
    pub fn hold<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<HeldChannel, IpcError> {
        let (data, event) = self.services(channel)?;
        Ok(HeldChannel { _data: Box::new(data), _event: event })
    }

    /// The writing end of `channel`.
    pub fn sender<T: Pod + Debug>(&self, channel: &Channel<T>, delivery: Delivery) -> Result<Sender<T>, IpcError> {
        let (data, event) = self.services(channel)?;
        let name = channel.name;
        let publisher = match delivery {
            Delivery::Blocking => data
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(patient_backpressure())
                .create(),
            Delivery::Lossy => data.publisher_builder().backpressure_strategy(BackpressureStrategy::DiscardData).create(),
        };
        let publisher = port!(publisher, "publisher of {name}")?;
        let notifier = port!(event.notifier_builder().create(), "notifier of {name}")?;
        let doorbell = Doorbell::open(&self.run_id, name)?;
        Ok(Sender { publisher, notifier, doorbell })
    }

    /// A reading end of `channel` that sleeps on the channel's doorbell until a writer rings
    /// it: the roles' way to wait for their input.
    pub fn receiver<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<Receiver<T>, IpcError> {
        self.reader(channel, false)
    }

    /// A reading end of `channel` for an event loop that waits on many things at once (the
    /// supervisor, a link's bridge): besides the doorbell, a listener on the channel's event
    /// service, whose file descriptor ([`Receiver::wakeup_fd`]) becomes readable when a
    /// writer publishes.
    pub fn watched_receiver<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<Receiver<T>, IpcError> {
        self.reader(channel, true)
    }

    fn reader<T: Pod + Debug>(&self, channel: &Channel<T>, watched: bool) -> Result<Receiver<T>, IpcError> {
        let (data, event) = self.services(channel)?;
        let name = channel.name;
        let subscriber = port!(data.subscriber_builder().create(), "subscriber of {name}")?;
        let listener = if watched { Some(port!(event.listener_builder().create(), "listener of {name}")?) } else { None };
        let doorbell = Doorbell::open_reader(&self.run_id, name)?;
        let seen = Cell::new(doorbell.rings());
        Ok(Receiver { subscriber, listener, doorbell: Some(doorbell), seen, data })
    }

    /// A reading end of `channel` that only polls: it never waits, and no writer wakes it (the
    /// monitor, a second input read after the first).
    pub fn polling_receiver<T: Pod + Debug>(&self, channel: &Channel<T>) -> Result<Receiver<T>, IpcError> {
        let (data, _) = self.services(channel)?;
        let subscriber = port!(data.subscriber_builder().create(), "subscriber of {}", channel.name)?;
        Ok(Receiver { subscriber, listener: None, doorbell: None, seen: Cell::new(0), data })
    }
}
