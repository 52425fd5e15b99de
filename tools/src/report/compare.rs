//! `kestrel report --compare RUN_A RUN_B`: two runs' tables side by side, their plots overlaid,
//! and the first tick at which their truth streams differ.

use std::path::Path;

use anyhow::Context;
use graph::messages as pb;
use graph::metrics::{TrackedErrors, TRACKED};
use hdrhistogram::Histogram;
use maud::html;
use runtime::ledger::Stage;

use super::plotting::{decimated, loop_distributions, page_figures};
use super::run_dir::{agreement, Run};
use super::write;
use crate::flight::FlightReport;
use crate::page::{self, Page};
use crate::plots::PercentileSeries;
use crate::table::Table;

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

/// Every key of a TOML document as a dotted path with its value, tables flattened.
fn flattened(text: &str) -> std::collections::BTreeMap<String, String> {
    fn walk(prefix: &str, value: &toml::Value, into: &mut std::collections::BTreeMap<String, String>) {
        match value {
            toml::Value::Table(table) => {
                for (key, value) in table {
                    let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
                    walk(&path, value, into);
                }
            }
            other => {
                into.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let mut into = std::collections::BTreeMap::new();
    if let Ok(value) = text.parse::<toml::Value>() {
        walk("", &value, &mut into);
    }
    into
}

/// The keys whose values differ between two runs' configurations: (key, A's value, B's value),
/// "—" for a key one of them does not set.
pub fn config_differences(a: &str, b: &str) -> Vec<(String, String, String)> {
    let (a, b) = (flattened(a), flattened(b));
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    let dash = || "—".to_string();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| (k.clone(), a.get(k).cloned().unwrap_or_else(dash), b.get(k).cloned().unwrap_or_else(dash)))
        .collect()
}

/// What made two runs part by tick `tick`, their first differing one: a difference of
/// configuration, of what each plant applied (a miss in one and not the other, another
/// generation's command), of their events (a swap, a failover), or, with none of those, of the
/// programs that flew (a law, a plant, a version).
fn difference_cause(a: &Run, b: &Run, tick: u64, configs: &[(String, String, String)]) -> String {
    let mut causes = Vec::new();
    if !configs.is_empty() {
        let keys: Vec<&str> = configs.iter().map(|(k, _, _)| k.as_str()).collect();
        causes.push(format!("their configurations differ ({})", keys.join(", ")));
    }
    let applied = |row: &pb::DeadlineLedger| match (row.missed, row.applied_generation) {
        (true, _) => "missed its command (the plant held one)".to_string(),
        (false, Some(g)) => format!("applied generation {g}'s command on time"),
        (false, None) => "applied no command".to_string(),
    };
    let mut rows = a.flight.ledger.iter().zip(&b.flight.ledger).take_while(|(ra, _)| ra.tick <= tick);
    if let Some((ra, rb)) = rows.find(|(ra, rb)| ra.missed != rb.missed || ra.applied_generation != rb.applied_generation) {
        causes.push(format!("at tick {} A {} and B {}", ra.tick, applied(ra), applied(rb)));
    }
    let events = |run: &Run| -> Vec<(u64, String)> {
        run.flight.events.iter().filter(|e| e.tick <= tick).map(|e| (e.tick, e.name.clone())).collect()
    };
    let (ea, eb) = (events(a), events(b));
    if let Some(i) = (0..ea.len().max(eb.len())).find(|&i| ea.get(i) != eb.get(i)) {
        let say = |e: Option<&(u64, String)>| e.map_or("nothing".to_string(), |(t, name)| format!("{name} at tick {t}"));
        causes.push(format!("their events part: A has {}, B {}", say(ea.get(i)), say(eb.get(i))));
    }
    if causes.is_empty() {
        let program = |run: &Run| {
            graph::flight_log::FlightInfo::of(&run.flight).ok().flatten().map_or_else(|| "unknown".to_string(), |i| i.program())
        };
        causes.push(format!(
            "no configuration, miss or event precedes it: the programs differ (A: {} with {}, B: {} with {})",
            program(a),
            a.report.controller,
            program(b),
            b.report.controller
        ));
    }
    causes.join("; ")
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
    // The flight's own facts beside its configuration file: what the command line chose.
    let facts = |r: &FlightReport| {
        [
            ("seed", r.seed.to_string()),
            ("mode", r.mode.name().to_string()),
            ("controller", r.controller.clone()),
            ("scenario", r.scenario.clone()),
            ("wind", r.wind.to_string()),
            ("duration", r.duration.to_string()),
        ]
    };
    let mut configs: Vec<(String, String, String)> = facts(&a.report)
        .into_iter()
        .zip(facts(&b.report))
        .filter(|((_, va), (_, vb))| va != vb)
        .map(|((key, va), (_, vb))| (format!("flight.{key}"), va, vb))
        .collect();
    configs.extend(config_differences(&a.config, &b.config));
    let mut config_table = Table::new("configuration differences (the flight, config.toml)", &["A", "B"]);
    for (key, va, vb) in &configs {
        config_table.row(vec![key.clone(), va.clone(), vb.clone()]);
    }
    if configs.is_empty() {
        config_table.note = Some("the two configurations are the same, key for key".into());
    }
    text += "\n";
    text += &config_table.to_text();
    let digests = match first_difference(&a.flight.truth, &b.flight.truth) {
        None if a.rebuilt.truth_digest == b.rebuilt.truth_digest => {
            format!("truth digests equal ({}): the runs are bit-identical", a.rebuilt.truth_digest)
        }
        None => format!(
            "truth digests DIFFER ({} against {}) though every truth sample is equal",
            a.rebuilt.truth_digest, b.rebuilt.truth_digest
        ),
        Some((tick, how)) => format!(
            "truth digests DIFFER ({} against {}): first differing tick {tick}: {how}; cause: {}",
            a.rebuilt.truth_digest,
            b.rebuilt.truth_digest,
            difference_cause(&a, &b, tick, &configs)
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
    let tables: Vec<Table> = tables.into_iter().chain(std::iter::once(config_table)).collect();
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
