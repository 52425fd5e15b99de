//! One request to a running flight's supervisor and its answer — what `kestrel swap`,
//! `kestrel set`, `kestrel stop`, `kestrel fault` and the live view's services all do
//! (docs/architecture.md §7): the reply port opens before the request leaves, so that no answer
//! can be missed; a channel whose requester places are all taken is retried until the deadline;
//! a flight that ends before it answers is noticed within 100 ms.

use std::fmt::Debug;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use bytemuck::Pod;

use crate::channel::{Channel, Delivery, IpcError, Node};
use crate::protocol::{ReplyKind, SwapReply, MAX_REQUESTERS};
use crate::runs::is_running;
use crate::wire::Header;

/// How often a requester waiting for its answer looks whether the flight still runs.
const ALIVE_CHECK: Duration = Duration::from_millis(100);

/// Why a request got no final answer.
#[derive(Debug, thiserror::Error)]
pub enum AskError {
    /// Every requester place of the channel stayed taken until the deadline.
    #[error("the flight has {MAX_REQUESTERS} requests waiting and none ended in time: try again later")]
    Busy,
    /// The deadline passed before the final answer.
    #[error("the flight did not answer in time")]
    TimedOut,
    /// The flight's supervisor ended before it answered.
    #[error("the flight ended before it answered")]
    FlightEnded,
    /// The channel itself failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// An id no other requester of the flight has: this process's id and a counter.
pub fn request_id() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    u64::from(std::process::id()) << 32 | NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Send `request` (whose id is `id`) on `requests` to the supervisor of `run_id`, and wait until
/// `deadline` for its final reply on `replies`. A swap's `Scheduled` is not final: it goes to
/// `interim`. The ports live as long as the request, so a requester between requests holds no
/// place of the channels' limits.
#[allow(clippy::too_many_arguments)]
pub fn ask<R: Pod + Debug>(
    node: &Node,
    run_id: &str,
    requests: &Channel<R>,
    replies: &Channel<SwapReply>,
    request: R,
    id: u64,
    deadline: Instant,
    mut interim: impl FnMut(&SwapReply),
) -> Result<SwapReply, AskError> {
    let reply_port = place(run_id, deadline, || node.polling_receiver(replies))?;
    let request_port = place(run_id, deadline, || node.sender(requests, Delivery::Lossy))?;
    request_port.send(Header::default(), request)?;
    let mut checked = Instant::now();
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Err(AskError::TimedOut);
        }
        match reply_port.try_receive()? {
            Some((_, reply)) if reply.request_id != id => {}
            Some((_, reply)) if reply.kind() == Ok(ReplyKind::Scheduled) => interim(&reply),
            Some((_, reply)) => return Ok(reply),
            None => {
                if now.duration_since(checked) >= ALIVE_CHECK {
                    checked = now;
                    if !is_running(run_id) {
                        return Err(AskError::FlightEnded);
                    }
                }
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }
}

/// A port of a channel that may be full: retried until `deadline` while it is, or until the
/// flight ends.
fn place<P>(run_id: &str, deadline: Instant, mut make: impl FnMut() -> Result<P, IpcError>) -> Result<P, AskError> {
    loop {
        match make() {
            Ok(port) => return Ok(port),
            Err(error) if error.is_full() => {
                if !is_running(run_id) {
                    return Err(AskError::FlightEnded);
                }
                if Instant::now() >= deadline {
                    return Err(AskError::Busy);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(error) => return Err(error.into()),
        }
    }
}
