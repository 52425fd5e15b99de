//! What `kestrel sim` prints says what it measured: the observer's two pairings, labelled, one
//! table per controller, its rows with their units; three significant digits in every table; a
//! single seed without a spread; a landing's length as flown, its touchdowns as mean ± sd in the
//! text and the JSON, and its trajectory marking the ticks after touchdown; `s3`'s true vehicle
//! and sensor noise in its header, as the configuration has them.

mod common;

use common::{kestrel, temp_dir};

fn sim(args: &[&str]) -> String {
    let mut all = vec!["sim"];
    all.extend_from_slice(args);
    let output = kestrel(&all);
    assert!(output.status.success(), "kestrel {}: {}", all.join(" "), String::from_utf8_lossy(&output.stderr));
    String::from_utf8(output.stdout).expect("utf-8")
}

/// The cells of a table row: runs of two spaces or more part them (a cell's own spaces are single).
fn cells(line: &str) -> Vec<String> {
    line.trim().split("  ").map(str::trim).filter(|c| !c.is_empty()).map(String::from).collect()
}

/// The rows of the observer table titled `title`: channel, then the cells.
fn observer_rows(text: &str, title: &str) -> Vec<Vec<String>> {
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.iter().position(|l| l.starts_with(title)).unwrap_or_else(|| panic!("no table {title:?} in:\n{text}"));
    // A title much wider than the row names has a line of its own, above the columns' names.
    let first = if lines[start] == title { start + 2 } else { start + 1 };
    lines[first..first + 4].iter().map(|l| cells(l)).collect()
}

/// How many significant digits a figure as printed shows ("0.000261", "2.61e-4", "-1.23"):
/// from its first non-zero digit to its last digit (of the mantissa). None for 0 and NaN,
/// which have no digits to count.
fn significant_digits(figure: &str) -> Option<usize> {
    let mantissa = figure.split(['e', 'E']).next().expect("a figure").trim_start_matches('-');
    assert!(
        mantissa.chars().all(|c| c.is_ascii_digit() || c == '.') && !mantissa.is_empty() || figure == "NaN",
        "not a figure: {figure:?}"
    );
    let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
    let from_first = digits.trim_start_matches('0');
    (!from_first.is_empty()).then_some(from_first.len())
}

/// Every figure of a cell ("mean" or "mean ± sd") shows three significant digits.
fn assert_three_digits(cell: &str, context: &str) {
    for figure in cell.split(" ± ") {
        let figure = figure.trim_end_matches('%');
        if let Some(n) = significant_digits(figure) {
            assert_eq!(n, 3, "{figure:?} in {cell:?} shows {n} significant digits, not 3 ({context})");
        }
    }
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
    // The rows are the channels' disturbance accelerations, with their units (docs/model.md §8-9).
    let names: Vec<&str> = dsmndobc.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(names, ["z (m/s^2)", "phi (rad/s^2)", "theta (rad/s^2)", "psi (rad/s^2)"]);
    assert!(text.contains("in m/s^2 for z and rad/s^2 for phi, theta and psi"), "{text}");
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
    // The printed z figures are the JSON's, to three significant digits.
    for (column, key) in [(1, "rms_error_against_previous_tick"), (2, "correlation_with_previous_tick")] {
        let json = observer[key].as_f64().expect("a number");
        let printed: f64 = dsmndobc[0][column].parse().expect("a figure");
        assert_three_digits(&dsmndobc[0][column], key);
        assert!((printed - json).abs() <= 5e-3 * json.abs(), "{key}: printed {printed}, JSON {json}");
    }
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
    // One run: its figures alone, no spread.
    let summary = text.lines().find(|l| l.trim_start().starts_with("PD (ours), 1 run:")).unwrap_or_else(|| panic!("no summary:\n{text}"));
    assert!(summary.contains(&format!("touchdown at {touchdown:.3} s")) && summary.contains(&format!("flown {flown:.3} s")), "{summary}");
    assert!(!summary.contains('±'), "{summary}");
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

#[test]
fn tracking_and_observer_tables_print_three_significant_digits() {
    let text = sim(&["--scenario", "s1", "--duration", "2", "--seeds", "2"]);
    let lines: Vec<&str> = text.lines().collect();
    let mut checked = 0;
    for title in ["E_RMS", "E_MAX"] {
        let start = lines.iter().position(|l| l.starts_with(title)).unwrap_or_else(|| panic!("no {title} table:\n{text}"));
        for line in &lines[start + 1..start + 8] {
            // Channel, then one cell per controller; the paper's published column (after |)
            // keeps its own four decimals.
            let ours = line.split(" | ").next().expect("a row");
            let row = cells(ours);
            assert_eq!(row.len(), 4, "a channel and three controllers: {line:?}");
            for cell in &row[1..] {
                assert!(cell.contains(" ± "), "two seeds: mean ± sd in {line:?}");
                assert_three_digits(cell, line);
                checked += 1;
            }
        }
    }
    for label in ["DSMNDOBC", "PD (ours)", "SMC (ours)"] {
        for row in observer_rows(&text, &format!("observer, {label} runs")) {
            for cell in &row[1..] {
                assert_three_digits(cell, &row[0]);
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 2 * 7 * 3 + 3 * 4 * 4, "every cell of both tracking tables and the observer tables");
}

#[test]
fn a_landing_reports_mean_and_sd_of_its_touchdowns_in_the_text_and_the_json() {
    let dir = temp_dir("sim-land-seeds");
    let json = dir.join("land.json");
    let text = sim(&["--scenario", "land", "--controller", "pd", "--seeds", "3", "--json", json.to_str().expect("utf-8")]);
    let figures: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).expect("the JSON")).expect("JSON");
    let scenario = &figures["scenarios"][0];
    let controller = &scenario["controllers"][0];
    let runs = controller["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 3);
    let of = |key: &str| -> Vec<f64> { runs.iter().map(|r| r["touchdown"][key].as_f64().expect("every run touched down")).collect() };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let sd = |v: &[f64]| (v.iter().map(|x| (x - mean(v)).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
    let touchdown = &controller["touchdown"];
    assert_eq!(touchdown["runs"], 3, "{touchdown}");
    for key in ["time", "distance", "vertical_speed"] {
        let values = of(key);
        let (m, s) = (touchdown[key].as_f64().expect("a mean"), touchdown[&format!("{key}_sd")].as_f64().expect("an sd"));
        assert!((m - mean(&values)).abs() <= 1e-12 * mean(&values).abs().max(1.0), "{key}: mean {m} of {values:?}");
        assert!((s - sd(&values)).abs() <= 1e-9 * sd(&values).max(1e-12), "{key}: sd {s} of {values:?}");
        assert!(s > 0.0, "three seeds land apart: {key} {values:?}");
    }
    // `duration` is what the runs flew, not the 40 s limit.
    let flown: Vec<f64> = runs.iter().map(|r| r["duration_flown"].as_f64().expect("flown")).collect();
    let duration = scenario["duration"].as_f64().expect("a duration");
    assert!((duration - mean(&flown)).abs() < 1e-9, "duration {duration} is the mean flown of {flown:?}");
    assert!(duration < 40.0, "{duration}");
    assert!((scenario["duration_sd"].as_f64().expect("an sd") - sd(&flown)).abs() < 1e-9);
    assert_eq!(scenario["duration_limit"].as_f64(), Some(40.0));
    // The text: one line with the three figures as mean ± sd, as the JSON has them.
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("PD (ours), mean ± sd over 3 runs:"))
        .unwrap_or_else(|| panic!("no ± line:\n{text}"));
    let pairs: Vec<(f64, f64)> = line
        .split(": ")
        .nth(1)
        .expect("figures")
        .split(", ")
        .map(|part| {
            let words: Vec<&str> = part.split_whitespace().collect();
            let at = words.iter().position(|w| *w == "±").unwrap_or_else(|| panic!("no ± in {part:?}: {line}"));
            (words[at - 1].parse().expect("a mean"), words[at + 1].parse().expect("an sd"))
        })
        .collect();
    assert_eq!(pairs.len(), 4, "time, distance, vertical speed, flown: {line}");
    let expected = [of("time"), of("distance"), of("vertical_speed"), flown];
    for ((printed_mean, printed_sd), values) in pairs.iter().zip(&expected) {
        let tolerance = |x: f64| (5e-3 * x.abs()).max(5e-4);
        assert!((printed_mean - mean(values)).abs() <= tolerance(mean(values)), "{line}: {values:?}");
        assert!((printed_sd - sd(values)).abs() <= tolerance(sd(values)), "{line}: {values:?}");
    }
    assert!(line.contains(" s, ") && line.contains(" m from the pad") && line.contains(" m/s,"), "units: {line}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn s3_headers_state_the_true_vehicle_and_the_sensor_noise_of_the_configuration() {
    let dir = temp_dir("sim-s3-header");
    // A correlation time of this file's own: the header must read it, not know it.
    let file = dir.join("tau.toml");
    std::fs::write(&file, "[noise]\ncorrelation_time = 0.25\n").expect("write the configuration");
    let text = sim(&["--scenario", "s3", "--duration", "0.1", "--controller", "pd", "--config", file.to_str().expect("utf-8")]);
    let base = graph::Config::from_file(&file).expect("the configuration");
    for name in ["s3+", "s3-"] {
        let mut config = base.clone();
        config.scenario.name = name.into();
        let resolved = config.resolved_config();
        assert_ne!(resolved.mass_error, 0.0);
        let lines: Vec<&str> = text.lines().collect();
        let head = lines.iter().position(|l| l.starts_with(&format!("Scenario {name} "))).unwrap_or_else(|| panic!("no {name}:\n{text}"));
        let (model, sensors) = (lines[head + 1], lines[head + 2]);
        let sign = if resolved.mass_error > 0.0 { "+" } else { "-" };
        assert!(model.contains(&format!("true mass {sign}")), "{model}");
        assert!(model.contains(&format!("({} M_nom = ", 1.0 + resolved.mass_error)), "{model}");
        assert!(model.contains(&format!("({} I_nom)", 1.0 + resolved.inertia_error)), "{model}");
        let kg: f64 = model.split(" M_nom = ").nth(1).and_then(|r| r.split_whitespace().next()).and_then(|w| w.parse().ok()).expect("kg");
        assert!((kg - resolved.true_mass).abs() <= 5e-3 * resolved.true_mass, "{kg} kg against {}: {model}", resolved.true_mass);
        let percent: f64 =
            model.split("true mass ").nth(1).and_then(|r| r.split_whitespace().next()).and_then(|w| w.parse().ok()).expect("%");
        assert!((percent - 100.0 * resolved.mass_error).abs() < 0.05, "{model}");
        let noise = resolved.noise;
        assert_eq!(noise.correlation_time, 0.25, "s3 keeps [noise] correlation_time");
        for expected in [
            format!("position {} m,", noise.position),
            format!("velocity {} m/s,", noise.velocity),
            format!("attitude {} rad,", noise.attitude),
            format!("rate {} rad/s;", noise.rate),
            format!("correlated over {} s", noise.correlation_time),
        ] {
            assert!(sensors.contains(&expected), "{expected:?} in {sensors}");
        }
        assert!(noise.position > 0.0, "s3's sensors are noisy");
    }
    // The nominal vehicle and exact sensors say nothing.
    let text = sim(&["--scenario", "s1", "--duration", "0.1", "--controller", "pd"]);
    assert!(!text.contains("model uncertainty") && !text.contains("sensor noise"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
