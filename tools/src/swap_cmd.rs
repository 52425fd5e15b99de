//! `kestrel swap`: replace the controller of a running flight from another terminal
//! (docs/architecture.md §7). The request is checked here first — the law, the executable, the
//! configuration, the run — so that a bad one gets one message and changes nothing; then it
//! goes to the flight's supervisor on the `swap_request` channel, and the answers come back on
//! `swap_reply`: scheduled at tick K, then swapped or rolled back, and why.
//!
//! A flight admits [`MAX_REQUESTERS`](runtime::protocol::MAX_REQUESTERS) requesters at once; one more waits for a slot until its
//! `--timeout`. A requester notices when its flight ends (the run's lock is no longer held) and
//! stops waiting; if the flight is over when it has closed its ports, it removes what is left
//! of the run's namespace, so that a requester that outlives its flight leaves nothing.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use clap::Args;
use controller::LawKind;
use graph::Config;
use runtime::channel::Namespace;
use runtime::protocol::{ReplyKind, SwapReply, SwapRequest, SWAP_REPLY, SWAP_REQUEST};
use runtime::request::{self, AskError};
use runtime::runs::is_running;

use crate::fly::resolve_executable;

#[derive(Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct SwapArgs {
    /// The run id of the flight, as `kestrel fly` printed it on its first line.
    #[arg(long = "run")]
    pub run_id: String,
    /// The new controller's law: dsmndobc, pd or smc.
    #[arg(long = "to", value_enum, conflicts_with = "exec")]
    pub law: Option<LawKind>,
    /// A configuration file whose `[controller]` table the new controller uses (the flight's
    /// own configuration for everything else).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// How long to wait for the outcome, s (at most 86400, a day).
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// An external controller executable and its arguments (everything after `--exec`); the
    /// supervisor appends the protocol's flags (README, "External controllers").
    #[arg(long, num_args = 1.., allow_hyphen_values = true, value_name = "PATH [ARGS...]")]
    pub exec: Vec<String>,
    /// Back to the flight's remote controller (a flight of `kestrel fly --listen ... --remote
    /// controller` whose remote one is gone, e.g. after a partition): the flight listens again
    /// for `kestrel join` on the other host, which must come within the flight's --join-timeout.
    #[arg(long, conflicts_with_all = ["law", "exec"])]
    pub remote: bool,
}

pub fn run(args: SwapArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let law = args.law;
    if law.is_none() && args.exec.is_empty() && !args.remote {
        bail!("kestrel swap: give the new controller, --to LAW ({}), --exec PATH [ARGS...] or --remote", LawKind::ALLOWED);
    }
    let mut exec = args.exec.clone();
    if let Some(program) = exec.first_mut() {
        *program = resolve_executable("--exec", program)?.display().to_string();
    }
    let config = match &args.config {
        Some(path) => {
            Config::from_file(path)?;
            std::fs::canonicalize(path).with_context(|| format!("--config {}", path.display()))?.display().to_string()
        }
        None => String::new(),
    };
    if !(args.timeout > 0.0 && args.timeout <= graph::config::MAXIMUM_DURATION) {
        bail!("--timeout {} is not allowed: expected a number of seconds in (0, 86400]", args.timeout);
    }
    let namespace = Namespace::new(&args.run_id)?;
    if !is_running(&args.run_id) || !namespace.has_channel(&SWAP_REQUEST)? {
        bail!(
            "--run {:?}: no flight with this run id is running (a flight prints its run id on its first line, `run <id>: ...`)",
            args.run_id
        );
    }
    let law_text = if args.remote { runtime::protocol::SWAP_TO_REMOTE } else { law.map_or("", LawKind::name) };
    let request = SwapRequest::new(request::request_id(), law_text, &config, &exec).map_err(|e| anyhow!("kestrel swap: {e}"))?;
    let what = match law {
        _ if args.remote => "the remote controller (run `kestrel join` on its host now)".to_string(),
        Some(law) => law.name().to_string(),
        None => format!("exec {}", exec.join(" ")),
    };
    let outcome = ask(&args, &namespace, &request, &what, started + Duration::from_secs_f64(args.timeout), started);
    // This requester's ports and node are closed: if the flight has ended meanwhile, what is
    // left of its namespace goes now (unless another requester still waits in it).
    Namespace::reclaim_ended(&args.run_id);
    outcome
}

/// Send `request` and wait for its outcome until `deadline`.
fn ask(
    args: &SwapArgs,
    namespace: &Namespace,
    request: &SwapRequest,
    what: &str,
    deadline: Instant,
    started: Instant,
) -> anyhow::Result<()> {
    let run_id = args.run_id.as_str();
    let node = namespace.node(&format!("swap-{}", std::process::id()))?;
    let scheduled = |reply: &SwapReply| {
        say!("{what}: generation {} shadows the active controller; the switch is due at tick {}", reply.generation, reply.tick);
    };
    let reply = match request::ask(&node, run_id, &SWAP_REQUEST, &SWAP_REPLY, *request, request.request_id, deadline, scheduled) {
        Ok(reply) => reply,
        Err(AskError::TimedOut) => {
            bail!("the flight {run_id} did not answer within {} s: the swap's outcome is in its report", args.timeout)
        }
        Err(AskError::FlightEnded) => bail!("the flight {run_id} ended before it answered: the swap's outcome, if any, is in its report"),
        Err(error) => return Err(anyhow!("the flight {run_id}: {error}")),
    };
    let elapsed_ms = started.elapsed().as_secs_f64() * 1000.0;
    match reply.kind() {
        Ok(ReplyKind::Swapped) => {
            say!(
                "swapped: generation {} is active from tick {} ({elapsed_ms:.1} ms after the request); largest command difference over the shadow window {:.4} N",
                reply.generation, reply.tick, reply.value
            );
            Ok(())
        }
        _ => bail!("swap to {what} not done, the active controller stays: {}", reply.message()),
    }
}
