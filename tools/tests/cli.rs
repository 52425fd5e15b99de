//! The `kestrel wind` and `kestrel open-loop` commands, run as a user runs them: the built binary,
//! its files, its printout and its exit status.

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

/// A path under the temp directory unique to this process and call, removed when dropped.
struct TempPath(PathBuf);

impl TempPath {
    fn new(name: &str) -> Self {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        Self(std::env::temp_dir().join(format!("kestrel-cli-{}-{n}-{name}", std::process::id())))
    }

    fn arg(&self) -> &str {
        self.0.to_str().expect("UTF-8 temp path")
    }
}

impl Drop for TempPath {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn kestrel(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .env("RUST_LIB_BACKTRACE", "0")
        .output()
        .expect("run the kestrel binary")
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// The printed (sample std, model std) of `channel` from `kestrel wind`'s table.
fn printed_stds(text: &str, channel: &str) -> (f64, f64) {
    let line =
        text.lines().find(|l| l.split_whitespace().next() == Some(channel)).unwrap_or_else(|| panic!("no row for {channel} in:\n{text}"));
    let numbers: Vec<f64> = line.split_whitespace().skip(1).take(2).map(|x| x.parse().expect("a number")).collect();
    (numbers[0], numbers[1])
}

/// `kestrel wind` writes the header `t,u,v,w,p,q,r` and one row per step (t = i dt, seven
/// finite numbers), and prints per channel the sample std of what it wrote next to the model's.
/// The printed sample stds (6 decimals) are recomputed from the file; the model std of w is
/// 0.1 W20 (docs/model.md, section 6).
#[test]
fn wind_writes_the_series_and_prints_the_statistics() {
    let out = TempPath::new("wind.csv");
    let output =
        kestrel(&["wind", "--w20", "20", "--altitude", "5", "--duration", "30", "--dt", "0.002", "--seed", "3", "--out", out.arg()]);
    assert!(output.status.success(), "stderr: {}", stderr(&output));
    let text = std::fs::read_to_string(&out.0).expect("wind.csv written");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,u,v,w,p,q,r"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse::<f64>().expect("a number")).collect()).collect();
    assert_eq!(rows.len(), 15_000, "30 s at 2 ms");
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), 7);
        assert!((row[0] - i as f64 * 0.002).abs() < 1e-12, "t of row {i}");
        assert!(row.iter().all(|x| x.is_finite()));
    }
    let printed = stdout(&output);
    for (c, name) in ["u", "v", "w", "p", "q", "r"].iter().enumerate() {
        let column: Vec<f64> = rows.iter().map(|r| r[c + 1]).collect();
        let mean = column.iter().sum::<f64>() / column.len() as f64;
        let std = (column.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (column.len() - 1) as f64).sqrt();
        let (sample, model) = printed_stds(&printed, name);
        assert!((sample - std).abs() <= 1e-6, "{name}: printed {sample}, file gives {std}");
        assert!(model > 0.0, "{name}: model std {model}");
    }
    assert_eq!(printed_stds(&printed, "w").1, 2.0);
}

/// Bad values get a non-zero exit, a message that names the flag and the value, and no file.
#[test]
fn wind_rejects_bad_values_naming_the_flag() {
    let cases: [(&[&str], &str); 7] = [
        (&["--duration", "0"], "--duration"),
        (&["--duration", "-5"], "--duration"),
        (&["--w20", "-1"], "--w20"),
        (&["--dt", "0"], "--dt"),
        (&["--dt", "-0.001"], "--dt"),
        (&["--altitude", "304.8"], "--altitude"),
        (&["--altitude", "2000"], "--altitude"),
    ];
    for (args, flag) in cases {
        let out = TempPath::new("bad-wind.csv");
        let mut all = vec!["wind", "--out", out.arg()];
        if flag != "--duration" {
            all.extend_from_slice(&["--duration", "1"]);
        }
        all.extend_from_slice(args);
        let output = kestrel(&all);
        let message = stderr(&output);
        assert!(!output.status.success(), "{args:?} was accepted");
        assert!(message.contains(flag) && message.contains(args[1]), "{args:?}: {message}");
        assert!(!out.0.exists(), "{args:?} left a file behind");
    }
    let missing_dir = std::env::temp_dir().join(format!("kestrel-no-such-dir-{}", std::process::id())).join("w.csv");
    let output = kestrel(&["wind", "--duration", "1", "--out", missing_dir.to_str().expect("UTF-8")]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("--out"), "{}", stderr(&output));
    assert!(!missing_dir.exists());
}

/// A thrust file of `rows` rows at 1 ms, every rotor at `thrust`.
fn thrust_file(rows: usize, thrust: f64) -> TempPath {
    let path = TempPath::new("thrusts.csv");
    let mut text = String::from("t,T1,T2,T3,T4\n");
    for i in 0..rows {
        text.push_str(&format!("{:?},{thrust:?},{thrust:?},{thrust:?},{thrust:?}\n", i as f64 * 0.001));
    }
    std::fs::write(&path.0, text).expect("write the thrust file");
    path
}

/// `kestrel open-loop` round trip: hover thrust M g / 4 with ground effect off keeps z at 2 m
/// (docs/model.md, section 4); the output has the 13 state columns, one row per input row, t = row's t + dt.
#[test]
fn open_loop_hover_stays_at_two_metres() {
    let hover = 2.7 * 9.81 / 4.0;
    let thrusts = thrust_file(1000, hover);
    let out = TempPath::new("states.csv");
    let output = kestrel(&["open-loop", "--thrusts", thrusts.arg(), "--out", out.arg(), "--ground-effect", "off"]);
    assert!(output.status.success(), "stderr: {}", stderr(&output));
    let text = std::fs::read_to_string(&out.0).expect("states written");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,x,y,z,vx,vy,vz,phi,theta,psi,phidot,thetadot,psidot"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse::<f64>().expect("a number")).collect()).collect();
    assert_eq!(rows.len(), 1000);
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), 13);
        assert!((row[0] - (i + 1) as f64 * 0.001).abs() < 1e-12, "t of row {i}: {}", row[0]);
        assert!((row[3] - 2.0).abs() < 1e-9, "z = {} at row {i}", row[3]);
        assert!(row[1].abs() < 1e-12 && row[2].abs() < 1e-12, "x, y at row {i}");
    }
}

/// With the default ground effect (sanchez-cuevas) the same hover thrust at z0 = 0.3 m lifts the
/// vehicle (delta > 1, docs/model.md, section 5), and `--z0` sets the start.
#[test]
fn open_loop_default_ground_effect_lifts_near_the_ground() {
    let thrusts = thrust_file(500, 2.7 * 9.81 / 4.0);
    let out = TempPath::new("states-ge.csv");
    let output = kestrel(&["open-loop", "--thrusts", thrusts.arg(), "--out", out.arg(), "--z0", "0.3"]);
    assert!(output.status.success(), "stderr: {}", stderr(&output));
    let text = std::fs::read_to_string(&out.0).expect("states written");
    let last: Vec<f64> = text.lines().last().expect("rows").split(',').map(|x| x.parse().expect("number")).collect();
    assert!(last[3] > 0.3 + 1e-3, "z = {}", last[3]);
}

/// Malformed input names its line number (header is line 1) and, for a bad value, its column;
/// it exits non-zero and writes nothing.
#[test]
fn open_loop_reports_the_line_of_a_malformed_row() {
    let cases = [
        ("t,T1,T2,T3,T4\n0,1,1,1,1\n0.001,1,1,1,1\n0.002,1,1,abc,1\n", "line 4, column 4 (T3): \"abc\" is not a number"),
        ("t,T1,T2,T3,T4\n0,1,1,1,1\n0.001,1,1,1\n", "line 3"),
        ("t,T1,T2,T3,T4\n0,1,1,1,1\n0.001,1,1,1,1\n0.002,1,1,1,1\n0.0031,1,1,1,1\n", "line 5"),
        ("t,T1,T2,T3,T4\n0,1,1,1,1\n0.001,1,inf,1,1\n", "line 3, column 3 (T2): inf is not finite"),
        ("t,T1,T2,T3,T4\n0,1,1,1,1\n0.001,1,1,1,1,2\n", "line 3"),
        ("0,1,1,1,1\n0.001,1,1,1,1\n", "line 1"),
        ("t,T1,T2,T3,T4\n0,1,1,1,1\n", "at least 2"),
        ("", "header"),
    ];
    for (content, expected) in cases {
        let input = TempPath::new("bad-thrusts.csv");
        std::fs::write(&input.0, content).expect("write the input");
        let out = TempPath::new("bad-states.csv");
        let output = kestrel(&["open-loop", "--thrusts", input.arg(), "--out", out.arg()]);
        let message = stderr(&output);
        assert!(!output.status.success(), "{content:?} was accepted");
        assert!(message.contains(expected), "{content:?}: expected {expected:?} in {message}");
        assert!(!out.0.exists(), "{content:?} left an output file");
    }
}

/// A command whose reader has gone (`kestrel config --print-defaults | true`) ends as Unix tools
/// do, by SIGPIPE, with no panic on stderr.
#[test]
fn a_closed_pipe_ends_a_printing_command_quietly() {
    use std::os::fd::{FromRawFd, OwnedFd};
    use std::os::unix::process::ExitStatusExt;
    // A pipe whose reader is closed before the command starts: its first write finds it gone.
    let mut fds = [0; 2];
    // SAFETY: pipe(2) fills the two descriptors; the read end is closed at once, the write end
    // owned by the child's stdout.
    let stdout = unsafe {
        assert_eq!(libc::pipe(fds.as_mut_ptr()), 0, "a pipe");
        libc::close(fds[0]);
        OwnedFd::from_raw_fd(fds[1])
    };
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["config", "--print-defaults"])
        .stdout(std::process::Stdio::from(stdout))
        .output()
        .expect("kestrel runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(output.status.signal(), Some(libc::SIGPIPE), "{:?}: {stderr}", output.status);
}

/// Off a terminal (a pipe, a job array's log), a batch tells its progress on stderr at every
/// tenth of its ticks, never on stdout.
#[test]
fn progress_off_a_terminal_is_told_in_lines_on_stderr() {
    let output = kestrel(&["sim", "--seeds", "20", "--duration", "5"]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stderr = String::from_utf8_lossy(&output.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("progress: ")).collect();
    // 20 seeds x 3 controllers x 5000 ticks, each run told of at its end: every tenth is crossed.
    assert!(lines.len() >= 5 && lines.iter().all(|l| l.contains("% of 300000 ticks")), "{stderr}");
    assert!(!String::from_utf8_lossy(&output.stdout).contains("progress: "));
}
