//! What `kestrel sim` prints says what it measured: the observer's two pairings, labelled, one
//! table per controller; a single seed without a spread; a landing's length as flown, and its
//! trajectory marking the ticks after touchdown.

mod common;

use common::{kestrel, temp_dir};

fn sim(args: &[&str]) -> String {
    let mut all = vec!["sim"];
    all.extend_from_slice(args);
    let output = kestrel(&all);
    assert!(output.status.success(), "kestrel {}: {}", all.join(" "), String::from_utf8_lossy(&output.stderr));
    String::from_utf8(output.stdout).expect("utf-8")
}

/// The rows of the observer table titled `title`: channel, then the cells.
fn observer_rows(text: &str, title: &str) -> Vec<Vec<String>> {
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.iter().position(|l| *l == title).unwrap_or_else(|| panic!("no table {title:?} in:\n{text}"));
    lines[start + 2..start + 6].iter().map(|l| l.split_whitespace().map(String::from).collect()).collect()
}

#[test]
fn each_controller_has_its_observer_table_with_both_pairings_labelled() {
    let dir = temp_dir("sim-observer");
    let json = dir.join("s3.json");
    let text = sim(&["--scenario", "s3+", "--duration", "1", "--controller", "dsmndobc,pd", "--json", json.to_str().expect("utf-8")]);
    for label in ["corr(d_hat_k, d_{k-1})", "corr(d_hat_k, d_k)", "RMS(d_hat_k - d_{k-1})", "RMS(d_hat_k - d_k)", "corr(d_hat_k, lumped)"] {
        assert_eq!(text.matches(label).count(), 2, "{label} heads both controllers' tables:\n{text}");
    }
    let (dsmndobc, pd) = (observer_rows(&text, "observer, DSMNDOBC runs"), observer_rows(&text, "observer, PD (ours) runs"));
    assert_eq!(dsmndobc[0][0], "z");
    assert_eq!(dsmndobc[0].len(), 7, "z and six figures: {:?}", dsmndobc[0]);
    assert_ne!(dsmndobc, pd, "in s3 each controller's run gives its observer its own figures");
    assert!(text.contains("PD (ours) does not use d_hat"), "{text}");
    // One seed: no spread anywhere.
    assert!(!text.contains('±'), "a single seed has no ± :\n{text}");
    let figures: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).expect("the JSON")).expect("JSON");
    let controller = &figures["scenarios"][0]["controllers"][0];
    assert!(controller["channels"]["z"]["rms_sd"].is_null(), "one seed has no sd: {controller}");
    let observer = &controller["runs"][0]["observer"][0];
    for key in ["correlation_with_previous_tick", "correlation_with_same_tick", "rms_error_against_previous_tick", "lumped_correlation"] {
        assert!(observer[key].is_f64(), "{key}: {observer}");
    }
    // The printed z figures are the JSON's.
    let previous = observer["correlation_with_previous_tick"].as_f64().expect("a number");
    assert_eq!(dsmndobc[0][2], format!("{previous:.4}"));
    // Two seeds: mean ± sd.
    let text = sim(&["--scenario", "s1", "--duration", "1", "--controller", "pd", "--seeds", "2"]);
    assert!(text.contains('±'), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_landing_reports_the_length_flown_and_marks_the_ticks_after_touchdown() {
    let dir = temp_dir("sim-land");
    let csv = dir.join("land.csv");
    let text = sim(&["--scenario", "land", "--controller", "pd", "--trajectory", csv.to_str().expect("utf-8")]);
    assert!(text.contains("at most 40 s (each run stops 2 s after its touchdown)"), "{text}");
    let line = text.lines().find(|l| l.trim_start().starts_with("PD (ours)") && l.contains("seed 1")).expect("a touchdown row");
    let numbers: Vec<f64> = line.split_whitespace().filter_map(|w| w.parse().ok()).collect();
    let (touchdown, flown) = (numbers[1], numbers[numbers.len() - 1]);
    assert!((flown - (touchdown + 2.0)).abs() < 1e-9, "flown {flown} s = touchdown {touchdown} s + 2 s: {line}");
    let content = std::fs::read_to_string(&csv).expect("the trajectory");
    let mut lines = content.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    assert_eq!(header.last(), Some(&"touched_down"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len() as f64, (flown * 1000.0).round(), "a row per tick flown");
    let after: Vec<&Vec<&str>> = rows.iter().filter(|r| r.last() == Some(&"1")).collect();
    assert_eq!(after.len(), 2000, "touchdown and the 2 s after it are marked");
    assert_eq!(format!("{:.3}", after[0][0].parse::<f64>().expect("t")), format!("{touchdown:.3}"), "from the touchdown tick on");
    assert!(rows[..rows.len() - 2000].iter().all(|r| r.last() == Some(&"0")), "and no tick before it");
    let _ = std::fs::remove_dir_all(&dir);
}
