//! Faults (docs/architecture.md, "Faults"): injected with `kestrel fly --fault`, or sent from
//! outside. In lockstep every outcome is exact — the tick of a failover, the digest of the
//! flight — and a process that is only slow or stopped changes nothing; in realtime the tests
//! assert what is deterministic there (what happened, that nothing was lost or left behind),
//! never a timing.

mod common;

use std::process::Stdio;
use std::time::Duration;

use kestrel::flight::{EventKind, FlightReport, Outcome};

/// The plant's digests of a flight: what it published and what it applied.
fn digests(report: &FlightReport) -> (String, String) {
    let plant = report.plant.as_ref().unwrap_or_else(|| panic!("the plant reported: {report:?}"));
    (plant.truth_digest.clone(), plant.command_digest.clone())
}

fn lockstep(extra: &[&str], dir: &std::path::Path) -> FlightReport {
    let mut args = vec!["--mode", "lockstep", "--duration", "3", "--seed", "7"];
    args.extend_from_slice(extra);
    common::fly(&args, dir)
}

fn failover_tick(report: &FlightReport) -> Option<u64> {
    report.plant.as_ref().and_then(|p| p.failover).map(|f| f.tick)
}

#[test]
fn lockstep_failover_happens_at_the_tick_the_rules_fix_and_repeats_bit_for_bit() {
    let dir = common::temp_dir("faults-lockstep-failover");
    // Killed at tick 1500 before its command: the standby's command of 1500 is applied.
    let killed = lockstep(&["--standby", "pd", "--fault", "1500:kill:controller"], &dir);
    assert_eq!(failover_tick(&killed), Some(1500), "{killed:?}");
    assert_eq!(killed.outcome, Outcome::Completed, "a failover completes the flight");
    assert_eq!(killed.deaths.len(), 1);
    assert_eq!((killed.deaths[0].generation, killed.deaths[0].handled), (Some(1), true));
    let again = lockstep(&["--standby", "pd", "--fault", "1500:kill:controller"], &dir);
    assert_eq!(digests(&again), digests(&killed), "the same fault at the same tick, the same flight");
    // Stopped at the same tick: lost the same way, the same flight; it is retired, not a death.
    let stopped = lockstep(&["--standby", "pd", "--fault", "1.5s:stop:controller:300ms"], &dir);
    assert_eq!(failover_tick(&stopped), Some(1500));
    assert_eq!(digests(&stopped), digests(&killed), "a stop fails over exactly as a death");
    let kinds: Vec<EventKind> = stopped.events.iter().map(|e| e.kind).collect();
    assert!(kinds.contains(&EventKind::Stopped) && kinds.contains(&EventKind::Failover), "{kinds:?}");
    // Hung (busy inside its tick for far longer than any step takes): the tick stands still past
    // the stall bound, the process is named from its progress board, killed, and failed over at
    // the same tick again.
    let hung = lockstep(&["--standby", "pd", "--fault", "1500:stall:controller:60s"], &dir);
    assert_eq!(failover_tick(&hung), Some(1500), "{hung:?}");
    assert_eq!(digests(&hung), digests(&killed), "a hang fails over exactly as a death");
    assert!(hung.events.iter().any(|e| e.kind == EventKind::Hung), "{:?}", hung.events);
    // Non-finite commands from tick 1500: refused, M misses held, the standby takes over.
    let nan = lockstep(&["--standby", "pd", "--fault", "1500:nan:controller"], &dir);
    let plant = nan.plant.as_ref().expect("plant");
    let misses = graph::Config::default().failover.misses;
    assert_eq!(failover_tick(&nan), Some(1500 + misses - 1), "failed over on the M-th refused command");
    assert_eq!(plant.refused.non_finite, misses);
    assert_eq!(digests(&lockstep(&["--standby", "pd", "--fault", "1500:nan:controller"], &dir)), digests(&nan));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lockstep_a_slow_or_stopped_process_changes_nothing() {
    let dir = common::temp_dir("faults-lockstep-pause");
    let solo = digests(&lockstep(&[], &dir));
    for fault in
        ["1s:stop:controller:300ms", "1s:stop:observer:300ms", "1s:stop:plant:200ms", "1s:stall:observer:50ms", "1s:stall:plant:50ms"]
    {
        let report = lockstep(&["--fault", fault], &dir);
        assert_eq!(report.outcome, Outcome::Completed, "{fault}: {report:?}");
        assert!(report.deaths.is_empty(), "{fault}: {:?}", report.deaths);
        assert_eq!(digests(&report), solo, "{fault}: lockstep waits, and flies the same flight");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lockstep_without_a_standby_a_dead_controller_is_held_then_replaced_at_the_next_tick() {
    let dir = common::temp_dir("faults-lockstep-restart");
    let report = lockstep(&["--restart", "--fault", "1200:kill:controller"], &dir);
    let plant = report.plant.as_ref().expect("plant");
    // Its tick is held; the replacement, which the clock waits for, takes over at the next one.
    assert_eq!(failover_tick(&report), Some(1201), "{report:?}");
    assert_eq!((plant.held_ticks, plant.safe_command_ticks), (1, 0));
    assert_eq!(report.outcome, Outcome::Completed);
    assert_eq!(digests(&lockstep(&["--restart", "--fault", "1200:kill:controller"], &dir)), digests(&report));
    // Without --restart nothing replaces it: M held ticks, then the safe command to the end,
    // and the flight says it lost its controller.
    let lost = lockstep(&["--fault", "1200:kill:controller"], &dir);
    let plant = lost.plant.as_ref().expect("plant");
    let misses = graph::Config::default().failover.misses;
    assert_eq!(plant.safe_command_from, Some(1200 + misses));
    assert!(plant.ended_on_safe_command, "{plant:?}");
    // Diverged or not as it comes down, the flight lost its controller.
    assert_eq!(lost.outcome, Outcome::LostProcess);
    // Non-finite commands for 50 ticks, no standby: refused, held M ticks, then safe, then
    // the controller's own commands again.
    let nan = lockstep(&["--fault", "1000:nan:controller:50ms"], &dir);
    let plant = nan.plant.as_ref().expect("plant");
    assert_eq!((plant.refused.non_finite, plant.safe_command_from), (50, Some(1000 + misses)));
    assert!(!plant.ended_on_safe_command);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Busy-loop processes on every core while the test holds them.
struct CpuHogs(Vec<std::process::Child>);

impl CpuHogs {
    fn start() -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let hogs = (0..cores)
            .map(|_| std::process::Command::new("sh").args(["-c", "while :; do :; done"]).stdout(Stdio::null()).spawn().expect("sh runs"))
            .collect();
        CpuHogs(hogs)
    }
}

impl Drop for CpuHogs {
    fn drop(&mut self) {
        for hog in &mut self.0 {
            let _ = hog.kill();
            let _ = hog.wait();
        }
    }
}

#[test]
fn lockstep_beside_cpu_hogs_flies_the_solo_flight() {
    let dir = common::temp_dir("faults-lockstep-hogs");
    let solo = lockstep(&["--standby", "pd", "--fault", "1500:kill:controller"], &dir);
    let hogs = CpuHogs::start();
    let loaded = lockstep(&["--standby", "pd", "--fault", "1500:kill:controller"], &dir);
    drop(hogs);
    assert_eq!(loaded.outcome, Outcome::Completed, "a busy machine is slow, not failing: {loaded:?}");
    assert!(!loaded.events.iter().any(|e| e.kind == EventKind::Hung), "nobody is hung: {:?}", loaded.events);
    assert_eq!(digests(&loaded), digests(&solo));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lockstep_runs_under_the_normal_scheduler_by_default() {
    let dir = common::temp_dir("faults-lockstep-normal");
    let report = common::fly(&["--mode", "lockstep", "--duration", "0.2"], &dir);
    for (role, granted) in &report.placement {
        assert_eq!(granted.policy, "SCHED_OTHER", "{role} in lockstep: {granted:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn realtime(extra: &[&str], dir: &std::path::Path) -> FlightReport {
    let mut args = vec!["--duration", "3", "--priority", "none"];
    args.extend_from_slice(extra);
    common::fly(&args, dir)
}

/// A plant stopped for half a second flies the ticks it missed back to back when it resumes,
/// each woken after its budget, so no controller can answer them: it holds M of them, then flies
/// the safe command until a command comes again, never the held one for the rest
/// (docs/architecture.md §7). The record replays bit for bit all the same.
#[test]
fn a_plant_that_resumes_after_a_stop_holds_m_missed_ticks_then_flies_the_safe_command() {
    let dir = common::temp_dir("faults-plant-resumes");
    let report = realtime(&["--fault", "1s:stop:plant:500ms"], &dir);
    let plant = report.plant.as_ref().expect("the plant reported");
    let m = graph::Config::default().failover.misses;
    assert!(plant.safe_command_ticks > 0, "the catch-up flew on the safe command: {plant:?}");
    let run = dir.join(&report.run_id);
    let log = graph::flight_log::read(&run.join("flight.mcap")).expect("the record reads");
    let pattern = graph::replay::Pattern::of(&log, Some(plant.ticks)).expect("its timing");
    // What flew at each tick, decided from the ledger by the rule the plant flies.
    let mut held = graph::held_command::HeldCommand::new(&graph::Config::default());
    let mut held_in_a_row = 0;
    let mut ticks = graph::replay::RecordTicks::new(&log);
    for tick in 0..pattern.ticks {
        use graph::replay::TickSource;
        let ledgered = pattern.applied(ticks.logged(tick).expect("a tick")).expect("what was applied");
        let how = match ledgered {
            graph::replay::Ledgered::Served(generation) => {
                held.served(Default::default());
                graph::replay::Applied::Served(generation)
            }
            graph::replay::Ledgered::Missed { safe_begins } => held.missed(safe_begins, [0.0; 4]).how,
        };
        held_in_a_row = if how == graph::replay::Applied::Held { held_in_a_row + 1 } else { 0 };
        assert!(held_in_a_row <= m, "tick {tick}: {held_in_a_row} ticks in a row on a held command");
    }
    println!(
        "outcome {:?}: {} missed, {} held, {} on the safe command",
        report.outcome, plant.misses, plant.held_ticks, plant.safe_command_ticks
    );
    // Its verdict names both at the top of report.txt and of report.html, never a plain
    // "completed": a flight that leaned on the safe command does not read as clean.
    let (verdict, clean) = report.verdict();
    assert!(!clean, "{verdict}");
    let safe_episodes = report.events.iter().filter(|e| e.kind == EventKind::SafeCommand).count();
    assert!(safe_episodes > 0, "the safe command is an event: {:?}", report.events);
    for part in
        [format!("{safe_episodes} episode"), format!("({} tick", plant.safe_command_ticks), format!("{} held tick", plant.held_ticks)]
    {
        assert!(verdict.contains(&part), "{part:?} in the verdict {verdict:?}");
    }
    let text = std::fs::read_to_string(run.join("report.txt")).expect("report.txt");
    assert!(text.contains(&format!("outcome: {verdict}\n")), "report.txt's head says it:\n{text}");
    let page = dir.join("page");
    let output = common::kestrel(&["report", run.to_str().expect("utf-8"), "--out", page.to_str().expect("utf-8")]);
    assert!(output.status.success(), "kestrel report: {}", String::from_utf8_lossy(&output.stderr));
    let html = std::fs::read_to_string(page.join("report.html")).expect("report.html");
    assert!(html.contains("class=\"outcome warn\""), "report.html's outcome is not green");
    // A window for each safe-command episode, which shows what was applied then.
    for event in report.events.iter().filter(|e| e.kind == EventKind::SafeCommand) {
        let ack = runtime::protocol::AckKind::SafeCommand as u64;
        let plot = page.join("plots").join(format!("event-{}-{ack}.png", event.tick));
        assert!(plot.is_file(), "{} is drawn", plot.display());
    }
    let replay = common::kestrel(&["replay", run.to_str().expect("utf-8")]);
    assert!(
        replay.status.success(),
        "the record replays: {}{}",
        String::from_utf8_lossy(&replay.stdout),
        String::from_utf8_lossy(&replay.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_a_stopped_observer_or_controller_is_waited_out_and_nobody_dies() {
    let dir = common::temp_dir("faults-realtime-stop");
    for fault in ["1s:stop:observer:50ms", "1s:stop:controller:100ms"] {
        let report = realtime(&["--fault", fault], &dir);
        assert!(report.deaths.is_empty(), "{fault}: a stop kills nobody: {:?}", report.deaths);
        let kinds: Vec<EventKind> = report.events.iter().map(|e| e.kind).collect();
        assert!(kinds.contains(&EventKind::Stopped) && kinds.contains(&EventKind::Continued), "{fault}: {kinds:?}");
        let plant = report.plant.as_ref().expect("plant");
        assert!(plant.misses > 0, "{fault}: the stop cost deadlines");
        // Once continued, the flight carried on: a flight that ends on the safe command ends on
        // an episode that began after the continue (under the normal scheduler on a loaded
        // host, the last ticks can go unanswered too), never on the stop's.
        if plant.ended_on_safe_command {
            let tick_of = |kind: EventKind| report.events.iter().rev().find(|e| e.kind == kind).map(|e| e.tick);
            let (continued, last_episode) = (tick_of(EventKind::Continued), tick_of(EventKind::SafeCommand));
            assert!(
                last_episode > continued,
                "{fault}: the flight carried on once it was continued (at {continued:?}), but its last safe command began at {last_episode:?}: {:?}",
                report.events
            );
        }
    }
    // With a standby, the stopped active controller is failed over from and, continued,
    // retired: it ends cleanly and the standby stays active.
    let report = realtime(&["--standby", "pd", "--fault", "1s:stop:controller:500ms"], &dir);
    assert_eq!(report.active_generation, 2, "{report:?}");
    assert!(report.deaths.is_empty(), "{:?}", report.deaths);
    let first = report.controllers.iter().find(|c| c.generation == 1).expect("generation 1");
    assert!(first.report.is_some(), "the retired controller ended with its report: {first:?}");
    assert_eq!(report.outcome, Outcome::Completed);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A live controller that misses the last ticks (it stalls at the very end) leaves the plant on
/// the safe command, but nothing was lost: the flight completes, its verdict naming the episode.
/// Only a flight whose active controller died and was not replaced ends "lost a process".
#[test]
fn a_flight_that_ends_on_the_safe_command_with_its_controller_alive_completes() {
    let dir = common::temp_dir("faults-safe-at-the-end");
    let report = realtime(&["--fault", "2.99s:stall:controller:50ms"], &dir);
    let plant = report.plant.as_ref().expect("plant");
    assert!(plant.ended_on_safe_command && report.deaths.is_empty(), "{report:?}");
    assert_eq!(report.outcome, Outcome::Completed, "{report:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_signals_from_outside_never_kill_a_role() {
    let dir = common::temp_dir("faults-outside-signals");
    let mut flight = common::start(&["--duration", "4", "--priority", "none"], &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(500));
    for (role, stopped) in [("observer", 50), ("controller", 200), ("monitor", 300), ("plant", 30)] {
        let pid = common::role_pid(&flight.run_id, role, None).unwrap_or_else(|| panic!("{role} runs"));
        // SAFETY: signals to a child of the flight.
        unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(stopped));
        unsafe { libc::kill(pid as i32, libc::SIGCONT) };
        // An interrupted wait (EINTR) must resume too.
        unsafe { libc::kill(pid as i32, libc::SIGWINCH) };
        std::thread::sleep(Duration::from_millis(200));
    }
    let (status, report) = flight.finish();
    assert!(report.deaths.is_empty(), "{:?}", report.deaths);
    assert_eq!(report.ticks(), 4000, "flown to its end");
    let stops = report.events.iter().filter(|e| e.kind == EventKind::Stopped && e.event.contains("from outside")).count();
    assert_eq!(stops, 4, "{:?}", report.events);
    // Under the normal scheduler beside the suite's other flights, a stall of the machine in the
    // last ticks can leave the plant on the safe command at the end; with its controller alive
    // that loses nothing, and the flight completes.
    assert!(matches!(report.outcome, Outcome::Completed | Outcome::Diverged), "{report:?}");
    assert_eq!(status.code(), Some(report.outcome.exit_status().code().into()));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kestrel fault` / `kestrel stop` on `run_id`.
fn operate(verb: &str, run_id: &str, args: &[&str]) -> std::process::Output {
    std::process::Command::new(common::KESTREL).args([verb, "--run", run_id]).args(args).output().expect("kestrel runs")
}

#[test]
fn a_fault_and_a_stop_asked_of_a_running_flight_are_done_at_once_and_reported() {
    let dir = common::temp_dir("faults-requested");
    let mut flight = common::start(&["--duration", "20", "--standby", "pd", "--priority", "none"], &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(500));
    let run_id = flight.run_id.clone();
    // Refused before anything is sent: one line naming what is wrong and what is allowed.
    for (bad, named) in [("stall:observer:5ms", "stall"), ("kill:supervisor", "supervisor"), ("stop:observer", "needs a duration")] {
        let output = operate("fault", &run_id, &[bad]);
        let message = String::from_utf8_lossy(&output.stderr).trim().to_string();
        assert_eq!(output.status.code(), Some(2), "{bad}: {output:?}");
        assert!(message.lines().count() == 1 && message.contains(named) && message.contains("kill or stop"), "{bad}: {message}");
    }
    let killed = operate("fault", &run_id, &["kill:controller"]);
    let said = String::from_utf8_lossy(&killed.stdout).to_string();
    assert!(killed.status.success(), "{said} {}", String::from_utf8_lossy(&killed.stderr));
    let fault_tick: u64 = said.split("at tick ").nth(1).and_then(|t| t.split(' ').next()?.parse().ok()).expect("the tick in the answer");
    // The standby took over; the stop ends the flight there, long before its 20 s.
    std::thread::sleep(Duration::from_millis(300));
    let stopped = operate("stop", &run_id, &[]);
    let said = String::from_utf8_lossy(&stopped.stdout).to_string();
    assert!(stopped.status.success() && said.starts_with("stopping: "), "{said} {}", String::from_utf8_lossy(&stopped.stderr));
    let (status, report) = flight.finish();
    assert_eq!(report.outcome, Outcome::Interrupted, "{report:?}");
    assert_eq!(status.code(), Some(130));
    assert!(report.ticks() < 15_000, "stopped early: {}", report.ticks());
    let requested = report.events.iter().find(|e| e.kind == EventKind::FaultRequested).expect("the fault is an event");
    assert_eq!((requested.tick, requested.generation), (fault_tick, 1), "{requested:?}");
    assert!(report.events.iter().any(|e| e.kind == EventKind::Failover && e.tick >= fault_tick), "{:?}", report.events);
    assert!(report.events.iter().any(|e| e.kind == EventKind::StopRequested), "{:?}", report.events);
    let death = report.deaths.iter().find(|d| d.generation == Some(1)).expect("the killed controller's death");
    assert!(death.handled && death.status.contains("killed on request"), "{death:?}");
    assert!(kestrel::flight::text::render(&report).contains("(a stop was requested)"));
    // A flight that is over is not asked.
    let gone = operate("stop", &run_id, &[]);
    assert_eq!(gone.status.code(), Some(2), "{gone:?}");
    assert!(String::from_utf8_lossy(&gone.stderr).contains("no flight with this run id is running"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_the_monitor_lost_or_stalled_never_stops_the_flight() {
    let dir = common::temp_dir("faults-monitor");
    let killed = realtime(&["--fault", "1.5s:kill:monitor"], &dir);
    assert_eq!(killed.ticks(), 3000, "the flight flew on");
    assert_eq!(killed.outcome, Outcome::RecordsIncomplete, "{killed:?}");
    let segments: Vec<&str> = killed.monitor_segments.iter().map(|s| s.flight_log.as_str()).collect();
    assert_eq!(segments, ["flight.mcap", "flight-2.mcap"]);
    assert!(killed.monitor_segments[1].report.is_some(), "the new monitor reported: {:?}", killed.monitor_segments);
    assert!(killed.monitor_segments[1].started_at_tick >= 1500);
    assert!(killed.events.iter().any(|e| e.kind == EventKind::MonitorRestarted));
    let run = dir.join(&killed.run_id);
    // Both segments read: the first up to its last complete chunk, the second whole.
    let first = graph::flight_log::read(&run.join("flight.mcap")).expect("the first segment reads");
    assert!(first.partial.is_some(), "the killed monitor's log is partial");
    let second = graph::flight_log::read(&run.join("flight-2.mcap")).expect("the second segment reads");
    assert!(second.partial.is_none());
    assert!(second.events.iter().all(|e| e.tick >= killed.monitor_segments[1].report.as_ref().unwrap().first_tick));
    // Stalled 1.3 s: it falls behind, drops what it cannot take, and finishes.
    let stalled = realtime(&["--fault", "1s:stall:monitor:1300ms"], &dir);
    assert_eq!(stalled.ticks(), 3000);
    let monitor = stalled.monitor.as_ref().expect("the monitor reported");
    assert_eq!(monitor.ticks, 3000, "it finished every tick, those it missed as dropped");
    assert!(stalled.deaths.is_empty());
    // 1.3 s is more than its buffers hold: it says what it lost, the records are incomplete
    // (exit 5), and the replay ends at the hole as at a log's end.
    assert!(monitor.dropped.truth > 0 && monitor.dropped.sensors > 0, "{:?}", monitor.dropped);
    assert_eq!(stalled.outcome, Outcome::RecordsIncomplete, "{:?}", stalled.outcome);
    let replay = common::kestrel(&["replay", dir.join(&stalled.run_id).to_str().expect("utf-8")]);
    let said = String::from_utf8_lossy(&replay.stdout);
    assert_eq!(replay.status.code(), Some(0), "{said} {}", String::from_utf8_lossy(&replay.stderr));
    assert!(said.contains("bit-exact: the") && said.contains("ticks the log holds"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_losing_the_plant_or_the_observer_ends_the_flight_as_lost_and_keeps_the_record() {
    let dir = common::temp_dir("faults-lost");
    for role in ["plant", "observer"] {
        let report = realtime(&["--fault", &format!("1500:kill:{role}")], &dir);
        assert_eq!(report.outcome, Outcome::LostProcess, "{role}: {report:?}");
        assert!(report.deaths.iter().any(|d| d.role == role && !d.handled), "{role}: {:?}", report.deaths);
        let log = graph::flight_log::read(&dir.join(&report.run_id).join("flight.mcap")).expect("the record reads");
        assert!(!log.ledger.is_empty(), "{role}: the record holds the flight up to the loss");
        if role == "plant" {
            // The monitor is told the flight ended and closes its log with every tick it got:
            // up to the one before the plant died at its wake of tick 1500.
            assert!(log.partial.is_none(), "the monitor finished its log: {:?}", log.partial);
            assert_eq!(log.ledger.iter().map(|r| r.tick).max(), Some(1499), "every tick up to the loss");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn each_injection_is_in_the_report_and_the_flight_log_with_its_tick() {
    let dir = common::temp_dir("faults-logged");
    let report = lockstep(&["--standby", "pd", "--fault", "1s:stall:observer:1ms", "--fault", "2000:kill:controller"], &dir);
    let planned: Vec<(u64, &str)> = report.faults.iter().map(|f| (f.fault.tick, f.fault.action.name())).collect();
    assert_eq!(planned, [(1000, "stall"), (2000, "kill")]);
    let log = graph::flight_log::read(&dir.join(&report.run_id).join("flight.mcap")).expect("log");
    let logged: Vec<(u64, &str)> =
        log.events.iter().filter(|e| e.kind == graph::flight_log::FAULT_EVENT).map(|e| (e.tick, e.name.as_str())).collect();
    assert_eq!(logged, [(1000, "fault: stall the observer"), (2000, "fault: kill the controller")]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_fault_that_cannot_be_read_names_the_flag_and_starts_nothing() {
    let dir = common::unused_dir("faults-bad");
    for (fault, says) in [
        ("3s:kill", "not four fields or three"),
        ("3s:jump:controller", "\"jump\" is not an action"),
        ("3s:kill:pilot", "\"pilot\" is not a role"),
        ("40s:kill:plant", "not a time inside the flight"),
        ("-1s:kill:plant", "not a time inside the flight"),
        ("3s:stop:observer", "stop needs a duration"),
        ("3s:kill:plant:5ms", "kill takes no duration"),
        ("3s:nan:observer", "only a controller"),
        ("3s:stop:supervisor:1s", "the supervisor can only be killed"),
        ("3s:kill:standby", "the flight has no standby"),
        ("3s:stall:plant:10parsecs", "not a duration"),
    ] {
        let output = common::kestrel(&["fly", "--duration", "5", "--fault", fault, "--run-dir", dir.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{fault}: {stderr}");
        assert!(stderr.contains("--fault") && stderr.contains(says), "{fault}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
    }
    assert!(!dir.exists(), "nothing started");
}

/// The row "a full disk (a 2 MB tmpfs run directory)": the flight flies to its end, the
/// flight log reads back up to where the disk filled, and the report that cannot be written is
/// printed instead, with the file named and the exit status of records not written (5). Needs
/// root to mount the tmpfs (the suite runs as root in CI); elsewhere it fails, saying so.
#[test]
fn a_full_disk_loses_no_report_and_names_the_file() {
    let dir = common::temp_dir("faults-full-disk");
    let mounted = std::process::Command::new("mount").args(["-t", "tmpfs", "-o", "size=2m,mode=0700", "tmpfs"]).arg(&dir).status();
    assert!(
        mounted.as_ref().is_ok_and(|s| s.success()),
        "this test needs root to mount a 2 MB tmpfs at {} ({mounted:?}): run the suite as root",
        dir.display()
    );
    let output = std::process::Command::new(common::KESTREL)
        // 30 s: a log of about 4 MB, twice what the disk holds.
        .args(["fly", "--mode", "lockstep", "--duration", "30", "--run-dir"])
        .arg(&dir)
        .output()
        .expect("kestrel fly runs");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    let run = std::fs::read_dir(&dir).expect("the run directory").flatten().next().expect("a run").path();
    let log = graph::flight_log::read(&run.join("flight.mcap"));
    let _ = std::process::Command::new("umount").arg(&dir).status();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(output.status.code(), Some(5), "{stderr}");
    assert!(stderr.contains("report.json") && stderr.contains("No space left on device"), "{stderr}");
    assert!(stderr.contains("ticks flown: 30000"), "the report, printed instead: {stderr}");
    // Readable, and partial: how many whole chunks fit before the disk filled depends on how
    // the records' writers interleaved (the trajectory may take the space first).
    let log = log.expect("the flight log reads back");
    assert!(log.partial.is_some(), "partial, up to where the disk filled");
    println!("the log holds {} ticks: {:?}", log.truth.len(), log.partial);
}
