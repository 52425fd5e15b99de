//! `kestrel report`: what a run directory holds (docs/architecture.md §11), rebuilt without re-running.
//! The figures — tracking (docs/model.md §16), the deadline ledger and the misses (docs/architecture.md §5), the
//! truth digest (docs/architecture.md §6) — are recomputed from the flight log (`flight.mcap`) and set
//! against the run's own `report.json`; the text report is rendered from them by
//! [`crate::flight::text::render`]; the plots and a self-contained `report.html` are written
//! beside. `--compare` sets two runs side by side: their tables, overlaid plots, and whether
//! their truth streams are equal or from which tick they differ.
//!
//! A flight log whose writer never finished it (the monitor killed, a full disk, a power cut)
//! is read up to its last complete chunk: the report says `partial: ends at tick N (why)`,
//! rebuilds and plots the ticks the log holds, and sets only those against `report.json`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use graph::flight_log::{self, FlightRecord, Partial};
use graph::messages as pb;
use graph::metrics::{TrackedErrors, TrackingMetrics, TRACKED};
use hdrhistogram::Histogram;
use plant::{Digest, State, TruthRecord};
use runtime::ledger::{histogram, LedgerSummary, Percentiles, Stage};
use runtime::protocol::AckKind;
use serde::{Deserialize, Serialize};

use crate::flight::{FlightReport, Outcome};
use crate::page::{self, Figure, Folded, Page};
use crate::plots::{percentile_points, PercentileSeries};
use crate::record::{PlotPoint, PLOT_POINTS};
use crate::table::Table;
use maud::{html, Markup};

#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// The run directory that `kestrel fly` wrote; with --compare, two of them.
    #[arg(required = true, num_args = 1..=2, value_name = "RUN")]
    pub runs: Vec<PathBuf>,
    /// Set two runs side by side: `kestrel report --compare RUN_A RUN_B`.
    #[arg(long)]
    pub compare: bool,
    /// Where the plots, `rebuilt.json` and the HTML page go (default: the run directory; with
    /// --compare, `RUN_A/compare-<name of RUN_B>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the run's `trajectory.csv` (a row per tick, the columns `kestrel sim
    /// --trajectory` writes) into the output directory, derived from a re-run of the flight log
    /// that is checked against it.
    #[arg(long, conflicts_with = "compare")]
    pub csv: bool,
}

/// The figures of a run as recomputed from its flight log, under the names `report.json` gives
/// them in its `monitor` section.
#[derive(Debug, Clone)]
pub struct Rebuilt {
    pub ticks: u64,
    pub tracking: TrackingMetrics,
    pub histograms: Vec<Histogram<u64>>,
    pub miss_ticks: Vec<u64>,
    pub platform_miss_ticks: Vec<u64>,
    /// Misses the host explains (docs/architecture.md §5).
    pub host_miss_ticks: Vec<u64>,
    pub truth_digest: String,
    /// Every tick with its truth: references of the applied command, truth, d and d_hat.
    pub series: Vec<PlotPoint>,
    /// Simulated seconds per tick.
    pub dt: f64,
}

/// The figures of a run as rebuilt from its flight log, under the names and in the layout of
/// the monitor's report (`report.json`'s `monitor`), so that the two compare field by field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RebuiltFigures {
    pub ticks: u64,
    pub tracking_rms: TrackedErrors,
    pub tracking_max: TrackedErrors,
    pub saturation: f64,
    pub ledger: LedgerSummary,
    pub misses: u64,
    pub platform_misses: u64,
    #[serde(default)]
    pub host_misses: u64,
    pub runtime_misses: u64,
    pub miss_ticks: Vec<u64>,
    pub truth_digest: String,
    /// Set when the flight log is partial: the figures are of the ticks it holds only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partial: Option<PartialFigures>,
}

/// Where a partial flight log ends, in `rebuilt.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialFigures {
    /// The last tick the log holds.
    pub last_tick: Option<u64>,
    /// The byte offset at which its readable part ends.
    pub offset: u64,
    pub why: String,
}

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
    fn log_monitor(&self) -> graph::monitor::MonitorReport {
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
    fn rebuilt_report(&self) -> FlightReport {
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

    fn title(&self) -> String {
        let r = &self.report;
        format!("{} {} seed {} ({})", r.scenario, r.controller, r.seed, r.mode.name())
    }
}

/// Recompute a run's figures from its flight log, tick by tick in the monitor's order: the
/// command scored at tick k is the applied generation's command[k], or on a miss the command
/// applied before (the plant held it).
pub fn rebuild(flight: &FlightRecord) -> Rebuilt {
    let truth: HashMap<u64, &pb::Truth> = flight.truth.iter().map(|t| (t.header.tick, t)).collect();
    let estimate: HashMap<u64, [f64; 4]> = flight.estimate.iter().map(|e| (e.header.tick, e.to_array())).collect();
    let commands: HashMap<(u64, u64), &pb::Command> = flight.command.iter().map(|c| ((c.header.tick, c.header.generation), c)).collect();
    let mut tracking = TrackingMetrics::default();
    let mut histograms: Vec<Histogram<u64>> = Stage::ALL.iter().map(|_| histogram()).collect();
    let mut miss_ticks = Vec::new();
    let mut platform_miss_ticks = Vec::new();
    let mut host_miss_ticks = Vec::new();
    let mut series = Vec::with_capacity(flight.ledger.len());
    let mut applied: Option<controller::Command> = None;
    for row in &flight.ledger {
        let k = row.tick;
        for (h, value) in histograms.iter_mut().zip(row.latency_ns.to_array()) {
            if value != 0 {
                h.saturating_record(value);
            }
        }
        if row.missed {
            miss_ticks.push(k);
            if row.platform_miss {
                platform_miss_ticks.push(k);
            } else if row.host_miss {
                host_miss_ticks.push(k);
            }
        } else {
            let this = row.applied_generation.and_then(|g| commands.get(&(k, g))).map(|c| c.to_command());
            applied = this.or(applied);
        }
        let Some(truth) = truth.get(&k) else { continue };
        let state = State::from_array(&truth.state.to_array());
        if row.tracked {
            if let Some(command) = &applied {
                tracking.record(&state, command);
            }
        }
        let command = applied.unwrap_or(controller::Command {
            position_reference: [f64::NAN; 3],
            yaw_reference: f64::NAN,
            attitude_reference: [f64::NAN; 2],
            ..controller::Command::default()
        });
        let d = truth.disturbance_array();
        series.push(PlotPoint {
            t: truth.header.sim_time,
            reference: [command.position_reference[2], command.attitude_reference[0], command.attitude_reference[1], command.yaw_reference],
            actual: [state.position.z, state.attitude.x, state.attitude.y, state.attitude.z],
            position: [state.position.x, state.position.y, state.position.z],
            position_reference: command.position_reference,
            disturbance: [d[2], d[3], d[4], d[5]],
            estimate: estimate.get(&k).copied().unwrap_or([f64::NAN; 4]),
        });
    }
    // The plant's own digest, over the same records.
    let mut digest = Digest::new();
    for t in &flight.truth {
        digest.record_truth(&TruthRecord {
            tick: t.header.tick,
            time: t.header.sim_time,
            state: t.state.to_array(),
            disturbance: t.disturbance_array(),
            ground_effect: t.ground_effect,
            on_ground: t.on_ground,
        });
    }
    let dt = flight.truth.iter().find(|t| t.header.tick > 0).map_or(0.001, |t| t.header.sim_time / t.header.tick as f64);
    Rebuilt {
        ticks: flight.ledger.len() as u64,
        tracking,
        histograms,
        miss_ticks,
        platform_miss_ticks,
        host_miss_ticks,
        truth_digest: digest.hex(),
        series,
        dt,
    }
}

/// At most [`PLOT_POINTS`] evenly spaced points of a series, for whole-run plots.
fn decimated(series: &[PlotPoint]) -> Vec<PlotPoint> {
    let step = series.len().div_ceil(PLOT_POINTS).max(1);
    series.iter().step_by(step).copied().collect()
}

/// The distributions the latency plot draws: the loop's own that have samples (the monitor's
/// lag is not the loop's; lockstep has no wake-up lateness).
fn loop_distributions(run: &Run, prefix: &str) -> Vec<PercentileSeries> {
    Stage::ALL
        .iter()
        .zip(&run.rebuilt.histograms)
        .filter(|(stage, h)| **stage != Stage::MonitorLag && !h.is_empty())
        .map(|(stage, h)| PercentileSeries { label: format!("{prefix}{}", stage.name()), points: percentile_points(h) })
        .collect()
}

/// Ticks either side of an event that its window shows.
const EVENT_WINDOW: u64 = 300;

/// Every plot of one run into `dir`; (file, caption) of each.
fn run_plots(run: &Run, dir: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let title = run.title();
    let series = decimated(&run.rebuilt.series);
    let mut files = crate::plots::write_run_plots(dir, &series, &title)?;
    crate::plots::percentile_plot(
        &dir.join("latency.png"),
        &format!("{title}: latency percentile distribution"),
        &loop_distributions(run, ""),
    )?;
    files.push(("latency.png".into(), "latency percentile distribution of the deadline ledger".into()));
    let dt = run.rebuilt.dt;
    let r = &run.rebuilt;
    let explained = |k: &&u64| r.platform_miss_ticks.binary_search(k).is_ok() || r.host_miss_ticks.binary_search(k).is_ok();
    let runtime: Vec<f64> = r.miss_ticks.iter().filter(|k| !explained(k)).map(|k| *k as f64 * dt).collect();
    let platform: Vec<f64> = r.platform_miss_ticks.iter().map(|k| *k as f64 * dt).collect();
    let host: Vec<f64> = r.host_miss_ticks.iter().map(|k| *k as f64 * dt).collect();
    crate::plots::misses(&dir.join("misses.png"), &title, r.ticks as f64 * dt, &platform, &host, &runtime)?;
    files.push(("misses.png".into(), "misses over the flight".into()));
    // A window for each event that changes what flies (docs/architecture.md §7): a swap, a rollback,
    // a failover, the safe command; a scheduling or a refusal changes nothing.
    let changes_what_flies = |kind: u64| {
        AckKind::try_from(kind)
            .is_ok_and(|k| k == AckKind::Swapped || k.is_rollback() || k == AckKind::FailedOver || k == AckKind::SafeCommand)
    };
    for event in run.flight.events.iter().filter(|e| changes_what_flies(e.kind)) {
        let (from, to) = (event.tick.saturating_sub(EVENT_WINDOW), event.tick + EVENT_WINDOW);
        let window: Vec<PlotPoint> = run
            .rebuilt
            .series
            .iter()
            .filter(|p| ((p.t / dt).round() as u64) >= from && ((p.t / dt).round() as u64) <= to)
            .copied()
            .collect();
        let mut generations: Vec<crate::plots::GenerationCommands> = Vec::new();
        for c in run.flight.command.iter().filter(|c| c.header.tick >= from && c.header.tick <= to) {
            let point = (c.header.sim_time, c.thrusts.to_array());
            match generations.iter_mut().find(|(g, _)| *g == c.header.generation) {
                Some((_, points)) => points.push(point),
                None => generations.push((c.header.generation, vec![point])),
            }
        }
        generations.sort_by_key(|(g, _)| *g);
        let file = format!("event-{}-{}.png", event.tick, event.kind);
        let caption = format!(
            "tick {} ({:.3} s): {} (generation {}), ±{EVENT_WINDOW} ticks",
            event.tick, event.sim_time, event.name, event.generation
        );
        crate::plots::event_window(&dir.join(&file), &format!("{title}: {caption}"), event.sim_time, &generations, &window)?;
        files.push((file, caption));
    }
    Ok(files)
}

/// The flight log's topics and message counts, and its events.
fn flight_log_table(run: &Run) -> Table {
    let f = &run.flight;
    let mut table = Table::new("flight log (flight.mcap)", &["messages"]);
    for (topic, count) in
        flight_log::TOPICS.iter().zip([f.sensors.len(), f.truth.len(), f.estimate.len(), f.command.len(), f.ledger.len(), f.events.len()])
    {
        if f.topics.iter().any(|t| t == topic) {
            table.row(vec![topic.to_string(), count.to_string()]);
        }
    }
    table
}

fn events_table(run: &Run) -> Table {
    let mut table = Table::new("swap and failover events", &["time (s)", "kind", "event", "generation", "value", "count"]);
    for e in &run.flight.events {
        table.row(vec![
            format!("tick {}", e.tick),
            format!("{:.3}", e.sim_time),
            e.kind.to_string(),
            e.name.clone(),
            e.generation.to_string(),
            format!("{:.4}", e.value),
            e.count.to_string(),
        ]);
    }
    if run.flight.events.is_empty() {
        table.note = Some("none in this flight".into());
    }
    table
}

fn agreement(run: &Run) -> String {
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

/// The plots of a page, each with its caption.
fn page_figures(dir: &Path, plots: &[(String, String)]) -> Vec<Figure> {
    plots.iter().map(|(file, caption)| Figure { path: dir.join(file), caption: caption.clone() }).collect()
}

/// The head of a run's page: how the flight ended, its misses by kind, its digests, and
/// whether the flight log reproduces `report.json`.
fn outcome_markup(run: &Run, verdict: &str, partial: Option<&str>) -> Markup {
    let report = &run.report;
    let plant = report.plant.as_ref();
    let ticks = plant.map_or(run.rebuilt.ticks, |p| p.ticks);
    let planned = (report.duration / run.rebuilt.dt).round() as u64;
    let class = if report.outcome == Outcome::Completed { "outcome good" } else { "outcome bad" };
    let divergence = plant.and_then(|p| p.divergence.as_ref());
    let mut misses = Table::new("misses by kind", &["ticks", "per million ticks"]);
    let per_million = |count: u64| if ticks == 0 { "—".to_string() } else { format!("{:.0}", 1e6 * count as f64 / ticks as f64) };
    let figures = run.figures();
    for (kind, count) in [
        ("platform: the plant woke late (the machine's timer floor)", figures.platform_misses),
        ("host: the host held the plant's core during the chain", figures.host_misses),
        ("runtime: late within the graph's own chain (unexplained)", figures.runtime_misses),
        ("all", figures.misses),
    ] {
        misses.row(vec![kind.into(), count.to_string(), per_million(count)]);
    }
    if report.mode == runtime::pipeline::Mode::Lockstep {
        misses.note = Some("a lockstep flight waits for every command: it has no deadline to miss".into());
    } else if let Some(noise) = report.monitor.as_ref().map(|m| &m.host_noise) {
        misses.note = Some(match (&noise.why_not, &noise.placement) {
            (Some(why), _) => format!("host noise not measured ({why}): no miss is the host's"),
            (None, placement) => format!(
                "host noise measured by a timer probe on {} every {} µs{}",
                placement.as_deref().unwrap_or("the plant's core"),
                noise.period_ns / 1000,
                if noise.lost_gaps > 0 { format!("; {} gaps lost to a full queue", noise.lost_gaps) } else { String::new() }
            ),
        });
    }
    let mut digests = Table::new("digests", &["plant", "monitor", "rebuilt from flight.mcap"]);
    let or_dash = |d: Option<&String>| d.filter(|d| !d.is_empty()).map_or("—".to_string(), Clone::clone);
    let monitor = report.monitor.as_ref();
    digests.row(vec![
        "truth".into(),
        or_dash(plant.map(|p| &p.truth_digest)),
        or_dash(monitor.map(|m| &m.truth_digest)),
        run.rebuilt.truth_digest.clone(),
    ]);
    digests.row(vec!["command".into(), or_dash(plant.map(|p| &p.command_digest)), or_dash(monitor.map(|m| &m.command_digest)), "—".into()]);
    let equal = plant.zip(monitor).is_some_and(|(p, m)| p.truth_digest == m.truth_digest && p.command_digest == m.command_digest);
    digests.note = Some(if equal {
        "the plant's and the monitor's digests are equal: the monitor saw every tick the plant flew".into()
    } else {
        "the plant's and the monitor's digests DIFFER or one is missing".into()
    });
    html! {
        p class=(class) {
            "Outcome: " strong { (report.outcome.describe()) }
            " — " (ticks) " of " (planned) " ticks flown, " (report.mode.name()) " mode"
        }
        @if let Some(d) = divergence { p.bad { "Diverged at tick " (d.tick) " (t = " (d.time) " s): " (d.cause) } }
        @for death in &report.deaths {
            p.bad {
                "Process lost: " (death.role)
                @if let Some(g) = death.generation { " (generation " (g) ")" }
                " at tick " (death.tick) " (" (death.status) ")"
                @if death.handled { "; the plant carried on without it" }
            }
        }
        @if report.interrupted { p.bad { "Interrupted by a signal." } }
        @if let Some(line) = partial { p.bad { (line) } }
        div.facts { (misses.to_html()) (digests.to_html()) }
        p.note { (verdict) }
    }
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    match (args.compare, args.runs.as_slice()) {
        (false, [dir]) => {
            report(dir, args.out.as_deref())?;
            if args.csv {
                write_trajectory(dir, args.out.as_deref().unwrap_or(dir))?;
            }
            Ok(())
        }
        (true, [a, b]) => compare_runs(a, b, args.out.as_deref()),
        (false, _) => bail!("kestrel report takes one run directory; to set two side by side: kestrel report --compare RUN_A RUN_B"),
        (true, _) => bail!("--compare takes two run directories: kestrel report --compare RUN_A RUN_B"),
    }
}

/// `kestrel report --csv`: the trajectory of the run in `dir` as `out/trajectory.csv`, every
/// tick the flight log covers, from a re-run of the log that is checked against it at every tick.
fn write_trajectory(dir: &Path, out: &Path) -> anyhow::Result<()> {
    let path = out.join("trajectory.csv");
    let mut csv = graph::trajectory::create(&path).with_context(|| format!("cannot write {}", path.display()))?;
    let (mut served_yet, mut rows, mut failed) = (false, 0u64, None);
    graph::replay::read_whole(&dir.join("flight.mcap"), true, |tick| {
        served_yet |= matches!(tick.how, graph::replay::Applied::Served(_));
        if failed.is_none() {
            match graph::trajectory::write_replayed_row(&mut csv, tick, served_yet) {
                Ok(()) => rows += 1,
                Err(e) => failed = Some(e),
            }
        }
    })
    .with_context(|| format!("cannot derive {} from {}", path.display(), dir.join("flight.mcap").display()))?;
    if let Some(error) = failed {
        return Err(anyhow::Error::new(error).context(format!("cannot write {}", path.display())));
    }
    csv.flush().with_context(|| format!("cannot write {}", path.display()))?;
    println!("trajectory: {} ({rows} ticks, derived from the flight log)", path.display());
    Ok(())
}

/// Write `report.json` and `report.txt` of a run made in process (a `kestrel replay`
/// counterfactual) whose flight log is written: the monitor's figures are the log's, as
/// `kestrel report` rebuilds them; then its plots and page, as `kestrel report` makes them.
pub fn write_replayed_report(dir: &Path, mut report: FlightReport) -> anyhow::Result<()> {
    let path = dir.join("report.json");
    write(&path, &(serde_json::to_string_pretty(&report)? + "\n"))?;
    let run = Run::load(dir)?;
    report.monitor = Some(run.log_monitor());
    write(&path, &(serde_json::to_string_pretty(&report)? + "\n"))?;
    write(&dir.join("report.txt"), &crate::flight::text::render(&report))?;
    self::report(dir, None)
}

fn report(dir: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let run = Run::load(dir)?;
    let out = out.unwrap_or(dir);
    let plots_dir = out.join("plots");
    let rebuilt = run.rebuilt_report();
    let text = crate::flight::text::render(&rebuilt);
    let mut tables = crate::flight::text::tables(&rebuilt);
    // A monitor that died wrote no report: its log's deadline ledger and tracking stand in.
    let mut from_log = String::new();
    if run.report.monitor.is_none() {
        let mut filled = run.report.clone();
        filled.monitor = Some(run.log_monitor());
        for mut table in
            crate::flight::text::tables(&filled).into_iter().filter(|t| t.title.starts_with("deadline") || t.title == "tracking")
        {
            table.title = format!("{}, rebuilt from flight.mcap (report.json has no monitor report)", table.title);
            from_log += "\n";
            from_log += &table.to_text();
            tables.push(table);
        }
    }
    tables.push(flight_log_table(&run));
    tables.push(events_table(&run));
    let verdict = agreement(&run);
    let partial = run.partial_line();
    if let Some(line) = &partial {
        println!("{line}");
    }
    print!("{text}{from_log}");
    for table in &tables[tables.len() - 2..] {
        println!();
        print!("{}", table.to_text());
    }
    println!("\n{verdict}");
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write(&out.join("rebuilt.json"), &(serde_json::to_string_pretty(&run.figures())? + "\n"))?;
    let plots = run_plots(&run, &plots_dir)?;
    let figures = page_figures(&plots_dir, &plots);
    // What the outcome shows first is not repeated below it; where the roles ran is folded.
    let (placed, tables): (Vec<Table>, Vec<Table>) =
        tables.into_iter().partition(|t| t.title.starts_with("placement") || t.title == "environment");
    let page = page::render(&Page {
        title: format!("Kestrel run {}: {}", run.name, run.title()),
        outcome: outcome_markup(&run, &verdict, partial.as_deref()),
        figures: &figures,
        tables: &tables,
        folded: vec![
            Folded {
                summary: "Where the roles ran: placement, priority and the platform".into(),
                body: html! { @for table in &placed { (table.to_html()) } },
            },
            Folded { summary: "Configuration (config.toml)".into(), body: page::preformatted(&run.config) },
        ],
    })?;
    let html = out.join("report.html");
    write(&html, &page)?;
    println!("plots in {}: {}", plots_dir.display(), plots.iter().map(|(f, _)| f.as_str()).collect::<Vec<_>>().join(", "));
    println!("page: {} (one file, images embedded)", html.display());
    Ok(())
}

/// The first tick at which two truth streams differ, and how; None when they are equal.
pub fn first_difference(a: &[pb::Truth], b: &[pb::Truth]) -> Option<(u64, String)> {
    let bits = |t: &pb::Truth| {
        let mut v = vec![t.header.sim_time.to_bits()];
        v.extend(t.state.to_array().map(f64::to_bits));
        v.extend(t.disturbance_array().map(f64::to_bits));
        v.push(t.ground_effect.to_bits());
        v.push(u64::from(t.on_ground));
        v
    };
    let names: Vec<String> = ["sim_time"]
        .iter()
        .map(|s| s.to_string())
        .chain(plant::State::COLUMNS.iter().map(|c| format!("state.{c}")))
        .chain(["x", "y", "z", "phi", "theta", "psi"].iter().map(|c| format!("disturbance.{c}")))
        .chain(["ground_effect".to_string(), "on_ground".to_string()])
        .collect();
    for (ta, tb) in a.iter().zip(b) {
        if ta.header.tick != tb.header.tick {
            let tick = ta.header.tick.min(tb.header.tick);
            return Some((tick, format!("only one run has the truth of tick {tick}")));
        }
        let (va, vb) = (bits(ta), bits(tb));
        if let Some(i) = va.iter().zip(&vb).position(|(x, y)| x != y) {
            return Some((
                ta.header.tick,
                format!(
                    "{} is {:?} in A and {:?} in B (t = {} s)",
                    names[i],
                    f64::from_bits(va[i]),
                    f64::from_bits(vb[i]),
                    ta.header.sim_time
                ),
            ));
        }
    }
    match a.len().cmp(&b.len()) {
        std::cmp::Ordering::Equal => None,
        _ => {
            let tick = a.len().min(b.len()) as u64;
            Some((tick, format!("A has {} truth samples, B {}: only one run flew tick {tick}", a.len(), b.len())))
        }
    }
}

/// The two runs' tables side by side.
fn compare_tables(a: &Run, b: &Run) -> Vec<Table> {
    let (fa, fb) = (a.figures(), b.figures());
    let columns = ["A E_RMS", "B E_RMS", "A E_MAX", "B E_MAX"];
    let mut tracking = Table::new("tracking, A against B", &columns);
    for (i, name) in TRACKED.iter().enumerate() {
        let cell = |f: &TrackedErrors| format!("{:.6}", f.to_array()[i]);
        tracking.row(vec![
            format!("{name} ({})", crate::summary::UNITS[i]),
            cell(&fa.tracking_rms),
            cell(&fb.tracking_rms),
            cell(&fa.tracking_max),
            cell(&fb.tracking_max),
        ]);
    }
    tracking.note = Some(format!(
        "rotor saturation A {:.2}%, B {:.2}%",
        100.0 * a.rebuilt.tracking.saturation(),
        100.0 * b.rebuilt.tracking.saturation()
    ));
    let mut ledger =
        Table::new("deadline ledger (µs), A against B", &["A p50", "B p50", "A p99", "B p99", "A p99.99", "B p99.99", "A max", "B max"]);
    for (i, stage) in Stage::ALL.iter().enumerate() {
        let name = stage.name();
        let (ha, hb) = (&a.rebuilt.histograms[i], &b.rebuilt.histograms[i]);
        let us = |h: &Histogram<u64>, q: f64| {
            if h.is_empty() {
                "—".to_string()
            } else {
                format!("{:.1}", h.value_at_quantile(q) as f64 / 1000.0)
            }
        };
        let max = |h: &Histogram<u64>| if h.is_empty() { "—".to_string() } else { format!("{:.1}", h.max() as f64 / 1000.0) };
        ledger.row(vec![
            name.to_string(),
            us(ha, 0.5),
            us(hb, 0.5),
            us(ha, 0.99),
            us(hb, 0.99),
            us(ha, 0.9999),
            us(hb, 0.9999),
            max(ha),
            max(hb),
        ]);
    }
    let mut runs = Table::new("runs", &["A", "B"]);
    type Cell = fn(&FlightReport) -> String;
    let cells: [(&str, Cell); 6] = [
        ("run", |r| r.run_id.clone()),
        ("scenario", |r| r.scenario.clone()),
        ("controller", |r| r.controller.clone()),
        ("seed", |r| r.seed.to_string()),
        ("wind (m/s)", |r| r.wind.to_string()),
        ("mode", |r| r.mode.name().to_string()),
    ];
    for (label, cell) in cells {
        runs.row(vec![label.into(), cell(&a.report), cell(&b.report)]);
    }
    runs.row(vec!["ticks".into(), a.rebuilt.ticks.to_string(), b.rebuilt.ticks.to_string()]);
    let misses = |r: &Run| {
        format!(
            "{} ({} platform, {} host)",
            r.rebuilt.miss_ticks.len(),
            r.rebuilt.platform_miss_ticks.len(),
            r.rebuilt.host_miss_ticks.len()
        )
    };
    runs.row(vec!["misses".into(), misses(a), misses(b)]);
    runs.row(vec!["truth digest".into(), a.rebuilt.truth_digest.clone(), b.rebuilt.truth_digest.clone()]);
    vec![runs, tracking, ledger]
}

/// `kestrel report --compare RUN_A RUN_B` (`out`: where the plots and pages go).
pub fn compare_runs(dir_a: &Path, dir_b: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let a = Run::load(dir_a)?;
    let b = Run::load(dir_b)?;
    let out = out.map(Path::to_path_buf).unwrap_or_else(|| dir_a.join(format!("compare-{}", b.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let tables = compare_tables(&a, &b);
    let mut text = String::new();
    for table in &tables {
        text += "\n";
        text += &table.to_text();
    }
    let digests = match first_difference(&a.flight.truth, &b.flight.truth) {
        None if a.rebuilt.truth_digest == b.rebuilt.truth_digest => {
            format!("truth digests equal ({}): the runs are bit-identical", a.rebuilt.truth_digest)
        }
        None => format!(
            "truth digests DIFFER ({} against {}) though every truth sample is equal",
            a.rebuilt.truth_digest, b.rebuilt.truth_digest
        ),
        Some((tick, how)) => format!(
            "truth digests DIFFER ({} against {}): first differing tick {tick}: {how}",
            a.rebuilt.truth_digest, b.rebuilt.truth_digest
        ),
    };
    for (label, run) in [("A", &a), ("B", &b)] {
        if let Some(line) = run.partial_line() {
            text += &format!("\n{label} {line}");
        }
    }
    text += &format!("\n{digests}\nA: {}\nB: {}\n", agreement(&a), agreement(&b));
    print!("{text}");
    let (sa, sb) = (decimated(&a.rebuilt.series), decimated(&b.rebuilt.series));
    let title = format!("A {} / B {}", a.title(), b.title());
    crate::plots::tracking_compare(&out.join("tracking-compare.png"), &title, ("A", &sa), ("B", &sb))?;
    let end_to_end = |s: &PercentileSeries| s.label.ends_with("end_to_end") || s.label.ends_with("data_age");
    let curves: Vec<PercentileSeries> =
        loop_distributions(&a, "A ").into_iter().chain(loop_distributions(&b, "B ")).filter(end_to_end).collect();
    crate::plots::percentile_plot(&out.join("latency-compare.png"), &format!("{title}: latency"), &curves)?;
    let plots = [
        ("tracking-compare.png".to_string(), "tracking of both runs overlaid on A's reference".to_string()),
        ("latency-compare.png".to_string(), "end to end and data age of both runs".to_string()),
    ];
    let figures = page_figures(&out, &plots);
    let page = page::render(&Page {
        title: format!("Kestrel runs {} and {}", a.name, b.name),
        outcome: html! { p.outcome { (digests) } },
        figures: &figures,
        tables: &tables,
        folded: Vec::new(),
    })?;
    write(&out.join("compare.html"), &page)?;
    write(&out.join("compare.txt"), &text)?;
    println!("plots and compare.html in {}", out.display());
    Ok(())
}
