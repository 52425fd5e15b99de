//! The interleaved measurements of one strategy (docs/architecture.md §5, "the interleaved
//! bench"): its graph flight, flown by the flight library on a thread of its own and paused at
//! a tick boundary before each slice while the floors' slices run, and the steal time on the
//! plant's core around each of the three.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context};
use controller::LawKind;
use graph::monitor::MonitorReport;
use graph::roles::PlantReport;
use graph::{Config, ScenarioId};
use hdrhistogram::Histogram;
use runtime::ledger::read_log;
use runtime::pipeline::Mode;
use runtime::placement::Role;

use super::floors::{machine_floor, MachineFloor};
use super::floors::{patience, timer_floor, transport_floor, FloorSpec, TimerFloor, TransportFloor, READY_TIMEOUT};
use super::plan::{Plan, StrategyPlan};
use super::report::SliceSteal;
use crate::flight::{Flight, FlightPlan, FlightReport, PauseHandle, Pauses, Program};

/// `[failover] misses` of the bench's flights: the largest allowed.
pub(crate) const GRAPH_FAILOVER_MISSES: u64 = 1000;
/// The graph flight of one strategy: its report, the plant's and the monitor's parts of it, and
/// the ledger's histograms.
pub(super) struct GraphRun {
    pub(super) report: FlightReport,
    pub(super) plant: PlantReport,
    pub(super) monitor: MonitorReport,
    pub(super) ledger: Vec<(String, Histogram<u64>)>,
    pub(super) run_directory: PathBuf,
}

/// The graph flight of one strategy, started: it pauses before each slice until its handle
/// resumes it.
struct GraphFlight {
    flying: std::thread::JoinHandle<anyhow::Result<FlightReport>>,
    pauses: PauseHandle,
    run_directory: PathBuf,
}

/// The graph flight of one strategy with the built-in controller (`program` None) or a program of
/// one's own as its controller, in `dir/graph` or `dir/contender`.
fn start_graph(plan: &Plan, strategy: &StrategyPlan, dir: &Path, program: Option<&[String]>) -> anyhow::Result<GraphFlight> {
    let mut base = Config::default();
    base.runtime.wait = Some(strategy.kind.wait());
    base.plant.dt = 1.0 / f64::from(plan.rate);
    // The bench measures the loop, not the failover: the plant holds the last command through a
    // burst of misses instead of switching to the safe command after M = 3. (The safe command
    // carries zero references, which the plant's divergence check reads as a position error of
    // the whole distance flown, and the flight ends early.) Misses are counted the same way.
    base.failover.misses = GRAPH_FAILOVER_MISSES;
    let config = crate::sim::scenario_config(&base, ScenarioId::S1, None, Some(plan.duration), base.seed)?;
    let runs = dir.join(if program.is_some() { "contender" } else { "graph" });
    std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
    let law = LawKind::Dsmndobc;
    let (pause_plan, pauses) = Pauses::new(plan.slice_ticks).context("cannot set up the graph's pauses")?;
    let flight_plan = FlightPlan {
        pauses: Some(pause_plan),
        ..FlightPlan::plain(
            config,
            Mode::Realtime,
            law,
            program.map_or(Program::Law(law), |argv| Program::Exec(argv.to_vec())),
            strategy.placement.clone(),
            runs,
        )?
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
pub(super) struct PairMeasure {
    pub(super) first_tick: u64,
    pub(super) ticks: u64,
    pub(super) timer: TimerFloor,
    pub(super) transport: TransportFloor,
    pub(super) machine: MachineFloor,
    pub(super) steal_ms: SliceSteal,
}

/// Everything measured for one strategy: the floors (merged over the slices), the graph and
/// each slice pair.
pub(super) struct StrategyMeasure {
    pub(super) timer: TimerFloor,
    pub(super) transport: TransportFloor,
    pub(super) machine: MachineFloor,
    pub(super) graph: GraphRun,
    pub(super) pairs: Vec<PairMeasure>,
    /// The flight of `--controller-exec`'s program, slice by slice after the graph's.
    pub(super) contender: Option<GraphRun>,
}

/// The graph's flight while it flies.
fn flying(graph: &mut Option<GraphFlight>) -> anyhow::Result<&mut GraphFlight> {
    graph.as_mut().ok_or_else(|| anyhow!("the graph's flight has already ended"))
}

/// The interleaved measurements of one strategy: for each slice, while the graph's plant is
/// paused before it, the timer floor's slice, then the transport floor's; then the graph flies
/// the slice (and then, with `--controller-exec`, the contender's flight flies its slice while
/// the graph is paused again). The flights' processes live through the whole.
pub(super) fn measure(plan: &Plan, strategy: &StrategyPlan, dir: &Path) -> anyhow::Result<StrategyMeasure> {
    let kind = strategy.kind;
    let core = strategy.placement.get(Role::Plant).core;
    // None once it has ended (before the contender's last slice).
    let mut graph = Some(start_graph(plan, strategy, dir, None)?);
    let mut contender = None;
    // The graph's pause before the next slice, already taken (the contender flies after it).
    let mut graph_paused: Option<Option<u64>> = None;
    let mut graph_run = None;
    let mut pairs: Vec<PairMeasure> = Vec::new();
    let mut graph_began: Option<Option<Vec<u64>>> = None;
    let slices = plan.slices();
    let mut first_tick = 0;
    for (i, &ticks) in slices.iter().enumerate() {
        let wait = if i == 0 { READY_TIMEOUT * 8 } else { patience(plan.rate, plan.slice_ticks) };
        // The flight's start-up (its processes, the warm-up) comes before the first pause.
        let paused = match graph_paused.take() {
            Some(paused) => paused,
            None => flying(&mut graph)?.pauses.paused(wait)?,
        };
        if let Some(argv) = plan.contender.as_deref() {
            // Started once the graph waits before its first slice: the two start-ups apart.
            let flight: &mut GraphFlight = match &mut contender {
                Some(flight) => flight,
                None => contender.insert(start_graph(plan, strategy, dir, Some(argv))?),
            };
            match flight.pauses.paused(wait)? {
                Some(tick) if tick == first_tick => {}
                other => {
                    bail!("{}: the contender's flight paused before {other:?}, not before the slice's first tick {first_tick}", kind.name())
                }
            }
        }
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
        say!(
            "{}: slice {} of {}: timer floor, transport floor, machine floor, graph ({} ticks each)",
            kind.name(),
            i + 1,
            slices.len(),
            ticks
        );
        let timer_began = steal_ticks();
        let timer = timer_floor(plan, ticks, &strategy.placement, dir)?;
        let transport_began = steal_ticks();
        let spec = FloorSpec { rate: plan.rate, ticks, wait: kind.wait(), lockstep: false, tag: kind.short_name() };
        let transport = transport_floor(&spec, &strategy.placement, dir)?;
        let machine_began = steal_ticks();
        let machine = machine_floor(plan.rate, ticks, &strategy.placement, dir)?;
        let began = steal_ticks();
        let steal = SliceSteal {
            timer_floor: steal_ms(&timer_began, &transport_began, core),
            transport_floor: steal_ms(&transport_began, &machine_began, core),
            machine_floor: steal_ms(&machine_began, &began, core),
            graph: None,
        };
        pairs.push(PairMeasure { first_tick, ticks, timer, transport, machine, steal_ms: steal });
        graph_began = Some(began);
        flying(&mut graph)?.pauses.resume()?;
        if let Some(flight) = &mut contender {
            // The graph flies its slice alone, then the contender its own.
            if i + 1 < slices.len() {
                graph_paused = Some(flying(&mut graph)?.pauses.paused(patience(plan.rate, plan.slice_ticks))?);
                // The graph's steal is over its own slice, not the contender's.
                if let (Some(began), Some(last)) = (graph_began.take(), pairs.last_mut()) {
                    last.steal_ms.graph = steal_ms(&began, &steal_ticks(), core);
                }
            } else if let Some(ended) = graph.take() {
                graph_run = Some(ended.finish()?);
            }
            flight.pauses.resume()?;
        }
        first_tick += ticks;
    }
    let run = match (graph_run, graph) {
        (Some(run), _) => run,
        (None, Some(flight)) => flight.finish()?,
        (None, None) => bail!("{}: the graph's flight was not measured", kind.name()),
    };
    let contender = contender.map(GraphFlight::finish).transpose()?;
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
    let mut machine = first.machine.duplicate();
    for pair in slices {
        timer.add(&pair.timer)?;
        transport.add(&pair.transport)?;
        machine.add(&pair.machine)?;
    }
    Ok(StrategyMeasure { timer, transport, machine, graph: run, pairs, contender })
}
