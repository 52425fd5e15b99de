//! `kestrel bench-role`: the bare processes of `kestrel bench`'s two floors (docs/architecture.md §5),
//! started by the bench with the placement and waiting strategy of the graph they are compared
//! with.
//!
//! - `timer`: a bare periodic `clock_nanosleep` loop (TIMER_ABSTIME, timer slack 1 ns;
//!   `runtime::clock`), recording each wake-up's lateness: what cyclictest measures, and the
//!   plant's clock with nothing else.
//! - `transport-plant`, `transport-observer`, `transport-controller`: a bare three-hop ping-pong
//!   over iceoryx2 with the graph's messages and channels (`graph::channels::{SENSORS,
//!   ESTIMATE, COMMAND}`: the same names, payload types, sizes and port counts, each a
//!   publish-subscribe service with its doorbell and event service, `runtime::channel`) and the same
//!   waiting helper (`Receiver::wait_for_input`), in a namespace of its own. The plant-like end
//!   wakes at the rate, publishes, and waits for the reply until the budget (0.8 P), like the
//!   plant; the middle two forward at once. Nothing is computed. With `--lockstep` the
//!   plant-like end has no clock: it publishes each tick as soon as the last reply came, the
//!   floor of `kestrel bench --lockstep`.
//!
//! Each process prints `ready <granted JSON>` (`runtime::role::say_ready`) once its ports exist
//! and its placement is applied (read back, `runtime::placement::apply`), then writes its
//! histograms to `--out` (HdrHistogram interval log, ns, one tagged interval per distribution,
//! `runtime::ledger::write_log`) and prints `report <JSON>` (`runtime::role::say_report`) with
//! its counts: a [`TimerReport`], a [`TransportPlantReport`] or a [`HopReport`]. Recording
//! never allocates: the histograms are sized before the loop.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::bail;
use clap::{Args, ValueEnum};
use controller::wire::{CommandMessage, Estimate, Sensors};
use graph::channels::{COMMAND, ESTIMATE, SENSORS};
use runtime::channel::{Delivery, IpcError, Namespace, WaitLimit, WaitStrategy};
use runtime::clock::{monotonic_ns, periodic_start_ns, sleep_until_ns};
use runtime::ledger::histogram;
use runtime::pipeline::{budget_ns, WARMUP_ROUNDS, WARMUP_WATCHDOG};
use runtime::placement::RolePlacement;
use runtime::role::{prepare_role_process, say_report};

pub use super::process::HopReport;
use super::process::{period_ns, ready, record, write_log};
use runtime::wire::{Flag, Header};
use serde::{Deserialize, Serialize};

/// `kestrel bench-role KIND --placement ... --rate ... --ticks ... --out ...`.
#[derive(Args, Debug, Clone)]
pub struct BenchRoleArgs {
    /// Which bare process to run.
    #[arg(value_enum)]
    pub kind: FloorProcess,
    /// This process's placement, as `RolePlacement::to_arg` writes it.
    #[arg(long, value_parser = RolePlacement::from_arg)]
    pub placement: RolePlacement,
    /// Ticks per second of the periodic ends.
    #[arg(long)]
    pub rate: u32,
    /// Ticks of the periodic ends.
    #[arg(long)]
    pub ticks: u64,
    /// The transport floor's namespace (its run id).
    #[arg(long, default_value = "")]
    pub run_id: String,
    /// How the transport floor's ends wait for their input.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Event)]
    pub wait: WaitStrategy,
    /// The transport floor's plant-like end in lockstep: each tick published as soon as the
    /// last reply came, no clock and no budget (`kestrel bench --lockstep`'s floor).
    #[arg(long)]
    pub lockstep: bool,
    /// Where the histograms go (HdrHistogram interval log).
    #[arg(long)]
    pub out: PathBuf,
    /// The machine floor's inherited descriptors (`bench::machine`): its page, three eventfds,
    /// three writer and three reader sockets.
    #[arg(long, value_delimiter = ',')]
    pub fds: Vec<std::os::fd::RawFd>,
}

/// A bare process of the floors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FloorProcess {
    /// The timer floor: a bare periodic `clock_nanosleep` loop.
    Timer,
    /// The transport floor's plant-like end: wakes at the rate, publishes `sensors`, waits for
    /// `command` until the budget.
    TransportPlant,
    /// The transport floor's first middle hop: `sensors` in, `estimate` out at once.
    TransportObserver,
    /// The transport floor's second middle hop: `estimate` in, `command` out at once.
    TransportController,
    /// The machine floor's plant-like end (`bench::machine`).
    MachinePlant,
    /// The machine floor's first middle hop.
    MachineObserver,
    /// The machine floor's second middle hop.
    MachineController,
}

impl FloorProcess {
    /// The name on the command line (`timer`, `transport-plant`, ...), as clap spells it.
    pub fn name(self) -> String {
        self.to_possible_value().expect("no floor process is skipped").get_name().to_string()
    }
}

/// The timer floor's `report` line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimerReport {
    /// Ticks slept.
    pub ticks: u64,
    /// Wake-ups recorded.
    pub recorded: u64,
}

/// The `report` line of the transport floor's plant-like end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransportPlantReport {
    /// Ticks published.
    pub ticks: u64,
    /// Round trips recorded (replies on time).
    pub recorded: u64,
    /// Ticks whose reply did not come by the budget.
    pub misses: u64,
    /// Replies of another tick (a late one of an earlier tick), skipped.
    pub stale_replies: u64,
    /// Wall time from the first tick's publish to the last reply, s.
    #[serde(default)]
    pub flown_s: f64,
}

/// A machine floor process's own arguments, out of the bench-role's.
fn machine_args(args: &BenchRoleArgs) -> super::machine::MachineArgs {
    super::machine::MachineArgs {
        placement: args.placement,
        rate: args.rate,
        ticks: args.ticks,
        out: args.out.clone(),
        fds: args.fds.clone(),
    }
}

/// Run one bare process and print its report.
pub fn run(args: BenchRoleArgs) -> anyhow::Result<()> {
    prepare_role_process();
    if args.rate == 0 {
        bail!("--rate 0 is not allowed: expected ticks per second > 0");
    }
    match args.kind {
        FloorProcess::Timer => say_report(&timer(&args)?),
        FloorProcess::TransportPlant => say_report(&transport_plant(&args)?),
        FloorProcess::TransportObserver => {
            let node = Namespace::new(&args.run_id)?.node("transport-estimate")?;
            let input = node.receiver(&SENSORS)?;
            let output = node.sender(&ESTIMATE, Delivery::Lossy)?;
            let ends = HopEnds {
                receive: || Ok(input.try_receive()?.map(|(header, _)| header)),
                wait: || input.wait_for_input(args.wait, WaitLimit::Forever),
                send: |header| output.send(header, Estimate::default()),
            };
            say_report(&forward(&args, "hop_plant_to_observer", ends)?)
        }
        FloorProcess::TransportController => {
            let node = Namespace::new(&args.run_id)?.node("transport-command")?;
            let input = node.receiver(&ESTIMATE)?;
            let output = node.sender(&COMMAND, Delivery::Lossy)?;
            let ends = HopEnds {
                receive: || Ok(input.try_receive()?.map(|(header, _)| header)),
                wait: || input.wait_for_input(args.wait, WaitLimit::Forever),
                send: |header| output.send(header, CommandMessage::default()),
            };
            say_report(&forward(&args, "hop_observer_to_controller", ends)?)
        }
        FloorProcess::MachinePlant => say_report(&super::machine::plant(&machine_args(&args))?),
        FloorProcess::MachineObserver => say_report(&super::machine::forward(&machine_args(&args), 0)?),
        FloorProcess::MachineController => say_report(&super::machine::forward(&machine_args(&args), 1)?),
    }
    Ok(())
}

/// The timer floor: wake at start + k P for `ticks` ticks, record each lateness.
fn timer(args: &BenchRoleArgs) -> anyhow::Result<TimerReport> {
    let mut lateness = histogram();
    ready(&args.placement);
    let period = period_ns(args.rate);
    let started = Instant::now();
    let start_ns = periodic_start_ns(monotonic_ns() + 2 * period, period);
    for k in 0..args.ticks {
        let scheduled_ns = start_ns + k * period;
        sleep_until_ns(scheduled_ns);
        record(&mut lateness, monotonic_ns(), scheduled_ns);
    }
    write_log(
        &args.out,
        "Kestrel timer floor: bare clock_nanosleep wake-up lateness, ns",
        &[("timer_floor", &lateness)],
        started.elapsed(),
    )?;
    Ok(TimerReport { ticks: args.ticks, recorded: lateness.len() })
}

/// The plant-like end of the transport floor.
fn transport_plant(args: &BenchRoleArgs) -> anyhow::Result<TransportPlantReport> {
    let node = Namespace::new(&args.run_id)?.node("transport-plant")?;
    let sensors = node.sender(&SENSORS, Delivery::Lossy)?;
    let commands = node.receiver(&COMMAND)?;
    let (mut end_to_end, mut hop_in, mut wake) = (histogram(), histogram(), histogram());
    ready(&args.placement);
    // Warm-up rounds as the plant's: every port connected, every path touched once before the
    // clock starts.
    for round in 0..WARMUP_ROUNDS {
        sensors.send(Header::warmup(round), Sensors::default())?;
        let started = monotonic_ns();
        'reply: loop {
            while let Some((header, _)) = commands.try_receive()? {
                if header.is_warmup() && header.tick == round {
                    break 'reply;
                }
            }
            if monotonic_ns() - started >= WARMUP_WATCHDOG.as_nanos() as u64 {
                bail!("transport floor warm-up: no reply to round {round} within {} s", WARMUP_WATCHDOG.as_secs());
            }
            commands.wait_for_input(args.wait, WaitLimit::For(WARMUP_WATCHDOG))?;
        }
    }
    let period = period_ns(args.rate);
    let budget = budget_ns(period);
    let started = Instant::now();
    let start_ns = periodic_start_ns(monotonic_ns() + 2 * period, period);
    let mut misses = 0u64;
    let mut stale = 0u64;
    let mut flying_from_ns = 0;
    for k in 0..args.ticks {
        // Lockstep: no clock; the tick starts now, and a reply is waited for as the lockstep
        // plant waits for its command, as long as it takes (a silent peer ends the floor).
        let (scheduled_ns, deadline_ns) = if args.lockstep {
            let now = monotonic_ns();
            (now, now + WARMUP_WATCHDOG.as_nanos() as u64)
        } else {
            let scheduled_ns = start_ns + k * period;
            sleep_until_ns(scheduled_ns);
            (scheduled_ns, scheduled_ns + budget)
        };
        let wake_ns = monotonic_ns();
        if k == 0 {
            flying_from_ns = wake_ns;
        }
        if !args.lockstep {
            record(&mut wake, wake_ns, scheduled_ns);
        }
        let header = Header { tick: k, scheduled_ns, wake_ns, ..Header::default() };
        let publish_ns = sensors.send_stamped(header, Sensors::default())?;
        let reply = 'reply: loop {
            while let Some((header, _)) = commands.try_receive()? {
                if header.tick == k && !header.is_warmup() {
                    break 'reply Some(header);
                }
                stale += 1;
            }
            if monotonic_ns() >= deadline_ns {
                if args.lockstep {
                    bail!("transport floor in lockstep: no reply to tick {k} within {} s", WARMUP_WATCHDOG.as_secs());
                }
                break None;
            }
            commands.wait_for_input(args.wait, WaitLimit::UntilNs(deadline_ns))?;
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
    let flown_s = (monotonic_ns() - flying_from_ns) as f64 * 1e-9;
    sensors.send(Header { tick: args.ticks, ..Header::default() }.with(Flag::Stop), Sensors::default())?;
    write_log(
        &args.out,
        "Kestrel transport floor (plant end): ns",
        &[("transport_end_to_end", &end_to_end), ("transport_hop_controller_to_plant", &hop_in), ("transport_plant_wake_lateness", &wake)],
        started.elapsed(),
    )?;
    Ok(TransportPlantReport { ticks: args.ticks, recorded: end_to_end.len(), misses, stale_replies: stale, flown_s })
}

/// A middle hop's two ends, as closures over its receiver and sender: the hops carry different
/// payloads, and a function generic over them would need bytemuck's `Pod` bound, which this
/// crate does not depend on.
struct HopEnds<R, W, S> {
    /// The next inbound header, if one is there.
    receive: R,
    /// Wait for input by the process's strategy.
    wait: W,
    /// Publish the outbound message with this header.
    send: S,
}

/// A middle hop of the transport floor: receive, publish at once with the same tick, record the
/// inbound hop as `transport_{hop}`; forward warm-ups and the STOP.
fn forward<R, W, S>(args: &BenchRoleArgs, hop: &str, ends: HopEnds<R, W, S>) -> anyhow::Result<HopReport>
where
    R: Fn() -> Result<Option<Header>, IpcError>,
    W: Fn() -> Result<(), IpcError>,
    S: Fn(Header) -> Result<(), IpcError>,
{
    let mut hop_in = histogram();
    ready(&args.placement);
    let started = Instant::now();
    loop {
        while let Some(header) = (ends.receive)()? {
            if header.is_stop() {
                (ends.send)(header)?;
                let tag = format!("transport_{hop}");
                write_log(&args.out, "Kestrel transport floor (middle hop): ns", &[(&tag, &hop_in)], started.elapsed())?;
                return Ok(HopReport { recorded: hop_in.len() });
            }
            if header.is_warmup() {
                (ends.send)(header)?;
                continue;
            }
            let receive_ns = monotonic_ns();
            record(&mut hop_in, receive_ns, header.publish_ns);
            (ends.send)(Header { receive_ns, ..header })?;
        }
        (ends.wait)()?;
    }
}
