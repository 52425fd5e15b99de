//! Bad input, tried as a user tries it (issue 12, points 8 and 9): `kestrel config --check` on
//! hundreds of configurations mutated from the defaults (wrong array lengths; huge, tiny,
//! negative, NaN and infinite values in every numeric key; wrong types; broken files), each of
//! which must end as documented: never a panic; a bad one refused with exactly one line naming
//! its key and exit status 2; a good one printed resolved with an `ok` verdict and exit status
//! 0. Then negative and out-of-range flag values, `--out` equal to an input, and the exit status
//! of a completed, a refused and a diverged run.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use toml::{Table, Value};

const KESTREL: &str = env!("CARGO_BIN_EXE_kestrel");

fn kestrel(args: &[&str]) -> Output {
    Command::new(KESTREL).args(args).env("RUST_BACKTRACE", "0").env("RUST_LIB_BACKTRACE", "0").output().expect("run the kestrel binary")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A directory of this test's files, removed when dropped.
struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("kestrel-bad-input-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }

    fn file(&self, name: &str, content: &[u8]) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, content).expect("write a test file");
        path
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

// ---------------------------------------------------------------------------------------------
// The documented ranges (docs/model.md §2), as the oracle of the fuzzing
// ---------------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug)]
enum Kind {
    /// A float in [min, max].
    Float(f64, f64),
    /// An integer in [min, max].
    Int(i64, i64),
    /// N floats, each in [min, max].
    Array(usize, f64, f64),
}

/// Every numeric key of the configuration with its documented range.
fn documented() -> Vec<(&'static str, Kind)> {
    use Kind::*;
    let turn = 2.0 * std::f64::consts::PI;
    vec![
        ("seed", Int(0, i64::MAX)),
        ("scenario.wind", Float(0.0, 100.0)),
        ("scenario.duration", Float(1e-4, 86_400.0)),
        ("scenario.max_tilt", Float(0.01, std::f64::consts::PI)),
        ("scenario.max_position_error", Float(0.01, 1000.0)),
        ("plant.dt", Float(1e-4, 0.02)),
        ("plant.substeps", Int(1, 1000)),
        ("vehicle.mass", Float(0.01, 100.0)),
        ("vehicle.gravity", Float(0.1, 100.0)),
        ("vehicle.inertia_x", Float(1e-6, 10.0)),
        ("vehicle.inertia_y", Float(1e-6, 10.0)),
        ("vehicle.inertia_z", Float(1e-6, 10.0)),
        ("vehicle.arm_length", Float(0.01, 10.0)),
        ("vehicle.rotor_radius", Float(0.005, 5.0)),
        ("vehicle.rotor_spacing", Float(0.01, 20.0)),
        ("vehicle.drag_torque_ratio", Float(1e-4, 1.0)),
        ("vehicle.thrust_max", Float(0.0, 1e6)),
        ("vehicle.span", Float(0.01, 20.0)),
        ("wind.direction", Float(-turn, turn)),
        ("wind.translational_gain", Float(0.0, 10.0)),
        ("wind.rotational_gain", Float(0.0, 10.0)),
        ("wind.drag_coefficient", Float(0.0, 10.0)),
        ("wind.rotational_drag_coefficient", Float(0.0, 0.1)),
        ("wind.ramp_time", Float(0.0, 3600.0)),
        ("wind.roughness_length", Float(1e-5, 0.5)),
        ("wind.noise_sample_time", Float(0.0, 1.0)),
        ("noise.position", Float(0.0, 1.0)),
        ("noise.velocity", Float(0.0, 1.0)),
        ("noise.attitude", Float(0.0, 0.1)),
        ("noise.rate", Float(0.0, 1.0)),
        ("noise.correlation_time", Float(1e-3, 3600.0)),
        ("observer.eta", Array(4, 0.1, 1000.0)),
        ("observer.w0", Float(0.01, 100.0)),
        ("controller.outer_loop.kp", Array(2, 0.0, 100.0)),
        ("controller.outer_loop.kd", Array(2, 0.0, 100.0)),
        ("controller.outer_loop.max_tilt", Float(0.01, 1.5)),
        ("controller.outer_loop.min_vertical_acceleration", Float(0.01, 1.0)),
        ("controller.command_filter.natural_frequency", Float(0.1, 1000.0)),
        ("controller.command_filter.damping", Float(0.05, 10.0)),
        ("controller.dsmndobc.k1", Array(4, 0.0, 1000.0)),
        ("controller.dsmndobc.k2", Array(4, 0.0, 1000.0)),
        ("controller.dsmndobc.sigma", Array(4, 0.0, 1000.0)),
        ("controller.pd.kp", Array(4, 0.0, 1e5)),
        ("controller.pd.kd", Array(4, 0.0, 3000.0)),
        ("controller.smc.k1", Array(4, 0.0, 1000.0)),
        ("controller.smc.k2", Array(4, 0.0, 1000.0)),
        ("controller.smc.switching_gain", Array(4, 0.0, 1000.0)),
        ("controller.smc.boundary_layer", Float(1e-4, 10.0)),
        ("swap.shadow_commands", Int(1, 1000)),
        ("swap.tolerance", Float(0.0, 1e6)),
        ("failover.misses", Int(1, 1000)),
        ("failover.safe_thrust", Float(0.0, 1e6)),
    ]
}

/// The companions a value at the end of its range needs to make a consistent vehicle (the
/// cross-key rules of docs/model.md §2.1 and §2.7).
fn companions(key: &str, value: f64) -> Vec<(&'static str, Value)> {
    match key {
        // More than M g / 4 of thrust per rotor, or no limit.
        "vehicle.mass" | "vehicle.gravity" if value > 5.0 => vec![("vehicle.thrust_max", Value::Float(0.0))],
        "vehicle.rotor_radius" if value > 0.16 => vec![("vehicle.rotor_spacing", Value::Float(2.0 * value))],
        "vehicle.rotor_spacing" if value < 0.254 => vec![("vehicle.rotor_radius", Value::Float(value / 2.0))],
        "vehicle.thrust_max" if value > 0.0 && value < 6.7 => vec![("vehicle.mass", Value::Float(0.01))],
        // At least one step.
        "scenario.duration" if value < 0.001 => vec![("plant.dt", Value::Float(1e-4))],
        _ => Vec::new(),
    }
}

/// Whether `value` of `key` is allowed: in its range, and for the thrust limit, 0 (no limit) or
/// more than M g / 4 of the lightest vehicle ([`companions`] makes it the lightest).
fn allowed(key: &str, value: f64, min: f64, max: f64) -> bool {
    let in_range = value >= min && value <= max;
    match key {
        "vehicle.thrust_max" => in_range && (value == 0.0 || value > 0.01 * 9.81 / 4.0),
        _ => in_range,
    }
}

/// Set the dotted `key` of `table` to `value`, making the tables on the way.
fn set(table: &mut Table, key: &str, value: Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().expect("a key");
    let mut here = table;
    for part in parts {
        here = here.entry(part).or_insert_with(|| Value::Table(Table::new())).as_table_mut().expect("a table on the way");
    }
    here.insert(last.to_string(), value);
}

/// One mutated configuration: what it sets, and whether the documentation allows it.
struct Case {
    what: String,
    key: &'static str,
    assignments: Vec<(&'static str, Value)>,
    good: bool,
}

fn floats(values: &[f64]) -> Value {
    Value::Array(values.iter().map(|&v| Value::Float(v)).collect())
}

/// The mutations of one key.
fn mutations(key: &'static str, kind: Kind) -> Vec<Case> {
    let mut cases = Vec::new();
    let mut push = |what: String, value: Value, good: bool, extra: Vec<(&'static str, Value)>| {
        let mut assignments = vec![(key, value)];
        assignments.extend(extra);
        cases.push(Case { what, key, assignments, good });
    };
    let strange = [1e308, -1e308, 1e-300, -1.0, 0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e9, -1e-9];
    let wrong_types = [Value::String("text".into()), Value::Boolean(true), Value::Table(Table::new())];
    match kind {
        Kind::Float(min, max) => {
            for v in strange.into_iter().chain([min, max]) {
                let good = allowed(key, v, min, max);
                push(format!("{key} = {v:?}"), Value::Float(v), good, if good { companions(key, v) } else { Vec::new() });
            }
            push(format!("{key} = [1.0]"), floats(&[1.0]), false, Vec::new());
            for value in wrong_types {
                push(format!("{key} = {value}"), value, false, Vec::new());
            }
        }
        Kind::Int(min, max) => {
            for v in [-1, 0, 1, 1000, 1001, i64::MAX, i64::MIN] {
                push(format!("{key} = {v}"), Value::Integer(v), v >= min && v <= max, Vec::new());
            }
            for v in [1.5, f64::NAN, 1e308] {
                push(format!("{key} = {v:?}"), Value::Float(v), false, Vec::new());
            }
            for value in wrong_types {
                push(format!("{key} = {value}"), value, false, Vec::new());
            }
        }
        Kind::Array(n, min, max) => {
            let inside = if min > 0.0 { min } else { 1.0 };
            for len in [0, 1, n - 1, n + 1, 2 * n, 100] {
                push(format!("{key} with {len} values"), floats(&vec![inside; len]), false, Vec::new());
            }
            for v in strange.into_iter().chain([min, max]) {
                let mut values = vec![inside; n];
                values[n - 1] = v;
                push(format!("{key}[{}] = {v:?}", n - 1), floats(&values), v >= min && v <= max, Vec::new());
            }
            push(format!("{key} = {inside}"), Value::Float(inside), false, Vec::new());
            let mut mixed: Vec<Value> = vec![Value::Float(inside); n];
            mixed[0] = Value::String("a".into());
            push(format!("{key} with a string"), Value::Array(mixed), false, Vec::new());
            push(format!("{key} = \"text\""), Value::String("text".into()), false, Vec::new());
        }
    }
    cases
}

/// The configuration of `case`, as text and as the library reads it.
fn render(defaults: &Table, case: &Case) -> String {
    let mut table = defaults.clone();
    for (key, value) in &case.assignments {
        set(&mut table, key, value.clone());
    }
    toml::to_string(&table).expect("a table serialises")
}

#[test]
fn config_check_ends_every_fuzzed_file_as_documented() {
    let dir = Dir::new("fuzz");
    let defaults: Table = toml::from_str(&graph::Config::default().to_toml()).expect("the defaults are TOML");
    let mut cases: Vec<Case> = documented().into_iter().flat_map(|(key, kind)| mutations(key, kind)).collect();
    assert!(cases.len() > 600, "{} cases", cases.len());
    let mut failures = Vec::new();
    let (mut good, mut bad) = (0, 0);
    for (i, case) in cases.iter_mut().enumerate() {
        let content = render(&defaults, case);
        let path = dir.file(&format!("case-{i}.toml"), content.as_bytes());
        let output = kestrel(&["config", "--check", path.to_str().expect("UTF-8")]);
        let (stdout, stderr) = (text(&output.stdout), text(&output.stderr));
        let code = output.status.code();
        if stderr.contains("panicked") || code.is_none() || code == Some(101) {
            failures.push(format!("{}: panicked or killed ({code:?}): {stderr}", case.what));
            continue;
        }
        if case.good {
            good += 1;
            let verdict = stdout.lines().last().unwrap_or_default();
            if code != Some(0) || !(verdict.starts_with("# ") && verdict.contains(": ok, a valid configuration")) || !stderr.is_empty() {
                failures.push(format!("{}: a good file: exit {code:?}, last line {verdict:?}, stderr {stderr}", case.what));
                continue;
            }
            // What is printed is the configuration, resolved, and reads back the same.
            let printed = graph::Config::from_toml(&stdout, "printed").expect("the printed configuration reads back");
            let read = graph::Config::from_toml(&content, "case").expect("the library accepts it too");
            if printed != read {
                failures.push(format!("{}: printed {printed:?}, read {read:?}", case.what));
            }
        } else {
            bad += 1;
            let lines: Vec<&str> = stderr.lines().collect();
            if code != Some(2) || lines.len() != 1 || !stdout.is_empty() {
                failures.push(format!(
                    "{}: a bad file: exit {code:?}, {} line(s) on stderr: {stderr}, stdout {stdout:?}",
                    case.what,
                    lines.len()
                ));
                continue;
            }
            if !lines[0].contains(&format!("`{}", case.key)) {
                failures.push(format!("{}: the message does not name `{}`: {}", case.what, case.key, lines[0]));
            }
        }
    }
    println!("{} files: {good} good, {bad} bad", cases.len());
    assert!(failures.is_empty(), "{} of {} files did not end as documented:\n{}", failures.len(), cases.len(), failures.join("\n"));
}

/// Files that are not a configuration at all, or broken in their structure: refused with one
/// line, exit status 2, never a panic. An empty file is the defaults.
#[test]
fn config_check_refuses_broken_files_with_one_line() {
    let dir = Dir::new("broken");
    let mut huge = String::from("[observer]\neta = [");
    huge.push_str(&vec!["1.0"; 100_000].join(", "));
    huge.push_str("]\n");
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("an unknown key", b"[vehicle]\nmas = 2.7\n".to_vec(), "`mas`"),
        ("an unknown section", b"[vehicles]\nmass = 2.7\n".to_vec(), "vehicles"),
        ("a section that is a number", b"vehicle = 5\n".to_vec(), "vehicle"),
        ("a key given twice", b"[vehicle]\nmass = 2.7\nmass = 3\n".to_vec(), "mass"),
        ("a section given twice", b"[vehicle]\nmass = 2.7\n[vehicle]\nspan = 1\n".to_vec(), "vehicle"),
        ("an unknown scenario", b"[scenario]\nname = \"s9\"\n".to_vec(), "scenario.name"),
        ("an unknown wait strategy", b"[runtime]\nwait = \"spin\"\n".to_vec(), "runtime.wait"),
        ("an unknown coupling", b"[wind]\ncoupling = \"magic\"\n".to_vec(), "coupling"),
        ("an unknown observer mode", b"[observer]\nmode = \"third-order\"\n".to_vec(), "mode"),
        ("not TOML", b"this is not toml\n".to_vec(), "line 1"),
        ("an unterminated array", b"[observer]\neta = [1, 2,\n".to_vec(), "line"),
        ("invalid UTF-8", b"[vehicle]\nmass = \xff\xfe\n".to_vec(), "configuration"),
        ("NUL bytes", b"\0\0\0\0".to_vec(), "configuration"),
        ("a huge array", huge.into_bytes(), "observer.eta"),
    ];
    for (what, content, named) in cases {
        let path = dir.file("broken.toml", &content);
        let output = kestrel(&["config", "--check", path.to_str().expect("UTF-8")]);
        let stderr = text(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{what}: {stderr}");
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{what}: one line: {stderr}");
        assert!(stderr.contains(named), "{what}: names {named:?}: {stderr}");
        assert!(output.stdout.is_empty(), "{what}: nothing printed");
    }
    let path = dir.file("empty.toml", b"");
    let output = kestrel(&["config", "--check", path.to_str().expect("UTF-8")]);
    assert_eq!(output.status.code(), Some(0));
    let stdout = text(&output.stdout);
    assert_eq!(graph::Config::from_toml(&stdout, "printed").expect("reads back"), graph::Config::default());
    assert_eq!(
        stdout.lines().last(),
        Some(format!("# {}: ok, a valid configuration (s1 with seed 1)", path.display()).as_str()),
        "{stdout}"
    );

    let missing = dir.0.join("no-such-file.toml");
    let output = kestrel(&["config", "--check", missing.to_str().expect("UTF-8")]);
    assert_eq!(output.status.code(), Some(2));
    assert!(text(&output.stderr).contains("no-such-file.toml"));
}

// ---------------------------------------------------------------------------------------------
// Flags
// ---------------------------------------------------------------------------------------------

/// A negative or out-of-range value of a numeric flag reaches the flag's own check (clap does
/// not take `-5` for a flag): one line naming the flag, the value and what is allowed, exit
/// status 2, nothing started.
#[test]
fn numeric_flags_name_the_flag_the_value_and_the_range() {
    let dir = Dir::new("flags");
    let out = dir.0.join("out.csv");
    let out = out.to_str().expect("UTF-8");
    let cases: Vec<(Vec<&str>, &str, &str, &str)> = vec![
        (vec!["fly", "--wind", "-5"], "--wind", "-5", "[0, 100] m/s"),
        (vec!["fly", "--wind", "101"], "--wind", "101", "[0, 100] m/s"),
        (vec!["fly", "--wind", "nan"], "--wind", "NaN", "[0, 100] m/s"),
        (vec!["fly", "--duration", "-5"], "--duration", "-5", "86400"),
        (vec!["fly", "--duration", "1e9"], "--duration", "1000000000", "86400"),
        (vec!["fly", "--duration", "inf"], "--duration", "inf", "86400"),
        (vec!["fly", "--seed", "-1"], "--seed", "-1", "a whole number from 0"),
        (vec!["sim", "--wind", "-5"], "--wind", "-5", "[0, 100] m/s"),
        (vec!["sim", "--duration", "-1"], "--duration", "-1", "86400"),
        (vec!["sim", "--duration", "86401"], "--duration", "86401", "86400"),
        (vec!["sim", "--seeds", "-3"], "--seeds", "-3", "from 1 to 10000"),
        (vec!["sim", "--seeds", "0"], "--seeds", "0", "from 1 to 10000"),
        (vec!["sim", "--seed", "-1"], "--seed", "-1", "a whole number"),
        (vec!["sim", "--threads", "-2"], "--threads", "-2", "from 1 to 1024"),
        (vec!["sweep", "--wind", "-5:10:5"], "--wind", "-5:10:5", "0 <= FROM <= TO <= 100"),
        (vec!["sweep", "--wind", "-5"], "--wind", "-5", "0 <= FROM <= TO <= 100"),
        (vec!["sweep", "--wind", "10:200:5"], "--wind", "10:200:5", "0 <= FROM <= TO <= 100"),
        (vec!["sweep", "--duration", "-80"], "--duration", "-80", "86400"),
        (vec!["sweep", "--seeds", "-1"], "--seeds", "-1", "from 1 to 10000"),
        (vec!["bench", "--duration", "-5"], "--duration", "-5", "from 1 to 3600"),
        (vec!["bench", "--duration", "1e9"], "--duration", "1000000000", "from 1 to 3600"),
        (vec!["bench", "--rate", "10"], "--rate", "10", "from 50 to 10000"),
        (vec!["bench", "--remote", "--duration", "0.5"], "--duration", "0.5", "from 1 to 3600"),
        (vec!["bench", "--remote", "--rate", "20"], "--rate", "20", "from 50 to 10000"),
        (vec!["wind", "--out", out, "--w20", "-5"], "--w20", "-5", "[0, 100] m/s"),
        (vec!["wind", "--out", out, "--duration", "-5"], "--duration", "-5", "86400"),
        (vec!["wind", "--out", out, "--duration", "1e9"], "--duration", "1000000000", "86400"),
        (vec!["wind", "--out", out, "--dt", "-0.001"], "--dt", "-0.001", "[0.0001, 1] s"),
        (vec!["wind", "--out", out, "--span", "-1"], "--span", "-1", "[0.01, 20] m"),
        (vec!["wind", "--out", out, "--seed", "-1"], "--seed", "-1", "a whole number"),
        (vec!["wind", "--out", out, "--altitude", "-1"], "--altitude", "-1", "[0, 304.8) m"),
        (vec!["open-loop", "--thrusts", "t.csv", "--out", out, "--z0", "-1"], "--z0", "-1", "[0, 304.8) m"),
        (vec!["swap", "--run", "no-such-run", "--to", "pd", "--timeout", "-1"], "--timeout", "-1", "(0, 86400]"),
    ];
    for (args, flag, value, allowed) in cases {
        let output = kestrel(&args);
        let stderr = text(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{args:?}: one line: {stderr}");
        assert!(stderr.starts_with(&format!("error: {flag} ")), "{args:?}: names {flag} first: {stderr}");
        assert!(stderr.contains(value) && stderr.contains(allowed), "{args:?}: names {value:?} and {allowed:?}: {stderr}");
        assert!(!stderr.contains("unexpected argument"), "{args:?}: {stderr}");
        assert!(!Path::new(out).exists(), "{args:?}: nothing written");
    }
}

/// `--placement` names each role once (`all` first, then the roles that differ).
#[test]
fn a_role_placed_twice_is_refused_naming_the_item() {
    for (spec, item) in [("plant=0,plant=1", "`plant=1`"), ("monitor=0,all=0", "`all=0`"), ("all=0,all=0", "`all=0`")] {
        let output = kestrel(&["fly", "--mode", "lockstep", "--duration", "1", "--placement", spec]);
        let stderr = text(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{spec}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{spec}: {stderr}");
        assert!(stderr.starts_with("error: --placement ") && stderr.contains(item), "{spec}: {stderr}");
        assert!(output.stdout.is_empty(), "{spec}: no flight started");
    }
}

/// An output that is an input (by any path to it) is refused before anything is written: the
/// input is intact.
#[test]
fn an_output_equal_to_an_input_is_refused_and_the_input_kept() {
    let dir = Dir::new("same-file");
    let mut thrusts = String::from("t,T1,T2,T3,T4\n");
    for i in 0..10 {
        thrusts.push_str(&format!("{:?},6.6,6.6,6.6,6.6\n", i as f64 * 0.001));
    }
    let input = dir.file("thrusts.csv", thrusts.as_bytes());
    let link = dir.0.join("link.csv");
    std::os::unix::fs::symlink(&input, &link).expect("symlink");
    let dotted = dir.0.join(".").join("thrusts.csv");
    let config = dir.file("kestrel.toml", b"[vehicle]\nmass = 2.7\n");
    let (i, l, d, c) = (input.to_str().unwrap(), link.to_str().unwrap(), dotted.to_str().unwrap(), config.to_str().unwrap());
    let cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (vec!["open-loop", "--thrusts", i, "--out", i], "--out", "--thrusts"),
        (vec!["open-loop", "--thrusts", i, "--out", l], "--out", "--thrusts"),
        (vec!["open-loop", "--thrusts", l, "--out", d], "--out", "--thrusts"),
        (vec!["sim", "--duration", "1", "--config", c, "--json", c], "--json", "--config"),
        (vec!["sim", "--duration", "1", "--config", c, "--trajectory", c], "--trajectory", "--config"),
        (vec!["sim", "--duration", "1", "--config", c, "--flight-log", c], "--flight-log", "--config"),
        (vec!["sim", "--duration", "1", "--trajectory", i, "--flight-log", i], "--flight-log", "--trajectory"),
        (vec!["sweep", "--wind", "10", "--seeds", "1", "--duration", "1", "--config", c, "--json", c], "--json", "--config"),
    ];
    for (args, output_flag, input_flag) in cases {
        let output = kestrel(&args);
        let stderr = text(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.starts_with(&format!("error: {output_flag} ")) && stderr.contains(input_flag), "{args:?}: {stderr}");
        assert_eq!(std::fs::read_to_string(&input).unwrap(), thrusts, "{args:?}: the input is intact");
        assert_eq!(std::fs::read_to_string(&config).unwrap(), "[vehicle]\nmass = 2.7\n", "{args:?}: the configuration is intact");
    }
}

// ---------------------------------------------------------------------------------------------
// Exit status
// ---------------------------------------------------------------------------------------------

/// 0 for a completed run, 2 for bad input (nothing started), 3 for a run that diverged (its
/// tables printed first), 5 for records that could not be written.
#[test]
fn the_exit_status_says_what_happened() {
    let dir = Dir::new("exit");
    let completed = kestrel(&["sim", "--scenario", "s1", "--controller", "dsmndobc", "--duration", "2"]);
    assert_eq!(completed.status.code(), Some(0), "{}", text(&completed.stderr));
    assert!(text(&completed.stdout).contains("Truth digests:"));

    for args in [vec!["sim", "--controller", "lqr"], vec!["sim", "--scenario", "s9"], vec!["nonsense"], vec!["sim", "--no-such-flag"]] {
        let output = kestrel(&args);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {}", text(&output.stderr));
        assert_eq!(text(&output.stderr).lines().count(), 1, "{args:?}: {}", text(&output.stderr));
    }

    // A divergence limit of 1 cm: PD's altitude error passes it within two seconds, the same
    // tick every run.
    let config = dir.file("tight.toml", b"[scenario]\nmax_position_error = 0.01\n");
    let args = ["sim", "--controller", "pd", "--duration", "5", "--config", config.to_str().unwrap()];
    let diverged = kestrel(&args);
    let (stdout, stderr) = (text(&diverged.stdout), text(&diverged.stderr));
    assert_eq!(diverged.status.code(), Some(3), "{stdout}\n{stderr}");
    assert!(stdout.contains("DIVERGED: PD (ours) seed 1 at tick") && stdout.contains("Truth digests:"), "tables first: {stdout}");
    assert_eq!(stderr.lines().last(), Some("error: 1 of 1 runs diverged (DIVERGED above)"), "{stderr}");
    let again = kestrel(&args);
    assert_eq!(text(&again.stdout), stdout, "the same divergence every run");

    // The run completed but its record could not be written (a full device): 5, tables printed.
    let full = kestrel(&["sim", "--controller", "dsmndobc", "--duration", "1", "--json", "/dev/full"]);
    assert_eq!(full.status.code(), Some(5), "{}", text(&full.stderr));
    assert!(text(&full.stdout).contains("Truth digests:"));
    assert!(text(&full.stderr).contains("--json /dev/full"), "{}", text(&full.stderr));

    // The same from a sweep: the table, then 3.
    let args = ["sweep", "--controller", "pd", "--wind", "10", "--seeds", "1", "--duration", "5", "--config", config.to_str().unwrap()];
    let swept = kestrel(&args);
    assert_eq!(swept.status.code(), Some(3), "{}", text(&swept.stderr));
    assert!(text(&swept.stdout).contains("diverged at t ="), "{}", text(&swept.stdout));
}
