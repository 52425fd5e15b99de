//! A role process's side of its lifecycle (docs/architecture.md, "Lifecycle"): the protocol
//! flags the supervisor starts it with ([`RoleArgs`]), the lines it prints on stdout
//! ([`RoleLine`]: ready with its granted placement, status, its final report), its process
//! hygiene ([`prepare_role_process`]) and the marker that a counting allocator reads to prove
//! that the per-tick path allocates nothing ([`in_hot_path`]).

use std::io::Write;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::channel::{IpcError, WaitStrategy};
use crate::clock::Mode;
use crate::fault::{BadFault, Fault};
use crate::placement::{Granted, PlacementError, RolePlacement};

/// A role could not continue.
#[derive(Debug, thiserror::Error)]
pub enum RoleError {
    /// A channel failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Lockstep: a peer stayed silent past the watchdog.
    #[error("lockstep watchdog: no {what} for tick {tick} within {seconds} s (is a peer hung or dead?)")]
    Watchdog {
        /// What was awaited.
        what: &'static str,
        /// The tick it was awaited for.
        tick: u64,
        /// The watchdog, s.
        seconds: u64,
    },
    /// A swap the plant was started with cannot be scheduled.
    #[error("the swap to generation {generation} at tick {tick} cannot be scheduled: another swap is due at that tick, the generation is in use, or more than {max} are pending", max = crate::inbox::MAX_SHADOWS)]
    Schedule {
        /// The shadow's generation.
        generation: u64,
        /// Its switch tick.
        tick: u64,
    },
}

/// The flags the supervisor gives every role process, after the program's own arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct RoleArgs {
    /// The run, whose namespace the process joins.
    pub run_id: String,
    /// How the plant keeps time.
    pub mode: Mode,
    /// How the process waits for its input.
    pub wait: WaitStrategy,
    /// The file the role builds itself from: the flight's configuration, or for a controller
    /// its setup (`controller::ControllerSetup`).
    pub config: PathBuf,
    /// The run directory (the monitor writes its records there).
    pub run_dir: PathBuf,
    /// Where and how the process runs; it applies this itself once its ports exist.
    pub placement: RolePlacement,
    /// A controller's generation (the first is 1); 0 for the other roles.
    pub generation: u64,
    /// A controller that is not yet the one the plant applies (a shadow or a standby): it
    /// adopts the applied state before each step until the plant acknowledges it as active.
    pub following: bool,
    /// Faults to inject into itself, at their ticks (`--fault`, repeatable).
    pub faults: Vec<Fault>,
}

/// Protocol flags that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RoleArgsError {
    /// A flag lacks its value.
    #[error("the protocol flag {flag} needs a value")]
    MissingValue {
        /// The flag.
        flag: &'static str,
    },
    /// A flag's value cannot be used.
    #[error("the protocol flag {flag} = {value:?} is not allowed: expected {allowed}")]
    Invalid {
        /// The flag.
        flag: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A required flag is absent: the program was not started by a Kestrel supervisor.
    #[error("the protocol flag {flag} is missing: a role process is started by `kestrel fly`, which appends --run-id, --mode, --wait, --config, --run-dir and --placement")]
    Missing {
        /// The flag.
        flag: &'static str,
    },
    /// A placement that cannot be read.
    #[error(transparent)]
    Placement(#[from] PlacementError),
    /// A fault that cannot be read.
    #[error(transparent)]
    Fault(#[from] BadFault),
}

impl RoleArgs {
    /// The flags as the supervisor appends them.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = vec![
            "--run-id".to_string(),
            self.run_id.clone(),
            "--mode".into(),
            self.mode.name().into(),
            "--wait".into(),
            self.wait.name().into(),
            "--config".into(),
            self.config.display().to_string(),
            "--run-dir".into(),
            self.run_dir.display().to_string(),
            "--placement".into(),
            self.placement.to_arg(),
        ];
        if self.generation > 0 {
            args.extend(["--generation".into(), self.generation.to_string()]);
        }
        if self.following {
            args.push("--following".into());
        }
        for fault in &self.faults {
            args.extend(["--fault".into(), fault.to_string()]);
        }
        args
    }

    /// Read the protocol flags out of `args` (without the program name). Everything else is
    /// returned in order, for the program's own parser: a supervisor appends its flags to
    /// whatever arguments the user gave the program.
    pub fn parse(args: impl IntoIterator<Item = String>) -> Result<(RoleArgs, Vec<String>), RoleArgsError> {
        let mut rest = Vec::new();
        let (mut run_id, mut mode, mut wait, mut config, mut run_dir, mut placement) = (None, None, None, None, None, None);
        let (mut generation, mut following, mut faults) = (0, false, Vec::new());
        let mut args = args.into_iter();
        while let Some(arg) = args.next() {
            let mut value = |flag: &'static str| args.next().ok_or(RoleArgsError::MissingValue { flag });
            match arg.as_str() {
                "--run-id" => run_id = Some(value("--run-id")?),
                "--mode" => {
                    let text = value("--mode")?;
                    mode = Some(Mode::parse(&text).ok_or(RoleArgsError::Invalid {
                        flag: "--mode",
                        value: text,
                        allowed: "realtime or lockstep".into(),
                    })?)
                }
                "--wait" => {
                    let text = value("--wait")?;
                    wait = Some(WaitStrategy::parse(&text).ok_or(RoleArgsError::Invalid {
                        flag: "--wait",
                        value: text,
                        allowed: WaitStrategy::ALLOWED.into(),
                    })?)
                }
                "--config" => config = Some(PathBuf::from(value("--config")?)),
                "--run-dir" => run_dir = Some(PathBuf::from(value("--run-dir")?)),
                "--placement" => placement = Some(RolePlacement::from_arg(&value("--placement")?)?),
                "--generation" => {
                    let text = value("--generation")?;
                    generation = text.parse().map_err(|_| RoleArgsError::Invalid {
                        flag: "--generation",
                        value: text,
                        allowed: "a generation number, 1 or more".into(),
                    })?
                }
                "--following" => following = true,
                "--fault" => faults.push(Fault::parse(&value("--fault")?)?),
                _ => rest.push(arg),
            }
        }
        let args = RoleArgs {
            run_id: run_id.ok_or(RoleArgsError::Missing { flag: "--run-id" })?,
            mode: mode.ok_or(RoleArgsError::Missing { flag: "--mode" })?,
            wait: wait.ok_or(RoleArgsError::Missing { flag: "--wait" })?,
            config: config.ok_or(RoleArgsError::Missing { flag: "--config" })?,
            run_dir: run_dir.ok_or(RoleArgsError::Missing { flag: "--run-dir" })?,
            placement: placement.ok_or(RoleArgsError::Missing { flag: "--placement" })?,
            generation,
            following,
            faults,
        };
        Ok((args, rest))
    }

    /// [`RoleArgs::parse`] of this process's own arguments.
    pub fn from_env() -> Result<(RoleArgs, Vec<String>), RoleArgsError> {
        Self::parse(std::env::args().skip(1))
    }
}

/// A line a role process prints on stdout, the supervisor's only channel from it before and
/// after the run's shared memory.
#[derive(Debug, Clone, PartialEq)]
pub enum RoleLine {
    /// `ready {granted}`: its ports exist and its placement is applied; what it was granted.
    Ready(Box<Granted>),
    /// `status {json}`: figures for a live view (the monitor's).
    Status(String),
    /// `report {json}`: its final figures, once, as it ends.
    Report(String),
    /// `failed {"error": TEXT}`: why it is ending before its flight does (its own last words,
    /// e.g. the last lines of a Python traceback), printed once, just before it exits with a
    /// failure. The supervisor puts it in the report beside the process's exit status.
    Failed(String),
}

/// A line that is none of [`RoleLine`]'s.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not a role line: {0}")]
pub struct NotARoleLine(pub String);

impl RoleLine {
    /// Read one line (without its newline).
    pub fn parse(line: &str) -> Result<RoleLine, NotARoleLine> {
        let cut = |s: &str| {
            let mut shown: String = s.chars().take(80).collect();
            if shown.len() < s.len() {
                shown.push('…');
            }
            NotARoleLine(shown)
        };
        let (word, rest) = line.split_once(' ').unwrap_or((line, ""));
        match word {
            "ready" => serde_json::from_str(rest).map(|g| RoleLine::Ready(Box::new(g))).map_err(|_| cut(line)),
            "status" => Ok(RoleLine::Status(rest.to_string())),
            "report" => Ok(RoleLine::Report(rest.to_string())),
            "failed" => serde_json::from_str::<Failure>(rest).map(|f| RoleLine::Failed(f.error)).map_err(|_| cut(line)),
            _ => Err(cut(line)),
        }
    }
}

impl std::fmt::Display for RoleLine {
    /// The line as a role prints it (without its newline): what [`RoleLine::parse`] reads.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RoleLine::Ready(granted) => write!(f, "ready {}", serde_json::to_string(granted).expect("a grant serialises")),
            RoleLine::Status(json) => write!(f, "status {json}"),
            RoleLine::Report(json) => write!(f, "report {json}"),
            RoleLine::Failed(error) => {
                write!(f, "failed {}", serde_json::to_string(&Failure { error: error.clone() }).expect("a string serialises"))
            }
        }
    }
}

fn say(word: &str, json: &str) {
    let mut out = std::io::stdout().lock();
    // A supervisor that is gone cannot be told; the role ends by its own rules.
    let _ = writeln!(out, "{word} {json}");
    let _ = out.flush();
}

/// Print `ready` with what the process was granted.
pub fn say_ready(granted: &Granted) {
    say("ready", &serde_json::to_string(granted).expect("a grant serialises"));
}

/// Print a `status` line.
pub fn say_status<T: Serialize>(status: &T) {
    say("status", &serde_json::to_string(status).expect("a status serialises"));
}

/// Print the final `report` line.
pub fn say_report<T: Serialize>(report: &T) {
    say("report", &serde_json::to_string(report).expect("a report serialises"));
}

/// The `failed` line's payload.
#[derive(Serialize, Deserialize)]
struct Failure {
    error: String,
}

/// Print the `failed` line: why this process ends before its flight does.
pub fn say_failed(error: &str) {
    let line = RoleLine::Failed(error.to_string()).to_string();
    let (word, json) = line.split_once(' ').expect("a role line has its word");
    say(word, json);
}

/// Process hygiene for a role started by a supervisor: signals belong to the supervisor, which
/// stops the clock through the `control` channel, so a terminal's Ctrl-C reaching the whole
/// process group does not tear a role down mid-tick; and a role dies with its supervisor
/// rather than outliving it. Every file it creates is its owner's alone (umask 0077).
pub fn prepare_role_process() {
    crate::runs::owner_only_files();
    // SAFETY: ignoring two signals and setting the parent-death signal have no memory effects.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
        libc::signal(libc::SIGTERM, libc::SIG_IGN);
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0, 0, 0);
    }
}

thread_local! {
    static HOT_PATH: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether this thread is inside a role's per-tick loop. A counting allocator reads it to prove
/// that the real-time path allocates nothing.
pub fn in_hot_path() -> bool {
    HOT_PATH.with(|h| h.get())
}

/// Marks the per-tick loop of a role for as long as it lives.
#[derive(Debug)]
pub struct HotPath(());

impl HotPath {
    /// Enter the per-tick loop.
    pub fn enter() -> Self {
        HOT_PATH.with(|h| h.set(true));
        Self(())
    }
}

impl Drop for HotPath {
    fn drop(&mut self) {
        HOT_PATH.with(|h| h.set(false));
    }
}
