//! `kestrel sweep`: wind speed against divergence, error and rotor saturation (docs/model.md §14 `sweep`);
//! `--shard I/N` runs one part of it on one machine, `--merge` joins the parts into the tables
//! and JSON of the whole, run for run the same (truth digests included).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use graph::{Job, RunOutcome, ScenarioId};
use plant::Digest;
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::checks::{refuse_same_file, whole, MAXIMUM_SEEDS};
use crate::exit::{bad_input, records_not_written};
use crate::record::Recorder;
use crate::sim::{divergences, scenario_config, BatchArgs};
use crate::summary::{mean_sd, LawRuns};

/// The wind speed beyond which the paper's vehicle diverged, m/s.
const PAPER_BOUND: f64 = 26.0;

#[derive(Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct SweepArgs {
    /// Wind speeds W20 as FROM:TO:STEP in m/s (inclusive), each from 0 to 100, or one speed.
    #[arg(long, default_value = "20:80:5", allow_hyphen_values = true)]
    pub wind: String,
    /// Seeds per speed and controller, 1 to 10000.
    #[arg(long, default_value_t = 10, value_parser = whole(1, MAXIMUM_SEEDS))]
    pub seeds: u64,
    #[command(flatten)]
    pub batch: BatchArgs,
    /// Run only the I-th of N parts of the sweep (1-based) and write its runs to --json: for a
    /// job array (Slurm, a Kubernetes indexed Job, GNU parallel); join them with --merge.
    #[arg(long, value_name = "I/N", value_parser = parse_shard, requires = "json")]
    pub shard: Option<Shard>,
    /// Join the parts that `--shard I/N --json PART` wrote into the whole sweep's tables and
    /// JSON (the sweep is the parts' own: no other flag but --json).
    #[arg(long, value_name = "PART", num_args = 1.., conflicts_with_all = ["wind", "seeds", "shard", "controller", "seed", "duration", "config", "threads"])]
    pub merge: Vec<PathBuf>,
}

/// Parse FROM:TO:STEP into the speeds it names, each a W20 that `[scenario] wind` allows.
pub fn parse_speeds(text: &str) -> anyhow::Result<Vec<f64>> {
    let parts: Vec<&str> = text.split(':').collect();
    let numbers: Option<Vec<f64>> = parts.iter().map(|p| p.trim().parse::<f64>().ok()).collect();
    let range = plant::WindParams::W20;
    let allowed = format!(
        "FROM:TO:STEP in m/s with {} <= FROM <= TO <= {} and STEP > 0 (e.g. 20:80:5), or one speed",
        graph::config::number(range.min),
        graph::config::number(range.max)
    );
    let speeds = match numbers.as_deref() {
        Some([single]) if range.contains(*single) => vec![*single],
        Some([from, to, step]) if range.contains(*from) && range.contains(*to) && to >= from && step.is_finite() && *step > 0.0 => {
            let count = ((to - from) / step + 1e-9).floor() + 1.0;
            if count > 1000.0 {
                bail!("--wind {text:?} names {count} speeds: at most 1000");
            }
            (0..count as usize).map(|i| from + i as f64 * step).collect()
        }
        _ => bail!("--wind {text:?} is not allowed: expected {allowed}"),
    };
    Ok(speeds)
}

/// What a sweep is, in a form that travels with its parts: from it, every machine of a sharded
/// sweep plans the same jobs in the same order (`--shard`), and `--merge` plans them again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    /// `--wind` as given.
    pub wind: String,
    pub seeds: u64,
    pub first_seed: u64,
    pub controllers: Vec<String>,
    pub duration: Option<f64>,
    /// The base configuration, resolved (`--config` and the defaults).
    pub config: String,
}

/// What `sweep` runs, checked.
struct Plan {
    recipe: Recipe,
    speeds: Vec<f64>,
    laws: Vec<controller::LawKind>,
    /// In speed, controller, seed order.
    jobs: Vec<Job>,
}

impl Recipe {
    fn plan(&self) -> anyhow::Result<Plan> {
        let base = graph::Config::from_toml(&self.config, "the sweep's configuration")?;
        let laws = self
            .controllers
            .iter()
            .map(|name| {
                controller::LawKind::parse(name).ok_or_else(|| anyhow::anyhow!("controller {name:?}: expected dsmndobc, pd or smc"))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let speeds = parse_speeds(&self.wind)?;
        let mut jobs = Vec::new();
        for &speed in &speeds {
            for &law in &laws {
                for i in 0..self.seeds {
                    let config = scenario_config(&base, ScenarioId::Sweep, Some(speed), self.duration, self.first_seed.wrapping_add(i))?;
                    jobs.push(Job { config, law });
                }
            }
        }
        Ok(Plan { recipe: self.clone(), speeds, laws, jobs })
    }
}

/// Everything `sweep` checks before it runs.
fn plan(args: &SweepArgs) -> anyhow::Result<Plan> {
    let (base, laws, seeds) = args.batch.resolve(args.seeds)?;
    let recipe = Recipe {
        wind: args.wind.clone(),
        seeds: args.seeds,
        first_seed: seeds[0],
        controllers: laws.iter().map(|l| l.name().to_string()).collect(),
        duration: args.batch.duration,
        config: base.to_toml(),
    };
    let plan = recipe.plan()?;
    let (inputs, outputs) = args.batch.files();
    refuse_same_file(&inputs, &outputs)?;
    for (_, path) in &outputs {
        Recorder::check_writable(path)?;
    }
    Ok(plan)
}

/// `--shard I/N`: the I-th of N parts (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    /// Job `job` is this part's: the jobs are dealt round the parts, so that every part has
    /// speeds, controllers and seeds of every kind (and about the same work).
    fn has(&self, job: usize) -> bool {
        job as u64 % self.count == self.index - 1
    }
}

/// The most parts a sweep is split into.
const MAXIMUM_SHARDS: u64 = 100_000;

fn parse_shard(text: &str) -> Result<Shard, String> {
    let expected = || format!("expected I/N with 1 <= I <= N <= {MAXIMUM_SHARDS} (e.g. 3/8)");
    let (i, n) = text.split_once('/').ok_or_else(expected)?;
    let (index, count) = (i.trim().parse::<u64>().map_err(|_| expected())?, n.trim().parse::<u64>().map_err(|_| expected())?);
    if index == 0 || index > count || count > MAXIMUM_SHARDS {
        return Err(expected());
    }
    Ok(Shard { index, count })
}

/// One run as a part carries it: enough for the tables and the JSON of the whole sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct SweepRun {
    /// Its place among the sweep's jobs.
    index: usize,
    wind: f64,
    controller: String,
    seed: u64,
    ticks: u64,
    truth_digest: String,
    command_digest: String,
    divergence: Option<graph::Divergence>,
    tracking: graph::metrics::TrackingMetrics,
}

impl SweepRun {
    fn of(index: usize, job: &Job, outcome: &RunOutcome) -> Self {
        SweepRun {
            index,
            wind: job.config.scenario.wind.unwrap_or_default(),
            controller: job.law.name().into(),
            seed: outcome.seed,
            ticks: outcome.ticks,
            truth_digest: outcome.truth_digest.hex(),
            command_digest: outcome.command_digest.hex(),
            divergence: outcome.divergence.clone(),
            tracking: outcome.tracking,
        }
    }

    /// The run's outcome, for the tables (what a sweep does not show — the observer's figures,
    /// a touchdown — is left empty).
    fn outcome(&self, job: &Job) -> anyhow::Result<RunOutcome> {
        let digest = |text: &str| Digest::from_hex(text).ok_or_else(|| anyhow::anyhow!("run {}: {text:?} is not a digest", self.index));
        Ok(RunOutcome {
            law: job.law,
            seed: self.seed,
            ticks: self.ticks,
            tracking: self.tracking,
            observer_injected: Default::default(),
            observer_same_tick: Default::default(),
            observer_lumped: Default::default(),
            divergence: self.divergence.clone(),
            touchdown: None,
            truth_digest: digest(&self.truth_digest)?,
            command_digest: digest(&self.command_digest)?,
        })
    }
}

/// What `--shard I/N --json FILE` writes.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Part {
    kestrel_sweep_part: PartOf,
    runs: Vec<SweepRun>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PartOf {
    shard: u64,
    shards: u64,
    /// Jobs of the whole sweep.
    jobs: usize,
    recipe: Recipe,
}

/// A sweep shows divergence, tracking and saturation, never the observer's figures: its runs
/// skip the observer's scores (whole or sharded alike, so a merge is the whole).
const SWEEP_SCORING: graph::Scoring = graph::Scoring::Tracking;

pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    if !args.merge.is_empty() {
        return merge(&args);
    }
    let plan = plan(&args).map_err(bad_input)?;
    let Some(shard) = args.shard else {
        let outcomes = crate::progress::run_with_progress(&plan.jobs, args.batch.threads(), SWEEP_SCORING)?;
        return render(&plan, &outcomes, args.batch.json.as_deref());
    };
    let (indices, jobs): (Vec<usize>, Vec<Job>) =
        plan.jobs.iter().enumerate().filter(|(i, _)| shard.has(*i)).map(|(i, j)| (i, j.clone())).unzip();
    let outcomes = crate::progress::run_with_progress(&jobs, args.batch.threads(), SWEEP_SCORING)?;
    let part = Part {
        kestrel_sweep_part: PartOf { shard: shard.index, shards: shard.count, jobs: plan.jobs.len(), recipe: plan.recipe.clone() },
        runs: indices.iter().zip(jobs.iter().zip(&outcomes)).map(|(&i, (job, outcome))| SweepRun::of(i, job, outcome)).collect(),
    };
    let path = args.batch.json.as_deref().expect("clap requires --json with --shard");
    std::fs::write(path, serde_json::to_string_pretty(&part)? + "\n")
        .with_context(|| format!("cannot write --json {}", path.display()))
        .map_err(records_not_written)?;
    println!(
        "shard {}/{}: {} of the sweep's {} runs, written to {}; join the parts with kestrel sweep --merge PART... --json ALL",
        shard.index,
        shard.count,
        jobs.len(),
        plan.jobs.len(),
        path.display()
    );
    divergences(&outcomes)
}

/// `kestrel sweep --merge PART...`: the parts of one sweep, every one there once, joined into
/// the whole sweep's tables and JSON.
fn merge(args: &SweepArgs) -> anyhow::Result<()> {
    let mut parts = Vec::with_capacity(args.merge.len());
    for path in &args.merge {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read --merge {}", path.display())).map_err(bad_input)?;
        let part: Part = serde_json::from_str(&text)
            .with_context(|| format!("--merge {}: not a part of `kestrel sweep --shard`", path.display()))
            .map_err(bad_input)?;
        parts.push((path, part));
    }
    let (first_path, first) = &parts[0];
    let of = &first.kestrel_sweep_part;
    let mut seen: Vec<Option<&Path>> = vec![None; of.shards as usize];
    for (path, part) in &parts {
        let this = &part.kestrel_sweep_part;
        if (this.shards, this.jobs, &this.recipe) != (of.shards, of.jobs, &of.recipe) {
            return Err(bad_input(anyhow::anyhow!(
                "--merge: {} is a part of another sweep than {} (its wind, seeds, controllers, duration, configuration or number of parts differ)",
                path.display(),
                first_path.display()
            )));
        }
        match seen.get_mut(this.shard.wrapping_sub(1) as usize) {
            Some(Some(other)) => {
                return Err(bad_input(anyhow::anyhow!(
                    "--merge: {} and {} are both shard {}/{}",
                    other.display(),
                    path.display(),
                    this.shard,
                    this.shards
                )))
            }
            Some(slot) => *slot = Some(path.as_path()),
            None => return Err(bad_input(anyhow::anyhow!("--merge: {} says shard {}/{}", path.display(), this.shard, this.shards))),
        }
    }
    if let Some(missing) = seen.iter().position(Option::is_none) {
        return Err(bad_input(anyhow::anyhow!("--merge: shard {}/{} is missing", missing + 1, of.shards)));
    }
    let plan = of.recipe.plan().map_err(bad_input)?;
    if plan.jobs.len() != of.jobs {
        return Err(bad_input(anyhow::anyhow!(
            "--merge: the parts' sweep plans {} jobs here, {} where they ran",
            plan.jobs.len(),
            of.jobs
        )));
    }
    let mut outcomes: Vec<Option<RunOutcome>> = vec![None; plan.jobs.len()];
    for (path, part) in &parts {
        for run in &part.runs {
            let job = plan.jobs.get(run.index).filter(|job| {
                job.law.name() == run.controller && job.config.scenario.wind == Some(run.wind) && job.config.seed == run.seed
            });
            let Some(job) = job else {
                return Err(bad_input(anyhow::anyhow!(
                    "--merge: {} has a run {} that is not the sweep's job {}",
                    path.display(),
                    run.index,
                    run.index
                )));
            };
            if outcomes[run.index].replace(run.outcome(job).map_err(bad_input)?).is_some() {
                return Err(bad_input(anyhow::anyhow!("--merge: run {} is in two parts", run.index)));
            }
        }
    }
    let outcomes = outcomes
        .into_iter()
        .enumerate()
        .map(|(i, o)| o.ok_or_else(|| bad_input(anyhow::anyhow!("--merge: no part has run {i}"))))
        .collect::<anyhow::Result<Vec<_>>>()?;
    render(&plan, &outcomes, args.batch.json.as_deref())
}

/// The sweep's tables on stdout and its JSON (`json`); the exit status says whether a run
/// diverged.
fn render(plan: &Plan, outcomes: &[RunOutcome], json: Option<&Path>) -> anyhow::Result<()> {
    let Plan { recipe, speeds, laws, jobs } = plan;
    let first_seed = recipe.first_seed;
    // The runs' own length (80 s unless --duration said otherwise).
    let seconds = jobs.first().map_or(0.0, |j| j.config.scenario().ticks(j.config.plant.dt) as f64 * j.config.plant.dt);
    println!("Sweep (s1 geometry, {seconds} s), {} seeds from {first_seed} per speed and controller", recipe.seeds);
    print!("{:>8}", "W20");
    for law in laws {
        print!("  {:>42}", format!("{}: diverged, E_RMS z (m), saturation", law.label()));
    }
    println!();
    let mut rows = Vec::new();
    let mut bounded_up_to: Vec<Option<f64>> = vec![None; laws.len()];
    let mut still_bounded = vec![true; laws.len()];
    for &speed in speeds {
        print!("{speed:>8.1}");
        let mut row = Vec::new();
        for (l, &law) in laws.iter().enumerate() {
            let runs = LawRuns {
                law,
                runs: jobs
                    .iter()
                    .zip(outcomes)
                    .filter(|(j, _)| j.law == law && j.config.scenario.wind == Some(speed))
                    .map(|(_, o)| o)
                    .collect(),
            };
            let diverged = runs.diverged();
            let rms = mean_sd(runs.runs.iter().filter(|r| r.divergence.is_none()).map(|r| r.tracking.rms()[0]));
            let saturation = runs.saturation();
            if diverged == 0 && still_bounded[l] {
                bounded_up_to[l] = Some(speed);
            } else {
                still_bounded[l] = false;
            }
            print!("  {:>42}", format!("{}/{}, {:.5}, {:.2}%", diverged, runs.runs.len(), rms.mean, 100.0 * saturation.mean));
            let causes: Vec<_> = runs
                .runs
                .iter()
                .filter_map(|r| r.divergence.as_ref().map(|d| json!({"seed": r.seed, "tick": d.tick, "time": d.time, "cause": d.cause})))
                .collect();
            row.push(json!({
                "controller": law.name(), "diverged": diverged, "runs": runs.runs.len(),
                "divergences": causes, "rms_z": rms.mean, "saturation": saturation.mean,
            }));
        }
        println!();
        for (l, &law) in laws.iter().enumerate() {
            for r in jobs.iter().zip(outcomes).filter(|(j, _)| j.law == law && j.config.scenario.wind == Some(speed)) {
                if let Some(d) = &r.1.divergence {
                    println!("{:>8}  {} seed {} diverged at t = {:.3} s: {}", "", laws[l].label(), r.1.seed, d.time, d.cause);
                }
            }
        }
        rows.push(json!({"wind": speed, "controllers": row}));
    }
    println!("\nLargest W20 up to which every seed stayed bounded (the paper's bound: {PAPER_BOUND} m/s, diverged at 27):");
    for (l, law) in laws.iter().enumerate() {
        match bounded_up_to[l] {
            Some(speed) if speed == *speeds.last().expect("at least one speed") => {
                println!("  {:<12} {speed} m/s — bounded over the whole sweep", law.label())
            }
            Some(speed) => println!("  {:<12} {speed} m/s", law.label()),
            None => println!("  {:<12} none: diverged at the lowest speed", law.label()),
        }
    }
    println!("  (docs/model.md §14: under this model the disturbances grow linearly with W20 and no such boundary is expected.)");
    if let Some(path) = json {
        let runs: Vec<_> = jobs
            .iter()
            .zip(outcomes)
            .map(|(job, o)| {
                json!({"wind": job.config.scenario.wind, "controller": job.law.name(), "seed": o.seed, "ticks": o.ticks, "truth_digest": o.truth_digest.hex()})
            })
            .collect();
        let report = json!({
            "speeds": speeds, "seeds": recipe.seeds, "first_seed": first_seed, "paper_bound": PAPER_BOUND,
            "rows": rows,
            "runs": runs,
            "bounded_up_to": laws.iter().zip(&bounded_up_to).map(|(l, b)| json!({"controller": l.name(), "wind": b})).collect::<Vec<_>>(),
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write --json {}", path.display()))
            .map_err(records_not_written)?;
    }
    divergences(outcomes)
}
