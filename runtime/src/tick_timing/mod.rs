//! The timing of each finished tick from its messages' headers alone (docs/architecture.md §5,
//! "Time, placement and the deadline ledger"): the deadline ledger's stages, each miss's class
//! (platform, host, runtime) with the host noise of the tick's chain from the
//! [`host_noise`](crate::host_noise) probe, the unexplained misses, and the ledger per slice
//! between the plant's pauses. A monitor joins the payloads by tick and hands this the headers;
//! what it does with the payloads (tracking, digests, records) is its own.

use crate::clock::{monotonic_ns, Mode};
use crate::host_noise::{host_time, Gap, HostTime, NoiseProbe, DEFAULT_PERIOD_NS};
use crate::ledger::{Ledger, Stage};
use crate::pipeline::budget_ns;
use crate::placement::RolePlacement;
use crate::wire::{Flag, Header};

mod chain;
mod report;
mod slices;
mod stages;
#[cfg(test)]
mod tests;

pub use chain::{ChainEnd, ChainWindow};
pub use report::{HostNoiseFacts, SliceLedger, UnexplainedMiss};
use slices::Slices;
pub use stages::record_stages;

/// How long a finished tick waits for the host-noise probe to wake after it (a probe starved
/// that long by the pipeline is itself the news: the tick is finished with what it saw).
pub const PROBE_PATIENCE_NS: u64 = 20_000_000;
/// Unexplained runtime misses the report lists one by one (the count has them all).
pub const UNEXPLAINED_LISTED: usize = 1000;

/// The headers of one tick's chain as the monitor joined them: `None` where the message never
/// came (`command`: the active generation's).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TickHeaders {
    /// The tick.
    pub tick: u64,
    /// Of `sensors[k]`.
    pub sensors: Option<Header>,
    /// Of `estimate[k]`.
    pub estimate: Option<Header>,
    /// Of the active generation's `command[k]`.
    pub command: Option<Header>,
}

/// What [`TickTiming::finish_tick`] found of a tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TickOutcome {
    /// Its command missed its deadline.
    pub missed: bool,
    /// Its plant woke after the budget (its miss, if any, is the platform's).
    pub platform_miss: bool,
    /// Its miss is the host's.
    pub host_miss: bool,
}

/// A flight's timing as [`TickTiming::end`] leaves it, for the report.
#[derive(Debug)]
pub struct TimingSummary {
    /// The deadline ledger of every finished tick.
    pub ledger: Ledger,
    /// Ticks whose command missed its deadline.
    pub misses: u64,
    /// Of them, the platform's.
    pub platform_misses: u64,
    /// The host's.
    pub host_misses: u64,
    /// The others: the graph's own (unexplained).
    pub runtime_misses: u64,
    /// The first [`UNEXPLAINED_LISTED`] runtime misses, with their chains.
    pub unexplained: Vec<UnexplainedMiss>,
    /// Whether host noise was measured, and how (with the gaps the probe lost).
    pub host_noise: HostNoiseFacts,
    /// Ticks of every miss, in order.
    pub miss_ticks: Vec<u64>,
    /// The ledger of each slice between the plant's pauses, in tick order.
    pub slices: Vec<SliceLedger>,
}

/// The timing a monitor keeps over a flight: the ledger, the misses by class, the host-noise
/// probe and the gaps later ticks may still need, the budget, the last chain's window, and the
/// slices.
pub struct TickTiming {
    ledger: Ledger,
    misses: u64,
    platform_misses: u64,
    host_misses: u64,
    unexplained: Vec<UnexplainedMiss>,
    miss_ticks: Vec<u64>,
    /// The host-noise probe on the plant's core, where it runs, and the gaps it handed over
    /// that later ticks may still need.
    probe: Option<NoiseProbe>,
    gaps: Vec<Gap>,
    host_noise: HostNoiseFacts,
    /// The budget B of a tick (docs/architecture.md §5).
    budget_ns: u64,
    /// The window of the last finished tick's chain ([`ChainWindow::after`]).
    previous_chain: (u64, u64),
    /// The ledger by slice between the plant's pauses.
    slices: Slices,
}

impl Default for TickTiming {
    fn default() -> Self {
        Self::new()
    }
}

impl TickTiming {
    /// No tick yet, no probe, a budget of 0 until [`TickTiming::start_probe`].
    pub fn new() -> Self {
        Self {
            ledger: Ledger::new(),
            misses: 0,
            platform_misses: 0,
            host_misses: 0,
            unexplained: Vec::new(),
            miss_ticks: Vec::with_capacity(1024),
            probe: None,
            gaps: Vec::with_capacity(4096),
            host_noise: HostNoiseFacts::default(),
            budget_ns: 0,
            previous_chain: (0, 0),
            slices: Slices::new(),
        }
    }

    /// Start the host-noise probe where it can measure (docs/architecture.md §5): a realtime
    /// flight whose pipeline runs under SCHED_FIFO (`probe`: the core and priority the
    /// supervisor chose for it). Otherwise say why not. The budget is that of a tick of
    /// `period_ns`.
    pub fn start_probe(&mut self, mode: Mode, probe: Option<&RolePlacement>, period_ns: u64) {
        let why_not = match (mode, probe) {
            (Mode::Lockstep, _) => Some("a lockstep flight keeps no wall-clock deadline".to_string()),
            (_, None) => Some("the plant is not pinned under SCHED_FIFO below priority 99".to_string()),
            (_, Some(placement)) => match placement.core {
                None => Some("the plant is not pinned to a core".to_string()),
                Some(core) => match NoiseProbe::start(core, placement.priority, DEFAULT_PERIOD_NS) {
                    Ok(started) => {
                        self.probe = Some(started);
                        self.host_noise.placement = Some(format!("core {core}, {}", placement.priority));
                        self.host_noise.period_ns = DEFAULT_PERIOD_NS;
                        None
                    }
                    Err(error) => Some(error.to_string()),
                },
            },
        };
        self.budget_ns = budget_ns(period_ns);
        self.host_noise.measured = why_not.is_none();
        self.host_noise.why_not = why_not;
    }

    /// The budget B of a tick.
    pub fn budget_ns(&self) -> u64 {
        self.budget_ns
    }

    /// The deadline ledger (its current tick: the last one finished).
    pub fn ledger(&self) -> &Ledger {
        &self.ledger
    }

    /// Ticks whose command missed its deadline so far.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// Of them, the platform's.
    pub fn platform_misses(&self) -> u64 {
        self.platform_misses
    }

    /// The host's.
    pub fn host_misses(&self) -> u64 {
        self.host_misses
    }

    /// The others: the graph's own.
    pub fn runtime_misses(&self) -> u64 {
        self.misses - self.platform_misses - self.host_misses
    }

    /// The plant paused before `tick` (its `Paused` acknowledgement).
    pub fn paused(&mut self, tick: u64) {
        self.slices.paused(tick);
    }

    /// Whether a tick whose chain ends at `chain` must wait for the probe: the probe has not
    /// yet woken after the tick's chain, and it is not long overdue ([`PROBE_PATIENCE_NS`]).
    pub fn waits_for_probe(&self, chain: impl FnOnce() -> Option<ChainEnd>) -> bool {
        let (Some(probe), Some(chain)) = (&self.probe, chain()) else { return false };
        probe.seen_until() < chain.end_ns && monotonic_ns() < chain.end_ns + PROBE_PATIENCE_NS
    }

    /// Tick `tick` is finished: `next` is the header of `sensors[k+1]` (or of the STOP), which
    /// carries its miss flags and the plant's receive of its command, and `chain` where its
    /// chain ended ([`ChainEnd::of`]; `None` when its sensors never came). Its stages go into
    /// the ledger, its host noise is measured over its chain's window, and a miss is counted by
    /// class (an unexplained one listed); the ledger's current tick is then this one's.
    pub fn finish_tick(&mut self, tick: &TickHeaders, next: &Header, chain: Option<ChainEnd>) -> TickOutcome {
        let k = tick.tick;
        let missed = next.has(Flag::MissedPrevious);
        let platform = next.has(Flag::PlatformMissPrevious);
        self.ledger.begin_tick();
        if missed {
            self.misses += 1;
            self.miss_ticks.push(k);
        }
        let before_pause = self.slices.starts.contains(&(k + 1));
        record_stages(&mut self.ledger, tick, next, missed, before_pause);
        let window = chain.map(|chain| self.chain_window(chain));
        let host_noise = window.as_ref().and_then(|w| self.host_noise_in(w));
        if let Some(time) = host_noise {
            self.ledger.record_duration(Stage::HostNoise, time.seen_ns);
        }
        let host_miss =
            missed && !platform && window.as_ref().zip(host_noise).is_some_and(|(w, noise)| self.explained_by_host(tick, w, noise));
        if missed {
            self.classify_miss(tick, platform, host_miss, host_noise);
        }
        self.slices.finished(k, self.ledger.this_tick(), missed, platform, host_miss);
        TickOutcome { missed, platform_miss: platform, host_miss }
    }

    /// The window of a tick whose chain is `chain` as the host noise is measured over
    /// (docs/architecture.md §5): from its scheduled wake-up — or, when the previous tick's
    /// chain was still running then, from where that one's began (the roles take ticks in
    /// order, so a tick queued behind a late one is late for the same cause) — to its end.
    fn chain_window(&mut self, chain: ChainEnd) -> ChainWindow {
        let window = ChainWindow::after(self.previous_chain, chain);
        self.previous_chain = (window.start_ns, window.end_ns);
        window
    }

    /// The host noise within `window`: the probe's gaps there. None where no probe runs.
    fn host_noise_in(&mut self, window: &ChainWindow) -> Option<HostTime> {
        let probe = self.probe.as_ref()?;
        probe.take(&mut self.gaps);
        let time = host_time(&self.gaps, (window.start_ns, window.end_ns));
        // Ticks finish in order and their windows start no earlier: gaps ended before this one
        // are done with.
        let done = self.gaps.partition_point(|g| g.to_ns <= window.start_ns);
        self.gaps.drain(..done);
        Some(time)
    }

    /// A miss is the host's when the chain, less the time the host held the core, would have
    /// met the deadline: the chain's end was measured (a command of the active generation came,
    /// for this tick or a later one), and the chain's own time — its window less the most the
    /// host can have held the core in it — fits between the window's start and the deadline.
    /// What is left unexplained is then the graph's own beyond doubt.
    fn explained_by_host(&self, tick: &TickHeaders, window: &ChainWindow, noise: HostTime) -> bool {
        let Some(sensors) = tick.sensors else { return false };
        window.explained_by_host(sensors.scheduled_ns + self.budget_ns, noise.at_most_ns(self.host_noise.period_ns))
    }

    /// Count a miss by kind; an unexplained one is listed with its chain.
    fn classify_miss(&mut self, tick: &TickHeaders, platform: bool, host: bool, host_noise: Option<HostTime>) {
        if platform {
            self.platform_misses += 1;
        } else if host {
            self.host_misses += 1;
        } else if self.unexplained.len() < UNEXPLAINED_LISTED {
            let at = |stage: Stage| self.ledger.this_tick()[stage.index()];
            let published = match (tick.sensors, tick.command) {
                (Some(s), Some(c)) => c.publish_ns.saturating_sub(s.scheduled_ns),
                _ => 0,
            };
            self.unexplained.push(UnexplainedMiss {
                tick: tick.tick,
                plant_wake_lateness_ns: at(Stage::PlantWakeLateness),
                stage_plant_ns: at(Stage::StagePlant),
                hop_plant_to_observer_ns: at(Stage::HopPlantToObserver),
                stage_observer_ns: at(Stage::StageObserver),
                hop_observer_to_controller_ns: at(Stage::HopObserverToController),
                stage_controller_ns: at(Stage::StageController),
                command_published_after_ns: published,
                host_noise_ns: host_noise.map_or(0, |t| t.seen_ns),
            });
        }
    }

    /// The flight is over: the last slice is closed, and the timing is given for the report.
    pub fn end(mut self) -> TimingSummary {
        self.slices.close();
        TimingSummary {
            runtime_misses: self.runtime_misses(),
            misses: self.misses,
            platform_misses: self.platform_misses,
            host_misses: self.host_misses,
            unexplained: self.unexplained,
            host_noise: HostNoiseFacts { lost_gaps: self.probe.as_ref().map_or(0, NoiseProbe::lost), ..self.host_noise },
            miss_ticks: self.miss_ticks,
            slices: self.slices.done,
            ledger: self.ledger,
        }
    }
}
