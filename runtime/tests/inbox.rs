//! The plant's command inbox (docs/architecture.md, "Swap and failover"): only the active
//! generation's command for the current tick is applied; everything else is refused and counted
//! by kind; a switch happens at the named tick only after N consecutive on-time finite shadow
//! commands that agree within the tolerance, and is rolled back otherwise, leaving the old
//! generation active. The inbox is generic: these tests give it a command of their own.

use runtime::inbox::{Inbox, Refusal};
use runtime::protocol::{AckKind, ControlRequest, Loss, AS_SOON_AS_READY, SWAP_LEAD};
use runtime::wire::Header;

/// A command of four actuators and a word the inbox never reads.
#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct CommandMessage {
    thrusts: [f64; 4],
    tag: u64,
}

impl CommandMessage {
    fn actuators(&self) -> &[f64] {
        &self.thrusts
    }
}

fn new_inbox(active: u64, required: u64, tolerance: f64) -> Inbox<CommandMessage> {
    Inbox::new(active, required, tolerance, CommandMessage::actuators)
}

fn command(thrust: f64) -> CommandMessage {
    CommandMessage { thrusts: [thrust; 4], ..CommandMessage::default() }
}

fn header(tick: u64, generation: u64) -> Header {
    Header { tick, generation, ..Header::default() }
}

/// Run ticks from 0 with the active generation 1 sending `active(k)` and the shadow generation 2
/// sending `shadow(k)` (None: nothing) and `on_time(k)`, a swap requested at `switch` (given
/// `within` ticks to become ready, 0 for the default), until the plant decides; returns the
/// inbox, the decision's tick and outcome, and the command applied then.
fn fly(
    switch: u64,
    within: u64,
    required: u64,
    shadow: impl Fn(u64) -> Option<CommandMessage>,
    on_time: impl Fn(u64) -> bool,
) -> (Inbox<CommandMessage>, u64, AckKind, Option<CommandMessage>) {
    let mut inbox = new_inbox(1, required, 1.0);
    let scheduled = inbox.schedule(&ControlRequest::swap_at(2, switch, within), 0);
    assert_eq!(scheduled, Ok(Some(switch)));
    for k in 0..100_000 {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        if let Some(c) = shadow(k) {
            inbox.receive(&header(k, 2), &c, on_time(k));
        }
        if inbox.switching() {
            if let Some((applied, decision)) = inbox.decide() {
                assert_eq!(decision.tick, k);
                return (inbox, k, decision.outcome, applied);
            }
        }
        assert_eq!(inbox.current(), Some(command(6.0)), "tick {k}: the active command until the switch");
    }
    panic!("no decision in 100000 ticks");
}

#[test]
fn a_ready_agreeing_shadow_takes_over_exactly_at_the_switch_tick() {
    let (inbox, tick, outcome, applied) = fly(300, 0, 200, |_| Some(command(6.5)), |_| true);
    assert_eq!((tick, outcome), (300, AckKind::Swapped));
    assert_eq!(applied, Some(command(6.5)), "the shadow's command for the switch tick is applied");
    assert_eq!(inbox.active, 2);
    assert_eq!(inbox.refused.total(), 0, "shadow commands are not refusals");
}

#[test]
fn a_shadow_not_ready_at_its_tick_switches_at_the_first_tick_it_is_ready() {
    // Late at tick 250: only 49 consecutive on-time commands before the switch at 300; the 200
    // on-time commands of 251..=450 make it ready at 451, and it switches there.
    let (inbox, tick, outcome, applied) = fly(300, 0, 200, |_| Some(command(6.5)), |k| k != 250);
    assert_eq!((tick, outcome), (451, AckKind::Swapped));
    assert_eq!((applied, inbox.active), (Some(command(6.5)), 2));
    // Late again at 400, with 120 ticks to become ready: given up at 420.
    let (inbox, tick, outcome, applied) = fly(300, 120, 200, |_| Some(command(6.5)), |k| k != 250 && k != 400);
    assert_eq!((tick, outcome), (420, AckKind::RolledBackNotReady));
    assert_eq!(applied, Some(command(6.0)), "the old controller's command is applied");
    assert_eq!(inbox.active, 1, "the old generation stays active");
}

#[test]
fn a_shadow_that_never_starts_rolls_back_at_its_give_up_tick() {
    let (inbox, tick, outcome, applied) = fly(300, 100, 200, |_| None, |_| true);
    assert_eq!((tick, outcome), (400, AckKind::RolledBackNotReady));
    assert_eq!((applied, inbox.active), (Some(command(6.0)), 1));
    let (_, tick, outcome, _) = fly(300, 0, 200, |_| None, |_| true);
    assert_eq!((tick, outcome), (300 + runtime::protocol::READY_WITHIN, AckKind::RolledBackNotReady), "the default give-up time");
}

#[test]
fn a_non_finite_shadow_command_rolls_back() {
    let shadow = |k: u64| Some(if k == 150 { command(f64::NAN) } else { command(6.5) });
    let (inbox, tick, outcome, applied) = fly(400, 0, 200, shadow, |_| true);
    assert_eq!((tick, outcome), (151, AckKind::RolledBackNonFinite), "decided at the next tick, not at 400");
    assert_eq!((applied, inbox.active), (Some(command(6.0)), 1));
}

#[test]
fn a_disagreeing_shadow_rolls_back() {
    let (inbox, tick, outcome, _) = fly(300, 0, 200, |_| Some(command(8.0)), |_| true);
    assert_eq!((tick, outcome), (300, AckKind::RolledBackDisagreed), "2 N apart with a 1 N tolerance");
    assert_eq!(inbox.active, 1);
}

#[test]
fn a_lost_shadow_rolls_back_at_the_next_tick() {
    let mut inbox = new_inbox(1, 200, 1.0);
    assert_eq!(inbox.schedule(&ControlRequest::swap_at(2, 300, 0), 0), Ok(Some(300)));
    for k in 0..=100 {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        inbox.receive(&header(k, 2), &command(6.0), true);
        assert!(!inbox.switching());
    }
    inbox.controller_lost(2, Loss::Died);
    inbox.begin(101);
    inbox.receive(&header(101, 1), &command(6.0), true);
    assert!(inbox.switching() && inbox.complete(), "decided at once: nothing to wait for");
    let (applied, decision) = inbox.decide().expect("a decision");
    assert_eq!((decision.tick, decision.outcome, applied), (101, AckKind::RolledBackLost, Some(command(6.0))));
    assert_eq!(inbox.active, 1);
}

#[test]
fn bad_commands_are_refused_by_kind_and_never_current() {
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.begin(10);
    inbox.receive(&header(10, 7), &command(6.0), true);
    inbox.receive(&header(12, 1), &command(6.0), true);
    inbox.receive(&header(10, 1), &command(f64::INFINITY), true);
    assert_eq!(inbox.current(), None);
    assert_eq!((inbox.refused.inactive_generation, inbox.refused.wrong_tick, inbox.refused.non_finite), (1, 1, 1));
    inbox.receive(&header(10, 1), &command(6.0), true);
    assert_eq!(inbox.current(), Some(command(6.0)));
}

fn swap_at(generation: u64, tick: u64) -> ControlRequest {
    ControlRequest::swap_at(generation, tick, 0)
}

#[test]
fn successive_swaps_chain_generations_and_each_compares_with_the_one_active_then() {
    // Generation 2 takes over at 300; generation 3, shadowing all along, takes over from 2 at
    // 600. Each is compared with whoever is active at the time.
    let mut inbox = new_inbox(1, 200, 1.0);
    assert_eq!(inbox.schedule(&swap_at(2, 300), 0), Ok(Some(300)));
    assert_eq!(inbox.schedule(&swap_at(3, 600), 0), Ok(Some(600)));
    let mut decisions = Vec::new();
    for k in 0..=600 {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        inbox.receive(&header(k, 2), &command(6.5), true);
        inbox.receive(&header(k, 3), &command(7.0), true);
        if inbox.switching() {
            assert!(inbox.complete(), "tick {k}: the candidate is in");
            decisions.push(inbox.decide().expect("a decision"));
        }
        assert!(inbox.current().is_some());
    }
    let outcomes: Vec<_> = decisions.iter().map(|(_, d)| (d.tick, d.previous, d.generation, d.outcome)).collect();
    assert_eq!(outcomes, [(300, 1, 2, AckKind::Swapped), (600, 2, 3, AckKind::Swapped)]);
    assert_eq!(decisions[1].1.max_difference, 0.5, "3 compared with 2 over 400..600, not with 1");
    assert_eq!(inbox.active, 3);
    // Generation 1 retired at 300: its commands from then on are refused as inactive.
    assert_eq!(inbox.refused.inactive_generation, 300);
}

#[test]
fn an_as_soon_as_ready_shadow_switches_a_few_ticks_after_its_nth_on_time_command() {
    let mut inbox = new_inbox(1, 200, 1.0);
    let request = ControlRequest { count: 1000, ..swap_at(2, AS_SOON_AS_READY) };
    assert_eq!(inbox.schedule(&request, 5000), Ok(None), "no tick named before the shadow is ready");
    let mut named = None;
    for k in 5000..5400 {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        // The shadow joins at 5010 and is late once, at 5050: 200 on-time ones end at 5250.
        if k >= 5010 {
            inbox.receive(&header(k, 2), &command(6.1), k != 5050);
        }
        if let Some(scheduled) = inbox.take_newly_scheduled() {
            assert!(named.is_none(), "named once");
            named = Some((k, scheduled));
        }
        if inbox.switching() {
            let (_, decision) = inbox.decide().expect("decision");
            assert_eq!((decision.tick, decision.outcome), (5250 + SWAP_LEAD, AckKind::Swapped));
            break;
        }
    }
    assert_eq!(named, Some((5250, (2, 5250 + SWAP_LEAD))));
    assert_eq!(inbox.active, 2);
}

#[test]
fn an_as_soon_as_ready_shadow_never_ready_is_rolled_back_at_its_deadline() {
    let mut inbox = new_inbox(1, 200, 1.0);
    let request = ControlRequest { count: 1000, ..swap_at(2, AS_SOON_AS_READY) };
    assert_eq!(inbox.schedule(&request, 0), Ok(None));
    for k in 0..=1000 {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        // Late every 100th tick: never 200 in a row.
        inbox.receive(&header(k, 2), &command(6.0), k % 100 != 0);
        assert_eq!(inbox.take_newly_scheduled(), None);
        if inbox.switching() {
            let (applied, decision) = inbox.decide().expect("decision");
            assert_eq!((k, decision.outcome, applied), (1000, AckKind::RolledBackNotReady, Some(command(6.0))));
        }
    }
    assert_eq!(inbox.active, 1);
}

#[test]
fn conflicting_swap_and_standby_requests_are_refused_and_change_nothing() {
    let mut inbox = new_inbox(1, 200, 1.0);
    assert_eq!(inbox.schedule(&swap_at(2, 99), 100), Err(Refusal::TickPassed));
    assert_eq!(inbox.schedule(&swap_at(1, 500), 100), Err(Refusal::GenerationInUse), "the active generation");
    assert_eq!(inbox.schedule(&swap_at(2, 500), 100), Ok(Some(500)));
    assert_eq!(inbox.schedule(&swap_at(3, 500), 100), Err(Refusal::TickTaken));
    assert_eq!(inbox.schedule(&swap_at(2, 700), 100), Err(Refusal::GenerationInUse), "already shadowing");
    for (generation, tick) in [(3, 600), (4, 700), (5, 800)] {
        assert_eq!(inbox.schedule(&swap_at(generation, tick), 100), Ok(Some(tick)));
    }
    assert_eq!(inbox.schedule(&swap_at(6, 900), 100), Err(Refusal::TooManyPending));
    assert_eq!(inbox.set_standby(4), Err(Refusal::GenerationInUse));
    assert_eq!(inbox.set_standby(6), Ok(()));
    assert_eq!((inbox.active, inbox.standby), (1, Some(6)));
}

#[test]
fn a_standby_set_mid_flight_takes_over_on_the_mth_miss() {
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.set_standby(3).expect("accepted");
    for k in 0..3 {
        inbox.begin(k);
        inbox.receive(&header(k, 3), &command(6.2), true);
        let resolution = inbox.resolve(3, false);
        if k < 2 {
            assert_eq!(resolution, runtime::inbox::Resolution::Hold, "tick {k}: hold before the M-th miss");
        } else {
            assert_eq!(resolution, runtime::inbox::Resolution::FailedOver { command: command(6.2), generation: 3, misses: 3 });
        }
    }
    assert_eq!((inbox.active, inbox.standby), (3, None));
}

#[test]
fn an_as_soon_as_ready_shadow_sending_a_non_finite_command_is_rolled_back_at_the_next_tick() {
    let mut inbox = new_inbox(1, 200, 1.0);
    assert_eq!(inbox.schedule(&swap_at(2, AS_SOON_AS_READY), 0), Ok(None));
    let mut decided = None;
    for k in 0..100 {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        inbox.receive(&header(k, 2), &command(if k == 40 { f64::NAN } else { 6.0 }), true);
        if inbox.switching() {
            decided = inbox.decide().map(|(applied, d)| (k, d.outcome, applied));
            break;
        }
    }
    assert_eq!(decided, Some((41, AckKind::RolledBackNonFinite, Some(command(6.0)))));
    assert_eq!(inbox.active, 1);
}

/// Lockstep waits until `complete()`: a shadow whose every command is non-finite must not be
/// waited for at the tick of its rollback (it would be forever: the faulty controller sends
/// its next command only after the next tick's inputs).
#[test]
fn a_tick_whose_shadow_only_ever_sent_non_finite_commands_is_complete_with_the_active_command() {
    let mut inbox = new_inbox(1, 200, 1.0);
    assert_eq!(inbox.schedule(&swap_at(2, AS_SOON_AS_READY), 0), Ok(None));
    inbox.begin(0);
    inbox.receive(&header(0, 1), &command(6.0), true);
    inbox.receive(&header(0, 2), &command(f64::NAN), true);
    assert!(inbox.complete());
    inbox.begin(1);
    assert!(!inbox.complete(), "the active command of tick 1 is still to come");
    inbox.receive(&header(1, 1), &command(6.0), true);
    assert!(inbox.switching());
    assert!(inbox.complete(), "the rollback tick does not wait for the shadow");
    assert_eq!(inbox.decide().map(|(_, d)| d.outcome), Some(AckKind::RolledBackNonFinite));
}

#[test]
fn a_platform_miss_is_held_but_not_counted_against_the_active_controller() {
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.set_standby(2).expect("accepted");
    // Two runtime misses, a platform one (the plant woke late), then a third runtime one: only
    // then, on the third miss that was the controller's, does the standby take over.
    for (k, platform) in [(0, false), (1, false), (2, true), (3, false)] {
        inbox.begin(k);
        inbox.receive(&header(k, 2), &command(6.2), true);
        let resolution = inbox.resolve(3, platform);
        if k < 3 {
            assert_eq!(resolution, runtime::inbox::Resolution::Hold, "tick {k}");
        } else {
            assert_eq!(resolution, runtime::inbox::Resolution::FailedOver { command: command(6.2), generation: 2, misses: 3 });
        }
    }
}

#[test]
fn a_run_of_platform_misses_gets_the_safe_command_after_m_and_the_next_command_ends_it() {
    use runtime::inbox::Resolution;
    // A plant that resumes after a stall flies the ticks it missed back to back, each woken
    // after the budget: held for M = 3 of them, then the safe command, not held for ever.
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.begin(0);
    inbox.receive(&header(0, 1), &command(6.0), true);
    assert_eq!(inbox.resolve(3, false), Resolution::Served(command(6.0)));
    for k in 1..=6 {
        inbox.begin(k);
        let expected = if k <= 3 { Resolution::Hold } else { Resolution::Safe };
        assert_eq!(inbox.resolve(3, true), expected, "tick {k}");
        assert_eq!(inbox.active_misses, 0, "a platform miss is not the controller's (tick {k})");
    }
    inbox.begin(7);
    inbox.receive(&header(7, 1), &command(6.1), true);
    assert_eq!(inbox.resolve(3, true), Resolution::Served(command(6.1)));
    assert_eq!(inbox.unanswered, 0);
}

#[test]
fn a_miss_the_standby_shared_is_held_and_not_counted_against_the_active_controller() {
    use runtime::inbox::Resolution;
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.set_standby(2).expect("accepted");
    // The active misses every tick from 0 on. At ticks 1, 2 and 3 the standby is late too (a
    // stall they share, as a host stealing the core makes): those are held without counting.
    // Misses with the standby on time at 0, 4 and 5: the third of them fails over, at tick 5.
    let standby_on_time = |k: u64| !(1..=3).contains(&k);
    for k in 0..6 {
        inbox.begin(k);
        inbox.receive(&header(k, 2), &command(6.2), standby_on_time(k));
        let resolution = inbox.resolve(3, false);
        if k < 5 {
            assert_eq!(resolution, Resolution::Hold, "tick {k}");
        } else {
            assert_eq!(resolution, Resolution::FailedOver { command: command(6.2), generation: 2, misses: 3 });
        }
    }
    // A command from the active resets the count: two misses, a served tick, two misses hold.
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.set_standby(2).expect("accepted");
    for k in 0..5 {
        inbox.begin(k);
        if k == 2 {
            inbox.receive(&header(k, 1), &command(6.0), true);
        }
        inbox.receive(&header(k, 2), &command(6.2), true);
        let resolution = inbox.resolve(3, false);
        let expected = if k == 2 { Resolution::Served(command(6.0)) } else { Resolution::Hold };
        assert_eq!(resolution, expected, "tick {k}");
    }
    assert_eq!(inbox.active, 1);
}

#[test]
fn a_loss_reported_by_the_supervisor_fails_over_at_the_first_on_time_standby_command() {
    use runtime::inbox::Resolution;
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.set_standby(2).expect("accepted");
    // The death of a generation that is not active changes nothing.
    inbox.controller_lost(7, Loss::Died);
    inbox.begin(0);
    inbox.receive(&header(0, 2), &command(6.2), true);
    assert_eq!(inbox.resolve(3, false), Resolution::Hold, "one miss of three");
    // The active is reported dead; tick 1's standby command is late (the dying process's
    // teardown on the same core), tick 2's is on time: the standby takes over at tick 2, on the
    // second miss that counted, not the third.
    inbox.controller_lost(1, Loss::Died);
    for (k, on_time) in [(1, false), (2, true)] {
        inbox.begin(k);
        inbox.receive(&header(k, 2), &command(6.2), on_time);
        let expected = if on_time { Resolution::FailedOver { command: command(6.2), generation: 2, misses: 2 } } else { Resolution::Hold };
        assert_eq!(inbox.resolve(3, false), expected, "tick {k}");
    }
    assert_eq!((inbox.active, inbox.standby), (2, None));
}

#[test]
fn a_stopped_active_controller_without_a_standby_is_waited_for_and_a_dead_one_is_not() {
    use runtime::inbox::Resolution;
    // Stopped: nothing completes the tick (a lockstep flight pauses) until it is back and answers.
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.begin(0);
    inbox.controller_lost(1, Loss::Stopped);
    assert!(!inbox.complete(), "a stopped controller may come back: lockstep waits");
    inbox.controller_back(1);
    inbox.receive(&header(0, 1), &command(6.0), true);
    assert!(inbox.complete());
    assert_eq!(inbox.resolve(3, false), Resolution::Served(command(6.0)));
    // Died: the tick is complete at once; held M times, then the safe command.
    inbox.controller_lost(1, Loss::Died);
    let resolutions: Vec<_> = (1..6)
        .map(|k| {
            inbox.begin(k);
            assert!(inbox.complete(), "tick {k}: nothing to wait for");
            inbox.resolve(3, false)
        })
        .collect();
    use Resolution::{Hold, Safe};
    assert_eq!(resolutions, [Hold, Hold, Hold, Safe, Safe]);
}

#[test]
fn a_replaced_active_controller_is_held_once_then_the_replacement_takes_over_at_the_next_tick() {
    use runtime::inbox::Resolution;
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.begin(0);
    inbox.receive(&header(0, 1), &command(6.0), true);
    assert_eq!(inbox.resolve(3, false), Resolution::Served(command(6.0)));
    // Dies at tick 1, before its command; a replacement is starting.
    inbox.begin(1);
    inbox.controller_lost(1, Loss::Replaced);
    assert!(inbox.complete(), "the dead one's tick is held");
    assert_eq!(inbox.resolve(3, false), Resolution::Hold);
    assert!(inbox.awaiting_replacement(), "lockstep waits before tick 2 until the replacement is the standby");
    inbox.set_standby(2).expect("accepted");
    assert!(!inbox.awaiting_replacement());
    inbox.begin(2);
    assert!(!inbox.complete(), "waits for the replacement's command of tick 2");
    inbox.receive(&header(2, 2), &command(6.1), true);
    assert!(inbox.complete());
    assert_eq!(inbox.resolve(3, false), Resolution::FailedOver { command: command(6.1), generation: 2, misses: 2 });
    assert_eq!((inbox.active, inbox.standby, inbox.active_lost()), (2, None, None));
}

#[test]
fn a_stopped_active_controller_with_a_standby_fails_over_at_the_tick_it_stopped_at() {
    use runtime::inbox::Resolution;
    let mut inbox = new_inbox(1, 200, 1.0);
    inbox.set_standby(2).expect("accepted");
    inbox.begin(40);
    inbox.receive(&header(40, 2), &command(6.2), true);
    assert!(!inbox.complete(), "the active's command is awaited while it runs");
    inbox.controller_lost(1, Loss::Stopped);
    assert!(inbox.complete());
    assert_eq!(inbox.resolve(3, false), Resolution::FailedOver { command: command(6.2), generation: 2, misses: 1 });
    // Back after the failover: nothing changes, its commands are refused as inactive.
    inbox.controller_back(1);
    inbox.begin(41);
    inbox.receive(&header(41, 1), &command(6.0), true);
    inbox.receive(&header(41, 2), &command(6.2), true);
    assert_eq!(inbox.resolve(3, false), Resolution::Served(command(6.2)));
    assert_eq!((inbox.active, inbox.refused.inactive_generation), (2, 1));
}
