//! `kestrel bench` (issue 6): the smoke mode runs and writes a complete, valid report; bad
//! flags are refused before anything starts; and the busy waiting strategy changes no result.
//! No timing is asserted anywhere: the figures are reported, the targets evaluated, never
//! enforced.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kestrel-bench-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn kestrel(args: &[&str]) -> (bool, String, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel")).args(args).output().expect("kestrel runs");
    (output.status.success(), String::from_utf8_lossy(&output.stdout).into_owned(), String::from_utf8_lossy(&output.stderr).into_owned())
}

fn summary_is_complete(summary: &Value, what: &str) {
    assert!(summary["count"].as_u64().unwrap_or(0) > 0, "{what} has no samples: {summary}");
    for key in ["p50", "p99", "p99_9", "p99_99", "max"] {
        assert!(summary[key].is_number(), "{what}.{key} missing: {summary}");
    }
}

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
    let bench: Value = serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).expect("bench.json")).expect("JSON");
    for key in ["kernel", "preemption", "cpu_model", "governor", "cpuidle_driver", "isolated_cores", "hz", "timer_slack_ns"] {
        assert!(bench["environment"][key].is_string(), "environment.{key}: {}", bench["environment"]);
    }
    let strategies = bench["strategies"].as_array().expect("strategies");
    let names: Vec<&str> = strategies.iter().filter_map(|s| s["name"].as_str()).collect();
    assert_eq!(names, ["default", "busy"]);
    for s in strategies {
        let name = s["name"].as_str().unwrap();
        summary_is_complete(&s["timer_floor"]["wake_lateness"], &format!("{name} timer floor"));
        for distribution in ["end_to_end", "hop_plant_to_observer", "hop_observer_to_controller", "hop_controller_to_plant"] {
            summary_is_complete(&s["transport_floor"][distribution], &format!("{name} transport floor {distribution}"));
        }
        for distribution in ["plant_wake_lateness", "end_to_end", "data_age", "hop_plant_to_observer"] {
            summary_is_complete(&s["graph"]["ledger"][distribution], &format!("{name} graph {distribution}"));
        }
        assert!(s["graph"]["ticks"].as_u64().unwrap_or(0) > 0, "{name}: graph ticks");
        for kind in ["total", "platform", "runtime"] {
            assert!(s["graph"]["misses"][kind].is_u64(), "{name}: misses.{kind}");
            assert!(s["graph"]["misses"][&format!("{kind}_per_million")].is_number(), "{name}: misses.{kind}_per_million");
        }
        assert!(s["ratios"]["end_to_end_graph_over_transport_floor"]["p50"].is_number(), "{name}: ratios");
        assert!(s["ratios"]["plant_wake_lateness_graph_over_timer_floor"]["p99"].is_number(), "{name}: ratios");
        assert!(s["timer_floor"]["granted"]["policy"].is_string(), "{name}: granted policy of the timer floor");
        assert!(s["graph"]["granted"]["plant"]["policy"].is_string(), "{name}: granted policy of the plant");
        assert_eq!(s["transport_floor"]["namespace_leftovers"], Value::Array(vec![]), "{name}: transport floor leftovers");
        assert_eq!(s["graph"]["namespace_leftovers"], Value::Array(vec![]), "{name}: graph leftovers");
        for file in ["histogram_log", "plot"] {
            let path = out.join(s[file].as_str().expect("file name"));
            assert!(std::fs::metadata(&path).map(|m| m.len() > 0).unwrap_or(false), "{} missing or empty", path.display());
        }
    }
    assert_eq!(strategies[0]["wait"], "event");
    assert_eq!(strategies[1]["wait"], "busy");
    assert!(bench["recommended_default"]["strategy"].is_string());
    for file in ["bench.txt", "percentiles.png"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    // The log holds floors and graph, readable back as HdrHistogram interval logs.
    let log = std::fs::read_to_string(out.join("default.hlog")).expect("default.hlog");
    for tag in ["Tag=timer_floor,", "Tag=transport_end_to_end,", "Tag=graph_end_to_end,", "Tag=graph_plant_wake_lateness,"] {
        assert!(log.contains(tag), "{tag} missing from default.hlog");
    }
    let _ = std::fs::remove_dir_all(&out);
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

fn lockstep_digest(dir: &Path, config: Option<&Path>) -> String {
    let dir_text = dir.display().to_string();
    let mut args = vec!["fly", "--mode", "lockstep", "--scenario", "s1", "--wind", "20", "--duration", "2", "--priority", "none"];
    args.extend(["--run-dir", &dir_text]);
    let config_text = config.map(|c| c.display().to_string());
    if let Some(config) = &config_text {
        args.extend(["--config", config]);
    }
    let (ok, stdout, stderr) = kestrel(&args);
    assert!(ok, "fly failed:\n{stdout}\n{stderr}");
    let run = std::fs::read_dir(dir).expect("run dir").flatten().next().expect("a run").path();
    let report: Value = serde_json::from_str(&std::fs::read_to_string(run.join("report.json")).expect("report")).expect("JSON");
    assert_eq!(report["plant"]["ticks"], 2000);
    report["plant"]["truth_digest"].as_str().expect("digest").to_string()
}

#[test]
fn busy_waiting_reproduces_the_event_driven_lockstep_digest() {
    // Under the normal scheduler: a SCHED_FIFO spinner would starve its lower-priority peers.
    let _alone = ONE_FLIGHT_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (event_dir, busy_dir) = (temp_dir("event"), temp_dir("busy"));
    let config = temp_dir("busy-config").with_extension("toml");
    std::fs::write(&config, "[runtime]\nwait = \"busy\"\n").expect("config");
    let event = lockstep_digest(&event_dir, None);
    let busy = lockstep_digest(&busy_dir, Some(&config));
    assert_eq!(event, busy, "the waiting strategy must not change the flight");
    for path in [&event_dir, &busy_dir] {
        let _ = std::fs::remove_dir_all(path);
    }
    let _ = std::fs::remove_file(&config);
}
