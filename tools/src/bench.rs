//! `kestrel bench`: Kestrel's loop against the machine's own floor, in one run (docs/architecture.md §5;
//! measured on the development machines).
//!
//! For each waiting strategy and placement asked for, three measurements of `--duration`
//! seconds each, interleaved in slices of `--slice` seconds (docs/architecture.md §5, "the
//! interleaved bench"): timer floor, transport floor, graph, timer floor, transport floor,
//! graph, ..., with the same placement and priority, so that a burst of host noise lands beside
//! both sides of a ratio rather than in one measurement's window:
//!
//! 1. the **timer floor**: a bare periodic `clock_nanosleep` loop on the plant's core and
//!    priority (`kestrel bench-role timer`), its wake-up lateness;
//! 2. the **transport floor**: a bare three-hop ping-pong over iceoryx2 between three processes
//!    placed as plant, observer and controller, with the graph's messages and waiting strategy
//!    (`kestrel bench-role transport-*`, a namespace of its own, removed afterwards);
//! 3. the **graph**: a realtime `s1` flight flown by the flight library (`kestrel::flight`) in
//!    a run directory of its own, whose typed [`FlightReport`] and `histograms.hlog` give every
//!    figure of the deadline ledger. One flight for all its slices: its processes live on while
//!    the floors run, the plant paused at a tick boundary (`--pause-every`, resumed through a
//!    [`crate::flight::PauseHandle`]) and its clock re-anchored when it goes on, so that no
//!    tick is missed or late for the pause; the monitor keeps a ledger per slice.
//!
//! Each ratio (graph wake-up lateness over the timer floor's, graph end to end over the
//! transport floor's) is taken per slice pair; `ratios` holds their medians over the pairs,
//! `slicing` every pair, the spread, and how many pairs a host burst spoiled (steal time on the
//! plant's core, or a floor that woke later than the budget), with the medians over the clean
//! pairs beside those over all.
//!
//! It writes `bench.json` (a [`BenchReport`], read back with the same type), `bench.txt`, one
//! HdrHistogram interval log per strategy (floors and graph, ns) and PNG percentile plots, then
//! checks that what it wrote is complete. It asserts no timing: the targets are evaluated and
//! reported, never enforced.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use clap::{Args, ValueEnum};
use controller::LawKind;
use graph::monitor::MonitorReport;
use graph::roles::PlantReport;
use graph::{Config, Divergence, ScenarioId};
use hdrhistogram::Histogram;
use runtime::channel::{Namespace, WaitStrategy};
use runtime::ledger::{read_log, write_log, Percentiles, Stage};
use runtime::pipeline::{budget_ns, Mode};
use runtime::placement::{self, available_cores, Environment, Granted, GraphPlacement, Priority, Role, RolePlacement};
use runtime::role::RoleLine;
use runtime::supervise::{ChildLine, ChildProcess, Event, EventLoop};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::bench_role::{FloorProcess, HopReport, TimerReport, TransportPlantReport};
use crate::flight::{Death, Flight, FlightPlan, FlightReport, PauseHandle, Pauses, Program};
use crate::plots::{percentile_plot, percentile_points, PercentileSeries};
use crate::table::Table;

/// `kestrel bench`'s flags.
#[derive(Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct BenchArgs {
    /// Seconds of each measurement (timer floor, transport floor, graph) per strategy, in all
    /// its slices; 2 is the smoke mode CI runs.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Seconds of each slice: the measurements are interleaved (timer floor, transport floor,
    /// graph, again, ...) in slices this long, the last one taking what is left of --duration;
    /// one slice when it is --duration or more.
    #[arg(long, default_value_t = DEFAULT_SLICE_S)]
    pub slice: f64,
    /// Ticks per second of the plant, the timer floor and the transport floor.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Comma-separated strategies, each once.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "default,busy,hybrid,cross-core,dma-latency")]
    pub strategies: Vec<StrategyKind>,
    /// A load beside the measurements.
    #[arg(long, value_enum, default_value_t = LoadKind::None)]
    pub load: LoadKind,
    /// The directory bench.json, the histogram logs, the plots and the flights go to
    /// (faults.json and the fault flights with --faults).
    #[arg(long, default_value = "bench")]
    pub out: PathBuf,
    /// Run the fault matrix instead (README, "Faults"): every role x action in short realtime
    /// flights, each checked against its documented outcome; writes faults.json.
    #[arg(long)]
    pub faults: bool,
    /// Trials of each fault with --faults.
    #[arg(long, default_value_t = 3, requires = "faults")]
    pub trials: u32,
    /// With --faults, --remote or --soak: the flights' `--priority`, as `kestrel fly` takes it
    /// (default: the realtime placement's).
    #[arg(long)]
    pub priority: Option<String>,
    /// Measure instead `kestrel sim`'s loop against the bare tick, in process, over --duration
    /// seconds of s1 (pairs in turn); writes inprocess.json.
    #[arg(long, conflicts_with_all = ["faults", "lockstep", "remote"])]
    pub inprocess: bool,
    /// Measure instead lockstep flights across processes, ticks per second of wall time over
    /// --duration seconds of s1; writes lockstep.json.
    #[arg(long, conflicts_with_all = ["faults", "inprocess", "remote"])]
    pub lockstep: bool,
    /// Measure instead the graph with its controller on another host against the network floor
    /// (a ping-pong over the same link), at 0, 0.2 and 1 ms added each way: two network
    /// namespaces of this machine stand for the hosts (root); writes remote.json.
    #[arg(long, conflicts_with_all = ["faults"])]
    pub remote: bool,
    /// Fly instead one realtime s1 flight of --duration seconds (20 to 3600: `--soak --duration
    /// 3600` is the hour's soak) and judge whether every process held its memory and
    /// descriptors flat; prints them with the misses by kind, writes soak.json and soak.txt.
    #[arg(long, conflicts_with_all = ["faults", "inprocess", "lockstep", "remote", "strategies", "load", "slice"])]
    pub soak: bool,
}

/// A waiting strategy and placement to measure (docs/architecture.md §5: "other placements and waiting
/// strategies ... are options, measured by `kestrel bench`").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum StrategyKind {
    /// Event-driven hand-offs on one core under SCHED_FIFO 80/79/78, memory locked: the
    /// runtime's default.
    Default,
    /// Busy polling (poll and yield) on the same core, under the normal scheduler, memory locked.
    Busy,
    /// Poll and yield up to 200 µs, then sleep on the event (`[runtime] wait = "hybrid"`), on
    /// the same core, under the normal scheduler, memory locked.
    Hybrid,
    /// Event-driven, the plant on the first core, observer and controller on the second.
    CrossCore,
    /// The default, with `/dev/cpu_dma_latency` held at 0 by the bench for all three measurements.
    DmaLatency,
}

impl StrategyKind {
    /// Every strategy, in the order the bench measures them by default.
    pub const ALL: [StrategyKind; 5] =
        [StrategyKind::Default, StrategyKind::Busy, StrategyKind::Hybrid, StrategyKind::CrossCore, StrategyKind::DmaLatency];
    const ALLOWED: &'static str = "comma-separated strategies, each once, from default, busy, hybrid, cross-core, dma-latency";

    /// Its name on the command line, in bench.json and in file names (`cross-core.hlog`).
    pub fn name(self) -> &'static str {
        match self {
            StrategyKind::Default => "default",
            StrategyKind::Busy => "busy",
            StrategyKind::Hybrid => "hybrid",
            StrategyKind::CrossCore => "cross-core",
            StrategyKind::DmaLatency => "dma-latency",
        }
    }

    /// One letter, for the transport floor's run id.
    fn short_name(self) -> char {
        match self {
            StrategyKind::Default => 'd',
            StrategyKind::Busy => 'b',
            StrategyKind::Hybrid => 'h',
            StrategyKind::CrossCore => 'x',
            StrategyKind::DmaLatency => 'l',
        }
    }

    /// What it is, in words.
    pub fn description(self) -> &'static str {
        match self {
            StrategyKind::Default => "event-driven, plant/observer/controller on one core, SCHED_FIFO 80/79/78, memory locked",
            StrategyKind::Busy => "busy polling (poll and yield), same core, normal scheduler, memory locked",
            StrategyKind::Hybrid => "poll and yield up to 200 µs, then sleep on the event; same core, normal scheduler, memory locked",
            StrategyKind::CrossCore => "event-driven, plant on one core, observer and controller on the other, SCHED_FIFO",
            StrategyKind::DmaLatency => "the default, with /dev/cpu_dma_latency held at 0 µs",
        }
    }

    /// How its roles wait for their input.
    pub fn wait(self) -> WaitStrategy {
        match self {
            StrategyKind::Busy => WaitStrategy::Busy,
            StrategyKind::Hybrid => WaitStrategy::Hybrid,
            _ => WaitStrategy::Event,
        }
    }

    /// Its `--placement` and `--priority` specs, as `kestrel fly` takes them, on a machine
    /// whose usable cores are `cores` (None: the graph's default).
    pub fn fly_flags(self, cores: &[usize]) -> (Option<String>, Option<String>) {
        match self {
            StrategyKind::Default | StrategyKind::DmaLatency => (None, None),
            // Everyone under the normal scheduler (a SCHED_FIFO spinner yields only to its own
            // priority, and the kernel throttles it), the pipeline's memory still locked.
            StrategyKind::Busy | StrategyKind::Hybrid => (None, Some("none,lock=on".into())),
            StrategyKind::CrossCore => {
                let (first, second) = (cores[0], cores[1]);
                (Some(format!("plant={first},observer={second},controller={second}")), None)
            }
        }
    }
}

/// `--load`: what runs beside the measurements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LoadKind {
    /// Nothing.
    None,
    /// A bounded CPU load (50 % duty) on the core the graph does not use.
    Cpu,
}

impl LoadKind {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LoadKind::None => "none",
            LoadKind::Cpu => "cpu",
        }
    }
}

/// One strategy to measure, its flags resolved into the graph's placement.
struct StrategyPlan {
    kind: StrategyKind,
    placement: GraphPlacement,
    fly_placement: Option<String>,
    fly_priority: Option<String>,
}

/// Every flag checked before anything starts: one message naming the flag, the value and what
/// is allowed.
struct Plan {
    duration: f64,
    rate: u32,
    ticks: u64,
    /// Seconds of a slice as asked, and ticks of every slice but the last.
    slice: f64,
    slice_ticks: u64,
    strategies: Vec<StrategyPlan>,
    load: LoadKind,
    cores: Vec<usize>,
    out: PathBuf,
}

/// The slowest rate a flight can fly, Hz: `plant.dt` is at most 0.02 s.
pub const SLOWEST_RATE_HZ: u32 = 50;

/// `--duration` and `--rate` of a bench that flies, checked.
pub fn check_duration_and_rate(duration: f64, rate: u32) -> anyhow::Result<()> {
    if !(duration.is_finite() && (1.0..=3600.0).contains(&duration)) {
        bail!("--duration {duration} is not allowed: expected seconds from 1 to 3600 (2 is the smoke mode)");
    }
    // The rate is the flight's 1 / plant.dt: within [plant] dt's range, 0.0001 to 0.02 s.
    if !(SLOWEST_RATE_HZ..=10_000).contains(&rate) {
        bail!("--rate {rate} is not allowed: expected ticks per second from 50 to 10000 (plant.dt from 0.0001 to 0.02 s)");
    }
    Ok(())
}

fn plan(args: &BenchArgs) -> anyhow::Result<Plan> {
    check_duration_and_rate(args.duration, args.rate)?;
    // clap has refused any value that is not a strategy; what is left to refuse is a list that
    // names one twice, or none.
    let given = args.strategies.iter().map(|k| k.name()).collect::<Vec<_>>().join(",");
    if args.strategies.is_empty() {
        bail!("--strategies {given:?} is not allowed: expected {}", StrategyKind::ALLOWED);
    }
    for (i, kind) in args.strategies.iter().enumerate() {
        if args.strategies[..i].contains(kind) {
            bail!("--strategies {given:?}: `{}` is given twice; expected {}", kind.name(), StrategyKind::ALLOWED);
        }
    }
    let cores = available_cores();
    let second_core_needed = args.strategies.contains(&StrategyKind::CrossCore) || args.load == LoadKind::Cpu;
    if second_core_needed && cores.len() < 2 {
        bail!(
            "--strategies cross-core and --load cpu need two cores; this process may use [{}]",
            cores.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let mut strategies = Vec::new();
    for &kind in &args.strategies {
        // Parsed now, before any flight pins a thread of this process: the cores offered are
        // the process's own.
        let (fly_placement, fly_priority) = kind.fly_flags(&cores);
        let mut placement = GraphPlacement::default();
        if let Some(spec) = &fly_placement {
            placement.with_placement(spec)?;
        }
        if let Some(spec) = &fly_priority {
            placement.with_priority(spec)?;
        }
        strategies.push(StrategyPlan { kind, placement, fly_placement, fly_priority });
    }
    let ticks = (args.duration * f64::from(args.rate)).round() as u64;
    // At least a second: a slice's p99 is then its tenth-largest value or later.
    if !(args.slice.is_finite() && (1.0..=3600.0).contains(&args.slice)) {
        bail!("--slice {} is not allowed: expected seconds from 1 to 3600 (at --duration or more: one slice)", args.slice);
    }
    let slice_ticks = ((args.slice * f64::from(args.rate)).round() as u64).min(ticks);
    Ok(Plan {
        duration: args.duration,
        rate: args.rate,
        ticks,
        slice: args.slice,
        slice_ticks,
        strategies,
        load: args.load,
        cores,
        out: args.out.clone(),
    })
}

/// `--slice`'s default: a few seconds, so that a 60 s run has 12 pairs to take medians over,
/// each slice long enough (5,000 ticks at 1 kHz) for its p99 to be the 50th-largest value.
pub const DEFAULT_SLICE_S: f64 = 5.0;

impl Plan {
    /// The slices' lengths in ticks, in order: all `slice_ticks` but the last, which takes the
    /// rest.
    fn slices(&self) -> Vec<u64> {
        let mut slices = Vec::new();
        let mut left = self.ticks;
        while left > 0 {
            let ticks = self.slice_ticks.min(left);
            slices.push(ticks);
            left -= ticks;
        }
        slices
    }
}

// ---------------------------------------------------------------------------------------------
// Child processes
// ---------------------------------------------------------------------------------------------

/// How long a `kestrel bench-role` process has to confirm it is ready.
const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// A `kestrel bench-role` process, read through the runtime's non-blocking child handling, so
/// that a silent child cannot hang the bench: it prints `ready {granted}`, then `report {json}`
/// as it ends.
struct RoleProcess {
    name: String,
    child: ChildProcess,
    events: EventLoop,
    granted: Option<Granted>,
    report: Option<String>,
    /// A line before `ready` that was not of the role protocol.
    garbage_before_ready: Option<String>,
    exited: bool,
    closed: bool,
}

impl RoleProcess {
    fn start(name: &str, kind: FloorProcess, args: &[String]) -> anyhow::Result<RoleProcess> {
        let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
        let mut command = Command::new(exe);
        command.arg("bench-role").arg(kind.name()).args(args);
        let child = ChildProcess::spawn(&mut command).with_context(|| format!("cannot start the {name} process"))?;
        let events = EventLoop::new(&[]).with_context(|| format!("cannot watch the {name} process"))?;
        let mut process = RoleProcess {
            name: name.to_string(),
            child,
            events,
            granted: None,
            report: None,
            garbage_before_ready: None,
            exited: false,
            closed: false,
        };
        let deadline = Instant::now() + READY_TIMEOUT;
        while process.granted.is_none() {
            if let Some(line) = &process.garbage_before_ready {
                bail!("the {name} process said {line:?} before it was ready");
            }
            if process.exited || process.closed || Instant::now() >= deadline {
                bail!(
                    "the {name} process did not confirm it was ready within {} s ({})",
                    READY_TIMEOUT.as_secs(),
                    process.child.exit().map_or("still running".to_string(), |status| status.to_string())
                );
            }
            process.pump(deadline)?;
        }
        Ok(process)
    }

    /// Wait for what the child does next, at most until `until`, and take it in.
    fn pump(&mut self, until: Instant) -> anyhow::Result<()> {
        let events = self
            .events
            .wait(std::slice::from_mut(&mut self.child), Some(until))
            .with_context(|| format!("cannot watch the {} process", self.name))?;
        for event in events {
            match event {
                Event::Line(_, ChildLine::Role(RoleLine::Ready(granted))) => self.granted = Some(*granted),
                Event::Line(_, ChildLine::Role(RoleLine::Report(json))) => self.report = Some(json),
                Event::Line(_, ChildLine::Role(RoleLine::Status(_))) => {}
                Event::Line(_, ChildLine::Garbage(line)) => {
                    if self.granted.is_none() && self.garbage_before_ready.is_none() {
                        self.garbage_before_ready = Some(line);
                    }
                }
                Event::Closed(_) => self.closed = true,
                Event::Exited(..) => self.exited = true,
                Event::Signal(_) | Event::Readable(_) | Event::Stopped(_) | Event::Continued(_) => {}
            }
        }
        Ok(())
    }

    /// What it was granted and its typed report, once it exits successfully within `timeout`.
    fn finish<R: DeserializeOwned>(mut self, timeout: Duration) -> anyhow::Result<(Granted, R)> {
        let deadline = Instant::now() + timeout;
        // Both: its last lines may come after its exit is seen, and its exit after its stdout
        // closes.
        while !(self.exited && self.closed) {
            if Instant::now() >= deadline {
                bail!("the {} process did not finish in time", self.name);
            }
            self.pump(deadline)?;
        }
        let status = self.child.exit().ok_or_else(|| anyhow!("the {} process ended unseen", self.name))?;
        if !status.success() {
            bail!("the {} process failed ({status})", self.name);
        }
        let json = self.report.take().ok_or_else(|| anyhow!("the {} process printed no report", self.name))?;
        let report = serde_json::from_str(&json).with_context(|| format!("the {} process's report {json:?} cannot be read", self.name))?;
        let granted = self.granted.take().expect("a started process has confirmed it is ready");
        Ok((granted, report))
    }
}

// A `RoleProcess` that is dropped early kills and reaps its child (`ChildProcess`'s own drop):
// a zombie still holds its iceoryx2 port slots.

/// The histogram tagged `tag` of a log read from `path`, taken out of it.
fn take(histograms: &mut Vec<(String, Histogram<u64>)>, tag: &str, path: &Path) -> anyhow::Result<Histogram<u64>> {
    let i = histograms.iter().position(|(t, _)| t == tag).ok_or_else(|| anyhow!("{} holds no histogram {tag}", path.display()))?;
    Ok(histograms.remove(i).1)
}

// ---------------------------------------------------------------------------------------------
// The three measurements
// ---------------------------------------------------------------------------------------------

fn role_args(placement: &RolePlacement, rate: u32, ticks: u64, wait: WaitStrategy, run_id: &str, out: &Path) -> Vec<String> {
    vec![
        "--placement".into(),
        placement.to_arg(),
        "--rate".into(),
        rate.to_string(),
        "--ticks".into(),
        ticks.to_string(),
        "--run-id".into(),
        run_id.to_string(),
        "--wait".into(),
        wait.name().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]
}

/// How long a measurement of `ticks` may take before the bench gives up on it.
fn patience(rate: u32, ticks: u64) -> Duration {
    Duration::from_secs_f64(ticks as f64 / f64::from(rate) * 1.5 + 60.0)
}

struct TimerFloor {
    lateness: Histogram<u64>,
    granted: Granted,
}

impl TimerFloor {
    /// The next slice's wake-ups too.
    fn add(&mut self, slice: &TimerFloor) -> anyhow::Result<()> {
        self.lateness.add(&slice.lateness).map_err(|e| anyhow!("cannot merge the timer floor's slices: {e:?}"))
    }
}

fn timer_floor(plan: &Plan, ticks: u64, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<TimerFloor> {
    let path = dir.join("timer-floor.hlog");
    let args = role_args(graph.get(Role::Plant), plan.rate, ticks, WaitStrategy::Event, "", &path);
    let process = RoleProcess::start("timer floor", FloorProcess::Timer, &args)?;
    let (granted, _): (Granted, TimerReport) = process.finish(patience(plan.rate, ticks))?;
    let mut logs = read_log(&path)?;
    Ok(TimerFloor { lateness: take(&mut logs, "timer_floor", &path)?, granted })
}

/// One run of the transport floor: the bare three-hop ping-pong of `kestrel bench-role`.
pub(crate) struct FloorSpec {
    /// Ticks per second of its plant-like end (ignored in lockstep but for the bench's patience).
    pub rate: u32,
    pub ticks: u64,
    pub wait: WaitStrategy,
    /// No clock: each tick as soon as the last reply came.
    pub lockstep: bool,
    /// One letter of its run id, for the strategy measured.
    pub tag: char,
}

pub(crate) struct TransportFloor {
    pub end_to_end: Histogram<u64>,
    /// Plant to observer, observer to controller, controller to plant.
    pub hops: [Histogram<u64>; 3],
    wake: Histogram<u64>,
    ticks: u64,
    misses: u64,
    stale_replies: u64,
    /// From the first tick's publish to the last reply, s.
    pub flown_s: f64,
    granted: TransportGranted,
    pub leftovers: Vec<String>,
}

impl TransportFloor {
    /// The next slice's figures too.
    fn add(&mut self, slice: &TransportFloor) -> anyhow::Result<()> {
        let merge = |into: &mut Histogram<u64>, from: &Histogram<u64>| {
            into.add(from).map_err(|e| anyhow!("cannot merge the transport floor's slices: {e:?}"))
        };
        merge(&mut self.end_to_end, &slice.end_to_end)?;
        for (into, from) in self.hops.iter_mut().zip(&slice.hops) {
            merge(into, from)?;
        }
        merge(&mut self.wake, &slice.wake)?;
        self.ticks += slice.ticks;
        self.misses += slice.misses;
        self.stale_replies += slice.stale_replies;
        self.flown_s += slice.flown_s;
        self.leftovers.extend(slice.leftovers.iter().cloned());
        Ok(())
    }
}

pub(crate) fn transport_floor(spec: &FloorSpec, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<TransportFloor> {
    // Short: the run id is part of every socket path of the run, which must fit in 108 bytes;
    // unguessable, so that nobody makes its files first; locked, so that `kestrel clean`
    // reclaims it if the bench is killed.
    let run_id = format!("b{}-{}", runtime::runs::random_hex(4), spec.tag);
    let lock = runtime::channel::Namespace::take_run(&run_id).with_context(|| format!("cannot take run id {run_id}"))?;
    Namespace::cleanup(&run_id);
    let result = (|| {
        let (wait, ticks) = (spec.wait, spec.ticks);
        let args = |role: Role, path: &Path| {
            let mut args = role_args(graph.get(role), spec.rate, ticks, wait, &run_id, path);
            if spec.lockstep && role == Role::Plant {
                args.push("--lockstep".into());
            }
            args
        };
        let paths = ["transport-observer.hlog", "transport-controller.hlog", "transport-plant.hlog"].map(|f| dir.join(f));
        let observer = RoleProcess::start("transport observer", FloorProcess::TransportObserver, &args(Role::Observer, &paths[0]))?;
        let controller = RoleProcess::start("transport controller", FloorProcess::TransportController, &args(Role::Controller, &paths[1]))?;
        let plant = RoleProcess::start("transport plant", FloorProcess::TransportPlant, &args(Role::Plant, &paths[2]))?;
        let (plant_granted, plant_report): (Granted, TransportPlantReport) = plant.finish(patience(spec.rate, ticks))?;
        let (observer_granted, _): (Granted, HopReport) = observer.finish(Duration::from_secs(20))?;
        let (controller_granted, _): (Granted, HopReport) = controller.finish(Duration::from_secs(20))?;
        let mut observer_log = read_log(&paths[0])?;
        let mut controller_log = read_log(&paths[1])?;
        let mut plant_log = read_log(&paths[2])?;
        Ok::<_, anyhow::Error>(TransportFloor {
            end_to_end: take(&mut plant_log, "transport_end_to_end", &paths[2])?,
            hops: [
                take(&mut observer_log, "transport_hop_plant_to_observer", &paths[0])?,
                take(&mut controller_log, "transport_hop_observer_to_controller", &paths[1])?,
                take(&mut plant_log, "transport_hop_controller_to_plant", &paths[2])?,
            ],
            wake: take(&mut plant_log, "transport_plant_wake_lateness", &paths[2])?,
            ticks: plant_report.ticks,
            misses: plant_report.misses,
            stale_replies: plant_report.stale_replies,
            flown_s: plant_report.flown_s,
            granted: TransportGranted { plant: plant_granted, observer: observer_granted, controller: controller_granted },
            leftovers: Vec::new(),
        })
    })();
    Namespace::cleanup(&run_id);
    let leftovers = Namespace::leftovers(&run_id);
    drop(lock);
    let mut floor = result?;
    floor.leftovers = leftovers;
    Ok(floor)
}

/// `[failover] misses` of the bench's flights: the largest allowed.
pub(crate) const GRAPH_FAILOVER_MISSES: u64 = 1000;

/// Misses grouped into bursts: ticks at most `GAP` apart belong to one burst. A burst longer
/// than one tick is a stall of milliseconds, the host's signature (docs/architecture.md §5).
fn miss_bursts(miss_ticks: &[u64]) -> Vec<MissBurst> {
    const GAP: u64 = 20;
    let mut bursts: Vec<MissBurst> = Vec::new();
    for &tick in miss_ticks {
        match bursts.last_mut() {
            Some(burst) if tick <= burst.last_tick + GAP => {
                burst.last_tick = tick;
                burst.misses += 1;
            }
            _ => bursts.push(MissBurst { first_tick: tick, last_tick: tick, misses: 1 }),
        }
    }
    bursts
}

/// The graph flight of one strategy: its report, the plant's and the monitor's parts of it, and
/// the ledger's histograms.
struct GraphRun {
    report: FlightReport,
    plant: PlantReport,
    monitor: MonitorReport,
    ledger: Vec<(String, Histogram<u64>)>,
    run_directory: PathBuf,
}

/// The graph flight of one strategy, started: it pauses before each slice until its handle
/// resumes it.
struct GraphFlight {
    flying: std::thread::JoinHandle<anyhow::Result<FlightReport>>,
    pauses: PauseHandle,
    run_directory: PathBuf,
}

fn start_graph(plan: &Plan, strategy: &StrategyPlan, dir: &Path) -> anyhow::Result<GraphFlight> {
    let mut base = Config::default();
    base.runtime.wait = Some(strategy.kind.wait());
    base.plant.dt = 1.0 / f64::from(plan.rate);
    // The bench measures the loop, not the failover: the plant holds the last command through a
    // burst of misses instead of switching to the safe command after M = 3. (The safe command
    // carries zero references, which the plant's divergence check reads as a position error of
    // the whole distance flown, and the flight ends early.) Misses are counted the same way.
    base.failover.misses = GRAPH_FAILOVER_MISSES;
    let config = crate::sim::scenario_config(&base, ScenarioId::S1, None, Some(plan.duration), base.seed)?;
    let runs = dir.join("graph");
    std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
    let law = LawKind::Dsmndobc;
    let (pause_plan, pauses) = Pauses::new(plan.slice_ticks).context("cannot set up the graph's pauses")?;
    let flight_plan = FlightPlan {
        pauses: Some(pause_plan),
        ..FlightPlan::plain(config, Mode::Realtime, law, Program::Law(law), strategy.placement.clone(), runs)?
    };
    let flight = Flight::prepare(flight_plan)?;
    let run_directory = flight.run_dir().to_path_buf();
    // On a thread of its own: the supervisor applies its placement (a core, a policy) to the
    // thread that flies, and the bench's own thread stays unpinned, so that the floors' processes
    // it starts between the graph's slices do not inherit the supervisor's core.
    let flying = std::thread::Builder::new()
        .name("flight supervisor".into())
        .spawn(move || flight.fly())
        .context("cannot start the flight's supervisor thread")?;
    Ok(GraphFlight { flying, pauses, run_directory })
}

impl GraphFlight {
    /// Wait for the flight's end and read what it measured.
    fn finish(self) -> anyhow::Result<GraphRun> {
        let GraphFlight { flying, pauses, run_directory } = self;
        // Any pause still to come is resumed at once.
        drop(pauses);
        let report = flying.join().map_err(|_| anyhow!("the flight's supervisor panicked: see {}", run_directory.display()))??;
        let text = run_directory.join("report.txt");
        if report.unhandled_deaths > 0 {
            let deaths: Vec<String> = report.deaths.iter().filter(|d| !d.handled).map(|d| format!("{} ({})", d.role, d.status)).collect();
            bail!("the flight lost a process: {}; see {}", deaths.join(", "), text.display());
        }
        let plant = report.plant.clone().ok_or_else(|| anyhow!("the flight's plant gave no report: see {}", text.display()))?;
        let monitor = report.monitor.clone().ok_or_else(|| anyhow!("the flight's monitor gave no report: see {}", text.display()))?;
        let ledger = read_log(&run_directory.join("histograms.hlog"))?;
        Ok(GraphRun { report, plant, monitor, ledger, run_directory })
    }
}

/// Steal time per CPU from `/proc/stat` (USER_HZ ticks, 10 ms on Linux): the time the
/// hypervisor ran something else while this guest's CPU wanted to run. Index: the CPU; None
/// where the kernel does not say (an older format, no /proc).
fn steal_ticks() -> Option<Vec<u64>> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let mut steal = Vec::new();
    for line in stat.lines() {
        let Some(rest) = line.strip_prefix("cpu") else { continue };
        let Some((cpu, fields)) = rest.split_once(' ') else { continue };
        let Ok(cpu) = cpu.parse::<usize>() else { continue };
        // user nice system idle iowait irq softirq steal ...
        let value = fields.split_whitespace().nth(7)?.parse().ok()?;
        if steal.len() <= cpu {
            steal.resize(cpu + 1, 0);
        }
        steal[cpu] = value;
    }
    Some(steal)
}

/// Milliseconds of steal on `core` (every CPU's summed when unpinned) between two readings.
fn steal_ms(before: &Option<Vec<u64>>, after: &Option<Vec<u64>>, core: Option<usize>) -> Option<f64> {
    let (before, after) = (before.as_ref()?, after.as_ref()?);
    let ticks: u64 = match core {
        Some(core) => after.get(core)?.saturating_sub(*before.get(core)?),
        None => after.iter().zip(before).map(|(a, b)| a.saturating_sub(*b)).sum(),
    };
    // USER_HZ is 100 on every Linux ABI.
    Some(ticks as f64 * 10.0)
}

/// One slice pair as measured: the floors' slices, and the steal around each of the three.
struct PairMeasure {
    first_tick: u64,
    ticks: u64,
    timer: TimerFloor,
    transport: TransportFloor,
    steal_ms: SliceSteal,
}

/// Everything measured for one strategy: the floors (merged over the slices), the graph and
/// each slice pair.
struct StrategyMeasure {
    timer: TimerFloor,
    transport: TransportFloor,
    graph: GraphRun,
    pairs: Vec<PairMeasure>,
}

/// The interleaved measurements of one strategy: for each slice, while the graph's plant is
/// paused before it, the timer floor's slice, then the transport floor's; then the graph flies
/// the slice. The graph's processes live through the whole.
fn measure(plan: &Plan, strategy: &StrategyPlan, dir: &Path) -> anyhow::Result<StrategyMeasure> {
    let kind = strategy.kind;
    let core = strategy.placement.get(Role::Plant).core;
    let mut graph = start_graph(plan, strategy, dir)?;
    let mut pairs: Vec<PairMeasure> = Vec::new();
    let mut graph_began: Option<Option<Vec<u64>>> = None;
    let slices = plan.slices();
    let mut first_tick = 0;
    for (i, &ticks) in slices.iter().enumerate() {
        // The flight's start-up (its processes, the warm-up) comes before the first pause.
        let paused = graph.pauses.paused(if i == 0 { READY_TIMEOUT * 8 } else { patience(plan.rate, plan.slice_ticks) })?;
        let ended_steal = steal_ticks();
        if let (Some(began), Some(last)) = (graph_began.take(), pairs.last_mut()) {
            last.steal_ms.graph = steal_ms(&began, &ended_steal, core);
        }
        match paused {
            Some(tick) if tick == first_tick => {}
            Some(tick) => bail!("{}: the graph paused before tick {tick}, not before the slice's first tick {first_tick}", kind.name()),
            // It ended early (diverged, stopped): what it flew is measured, the slices it did not are not.
            None => break,
        }
        say!("{}: slice {} of {}: timer floor, transport floor, graph ({} ticks each)", kind.name(), i + 1, slices.len(), ticks);
        let timer_began = steal_ticks();
        let timer = timer_floor(plan, ticks, &strategy.placement, dir)?;
        let transport_began = steal_ticks();
        let spec = FloorSpec { rate: plan.rate, ticks, wait: kind.wait(), lockstep: false, tag: kind.short_name() };
        let transport = transport_floor(&spec, &strategy.placement, dir)?;
        let began = steal_ticks();
        let steal = SliceSteal {
            timer_floor: steal_ms(&timer_began, &transport_began, core),
            transport_floor: steal_ms(&transport_began, &began, core),
            graph: None,
        };
        pairs.push(PairMeasure { first_tick, ticks, timer, transport, steal_ms: steal });
        graph_began = Some(began);
        graph.pauses.resume()?;
        first_tick += ticks;
    }
    let run = graph.finish()?;
    if let (Some(began), Some(last)) = (graph_began, pairs.last_mut()) {
        last.steal_ms.graph = steal_ms(&began, &steal_ticks(), core);
    }
    let mut slices = pairs.iter();
    let first = slices.next().ok_or_else(|| anyhow!("{}: the graph ended before its first slice", kind.name()))?;
    let mut timer = TimerFloor { lateness: first.timer.lateness.clone(), granted: first.timer.granted.clone() };
    let mut transport = TransportFloor {
        end_to_end: first.transport.end_to_end.clone(),
        hops: first.transport.hops.clone(),
        wake: first.transport.wake.clone(),
        ticks: first.transport.ticks,
        misses: first.transport.misses,
        stale_replies: first.transport.stale_replies,
        flown_s: first.transport.flown_s,
        granted: first.transport.granted.clone(),
        leftovers: first.transport.leftovers.clone(),
    };
    for pair in slices {
        timer.add(&pair.timer)?;
        transport.add(&pair.transport)?;
    }
    Ok(StrategyMeasure { timer, transport, graph: run, pairs })
}

// ---------------------------------------------------------------------------------------------
// Holding /dev/cpu_dma_latency, and the bounded load
// ---------------------------------------------------------------------------------------------

/// `/dev/cpu_dma_latency` held at 0 µs for as long as this lives: the kernel keeps every idle
/// CPU out of deep states while the file is open (measured here: a cross-core hop falls to about
/// 6 µs). `granted` says what was read back, or why it was refused.
struct DmaLatencyHold {
    _file: Option<std::fs::File>,
    granted: DmaLatencyGrant,
}

impl DmaLatencyHold {
    fn hold() -> DmaLatencyHold {
        use std::io::{Read, Seek, Write};
        let path = "/dev/cpu_dma_latency";
        let refused = |reason: String| DmaLatencyHold {
            _file: None,
            granted: DmaLatencyGrant { requested_us: 0, read_back_us: None, read_back: None, refused: Some(reason) },
        };
        let mut file = match std::fs::OpenOptions::new().read(true).write(true).open(path) {
            Ok(file) => file,
            Err(e) => return refused(format!("open {path}: {e}")),
        };
        if let Err(e) = file.write_all(&0i32.to_ne_bytes()) {
            return refused(format!("write 0 to {path}: {e}"));
        }
        let mut value = [0u8; 4];
        let read_back = file.rewind().and_then(|_| file.read_exact(&mut value)).map(|_| i32::from_ne_bytes(value));
        let granted = match read_back {
            Ok(us) => DmaLatencyGrant { requested_us: 0, read_back_us: Some(us), read_back: None, refused: None },
            Err(e) => DmaLatencyGrant { requested_us: 0, read_back_us: None, read_back: Some(format!("unreadable: {e}")), refused: None },
        };
        DmaLatencyHold { _file: Some(file), granted }
    }
}

/// A bounded CPU load on one core: a thread pinned there under the normal scheduler, spinning
/// 2 ms out of every 4 (50 % duty: both cores spinning, as measured on the development machines, makes the host
/// take the CPU away for 9-15 ms).
struct CpuLoad {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

const LOAD_ON: Duration = Duration::from_millis(2);
const LOAD_OFF: Duration = Duration::from_millis(2);

impl CpuLoad {
    fn start(core: usize) -> CpuLoad {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            placement::apply(&RolePlacement { core: Some(core), priority: Priority::Normal, lock_memory: false });
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                let on = Instant::now();
                while on.elapsed() < LOAD_ON {
                    std::hint::spin_loop();
                }
                std::thread::sleep(LOAD_OFF);
            }
        });
        CpuLoad { stop, thread: Some(thread) }
    }
}

impl Drop for CpuLoad {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// bench.json
// ---------------------------------------------------------------------------------------------

/// `bench.json`: everything one `kestrel bench` measured, written and read back with this type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// The command line that reproduces the run.
    pub command: String,
    /// When it started, s since the epoch.
    pub started_unix_s: u64,
    /// Seconds of each measurement.
    pub duration_s: f64,
    /// Ticks per second.
    pub rate_hz: u32,
    /// Ticks of each floor.
    pub ticks_per_measurement: u64,
    /// The command budget B = 0.8 P, µs.
    pub budget_us: f64,
    /// What ran beside the measurements.
    pub load: LoadReport,
    /// The platform measured on.
    pub environment: Environment,
    /// Every strategy measured, in the order asked.
    pub strategies: Vec<StrategyReport>,
    /// The strategy these measurements support as the default (None: no strategy measured).
    pub recommended_default: Option<Recommendation>,
}

/// `load`: `{"kind": "none"}`, or the bounded CPU load and where it ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum LoadReport {
    /// No load.
    None,
    /// A thread spinning `duty` of every `period_ms` on `core`.
    Cpu {
        /// The core it was pinned to.
        core: Option<usize>,
        /// The fraction of each period it spun.
        duty: f64,
        /// Its period, ms.
        period_ms: u64,
    },
}

impl LoadReport {
    /// "none" or "cpu".
    pub fn kind(&self) -> &'static str {
        match self {
            LoadReport::None => LoadKind::None.name(),
            LoadReport::Cpu { .. } => LoadKind::Cpu.name(),
        }
    }
}

/// count, p50, p99, p99.9, p99.99 and max of a distribution, in µs (docs/architecture.md §5), rounded
/// to 10 ns.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PercentilesUs {
    /// How many values were recorded.
    pub count: u64,
    /// Median, µs.
    pub p50: f64,
    /// 99th percentile, µs.
    pub p99: f64,
    /// 99.9th percentile, µs.
    pub p99_9: f64,
    /// 99.99th percentile, µs.
    pub p99_99: f64,
    /// The largest value, µs.
    pub max: f64,
}

impl PercentilesUs {
    /// The summary of a distribution summarised in ns.
    pub fn of(p: &Percentiles) -> Self {
        Self { count: p.count, p50: us(p.p50), p99: us(p.p99), p99_9: us(p.p999), p99_99: us(p.p9999), max: us(p.max) }
    }

    /// The summary of a ns histogram.
    pub fn of_histogram(h: &Histogram<u64>) -> Self {
        Self::of(&Percentiles::of(h))
    }
}

/// graph / floor for each percentile and the maximum, to 3 decimals (None: the floor's is 0).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Ratios {
    /// Of the medians.
    pub p50: Option<f64>,
    /// Of the 99th percentiles.
    pub p99: Option<f64>,
    /// Of the 99.9th percentiles.
    pub p99_9: Option<f64>,
    /// Of the 99.99th percentiles.
    pub p99_99: Option<f64>,
    /// Of the maxima.
    pub max: Option<f64>,
}

impl Ratios {
    /// `graph` over `floor`, both in ns.
    pub fn of(graph: &Percentiles, floor: &Percentiles) -> Self {
        let ratio = |a: u64, b: u64| (b != 0).then(|| ((a as f64 / b as f64) * 1000.0).round() / 1000.0);
        Self {
            p50: ratio(graph.p50, floor.p50),
            p99: ratio(graph.p99, floor.p99),
            p99_9: ratio(graph.p999, floor.p999),
            p99_99: ratio(graph.p9999, floor.p9999),
            max: ratio(graph.max, floor.max),
        }
    }
}

/// Everything measured for one strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StrategyReport {
    /// The strategy.
    pub name: StrategyKind,
    /// What it is, in words.
    pub description: String,
    /// How its roles waited for their input.
    pub wait: WaitStrategy,
    /// Its `--placement` spec (None: the graph's default).
    pub fly_placement: Option<String>,
    /// Its `--priority` spec (None: the graph's default).
    pub fly_priority: Option<String>,
    /// `/dev/cpu_dma_latency` as held for it (None: not held).
    pub cpu_dma_latency: Option<DmaLatencyGrant>,
    /// The bare timer's wake-ups.
    pub timer_floor: TimerFloorReport,
    /// The bare three-hop ping-pong.
    pub transport_floor: TransportFloorReport,
    /// The realtime flight.
    pub graph: GraphReport,
    /// Graph over floor: the medians over the slice pairs (a bench.json written before the
    /// slices: of the whole measurements).
    pub ratios: StrategyRatios,
    /// The slice pairs, their spread and the spoiled ones (None: a bench.json written before
    /// the slices).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slicing: Option<SlicingReport>,
    /// docs/architecture.md §5's targets, evaluated on `ratios`, never enforced.
    pub targets: Targets,
    /// Its HdrHistogram interval log (floors and graph, ns), in the bench directory.
    pub histogram_log: String,
    /// Its percentile plot, in the bench directory.
    pub plot: String,
}

/// What `/dev/cpu_dma_latency` said when the bench held it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DmaLatencyGrant {
    /// What was written, µs.
    pub requested_us: i32,
    /// What was read back, µs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub read_back_us: Option<i32>,
    /// Why the value could not be read back.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub read_back: Option<String>,
    /// Why the file could not be held.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refused: Option<String>,
}

/// The timer floor of one strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimerFloorReport {
    /// Wake-up lateness.
    pub wake_lateness: PercentilesUs,
    /// Wake-ups later than the budget.
    pub beyond_budget: u64,
    /// The same, per million wake-ups.
    pub beyond_budget_per_million: f64,
    /// What its process was granted.
    pub granted: Granted,
}

/// The transport floor of one strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransportFloorReport {
    /// Publish of the plant-like end's message to its receive of the reply.
    pub end_to_end: PercentilesUs,
    /// The first hop.
    pub hop_plant_to_observer: PercentilesUs,
    /// The second hop.
    pub hop_observer_to_controller: PercentilesUs,
    /// The third hop.
    pub hop_controller_to_plant: PercentilesUs,
    /// The plant-like end's wake-up lateness.
    pub plant_wake_lateness: PercentilesUs,
    /// Ticks whose reply did not come by the budget.
    pub misses: u64,
    /// The same, per million ticks.
    pub misses_per_million: f64,
    /// Replies of another tick, skipped.
    pub stale_replies: u64,
    /// What its three processes were granted.
    pub granted: TransportGranted,
    /// What its namespace left in `/dev/shm` (empty after a clean end).
    pub namespace_leftovers: Vec<String>,
}

/// What each process of the transport floor was granted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransportGranted {
    /// The plant-like end.
    pub plant: Granted,
    /// The first middle hop.
    pub observer: Granted,
    /// The second middle hop.
    pub controller: Granted,
}

/// The graph flight of one strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphReport {
    /// The flight's run directory.
    pub run_directory: PathBuf,
    /// Ticks the plant applied.
    pub ticks: u64,
    /// The deadline ledger, by distribution.
    pub ledger: BTreeMap<Stage, PercentilesUs>,
    /// The plant's misses.
    pub misses: Misses,
    /// Plant wake-ups later than the budget.
    pub wake_beyond_budget: u64,
    /// The misses grouped into bursts.
    pub miss_bursts: Vec<MissBurst>,
    /// Bursts per million ticks.
    pub miss_bursts_per_million: f64,
    /// Why and when the flight stopped early, if it diverged.
    pub divergence: Option<Divergence>,
    /// `[failover] misses` of the flight.
    pub failover_misses: u64,
    /// The plant's truth digest.
    pub truth_digest: String,
    /// What each role was granted, by role name.
    pub granted: BTreeMap<String, Granted>,
    /// What the flight left in `/dev/shm` (empty after a clean end).
    pub namespace_leftovers: Vec<String>,
    /// Processes that ended without their report, or with a failure.
    pub deaths: Vec<Death>,
    /// Samples the monitor never received: a strategy that starves the monitor shows here.
    #[serde(default)]
    pub monitor_dropped: u64,
    /// Runtime misses neither the platform nor the host explains (= `misses.runtime`).
    #[serde(default)]
    pub unexplained_runtime_misses: u64,
    /// The first of them, each with its chain's per-hop breakdown.
    #[serde(default)]
    pub unexplained: Vec<graph::monitor::UnexplainedMiss>,
    /// Whether the host noise was measured, and how.
    #[serde(default)]
    pub host_noise: graph::monitor::HostNoiseFacts,
}

impl GraphReport {
    /// The ledger's summary of `stage` (empty if the flight had none).
    pub fn ledger(&self, stage: Stage) -> PercentilesUs {
        self.ledger.get(&stage).copied().unwrap_or_default()
    }
}

/// A flight's misses, counted and per million ticks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Misses {
    /// Every miss.
    pub total: u64,
    /// Misses whose plant wake-up was already past the budget.
    pub platform: u64,
    /// Misses the host explains (the monitor's host-noise probe, docs/architecture.md §5).
    #[serde(default)]
    pub host: u64,
    /// Every other miss: the graph's own, unexplained.
    pub runtime: u64,
    /// `total` per million ticks.
    pub total_per_million: f64,
    /// `platform` per million ticks.
    pub platform_per_million: f64,
    /// `host` per million ticks.
    #[serde(default)]
    pub host_per_million: f64,
    /// `runtime` per million ticks.
    pub runtime_per_million: f64,
}

/// Misses at most 20 ticks apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissBurst {
    /// Its first miss's tick.
    pub first_tick: u64,
    /// Its last miss's tick.
    pub last_tick: u64,
    /// Its misses.
    pub misses: u64,
}

/// Graph over floor, per percentile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StrategyRatios {
    /// The graph's end to end over the transport floor's.
    pub end_to_end_graph_over_transport_floor: Ratios,
    /// The graph's plant wake-up lateness over the timer floor's.
    pub plant_wake_lateness_graph_over_timer_floor: Ratios,
}

/// Steal time on the plant's core during each slice of a pair, ms (None: /proc/stat says none).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SliceSteal {
    /// During the timer floor's slice.
    pub timer_floor: Option<f64>,
    /// During the transport floor's slice.
    pub transport_floor: Option<f64>,
    /// During the graph's slice.
    pub graph: Option<f64>,
}

/// One slice pair: the floors' slices and the graph's slice that followed them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlicePair {
    /// The graph slice's first tick.
    pub first_tick: u64,
    /// Ticks of each of its three measurements.
    pub ticks: u64,
    /// Graph ticks the monitor finished in the slice.
    pub graph_ticks: u64,
    /// The timer floor's wake-up lateness.
    pub timer_floor_wake_lateness: PercentilesUs,
    /// The transport floor's end to end.
    pub transport_floor_end_to_end: PercentilesUs,
    /// The transport floor's plant-like end's wake-up lateness.
    pub transport_floor_wake_lateness: PercentilesUs,
    /// The graph's plant wake-up lateness.
    pub graph_plant_wake_lateness: PercentilesUs,
    /// The graph's end to end.
    pub graph_end_to_end: PercentilesUs,
    /// The graph's misses in the slice.
    pub graph_misses: u64,
    /// Of them, the platform's.
    pub graph_platform_misses: u64,
    /// Graph over floor in this pair.
    pub ratios: StrategyRatios,
    /// Steal time on the plant's core.
    pub steal_ms: SliceSteal,
    /// Why a host burst spoiled the pair ([`SPOILED_RULE`]); empty: clean.
    pub spoiled_by: Vec<String>,
}

/// min, quartiles and max of one ratio over the slice pairs (None: no pair had it).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Spread {
    /// Pairs with a value.
    pub pairs: u64,
    /// The smallest.
    pub min: Option<f64>,
    /// The first quartile.
    pub q1: Option<f64>,
    /// The median.
    pub median: Option<f64>,
    /// The third quartile.
    pub q3: Option<f64>,
    /// The largest.
    pub max: Option<f64>,
}

impl Spread {
    fn of(values: impl IntoIterator<Item = Option<f64>>) -> Self {
        let v = sorted(values.into_iter().flatten());
        Spread {
            pairs: v.len() as u64,
            min: v.first().copied(),
            q1: quantile(&v, 0.25),
            median: quantile(&v, 0.5),
            q3: quantile(&v, 0.75),
            max: v.last().copied(),
        }
    }
}

/// The `q` quantile of sorted `v`, linearly interpolated, to 3 decimals (None: empty).
fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let at = q * (v.len() - 1) as f64;
    let (low, high) = (at.floor() as usize, at.ceil() as usize);
    let value = v[low] + (v[high] - v[low]) * (at - low as f64);
    Some((value * 1000.0).round() / 1000.0)
}

/// The spread over pairs of the three ratios the targets name.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RatioSpreads {
    /// Graph plant wake-up p99 / timer floor p99.
    pub plant_wake_p99: Spread,
    /// Graph end to end p50 / transport floor p50.
    pub end_to_end_p50: Spread,
    /// Graph end to end p99 / transport floor p99.
    pub end_to_end_p99: Spread,
}

impl RatioSpreads {
    fn of<'a>(pairs: impl Iterator<Item = &'a SlicePair> + Clone) -> Self {
        Self {
            plant_wake_p99: Spread::of(pairs.clone().map(|p| p.ratios.plant_wake_lateness_graph_over_timer_floor.p99)),
            end_to_end_p50: Spread::of(pairs.clone().map(|p| p.ratios.end_to_end_graph_over_transport_floor.p50)),
            end_to_end_p99: Spread::of(pairs.map(|p| p.ratios.end_to_end_graph_over_transport_floor.p99)),
        }
    }
}

/// Every ratio's median over `pairs` (None where no pair has it).
fn median_ratios<'a>(pairs: impl Iterator<Item = &'a SlicePair> + Clone) -> StrategyRatios {
    let median = |f: &dyn Fn(&SlicePair) -> Option<f64>| quantile(&sorted(pairs.clone().filter_map(f)), 0.5);
    let of = |pick: fn(&StrategyRatios) -> &Ratios| Ratios {
        p50: median(&|p| pick(&p.ratios).p50),
        p99: median(&|p| pick(&p.ratios).p99),
        p99_9: median(&|p| pick(&p.ratios).p99_9),
        p99_99: median(&|p| pick(&p.ratios).p99_99),
        max: median(&|p| pick(&p.ratios).max),
    };
    StrategyRatios {
        end_to_end_graph_over_transport_floor: of(|r| &r.end_to_end_graph_over_transport_floor),
        plant_wake_lateness_graph_over_timer_floor: of(|r| &r.plant_wake_lateness_graph_over_timer_floor),
    }
}

fn sorted(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v
}

/// What makes a slice pair spoiled by a host burst, in words (bench.json says it).
pub const SPOILED_RULE: &str = "steal time on the plant's core during any of the pair's three slices (/proc/stat, 10 ms resolution), or a floor (the bare timer, the transport floor's plant end) that woke later than the budget: those do nothing but wait, so such a stall is the host's. A late wake-up of the graph alone does not spoil its pair: it may be the graph's own doing, which the ratio is to show";

/// The interleaved measurements of one strategy (docs/architecture.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlicingReport {
    /// Seconds of a slice, as asked.
    pub slice_s: f64,
    /// Slice pairs measured.
    pub pairs: u64,
    /// Of them, those a host burst spoiled ([`SlicingReport::spoiled_rule`]).
    pub spoiled_pairs: u64,
    /// What spoils a pair.
    pub spoiled_rule: String,
    /// Pauses the graph's plant held (one before each slice); no tick passed during one.
    pub graph_pauses: u64,
    /// Seconds the graph was paused in all.
    pub graph_paused_s: f64,
    /// The ratios of the merged histograms (every slice of each side pooled), beside the
    /// per-pair medians that `ratios` holds.
    pub pooled_ratios: StrategyRatios,
    /// The per-pair medians over the clean pairs only (None: every pair was spoiled).
    pub clean_ratios: Option<StrategyRatios>,
    /// The spread over all pairs.
    pub spread: RatioSpreads,
    /// The spread over the clean pairs.
    pub clean_spread: RatioSpreads,
    /// Every pair, in order.
    pub slices: Vec<SlicePair>,
}

/// docs/architecture.md §5's targets, evaluated (None: the ratio is undefined).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Targets {
    /// The graph's end-to-end median within 1.3 x the transport floor's.
    pub end_to_end_p50_within_1_3x_of_transport_floor: Option<bool>,
    /// The graph's end-to-end p99 within 1.5 x the transport floor's.
    pub end_to_end_p99_within_1_5x_of_transport_floor: Option<bool>,
    /// The plant's wake-up p99 within 1.2 x the timer floor's.
    pub plant_wake_p99_within_1_2x_of_timer_floor: Option<bool>,
    /// No miss the platform does not explain.
    pub zero_runtime_misses: bool,
    /// A platform miss is one whose plant wake-up was already past the budget; it is matched
    /// when the bare timer showed wake-ups that late too in the same run.
    pub platform_misses_matched_by_timer_floor_delays: bool,
}

/// The strategy these measurements support as the default, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recommendation {
    /// The strategy.
    pub strategy: StrategyKind,
    /// The rule that chose it.
    pub rule: String,
    /// The strategies tied on miss bursts.
    pub tied: Vec<StrategyKind>,
    /// Its graph's miss bursts.
    pub miss_bursts: u64,
    /// Its graph's misses per million ticks.
    pub misses_per_million: f64,
    /// Its graph's runtime misses per million ticks.
    pub runtime_misses_per_million: f64,
    /// Its graph's end-to-end p99, µs (the median over the slice pairs).
    pub end_to_end_p99_us: f64,
    /// Its graph's plant wake-up p99, µs (the median over the slice pairs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant_wake_p99_us: Option<f64>,
    /// Why this one, with the figures compared.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}

// ---------------------------------------------------------------------------------------------
// Figures
// ---------------------------------------------------------------------------------------------

fn us(ns: u64) -> f64 {
    (ns as f64 / 10.0).round() / 100.0
}

fn per_million(count: u64, ticks: u64) -> f64 {
    if ticks == 0 {
        0.0
    } else {
        (count as f64 * 1e6 / ticks as f64 * 10.0).round() / 10.0
    }
}

/// How many values of `h` exceed `limit_ns`.
fn count_above(h: &Histogram<u64>, limit_ns: u64) -> u64 {
    h.iter_recorded().filter(|v| v.value_iterated_to() > limit_ns).map(|v| v.count_at_value()).sum()
}

/// Everything measured for one strategy, as bench.json holds it; writes its plot and log.
fn strategy_report(
    plan: &Plan,
    strategy: &StrategyPlan,
    measured: StrategyMeasure,
    dma: Option<DmaLatencyGrant>,
) -> anyhow::Result<StrategyReport> {
    let StrategyMeasure { timer, transport, graph, pairs } = measured;
    let kind = strategy.kind;
    let hlog = graph.run_directory.join("histograms.hlog");
    let histogram = |stage: Stage| {
        graph
            .ledger
            .iter()
            .find(|(t, _)| t == stage.name())
            .map(|(_, h)| h)
            .ok_or_else(|| anyhow!("{} has no {}", hlog.display(), stage.name()))
    };
    let end_to_end = histogram(Stage::EndToEnd)?;
    let wake = histogram(Stage::PlantWakeLateness)?;
    let period_ns = (1e9 / f64::from(plan.rate)).round() as u64;
    let budget_ns = budget_ns(period_ns);
    let plant = &graph.plant;
    let ticks = plant.ticks;
    let ledger = &graph.monitor.ledger;
    let pooled = StrategyRatios {
        end_to_end_graph_over_transport_floor: Ratios::of(ledger.get(Stage::EndToEnd), &Percentiles::of(&transport.end_to_end)),
        plant_wake_lateness_graph_over_timer_floor: Ratios::of(ledger.get(Stage::PlantWakeLateness), &Percentiles::of(&timer.lateness)),
    };
    let slicing = slicing_report(plan, &graph, &pairs, pooled, budget_ns)?;
    let ratios = median_ratios(slicing.slices.iter());
    let (e2e_ratio, wake_ratio) = (ratios.end_to_end_graph_over_transport_floor, ratios.plant_wake_lateness_graph_over_timer_floor);
    let within = |ratio: Option<f64>, limit: f64| ratio.map(|r| r <= limit);
    let timer_beyond = count_above(&timer.lateness, budget_ns);
    let graph_beyond = count_above(wake, budget_ns);
    let bursts = miss_bursts(&graph.monitor.miss_ticks);
    // The misses neither a late plant nor the host explains (the monitor classes them, docs/architecture.md §5).
    let unexplained = plant.misses.saturating_sub(plant.platform_misses).saturating_sub(graph.monitor.host_misses);

    // The per-strategy histogram log (floors and graph, ns) and plot.
    let log_name = format!("{}.hlog", kind.name());
    let mut tagged: Vec<(String, &Histogram<u64>)> = vec![
        ("timer_floor".into(), &timer.lateness),
        ("transport_end_to_end".into(), &transport.end_to_end),
        ("transport_hop_plant_to_observer".into(), &transport.hops[0]),
        ("transport_hop_observer_to_controller".into(), &transport.hops[1]),
        ("transport_hop_controller_to_plant".into(), &transport.hops[2]),
        ("transport_plant_wake_lateness".into(), &transport.wake),
    ];
    tagged.extend(graph.ledger.iter().map(|(t, h)| (format!("graph_{t}"), h)));
    let refs: Vec<(&str, &Histogram<u64>)> = tagged.iter().map(|(t, h)| (t.as_str(), *h)).collect();
    let log_path = plan.out.join(&log_name);
    write_log(
        &log_path,
        &format!("Kestrel bench, strategy {}: floors and graph, ns", kind.name()),
        &refs,
        Duration::from_secs_f64(plan.duration),
    )
    .with_context(|| format!("cannot write {}", log_path.display()))?;
    let plot_name = format!("{}.png", kind.name());
    percentile_plot(
        &plan.out.join(&plot_name),
        &format!("kestrel bench: {} ({})", kind.name(), kind.description()),
        &[
            PercentileSeries { label: "timer floor: wake-up lateness".into(), points: percentile_points(&timer.lateness) },
            PercentileSeries { label: "graph: plant wake-up lateness".into(), points: percentile_points(wake) },
            PercentileSeries { label: "transport floor: end to end (3 hops)".into(), points: percentile_points(&transport.end_to_end) },
            PercentileSeries { label: "graph: end to end".into(), points: percentile_points(end_to_end) },
        ],
    )?;
    Ok(StrategyReport {
        name: kind,
        description: kind.description().to_string(),
        wait: kind.wait(),
        fly_placement: strategy.fly_placement.clone(),
        fly_priority: strategy.fly_priority.clone(),
        cpu_dma_latency: dma,
        timer_floor: TimerFloorReport {
            wake_lateness: PercentilesUs::of_histogram(&timer.lateness),
            beyond_budget: timer_beyond,
            beyond_budget_per_million: per_million(timer_beyond, timer.lateness.len()),
            granted: timer.granted,
        },
        transport_floor: TransportFloorReport {
            end_to_end: PercentilesUs::of_histogram(&transport.end_to_end),
            hop_plant_to_observer: PercentilesUs::of_histogram(&transport.hops[0]),
            hop_observer_to_controller: PercentilesUs::of_histogram(&transport.hops[1]),
            hop_controller_to_plant: PercentilesUs::of_histogram(&transport.hops[2]),
            plant_wake_lateness: PercentilesUs::of_histogram(&transport.wake),
            misses: transport.misses,
            misses_per_million: per_million(transport.misses, transport.ticks),
            stale_replies: transport.stale_replies,
            granted: transport.granted,
            namespace_leftovers: transport.leftovers,
        },
        graph: GraphReport {
            run_directory: graph.run_directory.clone(),
            ticks,
            ledger: Stage::ALL.into_iter().map(|stage| (stage, PercentilesUs::of(ledger.get(stage)))).collect(),
            misses: Misses {
                total: plant.misses,
                platform: plant.platform_misses,
                host: graph.monitor.host_misses,
                runtime: unexplained,
                total_per_million: per_million(plant.misses, ticks),
                platform_per_million: per_million(plant.platform_misses, ticks),
                host_per_million: per_million(graph.monitor.host_misses, ticks),
                runtime_per_million: per_million(unexplained, ticks),
            },
            wake_beyond_budget: graph_beyond,
            miss_bursts_per_million: per_million(bursts.len() as u64, ticks),
            miss_bursts: bursts,
            divergence: plant.divergence.clone(),
            failover_misses: GRAPH_FAILOVER_MISSES,
            truth_digest: plant.truth_digest.clone(),
            granted: graph.report.placement.clone(),
            namespace_leftovers: graph.report.namespace_leftovers.clone(),
            deaths: graph.report.deaths.clone(),
            monitor_dropped: graph.monitor.dropped.total(),
            unexplained_runtime_misses: unexplained,
            unexplained: graph.monitor.unexplained.clone(),
            host_noise: graph.monitor.host_noise.clone(),
        },
        ratios,
        slicing: Some(slicing),
        targets: Targets {
            end_to_end_p50_within_1_3x_of_transport_floor: within(e2e_ratio.p50, 1.3),
            end_to_end_p99_within_1_5x_of_transport_floor: within(e2e_ratio.p99, 1.5),
            plant_wake_p99_within_1_2x_of_timer_floor: within(wake_ratio.p99, 1.2),
            zero_runtime_misses: unexplained == 0,
            platform_misses_matched_by_timer_floor_delays: plant.platform_misses == 0 || timer_beyond > 0,
        },
        histogram_log: log_name,
        plot: plot_name,
    })
}

/// The slice pairs of one strategy: each pair's figures and ratios, whether a host burst
/// spoiled it, and the medians and spreads over all pairs and over the clean ones.
fn slicing_report(
    plan: &Plan,
    graph: &GraphRun,
    pairs: &[PairMeasure],
    pooled: StrategyRatios,
    budget_ns: u64,
) -> anyhow::Result<SlicingReport> {
    let mut slices = Vec::new();
    for pair in pairs {
        let Some(slice) = graph.monitor.slices.iter().find(|s| s.first_tick == pair.first_tick) else {
            bail!(
                "the graph's monitor has no slice from tick {} (its slices: {:?})",
                pair.first_tick,
                graph.monitor.slices.iter().map(|s| s.first_tick).collect::<Vec<_>>()
            );
        };
        let (timer, e2e, wake) =
            (Percentiles::of(&pair.timer.lateness), Percentiles::of(&pair.transport.end_to_end), Percentiles::of(&pair.transport.wake));
        let ratios = StrategyRatios {
            end_to_end_graph_over_transport_floor: Ratios::of(slice.ledger.get(Stage::EndToEnd), &e2e),
            plant_wake_lateness_graph_over_timer_floor: Ratios::of(slice.ledger.get(Stage::PlantWakeLateness), &timer),
        };
        let mut spoiled_by = Vec::new();
        let steal = pair.steal_ms;
        for (what, ms) in [("timer floor", steal.timer_floor), ("transport floor", steal.transport_floor), ("graph", steal.graph)] {
            if let Some(ms) = ms.filter(|&ms| ms > 0.0) {
                spoiled_by.push(format!("steal of {ms} ms on the plant's core during the {what}'s slice"));
            }
        }
        for (what, max) in [("timer floor", timer.max), ("transport floor's plant end", wake.max)] {
            if max > budget_ns {
                spoiled_by.push(format!("the {what} woke {} µs late (the budget is {} µs)", us(max), us(budget_ns)));
            }
        }
        slices.push(SlicePair {
            first_tick: pair.first_tick,
            ticks: pair.ticks,
            graph_ticks: slice.ticks,
            timer_floor_wake_lateness: PercentilesUs::of(&timer),
            transport_floor_end_to_end: PercentilesUs::of(&e2e),
            transport_floor_wake_lateness: PercentilesUs::of(&wake),
            graph_plant_wake_lateness: PercentilesUs::of(slice.ledger.get(Stage::PlantWakeLateness)),
            graph_end_to_end: PercentilesUs::of(slice.ledger.get(Stage::EndToEnd)),
            graph_misses: slice.misses,
            graph_platform_misses: slice.platform_misses,
            ratios,
            steal_ms: steal,
            spoiled_by,
        });
    }
    let clean = || slices.iter().filter(|p| p.spoiled_by.is_empty());
    let clean_count = clean().count();
    Ok(SlicingReport {
        slice_s: plan.slice,
        pairs: slices.len() as u64,
        spoiled_pairs: (slices.len() - clean_count) as u64,
        spoiled_rule: SPOILED_RULE.to_string(),
        graph_pauses: graph.plant.pauses,
        graph_paused_s: (graph.plant.paused_s * 1000.0).round() / 1000.0,
        pooled_ratios: pooled,
        clean_ratios: (clean_count > 0).then(|| median_ratios(clean())),
        spread: RatioSpreads::of(slices.iter()),
        clean_spread: RatioSpreads::of(clean()),
        slices,
    })
}

/// The graph's tails as the slice pairs saw them: the medians over the pairs of its plant
/// wake-up p99 and its end-to-end p99, µs (a report without slices: the whole flight's).
fn graph_tails(s: &StrategyReport) -> (f64, f64) {
    match s.slicing.as_ref().filter(|slicing| !slicing.slices.is_empty()) {
        Some(slicing) => {
            let median = |f: fn(&SlicePair) -> f64| quantile(&sorted(slicing.slices.iter().map(f)), 0.5).unwrap_or(f64::NAN);
            (median(|p| p.graph_plant_wake_lateness.p99), median(|p| p.graph_end_to_end.p99))
        }
        None => (s.graph.ledger(Stage::PlantWakeLateness).p99, s.graph.ledger(Stage::EndToEnd).p99),
    }
}

/// The rule [`recommend`] applies, in words (bench.json and bench.txt say it).
pub const RECOMMENDATION_RULE: &str = "a strategy whose graph starved someone (the monitor dropped samples, a process was lost) is out; then the fewest miss bursts (misses at most 20 ticks apart), strategies within two Poisson standard deviations of the fewest tied; among the tied the default stays unless another beats it on both tails, the medians over the slice pairs of the graph's plant wake-up p99 and end-to-end p99, the best of those by end-to-end p99 then; if the default is not among the tied, the tied one with the lowest end-to-end p99";

/// The strategy these measurements support as the default (docs/architecture.md §5: the default is to
/// be chosen by measurement).
///
/// Starvation first: a polling strategy that takes the core from a process it shares it with
/// shows as samples the monitor never received. Then miss bursts: the misses of one burst are
/// not independent. One host preemption of 10 ms makes about ten misses whatever the strategy,
/// so in a 60 s run the miss count is decided by which strategy's minute the host's longest
/// stall fell into; how often the loop is hit is what a strategy changes. Burst counts are
/// Poisson: a strategy whose bursts exceed the fewest by no more than two standard deviations
/// (2 √(a + b)) is tied with it. Among the tied the current default stays unless another beats
/// it on both tails, as medians over the slice pairs, which a burst in one slice does not move
/// (a change of default needs evidence).
fn recommend(strategies: &[StrategyReport]) -> Option<Recommendation> {
    let ticks = |s: &StrategyReport| s.graph.ticks.max(1) as f64;
    let bursts = |s: &StrategyReport| s.graph.miss_bursts.len() as f64;
    let starved = |s: &StrategyReport| s.graph.monitor_dropped > 0 || !s.graph.deaths.is_empty();
    let fit: Vec<&StrategyReport> = strategies.iter().filter(|s| !starved(s)).collect();
    // When every strategy starved someone, none is better for it: all are judged.
    let judged: Vec<&StrategyReport> = if fit.is_empty() { strategies.iter().collect() } else { fit };
    let reference_ticks = judged.iter().map(|s| ticks(s)).reduce(f64::max)?;
    // Bursts scaled to the longest flight, so that a shorter one is not favoured.
    let scaled = |s: &StrategyReport| bursts(s) * reference_ticks / ticks(s);
    let fewest = judged.iter().map(|s| scaled(s)).fold(f64::INFINITY, f64::min);
    let tied: Vec<&StrategyReport> = judged.iter().copied().filter(|s| scaled(s) - fewest <= 2.0 * (scaled(s) + fewest).sqrt()).collect();
    fn lowest_e2e<'a>(among: &[&'a StrategyReport]) -> Option<&'a StrategyReport> {
        among.iter().copied().min_by(|a, b| graph_tails(a).1.total_cmp(&graph_tails(b).1))
    }
    let default = tied.iter().copied().find(|s| s.name == StrategyKind::Default);
    let (best, why) = match default {
        Some(default) => {
            let (wake, end) = graph_tails(default);
            let better: Vec<&StrategyReport> = tied.iter().copied().filter(|s| graph_tails(s).0 < wake && graph_tails(s).1 < end).collect();
            match lowest_e2e(&better) {
                Some(best) => {
                    let (w, e) = graph_tails(best);
                    (best, format!("{} is tied with the default on miss bursts and beats it on both tails: wake-up p99 {w} µs against {wake} µs, end to end p99 {e} µs against {end} µs (medians over the slice pairs)", best.name.name()))
                }
                None => (default, format!("no strategy tied with the default on miss bursts beats its tails (wake-up p99 {wake} µs, end to end p99 {end} µs, medians over the slice pairs) on both: the default stays")),
            }
        }
        None => {
            let best = lowest_e2e(&tied)?;
            (best, format!("the default has more miss bursts than {} beyond two Poisson standard deviations; of the tied, {} has the lowest end to end p99", tied.iter().map(|s| s.name.name()).collect::<Vec<_>>().join(", "), best.name.name()))
        }
    };
    let starved_names: Vec<&str> = strategies.iter().filter(|s| starved(s)).map(|s| s.name.name()).collect();
    let why = if starved_names.is_empty() { why } else { format!("{why}; out for starving someone: {}", starved_names.join(", ")) };
    let (wake_p99, end_p99) = graph_tails(best);
    Some(Recommendation {
        strategy: best.name,
        rule: RECOMMENDATION_RULE.into(),
        tied: tied.iter().map(|s| s.name).collect(),
        miss_bursts: best.graph.miss_bursts.len() as u64,
        misses_per_million: best.graph.misses.total_per_million,
        runtime_misses_per_million: best.graph.misses.runtime_per_million,
        end_to_end_p99_us: end_p99,
        plant_wake_p99_us: Some(wake_p99),
        why: Some(why),
    })
}

// ---------------------------------------------------------------------------------------------
// bench.txt, and the completeness check
// ---------------------------------------------------------------------------------------------

fn row(name: &str, s: &PercentilesUs) -> String {
    format!("  {name:<46}{:>9}{:>10.1}{:>10.1}{:>10.1}{:>10.1}{:>10.1}\n", s.count, s.p50, s.p99, s.p99_9, s.p99_99, s.max)
}

/// What `/dev/cpu_dma_latency` granted, as a line of bench.txt.
fn dma_text(dma: &DmaLatencyGrant) -> String {
    let mut text = format!("requested {} µs", dma.requested_us);
    match (dma.read_back_us, &dma.read_back) {
        (Some(us), _) => text += &format!(", read back {us} µs"),
        (None, Some(why)) => text += &format!(", not read back: {why}"),
        (None, None) => {}
    }
    if let Some(why) = &dma.refused {
        text += &format!("; refused: {why}");
    }
    text
}

/// docs/architecture.md §5's targets of one strategy as a table: each target, met or not
/// (or undefined, where a floor had no samples to divide by).
fn targets_table(targets: &Targets) -> Table {
    let verdict = |met: Option<bool>| match met {
        Some(true) => "met".to_string(),
        Some(false) => "NOT met".to_string(),
        None => "undefined (a floor without samples)".to_string(),
    };
    let mut table = Table::new("  targets (docs/architecture.md §5)", &["verdict"]);
    for (target, met) in [
        ("graph end to end p50 within 1.3 x the transport floor's", targets.end_to_end_p50_within_1_3x_of_transport_floor),
        ("graph end to end p99 within 1.5 x the transport floor's", targets.end_to_end_p99_within_1_5x_of_transport_floor),
        ("plant wake-up p99 within 1.2 x the timer floor's", targets.plant_wake_p99_within_1_2x_of_timer_floor),
        ("no unexplained runtime miss (each explained by the platform or the host)", Some(targets.zero_runtime_misses)),
        ("platform misses matched by timer-floor delays", Some(targets.platform_misses_matched_by_timer_floor_delays)),
    ] {
        table.row(vec![target.to_string(), verdict(met)]);
    }
    table
}

/// The recommended default and its figures, as lines of bench.txt.
fn recommendation_text(recommendation: Option<&Recommendation>) -> String {
    let Some(r) = recommendation else { return "the default these measurements support: none (no strategy was measured)\n".into() };
    let tied: Vec<&str> = r.tied.iter().map(|k| k.name()).collect();
    let mut text = format!(
        "the default these measurements support: {}\n  tied on miss bursts: {}\n  its graph: {} miss bursts, {:?} misses per million ticks ({:?} runtime), end to end p99 {} µs\n",
        r.strategy.name(),
        tied.join(", "),
        r.miss_bursts,
        r.misses_per_million,
        r.runtime_misses_per_million,
        r.end_to_end_p99_us,
    );
    if let Some(why) = &r.why {
        text += &format!("  why: {why}\n");
    }
    text + &format!("  rule: {}\n", r.rule)
}

/// A strategy's slice pairs as lines of bench.txt: how many, how many spoiled and why, the
/// spread of each ratio over all pairs and over the clean ones, then a row per pair.
fn slicing_text(slicing: &SlicingReport) -> String {
    let spread = |s: &Spread| match (s.median, s.q1, s.q3, s.min, s.max) {
        (Some(median), Some(q1), Some(q3), Some(min), Some(max)) => {
            format!("{median:.3} (quartiles {q1:.3}-{q3:.3}, range {min:.3}-{max:.3}, {} pairs)", s.pairs)
        }
        _ => "- (no pair)".into(),
    };
    let mut out = format!(
        "  slices: {} pairs of {} s, {} spoiled by a host burst; the graph paused {} times, {:.1} s in all (no tick counted for it)\n",
        slicing.pairs, slicing.slice_s, slicing.spoiled_pairs, slicing.graph_pauses, slicing.graph_paused_s
    );
    for (name, all, clean) in [
        ("plant wake-up p99 / timer floor", &slicing.spread.plant_wake_p99, &slicing.clean_spread.plant_wake_p99),
        ("end to end p50 / transport floor", &slicing.spread.end_to_end_p50, &slicing.clean_spread.end_to_end_p50),
        ("end to end p99 / transport floor", &slicing.spread.end_to_end_p99, &slicing.clean_spread.end_to_end_p99),
    ] {
        out += &format!("    {name}: all pairs {}; clean pairs {}\n", spread(all), spread(clean));
    }
    out += &format!(
        "    {:<6}{:>8}{:>10}{:>10}{:>8}{:>10}{:>10}{:>10}{:>10}{:>8}{:>8}{:>7}  {}\n",
        "pair",
        "ticks",
        "timer p99",
        "wake p99",
        "ratio",
        "floor p50",
        "e2e p50",
        "floor p99",
        "e2e p99",
        "ratio",
        "ratio",
        "misses",
        "spoiled by"
    );
    let fmt = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.2}"));
    for (i, p) in slicing.slices.iter().enumerate() {
        let (wake, e2e) = (&p.ratios.plant_wake_lateness_graph_over_timer_floor, &p.ratios.end_to_end_graph_over_transport_floor);
        out += &format!(
            "    {:<6}{:>8}{:>10.1}{:>10.1}{:>8}{:>10.1}{:>10.1}{:>10.1}{:>10.1}{:>8}{:>8}{:>7}  {}\n",
            i + 1,
            p.ticks,
            p.timer_floor_wake_lateness.p99,
            p.graph_plant_wake_lateness.p99,
            fmt(wake.p99),
            p.transport_floor_end_to_end.p50,
            p.graph_end_to_end.p50,
            p.transport_floor_end_to_end.p99,
            p.graph_end_to_end.p99,
            fmt(e2e.p50),
            fmt(e2e.p99),
            p.graph_misses,
            if p.spoiled_by.is_empty() { "-".to_string() } else { p.spoiled_by.join("; ") }
        );
    }
    out += &format!("    spoiled: {}\n", slicing.spoiled_rule);
    out
}

/// The same figures as bench.json, as a table per strategy. Rates and per-million figures are
/// shown as bench.json writes them (`{:?}` keeps the decimal point of whole numbers: 0.0, 50.0).
fn render(bench: &BenchReport) -> String {
    let mut out = String::new();
    let env = &bench.environment;
    out += &format!(
        "kestrel bench: {:?} s per measurement at {} Hz, load {}\nmachine: {} ({} cores), kernel {}, preemption {}, HZ {}, governor {}, idle driver {}, isolated cores {}, default timer slack {} ns, sched_rt_runtime_us {}\n",
        bench.duration_s, bench.rate_hz, bench.load.kind(),
        env.cpu_model, env.cores, env.kernel, env.preemption, env.hz, env.governor,
        env.cpuidle_driver, env.isolated_cores, env.timer_slack_ns, env.sched_rt_runtime_us,
    );
    for s in &bench.strategies {
        out += &format!("\n== {} ({}), wait = {}\n", s.name.name(), s.description, s.wait.name());
        if let Some(dma) = &s.cpu_dma_latency {
            out += &format!("  /dev/cpu_dma_latency: {}\n", dma_text(dma));
        }
        let granted = |g: Option<&Granted>| match g {
            Some(g) => format!(
                "{} {} cores [{}] memory {}",
                g.policy,
                g.priority,
                g.cores.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(","),
                if g.memory_locked { "locked" } else { "not locked" }
            ),
            None => "?".to_string(),
        };
        out += &format!(
            "  granted: timer floor {}; graph plant {}\n",
            granted(Some(&s.timer_floor.granted)),
            granted(s.graph.granted.get(Role::Plant.name()))
        );
        out +=
            &format!("  {:<46}{:>9}{:>10}{:>10}{:>10}{:>10}{:>10}\n", "distribution (µs)", "count", "p50", "p99", "p99.9", "p99.99", "max");
        let (floor, graph) = (&s.transport_floor, &s.graph);
        out += &row("timer floor: wake-up lateness", &s.timer_floor.wake_lateness);
        out += &row("graph: plant wake-up lateness", &graph.ledger(Stage::PlantWakeLateness));
        out += &row("transport floor: end to end", &floor.end_to_end);
        out += &row("graph: end to end", &graph.ledger(Stage::EndToEnd));
        for (floor_hop, stage) in [
            (&floor.hop_plant_to_observer, Stage::HopPlantToObserver),
            (&floor.hop_observer_to_controller, Stage::HopObserverToController),
            (&floor.hop_controller_to_plant, Stage::HopControllerToPlant),
        ] {
            out += &row(&format!("transport floor: {}", stage.name()), floor_hop);
            out += &row(&format!("graph: {}", stage.name()), &graph.ledger(stage));
        }
        for stage in [Stage::StagePlant, Stage::StageObserver, Stage::StageController, Stage::DataAge, Stage::MonitorLag] {
            out += &row(&format!("graph: {}", stage.name()), &graph.ledger(stage));
        }
        let fmt = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.3}"));
        let (e2e, wake) = (&s.ratios.end_to_end_graph_over_transport_floor, &s.ratios.plant_wake_lateness_graph_over_timer_floor);
        out += &format!(
            "  ratios graph/floor (medians over the slice pairs): end to end p50 {} p99 {} p99.9 {} max {}; plant wake-up p50 {} p99 {} p99.9 {} max {}\n",
            fmt(e2e.p50),
            fmt(e2e.p99),
            fmt(e2e.p99_9),
            fmt(e2e.max),
            fmt(wake.p50),
            fmt(wake.p99),
            fmt(wake.p99_9),
            fmt(wake.max),
        );
        if let Some(slicing) = &s.slicing {
            out += &slicing_text(slicing);
        }
        let m = &graph.misses;
        out += &format!(
            "  misses per million: graph {:?} (platform {:?}, host {:?}, runtime {:?}; {} of {} ticks); transport floor {:?}; timer floor wake-ups beyond the budget {:?}\n",
            m.total_per_million, m.platform_per_million, m.host_per_million, m.runtime_per_million, m.total, graph.ticks,
            floor.misses_per_million, s.timer_floor.beyond_budget_per_million,
        );
        out += &match &graph.host_noise.why_not {
            Some(why) => format!("  host noise not measured ({why}): every miss but the platform's counts as runtime\n"),
            None => format!(
                "  host noise measured on {}; unexplained runtime misses: {}\n",
                graph.host_noise.placement.as_deref().unwrap_or("the plant's core"),
                graph.unexplained_runtime_misses
            ),
        };
        for u in &graph.unexplained {
            out += &format!("    {}\n", crate::flight::text::unexplained_line(u));
        }
        let bursts: Vec<String> = graph.miss_bursts.iter().map(|b| format!("{}@{}", b.misses, b.first_tick)).collect();
        out += &format!(
            "  graph miss bursts: {} ({:?} per million ticks; misses@first tick: {})\n",
            bursts.len(),
            graph.miss_bursts_per_million,
            if bursts.is_empty() { "none".into() } else { bursts.join(" ") }
        );
        if let Some(d) = &graph.divergence {
            out += &format!("  the flight diverged at tick {} (t = {} s): {}\n", d.tick, d.time, d.cause);
        }
        out += &targets_table(&s.targets).to_text();
    }
    out += "\n";
    out += &recommendation_text(bench.recommended_default.as_ref());
    out
}

/// What the smoke run asserts (never a timing): every distribution has samples, every file
/// exists, no shared memory is left. That every figure is there is the type's to say: bench.json
/// has been read back as a [`BenchReport`].
fn validate(bench: &BenchReport, out: &Path) -> anyhow::Result<()> {
    if bench.strategies.is_empty() {
        bail!("bench.json has no strategy");
    }
    for s in &bench.strategies {
        let name = s.name.name();
        let counts = [
            ("timer_floor.wake_lateness", s.timer_floor.wake_lateness),
            ("transport_floor.end_to_end", s.transport_floor.end_to_end),
            ("graph.ledger.end_to_end", s.graph.ledger(Stage::EndToEnd)),
            ("graph.ledger.plant_wake_lateness", s.graph.ledger(Stage::PlantWakeLateness)),
        ];
        for (key, summary) in counts {
            if summary.count == 0 {
                bail!("strategy {name}: {key} has no samples");
            }
        }
        for file in [&s.histogram_log, &s.plot] {
            let path = out.join(file);
            if !path.is_file() || std::fs::metadata(&path)?.len() == 0 {
                bail!("strategy {name}: {} was not written", path.display());
            }
        }
        // The slices: one pair per slice planned (unless the flight ended early), one pause of
        // the graph before each, and every graph tick in exactly one slice.
        let slicing = s.slicing.as_ref().ok_or_else(|| anyhow!("strategy {name}: no slices"))?;
        let planned = (bench.ticks_per_measurement as f64 / (slicing.slice_s * f64::from(bench.rate_hz)).round()).ceil() as u64;
        if s.graph.divergence.is_none() && slicing.pairs != planned {
            bail!("strategy {name}: {} slice pairs, {planned} planned", slicing.pairs);
        }
        if slicing.graph_pauses != slicing.pairs {
            bail!("strategy {name}: the graph paused {} times for {} slice pairs", slicing.graph_pauses, slicing.pairs);
        }
        let sliced: u64 = slicing.slices.iter().map(|p| p.graph_ticks).sum();
        if sliced != s.graph.ticks {
            bail!("strategy {name}: the slices hold {sliced} graph ticks, the graph flew {}", s.graph.ticks);
        }
        for (what, leftovers) in [("transport floor", &s.transport_floor.namespace_leftovers), ("graph", &s.graph.namespace_leftovers)] {
            if !leftovers.is_empty() {
                bail!("strategy {name}: the {what} left shared memory in /dev/shm: {}", leftovers.join(", "));
            }
        }
    }
    Ok(())
}

/// Run `kestrel bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.priority.is_some() && !(args.faults || args.remote) {
        bail!("--priority is for --faults and --remote; the bench's strategies set their own placement");
    }
    if args.faults {
        return crate::fault_bench::run(args.trials, args.priority.as_deref(), &args.out);
    }
    let plan = plan(&args)?;
    std::fs::create_dir_all(&plan.out).with_context(|| format!("cannot create --out directory {}", plan.out.display()))?;
    let environment = Environment::capture();
    let other_core = plan.cores.get(1).copied();
    // The bench's own thread is not pinned: a child inherits its parent's affinity, and the
    // graph's default placement was derived from the cores this process may use. It sleeps
    // while each measurement runs.
    let started = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    say!(
        "kestrel bench: {} strategies x 3 measurements of {} s at {} Hz in slices of {} s, into {}",
        plan.strategies.len(),
        plan.duration,
        plan.rate,
        plan.slice_ticks as f64 / f64::from(plan.rate),
        plan.out.display()
    );
    let mut strategies = Vec::new();
    for strategy in &plan.strategies {
        let kind = strategy.kind;
        let dir = plan.out.join(kind.name());
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let _load = (plan.load == LoadKind::Cpu).then(|| other_core.map(CpuLoad::start)).flatten();
        let dma = (kind == StrategyKind::DmaLatency).then(DmaLatencyHold::hold);
        say!("{}: graph (flight library, realtime s1) interleaved with the floors, {} slices", kind.name(), plan.slices().len());
        let measured = measure(&plan, strategy, &dir)?;
        let report = strategy_report(&plan, strategy, measured, dma.as_ref().map(|d| d.granted.clone()))?;
        drop(dma);
        strategies.push(report);
    }
    let bench = BenchReport {
        command: format!(
            "kestrel bench --duration {} --slice {} --rate {} --strategies {} --load {} --out {}",
            args.duration,
            args.slice,
            args.rate,
            args.strategies.iter().map(|k| k.name()).collect::<Vec<_>>().join(","),
            args.load.name(),
            args.out.display()
        ),
        started_unix_s: started,
        duration_s: plan.duration,
        rate_hz: plan.rate,
        ticks_per_measurement: plan.ticks,
        budget_us: us(budget_ns((1e9 / f64::from(plan.rate)).round() as u64)),
        load: match plan.load {
            LoadKind::Cpu => LoadReport::Cpu {
                core: other_core,
                duty: LOAD_ON.as_secs_f64() / (LOAD_ON + LOAD_OFF).as_secs_f64(),
                period_ms: (LOAD_ON + LOAD_OFF).as_millis() as u64,
            },
            LoadKind::None => LoadReport::None,
        },
        environment,
        recommended_default: recommend(&strategies),
        strategies,
    };
    let json_path = plan.out.join("bench.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&bench)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    // Everything after this reads bench.json back, with the type that wrote it: what the text,
    // the plots and the check show is what the file holds.
    let text = std::fs::read_to_string(&json_path).with_context(|| format!("cannot read {}", json_path.display()))?;
    let bench_read: BenchReport =
        serde_json::from_str(&text).with_context(|| format!("{} does not read back as a bench report", json_path.display()))?;
    if bench_read != bench {
        bail!("{} does not read back as it was written", json_path.display());
    }
    let text = render(&bench_read);
    std::fs::write(plan.out.join("bench.txt"), &text)?;
    // Graph end to end of every strategy against the first strategy's floors, in one figure.
    let mut series = Vec::new();
    for s in &bench_read.strategies {
        let name = s.name.name();
        let path = plan.out.join(&s.histogram_log);
        let mut logs = read_log(&path)?;
        if series.is_empty() {
            series.push(PercentileSeries {
                label: format!("transport floor ({name})"),
                points: percentile_points(&take(&mut logs, "transport_end_to_end", &path)?),
            });
            series.push(PercentileSeries {
                label: format!("timer floor ({name})"),
                points: percentile_points(&take(&mut logs, "timer_floor", &path)?),
            });
        }
        series.push(PercentileSeries {
            label: format!("graph end to end: {name}"),
            points: percentile_points(&take(&mut logs, "graph_end_to_end", &path)?),
        });
    }
    percentile_plot(&plan.out.join("percentiles.png"), "kestrel bench: graph end to end by strategy, and the floors", &series)?;
    say_text!("{text}");
    validate(&bench_read, &plan.out)?;
    if !plan.out.join("percentiles.png").is_file() {
        bail!("percentiles.png was not written");
    }
    say!("bench directory: {}", plan.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One name per strategy wherever it appears: on the command line (clap), in bench.json
    /// (serde) and in file names (`name`).
    #[test]
    fn a_strategy_has_one_name() {
        for kind in StrategyKind::ALL {
            assert_eq!(kind.to_possible_value().expect("not skipped").get_name(), kind.name());
            assert_eq!(serde_json::to_string(&kind).expect("serialises"), format!("\"{}\"", kind.name()));
        }
        for load in [LoadKind::None, LoadKind::Cpu] {
            assert_eq!(load.to_possible_value().expect("not skipped").get_name(), load.name());
        }
    }

    /// bench.txt holds no JSON: the published bench.json files, rendered, show their targets,
    /// grants and recommendation as lines and tables.
    #[test]
    fn bench_text_renders_the_published_reports_without_json() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/benchmarks");
        let mut rendered = 0;
        for entry in std::fs::read_dir(&docs).expect("docs/benchmarks").flatten() {
            let path = entry.path().join("bench.json");
            let Ok(json) = std::fs::read_to_string(&path) else { continue };
            let bench: BenchReport = serde_json::from_str(&json).expect("a bench report");
            let text = render(&bench);
            for blob in ["{", "}", "\":"] {
                assert!(!text.contains(blob), "{}: {blob:?} in bench.txt:\n{text}", path.display());
            }
            assert_eq!(text.matches("targets (docs/architecture.md §5)").count(), bench.strategies.len(), "{text}");
            assert!(text.contains("graph end to end p99 within 1.5 x the transport floor's"), "{text}");
            let recommended = bench.recommended_default.as_ref().expect("a recommendation");
            assert!(text.contains(&format!("the default these measurements support: {}\n", recommended.strategy.name())), "{text}");
            rendered += 1;
        }
        assert!(rendered > 0, "no bench.json under {}", docs.display());
    }

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: BenchArgs,
    }

    #[test]
    fn strategies_are_a_comma_separated_list_every_one_by_default() {
        use clap::Parser;
        let parse =
            |args: &[&str]| Cli::try_parse_from(std::iter::once("bench").chain(args.iter().copied())).map(|cli| cli.args.strategies);
        assert_eq!(parse(&[]).expect("no flag"), StrategyKind::ALL);
        assert_eq!(parse(&["--strategies", "busy,cross-core"]).expect("two"), [StrategyKind::Busy, StrategyKind::CrossCore]);
        assert!(parse(&["--strategies", "default,spin"]).is_err());
    }
}
