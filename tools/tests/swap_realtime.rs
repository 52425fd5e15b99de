//! A scheduled swap in `realtime`: the shadow takes over at the named tick and
//! the swap itself causes no runtime miss. Its own test binary, so that no other flight shares
//! the real-time core while it runs (cargo runs test binaries one after another).
//!
//! What is asserted is read from the flight's own deadline ledger and command log, tick by
//! tick: a miss at the switch is the swap's unless the plant woke late (a platform miss) or the
//! old generation was late on the same tick too (a stall they shared, which no swap causes).

use std::path::Path;

use graph::flight_log::FlightRecord;
use kestrel::flight::FlightReport;
use runtime::protocol::AckKind;

mod common;

const SWITCH_TICK: u64 = 1500;

/// Flights the case may take: a host stall in the N ticks before the switch rightly rolls the
/// swap back as not ready, and that flight cannot show a switch.
const ATTEMPTS: usize = 3;

/// Fly 3 s with a swap to SMC at 1.5 s; the report and the flight log, every tick whole (the
/// case reads each tick's commands and their wall-clock stamps).
fn fly(dir: &Path) -> (FlightReport, FlightRecord) {
    let config = common::every_tick_config(dir);
    let config = config.to_str().expect("utf-8");
    let report = common::fly(
        &[
            "--scenario",
            "s1",
            "--wind",
            "20",
            "--controller",
            "dsmndobc",
            "--mode",
            "realtime",
            "--duration",
            "3",
            "--swap-at",
            "1.5s:smc",
            "--config",
            config,
        ],
        dir,
    );
    let log = graph::flight_log::read(&dir.join(&report.run_id).join("flight.mcap")).expect("the flight log reads back");
    (report, log)
}

#[test]
fn a_realtime_swap_records_no_runtime_miss_at_the_swap() {
    let dir = common::temp_dir("swap-rt");
    let mut flown = None;
    for attempt in 1..=ATTEMPTS {
        let (report, log) = fly(&dir);
        let swap = report.plant.as_ref().expect("the plant reported").swaps[0];
        if swap.outcome == AckKind::Swapped {
            flown = Some((report, log));
            break;
        }
        assert_eq!(swap.outcome, AckKind::RolledBackNotReady, "only lateness may stop this swap: {report:?}");
        println!(
            "flight {attempt} of at most {ATTEMPTS}: rolled back as not ready ({} consecutive on-time shadow commands; misses {:?})",
            swap.consecutive,
            report.monitor.as_ref().map(|m| &m.miss_ticks)
        );
    }
    let (report, log) = flown.unwrap_or_else(|| panic!("in {ATTEMPTS} flights the shadow was never ready"));
    let plant = report.plant.as_ref().expect("the plant reported");
    let swap = &plant.swaps[0];
    assert_eq!((swap.previous, swap.generation), (1, 2));
    // `--swap-at T` switches at the first tick from T on at which the shadow is ready: N
    // consecutive on-time commands. Every tick from T to the switch lacked one of its N (the
    // host's lateness, read from the log), and the switch tick had them all.
    let switch = swap.tick;
    let required = graph::Config::default().swap.shadow_commands;
    let shadow_on_time =
        |tick: u64| log.command.iter().any(|c| c.header.tick == tick && c.header.generation == 2 && common::on_time(&c.header));
    let ready_at = |tick: u64| (tick - required..tick).all(shadow_on_time) && shadow_on_time(tick);
    assert!(switch >= SWITCH_TICK, "not before the named tick: {swap:?}");
    assert!(swap.consecutive >= required, "{swap:?}");
    // The log shows it too, unless the monitor dropped one of those commands (counted).
    if report.monitor.as_ref().is_some_and(|m| m.dropped.command == 0) {
        assert!(ready_at(switch), "the shadow was ready at the switch: {swap:?}");
    }
    // Which ticks from T on were not ready is the inbox's to decide (tests/inbox.rs); here it
    // is reported.
    println!(
        "switched at tick {switch} (named {SWITCH_TICK}); ready by the log from tick {:?}",
        (SWITCH_TICK..=switch).find(|&t| ready_at(t))
    );

    // The generation applied, tick by tick: the old one up to the switch, the new one from it.
    let applied = |tick: u64| log.ledger.iter().find(|e| e.tick == tick).unwrap_or_else(|| panic!("tick {tick} in the ledger"));
    for entry in &log.ledger {
        if let Some(generation) = entry.applied_generation {
            let expected = if entry.tick < switch { 1 } else { 2 };
            assert_eq!(generation, expected, "tick {}: generation {generation} applied", entry.tick);
        }
    }
    // A miss at the switch tick or the next, neither the platform's nor shared with the old
    // generation, is the swap's.
    let late = |tick: u64, generation: u64| {
        log.command.iter().find(|c| c.header.tick == tick && c.header.generation == generation).is_none_or(|c| !common::on_time(&c.header))
    };
    for tick in switch..=switch + 1 {
        let entry = applied(tick);
        if entry.missed && !entry.platform_miss {
            let old_late = log.command.iter().any(|c| c.header.tick == tick && c.header.generation == 1) && late(tick, 1);
            assert!(old_late, "runtime miss at tick {tick} of the swap, and the old generation was on time: {:?}", entry.latency_ns);
            println!("tick {tick}: a miss both generations shared (a stall), not the swap's");
        }
    }
    let misses: Vec<u64> = log.ledger.iter().filter(|e| e.missed).map(|e| e.tick).collect();
    println!("misses {misses:?}, runtime {}, max command difference {}", plant.runtime_misses, swap.max_difference);
    let _ = std::fs::remove_dir_all(&dir);
}
