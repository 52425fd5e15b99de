//! `kestrel bench --inprocess` and `kestrel bench --lockstep`: what a tick costs where no clock
//! paces it.
//!
//! - `--inprocess`: the in-process loop `kestrel sim` runs (`graph::run_inprocess`: the tick,
//!   tracking and observer scoring) against the bare tick — the plant's sample, the observer,
//!   the controller, the divergence rule and the plant's step (`Loop::step`), nothing else, as the criterion
//!   bench `whole in-process tick` times it — over the same ticks of the same s1 flight, in
//!   pairs taken in turn so that a burst of host noise lands on both; the ratio per pair and its
//!   median.
//! - `--lockstep`: lockstep flights across processes (plant, observer, controller and monitor
//!   over iceoryx2, under the normal scheduler) under each waiting strategy, ticks per second of
//!   wall time from the start of the supervisor to its report and while the plant ticked, each
//!   beside its floor flown just before it: the bare three-hop ping-pong of the transport floor
//!   in lockstep (`kestrel bench-role transport-plant --lockstep`), same strategy, same
//!   placement, so that the ratio says what the graph adds to what the machine's hand-offs cost.
//!
//! Both write their figures as JSON into `--out` (`inprocess.json`, `lockstep.json`).

use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use controller::LawKind;
use graph::inprocess::Loop;
use graph::{Config, ScenarioId};
use hdrhistogram::Histogram;
use runtime::channel::WaitStrategy;
use runtime::pipeline::Mode;
use runtime::placement::GraphPlacement;
use serde::Serialize;

use crate::bench::{transport_floor, BenchArgs, FloorSpec};
use crate::flight::{Flight, FlightPlan, Program};
use crate::table::Table;

/// `kestrel bench --inprocess` or `--lockstep`, its flags checked (the CLI dispatches here, so
/// that `bench` and this module do not import each other).
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    if args.priority.is_some() {
        bail!("--priority is for --faults and --remote; the bench's strategies set their own placement");
    }
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 3600.0) {
        bail!("--duration {} is not allowed: expected seconds, more than 0 and at most 3600", args.duration);
    }
    if args.inprocess {
        inprocess(args.duration, &args.out)
    } else {
        lockstep(args.duration, &args.out)
    }
}

/// Pairs of measurements taken in turn.
const PAIRS: usize = 9;

/// The s1 flight both loops fly, `seconds` long.
fn s1(seconds: f64) -> anyhow::Result<Config> {
    let base = Config::default();
    crate::sim::scenario_config(&base, ScenarioId::S1, None, Some(seconds), base.seed)
}

/// The bare tick over `ticks` ticks from the start of the flight, in nanoseconds per tick.
fn bare_tick(config: &Config, ticks: u64) -> anyhow::Result<f64> {
    let mut flight = Loop::new(config, LawKind::Dsmndobc)?;
    let started = Instant::now();
    for _ in 0..ticks {
        flight.step(|tick| {
            std::hint::black_box(tick);
            true
        })?;
    }
    Ok(started.elapsed().as_nanos() as f64 / ticks as f64)
}

/// `kestrel sim`'s loop over the flight, in nanoseconds per tick, and the ticks it ran.
fn sim_tick(config: &Config) -> anyhow::Result<(f64, u64)> {
    let started = Instant::now();
    let outcome = graph::run_inprocess(config, LawKind::Dsmndobc, |_| {})?;
    Ok((started.elapsed().as_nanos() as f64 / outcome.ticks as f64, outcome.ticks))
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

#[derive(Debug, Serialize)]
struct InProcess {
    ticks: u64,
    pairs: usize,
    /// Per pair: the bare tick and `sim`'s, ns per tick.
    bare_tick_ns: Vec<f64>,
    sim_tick_ns: Vec<f64>,
    /// Per pair, sim / bare.
    ratios: Vec<f64>,
    ratio_to_bare_tick: f64,
}

/// `kestrel bench --inprocess`.
fn inprocess(seconds: f64, out: &Path) -> anyhow::Result<()> {
    let config = s1(seconds)?;
    // One of each first, not counted: the caches and the page tables warm.
    let (_, ticks) = sim_tick(&config)?;
    bare_tick(&config, ticks)?;
    let (mut bare, mut sim, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..PAIRS {
        let b = bare_tick(&config, ticks)?;
        let (s, _) = sim_tick(&config)?;
        bare.push(b);
        sim.push(s);
        ratios.push(s / b);
    }
    let figures = InProcess {
        ticks,
        pairs: PAIRS,
        bare_tick_ns: bare.clone(),
        sim_tick_ns: sim.clone(),
        ratios: ratios.clone(),
        ratio_to_bare_tick: median(&mut ratios.clone()),
    };
    say!(
        "in process, s1 with DSMNDOBC, {ticks} ticks, {PAIRS} pairs in turn: bare tick {:.0} ns, kestrel sim's loop {:.0} ns per tick (medians); sim / bare {:.3} (median of the pairs; {:.3} to {:.3})",
        median(&mut bare),
        median(&mut sim),
        figures.ratio_to_bare_tick,
        ratios.iter().copied().fold(f64::INFINITY, f64::min),
        ratios.iter().copied().fold(0.0, f64::max)
    );
    write_json(out, "inprocess.json", &figures)
}

/// One lockstep flight and the floor flown just before it, with the same waiting strategy
/// and placement.
#[derive(Debug, Serialize)]
struct LockstepPair {
    /// Ticks per second of wall time from the start of the supervisor to its report (process
    /// starts, warm-up and teardown included).
    ticks_per_s: f64,
    /// Ticks per second while the plant ticked (`PlantReport::flown_s`).
    ticks_per_s_flying: f64,
    /// The bare three-hop ping-pong in lockstep, ticks per second while it ticked.
    floor_ticks_per_s: f64,
    /// `ticks_per_s_flying / floor_ticks_per_s`.
    ratio_to_floor: f64,
    /// p50 of the round trip (plant publish to command received), µs: the flight's, the floor's.
    end_to_end_p50_us: f64,
    floor_end_to_end_p50_us: f64,
    /// p50 of each hop (plant to observer, observer to controller, controller to plant), µs.
    hops_p50_us: [f64; 3],
    floor_hops_p50_us: [f64; 3],
}

#[derive(Debug, Serialize)]
struct LockstepStrategy {
    wait: WaitStrategy,
    /// Lockstep flights fly with it when `[runtime] wait` is unset.
    default: bool,
    pairs: Vec<LockstepPair>,
    /// Medians over the pairs.
    ticks_per_s: f64,
    ticks_per_s_flying: f64,
    floor_ticks_per_s: f64,
    ratio_to_floor: f64,
    /// The slowest and the fastest pair while flying: the flight-to-flight spread.
    ticks_per_s_flying_range: [f64; 2],
}

impl LockstepStrategy {
    /// The flights of `self` and `other` overlap while flying: neither is faster beyond the
    /// flight-to-flight spread.
    fn overlaps(&self, other: &LockstepStrategy) -> bool {
        let ([a_low, a_high], [b_low, b_high]) = (self.ticks_per_s_flying_range, other.ticks_per_s_flying_range);
        a_low <= b_high && b_low <= a_high
    }
}

#[derive(Debug, Serialize)]
struct Lockstep {
    ticks: u64,
    /// Pairs per strategy, taken in turn across the strategies.
    flights: usize,
    strategies: Vec<LockstepStrategy>,
    /// The default strategy's medians.
    default_wait: WaitStrategy,
    ticks_per_s: f64,
    ticks_per_s_flying: f64,
    floor_ticks_per_s: f64,
    /// The strategy that ticked fastest while flying (median), and whether it is the default.
    fastest_wait: WaitStrategy,
}

/// Pairs (floor, flight) per strategy of `kestrel bench --lockstep`: five, because a polling
/// strategy's rate can be bimodal flight to flight on one core (its hops one of two lengths, the
/// scheduler's order among three yielding processes), and a median of three is too often one
/// mode's luck.
const LOCKSTEP_FLIGHTS: usize = 5;

/// The three waiting strategies, measured in this order in each round.
const LOCKSTEP_WAITS: [WaitStrategy; 3] = [WaitStrategy::Event, WaitStrategy::Busy, WaitStrategy::Hybrid];

/// The p50 of the histograms tagged `tag` in a flight's ledger (one per monitor segment), µs.
fn ledger_p50_us(ledger: &[(String, Histogram<u64>)], tag: &str) -> f64 {
    let mut merged = runtime::ledger::histogram();
    for (_, h) in ledger.iter().filter(|(t, _)| t == tag) {
        let _ = merged.add(h);
    }
    merged.value_at_quantile(0.5) as f64 / 1000.0
}

fn p50_us(histogram: &Histogram<u64>) -> f64 {
    histogram.value_at_quantile(0.5) as f64 / 1000.0
}

/// One lockstep flight of s1 waiting by `wait`: ticks, ticks/s of the whole command, ticks/s
/// while flying, the round trip's and each hop's p50 (µs).
fn lockstep_flight(
    config: &Config,
    wait: WaitStrategy,
    placement: &GraphPlacement,
    runs: &Path,
) -> anyhow::Result<(u64, f64, f64, f64, [f64; 3])> {
    let mut config = config.clone();
    config.runtime.wait = Some(wait);
    let law = LawKind::Dsmndobc;
    let flight =
        Flight::prepare(FlightPlan::plain(config, Mode::Lockstep, law, Program::Law(law), placement.clone(), runs.to_path_buf())?)?;
    let dir = flight.run_dir().to_path_buf();
    let started = Instant::now();
    let report = flight.fly()?;
    let wall = started.elapsed().as_secs_f64();
    if report.unhandled_deaths > 0 {
        bail!("the lockstep flight lost a process: see {}", dir.join("report.txt").display());
    }
    let plant = report.plant.as_ref().ok_or_else(|| anyhow!("the plant gave no report: see {}", dir.display()))?;
    let ledger = runtime::ledger::read_log(&dir.join("histograms.hlog"))?;
    let hops = ["hop_plant_to_observer", "hop_observer_to_controller", "hop_controller_to_plant"].map(|tag| ledger_p50_us(&ledger, tag));
    Ok((plant.ticks, plant.ticks as f64 / wall, plant.ticks as f64 / plant.flown_s, ledger_p50_us(&ledger, "end_to_end"), hops))
}

/// `kestrel bench --lockstep`: for each waiting strategy in turn, the bare ping-pong in lockstep
/// (the floor), then a lockstep flight of the four processes, both under the normal scheduler
/// with the graph's lockstep placement; `LOCKSTEP_FLIGHTS` rounds.
fn lockstep(seconds: f64, out: &Path) -> anyhow::Result<()> {
    let config = s1(seconds)?;
    let runs = out.join("lockstep");
    std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
    let mut placement = runtime::placement::GraphPlacement::default();
    placement.with_priority("none")?;
    let default_wait = config.runtime.wait_in(Mode::Lockstep);
    let mut pairs: Vec<Vec<LockstepPair>> = LOCKSTEP_WAITS.iter().map(|_| Vec::new()).collect();
    let mut ticks = 0;
    let floor_ticks = config.scenario().ticks(config.plant.dt);
    for _ in 0..LOCKSTEP_FLIGHTS {
        for (i, &wait) in LOCKSTEP_WAITS.iter().enumerate() {
            let spec = FloorSpec { rate: 1000, ticks: floor_ticks, wait, lockstep: true, tag: wait.name().chars().next().unwrap_or('l') };
            let floor = transport_floor(&spec, &placement, &runs)?;
            if !floor.leftovers.is_empty() {
                bail!("the lockstep floor left files behind: {}", floor.leftovers.join(", "));
            }
            let (flown, ticks_per_s, ticks_per_s_flying, end_to_end_p50_us, hops_p50_us) =
                lockstep_flight(&config, wait, &placement, &runs)?;
            ticks = flown;
            let floor_ticks_per_s = floor_ticks as f64 / floor.flown_s;
            pairs[i].push(LockstepPair {
                ticks_per_s,
                ticks_per_s_flying,
                floor_ticks_per_s,
                ratio_to_floor: ticks_per_s_flying / floor_ticks_per_s,
                end_to_end_p50_us,
                floor_end_to_end_p50_us: p50_us(&floor.end_to_end),
                hops_p50_us,
                floor_hops_p50_us: floor.hops.each_ref().map(p50_us),
            });
        }
    }
    let strategies: Vec<LockstepStrategy> = LOCKSTEP_WAITS
        .iter()
        .zip(pairs)
        .map(|(&wait, pairs)| {
            let of = |f: fn(&LockstepPair) -> f64| median(&mut pairs.iter().map(f).collect::<Vec<_>>());
            LockstepStrategy {
                wait,
                default: wait == default_wait,
                ticks_per_s: of(|p| p.ticks_per_s),
                ticks_per_s_flying: of(|p| p.ticks_per_s_flying),
                floor_ticks_per_s: of(|p| p.floor_ticks_per_s),
                ratio_to_floor: of(|p| p.ratio_to_floor),
                ticks_per_s_flying_range: [
                    pairs.iter().map(|p| p.ticks_per_s_flying).fold(f64::INFINITY, f64::min),
                    pairs.iter().map(|p| p.ticks_per_s_flying).fold(0.0, f64::max),
                ],
                pairs,
            }
        })
        .collect();
    let chosen = strategies.iter().find(|s| s.default).expect("the default is one of the strategies measured");
    let fastest = strategies.iter().max_by(|a, b| a.ticks_per_s_flying.total_cmp(&b.ticks_per_s_flying)).expect("three strategies");
    let mut table = Table::new(
        format!("lockstep, s1 with DSMNDOBC across four processes, {ticks} ticks, {LOCKSTEP_FLIGHTS} pairs per strategy in turn (medians)"),
        &[
            "wait",
            "ticks/s",
            "ticks/s flying",
            "flights' range",
            "floor ticks/s",
            "flying / floor",
            "round trip p50 µs",
            "floor's µs",
            "hops p50 µs",
            "floor's hops µs",
        ],
    );
    for s in &strategies {
        let hops = |pick: fn(&LockstepPair) -> [f64; 3]| {
            (0..3)
                .map(|h| format!("{:.1}", median(&mut s.pairs.iter().map(|p| pick(p)[h]).collect::<Vec<_>>())))
                .collect::<Vec<_>>()
                .join(" + ")
        };
        let p50 = |pick: fn(&LockstepPair) -> f64| median(&mut s.pairs.iter().map(pick).collect::<Vec<_>>());
        table.row(vec![
            format!("{}{}", s.wait.name(), if s.default { " (default)" } else { "" }),
            format!("{:.0}", s.ticks_per_s),
            format!("{:.0}", s.ticks_per_s_flying),
            format!("{:.0}-{:.0}", s.ticks_per_s_flying_range[0], s.ticks_per_s_flying_range[1]),
            format!("{:.0}", s.floor_ticks_per_s),
            format!("{:.2}", s.ratio_to_floor),
            format!("{:.1}", p50(|p| p.end_to_end_p50_us)),
            format!("{:.1}", p50(|p| p.floor_end_to_end_p50_us)),
            hops(|p| p.hops_p50_us),
            hops(|p| p.floor_hops_p50_us),
        ]);
    }
    let verdict = if fastest.wait == default_wait {
        ", the default".to_string()
    } else if fastest.overlaps(chosen) {
        format!("; the default, {}, overlaps it flight for flight (no clear winner in this run)", default_wait.name())
    } else {
        format!("; the default, {}, is slower beyond the flights' spread", default_wait.name())
    };
    table.note = Some(format!(
        "ticks/s: from the supervisor's start to its report; flying: while the plant ticked; floor: the bare three-hop ping-pong in lockstep with the same strategy and placement. Fastest while flying (median): {}{verdict}",
        fastest.wait.name(),
    ));
    say_text!("{}", table.to_text());
    let figures = Lockstep {
        ticks,
        flights: LOCKSTEP_FLIGHTS,
        default_wait,
        ticks_per_s: chosen.ticks_per_s,
        ticks_per_s_flying: chosen.ticks_per_s_flying,
        floor_ticks_per_s: chosen.floor_ticks_per_s,
        fastest_wait: fastest.wait,
        strategies,
    };
    write_json(out, "lockstep.json", &figures)
}

fn write_json(out: &Path, name: &str, figures: &impl Serialize) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create --out directory {}", out.display()))?;
    let path = out.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(figures)? + "\n").with_context(|| format!("cannot write {}", path.display()))?;
    say!("figures in {}", path.display());
    Ok(())
}
