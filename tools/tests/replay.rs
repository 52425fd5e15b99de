//! `kestrel replay`: a flight re-simulated from its records reproduces its truth bit for bit —
//! a realtime flight with misses forced by a stall, a swap and a standby; a lockstep flight
//! with a controller killed and a failover; a log cut short by its monitor's death — and a
//! replay under another configuration names the first tick that differs.

mod common;

use std::path::{Path, PathBuf};

use kestrel::flight::{EventKind, FlightReport};

fn run_dir(report: &FlightReport, dir: &Path) -> PathBuf {
    dir.join(&report.run_id)
}

/// `kestrel replay RUN`: its exit code and what it printed.
fn replay(run: &Path) -> (Option<i32>, String) {
    let output = common::kestrel(&["replay", run.to_str().expect("utf-8")]);
    (output.status.code(), format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr)))
}

#[test]
fn a_realtime_flight_with_misses_a_swap_and_a_standby_replays_bit_for_bit() {
    let dir = common::temp_dir("replay-realtime");
    let report = common::fly(
        &["--duration", "4", "--priority", "none", "--standby", "pd", "--swap-at", "1s:smc", "--fault", "2.5s:stall:controller:3ms"],
        &dir,
    );
    let plant = report.plant.as_ref().expect("the plant reported");
    // A 3 ms stall inside a 1 ms tick is missed, however quiet the host: the replay covers held
    // commands (and whatever else the host's timing made of the flight).
    assert!(plant.misses > 0, "{plant:?}");
    assert!(report.events.iter().any(|e| e.kind == EventKind::Swap || e.kind == EventKind::Rollback), "{:?}", report.events);
    let run = run_dir(&report, &dir);
    let replayed = kestrel::replay::replay(&run).expect("replays");
    assert_eq!(replayed.first_difference, None);
    assert_eq!((replayed.ticks, replayed.short.as_deref()), (4000, None));
    assert_eq!(replayed.truth_digest, plant.truth_digest);
    let (code, said) = replay(&run);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains(&format!("bit-exact: truth digest {} equals the flight's", plant.truth_digest)), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_failover_replays_and_another_configuration_names_the_first_difference() {
    let dir = common::temp_dir("replay-lockstep");
    let report = common::fly(&["--mode", "lockstep", "--duration", "3", "--standby", "pd", "--fault", "1500:kill:controller"], &dir);
    assert!(report.plant.as_ref().and_then(|p| p.failover).is_some(), "{report:?}");
    let run = run_dir(&report, &dir);
    let (code, said) = replay(&run);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("bit-exact"), "{said}");
    // The same records under another seed: the wind differs from the first tick on.
    let config = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");
    let reseeded: String = config
        .lines()
        .map(|line| if line.starts_with("seed =") { "seed = 99".to_string() } else { line.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(reseeded, config, "the run's configuration names its seed");
    std::fs::write(run.join("config.toml"), reseeded).expect("write");
    let replayed = kestrel::replay::replay(&run).expect("replays");
    let (tick, how) = replayed.first_difference.clone().expect("a difference");
    assert!(tick < 10, "the wind differs at once: tick {tick}: {how}");
    let (code, said) = replay(&run);
    assert_eq!(code, Some(1), "{said}");
    assert!(said.contains(&format!("DIFFERS from the flight at tick {tick}")), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_log_cut_short_replays_as_far_as_it_goes() {
    let dir = common::temp_dir("replay-partial");
    let report = common::fly(&["--mode", "lockstep", "--duration", "3", "--fault", "1s:kill:monitor"], &dir);
    assert!(report.monitor_segments.len() >= 2, "{:?}", report.monitor_segments);
    let run = run_dir(&report, &dir);
    let replayed = kestrel::replay::replay(&run).expect("replays");
    assert_eq!(replayed.first_difference, None);
    assert!(replayed.short.is_some() && replayed.ticks > 0 && replayed.ticks < 3000, "{replayed:?}");
    let (code, said) = replay(&run);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("partial:") && said.contains("bit-exact"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_directory_that_is_not_a_run_gets_one_message() {
    let dir = common::temp_dir("replay-nothing");
    let (code, said) = replay(&dir);
    assert_eq!(code, Some(2), "{said}");
    assert!(said.contains("report.json"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}
