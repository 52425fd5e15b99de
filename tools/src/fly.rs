//! `kestrel fly` and the hidden `kestrel role`: the process graph of ARCHITECTURE 1-4, 6 and 7
//! over iceoryx2. The supervisor owns the namespace, starts the roles in dependency order with
//! readiness confirmation (monitor, observer, controllers, then the plant, which starts the
//! clock), shows the live status, notices a child's death, stops the clock on Ctrl-C or
//! SIGTERM through the `control` channel, reaps every child, cleans the namespace and writes
//! the run directory. It alone changes which controller generation the plant follows: scheduled
//! swaps (`--swap-at`), swaps requested from another terminal (`kestrel swap`, on the
//! `swap_request` channel), a standby (`--standby`) and its replacement (`--restart`).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use clap::Args;
use controller::LawKind;
use crossbeam_channel::{Receiver as LineReceiver, RecvTimeoutError};
use runtime::ipc::{Namespace, Receiver, Sender};
use runtime::messages::{Control, Header, Sensors, SwapReply, SwapRequest};
use runtime::monitor::{run_monitor, Status};
use runtime::placement::{self, Environment, GraphPlacement, Role as RoleName, RolePlacement};
use runtime::roles::{self, Mode, PlantReport};
use runtime::{Config, ScenarioId};
use serde_json::{json, Value};

use crate::sim::{load_config, scenario_config};

#[derive(Args, Debug, Clone)]
pub struct FlyArgs {
    #[arg(long, default_value = "s1")]
    pub scenario: String,
    /// W20, m/s (default: the scenario's own).
    #[arg(long)]
    pub wind: Option<f64>,
    /// dsmndobc, pd or smc.
    #[arg(long, default_value = "dsmndobc")]
    pub controller: String,
    #[arg(long)]
    pub seed: Option<u64>,
    /// realtime or lockstep.
    #[arg(long, default_value = "realtime")]
    pub mode: String,
    /// Flight length, s.
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Where run directories go.
    #[arg(long, default_value = "runs")]
    pub run_dir: PathBuf,
    /// Core placement overrides, `role=core` items (plant, observer, controller, monitor,
    /// supervisor or all; a core number or `any`). Default: plant, observer and controller on
    /// the first core, monitor and supervisor on the second.
    #[arg(long)]
    pub placement: Option<String>,
    /// Scheduling overrides: `role=N` (SCHED_FIFO 1-99), `role=normal`, `lock=on|off`, or
    /// `none`. Default: SCHED_FIFO 80, 79, 78 for plant, observer, controller, memory locked.
    #[arg(long)]
    pub priority: Option<String>,
    /// Hot-swap the controller mid-flight: `TIME:LAW`, TIME in seconds (`20s`) or ticks
    /// (`20000`); repeatable. Each new controller shadows from the start and takes over at its
    /// tick after `[swap] shadow_commands` consecutive on-time commands, or the swap is rolled
    /// back.
    #[arg(long)]
    pub swap_at: Vec<String>,
    /// A standby controller (dsmndobc, pd or smc): a permanent shadow that takes over by itself
    /// when the active controller misses `[failover] misses` consecutive deadlines or dies.
    #[arg(long)]
    pub standby: Option<String>,
    /// Bring a replacement up as the new standby whenever the standby is used up or lost: after
    /// a failover (the failed controller's program, restarted), or when the active controller
    /// dies with no standby (the plant takes it over once it answers).
    #[arg(long)]
    pub restart: bool,
}

#[derive(Args, Debug, Clone)]
pub struct RoleArgs {
    /// plant, observer, controller or monitor.
    pub role: String,
    #[arg(long)]
    pub run_id: String,
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long, default_value = "dsmndobc")]
    pub law: String,
    #[arg(long)]
    pub mode: String,
    #[arg(long, default_value_t = 1)]
    pub generation: u64,
    /// A controller that is not yet the one the plant applies (shadow or standby): it adopts
    /// the applied state each tick until the plant acknowledges its generation as active.
    #[arg(long)]
    pub following: bool,
    /// A controller with a fault, for the rollback tests: `non-finite`.
    #[arg(long)]
    pub fault: Option<String>,
    /// The plant: switch to a generation at a tick, `GENERATION:TICK`; repeatable.
    #[arg(long = "switch")]
    pub switches: Vec<String>,
    /// The plant: the standby's generation.
    #[arg(long)]
    pub standby_generation: Option<u64>,
    /// The run directory (monitor: where it writes the trajectory and histograms).
    #[arg(long)]
    pub run_dir: PathBuf,
    /// This role's placement, as `RolePlacement::to_arg` writes it.
    #[arg(long)]
    pub placement: String,
}

fn parse_mode(text: &str) -> anyhow::Result<Mode> {
    Mode::parse(text).ok_or_else(|| anyhow!("--mode {text:?} is not a mode: expected realtime or lockstep"))
}

fn parse_law(text: &str) -> anyhow::Result<LawKind> {
    LawKind::parse(text).ok_or_else(|| anyhow!("--controller {text:?} is not a controller: expected {}", LawKind::ALLOWED))
}

fn plant_json(report: &PlantReport) -> Value {
    json!({
        "ticks": report.ticks,
        "truth_digest": report.truth_digest,
        "command_digest": report.command_digest,
        "divergence": report.divergence.as_ref().map(|d| json!({"tick": d.tick, "time": d.time, "cause": d.cause})),
        "misses": report.misses,
        "platform_misses": report.platform_misses,
        "runtime_misses": report.misses - report.platform_misses,
        "refused": {"non_finite": report.refused.non_finite, "inactive_generation": report.refused.inactive_generation,
                    "wrong_tick": report.refused.wrong_tick, "total": report.refused.total()},
        "stopped_early": report.stopped_early,
        "failover": report.failover.map(|(tick, generation)| json!({"tick": tick, "generation": generation})),
        "held_ticks": report.held_ticks,
        "safe_command_ticks": report.safe_command_ticks,
        "safe_command_from": report.safe_command_from,
        "swaps": report.swaps.iter().flatten().map(|d| json!({
            "tick": d.tick, "generation": d.generation, "previous_generation": d.previous, "outcome": outcome_name(d.outcome),
            "max_command_difference": d.max_difference, "consecutive_shadow_commands": d.consecutive,
        })).collect::<Vec<_>>(),
        "gaps": report.sequence.gaps, "duplicates": report.sequence.duplicates, "stale": report.sequence.stale,
    })
}

fn outcome_name(kind: u64) -> &'static str {
    match kind {
        Control::SWAPPED => "swapped",
        Control::ROLLED_BACK_NOT_READY => "rolled back: the shadow was not ready (too few consecutive on-time commands)",
        Control::ROLLED_BACK_DISAGREED => "rolled back: the shadow disagreed beyond the tolerance",
        Control::ROLLED_BACK_NON_FINITE => "rolled back: the shadow sent a non-finite command",
        Control::FAILED_OVER => "failed over to the standby",
        Control::SAFE_COMMAND => "no controller answered: the safe command is applied",
        Control::SCHEDULED => "swap scheduled",
        Control::STANDBY_SET => "standby set",
        Control::REFUSED => "request refused by the plant (its tick is taken or passed, or too many swaps are pending)",
        SwapReply::FAILED_TO_START => "the new controller did not start: nothing changed",
        _ => "unknown",
    }
}

/// `GENERATION:TICK`, as the supervisor writes it for the plant.
fn parse_switch(text: &str) -> anyhow::Result<roles::ScheduledSwitch> {
    let parsed = text.split_once(':').and_then(|(g, t)| Some((g.parse().ok()?, t.parse().ok()?)));
    let (generation, tick) = parsed.ok_or_else(|| anyhow!("--switch {text:?}: expected GENERATION:TICK"))?;
    Ok(roles::ScheduledSwitch { generation, tick })
}

fn counts_json(counts: &roles::SequenceCounts) -> Value {
    json!({"gaps": counts.gaps, "duplicates": counts.duplicates, "stale": counts.stale})
}

/// `kestrel role ...`: one role process. It prints `ready` once its ports exist, `status ...`
/// lines (monitor), then one JSON line with its figures when the run ends.
pub fn run_role(args: RoleArgs) -> anyhow::Result<()> {
    roles::prepare_role_process();
    let config = Config::from_file(&args.config)?;
    let mode = parse_mode(&args.mode)?;
    let law = parse_law(&args.law)?;
    let placement = RolePlacement::from_arg(&args.placement)?;
    // Applied on the loop's own thread once its ports exist (so their memory is locked too),
    // read back, and reported with the readiness confirmation.
    let ready = || {
        let granted = placement::apply(&placement);
        println!("ready {}", serde_json::to_string(&granted).expect("granted serialises"));
        let _ = std::io::stdout().flush();
    };
    let mut result = match args.role.as_str() {
        "plant" => {
            let scheduled = args.switches.iter().map(|text| parse_switch(text)).collect::<anyhow::Result<Vec<_>>>()?;
            plant_json(&roles::run_plant(&config, law, &scheduled, args.standby_generation, &args.run_id, mode, ready)?)
        }
        "observer" => counts_json(&roles::run_observer(&config, &args.run_id, mode, ready)?),
        "controller" => {
            let fault = args
                .fault
                .as_deref()
                .map(|text| roles::Fault::parse(text).ok_or_else(|| anyhow!("--fault {text:?}: expected non-finite")))
                .transpose()?;
            let counts = roles::run_controller(&config, law, args.generation, args.following, fault, &args.run_id, mode, ready)?;
            let mut value = counts_json(&counts);
            value["generation"] = json!(args.generation);
            value
        }
        "monitor" => {
            let report = run_monitor(&args.run_id, &args.run_dir, Duration::from_millis(250), ready, |status| {
                println!("status {}", serde_json::to_string(status).expect("status serialises"));
            })?;
            serde_json::to_value(report)?
        }
        other => bail!("role {other:?}: expected plant, observer, controller or monitor"),
    };
    result["pid"] = json!(std::process::id());
    println!("{result}");
    std::io::stdout().flush()?;
    Ok(())
}

/// A line a role printed, or its pipe closing.
enum Line {
    Text(usize, String),
    Closed(usize),
}

/// What a controller process runs: a law of `kestrel role controller`, or an external
/// executable speaking the channel protocol (README, "External controllers").
#[derive(Debug, Clone, PartialEq)]
pub enum Program {
    Law(LawKind),
    /// The executable and its arguments; the supervisor appends the protocol's own.
    Exec(Vec<String>),
}

impl Program {
    fn describe(&self) -> String {
        match self {
            Program::Law(law) => law.name().to_string(),
            Program::Exec(argv) => format!("exec {}", argv.join(" ")),
        }
    }

    /// The command line of generation `generation` of this program.
    #[allow(clippy::too_many_arguments)]
    fn command(&self, run_id: &str, generation: u64, following: bool, config: &Path, mode: Mode, run_dir: &Path, placement: &RolePlacement) -> anyhow::Result<Command> {
        let mut command = match self {
            Program::Law(law) => {
                let mut command = Command::new(std::env::current_exe().context("cannot find the kestrel executable")?);
                command.args(["role", "controller", "--law", law.name()]);
                command
            }
            Program::Exec(argv) => {
                let mut command = Command::new(&argv[0]);
                command.args(&argv[1..]);
                command
            }
        };
        command.args(["--run-id", run_id, "--generation", &generation.to_string(), "--mode", mode.name()]);
        command.arg("--config").arg(config).arg("--run-dir").arg(run_dir).args(["--placement", &placement.to_arg()]);
        if following {
            command.arg("--following");
        }
        Ok(command)
    }
}

/// A started role.
struct Role {
    name: &'static str,
    /// A controller's generation and what it was started as (active, shadow, standby).
    generation: Option<u64>,
    duty: &'static str,
    program: Option<Program>,
    child: Child,
    /// The last JSON line it printed (its report), once it has.
    report: Option<Value>,
    exit: Option<ExitStatus>,
    /// Its stdout closed: every line it printed has been read.
    closed: bool,
    /// Its end has been judged (a clean end, or a death).
    judged: bool,
    /// What placement and priority it was granted, as it read them back.
    granted: Value,
    /// Killed by the supervisor after the plant ended, because nothing could tell it to stop:
    /// not a death of its own.
    killed_after_the_plant: bool,
}

impl Drop for Role {
    fn drop(&mut self) {
        // Reap: a zombie still holds its iceoryx2 port slots.
        if self.exit.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A fresh run id: seconds since the epoch and the supervisor's pid.
fn new_run_id() -> String {
    let seconds = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("{seconds}-{}", std::process::id())
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

fn catch_signals() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// How long the other roles have to end after the plant has: the STOP passes down the chain
/// in milliseconds, and the monitor writes its files in well under this.
const END_GRACE: Duration = Duration::from_secs(10);

/// Say on stderr which role is killed because the chain no longer reaches it.
fn say_killed_after_the_plant(role: &Role, after: Duration) {
    eprintln!(
        "the {} process (pid {}) was still running {:.1} s after the plant ended, and nothing can tell it to stop: killed",
        role.name,
        role.child.id(),
        after.as_secs_f64()
    );
}

/// How long a started role has to confirm it is ready.
const READY_TIMEOUT: Duration = Duration::from_secs(10);

/// The graph of one flight, as the supervisor sees it.
struct Flight {
    run_id: String,
    roles: Vec<Role>,
    lines: LineReceiver<Line>,
    sender: crossbeam_channel::Sender<Line>,
    status: Option<Status>,
    live: bool,
    config: PathBuf,
    run_dir: PathBuf,
    mode: Mode,
    controller_placement: RolePlacement,
    /// The generation the plant applies, as its acknowledgements tell, and its standby.
    active: u64,
    standby: Option<u64>,
    next_generation: u64,
}

impl Flight {
    /// Start a role process and wait for its readiness confirmation. A role that fails to
    /// confirm is killed and reaped, and stays in `roles` with its exit status.
    fn start(&mut self, name: &'static str, generation: Option<u64>, duty: &'static str, program: Option<Program>, mut command: Command) -> anyhow::Result<usize> {
        let label = match generation {
            Some(generation) => format!("{name} (generation {generation}, {duty})"),
            None => name.to_string(),
        };
        let mut child = command
            .stdout(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start the {label} process"))?;
        let stdout = child.stdout.take().expect("stdout is piped");
        let index = self.roles.len();
        let sender = self.sender.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                match line {
                    Ok(line) => {
                        if sender.send(Line::Text(index, line)).is_err() {
                            return;
                        }
                    }
                    Err(_) => break,
                }
            }
            let _ = sender.send(Line::Closed(index));
        });
        self.roles.push(Role { name, generation, duty, program, child, report: None, exit: None, closed: false, judged: false, granted: Value::Null, killed_after_the_plant: false });
        // Readiness confirmation: the role's ports exist before anything depends on them.
        let deadline = Instant::now() + READY_TIMEOUT;
        let failure = loop {
            match self.lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(Line::Text(i, text)) if i == index && text.starts_with("ready") => {
                    self.roles[i].granted = serde_json::from_str(text["ready".len()..].trim()).unwrap_or(Value::Null);
                    return Ok(index);
                }
                Ok(Line::Text(i, text)) if i == index => break format!("the {label} process said {text:?} before it was ready"),
                // A role started earlier goes on talking (the monitor's status lines).
                Ok(line @ Line::Text(..)) => self.take(line),
                Ok(Line::Closed(i)) if i == index => {
                    self.roles[i].closed = true;
                    let status = self.roles[i].child.wait()?;
                    self.roles[i].exit = Some(status);
                    bail!("the {label} process ended before it was ready ({status})")
                }
                Ok(line @ Line::Closed(_)) => self.take(line),
                Err(_) => break format!("the {label} process did not confirm it was ready within {} s", READY_TIMEOUT.as_secs()),
            }
        };
        let role = &mut self.roles[index];
        let _ = role.child.kill();
        role.exit = role.child.wait().ok();
        bail!(failure)
    }

    /// Start a controller of `generation` running `program`.
    fn start_controller(&mut self, generation: u64, program: &Program, duty: &'static str, config: &Path) -> anyhow::Result<usize> {
        let command = program.command(&self.run_id, generation, duty != "active", config, self.mode, &self.run_dir, &self.controller_placement)?;
        self.start("controller", Some(generation), duty, Some(program.clone()), command)
    }

    /// Start one of the fixed roles.
    fn start_role(&mut self, role: RoleName, law: LawKind, extra: &[String], placement: &RolePlacement) -> anyhow::Result<usize> {
        let mut command = Command::new(std::env::current_exe().context("cannot find the kestrel executable")?);
        command
            .args(["role", role.name(), "--run-id", &self.run_id, "--law", law.name(), "--mode", self.mode.name()])
            .args(extra)
            .arg("--config")
            .arg(&self.config)
            .arg("--run-dir")
            .arg(&self.run_dir)
            .args(["--placement", &placement.to_arg()]);
        self.start(role.name(), None, "", None, command)
    }

    /// A line from a running role: a status line for the live view, its final report, or its
    /// pipe closing.
    fn take(&mut self, line: Line) {
        match line {
            Line::Text(index, text) => {
                if let Some(status) = text.strip_prefix("status ") {
                    self.status = serde_json::from_str(status).ok();
                } else if let Ok(value) = serde_json::from_str::<Value>(&text) {
                    self.roles[index].report = Some(value);
                }
            }
            Line::Closed(index) => self.roles[index].closed = true,
        }
    }

    fn program_of(&self, generation: u64) -> Option<Program> {
        self.roles.iter().find(|r| r.generation == Some(generation)).and_then(|r| r.program.clone())
    }

    fn note(&self, text: &str) {
        if self.live {
            eprintln!();
        }
        eprintln!("{text}");
    }

    fn show_status(&self) {
        if let (true, Some(s)) = (self.live, &self.status) {
            eprint!(
                "\rtick {:>7}  misses {} (platform {}, runtime {})  end-to-end p99 {:>7.1} µs  position error {:.4} m   ",
                s.tick,
                s.misses,
                s.platform_misses,
                s.runtime_misses,
                s.end_to_end_p99_ns as f64 / 1000.0,
                s.position_error
            );
        }
    }
}

/// A child that ended without its report, or with a failure.
#[derive(Debug, Clone)]
struct Death {
    role: &'static str,
    generation: Option<u64>,
    tick: u64,
    status: String,
    /// The plant handles a controller's death itself (ARCHITECTURE 6).
    handled: bool,
}

pub fn run(args: FlyArgs) -> anyhow::Result<()> {
    let mode = parse_mode(&args.mode)?;
    let law = parse_law(&args.controller)?;
    let scenario = ScenarioId::parse(&args.scenario)
        .ok_or_else(|| anyhow!("--scenario {:?} is not a scenario: expected {}", args.scenario, ScenarioId::ALLOWED))?;
    let base = load_config(args.config.as_ref())?;
    let config = scenario_config(&base, scenario, args.wind, Some(args.duration), args.seed.unwrap_or(base.seed))?;
    // Parsed before the supervisor pins itself: the cores offered are the process's own.
    let mut graph = GraphPlacement::default();
    if let Some(spec) = &args.placement {
        graph.with_placement(spec)?;
    }
    if let Some(spec) = &args.priority {
        graph.with_priority(spec)?;
    }
    let ticks = runtime::Scenario::resolve(&config).ticks(config.plant.dt);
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
    let standby = args.standby.as_deref().map(parse_law).transpose()?;
    let run_id = new_run_id();
    let run_dir = args.run_dir.join(&run_id);
    std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml()).with_context(|| format!("cannot write {}", config_path.display()))?;
    let resolved = runtime::Scenario::resolve(&config);
    println!(
        "run {run_id}: {} with {}, W20 = {} m/s, seed {}, {} s, {} mode",
        scenario.name(),
        law.label(),
        resolved.wind_speed,
        config.seed,
        args.duration,
        mode.name()
    );
    let _ = std::io::stdout().flush();
    catch_signals();
    Namespace::cleanup(&run_id);
    let supervisor = placement::apply(graph.get(RoleName::Supervisor));
    let plan = Plan { law, swaps, standby, restart: args.restart };
    let outcome = fly(&run_id, &config_path, &run_dir, mode, &graph, &plan);
    Namespace::cleanup(&run_id);
    let leftovers = Namespace::leftovers(&run_id);
    let mut report = outcome?;
    report["run_id"] = json!(run_id);
    report["scenario"] = json!(scenario.name());
    report["wind"] = json!(resolved.wind_speed);
    report["seed"] = json!(config.seed);
    report["duration"] = json!(args.duration);
    report["namespace_leftovers"] = json!(leftovers);
    report["placement"]["supervisor"] = serde_json::to_value(&supervisor)?;
    report["environment"] = serde_json::to_value(Environment::capture())?;
    crate::fly_report::add_event_windows(&mut report, &run_dir.join("trajectory.csv"), config.plant.dt);
    let text = crate::fly_report::render(&report);
    std::fs::write(run_dir.join("report.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    std::fs::write(run_dir.join("report.txt"), &text)?;
    print!("{text}");
    println!("run directory: {}", run_dir.display());
    if report["unhandled_deaths"].as_u64().unwrap_or(0) > 0 {
        bail!("the flight lost a process: see {}", run_dir.join("report.txt").display());
    }
    Ok(())
}

/// A scheduled swap: from `tick` on, a new generation carrying `law`.
#[derive(Debug, Clone, Copy)]
struct ScheduledSwap {
    tick: u64,
    law: LawKind,
}

/// What the supervisor is asked to fly.
struct Plan {
    law: LawKind,
    swaps: Vec<ScheduledSwap>,
    standby: Option<LawKind>,
    restart: bool,
}

/// `TIME:LAW` with TIME in seconds (`20s`, `1.5s`) or ticks (`20000`), late enough for the
/// shadow's `required` commands and inside the flight.
fn parse_swap(text: &str, dt: f64, ticks: u64, required: u64) -> anyhow::Result<ScheduledSwap> {
    let allowed = "TIME:LAW, TIME in seconds (20s) or ticks (20000) inside the flight, LAW one of dsmndobc, pd, smc";
    let (time, law) = text.split_once(':').ok_or_else(|| anyhow!("--swap-at {text:?}: expected {allowed}"))?;
    let tick = match time.strip_suffix('s') {
        Some(seconds) => seconds.parse::<f64>().ok().filter(|s| s.is_finite() && *s > 0.0).map(|s| (s / dt).round() as u64),
        None => time.parse::<u64>().ok(),
    };
    let law = LawKind::parse(law);
    match (tick, law) {
        (Some(tick), Some(_)) if tick > 0 && tick < required => bail!(
            "--swap-at {text:?}: the new controller needs [swap] shadow_commands = {required} on-time commands before it can take over; the earliest switch is tick {required}"
        ),
        (Some(tick), Some(law)) if tick > 0 && tick < ticks => Ok(ScheduledSwap { tick, law }),
        _ => bail!("--swap-at {text:?}: expected {allowed}"),
    }
}

/// Bring up a controller as the new standby and tell the plant; a replacement that does not
/// start is an event, not the end of the flight.
fn bring_up_standby(flight: &mut Flight, program: &Program, control: &Sender<Control>, events: &mut Vec<Value>, tick: u64) -> anyhow::Result<()> {
    let generation = flight.next_generation;
    flight.next_generation += 1;
    let config = flight.config.clone();
    match flight.start_controller(generation, program, "standby", &config) {
        Ok(_) => {
            control.send(Header::default(), Control { kind: Control::SET_STANDBY, generation, ..Control::default() })?;
            flight.note(&format!("tick {tick}: restarting {} as the standby, generation {generation}", program.describe()));
        }
        Err(error) => {
            events.push(json!({"tick": tick, "kind": "restart failed", "generation": generation, "event": format!("{error:#}")}));
            flight.note(&format!("tick {tick}: the replacement standby did not start: {error:#}"));
        }
    }
    Ok(())
}

/// Carry out a `kestrel swap` request: check it, start the new controller as a shadow, and ask
/// the plant to switch as soon as the shadow can be ready. What cannot start is answered at
/// once and changes nothing.
fn start_requested_swap(
    flight: &mut Flight,
    request: &SwapRequest,
    control: &Sender<Control>,
    replies: &Sender<SwapReply>,
    pending: &mut BTreeMap<u64, u64>,
) -> anyhow::Result<()> {
    let generation = flight.next_generation;
    flight.next_generation += 1;
    let reply = |kind: u64, message: &str| SwapReply::new(request.request_id, kind, generation, 0, 0.0, message);
    let program = match (request.law(), request.exec()) {
        (Some(law), exec) if exec.is_empty() => Program::Law(law),
        (None, exec) if !exec.is_empty() => Program::Exec(exec),
        _ => {
            replies.send(Header::default(), reply(SwapReply::FAILED_TO_START, "the request names neither a law nor an executable"))?;
            return Ok(());
        }
    };
    let config = match request.config() {
        path if path.is_empty() => flight.config.clone(),
        path => {
            // The new controller's gains from the file; everything else stays the flight's.
            let merged = Config::from_file(&flight.config).and_then(|mut flight_config| {
                flight_config.controller = Config::from_file(Path::new(&path))?.controller;
                Ok(flight_config)
            });
            match merged {
                Ok(merged) => {
                    let written = flight.run_dir.join(format!("config-generation-{generation}.toml"));
                    std::fs::write(&written, merged.to_toml()).with_context(|| format!("cannot write {}", written.display()))?;
                    written
                }
                Err(error) => {
                    replies.send(Header::default(), reply(SwapReply::FAILED_TO_START, &error.to_string()))?;
                    return Ok(());
                }
            }
        }
    };
    flight.note(&format!("swap requested: {} as generation {generation}", program.describe()));
    match flight.start_controller(generation, &program, "shadow", &config) {
        Ok(_) => {
            let request_tick = Control::AS_SOON_AS_READY;
            control.send(Header::default(), Control { kind: Control::SWAP_AT, generation, tick: request_tick, ..Control::default() })?;
            pending.insert(generation, request.request_id);
        }
        Err(error) => {
            let message = format!("{error:#}; the active controller (generation {}) stays", flight.active);
            flight.note(&format!("swap to generation {generation} abandoned: {message}"));
            replies.send(Header::default(), reply(SwapReply::FAILED_TO_START, &message))?;
        }
    }
    Ok(())
}

fn fly(run_id: &str, config: &Path, run_dir: &Path, mode: Mode, graph: &GraphPlacement, plan: &Plan) -> anyhow::Result<Value> {
    let (sender, lines) = crossbeam_channel::unbounded();
    let mut flight = Flight {
        run_id: run_id.to_string(),
        roles: Vec::new(),
        lines,
        sender,
        status: None,
        live: std::io::stderr().is_terminal(),
        config: config.to_path_buf(),
        run_dir: run_dir.to_path_buf(),
        mode,
        controller_placement: graph.get(RoleName::Controller).clone(),
        active: roles::FIRST_GENERATION,
        standby: None,
        next_generation: roles::FIRST_GENERATION + 1,
    };
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node("supervisor")?;
    let control = Sender::<Control>::new(&node, run_id, "control", false)?;
    // `kestrel swap` from another terminal: requests are buffered from now on.
    let requests = Receiver::<SwapRequest>::polling(&node, run_id, "swap_request")?;
    let replies = Sender::<SwapReply>::new(&node, run_id, "swap_reply", false)?;
    // The supervisor reads `sensors` only to know the current tick when a child dies.
    let ticks = Receiver::<Sensors>::polling(&node, run_id, "sensors")?;
    let acks = Receiver::<Control>::polling(&node, run_id, "control_ack")?;
    flight.start_role(RoleName::Monitor, plan.law, &[], graph.get(RoleName::Monitor))?;
    let observer = flight.start_role(RoleName::Observer, plan.law, &[], graph.get(RoleName::Observer))?;
    flight.start_controller(roles::FIRST_GENERATION, &Program::Law(plan.law), "active", config)?;
    let mut plant_args: Vec<String> = Vec::new();
    if let Some(standby) = plan.standby {
        let generation = flight.next_generation;
        flight.next_generation += 1;
        flight.start_controller(generation, &Program::Law(standby), "standby", config)?;
        flight.standby = Some(generation);
        plant_args.extend(["--standby-generation".into(), generation.to_string()]);
    }
    for swap in &plan.swaps {
        let generation = flight.next_generation;
        flight.next_generation += 1;
        flight.start_controller(generation, &Program::Law(swap.law), "shadow", config)?;
        plant_args.extend(["--switch".into(), format!("{generation}:{}", swap.tick)]);
    }
    let mut events: Vec<Value> = Vec::new();
    // The `kestrel swap` requests being carried out: generation -> request id.
    let mut pending: BTreeMap<u64, u64> = BTreeMap::new();
    let plant = flight.start_role(RoleName::Plant, plan.law, &plant_args, graph.get(RoleName::Plant))?;
    let mut tick = 0;
    let mut deaths: Vec<Death> = Vec::new();
    let mut stop_sent = false;
    let mut plant_ended: Option<Instant> = None;
    let mut interrupted = false;
    let mut last_live = Instant::now();
    while flight.roles.iter().any(|r| !r.closed || r.exit.is_none()) {
        match flight.lines.recv_timeout(Duration::from_micros(200)) {
            Ok(line) => flight.take(line),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                for role in flight.roles.iter_mut() {
                    role.closed = true;
                }
            }
        }
        while let Some((header, _)) = ticks.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                tick = header.tick;
            }
        }
        while let Some((_, ack)) = acks.try_receive()? {
            let generation = ack.generation;
            let previous = flight.active;
            let name = outcome_name(ack.kind);
            let kind = match ack.kind {
                Control::SCHEDULED => "scheduled",
                Control::SWAPPED => "swap",
                Control::ROLLED_BACK_NOT_READY | Control::ROLLED_BACK_DISAGREED | Control::ROLLED_BACK_NON_FINITE => "rollback",
                Control::FAILED_OVER => "failover",
                Control::SAFE_COMMAND => "safe command",
                Control::STANDBY_SET => "standby",
                Control::REFUSED => "refused",
                _ => "other",
            };
            let mut event = json!({"tick": ack.tick, "kind": kind, "event": name, "generation": generation});
            match ack.kind {
                Control::SWAPPED | Control::ROLLED_BACK_NOT_READY | Control::ROLLED_BACK_DISAGREED | Control::ROLLED_BACK_NON_FINITE => {
                    event["previous_generation"] = json!(previous);
                    event["max_command_difference"] = json!(ack.value);
                    event["consecutive_shadow_commands"] = json!(ack.count);
                    // The switch is done or abandoned: the generation that lost stops cleanly.
                    let retired = if ack.kind == Control::SWAPPED { previous } else { generation };
                    if ack.kind == Control::SWAPPED {
                        flight.active = generation;
                    }
                    control.send(Header::default(), Control { kind: Control::STOP_CONTROLLER, generation: retired, ..Control::default() })?;
                }
                Control::FAILED_OVER => {
                    event["previous_generation"] = json!(previous);
                    event["consecutive_misses"] = json!(ack.count);
                    flight.active = generation;
                    flight.standby = None;
                    // The old active controller, if it still runs, is retired.
                    control.send(Header::default(), Control { kind: Control::STOP_CONTROLLER, generation: previous, ..Control::default() })?;
                }
                Control::SAFE_COMMAND => event["consecutive_misses"] = json!(ack.count),
                Control::STANDBY_SET => flight.standby = (generation != 0).then_some(generation),
                Control::REFUSED => {
                    control.send(Header::default(), Control { kind: Control::STOP_CONTROLLER, generation, ..Control::default() })?;
                }
                _ => {}
            }
            if ack.kind != Control::SCHEDULED {
                let of = if generation > 0 { format!(" (generation {generation})") } else { String::new() };
                flight.note(&format!("tick {}: {name}{of}", ack.tick));
            }
            if let Some(&request_id) = pending.get(&generation) {
                replies.send(Header::default(), SwapReply::new(request_id, ack.kind, generation, ack.tick, ack.value, name))?;
                if ack.kind != Control::SCHEDULED {
                    pending.remove(&generation);
                }
            }
            if ack.kind == Control::FAILED_OVER && plan.restart {
                // The dead one's program comes back as the new standby.
                if let Some(program) = flight.program_of(previous) {
                    bring_up_standby(&mut flight, &program, &control, &mut events, ack.tick)?;
                }
            }
            if ack.kind != Control::SCHEDULED {
                events.push(event);
            }
        }
        while let Some((_, request)) = requests.try_receive()? {
            if stop_sent {
                replies.send(Header::default(), SwapReply::new(request.request_id, SwapReply::FAILED_TO_START, 0, tick, 0.0, "the flight is ending"))?;
                continue;
            }
            start_requested_swap(&mut flight, &request, &control, &replies, &mut pending)?;
        }
        if INTERRUPTED.load(Ordering::SeqCst) && !interrupted {
            interrupted = true;
        }
        // A child's death is seen at its exit, within this loop's 200 µs.
        let mut lost_controllers = Vec::new();
        for role in flight.roles.iter_mut() {
            if role.exit.is_none() {
                role.exit = role.child.try_wait()?;
            }
            if let (Some(status), false) = (role.exit, role.judged) {
                // A failure is a death at once; a clean exit is judged once its last line is in.
                if !status.success() || role.closed {
                    role.judged = true;
                    if !status.success() || role.report.is_none() {
                        // The plant handles a controller's death (ARCHITECTURE 6), told of it
                        // below: failover to the standby, or hold and then the safe command.
                        let handled = role.generation.is_some();
                        deaths.push(Death { role: role.name, generation: role.generation, tick, status: status.to_string(), handled });
                        if let Some(generation) = role.generation {
                            lost_controllers.push(generation);
                        }
                    }
                }
            }
        }
        for generation in lost_controllers {
            // The plant fails over at once on a death it is told of (ARCHITECTURE 6); it
            // ignores the notice for a generation that is not active.
            control.send(Header::default(), Control { kind: Control::CONTROLLER_DIED, generation, ..Control::default() })?;
            let program = flight.program_of(generation);
            if flight.standby == Some(generation) {
                // A dead standby cannot take over: the plant must not wait for it.
                flight.standby = None;
                control.send(Header::default(), Control { kind: Control::SET_STANDBY, generation: 0, ..Control::default() })?;
                if let (true, Some(program)) = (plan.restart && !stop_sent, program) {
                    bring_up_standby(&mut flight, &program, &control, &mut events, tick)?;
                }
            } else if generation == flight.active && flight.standby.is_none() && plan.restart && !stop_sent {
                // No standby: the replacement becomes the standby, and the plant, on the safe
                // command by then, fails over to it as soon as it answers.
                if let Some(program) = program {
                    bring_up_standby(&mut flight, &program, &control, &mut events, tick)?;
                }
            }
        }
        let unhandled = deaths.iter().filter(|d| !d.handled).count();
        let plant_alive = flight.roles[plant].exit.is_none();
        if (interrupted || unhandled > 0) && !stop_sent && plant_alive {
            // Stop the clock first; the plant's STOP then ends every other role.
            control.send(Header::default(), Control { kind: Control::STOP, ..Control::default() })?;
            stop_sent = true;
        }
        if !plant_alive && flight.roles[plant].judged && flight.roles[plant].report.is_none() {
            // The plant is gone without its STOP: nobody else will ever be told to end.
            for role in flight.roles.iter_mut().filter(|r| r.exit.is_none()) {
                let _ = role.child.kill();
                role.exit = role.child.wait().ok();
            }
        }
        if !plant_alive {
            stop_sent = true;
            // Every role ends on the plant's STOP as it passes down the chain; a role the chain
            // no longer reaches is killed: a controller at once if the observer, which passes
            // the STOP on to it, failed (a clean exit passed it on); any role once the rest have
            // had their time.
            let ended = *plant_ended.get_or_insert_with(Instant::now);
            let observer_failed = flight.roles[observer].exit.is_some_and(|status| !status.success());
            let unreachable = |role: &Role| ended.elapsed() >= END_GRACE || (observer_failed && role.generation.is_some());
            for role in flight.roles.iter_mut().filter(|r| r.exit.is_none()) {
                if unreachable(role) {
                    say_killed_after_the_plant(role, ended.elapsed());
                    let _ = role.child.kill();
                    role.exit = role.child.wait().ok();
                    role.judged = true;
                    role.killed_after_the_plant = true;
                }
            }
        }
        if last_live.elapsed() >= Duration::from_millis(250) {
            flight.show_status();
            last_live = Instant::now();
        }
    }
    if flight.live {
        eprintln!();
    }
    // Requests still open when the flight ended are answered, so that no requester waits on.
    for (generation, &request_id) in &pending {
        let reply = SwapReply::new(request_id, Control::ROLLED_BACK_NOT_READY, *generation, tick, 0.0, "the flight ended before the switch");
        replies.send(Header::default(), reply)?;
    }
    let report_of = |name: &str| flight.roles.iter().find(|r| r.name == name).and_then(|r| r.report.clone()).unwrap_or(Value::Null);
    let controllers: Vec<Value> = flight
        .roles
        .iter()
        .filter_map(|r| {
            let generation = r.generation?;
            Some(json!({
                "generation": generation,
                "started_as": r.duty,
                "program": r.program.as_ref().map(Program::describe),
                "pid": r.child.id(),
                "exit": r.exit.map(|s| s.to_string()),
                "killed_after_the_plant_ended": r.killed_after_the_plant,
                "report": r.report,
            }))
        })
        .collect();
    let first_controller = flight.roles.iter().find(|r| r.generation == Some(roles::FIRST_GENERATION)).and_then(|r| r.report.clone());
    Ok(json!({
        "mode": mode.name(),
        "controller": plan.law.name(),
        "supervisor_pid": std::process::id(),
        "interrupted": interrupted,
        "deaths": deaths.iter().map(|d| json!({"role": d.role, "generation": d.generation, "tick": d.tick, "status": d.status, "handled": d.handled})).collect::<Vec<_>>(),
        "plant": report_of("plant"),
        "observer": report_of("observer"),
        "controller_process": first_controller.unwrap_or(Value::Null),
        "controllers": controllers,
        "active_generation": flight.active,
        "events": events,
        "unhandled_deaths": deaths.iter().filter(|d| !d.handled).count(),
        "monitor": report_of("monitor"),
        "placement": flight.roles.iter().filter(|r| r.generation.is_none_or(|g| g == roles::FIRST_GENERATION)).map(|r| (r.name.to_string(), r.granted.clone())).collect::<serde_json::Map<_, _>>(),
    }))
}
