//! `kestrel swap` from a second terminal (ARCHITECTURE 6), in its own test binary so that no
//! other flight shares the real-time core: requests naming an unknown run, an unknown law or a
//! missing executable get one message and change nothing; a new controller that exits at start
//! or publishes non-finite commands is rolled back and leaves the flight bit for bit as it was;
//! and in realtime a requested swap takes over and the old controller stops cleanly.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use controller::LawKind;
use runtime::ipc::Namespace;
use runtime::{run_inprocess, Config};
use serde_json::Value;

const KESTREL: &str = env!("CARGO_BIN_EXE_kestrel");

struct Flight {
    child: Child,
    run_id: String,
    dir: PathBuf,
}

fn start(mode: &str, duration: f64, name: &str) -> Flight {
    let dir = std::env::temp_dir().join(format!("kestrel-swap-request-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut child = Command::new(KESTREL)
        .args(["fly", "--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", mode, "--seed", "3"])
        .args(["--duration", &duration.to_string(), "--run-dir"])
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("kestrel starts");
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().expect("piped")).read_line(&mut first).expect("first line");
    let run_id = first.strip_prefix("run ").and_then(|l| l.split(':').next()).expect("run id line").to_string();
    // The supervisor's request channel exists once its namespace does.
    let namespace = Namespace::new(&run_id).expect("namespace");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !namespace.has_channel("swap_request").unwrap_or(false) {
        assert!(Instant::now() < deadline, "the flight never opened its swap_request channel");
        std::thread::sleep(Duration::from_millis(5));
    }
    Flight { child, run_id, dir }
}

impl Flight {
    fn swap(&self, args: &[&str]) -> Output {
        Command::new(KESTREL).args(["swap", "--run", &self.run_id]).args(args).output().expect("kestrel swap runs")
    }

    fn finish(mut self) -> Value {
        let status = self.child.wait().expect("the flight ends");
        assert!(status.success(), "the flight failed");
        let report: Value = serde_json::from_str(&std::fs::read_to_string(self.dir.join(&self.run_id).join("report.json")).expect("report"))
            .expect("json");
        assert!(Namespace::leftovers(&self.run_id).is_empty(), "left in /dev/shm");
        let _ = std::fs::remove_dir_all(&self.dir);
        report
    }
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).trim().to_string()
}

/// One message, naming what was wrong, and a failure exit.
fn assert_refused(output: &Output, names: &[&str]) {
    assert!(!output.status.success(), "refused: {output:?}");
    let message = stderr(output);
    assert_eq!(message.lines().count(), 1, "one message: {message}");
    for name in names {
        assert!(message.contains(name), "{message:?} names {name:?}");
    }
}

fn requests_that_cannot_complete_change_nothing() {
    // Long enough in lockstep (about 27,000 ticks/s) for every request to be answered.
    let flight = start("lockstep", 240.0, "lockstep");
    assert_refused(&flight.swap(&["--to", "lqr"]), &["--to", "lqr", "dsmndobc, pd or smc"]);
    assert_refused(&flight.swap(&["--exec", "/nonexistent/controller"]), &["--exec", "/nonexistent/controller", "no such executable"]);
    assert_refused(&flight.swap(&["--exec", "no-such-controller-on-path"]), &["no-such-controller-on-path", "PATH"]);
    let bad_config = std::env::temp_dir().join(format!("kestrel-swap-request-bad-{}.toml", std::process::id()));
    std::fs::write(&bad_config, "[controller.smc]\nsurface_gain = 3.0\n").expect("write");
    let refused = flight.swap(&["--to", "smc", "--config", bad_config.to_str().unwrap()]);
    let _ = std::fs::remove_file(&bad_config);
    assert!(!refused.status.success() && stderr(&refused).contains("surface_gain"), "names the key: {}", stderr(&refused));
    let exits = flight.swap(&["--exec", "false"]);
    assert_refused(&exits, &["ended before it was ready", "stays"]);
    let non_finite = flight.swap(&["--exec", KESTREL, "role", "controller", "--law", "dsmndobc", "--fault", "non-finite"]);
    assert_refused(&non_finite, &["non-finite", "stays"]);
    let report = flight.finish();
    let plant = &report["plant"];
    assert_eq!(report["active_generation"], 1, "the old controller stayed active");
    let rollbacks: Vec<&Value> = report["events"].as_array().unwrap().iter().filter(|e| e["kind"] == "rollback").collect();
    assert_eq!(rollbacks.len(), 1, "only the non-finite shadow got as far as the plant: {report}");
    assert!(rollbacks[0]["event"].as_str().unwrap().contains("non-finite"));
    assert_eq!(plant["refused"]["non_finite"], 0, "a shadow's commands are never the plant's to apply");
    assert!(plant["swaps"].as_array().unwrap().iter().all(|s| s["outcome"] != "swapped"));
    // The flight is bit for bit the one nobody tried to swap.
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(240.0);
    config.seed = 3;
    let alone = run_inprocess(&config, LawKind::Dsmndobc, |_| {}).expect("runs");
    assert_eq!(plant["truth_digest"], alone.truth_digest.hex(), "the flight was unaffected");
    assert_eq!(plant["ticks"], 240_000);
}

fn unknown_runs_get_one_message() {
    let output = Command::new(KESTREL).args(["swap", "--run", "no-such-run", "--to", "smc"]).output().expect("runs");
    assert_refused(&output, &["no-such-run", "no flight"]);
    let output = Command::new(KESTREL).args(["swap", "--run", "no-such-run"]).output().expect("runs");
    assert_refused(&output, &["--to", "--exec"]);
}

fn a_requested_realtime_swap_takes_over_and_retires_the_old_controller() {
    let flight = start("realtime", 5.0, "realtime");
    std::thread::sleep(Duration::from_secs(1));
    // The same law: a law change mid-flight can disagree beyond the tolerance over its first
    // ticks, and this test is about the request, not the tolerance.
    let output = flight.swap(&["--to", "dsmndobc"]);
    let said = String::from_utf8_lossy(&output.stdout).to_string();
    assert!(output.status.success(), "swapped: {said} {}", stderr(&output));
    let report = flight.finish();
    println!("{said}");
    let swap = report["events"].as_array().unwrap().iter().find(|e| e["kind"] == "swap").expect("a swap event").clone();
    let tick = swap["tick"].as_u64().unwrap();
    assert!(said.contains(&format!("active from tick {tick}")), "the requester was told the switch tick: {said}");
    assert_eq!((swap["previous_generation"].as_u64(), swap["generation"].as_u64()), (Some(1), Some(2)));
    assert_eq!(report["active_generation"], 2);
    assert!(swap["consecutive_shadow_commands"].as_u64().unwrap() >= 200, "{swap}");
    assert!(swap["position_error_rms_before"].is_f64() && swap["position_error_rms_after"].is_f64(), "{swap}");
    assert!(report["deaths"].as_array().unwrap().is_empty(), "the old controller stopped cleanly: {report}");
    let old = report["controllers"].as_array().unwrap().iter().find(|c| c["generation"] == 1).unwrap().clone();
    assert!(old["exit"].as_str().unwrap().contains("exit status: 0") && old["report"]["pid"].is_u64(), "{old}");
    assert!(report["plant"]["divergence"].is_null());
    // Reported, not asserted: a miss near the switch depends on the host.
    println!("misses within 100 ticks of the switch: {}", swap["misses_within_100_ticks"]);
}

/// One flight at a time: the realtime one must have the real-time core to itself.
#[test]
fn swap_requests_from_another_terminal() {
    unknown_runs_get_one_message();
    requests_that_cannot_complete_change_nothing();
    a_requested_realtime_swap_takes_over_and_retires_the_old_controller();
}
