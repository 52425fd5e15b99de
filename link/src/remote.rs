//! A role on another host (docs/architecture.md §13). On the plant's host the supervisor starts
//! a stand-in for the role as it starts any role process — [`serve`] is that process: it offers
//! the role on its link, waits for the other host to take it, carries the role's channels and
//! prints the remote role's lines (`ready`, `status`, `report`) as its own, and ends as the
//! remote role ends. So the supervisor needs nothing new: the remote role is ready when it is,
//! reports what it reports, and dies — killed, or out of reach — as a process of the supervisor
//! dies. On the other host [`join`] takes the offer, opens a namespace of its own there
//! ([`join_run_id`]: `<run>-j<generation>`, so that two hosts that share a file system, as two
//! network namespaces of one machine do, never share one), runs the role program against it,
//! and relays.
//!
//! Keys (all under the run's id, but for the offer, which the joining side cannot know yet):
//! `kestrel/offer/<role>` (a queryable: the [`Offer`]), `kestrel/<run>/serving/<role>/<gen>` and
//! `kestrel/<run>/joined/<role>/<gen>` (liveliness tokens: each side sees the other go, by its
//! death or the link's lease), `kestrel/<run>/role/<gen>/line|exit` (the role's lines, then how it
//! ended), and the channels' keys ([`crate::channel_key`]).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use runtime::channel::{Delivery, Namespace};
use runtime::clock::{monotonic_ns, ClockOffset, Mode};
use runtime::role::{RoleArgs, RoleLine};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::bridge::{Bridge, BridgeCounts, Routes};
use crate::{zenoh_error, Endpoint, Link, LinkError};

/// How long either side waits for the other by default (`--join-timeout`).
pub const JOIN_TIMEOUT: Duration = Duration::from_secs(30);

/// What the plant's host offers the joining host: everything the role's protocol flags say,
/// and the setup the role builds itself from, as text (the paths are the plant host's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Offer {
    /// The run.
    pub run_id: String,
    /// The role offered (`controller`).
    pub role: String,
    /// The role process's protocol flags, as the supervisor gave them to the stand-in.
    pub args: Vec<String>,
    /// The text of the setup file (`--config`).
    pub setup: String,
    /// The plant's host name.
    pub host: String,
    /// The Kestrel version that offers it: both hosts must run the same build.
    pub version: String,
}

/// How a remote role ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Ending {
    /// It exited with this status.
    Exited(i32),
    /// A signal ended it.
    Signalled(i32),
    /// The other side went away (its process died, or the link's lease ran out).
    Lost(String),
}

const UNKNOWN: u8 = 0;
const PRESENT: u8 = 1;
const GONE: u8 = 2;

fn offer_key(role: &str) -> String {
    format!("kestrel/offer/{role}")
}

fn token_key(run_id: &str, side: &str, role: &str, generation: u64) -> String {
    format!("kestrel/{run_id}/{side}/{role}/{generation}")
}

fn clock_key(run_id: &str) -> String {
    format!("kestrel/{run_id}/clock")
}

/// Exchanges the joining side makes to estimate its clock's offset; the one with the shortest
/// round trip gives the estimate.
pub const CLOCK_EXCHANGES: u32 = 64;

/// This host's clock against the other's, which answers on `key` with its CLOCK_MONOTONIC
/// (8 bytes, little-endian): [`CLOCK_EXCHANGES`] NTP-like exchanges, the tightest kept.
fn measure_clock(session: &zenoh::Session, key: &str) -> Result<ClockOffset, LinkError> {
    let mut best: Option<ClockOffset> = None;
    for _ in 0..CLOCK_EXCHANGES {
        let sent = monotonic_ns();
        let replies = session.get(key).timeout(Duration::from_millis(500)).wait().map_err(zenoh_error(format!("ask {key}")))?;
        let answer = replies.recv().ok().and_then(|reply| reply.result().ok().map(|sample| sample.payload().to_bytes().into_owned()));
        let received = monotonic_ns();
        let Some(Ok(bytes)) = answer.map(<[u8; 8]>::try_from) else { continue };
        let exchange = ClockOffset::from_exchange(sent, u64::from_le_bytes(bytes), received);
        if best.is_none_or(|b| exchange.bound_ns < b.bound_ns) {
            best = Some(exchange);
        }
    }
    let mut best =
        best.ok_or_else(|| LinkError::Peer(format!("the flight's host answered none of {CLOCK_EXCHANGES} clock exchanges on {key}")))?;
    best.exchanges = CLOCK_EXCHANGES;
    Ok(best)
}

fn role_key(run_id: &str, generation: u64, what: &str) -> String {
    format!("kestrel/{run_id}/role/{generation}/{what}")
}

/// Watch a liveliness token of the other side: the state goes to PRESENT when it appears and
/// GONE when it goes.
fn watch(link: &Link, key: &str) -> Result<(Arc<AtomicU8>, zenoh::pubsub::Subscriber<()>), LinkError> {
    let state = Arc::new(AtomicU8::new(UNKNOWN));
    let seen = state.clone();
    let subscriber = link
        .session()
        .liveliness()
        .declare_subscriber(key.to_string())
        .history(true)
        .callback(move |sample| {
            let next = match sample.kind() {
                zenoh::sample::SampleKind::Put => PRESENT,
                zenoh::sample::SampleKind::Delete => GONE,
            };
            seen.store(next, Ordering::SeqCst);
        })
        .wait()
        .map_err(zenoh_error(format!("watch {key}")))?;
    Ok((state, subscriber))
}

/// What the plant's host runs in a remote role's place.
#[derive(Debug, Clone)]
pub struct ServePlan {
    /// Where to listen.
    pub endpoint: Endpoint,
    /// The role (`controller`).
    pub role: &'static str,
    /// How long to wait for `kestrel join`.
    pub join_timeout: Duration,
    /// The protocol flags the supervisor gave this process.
    pub args: RoleArgs,
}

/// The plant's host's side of a remote role: listen, offer the role, wait for the joining host
/// (at most `join_timeout`), then carry `routes` and print the remote role's lines on stdout
/// until it ends. Returns how it ended and what the bridge carried.
pub fn serve(plan: &ServePlan, routes: Routes) -> Result<(Ending, BridgeCounts), LinkError> {
    let args = &plan.args;
    let setup = std::fs::read_to_string(&args.config)
        .map_err(|source| LinkError::Io { context: format!("read the role's setup {}", args.config.display()), source })?;
    let offer = Offer {
        run_id: args.run_id.clone(),
        role: plan.role.to_string(),
        args: args.to_args(),
        setup,
        host: runtime::placement::host_name(),
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let offer_text = serde_json::to_string(&offer).expect("an offer serialises");
    // The role's placement on this host, before any thread starts, so that the bridge's and
    // Zenoh's threads inherit it: in a realtime flight they carry the pipeline's messages.
    let granted = runtime::placement::apply(&args.placement);
    if !granted.is_complete() {
        // A stderr whose reader has gone loses the line, not the link.
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "kestrel link: the stand-in's placement was not all granted: {}", granted.refused.join("; "));
    }
    let namespace = Namespace::new(&args.run_id)?;
    let link = Link::listen(plan.endpoint)?;
    let session = link.session();
    let generation = args.generation;
    let _serving = session
        .liveliness()
        .declare_token(token_key(&args.run_id, "serving", plan.role, generation))
        .wait()
        .map_err(zenoh_error("declare the serving token"))?;
    let (joined, _watch) = watch(&link, &token_key(&args.run_id, "joined", plan.role, generation))?;
    let lines = session
        .declare_subscriber(role_key(&args.run_id, generation, "*"))
        .with(zenoh::handlers::FifoChannel::new(256))
        .wait()
        .map_err(zenoh_error("subscribe to the remote role's lines"))?;
    // This host's clock, for the joining side's offset estimate: read as late as possible,
    // in the reply's callback.
    let key = clock_key(&args.run_id);
    let _clock = session
        .declare_queryable(key.clone())
        .callback(|query| {
            let _ = query.reply(query.key_expr().clone(), monotonic_ns().to_le_bytes().to_vec()).wait();
        })
        .wait()
        .map_err(zenoh_error(format!("answer {key}")))?;
    let key = offer_key(plan.role);
    let queryable = session
        .declare_queryable(key.clone())
        .callback(move |query| {
            let _ = query.reply(query.key_expr().clone(), offer_text.as_str()).wait();
        })
        .wait()
        .map_err(zenoh_error(format!("offer {key}")))?;

    let deadline = Instant::now() + plan.join_timeout;
    while joined.load(Ordering::SeqCst) != PRESENT {
        if Instant::now() >= deadline {
            return Err(LinkError::Peer(format!(
                "no `kestrel join --role {role}` reached --listen {endpoint} within --join-timeout {seconds} s (allowed: a host that runs `kestrel join --connect {endpoint} --role {role}` within that time; a longer --join-timeout)",
                role = plan.role,
                endpoint = plan.endpoint,
                seconds = plan.join_timeout.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // One joiner per offer.
    drop(queryable);
    let bridge =
        Bridge::start(&link, &namespace, &args.run_id, routes, Delivery::of(args.mode), &format!("link-{}-{generation}", plan.role), None)?;

    let ending = loop {
        match lines.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(sample)) => {
                let what = sample.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                let text = sample.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default();
                if what == "exit" {
                    break serde_json::from_str(&text).unwrap_or_else(|_| Ending::Lost(format!("an unreadable ending: {text}")));
                }
                // The remote role's protocol line, as if this process had printed it.
                use std::io::Write;
                let mut out = std::io::stdout().lock();
                let _ = writeln!(out, "{text}");
                let _ = out.flush();
            }
            Ok(None) => {
                if joined.load(Ordering::SeqCst) == GONE {
                    break Ending::Lost(format!(
                        "the remote {} (generation {generation}) went away: its host's `kestrel join` ended or the link to it ({}) is cut",
                        plan.role, plan.endpoint
                    ));
                }
            }
            Err(_) => break Ending::Lost("the link's session closed".into()),
        }
    };
    let counts = bridge.stop()?;
    link.close();
    Ok((ending, counts))
}

/// What the joining host runs.
#[derive(Debug, Clone)]
pub struct JoinPlan {
    /// Where the plant's host listens.
    pub endpoint: Endpoint,
    /// The role to take (`controller`).
    pub role: &'static str,
    /// The program that runs it, before its protocol flags (`kestrel role controller`, or a
    /// program of one's own).
    pub program: Vec<String>,
    /// This host's placement for the role (`--placement` of `kestrel join`).
    pub placement: runtime::placement::RolePlacement,
    /// How long to wait for the offer.
    pub join_timeout: Duration,
}

/// The other host's side: take the offer of `plan.role` (waiting at most `join_timeout`), let
/// `check` refuse it (a law that is not the flight's), open the run's namespace here, carry
/// `routes` and run the role program against it, relaying its lines; return how it ended.
///
/// `interrupted` (set by the caller's SIGINT and SIGTERM handlers) ends the wait, or kills the
/// role: the flight's host then sees it go as a death.
pub fn join(
    plan: &JoinPlan,
    routes: Routes,
    check: impl Fn(&Offer) -> Result<(), LinkError>,
    on_offer: impl Fn(&Offer),
    interrupted: &AtomicBool,
) -> Result<(Ending, BridgeCounts), LinkError> {
    let link = Link::connect(plan.endpoint)?;
    let session = link.session();
    let key = offer_key(plan.role);
    let deadline = Instant::now() + plan.join_timeout;
    let offer = wait_for_offer(session, &key, plan, deadline, interrupted)?;
    check(&offer)?;
    let (mut args, _) =
        RoleArgs::parse(offer.args.clone()).map_err(|e| LinkError::Peer(format!("the flight's offer of the {}: {e}", plan.role)))?;
    on_offer(&offer);

    // The role's namespace on this host is the join's own (`<run>-j<generation>`), not the
    // flight's: two hosts that share a file system (two network namespaces of one machine, as
    // in the README's example) would otherwise share the flight's base directory, lock and
    // iceoryx2 root, and the flight break. The link's keys keep the flight's run id.
    let flight = args.run_id.clone();
    let local = join_run_id(&flight, args.generation);
    let lock = take_join_run(&local, &flight, plan, deadline, interrupted)?;
    let namespace = Namespace::new(&local)?;
    // Inside the namespace's root, so that `kestrel clean` removes it with the rest of a join
    // that died.
    let workdir: PathBuf = Namespace::root(&local).join("join");
    std::fs::create_dir_all(&workdir).map_err(|source| LinkError::Io { context: format!("make {}", workdir.display()), source })?;
    let setup = workdir.join(format!("{}-{}.toml", plan.role, args.generation));
    std::fs::write(&setup, &offer.setup).map_err(|source| LinkError::Io { context: format!("write {}", setup.display()), source })?;
    args.config = setup;
    args.run_dir = workdir.clone();
    args.placement = plan.placement;

    let generation = args.generation;
    let _joined = session
        .liveliness()
        .declare_token(token_key(&flight, "joined", plan.role, generation))
        .wait()
        .map_err(zenoh_error("declare the joined token"))?;
    let (serving, _watch) = watch(&link, &token_key(&flight, "serving", plan.role, generation))?;
    let publisher = |what: &str| {
        let key = role_key(&flight, generation, what);
        session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .priority(zenoh::qos::Priority::RealTime)
            .express(true)
            .wait()
            .map_err(zenoh_error(format!("declare a publisher on {key}")))
    };
    let (line_out, exit_out) = (publisher("line")?, publisher("exit")?);
    // The stamps the role writes go out on the flight's host's clock, so that the deadline
    // ledger's hops into and out of it are the link's; its ready line says by how much, give or
    // take what.
    let clock = measure_clock(session, &clock_key(&flight))?;
    let bridge = Bridge::start(
        &link,
        &namespace,
        &flight,
        routes,
        Delivery::of(args.mode),
        &format!("link-{}-{generation}", plan.role),
        Some(clock),
    )?;
    args.run_id = local;

    let mut command = std::process::Command::new(&plan.program[0]);
    command.args(&plan.program[1..]).args(args.to_args());
    let mut child = runtime::supervise::ChildProcess::spawn(&mut command)
        .map_err(|source| LinkError::Io { context: format!("start {}", plan.program.join(" ")), source })?;
    let relay = |lines: &mut Vec<runtime::supervise::ChildLine>| {
        for line in lines.drain(..) {
            let text = match line {
                runtime::supervise::ChildLine::Role(RoleLine::Ready(mut granted)) => {
                    granted.clock = Some(clock);
                    RoleLine::Ready(granted).to_string()
                }
                runtime::supervise::ChildLine::Role(other) => other.to_string(),
                runtime::supervise::ChildLine::Garbage(s) => s,
            };
            let _ = line_out.put(text).wait();
        }
    };
    let ending = relay_until_ended(&mut child, relay, plan, &offer, &serving, interrupted);
    // The role's last commands go out before its ending.
    let counts = bridge.stop()?;
    let _ = exit_out.put(serde_json::to_string(&ending).expect("an ending serialises")).wait();
    drop((line_out, exit_out));
    link.close();
    drop(lock);
    let _ = std::fs::remove_dir_all(&workdir);
    Ok((ending, counts))
}

/// Relay the role's lines until it ends, this host is interrupted or the flight's host goes away
/// (the role is killed in the last two cases); how it ended.
fn relay_until_ended(
    child: &mut runtime::supervise::ChildProcess,
    relay: impl Fn(&mut Vec<runtime::supervise::ChildLine>),
    plan: &JoinPlan,
    offer: &Offer,
    serving: &AtomicU8,
    interrupted: &AtomicBool,
) -> Ending {
    let mut lines = Vec::new();
    loop {
        // Its lines as they come (whether its stdout has closed is told by its reaping).
        let _ = child.read_lines(&mut lines);
        relay(&mut lines);
        if let Ok(Some(status)) = child.try_reap() {
            // What it printed before it ended, up to the end of its stdout (a descendant that
            // keeps it open gets a second at most).
            for _ in 0..1000 {
                let closed = child.read_lines(&mut lines).unwrap_or(true);
                relay(&mut lines);
                if closed {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            use std::os::unix::process::ExitStatusExt;
            break match (status.code(), status.signal()) {
                (Some(code), _) => Ending::Exited(code),
                (None, Some(signal)) => Ending::Signalled(signal),
                _ => Ending::Exited(1),
            };
        }
        if interrupted.load(Ordering::SeqCst) {
            child.kill_and_reap();
            break Ending::Lost(format!("interrupted on this host (SIGINT or SIGTERM): the {} was killed", plan.role));
        }
        if serving.load(Ordering::SeqCst) == GONE {
            child.kill_and_reap();
            break Ending::Lost(format!(
                "the flight's host ({}) went away: its supervisor ended or the link ({}) is cut",
                offer.host, plan.endpoint
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Ask the flight for its offer of `plan.role` under `key` until one comes (and is of this
/// build), `deadline` passes or the caller is interrupted.
fn wait_for_offer(
    session: &zenoh::Session,
    key: &str,
    plan: &JoinPlan,
    deadline: Instant,
    interrupted: &AtomicBool,
) -> Result<Offer, LinkError> {
    let offer = loop {
        let replies = session.get(key).timeout(Duration::from_millis(500)).wait().map_err(zenoh_error(format!("ask for {key}")))?;
        let mut found = None;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let text = sample.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default();
                found = serde_json::from_str::<Offer>(&text).ok();
                if found.is_some() {
                    break;
                }
            }
        }
        if let Some(offer) = found {
            break offer;
        }
        if interrupted.load(Ordering::SeqCst) {
            return Err(LinkError::Peer("interrupted (SIGINT or SIGTERM) while waiting for the flight's offer".into()));
        }
        if Instant::now() >= deadline {
            return Err(LinkError::Peer(format!(
                "no flight offered the {role} at --connect {endpoint} within --join-timeout {seconds} s (allowed: an address where `kestrel fly --listen {endpoint} --remote {role}` is waiting, reachable from here; a longer --join-timeout)",
                role = plan.role,
                endpoint = plan.endpoint,
                seconds = plan.join_timeout.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    if offer.version != env!("CARGO_PKG_VERSION") {
        return Err(LinkError::Peer(format!(
            "the flight's host runs Kestrel {} and this one {}: both hosts must run the same build",
            offer.version,
            env!("CARGO_PKG_VERSION")
        )));
    }
    Ok(offer)
}

/// Take this host's part of the run (`local`, of run `flight`) under its own lock, so that
/// `kestrel clean` here leaves it alone while it lives and removes it if this process dies. A
/// `kestrel join` of the same run that is still ending here (the one before a partition, still
/// waiting out the lease) holds it: wait for that one, within `deadline`. A lock nobody holds,
/// seen twice 50 ms apart (not a join that just ended), is a dead one's.
fn take_join_run(
    local: &str,
    flight: &str,
    plan: &JoinPlan,
    deadline: Instant,
    interrupted: &AtomicBool,
) -> Result<runtime::runs::RunLock, LinkError> {
    let mut unheld = 0;
    loop {
        match Namespace::take_run(local) {
            Ok(lock) => return Ok(lock),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && !runtime::runs::is_running(local) && unheld < 2 => {
                unheld += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && !runtime::runs::is_running(local) => {
                return Err(LinkError::Peer(format!(
                    "run {local} (this host's part of run {flight}) left its lock here when a process of it died: `kestrel clean` removes what it left"
                )))
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && Instant::now() < deadline && !interrupted.load(Ordering::SeqCst) => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(source) if source.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(LinkError::Peer(format!(
                    "another process of run {local} (this host's part of run {flight}) still runs here (an earlier `kestrel join` of it?) and did not end within --join-timeout {} s",
                    plan.join_timeout.as_secs()
                )))
            }
            Err(source) => return Err(LinkError::Io { context: format!("take the run {local} on this host"), source }),
        }
    }
}

/// The run id of a joining host's part of run `flight`, generation `generation`: a namespace of
/// its own there (`runtime::runs` leaves room for it in every socket path).
pub fn join_run_id(flight: &str, generation: u64) -> String {
    format!("{flight}-j{generation}")
}

/// Whether `mode` delivers with back-pressure across the link too.
pub fn blocking(mode: Mode) -> bool {
    Delivery::of(mode) == Delivery::Blocking
}
