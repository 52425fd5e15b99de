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
    /// The shared state (`CommandMessage::filter_state`) of the command applied over the
    /// previous step: what a shadow or standby controller adopts before each step, so that it
    /// stands exactly where the controller the plant follows stands (ARCHITECTURE 6).
    pub applied_filter_state: [f64; 4],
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

/// A controller's shared state from its fixed-size snapshot (`filter_state`,
/// `applied_filter_state`): roll filter x, x', pitch filter x, x'.
pub fn shared_state_of(f: &[f64; 4]) -> controller::SharedState {
    controller::SharedState { roll_filter: [f[0], f[1]], pitch_filter: [f[2], f[3]] }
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
        shared_state_of(&self.filter_state)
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
    /// `generation` is the standby from now on (a replacement brought up by `--restart`).
    pub const SET_STANDBY: u64 = 4;
    /// The supervisor saw the controller of `generation` exit: if it is the active one, the
    /// plant fails over to the standby at the first tick the standby's command is on time,
    /// rather than after M misses (ARCHITECTURE 6: "misses M consecutive deadlines or its
    /// process dies").
    pub const CONTROLLER_DIED: u64 = 5;
    /// `SWAP_AT` with this tick: switch as soon as the shadow is ready (ARCHITECTURE 6, step
    /// 2): once it has sent N consecutive on-time commands the plant names a switch tick
    /// [`Control::SWAP_LEAD`] ticks ahead; a shadow not ready within `count` ticks (0:
    /// [`Control::READY_WITHIN`]) is rolled back. A request sent at any moment, lockstep
    /// included, so never names a tick already gone.
    pub const AS_SOON_AS_READY: u64 = 0;
    /// Ticks between the shadow becoming ready and the switch ("a few ticks ahead").
    pub const SWAP_LEAD: u64 = 5;
    /// Ticks an as-soon-as-ready shadow gets to become ready by default.
    pub const READY_WITHIN: u64 = 5000;
    /// Ack: the swap to `generation` is scheduled at `tick`.
    pub const SCHEDULED: u64 = 9;
    /// Ack: `generation` is active from `tick`.
    pub const SWAPPED: u64 = 10;
    /// Ack: at `tick` the shadow `generation` had too few consecutive on-time commands.
    pub const ROLLED_BACK_NOT_READY: u64 = 11;
    /// Ack: at `tick` the shadow `generation` disagreed beyond the tolerance.
    pub const ROLLED_BACK_DISAGREED: u64 = 12;
    /// Ack: at `tick` the shadow `generation` sent a non-finite command.
    pub const ROLLED_BACK_NON_FINITE: u64 = 13;
    /// Ack: the active controller missed `count` consecutive deadlines (fewer than M when the
    /// supervisor reported it dead); the standby `generation` is active from `tick`.
    pub const FAILED_OVER: u64 = 20;
    /// Ack: the active controller missed more than allowed and there is no standby: the safe
    /// command is applied from `tick`.
    pub const SAFE_COMMAND: u64 = 21;
    /// Ack: `generation` is the standby from `tick`.
    pub const STANDBY_SET: u64 = 22;
    /// Ack: the request for `generation` was refused (another swap is pending at that tick, or
    /// too many are pending); nothing changed.
    pub const REFUSED: u64 = 23;
}

const ARGUMENT_SEPARATOR: &str = "\u{1f}";

/// Bytes of a path or an argument list in a swap request.
pub const SWAP_TEXT: usize = 4096;

/// `swap_request` (`kestrel swap` to the supervisor of a running flight): which controller to
/// bring in. Text travels NUL-terminated in fixed arrays, as
/// every message here is fixed-size.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.SwapRequest")]
pub struct SwapRequest {
    /// Chosen by the requester; every reply carries it.
    pub request_id: u64,
    /// `LawKind` as `SwapRequest::law_code` writes it; 0 for an external executable.
    pub law: u64,
    /// A configuration file whose `[controller]` table the new controller uses ("" for the
    /// flight's own).
    pub config: [u8; SWAP_TEXT],
    /// An external controller: the executable and its arguments, separated by U+001F (the
    /// ASCII unit separator, which no argument may contain).
    pub exec: [u8; SWAP_TEXT],
}

/// `swap_reply` (supervisor to `kestrel swap`): what became of a request, in order: `SCHEDULED`,
/// then the outcome (a `Control` ack kind), or [`SwapReply::FAILED_TO_START`] or `REFUSED`.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel.SwapReply")]
pub struct SwapReply {
    pub request_id: u64,
    pub kind: u64,
    pub generation: u64,
    pub tick: u64,
    /// The largest command difference over the shadow window, N.
    pub value: f64,
    /// Why, in words, for a failure.
    pub message: [u8; 512],
}

impl SwapReply {
    /// The new controller never confirmed it was ready: nothing changed.
    pub const FAILED_TO_START: u64 = 30;

    pub fn new(request_id: u64, kind: u64, generation: u64, tick: u64, value: f64, message: &str) -> Self {
        let mut reply = Self { request_id, kind, generation, tick, value, message: [0; 512] };
        write_text(&mut reply.message, message.as_bytes());
        reply
    }

    pub fn message(&self) -> String {
        read_text(&self.message)
    }
}

/// Copy `bytes` into a fixed field, cut to fit and NUL-terminated.
pub fn write_text(field: &mut [u8], bytes: &[u8]) {
    let length = bytes.len().min(field.len() - 1);
    field[..length].copy_from_slice(&bytes[..length]);
    field[length..].fill(0);
}

/// The text of a fixed field up to its first NUL.
pub fn read_text(field: &[u8]) -> String {
    let end = field.iter().position(|b| *b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

impl SwapRequest {
    pub fn law_code(law: controller::LawKind) -> u64 {
        controller::LawKind::ALL.iter().position(|l| *l == law).map_or(0, |i| i as u64 + 1)
    }

    pub fn law(&self) -> Option<controller::LawKind> {
        (self.law as usize).checked_sub(1).and_then(|i| controller::LawKind::ALL.get(i).copied())
    }

    /// A request, or None when a text does not fit its field.
    pub fn new(request_id: u64, law: Option<controller::LawKind>, config: &str, exec: &[String]) -> Option<Self> {
        let joined = exec.join(ARGUMENT_SEPARATOR);
        let bad = |a: &String| a.contains('\0') || a.contains(ARGUMENT_SEPARATOR);
        if config.len() >= SWAP_TEXT || joined.len() >= SWAP_TEXT || exec.iter().any(bad) || config.contains('\0') {
            return None;
        }
        let mut request = Self { request_id, law: law.map_or(0, Self::law_code), config: [0; SWAP_TEXT], exec: [0; SWAP_TEXT] };
        write_text(&mut request.config, config.as_bytes());
        write_text(&mut request.exec, joined.as_bytes());
        Some(request)
    }

    pub fn config(&self) -> String {
        read_text(&self.config)
    }

    pub fn exec(&self) -> Vec<String> {
        let text = read_text(&self.exec);
        if text.is_empty() {
            Vec::new()
        } else {
            text.split(ARGUMENT_SEPARATOR).map(String::from).collect()
        }
    }
}
