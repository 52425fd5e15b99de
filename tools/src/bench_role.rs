//! `kestrel bench-role`: the bare processes of `kestrel bench`'s two floors (ARCHITECTURE 4),
//! started by the bench with the placement and waiting strategy of the graph they are compared
//! with.
//!
//! - `timer`: a bare periodic `clock_nanosleep` loop (TIMER_ABSTIME, timer slack 1 ns), recording
//!   each wake-up's lateness: what cyclictest measures, and the plant's clock with nothing else.
//! - `transport-plant`, `transport-observer`, `transport-controller`: a bare three-hop ping-pong
//!   over iceoryx2 with the graph's messages (`sensors` → `estimate` → `command`, the same
//!   payload types and sizes), the same channels (`runtime::ipc`, KestrelService, each
//!   publish-subscribe service paired with an event service) and the same waiting helper
//!   (`Receiver::wait_for_input`), in a namespace of its own. The plant-like end wakes at the
//!   rate, publishes, and waits for the reply until the budget (0.8 P), like the plant; the
//!   middle two forward at once. Nothing is computed.
//!
//! Each process prints `ready <granted JSON>` once its ports exist and its placement is applied
//! (read back, `runtime::placement::apply`), then writes its histograms to `--out` (HdrHistogram
//! interval log, ns, one tagged interval per distribution) and prints one JSON line with its
//! counts. Recording never allocates: the histograms are sized before the loop.

use std::fmt::Debug;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use iceoryx2::prelude::ZeroCopySend;
use runtime::clock::{monotonic_ns, sleep_until_ns};
use runtime::ipc::{Namespace, Receiver, Sender, WaitLimit, WaitStrategy};
use runtime::messages::{CommandMessage, Estimate, Header, Sensors};
use runtime::placement::{self, RolePlacement};
use serde_json::json;

#[derive(Args, Debug, Clone)]
pub struct BenchRoleArgs {
    /// timer, transport-plant, transport-observer or transport-controller.
    pub kind: String,
    /// This process's placement, as `RolePlacement::to_arg` writes it.
    #[arg(long)]
    pub placement: String,
    /// Ticks per second of the periodic ends.
    #[arg(long)]
    pub rate: u32,
    /// Ticks of the periodic ends.
    #[arg(long)]
    pub ticks: u64,
    /// The transport floor's namespace (its run id).
    #[arg(long, default_value = "")]
    pub run_id: String,
    /// event or busy.
    #[arg(long, default_value = "event")]
    pub wait: String,
    /// Where the histograms go (HdrHistogram interval log).
    #[arg(long)]
    pub out: PathBuf,
}

/// A lateness or latency histogram: 1 ns .. 100 s at 3 significant digits, as the monitor's
/// (ARCHITECTURE 4), allocated once.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds")
}

/// Record `later - earlier`, clamped into the histogram's bounds rather than lost.
fn record(histogram: &mut Histogram<u64>, later_ns: u64, earlier_ns: u64) {
    histogram.saturating_record(later_ns.saturating_sub(earlier_ns).clamp(1, 100_000_000_000));
}

/// Write `histograms` as one HdrHistogram interval log (one interval of `length` per
/// distribution, tagged with its name, values in ns), readable by HdrHistogram's own tools.
pub fn write_log(path: &Path, comment: &str, histograms: &[(&str, &Histogram<u64>)], length: Duration) -> anyhow::Result<()> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?);
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut writer = IntervalLogWriterBuilder::new()
            .add_comment(comment)
            .with_max_value_divisor(1.0)
            .begin_log_with(&mut file, &mut serializer)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e:?}", path.display()))?;
        for (name, histogram) in histograms {
            let tag = Tag::new(name).ok_or_else(|| anyhow::anyhow!("{name:?} is not a histogram log tag"))?;
            writer
                .write_histogram(*histogram, Duration::ZERO, length, Some(tag))
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e:?}", path.display()))?;
        }
    }
    file.flush().with_context(|| format!("cannot write {}", path.display()))
}

/// Apply the placement on the loop's thread and confirm readiness with what was granted.
fn ready(placement: &RolePlacement) -> placement::Granted {
    let granted = placement::apply(placement);
    println!("ready {}", serde_json::to_string(&granted).expect("granted serialises"));
    let _ = std::io::stdout().flush();
    granted
}

fn period_ns(rate: u32) -> u64 {
    (1e9 / f64::from(rate)).round() as u64
}

/// Rounds of the transport floor's warm-up, as the plant's (every port connected, every path
/// touched once before the clock starts).
const WARMUP_ROUNDS: u64 = 10;
/// A peer silent this long is an error, as the plant's lockstep watchdog.
const WATCHDOG: Duration = Duration::from_secs(5);

pub fn run(args: BenchRoleArgs) -> anyhow::Result<()> {
    runtime::roles::prepare_role_process();
    let placement = RolePlacement::from_arg(&args.placement)?;
    let wait = WaitStrategy::parse(&args.wait)
        .ok_or_else(|| anyhow::anyhow!("--wait {:?} is not allowed: expected {}", args.wait, WaitStrategy::ALLOWED))?;
    if args.rate == 0 {
        bail!("--rate 0 is not allowed: expected ticks per second > 0");
    }
    let result = match args.kind.as_str() {
        "timer" => timer(&placement, args.rate, args.ticks, &args.out)?,
        "transport-plant" => transport_plant(&placement, wait, args.rate, args.ticks, &args.run_id, &args.out)?,
        "transport-observer" => {
            forward::<Sensors, Estimate>(&placement, wait, &args.run_id, ("sensors", "estimate"), "hop_plant_to_observer", &args.out)?
        }
        "transport-controller" => forward::<Estimate, CommandMessage>(
            &placement,
            wait,
            &args.run_id,
            ("estimate", "command"),
            "hop_observer_to_controller",
            &args.out,
        )?,
        other => bail!("bench-role {other:?}: expected timer, transport-plant, transport-observer or transport-controller"),
    };
    println!("{result}");
    std::io::stdout().flush()?;
    Ok(())
}

/// The timer floor: wake at start + k P for `ticks` ticks, record each lateness.
fn timer(placement: &RolePlacement, rate: u32, ticks: u64, out: &Path) -> anyhow::Result<serde_json::Value> {
    let mut lateness = histogram();
    let granted = ready(placement);
    let period = period_ns(rate);
    let started = std::time::Instant::now();
    let start_ns = monotonic_ns() + 2 * period;
    for k in 0..ticks {
        let scheduled_ns = start_ns + k * period;
        sleep_until_ns(scheduled_ns);
        record(&mut lateness, monotonic_ns(), scheduled_ns);
    }
    write_log(out, "Kestrel timer floor: bare clock_nanosleep wake-up lateness, ns", &[("timer_floor", &lateness)], started.elapsed())?;
    Ok(json!({"granted": granted, "ticks": ticks, "recorded": lateness.len()}))
}

/// The plant-like end of the transport floor.
fn transport_plant(
    placement: &RolePlacement,
    wait: WaitStrategy,
    rate: u32,
    ticks: u64,
    run_id: &str,
    out: &Path,
) -> anyhow::Result<serde_json::Value> {
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node("transport-plant")?;
    let sensors = Sender::<Sensors>::new(&node, run_id, "sensors", false)?;
    let commands = Receiver::<CommandMessage>::new(&node, run_id, "command")?;
    let (mut end_to_end, mut hop_in, mut wake) = (histogram(), histogram(), histogram());
    let granted = ready(placement);
    for round in 0..WARMUP_ROUNDS {
        sensors.send(Header { tick: round, flags: Header::WARMUP, ..Header::default() }, Sensors::default())?;
        let started = monotonic_ns();
        'reply: loop {
            while let Some((header, _)) = commands.try_receive()? {
                if header.is_warmup() && header.tick == round {
                    break 'reply;
                }
            }
            if monotonic_ns() - started >= WATCHDOG.as_nanos() as u64 {
                bail!("transport floor warm-up: no reply to round {round} within {} s", WATCHDOG.as_secs());
            }
            commands.wait_for_input(wait, WaitLimit::For(WATCHDOG))?;
        }
    }
    let period = period_ns(rate);
    let budget = runtime::clock::budget_ns(period);
    let started = std::time::Instant::now();
    let start_ns = monotonic_ns() + 2 * period;
    let mut misses = 0u64;
    let mut stale = 0u64;
    for k in 0..ticks {
        let scheduled_ns = start_ns + k * period;
        sleep_until_ns(scheduled_ns);
        let wake_ns = monotonic_ns();
        record(&mut wake, wake_ns, scheduled_ns);
        let header = Header { tick: k, scheduled_ns, wake_ns, ..Header::default() };
        let publish_ns = sensors.send_stamped(header, Sensors::default())?;
        let deadline_ns = scheduled_ns + budget;
        let reply = 'reply: loop {
            while let Some((header, _)) = commands.try_receive()? {
                if header.tick == k && !header.is_warmup() {
                    break 'reply Some(header);
                }
                stale += 1;
            }
            if monotonic_ns() >= deadline_ns {
                break None;
            }
            commands.wait_for_input(wait, WaitLimit::UntilNs(deadline_ns))?;
        };
        match reply {
            Some(reply) => {
                let receive_ns = monotonic_ns();
                record(&mut end_to_end, receive_ns, publish_ns);
                record(&mut hop_in, receive_ns, reply.publish_ns);
            }
            None => misses += 1,
        }
    }
    sensors.send(Header { tick: ticks, flags: Header::STOP, ..Header::default() }, Sensors::default())?;
    write_log(
        out,
        "Kestrel transport floor (plant end): ns",
        &[("transport_end_to_end", &end_to_end), ("transport_hop_controller_to_plant", &hop_in), ("transport_plant_wake_lateness", &wake)],
        started.elapsed(),
    )?;
    Ok(json!({"granted": granted, "ticks": ticks, "recorded": end_to_end.len(), "misses": misses, "stale_replies": stale}))
}

/// A middle hop of the transport floor: receive `channels.0`, publish `channels.1` at once with
/// the same tick, record the inbound hop; forward warm-ups and the STOP.
fn forward<I, O>(
    placement: &RolePlacement,
    wait: WaitStrategy,
    run_id: &str,
    channels: (&str, &str),
    hop: &str,
    out: &Path,
) -> anyhow::Result<serde_json::Value>
where
    I: Debug + ZeroCopySend + Copy + 'static,
    O: Debug + ZeroCopySend + Copy + Default + 'static,
{
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node(&format!("transport-{}", channels.1))?;
    let input = Receiver::<I>::new(&node, run_id, channels.0)?;
    let output = Sender::<O>::new(&node, run_id, channels.1, false)?;
    let mut hop_in = histogram();
    let granted = ready(placement);
    let started = std::time::Instant::now();
    loop {
        while let Some((header, _)) = input.try_receive()? {
            if header.is_stop() {
                output.send(header, O::default())?;
                let tag = format!("transport_{hop}");
                write_log(out, "Kestrel transport floor (middle hop): ns", &[(&tag, &hop_in)], started.elapsed())?;
                return Ok(json!({"granted": granted, "recorded": hop_in.len()}));
            }
            if header.is_warmup() {
                output.send(header, O::default())?;
                continue;
            }
            let receive_ns = monotonic_ns();
            record(&mut hop_in, receive_ns, header.publish_ns);
            output.send(Header { receive_ns, ..header }, O::default())?;
        }
        input.wait_for_input(wait, WaitLimit::Forever)?;
    }
}
