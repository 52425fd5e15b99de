//! # A plant of your own
//!
//! The plant is the process that owns time: it draws each tick's sample, publishes it, and
//! applies the command that comes back. Kestrel's runtime runs the plant's loop around it
//! (`runtime::plant_loop::PlantLoop`: the clock and the deadline, the controllers' commands,
//! swaps, failover, hold and the safe command, the acknowledgements, the deadline ledger's
//! stamps, the STOP); a plant of one's own implements `runtime::plant_loop::PlantModel`. This
//! one wraps Kestrel's own simulator, so its lockstep flight gives the built-in plant's truth
//! digest bit for bit:
//!
//! ```sh
//! cargo build --release
//! kestrel fly --mode lockstep --plant-exec target/release/external_plant --seed 1 --duration 10
//! kestrel fly --mode lockstep --seed 1 --duration 10        # the same truth digest
//! ```
//!
//! A hardware driver or another simulator takes the same route. What it must guarantee: a
//! sample every tick, and `sample` and `apply` that never block (no waiting on a bus without
//! a bound, no allocation, no system call but its own I/O), since they run on the real-time
//! path between the wake-up and the deadline. What the runtime then promises it: the command of
//! the active controller by the deadline, or the held one, or after `[failover] misses` the safe
//! command it defines; swaps and failover between controllers; every tick in the ledger.
//! Kestrel's monitor also reads `truth` (what a simulator knows and a vehicle does not: the
//! disturbance, the true state) to score tracking; a hardware plant publishes its best estimate
//! there.

use controller::wire::{CommandMessage, Sensors};
use graph::channels::Truth;
use graph::inprocess::SimulatedPlant;
use graph::metrics::tracking_errors;
use graph::roles::{join_plant_loop, PlantArgs, PlantReport};
use graph::{held_command, Config};
use plant::StepSample;
use runtime::channel::Sender;
use runtime::plant_loop::{PlantModel, SampleOf, Sampled};
use runtime::role::RoleArgs;
use runtime::wire::{Flag, Header};

/// The plant: Kestrel's simulator under the flight's divergence rule (`SimulatedPlant`), and
/// what it remembers.
struct Simulated {
    truth: Sender<Truth>,
    sim: SimulatedPlant,
    safe_thrusts: [f64; 4],
    last_applied: [f64; 4],
    applied_filter_state: [f64; 4],
}

impl PlantModel for Simulated {
    type Sensors = Sensors;
    type Command = CommandMessage;
    type Sample = StepSample;
    type Error = Box<dyn std::error::Error>;

    fn sample(&mut self, _tick: u64) -> Result<Option<SampleOf<Self>>, Self::Error> {
        let Some(sample) = self.sim.sample()? else { return Ok(None) };
        let sensors = Sensors {
            measured: sample.measured.to_array(),
            applied_thrusts: sample.applied_thrusts,
            applied_filter_state: self.applied_filter_state,
        };
        Ok(Some(Sampled { sim_time: sample.time, sample, sensors }))
    }

    fn publish(&mut self, header: &Header, sample: &StepSample) -> Result<(), Self::Error> {
        self.truth.send(*header, Truth::of(sample))?;
        Ok(())
    }

    fn apply(&mut self, sample: &StepSample, command: &CommandMessage) -> bool {
        let errors = tracking_errors(&sample.truth, &command.to_command());
        let Some(applied) = self.sim.apply(sample, &errors, &command.thrusts) else { return false };
        self.last_applied = applied;
        self.applied_filter_state = command.filter_state;
        true
    }

    fn start_command(&self, sample: &StepSample) -> CommandMessage {
        held_command::start_command(sample.applied_thrusts)
    }

    fn safe_command(&self, last: Option<&CommandMessage>) -> CommandMessage {
        held_command::safe_command(last, self.safe_thrusts)
    }

    fn end_tick(&self) -> u64 {
        self.sim.rules.end_tick()
    }

    fn stop_sensors(&self) -> (f64, Sensors) {
        (self.sim.plant.time(), Sensors { applied_thrusts: self.last_applied, ..Sensors::default() })
    }

    fn stop(&mut self, header: &Header) -> Result<(), Self::Error> {
        self.truth.send(header.with(Flag::Stop), Truth::default())?;
        Ok(())
    }

    fn connect(&mut self) -> Result<(), Self::Error> {
        self.truth.update_connections()?;
        Ok(())
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    runtime::role::prepare_role_process();
    // The protocol's flags, then the plant's own (scheduled switches, the standby's generation).
    let (args, own) = RoleArgs::from_env()?;
    let plant_args = PlantArgs::parse(&own)?;
    if plant_args.play.is_some() {
        return Err("external_plant simulates; it plays no recording (--play)".into());
    }
    let config = Config::from_file(&args.config)?;
    let (flight, truth) = join_plant_loop(&args, &plant_args, &config)?;
    let mut simulated = Simulated {
        truth,
        sim: SimulatedPlant::new(&config, &config.scenario())?,
        safe_thrusts: held_command::safe_thrusts(&config),
        last_applied: [0.0; 4],
        applied_filter_state: [0.0; 4],
    };
    let counts = flight.run(&mut simulated, runtime::role::say_ready)?;
    let plant = &simulated.sim.plant;
    let (truth_digest, command_digest) = (plant.truth_digest().hex(), plant.command_digest().hex());
    runtime::role::say_report(&PlantReport::of(counts, truth_digest, command_digest, simulated.sim.divergence));
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("external_plant: {error}");
            std::process::ExitCode::from(2)
        }
    }
}
