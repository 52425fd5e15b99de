//! `kestrel set`: change parameters of a running flight from another terminal — a law's gains,
//! the outer loop's, the reference's offset (docs/architecture.md §7, "Parameters in flight").
//! Each change is checked here first (the key, the value's range), so that a bad one gets one
//! message and nothing is sent; then the set goes to the flight's supervisor on `set_request`,
//! which checks it against the flight's gains as they stand, and the plant applies it whole at
//! a tick boundary; the answer on `set_reply` names the tick.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use clap::Args;
use controller::tuning::precheck;
use controller::TUNABLE;
use runtime::channel::Namespace;
use runtime::protocol::{ReplyKind, SetRequest, MAX_CHANGES, SET_REPLY, SET_REQUEST};
use runtime::request::{self, AskError};
use runtime::runs::is_running;

#[derive(Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct SetArgs {
    /// The run id of the flight, as `kestrel fly` printed it on its first line.
    #[arg(long = "run", required_unless_present = "list")]
    pub run_id: Option<String>,
    /// How long to wait for the plant's acknowledgement, s (at most 86400, a day).
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Print every key that can be set, with its range, and exit.
    #[arg(long, conflicts_with = "changes")]
    pub list: bool,
    /// The changes, KEY=VALUE each (`controller.pd.kp_z=30 controller.reference_offset.z=0.5`);
    /// applied together, at one tick.
    #[arg(value_name = "KEY=VALUE", required_unless_present = "list")]
    pub changes: Vec<String>,
}

pub fn run(args: SetArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    if args.list {
        for tunable in TUNABLE {
            say!("{:48} {} (in the configuration: {})", tunable.key, tunable.range.allowed(), tunable.config_key);
        }
        say!(
            "{:48} a key of a law's own table, tunable once the flight declares its range in [controller.tunable.NAME]",
            "controller.laws.NAME.KEY"
        );
        return Ok(());
    }
    if args.changes.len() > MAX_CHANGES {
        bail!("{} changes at once: at most {MAX_CHANGES}", args.changes.len());
    }
    for text in &args.changes {
        precheck(text)?;
    }
    if !(args.timeout > 0.0 && args.timeout <= graph::config::MAXIMUM_DURATION) {
        bail!("--timeout {} is not allowed: expected a number of seconds in (0, 86400]", args.timeout);
    }
    let run_id = args.run_id.as_deref().expect("clap requires --run without --list");
    let namespace = Namespace::new(run_id)?;
    if !is_running(run_id) || !namespace.has_channel(&SET_REQUEST)? {
        bail!("--run {run_id:?}: no flight with this run id is running (a flight prints its run id on its first line, `run <id>: ...`)");
    }
    let request = SetRequest::new(request::request_id(), &args.changes).map_err(|e| anyhow!("kestrel set: {e}"))?;
    let outcome = ask(run_id, args.timeout, &namespace, &request, started);
    // As `kestrel swap`: a requester that outlives its flight leaves nothing of it.
    Namespace::reclaim_ended(run_id);
    outcome
}

/// Send `request` and wait `timeout` s for its answer.
fn ask(run_id: &str, timeout: f64, namespace: &Namespace, request: &SetRequest, started: Instant) -> anyhow::Result<()> {
    let deadline = started + Duration::from_secs_f64(timeout);
    let node = namespace.node(&format!("set-{}", std::process::id()))?;
    let reply = match request::ask(&node, run_id, &SET_REQUEST, &SET_REPLY, *request, request.request_id, deadline, |_| {}) {
        Ok(reply) => reply,
        Err(AskError::TimedOut) => {
            bail!("the flight {run_id} did not answer within {timeout} s: whether the set was applied is in its report")
        }
        Err(AskError::FlightEnded) => bail!("the flight {run_id} ended before it answered: whether the set was applied is in its report"),
        Err(error) => return Err(anyhow!("the flight {run_id}: {error}")),
    };
    let elapsed_ms = started.elapsed().as_secs_f64() * 1000.0;
    match reply.kind() {
        Ok(ReplyKind::ParametersSet) => {
            say!("set from tick {} ({elapsed_ms:.1} ms after the request): {}", reply.tick, reply.message());
            Ok(())
        }
        _ => bail!("nothing changed: {}", reply.message()),
    }
}
