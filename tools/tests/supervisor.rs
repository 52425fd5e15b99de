//! The supervisor's one event loop never blocks: a SIGTERM is served within a second while a
//! child floods its output with garbage or never becomes ready; a child that exits at once is
//! reported at once; and a death is stamped with the plant's tick as it happens (in lockstep,
//! where the plant waits for the dead controller, exactly the tick it waits at). Each case
//! leaves nothing behind.

use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{start, temp_dir};
use kestrel::flight::EventKind;

mod common;

/// Start a flight whose controller is `script` run by `/bin/sh`, wait until that controller
/// runs, SIGTERM the supervisor, and return how long it took to end, with its exit status and
/// what it said.
fn sigterm_while_the_controller_runs(script: &str, name: &str) -> (Duration, std::process::ExitStatus, String) {
    let dir = temp_dir(name);
    let args =
        ["--mode", "realtime", "--duration", "30", "--controller-exec", "/bin/sh", "--controller-arg", "-c", "--controller-arg", script];
    let mut flight = start(&args, &dir, Stdio::piped());
    // The controller's command line names the run (the protocol flags follow the script).
    let deadline = Instant::now() + Duration::from_secs(20);
    let is_controller = |p: &common::RoleProcess| p.args.windows(2).any(|w| w[0] == "--generation" && w[1] == "1");
    while !common::processes_of(&flight.run_id).iter().any(is_controller) {
        assert!(Instant::now() < deadline, "the controller never started:\n{}", common::describe_processes(&flight.run_id));
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let it misbehave for a while.
    std::thread::sleep(Duration::from_millis(500));
    let sent = Instant::now();
    flight.signal(libc::SIGTERM);
    let deadline = sent + Duration::from_secs(10);
    let status = loop {
        if let Some(status) = flight.child.try_wait().expect("waitable") {
            break status;
        }
        assert!(Instant::now() < deadline, "the supervisor did not end within 10 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(2));
    };
    let took = sent.elapsed();
    let mut stderr = String::new();
    use std::io::Read;
    flight.child.stderr.take().expect("piped").read_to_string(&mut stderr).expect("stderr");
    common::assert_nothing_left(&flight.run_id);
    let _ = std::fs::remove_dir_all(&dir);
    (took, status, stderr)
}

#[test]
fn sigterm_is_served_within_a_second_while_a_child_prints_garbage() {
    let (took, status, stderr) = sigterm_while_the_controller_runs("cat /dev/urandom", "garbage");
    println!("SIGTERM served in {:.1} ms while the controller printed random bytes", took.as_secs_f64() * 1e3);
    assert!(took < Duration::from_secs(1), "served in {took:?}\n{stderr}");
    assert!(!status.success(), "a flight that never started did not complete: {stderr}");
    assert!(stderr.contains("not Kestrel's role protocol"), "the garbage is told, once: {stderr}");
}

#[test]
fn sigterm_is_served_within_a_second_while_a_child_never_becomes_ready() {
    let (took, status, stderr) = sigterm_while_the_controller_runs("sleep 60", "never-ready");
    println!("SIGTERM served in {:.1} ms while the controller never became ready", took.as_secs_f64() * 1e3);
    assert!(took < Duration::from_secs(1), "served in {took:?}\n{stderr}");
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
}

#[test]
fn a_controller_that_exits_at_once_is_reported_at_once() {
    let dir = temp_dir("exits-at-once");
    let started = Instant::now();
    let error = common::try_fly(&["--mode", "lockstep", "--duration", "5", "--controller-exec", "/bin/false"], &dir)
        .expect_err("a controller that never starts fails the flight");
    let message = format!("{error:#}");
    assert!(message.contains("ended before it was ready"), "{message}");
    // Reported when it exits, not at the 10 s readiness deadline (reported, not asserted).
    println!("reported after {:.0} ms: {message}", started.elapsed().as_secs_f64() * 1e3);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The plant starts with the others and, once ready, waits for the rest of the start-up before
/// it starts the clock: a plant that ends meanwhile fails the start-up at once, named, and the
/// processes still starting are ended with it. Deterministic: the controller never becomes
/// ready, so the clock cannot start before the plant's end is seen.
#[test]
fn a_plant_that_ends_before_the_clock_starts_fails_the_start_up_at_once() {
    let dir = temp_dir("plant-ends-early");
    let ready = r#"ready {"cores":[0],"policy":"SCHED_OTHER","priority":0,"memory_locked":false,"locked_kb":0,"timer_slack_ns":1,"mlockall_result":null,"requested":{"core":null,"priority":"normal","lock_memory":false},"refused":[]}"#;
    let plant = format!("echo '{ready}'; exit 3");
    let args = [
        "--mode",
        "lockstep",
        "--duration",
        "5",
        "--controller-exec",
        "/bin/sh",
        "--controller-arg",
        "-c",
        "--controller-arg",
        "sleep 60",
        "--plant-exec",
        "/bin/sh",
        "--plant-arg",
        "-c",
        "--plant-arg",
        &plant,
    ];
    let started = Instant::now();
    let mut flight = start(&args, &dir, Stdio::piped());
    let status = flight.child.wait().expect("the supervisor ends");
    let took = started.elapsed();
    let mut stderr = String::new();
    use std::io::Read;
    flight.child.stderr.take().expect("piped").read_to_string(&mut stderr).expect("stderr");
    println!("the start-up failed after {:.0} ms: {stderr}", took.as_secs_f64() * 1e3);
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("the plant process ended before the clock started"), "the plant's end is named: {stderr}");
    assert!(stderr.contains("exit status: 3"), "with its status: {stderr}");
    common::assert_nothing_left(&flight.run_id);
    let _ = std::fs::remove_dir_all(&dir);
}

/// In lockstep the plant waits for the active controller's command: when the controller is
/// killed, the plant stands at the tick after its last command, and that is the tick the death
/// is stamped with (or the one before, if the exit is seen before the plant got there). The
/// standby then takes over.
#[test]
fn a_death_is_stamped_with_the_plant_tick_it_happened_at() {
    let dir = temp_dir("death-tick");
    let args = ["--mode", "lockstep", "--duration", "600", "--standby", "pd", "--seed", "2"];
    let mut flight = start(&args, &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(300));
    let pid = common::role_pid(&flight.run_id, "controller", Some(1)).expect("generation 1 runs");
    common::sigkill(pid);
    // The rest of the flight is not the point: stop it once the standby has taken over.
    std::thread::sleep(Duration::from_millis(3000));
    flight.signal(libc::SIGINT);
    let run_dir = dir.join(&flight.run_id);
    let (_, report) = flight.finish();
    let death = report.deaths.iter().find(|d| d.generation == Some(1)).expect("the death is reported");
    // Every tick's commands: the log's samples, and those its digests stand for restored.
    let log = graph::replay::read_each_tick(&run_dir.join("flight.mcap")).expect("the flight log reads back and re-runs");
    let last = log.command.iter().filter(|c| c.header.generation == 1).map(|c| c.header.tick).max().expect("generation 1 commanded");
    println!("generation 1's last command at tick {last}, its death stamped at tick {}", death.tick);
    assert!(death.tick >= last && death.tick <= last + 2, "stamped at {} for a last command at {last}", death.tick);
    assert!(report.events.iter().any(|e| e.kind == EventKind::Failover && e.generation == 2), "{:?}", report.events);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A report line that does not parse as its role's report is refused as it arrives: the role
/// counts as lost, and its death says why, naming the role and showing the text.
#[test]
fn a_report_that_does_not_parse_is_a_loss_that_names_the_role_and_shows_the_text() {
    let dir = temp_dir("supervisor-bad-report");
    let program = common::sibling("faulty_controller");
    let program = program.to_str().expect("utf-8");
    let report = common::fly(
        &["--mode", "lockstep", "--duration", "1", "--controller-exec", program, "--controller-arg=--bad-report", "--priority", "none"],
        &dir,
    );
    let death = report
        .deaths
        .iter()
        .find(|d| d.generation == Some(1))
        .unwrap_or_else(|| panic!("generation 1 counted as lost: {:?}", report.deaths));
    assert!(
        death.status.contains("its report does not parse as a controller report") && death.status.contains("\\\"first\\\""),
        "the death names the role and shows the text: {death:?}"
    );
    assert!(report.controllers.iter().all(|c| c.report.is_none()), "no report is made up: {:?}", report.controllers);
    let _ = std::fs::remove_dir_all(&dir);
}
