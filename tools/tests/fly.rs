//! The process graph over iceoryx2: determinism against `inprocess`, the realtime prefix,
//! separate processes, lifecycle (clean exit, Ctrl-C, SIGKILL of the controller, two runs at
//! once) leaving nothing behind, and bad commands refused. Timing is reported by the flights,
//! never asserted: what is asserted is deterministic (digests, tick counts, accounting) or a
//! property of the lifecycle.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{fly as fly_with, s1_config, start, temp_dir, FlyProcess};
use controller::wire::CommandMessage;
use controller::LawKind;
use graph::channels::{COMMAND, SENSORS};
use graph::run_inprocess;
use kestrel::flight::{EventKind, FlightReport};
use runtime::channel::{Delivery, Namespace};
use runtime::ledger::Stage;
use runtime::wire::Header;

mod common;

const DURATION: f64 = 3.0;

fn start_flight(law: LawKind, seed: u64, mode: &str, duration: f64, dir: &Path) -> FlyProcess {
    let flags = common::s1_flags(law, seed, mode, duration);
    let flags: Vec<&str> = flags.iter().map(String::as_str).collect();
    start(&flags, dir, Stdio::piped())
}

fn fly(law: LawKind, seed: u64, mode: &str, dir: &Path) -> FlightReport {
    let flags = common::s1_flags(law, seed, mode, DURATION);
    fly_with(&flags.iter().map(String::as_str).collect::<Vec<_>>(), dir)
}

fn inprocess_digest(law: LawKind, seed: u64) -> String {
    run_inprocess(&s1_config(20.0, DURATION, seed), law, |_| {}).expect("runs").truth_digest.hex()
}

fn csv_rows(report: &FlightReport, dir: &Path) -> Vec<String> {
    common::trajectory_rows(&dir.join(&report.run_id))
}

#[test]
fn lockstep_processes_reproduce_the_inprocess_truth_digest() {
    let dir = temp_dir("determinism");
    for law in LawKind::ALL {
        for seed in [1, 2] {
            let report = fly(law, seed, "lockstep", &dir);
            let plant = report.plant.as_ref().expect("the plant reported");
            let monitor = report.monitor.as_ref().expect("the monitor reported");
            assert_eq!(plant.ticks, (DURATION * 1000.0) as u64, "{law:?} seed {seed}: every tick flown");
            assert_eq!(plant.truth_digest, inprocess_digest(law, seed), "{law:?} seed {seed}: lockstep = inprocess");
            assert_eq!(monitor.truth_digest, plant.truth_digest, "the monitor saw every truth sample");
            assert_eq!(monitor.command_digest, plant.command_digest, "and every applied command");
            assert_eq!(plant.misses, 0, "lockstep never misses");
            assert_eq!(monitor.dropped.total(), 0, "lockstep drops nothing: {:?}", monitor.dropped);
            let observer = report.observer.expect("the observer reported").counts;
            let controller = report.controller_process.expect("the controller reported").counts;
            for (role, counts) in [("plant", plant.sequence), ("observer", observer), ("controller", controller)] {
                assert_eq!((counts.gaps, counts.duplicates, counts.stale), (0, 0, 0), "{role} in lockstep");
            }
        }
    }
    let first = fly(LawKind::Dsmndobc, 1, "lockstep", &dir);
    start_up_is_parallel_and_the_clock_waits_for_all(&first);
    let again = fly(LawKind::Dsmndobc, 1, "lockstep", &dir);
    let (a, b) = (first.plant.as_ref().unwrap(), again.plant.as_ref().unwrap());
    assert_eq!(a.truth_digest, b.truth_digest, "repeated lockstep flights agree");
    assert_eq!(a.command_digest, b.command_digest);
    assert_eq!(csv_rows(&first, &dir), csv_rows(&again, &dir), "and so do their trajectories");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The start-up as report.json records it: plant, monitor, observer and controller all started
/// before any of them said it was ready (at once, none waiting for another), and the clock
/// started once every one of them, the plant included, had. Orders, never timings.
fn start_up_is_parallel_and_the_clock_waits_for_all(report: &FlightReport) {
    let start_up = report.start_up.as_ref().expect("report.json records the start-up");
    let labels: Vec<&str> = start_up.processes.iter().map(|p| p.process.as_str()).collect();
    assert_eq!(labels, ["plant", "monitor", "observer", "controller (generation 1, active)"], "the start-up's processes, the plant first");
    let ready: Vec<f64> = start_up.processes.iter().map(|p| p.ready_ms.expect("ready")).collect();
    let first_ready = ready.iter().copied().fold(f64::INFINITY, f64::min);
    let last_ready = ready.iter().copied().fold(0.0, f64::max);
    for p in &start_up.processes {
        assert!(p.started_ms <= first_ready, "{} started after another was ready: {start_up:?}", p.process);
    }
    let clock = start_up.clock_started_ms.expect("the clock started");
    assert!(clock >= last_ready, "the clock started before every process was ready: {start_up:?}");
    let text = kestrel::flight::text::render(report);
    assert!(text.contains(kestrel::flight::text::START_UP_TITLE), "report.txt shows the start-up:\n{text}");
}

/// A realtime run equals lockstep up to its first miss, tick by tick.
#[test]
fn realtime_truth_equals_lockstep_up_to_the_first_miss() {
    let dir = temp_dir("prefix");
    let lockstep = fly(LawKind::Dsmndobc, 3, "lockstep", &dir);
    let realtime = fly(LawKind::Dsmndobc, 3, "realtime", &dir);
    let plant = realtime.plant.as_ref().expect("the plant reported");
    let ticks = plant.ticks;
    assert_eq!(ticks, (DURATION * 1000.0) as u64);
    let misses = &realtime.monitor.as_ref().expect("the monitor reported").miss_ticks;
    assert_eq!(misses.len() as u64, plant.misses, "the monitor saw every miss");
    let (locked, real) = (csv_rows(&lockstep, &dir), csv_rows(&realtime, &dir));
    assert_eq!(real.len() as u64, ticks, "a trajectory row per tick");
    // Row k holds the truth at t_k and the thrust applied over step k: the row of the first
    // missed tick already differs in its thrust, and every row after it in its truth.
    let equal_rows = misses.first().map_or(ticks, |&k| k) as usize;
    assert_eq!(&real[..equal_rows], &locked[..equal_rows], "realtime = lockstep before the first miss");
    if misses.is_empty() {
        assert_eq!(plant.truth_digest, lockstep.plant.as_ref().unwrap().truth_digest, "a run with no miss is bit-identical");
    }
    println!("realtime run: {} misses, first at {:?}", misses.len(), misses.first());
    // Each report speaks of its own mode: lockstep's remarks (no clock, no wake-up lateness)
    // appear in the lockstep report only.
    let text = |report: &FlightReport| std::fs::read_to_string(dir.join(&report.run_id).join("report.txt")).expect("report.txt");
    let (realtime_text, lockstep_text) = (text(&realtime), text(&lockstep));
    assert!(!realtime_text.to_lowercase().contains("lockstep"), "a realtime report names no lockstep:\n{realtime_text}");
    assert!(lockstep_text.contains("lockstep has no clock"), "{lockstep_text}");
    // A flight reports the length it flew.
    assert!(
        realtime_text.contains(&format!("ticks flown: {ticks} ({:.3} s of at most {DURATION} s)", ticks as f64 * 0.001)),
        "{realtime_text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The roles are separate processes (distinct PIDs) and every tick is accounted for.
#[test]
fn realtime_roles_are_separate_processes_and_account_for_every_tick() {
    let dir = temp_dir("realtime");
    // The supervisor as its own process too (`kestrel fly`), not the library in this test.
    let (status, report) = start_flight(LawKind::Smc, 1, "realtime", DURATION, &dir).finish();
    assert!(status.success(), "{report:?}");
    let plant = report.plant.as_ref().expect("the plant reported");
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    let mut pids = vec![
        plant.pid,
        report.observer.expect("observer").pid,
        report.controller_process.expect("controller").pid,
        monitor.pid,
        report.supervisor_pid,
        std::process::id(),
    ];
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(pids.len(), 6, "five distinct processes besides the test: {pids:?}");
    let ticks = plant.ticks;
    assert_eq!(ticks, (DURATION * 1000.0) as u64);
    let count = |stage: Stage| monitor.ledger.get(stage).count;
    assert_eq!(count(Stage::PlantWakeLateness), ticks, "one wake-up per tick");
    assert_eq!(count(Stage::EndToEnd), ticks - plant.misses, "every applied command has its latency");
    assert_eq!(plant.platform_misses + plant.runtime_misses, plant.misses);
    for role in ["plant", "observer", "controller"] {
        assert!(report.placement.contains_key(role), "{role} reports what it was granted");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_stops_the_clock_and_still_writes_the_report() {
    let dir = temp_dir("sigint");
    let mut flight = start_flight(LawKind::Dsmndobc, 1, "realtime", 20.0, &dir);
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(1500));
    flight.signal(libc::SIGINT);
    let (status, report) = flight.finish();
    assert_eq!(status.code(), Some(130), "an interrupted flight exits 130, its report written: {report:?}");
    assert!(report.interrupted);
    let plant = report.plant.as_ref().expect("the plant reported");
    assert!(plant.stopped_early);
    let ticks = plant.ticks;
    assert!(ticks > 0 && ticks < 20_000, "stopped early, after it started: {ticks}");
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    assert_eq!(monitor.ticks, ticks, "the monitor finished every tick flown");
    assert_eq!(monitor.truth_digest, plant.truth_digest);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The observer's death is a lost process, not one the plant can handle: the flight stops and
/// fails, and the controller, which only the observer's STOP could have ended, is killed by the
/// supervisor rather than left waiting; nothing of the run is left behind.
#[test]
fn sigkill_of_the_observer_fails_the_flight_and_leaves_nothing_behind() {
    let dir = temp_dir("observer-death");
    let mut flight = start_flight(LawKind::Dsmndobc, 1, "realtime", 6.0, &dir);
    flight.kill_after_start("observer", Duration::from_millis(1000));
    let (status, report) = flight.finish();
    assert!(!status.success(), "a lost observer fails the flight: {report:?}");
    assert_eq!(report.deaths.len(), 1, "the observer's, and no other: {:?}", report.deaths);
    assert_eq!((report.deaths[0].role.as_str(), report.deaths[0].handled), ("observer", false));
    assert_eq!(report.unhandled_deaths, 1);
    assert!(report.plant.as_ref().expect("the plant reported").stopped_early, "the supervisor stopped the clock");
    let controller = &report.controllers[0];
    assert!(controller.killed_after_the_plant_ended, "{controller:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// How many doorbell slots of run `run_id` process `pid` holds: each channel's doorbell page
/// holds 64 slot owners, process ids as native-endian `u32`, from byte 16 (docs/protocol.md).
/// None once the run's doorbells are gone (its flight has ended).
fn doorbell_slots_of(run_id: &str, pid: u32) -> Option<usize> {
    let prefix = format!("{}doorbell.", Namespace::prefix(run_id));
    let entries = std::fs::read_dir("/dev/shm").expect("/dev/shm");
    let pages: Vec<Vec<u8>> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter_map(|e| std::fs::read(e.path()).ok())
        .filter(|page| page.len() >= 16 + 64 * 4)
        .collect();
    let holds =
        |page: &Vec<u8>| page[16..16 + 64 * 4].chunks(4).filter(|owner| u32::from_ne_bytes((*owner).try_into().unwrap()) == pid).count();
    (!pages.is_empty()).then(|| pages.iter().map(holds).sum())
}

/// Without a standby, the plant handles its controller's death: it holds the last command,
/// then applies the safe command; the supervisor reports the death with its tick and exit
/// status, and everything is cleaned up. (Failover: tests/failover.rs.)
#[test]
fn sigkill_of_the_controller_is_noticed_and_cleaned_up() {
    let dir = temp_dir("sigkill");
    let mut flight = start_flight(LawKind::Dsmndobc, 1, "realtime", 6.0, &dir);
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(1500));
    let pid = common::role_pid(&flight.run_id, "controller", None).expect("the controller runs");
    assert!(doorbell_slots_of(&flight.run_id, pid).is_some_and(|n| n > 0), "the controller sleeps on the doorbells of its inputs");
    common::sigkill(pid);
    // Its slots are freed once the supervisor has seen the death (docs/protocol.md, the
    // doorbell), while the flight goes on: killed in its sleep, it would otherwise have every
    // writer of its inputs wake it on every tick.
    let killed = Instant::now();
    loop {
        match doorbell_slots_of(&flight.run_id, pid) {
            Some(0) => break,
            Some(_) => {
                assert!(killed.elapsed() < Duration::from_secs(3), "the dead controller still holds doorbell slots 3 s after its death")
            }
            None => panic!("the flight ended before the dead controller's doorbell slots were freed"),
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let (_, report) = flight.finish();
    assert_eq!(report.deaths.len(), 1, "{:?}", report.deaths);
    let death = &report.deaths[0];
    assert_eq!(death.role, "controller");
    assert!(death.status.contains("SIGKILL"), "exit status reported: {death:?}");
    assert!(death.tick > 0, "noticed mid-flight: {}", death.tick);
    // When the supervisor saw the death depends on the host; the flight log says when the
    // controller stopped commanding. Entering the safe command is acknowledged each time (a
    // host stall before the kill may have caused an earlier one): one of them follows its last
    // command, and the flight ends on it.
    let log = graph::replay::read_each_tick(&dir.join(&report.run_id).join("flight.mcap")).expect("the flight log reads back and re-runs");
    let last = log.command.iter().filter(|c| c.header.generation == 1).map(|c| c.header.tick).max().expect("it commanded");
    assert!(
        report.events.iter().any(|e| e.kind == EventKind::SafeCommand && e.tick > last),
        "the safe command after the last command at {last}: {:?}",
        report.events
    );
    assert!(report.plant.as_ref().expect("the plant reported").ended_on_safe_command);
    assert_eq!(report.outcome, kestrel::flight::Outcome::LostProcess, "a vehicle left on the safe command is a lost flight");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_flights_at_once_do_not_interfere() {
    let dir = temp_dir("parallel");
    let a = start_flight(LawKind::Pd, 1, "lockstep", DURATION, &dir);
    let b = start_flight(LawKind::Pd, 2, "lockstep", DURATION, &dir);
    assert_ne!(a.run_id, b.run_id);
    let (status_a, report_a) = a.finish();
    let (status_b, report_b) = b.finish();
    assert!(status_a.success() && status_b.success());
    assert_eq!(report_a.plant.expect("plant a").truth_digest, inprocess_digest(LawKind::Pd, 1));
    assert_eq!(report_b.plant.expect("plant b").truth_digest, inprocess_digest(LawKind::Pd, 2));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Non-finite thrusts, a wrong tick and an inactive generation injected on the command channel
/// are refused, counted, never applied, and the flight goes on.
#[test]
fn malformed_commands_are_refused_and_counted() {
    let dir = temp_dir("refusals");
    let mut flight = start_flight(LawKind::Dsmndobc, 1, "realtime", DURATION, &dir);
    flight.wait_for_plant();
    let node = Namespace::new(&flight.run_id).expect("namespace").node("intruder").expect("node");
    let commands = node.sender(&COMMAND, Delivery::Lossy).expect("publisher");
    let sensors = node.polling_receiver(&SENSORS).expect("subscriber");
    let mut tick = None;
    let deadline = Instant::now() + Duration::from_secs(20);
    while tick.is_none_or(|t| t < 500) && Instant::now() < deadline {
        while let Some((header, _)) = sensors.try_receive().expect("receive") {
            tick = Some(header.tick);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let now = tick.expect("the flight is running");
    let good = CommandMessage { thrusts: [6.6; 4], ..CommandMessage::default() };
    let nan = CommandMessage { thrusts: [f64::NAN, 6.6, 6.6, 6.6], ..CommandMessage::default() };
    commands.send(Header { tick: now + 1, generation: 1, ..Header::default() }, nan).expect("send");
    commands.send(Header { tick: now + 100_000, generation: 1, ..Header::default() }, good).expect("send");
    commands.send(Header { tick: now + 2, generation: 7, ..Header::default() }, good).expect("send");
    drop((commands, sensors, node));
    let (status, report) = flight.finish();
    assert!(status.success(), "{report:?}");
    let plant = report.plant.as_ref().expect("the plant reported");
    let refused = plant.refused;
    assert_eq!(refused.inactive_generation, 1, "{refused:?}");
    // The NaN command names a tick the plant is about to reach: it is refused as non-finite if
    // it is read at that tick, or as a wrong tick if read earlier. Either way never applied.
    assert!(refused.non_finite + refused.wrong_tick >= 2, "{refused:?}");
    assert_eq!(plant.ticks, (DURATION * 1000.0) as u64, "the flight went on");
    assert!(plant.divergence.is_none(), "nothing non-finite reached the plant");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A flight whose reader has gone (`kestrel fly 2>&1 | head -1`) is not ended by it: the
/// supervisor ignores SIGPIPE, loses what it would have printed, flies to the end, writes its
/// records and leaves nothing behind; its exit status is the flight's.
#[test]
fn a_flight_whose_reader_has_gone_flies_to_its_end() {
    use std::os::fd::{FromRawFd, OwnedFd};
    let dir = temp_dir("closed-pipe");
    // A pipe whose reader is closed before the flight starts: its first write finds it gone.
    let mut fds = [0; 2];
    // SAFETY: pipe(2) fills the two descriptors; the read end is closed at once, the write end
    // owned by the child's stdout (and, duplicated, its stderr).
    let stdout = unsafe {
        assert_eq!(libc::pipe(fds.as_mut_ptr()), 0, "a pipe");
        libc::close(fds[0]);
        OwnedFd::from_raw_fd(fds[1])
    };
    let stderr = stdout.try_clone().expect("a second write end");
    let flags = common::s1_flags(LawKind::Dsmndobc, 2, "lockstep", 1.0);
    let status = std::process::Command::new(common::KESTREL)
        .arg("fly")
        .args(&flags)
        .arg("--run-dir")
        .arg(&dir)
        .stdout(Stdio::from(stdout))
        .stderr(Stdio::from(stderr))
        .status()
        .expect("kestrel runs");
    assert_eq!(status.code(), Some(0), "the flight completed: {status:?}");
    let runs: Vec<_> = std::fs::read_dir(&dir).expect("the run directory").flatten().map(|e| e.path()).collect();
    assert_eq!(runs.len(), 1, "one run: {runs:?}");
    let report = FlightReport::read(&runs[0].join("report.json")).expect("its report, written");
    assert_eq!(report.plant.as_ref().expect("the plant reported").ticks, 1000, "every tick flown");
    common::assert_nothing_left(&report.run_id);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The start-up's processes start on every core the supervisor was given, not only on the one
/// its placement pins it to, so that their starts run side by side (they pin themselves once
/// ready). A controller started through a shell records the cores it started on before it
/// becomes `kestrel role controller`.
#[test]
fn the_start_ups_processes_start_on_every_core_the_supervisor_was_given() {
    let given = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let given = given.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:")).expect("Cpus_allowed_list").trim().to_string();
    let cores = runtime::placement::available_cores();
    assert!(
        cores.len() >= 2,
        "this test needs two cores or more to tell the supervisor's own core from those it was given ({cores:?} here)"
    );
    let dir = temp_dir("start-cores");
    let record = dir.join("controller.cores");
    let script =
        format!("grep '^Cpus_allowed_list:' /proc/self/status > '{}'; exec '{}' role controller \"$@\"", record.display(), common::KESTREL);
    let report = fly_with(
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--controller-exec",
            "/bin/sh",
            "--controller-arg",
            "-c",
            "--controller-arg",
            &script,
            "--controller-arg",
            "sh",
        ],
        &dir,
    );
    assert_eq!(report.outcome, kestrel::flight::Outcome::Completed, "{report:?}");
    let started_on = std::fs::read_to_string(&record).expect("the controller recorded its cores");
    let started_on = started_on.trim().strip_prefix("Cpus_allowed_list:").expect("a Cpus_allowed_list line").trim();
    let supervisor = report.placement.get("supervisor").expect("the supervisor's placement");
    assert_eq!(started_on, given, "the controller started on {started_on}, the supervisor was given {given} and pinned to {supervisor:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
