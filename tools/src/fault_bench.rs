//! `kestrel bench --faults`: the fault matrix (README, "Faults"). Every (role, action) that
//! makes sense is injected `--trials` times into a short realtime flight with a standby, and
//! each trial is checked against the outcome the README documents for it: the flight's outcome
//! and exit status, the failover, the records, and what was left in shared memory.
//!
//! Each trial is its own `kestrel fly` process, not the flight library in this one: its exit
//! status is one of the results, and one of the faults kills the supervisor.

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
}

/// A cell's trials.
#[derive(Debug, Clone, Serialize)]
pub struct CellReport {
    pub fault: String,
    pub flag: String,
    pub expected: Expected,
    pub documented: &'static str,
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
    })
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
        "  {:<24} {:>6}  {:>9}  {:>17}  {:>9}  {:>6}  {:>8}  {:<12}  {}\n",
        "fault", "trials", "as doc'd", "ticks to failover", "misses", "leaked", "readable", "exit", "documented"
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
        let mut exits: Vec<&str> = cell.trials.iter().map(|t| t.exit.as_str()).collect();
        exits.sort_unstable();
        exits.dedup();
        text += &format!(
            "  {:<24} {:>6}  {:>9}  {:>17}  {:>9}  {:>6}  {:>8}  {:<12}  {}\n",
            cell.fault,
            n,
            format!("{}/{n}", cell.met()),
            failover,
            misses,
            leaked,
            format!("{readable}/{n}"),
            exits.join(", "),
            cell.documented
        );
    }
    text += "  (ticks to failover: from the injection's tick; leaked: files left once the flight and `kestrel clean` ended)\n";
    text
}
