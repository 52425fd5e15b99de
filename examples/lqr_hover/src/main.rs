//! The LQR law of `src/lib.rs` as a controller process: the runtime runs the protocol, Kestrel's
//! controller the pipeline around the law.
//!
//! ```sh
//! cargo build --release
//! kestrel fly --mode lockstep --controller-exec target/release/lqr_hover --seed 1 --duration 10
//! kestrel fly --controller-exec target/release/lqr_hover --controller-arg=--weights --controller-arg=my-weights.toml
//! kestrel swap --run <run-id> --exec target/release/lqr_hover                  # into a running flight
//! kestrel fly --standby-exec target/release/lqr_hover --fault 2s:kill:controller  # as the standby
//! ```

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::{Controller, ControllerSetup};
use lqr_hover::{LqrHover, Weights};
use runtime::pipeline::{run_controller_process, ControllerInput};
use runtime::role::RoleArgs;

/// Before the process joins the flight: the setup file the supervisor hands every controller
/// (reference, nominal vehicle, control period, the pipeline's gains), this program's own
/// `--weights FILE`, and the law's gains solved from them.
fn build(args: &RoleArgs, own: &[String]) -> Result<Controller<LqrHover>, Box<dyn std::error::Error>> {
    let weights = match own {
        [] => Weights::default(),
        [flag, path] if flag == "--weights" => {
            let text = std::fs::read_to_string(path).map_err(|e| format!("--weights {path}: {e}"))?;
            Weights::from_toml(&text).map_err(|e| format!("--weights {path}: {e}"))?
        }
        other => return Err(format!("lqr_hover takes nothing or --weights FILE, not {other:?}").into()),
    };
    let setup = ControllerSetup::from_file(&args.config)?;
    let law = LqrHover::new(&weights, &setup.nominal.params, setup.dt)?;
    Ok(setup.controller_of(law))
}

fn step(controller: &mut Controller<LqrHover>, input: &ControllerInput<Sensors, Estimate>) -> CommandMessage {
    controller.answer(input.header.tick, input.following, input.header.sim_time, &input.sensors, &input.estimate.disturbance)
}

fn main() -> std::process::ExitCode {
    run_controller_process("lqr_hover", build, step)
}
