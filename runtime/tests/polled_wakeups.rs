//! A polling wait (`busy`, `hybrid`) leaves the writer's notification pending while it polls and
//! takes it only before it sleeps (`Receiver::wait_for_input`): no hand-off may be lost at the
//! turn from polling to sleeping. Two threads ping-pong, each with its own node, the echo waiting
//! without a limit; the pinger sleeps before each ping for a time around the echo's polling span,
//! so that the ping lands before, at and after the echo's turn to sleep. A lost wake-up leaves the
//! echo asleep for good: the watchdog ends the test as a failure instead of a hang. The narrowest
//! race (a publish between the last poll and the drain, which only the look after the drain
//! catches) is nanoseconds wide; these rounds meet it by chance, not by construction.

use std::sync::mpsc;
use std::time::Duration;

use runtime::channel::{Channel, Delivery, Namespace, Receiver, WaitLimit, WaitStrategy, BUSY_PATIENCE, HYBRID_SPIN};
use runtime::wire::Header;

const PING: Channel<u64> = Channel::new("ping", 1, 1);
const PONG: Channel<u64> = Channel::new("pong", 1, 1);

/// Far longer than any round takes: only a lost wake-up comes near it.
const WATCHDOG: Duration = Duration::from_secs(60);

/// Wait by `strategy` without a limit until round `round`'s message is there.
fn receive(receiver: &Receiver<u64>, strategy: WaitStrategy, round: u64) -> u64 {
    loop {
        if let Some((header, value)) = receiver.try_receive().expect("receive") {
            assert_eq!((header.tick, value), (round, round), "the messages come in order");
            return value;
        }
        receiver.wait_for_input(strategy, WaitLimit::Forever).expect("wait");
    }
}

/// `rounds` ping-pongs, the ping of round k sent after `pause(k)`.
fn ping_pong(strategy: WaitStrategy, rounds: u64, pause: fn(u64) -> Duration) {
    let run_id = format!("polled-{}-{}", strategy.name(), std::process::id());
    Namespace::cleanup(&run_id);
    let namespace = Namespace::new(&run_id).expect("namespace");
    let (done, finished) = mpsc::channel();
    let echo_namespace = namespace.clone();
    let echo_done = done.clone();
    std::thread::spawn(move || {
        let node = echo_namespace.node("echo").expect("node");
        let (pings, pongs) = (node.receiver(&PING).expect("receiver"), node.sender(&PONG, Delivery::Blocking).expect("sender"));
        // Ready: the pinger starts once both ends exist.
        echo_done.send(u64::MAX).expect("the test waits");
        for round in 0..rounds {
            let value = receive(&pings, strategy, round);
            pongs.send(Header { tick: round, ..Header::default() }, value).expect("pong");
        }
    });
    assert_eq!(finished.recv_timeout(WATCHDOG), Ok(u64::MAX), "the echo started");
    std::thread::spawn(move || {
        let node = namespace.node("pinger").expect("node");
        let (pings, pongs) = (node.sender(&PING, Delivery::Blocking).expect("sender"), node.receiver(&PONG).expect("receiver"));
        // The echo's ports exist already: a publish connects to them (`Sender::send`).
        for round in 0..rounds {
            std::thread::sleep(pause(round));
            pings.send(Header { tick: round, ..Header::default() }, round).expect("ping");
            receive(&pongs, strategy, round);
            done.send(round).expect("the test waits");
        }
    });
    for round in 0..rounds {
        match finished.recv_timeout(WATCHDOG) {
            Ok(got) => assert_eq!(got, round),
            Err(_) => panic!("{}: round {round} never came back: a wake-up was lost", strategy.name()),
        }
    }
    Namespace::cleanup(&run_id);
}

#[test]
fn a_hybrid_wait_loses_no_hand_off_at_its_turn_to_sleep() {
    // Around the 200 µs polling span, and well past it.
    const SPIN: u64 = HYBRID_SPIN.as_micros() as u64;
    const PAUSES_US: [u64; 9] = [0, SPIN / 2, SPIN - 20, SPIN - 5, SPIN, SPIN + 5, SPIN + 20, 2 * SPIN, 5 * SPIN];
    ping_pong(WaitStrategy::Hybrid, 600, |k| Duration::from_micros(PAUSES_US[(k % PAUSES_US.len() as u64) as usize]));
}

#[test]
fn a_busy_wait_loses_no_hand_off_at_its_turn_to_sleep() {
    // Mostly back to back; every 25th round just past the 100 ms patience, when it sleeps.
    ping_pong(WaitStrategy::Busy, 100, |k| if k % 25 == 24 { BUSY_PATIENCE + Duration::from_millis(5) } else { Duration::ZERO });
}
