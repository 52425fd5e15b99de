//! # A controller of your own, in one file
//!
//! This is the tutorial for bringing a controller to Kestrel. A controller is a process that
//! any supervisor (`kestrel fly`, or `kestrel swap` mid-flight) starts with a few flags of the
//! runtime's protocol appended to the arguments you give it; it joins the flight's shared
//! memory, answers one command for every tick, and ends when the flight does. This one flies
//! Kestrel's own PD law, so its flight is bit for bit a `kestrel fly --controller pd` flight:
//!
//! ```sh
//! cargo build --release
//! kestrel fly --mode lockstep --controller-exec target/release/external_pd --seed 1 --duration 10
//! kestrel fly --mode lockstep --controller pd --seed 1 --duration 10      # the same truth digest
//! kestrel swap --run <run-id> --exec target/release/external_pd           # into a running flight
//! ```
//!
//! It depends on two crates only: `kestrel-runtime`, which speaks the protocol (and knows
//! nothing of quadrotors), and `kestrel-controller`, which holds the messages a quadrotor
//! controller reads and writes and the control math to build one from. Replace the body of
//! `step` below with your law and you have your controller.

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::{Controller, ControllerSetup, LawKind};
use runtime::pipeline::{ControllerEndpoint, ControllerInput};
use runtime::role::RoleArgs;

/// Your controller: whatever state it keeps between ticks. Here, Kestrel's controller carrying
/// the PD law: references, outer loop, command filters, the law, the mixer and the clamp.
struct ExternalPd {
    controller: Controller,
}

impl ExternalPd {
    /// Build it from the setup file the supervisor hands every controller (`--config`): the
    /// flight's gains, reference, nominal vehicle and control period. The setup also names the
    /// flight's law; this controller flies PD whatever it says.
    fn new(setup: &ControllerSetup) -> Self {
        Self { controller: setup.controller_with(LawKind::Pd) }
    }

    /// One tick: the measured state (`sensors[k]`) and the observer's disturbance estimate
    /// (`estimate[k]`) in, a command out. Pure computation: no I/O, no allocation, no clock.
    fn step(&mut self, input: &ControllerInput<Sensors, Estimate>) -> CommandMessage {
        // A controller that is not yet the one the plant applies — a shadow waiting for its
        // switch, or a standby — adopts the state of the command that was applied, carried in
        // the sensors, so that whenever it takes over it starts exactly where the controller it
        // replaces stood. (Tick 0 follows no command: every controller starts at rest.)
        if input.following && input.header.tick > 0 {
            self.controller.set_shared_state(&input.sensors.applied_shared_state());
        }
        // The reference is a function of the simulated time, which every message carries.
        let command = self.controller.step(input.header.sim_time, &input.sensors.state(), &input.estimate.disturbance);
        // The command carries the thrusts, the references they track (the monitor scores
        // those), and the state a successor would adopt.
        CommandMessage::from_command(&command, &self.controller.shared_state())
    }
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // The supervisor shows a role's stderr; one line says what went wrong.
            eprintln!("external_pd: {error}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    // 1. Signals belong to the supervisor, which stops the flight through shared memory; and a
    //    controller dies with its supervisor instead of outliving it.
    runtime::role::prepare_role_process();

    // 2. The protocol's flags (run id, mode, wait strategy, setup file, placement, generation,
    //    whether it follows). Anything else on the command line is this program's own.
    let (args, own_arguments) = RoleArgs::from_env()?;
    if let Some(unknown) = own_arguments.first() {
        return Err(format!("unexpected argument {unknown:?}: external_pd takes none of its own").into());
    }

    // 3. Build the controller before joining: nothing slow may happen once the flight counts on
    //    this process.
    let setup = ControllerSetup::from_file(&args.config)?;
    let mut pd = ExternalPd::new(&setup);

    // 4. Join the flight's shared memory as this generation's controller. The endpoint speaks
    //    the protocol: it waits for estimate[k] and finds sensors[k], answers the warm-up rounds
    //    before the clock starts, knows when this generation leads or follows, and stops on the
    //    plant's STOP or when the supervisor retires it.
    let mut endpoint = ControllerEndpoint::<Sensors, Estimate, CommandMessage>::open(&args)?;

    // 5. Take the core and priority the supervisor asked for, then say `ready`: the supervisor
    //    waits for that line (10 s at most) before it goes on.
    endpoint.ready();

    // 6. The loop: one command for every tick, published with this generation. The plant
    //    applies it if it arrives by the tick's deadline (0.8 ms after the tick at 1 kHz) and
    //    this generation is the active one; otherwise it is a shadow's, compared with the active
    //    one's until a switch.
    while let Some(input) = endpoint.next_tick()? {
        let command = pd.step(&input);
        endpoint.publish(&input, command)?;
    }

    // 7. The end: the final report (inputs that were not of the expected tick) goes to the
    //    supervisor's report.json.
    endpoint.finish();
    Ok(())
}
