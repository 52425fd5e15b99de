//! `kestrel bench`: Kestrel's loop against the machine's own floor, in one run (docs/architecture.md §5;
//! measured on the development machines).
//!
//! For each waiting strategy and placement asked for, four measurements of `--duration`
//! seconds each, interleaved in slices of `--slice` seconds (docs/architecture.md §5, "the
//! interleaved bench"): timer floor, transport floor, machine floor, graph, timer floor, ...,
//! with the same placement and priority, so that a burst of host noise lands beside
//! both sides of a ratio rather than in one measurement's window:
//!
//! 1. the **timer floor**: a bare periodic `clock_nanosleep` loop on the plant's core and
//!    priority (`kestrel bench-role timer`), its wake-up lateness;
//! 2. the **transport floor**: a bare three-hop ping-pong over Kestrel's channels (iceoryx2
//!    payloads, doorbell wake-ups) between three processes placed as plant, observer and
//!    controller, with the graph's messages and waiting strategy
//!    (`kestrel bench-role transport-*`, a namespace of its own, removed afterwards);
//! 3. the **machine floor** ([`machine`]): the same chain through anonymous shared memory,
//!    woken by a futex, an eventfd or a unix datagram in turn, no iceoryx2 in it;
//! 4. the **graph**: a realtime `s1` flight flown by the flight library (`kestrel::flight`) in
//!    a run directory of its own, whose typed [`FlightReport`](crate::flight::FlightReport) and `histograms.hlog` give every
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

pub mod faults;
mod figures;
mod floors;
mod load;
pub mod loops;
mod machine;
mod measure;
mod plan;
mod process;
mod recommend;
pub mod remote;
mod render;
mod report;
pub mod role;
pub mod soak;
mod stats;
mod validate;

use anyhow::{bail, Context};
use runtime::ledger::read_log;
use runtime::pipeline::budget_ns;
use runtime::placement::Environment;

use self::figures::strategy_report;
use self::floors::take;
pub(crate) use self::floors::{transport_floor, FloorSpec};
use self::load::{CpuLoad, DmaLatencyHold, LOAD_OFF, LOAD_ON};
use self::measure::measure;
pub(crate) use self::measure::GRAPH_FAILOVER_MISSES;
use self::plan::plan;
pub use self::plan::{check_duration_and_rate, BenchArgs, LoadKind, StrategyKind, DEFAULT_SLICE_S, SLOWEST_RATE_HZ};
use self::recommend::recommend;
pub use self::recommend::RECOMMENDATION_RULE;
use self::render::render;
pub use self::report::{
    BenchReport, ContenderReport, ContenderTargets, DmaLatencyGrant, GraphReport, LoadReport, MissBurst, Misses, PercentilesUs,
    RatioSpreads, Ratios, Recommendation, SlicePair, SliceSteal, SlicingReport, Spread, StrategyRatios, StrategyReport, Targets,
    TimerFloorReport, TransportFloorReport, TransportGranted, SPOILED_RULE,
};
use self::stats::us;
use self::validate::validate;
use crate::plots::{percentile_plot, percentile_points, PercentileSeries};

/// The command line's `--controller-exec` and `--controller-arg`s, as given.
fn contender_flags(args: &BenchArgs) -> String {
    let Some(path) = &args.controller_exec else { return String::new() };
    let mut flags = format!(" --controller-exec {}", path.display());
    for arg in &args.controller_arg {
        flags += &format!(" --controller-arg {arg}");
    }
    flags
}

/// Run `kestrel bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.priority.is_some() && !(args.faults || args.remote) {
        bail!("--priority is for --faults and --remote; the bench's strategies set their own placement");
    }
    if args.faults {
        return faults::run(args.trials, args.priority.as_deref(), &args.out);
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
        ) + &contender_flags(&args),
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
