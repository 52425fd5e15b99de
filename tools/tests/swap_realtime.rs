//! A scheduled swap in `realtime` (ARCHITECTURE 6): the shadow takes over at the named tick and
//! the swap itself causes no runtime miss. Its own test binary, so that no other flight shares
//! the real-time core while it runs (cargo runs test binaries one after another).
//!
//! What is asserted is read from the flight's own deadline ledger and command log, tick by
//! tick: a miss at the switch is the swap's unless the plant woke late (a platform miss) or the
//! old generation was late on the same tick too (a stall they shared, which no swap causes).

use std::path::Path;
use std::process::Command;

use runtime::flight_log::FlightRecord;
use serde_json::Value;

mod common;

const SWITCH_TICK: u64 = 1500;

/// Flights the case may take: a host stall in the N ticks before the switch rightly rolls the
/// swap back as not ready, and that flight cannot show a switch.
const ATTEMPTS: usize = 3;

/// Fly 3 s with a swap to SMC at 1.5 s; the report and the flight log.
fn fly(dir: &Path) -> (Value, FlightRecord) {
    let _ = std::fs::remove_dir_all(dir);
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["fly", "--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", "realtime"])
        .args(["--duration", "3", "--swap-at", "1.5s:smc", "--run-dir"])
        .arg(dir)
        .output()
        .expect("kestrel runs");
    assert!(output.status.success(), "fly failed: {}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let run_id = stdout.lines().next().and_then(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).expect("run id");
    let run = dir.join(run_id);
    let report: Value = serde_json::from_str(&std::fs::read_to_string(run.join("report.json")).expect("report")).expect("json");
    let log = runtime::flight_log::read(&run.join("flight.mcap")).expect("the flight log reads back");
    (report, log)
}

#[test]
fn a_realtime_swap_records_no_runtime_miss_at_the_swap() {
    let dir = std::env::temp_dir().join(format!("kestrel-swap-rt-test-{}", std::process::id()));
    let mut flown = None;
    for attempt in 1..=ATTEMPTS {
        let (report, log) = fly(&dir);
        let swap = report["plant"]["swaps"][0].clone();
        if swap["outcome"] == "swapped" {
            flown = Some((report, log));
            break;
        }
        assert!(swap["outcome"].as_str().unwrap_or("").contains("not ready"), "only lateness may stop this swap: {report}");
        println!(
            "flight {attempt} of at most {ATTEMPTS}: rolled back as not ready ({} consecutive on-time shadow commands; misses {})",
            swap["consecutive_shadow_commands"], report["monitor"]["miss_ticks"]
        );
    }
    let (report, log) = flown.unwrap_or_else(|| panic!("in {ATTEMPTS} flights the shadow was never ready"));
    let swap = &report["plant"]["swaps"][0];
    assert_eq!(swap["tick"].as_u64(), Some(SWITCH_TICK), "the switch at the named tick: {swap}");
    assert_eq!((swap["previous_generation"].as_u64(), swap["generation"].as_u64()), (Some(1), Some(2)));

    // The generation applied, tick by tick: the old one up to the switch, the new one from it.
    let applied = |tick: u64| log.ledger.iter().find(|e| e.tick == tick).unwrap_or_else(|| panic!("tick {tick} in the ledger"));
    for entry in &log.ledger {
        if let Some(generation) = entry.applied_generation {
            let expected = if entry.tick < SWITCH_TICK { 1 } else { 2 };
            assert_eq!(generation, expected, "tick {}: generation {generation} applied", entry.tick);
        }
    }
    // A miss at the switch tick or the next, neither the platform's nor shared with the old
    // generation, is the swap's.
    let late = |tick: u64, generation: u64| {
        log.command.iter().find(|c| c.header.tick == tick && c.header.generation == generation).is_none_or(|c| !common::on_time(&c.header))
    };
    for tick in SWITCH_TICK..=SWITCH_TICK + 1 {
        let entry = applied(tick);
        if entry.missed && !entry.platform_miss {
            let old_late = log.command.iter().any(|c| c.header.tick == tick && c.header.generation == 1) && late(tick, 1);
            assert!(old_late, "runtime miss at tick {tick} of the swap, and the old generation was on time: {:?}", entry.latency_ns);
            println!("tick {tick}: a miss both generations shared (a stall), not the swap's");
        }
    }
    let misses: Vec<u64> = log.ledger.iter().filter(|e| e.missed).map(|e| e.tick).collect();
    println!("misses {misses:?}, runtime {}, max command difference {}", report["plant"]["runtime_misses"], swap["max_command_difference"]);
    let _ = std::fs::remove_dir_all(&dir);
}
