//! `kestrel swap` from a second terminal, in its own test binary so that no
//! other flight shares the real-time core: requests naming an unknown run, an unknown law or a
//! missing executable get one message and change nothing; a new controller that exits at start
//! or publishes non-finite commands is rolled back and leaves the flight bit for bit as it was;
//! and in realtime a requested swap takes over and the old controller stops cleanly.

use std::process::{Command, Output, Stdio};
use std::time::Duration;

use common::{sibling, FlyProcess, KESTREL};
use controller::LawKind;
use graph::run_inprocess;
use kestrel::flight::{EventKind, FlightReport};
use runtime::protocol::AckKind;

mod common;

fn start(mode: &str, duration: f64, name: &str) -> FlyProcess {
    let dir = common::temp_dir(&format!("swap-request-{name}"));
    let duration = duration.to_string();
    let args = ["--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", mode, "--seed", "3", "--duration", &duration];
    let flight = common::start(&args, &dir, Stdio::null());
    flight.wait_for_swap_channel();
    flight
}

fn finish(flight: FlyProcess) -> FlightReport {
    let dir = flight.dir.clone();
    let (status, report) = flight.finish();
    assert!(status.success(), "the flight failed");
    let _ = std::fs::remove_dir_all(&dir);
    report
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).trim().to_string()
}

/// One message, naming what was wrong, and a failure exit.
fn assert_refused(output: &Output, names: &[&str]) {
    assert!(!output.status.success(), "refused: {output:?}");
    let message = stderr(output);
    assert_eq!(message.lines().count(), 1, "one message: {message}");
    for name in names {
        assert!(message.contains(name), "{message:?} names {name:?}");
    }
}

fn requests_that_cannot_complete_change_nothing() {
    // Long enough in lockstep (about 27,000 ticks/s) for every request to be answered.
    let flight = start("lockstep", 240.0, "lockstep");
    assert_refused(&flight.swap(&["--to", "lqr"]), &["--to", "lqr", "dsmndobc, pd or smc"]);
    assert_refused(&flight.swap(&["--exec", "/nonexistent/controller"]), &["--exec", "/nonexistent/controller", "no such executable"]);
    assert_refused(&flight.swap(&["--exec", "no-such-controller-on-path"]), &["no-such-controller-on-path", "PATH"]);
    let bad_config = std::env::temp_dir().join(format!("kestrel-swap-request-bad-{}.toml", std::process::id()));
    std::fs::write(&bad_config, "[controller.smc]\nsurface_gain = 3.0\n").expect("write");
    let refused = flight.swap(&["--to", "smc", "--config", bad_config.to_str().unwrap()]);
    let _ = std::fs::remove_file(&bad_config);
    assert!(!refused.status.success() && stderr(&refused).contains("surface_gain"), "names the key: {}", stderr(&refused));
    let exits = flight.swap(&["--exec", "false"]);
    assert_refused(&exits, &["ended before it was ready", "stays"]);
    let faulty = sibling("faulty_controller");
    let non_finite = flight.swap(&["--exec", faulty.to_str().unwrap()]);
    assert_refused(&non_finite, &["non-finite", "stays"]);
    let report = finish(flight);
    let plant = report.plant.as_ref().expect("the plant reported");
    assert_eq!(report.active_generation, 1, "the old controller stayed active");
    let rollbacks: Vec<_> = report.events.iter().filter(|e| e.kind == EventKind::Rollback).collect();
    assert_eq!(rollbacks.len(), 1, "only the non-finite shadow got as far as the plant: {report:?}");
    assert!(rollbacks[0].event.contains("non-finite"));
    assert_eq!(plant.refused.non_finite, 0, "a shadow's commands are never the plant's to apply");
    assert!(plant.swaps.iter().all(|s| s.outcome != AckKind::Swapped));
    // The flight is bit for bit the one nobody tried to swap.
    let alone = run_inprocess(&common::s1_config(20.0, 240.0, 3), LawKind::Dsmndobc, |_| {}).expect("runs");
    assert_eq!(plant.truth_digest, alone.truth_digest.hex(), "the flight was unaffected");
    assert_eq!(plant.ticks, 240_000);
}

fn unknown_runs_get_one_message() {
    let output = Command::new(KESTREL).args(["swap", "--run", "no-such-run", "--to", "smc"]).output().expect("runs");
    assert_refused(&output, &["no-such-run", "no flight"]);
    let output = Command::new(KESTREL).args(["swap", "--run", "no-such-run"]).output().expect("runs");
    assert_refused(&output, &["--to", "--exec"]);
}

fn a_requested_realtime_swap_takes_over_and_retires_the_old_controller() {
    let mut flight = start("realtime", 5.0, "realtime");
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_secs(1));
    // The same law: a law change mid-flight can disagree beyond the tolerance over its first
    // ticks, and this test is about the request, not the tolerance.
    let output = flight.swap(&["--to", "dsmndobc"]);
    let said = String::from_utf8_lossy(&output.stdout).to_string();
    assert!(output.status.success(), "swapped: {said} {}", stderr(&output));
    let report = finish(flight);
    println!("{said}");
    let swap = report.events.iter().find(|e| e.kind == EventKind::Swap).expect("a swap event");
    assert!(said.contains(&format!("active from tick {}", swap.tick)), "the requester was told the switch tick: {said}");
    assert_eq!((swap.previous_generation, swap.generation), (Some(1), 2));
    assert_eq!(report.active_generation, 2);
    assert!(swap.consecutive_shadow_commands.unwrap() >= 200, "{swap:?}");
    assert!(swap.position_error_rms_before.is_some() && swap.position_error_rms_after.is_some(), "{swap:?}");
    assert!(report.deaths.is_empty(), "the old controller stopped cleanly: {report:?}");
    let old = report.controllers.iter().find(|c| c.generation == 1).unwrap();
    assert!(old.exit.as_deref().unwrap().contains("exit status: 0") && old.report.is_some(), "{old:?}");
    assert!(report.plant.as_ref().unwrap().divergence.is_none());
    // Reported, not asserted: a miss near the switch depends on the host.
    println!("misses within 100 ticks of the switch: {:?}", swap.misses_within_100_ticks);
}

/// One flight at a time: the realtime one must have the real-time core to itself.
#[test]
fn swap_requests_from_another_terminal() {
    unknown_runs_get_one_message();
    requests_that_cannot_complete_change_nothing();
    a_requested_realtime_swap_takes_over_and_retires_the_old_controller();
}
