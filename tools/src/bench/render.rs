//! `bench.txt`: the figures of a [`BenchReport`] as lines and tables, a section per strategy
//! (its grants, distributions, ratios, slice pairs, misses and targets), then the recommended
//! default.

use runtime::ledger::Stage;
use runtime::placement::{Granted, Role};

use super::report::{BenchReport, ContenderReport, DmaLatencyGrant, PercentilesUs, Recommendation, SlicingReport, Spread, Targets};
use crate::table::Table;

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
        ("graph end to end p50 within 1.3 x the machine floor's (futex)", targets.end_to_end_p50_within_1_3x_of_machine_floor),
        ("graph end to end p99 within 1.5 x the machine floor's (futex)", targets.end_to_end_p99_within_1_5x_of_machine_floor),
        ("graph end to end p50 within 2 x the sum of the stages' p50", targets.end_to_end_p50_within_2x_of_the_stages),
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
        ("end to end p50 / machine floor", &slicing.spread.end_to_end_p50_machine, &slicing.clean_spread.end_to_end_p50_machine),
        ("end to end p99 / machine floor", &slicing.spread.end_to_end_p99_machine, &slicing.clean_spread.end_to_end_p99_machine),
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

/// `--controller-exec`'s program beside the built-in controller.
fn contender_text(c: &ContenderReport) -> String {
    let mut out = format!("  beside the built-in controller, slice for slice: {}\n", c.program);
    out += &row("built-in controller: stage_controller", &c.builtin_stage);
    out += &row("program: stage_controller", &c.contender_stage);
    out += &row("built-in controller: end to end", &c.builtin_end_to_end);
    out += &row("program: end to end", &c.contender_end_to_end);
    let m = &c.misses;
    out += &format!(
        "  program's flight: {} ticks, misses {} (platform {}, host {}, unexplained {}); end to end p50 {:+.1} µs against the built-in\n",
        c.ticks, m.total, m.platform, m.host, m.runtime, c.end_to_end_p50_difference_us
    );
    for u in &c.unexplained {
        out += &format!("    {}\n", crate::flight::text::unexplained_line(u));
    }
    for d in &c.deaths {
        out += &format!("  program's flight lost {} at tick {} ({})\n", d.role, d.tick, d.status);
    }
    let t = &c.targets;
    let mark = |ok: bool| if ok { "met" } else { "NOT met" };
    out += &format!(
        "  program targets: stage p99 under 200 µs {}; end to end p50 within 20 µs of the built-in's {}; 0 unexplained misses {}\n",
        mark(t.stage_p99_under_200_us),
        mark(t.end_to_end_p50_within_20_us_of_the_builtin),
        mark(t.zero_unexplained_misses)
    );
    out
}

/// The same figures as bench.json, as a table per strategy. Rates and per-million figures are
/// shown as bench.json writes them (`{:?}` keeps the decimal point of whole numbers: 0.0, 50.0).
pub(super) fn render(bench: &BenchReport) -> String {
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
        if let Some(machine) = &s.machine_floor {
            for m in &machine.mechanisms {
                out += &row(&format!("machine {}: end to end", m.wake), &m.end_to_end);
                for (name, hop) in [
                    ("hop_plant_to_observer", &m.hop_plant_to_observer),
                    ("hop_observer_to_controller", &m.hop_observer_to_controller),
                    ("hop_controller_to_plant", &m.hop_controller_to_plant),
                ] {
                    out += &row(&format!("machine {}: {name}", m.wake), hop);
                }
            }
            let misses: Vec<String> = machine.mechanisms.iter().map(|m| format!("{} {}", m.wake, m.misses)).collect();
            out += &format!(
                "  machine floor: {} ticks, each mechanism every third; misses {}; stale replies {}\n",
                machine.ticks,
                misses.join(", "),
                machine.stale_replies
            );
        }
        let fmt = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.3}"));
        let (e2e, wake) = (&s.ratios.end_to_end_graph_over_transport_floor, &s.ratios.plant_wake_lateness_graph_over_timer_floor);
        let machine = &s.ratios.end_to_end_graph_over_machine_floor;
        out += &format!(
            "  ratios graph/machine floor (futex; medians over the slice pairs): end to end p50 {} p99 {} p99.9 {} max {}\n",
            fmt(machine.p50),
            fmt(machine.p99),
            fmt(machine.p99_9),
            fmt(machine.max),
        );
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
        if let Some(c) = &s.contender {
            out += &contender_text(c);
        }
    }
    out += "\n";
    out += &recommendation_text(bench.recommended_default.as_ref());
    out
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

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
}
