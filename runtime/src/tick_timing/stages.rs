//! The deadline ledger's stages of a finished tick from its messages' headers
//! (docs/architecture.md §5).

use super::TickHeaders;
use crate::clock::monotonic_ns;
use crate::ledger::{Ledger, Stage};
use crate::wire::Header;

/// The deadline ledger's stages of a finished tick from its messages' headers
/// (docs/architecture.md §5): the plant's wake-up lateness and stage, each hop and stage down
/// the chain, and — when the command was applied — end to end and data age from the plant's
/// receive stamp in `next` (the header of `sensors[k+1]`); the monitor's lag unless a pause
/// follows the tick (its lag would be the pause's length).
pub fn record_stages(ledger: &mut Ledger, tick: &TickHeaders, next: &Header, missed: bool, before_pause: bool) {
    if let Some(sensors) = &tick.sensors {
        ledger.record(Stage::PlantWakeLateness, sensors.wake_ns, sensors.scheduled_ns);
        ledger.record(Stage::StagePlant, sensors.publish_ns, sensors.wake_ns);
        if !missed {
            ledger.record(Stage::EndToEnd, next.previous_receive_ns, sensors.publish_ns);
            ledger.record(Stage::DataAge, next.previous_receive_ns, sensors.wake_ns);
        }
        if let Some(estimate) = &tick.estimate {
            ledger.record(Stage::HopPlantToObserver, estimate.receive_ns, sensors.publish_ns);
            ledger.record(Stage::StageObserver, estimate.publish_ns, estimate.receive_ns);
            if let Some(command) = &tick.command {
                ledger.record(Stage::HopObserverToController, command.receive_ns, estimate.publish_ns);
            }
        }
    }
    if let Some(command) = &tick.command {
        ledger.record(Stage::StageController, command.publish_ns, command.receive_ns);
        if !missed {
            ledger.record(Stage::HopControllerToPlant, next.previous_receive_ns, command.publish_ns);
        }
    }
    // The tick before a pause is finished only once sensors[k+1] comes after it: its lag
    // would be the pause's length, not the monitor's.
    if !before_pause {
        ledger.record(Stage::MonitorLag, monotonic_ns(), tick.sensors.map_or(0, |h| h.publish_ns));
    }
}
