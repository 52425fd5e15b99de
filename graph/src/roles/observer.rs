//! The observer process: `sensors[k]` in, the disturbance observer stepped, `estimate[k]` out.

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
pub fn run_observer(args: &RoleArgs, announce: impl FnOnce(&Granted)) -> Result<ObserverReport, RoleProcessError> {
    let config = Config::from_file(&args.config)?;
    let mut observer = build_observer(&config);
    let mut endpoint = ObserverEndpoint::<Sensors, Estimate>::open(args)?;
    announce(&endpoint.apply_placement());
    while let Some(input) = endpoint.next_tick()? {
        let disturbance = observer.update(&input.sensors.state(), &input.sensors.applied_thrusts);
        endpoint.publish(&input, Estimate { disturbance })?;
    }
    Ok(ObserverReport { counts: endpoint.finish(), pid: std::process::id() })
}
