//! `kestrel bench` (issue 6): the smoke mode runs and writes a complete, valid report; bad
//! flags are refused before anything starts; and the busy waiting strategy changes no result.
//! No timing is asserted anywhere: the figures are reported, the targets evaluated, never
//! enforced.

use std::path::{Path, PathBuf};

use controller::LawKind;
use graph::{Config, ScenarioId};
use kestrel::bench::{BenchReport, PercentilesUs, StrategyKind};
use kestrel::flight::{Flight, FlightPlan, Program};
use runtime::channel::WaitStrategy;
use runtime::ledger::Stage;
use runtime::pipeline::Mode;
use runtime::placement::{GraphPlacement, Role};

mod common;

fn temp_dir(name: &str) -> PathBuf {
    common::unused_dir(&format!("bench-{name}"))
}

fn kestrel(args: &[&str]) -> (bool, String, String) {
    let output = common::kestrel(args);
    (output.status.success(), String::from_utf8_lossy(&output.stdout).into_owned(), String::from_utf8_lossy(&output.stderr).into_owned())
}

/// Samples, and every percentile a number (the type has one for each; a number it must be).
fn summary_is_complete(summary: &PercentilesUs, what: &str) {
    assert!(summary.count > 0, "{what} has no samples: {summary:?}");
    for (key, value) in
        [("p50", summary.p50), ("p99", summary.p99), ("p99_9", summary.p99_9), ("p99_99", summary.p99_99), ("max", summary.max)]
    {
        assert!(value.is_finite(), "{what}.{key} is not a number: {summary:?}");
    }
}

/// The keys of bench.json that others read by name (`.ci/run`, the README, the published
/// benchmarks in docs/): the typed read below cannot see a field renamed on both sides.
const LAYOUT: [&str; 16] = [
    "/environment/kernel",
    "/duration_s",
    "/rate_hz",
    "/load/kind",
    "/strategies/0/name",
    "/strategies/0/wait",
    "/strategies/0/timer_floor/wake_lateness/p99_99",
    "/strategies/0/timer_floor/granted/policy",
    "/strategies/0/transport_floor/end_to_end/p99_9",
    "/strategies/0/transport_floor/namespace_leftovers",
    "/strategies/0/graph/ledger/end_to_end/p99",
    "/strategies/0/graph/misses/runtime_per_million",
    "/strategies/0/graph/granted/plant/policy",
    "/strategies/0/ratios/end_to_end_graph_over_transport_floor/p50",
    "/strategies/0/histogram_log",
    "/recommended_default/strategy",
];

/// The flights of this file, one at a time: a busy-waiting lockstep flight under the normal
/// scheduler beside the smoke run's SCHED_FIFO processes on the same core was starved past the
/// 5 s watchdog once.
static ONE_FLIGHT_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn smoke_run_writes_bench_json_logs_and_plots() {
    let _alone = ONE_FLIGHT_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = temp_dir("smoke");
    let out_text = out.display().to_string();
    let (ok, stdout, stderr) = kestrel(&["bench", "--duration", "2", "--strategies", "default,busy", "--out", &out_text]);
    assert!(ok, "kestrel bench failed:\n{stdout}\n{stderr}");
    let text = std::fs::read_to_string(out.join("bench.json")).expect("bench.json");
    let raw: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    for pointer in LAYOUT {
        assert!(raw.pointer(pointer).is_some(), "bench.json has no {pointer}");
    }
    // Read raw: the typed environment fills in a missing `hz` or `timer_slack_ns` (files
    // written before they existed), so only the JSON shows they were written.
    for key in ["kernel", "preemption", "cpu_model", "governor", "cpuidle_driver", "isolated_cores", "hz", "timer_slack_ns"] {
        assert!(raw["environment"][key].is_string(), "environment.{key}: {}", raw["environment"]);
    }
    let bench: BenchReport = serde_json::from_str(&text).expect("bench.json reads as a BenchReport");
    let strategies = &bench.strategies;
    let names: Vec<StrategyKind> = strategies.iter().map(|s| s.name).collect();
    assert_eq!(names, [StrategyKind::Default, StrategyKind::Busy]);
    for s in strategies {
        let name = s.name.name();
        summary_is_complete(&s.timer_floor.wake_lateness, &format!("{name} timer floor"));
        let floor = &s.transport_floor;
        for (distribution, summary) in [
            ("end_to_end", &floor.end_to_end),
            ("hop_plant_to_observer", &floor.hop_plant_to_observer),
            ("hop_observer_to_controller", &floor.hop_observer_to_controller),
            ("hop_controller_to_plant", &floor.hop_controller_to_plant),
        ] {
            summary_is_complete(summary, &format!("{name} transport floor {distribution}"));
        }
        for stage in [Stage::PlantWakeLateness, Stage::EndToEnd, Stage::DataAge, Stage::HopPlantToObserver] {
            let summary = s.graph.ledger.get(&stage).unwrap_or_else(|| panic!("{name}: graph ledger has no {}", stage.name()));
            summary_is_complete(summary, &format!("{name} graph {}", stage.name()));
        }
        assert!(s.graph.ticks > 0, "{name}: graph ticks");
        let misses = &s.graph.misses;
        for (kind, per_million) in
            [("total", misses.total_per_million), ("platform", misses.platform_per_million), ("runtime", misses.runtime_per_million)]
        {
            assert!(per_million.is_finite(), "{name}: misses.{kind}_per_million");
        }
        assert!(s.ratios.end_to_end_graph_over_transport_floor.p50.is_some(), "{name}: ratios");
        assert!(s.ratios.plant_wake_lateness_graph_over_timer_floor.p99.is_some(), "{name}: ratios");
        assert!(!s.timer_floor.granted.policy.is_empty(), "{name}: granted policy of the timer floor");
        let plant = s.graph.granted.get(Role::Plant.name()).unwrap_or_else(|| panic!("{name}: no grant of the plant"));
        assert!(!plant.policy.is_empty(), "{name}: granted policy of the plant");
        assert_eq!(s.transport_floor.namespace_leftovers, Vec::<String>::new(), "{name}: transport floor leftovers");
        assert_eq!(s.graph.namespace_leftovers, Vec::<String>::new(), "{name}: graph leftovers");
        for file in [&s.histogram_log, &s.plot] {
            let path = out.join(file);
            assert!(std::fs::metadata(&path).map(|m| m.len() > 0).unwrap_or(false), "{} missing or empty", path.display());
        }
    }
    assert_eq!(strategies[0].wait, WaitStrategy::Event);
    assert_eq!(strategies[1].wait, WaitStrategy::Busy);
    let recommended = bench.recommended_default.as_ref().expect("a recommended default");
    assert!(names.contains(&recommended.strategy), "the recommendation is one of the strategies measured: {recommended:?}");
    for file in ["bench.txt", "percentiles.png"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    // The log holds floors and graph, readable back as HdrHistogram interval logs.
    let log = std::fs::read_to_string(out.join("default.hlog")).expect("default.hlog");
    for tag in ["Tag=timer_floor,", "Tag=transport_end_to_end,", "Tag=graph_end_to_end,", "Tag=graph_plant_wake_lateness,"] {
        assert!(log.contains(tag), "{tag} missing from default.hlog");
    }
    let tags: Vec<String> =
        runtime::ledger::read_log(&out.join("default.hlog")).expect("default.hlog reads back").into_iter().map(|(tag, _)| tag).collect();
    assert!(tags.iter().any(|t| t == "graph_end_to_end"), "default.hlog reads back with its tags: {tags:?}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_published_benchmarks_read_as_a_bench_report() {
    // The layout is kept: bench.json files written before the typed report read with it.
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/benchmarks");
    let mut read = 0;
    for entry in std::fs::read_dir(&docs).unwrap_or_else(|e| panic!("{}: {e}", docs.display())).flatten() {
        let path = entry.path().join("bench.json");
        if path.is_file() {
            let text = std::fs::read_to_string(&path).expect("bench.json");
            let bench: BenchReport = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!bench.strategies.is_empty(), "{}: no strategy", path.display());
            read += 1;
        }
    }
    assert!(read > 0, "no bench.json under {}", docs.display());
}

#[test]
fn bad_flags_are_refused_with_flag_value_and_allowed_before_anything_starts() {
    for (args, flag, value) in [
        (vec!["--strategies", "default,spin"], "--strategies", "spin"),
        (vec!["--strategies", "busy,busy"], "--strategies", "busy"),
        (vec!["--load", "gpu"], "--load", "gpu"),
        (vec!["--duration", "0"], "--duration", "0"),
        (vec!["--rate", "5"], "--rate", "5"),
    ] {
        let out = temp_dir("bad-flags");
        let out_text = out.display().to_string();
        let mut all = vec!["bench", "--out", &out_text];
        all.extend(args.iter().copied());
        let (ok, stdout, stderr) = kestrel(&all);
        assert!(!ok, "{args:?} must fail");
        assert!(stderr.contains(flag) && stderr.contains(value) && stderr.contains("expected"), "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "one message: {stderr}");
        assert!(!stdout.contains("timer floor"), "nothing started: {stdout}");
        assert!(!out.exists(), "{args:?}: the out directory was created");
    }
}

/// A 2 s lockstep `s1` flight at W20 under the normal scheduler, flown by the flight library;
/// the plant's truth digest.
fn lockstep_digest(dir: &Path, wait: WaitStrategy) -> String {
    let mut base = Config::default();
    base.runtime.wait = wait;
    let config = kestrel::sim::scenario_config(&base, ScenarioId::S1, Some(20.0), Some(2.0), base.seed).expect("config");
    let mut placement = GraphPlacement::default();
    placement.with_priority("none").expect("--priority none");
    let plain = FlightPlan::plain(config, Mode::Lockstep, LawKind::Dsmndobc, Program::Law(LawKind::Dsmndobc), placement, dir.to_path_buf());
    // The roles are run by `kestrel`, not by this test's own executable.
    let plan = FlightPlan { executable: PathBuf::from(common::KESTREL), ..plain.expect("a plan") };
    let report = Flight::prepare(plan).expect("prepare").fly().expect("fly");
    assert_eq!(report.unhandled_deaths, 0, "the flight lost a process: {:?}", report.deaths);
    let plant = report.plant.expect("the plant's report");
    assert_eq!(plant.ticks, 2000);
    plant.truth_digest
}

#[test]
fn busy_waiting_reproduces_the_event_driven_lockstep_digest() {
    // Under the normal scheduler: a SCHED_FIFO spinner would starve its lower-priority peers.
    let _alone = ONE_FLIGHT_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (event_dir, busy_dir) = (temp_dir("event"), temp_dir("busy"));
    let event = lockstep_digest(&event_dir, WaitStrategy::Event);
    let busy = lockstep_digest(&busy_dir, WaitStrategy::Busy);
    assert_eq!(event, busy, "the waiting strategy must not change the flight");
    for path in [&event_dir, &busy_dir] {
        let _ = std::fs::remove_dir_all(path);
    }
}

/// `kestrel bench --inprocess` and `--lockstep` measure what they say, and count it: the ticks
/// of the flight, the pairs taken in turn, the flights flown (their timings are reported, never
/// asserted).
#[test]
fn the_inprocess_and_lockstep_benches_write_their_figures() {
    let dir = common::temp_dir("bench-loops");
    let out = dir.to_str().expect("utf-8");
    let output = common::kestrel(&["bench", "--inprocess", "--duration", "0.5", "--out", out]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let figures: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("inprocess.json")).expect("inprocess.json")).expect("JSON");
    assert_eq!(figures["ticks"], 500);
    assert_eq!(figures["ratios"].as_array().map(Vec::len), Some(9));
    assert!(figures["ratio_to_bare_tick"].as_f64().is_some_and(|r| r > 0.0), "{figures}");
    let output = common::kestrel(&["bench", "--lockstep", "--duration", "0.3", "--out", out]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let figures: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("lockstep.json")).expect("lockstep.json")).expect("JSON");
    assert_eq!((figures["ticks"].as_u64(), figures["flights"].as_u64()), (Some(300), Some(3)), "{figures}");
    let output = common::kestrel(&["bench", "--inprocess", "--duration", "-1", "--out", out]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--duration -1"));
    let _ = std::fs::remove_dir_all(&dir);
}
