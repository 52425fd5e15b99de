//! A flight across hosts (docs/architecture.md §13): `kestrel join` runs a role of a flight on
//! this host, and `kestrel link serve` is the stand-in that `kestrel fly --listen ... --remote
//! ROLE` starts on the plant's host in that role's place. Both carry the role's channels with
//! `kestrel-link`; this module only names the quadrotor's channels and turns flags into plans.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{anyhow, bail};
use clap::Args;
use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::LawKind;
use link::remote::{Ending, JoinPlan, Offer, ServePlan};
use link::{Endpoint, Link, LinkError, Routes};
use runtime::pipeline::{command, estimate, sensors};
use runtime::placement::{Priority, RolePlacement};
use runtime::protocol::{CONTROL, CONTROL_ACK};

use crate::exit::{failure, Exit};
use crate::fly::{join_timeout, remote_role, resolve_executable};

/// A remote role's channels as the plant's host carries them. A controller (active or standby):
/// what it reads goes out (`sensors` before `estimate`, as they are published, and the
/// supervisor's requests and the plant's acknowledgements), its commands come in. The observer:
/// `sensors` out, its estimates in.
pub fn plant_side_routes(role: &str) -> Routes {
    match role {
        "observer" => Routes::new().outbound(sensors::<Sensors>()).inbound(estimate::<Estimate>()),
        _ => Routes::new()
            .outbound(CONTROL_ACK)
            .outbound(CONTROL)
            .outbound(sensors::<Sensors>())
            .outbound(estimate::<Estimate>())
            .inbound(command::<CommandMessage>()),
    }
}

/// The mirror image, on the remote role's host.
pub fn remote_side_routes(role: &str) -> Routes {
    match role {
        "observer" => Routes::new().inbound(sensors::<Sensors>()).outbound(estimate::<Estimate>()),
        _ => Routes::new()
            .inbound(CONTROL_ACK)
            .inbound(CONTROL)
            .inbound(sensors::<Sensors>())
            .inbound(estimate::<Estimate>())
            .outbound(command::<CommandMessage>()),
    }
}

/// `kestrel link serve --listen tcp/ADDR:PORT --role ROLE --join-timeout S <protocol flags>`,
/// `kestrel link ping --listen tcp/ADDR:PORT --rate HZ --count N --placement P --out FILE`,
/// `kestrel link pong --connect tcp/ADDR:PORT --placement P`.
#[derive(Args, Debug)]
pub struct LinkArgs {
    /// `serve`: the stand-in of a remote role on the plant's host; `ping` and `pong`: the two
    /// ends of the network floor (`kestrel bench --remote`).
    action: String,
    /// The runtime's protocol flags and the stand-in's own (--listen, --role, --join-timeout), or
    /// the floor's.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    args: Vec<String>,
}

/// End this process as the remote role ended: the same status, or the same signal, so that the
/// supervisor sees a remote death as it sees a local one.
fn end_as(ending: &Ending) -> ! {
    match ending {
        Ending::Exited(code) => std::process::exit(*code),
        Ending::Signalled(signal) => {
            // SAFETY: the default disposition, then the signal to this process: it ends as the
            // remote role did.
            unsafe {
                libc::signal(*signal, libc::SIG_DFL);
                libc::kill(libc::getpid(), *signal);
            }
            std::process::exit(128 + signal)
        }
        Ending::Lost(why) => {
            note!("kestrel link: {why}");
            std::process::exit(Exit::LostProcess.code() as i32)
        }
    }
}

/// Bytes of a floor ping: what the controller's host takes each tick, an estimate.
pub const FLOOR_PING_BYTES: usize = link::frame::frame_len::<Estimate>();
/// Bytes of a floor pong: what it sends back, a command.
pub const FLOOR_PONG_BYTES: usize = link::frame::frame_len::<CommandMessage>();

/// What `kestrel link ping` prints on stdout, one JSON line (its round trips go to `--out`, an
/// interval log with the tag `network_round_trip`).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct PingSummary {
    /// Pings answered.
    pub answered: u64,
    /// Pings whose pong did not come within a second.
    pub lost: u64,
    /// What the pinger was granted.
    pub granted: runtime::placement::Granted,
}

/// The histogram tag of the floor's round trips.
pub const FLOOR_TAG: &str = "network_round_trip";

/// `kestrel link ping` and `kestrel link pong`: the network floor's two ends.
fn run_floor(action: &str, args: Vec<String>) -> anyhow::Result<()> {
    let (mut endpoint, mut rate, mut count, mut placement, mut out) = (None, None, None, None, None);
    let mut flags = args.into_iter();
    while let Some(flag) = flags.next() {
        let value = flags.next().ok_or_else(|| anyhow!("kestrel link {action}: {flag} needs a value"))?;
        match (action, flag.as_str()) {
            ("ping", "--listen") | ("pong", "--connect") => endpoint = Some(Endpoint::parse("--listen/--connect", &value)?),
            ("ping", "--rate") => rate = Some(value.parse::<f64>().map_err(|_| anyhow!("--rate {value:?}: expected pings per second"))?),
            ("ping", "--count") => count = Some(value.parse::<u64>().map_err(|_| anyhow!("--count {value:?}: expected a whole number"))?),
            ("ping", "--out") => out = Some(PathBuf::from(value)),
            (_, "--placement") => placement = Some(RolePlacement::from_arg(&value)?),
            _ => bail!("kestrel link {action}: unknown flag {flag}"),
        }
    }
    let endpoint = endpoint.ok_or_else(|| anyhow!("kestrel link {action} needs its endpoint"))?;
    let granted = runtime::placement::apply(&placement.ok_or_else(|| anyhow!("kestrel link {action} needs --placement"))?);
    runtime::clock::set_minimal_timer_slack();
    if action == "pong" {
        let link = Link::connect(endpoint)?;
        let answered = link::floor::pong(&link, FLOOR_PONG_BYTES, link::floor::ANSWER_TIMEOUT);
        link.close();
        answered?;
        return Ok(());
    }
    let plan = link::floor::PingPlan {
        rate_hz: rate.ok_or_else(|| anyhow!("kestrel link ping needs --rate"))?,
        count: count.ok_or_else(|| anyhow!("kestrel link ping needs --count"))?,
        ping_bytes: FLOOR_PING_BYTES,
        pong_bytes: FLOOR_PONG_BYTES,
    };
    let out = out.ok_or_else(|| anyhow!("kestrel link ping needs --out"))?;
    let link = Link::listen(endpoint)?;
    let started = std::time::Instant::now();
    let result = link::floor::ping(&link, &plan);
    link.close();
    let result = result?;
    let mut histogram = runtime::ledger::histogram();
    for round_trip in &result.round_trips_ns {
        histogram.saturating_record(*round_trip);
    }
    runtime::ledger::write_log(&out, "Kestrel network floor, round trips in ns", &[(FLOOR_TAG, &histogram)], started.elapsed())
        .map_err(|e| anyhow!("cannot write {}: {e}", out.display()))?;
    let summary = PingSummary { answered: result.round_trips_ns.len() as u64, lost: result.lost, granted };
    say!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

/// `kestrel link serve`: started by the supervisor as the remote role's process; `kestrel link
/// ping|pong`: the network floor.
pub fn run_link(args: LinkArgs) -> anyhow::Result<()> {
    match args.action.as_str() {
        "serve" => {}
        "ping" | "pong" => return run_floor(&args.action, args.args),
        other => bail!("kestrel link {other:?}: expected serve, ping or pong"),
    }
    runtime::role::prepare_role_process();
    let (role_args, own) = runtime::role::RoleArgs::parse(args.args)?;
    let (mut listen, mut role, mut timeout) = (None, None, link::remote::JOIN_TIMEOUT);
    let mut own = own.into_iter();
    while let Some(flag) = own.next() {
        let value = own.next().ok_or_else(|| anyhow!("kestrel link serve: {flag} needs a value"))?;
        match flag.as_str() {
            "--listen" => listen = Some(Endpoint::parse("--listen", &value)?),
            "--role" => role = Some(remote_role("--role", &value)?),
            "--join-timeout" => {
                timeout = join_timeout(value.parse().map_err(|_| anyhow!("--join-timeout {value:?}: expected whole seconds"))?)?
            }
            _ => bail!("kestrel link serve: unknown flag {flag}"),
        }
    }
    let plan = ServePlan {
        endpoint: listen.ok_or_else(|| anyhow!("kestrel link serve needs --listen"))?,
        role: role.ok_or_else(|| anyhow!("kestrel link serve needs --role"))?,
        join_timeout: timeout,
        args: role_args,
    };
    match link::remote::serve(&plan, plant_side_routes(plan.role)) {
        Ok((ending, _)) => end_as(&ending),
        Err(e) => {
            note!("kestrel link: {e}");
            std::process::exit(Exit::Failed.code() as i32)
        }
    }
}

/// `kestrel join`: run a role of a flight whose plant is on another host.
#[derive(Args, Debug, Clone)]
pub struct JoinArgs {
    /// Where the flight's host listens (`kestrel fly --listen`): tcp/ADDRESS:PORT.
    #[arg(long, value_name = "tcp/ADDR:PORT")]
    pub connect: String,
    /// The role to run here: controller (the flight's `--remote controller`), standby
    /// (`--remote standby`) or observer (`--remote observer`).
    #[arg(long)]
    pub role: String,
    /// The controller's law; it must be the flight's (`kestrel fly --controller`), whose records
    /// name it. Default: the flight's.
    #[arg(long, value_enum, conflicts_with = "exec")]
    pub law: Option<LawKind>,
    /// Run an executable of one's own as the controller, as `kestrel fly --controller-exec` does.
    #[arg(long, value_name = "PATH")]
    pub exec: Option<PathBuf>,
    /// An argument for --exec (repeatable, in order).
    #[arg(long, value_name = "ARG", allow_hyphen_values = true, requires = "exec")]
    pub exec_arg: Vec<String>,
    /// Where the role runs on this host: `core=<N|any>,priority=<fifo:N|normal>,lock=<on|off>`.
    /// Default: any core, the normal scheduler, memory not locked.
    #[arg(long)]
    pub placement: Option<String>,
    /// How long to wait for the flight's offer, whole seconds (1-3600).
    #[arg(long, default_value_t = 30)]
    pub join_timeout: u64,
}

/// The plan of `kestrel join`, every flag checked.
pub fn plan(args: &JoinArgs) -> anyhow::Result<(JoinPlan, Option<LawKind>)> {
    let endpoint = Endpoint::parse("--connect", &args.connect)?;
    let role = remote_role("--role", &args.role)?;
    if role == "observer" && (args.exec.is_some() || args.law.is_some()) {
        bail!("--role observer runs Kestrel's observer: --law and --exec are for a controller");
    }
    let program = match &args.exec {
        Some(path) => {
            let mut argv = vec![resolve_executable("--exec", &path.display().to_string())?.display().to_string()];
            argv.extend(args.exec_arg.iter().cloned());
            argv
        }
        None => vec![
            std::env::current_exe().map_err(|e| anyhow!("cannot find the kestrel executable: {e}"))?.display().to_string(),
            "role".into(),
            if role == "observer" { "observer" } else { "controller" }.into(),
        ],
    };
    let placement = match &args.placement {
        Some(spec) => RolePlacement::from_arg(spec)?,
        None => RolePlacement { core: None, priority: Priority::Normal, lock_memory: false },
    };
    Ok((JoinPlan { endpoint, role, program, placement, join_timeout: join_timeout(args.join_timeout)? }, args.law))
}

/// The law a controller's setup names (its `law` key).
fn setup_law(setup: &str) -> Option<String> {
    let table: toml::Table = setup.parse().ok()?;
    table.get("law").and_then(|v| v.as_str()).map(str::to_string)
}

pub fn run_join(args: JoinArgs) -> anyhow::Result<()> {
    let (plan, law) = plan(&args).map_err(crate::exit::bad_input)?;
    let check = |offer: &Offer| -> Result<(), LinkError> {
        match (law, setup_law(&offer.setup)) {
            (Some(law), Some(flight)) if flight != law.name() => Err(LinkError::BadValue {
                key: "--law",
                value: law.name().to_string(),
                allowed: format!(
                    "the flight's law, {flight} (set on its host with `kestrel fly --controller`), or no --law; or --exec PATH for a program of one's own"
                ),
            }),
            _ => Ok(()),
        }
    };
    let on_offer = |offer: &Offer| {
        say!(
            "joined run {} as its {} (the flight's host: {}), on {}",
            offer.run_id,
            offer.role,
            offer.host,
            runtime::placement::host_name()
        );
    };
    // Its files the owner's alone, as a role's; but unlike a role, which its supervisor ends,
    // this command is a person's to end: SIGINT and SIGTERM kill the role it runs and end it.
    runtime::runs::owner_only_files();
    let interrupted = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, interrupted.clone()).map_err(|e| anyhow!("cannot handle signal {signal}: {e}"))?;
    }
    match link::remote::join(&plan, remote_side_routes(plan.role), check, on_offer, &interrupted) {
        Ok((ending, counts)) => {
            let sent: u64 = counts.sent.iter().map(|(_, n)| n).sum();
            let received: u64 = counts.received.iter().map(|(_, n)| n).sum();
            say!("the {} ended: {ending:?}; the link carried {received} messages in and {sent} out", plan.role);
            match ending {
                Ending::Exited(0) => Ok(()),
                Ending::Exited(code) => Err(failure(Exit::Failed, format!("the {} exited with status {code}", plan.role))),
                Ending::Signalled(signal) => Err(failure(Exit::Failed, format!("the {} was ended by signal {signal}", plan.role))),
                Ending::Lost(why) => Err(failure(Exit::LostProcess, why)),
            }
        }
        Err(e @ LinkError::BadValue { .. }) => Err(crate::exit::bad_input(anyhow!("{e}"))),
        Err(e) => Err(anyhow!("{e}")),
    }
}
