//! `kestrel set` on a running flight (docs/architecture.md §7, "Parameters in flight"): a bad key,
//! an out-of-range value or a key given twice is refused with one message and changes nothing;
//! a good set is acknowledged at a tick, every generation (the active one and the standby)
//! applies it from that tick, the tracking follows the moved reference, the report and the log
//! hold it, and `kestrel replay` reproduces the tuned flight bit for bit; a law of one's own is
//! tuned through the keys of its table that the flight declares. In its own test binary,
//! so that no other flight shares the run's core while it flies in realtime.

use std::process::{Command, Output, Stdio};
use std::time::Duration;

use common::KESTREL;
use std::path::PathBuf;

use kestrel::flight::{EventKind, FlightEvent};
use runtime::protocol::AckKind;

mod common;

fn set(run_id: &str, changes: &[&str]) -> Output {
    Command::new(KESTREL).args(["set", "--run", run_id]).args(changes).output().expect("kestrel set runs")
}

/// `kestrel fly ARGS` in `dir`, `settle_ms` after its plant is up.
fn flying(args: &[&str], dir: &std::path::Path, settle_ms: u64) -> common::FlyProcess {
    let mut flight = common::start(args, dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(settle_ms));
    flight
}

/// `kestrel set` of `changes` on `flight`, which must be acknowledged, then the flight to its end:
/// its run directory and its one `ParametersSet` event, at the tick the requester
/// was told (only a good request changes anything).
fn set_and_finish(flight: common::FlyProcess, dir: &std::path::Path, changes: &[&str]) -> (PathBuf, FlightEvent) {
    let good = set(&flight.run_id, changes);
    let said = String::from_utf8_lossy(&good.stdout).to_string();
    assert!(good.status.success(), "set: {said} {}", String::from_utf8_lossy(&good.stderr));
    let (status, report) = flight.finish();
    assert!(status.success(), "the flight completed: {report:?}");
    let sets: Vec<&FlightEvent> = report.events.iter().filter(|e| e.kind == EventKind::ParametersSet).collect();
    assert_eq!(sets.len(), 1, "only the good request changed anything: {:?}", report.events);
    assert!(said.contains(&format!("set from tick {} ", sets[0].tick)), "{said}");
    let event = sets[0].clone();
    let run = dir.join(&report.run_id);
    (run, event)
}

/// Refused: exit 2, one line on stderr naming each of `names`.
fn assert_refused(output: &Output, names: &[&str]) {
    let message = String::from_utf8_lossy(&output.stderr).trim().to_string();
    assert_eq!(output.status.code(), Some(2), "refused as bad input: {output:?}");
    assert_eq!(message.lines().count(), 1, "one message: {message}");
    for name in names {
        assert!(message.contains(name), "{message:?} names {name:?}");
    }
}

#[test]
fn a_set_in_flight_is_acknowledged_at_a_tick_applied_by_every_generation_and_replayed_bit_for_bit() {
    let dir = common::temp_dir("tuning");
    let config = common::every_tick_config(&dir);
    let args = [
        "--scenario",
        "s1",
        "--wind",
        "20",
        "--controller",
        "dsmndobc",
        "--standby",
        "pd",
        "--mode",
        "realtime",
        "--seed",
        "5",
        "--duration",
        "4",
        "--priority",
        "none",
        "--config",
        config.to_str().unwrap(),
    ];
    let flight = flying(&args, &dir, 800);
    let run_id = flight.run_id.clone();
    assert_refused(&set(&run_id, &["controller.pd.kq_z=1"]), &["controller.pd.kq_z", "controller.pd.kp_z", "kestrel set --list"]);
    assert_refused(&set(&run_id, &["controller.pd.kp_z=-1"]), &["controller.pd.kp_z", "-1", "[0, 100000]"]);
    assert_refused(&set(&run_id, &["controller.pd.kp_z=fast"]), &["controller.pd.kp_z", "fast"]);
    // Each change is good alone: the supervisor refuses the pair.
    assert_refused(&set(&run_id, &["controller.pd.kp_z=30", "controller.pd.kp_z=31"]), &["controller.pd.kp_z", "twice"]);
    // One set, at the tick the requester was told.
    let (run, set_event) = set_and_finish(flight, &dir, &["controller.reference_offset.z=0.5", "controller.pd.kp_z=30"]);
    let tick = set_event.tick;
    assert!(
        set_event.event.contains("controller.reference_offset.z = 0.5") && set_event.event.contains("controller.pd.kp_z = 30"),
        "{:?}",
        set_event
    );
    assert!(tick > 0 && tick < 4000);

    // The log holds each change as the plant acknowledged it.
    let log = graph::flight_log::read(&run.join("flight.mcap")).expect("the log reads");
    let logged: Vec<_> = log.events.iter().filter(|e| AckKind::try_from(e.kind) == Ok(AckKind::ParameterSet)).collect();
    assert_eq!(logged.len(), 2, "{logged:?}");
    assert!(logged.iter().all(|e| e.tick == tick));
    assert!(logged.iter().any(|e| e.name == "parameter set: controller.reference_offset.z = 0.5"), "{logged:?}");

    // Both generations track the moved reference from that tick on, and not before.
    for generation in [1, 2] {
        let z_reference = |k: u64| {
            log.command
                .iter()
                .find(|c| c.header.generation == generation && c.header.tick == k)
                .map(|c| c.position_reference.z)
                .unwrap_or_else(|| panic!("generation {generation}'s command of tick {k} is in the log"))
        };
        let step_at = z_reference(tick) - z_reference(tick - 1);
        let step_before = z_reference(tick - 1) - z_reference(tick - 2);
        assert!((step_at - 0.5).abs() < 0.01, "generation {generation}: the reference moved by {step_at} at tick {tick}");
        assert!(step_before.abs() < 0.01, "generation {generation}: it moved by {step_before} before");
    }

    // The configuration the changes make, for the next flight.
    let tuned = graph::Config::from_file(&run.join("tuned.toml")).expect("tuned.toml is a configuration");
    assert_eq!((tuned.controller.reference_offset.z, tuned.controller.pd.kp[0]), (0.5, 30.0));

    // The tuned flight replays bit for bit: every generation's command is recomputed with the
    // changes applied at their tick.
    let replay = Command::new(KESTREL).arg("replay").arg(&run).output().expect("kestrel replay runs");
    let replayed = String::from_utf8_lossy(&replay.stdout).to_string();
    assert!(replay.status.success() && replayed.contains("bit-exact"), "{replayed} {}", String::from_utf8_lossy(&replay.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A law of one's own (`examples/lqr_hover`, an executable) is tuned through its own table: a key
/// the flight declares in `[controller.tunable.lqr_hover]` is set within its range and recorded
/// under its own name, tuned.toml holds the new value, and the flight replays bit for bit; the
/// program set against the log, told the set at its tick, gives every command the flight
/// applied (untuned from there, its commands would differ). An undeclared key, a value beyond
/// the declared range, or a swap to a generation declaring other keys is refused. A declared range the law itself would refuse stops the flight
/// before it flies. Lockstep, paced to real time by its live view so that the set lands mid-flight,
/// and deterministic but for the set's tick.
#[test]
fn a_law_of_ones_own_is_tuned_in_flight_through_the_keys_its_table_declares() {
    let dir = common::temp_dir("tuning-law");
    let lqr = common::sibling("lqr_hover");
    let config = dir.join("lqr.toml");
    let table = "[controller.laws.lqr_hover]\nz_error = 0.15\ntilt_error = 0.5\n";
    std::fs::write(&config, format!("[record]\nsample_every = 1\n{table}[controller.tunable.lqr_hover]\nz_error = [0.01, 1.0]\n"))
        .expect("written");
    let (program, config_path) = (lqr.to_str().unwrap(), config.to_str().unwrap());
    let paced = ["--mode", "lockstep", "--live", "127.0.0.1:0", "--seed", "3", "--duration", "3"];
    let flight = flying(&[&paced[..], &["--controller-exec", program, "--config", config_path]].concat(), &dir, 500);
    let run_id = flight.run_id.clone();
    assert_refused(&set(&run_id, &["controller.laws.lqr_hover.z_error=2"]), &["controller.laws.lqr_hover.z_error", "2", "[0.01, 1]"]);
    assert_refused(
        &set(&run_id, &["controller.laws.lqr_hover.tilt_error=0.2"]),
        &["controller.laws.lqr_hover.tilt_error", "[controller.tunable.lqr_hover] declares z_error"],
    );
    // A generation may not come with other declarations: the indices are the flight's.
    let undeclared = dir.join("undeclared.toml");
    std::fs::write(&undeclared, table).expect("written");
    let swap = flight.swap(&["--config", undeclared.to_str().unwrap(), "--exec", program]);
    let refused = String::from_utf8_lossy(&swap.stderr).to_string();
    assert!(!swap.status.success() && refused.contains("[controller.tunable] differs from the flight's"), "{swap:?}");
    let (run, set_event) = set_and_finish(flight, &dir, &["controller.laws.lqr_hover.z_error=0.05"]);
    assert!(set_event.event.contains("controller.laws.lqr_hover.z_error = 0.05"), "{set_event:?}");
    let log = graph::flight_log::read(&run.join("flight.mcap")).expect("the log reads");
    assert!(
        log.events.iter().any(|e| e.name == "parameter set: controller.laws.lqr_hover.z_error = 0.05" && e.tick == set_event.tick),
        "the log names the law's key: {:?}",
        log.events
    );
    let tuned = graph::Config::from_file(&run.join("tuned.toml")).expect("tuned.toml is a configuration");
    assert_eq!(tuned.controller.laws["lqr_hover"]["z_error"].as_float(), Some(0.05));
    assert_eq!(tuned.controller.laws["lqr_hover"]["tilt_error"].as_float(), Some(0.5));
    // The plant and observer replay bit for bit on the program's logged commands (exit 6: an
    // outside controller's commands are the log's, docs/cli.md).
    let replay = Command::new(KESTREL).arg("replay").arg(&run).output().expect("kestrel replay runs");
    let replayed = String::from_utf8_lossy(&replay.stdout).to_string();
    assert!(replay.status.code() == Some(6) && replayed.contains("bit-exact"), "{replayed} {}", String::from_utf8_lossy(&replay.stderr));
    let open_loop =
        Command::new(KESTREL).arg("replay").arg(&run).args(["--open-loop", "--exec", lqr.to_str().unwrap()]).output().expect("runs");
    let verdict = String::from_utf8_lossy(&open_loop.stdout).to_string();
    assert!(open_loop.status.success(), "{verdict} {}", String::from_utf8_lossy(&open_loop.stderr));
    assert!(verdict.contains("0 differing ticks"), "{verdict}");
    let played_dir = verdict.lines().find_map(|l| l.strip_prefix("played flight: ")?.rsplit_once(" (")).expect("the played flight named").0;
    let played = graph::flight_log::read(&std::path::Path::new(played_dir).join("flight.mcap")).expect("the played flight's log reads");
    assert!(
        played.events.iter().any(|e| e.name == "parameter set: controller.laws.lqr_hover.z_error = 0.05" && e.tick == set_event.tick),
        "the played flight acknowledged the set at its tick: {:?}",
        played.events
    );

    // A range the law's own validation refuses at one end: the law says so as it starts.
    std::fs::write(&config, format!("{table}[controller.tunable.lqr_hover]\nz_error = [0.0, 1.0]\n")).expect("written");
    let refused = Command::new(KESTREL)
        .args(["fly", "--mode", "lockstep", "--seed", "1", "--duration", "1", "--controller-exec", lqr.to_str().unwrap()])
        .args(["--config", config.to_str().unwrap(), "--run-dir", dir.to_str().unwrap()])
        .output()
        .expect("kestrel fly runs");
    let said = format!("{}{}", String::from_utf8_lossy(&refused.stdout), String::from_utf8_lossy(&refused.stderr));
    assert_eq!(refused.status.code(), Some(1), "{said}");
    assert!(said.contains("[controller.tunable.lqr_hover]") && said.contains("refuses z_error = 0"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn set_refuses_a_run_that_is_not_flying_and_lists_what_it_can_set() {
    let output = Command::new(KESTREL).args(["set", "--run", "no-such-run", "controller.pd.kp_z=30"]).output().expect("runs");
    assert_refused(&output, &["no-such-run", "no flight"]);
    let list = Command::new(KESTREL).args(["set", "--list"]).output().expect("runs");
    let text = String::from_utf8_lossy(&list.stdout);
    assert!(list.status.success());
    assert_eq!(text.lines().count(), controller::TUNABLE.len() + 1, "each built-in key, then how a law's own are named");
    assert!(text.lines().any(|l| l.starts_with("controller.pd.kp_z ") && l.contains("controller.pd.kp[0]")), "{text}");
}
