//! One strategy's measurements as bench.json holds them (a [`StrategyReport`]): the floors,
//! the graph's ledger and misses, the ratios and the targets evaluated on them, the slice pairs
//! and what spoiled them; and the strategy's histogram log and percentile plot.

use std::time::Duration;

use anyhow::{anyhow, bail, Context};
use hdrhistogram::Histogram;
use runtime::ledger::{write_log, Percentiles, Stage};
use runtime::pipeline::budget_ns;

use super::floors::MachineFloor;
use super::floors::{TimerFloor, TransportFloor};
use super::machine::Wake;
use super::measure::{GraphRun, PairMeasure, StrategyMeasure, GRAPH_FAILOVER_MISSES};
use super::plan::{Plan, StrategyKind, StrategyPlan};
use super::report::{median_ratios, miss_bursts};
use super::report::{
    ContenderReport, ContenderTargets, DmaLatencyGrant, GraphReport, MachineFloorReport, MachineMechanism, Misses, PercentilesUs,
    RatioSpreads, Ratios, SlicePair, SlicingReport, StrategyRatios, StrategyReport, Targets, TimerFloorReport, TransportFloorReport,
    SPOILED_RULE,
};
use super::stats::{count_above, per_million, quantile, sorted, us};
use crate::plots::{percentile_plot, percentile_points, PercentileSeries};

/// Everything measured for one strategy, as bench.json holds it; writes its plot and log.
pub(super) fn strategy_report(
    plan: &Plan,
    strategy: &StrategyPlan,
    measured: StrategyMeasure,
    dma: Option<DmaLatencyGrant>,
) -> anyhow::Result<StrategyReport> {
    let StrategyMeasure { timer, transport, machine, graph, pairs, contender } = measured;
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
        end_to_end_graph_over_machine_floor: Ratios::of(ledger.get(Stage::EndToEnd), &Percentiles::of(&machine.end_to_end[0])),
    };
    let slicing = slicing_report(plan, &graph, &pairs, pooled, budget_ns)?;
    let ratios = median_ratios(slicing.slices.iter());
    let (e2e_ratio, wake_ratio) = (ratios.end_to_end_graph_over_transport_floor, ratios.plant_wake_lateness_graph_over_timer_floor);
    let machine_ratio = ratios.end_to_end_graph_over_machine_floor;
    let within = |ratio: Option<f64>, limit: f64| ratio.map(|r| r <= limit);
    // The tick's work: the three stages' medians (the median over the slice pairs of each
    // pair's end-to-end p50 is set against it).
    let stages_p50_ns: u64 = [Stage::StagePlant, Stage::StageObserver, Stage::StageController].iter().map(|s| ledger.get(*s).p50).sum();
    let end_to_end_p50_ns = quantile(&sorted(pairs_end_to_end_p50(&slicing)), 0.5).map(|us| us * 1000.0);
    let timer_beyond = count_above(&timer.lateness, budget_ns);
    let graph_beyond = count_above(wake, budget_ns);
    let bursts = miss_bursts(&graph.monitor.miss_ticks);
    let (misses, unexplained) = misses_of(&graph);
    let contender = match (contender, &plan.contender) {
        (Some(run), Some(argv)) => Some(contender_report(&graph, run, argv)?),
        _ => None,
    };

    // The per-strategy histogram log (floors and graph, ns) and plot.
    let (log_name, plot_name) = write_log_and_plot(plan, kind, (&timer, &transport, &machine), &graph, (wake, end_to_end))?;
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
        machine_floor: Some(machine_floor_report(&machine)),
        graph: GraphReport {
            run_directory: graph.run_directory.clone(),
            ticks,
            ledger: Stage::ALL.into_iter().map(|stage| (stage, PercentilesUs::of(ledger.get(stage)))).collect(),
            misses,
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
            end_to_end_p50_within_1_3x_of_machine_floor: within(machine_ratio.p50, 1.3),
            end_to_end_p99_within_1_5x_of_machine_floor: within(machine_ratio.p99, 1.5),
            end_to_end_p50_within_2x_of_the_stages: end_to_end_p50_ns
                .filter(|_| stages_p50_ns > 0)
                .map(|e2e| e2e <= 2.0 * stages_p50_ns as f64),
            zero_runtime_misses: unexplained == 0,
            platform_misses_matched_by_timer_floor_delays: plant.platform_misses == 0 || timer_beyond > 0,
        },
        contender,
        histogram_log: log_name,
        plot: plot_name,
    })
}

/// Each slice pair's graph end-to-end p50, µs.
fn pairs_end_to_end_p50(slicing: &SlicingReport) -> impl Iterator<Item = f64> + '_ {
    slicing.slices.iter().map(|p| p.graph_end_to_end.p50)
}

/// The machine floor as bench.json holds it.
fn machine_floor_report(machine: &MachineFloor) -> MachineFloorReport {
    let mechanisms = Wake::ALL
        .iter()
        .enumerate()
        .map(|(m, wake)| MachineMechanism {
            wake: wake.name().to_string(),
            end_to_end: PercentilesUs::of_histogram(&machine.end_to_end[m]),
            hop_plant_to_observer: PercentilesUs::of_histogram(&machine.hops[0][m]),
            hop_observer_to_controller: PercentilesUs::of_histogram(&machine.hops[1][m]),
            hop_controller_to_plant: PercentilesUs::of_histogram(&machine.hops[2][m]),
            misses: machine.misses[m],
        })
        .collect();
    MachineFloorReport { ticks: machine.ticks, mechanisms, stale_replies: machine.stale_replies, granted: machine.granted.clone() }
}

/// A flight's misses by class, and how many neither a late plant nor the host explains (the
/// monitor classes them, docs/architecture.md §5).
fn misses_of(graph: &GraphRun) -> (Misses, u64) {
    let (plant, ticks) = (&graph.plant, graph.plant.ticks);
    let unexplained = plant.misses.saturating_sub(plant.platform_misses).saturating_sub(graph.monitor.host_misses);
    let misses = Misses {
        total: plant.misses,
        platform: plant.platform_misses,
        host: graph.monitor.host_misses,
        runtime: unexplained,
        total_per_million: per_million(plant.misses, ticks),
        platform_per_million: per_million(plant.platform_misses, ticks),
        host_per_million: per_million(graph.monitor.host_misses, ticks),
        runtime_per_million: per_million(unexplained, ticks),
    };
    (misses, unexplained)
}

/// `--controller-exec`'s flight against the graph's built-in controller.
fn contender_report(graph: &GraphRun, run: GraphRun, argv: &[String]) -> anyhow::Result<ContenderReport> {
    let stage = |g: &GraphRun, stage: Stage| PercentilesUs::of(g.monitor.ledger.get(stage));
    let (builtin_stage, contender_stage) = (stage(graph, Stage::StageController), stage(&run, Stage::StageController));
    let (builtin_end_to_end, contender_end_to_end) = (stage(graph, Stage::EndToEnd), stage(&run, Stage::EndToEnd));
    if contender_stage.count == 0 {
        bail!("the flight of {} recorded no controller stage: see {}", argv.join(" "), run.run_directory.join("report.txt").display());
    }
    let (misses, unexplained) = misses_of(&run);
    let difference = contender_end_to_end.p50 - builtin_end_to_end.p50;
    Ok(ContenderReport {
        program: argv.join(" "),
        run_directory: run.run_directory.clone(),
        ticks: run.plant.ticks,
        builtin_stage,
        contender_stage,
        builtin_end_to_end,
        contender_end_to_end,
        end_to_end_p50_difference_us: difference,
        misses,
        unexplained: run.monitor.unexplained.clone(),
        deaths: run.report.deaths.clone(),
        truth_digest: run.plant.truth_digest.clone(),
        targets: ContenderTargets {
            stage_p99_under_200_us: contender_stage.p99 < 200.0,
            end_to_end_p50_within_20_us_of_the_builtin: difference <= 20.0,
            zero_unexplained_misses: unexplained == 0,
        },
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
        let machine = Percentiles::of(&pair.machine.end_to_end[0]);
        let ratios = StrategyRatios {
            end_to_end_graph_over_transport_floor: Ratios::of(slice.ledger.get(Stage::EndToEnd), &e2e),
            plant_wake_lateness_graph_over_timer_floor: Ratios::of(slice.ledger.get(Stage::PlantWakeLateness), &timer),
            end_to_end_graph_over_machine_floor: Ratios::of(slice.ledger.get(Stage::EndToEnd), &machine),
        };
        let mut spoiled_by = Vec::new();
        let steal = pair.steal_ms;
        for (what, ms) in [
            ("timer floor", steal.timer_floor),
            ("transport floor", steal.transport_floor),
            ("machine floor", steal.machine_floor),
            ("graph", steal.graph),
        ] {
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
            machine_floor_end_to_end: PercentilesUs::of(&machine),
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

/// The per-strategy histogram log (floors and graph, ns) and plot, written into the bench
/// directory; their file names.
fn write_log_and_plot(
    plan: &Plan,
    kind: StrategyKind,
    (timer, transport, machine): (&TimerFloor, &TransportFloor, &MachineFloor),
    graph: &GraphRun,
    (wake, end_to_end): (&Histogram<u64>, &Histogram<u64>),
) -> anyhow::Result<(String, String)> {
    let log_name = format!("{}.hlog", kind.name());
    let mut tagged: Vec<(String, &Histogram<u64>)> = vec![
        ("timer_floor".into(), &timer.lateness),
        ("transport_end_to_end".into(), &transport.end_to_end),
        ("transport_hop_plant_to_observer".into(), &transport.hops[0]),
        ("transport_hop_observer_to_controller".into(), &transport.hops[1]),
        ("transport_hop_controller_to_plant".into(), &transport.hops[2]),
        ("transport_plant_wake_lateness".into(), &transport.wake),
    ];
    let hop_names = ["hop_plant_to_observer", "hop_observer_to_controller", "hop_controller_to_plant"];
    for (m, wake) in Wake::ALL.iter().enumerate() {
        tagged.push((format!("machine_{}_end_to_end", wake.name()), &machine.end_to_end[m]));
        for (hop, name) in hop_names.iter().enumerate() {
            tagged.push((format!("machine_{}_{name}", wake.name()), &machine.hops[hop][m]));
        }
    }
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
            PercentileSeries {
                label: "machine floor (futex): end to end (3 hops)".into(),
                points: percentile_points(&machine.end_to_end[0]),
            },
            PercentileSeries { label: "graph: end to end".into(), points: percentile_points(end_to_end) },
        ],
    )?;
    Ok((log_name, plot_name))
}
