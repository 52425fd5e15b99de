//! `kestrel bench --soak`: one long realtime flight, and whether every process of it held its
//! memory and descriptors flat (docs/architecture.md §8, "Memory and descriptors"; the hour
//! the issue asks for is `kestrel bench --soak --duration 3600`).
//!
//! It flies an `s1` flight of `--duration` seconds at `--rate` with the realtime placement (or
//! `--priority`'s), its run directory under `OUT/soak/`. The supervisor reads every role
//! process's and its own resident memory and open descriptors at the start, every 10 s and a
//! second before the end ([`crate::flight::resources`]); the soak prints them per process with
//! the misses by kind, judges each process against [`FLAT`] from its settled reading (10 s or
//! more after its first) to its last, and writes `soak.json` (a [`SoakReport`]) and `soak.txt`.
//! It ends with 1 when a process grew past the bound or could not be judged, and with the
//! flight's own status when the flight did not complete; misses are reported, never judged.

use std::path::PathBuf;

use anyhow::{bail, Context};
use controller::LawKind;
use graph::{Config, ScenarioId};
use runtime::pipeline::Mode;
use runtime::placement::GraphPlacement;
use serde::{Deserialize, Serialize};

use crate::bench::{check_duration_and_rate, BenchArgs};
use crate::exit::{bad_input, failure, Exit};
use crate::flight::resources::{judge_all, FlatBound, Flatness, Judgement, ProcessResources, FLAT, WARM_UP};
use crate::flight::{write_atomically, Flight, FlightPlan, FlightReport, Outcome, Program};

/// The shortest soak, s: two warm-ups, so that every process has a settled reading and time
/// after it to grow.
pub const SHORTEST_SOAK_S: f64 = 2.0 * WARM_UP.as_secs_f64();

/// The roles every soak reads, each at least once.
const ROLES: [&str; 5] = ["plant", "observer", "controller", "monitor", "supervisor"];

/// `soak.json`: what a soak measured and how it judged it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoakReport {
    /// The command, as it would be typed again.
    pub command: String,
    /// The flight's run directory (its `report.json` holds every reading too).
    pub run_directory: PathBuf,
    /// The flight's planned length, s.
    pub duration_s: f64,
    /// Ticks per second.
    pub rate_hz: u32,
    /// Ticks flown.
    pub ticks: u64,
    /// How the flight ended.
    pub outcome: Outcome,
    /// The misses, by kind.
    pub misses: SoakMisses,
    /// The bound each process was judged by.
    pub bound: FlatBound,
    /// Every process's readings.
    pub resources: Vec<ProcessResources>,
    /// Every process's judgement, and a line for a role never read.
    pub judgements: Vec<Judgement>,
    /// Every role was read, and every process judged flat.
    pub flat: bool,
}

/// A soak's misses: the plant's count, and the monitor's by kind (docs/architecture.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SoakMisses {
    /// Ticks whose command was late or absent, as the plant counted them.
    pub total: u64,
    /// Of the monitor's, the platform's: the plant woke after the budget (None without the
    /// monitor's report).
    pub platform: Option<u64>,
    /// The host's: less the time the host held the plant's core, the chain would have met the
    /// deadline.
    pub host: Option<u64>,
    /// The runtime's: neither explains them (unexplained).
    pub runtime: Option<u64>,
}

/// Run `kestrel bench --soak`.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    check_duration_and_rate(args.duration, args.rate).map_err(bad_input)?;
    if args.duration < SHORTEST_SOAK_S {
        return Err(bad_input(anyhow::anyhow!(
            "--duration {} is not allowed with --soak: expected seconds from {SHORTEST_SOAK_S} to 3600 (growth is measured from {} s after each process's first reading)",
            args.duration,
            WARM_UP.as_secs()
        )));
    }
    let mut placement = GraphPlacement::default();
    if let Some(spec) = &args.priority {
        placement.with_priority(spec).map_err(bad_input)?;
    }
    let mut config = Config::default();
    config.plant.dt = 1.0 / f64::from(args.rate);
    // As the bench's flights: the plant holds the last command through a burst of misses
    // instead of switching to the safe command after three (which would end a long flight on a
    // loaded machine early, by divergence); the misses are counted the same way.
    config.failover.misses = crate::bench::GRAPH_FAILOVER_MISSES;
    let config = crate::sim::scenario_config(&config, ScenarioId::S1, None, Some(args.duration), config.seed)?;
    let runs = args.out.join("soak");
    std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
    let law = LawKind::Dsmndobc;
    let plan = FlightPlan {
        // Ctrl-C or SIGTERM stops the clock; what was read until then is judged.
        handle_signals: true,
        ..FlightPlan::plain(config, Mode::Realtime, law, Program::Law(law), placement, runs)?
    };
    let flight = Flight::prepare(plan)?;
    let run_directory = flight.run_dir().to_path_buf();
    say!(
        "kestrel bench --soak: one realtime s1 flight of {} s at {} Hz ({}), run {} in {}; memory and descriptors read every {} s",
        args.duration,
        args.rate,
        args.priority.as_deref().map_or("the realtime placement".to_string(), |p| format!("--priority {p}")),
        flight.run_id(),
        run_directory.display(),
        crate::flight::resources::SAMPLE_EVERY.as_secs()
    );
    let report = flight.fly()?;
    let soak = soak_report(args, &report, run_directory.clone());
    let text = render(&soak);
    say_text!("{text}");
    let json = serde_json::to_string_pretty(&soak)? + "\n";
    write_atomically(&args.out.join("soak.json"), json.as_bytes())?;
    write_atomically(&args.out.join("soak.txt"), text.as_bytes())?;
    say!("wrote {} and {}", args.out.join("soak.json").display(), args.out.join("soak.txt").display());
    let not_flat: Vec<String> =
        soak.judgements.iter().filter(|j| j.flatness != Flatness::Flat).map(|j| format!("{} ({})", j.process, j.why)).collect();
    match (report.outcome.exit_status(), not_flat.is_empty()) {
        (Exit::Completed, true) => Ok(()),
        (Exit::Completed, false) => bail!("not flat: {}", not_flat.join("; ")),
        (exit, _) => Err(failure(
            exit,
            format!("the soak's flight {}: see {}", report.outcome.describe(), run_directory.join("report.txt").display()),
        )),
    }
}

/// The soak's report of `flight`, judged by [`FLAT`].
pub fn soak_report(args: &BenchArgs, flight: &FlightReport, run_directory: PathBuf) -> SoakReport {
    let mut judgements = judge_all(&flight.resources, &FLAT);
    judgements.extend(unread_roles(&flight.resources));
    let monitor = flight.monitor.as_ref();
    SoakReport {
        command: format!(
            "kestrel bench --soak --duration {} --rate {}{} --out {}",
            args.duration,
            args.rate,
            args.priority.as_deref().map_or(String::new(), |p| format!(" --priority {p}")),
            args.out.display()
        ),
        run_directory,
        duration_s: flight.duration,
        rate_hz: args.rate,
        ticks: flight.ticks(),
        outcome: flight.outcome,
        misses: SoakMisses {
            total: flight.plant.as_ref().map_or(0, |p| p.misses),
            platform: monitor.map(|m| m.platform_misses),
            host: monitor.map(|m| m.host_misses),
            runtime: monitor.map(|m| m.runtime_misses),
        },
        bound: FLAT,
        resources: flight.resources.clone(),
        flat: judgements.iter().all(|j| j.flatness == Flatness::Flat),
        judgements,
    }
}

/// A judgement for each of [`ROLES`] of which no process was ever read: a soak that did not
/// read a role cannot say it was flat.
pub fn unread_roles(resources: &[ProcessResources]) -> Vec<Judgement> {
    ROLES
        .iter()
        .filter(|role| !resources.iter().any(|p| p.role == **role))
        .map(|role| Judgement {
            process: role.to_string(),
            pid: 0,
            flatness: Flatness::NotJudged,
            why: format!("no process of the {role} was read"),
        })
        .collect()
}

/// The soak's text: the readings per process, the misses by kind, and each judgement.
pub fn render(soak: &SoakReport) -> String {
    let mut out = String::new();
    if let Some(table) = crate::flight::text::resources_table(&soak.resources) {
        out += &table.to_text();
    }
    let per_million = |n: u64| if soak.ticks == 0 { 0.0 } else { n as f64 * 1e6 / soak.ticks as f64 };
    let m = &soak.misses;
    let kind = |n: Option<u64>| n.map_or("—".to_string(), |n| n.to_string());
    out += &format!(
        "misses: {} of {} ticks ({:.1} per million); by kind (monitor): platform {}, host {}, runtime {} (unexplained)\n",
        m.total,
        soak.ticks,
        per_million(m.total),
        kind(m.platform),
        kind(m.host),
        kind(m.runtime)
    );
    out += &format!("flight: {}\n", soak.outcome.describe());
    out += &format!(
        "flat means: resident memory grew by at most {} KiB and no descriptor was added, from each process's first reading {} s or more after its first, to its last\n",
        soak.bound.rss_growth_kib,
        WARM_UP.as_secs()
    );
    for j in &soak.judgements {
        let verdict = match j.flatness {
            Flatness::Flat => "flat",
            Flatness::Grew => "NOT FLAT",
            Flatness::NotJudged => "NOT JUDGED",
        };
        out += &format!("  {}: {verdict}: {}\n", j.process, j.why);
    }
    out += if soak.flat { "every process held its memory and descriptors flat\n" } else { "NOT FLAT: see above\n" };
    out
}
