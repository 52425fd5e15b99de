//! `kestrel replay RUN`: a flight re-simulated in this process from its records, bit for bit.
//!
//! The plant is deterministic given its seed and the thrusts it applied (docs/model.md §4, §13:
//! the wind and the sensor noise are drawn from seeded streams that no command touches), and
//! the flight log holds, in every `sensors[k+1]`, the thrusts the plant applied over step k —
//! the active controller's, a held one, the safe command, whatever the flight's timing made of
//! it. So the replay builds the plant from the run's resolved `config.toml`, applies the logged
//! thrusts tick by tick, and sets every truth sample it produces against the logged one and its
//! digest against the flight's. A realtime flight with misses, swaps, failovers and faults
//! replays exactly; a log that is partial (its monitor died, a crash) replays as far as it goes.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use clap::Args;
use graph::flight_log::{FlightRecord, TruthJson};
use graph::inprocess::build_plant;
use graph::Config;
use runtime::wire::Header;

use crate::exit::{bad_input, failure, Exit};
use crate::flight::FlightReport;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run directory `kestrel fly` wrote (`runs/<run-id>`).
    pub run: PathBuf,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// Ticks replayed.
    pub ticks: u64,
    /// The truth digest of the replayed ticks.
    pub truth_digest: String,
    /// The flight's (its plant's report), if it has one.
    pub flight_digest: Option<String>,
    /// The first tick whose truth differs from the logged one, and how.
    pub first_difference: Option<(u64, String)>,
    /// Why the replay stops before the flight's end, if it does.
    pub short: Option<String>,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let replay = replay(&args.run)?;
    if let Some(short) = &replay.short {
        println!("partial: {short}");
    }
    match (&replay.first_difference, &replay.flight_digest) {
        (Some((tick, how)), _) => {
            return Err(failure(Exit::Failed, format!("DIFFERS from the flight at tick {tick}: {how}")));
        }
        (None, _) if replay.short.is_some() => println!(
            "bit-exact: the {} ticks the log holds replay to the logged truth (truth digest {} over them)",
            replay.ticks, replay.truth_digest
        ),
        (None, Some(flight)) if *flight == replay.truth_digest => {
            println!("bit-exact: truth digest {} equals the flight's ({} ticks)", replay.truth_digest, replay.ticks)
        }
        (None, flight) => {
            return Err(failure(
                Exit::Failed,
                format!(
                    "every logged truth sample replays, but the truth digest {} differs from the flight's {}",
                    replay.truth_digest,
                    flight.as_deref().unwrap_or("(none: the plant gave no report)")
                ),
            ));
        }
    }
    Ok(())
}

/// Replay the flight of run directory `run`.
pub fn replay(run: &Path) -> anyhow::Result<Replay> {
    let report_path = run.join("report.json");
    let report = FlightReport::read(&report_path).map_err(bad_input)?;
    let config = Config::from_file(&run.join("config.toml"))
        .with_context(|| format!("the run's configuration, in {}", run.display()))
        .map_err(bad_input)?;
    let log_path = run.join("flight.mcap");
    let log = graph::flight_log::read(&log_path).with_context(|| format!("cannot replay {}", log_path.display())).map_err(bad_input)?;
    let scenario = config.scenario();
    let mut plant = build_plant(&config, &scenario).map_err(|e| anyhow!("the run's plant: {e}"))?;
    let flight_ticks = report.plant.as_ref().map(|p| p.ticks);
    let (ticks, short) = replayable_ticks(&log, flight_ticks);
    let applied = applied_thrusts(&log, ticks);
    let mut replayed = Vec::with_capacity(ticks as usize);
    for k in 0..ticks {
        let sample = plant.sample().map_err(|e| anyhow!("tick {k}: {e}"))?;
        let header = Header { tick: sample.tick, sim_time: sample.time, ..Header::default() };
        replayed.push(TruthJson::of(&header, &graph::channels::Truth::of(&sample)));
        // The thrusts of the last tick are in the STOP, which the log does not keep: they
        // change no truth sample of the flight.
        plant.apply(&applied.get(k as usize).copied().unwrap_or([0.0; 4]));
    }
    let logged: Vec<TruthJson> = log.truth.iter().filter(|t| t.header.tick < ticks).copied().collect();
    let first_difference = crate::report::first_difference(&logged, &replayed).or_else(|| {
        (logged.len() < replayed.len()).then(|| {
            let tick = logged.len() as u64;
            (tick, format!("the log has no truth of tick {tick} (dropped by the monitor)"))
        })
    });
    Ok(Replay {
        ticks,
        truth_digest: plant.truth_digest().hex(),
        flight_digest: report.plant.as_ref().map(|p| p.truth_digest.clone()),
        first_difference,
        short,
    })
}

/// How many ticks the log lets us replay: the flight's, unless the log ends earlier (partial)
/// or lacks the thrusts of a tick (a `sensors` sample the monitor dropped).
fn replayable_ticks(log: &FlightRecord, flight_ticks: Option<u64>) -> (u64, Option<String>) {
    let logged_ticks = log.truth.iter().map(|t| t.header.tick + 1).max().unwrap_or(0);
    let mut ticks = flight_ticks.unwrap_or(logged_ticks).min(logged_ticks);
    let mut short = match (&log.partial, flight_ticks) {
        (Some(partial), _) => Some(format!("the log ends at tick {} ({})", ticks.saturating_sub(1), partial.why)),
        (None, None) => Some(format!("the plant gave no report; the log holds {logged_ticks} ticks")),
        (None, Some(flown)) if logged_ticks < flown => Some(format!("the log holds {logged_ticks} of the {flown} ticks flown")),
        _ => None,
    };
    // sensors[k+1] carries the thrusts over step k: each tick but the last needs its successor's.
    let mut present = vec![false; ticks as usize + 1];
    for s in &log.sensors {
        if let Some(slot) = present.get_mut(s.header.tick as usize) {
            *slot = true;
        }
    }
    if let Some(k) = (1..ticks).find(|&k| !present[k as usize]) {
        short = Some(format!("the log lacks sensors[{k}] (the monitor dropped it), which holds the thrusts over tick {}", k - 1));
        ticks = k;
    }
    (ticks, short)
}

/// The thrusts applied over each tick k < `ticks` - 1, from `sensors[k+1]`.
fn applied_thrusts(log: &FlightRecord, ticks: u64) -> Vec<[f64; 4]> {
    let mut applied = vec![[0.0; 4]; ticks as usize];
    for s in &log.sensors {
        if let Some(k) = s.header.tick.checked_sub(1).filter(|k| *k < ticks) {
            applied[k as usize] = s.applied_thrusts.to_array();
        }
    }
    applied
}
