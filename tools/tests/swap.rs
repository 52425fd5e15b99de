//! Hot swaps in lockstep (ARCHITECTURE 6): a swap to the same law with the same gains is
//! invisible in the truth digest, and a swap between laws equals an `inprocess` run that
//! changes law at the same tick. The old controller stops cleanly and nothing is left behind.

use std::path::PathBuf;
use std::process::Command;

use controller::LawKind;
use runtime::ipc::Namespace;
use runtime::{run_inprocess_with_swaps, Config, LawChange};
use serde_json::Value;

const DURATION: f64 = 3.0;
const SWAP_TICK: u64 = 1500;

fn fly(law: LawKind, swap: Option<&str>, name: &str) -> Value {
    let extra: Vec<&str> = swap.map(|swap| vec!["--swap-at", swap]).unwrap_or_default();
    fly_with(law, &extra, name)
}

/// A 3 s lockstep s1 flight (W20 = 20, seed 4) with `extra` flags; its report.
fn fly_with(law: LawKind, extra: &[&str], name: &str) -> Value {
    let dir = std::env::temp_dir().join(format!("kestrel-swap-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut command = Command::new(env!("CARGO_BIN_EXE_kestrel"));
    command
        .args(["fly", "--scenario", "s1", "--wind", "20", "--controller", law.name(), "--mode", "lockstep"])
        .args(["--seed", "4", "--duration", &DURATION.to_string()])
        .args(extra)
        .arg("--run-dir")
        .arg(&dir);
    let output = command.output().expect("kestrel runs");
    assert!(output.status.success(), "fly failed: {}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let run_id = stdout.lines().next().and_then(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).expect("run id");
    assert!(Namespace::leftovers(run_id).is_empty(), "left in /dev/shm");
    let path: PathBuf = dir.join(run_id).join("report.json");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(path).expect("report")).expect("json");
    let _ = std::fs::remove_dir_all(&dir);
    report
}

fn assert_swapped(report: &Value) {
    let swaps = report["plant"]["swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1, "{report}");
    assert_eq!(swaps[0]["outcome"], "swapped", "{}", swaps[0]);
    assert_eq!(swaps[0]["tick"], SWAP_TICK);
    assert_eq!(swaps[0]["generation"], 2);
    assert!(swaps[0]["consecutive_shadow_commands"].as_u64().unwrap() >= 200, "N on-time shadow commands first");
    assert!(report["deaths"].as_array().unwrap().is_empty(), "the old controller stopped cleanly: {report}");
    let controllers = report["controllers"].as_array().expect("controllers");
    assert!(controllers.iter().all(|c| c["report"]["pid"].is_u64()), "both reported: {controllers:?}");
    assert_eq!(report["monitor"]["truth_digest"], report["plant"]["truth_digest"]);
    assert_eq!(report["monitor"]["command_digest"], report["plant"]["command_digest"], "the monitor followed the switch");
}

#[test]
fn a_swap_to_the_same_law_is_invisible() {
    let plain = fly(LawKind::Dsmndobc, None, "plain");
    let swapped = fly(LawKind::Dsmndobc, Some("1.5s:dsmndobc"), "same");
    assert_swapped(&swapped);
    assert_eq!(swapped["plant"]["swaps"][0]["max_command_difference"], 0.0, "identical commands over the shadow window");
    assert_eq!(swapped["plant"]["truth_digest"], plain["plant"]["truth_digest"], "the swap cannot be seen in the truth");
    assert_eq!(swapped["plant"]["command_digest"], plain["plant"]["command_digest"]);
}

#[test]
fn a_swap_between_laws_equals_an_inprocess_law_change_at_the_same_tick() {
    let swapped = fly(LawKind::Dsmndobc, Some(&format!("{SWAP_TICK}:smc")), "laws");
    assert_swapped(&swapped);
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(DURATION);
    config.seed = 4;
    let changed = run_inprocess_with_swaps(&config, LawKind::Dsmndobc, &[LawChange { tick: SWAP_TICK, law: LawKind::Smc }], |_| {})
        .expect("runs");
    let unchanged = runtime::run_inprocess(&config, LawKind::Dsmndobc, |_| {}).expect("runs");
    assert_eq!(swapped["plant"]["truth_digest"], changed.truth_digest.hex(), "lockstep swap = inprocess law change");
    assert_ne!(changed.truth_digest, unchanged.truth_digest, "and the law change is visible");
}

#[test]
fn a_bad_swap_request_is_refused_before_anything_starts() {
    for bad in ["20:unknown", "0:smc", "99999s:smc", "smc", "x:pd"] {
        let output = Command::new(env!("CARGO_BIN_EXE_kestrel"))
            .args(["fly", "--mode", "lockstep", "--duration", "2", "--swap-at", bad, "--run-dir"])
            .arg(std::env::temp_dir().join("kestrel-swap-test-never"))
            .output()
            .expect("kestrel runs");
        assert!(!output.status.success(), "{bad} accepted");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains("--swap-at") && stderr.contains("TIME:LAW"), "{bad}: {stderr}");
        assert!(!String::from_utf8_lossy(&output.stdout).contains("run "), "{bad}: nothing started");
    }
    assert!(!std::env::temp_dir().join("kestrel-swap-test-never").exists(), "no run directory made");
}

#[test]
fn repeated_swaps_with_a_standby_chain_generations_like_inprocess_law_changes() {
    let extra = ["--swap-at", "2000:pd", "--swap-at", "1000:smc", "--standby", "dsmndobc"];
    let report = fly_with(LawKind::Dsmndobc, &extra, "chain");
    // Generation 2 is the standby; the swaps, in tick order, are 3 (smc) and 4 (pd).
    let swaps: Vec<(u64, u64, u64, String)> = report["plant"]["swaps"]
        .as_array()
        .expect("swaps")
        .iter()
        .map(|s| (s["tick"].as_u64().unwrap(), s["previous_generation"].as_u64().unwrap(), s["generation"].as_u64().unwrap(), s["outcome"].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(swaps, [(1000, 1, 3, "swapped".to_string()), (2000, 3, 4, "swapped".to_string())], "{report}");
    assert_eq!(report["active_generation"], 4);
    assert!(report["deaths"].as_array().unwrap().is_empty(), "every retired controller stopped cleanly: {report}");
    assert!(report["plant"]["failover"].is_null(), "the standby never had to take over");
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(DURATION);
    config.seed = 4;
    let changes = [LawChange { tick: 1000, law: LawKind::Smc }, LawChange { tick: 2000, law: LawKind::Pd }];
    let changed = run_inprocess_with_swaps(&config, LawKind::Dsmndobc, &changes, |_| {}).expect("runs");
    assert_eq!(report["plant"]["misses"], 0, "lockstep never misses, standby or not: {}", report["plant"]);
    assert_eq!(report["plant"]["truth_digest"], changed.truth_digest.hex(), "two lockstep swaps = two inprocess law changes");
    assert_eq!(report["monitor"]["truth_digest"], report["plant"]["truth_digest"], "the monitor followed both switches");
}
