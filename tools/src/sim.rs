//! `kestrel sim`: the paper's scenarios in process, controllers side by side (docs/model.md §14-16).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use controller::LawKind;
use graph::metrics::{EstimateStats, TRACKED};
use graph::scenario::LAND_AFTER_TOUCHDOWN;
use graph::{Config, ConfigError, Job, RunOutcome, ScenarioId};

use crate::checks::{refuse_same_file, whole, Files, MAXIMUM_SEEDS, MAXIMUM_THREADS};
use crate::exit::{bad_input, failure, records_not_written, Exit};
use crate::record::Recorder;
use crate::summary::{mean_sd, pad_distance, paper_rms, significant, tracking_table, LawRuns, Touchdowns, DISTURBANCE_UNITS};
use crate::table::Table;

#[derive(Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct SimArgs {
    /// Scenario: s1, s2, s3 (both uncertainty signs), s3+, s3-, land or sweep.
    #[arg(long, default_value = "s1")]
    pub scenario: String,
    /// W20 wind speed at 6 m, m/s, 0 to 100 (default: the scenario's own).
    #[arg(long)]
    pub wind: Option<f64>,
    /// Number of seeds, run as seed, seed + 1, ... (1 to 10000).
    #[arg(long, default_value_t = 1, value_parser = whole(1, MAXIMUM_SEEDS))]
    pub seeds: u64,
    #[command(flatten)]
    pub batch: BatchArgs,
    /// Write every tick of one run (the first controller, the first seed) as CSV.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Write the paper's figures of the first seed into this folder, every controller asked for
    /// overlaid (tracking, its error, disturbance and estimates, the observer's error, 3-D path).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Write the flight log of one run (the first controller, the first seed) as MCAP, to open
    /// in Foxglove or PlotJuggler.
    #[arg(long)]
    pub flight_log: Option<PathBuf>,
}

/// The flags `sim` and `sweep` share: which controllers, seeds, configuration and workers.
#[derive(Args, Debug, Clone)]
pub struct BatchArgs {
    /// Controllers: all, or a comma-separated list of dsmndobc, pd, smc.
    #[arg(long, default_value = "all")]
    pub controller: String,
    /// First seed (default: the configuration's `seed`, 1).
    #[arg(long, value_parser = whole(0, u64::MAX))]
    pub seed: Option<u64>,
    /// Run length, s, at most 86400 (a day) (default: the scenario's own).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Configuration file (TOML); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Worker threads, 1 to 1024 (default: one per core).
    #[arg(long, value_parser = whole(1, MAXIMUM_THREADS))]
    pub threads: Option<usize>,
    /// Write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl BatchArgs {
    /// The base configuration, the controllers and the `count` seeds, all checked.
    pub fn resolve(&self, count: u64) -> anyhow::Result<(Config, Vec<LawKind>, Vec<u64>)> {
        let base = load_config(self.config.as_ref())?;
        let laws = parse_laws(&self.controller)?;
        if !(1..=MAXIMUM_SEEDS).contains(&count) {
            bail!("--seeds {count} is not allowed: expected a whole number from 1 to {MAXIMUM_SEEDS}");
        }
        let first = self.seed.unwrap_or(base.seed);
        Ok((base, laws, (0..count).map(|i| first.wrapping_add(i)).collect()))
    }

    /// The configuration file as an input and `--json` as an output, for [`refuse_same_file`].
    pub fn files(&self) -> (Files<'_>, Files<'_>) {
        (self.config.iter().map(|p| ("--config", p.as_path())).collect(), self.json.iter().map(|p| ("--json", p.as_path())).collect())
    }

    pub fn threads(&self) -> usize {
        self.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    }
}

/// Parse `--controller`.
pub fn parse_laws(text: &str) -> anyhow::Result<Vec<LawKind>> {
    if text == "all" {
        return Ok(LawKind::ALL.to_vec());
    }
    let mut laws = Vec::new();
    for name in text.split(',') {
        match LawKind::parse(name.trim()) {
            Some(law) if !laws.contains(&law) => laws.push(law),
            Some(_) => {}
            None => bail!("--controller {name:?} is not a controller: expected all, or a comma-separated list of {}", LawKind::ALLOWED),
        }
    }
    Ok(laws)
}

/// Parse `--scenario`; `s3` means both uncertainty signs.
pub fn parse_scenarios(text: &str) -> anyhow::Result<Vec<ScenarioId>> {
    if text == "s3" {
        return Ok(vec![ScenarioId::S3Plus, ScenarioId::S3Minus]);
    }
    match ScenarioId::parse(text) {
        Some(id) => Ok(vec![id]),
        None => bail!("--scenario {text:?} is not a scenario: expected s3 (both signs) or {}", ScenarioId::ALLOWED),
    }
}

/// The base configuration: the file if given, else the defaults, validated.
pub fn load_config(path: Option<&PathBuf>) -> anyhow::Result<Config> {
    match path {
        Some(path) => Ok(Config::from_file(path)?),
        None => Ok(Config::default()),
    }
}

/// The configuration of one scenario with the command-line overrides, validated: a flag's
/// value goes through its key's own check, and a refusal names the flag (bad input).
pub fn scenario_config(base: &Config, scenario: ScenarioId, wind: Option<f64>, duration: Option<f64>, seed: u64) -> anyhow::Result<Config> {
    let mut config = base.clone();
    // A run directory's `config.toml` may be the base: its `[resolved]` section recorded that
    // run, and the flags may change what this one flies. The section is written anew with each
    // run directory (`Config::with_resolved`).
    config.resolved = None;
    config.scenario.name = scenario.name().to_string();
    if wind.is_some() {
        config.scenario.wind = wind;
    }
    if duration.is_some() {
        config.scenario.duration = duration;
    }
    config.seed = seed;
    config.validate().map_err(|error| {
        let flag = match &error {
            ConfigError::Invalid { key, .. } if key == "scenario.wind" && wind.is_some() => Some("--wind"),
            ConfigError::Invalid { key, .. } if key == "scenario.duration" && duration.is_some() => Some("--duration"),
            _ => None,
        };
        match (flag, error) {
            (Some(flag), ConfigError::Invalid { value, allowed, .. }) => {
                bad_input(anyhow::anyhow!("{flag} {value} is not allowed: expected {allowed}"))
            }
            (_, error) => bad_input(error),
        }
    })?;
    Ok(config)
}

/// What `sim` runs, checked.
struct Plan {
    scenarios: Vec<ScenarioId>,
    laws: Vec<LawKind>,
    seeds: Vec<u64>,
    /// In scenario, controller, seed order.
    jobs: Vec<Job>,
}

/// Everything `sim` checks before it runs.
fn plan(args: &SimArgs) -> anyhow::Result<Plan> {
    let (base, laws, seeds) = args.batch.resolve(args.seeds)?;
    let scenarios = parse_scenarios(&args.scenario)?;
    let mut jobs = Vec::new();
    for &scenario in &scenarios {
        for &law in &laws {
            for &seed in &seeds {
                jobs.push(Job { config: scenario_config(&base, scenario, args.wind, args.batch.duration, seed)?, law });
            }
        }
    }
    let (inputs, mut outputs) = args.batch.files();
    outputs.extend(args.trajectory.iter().map(|p| ("--trajectory", p.as_path())));
    outputs.extend(args.flight_log.iter().map(|p| ("--flight-log", p.as_path())));
    refuse_same_file(&inputs, &outputs)?;
    for (_, path) in &outputs {
        Recorder::check_writable(path)?;
    }
    Ok(Plan { scenarios, laws, seeds, jobs })
}

/// The runs that diverged, as the error that ends `sim` and `sweep` with [`Exit::Diverged`]
/// once the tables are printed.
pub fn divergences(outcomes: &[RunOutcome]) -> anyhow::Result<()> {
    let diverged = outcomes.iter().filter(|o| o.divergence.is_some()).count();
    if diverged > 0 {
        return Err(failure(Exit::Diverged, format!("{diverged} of {} runs diverged (DIVERGED above)", outcomes.len())));
    }
    Ok(())
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let Plan { scenarios, laws, seeds, jobs } = plan(&args).map_err(bad_input)?;
    let outcomes = crate::progress::run_with_progress(&jobs, args.batch.threads(), graph::Scoring::All)?;

    let mut report = serde_json::Map::new();
    let mut json_scenarios = Vec::new();
    for &scenario in &scenarios {
        let of_scenario: Vec<(&Job, &RunOutcome)> =
            jobs.iter().zip(&outcomes).filter(|(job, _)| job.config.scenario.name == scenario.name()).collect();
        let config = &of_scenario[0].0.config;
        let resolved = config.scenario();
        // A landing stops at touchdown + LAND_AFTER_TOUCHDOWN: its duration is only a limit, and
        // the length each run flew is in the touchdown table.
        let length = if resolved.landing {
            format!("at most {} s (each run stops {LAND_AFTER_TOUCHDOWN} s after its touchdown)", resolved.duration)
        } else {
            format!("{} s", resolved.duration)
        };
        println!(
            "\nScenario {} — W20 = {} m/s, {length}, dt = {} s, seeds {:?}",
            scenario.name(),
            resolved.wind_speed,
            config.plant.dt,
            seeds
        );
        print!("{}", scenario_conditions(config));
        let by_law: Vec<LawRuns> = laws
            .iter()
            .map(|&law| LawRuns { law, runs: of_scenario.iter().filter(|(j, _)| j.law == law).map(|(_, o)| *o).collect() })
            .collect();
        print!("{}", render_scenario(scenario, resolved.wind_speed, config.plant.dt, &by_law));
        json_scenarios.push(crate::report_json::scenario_json(scenario, &resolved, config.plant.dt, &by_law));
    }
    report.insert("scenarios".into(), serde_json::Value::Array(json_scenarios));
    if let Some(path) = &args.batch.json {
        let text = serde_json::to_string_pretty(&serde_json::Value::Object(report))?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write --json {}", path.display()))
            .map_err(records_not_written)?;
        println!("\nfigures written to {}", path.display());
    }
    if args.trajectory.is_some() || args.flight_log.is_some() {
        record_first_run(&args, &jobs[0])?;
    }
    if let Some(dir) = &args.plot {
        plot_first_seed(dir, &jobs)?;
    }
    std::io::stdout().flush()?;
    divergences(&outcomes)
}

/// `--plot`: the first scenario's first seed again for every controller asked for, recorded
/// in process, and the paper's figure set with the controllers overlaid (one controller: its
/// figures alone). A figure that cannot be written ends `sim` with [`Exit::RecordsNotWritten`].
fn plot_first_seed(dir: &std::path::Path, jobs: &[Job]) -> anyhow::Result<()> {
    let first = &jobs[0].config;
    let mut runs: Vec<(String, Vec<crate::record::PlotPoint>)> = Vec::new();
    let same_run = |job: &&Job| job.config.scenario.name == first.scenario.name && job.config.seed == first.seed;
    for job in jobs.iter().filter(same_run) {
        if runs.iter().any(|(label, _)| *label == job.law.label()) {
            continue;
        }
        let mut recorder = Recorder::new(None, None, true, &job.config).map_err(records_not_written)?;
        graph::run_inprocess(&job.config, job.law, |tick| recorder.record(tick))?;
        recorder.finish().map_err(records_not_written)?;
        runs.push((job.law.label().to_string(), recorder.series));
    }
    let title = format!("{}, W20 = {} m/s, seed {}", first.scenario.name, first.scenario().wind_speed, first.seed);
    let files: Vec<String> = if let [(label, series)] = runs.as_slice() {
        crate::plots::write_run_plots(dir, series, &format!("{title} {label}")).map(|f| f.into_iter().map(|(file, _)| file).collect())
    } else {
        let overlaid: Vec<(String, &[crate::record::PlotPoint])> = runs.iter().map(|(l, s)| (l.clone(), s.as_slice())).collect();
        crate::plots::write_overlay_plots(dir, &title, &overlaid)
    }
    .map_err(records_not_written)?;
    let names: Vec<&str> = runs.iter().map(|(l, _)| l.as_str()).collect();
    println!("plots of {title} ({}) written to {}: {}", names.join(", "), dir.display(), files.join(", "));
    Ok(())
}

/// `--trajectory` and `--flight-log`: the first job again, recorded. A record that cannot be
/// written ends `sim` with [`Exit::RecordsNotWritten`].
fn record_first_run(args: &SimArgs, job: &Job) -> anyhow::Result<()> {
    let mut recorder =
        Recorder::new(args.trajectory.as_deref(), args.flight_log.as_deref(), false, &job.config).map_err(records_not_written)?;
    let outcome = graph::run_inprocess(&job.config, job.law, |tick| recorder.record(tick))?;
    recorder.finish().map_err(records_not_written)?;
    if let Some(path) = &args.trajectory {
        println!("trajectory of {} seed {} ({} ticks) written to {}", job.law.name(), job.config.seed, outcome.ticks, path.display());
    }
    if let Some(path) = &args.flight_log {
        println!("flight log of {} seed {} ({} ticks) written to {}", job.law.name(), job.config.seed, outcome.ticks, path.display());
    }
    Ok(())
}

/// What the scenario flies besides its reference and wind, under its header line: the true
/// vehicle against the nominal one (`s3+`, `s3-`) and the sensor noise (`s3+`, `s3-`, or a
/// `[noise]` section), each as the configuration resolved it; nothing where the vehicle is the
/// nominal one and the sensors are exact.
pub fn scenario_conditions(config: &Config) -> String {
    let resolved = config.resolved_config();
    let mut out = String::new();
    if resolved.mass_error != 0.0 || resolved.inertia_error != 0.0 {
        let percent = |error: f64| format!("{}{} %", if error > 0.0 { "+" } else { "" }, significant(100.0 * error));
        out += &format!(
            "  model uncertainty: true mass {} of nominal ({} M_nom = {} kg), true inertia {} of nominal ({} I_nom)\n",
            percent(resolved.mass_error),
            1.0 + resolved.mass_error,
            significant(resolved.true_mass),
            percent(resolved.inertia_error),
            1.0 + resolved.inertia_error,
        );
    }
    let noise = resolved.noise;
    if [noise.position, noise.velocity, noise.attitude, noise.rate].iter().any(|&sigma| sigma != 0.0) {
        out += &format!(
            "  sensor noise (standard deviations): position {} m, velocity {} m/s, attitude {} rad, rate {} rad/s; position and velocity errors correlated over {} s\n",
            noise.position, noise.velocity, noise.attitude, noise.rate, noise.correlation_time
        );
    }
    out
}

/// The text tables of one scenario. `dt`: the plant's step, to tell the length each run flew.
pub fn render_scenario(scenario: ScenarioId, wind: f64, dt: f64, laws: &[LawRuns]) -> String {
    let mut out = String::new();
    let paper = paper_rms(scenario, wind);
    out += &tracking_table("E_RMS", laws, |l, c| l.rms(c), paper);
    out += &tracking_table("E_MAX", laws, |l, c| l.max(c), None);
    out += &format!("{:<16}", "saturation");
    let percent = |x: f64| format!("{}%", significant(100.0 * x));
    for law in laws {
        out += &format!("{:>24}", law.saturation().text(percent, percent));
    }
    out += "\n";
    if paper.is_none() {
        out += "  (the paper published no figures for this scenario and wind)\n";
    } else {
        out += "  PD and SMC are our baselines (docs/model.md §13); the paper's columns come from its own gains and random streams.\n";
    }
    for law in laws {
        out += &observer_table(scenario, law).to_text();
    }
    if scenario == ScenarioId::Land {
        out += "Touchdown: time (s), distance from the pad (m), vertical speed (m/s), length flown (s)\n";
        for law in laws {
            for run in &law.runs {
                // The run stops LAND_AFTER_TOUCHDOWN after touchdown, or at the scenario's limit.
                let flown = run.ticks as f64 * dt;
                match &run.touchdown {
                    Some(t) => {
                        out += &format!(
                            "  {:<12} seed {:<4} {:>8.3} {:>10} {:>10} {:>8.3}\n",
                            law.law.label(),
                            run.seed,
                            t.time,
                            significant(pad_distance(t)),
                            significant(t.vertical_speed),
                            flown
                        )
                    }
                    None => out += &format!("  {:<12} seed {:<4} did not touch down; flew {flown:.3} s\n", law.law.label(), run.seed),
                }
            }
        }
        for law in laws {
            out += &touchdown_summary(law, dt);
        }
    }
    for law in laws {
        for run in &law.runs {
            if let Some(d) = &run.divergence {
                out +=
                    &format!("  DIVERGED: {} seed {} at tick {} (t = {:.3} s): {}\n", law.law.label(), run.seed, d.tick, d.time, d.cause);
            }
        }
    }
    out += "Truth digests:";
    for law in laws {
        for run in &law.runs {
            out += &format!(" {}/{}={}", law.law.name(), run.seed, run.truth_digest.hex());
        }
    }
    out += "\n";
    out
}

/// A controller's touchdowns over its seeds, mean ± sd (the value alone for one run): the mean
/// time and length flown to the millisecond, as every time `sim` prints, their sd and the
/// distance and vertical speed to [`crate::summary::SIGNIFICANT_DIGITS`]. Runs that did not
/// touch down are counted apart.
fn touchdown_summary(law: &LawRuns, dt: f64) -> String {
    let touchdowns = Touchdowns::of(law, dt);
    let label = law.law.label();
    let missed = law.runs.len() - touchdowns.count();
    let missed = if missed > 0 { format!(" ({missed} of {} runs did not touch down)", law.runs.len()) } else { String::new() };
    if touchdowns.count() == 0 {
        return format!("  {label}: no run touched down{missed}\n");
    }
    let over = if touchdowns.count() > 1 { format!("mean ± sd over {} runs", touchdowns.count()) } else { "1 run".to_string() };
    let time = |x: f64| format!("{x:.3}");
    format!(
        "  {label}, {over}: touchdown at {} s, {} m from the pad, vertical speed {} m/s, flown {} s{missed}\n",
        touchdowns.time.text(time, significant),
        touchdowns.distance.significant(),
        touchdowns.vertical_speed.significant(),
        touchdowns.flown.text(time, significant),
    )
}

/// The observer's figures of one controller's runs: d_hat_k against d_{k-1} (the disturbance
/// the observer could have seen, its quality score) and against d_k (the same tick, as a log
/// read index by index pairs them), and in `s3` against the lumped disturbance. Every
/// controller's runs have their own: the observer runs beside every law, and its estimate
/// follows the trajectory that law flew.
fn observer_table(scenario: ScenarioId, law: &LawRuns) -> Table {
    let lumped = matches!(scenario, ScenarioId::S3Plus | ScenarioId::S3Minus);
    let mut columns = vec!["RMS(d_hat_k - d_{k-1})", "corr(d_hat_k, d_{k-1})", "RMS(d_hat_k - d_k)", "corr(d_hat_k, d_k)"];
    if lumped {
        columns.extend(["RMS(d_hat_k - lumped)", "corr(d_hat_k, lumped)"]);
    }
    let mut table = Table::new(format!("observer, {} runs", law.law.label()), &columns);
    for (i, channel) in TRACKED[..4].iter().enumerate() {
        let mut row = vec![format!("{channel} ({})", DISTURBANCE_UNITS[i])];
        let mut pairings: Vec<fn(&RunOutcome) -> &[EstimateStats; 4]> = vec![|r| &r.observer_injected, |r| &r.observer_same_tick];
        if lumped {
            pairings.push(|r| &r.observer_lumped);
        }
        for stats in pairings {
            row.push(mean_sd(law.runs.iter().map(|r| stats(r)[i].rms_error())).significant());
            row.push(mean_sd(law.runs.iter().map(|r| stats(r)[i].correlation())).significant());
        }
        table.row(row);
    }
    let mut note = "rows: each channel's disturbance acceleration d and its estimate d_hat, in m/s^2 for z and rad/s^2 for phi, theta and psi; RMS columns in the row's unit, corr (Pearson) without one; d_hat against the injected disturbance d: d_{k-1} is held over the step before tick k (what the observer could have seen), d_k over the step after it".to_string();
    if lumped {
        note += "; lumped: true channel acceleration minus the nominal model over the step before tick k";
    }
    if !law.law.uses_observer() {
        note += &format!("; {} does not use d_hat (the observer runs beside it)", law.law.label());
    }
    table.note = Some(note);
    table
}
