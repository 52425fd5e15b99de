//! A bad configuration key or value is refused at the binary edge with one message naming the
//! key, the value and what is allowed, a non-zero exit, and nothing run.

use std::process::Command;

fn sim_with_config(name: &str, text: &str) -> (bool, String, String) {
    let path = std::env::temp_dir().join(format!("kestrel-config-cli-{name}-{}.toml", std::process::id()));
    std::fs::write(&path, text).expect("temp file");
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["sim", "--scenario", "s1", "--duration", "1", "--config"])
        .arg(&path)
        .output()
        .expect("kestrel runs");
    let _ = std::fs::remove_file(&path);
    (output.status.success(), String::from_utf8_lossy(&output.stdout).into_owned(), String::from_utf8_lossy(&output.stderr).into_owned())
}

#[test]
fn unknown_key_is_refused_with_its_name_and_the_allowed_keys() {
    let (ok, stdout, stderr) = sim_with_config("key", "[vehicle]\nmas = 2.7\n");
    assert!(!ok, "a bad key must fail");
    assert!(stderr.contains("`mas`") && stderr.contains("`mass`") && stderr.contains("mas = 2.7"), "message: {stderr}");
    assert_eq!(stderr.lines().count(), 1, "one message: {stderr}");
    assert!(!stdout.contains("E_RMS"), "nothing ran: {stdout}");
}

#[test]
fn out_of_range_value_is_refused_with_key_value_and_allowed_range() {
    let (ok, stdout, stderr) = sim_with_config("value", "[observer]\nw0 = 0.0\n");
    assert!(!ok, "a bad value must fail");
    assert!(stderr.contains("observer.w0") && stderr.contains("= 0") && stderr.contains("[0.01, 100] rad/s"), "message: {stderr}");
    assert_eq!(stderr.lines().count(), 1, "one message: {stderr}");
    assert!(!stdout.contains("E_RMS"), "nothing ran: {stdout}");
}

/// A fixed-length array with a value too many (or too few) is refused, never truncated.
#[test]
fn an_array_of_the_wrong_length_is_refused_with_key_value_and_length() {
    let (ok, stdout, stderr) = sim_with_config("length", "[controller.dsmndobc]\nsigma = [1,2,3,4,5]\n");
    assert!(!ok, "a fifth value must fail");
    assert_eq!(
        stderr.trim_end(),
        "error: configuration key `controller.dsmndobc.sigma` = [1, 2, 3, 4, 5] is not allowed: expected 4 values (z, phi, theta, psi)"
    );
    assert!(!stdout.contains("E_RMS"), "nothing ran: {stdout}");
}

/// `config --check` on a good file prints it resolved, then one `ok` line that keeps the
/// output a configuration (a TOML comment); exit status 0.
#[test]
fn check_of_a_good_file_prints_it_resolved_and_an_ok_verdict() {
    let path = std::env::temp_dir().join(format!("kestrel-config-cli-ok-{}.toml", std::process::id()));
    std::fs::write(&path, "seed = 7\n[vehicle]\nmass = 3.0\n").expect("temp file");
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel")).args(["config", "--check"]).arg(&path).output().expect("runs");
    let _ = std::fs::remove_file(&path);
    assert_eq!(output.status.code(), Some(0), "{}", String::from_utf8_lossy(&output.stderr));
    let text = String::from_utf8(output.stdout).expect("utf-8");
    assert_eq!(text.lines().last(), Some(format!("# {}: ok, a valid configuration (s1 with seed 7)", path.display()).as_str()));
    let resolved = graph::Config::from_toml(&text, "printed").expect("the output is a configuration");
    assert_eq!((resolved.seed, resolved.vehicle.mass), (7, 3.0));
}

#[test]
fn defaults_printed_by_the_cli_parse_back_to_the_defaults() {
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel")).args(["config", "--print-defaults"]).output().expect("runs");
    assert!(output.status.success());
    let text = String::from_utf8(output.stdout).expect("utf-8");
    let parsed = graph::Config::from_toml(&text, "printed defaults").expect("printed defaults parse");
    assert_eq!(parsed, graph::Config::default());
}

/// `--print-defaults` puts a comment line (description and unit) above every key, and the
/// output is still a configuration that `config --check` accepts.
#[test]
fn printed_defaults_describe_every_key_and_check_ok() {
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel")).args(["config", "--print-defaults"]).output().expect("runs");
    assert!(output.status.success());
    let text = String::from_utf8(output.stdout).expect("utf-8");
    let lines: Vec<&str> = text.lines().collect();
    let mut keys = 0;
    for (i, line) in lines.iter().enumerate() {
        if line.contains(" = ") && !line.starts_with('#') {
            keys += 1;
            let comment = i.checked_sub(1).map(|j| lines[j]).unwrap_or_default();
            assert!(comment.starts_with("# ") && comment.len() > 10, "`{line}` has no description above it:\n{text}");
        }
    }
    assert!(keys >= 50, "every key is printed: {keys}");
    assert_eq!(graph::Config::from_toml(&text, "printed defaults").expect("parses"), graph::Config::default());
    let path = std::env::temp_dir().join(format!("kestrel-config-cli-commented-{}.toml", std::process::id()));
    std::fs::write(&path, &text).expect("temp file");
    let check = Command::new(env!("CARGO_BIN_EXE_kestrel")).args(["config", "--check"]).arg(&path).output().expect("runs");
    let _ = std::fs::remove_file(&path);
    assert_eq!(check.status.code(), Some(0), "{}", String::from_utf8_lossy(&check.stderr));
    let verdict = String::from_utf8(check.stdout).expect("utf-8");
    assert!(verdict.trim_end().ends_with("ok, a valid configuration (s1 with seed 1)"), "{verdict}");
}

#[test]
fn unknown_wait_strategy_is_refused_with_key_value_and_the_strategies() {
    let (ok, stdout, stderr) = sim_with_config("wait", "[runtime]\nwait = \"spin\"\n");
    assert!(!ok, "a bad waiting strategy must fail");
    assert!(
        stderr.contains("runtime.wait") && stderr.contains("\"spin\"") && stderr.contains("\"event\"") && stderr.contains("\"busy\""),
        "message: {stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "one message: {stderr}");
    assert!(!stdout.contains("E_RMS"), "nothing ran: {stdout}");
}

#[test]
fn busy_wait_strategy_parses_and_prints_back() {
    let config = graph::Config::from_toml("[runtime]\nwait = \"busy\"\n", "test").expect("busy is allowed");
    assert_eq!(config.runtime.wait, Some(runtime::channel::WaitStrategy::Busy));
    assert!(config.to_toml().contains("wait = \"busy\""), "{}", config.to_toml());
}
