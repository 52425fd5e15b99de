//! Lockstep never hangs (docs/architecture.md §7, "Faults"): a role that stops answering —
//! stopped by a signal, blocked in a system call, stopped inside a wrapper script, frozen by the
//! cgroup freezer — ends the flight's wait within the stall bound (10 s) under every wait
//! strategy: the standby takes over where there is one; where not, the hung process is killed,
//! named with its tick, and the safe command follows. The outcome of a controller that blocks at
//! a fixed tick is the same on every run, digests included.

mod common;

use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::{role_pid, sibling, temp_dir, FlyProcess};
use kestrel::flight::{EventKind, FlightReport};

/// The longest a stalled flight may take to end here: the bound (10 s), the kill, the rest of
/// the flight on the safe command or the standby, and the records, with room for a loaded
/// machine. Past it the test kills the flight and fails.
const ENDS_WITHIN: Duration = Duration::from_secs(90);

/// A lockstep flight of `seconds` with `extra` flags, its wait strategy `wait`.
fn start(dir: &Path, wait: &str, seconds: u32, extra: &[&str]) -> FlyProcess {
    let config = dir.join("wait.toml");
    std::fs::create_dir_all(dir).expect("dir");
    std::fs::write(&config, format!("[runtime]\nwait = \"{wait}\"\n")).expect("config");
    let duration = seconds.to_string();
    let mut args = vec!["--mode", "lockstep", "--duration", &duration, "--seed", "1", "--config", config.to_str().expect("utf-8")];
    args.extend(extra);
    let mut flight = common::start(&args, dir, Stdio::null());
    flight.wait_for_plant();
    flight
}

/// Wait for the flight to end, at most [`ENDS_WITHIN`] after `since`; its status and report.
fn finish_within(mut flight: FlyProcess, since: Instant) -> (ExitStatus, FlightReport, Duration) {
    while flight.child.try_wait().expect("wait").is_none() {
        if since.elapsed() > ENDS_WITHIN {
            let processes = common::describe_processes(&flight.run_id);
            let _ = flight.child.kill();
            panic!("the flight still ran {} s after the fault:\n{processes}", ENDS_WITHIN.as_secs());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let took = since.elapsed();
    let (status, report) = flight.finish();
    (status, report, took)
}

fn signal(pid: u32, signal: i32) {
    // SAFETY: kill with a pid of this test's flight and a signal.
    unsafe { libc::kill(pid as i32, signal) };
}

/// The controller process of generation 1 (its pid), waited for.
fn active_controller(flight: &FlyProcess) -> u32 {
    role_pid(&flight.run_id, "controller", Some(1)).expect("the active controller runs")
}

/// The hung process's death, named with its role and tick.
fn hung_death<'a>(report: &'a FlightReport, role: &str) -> &'a kestrel::flight::Death {
    let death = report
        .deaths
        .iter()
        .find(|d| d.role == role && d.status.contains("hung"))
        .unwrap_or_else(|| panic!("a {role} killed as hung: {:?}", report.deaths));
    assert!(death.status.contains(&format!("tick {}", death.tick)), "the death names its tick: {death:?}");
    assert!(
        report.events.iter().any(|e| e.kind == EventKind::Hung && e.tick == death.tick),
        "a Hung event at tick {}: {:?}",
        death.tick,
        report.events
    );
    death
}

/// `run` for each of `cases` at once, each on a thread of its own (lockstep gives the same
/// flight whatever else runs, and a hang's bound is wall clock spent waiting, not CPU): the
/// results in the order of `cases`; a case's panic fails the test.
fn at_once<C: Send + Copy, R: Send>(cases: &[C], run: impl Fn(C) -> R + Sync) -> Vec<R> {
    std::thread::scope(|scope| {
        let run = &run;
        let handles: Vec<_> = cases.iter().map(|&case| scope.spawn(move || run(case))).collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))).collect()
    })
}

#[test]
fn a_stopped_controller_without_a_standby_ends_the_wait_under_every_wait_strategy() {
    at_once(&["event", "hybrid", "busy"], |wait| {
        let dir = temp_dir(&format!("stall-stopped-{wait}"));
        // 900 s of flight take about 20 s in lockstep: the stop comes about a tenth in.
        let flight = start(&dir, wait, 900, &[]);
        std::thread::sleep(Duration::from_secs(2));
        signal(active_controller(&flight), libc::SIGSTOP);
        let stopped = Instant::now();
        let (status, report, took) = finish_within(flight, stopped);
        println!("{wait}: ended {:.1} s after the stop, {status}", took.as_secs_f64());
        let death = hung_death(&report, "controller");
        assert_eq!(death.generation, Some(1), "{death:?}");
        assert!(report.events.iter().any(|e| e.kind == EventKind::SafeCommand), "{wait}: the safe command followed: {:?}", report.events);
        assert_eq!(status.code(), Some(4), "{wait}: lost a process, the vehicle left on the safe command");
        let _ = std::fs::remove_dir_all(&dir);
    });
}

#[test]
fn a_stopped_controller_with_a_standby_fails_over_and_the_flight_flies_on() {
    at_once(&["event", "busy"], |wait| {
        let dir = temp_dir(&format!("stall-standby-{wait}"));
        // Stopped at tick 1,000 (it sends itself SIGSTOP; the supervisor would continue it only
        // after 10 minutes), as a stop from outside stops it.
        let flight = start(&dir, wait, 60, &["--standby", "pd", "--fault", "1s:stop:controller:600s"]);
        let stopped = Instant::now();
        let (status, report, took) = finish_within(flight, stopped);
        println!("{wait}: ended {:.1} s after the stop, {status}", took.as_secs_f64());
        let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover");
        assert_eq!((failover.generation, failover.tick), (2, 1000), "{failover:?}");
        assert_eq!(report.plant.as_ref().expect("the plant reported").ticks, 60_000, "{wait}: the flight flew to its end");
        assert!(!report.events.iter().any(|e| e.kind == EventKind::SafeCommand), "{wait}: never the safe command: {:?}", report.events);
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// A controller of one's own that blocks in a system call at tick 2,000 (not stopped, no CPU).
fn blocking_controller(at: u64) -> Vec<String> {
    let program = sibling("faulty_controller");
    vec!["--controller-exec".into(), program.display().to_string(), "--controller-arg=--block-at".into(), format!("--controller-arg={at}")]
}

#[test]
fn a_controller_blocked_in_a_system_call_ends_the_same_way_on_every_run() {
    let outcomes = at_once(&[(1, false), (2, false), (3, true), (4, true)], |(run, standby)| {
        let dir = temp_dir(&format!("stall-blocked-{run}"));
        let mut flags = blocking_controller(2000);
        if standby {
            flags.extend(["--standby".into(), "pd".into()]);
        }
        let flags: Vec<&str> = flags.iter().map(String::as_str).collect();
        let flight = start(&dir, "hybrid", 30, &flags);
        let (status, report, took) = finish_within(flight, Instant::now());
        let plant = report.plant.as_ref().expect("the plant reported");
        println!("run {run} (standby {standby}): {status} after {:.1} s, truth {}", took.as_secs_f64(), plant.truth_digest);
        let death = hung_death(&report, "controller");
        assert_eq!(death.tick, 2000, "hung at the tick it blocked at: {death:?}");
        if standby {
            let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover");
            assert_eq!(failover.tick, 2000, "the standby takes the tick the blocked one did not answer: {failover:?}");
            assert_eq!(plant.ticks, 30_000, "the flight flew to its end on the standby");
        } else {
            assert_eq!(status.code(), Some(4), "lost a process");
        }
        let _ = std::fs::remove_dir_all(&dir);
        (standby, status.code(), plant.ticks, plant.truth_digest.clone(), plant.command_digest.clone())
    });
    assert_eq!(outcomes[0], outcomes[1], "without a standby, the same outcome and digests every run");
    assert_eq!(outcomes[2], outcomes[3], "with a standby, the same outcome and digests every run");
}

#[test]
fn a_controller_stopped_inside_a_wrapper_script_is_found_and_ended() {
    let dir = temp_dir("stall-wrapper");
    std::fs::create_dir_all(&dir).expect("dir");
    let wrapper = dir.join("wrapper.sh");
    let real = sibling("external_pd");
    // Not `exec`: the controller is the script's child, the supervisor's grandchild.
    std::fs::write(&wrapper, format!("#!/bin/sh\n\"{}\" \"$@\"\n", real.display())).expect("wrapper");
    std::fs::set_permissions(&wrapper, std::os::unix::fs::PermissionsExt::from_mode(0o755)).expect("chmod");
    let flight = start(&dir, "event", 900, &["--controller-exec", wrapper.to_str().expect("utf-8")]);
    std::thread::sleep(Duration::from_secs(2));
    let grandchild = common::processes_of(&flight.run_id)
        .into_iter()
        .find(|p| p.args.first().is_some_and(|a| a.ends_with("external_pd")))
        .expect("the wrapped controller runs")
        .pid;
    signal(grandchild, libc::SIGSTOP);
    let (status, report, took) = finish_within(flight, Instant::now());
    println!("ended {:.1} s after the stop, {status}", took.as_secs_f64());
    hung_death(&report, "controller");
    assert_eq!(status.code(), Some(4));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stopped_observer_ends_the_wait_naming_it() {
    let dir = temp_dir("stall-observer");
    let flight = start(&dir, "hybrid", 900, &[]);
    std::thread::sleep(Duration::from_secs(2));
    signal(role_pid(&flight.run_id, "observer", None).expect("the observer runs"), libc::SIGSTOP);
    let (status, report, took) = finish_within(flight, Instant::now());
    println!("ended {:.1} s after the stop, {status}", took.as_secs_f64());
    hung_death(&report, "observer");
    assert_eq!(status.code(), Some(4), "lost the observer");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A cgroup v1 freezer group of this test's own, removed (thawed first) when dropped.
struct Freezer {
    dir: PathBuf,
}

impl Freezer {
    fn new(name: &str) -> Self {
        let root = Path::new("/sys/fs/cgroup/freezer");
        assert!(
            root.join("freezer.state").exists() || root.join("cgroup.procs").exists(),
            "this test needs the cgroup v1 freezer at {} (and root) to freeze a process without a signal",
            root.display()
        );
        let dir = root.join(format!("kestrel-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("this test needs root to make {}: {e}", dir.display()));
        Self { dir }
    }

    fn freeze(&self, pid: u32) {
        std::fs::write(self.dir.join("cgroup.procs"), pid.to_string()).expect("move into the freezer group");
        std::fs::write(self.dir.join("freezer.state"), "FROZEN").expect("freeze");
    }

    fn thaw(&self) {
        let _ = std::fs::write(self.dir.join("freezer.state"), "THAWED");
    }
}

impl Drop for Freezer {
    fn drop(&mut self) {
        self.thaw();
        // The thawed processes take their pending SIGKILL; then the group is empty.
        let deadline = Instant::now() + Duration::from_secs(5);
        while std::fs::read_to_string(self.dir.join("cgroup.procs")).is_ok_and(|p| !p.trim().is_empty()) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// Wait for `flight`'s supervisor to say `words` on its stderr (piped); its lines so far.
fn wait_for_note(flight: &mut FlyProcess, words: &str, since: Instant) -> Vec<String> {
    use std::io::BufRead;
    let stderr = flight.child.stderr.take().expect("stderr piped");
    let (lines, seen) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            if lines.send(line).is_err() {
                break;
            }
        }
    });
    let mut said = Vec::new();
    loop {
        let left = ENDS_WITHIN.saturating_sub(since.elapsed());
        match seen.recv_timeout(left) {
            Ok(line) => {
                let found = line.contains(words);
                said.push(line);
                if found {
                    return said;
                }
            }
            Err(_) => {
                let _ = flight.child.kill();
                panic!("never said {words:?} within {} s: {said:?}", ENDS_WITHIN.as_secs());
            }
        }
    }
}

#[test]
fn a_frozen_controller_fails_over_and_kestrel_fly_does_not_wait_for_it() {
    // Lockstep: nobody sees the frozen process stop; the stall names it, it is killed, and since
    // it cannot die until thawed, nobody waits for it. The flight (900 s, about 20 s in lockstep)
    // is interrupted once the standby has the vehicle.
    let freezer = Freezer::new("lockstep");
    let dir = temp_dir("stall-frozen-lockstep");
    std::fs::create_dir_all(&dir).expect("dir");
    let config = dir.join("wait.toml");
    std::fs::write(&config, "[runtime]\nwait = \"hybrid\"\n").expect("config");
    let args = ["--mode", "lockstep", "--duration", "900", "--seed", "1", "--standby", "pd", "--config", config.to_str().expect("utf-8")];
    let mut flight = common::start(&args, &dir, Stdio::piped());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_secs(2));
    freezer.freeze(active_controller(&flight));
    let frozen = Instant::now();
    let said = wait_for_note(&mut flight, "failed over to the standby", frozen);
    println!("lockstep: failed over {:.1} s after the freeze: {said:?}", frozen.elapsed().as_secs_f64());
    assert!(said.iter().any(|l| l.contains("hung") && l.contains("generation 1")), "{said:?}");
    flight.signal(libc::SIGINT);
    while flight.child.try_wait().expect("wait").is_none() {
        assert!(frozen.elapsed() < ENDS_WITHIN, "lockstep: kestrel fly still ran after the interrupt");
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(freezer);
    let (status, report) = flight.finish();
    assert_eq!(status.code(), Some(130), "interrupted");
    let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover");
    assert_eq!(failover.generation, 2, "{failover:?}");
    hung_death(&report, "controller");
    let _ = std::fs::remove_dir_all(&dir);

    // Realtime: the standby takes over after M misses; the frozen one, retired, is killed after
    // its grace and not waited for, so the 20 s flight ends on time.
    let freezer = Freezer::new("realtime");
    let dir = temp_dir("stall-frozen-realtime");
    std::fs::create_dir_all(&dir).expect("dir");
    let mut flight = common::start(&["--duration", "20", "--seed", "1", "--standby", "pd", "--priority", "none"], &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_secs(1));
    freezer.freeze(active_controller(&flight));
    let frozen = Instant::now();
    while flight.child.try_wait().expect("wait").is_none() {
        if frozen.elapsed() > ENDS_WITHIN {
            let _ = flight.child.kill();
            panic!("realtime: kestrel fly still ran {} s after the freeze", ENDS_WITHIN.as_secs());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let took = frozen.elapsed();
    println!("realtime: kestrel fly ended {:.1} s after the freeze", took.as_secs_f64());
    assert!(took < Duration::from_secs(40), "the 20 s flight did not wait for its frozen child: {took:?}");
    drop(freezer);
    let (_, report) = flight.finish();
    let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover");
    assert_eq!(failover.generation, 2, "{failover:?}");
    assert_eq!(report.plant.as_ref().expect("the plant reported").ticks, 20_000, "the flight flew to its end on the standby");
    let _ = std::fs::remove_dir_all(&dir);
}
