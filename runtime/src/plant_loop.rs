//! The plant's loop, for any plant (docs/architecture.md §4, §7): the runtime owns the tick. A
//! plant — Kestrel's quadrotor simulator, a recording played back, another simulator, a hardware
//! driver — implements [`PlantModel`]: draw a tick's sample, publish what it publishes besides
//! `sensors`, apply a command over the step, and say what its start and its safe command are.
//! [`PlantLoop`] does the rest around it, the same for every plant: the supervisor's requests,
//! the clock and the deadline, collecting the commands, switches, what to apply (the active
//! command, the standby's after a failover, the held one after a miss, the safe command after
//! too many — [`HeldCommand`]), the acknowledgements, the miss and hold counters, pauses, and
//! the STOP.

use std::fmt::Debug;

use bytemuck::Pod;
use serde::{Deserialize, Serialize};

use crate::clock::monotonic_ns;
use crate::inbox::{Inbox, Refusals, Resolution, SwapDecision};
use crate::pipeline::{PlantEndpoint, Wake};
use crate::placement::Granted;
use crate::protocol::{AckKind, ControlAck};
use crate::role::RoleError;
use crate::wire::{Flag, Header, SequenceCounts};

/// A plant, as the runtime's plant loop drives it. Its calls are on the real-time path (all but
/// the two of the STOP): they must not block, allocate or make a system call but their own
/// publishing.
pub trait PlantModel {
    /// What it publishes on `sensors` at each tick.
    type Sensors: Pod + Debug;
    /// What controllers send it.
    type Command: Pod + Debug + Default;
    /// What it keeps of a tick between its sample and its apply.
    type Sample;
    /// Its errors (the protocol's among them).
    type Error: From<RoleError>;

    /// Tick `tick`'s sample; None: the run ends before this tick (it diverged, a recording ran
    /// out).
    fn sample(&mut self, tick: u64) -> Result<Option<SampleOf<Self>>, Self::Error>;
    /// Publish what it publishes besides `sensors` (Kestrel's quadrotor: `truth`), under the
    /// tick's `header`; called before the sensors go out.
    fn publish(&mut self, header: &Header, sample: &Self::Sample) -> Result<(), Self::Error>;
    /// Apply `command` over the step. False: the run ends here (it diverged).
    fn apply(&mut self, sample: &Self::Sample, command: &Self::Command) -> bool;
    /// What is held before any command came: the plant as it started (hover).
    fn start_command(&self, sample: &Self::Sample) -> Self::Command;
    /// The safe command, `last` the last command applied (None before any).
    fn safe_command(&self, last: Option<&Self::Command>) -> Self::Command;
    /// The tick the run ends at (it may come earlier as it flies: a touchdown).
    fn end_tick(&self) -> u64;
    /// The simulated time at the end, and what goes out on `sensors` with the STOP.
    fn stop_sensors(&self) -> (f64, Self::Sensors);
    /// After the STOP went out on `sensors` under `header`: the STOP of its own channels.
    fn stop(&mut self, header: &Header) -> Result<(), Self::Error>;
    /// Connect what it publishes besides `sensors` to every reader there is (Kestrel's
    /// quadrotor: `truth`, which the monitor reads): called once, when every process of the
    /// start-up is ready and before the warm-up, so that tick 0 maps no one's memory. Not on
    /// the real-time path. A plant with no channels of its own has nothing to do.
    fn connect(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A tick's sample as a [`PlantModel`] draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampled<T, S> {
    /// What the plant keeps of the tick until it applies its command.
    pub sample: T,
    /// The tick's simulated time, s.
    pub sim_time: f64,
    /// What goes out on `sensors`.
    pub sensors: S,
}

/// The [`Sampled`] of a [`PlantModel`].
pub type SampleOf<P> = Sampled<<P as PlantModel>::Sample, <P as PlantModel>::Sensors>;

/// How a tick's applied command came to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// The command of this generation, on time (or failed over to).
    Served(u64),
    /// No command on time: the previous one held.
    Held,
    /// No command on time after the allowed misses, no standby: the safe command.
    Safe,
}

/// What the plant applies when no command came on time (docs/architecture.md §7): the last one
/// applied, held; or, once the safe-command rule has fired, the safe command, until a command
/// is applied again. One definition for the plant loop, which decides it as it flies, and a
/// replay, which decides it again from the record.
#[derive(Debug, Clone)]
pub struct HeldCommand<C> {
    last: Option<C>,
    on_safe_command: bool,
}

/// What flies over a tick that had no command on time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Missed<C> {
    /// What flies.
    pub command: C,
    /// [`Applied::Held`] or [`Applied::Safe`].
    pub how: Applied,
    /// The safe command begins at this tick (the plant acknowledges it).
    pub safe_begins: bool,
}

impl<C: Copy> Default for HeldCommand<C> {
    fn default() -> Self {
        Self { last: None, on_safe_command: false }
    }
}

impl<C: Copy> HeldCommand<C> {
    /// A command applied on time or failed over to: it is what flies, it is held from now on,
    /// and it ends the safe command.
    pub fn served(&mut self, command: C) -> C {
        self.on_safe_command = false;
        self.last = Some(command);
        command
    }

    /// A tick with no command on time. `safe_due`: the safe-command rule fired at it (more than
    /// M misses in a row and no standby, [`crate::inbox::Inbox::resolve`]). Before any command,
    /// `start` is held. Once on the safe command (`safe`, from the last command applied), it
    /// stays until a command is applied again: a held tick after it (a standby that answered
    /// while the active one still misses) does not bring back the command it replaced.
    pub fn missed(&mut self, safe_due: bool, start: impl FnOnce() -> C, safe: impl FnOnce(Option<&C>) -> C) -> Missed<C> {
        if safe_due || self.on_safe_command {
            let safe_begins = !self.on_safe_command;
            self.on_safe_command = true;
            return Missed { command: safe(self.last.as_ref()), how: Applied::Safe, safe_begins };
        }
        Missed { command: self.last.unwrap_or_else(start), how: Applied::Held, safe_begins: false }
    }

    /// The last command applied, if any was.
    pub fn last(&self) -> Option<&C> {
        self.last.as_ref()
    }

    /// Whether the safe command is flying.
    pub fn on_safe_command(&self) -> bool {
        self.on_safe_command
    }
}

/// The first failover of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Failover {
    /// The tick from which the standby was active.
    pub tick: u64,
    /// The standby's generation.
    pub generation: u64,
}

/// What the plant loop counts over a run, for the plant's report.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoopCounts {
    /// Ticks applied.
    pub ticks: u64,
    /// Ticks whose command was not there by the budget.
    pub misses: u64,
    /// Misses whose plant wake-up was already later than the budget.
    pub platform_misses: u64,
    /// Commands refused, never applied.
    pub refused: Refusals,
    /// The active generation's commands that were not of the current tick.
    pub sequence: SequenceCounts,
    /// The supervisor asked the plant to stop the clock early.
    pub stopped_early: bool,
    /// Every switch decision, in order (at most [`MAX_SWAPS`]).
    pub swaps: Vec<SwapDecision>,
    /// The first failover to a standby.
    pub failover: Option<Failover>,
    /// Ticks on which the last command was held after a miss.
    pub held_ticks: u64,
    /// Ticks on which the safe command was applied.
    pub safe_command_ticks: u64,
    /// The first of them.
    pub safe_command_from: Option<u64>,
    /// The last tick applied the safe command.
    pub ended_on_safe_command: bool,
    /// Pauses held at tick boundaries.
    pub pauses: u64,
    /// How long they held in all, s.
    pub paused_s: f64,
    /// Wall time from the first tick's start to the last tick's end, s, pauses included.
    pub flown_s: f64,
}

/// Swap decisions the counts keep (allocated before the clock starts).
pub const MAX_SWAPS: usize = 64;

/// The loop around a [`PlantModel`]: its endpoint, its inbox of commands, what it holds.
pub struct PlantLoop<S: Pod + Debug, C: Pod + Debug + Default> {
    endpoint: PlantEndpoint<S, C>,
    inbox: Inbox<C>,
    /// `[failover] misses`: M.
    allowed_misses: u64,
    held: HeldCommand<C>,
    previous_receive_ns: u64,
    previous_flags: u64,
    counts: LoopCounts,
}

impl<S: Pod + Debug, C: Pod + Debug + Default> PlantLoop<S, C> {
    /// The loop over `endpoint` (joined, not yet placed) with the commands' `inbox` (its
    /// standby and scheduled switches set) and M = `allowed_misses`.
    pub fn new(endpoint: PlantEndpoint<S, C>, inbox: Inbox<C>, allowed_misses: u64) -> Self {
        let counts = LoopCounts { swaps: Vec::with_capacity(MAX_SWAPS), ..LoopCounts::default() };
        Self { endpoint, inbox, allowed_misses, held: HeldCommand::default(), previous_receive_ns: 0, previous_flags: 0, counts }
    }

    /// [`PlantEndpoint::replay_parameters`]: a recording's parameter sets, acknowledged at
    /// their ticks.
    pub fn replay_parameters(&mut self, acks: Vec<crate::protocol::ControlAck>) {
        self.endpoint.replay_parameters(acks);
    }

    /// Announce what the process was granted, wait for the supervisor's word that the start-up
    /// is ready ([`PlantEndpoint::wait_for_start`]), connect the model's own channels, warm the
    /// chain up, fly `model` until its end tick, a stop, or the end it calls, send the STOP;
    /// what it counted.
    pub fn run<P>(mut self, model: &mut P, announce: impl FnOnce(&Granted)) -> Result<LoopCounts, P::Error>
    where
        P: PlantModel<Sensors = S, Command = C>,
    {
        announce(&self.endpoint.apply_placement());
        if !self.endpoint.wait_for_start()? {
            self.counts.stopped_early = true;
            return self.finish(model, 0);
        }
        model.connect()?;
        if !self.endpoint.warm_up()? {
            self.counts.stopped_early = true;
            return self.finish(model, 0);
        }
        let flying_from_ns = monotonic_ns();
        let mut tick = 0;
        while tick < model.end_tick() {
            // A stop asked for while the last tick waited (lockstep) is among these.
            let mut stop = self.endpoint.take_requests(&mut self.inbox, tick)?.stop;
            stop |= self.endpoint.hold(&mut self.inbox, tick)?.stop;
            self.inbox.begin(tick);
            if stop {
                self.counts.stopped_early = true;
                break;
            }
            let wake = self.endpoint.wake(tick);
            let Some(Sampled { sample, sim_time, sensors }) = model.sample(tick)? else { break };
            let header = Header {
                tick,
                sim_time,
                flags: self.previous_flags,
                scheduled_ns: wake.scheduled_ns,
                wake_ns: wake.wake_ns,
                previous_receive_ns: self.previous_receive_ns,
                ..Header::default()
            };
            model.publish(&header, &sample)?;
            self.endpoint.publish(header, sensors)?;
            self.endpoint.collect(&mut self.inbox, &wake)?;
            if let Some(decision) = self.endpoint.decide(&mut self.inbox, tick)? {
                if self.counts.swaps.len() < MAX_SWAPS {
                    self.counts.swaps.push(decision);
                }
            }
            let receive_ns = monotonic_ns();
            let command = self.resolve(model, &wake, &sample)?;
            if !model.apply(&sample, &command) {
                break;
            }
            // What only the plant knows of command[k] travels in its next message.
            self.previous_receive_ns = receive_ns;
            self.endpoint.end_tick()?;
            tick += 1;
        }
        self.counts.flown_s = (monotonic_ns() - flying_from_ns) as f64 * 1e-9;
        self.finish(model, tick)
    }

    /// What to apply over the step: the active command; the standby's after a failover; on a
    /// miss the held command, or after M misses without a standby the safe command.
    fn resolve<P>(&mut self, model: &P, wake: &Wake, sample: &P::Sample) -> Result<C, RoleError>
    where
        P: PlantModel<Sensors = S, Command = C>,
    {
        let tick = wake.tick;
        let mut flags = 0;
        // After a switch decision the inbox's current command is the chosen one. A plant that
        // woke after the budget gave no controller its chance: that miss is the platform's.
        let command = match self.inbox.resolve(self.allowed_misses, wake.late()) {
            Resolution::Served(command) => self.held.served(command),
            Resolution::FailedOver { command, generation, misses } => {
                // On the M-th consecutive miss, or once the active is reported dead, the standby
                // takes over at once.
                let ack = ControlAck { count: misses, ..ControlAck::new(AckKind::FailedOver, generation, tick) };
                self.endpoint.ack(tick, ack)?;
                self.counts.failover.get_or_insert(Failover { tick, generation });
                self.held.served(command)
            }
            resolution @ (Resolution::Hold | Resolution::Safe) => {
                self.counts.misses += 1;
                flags |= Flag::MissedPrevious as u64;
                if wake.late() {
                    self.counts.platform_misses += 1;
                    flags |= Flag::PlatformMissPrevious as u64;
                }
                let safe_due = matches!(resolution, Resolution::Safe);
                let missed = self.held.missed(safe_due, || model.start_command(sample), |last| model.safe_command(last));
                if missed.safe_begins {
                    let ack = ControlAck { count: self.allowed_misses, ..ControlAck::new(AckKind::SafeCommand, 0, tick) };
                    self.endpoint.ack(tick, ack)?;
                    self.counts.safe_command_from.get_or_insert(tick);
                }
                match missed.how {
                    Applied::Safe => {
                        self.counts.safe_command_ticks += 1;
                        flags |= Flag::SafeCommandPrevious as u64;
                    }
                    _ => self.counts.held_ticks += 1,
                }
                missed.command
            }
        };
        self.previous_flags = flags;
        Ok(command)
    }

    /// Send the STOP down the chain (and on the model's own channels); the counts.
    fn finish<P>(mut self, model: &mut P, tick: u64) -> Result<LoopCounts, P::Error>
    where
        P: PlantModel<Sensors = S, Command = C>,
    {
        let (sim_time, sensors) = model.stop_sensors();
        let stop =
            Header { tick, sim_time, flags: self.previous_flags, previous_receive_ns: self.previous_receive_ns, ..Header::default() };
        self.endpoint.stop(stop, sensors)?;
        model.stop(&stop)?;
        let counts = &mut self.counts;
        counts.refused = self.inbox.refused;
        counts.sequence = self.inbox.sequence;
        counts.ticks = tick;
        counts.ended_on_safe_command = self.held.on_safe_command();
        let (pauses, paused_ns) = self.endpoint.pauses();
        (counts.pauses, counts.paused_s) = (pauses, paused_ns as f64 * 1e-9);
        Ok(self.counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_miss_holds_the_last_command_and_the_safe_command_lasts_until_one_is_applied() {
        let mut held = HeldCommand::<u64>::default();
        assert_eq!(held.missed(false, || 4, |_| 0).command, 4, "before any command, the start");
        held.served(5);
        assert_eq!(held.missed(false, || 4, |_| 0).command, 5, "held");
        let safe = held.missed(true, || 4, |last| last.map_or(0, |l| l + 100));
        assert_eq!((safe.command, safe.how, safe.safe_begins), (105, Applied::Safe, true));
        let still = held.missed(false, || 4, |last| last.map_or(0, |l| l + 100));
        assert_eq!((still.how, still.safe_begins), (Applied::Safe, false), "a held tick after it stays safe");
        held.served(6);
        assert!(!held.on_safe_command());
        assert_eq!(held.missed(false, || 4, |_| 0).how, Applied::Held);
    }
}
