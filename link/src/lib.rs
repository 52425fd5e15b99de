//! Kestrel between hosts (docs/architecture.md §13): a bridge that carries the runtime's typed
//! channels ([`runtime::channel::Channel`]) between a host's own iceoryx2 namespace and Zenoh
//! keys, message by message and in order, so that a role can run on another host while every
//! process on each host still reads and writes zero-copy shared memory.
//!
//! - [`Endpoint`]: where a link listens or connects (`tcp/ADDRESS:PORT`), checked before
//!   anything starts.
//! - [`Link`]: a Zenoh session over that one endpoint (peer mode, no scouting: it reaches only
//!   the address it is given).
//! - [`Routes`] and [`Bridge`]: which channels go out to the other host and which come in from
//!   it; two threads carry them, each with its own iceoryx2 node.
//! - [`floor`]: the network floor, a bare ping-pong over a link (`kestrel bench --remote`).
//! - [`remote`]: a role on another host as the supervisor sees it — the plant's host side
//!   ([`remote::serve`], a stand-in process that speaks the role protocol) and the other
//!   host's ([`remote::join`], which runs the role against its own namespace).
//!
//! The crate knows no quadrotor: the channels and their payload types are its caller's.

pub mod bridge;
pub mod floor;
pub mod frame;
pub mod remote;

use std::fmt;
use std::net::SocketAddr;
use std::time::Duration;

pub use bridge::{Bridge, BridgeCounts, Routes};

/// Anything that stops a link, with what Kestrel was doing.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A value given on the command line cannot be used.
    #[error("{key} = {value:?} is not allowed: expected {allowed}")]
    BadValue {
        /// The flag or key.
        key: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// Zenoh failed.
    #[error("zenoh: {context}: {detail}")]
    Zenoh {
        /// What was being done.
        context: String,
        /// Zenoh's own error.
        detail: String,
    },
    /// The local namespace failed.
    #[error(transparent)]
    Ipc(#[from] runtime::channel::IpcError),
    /// A message from the other host that is not a message of its channel.
    #[error("a message on {key} of {len} bytes: expected {expected} (the two hosts run different builds of Kestrel?)")]
    Frame {
        /// Its key.
        key: String,
        /// Its length.
        len: usize,
        /// The length of the channel's header and payload.
        expected: usize,
    },
    /// The other side did not come, or went away.
    #[error("{0}")]
    Peer(String),
    /// A local file or process.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The error.
        source: std::io::Error,
    },
}

pub(crate) fn zenoh_error(context: impl Into<String>) -> impl FnOnce(zenoh::Error) -> LinkError {
    let context = context.into();
    move |e| LinkError::Zenoh { context, detail: e.to_string() }
}

/// What `--listen` and `--connect` take.
pub const ENDPOINT_ALLOWED: &str = "tcp/ADDRESS:PORT, an IP address and a port 1-65535 (e.g. tcp/10.0.0.2:7447, tcp/[fd00::2]:7447)";

/// Where a link listens or connects: a TCP address and port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Endpoint(pub SocketAddr);

impl Endpoint {
    /// `text` as an endpoint (`tcp/ADDRESS:PORT`), or one message naming `key`, the value and
    /// what is allowed.
    pub fn parse(key: &'static str, text: &str) -> Result<Endpoint, LinkError> {
        let bad = || LinkError::BadValue { key, value: text.to_string(), allowed: ENDPOINT_ALLOWED.to_string() };
        let address = text.strip_prefix("tcp/").ok_or_else(bad)?;
        let address: SocketAddr = address.parse().map_err(|_| bad())?;
        if address.port() == 0 {
            return Err(bad());
        }
        Ok(Endpoint(address))
    }

    /// In Zenoh's words.
    pub fn locator(&self) -> String {
        format!("tcp/{}", self.0)
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "tcp/{}", self.0)
    }
}

/// How long a session without traffic from its peer lives on (Zenoh's lease): a partition or a
/// peer's death is noticed within it. Zenoh's default is 10 s; a flight's budget is a tick, and
/// the supervisor should hear of a lost remote role well before the flight ends.
pub const LEASE: Duration = Duration::from_millis(1000);

/// A Zenoh session over one endpoint: peer mode, no multicast or gossip scouting, so that it
/// talks to the one address it is given and nothing else on the network.
pub struct Link {
    session: zenoh::Session,
    endpoint: Endpoint,
}

impl Link {
    /// A session that listens on `endpoint` (the plant's host: `kestrel fly --listen`).
    pub fn listen(endpoint: Endpoint) -> Result<Link, LinkError> {
        Self::open(endpoint, "listen/endpoints", "--listen")
    }

    /// A session that connects to `endpoint`, retrying until the other side listens (the other
    /// host: `kestrel join --connect`).
    pub fn connect(endpoint: Endpoint) -> Result<Link, LinkError> {
        Self::open(endpoint, "connect/endpoints", "--connect")
    }

    fn open(endpoint: Endpoint, key: &str, flag: &str) -> Result<Link, LinkError> {
        use zenoh::Wait;
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config.insert_json5(key, &value).map_err(zenoh_error(format!("configuration {key} = {value}")))
        };
        set(&mut config, "mode", "\"peer\"".into())?;
        set(&mut config, key, format!("[\"{}\"]", endpoint.locator()))?;
        set(&mut config, "scouting/multicast/enabled", "false".into())?;
        set(&mut config, "scouting/gossip/enabled", "false".into())?;
        set(&mut config, "transport/link/tx/lease", LEASE.as_millis().to_string())?;
        // Tiny messages, one per channel per tick: nothing to gain from batching them.
        set(&mut config, "transport/link/tx/queue/batching/enabled", "false".into())?;
        let session = zenoh::open(config).wait().map_err(zenoh_error(format!("open a session ({flag} {endpoint})")))?;
        Ok(Link { session, endpoint })
    }

    /// The Zenoh session.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The endpoint it listens on or connects to.
    pub fn endpoint(&self) -> Endpoint {
        self.endpoint
    }

    /// Close the session: what was put is sent first.
    pub fn close(self) {
        use zenoh::Wait;
        let _ = self.session.close().wait();
    }
}

/// The key a run's channel travels on: `kestrel/<run-id>/channel/<name>`.
pub fn channel_key(run_id: &str, channel: &str) -> String {
    format!("kestrel/{run_id}/channel/{channel}")
}
