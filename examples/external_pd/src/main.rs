//! # The protocol path, exact
//!
//! A controller process of one's own that flies Kestrel's own PD law, so that its flight is bit
//! for bit a `kestrel fly --controller pd` flight: the proof that a program outside Kestrel,
//! started by the supervisor and speaking the runtime's protocol, flies exactly what the
//! built-in controller flies.
//!
//! ```sh
//! cargo build --release
//! kestrel fly --mode lockstep --controller-exec target/release/external_pd --seed 1 --duration 10
//! kestrel fly --mode lockstep --controller pd --seed 1 --duration 10      # the same truth digest
//! kestrel swap --run <run-id> --exec target/release/external_pd           # into a running flight
//! ```
//!
//! The tutorial for a law of one's own is `examples/lqr_hover`; this is the same program with
//! Kestrel's PD in its place.

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::{Controller, ControllerSetup, LawKind};
use runtime::pipeline::{run_controller_process, ControllerInput};
use runtime::role::RoleArgs;

/// Build the controller from the setup file the supervisor hands every controller (`--config`):
/// the flight's gains, reference, nominal vehicle and control period. The setup also names the
/// flight's law; this controller flies PD whatever it says.
fn build(args: &RoleArgs, own_arguments: &[String]) -> Result<Controller, Box<dyn std::error::Error>> {
    if let Some(unknown) = own_arguments.first() {
        return Err(format!("unexpected argument {unknown:?}: external_pd takes none of its own").into());
    }
    Ok(ControllerSetup::from_file(&args.config)?.controller_with(LawKind::Pd))
}

/// One tick: `sensors[k]` and `estimate[k]` in, the command out (following the applied command
/// first when it is a shadow or a standby).
fn step(controller: &mut Controller, input: &ControllerInput<Sensors, Estimate>) -> CommandMessage {
    controller.retune(input.parameters.changed, &input.parameters.values);
    controller.answer(input.header.tick, input.following, input.header.sim_time, &input.sensors, &input.estimate.disturbance)
}

fn main() -> std::process::ExitCode {
    run_controller_process("external_pd", build, step)
}
