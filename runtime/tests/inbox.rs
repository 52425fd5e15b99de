//! The plant's command inbox (ARCHITECTURE 3, 6): only the active generation's command for the
//! current tick is applied; everything else is refused and counted by kind; a switch happens at
//! the named tick only after N consecutive on-time finite shadow commands that agree within the
//! tolerance, and is rolled back otherwise, leaving the old generation active.

use runtime::inbox::Inbox;
use runtime::messages::{CommandMessage, Control, Header};

fn command(thrust: f64) -> CommandMessage {
    CommandMessage { thrusts: [thrust; 4], ..CommandMessage::default() }
}

fn header(tick: u64, generation: u64) -> Header {
    Header { tick, generation, ..Header::default() }
}

/// Run ticks 0..=switch with the active generation 1 sending `active(k)` and the shadow
/// generation 2 sending `shadow(k)` (None: nothing) and `on_time(k)`; returns the inbox and the
/// outcome at the switch tick.
fn fly(
    switch: u64,
    required: u64,
    shadow: impl Fn(u64) -> Option<CommandMessage>,
    on_time: impl Fn(u64) -> bool,
) -> (Inbox, u64, Option<CommandMessage>) {
    let mut inbox = Inbox::new(1, required, 1.0);
    inbox.schedule(&Control { kind: Control::SWAP_AT, generation: 2, tick: switch, ..Control::default() });
    for k in 0..=switch {
        inbox.begin(k);
        inbox.receive(&header(k, 1), &command(6.0), true);
        if let Some(c) = shadow(k) {
            inbox.receive(&header(k, 2), &c, on_time(k));
        }
        if k < switch {
            assert!(!inbox.switching());
            assert_eq!(inbox.current(), Some(command(6.0)), "tick {k}: the active command");
        }
    }
    assert!(inbox.switching());
    let (applied, decision) = inbox.decide().expect("a decision at the switch tick");
    (inbox, decision.outcome, applied)
}

#[test]
fn a_ready_agreeing_shadow_takes_over_exactly_at_the_switch_tick() {
    let (inbox, outcome, applied) = fly(300, 200, |_| Some(command(6.5)), |_| true);
    assert_eq!(outcome, Control::SWAPPED);
    assert_eq!(applied, Some(command(6.5)), "the shadow's command for the switch tick is applied");
    assert_eq!(inbox.active, 2);
    assert_eq!(inbox.refused.total(), 0, "shadow commands are not refusals");
}

#[test]
fn too_few_consecutive_on_time_commands_roll_back() {
    // Late at tick 250: only 49 consecutive on-time commands before the switch at 300.
    let (inbox, outcome, applied) = fly(300, 200, |_| Some(command(6.5)), |k| k != 250);
    assert_eq!(outcome, Control::ROLLED_BACK_NOT_READY);
    assert_eq!(applied, Some(command(6.0)), "the old controller's command is applied");
    assert_eq!(inbox.active, 1, "the old generation stays active");
}

#[test]
fn a_shadow_that_never_starts_rolls_back() {
    let (inbox, outcome, applied) = fly(300, 200, |_| None, |_| true);
    assert_eq!(outcome, Control::ROLLED_BACK_NOT_READY);
    assert_eq!((applied, inbox.active), (Some(command(6.0)), 1));
}

#[test]
fn a_non_finite_shadow_command_rolls_back() {
    let shadow = |k: u64| Some(if k == 150 { command(f64::NAN) } else { command(6.5) });
    let (inbox, outcome, applied) = fly(400, 200, shadow, |_| true);
    assert_eq!(outcome, Control::ROLLED_BACK_NON_FINITE);
    assert_eq!((applied, inbox.active), (Some(command(6.0)), 1));
}

#[test]
fn a_disagreeing_shadow_rolls_back() {
    let (inbox, outcome, _) = fly(300, 200, |_| Some(command(8.0)), |_| true);
    assert_eq!(outcome, Control::ROLLED_BACK_DISAGREED, "2 N apart with a 1 N tolerance");
    assert_eq!(inbox.active, 1);
}

#[test]
fn bad_commands_are_refused_by_kind_and_never_current() {
    let mut inbox = Inbox::new(1, 200, 1.0);
    inbox.begin(10);
    inbox.receive(&header(10, 7), &command(6.0), true);
    inbox.receive(&header(12, 1), &command(6.0), true);
    inbox.receive(&header(10, 1), &command(f64::INFINITY), true);
    assert_eq!(inbox.current(), None);
    assert_eq!((inbox.refused.inactive_generation, inbox.refused.wrong_tick, inbox.refused.non_finite), (1, 1, 1));
    inbox.receive(&header(10, 1), &command(6.0), true);
    assert_eq!(inbox.current(), Some(command(6.0)));
}
