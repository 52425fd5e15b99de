//! What the tests that signal a flight's role processes share: finding a run's processes by
//! their command lines, waiting for one to start, and saying what a run's processes were doing
//! when a wait failed, so that a failure on a CI machine can be read from its log alone.

#![allow(dead_code)] // each test binary uses its own part

use std::process::Child;
use std::time::{Duration, Instant};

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
/// tick's scheduled wake (ARCHITECTURE 3), the plant's own test, for a flight with the default
/// config's rate.
pub fn on_time(header: &runtime::flight_log::HeaderJson) -> bool {
    let period_ns = (runtime::Config::default().plant.dt * 1e9).round() as u64;
    header.publish_ns <= header.scheduled_ns + runtime::clock::budget_ns(period_ns)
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
/// wrote to `stderr_log` (if its stderr goes to a file) and what the run's processes were doing; a supervisor still running is
/// killed first, so that a failed test leaves no flight behind.
pub fn wait_for_role(
    child: &mut Child,
    run_id: &str,
    role: &str,
    generation: Option<u64>,
    timeout: Duration,
    stderr_log: Option<&std::path::Path>,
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
                    // The roles die with their supervisor (PR_SET_PDEATHSIG); their shared
                    // memory stays, so it is removed here once they are gone.
                    let deadline = Instant::now() + Duration::from_secs(2);
                    while !processes_of(run_id).is_empty() && Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    runtime::ipc::Namespace::cleanup(run_id);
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
