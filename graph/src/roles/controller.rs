//! The built-in controller process: the law its setup names, stepped on `sensors[k]` and
//! `estimate[k]`, its command published with its generation. A shadow or a standby adopts the
//! applied state before each step, so that whenever it takes over it starts exactly where the
//! controller it replaces stands ([`controller::Controller::answer`], which a controller of
//! one's own calls too: `examples/external_pd`, `examples/lqr_hover`).

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::ControllerSetup;
use runtime::pipeline::{ControllerEndpoint, ControllerReport};
use runtime::placement::Granted;
use runtime::role::RoleArgs;

use super::RoleProcessError;

/// The controller role, until the plant's STOP or the supervisor retires it; `announce` is told
/// what the process was granted once its ports exist.
pub fn run_controller(args: &RoleArgs, announce: impl FnOnce(&Granted)) -> Result<ControllerReport, RoleProcessError> {
    let setup = ControllerSetup::from_file(&args.config)?;
    let mut controller = setup.controller();
    let mut endpoint = ControllerEndpoint::<Sensors, Estimate, CommandMessage>::open(args)?;
    announce(&endpoint.apply_placement());
    while let Some(input) = endpoint.next_tick()? {
        controller.retune(input.parameters.changed, &input.parameters.values);
        let command =
            controller.answer(input.header.tick, input.following, input.header.sim_time, &input.sensors, &input.estimate.disturbance);
        endpoint.publish(&input, command)?;
    }
    Ok(endpoint.finish())
}
