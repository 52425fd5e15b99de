//! `kestrel fly`: the process graph of a flight, from the command line. It checks every flag
//! and the configuration before anything starts, prepares the flight, prints its run id on the
//! first line, flies it with the library supervisor (`kestrel::flight`), and prints the report.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, bail, Context};
use clap::Args;
use controller::LawKind;
use graph::ScenarioId;
use runtime::pipeline::Mode;
use runtime::placement::GraphPlacement;

use crate::exit::{failure, Exit};
use crate::flight::{FaultRole, Flight, FlightPlan, PlannedFault, Program, RemoteRole, ScheduledSwap};
use crate::sim::{load_config, scenario_config};

#[derive(Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct FlyArgs {
    /// Scenario: s1 (a straight line), s2 (a 20 m circle), s3+ or s3- (s1 with sensor noise and
    /// +-50 % mass), land (hold, descend, touch down) or sweep (the sweep's geometry).
    #[arg(long, default_value = "s1")]
    pub scenario: String,
    /// W20, m/s, 0 to 100 (default: the scenario's own).
    #[arg(long)]
    pub wind: Option<f64>,
    /// The controller's law (generation 1): dsmndobc, pd or smc.
    #[arg(long, value_enum, default_value_t = LawKind::Dsmndobc)]
    pub controller: LawKind,
    /// Run an executable of one's own as the controller (generation 1) instead of a built-in
    /// law; it is given the runtime's protocol flags after its own arguments (see
    /// examples/external_pd).
    #[arg(long, value_name = "PATH")]
    pub controller_exec: Option<PathBuf>,
    /// An argument for --controller-exec (repeatable, in order).
    #[arg(long, value_name = "ARG", allow_hyphen_values = true, requires = "controller_exec")]
    pub controller_arg: Vec<String>,
    /// Run an executable of one's own as the plant instead of Kestrel's (see
    /// examples/external_plant): it is given the runtime's protocol flags and the plant's own
    /// after its own arguments.
    #[arg(long, value_name = "PATH")]
    pub plant_exec: Option<PathBuf>,
    /// An argument for --plant-exec (repeatable, in order).
    #[arg(long, value_name = "ARG", allow_hyphen_values = true, requires = "plant_exec")]
    pub plant_arg: Vec<String>,
    /// The one seed every random stream derives from (default: the configuration's `seed`, 1).
    #[arg(long, value_parser = crate::checks::whole(0, u64::MAX))]
    pub seed: Option<u64>,
    /// realtime (on the wall clock, with a command deadline) or lockstep (as fast as the loop
    /// allows, bit-exact with `kestrel sim`).
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    pub mode: Mode,
    /// Flight length, s, at most 86400 (a day).
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// Configuration file (TOML, `kestrel config --print-defaults` for every key); the flags
    /// override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Where run directories go.
    #[arg(long, default_value = "runs")]
    pub run_dir: PathBuf,
    /// Serve a live view of the flight to Foxglove (its WebSocket protocol, the flight log's
    /// topics at 50 Hz) from the monitor, at ADDR (default 127.0.0.1:8765; port 0: any free one).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = graph::live::DEFAULT_LIVE_ADDRESS)]
    pub live: Option<String>,
    /// Let the live view's clients act on the flight: set its parameters (each a `kestrel set`)
    /// and call the `swap` service (a `kestrel swap`). Anyone who can reach the live view's
    /// address can then do so: on loopback, every user of this machine.
    #[arg(long, requires = "live")]
    pub live_control: bool,
    /// Core placement overrides, `role=core` items (plant, observer, controller, monitor,
    /// supervisor or all; a core number or `any`). Default: plant, observer and controller on
    /// the first core, monitor and supervisor on the second.
    #[arg(long)]
    pub placement: Option<String>,
    /// Scheduling overrides: `role=N` (SCHED_FIFO 1-99), `role=normal`, `lock=on|off`, or
    /// `none`. Default in realtime: SCHED_FIFO 80, 79, 78 for plant, observer, controller,
    /// memory locked; in lockstep: the normal scheduler, memory not locked.
    #[arg(long)]
    pub priority: Option<String>,
    /// Hot-swap the controller mid-flight: `TIME:LAW`, TIME in seconds (`20s`) or ticks
    /// (`20000`); repeatable. Each new controller shadows from the start and takes over at its
    /// tick after `[swap] shadow_commands` consecutive on-time commands, or the swap is rolled
    /// back.
    #[arg(long, allow_hyphen_values = true)]
    pub swap_at: Vec<String>,
    /// A standby controller (dsmndobc, pd or smc): a permanent shadow that takes over by itself
    /// when the active controller misses `[failover] misses` consecutive deadlines or dies.
    #[arg(long, value_enum, conflicts_with = "standby_exec")]
    pub standby: Option<LawKind>,
    /// Run an executable of one's own as the standby instead of a built-in law (as
    /// --controller-exec runs one as the controller).
    #[arg(long, value_name = "PATH")]
    pub standby_exec: Option<PathBuf>,
    /// An argument for --standby-exec (repeatable, in order).
    #[arg(long, value_name = "ARG", allow_hyphen_values = true, requires = "standby_exec")]
    pub standby_arg: Vec<String>,
    /// Bring a replacement up as the new standby whenever the standby is used up or lost: after
    /// a failover (the failed controller's program, restarted), or when the active controller
    /// dies with no standby (the plant takes it over once it answers).
    #[arg(long)]
    pub restart: bool,
    /// Inject a fault: `TIME:ACTION:ROLE[:DURATION]`, TIME as for --swap-at (`3s` or a tick);
    /// ACTION kill, stop (SIGSTOP, then SIGCONT after DURATION), stall (busy for DURATION inside
    /// one tick) or nan (non-finite commands, to the end or for DURATION); ROLE plant, observer,
    /// controller (the active one), standby, monitor or supervisor (kill only). DURATION as
    /// `50ms`, `2s`, `300us`. Repeatable.
    #[arg(long, value_name = "TIME:ACTION:ROLE[:DURATION]", allow_hyphen_values = true)]
    pub fault: Vec<String>,
    /// Listen for the other host of a flight across hosts, at tcp/ADDRESS:PORT (an address of
    /// this host; docs/architecture.md §13). Needs --remote.
    #[arg(long, value_name = "tcp/ADDR:PORT", requires = "remote")]
    pub listen: Option<String>,
    /// The role that runs on the other host (`kestrel join --connect ADDR --role ROLE` there):
    /// controller (the active one), standby (the `--standby LAW` controller) or observer. Needs
    /// --listen.
    #[arg(long, value_name = "ROLE", requires = "listen")]
    pub remote: Option<String>,
    /// How long the flight waits for the other host to join, whole seconds (1-3600).
    #[arg(long, default_value_t = 30, requires = "remote")]
    pub join_timeout: u64,
}

/// A flight time, `20s` / `1.5s` in seconds or `20000` in ticks of `dt`: its tick.
fn parse_time(time: &str, dt: f64) -> Option<u64> {
    match time.strip_suffix('s') {
        Some(seconds) => seconds.parse::<f64>().ok().filter(|s| s.is_finite() && *s >= 0.0 && *s < 1e9).map(|s| (s / dt).round() as u64),
        None => time.parse::<u64>().ok(),
    }
}

/// `TIME:ACTION:ROLE[:DURATION]` (see `--fault`): the fault, checked against the flight (its
/// ticks of `dt`, whether it has a standby).
fn parse_fault(text: &str, dt: f64, ticks: u64, standby: bool) -> anyhow::Result<PlannedFault> {
    use runtime::fault::{Fault, FaultAction};
    let allowed = format!(
        "TIME:ACTION:ROLE[:DURATION] with TIME in seconds (3s) or ticks (3000) inside the flight, ACTION kill, stop, stall or nan, ROLE one of {}, DURATION as 50ms, 2s or 300us (stop and stall need one)",
        FaultRole::ALLOWED
    );
    let parts: Vec<&str> = text.split(':').collect();
    let bad = |why: &str| anyhow!("--fault {text:?}: {why}; expected {allowed}");
    let (time, action, role, duration) = match parts[..] {
        [time, action, role] => (time, action, role, None),
        [time, action, role, duration] => (time, action, role, Some(duration)),
        _ => return Err(bad("not four fields or three")),
    };
    let tick = parse_time(time, dt).filter(|t| *t < ticks).ok_or_else(|| bad(&format!("{time:?} is not a time inside the flight")))?;
    let role = FaultRole::parse(role).ok_or_else(|| bad(&format!("{role:?} is not a role")))?;
    let ns = duration
        .map(|d| crate::checks::parse_duration(d).ok_or_else(|| bad(&format!("{d:?} is not a duration from 1us to 3600s"))))
        .transpose()?;
    let action = match (action, ns) {
        ("kill", None) => FaultAction::Kill,
        ("kill", Some(_)) => return Err(bad("kill takes no duration")),
        ("stop", Some(ns)) => FaultAction::Stop { ns },
        ("stall", Some(ns)) => FaultAction::Stall { ns },
        ("stop" | "stall", None) => return Err(bad(&format!("{action} needs a duration"))),
        ("nan", ns) => FaultAction::NonFinite { ticks: ns.map(|ns| ((ns as f64 * 1e-9 / dt).round() as u64).max(1)) },
        _ => return Err(bad(&format!("{action:?} is not an action"))),
    };
    match (role, action) {
        (FaultRole::Supervisor, FaultAction::Kill) => {}
        (FaultRole::Supervisor, _) => return Err(bad("the supervisor can only be killed")),
        (FaultRole::Controller | FaultRole::Standby, _) => {}
        (_, FaultAction::NonFinite { .. }) => return Err(bad("only a controller (controller, standby) sends non-finite commands")),
        _ => {}
    }
    if role == FaultRole::Standby && !standby {
        return Err(bad("the flight has no standby (give --standby LAW)"));
    }
    Ok(PlannedFault { role, fault: Fault { tick, action, if_active: false } })
}

/// `TIME:LAW` with TIME in seconds (`20s`, `1.5s`) or ticks (`20000`), late enough for the
/// shadow's `required` commands and inside the flight.
fn parse_swap(text: &str, dt: f64, ticks: u64, required: u64) -> anyhow::Result<ScheduledSwap> {
    let allowed = "TIME:LAW, TIME in seconds (20s) or ticks (20000) inside the flight, LAW one of dsmndobc, pd, smc";
    let (time, law) = text.split_once(':').ok_or_else(|| anyhow!("--swap-at {text:?}: expected {allowed}"))?;
    let tick = parse_time(time, dt);
    let law = LawKind::parse(law);
    match (tick, law) {
        (Some(tick), Some(_)) if tick > 0 && tick < required => bail!(
            "--swap-at {text:?}: the new controller needs [swap] shadow_commands = {required} on-time commands before it can take over; the earliest switch is tick {required}"
        ),
        (Some(tick), Some(law)) if tick > 0 && tick < ticks => Ok(ScheduledSwap { tick, law }),
        _ => bail!("--swap-at {text:?}: expected {allowed}"),
    }
}

/// An executable named by a path, or found on PATH: made absolute, since the supervisor runs
/// it from its own directory.
pub fn resolve_executable(flag: &str, name: &str) -> anyhow::Result<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let executable = |path: &std::path::Path| path.metadata().is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0);
    if name.contains('/') {
        let path = std::path::Path::new(name);
        if !executable(path) {
            bail!("{flag} {name:?}: no such executable (not a file with execute permission)");
        }
        // Absolute, but with its symbolic links kept: a virtual environment's `bin/python` is a
        // link to the interpreter, which finds the environment only through the path it was
        // started by.
        return std::path::absolute(path).with_context(|| format!("{flag} {name:?}"));
    }
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|paths| std::env::split_paths(&paths).collect::<Vec<_>>())
        .map(|dir| dir.join(name))
        .find(|path| executable(path))
        .ok_or_else(|| anyhow!("{flag} {name:?}: no such executable on PATH"))
}

/// `--live ADDR`, checked by listening there once (port 0 becomes the free port found), so
/// that an address taken or not of this host is refused before anything starts.
fn live_address(text: &str) -> anyhow::Result<std::net::SocketAddr> {
    let address: std::net::SocketAddr = text
        .parse()
        .map_err(|_| anyhow!("--live {text:?} is not an address: expected IP:PORT, such as {}", graph::live::DEFAULT_LIVE_ADDRESS))?;
    let listener = std::net::TcpListener::bind(address).map_err(|e| anyhow!("--live {text}: cannot listen there: {e}"))?;
    Ok(listener.local_addr()?)
}

/// Every flag and the configuration, checked: the plan of the flight.
pub fn plan(args: &FlyArgs) -> anyhow::Result<FlightPlan> {
    let scenario = ScenarioId::parse(&args.scenario)
        .ok_or_else(|| anyhow!("--scenario {:?} is not a scenario: expected {}", args.scenario, ScenarioId::ALLOWED))?;
    let base = load_config(args.config.as_ref())?;
    let config = scenario_config(&base, scenario, args.wind, Some(args.duration), args.seed.unwrap_or(base.seed))?;
    // Parsed before the supervisor pins itself: the cores offered are the process's own.
    let mut placement = GraphPlacement::default();
    if let Some(spec) = &args.placement {
        placement.with_placement(spec)?;
    }
    if args.mode == Mode::Lockstep {
        // Lockstep has no clock to meet: under the normal scheduler by default, it never
        // starves a realtime flight beside it. `--priority` still applies on top.
        placement.with_priority("none")?;
    }
    if let Some(spec) = &args.priority {
        placement.with_priority(spec)?;
    }
    let ticks = config.scenario().ticks(config.plant.dt);
    let mut swaps = args
        .swap_at
        .iter()
        .map(|text| parse_swap(text, config.plant.dt, ticks, config.swap.shadow_commands))
        .collect::<anyhow::Result<Vec<_>>>()?;
    swaps.sort_by_key(|s| s.tick);
    if let Some(pair) = swaps.windows(2).find(|pair| pair[0].tick == pair[1].tick) {
        bail!("--swap-at: two swaps at tick {}: give each its own tick", pair[0].tick);
    }
    if swaps.len() > runtime::inbox::MAX_SHADOWS {
        bail!("--swap-at given {} times: at most {} swaps can be pending in one flight", swaps.len(), runtime::inbox::MAX_SHADOWS);
    }
    let mut faults = args
        .fault
        .iter()
        .map(|text| parse_fault(text, config.plant.dt, ticks, args.standby.is_some() || args.standby_exec.is_some()))
        .collect::<anyhow::Result<Vec<_>>>()?;
    faults.sort_by_key(|f| f.fault.tick);
    let remote = match (&args.listen, &args.remote) {
        (Some(listen), Some(role)) => {
            let role = remote_role("--remote", role)?;
            let endpoint = link::Endpoint::parse("--listen", listen)?;
            if role == "controller" && args.controller_exec.is_some() {
                bail!("--controller-exec with --remote controller: the controller runs on the other host; give its program there (`kestrel join --exec PATH`)");
            }
            if role == "standby" && args.standby_exec.is_some() {
                bail!("--standby-exec with --remote standby: the standby runs on the other host, which runs a built-in law; give --standby LAW ({})", LawKind::ALLOWED);
            }
            if role == "standby" && args.standby.is_none() {
                bail!("--remote standby needs --standby LAW: the standby's law, which the other host runs ({})", LawKind::ALLOWED);
            }
            // Listened on once, so that an address taken or not of this host is refused before
            // anything starts.
            std::net::TcpListener::bind(endpoint.0).map_err(|e| anyhow!("--listen {listen}: cannot listen there: {e}"))?;
            Some(RemoteRole { role, endpoint, join_timeout: join_timeout(args.join_timeout)? })
        }
        _ => None,
    };
    let executable = std::env::current_exe().context("cannot find the kestrel executable")?;
    let controller = match &args.controller_exec {
        _ if remote.as_ref().is_some_and(|r| r.role == "controller") => remote.as_ref().expect("a remote role").stand_in(&executable),
        Some(path) => {
            let mut argv = vec![resolve_executable("--controller-exec", &path.display().to_string())?.display().to_string()];
            argv.extend(args.controller_arg.iter().cloned());
            Program::Exec(argv)
        }
        None => Program::Law(args.controller),
    };
    let plant = match &args.plant_exec {
        Some(path) => {
            let mut argv = vec![resolve_executable("--plant-exec", &path.display().to_string())?.display().to_string()];
            argv.extend(args.plant_arg.iter().cloned());
            Some(Program::Exec(argv))
        }
        None => None,
    };
    let standby = match (&args.standby_exec, args.standby) {
        (Some(path), _) => {
            let mut argv = vec![resolve_executable("--standby-exec", &path.display().to_string())?.display().to_string()];
            argv.extend(args.standby_arg.iter().cloned());
            Some(Program::Exec(argv))
        }
        (None, law) => law.map(Program::Law),
    };
    Ok(FlightPlan {
        config,
        mode: args.mode,
        law: args.controller,
        controller,
        swaps,
        standby,
        plant,
        restart: args.restart,
        placement,
        run_root: args.run_dir.clone(),
        executable,
        live: std::io::stderr().is_terminal(),
        live_view: args.live.as_deref().map(live_address).transpose()?,
        live_control: args.live_control,
        handle_signals: true,
        faults,
        play: None,
        pauses: None,
        remote,
    })
}

pub fn run(args: FlyArgs) -> anyhow::Result<()> {
    let plan = plan(&args).map_err(crate::exit::bad_input)?;
    let flight = Flight::prepare(plan)?;
    let plan = flight.plan();
    let scenario = plan.config.scenario();
    // A landing stops two seconds after its touchdown: --duration is only its limit (the
    // report says how long it flew).
    let length = if scenario.landing { format!("at most {} s", args.duration) } else { format!("{} s", args.duration) };
    say!(
        "run {}: {} with {}, W20 = {} m/s, seed {}, {length}, {} mode",
        flight.run_id(),
        scenario.id.name(),
        match (&plan.remote, &plan.controller) {
            (Some(remote), _) if remote.role == "controller" => format!(
                "the {role} of another host (`kestrel join --connect {endpoint} --role {role}` there; the setup offered: {law})",
                role = remote.role,
                endpoint = remote.endpoint,
                law = plan.law.label()
            ),
            (_, Program::Law(law)) => law.label().to_string(),
            (_, other) => other.describe(),
        },
        scenario.wind_speed,
        plan.config.seed,
        plan.mode.name()
    );
    if let Some(address) = plan.live_view {
        say!("live view: ws://{address} (in Foxglove: Open connection, Foxglove WebSocket, ws://{address})");
        if plan.live_control {
            say!("live control: on — whoever reaches ws://{address} can set this flight's parameters and swap its controller");
        }
    }
    let _ = std::io::stdout().flush();
    let run_dir = flight.run_dir().to_path_buf();
    let report = flight.fly()?;
    say_text!("{}", crate::flight::text::render(&report));
    say!("run directory: {}", run_dir.display());
    match report.outcome.exit_status() {
        Exit::Completed => Ok(()),
        exit => Err(failure(exit, format!("the flight {}: see {}", report.outcome.describe(), run_dir.join("report.txt").display()))),
    }
}

/// The roles that can run on another host, in words.
pub const REMOTE_ROLES: &str = "controller, standby or observer";

/// The role `text` names, if it can run on another host.
pub fn remote_role(flag: &str, text: &str) -> anyhow::Result<&'static str> {
    match text {
        "controller" => Ok("controller"),
        "standby" => Ok("standby"),
        "observer" => Ok("observer"),
        _ => bail!("{flag} {text:?} is not allowed: expected {REMOTE_ROLES}"),
    }
}

/// `--join-timeout`: whole seconds, 1 to 3600.
pub fn join_timeout(seconds: u64) -> anyhow::Result<Duration> {
    if !(1..=3600).contains(&seconds) {
        bail!("--join-timeout {seconds} is not allowed: expected whole seconds from 1 to 3600");
    }
    Ok(Duration::from_secs(seconds))
}
