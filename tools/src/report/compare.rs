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
