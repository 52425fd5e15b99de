//! The network floor (docs/architecture.md §13): a bare ping-pong over a [`Link`] — the session
//! settings and publisher options the bridge uses (express, real-time priority, no batching),
//! messages of the sizes the graph carries across each tick, and nothing else. `kestrel bench
//! --remote` sets the graph's end to end across hosts against its round trip.
//!
//! The pinger (the plant's host) puts `ping` messages paced at a rate, each carrying its sequence
//! number; the ponger (the other host) answers each with a `pong` of the same sequence. A
//! round trip is the pinger's CLOCK_MONOTONIC from its put to the pong's arrival: one clock, so
//! no offset enters it.

use std::time::Duration;

use runtime::clock::{monotonic_ns, periodic_start_ns, sleep_until_ns};
use zenoh::Wait;

use crate::{zenoh_error, Link, LinkError};

const PING_KEY: &str = "kestrel/floor/ping";
const PONG_KEY: &str = "kestrel/floor/pong";

/// The sequence number that tells the ponger the pings are over.
const DONE: u64 = u64::MAX;

/// How long a ping waits for its pong before it is counted lost.
pub const LOST_AFTER: Duration = Duration::from_secs(1);

/// How long the pinger waits for the ponger to answer at all.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(30);

/// What the pinger sends.
#[derive(Debug, Clone, Copy)]
pub struct PingPlan {
    /// Pings per second (each one period after the last was sent, or at once if its pong came
    /// later than that).
    pub rate_hz: f64,
    /// Pings to time.
    pub count: u64,
    /// Bytes of a ping (at least 8: its sequence number).
    pub ping_bytes: usize,
    /// Bytes the ponger answers with.
    pub pong_bytes: usize,
}

/// What the pinger measured.
#[derive(Debug, Clone)]
pub struct PingResult {
    /// Each answered ping's round trip, ns, in order.
    pub round_trips_ns: Vec<u64>,
    /// Pings whose pong did not come within [`LOST_AFTER`].
    pub lost: u64,
}

fn publisher(link: &Link, key: &'static str) -> Result<zenoh::pubsub::Publisher<'static>, LinkError> {
    link.session()
        .declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .priority(zenoh::qos::Priority::RealTime)
        .wait()
        .map_err(zenoh_error(format!("declare a publisher on {key}")))
}

type Subscriber = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

fn subscriber(link: &Link, key: &'static str) -> Result<Subscriber, LinkError> {
    link.session().declare_subscriber(key).wait().map_err(zenoh_error(format!("subscribe to {key}")))
}

/// `bytes` long, starting with `sequence` (little-endian).
fn message(sequence: u64, bytes: usize) -> Vec<u8> {
    let mut message = vec![0u8; bytes.max(8)];
    message[..8].copy_from_slice(&sequence.to_le_bytes());
    message
}

fn sequence_of(sample: &zenoh::sample::Sample) -> Option<u64> {
    let bytes = sample.payload().to_bytes();
    bytes.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()).map(u64::from_le_bytes)
}

/// Wait for the pong of `sequence` until `deadline_ns`; older pongs (of pings already counted
/// lost) are passed over.
fn await_pong(pongs: &Subscriber, sequence: u64, deadline_ns: u64) -> Result<Option<u64>, LinkError> {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return Ok(None);
        }
        match pongs.recv_timeout(Duration::from_nanos(deadline_ns - now)) {
            Ok(Some(sample)) if sequence_of(&sample) == Some(sequence) => return Ok(Some(monotonic_ns())),
            Ok(Some(_)) => continue,
            Ok(None) => return Ok(None),
            Err(_) => return Err(LinkError::Peer("the link closed while the pinger waited for a pong".into())),
        }
    }
}

/// The pinger: wait until the ponger answers (pings every 10 ms, at most [`ANSWER_TIMEOUT`]),
/// then time `plan.count` pings, and tell the ponger it is over.
pub fn ping(link: &Link, plan: &PingPlan) -> Result<PingResult, LinkError> {
    if !(plan.rate_hz.is_finite() && plan.rate_hz > 0.0) {
        return Err(LinkError::BadValue { key: "rate", value: plan.rate_hz.to_string(), allowed: "pings per second, more than 0".into() });
    }
    let pings = publisher(link, PING_KEY)?;
    let pongs = subscriber(link, PONG_KEY)?;
    let put = |sequence: u64| pings.put(message(sequence, plan.ping_bytes)).wait().map_err(zenoh_error(format!("put on {PING_KEY}")));
    // Sequence numbers count down from DONE - 1 while waiting for the ponger, up from 0 for the
    // timed pings: a late answer to a warm-up is never taken for a timed pong.
    let started = monotonic_ns();
    let mut warm_up = DONE - 1;
    loop {
        put(warm_up)?;
        if await_pong(&pongs, warm_up, monotonic_ns() + 10_000_000)?.is_some() {
            break;
        }
        if Duration::from_nanos(monotonic_ns() - started) > ANSWER_TIMEOUT {
            return Err(LinkError::Peer(format!("no pong on {PONG_KEY} within {} s", ANSWER_TIMEOUT.as_secs())));
        }
        warm_up -= 1;
    }
    let period_ns = (1e9 / plan.rate_hz).round() as u64;
    let mut result = PingResult { round_trips_ns: Vec::with_capacity(plan.count as usize), lost: 0 };
    let mut due = periodic_start_ns(monotonic_ns() + period_ns, period_ns);
    for sequence in 0..plan.count {
        sleep_until_ns(due);
        let sent = monotonic_ns();
        put(sequence)?;
        match await_pong(&pongs, sequence, sent + LOST_AFTER.as_nanos() as u64)? {
            Some(received) => result.round_trips_ns.push(received - sent),
            None => result.lost += 1,
        }
        // The next ping one period after this one was due, or at once if its pong came later.
        due = (due + period_ns).max(monotonic_ns());
    }
    put(DONE)?;
    Ok(result)
}

/// The ponger: answer every ping with a pong of `pong_bytes` and the ping's sequence number,
/// until the pinger says it is over or `give_up` passes without a ping. Returns the pongs sent.
pub fn pong(link: &Link, pong_bytes: usize, give_up: Duration) -> Result<u64, LinkError> {
    let pings = subscriber(link, PING_KEY)?;
    let pongs = publisher(link, PONG_KEY)?;
    let mut answered = 0;
    loop {
        let sample = match pings.recv_timeout(give_up) {
            Ok(Some(sample)) => sample,
            Ok(None) => return Err(LinkError::Peer(format!("no ping on {PING_KEY} for {} s", give_up.as_secs()))),
            Err(_) => return Err(LinkError::Peer("the link closed while the ponger waited for a ping".into())),
        };
        match sequence_of(&sample) {
            Some(DONE) => return Ok(answered),
            Some(sequence) => {
                pongs.put(message(sequence, pong_bytes)).wait().map_err(zenoh_error(format!("put on {PONG_KEY}")))?;
                answered += 1;
            }
            None => {}
        }
    }
}
