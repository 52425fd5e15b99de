//! The header every message carries, and the rule that every message is read by tick
//! (docs/architecture.md, "Channels").
//!
//! The header is an iceoryx2 user header, not part of the payload: the tick, the simulated
//! time, the writer's generation, flags, and the CLOCK_MONOTONIC nanoseconds of the events its
//! writer saw. A process stamps only what it saw; a time only the receiver knows (the plant's
//! receive of command k) travels in the receiver's next message.

use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

/// One flag of [`Header::flags`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Flag {
    /// The run is over; consumers finish and exit. A `sensors` STOP carries the inputs
    /// applied over the last step, with `tick` the number of ticks applied.
    Stop = 1,
    /// On `sensors[k]`: command[k-1] missed its deadline and command[k-2] was held.
    MissedPrevious = 2,
    /// On `sensors[k]`: that miss was a platform miss (the plant woke after the budget).
    PlatformMissPrevious = 4,
    /// A warm-up round before the clock starts: it connects every port and touches every code
    /// path once, so that tick 0 costs what any tick costs. Not part of the run's record.
    Warmup = 8,
    /// On `sensors[k]`: over that miss the plant applied the safe command (no controller
    /// answered and there is no standby), not the held one.
    SafeCommandPrevious = 16,
}

/// The user header of every message.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("kestrel.Header")]
pub struct Header {
    /// The tick k the message belongs to.
    pub tick: u64,
    /// Simulated time of the tick, s.
    pub sim_time: f64,
    /// The writing controller's generation (commands); 0 otherwise.
    pub generation: u64,
    /// A set of [`Flag`]s.
    pub flags: u64,
    /// When the writer should have woken for this tick (the plant's clock; 0 in lockstep).
    pub scheduled_ns: u64,
    /// When the writer woke for this tick.
    pub wake_ns: u64,
    /// When the writer received its inputs.
    pub receive_ns: u64,
    /// When the writer published.
    pub publish_ns: u64,
    /// A time only the receiver of the previous message knows (the plant's receive of
    /// command k-1 travels in sensors k).
    pub previous_receive_ns: u64,
}

impl Header {
    /// Whether `flag` is set.
    pub fn has(&self, flag: Flag) -> bool {
        self.flags & flag as u64 != 0
    }

    /// This header with `flag` set.
    pub fn with(mut self, flag: Flag) -> Self {
        self.flags |= flag as u64;
        self
    }

    /// The header of a warm-up round.
    pub fn warmup(round: u64) -> Self {
        Self { tick: round, ..Self::default() }.with(Flag::Warmup)
    }

    /// A warm-up round's message.
    pub fn is_warmup(&self) -> bool {
        self.has(Flag::Warmup)
    }

    /// The last message of a run.
    pub fn is_stop(&self) -> bool {
        self.has(Flag::Stop)
    }
}

/// Counts of inputs that were not the expected tick: every message is read by tick, and a
/// consumer that sees another tick counts it instead of using it silently.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SequenceCounts {
    /// Ticks skipped.
    pub gaps: u64,
    /// The same tick twice.
    pub duplicates: u64,
    /// A tick older than the one expected.
    pub stale: u64,
}

impl SequenceCounts {
    /// Account `tick` against `expected`; true when it is the expected one.
    pub fn account(&mut self, tick: u64, expected: u64) -> bool {
        if tick == expected {
            true
        } else if tick + 1 == expected {
            self.duplicates += 1;
            false
        } else if tick < expected {
            self.stale += 1;
            false
        } else {
            self.gaps += tick - expected;
            false
        }
    }
}

/// Copy `bytes` into a fixed text field, cut to fit and NUL-terminated.
pub fn write_text(field: &mut [u8], bytes: &[u8]) {
    let length = bytes.len().min(field.len() - 1);
    field[..length].copy_from_slice(&bytes[..length]);
    field[length..].fill(0);
}

/// The text of a fixed field up to its first NUL (invalid UTF-8 replaced).
pub fn read_text(field: &[u8]) -> String {
    let end = field.iter().position(|b| *b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}
