//! One run directory read back ([`Run`]): its `report.json` (or what the flight log alone says),
//! its rebuilt figures, and whether the two agree.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use graph::flight_log::{self, FlightRecord, Partial};
use graph::metrics::TrackedErrors;
use runtime::ledger::{LedgerSummary, Percentiles, Stage};

use super::rebuild::{rebuild, PartialFigures, Rebuilt, RebuiltFigures};
use crate::flight::FlightReport;

/// One run directory, read back.
pub struct Run {
    pub name: String,
    pub report: FlightReport,
    pub config: String,
    pub flight: FlightRecord,
    pub rebuilt: Rebuilt,
    /// The flight log's path.
    pub log: PathBuf,
    /// The run has no `report.json` (its supervisor was killed, or the disk filled before it
    /// wrote it): `report` is what the flight log alone says, and nothing is compared.
    pub from_log_alone: bool,
}

/// Read a small text file of a run directory, refusing anything but a regular file (a FIFO
/// would block the reader, a device would be read without end).
fn read_text(path: &Path) -> anyhow::Result<String> {
    let meta = std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    if !meta.is_file() {
        bail!("cannot read {}: it is not a regular file", path.display());
    }
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

impl Run {
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let report_path = dir.join("report.json");
        let log = dir.join("flight.mcap");
        if !report_path.is_file() && !log.is_file() {
            bail!("cannot read {} nor {}: is {} a run directory of `kestrel fly`?", report_path.display(), log.display(), dir.display());
        }
        let flight = graph::replay::read_each_tick(&log)?;
        let from_log_alone = !report_path.is_file();
        let (report, config) = if from_log_alone {
            // The log carries what reproduces the flight: its run id, mode, seed, configuration
            // and every controller generation's program.
            let info = flight_log::FlightInfo::of(&flight).map_err(|e| anyhow::anyhow!("{}: {e}", log.display()))?.ok_or_else(|| {
                anyhow::anyhow!("{} has no report.json, and {} no flight record to rebuild one from", dir.display(), log.display())
            })?;
            (FlightReport::of_log(&info, &flight)?, info.config)
        } else {
            (FlightReport::read(&report_path)?, read_text(&dir.join("config.toml"))?)
        };
        if let Some(Partial { last_tick: None, offset, why }) = &flight.partial {
            bail!("the flight log {} holds no complete tick, nothing to rebuild ({why}; read up to byte offset {offset})", log.display());
        }
        let rebuilt = rebuild(&flight);
        let name = report.run_id.clone();
        Ok(Self { name, report, config, flight, rebuilt, log, from_log_alone })
    }

    /// `partial: ends at tick N (why ...)` for a partial flight log.
    pub fn partial_line(&self) -> Option<String> {
        let p = self.flight.partial.as_ref()?;
        let tick = p.last_tick.map_or("no tick".to_string(), |t| format!("tick {t}"));
        Some(format!("partial: ends at {tick} ({}; {} is read up to byte offset {})", p.why, self.log.display(), p.offset))
    }

    /// The run's figures as rebuilt, in the monitor report's layout.
    pub fn figures(&self) -> RebuiltFigures {
        let r = &self.rebuilt;
        let platform = r.platform_miss_ticks.len() as u64;
        let host = r.host_miss_ticks.len() as u64;
        let mut ledger = LedgerSummary::default();
        for (stage, h) in Stage::ALL.iter().zip(&r.histograms) {
            *ledger.get_mut(*stage) = Percentiles::of(h);
        }
        RebuiltFigures {
            ticks: r.ticks,
            tracking_rms: TrackedErrors::from_array(r.tracking.rms()),
            tracking_max: TrackedErrors::from_array(r.tracking.max()),
            saturation: r.tracking.saturation(),
            ledger,
            misses: r.miss_ticks.len() as u64,
            platform_misses: platform,
            host_misses: host,
            runtime_misses: r.miss_ticks.len() as u64 - platform - host,
            miss_ticks: r.miss_ticks.clone(),
            truth_digest: r.truth_digest.clone(),
            partial: self.flight.partial.as_ref().map(|p| PartialFigures { last_tick: p.last_tick, offset: p.offset, why: p.why.clone() }),
        }
    }

    /// The figures that differ from the run's own `report.json` (none: the records reproduce it).
    pub fn disagreements(&self) -> Vec<String> {
        let f = self.figures();
        let Some(m) = &self.report.monitor else { return vec!["monitor (report.json has no monitor report)".into()] };
        let checks = [
            ("ticks", f.ticks == m.ticks),
            ("tracking_rms", f.tracking_rms == m.tracking_rms),
            ("tracking_max", f.tracking_max == m.tracking_max),
            ("saturation", f.saturation == m.saturation),
            ("ledger", f.ledger == m.ledger),
            ("misses", f.misses == m.misses),
            ("platform_misses", f.platform_misses == m.platform_misses),
            ("host_misses", f.host_misses == m.host_misses),
            ("runtime_misses", f.runtime_misses == m.runtime_misses),
            ("miss_ticks", f.miss_ticks == m.miss_ticks),
            ("truth_digest", f.truth_digest == m.truth_digest),
        ];
        checks.iter().filter(|(_, equal)| !equal).map(|(key, _)| key.to_string()).collect()
    }

    /// The monitor's report as its flight log rebuilds it, for a flight whose monitor died
    /// before it reported (what the log cannot say — samples dropped, the command digest, the
    /// pid — is left empty).
    pub(super) fn log_monitor(&self) -> graph::monitor::MonitorReport {
        let f = self.figures();
        graph::monitor::MonitorReport {
            ticks: f.ticks,
            ledger: f.ledger,
            misses: f.misses,
            platform_misses: f.platform_misses,
            host_misses: f.host_misses,
            runtime_misses: f.runtime_misses,
            unexplained: Vec::new(),
            host_noise: Default::default(),
            miss_ticks: f.miss_ticks,
            dropped: Default::default(),
            tracking_rms: f.tracking_rms,
            tracking_max: f.tracking_max,
            saturation: f.saturation,
            truth_digest: f.truth_digest,
            command_digest: String::new(),
            segment: 1,
            first_tick: 0,
            stop_seen: false,
            record_error: None,
            slices: Vec::new(),
            pid: 0,
        }
    }

    /// `report.json` with its monitor figures replaced by the rebuilt ones.
    pub(super) fn rebuilt_report(&self) -> FlightReport {
        let mut report = self.report.clone();
        let f = self.figures();
        if let Some(m) = &mut report.monitor {
            m.ticks = f.ticks;
            m.tracking_rms = f.tracking_rms;
            m.tracking_max = f.tracking_max;
            m.saturation = f.saturation;
            m.ledger = f.ledger;
            m.misses = f.misses;
            m.platform_misses = f.platform_misses;
            m.host_misses = f.host_misses;
            m.runtime_misses = f.runtime_misses;
            m.miss_ticks = f.miss_ticks;
            m.truth_digest = f.truth_digest;
        }
        report
    }

    pub(super) fn title(&self) -> String {
        let r = &self.report;
        format!("{} {}, W20 = {} m/s, seed {} ({})", r.scenario, r.controller, r.wind, r.seed, r.mode.name())
    }
}

pub(super) fn agreement(run: &Run) -> String {
    if run.from_log_alone {
        let held = match &run.flight.partial {
            Some(p) => format!("the {} ticks the partial flight.mcap holds ({})", run.rebuilt.ticks, p.why),
            None => format!("the {} ticks of flight.mcap", run.rebuilt.ticks),
        };
        return format!(
            "no report.json (its supervisor did not write it: killed, or the disk was full): every figure is rebuilt from {held} alone; nothing is compared"
        );
    }
    if let Some(partial) = &run.flight.partial {
        return partial_agreement(run, partial);
    }
    let differ = run.disagreements();
    if differ.is_empty() {
        "figures rebuilt from flight.mcap (ticks, tracking, saturation, deadline ledger, misses, truth digest): equal to report.json".into()
    } else {
        format!("figures rebuilt from flight.mcap DIFFER from report.json in: {}", differ.join(", "))
    }
}

/// What a partial log's figures can be set against in `report.json`: the ticks it holds and
/// the misses among them; never the figures of the whole flight.
fn partial_agreement(run: &Run, partial: &Partial) -> String {
    let held = run.rebuilt.ticks;
    let last = partial.last_tick.unwrap_or(0);
    let prefix = format!(
        "figures rebuilt from the {held} ticks the partial flight.mcap holds (0 to {last}): a partial log cannot reproduce report.json, \
         so its tracking, saturation, deadline ledger and truth digest are of those ticks only and are not compared"
    );
    let Some(m) = &run.report.monitor else {
        return format!("{prefix}; report.json has no monitor report to set the rest against");
    };
    let flown = if held <= m.ticks {
        format!("report.json counts {} ticks", m.ticks)
    } else {
        format!("report.json counts only {} ticks, FEWER than the log holds", m.ticks)
    };
    let expected: Vec<u64> = m.miss_ticks.iter().copied().filter(|k| *k <= last).collect();
    let misses = if expected == run.rebuilt.miss_ticks {
        format!("the misses up to tick {last} agree with report.json ({})", expected.len())
    } else {
        format!(
            "the misses up to tick {last} DIFFER from report.json's ({} in the log, {} in report.json)",
            run.rebuilt.miss_ticks.len(),
            expected.len()
        )
    };
    format!("{prefix}; {flown}; {misses}")
}
