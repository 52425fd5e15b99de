//! `kestrel bench --faults`: the fault matrix (README, "Faults"). Every (role, action) that
//! makes sense is injected `--trials` times into a short realtime flight with a standby, and
//! each trial is checked against the outcome the README documents for it: the flight's outcome
//! and exit status, the failover, what was left in shared memory, and the record — the
//! monitor's digests against the plant's (or the samples it lost, counted), and what
//! `kestrel replay` makes of the run directory (bit-exact, or `partial:` where the log is
//! documented to end short). A flight log that merely reads back could still hold a hole or
//! a wrong sample; the record is judged by what it reproduces.
//!
//! Each trial is its own `kestrel fly` process, not the flight library in this one: its exit
//! status is one of the results, and one of the faults kills the supervisor. Its replay is a
//! `kestrel replay` process of the same executable, so the bench judges by the command a user
//! runs, not by a second implementation of it.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use runtime::channel::Namespace;
use serde::Serialize;

use crate::exit::Exit;
use crate::flight::{EventKind, FaultRole, FlightReport, Outcome};

/// Seconds of each trial's flight, and when its fault is injected.
pub const FLIGHT_SECONDS: f64 = 3.0;
const FAULT_AT: &str = "1.5s";

/// How long the processes of a run whose supervisor was killed may take to follow it.
const ORPHAN_PATIENCE: Duration = Duration::from_secs(5);

/// What the README documents for a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expected {
    /// The flight completes (exit 0); the active controller stays.
    Completes,
    /// The flight completes (exit 0) on the standby, which took over.
    FailsOver,
    /// The flight completes (exit 0), with or without a failover (a stall longer than the
    /// miss budget makes one).
    CompletesMaybeFailingOver,
    /// The flight completes, the monitor restarted with a new record segment: records
    /// incomplete (exit 5).
    MonitorRestarted,
    /// The flight completes, but the monitor fell more than its buffers behind and lost samples
    /// the plant published, which its report counts: records incomplete (exit 5).
    MonitorLostSamples,
    /// The flight is lost (exit 4), its records readable up to the loss.
    Lost,
    /// No report (the supervisor is gone); its roles follow it at once; what it leaves in
    /// shared memory is removed by `kestrel clean` (or the next `kestrel fly`).
    SupervisorGone,
}

impl Expected {
    /// The documented outcome in words (the README's table says the same).
    pub fn describe(self) -> &'static str {
        match self {
            Expected::Completes => "completes (0), the active controller stays",
            Expected::FailsOver => "fails over to the standby, completes (0)",
            Expected::CompletesMaybeFailingOver => "completes (0); fails over if it misses M ticks in a row",
            Expected::MonitorRestarted => "monitor restarted, new record segment; exit 5 (records incomplete)",
            Expected::MonitorLostSamples => "completes; the monitor's lost samples counted; exit 5 (records incomplete)",
            Expected::Lost => "flight lost (4), record readable to the loss",
            Expected::SupervisorGone => "roles end with it; `kestrel clean` removes what it left",
        }
    }

    /// The documented outcome is a completed flight whose records are whole: one monitor
    /// segment that received every sample of the plant's, so its digests must be the plant's.
    pub fn records_whole(self) -> bool {
        matches!(self, Expected::Completes | Expected::FailsOver | Expected::CompletesMaybeFailingOver)
    }

    /// What `kestrel replay` documents for the run (README, "Replay a flight").
    pub fn replay(self) -> ReplayExpected {
        match self {
            Expected::Completes | Expected::FailsOver | Expected::CompletesMaybeFailingOver => ReplayExpected::BitExact,
            // The first segment ends where its monitor was killed; the supervisor's monitor
            // dies with it.
            Expected::MonitorRestarted | Expected::SupervisorGone => ReplayExpected::Partial,
            Expected::MonitorLostSamples => ReplayExpected::PartialAtTheHole,
            Expected::Lost => ReplayExpected::ToTheLoss,
        }
    }
}

/// What `kestrel replay RUN_DIR` must say of a cell's run. Every one exits 0 with a
/// `bit-exact:` verdict: nothing the log holds may replay differently (exit 1), and no
/// controller of the matrix is a program of one's own (exit 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayExpected {
    /// The whole flight, its truth digest the plant's: no `partial:` line.
    BitExact,
    /// As far as the log goes, which is short of the flight: a `partial:` line.
    Partial,
    /// Up to the hole the monitor left: `partial:`, ending after the fault's tick (every
    /// sample before it was received) and before the flight's end.
    PartialAtTheHole,
    /// Up to the loss: `partial:` when the plant gave no report, whole when it did.
    ToTheLoss,
}

impl ReplayExpected {
    /// In words, for the reasons a trial failed.
    pub fn describe(self) -> &'static str {
        match self {
            ReplayExpected::BitExact => "bit-exact over the whole flight",
            ReplayExpected::Partial => "bit-exact as far as the log goes, partial",
            ReplayExpected::PartialAtTheHole => "bit-exact up to the monitor's hole, partial",
            ReplayExpected::ToTheLoss => "bit-exact up to the loss",
        }
    }
}

/// One cell of the matrix: a fault as `--fault` takes it, and what it must lead to.
#[derive(Debug, Clone, Copy)]
pub struct Cell {
    pub role: FaultRole,
    pub action: &'static str,
    pub duration: Option<&'static str>,
    pub expected: Expected,
}

/// The matrix: every role with every action it takes (the supervisor can only be killed; only
/// controllers send non-finite commands).
pub const MATRIX: [Cell; 18] = {
    use Expected::*;
    use FaultRole::*;
    const fn cell(role: FaultRole, action: &'static str, duration: Option<&'static str>, expected: Expected) -> Cell {
        Cell { role, action, duration, expected }
    }
    [
        cell(Plant, "kill", None, Lost),
        cell(Plant, "stop", Some("50ms"), Completes),
        cell(Plant, "stall", Some("3ms"), Completes),
        cell(Observer, "kill", None, Lost),
        cell(Observer, "stop", Some("50ms"), Completes),
        cell(Observer, "stall", Some("3ms"), Completes),
        cell(Controller, "kill", None, FailsOver),
        cell(Controller, "stop", Some("50ms"), FailsOver),
        cell(Controller, "stall", Some("3ms"), CompletesMaybeFailingOver),
        cell(Controller, "nan", None, FailsOver),
        cell(Standby, "kill", None, Completes),
        cell(Standby, "stop", Some("50ms"), Completes),
        cell(Standby, "stall", Some("3ms"), Completes),
        cell(Standby, "nan", None, Completes),
        cell(Monitor, "kill", None, MonitorRestarted),
        // 1.3 s at 1 kHz is more than the monitor's 1,024-sample buffers hold.
        cell(Monitor, "stop", Some("1.3s"), MonitorLostSamples),
        cell(Monitor, "stall", Some("3ms"), Completes),
        cell(Supervisor, "kill", None, SupervisorGone),
    ]
};

impl Cell {
    /// The `--fault` argument.
    pub fn flag(&self) -> String {
        let mut flag = format!("{FAULT_AT}:{}:{}", self.action, self.role.name());
        if let Some(duration) = self.duration {
            flag = format!("{flag}:{duration}");
        }
        flag
    }

    /// The cell's name: `controller kill`, `observer stop 50ms`.
    pub fn name(&self) -> String {
        let mut name = format!("{} {}", self.role.name(), self.action);
        if let Some(duration) = self.duration {
            name = format!("{name} {duration}");
        }
        name
    }
}

/// What one trial did.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    pub run_id: String,
    pub seed: u64,
    /// The `kestrel fly` exit code, or the signal that ended it.
    pub exit: String,
    /// The flight's outcome (None: no report).
    pub outcome: Option<Outcome>,
    /// The documented outcome was met.
    pub met: bool,
    /// Why not, if it was not.
    pub why_not: Option<String>,
    /// Ticks from the injection to the failover, if there was one.
    pub ticks_to_failover: Option<u64>,
    /// The plant's misses.
    pub misses: Option<u64>,
    /// Files the run held in `/dev/shm` and under its iceoryx2 root once `kestrel fly` ended.
    pub left_at_exit: usize,
    /// The same after `kestrel clean` (only a killed supervisor leaves something for it).
    pub left_after_clean: usize,
    /// Every flight log of the run reads back (up to its last whole chunk).
    pub record_readable: bool,
    /// The monitor's truth and command digests equal the plant's (None: one of them gave no
    /// report).
    pub digests_equal: Option<bool>,
    /// Samples of the plant's own topics (`sensors`, `truth`) the monitor's report counts as
    /// lost (None: no monitor report).
    pub monitor_lost: Option<u64>,
    /// What `kestrel replay` made of the run directory.
    pub replay: Replayed,
}

/// What `kestrel replay RUN_DIR` said.
#[derive(Debug, Clone, Serialize)]
pub struct Replayed {
    /// Its exit code, or the signal that ended it.
    pub exit: String,
    /// Ticks it replayed (its `replayed N ticks` line).
    pub ticks: Option<u64>,
    /// Its `partial:` line, when the log does not let the whole flight replay.
    pub partial: Option<String>,
    /// Its verdict: the `bit-exact:` line, or the error it ended with.
    pub verdict: String,
}

impl Replayed {
    /// `kestrel replay`'s status and output, read by the lines the README documents for it:
    /// `partial: ...`, `replayed N ticks ...`, `bit-exact: ...`, or `error: ...` on stderr.
    fn parse(status: ExitStatus, stdout: &str, stderr: &str) -> Self {
        let line = |prefix: &str| stdout.lines().find(|l| l.starts_with(prefix)).map(str::to_string);
        let ticks = line("replayed ").and_then(|l| l.split_whitespace().nth(1)?.parse().ok());
        let verdict = line("bit-exact:")
            .or_else(|| stderr.lines().rev().find(|l| !l.trim().is_empty()).map(str::to_string))
            .unwrap_or_else(|| "(no verdict)".into());
        Replayed { exit: describe_exit(status), ticks, partial: line("partial:"), verdict }
    }

    /// `bit-exact`, `partial` or the exit of a replay that failed: the table's word for it.
    fn kind(&self) -> String {
        match (self.exit.as_str(), &self.partial) {
            ("exit 0", None) => "bit-exact".into(),
            ("exit 0", Some(_)) => "partial".into(),
            (exit, _) => exit.into(),
        }
    }
}

/// A cell's trials.
#[derive(Debug, Clone, Serialize)]
pub struct CellReport {
    pub fault: String,
    pub flag: String,
    pub expected: Expected,
    pub documented: &'static str,
    /// What `kestrel replay` must say of each trial's run.
    pub replay_expected: ReplayExpected,
    pub trials: Vec<Trial>,
}

impl CellReport {
    fn met(&self) -> usize {
        self.trials.iter().filter(|t| t.met).count()
    }
}

/// `faults.json`.
#[derive(Debug, Clone, Serialize)]
pub struct FaultMatrix {
    pub command: String,
    pub started_unix_s: u64,
    pub flight_seconds: f64,
    pub fault_at: &'static str,
    pub trials_per_cell: u32,
    pub cells: Vec<CellReport>,
    /// Every trial of every cell met its documented outcome.
    pub all_met: bool,
}

/// Run the matrix, `trials` times each, into `out`: print the table and write `faults.json`.
/// Fails (after writing both) if a cell missed its documented outcome.
pub fn run(trials: u32, priority: Option<&str>, out: &Path) -> anyhow::Result<()> {
    if !(1..=100).contains(&trials) {
        return Err(crate::exit::failure(Exit::BadInput, format!("--trials {trials}: expected 1 to 100")));
    }
    let executable =
        std::env::current_exe().context("cannot find the kestrel executable").map_err(|e| crate::exit::with_exit(e, Exit::Failed))?;
    let flights = out.join("fault-flights");
    std::fs::create_dir_all(&flights).with_context(|| format!("cannot create {}", flights.display()))?;
    let started_unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    say!(
        "kestrel bench --faults: {} faults x {trials} trials, {FLIGHT_SECONDS} s realtime flights with --standby pd, the fault at {FAULT_AT}, into {}",
        MATRIX.len(),
        out.display()
    );
    let mut cells = Vec::new();
    for cell in MATRIX {
        let mut report = CellReport {
            fault: cell.name(),
            flag: cell.flag(),
            expected: cell.expected,
            documented: cell.expected.describe(),
            replay_expected: cell.expected.replay(),
            trials: Vec::new(),
        };
        for trial in 0..trials {
            let seed = u64::from(trial) + 1;
            let dir = flights.join(format!("{}-{}-{seed}", cell.role.name(), cell.action));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
            let result = run_trial(&executable, &cell, seed, priority, &dir)?;
            say!(
                "  {:<24} trial {seed}: {} ({}){}",
                report.fault,
                if result.met { "as documented" } else { "NOT as documented" },
                result.exit,
                result.why_not.as_deref().map(|w| format!(": {w}")).unwrap_or_default()
            );
            report.trials.push(result);
        }
        cells.push(report);
    }
    let all_met = cells.iter().all(|c| c.met() == c.trials.len());
    let matrix = FaultMatrix {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        started_unix_s,
        flight_seconds: FLIGHT_SECONDS,
        fault_at: FAULT_AT,
        trials_per_cell: trials,
        cells,
        all_met,
    };
    let table = render(&matrix);
    say!("{table}");
    let path = out.join("faults.json");
    crate::flight::write_atomically(&path, serde_json::to_string_pretty(&matrix)?.as_bytes())?;
    say!("wrote {}", path.display());
    if !all_met {
        return Err(crate::exit::failure(
            Exit::Failed,
            format!("a fault did not end as documented (the table above, and {})", path.display()),
        ));
    }
    Ok(())
}

/// One flight with `cell`'s fault, judged.
fn run_trial(executable: &Path, cell: &Cell, seed: u64, priority: Option<&str>, dir: &Path) -> anyhow::Result<Trial> {
    let mut command = Command::new(executable);
    command
        .args(["fly", "--duration", &FLIGHT_SECONDS.to_string(), "--seed", &seed.to_string(), "--standby", "pd"])
        .args(priority.map(|p| ["--priority", p]).into_iter().flatten())
        .args(["--fault", &cell.flag(), "--run-dir"])
        .arg(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("fly.stderr")).context("cannot create fly.stderr")?);
    let status = command.status().context("cannot run kestrel fly")?;
    let run_dir = single_run_dir(dir)?;
    let run_id = run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let report = FlightReport::read(&run_dir.join("report.json")).ok();
    if cell.role == FaultRole::Supervisor {
        // Its roles follow it (they watch for their parent's death).
        let deadline = Instant::now() + ORPHAN_PATIENCE;
        while !processes_of(&run_id).is_empty() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let orphans = processes_of(&run_id);
    let left_at_exit = files(&run_id);
    // `kestrel clean` keeps a run whose nodes still look alive (roles dying with their
    // supervisor, not yet reaped); it is cleaned once they are gone, so clean as a user would,
    // again, for as long as the roles were given to follow their supervisor.
    let deadline = Instant::now() + ORPHAN_PATIENCE;
    let mut left_after_clean = left_at_exit;
    while left_after_clean > 0 {
        Namespace::reclaim_dead_runs(false);
        left_after_clean = files(&run_id);
        if left_after_clean == 0 || Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let logs = flight_logs(&run_dir);
    let record_readable = !logs.is_empty() && logs.iter().all(|log| graph::flight_log::read(log).is_ok());
    let replay = run_replay(executable, &run_dir, dir)?;
    let fault_tick = report.as_ref().and_then(|r| r.faults.first()).map(|f| f.fault.tick);
    let failover = report.as_ref().and_then(|r| r.events.iter().find(|e| e.kind == EventKind::Failover)).map(|e| e.tick);
    let ticks_to_failover = failover.zip(fault_tick).map(|(f, t)| f.saturating_sub(t));
    let mut why_not = Vec::new();
    if !orphans.is_empty() {
        why_not.push(format!("processes left running: {orphans:?}"));
    }
    if left_after_clean > 0 {
        why_not.push(format!("{left_after_clean} files left in shared memory"));
    }
    if !record_readable {
        why_not.push("a flight log does not read back".into());
    }
    judge(cell.expected, status, report.as_ref(), failover.is_some(), &mut why_not);
    judge_record(cell.expected, report.as_ref(), &mut why_not);
    judge_replay(cell.expected.replay(), &replay, report.as_ref(), &mut why_not);
    if cell.expected != Expected::SupervisorGone && left_at_exit > 0 {
        why_not.push(format!("{left_at_exit} files left in shared memory at its end"));
    }
    Ok(Trial {
        run_id,
        seed,
        exit: describe_exit(status),
        outcome: report.as_ref().map(|r| r.outcome),
        met: why_not.is_empty(),
        why_not: (!why_not.is_empty()).then(|| why_not.join("; ")),
        ticks_to_failover,
        misses: report.as_ref().and_then(|r| r.plant.as_ref()).map(|p| p.misses),
        left_at_exit,
        left_after_clean,
        record_readable,
        digests_equal: report.as_ref().and_then(digests_equal),
        monitor_lost: report.as_ref().and_then(|r| r.monitor.as_ref()).map(|m| m.dropped.sensors + m.dropped.truth),
        replay,
    })
}

/// `kestrel replay RUN_DIR`, its output kept beside `fly.stderr` in `dir`.
fn run_replay(executable: &Path, run_dir: &Path, dir: &Path) -> anyhow::Result<Replayed> {
    let output = Command::new(executable).arg("replay").arg(run_dir).stdin(Stdio::null()).output().context("cannot run kestrel replay")?;
    for (name, text) in [("replay.stdout", &output.stdout), ("replay.stderr", &output.stderr)] {
        std::fs::write(dir.join(name), text).with_context(|| format!("cannot write {}", dir.join(name).display()))?;
    }
    Ok(Replayed::parse(output.status, &String::from_utf8_lossy(&output.stdout), &String::from_utf8_lossy(&output.stderr)))
}

/// Whether the monitor's truth and command digests are the plant's (None: nothing to compare).
fn digests_equal(report: &FlightReport) -> Option<bool> {
    let (plant, monitor) = (report.plant.as_ref()?, report.monitor.as_ref()?);
    Some(plant.truth_digest == monitor.truth_digest && plant.command_digest == monitor.command_digest)
}

/// The report's record against what is documented: a completed flight whose records are whole
/// has the monitor's digests equal to the plant's (a flight can complete with its log wrong,
/// and only the digests say so); a monitor that lost samples counts them (checked in
/// [`judge`], with the outcome).
fn judge_record(expected: Expected, report: Option<&FlightReport>, why_not: &mut Vec<String>) {
    if !expected.records_whole() {
        return;
    }
    let Some(report) = report else { return }; // `judge` says there is none
    let (Some(plant), Some(monitor)) = (report.plant.as_ref(), report.monitor.as_ref()) else {
        why_not.push(format!(
            "no digests to compare, documented: records whole (plant report {}, monitor report {})",
            if report.plant.is_some() { "present" } else { "absent" },
            if report.monitor.is_some() { "present" } else { "absent" }
        ));
        return;
    };
    if plant.truth_digest != monitor.truth_digest {
        why_not.push(format!("truth digest: monitor {}, plant {}", monitor.truth_digest, plant.truth_digest));
    }
    if plant.command_digest != monitor.command_digest {
        why_not.push(format!("command digest: monitor {}, plant {}", monitor.command_digest, plant.command_digest));
    }
    let lost = monitor.dropped.sensors + monitor.dropped.truth;
    if lost > 0 {
        why_not.push(format!("the monitor lost {lost} samples of the plant's, documented: records whole"));
    }
    if report.monitor_segments.len() != 1 {
        why_not.push(format!("{} monitor segments, documented: records whole (one)", report.monitor_segments.len()));
    }
}

/// The replay against what is documented for the cell.
fn judge_replay(expected: ReplayExpected, replayed: &Replayed, report: Option<&FlightReport>, why_not: &mut Vec<String>) {
    let documented = expected.describe();
    if replayed.exit != "exit 0" || !replayed.verdict.starts_with("bit-exact:") {
        why_not.push(format!("kestrel replay: {}: {}, documented: {documented}", replayed.exit, replayed.verdict));
        return;
    }
    let flown = report.and_then(|r| r.plant.as_ref()).map(|p| p.ticks);
    match (expected, &replayed.partial) {
        (ReplayExpected::BitExact, Some(partial)) => why_not.push(format!("kestrel replay: {partial}, documented: {documented}")),
        (ReplayExpected::BitExact, None) if replayed.ticks.is_none() || replayed.ticks != flown => why_not.push(format!(
            "kestrel replay replayed {} of the {} ticks flown, documented: {documented}",
            or_unknown(replayed.ticks),
            or_unknown(flown)
        )),
        (ReplayExpected::Partial | ReplayExpected::PartialAtTheHole, None) => {
            why_not.push(format!("kestrel replay: whole ({}), documented: {documented}", replayed.verdict))
        }
        (ReplayExpected::PartialAtTheHole, Some(partial)) => {
            // The monitor fell behind at the fault: every sample before it was received, and
            // the hole is before the flight's end.
            let fault_tick = report.and_then(|r| r.faults.first()).map(|f| f.fault.tick);
            let at_the_hole =
                matches!((replayed.ticks, fault_tick, flown), (Some(ticks), Some(fault), Some(flown)) if fault <= ticks && ticks < flown);
            if !at_the_hole {
                why_not.push(format!(
                    "kestrel replay: {partial} after {} ticks, documented: the hole after the fault's tick {} and before the flight's {}",
                    or_unknown(replayed.ticks),
                    or_unknown(fault_tick),
                    or_unknown(flown)
                ));
            }
        }
        _ => {}
    }
}

fn or_unknown(n: Option<u64>) -> String {
    n.map_or_else(|| "?".into(), |n| n.to_string())
}

/// Compare a trial with what is documented for it, saying what differs.
fn judge(expected: Expected, status: ExitStatus, report: Option<&FlightReport>, failed_over: bool, why_not: &mut Vec<String>) {
    use std::os::unix::process::ExitStatusExt;
    let want = |outcome: Outcome, why_not: &mut Vec<String>| {
        let Some(report) = report else {
            why_not.push("no report.json".into());
            return;
        };
        if report.outcome != outcome {
            why_not.push(format!("outcome {:?}, documented {outcome:?}", report.outcome));
        }
        let code = i32::from(outcome.exit_status().code());
        if status.code() != Some(code) {
            why_not.push(format!("exit {}, documented {code}", describe_exit(status)));
        }
    };
    match expected {
        Expected::Completes => {
            want(Outcome::Completed, why_not);
            if failed_over {
                why_not.push("failed over, documented: the active controller stays".into());
            }
        }
        Expected::FailsOver => {
            want(Outcome::Completed, why_not);
            if !failed_over {
                why_not.push("no failover".into());
            }
        }
        Expected::CompletesMaybeFailingOver => want(Outcome::Completed, why_not),
        Expected::MonitorRestarted => {
            want(Outcome::RecordsIncomplete, why_not);
            if report.is_some_and(|r| r.monitor_segments.len() < 2) {
                why_not.push("the monitor was not restarted".into());
            }
        }
        Expected::MonitorLostSamples => {
            want(Outcome::RecordsIncomplete, why_not);
            let lost = report.and_then(|r| r.monitor.as_ref()).map(|m| m.dropped.sensors + m.dropped.truth);
            if lost.is_none_or(|n| n == 0) {
                why_not.push(format!("the monitor's report counts no lost sample of the plant's ({lost:?})"));
            }
        }
        Expected::Lost => want(Outcome::LostProcess, why_not),
        Expected::SupervisorGone => {
            if status.signal() != Some(libc::SIGKILL) {
                why_not.push(format!("kestrel fly ended with {}, documented: killed", describe_exit(status)));
            }
        }
    }
}

fn describe_exit(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit {code}"),
        (None, Some(signal)) => format!("signal {signal}"),
        _ => status.to_string(),
    }
}

/// The one run directory `kestrel fly` made in `dir`.
fn single_run_dir(dir: &Path) -> anyhow::Result<PathBuf> {
    let runs: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path())
        .collect();
    match &runs[..] {
        [run] => Ok(run.clone()),
        _ => bail!("kestrel fly made no run directory in {} (see its fly.stderr)", dir.display()),
    }
}

/// The run's flight logs (`flight.mcap`, and `flight-N.mcap` of restarted monitors).
fn flight_logs(run_dir: &Path) -> Vec<PathBuf> {
    let mut logs: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.extension().is_some_and(|x| x == "mcap") && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("flight"))
                })
                .collect()
        })
        .unwrap_or_default();
    logs.sort();
    logs
}

/// Files the run holds in `/dev/shm` and under its iceoryx2 root.
fn files(run_id: &str) -> usize {
    let left = Namespace::left_behind(run_id);
    left.shm_files + left.root_files
}

/// Processes whose command line names the run.
fn processes_of(run_id: &str) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir("/proc") else { return Vec::new() };
    entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|cmdline| cmdline.split(|b| *b == 0).any(|arg| arg == run_id.as_bytes()))
        })
        .collect()
}

/// The table: one row a fault.
fn render(matrix: &FaultMatrix) -> String {
    let mut text = format!(
        "\nfault matrix: {} trials each, {} s realtime flights, fault at {}\n",
        matrix.trials_per_cell, matrix.flight_seconds, matrix.fault_at
    );
    text += &format!(
        "  {:<24} {:>6}  {:>9}  {:>17}  {:>9}  {:>6}  {:>8}  {:>11}  {:>6}  {:<10}  {:<12}  {}\n",
        "fault",
        "trials",
        "as doc'd",
        "ticks to failover",
        "misses",
        "leaked",
        "readable",
        "digests",
        "lost",
        "replay",
        "exit",
        "documented"
    );
    for cell in &matrix.cells {
        let n = cell.trials.len();
        let failovers: Vec<u64> = cell.trials.iter().filter_map(|t| t.ticks_to_failover).collect();
        let failover = match (failovers.iter().min(), failovers.iter().max()) {
            (Some(lo), Some(hi)) if lo == hi => format!("{lo} ({}/{n})", failovers.len()),
            (Some(lo), Some(hi)) => format!("{lo}-{hi} ({}/{n})", failovers.len()),
            _ => "—".into(),
        };
        let misses: Vec<u64> = cell.trials.iter().filter_map(|t| t.misses).collect();
        let misses = match (misses.iter().min(), misses.iter().max()) {
            (Some(lo), Some(hi)) => format!("{lo}-{hi}"),
            _ => "—".into(),
        };
        let leaked: usize = cell.trials.iter().map(|t| t.left_after_clean).sum();
        let readable = cell.trials.iter().filter(|t| t.record_readable).count();
        let compared = cell.trials.iter().filter(|t| t.digests_equal.is_some()).count();
        let equal = cell.trials.iter().filter(|t| t.digests_equal == Some(true)).count();
        // In words, not a fraction: a monitor that lost samples is documented to differ.
        let digests = match (compared, equal) {
            (0, _) => "—".to_string(),
            (c, e) if c == e => "equal".into(),
            (_, 0) => "differ".into(),
            (c, e) => format!("{e}/{c} equal"),
        };
        let lost: Vec<u64> = cell.trials.iter().filter_map(|t| t.monitor_lost).collect();
        let lost = match (lost.iter().min(), lost.iter().max()) {
            (Some(lo), Some(hi)) if lo == hi => lo.to_string(),
            (Some(lo), Some(hi)) => format!("{lo}-{hi}"),
            _ => "—".into(),
        };
        let replays = distinct(cell.trials.iter().map(|t| t.replay.kind()));
        let exits = distinct(cell.trials.iter().map(|t| t.exit.clone()));
        text += &format!(
            "  {:<24} {:>6}  {:>9}  {:>17}  {:>9}  {:>6}  {:>8}  {:>11}  {:>6}  {:<10}  {:<12}  {}\n",
            cell.fault,
            n,
            format!("{}/{n}", cell.met()),
            failover,
            misses,
            leaked,
            format!("{readable}/{n}"),
            digests,
            lost,
            replays,
            exits,
            cell.documented
        );
    }
    text += "  (ticks to failover: from the injection's tick; leaked: files left once the flight and `kestrel clean` ended;\n";
    text += "   digests: the monitor's truth and command digests against the plant's, where both reported;\n";
    text += "   lost: samples of the plant's the monitor's report counts as lost; replay: what `kestrel replay` said of the run)\n";
    let failed: Vec<String> = matrix
        .cells
        .iter()
        .flat_map(|cell| {
            cell.trials.iter().filter(|t| !t.met).map(move |t| {
                format!("  {} trial {} ({}): {}\n", cell.fault, t.seed, t.run_id, t.why_not.as_deref().unwrap_or("(no reason)"))
            })
        })
        .collect();
    if !failed.is_empty() {
        text += "\nnot as documented:\n";
        text += &failed.concat();
    }
    text
}

/// The distinct values, sorted, comma-separated.
fn distinct(values: impl Iterator<Item = String>) -> String {
    let mut values: Vec<String> = values.collect();
    values.sort_unstable();
    values.dedup();
    values.join(", ")
}

#[cfg(test)]
mod tests {
    use std::os::unix::process::ExitStatusExt;

    use super::*;

    fn replayed(code: i32, stdout: &str, stderr: &str) -> Replayed {
        Replayed::parse(ExitStatus::from_raw(code << 8), stdout, stderr)
    }

    fn reasons(expected: ReplayExpected, replayed: &Replayed) -> Vec<String> {
        let mut why_not = Vec::new();
        judge_replay(expected, replayed, None, &mut why_not);
        why_not
    }

    #[test]
    fn the_replay_is_read_by_its_documented_lines() {
        let whole = replayed(0, "replayed 3000 ticks in 2.1 ms (1396970 ticks/s), after 10.3 ms reading and checking the log\nbit-exact: truth digest abd31d820c2d3828 equals the flight's (3000 ticks)\n", "");
        assert_eq!((whole.exit.as_str(), whole.ticks, whole.partial.as_deref()), ("exit 0", Some(3000), None));
        assert_eq!(whole.kind(), "bit-exact");
        let partial = replayed(
            0,
            "partial: the log has no truth of tick 2526 (the monitor lost it: a hole in the record)\nreplayed 2526 ticks in 1.9 ms\nbit-exact: the 2526 ticks the log holds replay to the logged truth\n",
            "",
        );
        assert_eq!(partial.ticks, Some(2526));
        assert_eq!(partial.kind(), "partial");
        let differs = replayed(
            1,
            "replayed 3000 ticks in 7.4 ms\n",
            "error: DIFFERS from the flight at tick 1: only one run has the truth of tick 1\n",
        );
        assert_eq!(differs.verdict, "error: DIFFERS from the flight at tick 1: only one run has the truth of tick 1");
        assert_eq!(differs.kind(), "exit 1");
    }

    #[test]
    fn a_replay_that_differs_or_takes_commands_from_the_log_fails_every_cell() {
        let differs = replayed(1, "replayed 3000 ticks\n", "error: DIFFERS from the flight at tick 7: truth x\n");
        let not_rerun = replayed(6, "replayed 3000 ticks\nbit-exact: truth digest d equals the flight's (3000 ticks), with the commands of generation 1 (exec p) taken from the log\n", "error: not re-run\n");
        for expected in [ReplayExpected::BitExact, ReplayExpected::Partial, ReplayExpected::PartialAtTheHole, ReplayExpected::ToTheLoss] {
            let why = reasons(expected, &differs);
            assert!(why.len() == 1 && why[0].contains("exit 1") && why[0].contains("tick 7"), "{expected:?}: {why:?}");
            let why = reasons(expected, &not_rerun);
            assert!(why.len() == 1 && why[0].contains("exit 6"), "{expected:?}: {why:?}");
        }
    }

    #[test]
    fn whole_and_partial_replays_are_told_apart() {
        let partial =
            replayed(0, "partial: the log ends at tick 999 (x)\nreplayed 1000 ticks\nbit-exact: the 1000 ticks the log holds replay\n", "");
        let whole = replayed(0, "replayed 1513 ticks\nbit-exact: truth digest d equals the flight's (1513 ticks)\n", "");
        assert!(reasons(ReplayExpected::Partial, &partial).is_empty());
        assert!(reasons(ReplayExpected::ToTheLoss, &partial).is_empty());
        assert!(reasons(ReplayExpected::ToTheLoss, &whole).is_empty());
        assert!(reasons(ReplayExpected::BitExact, &partial)[0].contains("partial: the log ends at tick 999"));
        assert!(reasons(ReplayExpected::Partial, &whole)[0].contains("whole"));
        // Without the report, neither the flight's ticks nor the fault's tick are known: the
        // replay cannot be shown to cover the flight, or to end at the hole.
        assert_eq!(reasons(ReplayExpected::BitExact, &whole).len(), 1);
        assert_eq!(reasons(ReplayExpected::PartialAtTheHole, &partial).len(), 1);
    }

    #[test]
    fn every_cell_has_a_documented_replay_and_only_completed_cells_whole_records() {
        for cell in MATRIX {
            let whole = cell.expected.records_whole();
            assert_eq!(whole, cell.expected.replay() == ReplayExpected::BitExact, "{}", cell.name());
        }
        let stop = MATRIX.iter().find(|c| c.role == FaultRole::Monitor && c.action == "stop").expect("the monitor-stop cell");
        assert_eq!(stop.expected.replay(), ReplayExpected::PartialAtTheHole);
    }
}
