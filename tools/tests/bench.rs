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
const LAYOUT: [&str; 24] = [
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
    "/strategies/0/machine_floor/mechanisms/0/end_to_end/p99",
    "/strategies/0/ratios/end_to_end_graph_over_machine_floor/p50",
    "/strategies/0/graph/ledger/end_to_end/p99",
    "/strategies/0/graph/misses/runtime_per_million",
    "/strategies/0/graph/granted/plant/policy",
    "/strategies/0/ratios/end_to_end_graph_over_transport_floor/p50",
    "/strategies/0/histogram_log",
    "/strategies/0/slicing/pairs",
    "/strategies/0/slicing/spoiled_pairs",
    "/strategies/0/slicing/spoiled_rule",
    "/strategies/0/slicing/clean_ratios",
    "/strategies/0/slicing/spread/plant_wake_p99/median",
    "/strategies/0/slicing/slices/0/ratios/plant_wake_lateness_graph_over_timer_floor/p99",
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
    // Two slices of 1 s: floor, graph, floor, graph, the graph paused between them.
    let (ok, stdout, stderr) = kestrel(&["bench", "--duration", "2", "--slice", "1", "--strategies", "default,busy", "--out", &out_text]);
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
        // The machine floor: every tick is one mechanism's, in turn, and either answered on
        // time (recorded end to end, and on each of its three hops) or missed.
        let machine = s.machine_floor.as_ref().unwrap_or_else(|| panic!("{name}: no machine floor"));
        assert_eq!(machine.ticks, 2000, "{name}: the machine floor's ticks");
        let wakes: Vec<&str> = machine.mechanisms.iter().map(|m| m.wake.as_str()).collect();
        assert_eq!(wakes, ["futex", "eventfd", "unix_dgram"], "{name}: the machine floor's mechanisms");
        let per_mechanism: Vec<u64> = machine.mechanisms.iter().map(|m| m.end_to_end.count + m.misses).collect();
        assert_eq!(per_mechanism.iter().sum::<u64>(), 2000, "{name}: every machine floor tick answered or missed: {per_mechanism:?}");
        let (fewest, most) = (per_mechanism.iter().min().unwrap(), per_mechanism.iter().max().unwrap());
        assert!(most - fewest <= 2, "{name}: each mechanism every third tick of each of the 2 slices: {per_mechanism:?}");
        for m in &machine.mechanisms {
            assert_eq!(m.hop_controller_to_plant.count, m.end_to_end.count, "{name}: {}'s last hop of every answered tick", m.wake);
            for hop in [&m.hop_plant_to_observer, &m.hop_observer_to_controller] {
                assert!(hop.count >= m.end_to_end.count, "{name}: {}'s middle hops saw every answered tick", m.wake);
            }
        }
        assert!(s.ratios.end_to_end_graph_over_machine_floor.p50.is_some(), "{name}: the machine floor's ratio");
        let misses = &s.graph.misses;
        for (kind, per_million) in
            [("total", misses.total_per_million), ("platform", misses.platform_per_million), ("runtime", misses.runtime_per_million)]
        {
            assert!(per_million.is_finite(), "{name}: misses.{kind}_per_million");
        }
        // The slices (counts only, never a timing): two pairs of 1000 ticks each, one pause of
        // the graph's plant before each, every graph tick in one slice and none for the pauses.
        let slicing = s.slicing.as_ref().unwrap_or_else(|| panic!("{name}: no slicing"));
        assert_eq!((slicing.slice_s, slicing.pairs, slicing.slices.len()), (1.0, 2, 2), "{name}: slices");
        assert_eq!(slicing.graph_pauses, 2, "{name}: one pause before each graph slice");
        assert_eq!(s.graph.ticks, 2000, "{name}: the pauses added no tick");
        assert_eq!(s.graph.ledger(Stage::PlantWakeLateness).count, 2000, "{name}: no wake-up recorded for a pause");
        assert_eq!(s.timer_floor.wake_lateness.count, 2000, "{name}: the timer floor's slices merged");
        assert!(slicing.spoiled_pairs <= slicing.pairs, "{name}: spoiled pairs");
        assert_eq!(slicing.spoiled_pairs, slicing.slices.iter().filter(|p| !p.spoiled_by.is_empty()).count() as u64, "{name}");
        assert_eq!(slicing.clean_ratios.is_some(), slicing.spoiled_pairs < slicing.pairs, "{name}: clean medians when a pair is clean");
        assert_eq!(slicing.spread.plant_wake_p99.pairs, 2, "{name}: a ratio per pair");
        for (i, pair) in slicing.slices.iter().enumerate() {
            assert_eq!((pair.first_tick, pair.ticks, pair.graph_ticks), (i as u64 * 1000, 1000, 1000), "{name}: pair {i}");
            assert_eq!(pair.timer_floor_wake_lateness.count, 1000, "{name}: pair {i}'s timer floor");
            assert_eq!(pair.graph_plant_wake_lateness.count, 1000, "{name}: pair {i}'s graph wake-ups");
            assert!(pair.transport_floor_end_to_end.count > 0, "{name}: pair {i}'s transport floor");
            assert!(pair.ratios.plant_wake_lateness_graph_over_timer_floor.p99.is_some(), "{name}: pair {i}'s ratio");
        }
        // `ratios` are the medians over the pairs: of two, the mean of both, rounded to three
        // decimals, so within half a thousandth of the exact mean (a mean that ends in 5 may
        // round either way in floating point).
        let pair = |i: usize| slicing.slices[i].ratios.plant_wake_lateness_graph_over_timer_floor.p99.unwrap();
        let mean = (pair(0) + pair(1)) / 2.0;
        let got = s.ratios.plant_wake_lateness_graph_over_timer_floor.p99.expect("a median");
        assert!((got - mean).abs() <= 0.0005 + 1e-9, "{name}: ratios hold the per-pair median: {got} against {mean}");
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
    assert!(recommended.why.as_ref().is_some_and(|why| !why.is_empty()), "the recommendation says why: {recommended:?}");
    let text = std::fs::read_to_string(out.join("bench.txt")).expect("bench.txt");
    assert_eq!(text.matches("  slices: 2 pairs of 1 s").count(), 2, "bench.txt shows each strategy's slices:\n{text}");
    assert!(text.contains("  why: "), "bench.txt says why the default:\n{text}");
    for file in ["bench.txt", "percentiles.png"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    // The log holds floors and graph, readable back as HdrHistogram interval logs.
    let log = std::fs::read_to_string(out.join("default.hlog")).expect("default.hlog");
    for tag in [
        "Tag=timer_floor,",
        "Tag=transport_end_to_end,",
        "Tag=machine_futex_end_to_end,",
        "Tag=machine_eventfd_hop_plant_to_observer,",
        "Tag=machine_unix_dgram_hop_controller_to_plant,",
        "Tag=graph_end_to_end,",
        "Tag=graph_plant_wake_lateness,",
    ] {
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
        (vec!["--slice", "0.5"], "--slice", "0.5"),
        (vec!["--strategies", "hybrid,spin"], "--strategies", "spin"),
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
    base.runtime.wait = Some(wait);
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

/// A lockstep flight paused every 500 ticks, each pause resumed by the test as the bench
/// resumes its slices: the plant's truth digest, the pause ticks it announced and its count.
fn paused_lockstep_digest(dir: &Path) -> (String, Vec<u64>, u64) {
    let mut base = Config::default();
    base.runtime.wait = Some(WaitStrategy::Event);
    let config = kestrel::sim::scenario_config(&base, ScenarioId::S1, Some(20.0), Some(2.0), base.seed).expect("config");
    let mut placement = GraphPlacement::default();
    placement.with_priority("none").expect("--priority none");
    let (pauses, mut handle) = kestrel::flight::Pauses::new(500).expect("pauses");
    let plain = FlightPlan::plain(config, Mode::Lockstep, LawKind::Dsmndobc, Program::Law(LawKind::Dsmndobc), placement, dir.to_path_buf());
    let plan = FlightPlan { executable: PathBuf::from(common::KESTREL), pauses: Some(pauses), ..plain.expect("a plan") };
    let flight = std::thread::spawn(move || Flight::prepare(plan).expect("prepare").fly().expect("fly"));
    let mut paused = Vec::new();
    while let Some(tick) = handle.paused(std::time::Duration::from_secs(60)).expect("the flight pauses or ends") {
        paused.push(tick);
        // Held a while, as the floors' slices hold it: nothing in the flight may mind.
        std::thread::sleep(std::time::Duration::from_millis(300));
        handle.resume().expect("resume");
    }
    let report = flight.join().expect("the flight's thread");
    assert_eq!(report.unhandled_deaths, 0, "the flight lost a process: {:?}", report.deaths);
    assert!(report.events.is_empty(), "a pause is no event of the flight: {:?}", report.events);
    let plant = report.plant.expect("the plant's report");
    assert_eq!((plant.ticks, plant.misses), (2000, 0));
    let monitor = report.monitor.expect("the monitor's report");
    let slices: Vec<(u64, u64)> = monitor.slices.iter().map(|s| (s.first_tick, s.ticks)).collect();
    assert_eq!(slices, [(0, 500), (500, 500), (1000, 500), (1500, 500)], "the monitor's ledger by slice");
    (plant.truth_digest, paused, plant.pauses)
}

#[test]
fn a_paused_lockstep_flight_flies_as_one_never_paused() {
    let _alone = ONE_FLIGHT_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (plain_dir, paused_dir) = (temp_dir("unpaused"), temp_dir("paused"));
    let plain = lockstep_digest(&plain_dir, WaitStrategy::Event);
    let (paused, ticks, pauses) = paused_lockstep_digest(&paused_dir);
    assert_eq!(ticks, [0, 500, 1000, 1500], "a pause before tick 0 and every 500 ticks");
    assert_eq!(pauses, 4);
    assert_eq!(paused, plain, "pauses must not change the flight");
    for path in [&plain_dir, &paused_dir] {
        let _ = std::fs::remove_dir_all(path);
    }
}

#[test]
fn busy_waiting_reproduces_the_event_driven_lockstep_digest() {
    // Under the normal scheduler: a SCHED_FIFO spinner would starve its lower-priority peers.
    let _alone = ONE_FLIGHT_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (event_dir, busy_dir) = (temp_dir("event"), temp_dir("busy"));
    let event = lockstep_digest(&event_dir, WaitStrategy::Event);
    let busy = lockstep_digest(&busy_dir, WaitStrategy::Busy);
    assert_eq!(event, busy, "the waiting strategy must not change the flight");
    let hybrid_dir = temp_dir("hybrid");
    let hybrid = lockstep_digest(&hybrid_dir, WaitStrategy::Hybrid);
    assert_eq!(event, hybrid, "the hybrid waiting strategy must not change the flight");
    for path in [&event_dir, &busy_dir, &hybrid_dir] {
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
    assert_eq!((figures["ticks"].as_u64(), figures["flights"].as_u64()), (Some(300), Some(5)), "{figures}");
    // Each waiting strategy, each flight beside its lockstep floor; the default is the one the
    // configuration resolves to when `[runtime] wait` is unset.
    let strategies = figures["strategies"].as_array().expect("strategies");
    let waits: Vec<&str> = strategies.iter().filter_map(|s| s["wait"].as_str()).collect();
    assert_eq!(waits, ["event", "busy", "hybrid"], "{figures}");
    assert_eq!(figures["default_wait"], Config::default().runtime.wait_in(Mode::Lockstep).name(), "{figures}");
    for strategy in strategies {
        let pairs = strategy["pairs"].as_array().expect("pairs");
        assert_eq!(pairs.len(), 5, "{strategy}");
        for pair in pairs {
            for key in ["ticks_per_s", "ticks_per_s_flying", "floor_ticks_per_s", "ratio_to_floor"] {
                assert!(pair[key].as_f64().is_some_and(|v| v > 0.0), "{key}: {pair}");
            }
        }
    }
    let output = common::kestrel(&["bench", "--inprocess", "--duration", "-1", "--out", out]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--duration -1"));
    let _ = std::fs::remove_dir_all(&dir);
}
