//! Flights across hosts (docs/architecture.md §13, issue 16 point 5), between two network
//! namespaces that each test makes and removes ([`hosts::Hosts`]): the plant, observer,
//! monitor and supervisor on one "host", the controller on the other (`kestrel join`), which has
//! a shared memory of its own. What is asserted is deterministic — digests, outcomes, who ran
//! where, what was left behind — never a timing. These tests need root (CI runs as root); without
//! it they fail, never pass.

use std::io::Read;
use std::path::Path;
use std::process::{Child, Stdio};

use common::{start_command, temp_dir, KESTREL};
use controller::LawKind;
use graph::run_inprocess;
use kestrel::flight::{FlightReport, Outcome};
use kestrel::hosts::{self, Hosts};

mod common;

const PORT: u16 = 7447;

fn flags(mode: &str, seed: u64, duration: f64) -> Vec<String> {
    common::s1_flags(LawKind::Dsmndobc, seed, mode, duration)
}

/// `kestrel join --connect A --role controller ARGS` on the other host.
fn join(hosts: &Hosts, args: &[&str]) -> Child {
    join_at(hosts, &Hosts::a_endpoint(PORT), args)
}

/// `kestrel join --connect ENDPOINT --role controller ARGS` on the other host.
fn join_at(hosts: &Hosts, endpoint: &str, args: &[&str]) -> Child {
    join_as(hosts, endpoint, "controller", args)
}

/// `kestrel join --connect ENDPOINT --role ROLE ARGS` on the other host.
fn join_as(hosts: &Hosts, endpoint: &str, role: &str, args: &[&str]) -> Child {
    let mut command = hosts.on_b(KESTREL);
    command.args(["join", "--connect", endpoint, "--role", role]).args(args);
    hosts.spawn(&mut command, Stdio::piped(), Stdio::piped()).expect("kestrel join starts")
}

/// Wait for `join` to end: its status, stdout and stderr.
fn finish_join(mut join: Child) -> (std::process::ExitStatus, String, String) {
    let (mut out, mut err) = (String::new(), String::new());
    join.stdout.take().expect("piped").read_to_string(&mut out).expect("join's stdout");
    join.stderr.take().expect("piped").read_to_string(&mut err).expect("join's stderr");
    (join.wait().expect("join ends"), out, err)
}

/// [`fly_remote`] against `joined`: the flight's status and report, then `kestrel join`'s status,
/// stdout and stderr. When the flight fails, the panic says what `kestrel join` said.
fn fly_against(
    hosts: &Hosts,
    joined: Child,
    flags: &[String],
    extra: &[&str],
    dir: &Path,
) -> (std::process::ExitStatus, FlightReport, std::process::ExitStatus, String, String) {
    let flown = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| fly_remote(hosts, flags, extra, dir)));
    if flown.is_err() {
        // SAFETY: kill with a process group id and a valid signal.
        unsafe { libc::kill(-(joined.id() as i32), libc::SIGKILL) };
    }
    let (join_status, join_out, join_err) = finish_join(joined);
    match flown {
        Ok((status, report)) => (status, report, join_status, join_out, join_err),
        Err(panic) => {
            let why =
                panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            panic!("{why}\nkestrel join ({join_status}) said: {join_out}\n{join_err}")
        }
    }
}

/// Start `kestrel fly FLAGS EXTRA` on the plant's host with the controller remote.
fn start_remote(hosts: &Hosts, flags: &[String], extra: &[&str], dir: &Path) -> common::FlyProcess {
    start_remote_as(hosts, "controller", flags, extra, dir, Stdio::inherit())
}

/// Start `kestrel fly FLAGS EXTRA` on the plant's host with `role` remote, its stderr to `stderr`.
fn start_remote_as(hosts: &Hosts, role: &str, flags: &[String], extra: &[&str], dir: &Path, stderr: Stdio) -> common::FlyProcess {
    let endpoint = Hosts::a_endpoint(PORT);
    let mut args: Vec<&str> = flags.iter().map(String::as_str).collect();
    args.extend(["--listen", &endpoint, "--remote", role, "--join-timeout", "60"]);
    args.extend(extra);
    let fly = start_command(hosts.on_a(KESTREL), &args, dir, stderr);
    hosts.track(fly.child.id());
    fly
}

/// Fly `flags` on the plant's host with the controller remote; the supervisor's status and the
/// report (nothing of the run left on the plant's host).
fn fly_remote(hosts: &Hosts, flags: &[String], extra: &[&str], dir: &Path) -> (std::process::ExitStatus, FlightReport) {
    start_remote(hosts, flags, extra, dir).finish()
}

/// A flight's truth and command digests, as its plant reported them.
fn digests(report: &FlightReport) -> Option<(String, String)> {
    report.plant.as_ref().map(|p| (p.truth_digest.clone(), p.command_digest.clone()))
}

fn assert_hosts_named(report: &FlightReport) {
    let host_of = |role: &str| {
        report
            .placement
            .get(role)
            .map(|g| g.host.clone())
            .unwrap_or_else(|| panic!("no placement of the {role}: {:?}", report.placement.keys()))
    };
    assert_eq!(host_of("plant"), hosts::A_NAME, "the report names the plant's host");
    assert_eq!(host_of("observer"), hosts::A_NAME);
    assert_eq!(host_of("controller"), hosts::B_NAME, "and the controller's, the other host");
    // The two "hosts" share one CLOCK_MONOTONIC: the true offset is 0, and the estimate's bound
    // must hold it.
    let clock = report.placement["controller"].clock.unwrap_or_else(|| panic!("the remote controller's clock offset was not measured"));
    assert!(clock.offset_ns.unsigned_abs() <= clock.bound_ns, "the true offset 0 is outside the bound: {clock:?}");
    assert!(report.placement["plant"].clock.is_none(), "the plant is on the supervisor's host");
}

#[test]
fn lockstep_across_hosts_is_bit_exact_with_kestrel_sim() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-lockstep");
    let (seed, duration) = (3, 2.0);
    let joined = join(&hosts, &[]);
    let (status, report, join_status, join_out, join_err) = fly_against(&hosts, joined, &flags("lockstep", seed, duration), &[], &dir);
    assert!(status.success(), "the flight across hosts completed: {:?}; join said {join_out} {join_err}", report.outcome);
    assert!(join_status.success(), "kestrel join ended cleanly: {join_out} {join_err}");
    let plant = report.plant.as_ref().expect("the plant reported");
    let expected = run_inprocess(&common::s1_config(20.0, duration, seed), LawKind::Dsmndobc, |_| {}).expect("runs").truth_digest.hex();
    assert_eq!(plant.ticks, (duration * 1000.0) as u64, "every tick flown");
    assert_eq!(plant.truth_digest, expected, "lockstep across hosts = kestrel sim, bit for bit");
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    assert_eq!(monitor.command_digest, plant.command_digest, "the monitor saw every applied command");
    assert_eq!(plant.misses, 0, "lockstep never misses");
    let controller = report.controller_process.as_ref().expect("the remote controller's report came over the link");
    assert_eq!(controller.counts.gaps, 0, "the remote controller saw every tick: {:?}", controller.counts);
    assert_hosts_named(&report);
    assert!(join_out.contains(&format!("joined run {}", report.run_id)), "join names the run: {join_out}");
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    // The other host kept its iceoryx2 base in its own directory, not in a fallback the two
    // hosts (and every other run of this user's) would share.
    assert!(hosts.b_dir.join("kestrel").is_dir(), "the other host's base {}/kestrel was not used", hosts.b_dir.display());
    // The records are a flight's like any other: its log replays bit for bit.
    let replay = common::kestrel(&["replay", &dir.join(&report.run_id).display().to_string()]);
    let said = String::from_utf8_lossy(&replay.stdout);
    assert!(
        replay.status.success() && said.contains("bit-exact"),
        "the remote flight's log replays: {said} {}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_scheduled_swap_away_from_the_remote_controller_is_the_same_as_on_one_host() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-swap");
    let mut flags = flags("lockstep", 5, 2.0);
    flags.extend(["--swap-at", "1s:pd"].map(String::from));
    let joined = join(&hosts, &[]);
    let (status, remote, join_status, join_out, join_err) = fly_against(&hosts, joined, &flags, &[], &dir);
    assert!(status.success(), "{:?}; join said {join_out} {join_err}", remote.outcome);
    assert!(join_status.success(), "the retired remote controller ended cleanly: {join_out} {join_err}");
    let swap = remote.plant.as_ref().and_then(|p| p.swaps.first().cloned());
    assert!(swap.as_ref().is_some_and(|s| s.tick == 1000), "swapped at 1 s: {swap:?}");
    let local = common::fly(&flags.iter().map(String::as_str).collect::<Vec<_>>(), &dir);
    assert_eq!(digests(&remote), digests(&local), "the swap across hosts flies as on one host, bit for bit");
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_retired_remote_controller_leaves_at_once_in_a_realtime_flight() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-retire");
    // Realtime (under the normal scheduler): the plant's side sends every millisecond until the
    // flight ends. The remote controller is retired by 1 s (the swap to pd, or a failover to
    // the standby before it), and the flight flies 7 s more, past the supervisor's 5 s grace
    // for a retired controller: one that is still there then is killed, and the event says so.
    let mut flags = flags("realtime", 3, 8.0);
    flags.extend(["--priority", "none", "--standby", "pd", "--swap-at", "1s:pd"].map(String::from));
    let joined = join(&hosts, &[]);
    let (status, remote, join_status, join_out, join_err) = fly_against(&hosts, joined, &flags, &[], &dir);
    assert!(status.success(), "{:?}; join said {join_out} {join_err}", remote.outcome);
    let killed: Vec<_> = remote.events.iter().filter(|e| e.kind == kestrel::flight::EventKind::RetiredKilled).collect();
    assert!(killed.is_empty(), "the retired remote controller left within the grace: {killed:?}; join said {join_out} {join_err}");
    let first = remote.controllers.iter().find(|c| c.generation == 1).expect("generation 1 is recorded");
    assert_eq!(first.exit.as_deref(), Some("exit status: 0"), "its stand-in ended as the remote controller did: {first:?}");
    assert!(join_status.success() && join_out.contains("Exited(0)"), "and so did kestrel join: {join_out} {join_err}");
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_remote_controller_killed_fails_over_as_on_one_host() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-killed");
    // The active controller kills itself (SIGKILL) at tick 1500 on its own host, as a crash
    // would; the standby (pd) runs on the plant's host.
    let flags = flags("lockstep", 1, 2.0);
    let fault = ["--standby", "pd", "--fault", "1500:kill:controller"];
    let joined = join(&hosts, &[]);
    let (status, remote, _, join_out, join_err) = fly_against(&hosts, joined, &flags, &fault, &dir);
    assert!(status.success(), "a failover completes the flight: {:?}; join said {join_out} {join_err}", remote.outcome);
    assert_eq!(remote.outcome, Outcome::Completed);
    assert_eq!(remote.deaths.len(), 1, "the remote controller's death was noticed: {:?}", remote.deaths);
    assert_eq!((remote.deaths[0].role.as_str(), remote.deaths[0].generation, remote.deaths[0].handled), ("controller", Some(1), true));
    assert!(remote.deaths[0].status.contains('9'), "killed by SIGKILL, as its host saw it: {:?}", remote.deaths[0]);
    let failover = remote.events.iter().find(|e| e.kind == kestrel::flight::EventKind::Failover).map(|e| e.tick);
    assert_eq!(failover, Some(1500), "failed over at the tick the remote controller died: {:?}", remote.events);
    // The same fault on one host: the same flight, bit for bit.
    let mut local_flags: Vec<&str> = flags.iter().map(String::as_str).collect();
    local_flags.extend(fault);
    let local = common::fly(&local_flags, &dir);
    assert_eq!(digests(&remote), digests(&local), "a remote death fails over exactly as a local one");
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_partition_fails_the_remote_controller_over_to_the_local_standby() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-partition");
    // Lockstep, so that the remote controller is the active one until the link goes (a realtime
    // flight under the normal scheduler may fail over to the standby on misses of its own
    // first); a standby on the plant's host; the link cut 1.5 s after the plant starts, while
    // the flight's 20 s of ticks are still flying. The plant waits for the tick's command until
    // the link's lease runs out and the stand-in ends as lost: a death of the controller.
    let mut flags = flags("lockstep", 2, 20.0);
    flags.extend(["--standby", "pd"].map(String::from));
    let joined = join(&hosts, &[]);
    let mut fly = start_remote(&hosts, &flags, &[], &dir);
    fly.wait_for_plant();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    hosts.partition().expect("the link is cut");
    let (status, report) = fly.finish();
    let (join_status, join_out, join_err) = finish_join(joined);

    assert!(status.success(), "the flight completes on the standby: {:?}", report.outcome);
    let plant = report.plant.as_ref().expect("the plant reported");
    let failover = plant.failover.as_ref().unwrap_or_else(|| panic!("no failover: {:?}", report.events));
    assert_eq!(failover.generation, 2, "to the standby");
    assert!(failover.tick > 0 && failover.tick < 20_000, "mid-flight: {failover:?}");
    assert_eq!(plant.safe_command_ticks, 0, "the standby took over with no safe-command tick");
    assert_eq!(plant.ticks, 20_000, "every tick flown");
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    assert_eq!(monitor.command_digest, plant.command_digest, "the monitor saw every applied command");
    let death = report.deaths.iter().find(|d| d.role == "controller" && d.generation == Some(1));
    assert!(death.is_some_and(|d| d.handled), "the lost remote controller is a death: {:?}", report.deaths);
    // The other host ends its role and says why.
    assert_eq!(join_status.code(), Some(4), "kestrel join exits as lost: {join_out} {join_err}");
    assert!(join_err.contains("went away"), "{join_err}");
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A realtime flight (under the normal scheduler, with a local standby pd) whose other host
/// reaches the plant's through a relay that holds every byte at least `delay` in each
/// direction: the flight's status and report, then `kestrel join`'s status, stdout and stderr.
fn fly_realtime_over_a_relay(
    hosts: &Hosts,
    delay: std::time::Duration,
    seed: u64,
    duration: f64,
    dir: &Path,
) -> (std::process::ExitStatus, FlightReport, std::process::ExitStatus, String, String) {
    let relay_port = PORT + 1;
    let _relay = hosts
        .delayed_relay(relay_port, format!("{}:{PORT}", hosts::A_ADDRESS).parse().expect("an address"), delay)
        .expect("the relay starts");
    let mut flags = flags("realtime", seed, duration);
    flags.extend(["--priority", "none", "--standby", "pd"].map(String::from));
    let joined = join_at(hosts, &format!("tcp/127.0.0.1:{relay_port}"), &[]);
    fly_against(hosts, joined, &flags, &[], dir)
}

#[test]
fn a_realtime_flight_over_a_link_with_added_delay() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-delay");
    // The other host reaches the plant's through a relay that holds every byte at least 0.2 ms
    // in each direction.
    let delay = std::time::Duration::from_micros(200);
    let (status, report, join_status, join_out, join_err) = fly_realtime_over_a_relay(&hosts, delay, 4, 3.0, &dir);
    assert!(status.success(), "the flight completed: {:?}; join said {join_out} {join_err}", report.outcome);
    assert!(join_status.success() || report.plant.as_ref().is_some_and(|p| p.failover.is_some()), "{join_out} {join_err}");
    let plant = report.plant.as_ref().expect("the plant reported");
    assert_eq!(plant.ticks, 3000, "every tick flown");
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    assert_eq!(monitor.command_digest, plant.command_digest, "the monitor saw every applied command");
    assert_hosts_named(&report);
    // The clock exchanges crossed the relay too: their round trip, twice the bound, holds the
    // delay both ways.
    let clock = report.placement["controller"].clock.expect("measured");
    assert!(2 * clock.bound_ns >= 2 * delay.as_nanos() as u64, "an exchange faster than the link's delay: {clock:?}");
    let hop = monitor.ledger.hop_observer_to_controller;
    // Under the normal scheduler on a loaded machine the remote controller may miss and fail
    // over to the standby at any tick; when it does, it does so by the documented rule: on the
    // M-th counted miss, to the standby, and the vehicle never flies the safe command.
    if let Some(failover) = &plant.failover {
        assert_eq!(failover.generation, 2, "to the standby: {failover:?}");
        let event = report.events.iter().find(|e| e.kind == kestrel::flight::EventKind::Failover).expect("the failover's event");
        assert_eq!(event.consecutive_misses, Some(graph::Config::default().failover.misses), "on the M-th counted miss: {event:?}");
    }
    // A standby stood by: the safe command only where neither it nor the active one could
    // answer for more than M ticks (a plant that woke late and caught up).
    common::assert_safe_commands_follow_unanswered_runs(&dir.join(&report.run_id), graph::Config::default().failover.misses);
    eprintln!(
        "0.2 ms each way: misses {} of {} (platform {}, host {}, runtime {}), failover {:?}, hop to the active controller p50 {} µs, clock offset {:+} ± {} ns",
        plant.misses,
        plant.ticks,
        monitor.platform_misses,
        monitor.host_misses,
        monitor.runtime_misses,
        plant.failover,
        hop.p50 / 1000,
        clock.offset_ns,
        clock.bound_ns
    );
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lockstep_across_a_lossy_link_loses_nothing() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-loss");
    // 2 % of the packets the plant's host sends over the link are dropped (nftables): TCP
    // sends them again, so a lockstep flight is slower but the same, bit for bit.
    hosts.lose(2).expect("the link loses packets (nftables)");
    let (seed, duration) = (6, 1.0);
    let joined = join(&hosts, &[]);
    let (status, report, join_status, join_out, join_err) = fly_against(&hosts, joined, &flags("lockstep", seed, duration), &[], &dir);
    assert!(status.success(), "the flight across a lossy link completed: {:?}; join said {join_out} {join_err}", report.outcome);
    assert!(join_status.success(), "kestrel join ended cleanly: {join_out} {join_err}");
    let plant = report.plant.as_ref().expect("the plant reported");
    let expected = run_inprocess(&common::s1_config(20.0, duration, seed), LawKind::Dsmndobc, |_| {}).expect("runs").truth_digest.hex();
    assert_eq!(plant.ticks, (duration * 1000.0) as u64, "every tick flown");
    assert_eq!(plant.truth_digest, expected, "lockstep across a lossy link = kestrel sim, bit for bit");
    assert_eq!(
        report.monitor.as_ref().map(|m| m.command_digest.clone()),
        Some(plant.command_digest.clone()),
        "the monitor saw every command"
    );
    let lost = hosts.lost_packets().expect("the loss rule's counter");
    assert!(lost > 0, "the link lost no packet: the flight did not cross a lossy link");
    eprintln!("lockstep over a link losing 2 %: {lost} packets dropped, digest {}", plant.truth_digest);
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kestrel_bench_remote_writes_its_ratios() {
    use kestrel::bench::remote::{RemoteBenchReport, ADDED_DELAYS_MS};
    let dir = temp_dir("remote-bench");
    // Under the normal scheduler, as a test flies; the figures are the bench's to report, not
    // this test's to judge: it checks that each delay was measured, whole, and written.
    let out = dir.join("bench");
    let bench = common::kestrel(&["bench", "--remote", "--duration", "1", "--priority", "none", "--out", &out.display().to_string()]);
    let said = format!("{}{}", String::from_utf8_lossy(&bench.stdout), String::from_utf8_lossy(&bench.stderr));
    assert!(bench.status.success(), "kestrel bench --remote: {said}");
    let report: RemoteBenchReport =
        serde_json::from_str(&std::fs::read_to_string(out.join("remote.json")).expect("remote.json")).expect("a remote bench report");
    assert_eq!(report.delays.iter().map(|d| d.added_delay_ms).collect::<Vec<_>>(), ADDED_DELAYS_MS, "{said}");
    for d in &report.delays {
        let half = (0.5 * f64::from(d.rate_hz)).round() as u64;
        assert_eq!(d.floor_round_trip.count + d.floor_lost, 2 * half, "every ping of the floor timed or counted lost: {d:?}");
        assert_eq!(d.graph.ticks, u64::from(d.rate_hz), "the graph flew its second: {d:?}");
        assert_eq!(d.graph.controller_host, hosts::B_NAME, "the controller ran on the other host: {d:?}");
        assert!(d.ratios.p50.is_some() && d.ratios.p99.is_some(), "both ratios: {d:?}");
        // The relay holds each byte at least the delay each way: a floor faster than that did
        // not cross it.
        assert!(d.floor_round_trip.p50 >= 2.0 * d.added_delay_ms * 1000.0, "{d:?}");
    }
    assert!(std::fs::read_to_string(out.join("remote.txt")).expect("remote.txt").contains("p99 ratio"));
    let left: Vec<String> = std::fs::read_dir("/run/netns")
        .map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    // This test's own pairs (running beside it) carry its process id; any other is the bench's.
    let own = format!("k16-{}", std::process::id() % 100_000);
    assert!(left.iter().all(|n| !n.starts_with("k16-") || n.starts_with(&own)), "the bench left namespaces: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_link_slower_than_the_budget_fails_over_on_the_m_th_counted_miss() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-slow-link");
    // 1 ms added each way: every remote command comes at least 2 ms after its sensors, past the
    // 0.8 ms budget of a 1 kHz tick, whatever the scheduler does. The plant must give the
    // standby the vehicle on the M-th miss counted against the remote controller ([failover]
    // misses, M = 3), with no tick of the safe command.
    let delay = std::time::Duration::from_millis(1);
    let (status, report, _, join_out, join_err) = fly_realtime_over_a_relay(&hosts, delay, 7, 2.0, &dir);
    assert!(status.success(), "the flight completes on the standby: {:?}; join said {join_out} {join_err}", report.outcome);
    let plant = report.plant.as_ref().expect("the plant reported");
    let failover = plant.failover.as_ref().unwrap_or_else(|| panic!("no failover over a link slower than the budget: {:?}", report.events));
    assert_eq!(failover.generation, 2, "to the standby");
    let m = graph::Config::default().failover.misses;
    let event = report.events.iter().find(|e| e.kind == kestrel::flight::EventKind::Failover).expect("the failover's event");
    assert_eq!(event.consecutive_misses, Some(m), "the standby took over on the M-th counted miss: {event:?}");
    // Every tick before it missed: the remote controller was never on time. A miss is not
    // counted when the plant itself woke late or the standby was late too (docs/architecture.md
    // §7): under the normal scheduler beside other tests that is the machine's doing, so the
    // failover tick is M - 1 plus those ticks, reported here rather than asserted.
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    let missed_before: Vec<u64> = monitor.miss_ticks.iter().copied().take_while(|&t| t < failover.tick).collect();
    assert_eq!(missed_before, (0..failover.tick).collect::<Vec<_>>(), "every tick before the failover missed: {failover:?}");
    eprintln!("failed over at tick {} on the {m}-th counted miss ({} not counted)", failover.tick, failover.tick + 1 - m);
    common::assert_safe_commands_follow_unanswered_runs(&dir.join(&report.run_id), m);
    assert_eq!(plant.ticks, 2000, "every tick flown");
    assert_hosts_named(&report);
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn after_a_partition_heals_kestrel_swap_brings_the_remote_controller_back() {
    use kestrel::flight::EventKind;
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-swap-back");
    // As in the partition test: lockstep, a local standby, the link cut. Then the link is
    // mended, the flight asked to swap back (`kestrel swap --remote`) and the other host joins
    // again; its controller shadows the standby and takes over.
    let mut flags = flags("lockstep", 8, 40.0);
    flags.extend(["--standby", "pd"].map(String::from));
    let first = join(&hosts, &[]);
    let mut fly = start_remote_as(&hosts, "controller", &flags, &[], &dir, Stdio::piped());
    // The flight's notes, passed on; the failover's is told to the test.
    let (failed_over, failover_seen) = std::sync::mpsc::channel();
    let notes = std::io::BufReader::new(fly.child.stderr.take().expect("piped"));
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in notes.lines().map_while(Result::ok) {
            eprintln!("{line}");
            if line.contains("failed over to the standby") {
                let _ = failed_over.send(());
            }
        }
    });
    fly.wait_for_plant();
    std::thread::sleep(std::time::Duration::from_millis(1000));
    hosts.partition().expect("the link is cut");
    failover_seen.recv_timeout(std::time::Duration::from_secs(20)).expect("the partition fails over to the standby");
    hosts.heal().expect("the link is mended");
    let second = join(&hosts, &[]);
    // Until the flight's supervisor has seen the first stand-in end, the request is refused,
    // and asked again.
    let asked = std::time::Instant::now();
    let swapped = loop {
        let swap = common::kestrel(&["swap", "--run", &fly.run_id, "--remote", "--timeout", "60"]);
        let said = format!("{}{}", String::from_utf8_lossy(&swap.stdout), String::from_utf8_lossy(&swap.stderr));
        if swap.status.success() || !said.contains("still runs") || asked.elapsed().as_secs() > 20 {
            break (swap.status, said);
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let (first_status, _, first_err) = finish_join(first);
    assert_eq!(first_status.code(), Some(4), "the first kestrel join ends as lost: {first_err}");
    let (status, report) = fly.finish();
    let (second_status, second_out, second_err) = finish_join(second);
    assert!(swapped.0.success(), "kestrel swap --remote: {}; the second join said {second_out} {second_err}", swapped.1);
    assert!(swapped.1.contains("swapped: generation 3"), "{}", swapped.1);
    assert!(status.success(), "the flight completed on the remote controller: {:?}", report.outcome);
    assert!(second_status.success(), "the second kestrel join ended cleanly: {second_out} {second_err}");
    assert!(second_out.contains(&format!("joined run {}", report.run_id)), "{second_out}");
    let kinds: Vec<(EventKind, u64)> =
        report.events.iter().filter(|e| matches!(e.kind, EventKind::Failover | EventKind::Swap)).map(|e| (e.kind, e.generation)).collect();
    assert_eq!(kinds, [(EventKind::Failover, 2), (EventKind::Swap, 3)], "{:?}", report.events);
    assert_eq!(report.active_generation, 3, "the remote controller flew the end");
    let third = report.controllers.iter().find(|c| c.generation == 3).expect("generation 3's record");
    assert_eq!(third.remote_host.as_deref(), Some(hosts::B_NAME), "generation 3 ran on the other host: {third:?}");
    let plant = report.plant.as_ref().expect("the plant reported");
    assert_eq!(plant.ticks, 40_000, "every tick flown");
    assert_eq!(plant.safe_command_ticks, 0, "no tick of the safe command");
    assert_eq!(report.monitor.as_ref().map(|m| m.command_digest.clone()), Some(plant.command_digest.clone()));
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_remote_standby_takes_over_as_a_local_one() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-standby");
    // The active controller on the plant's host, its standby (pd) on the other; the active one
    // killed at tick 1500. The flight must be the same, bit for bit, as with both on one host.
    let flags = flags("lockstep", 9, 2.0);
    let extra = ["--standby", "pd", "--fault", "1500:kill:controller"];
    let joined = join_as(&hosts, &Hosts::a_endpoint(PORT), "standby", &[]);
    let flown = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        start_remote_as(&hosts, "standby", &flags, &extra, &dir, Stdio::inherit()).finish()
    }));
    let (join_status, join_out, join_err) = finish_join(joined);
    let (status, remote) = flown.unwrap_or_else(|_| panic!("the flight failed; kestrel join said {join_out} {join_err}"));
    assert!(status.success(), "{:?}; join said {join_out} {join_err}", remote.outcome);
    assert!(join_status.success(), "the remote standby ended cleanly: {join_out} {join_err}");
    assert!(join_out.contains(&format!("joined run {} as its standby", remote.run_id)), "{join_out}");
    let failover = remote.events.iter().find(|e| e.kind == kestrel::flight::EventKind::Failover).map(|e| (e.tick, e.generation));
    assert_eq!(failover, Some((1500, 2)), "the remote standby took over at the tick the active one died: {:?}", remote.events);
    let standby = remote.controllers.iter().find(|c| c.generation == 2).expect("the standby's record");
    assert!(standby.program.contains("link serve"), "the standby's stand-in ran here: {standby:?}");
    assert_eq!(standby.remote_host.as_deref(), Some(hosts::B_NAME), "the report names the standby's host: {standby:?}");
    let mut local_flags: Vec<&str> = flags.iter().map(String::as_str).collect();
    local_flags.extend(extra);
    let local = common::fly(&local_flags, &dir);
    assert_eq!(digests(&remote), digests(&local), "a remote standby flies as a local one");
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_remote_observer_flies_lockstep_bit_exact_with_kestrel_sim() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-observer");
    // The observer on the other host: sensors cross the link to it, its estimates come back to
    // the controller on the plant's host.
    let (seed, duration) = (10, 1.0);
    let joined = join_as(&hosts, &Hosts::a_endpoint(PORT), "observer", &[]);
    let flown = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        start_remote_as(&hosts, "observer", &flags("lockstep", seed, duration), &[], &dir, Stdio::inherit()).finish()
    }));
    let (join_status, join_out, join_err) = finish_join(joined);
    let (status, report) = flown.unwrap_or_else(|_| panic!("the flight failed; kestrel join said {join_out} {join_err}"));
    assert!(status.success(), "{:?}; join said {join_out} {join_err}", report.outcome);
    assert!(join_status.success(), "the remote observer ended cleanly: {join_out} {join_err}");
    let plant = report.plant.as_ref().expect("the plant reported");
    let expected = run_inprocess(&common::s1_config(20.0, duration, seed), LawKind::Dsmndobc, |_| {}).expect("runs").truth_digest.hex();
    assert_eq!(plant.truth_digest, expected, "a remote observer = kestrel sim, bit for bit");
    assert_eq!(report.placement.get("observer").map(|g| g.host.as_str()), Some(hosts::B_NAME), "the report names the observer's host");
    assert_eq!(report.placement.get("controller").map(|g| g.host.as_str()), Some(hosts::A_NAME));
    let observer = report.observer.as_ref().expect("the remote observer's report came over the link");
    assert_eq!(observer.counts.gaps, 0, "it saw every tick: {:?}", observer.counts);
    assert_eq!(hosts.b_shm_left().trim(), "", "the other host's /dev/shm is empty after the flight");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A private directory of this test's with a path of more than 100 bytes.
fn long_private_dir(name: &str) -> std::path::PathBuf {
    let dir = temp_dir(&format!("{name}-{}", "x".repeat(100)));
    std::fs::create_dir_all(&dir).expect("a long directory");
    std::fs::set_permissions(&dir, std::os::unix::fs::PermissionsExt::from_mode(0o700)).expect("chmod 700");
    assert!(dir.as_os_str().len() > 100, "{}", dir.display());
    dir
}

/// The README's two-host example as a user tries it on one machine: two network namespaces
/// that share one file system, `HOME` and `/dev/shm` included, and `TMPDIR` and
/// `XDG_RUNTIME_DIR` of more than 100 bytes on both hosts. Such paths are too long for
/// iceoryx2's socket paths, so both hosts use the same base directory under `HOME`: the joining
/// host's part of the run is a namespace of its own there (`<run>-j<generation>`), not the
/// flight's, and the flight flies bit-exact with `kestrel sim`.
#[test]
fn two_hosts_sharing_a_file_system_with_long_paths_fly_as_two() {
    let hosts = Hosts::new("this test").expect("two hosts (CI runs the tests as root)");
    let dir = temp_dir("remote-long-paths");
    let (a_dir, b_dir) = (long_private_dir("remote-long-a"), long_private_dir("remote-long-b"));
    let home = std::env::var_os("HOME").expect("HOME");
    let mut join = std::process::Command::new("ip");
    join.args(["netns", "exec", &hosts.b, KESTREL, "join", "--connect", &Hosts::a_endpoint(PORT), "--role", "controller"])
        .env("HOME", &home)
        .env("TMPDIR", &b_dir)
        .env("XDG_RUNTIME_DIR", &b_dir);
    std::os::unix::process::CommandExt::process_group(&mut join, 0);
    let joined = hosts.spawn(&mut join, Stdio::piped(), Stdio::piped()).expect("kestrel join starts");
    let (seed, duration) = (5, 2.0);
    let mut fly = hosts.on_a(KESTREL);
    fly.env("HOME", &home).env("TMPDIR", &a_dir).env("XDG_RUNTIME_DIR", &a_dir);
    let endpoint = Hosts::a_endpoint(PORT);
    let mut args: Vec<String> = flags("lockstep", seed, duration);
    args.extend(["--listen", &endpoint, "--remote", "controller", "--join-timeout", "60"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let flight = start_command(fly, &args, &dir, Stdio::inherit());
    hosts.track(flight.child.id());
    let (status, report) = flight.finish();
    let (join_status, join_out, join_err) = finish_join(joined);
    assert!(status.success() && join_status.success(), "{:?}; join said {join_out} {join_err}", report.outcome);
    let plant = report.plant.as_ref().expect("the plant reported");
    let expected = run_inprocess(&common::s1_config(20.0, duration, seed), LawKind::Dsmndobc, |_| {}).expect("runs").truth_digest.hex();
    assert_eq!(plant.truth_digest, expected, "lockstep across hosts = kestrel sim, bit for bit");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&a_dir);
    let _ = std::fs::remove_dir_all(&b_dir);
}
