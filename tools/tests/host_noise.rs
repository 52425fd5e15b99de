//! Which misses are whose (docs/architecture.md §5): a realtime flight under SCHED_FIFO, whose
//! plant's core a thread the graph does not own (SCHED_FIFO 99, as an interrupt storm or the
//! hypervisor would) takes for 3 ms or 15 ms at a time, each stall a little later in its tick
//! than the one before so that the stalls land at every phase of the chain — before the plant
//! wakes, and while the observer or the controller work, which then fall behind and skip ticks.
//! The monitor's host-noise probe sees each stall, and no miss the stalls cause is blamed on the
//! graph: each is the platform's (the plant woke late) or the host's (the chain, less the stall,
//! met its deadline). Real-time priority is what this test is about, so it flies under
//! SCHED_FIFO (the default placement).

mod common;

use std::time::Duration;

use runtime::clock::monotonic_ns;
use runtime::ledger::Stage;
use runtime::placement::{apply, available_cores, Priority, RolePlacement};

/// Stalls of the plant's core, each holding it for one of [`STALL_LENGTHS`] in turn.
const STALLS: usize = 20;
const STALL_LENGTHS: [Duration; 2] = [Duration::from_millis(3), Duration::from_millis(15)];
/// From one stall's start to the next: 50 µs more than whole ticks, so that over the 20 stalls
/// the start sweeps a whole 1 ms tick.
const STALL_EVERY: Duration = Duration::from_micros(400_050);
/// How long after a stall its misses may come: the chain's backlog drains within a few ticks.
const AFTERMATH_NS: u64 = 20_000_000;

/// Hold `core` at SCHED_FIFO 99 [`STALLS`] times, [`STALL_EVERY`] apart (to an absolute
/// schedule), starting after `delay`; the CLOCK_MONOTONIC spans held.
fn stall_core(core: usize, delay: Duration) -> Vec<(u64, u64)> {
    let granted = apply(&RolePlacement { core: Some(core), priority: Priority::Fifo(99), lock_memory: false });
    assert!(granted.is_complete(), "the stalling thread needs SCHED_FIFO 99 on core {core}: {:?}", granted.refused);
    std::thread::sleep(delay);
    let first = monotonic_ns();
    let mut spans = Vec::new();
    for i in 0..STALLS {
        let start = first + i as u64 * STALL_EVERY.as_nanos() as u64;
        while monotonic_ns() + 2_000_000 < start {
            std::thread::sleep(Duration::from_micros(500));
        }
        while monotonic_ns() < start {
            std::hint::spin_loop();
        }
        let from = monotonic_ns();
        while monotonic_ns() < from + STALL_LENGTHS[i % 2].as_nanos() as u64 {
            std::hint::spin_loop();
        }
        spans.push((from, monotonic_ns()));
    }
    spans
}

#[test]
fn stalls_of_the_core_are_the_hosts_never_the_graphs() {
    let dir = common::temp_dir("host-noise");
    let core = available_cores()[0];
    let stalls = std::thread::spawn(move || stall_core(core, Duration::from_millis(1500)));
    // Each tick's scheduled wake-up is read from its sensors' header: every tick whole.
    let config = common::every_tick_config(&dir);
    let report = common::fly(&["--duration", "11", "--config", config.to_str().expect("utf-8")], &dir);
    let spans = stalls.join().expect("the stalling thread");

    let monitor = report.monitor.as_ref().expect("a monitor report");
    let noise = &monitor.host_noise;
    assert!(noise.measured, "the probe did not run: {:?}", noise.why_not);
    assert_eq!(noise.placement.as_deref(), Some(format!("core {core}, fifo:81").as_str()), "above the pipeline's SCHED_FIFO 80");
    let seen = monitor.ledger.get(Stage::HostNoise);
    assert!(seen.max >= 2_000_000, "the probe saw no stall of the core: {seen:?}");

    // Every miss from a millisecond before a stall to its aftermath is the platform's or the
    // host's.
    let run_dir = dir.join(&report.run_id);
    let record = graph::flight_log::read(&run_dir.join("flight.mcap")).expect("the flight log");
    let scheduled: std::collections::HashMap<u64, u64> = record.sensors.iter().map(|s| (s.header.tick, s.header.scheduled_ns)).collect();
    let near_a_stall = |t: u64| spans.iter().any(|&(from, to)| t + 1_000_000 >= from && t <= to + AFTERMATH_NS);
    let mut caused = 0;
    for row in record.ledger.iter().filter(|r| r.missed) {
        let Some(&t) = scheduled.get(&row.tick) else { continue };
        if near_a_stall(t) {
            caused += 1;
            assert!(
                row.platform_miss || row.host_miss,
                "tick {} missed during a stall of the core or its aftermath and was blamed on the graph: {:?}",
                row.tick,
                monitor.unexplained.iter().find(|u| u.tick == row.tick)
            );
        }
    }
    assert!(caused >= STALLS, "{STALLS} stalls of 3 and 15 ms caused only {caused} misses");
    assert_eq!(monitor.platform_misses + monitor.host_misses + monitor.runtime_misses, monitor.misses);
    assert!(monitor.unexplained.len() as u64 <= monitor.runtime_misses);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_flight_says_why_it_measures_no_host_noise() {
    let dir = common::temp_dir("host-noise-lockstep");
    let report = common::fly(&["--mode", "lockstep", "--duration", "1"], &dir);
    let noise = &report.monitor.as_ref().expect("a monitor report").host_noise;
    assert!(!noise.measured);
    assert!(noise.why_not.as_deref().is_some_and(|w| w.contains("lockstep")), "{noise:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
