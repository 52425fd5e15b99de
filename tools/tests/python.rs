//! A controller in Python (`python/`, the `kestrel` package; `examples/python`): the package
//! installed by the suite's `test.sh` into its environment (`target/test-python`), flown as the
//! active controller, a shadow that takes over, and the standby. Its PD gives the built-in PD's
//! digests bit for bit; a realtime flight swaps to it and back and fails over to it; a Python
//! exception is a controller death with its traceback in the report.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::temp_dir;
use kestrel::flight::{EventKind, FlightReport};

mod common;

/// The Python interpreter with the `kestrel` package installed: the suite's environment, which
/// `test.sh` makes and installs `./python` into.
fn python() -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().expect("the workspace root").to_path_buf();
    let python = root.join("target/test-python/bin/python");
    let imports = Command::new(&python).args(["-c", "import kestrel, kestrel._kestrel"]).output();
    match imports {
        Ok(output) if output.status.success() => python.display().to_string(),
        Ok(output) => panic!(
            "{} cannot import the kestrel package ({}): ./test.sh installs it (`{} -m pip install ./python`)",
            python.display(),
            String::from_utf8_lossy(&output.stderr).trim(),
            python.display()
        ),
        Err(e) => panic!("no Python environment at {} ({e}): ./test.sh makes it and installs ./python into it", python.display()),
    }
}

/// A program of `examples/python`, by its absolute path.
fn example(name: &str) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/python").join(name);
    std::fs::canonicalize(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).display().to_string()
}

/// A law of a test's own, `dir/NAME.py`: `class_text` defines `class_name`, a subclass of
/// examples/python/pd.py's `PD` (with `os`, `sys`, `kestrel` and `pd` imported), which it flies.
fn pd_variant(dir: &Path, name: &str, class_name: &str, class_text: &str) -> String {
    let pd_dir = PathBuf::from(example("pd.py")).parent().expect("examples/python").display().to_string();
    let law = dir.join(format!("{name}.py"));
    let text = format!("import os, sys\nsys.path.insert(0, {pd_dir:?})\nimport kestrel, pd\n\n{class_text}\nkestrel.fly({class_name})\n");
    std::fs::write(&law, text).expect("the law written");
    law.display().to_string()
}

fn digests(report: &FlightReport) -> (u64, String, String) {
    let plant = report.plant.as_ref().expect("the plant reported");
    (plant.ticks, plant.truth_digest.clone(), plant.command_digest.clone())
}

#[test]
fn the_python_pd_flies_the_builtin_pd_digest_in_lockstep_and_a_whole_step_repeats_its_own() {
    let dir = temp_dir("python-lockstep");
    let (python, pd) = (python(), example("pd.py"));
    let flags = ["--mode", "lockstep", "--seed", "1", "--duration", "10"];
    let own = common::fly(&[&flags[..], &["--controller-exec", &python, "--controller-arg", &pd]].concat(), &dir);
    let builtin = common::fly(&[&flags[..], &["--controller", "pd"]].concat(), &dir);
    assert_eq!(digests(&own).0, 10_000);
    assert_eq!(digests(&own), digests(&builtin), "examples/python/pd.py = Kestrel's PD, bit for bit");
    assert!(own.controller.contains("pd.py"), "{}", own.controller);
    assert!(own.controller_process.is_some(), "the Python controller gave its final report");
    assert!(own.deaths.is_empty(), "{:?}", own.deaths);
    // The whole step in Python: another flight, the same one on every run.
    let step = example("cascade_step.py");
    let first = common::fly(&[&flags[..], &["--controller-exec", &python, "--controller-arg", &step]].concat(), &dir);
    let again = common::fly(&[&flags[..], &["--controller-exec", &python, "--controller-arg", &step]].concat(), &dir);
    assert_eq!(digests(&first).0, 10_000, "flown to its end");
    assert_eq!(digests(&first), digests(&again), "the same flight, bit for bit");
    assert_ne!(digests(&first).1, digests(&builtin).1, "another controller than PD flew");
    let tracking = &first.monitor.as_ref().expect("the monitor reported").tracking_rms;
    assert!(tracking.position < 0.05, "the cascade tracks the path: {tracking:?}");
    println!("python pd truth digest {}; cascade_step {}", digests(&own).1, digests(&first).1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A realtime DSMNDOBC flight with the Python PD as its standby: a swap to the Python PD and one
/// back, each acknowledged at its tick; then the active controller killed at 3 s, and the
/// Python standby takes over. The replay of the flight is bit-exact, with the Python generations'
/// commands taken from the log.
#[test]
fn a_realtime_flight_swaps_to_the_python_pd_and_back_and_fails_over_to_a_python_standby() {
    let dir = temp_dir("python-realtime");
    let (python, pd) = (python(), example("pd.py"));
    let args = ["--mode", "realtime", "--duration", "6", "--priority", "none", "--fault", "3s:kill:controller"];
    let mut flight = common::start(&[&args[..], &["--standby-exec", &python, "--standby-arg", &pd]].concat(), &dir, Stdio::inherit());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(300));
    let into = flight.swap(&["--exec", &python, &pd]);
    let back = flight.swap(&["--to", "dsmndobc"]);
    let (status, report) = flight.finish();
    for (what, output) in [("into", &into), ("back", &back)] {
        let said = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
        assert!(output.status.success(), "swapped {what}: {said}");
        assert!(said.contains("swapped: generation"), "swapped {what}: {said}");
    }
    assert!(status.success(), "{report:?}");
    let swaps: Vec<_> = report.events.iter().filter(|e| e.kind == EventKind::Swap).map(|e| (e.previous_generation, e.generation)).collect();
    assert_eq!(swaps.len(), 2, "into the Python PD and back: {:?}", report.events);
    let python_generation = swaps[0].1;
    let record = report.controllers.iter().find(|c| c.generation == python_generation).expect("the Python generation");
    assert!(record.program.contains("pd.py"), "{record:?}");
    let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover after the kill");
    let standby = report.controllers.iter().find(|c| c.generation == failover.generation).expect("the standby's record");
    assert!(standby.program.contains("pd.py"), "the Python standby took over: {standby:?}");
    assert_eq!(report.active_generation, failover.generation);
    assert_eq!(digests(&report).0, 6000, "flown to its end");
    let run = dir.join(&report.run_id);
    let output = common::kestrel(&["replay", run.to_str().expect("utf-8")]);
    let said = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    // The plant, the observer and both DSMNDOBC generations re-run to the flight's truth digest;
    // the Python generations' commands are the log's (a replay runs no outside program), and the
    // exit code says so.
    assert_eq!(output.status.code(), Some(6), "kestrel replay: {said}");
    let truth = &digests(&report).1;
    assert!(said.contains(&format!("bit-exact: truth digest {truth} equals the flight's (6000 ticks)")), "{said}");
    assert!(said.contains("not re-run: generation") && said.contains("pd.py"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kestrel set` reaches a Python law through its `retune(gains)`: a paced lockstep flight of the
/// Python PD, its kp_z changed mid-flight, gives at every tick the command the built-in PD gives
/// with the same change at the same tick (`replay --open-loop --controller pd` applies the
/// logged changes). Without `retune` the Python PD would keep its gains and differ from there.
#[test]
fn a_set_reaches_a_python_law_through_its_retune_at_the_changes_tick() {
    let dir = temp_dir("python-retune");
    let (python, pd) = (python(), example("pd.py"));
    // Paced to real time by the live view, so that the set lands mid-flight.
    let args = ["--mode", "lockstep", "--live", "127.0.0.1:0", "--seed", "2", "--duration", "3"];
    let mut flight = common::start(&[&args[..], &["--controller-exec", &python, "--controller-arg", &pd]].concat(), &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(800));
    let set = common::kestrel(&["set", "--run", &flight.run_id, "controller.pd.kp_z=30", "controller.pd.kd_z=4"]);
    assert!(set.status.success(), "{}", String::from_utf8_lossy(&set.stderr));
    let (status, report) = flight.finish();
    assert!(status.success(), "{report:?}");
    let tick = report.events.iter().find(|e| e.kind == EventKind::ParametersSet).expect("the set is an event").tick;
    assert!(tick > 0 && tick < 3000, "mid-flight: {tick}");
    let run = dir.join(&report.run_id);
    let output = common::kestrel(&["replay", run.to_str().expect("utf-8"), "--open-loop", "--controller", "pd"]);
    let said = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success() && said.contains("0 differing ticks"), "the built-in PD, tuned at tick {tick}, agrees: {said}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A law that raises is a controller death: the standby takes over at that tick, and the
/// report carries the traceback's last lines (the exception and where it was raised).
#[test]
fn a_python_exception_is_a_controller_death_with_its_traceback_in_the_report() {
    let dir = temp_dir("python-raises");
    let python = python();
    let law = pd_variant(&dir, "raises", "Raises", "class Raises(pd.PD):\n    def wrench(self, law):\n        if law.measured.position[2] > 0 and self.ticks_left() == 0:\n            raise RuntimeError('the law gave up')\n        return super().wrench(law)\n\n    def ticks_left(self):\n        self.left = getattr(self, 'left', 1500) - 1\n        return self.left\n\n");
    let flags = ["--mode", "lockstep", "--seed", "1", "--duration", "3", "--standby", "pd"];
    let report = common::fly(&[&flags[..], &["--controller-exec", &python, "--controller-arg", &law]].concat(), &dir);
    let death = report.deaths.first().unwrap_or_else(|| panic!("a death: {report:?}"));
    assert_eq!(death.generation, Some(1));
    assert!(death.status.contains(&format!("exit status: {}", runtime::pipeline::STEP_FAILED)), "{death:?}");
    let failure = death.failure.as_deref().unwrap_or_else(|| panic!("its last words: {death:?}"));
    assert!(failure.contains("RuntimeError: the law gave up") && failure.contains("raises.py"), "{failure}");
    let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover");
    assert_eq!(failover.generation, 2, "{failover:?}");
    assert_eq!(digests(&report).0, 3000, "the standby flew the flight to its end");
    let text = kestrel::flight::text::render(&report);
    assert!(text.contains("| RuntimeError: the law gave up"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kestrel bench --controller-exec`: the Python PD flown beside the built-in controller in the
/// same interleaved slices; bench.json and bench.txt hold both controllers' stage times, end to
/// end and the program's misses by class. (Timings are reported, never asserted.)
#[test]
fn the_bench_flies_the_python_controller_beside_the_builtin_one() {
    let dir = temp_dir("python-bench");
    let (python, pd) = (python(), example("pd.py"));
    let out = dir.join("bench");
    let out_text = out.display().to_string();
    let args = ["bench", "--duration", "2", "--slice", "1", "--strategies", "default", "--out", &out_text];
    let output = common::kestrel(&[&args[..], &["--controller-exec", &python, "--controller-arg", &pd]].concat());
    let said = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "{said}");
    let bench: kestrel::bench::BenchReport =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).expect("bench.json")).expect("a bench report");
    let contender = bench.strategies[0].contender.as_ref().expect("the program's flight in bench.json");
    assert!(contender.program.ends_with("pd.py"), "{}", contender.program);
    assert_eq!(contender.ticks, 2000, "the program's flight flew every slice");
    assert!(contender.contender_stage.count > 0 && contender.builtin_stage.count > 0, "{contender:?}");
    assert!(contender.deaths.is_empty(), "{:?}", contender.deaths);
    assert_eq!(contender.misses.total, contender.misses.platform + contender.misses.host + contender.misses.runtime);
    let text = std::fs::read_to_string(out.join("bench.txt")).expect("bench.txt");
    for line in ["program: stage_controller", "built-in controller: stage_controller", "program targets: stage p99 under 200 µs"] {
        assert!(text.contains(line), "bench.txt lacks {line:?}:\n{text}");
    }
    assert!(bench.command.contains("--controller-exec"), "{}", bench.command);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A law's own gains in Python: its table of the configuration, read by `Setup.law_gains`; a bad
/// key or value raises as the law is built, which is a start that fails (the flight does not
/// start, exit 1), naming the key and what is allowed.
#[test]
fn a_python_law_refuses_a_bad_gain_before_the_flight_starts() {
    let dir = temp_dir("python-gains");
    let (python, step) = (python(), example("cascade_step.py"));
    let fly_with = |table: &str| {
        let config = dir.join(format!("config-{}.toml", table.len()));
        std::fs::write(&config, format!("[controller.laws.cascade_step]\n{table}\n")).expect("written");
        let args = ["fly", "--mode", "lockstep", "--seed", "1", "--duration", "1", "--controller-exec", &python, "--controller-arg", &step];
        let output = common::kestrel(&[&args[..], &["--config", config.to_str().unwrap(), "--run-dir", dir.to_str().unwrap()]].concat());
        (output.status.code(), format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr)))
    };
    let (code, said) = fly_with("z_kp = 80.0");
    assert_eq!(code, Some(0), "{said}");
    for (table, says) in [
        ("z_kp = -1.0", "[controller.laws.cascade_step]: z_kp = -1.0: a number in [0, 1000]"),
        ("z_pk = 1.0", "[controller.laws.cascade_step]: unknown key 'z_pk'; allowed: "),
    ] {
        let (code, said) = fly_with(table);
        assert_eq!(code, Some(1), "{said}");
        assert!(said.contains(says) && said.contains("before it was ready") && !said.contains("truth digest:"), "{said}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A law's prints go to stderr, which the supervisor shows: stdout is the protocol's, and what
/// the law prints there cannot be taken for a role line. A line written past the package
/// straight to the descriptor, even one that looks like the monitor's `status`, is not believed
/// from a controller: told once, and the flight flies on.
#[test]
fn a_python_laws_prints_never_reach_the_protocol() {
    let dir = temp_dir("python-prints");
    let python = python();
    let law = pd_variant(&dir, "prints", "Prints", "class Prints(pd.PD):\n    def wrench(self, law):\n        if law.measured.position[2] > 0 and not getattr(self, 'said', False):\n            self.said = True\n            print('ready hello from the law')\n            os.write(1, b'status {\"ticks\": 1}\\n')\n        return super().wrench(law)\n\n");
    let run_dir = dir.display().to_string();
    let args = ["fly", "--mode", "lockstep", "--seed", "1", "--duration", "2", "--controller-exec", &python, "--controller-arg", &law];
    let output = common::kestrel(&[&args[..], &["--run-dir", &run_dir]].concat());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(stderr.contains("ready hello from the law"), "the print reached stderr: {stderr}");
    assert!(stderr.contains("not Kestrel's role protocol (ignored): \"status {\\\"ticks\\\": 1}\""), "{stderr}");
    assert_eq!(stderr.matches("not Kestrel's role protocol").count(), 1, "told once: {stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
