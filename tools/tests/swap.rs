//! Hot swaps in lockstep: a swap to the same law with the same gains is
//! invisible in the truth digest, and a swap between laws equals an `inprocess` run that
//! changes law at the same tick. The old controller stops cleanly and nothing is left behind.

use std::process::Command;

use controller::LawKind;
use graph::{run_inprocess_with_swaps, LawChange};
use kestrel::flight::FlightReport;
use runtime::protocol::AckKind;

mod common;

const DURATION: f64 = 3.0;
const SWAP_TICK: u64 = 1500;

fn fly(law: LawKind, swap: Option<&str>, name: &str) -> FlightReport {
    let extra: Vec<&str> = swap.map(|swap| vec!["--swap-at", swap]).unwrap_or_default();
    fly_with(law, &extra, name)
}

/// A 3 s lockstep s1 flight (W20 = 20, seed 4) with `extra` flags; its report.
fn fly_with(law: LawKind, extra: &[&str], name: &str) -> FlightReport {
    let dir = common::temp_dir(&format!("swap-{name}"));
    let duration = DURATION.to_string();
    let mut args =
        vec!["--scenario", "s1", "--wind", "20", "--controller", law.name(), "--mode", "lockstep", "--seed", "4", "--duration", &duration];
    args.extend(extra);
    let report = common::fly(&args, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    report
}

fn assert_swapped(report: &FlightReport) {
    let plant = report.plant.as_ref().expect("the plant reported");
    let swaps = &plant.swaps;
    assert_eq!(swaps.len(), 1, "{report:?}");
    assert_eq!(swaps[0].outcome, AckKind::Swapped, "{:?}", swaps[0]);
    assert_eq!(swaps[0].tick, SWAP_TICK);
    assert_eq!(swaps[0].generation, 2);
    assert!(swaps[0].consecutive >= 200, "N on-time shadow commands first");
    assert!(report.deaths.is_empty(), "the old controller stopped cleanly: {report:?}");
    assert!(report.controllers.iter().all(|c| c.report.is_some()), "both reported: {:?}", report.controllers);
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    assert_eq!(monitor.truth_digest, plant.truth_digest);
    assert_eq!(monitor.command_digest, plant.command_digest, "the monitor followed the switch");
}

#[test]
fn a_swap_to_the_same_law_is_invisible() {
    let plain = fly(LawKind::Dsmndobc, None, "plain");
    let swapped = fly(LawKind::Dsmndobc, Some("1.5s:dsmndobc"), "same");
    assert_swapped(&swapped);
    let (swapped, plain) = (swapped.plant.as_ref().unwrap(), plain.plant.as_ref().unwrap());
    assert_eq!(swapped.swaps[0].max_difference, 0.0, "identical commands over the shadow window");
    assert_eq!(swapped.truth_digest, plain.truth_digest, "the swap cannot be seen in the truth");
    assert_eq!(swapped.command_digest, plain.command_digest);
}

#[test]
fn a_swap_between_laws_equals_an_inprocess_law_change_at_the_same_tick() {
    let swapped = fly(LawKind::Dsmndobc, Some(&format!("{SWAP_TICK}:smc")), "laws");
    assert_swapped(&swapped);
    let config = common::s1_config(20.0, DURATION, 4);
    let changed =
        run_inprocess_with_swaps(&config, LawKind::Dsmndobc, &[LawChange { tick: SWAP_TICK, law: LawKind::Smc }], |_| {}).expect("runs");
    let unchanged = graph::run_inprocess(&config, LawKind::Dsmndobc, |_| {}).expect("runs");
    assert_eq!(swapped.plant.as_ref().unwrap().truth_digest, changed.truth_digest.hex(), "lockstep swap = inprocess law change");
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
    let plant = report.plant.as_ref().expect("the plant reported");
    // Generation 2 is the standby; the swaps, in tick order, are 3 (smc) and 4 (pd).
    let swaps: Vec<(u64, u64, u64, AckKind)> = plant.swaps.iter().map(|s| (s.tick, s.previous, s.generation, s.outcome)).collect();
    assert_eq!(swaps, [(1000, 1, 3, AckKind::Swapped), (2000, 3, 4, AckKind::Swapped)], "{report:?}");
    assert_eq!(report.active_generation, 4);
    assert!(report.deaths.is_empty(), "every retired controller stopped cleanly: {report:?}");
    assert!(plant.failover.is_none(), "the standby never had to take over");
    let config = common::s1_config(20.0, DURATION, 4);
    let changes = [LawChange { tick: 1000, law: LawKind::Smc }, LawChange { tick: 2000, law: LawKind::Pd }];
    let changed = run_inprocess_with_swaps(&config, LawKind::Dsmndobc, &changes, |_| {}).expect("runs");
    assert_eq!(plant.misses, 0, "lockstep never misses, standby or not: {plant:?}");
    assert_eq!(plant.truth_digest, changed.truth_digest.hex(), "two lockstep swaps = two inprocess law changes");
    assert_eq!(report.monitor.as_ref().unwrap().truth_digest, plant.truth_digest, "the monitor followed both switches");
}
