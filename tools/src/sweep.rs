//! `kestrel sweep`: wind speed against divergence, error and rotor saturation (docs/model.md §14 `sweep`).

use anyhow::{bail, Context};
use clap::Args;
use graph::{Job, ScenarioId};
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

/// What `sweep` runs, checked.
struct Plan {
    speeds: Vec<f64>,
    laws: Vec<controller::LawKind>,
    seeds: Vec<u64>,
    /// In speed, controller, seed order.
    jobs: Vec<Job>,
}

/// Everything `sweep` checks before it runs.
fn plan(args: &SweepArgs) -> anyhow::Result<Plan> {
    let (base, laws, seeds) = args.batch.resolve(args.seeds)?;
    let speeds = parse_speeds(&args.wind)?;
    let mut jobs = Vec::new();
    for &speed in &speeds {
        for &law in &laws {
            for &seed in &seeds {
                let config = scenario_config(&base, ScenarioId::Sweep, Some(speed), args.batch.duration, seed)?;
                jobs.push(Job { config, law });
            }
        }
    }
    let (inputs, outputs) = args.batch.files();
    refuse_same_file(&inputs, &outputs)?;
    for (_, path) in &outputs {
        Recorder::check_writable(path)?;
    }
    Ok(Plan { speeds, laws, seeds, jobs })
}

pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    let Plan { speeds, laws, seeds, jobs } = plan(&args).map_err(bad_input)?;
    let first_seed = seeds[0];
    let outcomes = crate::progress::run_with_progress(&jobs, args.batch.threads())?;

    println!("Sweep (s1 geometry, 80 s), {} seeds from {first_seed} per speed and controller", args.seeds);
    print!("{:>8}", "W20");
    for law in &laws {
        print!("  {:>42}", format!("{}: diverged, E_RMS z (m), saturation", law.label()));
    }
    println!();
    let mut rows = Vec::new();
    let mut bounded_up_to: Vec<Option<f64>> = vec![None; laws.len()];
    let mut still_bounded = vec![true; laws.len()];
    for &speed in &speeds {
        print!("{speed:>8.1}");
        let mut row = Vec::new();
        for (l, &law) in laws.iter().enumerate() {
            let runs = LawRuns {
                law,
                runs: jobs
                    .iter()
                    .zip(&outcomes)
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
            for r in jobs.iter().zip(&outcomes).filter(|(j, _)| j.law == law && j.config.scenario.wind == Some(speed)) {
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
    if let Some(path) = &args.batch.json {
        let report = json!({
            "speeds": speeds, "seeds": args.seeds, "first_seed": first_seed, "paper_bound": PAPER_BOUND,
            "rows": rows,
            "bounded_up_to": laws.iter().zip(&bounded_up_to).map(|(l, b)| json!({"controller": l.name(), "wind": b})).collect::<Vec<_>>(),
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write --json {}", path.display()))
            .map_err(records_not_written)?;
    }
    divergences(&outcomes)
}
