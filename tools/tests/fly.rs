//! The process graph over iceoryx2 (ARCHITECTURE 3, 5): a `lockstep` flight of separate plant,
//! observer and controller processes reproduces the `inprocess` truth digest bit for bit, for
//! every law and two seeds; repeated lockstep flights agree; a flight leaves nothing in
//! /dev/shm; a realtime flight runs and reports its ledger.

use std::path::PathBuf;
use std::process::Command;

use controller::LawKind;
use runtime::{run_inprocess, Config};

const DURATION: f64 = 3.0;

fn run_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kestrel-fly-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Fly and return the report.json of the run.
fn fly(law: LawKind, seed: u64, mode: &str, dir: &PathBuf) -> serde_json::Value {
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["fly", "--scenario", "s1", "--wind", "20", "--controller", law.name(), "--mode", mode])
        .args(["--seed", &seed.to_string(), "--duration", &DURATION.to_string()])
        .arg("--run-dir")
        .arg(dir)
        .output()
        .expect("kestrel runs");
    assert!(output.status.success(), "fly failed: {}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let run_id = stdout.lines().next().and_then(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).expect("run id line");
    assert!(
        runtime::ipc::Namespace::leftovers(run_id).is_empty(),
        "run {run_id} left files in /dev/shm: {:?}",
        runtime::ipc::Namespace::leftovers(run_id)
    );
    let report = std::fs::read_to_string(dir.join(run_id).join("report.json")).expect("report.json written");
    serde_json::from_str(&report).expect("report.json is JSON")
}

fn inprocess_digest(law: LawKind, seed: u64) -> String {
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(DURATION);
    config.seed = seed;
    run_inprocess(&config, law, |_| {}).expect("runs").truth_digest.hex()
}

#[test]
fn lockstep_processes_reproduce_the_inprocess_truth_digest() {
    let dir = run_dir("determinism");
    for law in LawKind::ALL {
        for seed in [1, 2] {
            let report = fly(law, seed, "lockstep", &dir);
            let plant = &report["plant"];
            assert_eq!(plant["ticks"], (DURATION * 1000.0) as u64, "{law:?} seed {seed}: every tick flown");
            assert_eq!(plant["truth_digest"], inprocess_digest(law, seed), "{law:?} seed {seed}: lockstep = inprocess");
            assert_eq!(plant["misses"], 0, "lockstep never misses");
            for role in ["plant", "observer", "controller_process"] {
                for count in ["gaps", "duplicates", "stale"] {
                    assert_eq!(report[role][count], 0, "{role} {count} in lockstep");
                }
            }
        }
    }
    let first = fly(LawKind::Dsmndobc, 1, "lockstep", &dir);
    let again = fly(LawKind::Dsmndobc, 1, "lockstep", &dir);
    assert_eq!(first["plant"]["truth_digest"], again["plant"]["truth_digest"], "repeated lockstep flights agree");
    assert_eq!(first["plant"]["command_digest"], again["plant"]["command_digest"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Realtime asserts counts, never timings: every tick is accounted for, as applied or missed,
/// and the ledger has one wake-up record per tick.
#[test]
fn realtime_flight_accounts_for_every_tick() {
    let dir = run_dir("realtime");
    let report = fly(LawKind::Dsmndobc, 1, "realtime", &dir);
    let plant = &report["plant"];
    let ticks = plant["ticks"].as_u64().expect("ticks");
    assert_eq!(ticks, (DURATION * 1000.0) as u64);
    assert_eq!(plant["wake_lateness"]["count"].as_u64(), Some(ticks));
    let misses = plant["misses"].as_u64().expect("misses");
    assert_eq!(plant["end_to_end"]["count"].as_u64(), Some(ticks - misses), "every applied command has a latency");
    assert_eq!(plant["platform_misses"].as_u64().unwrap() + plant["runtime_misses"].as_u64().unwrap(), misses);
    let _ = std::fs::remove_dir_all(&dir);
}
