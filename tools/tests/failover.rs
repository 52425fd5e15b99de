//! Failover, in realtime, in its own test binary so that no other flight
//! shares the real-time core: SIGKILL of the active controller with a standby running puts the
//! plant on the standby within M ticks, nothing non-finite reaches the plant and the flight
//! ends within normal tracking bounds; without a standby the plant holds the last command for
//! exactly M consecutive missed ticks and then applies the configured safe command.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use graph::flight_log::FlightRecord;
use kestrel::flight::{EventKind, FlightReport};

mod common;

const MISSES: u64 = 3; // [failover] misses, the default

/// Roles get 10 s each to confirm they are ready (the supervisor's READY_TIMEOUT); a process
/// not seen by then will not come.
const ROLE_START_TIMEOUT: Duration = Duration::from_secs(30);

/// How many flights a case may take: see [`fly_and_kill_at`].
const ATTEMPTS: usize = 3;

/// Fly realtime with `extra` flags, SIGKILL controller generations at the given seconds into the
/// flight, return the report. The kills are timed from the plant's start, the last role's, so
/// that a slow start on a loaded machine moves them with the flight.
///
/// Each generation to be killed must still be the one running when its time comes. On this
/// host a stall can rightly fail a controller over before the test kills it (docs/architecture.md:
/// M misses the standby did not share), and the retired controller exits: that flight cannot
/// show the death the case is about. It is checked to be exactly that (a failover away from the
/// generation, no death of it), reported, and flown again, at most [`ATTEMPTS`] flights in
/// all. Nothing the cases assert is relaxed.
fn fly_and_kill_at(extra: &[&str], duration: f64, kills: &[(f64, u64)], name: &str) -> (FlightReport, FlightRecord) {
    for attempt in 1..=ATTEMPTS {
        match fly_once(extra, duration, kills, name) {
            Ok(flown) => return flown,
            Err(why) => println!("{name}, flight {attempt} of at most {ATTEMPTS}: {why}"),
        }
    }
    panic!("{name}: in {ATTEMPTS} flights a failover came before the kill every time");
}

/// One flight of [`fly_and_kill_at`]: the report and the flight log, or why the flight could
/// not show the kills.
fn fly_once(extra: &[&str], duration: f64, kills: &[(f64, u64)], name: &str) -> Result<(FlightReport, FlightRecord), String> {
    let dir = std::env::temp_dir().join(format!("kestrel-failover-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("run directory");
    let stderr_log = dir.join("supervisor.stderr");
    let mut command = Command::new(env!("CARGO_BIN_EXE_kestrel"));
    command.args(["fly", "--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", "realtime"]);
    command.args(["--duration", &duration.to_string()]).args(extra);
    // The rules are checked against each tick's commands and their wall-clock stamps: every
    // tick whole in the flight log.
    command.arg("--config").arg(common::every_tick_config(&dir));
    let stderr = std::fs::File::create(&stderr_log).expect("stderr log");
    let mut child = command.arg("--run-dir").arg(&dir).stdout(Stdio::piped()).stderr(stderr).spawn().expect("starts");
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut first).unwrap();
    let run_id = first.strip_prefix("run ").and_then(|l| l.split(':').next()).expect("run id").to_string();
    common::wait_for_role(&mut child, &run_id, "plant", None, ROLE_START_TIMEOUT, Some(&stderr_log));
    common::wait_for_clock(&mut child, &run_id);
    let flying = Instant::now();
    // Every generation to be killed runs before the clock starts (active or standby).
    let targets: Vec<(f64, u64, u32)> = kills
        .iter()
        .map(|&(at, generation)| {
            (
                at,
                generation,
                common::wait_for_role(&mut child, &run_id, "controller", Some(generation), ROLE_START_TIMEOUT, Some(&stderr_log)),
            )
        })
        .collect();
    let mut retired_early = None;
    for &(at, generation, pid) in &targets {
        std::thread::sleep(Duration::from_secs_f64(at).saturating_sub(flying.elapsed()));
        if common::role_pid(&run_id, "controller", Some(generation)) != Some(pid) {
            retired_early = Some(generation);
            break;
        }
        common::sigkill(pid);
    }
    let status = child.wait().expect("ends");
    let report_path = dir.join(&run_id).join("report.json");
    let report = FlightReport::read(&report_path)
        .unwrap_or_else(|e| panic!("{e:#}; the supervisor ({status}) said:\n{}", std::fs::read_to_string(&stderr_log).unwrap_or_default()));
    common::assert_nothing_left(&run_id);
    // A death the standby took over completes the flight (0); one without a standby ends it on
    // the safe command, a lost process (4). The exit status says which, as documented.
    assert_eq!(status.code(), Some(report.outcome.exit_status().code().into()), "{report:?}");
    let log = graph::flight_log::read(&dir.join(&run_id).join("flight.mcap")).expect("the flight log reads back");
    let _ = std::fs::remove_dir_all(&dir);
    let Some(generation) = retired_early else { return Ok((report, log)) };
    // The only way a controller leaves before its kill: failed over and retired, not dead.
    let failover = report
        .events
        .iter()
        .find(|e| e.kind == EventKind::Failover && e.previous_generation == Some(generation))
        .unwrap_or_else(|| panic!("controller {generation} ended before its kill without a failover: {report:?}"));
    assert!(report.deaths.iter().all(|d| d.generation != Some(generation)), "controller {generation} died before its kill: {report:?}");
    Err(format!(
        "controller {generation} was failed over at tick {} before its kill (misses around it: {:?}), so it was not running to be killed",
        failover.tick, failover.misses_within_100_ticks
    ))
}

/// Fly 6 s realtime, SIGKILL the active DSMNDOBC controller after 2 s, return the report.
fn fly_and_kill(standby: Option<&str>, name: &str) -> (FlightReport, FlightRecord) {
    let extra: Vec<&str> = standby.map(|s| vec!["--standby", s]).unwrap_or_default();
    fly_and_kill_at(&extra, 6.0, &[(2.0, 1)], name)
}

/// The two cases run one after the other, so that only one flight holds the real-time core.
#[test]
fn failover_and_safe_command() {
    the_standby_takes_over_within_m_ticks_of_the_active_controllers_death();
    without_a_standby_the_plant_holds_m_ticks_then_applies_the_safe_command();
    with_restart_a_replacement_becomes_the_standby_and_takes_over_at_the_next_death();
}

fn with_restart_a_replacement_becomes_the_standby_and_takes_over_at_the_next_death() {
    // Generation 1 (dsmndobc) dies at 2 s: standby 2 (pd) takes over and dsmndobc comes back as
    // standby 3; generation 2 dies at 4 s: 3 takes over, and pd comes back as standby 4.
    let (report, log) = fly_and_kill_at(&["--standby", "pd", "--restart"], 6.0, &[(2.0, 1), (4.0, 2)], "restart");
    let plant = report.plant.as_ref().expect("the plant reported");
    // A host stall of every controller at once is the safe command's, whatever the deaths did.
    safe_commands_were_due(&report, &log);
    let events: Vec<(EventKind, u64)> =
        report.events.iter().filter(|e| e.kind != EventKind::SafeCommand).map(|e| (e.kind, e.generation)).collect();
    let expected = [(EventKind::Failover, 2), (EventKind::Standby, 3), (EventKind::Failover, 3), (EventKind::Standby, 4)];
    assert_eq!(events, expected, "{report:?}");
    assert_eq!(report.active_generation, 3);
    let deaths: Vec<Option<u64>> = report.deaths.iter().map(|d| d.generation).collect();
    assert_eq!(deaths, [Some(1), Some(2)], "the two killed, and no other");
    let programs: Vec<&str> = report.controllers.iter().map(|c| c.program.as_str()).collect();
    assert_eq!(programs, ["dsmndobc", "pd", "dsmndobc", "pd"], "each replacement runs the program that died");
    assert_eq!(plant.refused.non_finite, 0);
    assert!(plant.divergence.is_none(), "{report:?}");
    assert_eq!(plant.ticks, 6000, "the flight flew to its end");
    // Each failover followed its death promptly.
    let death_ticks: Vec<u64> = report.deaths.iter().map(|d| d.tick).collect();
    let failovers: Vec<(u64, u64)> =
        report.events.iter().filter(|e| e.kind == EventKind::Failover).map(|e| (e.tick, e.generation)).collect();
    for ((&death, &(failover, standby)), dead) in death_ticks.iter().zip(&failovers).zip([1, 2]) {
        failover_was_prompt(&log, death, failover, standby, dead);
    }
}

fn the_standby_takes_over_within_m_ticks_of_the_active_controllers_death() {
    let (report, log) = fly_and_kill(Some("pd"), "standby");
    let plant = report.plant.as_ref().expect("the plant reported");
    let death = report.deaths.first().expect("the death is reported").tick;
    let failover = plant.failover.expect("a failover happened");
    assert_eq!(failover.generation, 2);
    let failover = failover.tick;
    failover_was_prompt(&log, death, failover, 2, 1);
    assert_eq!(plant.refused.non_finite, 0, "nothing non-finite offered");
    assert!(plant.divergence.is_none(), "{report:?}");
    assert_eq!(plant.ticks, 6000, "the flight flew to its end");
    // Until the failover the standby stood by, so the plant held rather than go safe; after it
    // there is no standby left, and a long host stall could rightly end in the safe command.
    // Unless the host stalled the standby too: M ticks that nobody answered on time are the
    // safe command's, standby or not (the flight log says whether it answered).
    if plant.safe_command_from.is_some_and(|t| t <= failover) {
        safe_commands_were_due(&report, &log);
    }
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    let position_max = monitor.tracking_max.position;
    assert!(position_max < 0.1, "within normal tracking bounds: max position error {position_max} m");
    assert_eq!(monitor.truth_digest, plant.truth_digest, "the monitor followed the failover");
}

fn without_a_standby_the_plant_holds_m_ticks_then_applies_the_safe_command() {
    let (report, _) = fly_and_kill(None, "safe");
    let plant = report.plant.as_ref().expect("the plant reported");
    let safe_from = plant.safe_command_from.expect("the safe command was applied");
    let misses = &report.monitor.as_ref().expect("the monitor reported").miss_ticks;
    // The M ticks before the safe command were consecutive misses with the last command held.
    for tick in safe_from - MISSES..safe_from {
        assert!(misses.contains(&tick), "tick {tick} before the safe command was a held miss");
    }
    assert!(plant.held_ticks >= MISSES);
    let events = &report.events;
    assert!(events.iter().any(|e| e.tick == safe_from && e.event.contains("safe command")), "{events:?}");
    assert!(plant.failover.is_none());
}

/// The failover followed the death at the first tick the standby could take, by the rules:
/// after the dead controller's last command (read from the flight log, not from when the
/// supervisor saw the death, which the host can delay), and with the standby's command on time
/// at no more than M ticks between them (the reported death fails over at the first one; M
/// missed ones fail over by themselves). A tick where the standby too was late (the dying
/// process's teardown, or the host, stalling the core they share) is one nobody could have
/// served, and is not counted; the supervisor's death tick is printed, never asserted.
/// Every safe command of the flight followed M ticks at which no controller's command was on
/// time (the flight log's): none came while one stood by and answered.
fn safe_commands_were_due(report: &FlightReport, log: &FlightRecord) {
    let misses = graph::Config::default().failover.misses;
    let on_time = |tick: u64| log.command.iter().any(|c| c.header.tick == tick && common::on_time(&c.header));
    for event in report.events.iter().filter(|e| e.kind == EventKind::SafeCommand) {
        let safe = event.tick;
        assert!(
            ((safe + 1).saturating_sub(misses)..=safe).all(|tick| !on_time(tick)),
            "the safe command at {safe} came while a controller was on time: {:?}",
            report.events
        );
    }
}

fn failover_was_prompt(log: &FlightRecord, death: u64, failover: u64, standby: u64, dead: u64) {
    let last = log.command.iter().filter(|c| c.header.generation == dead).map(|c| c.header.tick).max().expect("the dead one commanded");
    assert!(failover > last, "the failover at {failover} came before the dead controller's last command at {last}");
    let standby_on_time = (last + 1..failover)
        .filter(|&tick| log.command.iter().any(|c| c.header.tick == tick && c.header.generation == standby && common::on_time(&c.header)))
        .count() as u64;
    println!(
        "last command of {dead} at tick {last}, death seen at {death}, failover to {standby} at {failover}: the standby was on time at {standby_on_time} ticks between"
    );
    assert!(
        standby_on_time <= MISSES,
        "last command at {last}, failover at {failover}: {standby_on_time} ticks with the standby on time before it"
    );
}
