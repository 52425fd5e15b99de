//! What each process of a flight holds while it flies: its resident memory (`VmRSS` and
//! `VmHWM` of `/proc/PID/status`) and its open descriptors (the entries of `/proc/PID/fd`),
//! read by the supervisor for every role process and itself (docs/architecture.md §8, "Memory
//! and descriptors"), and the judgement of whether they stayed flat.
//!
//! The supervisor reads them when the plant starts the clock, every [`SAMPLE_EVERY`] of wall
//! clock after it, and once at the end while every role still flies (in realtime a second of
//! ticks before the planned end; before it stops the clock on a signal or a loss). It is not a
//! real-time role: a reading is two small reads of `/proc` per process on the supervisor's own
//! core, never on a real-time path. Every reading goes to the run directory's `resources.csv` as it
//! is taken (the series); `report.json` holds each process's first, settled, last and largest
//! readings and its growth ([`ProcessResources`]).
//!
//! Flat means: from the process's *settled* reading (the first one [`WARM_UP`] or more after its
//! first) to its last, resident memory grew by at most [`FLAT.rss_growth_kib`](FlatBound) and
//! the descriptors not at all. The loop's per-tick path allocates nothing (the runtime's
//! `role_allocation` test), so that a leak on it of even 16 bytes a tick is 57 MiB an hour at
//! 1 kHz, far above the bound; what legitimately moves below it is page-sized: an allocator
//! keeping or returning a freed chunk, a stack touched a little deeper, the monitor's list of
//! missed ticks (8 bytes a miss: 1 MiB is 131,072 misses). A descriptor is never opened per
//! tick, so one more is a leak.

use std::time::Duration;

use serde::{Deserialize, Serialize};

/// How often the supervisor reads every process's memory and descriptors while the plant flies.
pub const SAMPLE_EVERY: Duration = Duration::from_secs(10);

/// How long after its first reading a process counts as warmed up: its buffers allocated, its
/// pages touched, its channels connected. Its first reading this long after or later is the
/// *settled* one its growth is measured from.
pub const WARM_UP: Duration = Duration::from_secs(10);

/// How far before the planned end the last reading is taken, at most: every role still flies
/// then. (A flight shorter than four of these takes it three quarters of the way.)
pub const END_SAMPLE_BEFORE: Duration = Duration::from_secs(1);

/// How much a process may grow, from its settled reading to its last, and still be flat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FlatBound {
    /// Resident memory (VmRSS), KiB.
    pub rss_growth_kib: i64,
    /// Open descriptors.
    pub fd_growth: i64,
}

/// The bound `kestrel bench --soak` judges by: 1 MiB of resident memory, no descriptor (the
/// module's documentation says why).
pub const FLAT: FlatBound = FlatBound { rss_growth_kib: 1024, fd_growth: 0 };

/// One reading of a process.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResourceSample {
    /// Seconds of wall clock since the plant started the clock.
    pub at_s: f64,
    /// The plant's tick when it was taken.
    pub tick: u64,
    /// Resident memory, KiB (VmRSS).
    pub rss_kib: u64,
    /// The most resident memory so far, KiB (VmHWM).
    pub hwm_kib: u64,
    /// Open file descriptors.
    pub fds: u64,
}

/// A process's memory and descriptors over the flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessResources {
    /// The process in words: `plant`, `observer`, `controller 1 (active)`, `monitor`,
    /// `monitor 2` (a replacement), `supervisor`.
    pub process: String,
    /// Its role (`supervisor` for the supervisor).
    pub role: String,
    /// A controller's generation.
    pub generation: Option<u64>,
    /// Its process id.
    pub pid: u32,
    /// Readings taken.
    pub samples: u64,
    /// The first reading.
    pub first: Option<ResourceSample>,
    /// The first reading [`WARM_UP`] or more after the first: where growth is measured from.
    pub settled: Option<ResourceSample>,
    /// The last reading.
    pub last: Option<ResourceSample>,
    /// The most resident memory of any reading, KiB.
    pub max_rss_kib: u64,
    /// The most descriptors of any reading.
    pub max_fds: u64,
    /// Resident memory of the last reading less the settled one's, KiB.
    pub rss_growth_kib: Option<i64>,
    /// Descriptors of the last reading less the settled one's.
    pub fd_growth: Option<i64>,
    /// Why the last reading that failed could not be taken, with the number of failures.
    pub unreadable: Option<String>,
}

impl ProcessResources {
    /// A process not read yet.
    pub fn new(process: impl Into<String>, role: impl Into<String>, generation: Option<u64>, pid: u32) -> Self {
        Self {
            process: process.into(),
            role: role.into(),
            generation,
            pid,
            samples: 0,
            first: None,
            settled: None,
            last: None,
            max_rss_kib: 0,
            max_fds: 0,
            rss_growth_kib: None,
            fd_growth: None,
            unreadable: None,
        }
    }

    /// Take in a reading, the latest.
    pub fn record(&mut self, sample: ResourceSample) {
        self.samples += 1;
        let first = *self.first.get_or_insert(sample);
        if self.settled.is_none() && sample.at_s - first.at_s >= WARM_UP.as_secs_f64() {
            self.settled = Some(sample);
        }
        self.last = Some(sample);
        self.max_rss_kib = self.max_rss_kib.max(sample.rss_kib);
        self.max_fds = self.max_fds.max(sample.fds);
        if let Some(settled) = self.settled {
            self.rss_growth_kib = Some(sample.rss_kib as i64 - settled.rss_kib as i64);
            self.fd_growth = Some(sample.fds as i64 - settled.fds as i64);
        }
    }

    /// A reading of a live process failed.
    pub fn record_failure(&mut self, why: &str) {
        let failures = self.unreadable.as_deref().and_then(|u| u.split(' ').next()?.parse::<u64>().ok()).unwrap_or(0) + 1;
        self.unreadable = Some(format!("{failures} readings failed, the last: {why}"));
    }

    /// Whether it stayed within `bound` from its settled reading to its last.
    pub fn judge(&self, bound: &FlatBound) -> Judgement {
        let judged = |flatness, why: String| Judgement { process: self.process.clone(), pid: self.pid, flatness, why };
        let (Some(settled), Some(last)) = (self.settled, self.last) else {
            let why = match (&self.first, &self.unreadable) {
                (None, Some(unreadable)) => format!("never read: {unreadable}"),
                (None, None) => "never read".to_string(),
                (Some(first), _) => format!(
                    "read for {:.1} s only, less than the {} s warm-up",
                    self.last.map_or(0.0, |l| l.at_s - first.at_s),
                    WARM_UP.as_secs()
                ),
            };
            return judged(Flatness::NotJudged, why);
        };
        let (rss, fds) = (last.rss_kib as i64 - settled.rss_kib as i64, last.fds as i64 - settled.fds as i64);
        let hours = (last.at_s - settled.at_s) / 3600.0;
        let rate = if hours > 0.0 { format!(", {} KiB an hour", signed((rss as f64 / hours).round() as i64)) } else { String::new() };
        let over = format!(
            "from {:.0} s to {:.0} s: resident memory {} KiB ({} -> {} KiB{rate}), descriptors {} ({} -> {})",
            settled.at_s,
            last.at_s,
            signed(rss),
            settled.rss_kib,
            last.rss_kib,
            signed(fds),
            settled.fds,
            last.fds
        );
        let mut grew = Vec::new();
        if rss > bound.rss_growth_kib {
            grew.push(format!("resident memory grew by more than {} KiB", bound.rss_growth_kib));
        }
        if fds > bound.fd_growth {
            grew.push(match bound.fd_growth {
                0 => "it holds more descriptors".to_string(),
                n => format!("descriptors grew by more than {n}"),
            });
        }
        match grew.is_empty() {
            true => judged(Flatness::Flat, over),
            false => judged(Flatness::Grew, format!("{}: {over}", grew.join(" and "))),
        }
    }
}

/// A number with its sign (`+12`, `-3`, `0`).
pub fn signed(n: i64) -> String {
    if n > 0 {
        format!("+{n}")
    } else {
        n.to_string()
    }
}

/// What a process's readings say.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Flatness {
    /// Within the bound.
    Flat,
    /// Past the bound.
    Grew,
    /// Not read long enough (or at all) to tell.
    NotJudged,
}

/// A process's judgement, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Judgement {
    /// The process in words, as in [`ProcessResources::process`].
    pub process: String,
    /// Its process id.
    pub pid: u32,
    /// What its readings say.
    pub flatness: Flatness,
    /// The growth measured and over which interval, or why it could not be judged.
    pub why: String,
}

/// Every process's judgement, in the order given.
pub fn judge_all(processes: &[ProcessResources], bound: &FlatBound) -> Vec<Judgement> {
    processes.iter().map(|p| p.judge(bound)).collect()
}

/// A reading of a process, as `/proc` gives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reading {
    /// VmRSS, KiB.
    pub rss_kib: u64,
    /// VmHWM, KiB.
    pub hwm_kib: u64,
    /// Entries of `/proc/PID/fd`.
    pub fds: u64,
}

/// Why a process could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReadError {
    /// It has ended (gone from `/proc`, or a zombie not yet reaped): nothing to read, and
    /// nothing wrong.
    Ended,
    /// Its files could not be read, or did not say what they should.
    Unreadable(String),
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Ended => write!(f, "the process has ended"),
            ReadError::Unreadable(why) => write!(f, "{why}"),
        }
    }
}

impl std::error::Error for ReadError {}

/// Read process `pid`'s resident memory and open descriptors.
pub fn read(pid: u32) -> Result<Reading, ReadError> {
    let gone = |e: &std::io::Error| e.kind() == std::io::ErrorKind::NotFound || e.raw_os_error() == Some(libc::ESRCH);
    let status_path = format!("/proc/{pid}/status");
    let status = std::fs::read_to_string(&status_path).map_err(|e| match gone(&e) {
        true => ReadError::Ended,
        false => ReadError::Unreadable(format!("cannot read {status_path}: {e}")),
    })?;
    let field = |name: &str| status.lines().find_map(|l| l.strip_prefix(name)).map(str::trim);
    // A zombie keeps its status, without its memory.
    if field("State:").is_some_and(|s| s.starts_with('Z') || s.starts_with('X')) {
        return Err(ReadError::Ended);
    }
    let kib = |name: &str| -> Result<u64, ReadError> {
        let value = field(name).ok_or_else(|| ReadError::Unreadable(format!("{status_path} has no {name}")))?;
        value
            .strip_suffix("kB")
            .and_then(|v| v.trim().parse().ok())
            .ok_or_else(|| ReadError::Unreadable(format!("{status_path}: {name} {value:?} is not a size in kB")))
    };
    let (rss_kib, hwm_kib) = (kib("VmRSS:")?, kib("VmHWM:")?);
    let fd_path = format!("/proc/{pid}/fd");
    let entries = std::fs::read_dir(&fd_path).map_err(|e| match gone(&e) {
        true => ReadError::Ended,
        false => ReadError::Unreadable(format!("cannot list {fd_path}: {e}")),
    })?;
    let mut fds = 0;
    for entry in entries {
        entry.map_err(|e| ReadError::Unreadable(format!("cannot list {fd_path}: {e}")))?;
        fds += 1;
    }
    Ok(Reading { rss_kib, hwm_kib, fds })
}

/// A process for the supervisor to read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Subject {
    /// The process in words ([`ProcessResources::process`]).
    pub process: String,
    /// Its role.
    pub role: &'static str,
    /// A controller's generation.
    pub generation: Option<u64>,
    /// Its process id.
    pub pid: u32,
}

/// The name of the file in the run directory that holds every reading, one row per process
/// per reading: [`CSV_HEADER`].
pub const CSV_FILE: &str = "resources.csv";

/// The columns of [`CSV_FILE`].
pub const CSV_HEADER: [&str; 8] = ["at_s", "tick", "process", "role", "pid", "rss_kib", "hwm_kib", "fds"];

/// The supervisor's readings of its flight's processes, and when the next is due.
#[derive(Debug, Default)]
pub(crate) struct ResourceLog {
    /// Every reading as it is taken, a row per process ([`CSV_FILE`]): the series behind the
    /// summary, written as it goes so that the supervisor holds none of it. None until the
    /// first reading, and after a write failed.
    csv: Option<csv::Writer<std::fs::File>>,
    /// When the first reading was taken (the plant started the clock).
    started: Option<std::time::Instant>,
    /// When the next periodic reading is due: on a fixed cadence from the first, whatever
    /// reading came between.
    next_at: Option<std::time::Instant>,
    /// The end reading is taken: no more after it.
    ended: bool,
    processes: Vec<ProcessResources>,
}

impl ResourceLog {
    /// Read every one of `subjects` now, at the plant's `tick`, and add the readings to
    /// `run_dir`'s [`CSV_FILE`]; `end`: the last reading. The error to tell, once, if the file
    /// cannot be written (the readings go on into the report).
    pub(crate) fn take(
        &mut self,
        now: std::time::Instant,
        tick: u64,
        subjects: &[Subject],
        end: bool,
        run_dir: &std::path::Path,
    ) -> Option<String> {
        if self.ended {
            return None;
        }
        self.ended = end;
        let mut told = None;
        if self.started.is_none() {
            let path = run_dir.join(CSV_FILE);
            let made = csv::Writer::from_path(&path).and_then(|mut w| w.write_record(CSV_HEADER).map(|()| w));
            match made {
                Ok(writer) => self.csv = Some(writer),
                Err(e) => told = Some(format!("cannot write {}: {e}", path.display())),
            }
        }
        let started = *self.started.get_or_insert(now);
        let elapsed = now.duration_since(started);
        let periods = (elapsed.as_secs_f64() / SAMPLE_EVERY.as_secs_f64()).floor() as u32 + 1;
        self.next_at = Some(started + SAMPLE_EVERY * periods);
        let at_s = elapsed.as_secs_f64();
        for subject in subjects {
            let index = match self.processes.iter().position(|p| p.pid == subject.pid && p.process == subject.process) {
                Some(index) => index,
                None => {
                    self.processes.push(ProcessResources::new(&subject.process, subject.role, subject.generation, subject.pid));
                    self.processes.len() - 1
                }
            };
            let process = &mut self.processes[index];
            match read(subject.pid) {
                Ok(r) => {
                    process.record(ResourceSample { at_s, tick, rss_kib: r.rss_kib, hwm_kib: r.hwm_kib, fds: r.fds });
                    if let Some(writer) = &mut self.csv {
                        let row = [
                            format!("{at_s:.3}"),
                            tick.to_string(),
                            subject.process.clone(),
                            subject.role.to_string(),
                            subject.pid.to_string(),
                            r.rss_kib.to_string(),
                            r.hwm_kib.to_string(),
                            r.fds.to_string(),
                        ];
                        if let Err(e) = writer.write_record(&row) {
                            told.get_or_insert(format!("cannot write {}: {e}", run_dir.join(CSV_FILE).display()));
                            self.csv = None;
                        }
                    }
                }
                // Between its exit and its reaping: its last reading stands.
                Err(ReadError::Ended) => {}
                Err(ReadError::Unreadable(why)) => process.record_failure(&why),
            }
        }
        // Each reading whole in the file as soon as it is taken: a supervisor killed later
        // leaves the series up to it.
        if let Some(Err(e)) = self.csv.as_mut().map(|w| w.flush()) {
            told.get_or_insert(format!("cannot write {}: {e}", run_dir.join(CSV_FILE).display()));
            self.csv = None;
        }
        told
    }

    /// When the next periodic reading is due (None before the first and after the last).
    pub(crate) fn next_at(&self) -> Option<std::time::Instant> {
        self.next_at.filter(|_| !self.ended)
    }

    /// Whether the end reading is taken.
    pub(crate) fn ended(&self) -> bool {
        self.ended
    }

    /// Every process read, in report order: plant, observer, the controllers by generation,
    /// the monitors in the order started, the supervisor.
    pub(crate) fn into_processes(mut self) -> Vec<ProcessResources> {
        let rank = |role: &str| ["plant", "observer", "controller", "monitor", "supervisor"].iter().position(|r| *r == role).unwrap_or(5);
        self.processes.sort_by_key(|p| (rank(&p.role), p.generation));
        self.processes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(at_s: f64, rss_kib: u64, fds: u64) -> ResourceSample {
        ResourceSample { at_s, tick: (at_s * 1000.0) as u64, rss_kib, hwm_kib: rss_kib, fds }
    }

    #[test]
    fn this_process_reads_as_resident_with_descriptors() {
        let reading = read(std::process::id()).expect("this process is readable");
        assert!(reading.rss_kib > 0 && reading.hwm_kib >= reading.rss_kib, "{reading:?}");
        // stdin, stdout, stderr, and the listing's own.
        assert!(reading.fds >= 3, "{reading:?}");
        assert_eq!(read(u32::MAX), Err(ReadError::Ended), "a pid that cannot be is an ended process");
    }

    #[test]
    fn growth_is_measured_from_the_settled_reading() {
        let mut process = ProcessResources::new("plant", "plant", None, 7);
        process.record(sample(0.0, 4000, 20));
        process.record(sample(5.0, 6000, 24));
        assert_eq!((process.settled, process.rss_growth_kib), (None, None), "not yet warmed up");
        process.record(sample(10.0, 6100, 24));
        process.record(sample(20.0, 6200, 24));
        assert_eq!(process.settled.map(|s| s.at_s), Some(10.0));
        assert_eq!((process.rss_growth_kib, process.fd_growth), (Some(100), Some(0)));
        assert_eq!((process.max_rss_kib, process.max_fds, process.samples), (6200, 24, 4));
        process.record_failure("permission denied");
        process.record_failure("permission denied");
        assert_eq!(process.unreadable.as_deref(), Some("2 readings failed, the last: permission denied"));
    }
}
