//! `kestrel replay`: a flight re-run from its log reproduces it bit for bit — a realtime flight
//! with misses forced by a stall, a swap and a standby; a lockstep flight with a controller
//! killed and a failover; a log cut short by its monitor's death — a replay under another seed
//! names the first tick that differs; the recorded law on the logged streams gives the applied
//! commands and another law names where it departs; a counterfactual keeps the flight's timing.

mod common;

use std::path::{Path, PathBuf};

use kestrel::flight::FlightReport;
use kestrel::replay::{verdict, Flight};

fn run_dir(report: &FlightReport, dir: &Path) -> PathBuf {
    dir.join(&report.run_id)
}

/// `kestrel replay RUN ARGS`: its exit code and what it printed.
fn replay(run: &Path, args: &[&str]) -> (Option<i32>, String) {
    let mut all = vec!["replay", run.to_str().expect("utf-8")];
    all.extend_from_slice(args);
    let output = common::kestrel(&all);
    (output.status.code(), format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr)))
}

/// The ticks a flight log's ledger says were missed.
fn missed_ticks(log: &Path) -> Vec<u64> {
    graph::flight_log::read(log).expect("the log reads").ledger.iter().filter(|r| r.missed).map(|r| r.tick).collect()
}

#[test]
fn a_realtime_flight_with_misses_a_swap_and_a_standby_replays_bit_for_bit() {
    let dir = common::temp_dir("replay-realtime");
    let report = common::fly(
        &["--duration", "4", "--priority", "none", "--standby", "pd", "--swap-at", "1s:smc", "--fault", "2.5s:stall:controller:3ms"],
        &dir,
    );
    let plant = report.plant.as_ref().expect("the plant reported");
    // A 3 ms stall inside a 1 ms tick is missed, however quiet the host: the replay covers held
    // commands (and whatever else the host's timing made of the flight).
    assert!(plant.misses > 0, "{plant:?}");
    // The swap asked for was decided: switched (its shadow on time for the swap's window), or,
    // on a host loaded enough that the shadow missed its window, rolled back; either is a
    // switch decision the replay must make again, and the stall's misses changed what flew
    // again: the replay covers a switch decision and held commands. Which one is the host's.
    let decided = report
        .events
        .iter()
        .find(|e| matches!(e.kind, kestrel::flight::EventKind::Swap | kestrel::flight::EventKind::Rollback))
        .unwrap_or_else(|| panic!("the swap's decision: {:?}", report.events));
    println!("the swap at 1 s: {:?} at tick {}", decided.kind, decided.tick);
    assert!((1000..4000).contains(&decided.tick), "{decided:?}");
    let run = run_dir(&report, &dir);
    let flight = Flight::load(&run).expect("loads");
    // The log carries what reproduces the flight: its configuration, seed and program.
    assert_eq!(flight.info.seed, report.seed);
    assert_eq!(flight.info.version, graph::version::VERSION);
    assert_eq!(flight.info.config, std::fs::read_to_string(run.join("config.toml")).expect("config.toml"));
    let replayed = verdict(&flight, &flight.pattern().expect("a pattern")).expect("replays");
    assert_eq!(replayed.first_difference, None);
    assert_eq!((replayed.ticks, replayed.short.as_deref()), (4000, None));
    assert_eq!(replayed.truth_digest, plant.truth_digest);
    let (code, said) = replay(&run, &[]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains(&format!("bit-exact: truth digest {} equals the flight's", plant.truth_digest)), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_recorded_law_gives_the_applied_commands_and_another_law_a_counterfactual() {
    let dir = common::temp_dir("replay-open-loop");
    let report = common::fly(&["--duration", "3", "--priority", "none", "--fault", "1.5s:stall:controller:3ms"], &dir);
    let run = run_dir(&report, &dir);
    let (code, said) = replay(&run, &["--open-loop", "--controller", "dsmndobc"]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("0 differing ticks"), "{said}");
    let (code, said) = replay(&run, &["--open-loop", "--controller", "pd"]);
    assert_eq!(code, Some(1), "{said}");
    assert!(said.contains("first differing tick"), "{said}");
    // The counterfactual: smc on the same wind, noise and timing.
    let (code, said) = replay(&run, &["--controller", "smc"]);
    assert_eq!(code, Some(0), "{said}");
    let counterfactual = run.join("replay-smc");
    let compare = std::fs::read_to_string(counterfactual.join("compare").join("compare.txt")).expect("the comparison is written");
    assert!(compare.contains("truth digests DIFFER"), "{compare}");
    let replayed = FlightReport::read(&counterfactual.join("report.json")).expect("the counterfactual's report");
    assert_eq!((replayed.controller.as_str(), replayed.ticks()), ("smc", 3000));
    // The ticks the flight missed are missed in the counterfactual too.
    assert_eq!(missed_ticks(&counterfactual.join("flight.mcap")), missed_ticks(&run.join("flight.mcap")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_failover_replays_and_another_seed_names_the_first_difference() {
    let dir = common::temp_dir("replay-lockstep");
    let report = common::fly(&["--mode", "lockstep", "--duration", "3", "--standby", "pd", "--fault", "1500:kill:controller"], &dir);
    let failover = report.plant.as_ref().and_then(|p| p.failover).expect("a failover");
    let run = run_dir(&report, &dir);
    let (code, said) = replay(&run, &[]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("bit-exact"), "{said}");
    // dsmndobc in every generation's place gives the commands applied until the pd standby took over.
    let (code, said) = replay(&run, &["--open-loop", "--controller", "dsmndobc"]);
    assert_eq!(code, Some(1), "{said}");
    assert!(said.contains(&format!("first differing tick {}:", failover.tick)), "failover at {}: {said}", failover.tick);
    // The same log under another seed: the wind differs from the first ticks on.
    let mut flight = Flight::load(&run).expect("loads");
    flight.config.seed = 99;
    let (tick, how) = verdict(&flight, &flight.pattern().expect("a pattern")).expect("replays").first_difference.expect("a difference");
    assert!(tick < 10, "the wind differs at once: tick {tick}: {how}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `s3+`: the run directory's config.toml writes out what the roles flew (the scenario's sensor
/// noise, the true vehicle with +50 % mass) in its `[resolved]` section, which the flight log
/// carries too; the flight still replays bit for bit, and the file flies again as a base
/// configuration.
#[test]
fn an_s3_flight_records_its_resolved_configuration_and_replays_bit_for_bit() {
    let dir = common::temp_dir("replay-s3");
    let report = common::fly(&["--mode", "lockstep", "--scenario", "s3+", "--duration", "1"], &dir);
    let run = run_dir(&report, &dir);
    let text = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");
    let config = graph::Config::from_toml(&text, "config.toml").expect("reads back");
    let resolved = config.resolved.clone().expect("a [resolved] section");
    assert_eq!(resolved.true_mass, config.vehicle.mass * 1.5, "{text}");
    assert_eq!(resolved.mass_error, 0.5);
    assert_eq!(resolved.noise, config.scenario().noise);
    assert!(resolved.noise.position > 0.0 && config.noise.position == 0.0, "the scenario's noise, written out: {text}");
    let flight = Flight::load(&run).expect("loads");
    assert_eq!(flight.info.config, text, "the log carries the run directory's configuration");
    let (code, said) = replay(&run, &[]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("bit-exact"), "{said}");
    let again = common::fly(
        &["--mode", "lockstep", "--scenario", "s3+", "--duration", "1", "--config", run.join("config.toml").to_str().expect("utf-8")],
        &dir,
    );
    assert_eq!(again.plant.expect("the plant reported").truth_digest, report.plant.expect("the plant reported").truth_digest);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_log_cut_short_replays_as_far_as_it_goes() {
    let dir = common::temp_dir("replay-partial");
    let report = common::fly(&["--mode", "lockstep", "--duration", "3", "--fault", "1s:kill:monitor"], &dir);
    assert!(report.monitor_segments.len() >= 2, "{:?}", report.monitor_segments);
    let run = run_dir(&report, &dir);
    let flight = Flight::load(&run).expect("loads");
    let replayed = verdict(&flight, &flight.pattern().expect("a pattern")).expect("replays");
    assert_eq!(replayed.first_difference, None);
    assert!(replayed.short.is_some() && replayed.ticks > 0 && replayed.ticks < 3000, "{replayed:?}");
    let (code, said) = replay(&run, &[]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("partial:") && said.contains("bit-exact"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gets_one_message() {
    let dir = common::temp_dir("replay-nothing");
    let (code, said) = replay(&dir, &[]);
    assert_eq!(code, Some(2), "{said}");
    assert!(said.contains("flight.mcap"), "{said}");
    let (code, said) = replay(&dir, &["--open-loop"]);
    assert_eq!(code, Some(2), "{said}");
    assert!(said.contains("--open-loop needs --controller"), "{said}");
    let (code, said) = replay(&dir, &["--controller", "lqr"]);
    assert_eq!(code, Some(2), "{said}");
    assert!(said.contains("--controller \"lqr\"") && said.contains("dsmndobc, pd or smc"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_program_of_ones_own_is_driven_from_the_recording_and_gives_the_applied_commands() {
    let dir = common::temp_dir("replay-exec");
    let report = common::fly(&["--duration", "2", "--priority", "none", "--controller", "pd", "--fault", "1s:stall:controller:3ms"], &dir);
    let run = run_dir(&report, &dir);
    let external = common::sibling("external_pd");
    let external = external.to_str().expect("utf-8");
    // examples/external_pd computes the built-in PD law: the commands the flight applied.
    let (code, said) = replay(&run, &["--open-loop", "--exec", external]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("0 differing ticks"), "{said}");
    // Against a DSMNDOBC flight it departs, and says where.
    let dsmndobc = common::fly(&["--mode", "lockstep", "--duration", "1"], &dir);
    let (code, said) = replay(&run_dir(&dsmndobc, &dir), &["--open-loop", "--exec", external]);
    assert_eq!(code, Some(1), "{said}");
    assert!(said.contains("first differing tick 0:"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_replay_says_when_it_took_a_program_of_ones_own_from_the_log() {
    let dir = common::temp_dir("replay-exec-taken");
    let external = common::sibling("external_pd");
    let report = common::fly(&["--mode", "lockstep", "--duration", "1", "--controller-exec", external.to_str().expect("utf-8")], &dir);
    let (code, said) = replay(&run_dir(&report, &dir), &[]);
    // Everything else re-ran bit for bit, but the program was not re-run: exit 6, said so.
    assert_eq!(code, Some(6), "{said}");
    assert!(said.contains("bit-exact") && said.contains("taken from the log") && said.contains("generation 1 (exec "), "{said}");
    assert!(said.contains("not re-run"), "{said}");
    // A built-in law's flight is re-run whole: exit 0, nothing taken.
    let builtin = common::fly(&["--mode", "lockstep", "--duration", "1", "--controller", "pd"], &dir);
    let (code, said) = replay(&run_dir(&builtin, &dir), &[]);
    assert_eq!(code, Some(0), "{said}");
    assert!(!said.contains("taken from the log"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_flight_that_ended_diverged_replays_to_the_same_end() {
    let dir = common::temp_dir("replay-diverged");
    // No standby: the safe command after the death brings the vehicle down, and the divergence
    // rule ends the flight at the tick it hits the ground.
    let report = common::fly(&["--mode", "lockstep", "--duration", "6", "--fault", "1s:kill:controller"], &dir);
    let plant = report.plant.as_ref().expect("the plant reported");
    let divergence = plant.divergence.as_ref().expect("the flight diverged");
    assert_eq!(plant.ticks, divergence.tick, "{plant:?}");
    let (code, said) = replay(&run_dir(&report, &dir), &[]);
    assert_eq!(code, Some(0), "{said}");
    assert!(
        said.contains(&format!("bit-exact: truth digest {} equals the flight's ({} ticks)", plant.truth_digest, plant.ticks)),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
