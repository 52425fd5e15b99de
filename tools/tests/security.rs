//! Owner-only, un-squattable shared memory and nothing leaked whatever dies (issue 12, points
//! 6 and 7): every file of a run is its owner's alone, the management segment included; run ids
//! cannot be guessed; a root directory or a shared-memory file another user made is refused,
//! not trusted; another user can neither open a run's files nor stop a flight from starting; a
//! user without root flies; a SIGKILLed supervisor's run is reclaimed by `kestrel clean` or the
//! next flight, and a live run never is; a `kestrel swap` that outlives its flight leaves
//! nothing; concurrent swap requests are all answered.
//!
//! The tests that need a second user run as root: they create `kestrel-probe` (`useradd -M`)
//! if it does not exist and remove it afterwards; without root they say so and pass. The tests
//! run one at a time: a flight reclaims every dead run when it starts, and one test's SIGKILLed
//! supervisor must stay dead-but-unreclaimed until that test looks at it.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::{FlyProcess, KESTREL};
use kestrel::flight::{EventKind, FlightReport};
use runtime::channel::Namespace;

mod common;

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn euid() -> u32 {
    runtime::runs::euid()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).trim().to_string()
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).trim().to_string()
}

/// The run's files in `/dev/shm`.
fn shm_files(run_id: &str) -> Vec<PathBuf> {
    Namespace::leftovers(run_id).iter().map(|name| Path::new("/dev/shm").join(name)).collect()
}

fn mode(path: &Path) -> u32 {
    std::fs::symlink_metadata(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).mode() & 0o7777
}

/// Every entry under `dir`, directories included.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            found.extend(walk(&path));
        }
        found.push(path);
    }
    found
}

/// Wait until no process of the run is left (they die with their supervisor).
fn wait_for_no_processes(run_id: &str) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !common::processes_of(run_id).is_empty() {
        assert!(Instant::now() < deadline, "the run's processes outlived their supervisor:\n{}", common::describe_processes(run_id));
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// SIGKILL a flight's supervisor and wait for it and its children.
fn kill_supervisor(flight: &mut FlyProcess) {
    common::sigkill(flight.child.id());
    let _ = flight.child.wait();
    wait_for_no_processes(&flight.run_id);
}

const PROBE: &str = "kestrel-probe";

/// A second local user for as long as a test needs one: `kestrel-probe`, made with `useradd -M`
/// if missing and removed at the end if this made it.
struct Probe {
    uid: u32,
    created: bool,
}

impl Probe {
    /// The probe user. A test that needs one cannot make its check without root and `useradd`:
    /// it fails, naming what it needs (the suite runs as root in CI, where it really runs).
    fn new() -> Self {
        assert!(
            euid() == 0,
            "this test needs root: it makes a second user ({PROBE}) with useradd to try the run from outside; run the suite as root"
        );
        let uid = || {
            let output = Command::new("id").args(["-u", PROBE]).output().ok()?;
            String::from_utf8_lossy(&output.stdout).trim().parse::<u32>().ok()
        };
        let mut created = false;
        if uid().is_none() {
            let made = Command::new("useradd").args(["-M", "-s", "/usr/sbin/nologin", PROBE]).status();
            assert!(
                made.as_ref().is_ok_and(|s| s.success()),
                "this test needs a second user: `useradd -M -s /usr/sbin/nologin {PROBE}` failed ({made:?}); install Debian's passwd package"
            );
            created = true;
        }
        Self { uid: uid().expect("the probe user exists"), created }
    }

    /// A command run as the probe user, in a clean environment (no home: `useradd -M`).
    fn command(&self, program: &str) -> Command {
        let mut command = Command::new("runuser");
        command.args(["-u", PROBE, "--", program]).env_remove("XDG_RUNTIME_DIR").env_remove("TMPDIR");
        command
    }

    fn run(&self, program: &str, args: &[&str]) -> Output {
        self.command(program).args(args).output().expect("runuser runs")
    }

    /// Whether a shell command, run as the probe, succeeds.
    fn can(&self, script: &str, args: &[&str]) -> bool {
        self.command("/bin/sh").arg("-c").arg(script).arg("sh").args(args).stderr(Stdio::null()).status().expect("sh runs").success()
    }

    /// The base the probe's runs use: it has no home, so `/tmp/kestrel-<uid>`.
    fn base(&self) -> PathBuf {
        PathBuf::from(format!("/tmp/kestrel-{}", self.uid))
    }

    /// A fresh directory of the probe's own.
    fn dir(&self, name: &str) -> PathBuf {
        let dir = common::temp_dir(name);
        std::os::unix::fs::chown(&dir, Some(self.uid), Some(self.uid)).expect("chown");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        dir
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(self.base());
        if self.created {
            let _ = Command::new("userdel").arg(PROBE).status();
        }
    }
}

/// A realtime flight under the normal scheduler (other flights may share the machine).
fn start_realtime(name: &str, seconds: u32) -> FlyProcess {
    let dir = common::temp_dir(name);
    let seconds = seconds.to_string();
    let mut flight = common::start(&["--mode", "realtime", "--duration", &seconds, "--priority", "none"], &dir, Stdio::null());
    flight.wait_for_plant();
    flight
}

fn finish(flight: FlyProcess) -> FlightReport {
    let dir = flight.dir.clone();
    let (status, report) = flight.finish();
    assert!(status.success(), "the flight failed: {report:?}");
    let _ = std::fs::remove_dir_all(dir);
    report
}

#[test]
fn every_file_of_a_run_is_its_owners_alone() {
    let _serial = serial();
    let flight = start_realtime("security-modes", 3);
    let run_id = flight.run_id.clone();
    let (seconds, random) = run_id.split_once('-').expect("<seconds>-<random>");
    assert!(seconds.bytes().all(|b| b.is_ascii_digit()), "{run_id}");
    assert!(random.len() == 8 && random.bytes().all(|b| b.is_ascii_hexdigit()), "8 random hex digits: {run_id}");

    let files = shm_files(&run_id);
    assert!(files.iter().any(|f| f.to_string_lossy().ends_with(".global_mgmt")), "the management segment is there: {files:?}");
    for file in &files {
        let metadata = std::fs::symlink_metadata(file).expect("stat");
        assert_eq!(metadata.uid(), euid(), "{}", file.display());
        assert_eq!(mode(file) & 0o077, 0, "{} is mode {:04o}", file.display(), mode(file));
    }
    let base = runtime::runs::base();
    assert_eq!(mode(&base), 0o700, "{}", base.display());
    assert_eq!(std::fs::symlink_metadata(&base).unwrap().uid(), euid());
    assert_eq!(mode(&runtime::runs::lock_path(&run_id)), 0o600);
    let root = Namespace::root(&run_id);
    let entries = walk(&root);
    assert!(!entries.is_empty(), "the run's root {} holds its files", root.display());
    for entry in &entries {
        let others = if entry.is_dir() { 0o007 } else { 0o077 };
        assert_eq!(mode(entry) & others, 0, "{} is mode {:04o}", entry.display(), mode(entry));
    }
    let run_dir = flight.dir.join(&run_id);
    assert_eq!(mode(&run_dir), 0o750, "{}", run_dir.display());

    let dir = flight.dir.clone();
    let (status, _) = flight.finish();
    assert!(status.success());
    let written: Vec<String> =
        std::fs::read_dir(&run_dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    assert!(written.iter().any(|n| n == "report.json") && written.iter().any(|n| n == "report.txt"), "{written:?}");
    assert!(written.iter().all(|n| !n.ends_with(".tmp")), "no temporary file is left: {written:?}");
    assert_eq!(mode(&run_dir.join("report.json")) & 0o077, 0);
    let _ = std::fs::remove_dir_all(dir);
}

/// A fresh temporary directory open to all (sticky, as `/tmp` is), with a short path: a base in
/// it must leave room for iceoryx2's socket paths.
fn shared_tmp() -> PathBuf {
    let dir = PathBuf::from(format!("/tmp/k{}", runtime::runs::random_hex(3)));
    std::fs::create_dir(&dir).expect("a fresh directory");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o1777)).unwrap();
    dir
}

/// `kestrel ARGS` with its base forced to `<tmp>/kestrel-<uid>` (no home, no runtime dir).
fn kestrel_in(tmp: &Path, args: &[&str]) -> Output {
    Command::new(KESTREL).args(args).env("HOME", "/nonexistent").env_remove("XDG_RUNTIME_DIR").env("TMPDIR", tmp).output().expect("runs")
}

/// What a squat is refused for, and how to make it.
type Squat<'a> = (&'static str, Box<dyn Fn() + 'a>);

#[test]
fn a_squatted_base_is_refused_with_one_message() {
    let _serial = serial();
    let tmp = shared_tmp();
    let base = tmp.join(format!("kestrel-{}", euid()));
    let runs = tmp.join("runs");
    let runs_arg = runs.to_str().unwrap();
    let elsewhere = tmp.join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    std::fs::set_permissions(&elsewhere, std::fs::Permissions::from_mode(0o700)).unwrap();

    let mut squats: Vec<Squat> = vec![
        ("is a symbolic link", Box::new(|| std::os::unix::fs::symlink(&elsewhere, &base).unwrap())),
        (
            "has mode 0777",
            Box::new(|| {
                std::fs::create_dir(&base).unwrap();
                std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o777)).unwrap();
            }),
        ),
        ("is not a directory", Box::new(|| std::fs::write(&base, "").unwrap())),
    ];
    if euid() == 0 {
        squats.push((
            "belongs to uid 65534",
            Box::new(|| {
                std::fs::create_dir(&base).unwrap();
                std::os::unix::fs::chown(&base, Some(65534), Some(65534)).unwrap();
            }),
        ));
    }
    for (why, squat) in &squats {
        squat();
        for args in [
            vec!["fly", "--mode", "lockstep", "--duration", "1", "--run-dir", runs_arg],
            vec!["clean"],
            vec!["swap", "--run", "1797439632-0123abcd", "--to", "smc"],
        ] {
            let output = kestrel_in(&tmp, &args);
            let message = stderr(&output);
            assert!(!output.status.success(), "kestrel {args:?} refused the base: {message}");
            assert_eq!(message.lines().count(), 1, "one message: {message}");
            assert!(message.contains(&base.display().to_string()) && message.contains(why) && message.contains("Remove it"), "{message}");
        }
        assert!(!runs.exists(), "nothing started");
        if std::fs::symlink_metadata(&base).is_ok_and(|m| m.is_dir()) {
            std::fs::remove_dir(&base).unwrap();
        } else {
            std::fs::remove_file(&base).unwrap();
        }
    }
    // The symlink's target was never used.
    assert_eq!(std::fs::read_dir(&elsewhere).unwrap().count(), 0);
    let _ = std::fs::remove_dir_all(&tmp);
}

/// The name iceoryx2 gives a run's management segment, after the run's prefix.
fn management_segment_suffix() -> (String, Vec<u8>) {
    let run_id = format!("probe-{}", runtime::runs::random_hex(4));
    let node = Namespace::new(&run_id).unwrap().node("probe").unwrap();
    let file = shm_files(&run_id).into_iter().find(|f| f.to_string_lossy().ends_with(".global_mgmt")).expect("a management segment");
    let bytes = std::fs::read(&file).unwrap();
    drop(node);
    Namespace::cleanup(&run_id);
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    (name.strip_prefix(&Namespace::prefix(&run_id)).unwrap().to_string(), bytes)
}

/// Make `file` with `bytes` as another user would: open to all and, as root, that user's
/// (uid 65534). Returns what the refusal must say of it.
fn squat(file: &Path, bytes: &[u8]) -> &'static str {
    std::fs::write(file, bytes).unwrap();
    std::fs::set_permissions(file, std::fs::Permissions::from_mode(0o666)).unwrap();
    if euid() == 0 {
        std::os::unix::fs::chown(file, Some(65534), Some(65534)).unwrap();
        "belongs to uid 65534"
    } else {
        "has mode 0666"
    }
}

#[test]
fn a_shared_memory_file_another_user_made_is_refused() {
    let _serial = serial();
    let (suffix, bytes) = management_segment_suffix();
    let run_id = format!("squat-{}", runtime::runs::random_hex(4));
    let file = Path::new("/dev/shm").join(format!("{}{suffix}", Namespace::prefix(&run_id)));
    // A valid segment, as another user would copy one, open to all.
    let why = squat(&file, &bytes);
    let refused = Namespace::new(&run_id).unwrap().node("supervisor").err().expect("refused").to_string();
    let _ = std::fs::remove_file(&file);
    Namespace::cleanup(&run_id);
    assert!(refused.contains(&file.display().to_string()) && refused.contains(why), "{refused}");
}

/// A run's iceoryx2 root (`/dev/shm/kestrel-$UID-<hash>`) that another user made under the
/// run's name is refused, named, before iceoryx2 writes a file in it.
#[test]
fn a_root_another_user_made_is_refused() {
    let _serial = serial();
    let run_id = format!("squat-{}", runtime::runs::random_hex(4));
    let root = Namespace::root(&run_id);
    std::fs::create_dir(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
    let why = if euid() == 0 {
        std::os::unix::fs::chown(&root, Some(65534), Some(65534)).unwrap();
        "belongs to uid 65534"
    } else {
        "has mode 0777"
    };
    let refused = match Namespace::new(&run_id) {
        Ok(_) => String::from("(not refused)"),
        Err(error) => error.to_string(),
    };
    let empty = walk(&root).is_empty();
    let _ = std::fs::remove_dir_all(&root);
    assert!(refused.contains(&root.display().to_string()) && refused.contains(why), "{refused}");
    assert!(empty, "nothing was written into the squatted root");
}

/// A channel's doorbell (docs/protocol.md) is a file of the run's in `/dev/shm` as iceoryx2's
/// are: one another user made under the run's name is refused, not slept on.
#[test]
fn a_doorbell_another_user_made_is_refused() {
    let _serial = serial();
    const BELL: runtime::channel::Channel<u64> = runtime::channel::Channel::new("bell", 1, 1);
    let run_id = format!("squat-{}", runtime::runs::random_hex(4));
    let file = Path::new("/dev/shm").join(format!("{}doorbell.bell", Namespace::prefix(&run_id)));
    let why = squat(&file, &[0u8; 4096]);
    let node = Namespace::new(&run_id).unwrap().node("observer").unwrap();
    let refused = [node.receiver(&BELL).err(), node.sender(&BELL, runtime::channel::Delivery::Lossy).err()];
    drop(node);
    let _ = std::fs::remove_file(&file);
    Namespace::cleanup(&run_id);
    for refused in refused {
        let refused = refused.expect("a squatted doorbell is refused").to_string();
        assert!(refused.contains(&file.display().to_string()) && refused.contains(why), "{refused}");
    }
}

#[test]
fn another_user_can_neither_touch_a_run_nor_stop_one_from_starting() {
    let _serial = serial();
    let probe = Probe::new();
    // The old fixed root and the root's temporary fallback, squatted by the probe: in a
    // temporary directory of the flight's own, so that no other flight on the machine meets them.
    let tmp = shared_tmp();
    let old_root = tmp.join("kestrel-iceoryx2");
    let fallback = tmp.join(format!("kestrel-{}", euid()));
    assert!(probe.can("touch \"$1\" && mkdir -m 777 \"$2\"", &[old_root.to_str().unwrap(), fallback.to_str().unwrap()]));

    let dir = common::temp_dir("security-probe");
    let mut command = Command::new(KESTREL);
    command.env("TMPDIR", &tmp);
    let mut flight = common::start_command(command, &["--mode", "realtime", "--duration", "4", "--priority", "none"], &dir, Stdio::null());
    flight.wait_for_plant();
    let run_id = flight.run_id.clone();

    let files = shm_files(&run_id);
    assert!(!files.is_empty());
    for file in &files {
        let path = file.to_str().unwrap();
        assert!(!probe.can("cat \"$1\" > /dev/null", &[path]), "the probe read {path}");
        assert!(!probe.can(": >> \"$1\"", &[path]), "the probe opened {path} for writing");
    }
    let management = files.iter().find(|f| f.to_string_lossy().ends_with(".global_mgmt")).expect("a management segment");
    assert!(
        !probe.can("printf 0123456789abcdef 1<> \"$1\"", &[management.to_str().unwrap()]),
        "the probe wrote into the management segment"
    );
    let base = runtime::runs::base();
    assert!(!probe.can("ls \"$1\"", &[base.to_str().unwrap()]), "the probe listed {}", base.display());
    // Its own `kestrel swap` looks in its own base: the root's flight is not there.
    let swap = probe.run(KESTREL, &["swap", "--run", &run_id, "--to", "smc", "--timeout", "2"]);
    assert!(!swap.status.success() && stderr(&swap).contains("no flight with this run id"), "{}", stderr(&swap));
    let probes_root = Path::new("/dev/shm").join(format!("kestrel-{}-{}", probe.uid, runtime::runs::dir_name(&run_id)));
    assert!(!probes_root.exists(), "the probe's look-up left {}", probes_root.display());

    let report = finish(flight);
    assert_eq!(report.active_generation, 1, "nobody swapped the controller");
    assert!(report.events.iter().all(|e| e.kind != EventKind::Swap), "{:?}", report.events);
    assert!(report.plant.as_ref().unwrap().divergence.is_none());
    let _ = std::fs::remove_dir_all(&tmp);
}

/// The probe's `kestrel fly ARGS` in its own run directory: its report.
fn probe_flies(probe: &Probe, dir: &Path, args: &[&str]) -> FlightReport {
    let mut all = vec!["fly"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--run-dir", dir.to_str().unwrap()]);
    let output = probe.run(KESTREL, &all);
    assert!(output.status.success(), "the probe's flight failed: {}", stderr(&output));
    let said = stdout(&output);
    let run_id = said.strip_prefix("run ").and_then(|l| l.split(':').next()).expect("a run id line").to_string();
    let report = FlightReport::read(&dir.join(&run_id).join("report.json")).expect("its report");
    assert!(Namespace::leftovers(&run_id).is_empty(), "left in /dev/shm: {:?}", Namespace::leftovers(&run_id));
    report
}

#[test]
fn a_user_without_root_flies() {
    let _serial = serial();
    let probe = Probe::new();
    let dir = probe.dir("security-nonroot");
    for mode in ["realtime", "lockstep"] {
        let report = probe_flies(&probe, &dir, &["--mode", mode, "--duration", "2"]);
        let plant = report.plant.as_ref().expect("the plant reported");
        assert_eq!(plant.ticks, 2000, "{mode}: the flight completed");
        assert_eq!(report.monitor.as_ref().unwrap().truth_digest, plant.truth_digest, "{mode}");
        let granted = &report.placement["plant"];
        assert_eq!(granted.policy, "SCHED_OTHER", "{mode}: {granted:?}");
        // Lockstep asks for no real-time priority (it has no clock to meet): nothing refused.
        let asked_for_fifo = mode == "realtime";
        assert_eq!(
            granted.refused.iter().any(|r| r.contains("SCHED_FIFO")),
            asked_for_fifo,
            "{mode}: real-time priority refused: {granted:?}"
        );
        println!("{mode}: refused {:?}", granted.refused);
    }
    // The probe's base is its own and private, and holds nothing once its flights are over.
    let base = probe.base();
    let metadata = std::fs::symlink_metadata(&base).expect("the probe's base");
    assert_eq!((metadata.uid(), mode(&base)), (probe.uid, 0o700));
    assert_eq!(walk(&base), Vec::<PathBuf>::new(), "nothing left in {}", base.display());
    let roots_left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with(&format!("kestrel-{}-", probe.uid)))
        .collect();
    assert!(roots_left.is_empty(), "the probe's flights left iceoryx2 roots in /dev/shm: {roots_left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn clean(args: &[&str]) -> String {
    let output = common::kestrel(&[&["clean"], args].concat());
    assert!(output.status.success(), "kestrel clean: {}", stderr(&output));
    stdout(&output)
}

#[test]
fn a_killed_supervisors_run_is_reclaimed_and_a_live_one_never() {
    let _serial = serial();
    // The row: SIGKILL of the supervisor. Its children die with it; its files stay.
    let mut dead = start_realtime("security-dead", 30);
    let live = start_realtime("security-live", 6);
    kill_supervisor(&mut dead);
    let left = shm_files(&dead.run_id).len();
    let root_left = walk(&Namespace::root(&dead.run_id)).len();
    let locked = runtime::runs::lock_path(&dead.run_id).exists();
    println!("a killed supervisor's run left {left} files in /dev/shm and {root_left} under its root");

    let listed = clean(&["--dry-run"]);
    println!("{listed}");
    assert!(listed.contains(&format!("kept run {}: it is flying", live.run_id)), "{listed}");
    if locked {
        assert!(listed.contains(&format!("would remove run {} (its supervisor is dead)", dead.run_id)), "{listed}");
        assert_eq!(shm_files(&dead.run_id).len(), left, "a dry run removes nothing");
    }
    let cleaned = clean(&[]);
    println!("{cleaned}");
    assert!(cleaned.contains(&format!("kept run {}", live.run_id)), "{cleaned}");
    if locked {
        assert!(cleaned.contains(&format!("removed run {} (its supervisor is dead): {left} files", dead.run_id)), "{cleaned}");
    }
    common::assert_nothing_left(&dead.run_id);
    assert!(runtime::runs::is_running(&live.run_id) && !shm_files(&live.run_id).is_empty(), "the live run was left alone");
    let _ = std::fs::remove_dir_all(&dead.dir);
    let report = finish(live);
    assert_eq!(report.plant.as_ref().unwrap().ticks, 6000, "the live flight was undisturbed");

    // The next flight reclaims a killed supervisor's run by itself.
    let mut dead = start_realtime("security-dead-again", 30);
    kill_supervisor(&mut dead);
    let dir = common::temp_dir("security-next");
    common::fly(&["--mode", "lockstep", "--duration", "1"], &dir);
    common::assert_nothing_left(&dead.run_id);
    let _ = std::fs::remove_dir_all(&dead.dir);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kestrel swap --run ID ARGS` in the background.
fn swap_client(run_id: &str, args: &[&str]) -> Child {
    Command::new(KESTREL)
        .args(["swap", "--run", run_id])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("kestrel swap starts")
}

#[test]
fn a_swap_client_that_outlives_its_flight_leaves_nothing() {
    let _serial = serial();
    let mut flight = start_realtime("security-outlive", 30);
    // A shadow that never says it is ready: the supervisor would answer after 10 s.
    let client = swap_client(&flight.run_id, &["--timeout", "30", "--exec", "/bin/sh", "-c", "exec sleep 60"]);
    std::thread::sleep(Duration::from_millis(300));
    let asked = Instant::now();
    kill_supervisor(&mut flight);
    let output = client.wait_with_output().expect("the client ends");
    let waited = asked.elapsed();
    assert!(!output.status.success());
    assert!(stderr(&output).contains("ended before it answered"), "{}", stderr(&output));
    assert!(waited < Duration::from_secs(5), "the client noticed the end of its flight at once, not at its timeout: {waited:?}");
    // The client was the last of the run: it removed what the killed supervisor left.
    common::assert_nothing_left(&flight.run_id);
    let _ = std::fs::remove_dir_all(&flight.dir);

    // Requests that arrive as a flight ends, some after: nothing is left once all are done.
    let flight = start_realtime("security-late", 2);
    std::thread::sleep(Duration::from_millis(1500));
    let clients: Vec<Child> = (0..8)
        .map(|_| {
            std::thread::sleep(Duration::from_millis(40));
            swap_client(&flight.run_id, &["--to", "smc", "--timeout", "5"])
        })
        .collect();
    for client in clients {
        let output = client.wait_with_output().expect("the client ends");
        assert!(!stderr(&output).contains("ExceedsMax"), "{}", stderr(&output));
    }
    finish(flight);
}

/// Ten requests in half a second, as the issue tried: the outcome of each.
fn ten_requests(run_id: &str) -> Vec<Output> {
    let clients: Vec<Child> = (0..10)
        .map(|_| {
            std::thread::sleep(Duration::from_millis(50));
            swap_client(run_id, &["--to", "dsmndobc", "--timeout", "60"])
        })
        .collect();
    clients.into_iter().map(|c| c.wait_with_output().expect("the client ends")).collect()
}

#[test]
fn concurrent_swap_requests_are_all_answered() {
    let _serial = serial();
    let flight = start_realtime("security-concurrent", 8);
    // A requester's segment holds a few requests per reader, not the tick's 1024 (17 MB). (The
    // roles have made theirs by the time the flight has flown a second.)
    std::thread::sleep(Duration::from_secs(1));
    let before = shm_files(&flight.run_id);
    let node = Namespace::new(&flight.run_id).unwrap().node("requester").unwrap();
    let requests = node.sender(&runtime::protocol::SWAP_REQUEST, runtime::channel::Delivery::Lossy).expect("a requester's place");
    let segment: u64 = shm_files(&flight.run_id)
        .iter()
        .filter(|f| !before.contains(f) && f.to_string_lossy().ends_with(".data"))
        .map(|f| std::fs::metadata(f).map_or(0, |m| m.len()))
        .sum();
    println!("a requester's data segment: {segment} bytes");
    assert!(segment > 0 && segment < 1_000_000, "{segment} bytes");
    drop((requests, node));
    for output in ten_requests(&flight.run_id) {
        let (said, error) = (stdout(&output), stderr(&output));
        println!("{said} {error}");
        // Every requester got a place on the channel and an answer from the flight.
        assert!(!error.contains("ExceedsMax") && !error.contains("swap_request"), "{error}");
        assert!(output.status.success() || error.contains("not done") || error.contains("ended before"), "an answer: {said} {error}");
    }
    finish(flight);
}

#[test]
fn concurrent_swap_requests_queue_and_all_swap() {
    let _serial = serial();
    let flight = start_realtime("security-queue", 30);
    // Every request is queued and carried out in turn: each ends swapped, or — under the normal
    // scheduler on a host that stalls the core — rolled back because its shadow could not give
    // enough consecutive on-time commands; none is refused or lost.
    let mut swapped = 0;
    for output in ten_requests(&flight.run_id) {
        let (said, error) = (stdout(&output), stderr(&output));
        if output.status.success() {
            swapped += 1;
        } else {
            assert!(error.contains("rolled back"), "swapped, or rolled back on the host's timing: {said} {error}");
        }
    }
    // Every request answered: the rest of the 30 s (an upper bound for a slow host) is not
    // needed, and the flight is stopped as a user would (kestrel stop: interrupted, exit 130).
    let stop = Command::new(KESTREL).args(["stop", "--run", &flight.run_id]).output().expect("kestrel stop runs");
    assert!(stop.status.success(), "kestrel stop: {}", stderr(&stop));
    let dir = flight.dir.clone();
    let (status, report) = flight.finish();
    assert_eq!((status.code(), report.outcome), (Some(130), kestrel::flight::Outcome::Interrupted), "{report:?}");
    let _ = std::fs::remove_dir_all(dir);
    let swaps: Vec<_> = report.events.iter().filter(|e| e.kind == EventKind::Swap).collect();
    assert_eq!(swaps.len(), swapped, "{:?}", report.events);
    assert!(swapped > 0, "no request swapped: {:?}", report.events);
    assert!(swaps.windows(2).all(|w| w[0].tick < w[1].tick && w[0].generation < w[1].generation), "one after another: {swaps:?}");
    assert_eq!(report.active_generation, swaps.last().map_or(1, |s| s.generation));
}
