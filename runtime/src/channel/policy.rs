//! The policies of the ends of a channel: how a writer delivers to a full reader ([`Delivery`],
//! with the blocking writer's back-pressure handler) and how a reader waits ([`WaitStrategy`],
//! [`WaitLimit`]).

use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::declare::MAX_PORTS;

/// How long a blocking writer waits for one reader whose buffer stays full before it gives up
/// on that reader: the sample is dropped for it (it counts the gap), and so is every later one
/// that finds its buffer full, without waiting again. A reader in lockstep takes its samples
/// within milliseconds, even on a loaded machine; one that takes none for this long is stopped,
/// frozen or hung, and must not hold the flight (a retired controller that was frozen, a
/// stopped monitor). The supervisor's stall bound is longer (docs/architecture.md §7).
pub const READER_PATIENCE: Duration = Duration::from_secs(5);

/// Readers a blocking writer remembers having given up on.
const GIVEN_UP_READERS: usize = 2 * MAX_PORTS;

/// The back-pressure rule of a blocking writer: wait for a full reader up to
/// [`READER_PATIENCE`], then drop for it, now and whenever it is full again. Called by iceoryx2
/// only while a reader's buffer is full, so never on a tick that flows.
pub(super) fn patient_backpressure() -> impl Fn(&iceoryx2::port::BackpressureInfo) -> iceoryx2::port::BackpressureAction + Send + 'static {
    use iceoryx2::port::BackpressureAction;
    // The readers given up on, by port id (0: a free slot), and the next slot to fill. `Cell`:
    // the handler is called by this writer's thread only.
    let given_up = std::cell::Cell::new([0u128; GIVEN_UP_READERS]);
    let next = std::cell::Cell::new(0usize);
    move |info| {
        let mut readers = given_up.get();
        if readers.contains(&info.receiver_port_id) {
            return BackpressureAction::DiscardData;
        }
        if info.elapsed_time < READER_PATIENCE {
            return BackpressureAction::Retry;
        }
        readers[next.get()] = info.receiver_port_id;
        given_up.set(readers);
        next.set((next.get() + 1) % GIVEN_UP_READERS);
        BackpressureAction::DiscardData
    }
}

/// What a writer does when a reader's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Wait until the reader takes a sample (lockstep: back-pressure keeps records complete),
    /// for [`READER_PATIENCE`] at most.
    Blocking,
    /// Drop the sample for that reader, who counts the gap (realtime: nobody slows the loop).
    Lossy,
}

impl Delivery {
    /// How the pipeline's writers deliver in `mode`: in lockstep nothing may be lost
    /// (back-pressure), in realtime nobody may slow the loop.
    pub fn of(mode: crate::clock::Mode) -> Self {
        match mode {
            crate::clock::Mode::Realtime => Delivery::Lossy,
            crate::clock::Mode::Lockstep => Delivery::Blocking,
        }
    }
}

/// How a role waits for its input (`[runtime] wait` of a flight's configuration). Measured
/// against each other by `kestrel bench`, which recommends the default (docs/architecture.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Sleep on the channel's doorbell until a writer rings it (the default). The name is the
    /// one it had when the wake-up was iceoryx2's event service; the wait is a wake-up still.
    #[default]
    Event,
    /// Poll the subscriber, yielding the CPU between polls; for the normal scheduler only.
    Busy,
    /// Poll and yield for up to [`HYBRID_SPIN`], then sleep on the doorbell: a hand-off
    /// that comes soon is caught without a wake-up, a long wait costs no CPU. For the normal
    /// scheduler only, as `busy`.
    Hybrid,
}

/// How long a `hybrid` wait polls before it sleeps on the doorbell: about the graph's end-to-end
/// tail on the development machines (p99 150-200 µs), so that the plant's wait for its command
/// and the controller's for its estimate are caught polling, while the observer's wait of most
/// of a period for the next `sensors` sleeps after it.
pub const HYBRID_SPIN: Duration = Duration::from_micros(200);

/// How long a `busy` wait without a limit (the observer's and the controllers' for `sensors`)
/// polls before it sleeps on the doorbell: longer than any period (20 ms at 50 Hz), so a flying
/// graph always polls, while one whose plant pauses or stops (the bench's slices, a stopped
/// process) gives the core back instead of spinning through it.
pub const BUSY_PATIENCE: Duration = Duration::from_millis(100);

impl WaitStrategy {
    /// Every strategy.
    pub const ALL: [WaitStrategy; 3] = [WaitStrategy::Event, WaitStrategy::Busy, WaitStrategy::Hybrid];

    /// What a configuration or a flag may say.
    pub const ALLOWED: &'static str = "\"event\" (sleep until the writer notifies), \"busy\" (poll and yield; under the normal scheduler only) or \"hybrid\" (poll and yield up to 200 µs, then sleep until the writer notifies; under the normal scheduler only)";

    /// "event", "busy" or "hybrid".
    pub fn name(self) -> &'static str {
        match self {
            WaitStrategy::Event => "event",
            WaitStrategy::Busy => "busy",
            WaitStrategy::Hybrid => "hybrid",
        }
    }

    /// The strategy named `text`, if any.
    pub fn parse(text: &str) -> Option<WaitStrategy> {
        Self::ALL.into_iter().find(|s| s.name() == text)
    }

    /// Whether it polls (and so belongs under the normal scheduler).
    pub fn polls(self) -> bool {
        self != WaitStrategy::Event
    }
}

/// How long [`Receiver::wait_for_input`] may wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitLimit {
    /// Until input comes.
    Forever,
    /// At most this long (watchdogs; whole milliseconds at best with events).
    For(Duration),
    /// Until CLOCK_MONOTONIC reaches this, ns (a command deadline).
    UntilNs(u64),
}
