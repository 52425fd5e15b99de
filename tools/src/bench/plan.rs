//! `kestrel bench`'s flags ([`BenchArgs`]: the strategies and placements, the load), and the
//! plan they make: every flag checked before anything starts, each strategy's placement
//! resolved, the measurements cut into slices.

use std::path::PathBuf;

use anyhow::bail;
use clap::{Args, ValueEnum};
use runtime::channel::WaitStrategy;
use runtime::placement::{available_cores, GraphPlacement};
use serde::{Deserialize, Serialize};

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
    /// A controller program of one's own (a Python law: `--controller-exec v/bin/python
    /// --controller-arg examples/python/pd.py`) flown beside the built-in controller's graph in
    /// the same interleaved slices, as a second realtime flight with the same placement: the two
    /// controllers' stage times, end to end and unexplained misses side by side.
    #[arg(long, value_name = "PATH", conflicts_with_all = ["faults", "inprocess", "lockstep", "remote", "soak"])]
    pub controller_exec: Option<PathBuf>,
    /// An argument for --controller-exec (repeatable, in order).
    #[arg(long, value_name = "ARG", allow_hyphen_values = true, requires = "controller_exec")]
    pub controller_arg: Vec<String>,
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
    /// Poll and yield up to 200 µs, then sleep on the doorbell (`[runtime] wait = "hybrid"`), on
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
    pub(super) fn short_name(self) -> char {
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
            StrategyKind::Hybrid => "poll and yield up to 200 µs, then sleep on the doorbell; same core, normal scheduler, memory locked",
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
pub(super) struct StrategyPlan {
    pub(super) kind: StrategyKind,
    pub(super) placement: GraphPlacement,
    pub(super) fly_placement: Option<String>,
    pub(super) fly_priority: Option<String>,
}

/// Every flag checked before anything starts: one message naming the flag, the value and what
/// is allowed.
pub(super) struct Plan {
    pub(super) duration: f64,
    pub(super) rate: u32,
    pub(super) ticks: u64,
    /// Seconds of a slice as asked, and ticks of every slice but the last.
    pub(super) slice: f64,
    pub(super) slice_ticks: u64,
    pub(super) strategies: Vec<StrategyPlan>,
    pub(super) load: LoadKind,
    pub(super) cores: Vec<usize>,
    pub(super) out: PathBuf,
    /// `--controller-exec` and its arguments: the program flown beside the built-in controller.
    pub(super) contender: Option<Vec<String>>,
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

pub(super) fn plan(args: &BenchArgs) -> anyhow::Result<Plan> {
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
    let contender = match &args.controller_exec {
        Some(path) => {
            let mut argv = vec![crate::fly::resolve_executable("--controller-exec", &path.display().to_string())?.display().to_string()];
            argv.extend(args.controller_arg.iter().cloned());
            Some(argv)
        }
        None => None,
    };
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
        contender,
    })
}

/// `--slice`'s default: a few seconds, so that a 60 s run has 12 pairs to take medians over,
/// each slice long enough (5,000 ticks at 1 kHz) for its p99 to be the 50th-largest value.
pub const DEFAULT_SLICE_S: f64 = 5.0;

impl Plan {
    /// The slices' lengths in ticks, in order: all `slice_ticks` but the last, which takes the
    /// rest.
    pub(super) fn slices(&self) -> Vec<u64> {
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
