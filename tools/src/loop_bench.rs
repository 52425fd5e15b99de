//! `kestrel bench --inprocess` and `kestrel bench --lockstep`: what a tick costs where no clock
//! paces it.
//!
//! - `--inprocess`: the in-process loop `kestrel sim` runs (`graph::run_inprocess`: the tick,
//!   the divergence rules, tracking and observer scoring) against the bare tick — the plant's
//!   sample, the observer, the controller and the plant's step, nothing else, as the criterion
//!   bench `whole in-process tick` times it — over the same ticks of the same s1 flight, in
//!   pairs taken in turn so that a burst of host noise lands on both; the ratio per pair and its
//!   median.
//! - `--lockstep`: lockstep flights across processes (plant, observer, controller and monitor
//!   over iceoryx2, under the normal scheduler), ticks per second of wall time from the start of
//!   the supervisor to its report.
//!
//! Both write their figures as JSON into `--out` (`inprocess.json`, `lockstep.json`).

use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, Context};
use controller::LawKind;
use graph::inprocess::Loop;
use graph::{Config, ScenarioId};
use runtime::pipeline::Mode;
use serde::Serialize;

use crate::flight::{Flight, FlightPlan, Program};

/// Pairs of measurements taken in turn.
const PAIRS: usize = 9;

/// The s1 flight both loops fly, `seconds` long.
fn s1(seconds: f64) -> anyhow::Result<Config> {
    let base = Config::default();
    crate::sim::scenario_config(&base, ScenarioId::S1, None, Some(seconds), base.seed)
}

/// The bare tick over `ticks` ticks from the start of the flight, in nanoseconds per tick.
fn bare_tick(config: &Config, ticks: u64) -> anyhow::Result<f64> {
    let Loop { mut plant, mut observer, mut controller, .. } = Loop::new(config, LawKind::Dsmndobc)?;
    let started = Instant::now();
    for _ in 0..ticks {
        let sample = plant.sample().map_err(graph::RunError::from)?;
        let estimate = observer.update(&sample.measured, &sample.applied_thrusts);
        let command = controller.step(sample.time, &sample.measured, &estimate);
        plant.apply(std::hint::black_box(&command.thrusts));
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
pub fn inprocess(seconds: f64, out: &Path) -> anyhow::Result<()> {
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
    println!(
        "in process, s1 with DSMNDOBC, {ticks} ticks, {PAIRS} pairs in turn: bare tick {:.0} ns, kestrel sim's loop {:.0} ns per tick (medians); sim / bare {:.3} (median of the pairs; {:.3} to {:.3})",
        median(&mut bare),
        median(&mut sim),
        figures.ratio_to_bare_tick,
        ratios.iter().copied().fold(f64::INFINITY, f64::min),
        ratios.iter().copied().fold(0.0, f64::max)
    );
    write_json(out, "inprocess.json", &figures)
}

#[derive(Debug, Serialize)]
struct Lockstep {
    ticks: u64,
    flights: usize,
    /// Per flight, ticks per second of wall time.
    ticks_per_s_each: Vec<f64>,
    ticks_per_s: f64,
}

/// Flights of `kestrel bench --lockstep`.
const LOCKSTEP_FLIGHTS: usize = 3;

/// `kestrel bench --lockstep`.
pub fn lockstep(seconds: f64, out: &Path) -> anyhow::Result<()> {
    let config = s1(seconds)?;
    let runs = out.join("lockstep");
    std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
    let mut placement = runtime::placement::GraphPlacement::default();
    placement.with_priority("none")?;
    let mut each = Vec::new();
    let mut ticks = 0;
    for _ in 0..LOCKSTEP_FLIGHTS {
        let flight = Flight::prepare(FlightPlan::plain(
            config.clone(),
            Mode::Lockstep,
            LawKind::Dsmndobc,
            Program::Law(LawKind::Dsmndobc),
            placement.clone(),
            runs.clone(),
        )?)?;
        let dir = flight.run_dir().to_path_buf();
        let started = Instant::now();
        let report = flight.fly()?;
        let wall = started.elapsed().as_secs_f64();
        ticks = report.plant.as_ref().map(|p| p.ticks).ok_or_else(|| anyhow!("the plant gave no report: see {}", dir.display()))?;
        each.push(ticks as f64 / wall);
    }
    let figures = Lockstep { ticks, flights: LOCKSTEP_FLIGHTS, ticks_per_s_each: each.clone(), ticks_per_s: median(&mut each.clone()) };
    println!(
        "lockstep, s1 with DSMNDOBC across four processes, {ticks} ticks, {LOCKSTEP_FLIGHTS} flights: {:.0} ticks/s (median; each {})",
        figures.ticks_per_s,
        each.iter().map(|t| format!("{t:.0}")).collect::<Vec<_>>().join(", ")
    );
    write_json(out, "lockstep.json", &figures)
}

fn write_json(out: &Path, name: &str, figures: &impl Serialize) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create --out directory {}", out.display()))?;
    let path = out.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(figures)? + "\n").with_context(|| format!("cannot write {}", path.display()))?;
    println!("figures in {}", path.display());
    Ok(())
}
