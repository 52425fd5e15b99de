//! The live view (`kestrel fly --live`, docs/architecture.md §11): the monitor serves the
//! Foxglove WebSocket protocol with the flight log's topics, schemas and messages, so that
//! Foxglove shows the flight while it flies.
//!
//! It lives in the monitor, which the loop never waits for, and its server's threads start after
//! the monitor's placement, so they share the monitor's core and never the real-time one. Each
//! topic is throttled to one message per [`LIVE_PERIOD_NS`] of simulated time (a browser keeps up
//! with 50 Hz of a dozen topics, not with 1 kHz); the events topic is never throttled. The SDK
//! queues messages per client and drops the oldest when a client is slow: a stalled browser
//! costs the monitor nothing.

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};

use crate::live_control::LiveControl;

/// Simulated time between two messages of a topic, ns: 50 Hz.
pub const LIVE_PERIOD_NS: u64 = 20_000_000;

/// The default address of `--live`: Foxglove's own default connection.
pub const DEFAULT_LIVE_ADDRESS: &str = "127.0.0.1:8765";

/// Messages each client may have queued before the oldest are dropped: a second of every topic.
const BACKLOG: usize = 1024;

/// Why the live view could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("the live view cannot listen on {address}: {message}")]
    Listen { address: SocketAddr, message: String },
    #[error("the live view cannot make its channel {topic}: {message}")]
    Channel { topic: String, message: String },
}

/// One topic of the live view.
struct LiveChannel {
    channel: Arc<RawChannel>,
    /// Every message is sent (the events), or one per [`LIVE_PERIOD_NS`].
    throttled: bool,
    /// The log time of the last message sent, ns.
    last_sent: Option<u64>,
    /// How many of its last messages a client that subscribes later is sent at once.
    latch: usize,
}

/// The last messages of the latched topics (the scene's, the events'), by channel, for a client
/// that subscribes late: its log time and bytes, oldest first.
type Latched = Arc<Mutex<HashMap<u64, (Arc<RawChannel>, VecDeque<(u64, Vec<u8>)>)>>>;

/// Sends a client that subscribes to a latched topic its last messages, to that client alone.
struct LateJoiners(Latched);

impl ServerListener for LateJoiners {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let latched = self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some((raw, messages)) = latched.get(&u64::from(channel.id())) {
            for (log_time, message) in messages {
                raw.log_with_meta_to_sink(message, PartialMetadata { log_time: Some(*log_time) }, client.sink_id());
            }
        }
    }
}

/// The live view's server and its channels, one per flight-log channel slot.
pub struct Live {
    context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    channels: Vec<Option<LiveChannel>>,
    /// The simulated time last broadcast (`Capability::Time`), ns.
    time_sent: Option<u64>,
    /// What clients may do to the flight (`--live-control`), closed after the server.
    control: Option<LiveControl>,
    latched: Latched,
}

impl Live {
    /// Serve the Foxglove WebSocket protocol on `address` (port 0: any free port), with the
    /// simulated clock as the server's time and the flight's wall-clock start in its metadata;
    /// with `control`, the parameters and the services too ([`crate::live_control`]).
    pub fn start(address: SocketAddr, name: &str, started_unix_ns: u64, control: Option<LiveControl>) -> Result<Self, LiveError> {
        let context = Context::new();
        // When the flight began, by the wall clock (its messages' times are simulated, from 0).
        let info = std::collections::HashMap::from([("started_unix_ns".to_string(), started_unix_ns.to_string())]);
        let latched = Latched::default();
        let mut server = WebSocketServer::new()
            .name(name)
            .server_info(info)
            .listener(Arc::new(LateJoiners(Arc::clone(&latched))))
            .bind(address.ip().to_string(), address.port())
            .capabilities([Capability::Time])
            .message_backlog_size(BACKLOG)
            .context(&context);
        if let Some(control) = &control {
            server = server.parameter_handler(control.parameters()).services(control.services());
        }
        let server = server.start_blocking().map_err(|e| LiveError::Listen { address, message: e.to_string() })?;
        Ok(Self { context, server: Some(server), channels: Vec::new(), time_sent: None, control, latched })
    }

    /// The plant acknowledged `change` (`kestrel set`, or a client's): clients that subscribed
    /// to the parameter are told its value.
    pub fn parameter_set(&mut self, change: &controller::Change) {
        if let (Some(control), Some(server)) = (&self.control, &self.server) {
            server.publish_parameter_values(vec![control.parameter_set(change)]);
        }
    }

    /// Advertise the topic of flight-log channel `slot`: protobuf messages of `schema` (the
    /// log's own schema of the channel, a FileDescriptorSet), the bytes the log gets; a client
    /// that subscribes later is sent its last `latch` messages at once.
    pub fn add_channel(&mut self, slot: usize, topic: &str, schema: &Schema, throttled: bool, latch: usize) -> Result<(), LiveError> {
        let channel = ChannelBuilder::new(topic)
            .message_encoding(crate::messages::ENCODING)
            .schema(schema.clone())
            .context(&self.context)
            .build_raw()
            .map_err(|e| LiveError::Channel { topic: topic.to_string(), message: e.to_string() })?;
        if self.channels.len() <= slot {
            self.channels.resize_with(slot + 1, || None);
        }
        if latch > 0 {
            let mut latched = self.latched.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            latched.insert(u64::from(channel.id()), (Arc::clone(&channel), VecDeque::with_capacity(latch)));
        }
        self.channels[slot] = Some(LiveChannel { channel, throttled, last_sent: None, latch });
        Ok(())
    }

    /// Send a message of channel `slot` logged at `log_time` (ns of simulated time), unless its
    /// topic sent one less than [`LIVE_PERIOD_NS`] ago (and it is not `always` sent: a missed
    /// tick's ledger row) or no client listens.
    pub fn log(&mut self, slot: usize, log_time: u64, message: &[u8], always: bool) {
        let Some(Some(live)) = self.channels.get_mut(slot) else { return };
        if !always && live.throttled && live.last_sent.is_some_and(|last| log_time < last.saturating_add(LIVE_PERIOD_NS)) {
            return;
        }
        live.last_sent = Some(log_time);
        if live.latch > 0 {
            let mut latched = self.latched.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            if let Some((_, kept)) = latched.get_mut(&u64::from(live.channel.id())) {
                // The oldest's buffer is reused once the latch is full: no allocation a message.
                let mut bytes = if kept.len() == live.latch { kept.pop_front().map(|(_, b)| b).unwrap_or_default() } else { Vec::new() };
                bytes.clear();
                bytes.extend_from_slice(message);
                kept.push_back((log_time, bytes));
            }
        }
        if live.channel.has_sinks() {
            live.channel.log_with_meta(message, PartialMetadata { log_time: Some(log_time) });
        }
        // The server's time is the messages' clock, the simulated one, at the topics' rate.
        if self.time_sent.is_none_or(|last| log_time >= last.saturating_add(LIVE_PERIOD_NS)) {
            self.time_sent = Some(log_time);
            if let Some(server) = &self.server {
                server.broadcast_time(log_time);
            }
        }
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            // Close every client's connection and the listening socket before the process ends.
            server.stop().wait_blocking();
        }
        // Then the requester, whose handlers are gone with the server.
        self.control = None;
    }
}
