//! The observer process: `sensors[k]` in, the disturbance observer stepped, `estimate[k]` out;
//! or, with `--play LOG`, the estimates a flight log recorded (`kestrel replay --open-loop --exec`).

use std::collections::HashMap;
use std::path::Path;

use controller::wire::{Estimate, Sensors};
use runtime::pipeline::ObserverEndpoint;
use runtime::placement::Granted;
use runtime::role::RoleArgs;
use runtime::wire::SequenceCounts;
use serde::{Deserialize, Serialize};

use super::RoleProcessError;
use crate::config::Config;
use crate::inprocess::build_observer;

/// What the observer process reports at its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObserverReport {
    /// Sensors not of the expected tick.
    #[serde(flatten)]
    pub counts: SequenceCounts,
    /// Its process id.
    pub pid: u32,
}

/// The observer role, until the plant's STOP passes through; `announce` is told what the
/// process was granted once its ports exist (`runtime::role::say_ready` in a role process).
pub fn run_observer(args: &RoleArgs, play: Option<&Path>, announce: impl FnOnce(&Granted)) -> Result<ObserverReport, RoleProcessError> {
    let config = Config::from_file(&args.config)?;
    let mut observer = build_observer(&config);
    let played: Option<HashMap<u64, [f64; 4]>> = match play {
        Some(log) => {
            let log = crate::replay::read_each_tick(log).map_err(|e| RoleProcessError::Flag(format!("--play: {e}")))?;
            Some(log.estimate.iter().map(|e| (e.header.tick, e.to_array())).collect())
        }
        None => None,
    };
    let mut endpoint = ObserverEndpoint::<Sensors, Estimate>::open(args)?;
    announce(&endpoint.apply_placement());
    while let Some(input) = endpoint.next_tick()? {
        let disturbance = match &played {
            // A tick the recording has no estimate of gets none a controller could use.
            Some(played) => played.get(&input.header.tick).copied().unwrap_or([f64::NAN; 4]),
            None => observer.update(&input.sensors.state(), &input.sensors.applied_thrusts),
        };
        endpoint.publish(&input, Estimate { disturbance })?;
    }
    Ok(ObserverReport { counts: endpoint.finish(), pid: std::process::id() })
}
