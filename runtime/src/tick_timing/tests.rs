//! The tick timing on hand-made headers: stages, miss classes, slices.

use super::*;

const MS: u64 = 1_000_000;

/// Tick `k` on time: sensors at k ms, the estimate 100 µs later, the command 300 µs later.
fn on_time(k: u64) -> TickHeaders {
    let at = |ns: u64| k * MS + ns;
    TickHeaders {
        tick: k,
        sensors: Some(Header { tick: k, scheduled_ns: at(0), wake_ns: at(10_000), publish_ns: at(20_000), ..Header::default() }),
        estimate: Some(Header { tick: k, receive_ns: at(30_000), publish_ns: at(100_000), ..Header::default() }),
        command: Some(Header { tick: k, receive_ns: at(110_000), publish_ns: at(300_000), ..Header::default() }),
    }
}

#[test]
fn stages_come_from_the_headers() {
    let mut timing = TickTiming::new();
    timing.start_probe(Mode::Lockstep, None, MS);
    let tick = on_time(3);
    let next = Header { tick: 4, previous_receive_ns: 3 * MS + 320_000, ..Header::default() };
    let chain = ChainEnd::of(tick.sensors.as_ref().expect("sensors"), tick.command.as_ref(), timing.budget_ns());
    assert_eq!(timing.finish_tick(&tick, &next, Some(chain)), TickOutcome::default());
    let at = |stage: Stage| timing.ledger().this_tick()[stage.index()];
    assert_eq!(at(Stage::PlantWakeLateness), 10_000);
    assert_eq!(at(Stage::StagePlant), 10_000);
    assert_eq!(at(Stage::HopPlantToObserver), 10_000);
    assert_eq!(at(Stage::StageObserver), 70_000);
    assert_eq!(at(Stage::HopObserverToController), 10_000);
    assert_eq!(at(Stage::StageController), 190_000);
    assert_eq!(at(Stage::HopControllerToPlant), 20_000);
    assert_eq!(at(Stage::EndToEnd), 300_000);
    assert_eq!(at(Stage::DataAge), 310_000);
    assert_eq!(timing.misses(), 0);
}

#[test]
fn misses_are_counted_by_class_and_slice() {
    let mut timing = TickTiming::new();
    timing.start_probe(Mode::Lockstep, None, MS);
    timing.paused(2);
    let missed = Header::default().with(Flag::MissedPrevious);
    let platform = missed.with(Flag::PlatformMissPrevious);
    for (k, next) in [(0, Header::default()), (1, missed), (2, platform), (3, missed)] {
        let tick = TickHeaders { command: None, ..on_time(k) };
        let chain = ChainEnd::of(tick.sensors.as_ref().expect("sensors"), None, timing.budget_ns());
        let outcome = timing.finish_tick(&tick, &next, Some(chain));
        assert_eq!((outcome.missed, outcome.platform_miss, outcome.host_miss), (k > 0, k == 2, false));
    }
    let summary = timing.end();
    assert_eq!((summary.misses, summary.platform_misses, summary.host_misses, summary.runtime_misses), (3, 1, 0, 2));
    assert_eq!(summary.miss_ticks, [1, 2, 3]);
    assert_eq!(summary.unexplained.iter().map(|u| u.tick).collect::<Vec<_>>(), [1, 3]);
    assert_eq!(summary.unexplained[0].command_published_after_ns, 0, "no command came");
    assert!(!summary.host_noise.measured);
    assert_eq!(summary.slices.len(), 1);
    assert_eq!((summary.slices[0].first_tick, summary.slices[0].ticks, summary.slices[0].misses), (2, 2, 2));
    assert_eq!(summary.slices[0].platform_misses, 1);
}
