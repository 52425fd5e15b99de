//! The monitor's join, ledger and miss classes on hand-made ticks.

use runtime::host_noise::{host_time, Gap};
use runtime::tick_timing::ChainWindow;

use super::*;

const MS: u64 = 1_000_000;
const BUDGET: u64 = 800_000;
/// The probe's period.
const PROBE: u64 = 100_000;

/// A ring holding ticks 10 to 15 of generation 1: sensors on time at k ms, a command for
/// each of `commands` (tick, publish time).
fn ring_with(commands: &[(u64, u64)]) -> Vec<Slot> {
    let mut ring = vec![Slot { tick: u64::MAX, ..Slot::default() }; 64];
    for k in 10..=15 {
        let sensors = Header { tick: k, scheduled_ns: k * MS, publish_ns: k * MS + 10_000, ..Header::default() };
        let mut slot = Slot { tick: k, sensors: Some((sensors, Sensors::default())), ..Slot::default() };
        if let Some(&(_, publish_ns)) = commands.iter().find(|(tick, _)| *tick == k) {
            let header = Header { tick: k, generation: FIRST_GENERATION, publish_ns, ..Header::default() };
            slot.store_command(header, CommandMessage::default());
            slot.command = slot.command_of(FIRST_GENERATION);
        }
        ring[(k % 64) as usize] = slot;
    }
    ring
}

/// Judge ticks 10 to 14 in order as the monitor does, with the host holding the core over
/// `gaps`: which of them the host explains.
fn judged(ring: &[Slot], gaps: &[Gap]) -> Vec<(u64, bool)> {
    let mut previous = (0, 0);
    (10..=14)
        .map(|k| {
            let slot = &ring[(k % 64) as usize];
            let chain = chain_end(ring, slot, FIRST_GENERATION, 15, BUDGET).expect("sensors came");
            let window = ChainWindow::after(previous, chain);
            previous = (window.start_ns, window.end_ns);
            let noise = host_time(gaps, (window.start_ns, window.end_ns));
            (k, window.explained_by_host(k * MS + BUDGET, noise.at_most_ns(PROBE)))
        })
        .collect()
}

#[test]
fn ticks_skipped_behind_a_host_stall_are_the_hosts() {
    // The host takes the core from 10.2 ms to 14.0 ms, in tick 10's chain: its command comes
    // at 14.05 ms, the controller skips 11 to 13 (their sensors overwritten behind it) and
    // publishes 14's at 14.3 ms.
    let ring = ring_with(&[(10, 14 * MS + 50_000), (14, 14 * MS + 300_000)]);
    let stall = [Gap { from_ns: 10 * MS + 200_000, to_ns: 14 * MS }];
    assert_eq!(judged(&ring, &stall), vec![(10, true), (11, true), (12, true), (13, true), (14, true)]);
}

#[test]
fn a_backlog_of_the_graphs_own_is_never_the_hosts() {
    // The same commands with no host noise: the graph itself took 4 ms.
    let ring = ring_with(&[(10, 14 * MS + 50_000), (14, 14 * MS + 300_000)]);
    assert_eq!(judged(&ring, &[]), vec![(10, false), (11, false), (12, false), (13, false), (14, true)]);
    // A stall of 1 ms of the 4 excuses only the ticks whose deadline the chain, less that
    // stall (at most 1.1 ms), would have met: 13 (due at 13.8 ms, done by 13.2 ms), not 10
    // to 12.
    let short = [Gap { from_ns: 10 * MS + 200_000, to_ns: 11 * MS + 200_000 }];
    assert_eq!(judged(&ring, &short), vec![(10, false), (11, false), (12, false), (13, true), (14, true)]);
}

#[test]
fn a_skipped_tick_with_no_later_command_stays_unexplained() {
    // The controller published tick 10's command and nothing after (it died): the end of
    // 11's chain is unknown, whatever the host did.
    let ring = ring_with(&[(10, 10 * MS + 100_000)]);
    let stall = [Gap { from_ns: 10 * MS + 200_000, to_ns: 15 * MS }];
    let chain = chain_end(&ring, &ring[11], FIRST_GENERATION, 15, BUDGET).expect("sensors came");
    assert!(!chain.measured);
    assert_eq!(chain.end_ns, 11 * MS + BUDGET, "the deadline stands in");
    assert_eq!(judged(&ring, &stall)[1..], [(11, false), (12, false), (13, false), (14, false)]);
    // Another generation's command is not this one's end.
    let mut ring = ring;
    let other = Header { tick: 13, generation: FIRST_GENERATION + 1, publish_ns: 13 * MS, ..Header::default() };
    ring[13].store_command(other, CommandMessage::default());
    assert!(!chain_end(&ring, &ring[11], FIRST_GENERATION, 15, BUDGET).expect("sensors").measured);
}
