//! [`IpcError`], what every iceoryx2 failure becomes, and the `ipc!` and `port!` macros that
//! turn iceoryx2's errors into it (the latter telling a full channel from other failures).

use std::fmt::Debug;

use iceoryx2::port::listener::ListenerCreateError;
use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError};

/// Any iceoryx2 failure, with what Kestrel was doing. An empty `context` marks a failure of
/// Kestrel's own around iceoryx2 (an unsafe root directory, a file another user made), whose
/// `detail` is the whole message.
#[derive(Debug, thiserror::Error)]
#[error("{}", render(.context, .detail))]
pub struct IpcError {
    /// What was being done.
    pub context: String,
    /// iceoryx2's own error.
    pub detail: String,
    /// iceoryx2 said the channel has as many ports (or nodes) as it admits ([`Capacity`]).
    full: bool,
}

fn render(context: &str, detail: &str) -> String {
    if context.is_empty() {
        detail.to_string()
    } else {
        format!("iceoryx2: {context}: {detail}")
    }
}

impl IpcError {
    /// A failure in doing `context`, iceoryx2's `detail` (not one of a full channel).
    pub fn new(context: impl Into<String>, detail: impl Into<String>) -> Self {
        Self { context: context.into(), detail: detail.into(), full: false }
    }

    /// A failure of Kestrel's own, `message` the whole of it.
    pub fn kestrel(message: impl Into<String>) -> Self {
        Self { context: String::new(), detail: message.into(), full: false }
    }

    /// Whether a port could not be made because the channel has as many as it admits: a
    /// requester may wait for one to go and try again.
    pub fn is_full(&self) -> bool {
        self.full
    }
}

/// iceoryx2's errors of opening a service or making a port, and which of their variants say
/// the service has as many ports or nodes as it admits (read from the enums, not their text).
pub(super) trait Capacity: Debug {
    fn exceeded(&self) -> bool;
}

impl Capacity for PublishSubscribeOpenOrCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::PublishSubscribeOpenError(PublishSubscribeOpenError::ExceedsMaxNumberOfNodes))
    }
}

impl Capacity for EventOpenOrCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::EventOpenError(EventOpenError::ExceedsMaxNumberOfNodes))
    }
}

impl Capacity for PublisherCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedPublishers)
    }
}

impl Capacity for SubscriberCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedSubscribers)
    }
}

impl Capacity for NotifierCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedNotifiers)
    }
}

impl Capacity for ListenerCreateError {
    fn exceeded(&self) -> bool {
        matches!(self, Self::ExceedsMaxSupportedListeners)
    }
}

pub(super) fn ipc_error(context: impl Into<String>) -> impl FnOnce(&dyn Debug) -> IpcError {
    let context = context.into();
    move |detail| IpcError { context, detail: format!("{detail:?}"), full: false }
}

pub(super) fn port_error<E: Capacity>(context: String) -> impl FnOnce(E) -> IpcError {
    move |error| IpcError { context, detail: format!("{error:?}"), full: error.exceeded() }
}

macro_rules! ipc {
    ($expr:expr, $($context:tt)*) => {
        $expr.map_err(|e| ipc_error(format!($($context)*))(&e))
    };
}

/// [`ipc!`] for opening a service or making a port: the error says whether the service was full.
macro_rules! port {
    ($expr:expr, $($context:tt)*) => {
        $expr.map_err(port_error(format!($($context)*)))
    };
}

pub(super) use ipc;
pub(super) use port;
