//! What the process-graph tests share: flying through the library (`kestrel::flight`, with the
//! command line's own parser) or as a `kestrel fly` process in the background, finding a run's
//! processes by their command lines, signalling them, waiting for one to start, and checking
//! that a run leaves nothing behind; and saying what a run's processes were doing when a wait
//! failed, so that a failure on a CI machine can be read from its log alone.

#![allow(dead_code)] // each test binary uses its own part

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

use clap::Parser;
use controller::LawKind;
use graph::Config;
use kestrel::flight::{Flight as LibraryFlight, FlightReport};
use runtime::channel::Namespace;

/// The `kestrel` program of this build.
pub const KESTREL: &str = env!("CARGO_BIN_EXE_kestrel");

/// Another program of the workspace, built into the same directory as `kestrel` by the same
/// `cargo test` (`external_pd`, the tests' `faulty_controller`).
pub fn sibling(name: &str) -> PathBuf {
    let path = Path::new(KESTREL).with_file_name(name);
    assert!(path.is_file(), "{} is not built: `cargo build --release --workspace` builds it", path.display());
    path
}

/// A path for a test's files that does not exist yet (a command is to make it, or must not).
pub fn unused_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kestrel-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A fresh, empty directory for a test's runs.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = unused_dir(name);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Run `kestrel ARGS` to its end.
pub fn kestrel(args: &[&str]) -> Output {
    Command::new(KESTREL).args(args).output().expect("kestrel runs")
}

/// A configuration file in `dir` whose flight log holds every tick whole (`[record]
/// sample_every = 1`), for a test that reads each tick's wall-clock stamps from the messages'
/// headers (a restored sample has none): its path, for `--config`.
pub fn every_tick_config(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("every-tick.toml");
    std::fs::write(&path, "[record]\nsample_every = 1\n").expect("write the configuration");
    path
}

/// Every safe command of the run in `run` follows the documented rule (docs/architecture.md §7):
/// it begins only after more than `m` ticks in a row on which the plant had no command, whoever
/// missed them (a plant that woke late and caught up, a controller and standby late together).
/// Under the normal scheduler on a loaded machine that can happen to any flight; a safe command
/// that begins any other way is a bug.
pub fn assert_safe_commands_follow_unanswered_runs(run: &Path, m: u64) {
    let log = graph::flight_log::read(&run.join("flight.mcap")).expect("the flight log reads");
    let missed: std::collections::HashMap<u64, bool> = log.ledger.iter().map(|r| (r.tick, r.missed)).collect();
    let safe = runtime::protocol::AckKind::SafeCommand as u64;
    for event in log.events.iter().filter(|e| e.kind == safe) {
        let run_of_misses = (event.tick.saturating_sub(m)..=event.tick).all(|k| missed.get(&k) == Some(&true));
        assert!(event.tick >= m && run_of_misses, "a safe command at tick {} without {m} missed ticks before it", event.tick);
    }
}

/// The rows of the run's `trajectory.csv` (the header left out), as `kestrel report RUN --csv`
/// derives it from the flight log: a run directory holds no CSV unless `[record] trajectory`.
pub fn trajectory_rows(run: &Path) -> Vec<String> {
    let out = run.join("derived");
    let output = kestrel(&["report", run.to_str().expect("utf-8"), "--csv", "--out", out.to_str().expect("utf-8")]);
    assert!(output.status.success(), "kestrel report --csv: {}", String::from_utf8_lossy(&output.stderr));
    std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv").lines().skip(1).map(String::from).collect()
}

/// `kestrel fly`'s flags, parsed by its own parser.
#[derive(Parser)]
struct FlyCommand {
    #[command(flatten)]
    args: kestrel::fly::FlyArgs,
}

/// Fly `kestrel fly ARGS` through the library, its run directory under `dir`; the report, or
/// why the flight could not be flown. Nothing of the run may be left behind either way.
pub fn try_fly(args: &[&str], dir: &Path) -> anyhow::Result<FlightReport> {
    let parsed = FlyCommand::try_parse_from(["fly"].iter().chain(args).copied().chain(["--run-dir", dir.to_str().expect("utf-8")]))?;
    let mut plan = kestrel::fly::plan(&parsed.args)?;
    plan.executable = KESTREL.into();
    plan.live = false;
    plan.handle_signals = false;
    let flight = LibraryFlight::prepare(plan)?;
    let run_id = flight.run_id().to_string();
    let report = flight.fly();
    assert_nothing_left(&run_id);
    report
}

/// [`try_fly`], which must succeed.
pub fn fly(args: &[&str], dir: &Path) -> FlightReport {
    try_fly(args, dir).unwrap_or_else(|e| panic!("kestrel fly {}: {e:#}", args.join(" ")))
}

/// The flags of an s1 flight with W20 = 20 m/s and `law`, `seed`, `mode`, `duration`.
pub fn s1_flags(law: LawKind, seed: u64, mode: &str, duration: f64) -> Vec<String> {
    [
        "--scenario",
        "s1",
        "--wind",
        "20",
        "--controller",
        law.name(),
        "--mode",
        mode,
        "--seed",
        &seed.to_string(),
        "--duration",
        &duration.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The in-process configuration of an s1 flight with `wind`, `duration` and `seed`.
pub fn s1_config(wind: f64, duration: f64, seed: u64) -> Config {
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(wind);
    config.scenario.duration = Some(duration);
    config.seed = seed;
    config
}

/// A `kestrel fly` process in the background, with its run id read from its first line.
pub struct FlyProcess {
    pub child: Child,
    pub run_id: String,
    pub dir: PathBuf,
}

/// Start `kestrel fly ARGS --run-dir DIR` in the background (its stderr to `stderr`).
pub fn start(args: &[&str], dir: &Path, stderr: Stdio) -> FlyProcess {
    start_command(Command::new(KESTREL), args, dir, stderr)
}

/// [`start`] with `command` as the program (another user's, another environment): `kestrel`
/// or a wrapper that runs it.
pub fn start_command(mut command: Command, args: &[&str], dir: &Path, stderr: Stdio) -> FlyProcess {
    let mut child =
        command.arg("fly").args(args).arg("--run-dir").arg(dir).stdout(Stdio::piped()).stderr(stderr).spawn().expect("kestrel starts");
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().expect("piped")).read_line(&mut first).expect("first line");
    let run_id =
        first.strip_prefix("run ").and_then(|l| l.split(':').next()).unwrap_or_else(|| panic!("no run id line: {first:?}")).to_string();
    FlyProcess { child, run_id, dir: dir.to_path_buf() }
}

impl FlyProcess {
    /// Wait until the plant has published its first sensors: every process of the start-up was
    /// ready and the clock runs. A start can take seconds.
    pub fn wait_for_plant(&mut self) {
        wait_for_role(&mut self.child, &self.run_id, "plant", None, Duration::from_secs(30), None);
        wait_for_clock(&mut self.child, &self.run_id);
    }

    /// `after` the clock's start, SIGKILL the run's `role`: timed from the clock's start, so that
    /// a slow start moves the kill along.
    pub fn kill_after_start(&mut self, role: &str, after: Duration) {
        self.wait_for_plant();
        std::thread::sleep(after);
        let pid = role_pid(&self.run_id, role, None).unwrap_or_else(|| panic!("the {role} process is running"));
        sigkill(pid);
    }

    /// Wait until the supervisor's swap channel exists (it does once its namespace does).
    pub fn wait_for_swap_channel(&self) {
        let namespace = Namespace::new(&self.run_id).expect("namespace");
        let deadline = Instant::now() + Duration::from_secs(10);
        while !namespace.has_channel(&runtime::protocol::SWAP_REQUEST).unwrap_or(false) {
            assert!(Instant::now() < deadline, "the flight never opened its swap_request channel");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// `kestrel swap --run ID ARGS`.
    pub fn swap(&self, args: &[&str]) -> Output {
        Command::new(KESTREL).args(["swap", "--run", &self.run_id]).args(args).output().expect("kestrel swap runs")
    }

    /// Send `signal` to the supervisor.
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill with a valid pid and signal.
        unsafe { libc::kill(self.child.id() as i32, signal) };
    }

    /// Wait for the supervisor; its exit status and the run's report. Nothing of the run may be
    /// left behind.
    pub fn finish(mut self) -> (ExitStatus, FlightReport) {
        let output = std::mem::replace(&mut self.child, Command::new("true").spawn().expect("true runs"))
            .wait_with_output()
            .expect("supervisor ends");
        let path = self.dir.join(&self.run_id).join("report.json");
        let report =
            FlightReport::read(&path).unwrap_or_else(|e| panic!("{e:#}; the supervisor said: {}", String::from_utf8_lossy(&output.stderr)));
        assert_nothing_left(&self.run_id);
        (output.status, report)
    }
}

/// Nothing of the run in `/dev/shm`, its iceoryx2 root, its lock, or the process table.
pub fn assert_nothing_left(run_id: &str) {
    assert!(Namespace::leftovers(run_id).is_empty(), "run {run_id} left in /dev/shm: {:?}", Namespace::leftovers(run_id));
    assert!(!Namespace::root(run_id).exists(), "run {run_id} left its iceoryx2 root {}", Namespace::root(run_id).display());
    let lock = runtime::runs::lock_path(run_id);
    assert!(!lock.exists(), "run {run_id} left its lock {}", lock.display());
    // Reaped children vanish from /proc at once; allow the kernel a moment.
    let deadline = Instant::now() + Duration::from_secs(2);
    while !processes_of(run_id).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(processes_of(run_id).is_empty(), "run {run_id} left processes:\n{}", describe_processes(run_id));
}

/// One process of a run: its pid and its command line.
pub struct RoleProcess {
    pub pid: u32,
    pub args: Vec<String>,
}

impl RoleProcess {
    fn has(&self, flag: &str, value: &str) -> bool {
        self.args.windows(2).any(|w| w[0] == flag && w[1] == value)
    }

    /// `kestrel role ROLE ...`, of `generation` if one is given.
    pub fn is(&self, role: &str, generation: Option<u64>) -> bool {
        self.has("role", role) && generation.is_none_or(|g| self.has("--generation", &g.to_string()))
    }
}

/// The processes whose command line names the run.
pub fn processes_of(run_id: &str) -> Vec<RoleProcess> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let args: Vec<String> = String::from_utf8_lossy(&cmdline).split('\0').map(String::from).collect();
        if args.iter().any(|arg| arg == run_id) {
            found.push(RoleProcess { pid, args });
        }
    }
    found
}

/// SIGKILL `pid`: a death the process cannot see coming or clean up after.
pub fn sigkill(pid: u32) {
    // SAFETY: kill with a pid and a signal number has no memory effects.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
}

/// Whether a logged command reached its deadline: published by the plant's budget after its
/// tick's scheduled wake, for a flight with the default config's rate.
pub fn on_time(header: &graph::messages::Header) -> bool {
    let period_ns = (Config::default().plant.dt * 1e9).round() as u64;
    header.publish_ns <= header.scheduled_ns + runtime::pipeline::budget_ns(period_ns)
}

/// The pid of the run's `role` process (of `generation`, if given), if it is running.
pub fn role_pid(run_id: &str, role: &str, generation: Option<u64>) -> Option<u32> {
    processes_of(run_id).into_iter().find(|p| p.is(role, generation)).map(|p| p.pid)
}

/// Each process of the run with its scheduler state and kernel wait channel, a line each.
pub fn describe_processes(run_id: &str) -> String {
    let lines: Vec<String> = processes_of(run_id)
        .iter()
        .map(|p| {
            let stat = std::fs::read_to_string(format!("/proc/{}/stat", p.pid)).unwrap_or_default();
            // The state is the first field after the parenthesised command name.
            let state = stat.rsplit_once(") ").map(|(_, rest)| rest.chars().next().unwrap_or('?')).unwrap_or('?');
            let wchan = std::fs::read_to_string(format!("/proc/{}/wchan", p.pid)).unwrap_or_default();
            format!("  pid {} state {state} wchan {wchan:?}: {}", p.pid, p.args.join(" "))
        })
        .collect();
    if lines.is_empty() {
        "  (no process of the run)".into()
    } else {
        lines.join("\n")
    }
}

/// Wait up to `timeout` for the run's `role` process (of `generation`) and return its pid.
/// If the supervisor `child` ends first, or the wait times out, panic with what the supervisor
/// wrote to `stderr_log` (if its stderr goes to a file) and what the run's processes were
/// doing; a supervisor still running is killed first, so that a failed test leaves no flight
/// behind.
pub fn wait_for_role(
    child: &mut Child,
    run_id: &str,
    role: &str,
    generation: Option<u64>,
    timeout: Duration,
    stderr_log: Option<&Path>,
) -> u32 {
    let started = Instant::now();
    loop {
        if let Some(pid) = role_pid(run_id, role, generation) {
            return pid;
        }
        let ended = child.try_wait().expect("the supervisor can be waited for");
        if ended.is_some() || started.elapsed() > timeout {
            let processes = describe_processes(run_id);
            let status = match ended {
                Some(status) => format!("the supervisor ended ({status})"),
                None => {
                    let _ = child.kill();
                    let _ = child.wait();
                    // The roles die with their supervisor (their parent-death signal); their
                    // shared memory stays, so it is removed here once they are gone.
                    let deadline = Instant::now() + Duration::from_secs(2);
                    while !processes_of(run_id).is_empty() && Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    Namespace::reclaim_ended(run_id);
                    format!("the supervisor was still running after {:.1} s; killed", timeout.as_secs_f64())
                }
            };
            let stderr = stderr_log.map(|log| std::fs::read_to_string(log).unwrap_or_default()).unwrap_or_else(|| "(not kept)".into());
            panic!(
                "run {run_id}: no {role} process (generation {generation:?}): {status}\nprocesses of the run:\n{processes}\nthe supervisor's stderr:\n{stderr}"
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Wait until run `run_id`'s plant has published its first sensors (the tick board says so):
/// every process of the start-up was ready and the clock runs. Fails if `child`, the
/// supervisor, ends first, or after 30 s.
pub fn wait_for_clock(child: &mut Child, run_id: &str) {
    let node = Namespace::new(run_id).expect("namespace").node("test-clock-watch").expect("node");
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut board = None;
    loop {
        if board.is_none() {
            board = runtime::pipeline::TickReader::open(&node).expect("the tick board opens");
        }
        if board.as_ref().is_some_and(|b| b.published() > 0) {
            return;
        }
        let ended = child.try_wait().expect("the supervisor can be waited for");
        assert!(ended.is_none(), "run {run_id}: the flight ended ({ended:?}) before its clock started");
        assert!(Instant::now() < deadline, "run {run_id}: the clock did not start within 30 s:\n{}", describe_processes(run_id));
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The live view of a `kestrel fly --live` whose stdout is `stdout`: the address it names, then
/// a WebSocket connection with the Foxglove subprotocol (`foxglove.sdk.v1`), tried for a few
/// seconds while the monitor starts the server, with a read timeout of 10 s.
pub fn connect_live(stdout: &mut impl BufRead) -> tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>> {
    let mut address = None;
    let mut line = String::new();
    while address.is_none() && stdout.read_line(&mut line).expect("a line") > 0 {
        address = line.strip_prefix("live view: ws://").and_then(|rest| rest.split_whitespace().next()).map(str::to_string);
        line.clear();
    }
    connect_live_at(&address.expect("kestrel fly names the live view's address"))
}

/// [`connect_live`] to the live view at `address` (`IP:PORT`).
pub fn connect_live_at(address: &str) -> tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>> {
    use tungstenite::client::IntoClientRequest;
    let started = Instant::now();
    let socket = loop {
        let mut request = format!("ws://{address}").into_client_request().expect("a request");
        request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().expect("a header"));
        match tungstenite::connect(request) {
            Ok((socket, response)) => {
                assert_eq!(response.headers()["Sec-WebSocket-Protocol"], "foxglove.sdk.v1");
                break socket;
            }
            Err(_) if started.elapsed() < Duration::from_secs(5) => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => panic!("cannot connect to ws://{address}: {e}"),
        }
    };
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = socket.get_ref() {
        tcp.set_read_timeout(Some(Duration::from_secs(10))).expect("a read timeout");
    }
    socket
}
