//! The text report of a flight, rendered from its [`FlightReport`] (so that `report.txt` and
//! `kestrel report` never disagree), and its tables, which `report.html` shows too.

use controller::LawKind;
use graph::metrics::TRACKED;
use graph::ScenarioId;
use runtime::ledger::{Percentiles, Stage};

use super::report::FlightReport;
use super::resources::{signed, ProcessResources, END_SAMPLE_BEFORE, SAMPLE_EVERY, WARM_UP};
use crate::summary::{paper_column, paper_rms, UNITS};
use crate::table::Table;

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// The whole text report.
pub fn render(report: &FlightReport) -> String {
    let mut out = String::new();
    out += &heading(report);
    out += &incidents(report);
    out += &digests_and_misses(report);
    out += &processes(report);
    for table in tables(report).iter().filter(|t| t.title == RESOURCES_TITLE || t.title == START_UP_TITLE) {
        out += &table.to_text();
    }
    for table in tables(report).iter().filter(|t| t.title.starts_with("deadline") || t.title.starts_with("tracking")) {
        out += "\n";
        out += &table.to_text();
    }
    out
}

/// The report's head: the flight, the ticks flown, and where the roles ran.
fn heading(report: &FlightReport) -> String {
    let mut out = String::new();
    out += &format!(
        "\nFlight {}: {} with {}, W20 = {} m/s, seed {}, {} mode\n",
        report.run_id,
        report.scenario,
        report.controller,
        report.wind,
        report.seed,
        report.mode.name()
    );
    let plant = report.plant.as_ref();
    // The length flown, not the planned one: a landing stops two seconds after touchdown.
    out += &format!(
        "ticks flown: {}",
        plant.map_or_else(
            || "—".to_string(),
            |p| match report.dt {
                Some(dt) => format!("{} ({:.3} s of at most {} s)", p.ticks, p.ticks as f64 * dt, report.duration),
                None => p.ticks.to_string(),
            }
        )
    );
    if plant.is_some_and(|p| p.stopped_early) {
        out += "  (the clock was stopped early)";
    }
    if report.interrupted {
        let requested = report.events.iter().any(|e| e.kind == crate::flight::EventKind::StopRequested);
        out += if requested { "  (a stop was requested)" } else { "  (interrupted by a signal)" };
    }
    out += &format!("\noutcome: {}\n", report.verdict().0);
    for table in tables(report).iter().filter(|t| t.title.starts_with("placement") || t.title == "environment") {
        out += &table.to_text();
    }
    out
}

/// The divergence, the processes lost, and the events of the flight.
fn incidents(report: &FlightReport) -> String {
    let mut out = String::new();
    let plant = report.plant.as_ref();
    if let Some(d) = plant.and_then(|p| p.divergence.as_ref()) {
        out += &format!("DIVERGED at tick {} (t = {} s): {}\n", d.tick, d.time, d.cause);
    }
    for death in &report.deaths {
        let generation = death.generation.map_or(String::new(), |g| format!(" (generation {g})"));
        let handled = if death.handled { "; the plant carried on without it" } else { "" };
        out += &format!("PROCESS LOST: {}{generation} at tick {} ({}){handled}\n", death.role, death.tick, death.status);
        for line in death.failure.iter().flat_map(|text| text.lines()) {
            out += &format!("  | {line}\n");
        }
    }
    for event in &report.events {
        out += &format!("tick {}: {}", event.tick, event.event);
        match event.previous_generation {
            Some(previous) => out += &format!(" (generation {previous} -> {})", event.generation),
            None if event.generation > 0 => out += &format!(" (generation {})", event.generation),
            None => {}
        }
        if let (Some(difference), Some(consecutive)) = (event.max_command_difference, event.consecutive_shadow_commands) {
            out += &format!(
                "; {consecutive} consecutive on-time shadow commands, largest command difference over the shadow window {difference:.4} N"
            );
        }
        out += "\n";
        if let (Some(before), Some(after)) = (event.position_error_rms_before, event.position_error_rms_after) {
            out += &format!("  position error RMS in the second before {before:.6} m, in the second after {after:.6} m\n");
        }
        if let Some(near) = &event.misses_within_100_ticks {
            out += &format!("  misses within 100 ticks of it: {near:?}\n");
        }
    }
    out
}

/// The digests of the plant and the monitor, and the misses.
fn digests_and_misses(report: &FlightReport) -> String {
    let mut out = String::new();
    let plant = report.plant.as_ref();
    let monitor = report.monitor.as_ref();
    let digest = |d: Option<&String>| d.map_or("—".to_string(), Clone::clone);
    let same = |a: Option<&String>, b: Option<&String>| match (a, b) {
        (Some(a), Some(b)) if a == b => "equal",
        (Some(_), Some(_)) => "DIFFERENT",
        (None, _) => "nothing to compare: the plant gave no report",
        (_, None) => "nothing to compare: the monitor gave no report",
    };
    let (plant_truth, monitor_truth) = (plant.map(|p| &p.truth_digest), monitor.map(|m| &m.truth_digest));
    let (plant_command, monitor_command) = (plant.map(|p| &p.command_digest), monitor.map(|m| &m.command_digest));
    out += &format!(
        "truth digest:   plant {}  monitor {}  ({})\ncommand digest: plant {}  monitor {}  ({})\n",
        digest(plant_truth),
        digest(monitor_truth),
        same(plant_truth, monitor_truth),
        digest(plant_command),
        digest(monitor_command),
        same(plant_command, monitor_command),
    );
    if let Some(p) = plant {
        out += &format!(
            "misses: {} (platform {}, runtime {}); refused commands {} (non-finite {}, inactive generation {}, wrong tick {})\n",
            p.misses,
            p.platform_misses,
            p.runtime_misses,
            p.refused.total(),
            p.refused.non_finite,
            p.refused.inactive_generation,
            p.refused.wrong_tick
        );
    }
    if let (Some(m), runtime::pipeline::Mode::Realtime) = (monitor, report.mode) {
        out += &format!(
            "misses by kind (monitor): platform {}, host {}, runtime {} (unexplained); host noise {}\n",
            m.platform_misses,
            m.host_misses,
            m.runtime_misses,
            match &m.host_noise.why_not {
                Some(why) => format!("not measured: {why}"),
                None => format!("measured on {}", m.host_noise.placement.as_deref().unwrap_or("the plant's core")),
            }
        );
        for u in m.unexplained.iter().take(UNEXPLAINED_PRINTED) {
            out += &format!("  {}\n", unexplained_line(u));
        }
        if m.unexplained.len() > UNEXPLAINED_PRINTED {
            out += &format!("  ... {} more in report.json\n", m.unexplained.len() - UNEXPLAINED_PRINTED);
        }
    }
    out
}

/// The processes, their inputs not of the expected tick, and the monitor's drops.
fn processes(report: &FlightReport) -> String {
    let mut out = String::new();
    let plant = report.plant.as_ref();
    let monitor = report.monitor.as_ref();
    out += "processes:";
    if let Some(p) = plant {
        out += &format!("  plant pid {}", p.pid);
    }
    if let Some(o) = &report.observer {
        out += &format!("  observer pid {}", o.pid);
    }
    if let Some(m) = monitor {
        out += &format!("  monitor pid {}", m.pid);
    }
    for controller in &report.controllers {
        match &controller.remote_host {
            Some(host) => {
                out += &format!(
                    "  controller {} (on {host}, over the link; started as {}) stand-in pid {}",
                    controller.generation,
                    controller.started_as.name(),
                    controller.pid
                )
            }
            None => {
                out += &format!(
                    "  controller {} ({}, started as {}) pid {}",
                    controller.generation,
                    controller.program,
                    controller.started_as.name(),
                    controller.pid
                )
            }
        }
    }
    out += &format!("  supervisor pid {}\n", report.supervisor_pid);
    out += "inputs not of the expected tick (gaps / duplicates / stale):";
    let counts = [
        ("plant", plant.map(|p| p.sequence)),
        ("observer", report.observer.map(|o| o.counts)),
        ("controller", report.controller_process.map(|c| c.counts)),
    ];
    for (name, counts) in counts {
        match counts {
            Some(c) => out += &format!("  {name} {}/{}/{}", c.gaps, c.duplicates, c.stale),
            None => out += &format!("  {name} —"),
        }
    }
    out += "\n";
    if let Some(d) = monitor.map(|m| m.dropped) {
        out +=
            &format!("monitor samples dropped: sensors {}, truth {}, estimate {}, command {}\n", d.sensors, d.truth, d.estimate, d.command);
        if d.sensors > 0 || d.truth > 0 {
            out +=
                "  the monitor fell more than its buffers behind and lost samples the plant published: the records have holes (exit 5)\n";
        }
    }
    out
}

/// The tables of a flight's report, in report order: placement and priority as granted, the
/// environment, the deadline ledger, and tracking in the layout of the paper's tables with the
/// paper's published E_RMS beside ours where the paper has the experiment.
pub fn tables(report: &FlightReport) -> Vec<Table> {
    let mut tables = Vec::new();
    let mut placement = Table::new(
        "placement and priority as granted (read back)",
        &["cores", "policy", "priority", "memory locked", "timer slack (ns)", "refused", "host", "clock vs supervisor's (µs)"],
    );
    for (role, granted) in &report.placement {
        let cores = granted.cores.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(",");
        placement.row(vec![
            role.clone(),
            cores,
            granted.policy.clone(),
            granted.priority.to_string(),
            granted.memory_locked.to_string(),
            granted.timer_slack_ns.to_string(),
            if granted.refused.is_empty() { "—".into() } else { granted.refused.join("; ") },
            if granted.host.is_empty() { "—".into() } else { granted.host.clone() },
            granted.clock.map_or("—".into(), |c| format!("{:+.1} ± {:.1}", c.offset_ns as f64 / 1e3, c.bound_ns as f64 / 1e3)),
        ]);
    }
    tables.push(placement);
    let mut environment = Table::new("environment", &["value"]);
    if let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(&report.environment) {
        for (key, value) in fields {
            environment.row(vec![key, value.as_str().map_or_else(|| value.to_string(), str::to_string)]);
        }
    }
    tables.push(environment);
    tables.extend(resources_table(&report.resources));
    tables.extend(start_up_table(report.start_up.as_ref()));
    let Some(monitor) = &report.monitor else { return tables };
    let mut ledger = Table::new("deadline ledger (µs)", &["count", "p50", "p99", "p99.9", "p99.99", "max"]);
    for stage in Stage::ALL {
        let p: &Percentiles = monitor.ledger.get(stage);
        ledger.row(vec![stage.name().to_string(), p.count.to_string(), us(p.p50), us(p.p99), us(p.p999), us(p.p9999), us(p.max)]);
    }
    if report.mode == runtime::pipeline::Mode::Lockstep {
        ledger.note = Some("lockstep has no clock: wake-up lateness is not recorded there".into());
    }
    tables.push(ledger);
    let law = LawKind::parse(&report.controller);
    let scenario = ScenarioId::parse(&report.scenario);
    let paper = scenario.and_then(|s| paper_rms(s, report.wind)).zip(law);
    let mut columns = vec!["E_RMS", "E_MAX"];
    let paper_title = law.map(|l| format!("paper's published E_RMS ({})", l.name().to_uppercase()));
    if let (Some(_), Some(title)) = (&paper, &paper_title) {
        columns.push(title);
    }
    let mut tracking = Table::new("tracking", &columns);
    let (rms, max) = (monitor.tracking_rms.to_array(), monitor.tracking_max.to_array());
    for (i, name) in TRACKED.iter().enumerate() {
        let mut row = vec![format!("{name} ({})", UNITS[i]), format!("{:.6}", rms[i]), format!("{:.6}", max[i])];
        if let Some((figures, law)) = &paper {
            row.push(figures.get(i).map_or("—".into(), |f| format!("{:.4}", f[paper_column(*law)])));
        }
        tracking.row(row);
    }
    let mut note = format!("rotor saturation {:.2}%", 100.0 * monitor.saturation);
    if paper.is_some() {
        note += "; the paper's figures come from its own gains and random streams: context, never a target";
    }
    tracking.note = Some(note);
    tables.push(tracking);
    tables
}

/// When each process of the start-up was started and said it was ready, and when the clock
/// started (ms after the first was started); None for a report without them.
fn start_up_table(start_up: Option<&crate::flight::StartUp>) -> Option<Table> {
    let start_up = start_up?;
    let mut table = Table::new(START_UP_TITLE, &["started", "ready"]);
    let ms = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.1}"));
    for p in &start_up.processes {
        table.row(vec![p.process.clone(), format!("{:.1}", p.started_ms), ms(p.ready_ms)]);
    }
    table.note = Some(format!("the clock started at {} ms", ms(start_up.clock_started_ms)));
    Some(table)
}

/// The title of [`start_up_table`].
pub const START_UP_TITLE: &str = "start-up (ms after the first process was started)";

/// The title of [`resources_table`].
pub const RESOURCES_TITLE: &str = "memory and descriptors per process";

/// Every process's resident memory (MiB; growth in KiB) and open descriptors: first, last and
/// most of its readings, and the growth from its settled reading (10 s or more after its first)
/// to its last; None for a report without readings.
pub fn resources_table(processes: &[ProcessResources]) -> Option<Table> {
    if processes.is_empty() {
        return None;
    }
    let mut table = Table::new(
        RESOURCES_TITLE,
        &["pid", "readings", "RSS first (MiB)", "RSS last", "RSS max", "RSS growth (KiB)", "fds first", "fds last", "fds max", "fd growth"],
    );
    let mib = |kib: u64| format!("{:.1}", kib as f64 / 1024.0);
    let or_dash = |value: Option<String>| value.unwrap_or_else(|| "—".to_string());
    for p in processes {
        let (first, last) = (p.first.as_ref(), p.last.as_ref());
        table.row(vec![
            p.process.clone(),
            p.pid.to_string(),
            p.samples.to_string(),
            or_dash(first.map(|s| mib(s.rss_kib))),
            or_dash(last.map(|s| mib(s.rss_kib))),
            or_dash(first.map(|_| mib(p.max_rss_kib))),
            or_dash(p.rss_growth_kib.map(signed)),
            or_dash(first.map(|s| s.fds.to_string())),
            or_dash(last.map(|s| s.fds.to_string())),
            or_dash(first.map(|_| p.max_fds.to_string())),
            or_dash(p.fd_growth.map(signed)),
        ]);
    }
    let mut note = format!(
        "VmRSS and /proc/PID/fd, read when the clock started, every {} s and {} s before the end; growth from the first reading {} s or more after a process's first, to its last",
        SAMPLE_EVERY.as_secs(),
        END_SAMPLE_BEFORE.as_secs(),
        WARM_UP.as_secs()
    );
    for p in processes.iter().filter(|p| p.unreadable.is_some()) {
        note += &format!("; {}: {}", p.process, p.unreadable.as_deref().unwrap_or_default());
    }
    table.note = Some(note);
    Some(table)
}

/// Ticks either side of an event whose misses the report lists.
const MISS_WINDOW: u64 = 100;

/// Add to every event that changes what flies (swap, rollback, failover, safe command) the
/// position error RMS over the second before it and the second from it (every tick's, from a
/// re-run of the run's flight log checked against it) and the misses within [`MISS_WINDOW`]
/// ticks of it.
pub fn add_event_windows(report: &mut FlightReport, flight_log: &std::path::Path, dt: f64) {
    // Most flights have no such event: their log is then not re-run for nothing.
    if !report.events.iter().any(|e| e.kind.changes_what_flies()) {
        return;
    }
    let errors = match position_errors(flight_log) {
        Ok(errors) => errors,
        Err(error) => {
            // The windows are an addition to the report: without a log that re-runs they are
            // left out, and the reason told, never made up from NaN.
            note!("kestrel: the position error around each event is left out of the report: {error}");
            Vec::new()
        }
    };
    let second = (1.0 / dt).round() as usize;
    let misses: Vec<u64> = report.monitor.as_ref().map(|m| m.miss_ticks.clone()).unwrap_or_default();
    let rms = |range: std::ops::Range<usize>| {
        let window = errors.get(range)?;
        (!window.is_empty()).then(|| (window.iter().map(|e| e * e).sum::<f64>() / window.len() as f64).sqrt())
    };
    for event in report.events.iter_mut().filter(|e| e.kind.changes_what_flies()) {
        let k = event.tick as usize;
        event.position_error_rms_before = rms(k.saturating_sub(second)..k);
        event.position_error_rms_after = rms(k..(k + second).min(errors.len()));
        event.misses_within_100_ticks = Some(misses.iter().copied().filter(|t| t.abs_diff(event.tick) <= MISS_WINDOW).collect());
    }
}

/// |p_ref - p| per tick, from tick 0, of the flight the log at `path` records: its re-run
/// ([`graph::replay::read_whole`]), the references of the command applied at each tick against
/// the truth (NaN before the first command applied on time, as the trajectory writes it).
fn position_errors(path: &std::path::Path) -> Result<Vec<f64>, String> {
    let (mut errors, mut served_yet) = (Vec::new(), false);
    graph::replay::read_whole(path, true, |tick| {
        served_yet |= matches!(tick.how, graph::replay::Applied::Served(_));
        let error = match served_yet {
            true => graph::metrics::tracking_errors(&tick.sample.truth, &tick.applied.to_command())[6],
            false => f64::NAN,
        };
        errors.push(error);
    })
    .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(errors)
}

/// Unexplained runtime misses a flight's text lists (report.json has them all).
const UNEXPLAINED_PRINTED: usize = 10;

/// One unexplained runtime miss and its chain, µs: `tick 1234: wake +12.0, plant 3.1, ...`.
pub fn unexplained_line(u: &graph::monitor::UnexplainedMiss) -> String {
    let us = |ns: u64| if ns == 0 { "—".to_string() } else { format!("{:.1}", ns as f64 / 1000.0) };
    format!(
        "tick {}: wake late {} µs, plant {}, hop to observer {}, observer {}, hop to controller {}, controller {}; command published {} µs after the scheduled wake-up; host noise {} µs",
        u.tick,
        us(u.plant_wake_lateness_ns),
        us(u.stage_plant_ns),
        us(u.hop_plant_to_observer_ns),
        us(u.stage_observer_ns),
        us(u.hop_observer_to_controller_ns),
        us(u.stage_controller_ns),
        us(u.command_published_after_ns),
        us(u.host_noise_ns)
    )
}
