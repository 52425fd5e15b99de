//! `kestrel swap`: replace the controller of a running flight from another terminal
//! (ARCHITECTURE 6). The request is checked here first — the law, the executable, the
//! configuration, the run — so that a bad one gets one message and changes nothing; then it
//! goes to the flight's supervisor on the `swap_request` channel, and the answers come back on
//! `swap_reply`: scheduled at tick K, then swapped or rolled back, and why.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use clap::Args;
use controller::LawKind;
use runtime::ipc::{Namespace, Receiver, Sender};
use runtime::messages::{Control, Header, SwapReply, SwapRequest};
use runtime::Config;

#[derive(Args, Debug, Clone)]
pub struct SwapArgs {
    /// The run id of the flight, as `kestrel fly` printed it on its first line.
    #[arg(long = "run")]
    pub run_id: String,
    /// The new controller's law: dsmndobc, pd or smc.
    #[arg(long = "to", conflicts_with = "exec")]
    pub law: Option<String>,
    /// A configuration file whose `[controller]` table the new controller uses (the flight's
    /// own configuration for everything else).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// How long to wait for the outcome, s.
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// An external controller executable and its arguments (everything after `--exec`); the
    /// supervisor appends the protocol's flags (README, "External controllers").
    #[arg(long, num_args = 1.., allow_hyphen_values = true, value_name = "PATH [ARGS...]")]
    pub exec: Vec<String>,
}

/// An executable named by a path, or found on PATH: made absolute, since the supervisor runs
/// it from its own directory.
fn resolve_executable(name: &str) -> anyhow::Result<PathBuf> {
    let executable = |path: &Path| path.metadata().is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0);
    if name.contains('/') {
        let path = Path::new(name);
        if !executable(path) {
            bail!("--exec {name:?}: no such executable (not a file with execute permission)");
        }
        return std::fs::canonicalize(path).with_context(|| format!("--exec {name:?}"));
    }
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|paths| std::env::split_paths(&paths).collect::<Vec<_>>())
        .map(|dir| dir.join(name))
        .find(|path| executable(path))
        .ok_or_else(|| anyhow!("--exec {name:?}: no such executable on PATH"))
}

pub fn run(args: SwapArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let law = match &args.law {
        Some(text) => Some(LawKind::parse(text).ok_or_else(|| anyhow!("--to {text:?} is not a controller: expected {}", LawKind::ALLOWED))?),
        None => None,
    };
    if law.is_none() && args.exec.is_empty() {
        bail!("kestrel swap: give the new controller, --to LAW ({}) or --exec PATH [ARGS...]", LawKind::ALLOWED);
    }
    let mut exec = args.exec.clone();
    if let Some(program) = exec.first_mut() {
        *program = resolve_executable(program)?.display().to_string();
    }
    let config = match &args.config {
        Some(path) => {
            Config::from_file(path)?;
            std::fs::canonicalize(path).with_context(|| format!("--config {}", path.display()))?.display().to_string()
        }
        None => String::new(),
    };
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        bail!("--timeout {}: expected a positive number of seconds", args.timeout);
    }
    let namespace = Namespace::new(&args.run_id)?;
    if !Namespace::root(&args.run_id).is_dir() || !namespace.has_channel("swap_request")? {
        bail!(
            "--run {:?}: no flight with this run id is running (a flight prints its run id on its first line, `run <id>: ...`)",
            args.run_id
        );
    }
    let node = namespace.node(&format!("swap-{}", std::process::id()))?;
    // The reply subscriber exists before the request leaves: no answer can be missed.
    let replies = Receiver::<SwapReply>::polling(&node, &args.run_id, "swap_reply")?;
    let requests = Sender::<SwapRequest>::new(&node, &args.run_id, "swap_request", false)?;
    let request_id = u64::from(std::process::id()) << 32 | u64::from(started.elapsed().subsec_nanos());
    let request = SwapRequest::new(request_id, law, &config, &exec)
        .ok_or_else(|| anyhow!("kestrel swap: the configuration path or the argument list is too long ({} bytes at most)", runtime::messages::SWAP_TEXT - 1))?;
    requests.send(Header::default(), request)?;
    let what = law.map_or_else(|| format!("exec {}", exec.join(" ")), |l| l.name().to_string());
    let deadline = started + Duration::from_secs_f64(args.timeout);
    loop {
        if Instant::now() >= deadline {
            bail!("the flight {} did not answer within {} s: the swap's outcome is in its report", args.run_id, args.timeout);
        }
        let Some((_, reply)) = replies.try_receive()? else {
            std::thread::sleep(Duration::from_micros(500));
            continue;
        };
        if reply.request_id != request_id {
            continue;
        }
        let elapsed_ms = started.elapsed().as_secs_f64() * 1000.0;
        match reply.kind {
            Control::SCHEDULED => {
                println!("{what}: generation {} shadows the active controller; the switch is due at tick {}", reply.generation, reply.tick);
            }
            Control::SWAPPED => {
                println!(
                    "swapped: generation {} is active from tick {} ({elapsed_ms:.1} ms after the request); largest command difference over the shadow window {:.4} N",
                    reply.generation, reply.tick, reply.value
                );
                return Ok(());
            }
            _ => bail!("swap to {what} not done, the active controller stays: {}", reply.message()),
        }
    }
}
