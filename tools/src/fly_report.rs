//! The text report of a flight, rendered from its `report.json` (so that the two never
//! disagree), and its tables (ARCHITECTURE 4 and 8, SPEC 8), which `report.html` shows too.

use controller::LawKind;
use runtime::ScenarioId;
use serde_json::{json, Value};

use crate::summary::{paper_column, paper_rms, UNITS};
use crate::table::Table;

fn us(ns: &Value) -> String {
    ns.as_f64().map_or("—".into(), |v| format!("{:.1}", v / 1000.0))
}

pub fn render(report: &Value) -> String {
    let mut out = String::new();
    let plant = &report["plant"];
    let monitor = &report["monitor"];
    out += &format!(
        "\nFlight {}: {} with {}, W20 = {} m/s, seed {}, {} mode\n",
        report["run_id"].as_str().unwrap_or("?"),
        report["scenario"].as_str().unwrap_or("?"),
        report["controller"].as_str().unwrap_or("?"),
        report["wind"],
        report["seed"],
        report["mode"].as_str().unwrap_or("?")
    );
    out += &format!("ticks flown: {}", plant["ticks"]);
    if plant["stopped_early"] == true {
        out += "  (the clock was stopped early)";
    }
    if report["interrupted"] == true {
        out += "  (interrupted by a signal)";
    }
    out += "\n";
    for table in tables(report).iter().filter(|t| t.title.starts_with("placement") || t.title == "environment") {
        out += &table.to_text();
    }
    if let Some(d) = plant["divergence"].as_object() {
        out += &format!("DIVERGED at tick {} (t = {} s): {}\n", d["tick"], d["time"], d["cause"].as_str().unwrap_or("?"));
    }
    for death in report["deaths"].as_array().into_iter().flatten() {
        let generation = death["generation"].as_u64().map_or(String::new(), |g| format!(" (generation {g})"));
        let handled = if death["handled"] == true { "; the plant carried on without it" } else { "" };
        out += &format!(
            "PROCESS LOST: {}{generation} at tick {} ({}){handled}\n",
            death["role"].as_str().unwrap_or("?"),
            death["tick"],
            death["status"].as_str().unwrap_or("?")
        );
    }
    for event in report["events"].as_array().into_iter().flatten() {
        out += &format!("tick {}: {}", event["tick"], event["event"].as_str().unwrap_or("?"));
        match (event["previous_generation"].as_u64(), event["generation"].as_u64()) {
            (Some(previous), Some(generation)) => out += &format!(" (generation {previous} -> {generation})"),
            (None, Some(generation)) if generation > 0 => out += &format!(" (generation {generation})"),
            _ => {}
        }
        if let Some(difference) = event["max_command_difference"].as_f64() {
            out += &format!(
                "; {} consecutive on-time shadow commands, largest command difference over the shadow window {difference:.4} N",
                event["consecutive_shadow_commands"]
            );
        }
        out += "\n";
        if let (Some(before), Some(after)) = (event["position_error_rms_before"].as_f64(), event["position_error_rms_after"].as_f64()) {
            out += &format!("  position error RMS in the second before {before:.6} m, in the second after {after:.6} m\n");
        }
        if let Some(near) = event["misses_within_100_ticks"].as_array() {
            out += &format!("  misses within 100 ticks of it: {:?}\n", near.iter().filter_map(Value::as_u64).collect::<Vec<_>>());
        }
    }
    let same = |a: &Value, b: &Value| if a == b { "equal" } else { "DIFFERENT" };
    out += &format!(
        "truth digest:   plant {}  monitor {}  ({})\ncommand digest: plant {}  monitor {}  ({})\n",
        plant["truth_digest"].as_str().unwrap_or("—"),
        monitor["truth_digest"].as_str().unwrap_or("—"),
        same(&plant["truth_digest"], &monitor["truth_digest"]),
        plant["command_digest"].as_str().unwrap_or("—"),
        monitor["command_digest"].as_str().unwrap_or("—"),
        same(&plant["command_digest"], &monitor["command_digest"]),
    );
    out += &format!(
        "misses: {} (platform {}, runtime {}); refused commands {} (non-finite {}, inactive generation {}, wrong tick {})\n",
        plant["misses"],
        plant["platform_misses"],
        plant["runtime_misses"],
        plant["refused"]["total"],
        plant["refused"]["non_finite"],
        plant["refused"]["inactive_generation"],
        plant["refused"]["wrong_tick"]
    );
    out += "processes:";
    for (name, key) in [("plant", "plant"), ("observer", "observer"), ("monitor", "monitor")] {
        if !report[key].is_null() {
            out += &format!("  {name} pid {}", report[key]["pid"]);
        }
    }
    for controller in report["controllers"].as_array().into_iter().flatten() {
        out += &format!(
            "  controller {} ({}, started as {}) pid {}",
            controller["generation"],
            controller["program"].as_str().unwrap_or("?"),
            controller["started_as"].as_str().unwrap_or("?"),
            controller["pid"]
        );
    }
    out += &format!("  supervisor pid {}\n", report["supervisor_pid"]);
    out += "inputs not of the expected tick (gaps / duplicates / stale):";
    for (name, key) in [("plant", "plant"), ("observer", "observer"), ("controller", "controller_process")] {
        let r = &report[key];
        out += &format!("  {name} {}/{}/{}", r["gaps"], r["duplicates"], r["stale"]);
    }
    out += "\n";
    if let Some(dropped) = monitor["dropped"].as_array() {
        out += &format!(
            "monitor samples dropped: sensors {}, truth {}, estimate {}, command {}\n",
            dropped[0], dropped[1], dropped[2], dropped[3]
        );
    }
    for table in tables(report).iter().filter(|t| t.title.starts_with("deadline") || t.title.starts_with("tracking")) {
        out += "\n";
        out += &table.to_text();
    }
    out
}

/// The tables of a flight's report, in report order: placement and priority as granted, the
/// environment, the deadline ledger, and tracking in the layout of the paper's tables with the
/// paper's published E_RMS beside ours where the paper has the experiment.
pub fn tables(report: &Value) -> Vec<Table> {
    let mut tables = Vec::new();
    if let Some(placement) = report["placement"].as_object() {
        let mut table = Table::new("placement and priority as granted (read back)", &["cores", "policy", "priority", "memory locked", "timer slack (ns)", "refused"]);
        for (role, granted) in placement {
            let cores = granted["cores"].as_array().map(|c| c.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",")).unwrap_or_default();
            let refused: Vec<&str> = granted["refused"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
            table.row(vec![
                role.clone(),
                cores,
                granted["policy"].as_str().unwrap_or("?").to_string(),
                granted["priority"].to_string(),
                granted["memory_locked"].to_string(),
                granted["timer_slack_ns"].to_string(),
                if refused.is_empty() { "—".into() } else { refused.join("; ") },
            ]);
        }
        tables.push(table);
    }
    if let Some(env) = report["environment"].as_object() {
        let mut table = Table::new("environment", &["value"]);
        for (key, value) in env {
            table.row(vec![key.clone(), value.as_str().map_or_else(|| value.to_string(), str::to_string)]);
        }
        tables.push(table);
    }
    let monitor = &report["monitor"];
    if let Some(ledger) = monitor["ledger"].as_array() {
        let mut table = Table::new("deadline ledger (µs)", &["count", "p50", "p99", "p99.9", "p99.99", "max"]);
        for entry in ledger {
            let (name, p) = (&entry[0], &entry[1]);
            let mut row = vec![name.as_str().unwrap_or("?").to_string(), p["count"].to_string()];
            row.extend(["p50", "p99", "p999", "p9999", "max"].iter().map(|q| us(&p[*q])));
            table.row(row);
        }
        table.note = Some("lockstep has no clock: wake-up lateness is not recorded there".into());
        tables.push(table);
    }
    if let (Some(rms), Some(max)) = (monitor["tracking_rms"].as_array(), monitor["tracking_max"].as_array()) {
        let law = report["controller"].as_str().and_then(LawKind::parse);
        let scenario = report["scenario"].as_str().and_then(ScenarioId::parse);
        let paper = scenario.zip(report["wind"].as_f64()).and_then(|(s, w)| paper_rms(s, w)).zip(law);
        let mut columns = vec!["E_RMS", "E_MAX"];
        let paper_title = law.map(|l| format!("paper's published E_RMS ({})", l.name().to_uppercase()));
        if let (Some(_), Some(title)) = (&paper, &paper_title) {
            columns.push(title);
        }
        let mut table = Table::new("tracking (SPEC 8)", &columns);
        for (i, (r, m)) in rms.iter().zip(max).enumerate() {
            let mut row = vec![
                format!("{} ({})", r[0].as_str().unwrap_or("?"), UNITS.get(i).copied().unwrap_or("?")),
                format!("{:.6}", r[1].as_f64().unwrap_or(f64::NAN)),
                format!("{:.6}", m[1].as_f64().unwrap_or(f64::NAN)),
            ];
            if let Some((figures, law)) = &paper {
                row.push(figures.get(i).map_or("—".into(), |f| format!("{:.4}", f[paper_column(*law)])));
            }
            table.row(row);
        }
        let mut note = format!("rotor saturation {:.2}%", 100.0 * monitor["saturation"].as_f64().unwrap_or(0.0));
        if paper.is_some() {
            note += "; the paper's figures come from its own gains and random streams: context, never a target";
        }
        table.note = Some(note);
        tables.push(table);
    }
    tables
}

/// Ticks either side of an event whose misses the report lists (ISSUE 5: "any miss within 100
/// ticks of it").
const MISS_WINDOW: u64 = 100;

/// Add to every swap, rollback, failover and safe-command event the position error RMS over the
/// second before it and the second from it (from the run's `trajectory.csv`, one row per tick)
/// and the misses within [`MISS_WINDOW`] ticks of it (from the monitor's miss ticks).
pub fn add_event_windows(report: &mut Value, trajectory: &std::path::Path, dt: f64) {
    let errors = position_errors(trajectory).unwrap_or_default();
    let second = (1.0 / dt).round() as usize;
    let misses: Vec<u64> = report["monitor"]["miss_ticks"].as_array().into_iter().flatten().filter_map(Value::as_u64).collect();
    let rms = |range: std::ops::Range<usize>| {
        let window = errors.get(range)?;
        (!window.is_empty()).then(|| (window.iter().map(|e| e * e).sum::<f64>() / window.len() as f64).sqrt())
    };
    let Some(events) = report["events"].as_array_mut() else { return };
    for event in events.iter_mut() {
        let (Some(tick), Some(kind)) = (event["tick"].as_u64(), event["kind"].as_str()) else { continue };
        if !matches!(kind, "swap" | "rollback" | "failover" | "safe command") {
            continue;
        }
        let k = tick as usize;
        event["position_error_rms_before"] = json!(rms(k.saturating_sub(second)..k));
        event["position_error_rms_after"] = json!(rms(k..(k + second).min(errors.len())));
        let near: Vec<u64> = misses.iter().copied().filter(|t| t.abs_diff(tick) <= MISS_WINDOW).collect();
        event["misses_within_100_ticks"] = json!(near);
    }
}

/// |p_ref - p| per tick from a trajectory CSV (`trajectory::HEADER` columns).
fn position_errors(path: &std::path::Path) -> Option<Vec<f64>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    let columns: Vec<&str> = lines.next()?.split(',').collect();
    let index = |name: &str| columns.iter().position(|c| *c == name);
    let pairs: Vec<(usize, usize)> =
        [("x_d", "x"), ("y_d", "y"), ("z_d", "z")].iter().map(|(r, v)| Some((index(r)?, index(v)?))).collect::<Option<_>>()?;
    lines
        .map(|line| {
            let values: Vec<f64> = line.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect();
            let squared: f64 = pairs.iter().map(|(r, v)| Some((values.get(*r)? - values.get(*v)?).powi(2))).sum::<Option<f64>>()?;
            Some(squared.sqrt())
        })
        .collect()
}
