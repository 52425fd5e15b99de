//! `kestrel stop` and `kestrel fault`: stop a running flight, or do a fault to one of its
//! processes, from another terminal (docs/architecture.md §7, "Operating a running flight").
//! The request is checked here first (the run, the fault's action, role and duration), so that
//! a bad one gets one message and nothing is sent; then it goes to the flight's supervisor on
//! `operate_request`, which carries it out at once and answers on `operate_reply` with what it
//! did and the plant's tick, or why it did nothing.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use clap::Args;
use runtime::channel::Namespace;
use runtime::protocol::{OperateRequest, Operation, ReplyKind, OPERATE_REPLY, OPERATE_REQUEST};
use runtime::request::{self, AskError};
use runtime::runs::is_running;

use crate::flight::RequestedFault;

#[derive(Args, Debug, Clone)]
pub struct StopArgs {
    /// The run id of the flight, as `kestrel fly` printed it on its first line.
    #[arg(long = "run")]
    pub run_id: String,
    /// How long to wait for the supervisor's answer, s (at most 86400, a day).
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

#[derive(Args, Debug, Clone)]
pub struct FaultArgs {
    /// The run id of the flight, as `kestrel fly` printed it on its first line.
    #[arg(long = "run")]
    pub run_id: String,
    /// How long to wait for the supervisor's answer, s (at most 86400, a day).
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// ACTION:ROLE[:DURATION], done at once: `kill:controller`, `stop:observer:30ms`. ACTION kill
    /// or stop (SIGKILL; SIGSTOP, continued after DURATION); ROLE plant, observer, controller
    /// (the active one), standby or monitor. A stall or non-finite commands are planned instead
    /// (`kestrel fly --fault`).
    #[arg(value_name = "ACTION:ROLE[:DURATION]")]
    pub fault: String,
}

/// `kestrel stop`.
pub fn run_stop(args: StopArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let reply = operate(&args.run_id, args.timeout, Operation::Stop, "", started)?;
    say!("stopping: {}", reply);
    Ok(())
}

/// `kestrel fault`.
pub fn run_fault(args: FaultArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    RequestedFault::parse(&args.fault).map_err(|e| anyhow!(e))?;
    let reply = operate(&args.run_id, args.timeout, Operation::Fault, &args.fault, started)?;
    say!("fault injected: {}", reply);
    Ok(())
}

/// Send `operation` with `text` to the flight `run_id` and wait `timeout` s for the answer:
/// its words, or an error saying why nothing was done.
fn operate(run_id: &str, timeout: f64, operation: Operation, text: &str, started: Instant) -> anyhow::Result<String> {
    if !(timeout > 0.0 && timeout <= graph::config::MAXIMUM_DURATION) {
        bail!("--timeout {timeout} is not allowed: expected a number of seconds in (0, 86400]");
    }
    let namespace = Namespace::new(run_id)?;
    if !is_running(run_id) || !namespace.has_channel(&OPERATE_REQUEST)? {
        bail!("--run {run_id:?}: no flight with this run id is running (a flight prints its run id on its first line, `run <id>: ...`)");
    }
    let request = OperateRequest::new(request::request_id(), operation, text).map_err(|e| anyhow!("kestrel {}: {e}", verb(operation)))?;
    let deadline = started + Duration::from_secs_f64(timeout);
    let outcome = namespace.node(&format!("{}-{}", verb(operation), std::process::id())).map_err(anyhow::Error::from).and_then(|node| {
        request::ask(&node, run_id, &OPERATE_REQUEST, &OPERATE_REPLY, request, request.request_id, deadline, |_| {}).map_err(|error| {
            match error {
                AskError::TimedOut => {
                    anyhow!("the flight {run_id} did not answer within {timeout} s: whether it was done is in its report")
                }
                AskError::FlightEnded => anyhow!("the flight {run_id} ended before it answered"),
                error => anyhow!("the flight {run_id}: {error}"),
            }
        })
    });
    // As `kestrel swap`: a requester that outlives its flight leaves nothing of it.
    Namespace::reclaim_ended(run_id);
    let reply = outcome?;
    let elapsed_ms = started.elapsed().as_secs_f64() * 1000.0;
    match reply.kind() {
        Ok(ReplyKind::Stopping | ReplyKind::FaultInjected) => Ok(format!("{} ({elapsed_ms:.1} ms after the request)", reply.message())),
        _ => bail!("nothing was done: {}", reply.message()),
    }
}

fn verb(operation: Operation) -> &'static str {
    match operation {
        Operation::Stop => "stop",
        Operation::Fault => "fault",
    }
}
