//! The process graph over iceoryx2 (ARCHITECTURE 3-7, issue 4's tests): determinism against
//! `inprocess`, the realtime prefix, separate processes, lifecycle (clean exit, Ctrl-C, SIGKILL
//! of the controller, two runs at once) leaving nothing behind, and bad commands refused.
//! Timing is reported by the flights, never asserted: what is asserted is deterministic
//! (digests, tick counts, accounting) or a property of the lifecycle.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use controller::LawKind;
use runtime::ipc::{Namespace, Receiver, Sender};
use runtime::messages::{CommandMessage, Header, Sensors};
use runtime::{run_inprocess, Config};
use serde_json::Value;

mod common;

const DURATION: f64 = 3.0;

fn run_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kestrel-fly-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A supervisor started in the background, with its run id read from its first line.
struct Flight {
    child: Child,
    run_id: String,
    dir: PathBuf,
}

fn start(law: LawKind, seed: u64, mode: &str, duration: f64, dir: &Path) -> Flight {
    let mut child = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["fly", "--scenario", "s1", "--wind", "20", "--controller", law.name(), "--mode", mode])
        .args(["--seed", &seed.to_string(), "--duration", &duration.to_string()])
        .arg("--run-dir")
        .arg(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("kestrel starts");
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().expect("piped")).read_line(&mut first).expect("first line");
    let run_id = first.strip_prefix("run ").and_then(|l| l.split(':').next()).expect("run id line").to_string();
    Flight { child, run_id, dir: dir.to_path_buf() }
}

impl Flight {
    /// Wait for the plant, the last role started: the flights of this file start side by side,
    /// and a start can take seconds.
    fn wait_for_plant(&mut self) {
        common::wait_for_role(&mut self.child, &self.run_id, "plant", None, Duration::from_secs(30), None);
    }

    /// `after` the plant's start, SIGKILL the run's `role`: timed from the plant's start, so
    /// that a slow start moves the kill along.
    fn kill_after_start(&mut self, role: &str, after: Duration) {
        self.wait_for_plant();
        std::thread::sleep(after);
        let pid = common::role_pid(&self.run_id, role, None).unwrap_or_else(|| panic!("the {role} process is running"));
        common::sigkill(pid);
    }

    /// Wait for the supervisor; its exit success and the run's report.json.
    fn finish(mut self) -> (bool, Value) {
        let output = std::mem::replace(&mut self.child, Command::new("true").spawn().expect("true runs"))
            .wait_with_output()
            .expect("supervisor ends");
        let path = self.dir.join(&self.run_id).join("report.json");
        let report = std::fs::read_to_string(&path).unwrap_or_else(|_| {
            panic!("no {}; the supervisor said: {}", path.display(), String::from_utf8_lossy(&output.stderr))
        });
        let status = output.status;
        assert_nothing_left(&self.run_id);
        (status.success(), serde_json::from_str(&report).expect("report.json is JSON"))
    }
}

fn assert_nothing_left(run_id: &str) {
    assert!(Namespace::leftovers(run_id).is_empty(), "run {run_id} left in /dev/shm: {:?}", Namespace::leftovers(run_id));
    assert!(!Namespace::root(run_id).exists(), "run {run_id} left its iceoryx2 root {}", Namespace::root(run_id).display());
    // Reaped children vanish from /proc at once; allow the kernel a moment.
    let deadline = Instant::now() + Duration::from_secs(2);
    while !common::processes_of(run_id).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(common::processes_of(run_id).is_empty(), "run {run_id} left processes:\n{}", common::describe_processes(run_id));
}

fn fly(law: LawKind, seed: u64, mode: &str, dir: &Path) -> Value {
    let (ok, report) = start(law, seed, mode, DURATION, dir).finish();
    assert!(ok, "fly failed: {report}");
    report
}

fn inprocess_digest(law: LawKind, seed: u64) -> String {
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(DURATION);
    config.seed = seed;
    run_inprocess(&config, law, |_| {}).expect("runs").truth_digest.hex()
}

fn csv_rows(report: &Value, dir: &Path) -> Vec<String> {
    let path = dir.join(report["run_id"].as_str().expect("run id")).join("trajectory.csv");
    std::fs::read_to_string(path).expect("trajectory.csv").lines().skip(1).map(String::from).collect()
}

#[test]
fn lockstep_processes_reproduce_the_inprocess_truth_digest() {
    let dir = run_dir("determinism");
    for law in LawKind::ALL {
        for seed in [1, 2] {
            let report = fly(law, seed, "lockstep", &dir);
            let plant = &report["plant"];
            assert_eq!(plant["ticks"], (DURATION * 1000.0) as u64, "{law:?} seed {seed}: every tick flown");
            assert_eq!(plant["truth_digest"], inprocess_digest(law, seed), "{law:?} seed {seed}: lockstep = inprocess");
            assert_eq!(report["monitor"]["truth_digest"], plant["truth_digest"], "the monitor saw every truth sample");
            assert_eq!(report["monitor"]["command_digest"], plant["command_digest"], "and every applied command");
            assert_eq!(plant["misses"], 0, "lockstep never misses");
            assert_eq!(report["monitor"]["dropped"], serde_json::json!([0, 0, 0, 0]), "lockstep drops nothing");
            for role in ["plant", "observer", "controller_process"] {
                for count in ["gaps", "duplicates", "stale"] {
                    assert_eq!(report[role][count], 0, "{role} {count} in lockstep");
                }
            }
        }
    }
    let first = fly(LawKind::Dsmndobc, 1, "lockstep", &dir);
    let again = fly(LawKind::Dsmndobc, 1, "lockstep", &dir);
    assert_eq!(first["plant"]["truth_digest"], again["plant"]["truth_digest"], "repeated lockstep flights agree");
    assert_eq!(first["plant"]["command_digest"], again["plant"]["command_digest"]);
    assert_eq!(csv_rows(&first, &dir), csv_rows(&again, &dir), "and so do their trajectories");
    let _ = std::fs::remove_dir_all(&dir);
}

/// ARCHITECTURE 5: a realtime run equals lockstep up to its first miss, tick by tick.
#[test]
fn realtime_truth_equals_lockstep_up_to_the_first_miss() {
    let dir = run_dir("prefix");
    let lockstep = fly(LawKind::Dsmndobc, 3, "lockstep", &dir);
    let realtime = fly(LawKind::Dsmndobc, 3, "realtime", &dir);
    let ticks = realtime["plant"]["ticks"].as_u64().expect("ticks");
    assert_eq!(ticks, (DURATION * 1000.0) as u64);
    let misses: Vec<u64> = realtime["monitor"]["miss_ticks"].as_array().expect("miss ticks").iter().map(|t| t.as_u64().unwrap()).collect();
    assert_eq!(misses.len() as u64, realtime["plant"]["misses"].as_u64().unwrap(), "the monitor saw every miss");
    let (locked, real) = (csv_rows(&lockstep, &dir), csv_rows(&realtime, &dir));
    assert_eq!(real.len() as u64, ticks, "a trajectory row per tick");
    // Row k holds the truth at t_k and the thrust applied over step k: the row of the first
    // missed tick already differs in its thrust, and every row after it in its truth.
    let equal_rows = misses.first().map_or(ticks, |&k| k) as usize;
    assert_eq!(&real[..equal_rows], &locked[..equal_rows], "realtime = lockstep before the first miss");
    if misses.is_empty() {
        assert_eq!(realtime["plant"]["truth_digest"], lockstep["plant"]["truth_digest"], "a run with no miss is bit-identical");
    }
    println!("realtime run: {} misses, first at {:?}", misses.len(), misses.first());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The roles are separate processes (distinct PIDs) and every tick is accounted for.
#[test]
fn realtime_roles_are_separate_processes_and_account_for_every_tick() {
    let dir = run_dir("realtime");
    let report = fly(LawKind::Smc, 1, "realtime", &dir);
    let mut pids: Vec<u64> = ["plant", "observer", "controller_process", "monitor"]
        .iter()
        .map(|r| report[r]["pid"].as_u64().expect("pid"))
        .chain([report["supervisor_pid"].as_u64().expect("supervisor pid"), u64::from(std::process::id())])
        .collect();
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(pids.len(), 6, "five distinct processes besides the test: {report}");
    let plant = &report["plant"];
    let ticks = plant["ticks"].as_u64().expect("ticks");
    assert_eq!(ticks, (DURATION * 1000.0) as u64);
    let ledger = report["monitor"]["ledger"].as_array().expect("ledger");
    let count = |name: &str| ledger.iter().find(|e| e[0] == name).expect("distribution")[1]["count"].as_u64().unwrap();
    let misses = plant["misses"].as_u64().expect("misses");
    assert_eq!(count("plant_wake_lateness"), ticks, "one wake-up per tick");
    assert_eq!(count("end_to_end"), ticks - misses, "every applied command has its latency");
    assert_eq!(plant["platform_misses"].as_u64().unwrap() + plant["runtime_misses"].as_u64().unwrap(), misses);
    for role in ["plant", "observer", "controller"] {
        assert!(report["placement"][role]["cores"].is_array(), "{role} reports what it was granted");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_stops_the_clock_and_still_writes_the_report() {
    let dir = run_dir("sigint");
    let mut flight = start(LawKind::Dsmndobc, 1, "realtime", 20.0, &dir);
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: kill with a valid pid and signal.
    unsafe { libc::kill(flight.child.id() as i32, libc::SIGINT) };
    let (ok, report) = flight.finish();
    assert!(ok, "an interrupted flight is a clean stop: {report}");
    assert_eq!(report["interrupted"], true);
    assert_eq!(report["plant"]["stopped_early"], true);
    let ticks = report["plant"]["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 20_000, "stopped early, after it started: {ticks}");
    assert_eq!(report["monitor"]["ticks"].as_u64(), Some(ticks), "the monitor finished every tick flown");
    assert_eq!(report["monitor"]["truth_digest"], report["plant"]["truth_digest"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The observer's death is a lost process, not one the plant can handle: the flight stops and
/// fails, and the controller, which only the observer's STOP could have ended, is killed by the
/// supervisor rather than left waiting; nothing of the run is left behind.
#[test]
fn sigkill_of_the_observer_fails_the_flight_and_leaves_nothing_behind() {
    let dir = run_dir("observer-death");
    let mut flight = start(LawKind::Dsmndobc, 1, "realtime", 6.0, &dir);
    flight.kill_after_start("observer", Duration::from_millis(1000));
    let (ok, report) = flight.finish();
    assert!(!ok, "a lost observer fails the flight: {report}");
    let deaths = report["deaths"].as_array().expect("deaths");
    assert_eq!(deaths.len(), 1, "the observer's, and no other: {report}");
    assert_eq!((deaths[0]["role"].as_str(), deaths[0]["handled"].as_bool()), (Some("observer"), Some(false)));
    assert_eq!(report["unhandled_deaths"], 1);
    assert_eq!(report["plant"]["stopped_early"], true, "the supervisor stopped the clock");
    let controller = &report["controllers"][0];
    assert_eq!(controller["killed_after_the_plant_ended"], true, "{controller}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Without a standby, the plant handles its controller's death (ARCHITECTURE 6): it holds the
/// last command, then applies the safe command; the supervisor reports the death with its tick
/// and exit status, and everything is cleaned up. (Failover: tests/failover.rs.)
#[test]
fn sigkill_of_the_controller_is_noticed_and_cleaned_up() {
    let dir = run_dir("sigkill");
    let mut flight = start(LawKind::Dsmndobc, 1, "realtime", 6.0, &dir);
    flight.kill_after_start("controller", Duration::from_millis(1500));
    let (_, report) = flight.finish();
    let deaths = report["deaths"].as_array().expect("deaths");
    assert_eq!(deaths.len(), 1, "{report}");
    assert_eq!(deaths[0]["role"], "controller");
    assert!(deaths[0]["status"].as_str().unwrap().contains("SIGKILL"), "exit status reported: {}", deaths[0]);
    let death_tick = deaths[0]["tick"].as_u64().unwrap();
    assert!(death_tick > 0, "noticed mid-flight: {death_tick}");
    // Entering the safe command is acknowledged each time (a host stall before the kill may
    // have caused an earlier one): one of them follows the death.
    let events = report["events"].as_array().expect("events");
    assert!(
        events.iter().any(|e| e["event"].as_str().unwrap().contains("safe command") && e["tick"].as_u64().unwrap() + 1 >= death_tick),
        "the safe command after the death at {death_tick}: {events:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_flights_at_once_do_not_interfere() {
    let dir = run_dir("parallel");
    let a = start(LawKind::Pd, 1, "lockstep", DURATION, &dir);
    let b = start(LawKind::Pd, 2, "lockstep", DURATION, &dir);
    assert_ne!(a.run_id, b.run_id);
    let (ok_a, report_a) = a.finish();
    let (ok_b, report_b) = b.finish();
    assert!(ok_a && ok_b);
    assert_eq!(report_a["plant"]["truth_digest"], inprocess_digest(LawKind::Pd, 1));
    assert_eq!(report_b["plant"]["truth_digest"], inprocess_digest(LawKind::Pd, 2));
    let _ = std::fs::remove_dir_all(&dir);
}

/// ARCHITECTURE 6: non-finite thrusts, a wrong tick and an inactive generation injected on the
/// command channel are refused, counted, never applied, and the flight goes on.
#[test]
fn malformed_commands_are_refused_and_counted() {
    let dir = run_dir("refusals");
    let mut flight = start(LawKind::Dsmndobc, 1, "realtime", DURATION, &dir);
    flight.wait_for_plant();
    let namespace = Namespace::new(&flight.run_id).expect("namespace");
    let node = namespace.node("intruder").expect("node");
    let commands = Sender::<CommandMessage>::new(&node, &flight.run_id, "command", false).expect("publisher");
    let sensors = Receiver::<Sensors>::polling(&node, &flight.run_id, "sensors").expect("subscriber");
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
    let (ok, report) = flight.finish();
    assert!(ok, "{report}");
    let refused = &report["plant"]["refused"];
    assert_eq!(refused["inactive_generation"], 1, "{refused}");
    // The NaN command names a tick the plant is about to reach: it is refused as non-finite if
    // it is read at that tick, or as a wrong tick if read earlier. Either way never applied.
    assert_eq!(refused["non_finite"].as_u64().unwrap() + refused["wrong_tick"].as_u64().unwrap() >= 2, true, "{refused}");
    assert_eq!(report["plant"]["ticks"], (DURATION * 1000.0) as u64, "the flight went on");
    assert!(report["plant"]["divergence"].is_null(), "nothing non-finite reached the plant");
    let _ = std::fs::remove_dir_all(&dir);
}
