//! The LQR law of `src/lib.rs` as a controller process: the runtime runs the protocol, Kestrel's
//! controller the pipeline around the law.
//!
//! ```sh
//! cargo build --release
//! kestrel fly --mode lockstep --controller-exec target/release/lqr_hover --seed 1 --duration 10
//! kestrel fly --controller-exec target/release/lqr_hover --config my.toml    # its weights: [controller.laws.lqr_hover]
//! kestrel swap --run <run-id> --exec target/release/lqr_hover                  # into a running flight
//! kestrel fly --standby-exec target/release/lqr_hover --fault 2s:kill:controller  # as the standby
//! ```

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::{Controller, ControllerSetup};
use lqr_hover::{LqrHover, Weights};
use runtime::pipeline::{run_controller_process, ControllerInput};
use runtime::role::RoleArgs;

/// Before the process joins the flight: the setup file the supervisor hands every controller
/// (reference, nominal vehicle, control period, the pipeline's gains and this law's own table,
/// `[controller.laws.lqr_hover]`), and the law's gains solved from them.
fn build(args: &RoleArgs, own: &[String]) -> Result<Controller<LqrHover>, Box<dyn std::error::Error>> {
    if !own.is_empty() {
        return Err(format!("lqr_hover takes no arguments of its own (its weights are [controller.laws.lqr_hover]), not {own:?}").into());
    }
    let setup = ControllerSetup::from_file(&args.config)?;
    let weights: Weights = setup.gains.law_gains()?;
    let law = LqrHover::new(&weights, &setup.nominal.params, setup.dt)?;
    Ok(setup.controller_of(law))
}

fn step(controller: &mut Controller<LqrHover>, input: &ControllerInput<Sensors, Estimate>) -> CommandMessage {
    controller.retune(input.parameters.changed, &input.parameters.values);
    controller.answer(input.header.tick, input.following, input.header.sim_time, &input.sensors, &input.estimate.disturbance)
}

fn main() -> std::process::ExitCode {
    run_controller_process("lqr_hover", build, step)
}
