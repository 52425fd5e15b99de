//! `bench.json`: everything one `kestrel bench` measured, as the types it is written and read
//! back with ([`BenchReport`] and its parts: the floors, the graph, the ratios, the slice pairs,
//! the targets and the recommended default).

use std::collections::BTreeMap;
use std::path::PathBuf;

use graph::Divergence;
use hdrhistogram::Histogram;
use runtime::channel::WaitStrategy;
use runtime::ledger::{Percentiles, Stage};
use runtime::placement::{Environment, Granted};
use serde::{Deserialize, Serialize};

use super::plan::{LoadKind, StrategyKind};
use super::stats::{quantile, sorted, us};
use crate::flight::Death;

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
    /// The same chain with nothing but the machine's wake-ups in it (None: a bench.json written
    /// before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub machine_floor: Option<MachineFloorReport>,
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
    /// `--controller-exec`'s program beside the built-in controller (None: not asked for).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contender: Option<ContenderReport>,
    /// Its HdrHistogram interval log (floors and graph, ns), in the bench directory.
    pub histogram_log: String,
    /// Its percentile plot, in the bench directory.
    pub plot: String,
}

/// A controller program of one's own (`--controller-exec`) flown as a second realtime flight
/// beside the graph's built-in controller, slice for slice, with the same placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContenderReport {
    /// The program and its arguments.
    pub program: String,
    /// Its flight's run directory.
    pub run_directory: PathBuf,
    /// Ticks its plant applied.
    pub ticks: u64,
    /// The controller's stage (receive to publish): the built-in controller's in the graph, the
    /// program's in its flight.
    pub builtin_stage: PercentilesUs,
    pub contender_stage: PercentilesUs,
    /// End to end, the same two.
    pub builtin_end_to_end: PercentilesUs,
    pub contender_end_to_end: PercentilesUs,
    /// The program's end to end p50 less the built-in's, µs.
    pub end_to_end_p50_difference_us: f64,
    /// Its flight's misses, by class.
    pub misses: Misses,
    /// The first of its unexplained misses, each with its chain's breakdown.
    pub unexplained: Vec<graph::monitor::UnexplainedMiss>,
    /// Processes of its flight that ended without their report, or with a failure.
    pub deaths: Vec<Death>,
    /// Its flight's truth digest.
    pub truth_digest: String,
    /// The targets of a controller in Python (README, "A controller in Python"), evaluated,
    /// never enforced.
    pub targets: ContenderTargets,
}

/// [`ContenderReport`]'s targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ContenderTargets {
    /// Its stage p99 under 200 µs.
    pub stage_p99_under_200_us: bool,
    /// Its end to end p50 within 20 µs of the built-in controller's.
    pub end_to_end_p50_within_20_us_of_the_builtin: bool,
    /// No miss that neither the platform nor the host explains.
    pub zero_unexplained_misses: bool,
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

/// The machine floor of one strategy (`bench::machine`): the graph's three-hop chain through
/// anonymous shared memory, each tick woken by one of three mechanisms in turn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineFloorReport {
    /// Ticks of its plant-like end.
    pub ticks: u64,
    /// Each mechanism's figures: `futex` (the one the ratios use), `eventfd`, `unix_dgram`.
    pub mechanisms: Vec<MachineMechanism>,
    /// Replies of an earlier tick, skipped.
    pub stale_replies: u64,
    /// What its three processes were granted.
    pub granted: TransportGranted,
}

/// One wake-up mechanism of the machine floor: every third tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineMechanism {
    /// `futex`, `eventfd` or `unix_dgram`.
    pub wake: String,
    /// Publish of the plant-like end's message to its receive of the reply.
    pub end_to_end: PercentilesUs,
    /// The three hops.
    pub hop_plant_to_observer: PercentilesUs,
    pub hop_observer_to_controller: PercentilesUs,
    pub hop_controller_to_plant: PercentilesUs,
    /// Its ticks whose reply did not come by the budget.
    pub misses: u64,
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
    /// The graph's end to end over the machine floor's (its futex chain).
    #[serde(default)]
    pub end_to_end_graph_over_machine_floor: Ratios,
}

/// Steal time on the plant's core during each slice of a pair, ms (None: /proc/stat says none).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SliceSteal {
    /// During the timer floor's slice.
    pub timer_floor: Option<f64>,
    /// During the transport floor's slice.
    pub transport_floor: Option<f64>,
    /// During the machine floor's slice.
    #[serde(default)]
    pub machine_floor: Option<f64>,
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
    /// The machine floor's end to end (its futex chain).
    #[serde(default)]
    pub machine_floor_end_to_end: PercentilesUs,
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
    pub(super) fn of(values: impl IntoIterator<Item = Option<f64>>) -> Self {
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

/// The spread over pairs of the three ratios the targets name.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RatioSpreads {
    /// Graph plant wake-up p99 / timer floor p99.
    pub plant_wake_p99: Spread,
    /// Graph end to end p50 / transport floor p50.
    pub end_to_end_p50: Spread,
    /// Graph end to end p99 / transport floor p99.
    pub end_to_end_p99: Spread,
    /// Graph end to end p50 / machine floor p50.
    #[serde(default)]
    pub end_to_end_p50_machine: Spread,
    /// Graph end to end p99 / machine floor p99.
    #[serde(default)]
    pub end_to_end_p99_machine: Spread,
}

impl RatioSpreads {
    pub(super) fn of<'a>(pairs: impl Iterator<Item = &'a SlicePair> + Clone) -> Self {
        Self {
            plant_wake_p99: Spread::of(pairs.clone().map(|p| p.ratios.plant_wake_lateness_graph_over_timer_floor.p99)),
            end_to_end_p50: Spread::of(pairs.clone().map(|p| p.ratios.end_to_end_graph_over_transport_floor.p50)),
            end_to_end_p99: Spread::of(pairs.clone().map(|p| p.ratios.end_to_end_graph_over_transport_floor.p99)),
            end_to_end_p50_machine: Spread::of(pairs.clone().map(|p| p.ratios.end_to_end_graph_over_machine_floor.p50)),
            end_to_end_p99_machine: Spread::of(pairs.map(|p| p.ratios.end_to_end_graph_over_machine_floor.p99)),
        }
    }
}

/// What makes a slice pair spoiled by a host burst, in words (bench.json says it).
pub const SPOILED_RULE: &str = "steal time on the plant's core during any of the pair's slices (/proc/stat, 10 ms resolution), or a floor (the bare timer, the transport floor's plant end) that woke later than the budget: those do nothing but wait, so such a stall is the host's. A late wake-up of the graph alone does not spoil its pair: it may be the graph's own doing, which the ratio is to show";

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
    /// The graph's end-to-end median within 1.3 x the machine floor's.
    #[serde(default)]
    pub end_to_end_p50_within_1_3x_of_machine_floor: Option<bool>,
    /// The graph's end-to-end p99 within 1.5 x the machine floor's.
    #[serde(default)]
    pub end_to_end_p99_within_1_5x_of_machine_floor: Option<bool>,
    /// The graph's end-to-end median within 2 x the sum of its three stages' medians (the
    /// work of a tick): what is left is the wake-ups.
    #[serde(default)]
    pub end_to_end_p50_within_2x_of_the_stages: Option<bool>,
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

/// Every ratio's median over `pairs` (None where no pair has it).
pub(super) fn median_ratios<'a>(pairs: impl Iterator<Item = &'a SlicePair> + Clone) -> StrategyRatios {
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
        end_to_end_graph_over_machine_floor: of(|r| &r.end_to_end_graph_over_machine_floor),
    }
}

/// Misses grouped into bursts: ticks at most `GAP` apart belong to one burst. A burst longer
/// than one tick is a stall of milliseconds, the host's signature (docs/architecture.md §5).
pub(super) fn miss_bursts(miss_ticks: &[u64]) -> Vec<MissBurst> {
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
