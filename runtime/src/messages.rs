//! The channel messages of ARCHITECTURE 2: `#[repr(C)]`, fixed size, `ZeroCopySend`, defined
//! once here for every role. Timestamps travel in the user header, never in the payload, so the
//! payloads carry simulated values only.

use iceoryx2::prelude::*;

/// The user header of every message (ARCHITECTURE 2): the tick, the simulated time and the
/// CLOCK_MONOTONIC nanoseconds of the events its writer saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.Header")]
pub struct Header {
    pub tick: u64,
    pub sim_time: f64,
    /// Controller generation (commands), 0 otherwise.
    pub generation: u64,
    /// [`Header::STOP`]: the last message of a run.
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
    /// The run is over; consumers finish and exit. A `sensors` STOP carries the thrusts
    /// applied over the last step, with `tick` the number of ticks applied.
    pub const STOP: u64 = 1;
    /// On `sensors[k]`: command[k-1] missed its deadline and command[k-2] was held.
    pub const MISSED_PREVIOUS: u64 = 2;
    /// On `sensors[k]`: that miss was a platform miss (the plant woke after the budget).
    pub const PLATFORM_MISS_PREVIOUS: u64 = 4;

    /// A warm-up round before the clock starts: it connects every port and touches every code
    /// path once, so that tick 0 costs what any tick costs. Not part of the run's record.
    pub const WARMUP: u64 = 8;

    pub fn is_warmup(&self) -> bool {
        self.flags & Self::WARMUP != 0
    }

    pub fn is_stop(&self) -> bool {
        self.flags & Self::STOP != 0
    }

    pub fn has(&self, flag: u64) -> bool {
        self.flags & flag != 0
    }
}

/// `sensors`: the measured state and the thrusts applied over the previous step.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.Sensors")]
pub struct Sensors {
    /// x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot, psidot.
    pub measured: [f64; 12],
    pub applied_thrusts: [f64; 4],
}

/// `truth`: for the monitor only.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.Truth")]
pub struct Truth {
    pub state: [f64; 12],
    /// d_x, d_y, d_z, d_phi, d_theta, d_psi held over the step that starts now.
    pub disturbance: [f64; 6],
    pub ground_effect: f64,
    pub on_ground: u64,
}

/// `estimate`: d_hat for z, phi, theta, psi.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.Estimate")]
pub struct Estimate {
    pub disturbance: [f64; 4],
}

/// `command`: thrusts and the references they track.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.Command")]
pub struct CommandMessage {
    pub thrusts: [f64; 4],
    pub saturated: u64,
    pub position_reference: [f64; 3],
    pub yaw_reference: f64,
    pub attitude_reference: [f64; 2],
    /// The controller's shared state after this step (roll filter x, x', pitch filter x, x'):
    /// the fixed-size snapshot a shadow controller is brought to the live state with.
    pub filter_state: [f64; 4],
}

impl CommandMessage {
    pub fn from_command(command: &controller::Command, shared: &controller::SharedState) -> Self {
        Self {
            thrusts: command.thrusts,
            saturated: u64::from(command.saturated),
            position_reference: command.position_reference,
            yaw_reference: command.yaw_reference,
            attitude_reference: command.attitude_reference,
            filter_state: [shared.roll_filter[0], shared.roll_filter[1], shared.pitch_filter[0], shared.pitch_filter[1]],
        }
    }

    pub fn shared_state(&self) -> controller::SharedState {
        let f = self.filter_state;
        controller::SharedState { roll_filter: [f[0], f[1]], pitch_filter: [f[2], f[3]] }
    }

    pub fn to_command(&self) -> controller::Command {
        controller::Command {
            thrusts: self.thrusts,
            saturated: self.saturated != 0,
            position_reference: self.position_reference,
            yaw_reference: self.yaw_reference,
            attitude_reference: self.attitude_reference,
        }
    }

    /// Bad commands are refused at the plant (ARCHITECTURE 6).
    pub fn is_finite(&self) -> bool {
        self.thrusts.iter().all(|t| t.is_finite())
    }
}

/// `control` (supervisor to plant and controllers) and `control_ack` (plant to supervisor and
/// monitor): requests and their acknowledgements (ARCHITECTURE 2, 6, 7).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.Control")]
pub struct Control {
    pub kind: u64,
    pub generation: u64,
    pub tick: u64,
    /// SWAPPED / ROLLED_BACK: the largest thrust difference between the generations over the
    /// shadow window, N.
    pub value: f64,
    /// ROLLED_BACK: consecutive on-time shadow commands before the switch tick.
    pub count: u64,
}

impl Control {
    /// Stop the clock: the plant ends the run after the current tick and tells every role.
    pub const STOP: u64 = 1;
    /// Switch to `generation` at `tick` if its shadow is ready then.
    pub const SWAP_AT: u64 = 2;
    /// The controller of `generation` stops cleanly.
    pub const STOP_CONTROLLER: u64 = 3;
    /// Ack: `generation` is active from `tick`.
    pub const SWAPPED: u64 = 10;
    /// Ack: at `tick` the shadow `generation` had too few consecutive on-time commands.
    pub const ROLLED_BACK_NOT_READY: u64 = 11;
    /// Ack: at `tick` the shadow `generation` disagreed beyond the tolerance.
    pub const ROLLED_BACK_DISAGREED: u64 = 12;
    /// Ack: at `tick` the shadow `generation` sent a non-finite command.
    pub const ROLLED_BACK_NON_FINITE: u64 = 13;
    /// Ack: the active controller missed `count` consecutive deadlines; the standby
    /// `generation` is active from `tick`.
    pub const FAILED_OVER: u64 = 20;
    /// Ack: the active controller missed more than allowed and there is no standby: the safe
    /// command is applied from `tick`.
    pub const SAFE_COMMAND: u64 = 21;
}
