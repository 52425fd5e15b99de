//! `kestrel fly` and the hidden `kestrel role`: the process graph of ARCHITECTURE 1-3 over
//! iceoryx2. The supervisor owns the namespace, starts the roles in dependency order with
//! readiness confirmation, and reaps and cleans up after them.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};

use anyhow::{anyhow, bail, Context};
use clap::Args;
use controller::LawKind;
use runtime::ipc::Namespace;
use runtime::roles::{self, Mode, PlantReport};
use runtime::{Config, ScenarioId};
use serde_json::json;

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
}

#[derive(Args, Debug, Clone)]
pub struct RoleArgs {
    /// plant, observer or controller.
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
}

fn parse_mode(text: &str) -> anyhow::Result<Mode> {
    Mode::parse(text).ok_or_else(|| anyhow!("--mode {text:?} is not a mode: expected realtime or lockstep"))
}

fn parse_law(text: &str) -> anyhow::Result<LawKind> {
    LawKind::parse(text).ok_or_else(|| anyhow!("--controller {text:?} is not a controller: expected {}", LawKind::ALLOWED))
}

/// Percentile of sorted values.
fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((p * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)]
}

fn latency_summary(values: &[u64]) -> serde_json::Value {
    let mut sorted = values.to_vec();
    sorted.sort_unstable();
    json!({
        "count": sorted.len(),
        "p50_ns": percentile(&sorted, 0.5), "p99_ns": percentile(&sorted, 0.99),
        "p999_ns": percentile(&sorted, 0.999), "max_ns": sorted.last().copied().unwrap_or(0),
    })
}

fn plant_json(report: &PlantReport) -> serde_json::Value {
    json!({
        "ticks": report.ticks,
        "truth_digest": report.truth_digest,
        "command_digest": report.command_digest,
        "divergence": report.divergence.as_ref().map(|d| json!({"tick": d.tick, "time": d.time, "cause": d.cause})),
        "misses": report.misses,
        "platform_misses": report.platform_misses,
        "runtime_misses": report.misses - report.platform_misses,
        "refused_commands": report.refused_commands,
        "gaps": report.sequence.gaps, "duplicates": report.sequence.duplicates, "stale": report.sequence.stale,
        "wake_lateness": latency_summary(&report.wake_lateness_ns),
        "end_to_end": latency_summary(&report.end_to_end_ns),
    })
}

/// `kestrel role ...`: one role process. It prints `ready` once its ports exist, then one JSON
/// line with its figures when the run ends.
pub fn run_role(args: RoleArgs) -> anyhow::Result<()> {
    let config = Config::from_file(&args.config)?;
    let mode = parse_mode(&args.mode)?;
    let law = parse_law(&args.law)?;
    let ready = || println!("ready");
    let result = match args.role.as_str() {
        "plant" => plant_json(&roles::run_plant(&config, law, &args.run_id, mode, ready)?),
        "observer" => {
            let counts = roles::run_observer(&config, &args.run_id, mode, ready)?;
            json!({"gaps": counts.gaps, "duplicates": counts.duplicates, "stale": counts.stale})
        }
        "controller" => {
            let counts = roles::run_controller(&config, law, args.generation, &args.run_id, mode, ready)?;
            json!({"gaps": counts.gaps, "duplicates": counts.duplicates, "stale": counts.stale})
        }
        other => bail!("role {other:?}: expected plant, observer or controller"),
    };
    println!("{result}");
    Ok(())
}

/// A started role and the pipe it reports on.
struct Role {
    name: &'static str,
    child: Child,
    output: BufReader<ChildStdout>,
}

impl Role {
    fn start(name: &'static str, run_id: &str, config: &std::path::Path, law: LawKind, mode: Mode) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
        let mut child = Command::new(exe)
            .args(["role", name, "--run-id", run_id, "--law", law.name(), "--mode", mode.name()])
            .arg("--config")
            .arg(config)
            .stdout(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start the {name} process"))?;
        let output = BufReader::new(child.stdout.take().expect("stdout is piped"));
        let mut role = Self { name, child, output };
        let line = role.line()?;
        if line.trim() != "ready" {
            bail!("the {name} process did not confirm it was ready (said {line:?})");
        }
        Ok(role)
    }

    /// The next line the role prints; its death is an error naming its exit status.
    fn line(&mut self) -> anyhow::Result<String> {
        let mut line = String::new();
        self.output.read_line(&mut line)?;
        if line.is_empty() {
            let status = self.child.wait()?;
            bail!("the {} process ended without reporting ({status})", self.name);
        }
        Ok(line)
    }

    fn finish(mut self) -> anyhow::Result<serde_json::Value> {
        let line = self.line()?;
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the {} process failed ({status})", self.name);
        }
        Ok(serde_json::from_str(&line).with_context(|| format!("the {} process reported {line:?}", self.name))?)
    }
}

impl Drop for Role {
    fn drop(&mut self) {
        // Reap: a zombie still holds its iceoryx2 port slots.
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A fresh run id: seconds since the epoch and the supervisor's pid.
fn new_run_id() -> String {
    let seconds = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("{seconds}-{}", std::process::id())
}

pub fn run(args: FlyArgs) -> anyhow::Result<()> {
    let mode = parse_mode(&args.mode)?;
    let law = parse_law(&args.controller)?;
    let scenario = ScenarioId::parse(&args.scenario)
        .ok_or_else(|| anyhow!("--scenario {:?} is not a scenario: expected {}", args.scenario, ScenarioId::ALLOWED))?;
    let base = load_config(args.config.as_ref())?;
    let config = scenario_config(&base, scenario, args.wind, Some(args.duration), args.seed.unwrap_or(base.seed))?;
    let run_id = new_run_id();
    let run_dir = args.run_dir.join(&run_id);
    std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml()).with_context(|| format!("cannot write {}", config_path.display()))?;
    Namespace::cleanup(&run_id);
    println!("run {run_id}: {} {} W20 = {:?} seed {} for {} s, {} mode", scenario.name(), law.label(), config.scenario.wind, config.seed, args.duration, mode.name());
    let result = fly(&run_id, &config_path, law, mode);
    Namespace::cleanup(&run_id);
    let report = result?;
    let plant = &report["plant"];
    println!(
        "ticks {}  misses {} (platform {}, runtime {})  truth digest {}  command digest {}",
        plant["ticks"], plant["misses"], plant["platform_misses"], plant["runtime_misses"], plant["truth_digest"], plant["command_digest"]
    );
    if mode == Mode::Realtime {
        println!("end to end (ns): {}\nplant wake-up lateness (ns): {}", plant["end_to_end"], plant["wake_lateness"]);
    }
    let path = run_dir.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")?;
    println!("report written to {}", path.display());
    Ok(())
}

/// Start observer and controller, then the plant, which starts the clock; collect reports.
fn fly(run_id: &str, config: &std::path::Path, law: LawKind, mode: Mode) -> anyhow::Result<serde_json::Value> {
    let observer = Role::start("observer", run_id, config, law, mode)?;
    let controller = Role::start("controller", run_id, config, law, mode)?;
    let plant = Role::start("plant", run_id, config, law, mode)?;
    let plant_report = plant.finish()?;
    let observer_report = observer.finish()?;
    let controller_report = controller.finish()?;
    Ok(json!({
        "run_id": run_id, "mode": mode.name(), "controller": law.name(),
        "plant": plant_report, "observer": observer_report, "controller_process": controller_report,
    }))
}
