//! `kestrel fly` and the hidden `kestrel role`: the process graph of ARCHITECTURE 1-4 and 7
//! over iceoryx2. The supervisor owns the namespace, starts the roles in dependency order with
//! readiness confirmation (monitor, observer, controller, then the plant, which starts the
//! clock), shows the live status, notices a child's death, stops the clock on Ctrl-C or
//! SIGTERM through the `control` channel, reaps every child, cleans the namespace and writes
//! the run directory.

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
use runtime::messages::{Control, Header, Sensors};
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
    /// (`20000`). The new controller shadows from the start and takes over at that tick after
    /// `[swap] shadow_commands` consecutive on-time commands, or the swap is rolled back.
    #[arg(long)]
    pub swap_at: Option<String>,
    /// A standby controller (dsmndobc, pd or smc): a permanent shadow that takes over by itself
    /// when the active controller misses `[failover] misses` consecutive deadlines or dies.
    #[arg(long)]
    pub standby: Option<String>,
}

#[derive(Args, Debug, Clone)]
pub struct RoleArgs {
    /// plant, observer, controller or monitor.
    pub role: String,
    #[arg(long)]
    pub run_id: String,
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long)]
    pub law: String,
    #[arg(long)]
    pub mode: String,
    #[arg(long, default_value_t = 1)]
    pub generation: u64,
    /// A shadow controller: the generation it follows until `--follow-until`.
    #[arg(long)]
    pub follow_generation: Option<u64>,
    #[arg(long)]
    pub follow_until: Option<u64>,
    /// The plant: switch to `--switch-generation` at `--switch-tick`.
    #[arg(long)]
    pub switch_generation: Option<u64>,
    #[arg(long)]
    pub switch_tick: Option<u64>,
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
            "tick": d.tick, "generation": d.generation, "outcome": outcome_name(d.outcome),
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
        _ => "unknown",
    }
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
            let scheduled = match (args.switch_generation, args.switch_tick) {
                (Some(generation), Some(tick)) => Some(roles::ScheduledSwitch { generation, tick }),
                _ => None,
            };
            plant_json(&roles::run_plant(&config, law, scheduled, args.standby_generation, &args.run_id, mode, ready)?)
        }
        "observer" => counts_json(&roles::run_observer(&config, &args.run_id, mode, ready)?),
        "controller" => {
            let follow = match (args.follow_generation, args.follow_until) {
                (Some(generation), Some(until_tick)) => Some(roles::Follow { generation, until_tick }),
                _ => None,
            };
            counts_json(&roles::run_controller(&config, law, args.generation, follow, &args.run_id, mode, ready)?)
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

/// A started role.
struct Role {
    name: &'static str,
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

/// The graph of one flight, as the supervisor sees it.
struct Flight {
    run_id: String,
    roles: Vec<Role>,
    lines: LineReceiver<Line>,
    sender: crossbeam_channel::Sender<Line>,
    status: Option<Status>,
    live: bool,
}

impl Flight {
    #[allow(clippy::too_many_arguments)]
    fn start(
        &mut self,
        name: &'static str,
        role: &str,
        extra: &[String],
        config: &Path,
        law: LawKind,
        mode: Mode,
        run_dir: &Path,
        placement: &RolePlacement,
    ) -> anyhow::Result<()> {
        let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
        let mut child = Command::new(exe)
            .args(["role", role, "--run-id", &self.run_id, "--law", law.name(), "--mode", mode.name()])
            .args(extra)
            .arg("--config")
            .arg(config)
            .arg("--run-dir")
            .arg(run_dir)
            .args(["--placement", &placement.to_arg()])
            .stdout(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start the {name} process"))?;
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
        self.roles.push(Role { name, child, report: None, exit: None, closed: false, judged: false, granted: Value::Null });
        // Readiness confirmation: the role's ports exist before anything depends on them.
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            match self.lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(Line::Text(i, text)) if i == index && text.starts_with("ready") => {
                    self.roles[i].granted = serde_json::from_str(text["ready".len()..].trim()).unwrap_or(Value::Null);
                    return Ok(());
                }
                Ok(Line::Text(i, text)) if i == index => bail!("the {name} process said {text:?} before it was ready"),
                // A role started earlier goes on talking (the monitor's status lines).
                Ok(Line::Text(i, text)) => self.take_line(i, &text),
                Ok(Line::Closed(i)) => {
                    let status = self.roles[i].child.wait()?;
                    self.roles[i].exit = Some(status);
                    bail!("the {} process ended before it was ready ({status})", self.roles[i].name)
                }
                Err(_) => bail!("the {name} process did not confirm it was ready within 20 s"),
            }
        }
    }

    /// A line from a running role: a status line for the live view, or its final report.
    fn take_line(&mut self, index: usize, text: &str) {
        if let Some(status) = text.strip_prefix("status ") {
            self.status = serde_json::from_str(status).ok();
        } else if let Ok(value) = serde_json::from_str::<Value>(text) {
            self.roles[index].report = Some(value);
        }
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
    tick: u64,
    status: String,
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
    let swap = args.swap_at.as_deref().map(|text| parse_swap(text, config.plant.dt, ticks)).transpose()?;
    let standby = args.standby.as_deref().map(parse_law).transpose()?;
    if swap.is_some() && standby.is_some() {
        bail!("--swap-at and --standby together are not supported yet: give one of them");
    }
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
    catch_signals();
    Namespace::cleanup(&run_id);
    let supervisor = placement::apply(graph.get(RoleName::Supervisor));
    let outcome = fly(&run_id, &config_path, &run_dir, law, mode, &graph, swap, standby);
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

/// Start the graph, supervise it to its end, and collect every role's report.
/// A scheduled swap: from `tick` on, generation 2 carrying `law`.
#[derive(Debug, Clone, Copy)]
struct ScheduledSwap {
    tick: u64,
    law: LawKind,
}

/// `TIME:LAW` with TIME in seconds (`20s`, `1.5s`) or ticks (`20000`).
fn parse_swap(text: &str, dt: f64, ticks: u64) -> anyhow::Result<ScheduledSwap> {
    let allowed = "TIME:LAW, TIME in seconds (20s) or ticks (20000) inside the flight, LAW one of dsmndobc, pd, smc";
    let (time, law) = text.split_once(':').ok_or_else(|| anyhow!("--swap-at {text:?}: expected {allowed}"))?;
    let tick = match time.strip_suffix('s') {
        Some(seconds) => seconds.parse::<f64>().ok().filter(|s| s.is_finite() && *s > 0.0).map(|s| (s / dt).round() as u64),
        None => time.parse::<u64>().ok(),
    };
    let law = LawKind::parse(law);
    match (tick, law) {
        (Some(tick), Some(law)) if tick > 0 && tick < ticks => Ok(ScheduledSwap { tick, law }),
        _ => bail!("--swap-at {text:?}: expected {allowed}"),
    }
}

fn fly(
    run_id: &str,
    config: &Path,
    run_dir: &Path,
    law: LawKind,
    mode: Mode,
    graph: &GraphPlacement,
    swap: Option<ScheduledSwap>,
    standby: Option<LawKind>,
) -> anyhow::Result<Value> {
    let (sender, lines) = crossbeam_channel::unbounded();
    let mut flight = Flight {
        run_id: run_id.to_string(),
        roles: Vec::new(),
        lines,
        sender,
        status: None,
        live: std::io::stderr().is_terminal(),
    };
    let namespace = Namespace::new(run_id)?;
    let node = namespace.node("supervisor")?;
    let control = Sender::<Control>::new(&node, run_id, "control", false)?;
    // The supervisor reads `sensors` only to know the current tick when a child dies.
    let ticks = Receiver::<Sensors>::polling(&node, run_id, "sensors")?;
    for role in [RoleName::Monitor, RoleName::Observer, RoleName::Controller] {
        flight.start(role.name(), role.name(), &[], config, law, mode, run_dir, graph.get(role))?;
    }
    if let Some(swap) = &swap {
        let extra = ["--generation", "2", "--follow-generation", "1", "--follow-until"].map(String::from);
        let mut extra = extra.to_vec();
        extra.push(swap.tick.to_string());
        flight.start("shadow", "controller", &extra, config, swap.law, mode, run_dir, graph.get(RoleName::Controller))?;
    }
    if let Some(standby) = standby {
        let extra = ["--generation", "2", "--follow-generation", "1", "--follow-until", &u64::MAX.to_string()].map(String::from);
        flight.start("standby", "controller", &extra, config, standby, mode, run_dir, graph.get(RoleName::Controller))?;
    }
    let acks = Receiver::<Control>::polling(&node, run_id, "control_ack")?;
    let mut switch: Vec<String> = match &swap {
        Some(swap) => ["--switch-generation".into(), "2".into(), "--switch-tick".into(), swap.tick.to_string()].to_vec(),
        None => Vec::new(),
    };
    if standby.is_some() {
        switch.extend(["--standby-generation".into(), "2".into()]);
    }
    let mut events: Vec<Value> = Vec::new();
    flight.start("plant", "plant", &switch, config, law, mode, run_dir, graph.get(RoleName::Plant))?;
    let plant = flight.roles.iter().position(|r| r.name == "plant").expect("the plant was started");
    let mut tick = 0;
    let mut deaths: Vec<Death> = Vec::new();
    let mut handled_deaths = 0;
    let mut stop_sent = false;
    let mut interrupted = false;
    let mut open_pipes = flight.roles.len();
    let mut last_live = Instant::now();
    while open_pipes > 0 || flight.roles.iter().any(|r| r.exit.is_none()) {
        match flight.lines.recv_timeout(Duration::from_micros(200)) {
            Ok(Line::Text(i, text)) => flight.take_line(i, &text),
            Ok(Line::Closed(i)) => {
                open_pipes -= 1;
                flight.roles[i].closed = true;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => open_pipes = 0,
        }
        while let Some((_, ack)) = acks.try_receive()? {
            events.push(json!({"tick": ack.tick, "generation": ack.generation, "event": outcome_name(ack.kind)}));
            if ack.kind == Control::FAILED_OVER || ack.kind == Control::SAFE_COMMAND {
                if ack.kind == Control::FAILED_OVER {
                    // The old active controller, if it still runs, is retired.
                    control.send(Header::default(), Control { kind: Control::STOP_CONTROLLER, generation: 1, ..Control::default() })?;
                }
                if flight.live {
                    eprintln!("\ntick {}: {}", ack.tick, outcome_name(ack.kind));
                }
                continue;
            }
            // The switch is done or abandoned: the generation that lost stops cleanly.
            let retired = if ack.kind == Control::SWAPPED { 1 } else { ack.generation };
            control.send(Header::default(), Control { kind: Control::STOP_CONTROLLER, generation: retired, ..Control::default() })?;
            if !flight.live {
                continue;
            }
            eprintln!("\ntick {}: {} (generation {})", ack.tick, outcome_name(ack.kind), ack.generation);
        }
        while let Some((header, _)) = ticks.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                tick = header.tick;
            }
        }
        if INTERRUPTED.load(Ordering::SeqCst) && !interrupted {
            interrupted = true;
        }
        // A child's death is seen at its exit, within this loop's 200 µs.
        for role in flight.roles.iter_mut() {
            if role.exit.is_none() {
                role.exit = role.child.try_wait()?;
            }
            if let (Some(status), false) = (role.exit, role.judged) {
                // A failure is a death at once; a clean exit is judged once its last line is in.
                if !status.success() || role.closed {
                    role.judged = true;
                    if !status.success() || role.report.is_none() {
                        deaths.push(Death { role: role.name, tick, status: status.to_string() });
                    }
                    if role.name == "controller" {
                        // The plant handles its controller's death itself (ARCHITECTURE 6):
                        // failover to the standby, or hold and then the safe command.
                        handled_deaths += usize::from(!status.success() || role.report.is_none());
                    }
                }
            }
        }
        let plant_alive = flight.roles[plant].exit.is_none();
        if (interrupted || deaths.len() > handled_deaths) && !stop_sent && plant_alive {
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
        if last_live.elapsed() >= Duration::from_millis(250) {
            flight.show_status();
            last_live = Instant::now();
        }
    }
    if flight.live {
        eprintln!();
    }
    let report_of = |name: &str| flight.roles.iter().find(|r| r.name == name).and_then(|r| r.report.clone()).unwrap_or(Value::Null);
    Ok(json!({
        "mode": mode.name(),
        "controller": law.name(),
        "supervisor_pid": std::process::id(),
        "interrupted": interrupted,
        "deaths": deaths.iter().map(|d| json!({"role": d.role, "tick": d.tick, "status": d.status})).collect::<Vec<_>>(),
        "plant": report_of("plant"),
        "observer": report_of("observer"),
        "controller_process": report_of("controller"),
        "shadow_process": report_of("shadow"),
        "standby_process": report_of("standby"),
        "events": events,
        "unhandled_deaths": deaths.len() - handled_deaths,
        "monitor": report_of("monitor"),
        "placement": flight.roles.iter().map(|r| (r.name.to_string(), r.granted.clone())).collect::<serde_json::Map<_, _>>(),
    }))
}
