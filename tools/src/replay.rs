//! `kestrel replay RUN`: a flight re-run in this process from its log (`graph::replay`).
//!
//! - `kestrel replay RUN`: the plant, the observer and every controller generation re-run
//!   with the flight's timing; prints `bit-exact: truth digest D equals the flight's` or the
//!   first tick and value that differ (exit 1). A log written by another program version is
//!   replayed with a warning naming both; a partial log replays as far as it goes.
//! - A flight whose plant was a program of one's own (`--plant-exec`) replays on its controller
//!   side: the observer and the controllers on the logged sensors, every estimate and command
//!   checked bit for bit (`--simulate` re-runs Kestrel's simulator in the plant's place).
//! - `kestrel replay RUN --controller LAW [--config F]`: the same wind, noise and timing (the
//!   ticks missed or held stay so) with another law or other gains; writes a run directory
//!   with the usual report and a comparison with the flight.
//! - `kestrel replay RUN --open-loop --controller LAW [--config F]`: the law alone on the logged
//!   sensors and estimates, its commands set against the ones the plant applied (exit 1 when
//!   any tick differs): what a user runs before merging a controller change.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use clap::Args;
use controller::wire::Estimate;
use controller::LawKind;
use graph::flight_log::{ControllerInfo, FinishedTick, FlightInfo, FlightLog, FlightRecord, LogIndex, Source, FLIGHT_METADATA};
use graph::replay::{Applied, Pattern, ReplayOutcome, StreamedTicks, Substitute, TickSource};
use graph::Config;
use runtime::ledger::Stage;

use crate::exit::{bad_input, failure, Exit};
use crate::flight::{FlightReport, Outcome};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run directory `kestrel fly` wrote (`runs/<run-id>`).
    pub run: PathBuf,
    /// Replay with this law in every controller's place (dsmndobc, pd or smc): a
    /// counterfactual, or with --open-loop a regression check.
    #[arg(long, value_parser = parse_law)]
    pub controller: Option<LawKind>,
    /// Take the controller gains from this configuration file's `[controller]` section (the
    /// plant, wind and seed stay the flight's); with --controller, or alone for the flight's laws.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// No plant: the logged sensors and estimates go to the controller alone, and its commands
    /// are set against the applied ones. Needs --controller.
    #[arg(long)]
    pub open_loop: bool,
    /// With --open-loop: a controller program of one's own in the law's place, run as the
    /// one controller of a lockstep flight that plays the recorded sensors and estimates.
    #[arg(long, value_name = "PATH", conflicts_with = "controller")]
    pub exec: Option<PathBuf>,
    /// An argument for the --exec program (repeatable).
    #[arg(long = "exec-arg", value_name = "ARG", allow_hyphen_values = true, requires = "exec")]
    pub exec_args: Vec<String>,
    /// A flight whose plant was a program of one's own (`kestrel fly --plant-exec`) replays on
    /// its controller side; with this, Kestrel's simulator is re-run in the plant's place all
    /// the same (for a plant that wraps it, as examples/external_plant does).
    #[arg(long)]
    pub simulate: bool,
    /// Where a counterfactual's run directory goes (default `RUN/replay-<law>`), or with
    /// --exec the played flight's (default `RUN/open-loop`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_law(text: &str) -> Result<LawKind, String> {
    LawKind::parse(text).ok_or_else(|| "expected dsmndobc, pd or smc".to_string())
}

/// A run directory's flight, read back for replay: its log checked whole, and what is small of
/// it kept; its ticks are streamed from the file ([`Flight::ticks`]), so that a replay holds a
/// few of them at a time whatever the flight's length.
pub struct Flight {
    pub dir: PathBuf,
    pub log: LogIndex,
    pub info: FlightInfo,
    pub config: Config,
    /// `report.json`, if the supervisor wrote it.
    pub report: Option<FlightReport>,
}

impl Flight {
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let log_path = dir.join("flight.mcap");
        if !log_path.exists() {
            anyhow::bail!("{} has no flight.mcap: is it a run directory of `kestrel fly`?", dir.display());
        }
        let log = graph::flight_log::index(&log_path).with_context(|| format!("cannot replay {}", log_path.display()))?;
        let info = FlightInfo::of(&log.facts).map_err(|e| anyhow!("{}: {e}", log_path.display()))?.ok_or_else(|| {
            anyhow!(
                "{} has no {FLIGHT_METADATA:?} metadata record (written before Kestrel's logs carried their configuration): it cannot be replayed",
                log_path.display()
            )
        })?;
        let config = Config::from_toml(&info.config, &format!("the configuration in {}", log_path.display()))?;
        let report_path = dir.join("report.json");
        let report = report_path.exists().then(|| FlightReport::read(&report_path)).transpose()?;
        Ok(Flight { dir: dir.to_path_buf(), log, info, config, report })
    }

    /// The timing of the flight, as far as the log holds it.
    pub fn pattern(&self) -> anyhow::Result<Pattern> {
        Ok(Pattern::of(&self.log.facts, self.report.as_ref().and_then(|r| r.plant.as_ref()).map(|p| p.ticks))?)
    }

    /// The log's ticks up to `pattern`'s end, streamed from the file.
    pub fn ticks(&self, pattern: &Pattern) -> anyhow::Result<StreamedTicks> {
        Ok(StreamedTicks::new(&self.log, pattern.ticks)?)
    }

    /// The log read whole, its samples held as digests restored: what the controllers alone
    /// are driven with (`--open-loop`).
    pub fn whole(&self) -> anyhow::Result<FlightRecord> {
        Ok(graph::replay::read_each_tick(&self.log.path)?)
    }
}

/// A warning when this program is not the one that wrote the log `info` describes.
pub fn version_warning(info: &FlightInfo) -> Option<String> {
    let this = graph::version::program();
    (info.version != graph::version::VERSION || info.commit != graph::version::COMMIT).then(|| {
        format!(
            "warning: the flight was logged by kestrel {} and is replayed by kestrel {this}: a replay is bit-exact only with the program that flew",
            info.program()
        )
    })
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    if args.open_loop && args.controller.is_none() && args.exec.is_none() {
        return Err(failure(
            Exit::BadInput,
            "--open-loop needs --controller LAW or --exec PATH: the controller whose commands are set against the flight's",
        ));
    }
    if args.exec.is_some() && !args.open_loop {
        return Err(failure(Exit::BadInput, "--exec PATH is for --open-loop: kestrel replay RUN --open-loop --exec PATH"));
    }
    let exec = match &args.exec {
        Some(path) => {
            let mut argv =
                vec![crate::fly::resolve_executable("--exec", &path.display().to_string()).map_err(bad_input)?.display().to_string()];
            argv.extend(args.exec_args.iter().cloned());
            Some(argv)
        }
        None => None,
    };
    let reading = std::time::Instant::now();
    let flight = Flight::load(&args.run).map_err(bad_input)?;
    let read_seconds = reading.elapsed().as_secs_f64();
    if let Some(warning) = version_warning(&flight.info) {
        eprintln!("{warning}");
    }
    let pattern = flight.pattern().map_err(bad_input)?;
    if let Some(short) = &pattern.short {
        println!("partial: {short}");
    }
    let gains = match &args.config {
        Some(path) => Config::from_file(path).map_err(|e| bad_input(anyhow::Error::from(e)))?.controller,
        None => flight.config.controller.clone(),
    };
    if let Some(argv) = exec {
        return open_loop_exec(&flight, &pattern, argv, args.out.as_deref());
    }
    let own_plant = flight.info.plant.clone().filter(|_| !args.simulate);
    match (args.controller, args.open_loop) {
        (Some(law), true) => {
            // The controllers alone, on the logged sensors and estimates of every tick.
            let whole = flight.whole().map_err(bad_input)?;
            open_loop(&whole, &pattern, &Substitute { law, gains })
        }
        (Some(_), false) if own_plant.is_some() => Err(failure(
            Exit::BadInput,
            format!(
                "a counterfactual re-runs the plant, and this flight's plant was a program of one's own ({}): --open-loop sets a law against its logged sensors, or --simulate puts Kestrel's simulator in its place",
                own_plant.unwrap_or_default()
            ),
        )),
        (Some(law), false) => counterfactual(&flight, &pattern, &Substitute { law, gains }, args.out.as_deref()),
        (None, _) if args.config.is_some() => {
            Err(failure(Exit::BadInput, "--config takes the gains of a counterfactual: name its law with --controller LAW"))
        }
        (None, _) => match own_plant {
            Some(plant) => on_controller_side(&flight, &pattern, &plant, read_seconds),
            None => faithful(&flight, &pattern, read_seconds),
        },
    }
}

/// What a faithful replay found.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Ticks replayed.
    pub ticks: u64,
    /// The truth digest of the replayed ticks.
    pub truth_digest: String,
    /// The flight's (its plant's report), if it has one.
    pub flight_digest: Option<String>,
    /// The first tick at which the replay differs from the log (truth, estimate or command), and how.
    pub first_difference: Option<(u64, String)>,
    /// Why the replay stops before the flight's end, if it does.
    pub short: Option<String>,
    /// How long the replay took, its ticks streamed from the log (already checked whole), s.
    pub seconds: f64,
}

/// Replay `flight` with its own configuration and laws and the timing `pattern` (its
/// [`Flight::pattern`]), and set everything against its log.
pub fn verdict(flight: &Flight, pattern: &Pattern) -> anyhow::Result<Verdict> {
    let started = std::time::Instant::now();
    // The truth the log holds as messages, against the replay's of the same ticks (the
    // ledger's digests of the others the replay checks itself).
    let mut truth_difference = None;
    let mut ticks = flight.ticks(pattern)?;
    let replay = graph::replay::replay(&flight.config, pattern, &mut ticks, None, |t| {
        if let (Some(logged), None) = (&t.logged.truth, &truth_difference) {
            let replayed = graph::messages::Truth::of(&t.header, &graph::channels::Truth::of(t.sample));
            truth_difference = crate::report::first_difference(std::slice::from_ref(logged), &[replayed]);
        }
    })?;
    if let (Some(logged), Some(replayed), None) = (&replay.logged_end_truth, &replay.end_truth, &truth_difference) {
        truth_difference = crate::report::first_difference(std::slice::from_ref(logged), std::slice::from_ref(replayed));
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(Verdict {
        ticks: replay.ticks,
        truth_digest: replay.truth_digest.hex(),
        flight_digest: flight.report.as_ref().and_then(|r| r.plant.as_ref()).map(|p| p.truth_digest.clone()),
        first_difference: [truth_difference, replay.first_difference].into_iter().flatten().min_by_key(|(tick, _)| *tick),
        short: pattern.short.clone(),
        seconds,
    })
}

/// `kestrel replay RUN`.
fn faithful(flight: &Flight, pattern: &Pattern, read_seconds: f64) -> anyhow::Result<()> {
    let v = verdict(flight, pattern)?;
    // Wall time, measured around the replay, never inside a step.
    println!(
        "replayed {} ticks in {:.1} ms ({:.0} ticks/s), streaming them from the log, after {:.1} ms checking it",
        v.ticks,
        v.seconds * 1e3,
        v.ticks as f64 / v.seconds.max(1e-9),
        read_seconds * 1e3
    );
    let digest = &v.truth_digest;
    let qualified = |verdict: String| qualified(pattern, "the plant, the observer and every built-in law", verdict);
    if v.ticks == 0 {
        return Err(failure(Exit::Failed, "the log holds no tick: there is nothing to replay"));
    }
    match (&v.first_difference, &v.flight_digest) {
        (Some((tick, how)), _) => Err(failure(Exit::Failed, format!("DIFFERS from the flight at tick {tick}: {how}"))),
        (None, _) if v.short.is_some() => qualified(format!(
            "bit-exact: the {} ticks the log holds replay to the logged truth (truth digest {digest} over them)",
            v.ticks
        )),
        (None, Some(flown)) if flown == digest => {
            qualified(format!("bit-exact: truth digest {digest} equals the flight's ({} ticks)", v.ticks))
        }
        (None, flown) => Err(failure(
            Exit::Failed,
            format!(
                "every logged sample replays, but the truth digest {digest} differs from the flight's {}",
                flown.as_deref().unwrap_or("(none: the plant gave no report)")
            ),
        )),
    }
}

/// Print `verdict`, and when a generation ran a program of one's own (whose commands a replay
/// takes as logged, not re-run) say so and exit [`Exit::NotRerun`]; `rerun` is what was re-run.
fn qualified(pattern: &Pattern, rerun: &str, verdict: String) -> anyhow::Result<()> {
    let taken: Vec<String> =
        pattern.generations.iter().filter(|g| g.law.is_none()).map(|g| format!("generation {} ({})", g.generation, g.program)).collect();
    if taken.is_empty() {
        println!("{verdict}");
        return Ok(());
    }
    println!("{verdict}, with the commands of {} taken from the log", taken.join(", "));
    Err(failure(
        Exit::NotRerun,
        format!(
            "not re-run: {} ran a program of one's own; the replay re-ran {rerun}, and took that program's commands as logged (kestrel replay RUN --open-loop --exec PATH sets a program against them)",
            taken.join(", ")
        ),
    ))
}

/// `kestrel replay RUN` of a flight whose plant was a program of one's own (`plant`), which no
/// replay can re-run: the observer and the controllers on the logged sensors
/// ([`graph::replay::controller_side`]), every estimate and command set against the log's.
fn on_controller_side(flight: &Flight, pattern: &Pattern, plant: &str, read_seconds: f64) -> anyhow::Result<()> {
    println!(
        "controller side: the plant was a program of one's own ({plant}), which a replay cannot re-run; the observer and the controllers re-run on its logged sensors (--simulate re-runs Kestrel's simulator in its place)"
    );
    let started = std::time::Instant::now();
    let side = graph::replay::controller_side(&flight.config, pattern, &mut flight.ticks(pattern)?)?;
    let seconds = started.elapsed().as_secs_f64();
    // Wall time, measured around the replay, never inside a step.
    println!(
        "replayed {} ticks in {:.1} ms ({:.0} ticks/s), streaming them from the log, after {:.1} ms checking it",
        side.ticks,
        seconds * 1e3,
        side.ticks as f64 / seconds.max(1e-9),
        read_seconds * 1e3
    );
    if side.ticks == 0 {
        return Err(failure(Exit::Failed, "the log holds no tick: there is nothing to replay"));
    }
    if let Some((tick, how)) = side.first_difference {
        return Err(failure(Exit::Failed, format!("DIFFERS from the flight at tick {tick}: {how}")));
    }
    let over = match &pattern.short {
        Some(_) => format!("the {} ticks the log holds", side.ticks),
        None => format!("all {} ticks", side.ticks),
    };
    qualified(
        pattern,
        "the observer and every built-in law",
        format!(
            "bit-exact on the controller side: {} estimates and {} commands recomputed from the logged sensors of {over} equal the flight's (the plant's truth is the log's, not re-run)",
            side.estimates, side.commands
        ),
    )
}

/// `kestrel replay RUN --open-loop --controller LAW`.
fn open_loop(log: &FlightRecord, pattern: &Pattern, substitute: &Substitute) -> anyhow::Result<()> {
    let result = graph::replay::open_loop(log, pattern, substitute)?;
    open_loop_verdict(substitute.law.name(), pattern.ticks, &result)
}

/// Print what an open-loop comparison found; an error (exit 1) when any tick differs.
fn open_loop_verdict(name: &str, ticks: u64, result: &graph::replay::OpenLoop) -> anyhow::Result<()> {
    println!(
        "open loop: {name} on the logged sensors and estimates of {ticks} ticks; {} ticks compared (the plant applied a command on time), {} differing",
        result.compared, result.differing
    );
    match &result.first {
        None => {
            println!("0 differing ticks: {name} gives the commands the flight applied, bit for bit");
            Ok(())
        }
        Some((tick, how)) => Err(failure(
            Exit::Failed,
            format!(
                "{} differing ticks; largest thrust difference {:.6} N; first differing tick {tick}: {how}",
                result.differing, result.largest_difference
            ),
        )),
    }
}

/// `kestrel replay RUN --open-loop --exec PATH`: the program as the one controller of a lockstep
/// flight whose plant and observer play the recording; its commands against the applied ones.
fn open_loop_exec(flight: &Flight, pattern: &Pattern, argv: Vec<String>, out: Option<&Path>) -> anyhow::Result<()> {
    let mut ticks = flight.ticks(pattern)?;
    let mut holes = None;
    for k in 0..pattern.ticks {
        if !ticks.logged(k)?.observer_stepped() {
            holes = Some(k);
            break;
        }
    }
    if let Some(k) = holes {
        return Err(bad_input(anyhow!(
            "the log has no estimate[{k}]: a program cannot be driven through a tick the recorded observer never answered"
        )));
    }
    let root = out.map(Path::to_path_buf).unwrap_or_else(|| flight.dir.join("open-loop"));
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let law = pattern.generations.first().map_or(LawKind::Dsmndobc, |g| g.setup.law);
    let mut placement = runtime::placement::GraphPlacement::default();
    // Lockstep has no clock to meet: the normal scheduler.
    placement.with_priority("none")?;
    let name = argv.join(" ");
    let plan = crate::flight::FlightPlan {
        handle_signals: true,
        play: Some(graph::roles::Play { log: flight.dir.join("flight.mcap"), ticks: pattern.ticks }),
        ..crate::flight::FlightPlan::plain(
            flight.config.clone(),
            runtime::pipeline::Mode::Lockstep,
            law,
            crate::flight::Program::Exec(argv),
            placement,
            root,
        )?
    };
    let played = crate::flight::Flight::prepare(plan)?;
    let dir = played.run_dir().to_path_buf();
    let report = played.fly()?;
    println!("played flight: {} ({:?})", dir.display(), report.outcome);
    let log = graph::flight_log::read(&dir.join("flight.mcap"))?;
    let commands: std::collections::HashMap<u64, [f64; 4]> = log
        .command
        .iter()
        .filter(|c| c.header.generation == runtime::pipeline::FIRST_GENERATION)
        .map(|c| (c.header.tick, c.thrusts.to_array()))
        .collect();
    let result = graph::replay::against_applied(pattern, &mut flight.ticks(pattern)?, |tick, _| commands.get(&tick).copied())?;
    open_loop_verdict(&name, pattern.ticks, &result)
}

/// `kestrel replay RUN --controller LAW`: the counterfactual's run directory, its report and
/// the comparison.
fn counterfactual(flight: &Flight, pattern: &Pattern, substitute: &Substitute, out: Option<&Path>) -> anyhow::Result<()> {
    let original = flight.report.clone().ok_or_else(|| {
        bad_input(anyhow!("{} has no report.json: a counterfactual's report is the flight's with its own figures", flight.dir.display()))
    })?;
    let law = substitute.law;
    let dir = out.map(Path::to_path_buf).unwrap_or_else(|| flight.dir.join(format!("replay-{}", law.name())));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let config = Config { controller: substitute.gains.clone(), ..flight.config.clone() };
    let config_text = config.to_toml();
    std::fs::write(dir.join("config.toml"), &config_text).with_context(|| format!("cannot write {}", dir.join("config.toml").display()))?;
    let run_id = format!("{}-replay-{}", flight.info.run_id, law.name());
    let log_path = dir.join("flight.mcap");
    let mut log = FlightLog::create(&log_path, Source::Monitor)?;
    log.metadata(
        FLIGHT_METADATA,
        FlightInfo::new(&run_id, &format!("replay of {}", flight.info.mode), config.seed, config_text).to_entries(),
    );
    for g in &pattern.generations {
        let setup = controller::ControllerSetup { law, gains: substitute.gains.clone(), ..g.setup };
        let info = ControllerInfo { generation: g.generation, program: law.name().into(), setup: setup.to_toml() };
        log.metadata(&graph::flight_log::controller_metadata(g.generation), info.to_entries());
    }
    let mut events: Vec<&graph::messages::Event> = flight.log.facts.events.iter().collect();
    events.sort_by_key(|e| e.tick);
    let mut next_event = 0;
    let mut any_applied = false;
    let no_latency = [0u64; Stage::COUNT];
    let replay: ReplayOutcome = graph::replay::replay(&flight.config, pattern, &mut flight.ticks(pattern)?, Some(substitute), |t| {
        log.sensors(&t.header, t.sensors);
        log.truth(&t.header, &graph::channels::Truth::of(t.sample));
        if let Some(disturbance) = t.estimate {
            log.estimate(&t.header, &Estimate { disturbance });
        }
        for (generation, command) in t.commands {
            log.command(&runtime::wire::Header { generation: *generation, ..t.header }, command);
        }
        any_applied |= matches!(t.how, Applied::Served(_));
        while let Some(event) = events.get(next_event).filter(|e| e.tick <= t.header.tick) {
            log.logged_event(event);
            next_event += 1;
        }
        log.finished_tick(&FinishedTick {
            tick: t.header.tick,
            sim_time: Some(t.header.sim_time),
            missed: !matches!(t.how, Applied::Served(_)),
            safe_command: matches!(t.how, Applied::Safe),
            platform_miss: t.logged.row.is_some_and(|r| r.platform_miss),
            host_miss: t.logged.row.is_some_and(|r| r.host_miss),
            applied_generation: match t.how {
                Applied::Served(g) => Some(g),
                _ => None,
            },
            tracked: any_applied && (!t.sample.on_ground || t.header.tick == 0),
            saturated: t.applied.saturated != 0,
            latency_ns: &no_latency,
            digests: graph::flight_log::TickDigests::default(),
        });
    })?;
    log.finish()?;
    let mut plant = original.plant.clone();
    if let Some(p) = &mut plant {
        p.ticks = replay.ticks;
        p.truth_digest = replay.truth_digest.hex();
        p.command_digest = replay.command_digest.hex();
        p.divergence = replay.divergence.clone();
        p.pid = std::process::id();
    }
    let report = FlightReport {
        run_id: run_id.clone(),
        controller: law.name().into(),
        supervisor_pid: std::process::id(),
        deaths: Vec::new(),
        unhandled_deaths: 0,
        plant,
        observer: None,
        controller_process: None,
        controllers: Vec::new(),
        monitor: None,
        placement: Default::default(),
        namespace_leftovers: Vec::new(),
        monitor_segments: Vec::new(),
        // Nothing ran as a process: no memory or descriptors were read.
        resources: Vec::new(),
        start_up: None,
        outcome: if replay.divergence.is_some() { Outcome::Diverged } else { Outcome::Completed },
        ..original
    };
    crate::report::write_replayed_report(&dir, report)?;
    println!(
        "counterfactual: {} in every controller's place, on the flight's wind, noise and timing: {} ticks{}",
        law.name(),
        replay.ticks,
        replay.divergence.as_ref().map_or(String::new(), |d| format!(", diverged at tick {} ({})", d.tick, d.cause))
    );
    println!("run directory: {}", dir.display());
    crate::report::compare_runs(&flight.dir, &dir, Some(&dir.join("compare")))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_of_another_version_or_commit_is_named_with_this_one() {
        let this = FlightInfo::new("r", "lockstep", 1, String::new());
        assert_eq!(version_warning(&this), None);
        let older = FlightInfo { version: "0.0.9".into(), commit: "0123456789abcdef".into(), ..this.clone() };
        let warning = version_warning(&older).expect("a warning");
        assert!(warning.contains("kestrel 0.0.9 (commit 0123456789abcdef)"), "{warning}");
        assert!(warning.contains(&graph::version::program()), "{warning}");
        let other_commit = FlightInfo { commit: "fedcba".into(), ..this };
        assert!(version_warning(&other_commit).is_some());
    }
}
