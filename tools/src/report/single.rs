//! `kestrel report RUN`: one run's text report, tables, plots and `report.html` (and its
//! `trajectory.csv` on request), and the report of a replayed run.

use std::path::Path;

use anyhow::Context;
use maud::{html, Markup};

use super::plotting::{page_figures, run_plots};
use super::run_dir::{agreement, Run};
use super::write;
use crate::flight::{FlightReport, Outcome};
use crate::page::{self, Folded, Page};
use crate::table::Table;

/// Every topic of the flight log with the messages the file holds on it, as the file holds
/// them: each controller generation's commands on its own topic, the samples held as digests
/// not counted (a note says how many ticks were restored from them).
fn flight_log_table(run: &Run) -> Table {
    let f = &run.flight;
    let mut table = Table::new("flight log (flight.mcap)", &["messages"]);
    for (topic, count) in &f.messages_per_topic {
        table.row(vec![topic.clone(), count.to_string()]);
    }
    let held_as_digests = f.ledger.iter().filter(|row| row.truth_digest.is_some() || row.signal_digest.is_some()).count();
    if held_as_digests > 0 {
        table.note = Some(format!(
            "{held_as_digests} ticks are held as digests ([record] sample_every) and were restored by re-running the flight; they are not counted here"
        ));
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

/// The head of a run's page: how the flight ended, its misses by kind, its digests, and
/// whether the flight log reproduces `report.json`.
fn outcome_markup(run: &Run, verdict: &str, partial: Option<&str>) -> Markup {
    let report = &run.report;
    let plant = report.plant.as_ref();
    let ticks = plant.map_or(run.rebuilt.ticks, |p| p.ticks);
    let planned = (report.duration / run.rebuilt.dt).round() as u64;
    let (verdict_text, clean) = report.verdict();
    let class = match (clean, report.outcome) {
        (true, _) => "outcome good",
        (false, Outcome::Completed) => "outcome warn",
        _ => "outcome bad",
    };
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
            "Outcome: " strong { (verdict_text) }
            " — " (ticks) " of " (planned) " ticks flown, " (report.mode.name()) " mode"
        }
        @if let Some(d) = divergence { p.bad { "Diverged at tick " (d.tick) " (t = " (d.time) " s): " (d.cause) } }
        @for death in &report.deaths {
            p.bad {
                "Process lost: " (death.role)
                @if let Some(g) = death.generation { " (generation " (g) ")" }
                " at tick " (death.tick) " (" (death.status) ")"
                @if death.handled { "; the plant carried on without it" }
                @if let Some(failure) = &death.failure { pre { (failure) } }
            }
        }
        @if report.interrupted { p.bad { "Interrupted by a signal." } }
        @if let Some(line) = partial { p.bad { (line) } }
        div.facts { (misses.to_html()) (digests.to_html()) }
        p.note { (verdict) }
    }
}

/// `kestrel report --csv`: the trajectory of the run in `dir` as `out/trajectory.csv`, every
/// tick the flight log covers, from a re-run of the log that is checked against it at every tick.
pub(super) fn write_trajectory(dir: &Path, out: &Path) -> anyhow::Result<()> {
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

pub(super) fn report(dir: &Path, out: Option<&Path>) -> anyhow::Result<()> {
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
