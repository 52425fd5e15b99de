//! Failover (ARCHITECTURE 6), in realtime, in its own test binary so that no other flight
//! shares the real-time core: SIGKILL of the active controller with a standby running puts the
//! plant on the standby within M ticks, nothing non-finite reaches the plant and the flight
//! ends within normal tracking bounds; without a standby the plant holds the last command for
//! exactly M consecutive missed ticks and then applies the configured safe command.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

const MISSES: u64 = 3; // [failover] misses, the default

/// The controller of `generation` in the run.
fn controller_pid(run_id: &str, generation: u64) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|entry| {
        let pid = entry.file_name().to_string_lossy().parse::<u32>().ok()?;
        let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
        let args: Vec<String> = String::from_utf8_lossy(&cmdline).split('\0').map(String::from).collect();
        let has = |pair: [&str; 2]| args.windows(2).any(|w| w[0] == pair[0] && w[1] == pair[1]);
        (has(["role", "controller"]) && has(["--run-id", run_id]) && has(["--generation", &generation.to_string()])).then_some(pid)
    })
}

/// Fly realtime with `extra` flags, SIGKILL controller generations at the given seconds into the
/// flight (each waited for until it runs), return the report.
fn fly_and_kill_at(extra: &[&str], duration: f64, kills: &[(f64, u64)], name: &str) -> Value {
    let dir = std::env::temp_dir().join(format!("kestrel-failover-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut command = Command::new(env!("CARGO_BIN_EXE_kestrel"));
    command.args(["fly", "--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", "realtime"]);
    command.args(["--duration", &duration.to_string()]).args(extra);
    let mut child = command.arg("--run-dir").arg(&dir).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().expect("starts");
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut first).unwrap();
    let run_id = first.strip_prefix("run ").and_then(|l| l.split(':').next()).expect("run id").to_string();
    let started = std::time::Instant::now();
    for &(at, generation) in kills {
        std::thread::sleep(Duration::from_secs_f64(at).saturating_sub(started.elapsed()));
        let pid = loop {
            if let Some(pid) = controller_pid(&run_id, generation) {
                break pid;
            }
            assert!(started.elapsed().as_secs_f64() < duration, "controller {generation} never ran");
            std::thread::sleep(Duration::from_millis(10));
        };
        // SAFETY: kill with a valid pid and signal.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    }
    let status = child.wait().expect("ends");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(&run_id).join("report.json")).expect("report")).expect("json");
    assert!(runtime::ipc::Namespace::leftovers(&run_id).is_empty(), "nothing left in /dev/shm");
    assert!(status.success(), "a handled death is not a failed flight: {report}");
    let _ = std::fs::remove_dir_all(&dir);
    report
}

/// Fly 6 s realtime, SIGKILL the active DSMNDOBC controller after 2 s, return the report.
fn fly_and_kill(standby: Option<&str>, name: &str) -> Value {
    let extra: Vec<&str> = standby.map(|s| vec!["--standby", s]).unwrap_or_default();
    fly_and_kill_at(&extra, 6.0, &[(2.0, 1)], name)
}

/// The two cases run one after the other, so that only one flight holds the real-time core.
#[test]
fn failover_and_safe_command() {
    the_standby_takes_over_within_m_ticks_of_the_active_controllers_death();
    without_a_standby_the_plant_holds_m_ticks_then_applies_the_safe_command();
    with_restart_a_replacement_becomes_the_standby_and_takes_over_at_the_next_death();
}

fn with_restart_a_replacement_becomes_the_standby_and_takes_over_at_the_next_death() {
    // Generation 1 (dsmndobc) dies at 2 s: standby 2 (pd) takes over and dsmndobc comes back as
    // standby 3; generation 2 dies at 4 s: 3 takes over, and pd comes back as standby 4.
    let report = fly_and_kill_at(&["--standby", "pd", "--restart"], 6.0, &[(2.0, 1), (4.0, 2)], "restart");
    let plant = &report["plant"];
    let events: Vec<(String, u64)> = report["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["kind"].as_str().unwrap().to_string(), e["generation"].as_u64().unwrap()))
        .collect();
    let expected = [("failover", 2), ("standby", 3), ("failover", 3), ("standby", 4)].map(|(k, g)| (k.to_string(), g));
    assert_eq!(events, expected, "{report}");
    assert_eq!(report["active_generation"], 3);
    let deaths: Vec<u64> = report["deaths"].as_array().unwrap().iter().map(|d| d["generation"].as_u64().unwrap()).collect();
    assert_eq!(deaths, [1, 2], "the two killed, and no other");
    let programs: Vec<&str> = report["controllers"].as_array().unwrap().iter().map(|c| c["program"].as_str().unwrap()).collect();
    assert_eq!(programs, ["dsmndobc", "pd", "dsmndobc", "pd"], "each replacement runs the program that died");
    assert_eq!(plant["refused"]["non_finite"], 0);
    assert!(plant["divergence"].is_null(), "{report}");
    assert_eq!(plant["ticks"], 6000, "the flight flew to its end");
    // Each failover followed its death within M ticks.
    let death_ticks: Vec<u64> = report["deaths"].as_array().unwrap().iter().map(|d| d["tick"].as_u64().unwrap()).collect();
    let failover_ticks: Vec<u64> = report["events"].as_array().unwrap().iter().filter(|e| e["kind"] == "failover").map(|e| e["tick"].as_u64().unwrap()).collect();
    for (death, failover) in death_ticks.iter().zip(&failover_ticks) {
        assert!(*failover >= death.saturating_sub(1) && *failover <= death + MISSES, "death at {death}, failover at {failover}");
    }
}

fn the_standby_takes_over_within_m_ticks_of_the_active_controllers_death() {
    let report = fly_and_kill(Some("pd"), "standby");
    let plant = &report["plant"];
    let death = report["deaths"][0]["tick"].as_u64().expect("the death is reported");
    let failover = plant["failover"]["tick"].as_u64().expect("a failover happened");
    assert_eq!(plant["failover"]["generation"], 2);
    assert!(failover >= death.saturating_sub(1) && failover <= death + MISSES, "death at {death}, failover at {failover}");
    assert_eq!(plant["refused"]["non_finite"], 0, "nothing non-finite offered");
    assert!(plant["divergence"].is_null(), "{report}");
    assert_eq!(plant["ticks"], 6000, "the flight flew to its end");
    // Until the failover the standby stood by, so the plant held rather than go safe; after it
    // there is no standby left, and a long host stall could rightly end in the safe command.
    assert!(plant["safe_command_from"].as_u64().is_none_or(|t| t > failover), "no safe command while a standby stood by: {plant}");
    let position_max = report["monitor"]["tracking_max"].as_array().unwrap().iter().find(|e| e[0] == "position").unwrap()[1]
        .as_f64()
        .unwrap();
    assert!(position_max < 0.1, "within normal tracking bounds: max position error {position_max} m");
    assert_eq!(report["monitor"]["truth_digest"], plant["truth_digest"], "the monitor followed the failover");
}

fn without_a_standby_the_plant_holds_m_ticks_then_applies_the_safe_command() {
    let report = fly_and_kill(None, "safe");
    let plant = &report["plant"];
    let safe_from = plant["safe_command_from"].as_u64().expect("the safe command was applied");
    let misses: Vec<u64> = report["monitor"]["miss_ticks"].as_array().unwrap().iter().map(|t| t.as_u64().unwrap()).collect();
    // The M ticks before the safe command were consecutive misses with the last command held.
    for tick in safe_from - MISSES..safe_from {
        assert!(misses.contains(&tick), "tick {tick} before the safe command was a held miss");
    }
    assert!(plant["held_ticks"].as_u64().unwrap() >= MISSES);
    let events = report["events"].as_array().expect("events");
    assert!(events.iter().any(|e| e["tick"] == safe_from && e["event"].as_str().unwrap().contains("safe command")), "{events:?}");
    assert!(plant["failover"].is_null());
}
