//! The plant process: it owns time and the physical truth. The runtime's plant loop
//! ([`runtime::plant_loop`]) runs each tick — the supervisor's requests, the clock, collecting
//! the commands until the deadline (or, in lockstep, until the active one is there), a due
//! switch, what to apply (the active command, a held one, the standby's after a failover, or
//! the safe command), the acknowledgements and counters — around Kestrel's quadrotor, which
//! samples and publishes `truth[k]` with `sensors[k]` and applies the command over the step.
//! The digests of everything it publishes and applies are its own, so that no slow reader can
//! change them.

use controller::wire::{CommandMessage, Sensors};
use plant::StepSample;
use runtime::channel::{Delivery, Sender};
use runtime::inbox::{Inbox, Refusals, SwapDecision};
use runtime::pipeline::{PlantEndpoint, FIRST_GENERATION};
use runtime::placement::Granted;
use runtime::plant_loop::{LoopCounts, PlantLoop, PlantModel, SampleOf, Sampled};
use runtime::protocol::ControlRequest;
use runtime::role::{RoleArgs, RoleError};
use runtime::wire::{Flag, Header, SequenceCounts};
use serde::{Deserialize, Serialize};

use super::RoleProcessError;
use crate::channels::{Truth, TRUTH};
use crate::config::Config;
use crate::held_command;
use crate::inprocess::{Divergence, SimulatedPlant};
use crate::metrics::tracking_errors;

mod args;
mod played;

pub use args::{PlantArgs, Play, ScheduledSwitch};
use played::Played;

pub use runtime::plant_loop::Failover;

/// What the plant process reports at the end of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantReport {
    /// Ticks applied.
    pub ticks: u64,
    /// The digest of every truth sample published.
    pub truth_digest: String,
    /// The digest of every command applied.
    pub command_digest: String,
    /// Why and when the run stopped early, if it diverged.
    pub divergence: Option<Divergence>,
    /// Realtime: ticks whose command was not there by the budget (the last one was held).
    pub misses: u64,
    /// Misses whose plant wake-up was already later than the budget.
    pub platform_misses: u64,
    /// Every other miss.
    pub runtime_misses: u64,
    /// Commands refused at the plant, never applied.
    pub refused: Refusals,
    /// The active generation's commands that were not of the current tick.
    #[serde(flatten)]
    pub sequence: SequenceCounts,
    /// The supervisor asked the plant to stop the clock early (Ctrl-C, SIGTERM, a dead peer).
    pub stopped_early: bool,
    /// Every switch decision, in order.
    pub swaps: Vec<SwapDecision>,
    /// The first failover to a standby, if one happened (every one is acknowledged).
    pub failover: Option<Failover>,
    /// Ticks on which the last command was held after a miss.
    pub held_ticks: u64,
    /// Ticks on which the safe command was applied.
    pub safe_command_ticks: u64,
    /// The first of them.
    pub safe_command_from: Option<u64>,
    /// The last tick applied the safe command: no controller was answering at the end.
    pub ended_on_safe_command: bool,
    /// Pauses held at tick boundaries (`--pause-every`); no tick passes during one.
    #[serde(default)]
    pub pauses: u64,
    /// How long they held in all, s.
    #[serde(default)]
    pub paused_s: f64,
    /// Wall time from the first tick's start to the last tick's end, s, pauses included:
    /// lockstep's rate is `ticks / flown_s` (the process start and the warm-up not counted).
    #[serde(default)]
    pub flown_s: f64,
    /// Its process id.
    pub pid: u32,
}

/// Kestrel's quadrotor as the runtime's plant loop drives it ([`PlantModel`]): the simulator
/// (or a recording played back), the divergence rule, and the `truth` channel it publishes
/// beside `sensors`.
struct Quadrotor {
    truth: Sender<Truth>,
    sim: SimulatedPlant,
    safe_thrusts: [f64; 4],
    last_applied: [f64; 4],
    applied_filter_state: [f64; 4],
    /// The recording played instead of the simulation, if any.
    played: Option<Played>,
}

impl PlantModel for Quadrotor {
    type Sensors = Sensors;
    type Command = CommandMessage;
    type Sample = StepSample;
    type Error = RoleProcessError;

    /// Check the state, draw the tick's sample. None: the state diverged before the tick.
    fn sample(&mut self, tick: u64) -> Result<Option<SampleOf<Self>>, RoleProcessError> {
        let (sample, sensors) = match &mut self.played {
            Some(played) => {
                let Some((sample, _, sensors)) = played.sample(tick) else { return Ok(None) };
                (sample, sensors)
            }
            None => {
                let Some(sample) = self.sim.sample()? else { return Ok(None) };
                let sensors = Sensors {
                    measured: sample.measured.to_array(),
                    applied_thrusts: sample.applied_thrusts,
                    applied_filter_state: self.applied_filter_state,
                };
                (sample, sensors)
            }
        };
        Ok(Some(Sampled { sim_time: sample.time, sample, sensors }))
    }

    /// `truth[k]`, before `sensors[k]`.
    fn publish(&mut self, header: &Header, sample: &StepSample) -> Result<(), RoleProcessError> {
        self.truth.send(*header, Truth::of(sample)).map_err(RoleError::from)?;
        Ok(())
    }

    /// Check the divergence rule against the command, then integrate the step with it.
    fn apply(&mut self, sample: &StepSample, command: &CommandMessage) -> bool {
        if let Some(played) = &mut self.played {
            // Played: the command goes nowhere; the next tick is the recording's.
            played.command_digest.record_command(sample.tick, &command.thrusts);
            self.last_applied = command.thrusts;
            return true;
        }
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

    /// The scenario's end (earlier after a touchdown), or the recording's.
    fn end_tick(&self) -> u64 {
        self.played.as_ref().map_or(self.sim.rules.end_tick(), |p| p.ticks.len() as u64)
    }

    fn stop_sensors(&self) -> (f64, Sensors) {
        (self.sim.plant.time(), Sensors { applied_thrusts: self.last_applied, ..Sensors::default() })
    }

    fn stop(&mut self, header: &Header) -> Result<(), RoleProcessError> {
        self.truth.send(header.with(Flag::Stop), Truth::default()).map_err(RoleError::from)?;
        Ok(())
    }

    fn connect(&mut self) -> Result<(), RoleProcessError> {
        self.truth.update_connections().map_err(RoleError::from)?;
        Ok(())
    }
}

/// The plant role: the runtime's plant loop around Kestrel's quadrotor.
pub struct PlantRole {
    flight: PlantLoop<Sensors, CommandMessage>,
    quadrotor: Quadrotor,
}

impl PlantRole {
    /// Build the plant of the run `args` names and join it; nothing runs yet.
    pub fn new(args: &RoleArgs, plant_args: &PlantArgs) -> Result<Self, RoleProcessError> {
        let config = Config::from_file(&args.config)?;
        let (mut flight, truth) = join_plant_loop(args, plant_args, &config)?;
        let played = plant_args.play.as_ref().map(Played::read).transpose()?;
        if let Some(played) = &played {
            flight.replay_parameters(played.parameters.clone());
        }
        let quadrotor = Quadrotor {
            truth,
            sim: SimulatedPlant::new(&config, &config.scenario())?,
            safe_thrusts: held_command::safe_thrusts(&config),
            last_applied: [0.0; 4],
            applied_filter_state: [0.0; 4],
            played,
        };
        Ok(Self { flight, quadrotor })
    }

    /// Announce what the process was granted, warm the chain up, fly until the end tick, a
    /// stop, or a divergence; the report.
    pub fn run(self, announce: impl FnOnce(&Granted)) -> Result<PlantReport, RoleProcessError> {
        let Self { flight, mut quadrotor } = self;
        let counts = flight.run(&mut quadrotor, announce)?;
        let (truth_digest, command_digest) = match &quadrotor.played {
            Some(played) => (played.truth_digest.hex(), played.command_digest.hex()),
            None => (quadrotor.sim.plant.truth_digest().hex(), quadrotor.sim.plant.command_digest().hex()),
        };
        Ok(PlantReport::of(counts, truth_digest, command_digest, quadrotor.sim.divergence))
    }
}

/// The runtime's plant loop for a plant of Kestrel's flight graph, joined to the run `args`
/// names (its placement taken when it runs): the commands' inbox with the flight's swap and
/// failover rules, `plant_args`' standby and scheduled switches, `--pause-every`; and the writer
/// of `truth`, which the monitor reads beside `sensors`. The built-in plant and a plant program
/// of one's own (`examples/external_plant`) both start here.
pub fn join_plant_loop(
    args: &RoleArgs,
    plant_args: &PlantArgs,
    config: &Config,
) -> Result<(PlantLoop<Sensors, CommandMessage>, Sender<Truth>), RoleProcessError> {
    let period_ns = (config.plant.dt * 1e9).round() as u64;
    let mut endpoint = PlantEndpoint::open(args, period_ns)?;
    endpoint.pause_every(plant_args.pause_every.unwrap_or(0));
    endpoint.paced(plant_args.paced);
    let truth = endpoint.node().sender(&TRUTH, Delivery::of(args.mode)).map_err(RoleError::from)?;
    let mut inbox =
        Inbox::new(FIRST_GENERATION, config.swap.shadow_commands, config.swap.tolerance, CommandMessage::actuators as fn(&_) -> &_);
    inbox.standby = plant_args.standby;
    for switch in &plant_args.switches {
        let request = ControlRequest::swap_at(switch.generation, switch.tick, 0);
        if inbox.schedule(&request, 0).is_err() {
            return Err(RoleError::Schedule { generation: switch.generation, tick: switch.tick }.into());
        }
    }
    Ok((PlantLoop::new(endpoint, inbox, config.failover.misses), truth))
}

impl PlantReport {
    /// The report of a run the plant loop counted, with the plant's own digests (of every truth
    /// sample published, of every command applied) and its divergence.
    pub fn of(counts: LoopCounts, truth_digest: String, command_digest: String, divergence: Option<Divergence>) -> Self {
        Self {
            ticks: counts.ticks,
            truth_digest,
            command_digest,
            divergence,
            misses: counts.misses,
            platform_misses: counts.platform_misses,
            runtime_misses: counts.misses - counts.platform_misses,
            refused: counts.refused,
            sequence: counts.sequence,
            stopped_early: counts.stopped_early,
            swaps: counts.swaps,
            failover: counts.failover,
            held_ticks: counts.held_ticks,
            safe_command_ticks: counts.safe_command_ticks,
            safe_command_from: counts.safe_command_from,
            ended_on_safe_command: counts.ended_on_safe_command,
            pauses: counts.pauses,
            paused_s: counts.paused_s,
            flown_s: counts.flown_s,
            pid: std::process::id(),
        }
    }
}
