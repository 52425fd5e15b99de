//! The protocol between the supervisor, the plant and the controllers (docs/architecture.md,
//! "Swap and failover", "Lifecycle"): the requests on `control`, the plant's acknowledgements on
//! `control_ack`, and the `swap_request` / `swap_reply` pair through which another program asks
//! a running flight for a new controller. Kinds are enums with names; on the wire they travel
//! as their `u64` codes, and a code that names no kind is an error the reader sees, never a
//! value it guesses.

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use crate::channel::{Channel, MAX_PORTS};
use crate::wire::{read_text, write_text};

/// An enum whose values travel as `u64` codes: the kinds of the protocol.
macro_rules! wire_kinds {
    ($(#[$meta:meta])* pub enum $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal => $text:literal,)* }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        #[repr(u64)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value,)*
        }

        impl $name {
            /// Every kind, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant),*];

            /// What the kind means, in words, for reports.
            pub fn description(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)*
                }
            }

            /// The code that travels on the wire.
            pub fn code(self) -> u64 {
                self as u64
            }
        }

        impl TryFrom<u64> for $name {
            type Error = UnknownKind;

            fn try_from(code: u64) -> Result<Self, UnknownKind> {
                match code {
                    $($value => Ok($name::$variant),)*
                    other => Err(UnknownKind { kind: stringify!($name), code: other }),
                }
            }
        }
    };
}

/// A code on the wire that names no kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{code} is not a {kind} code")]
pub struct UnknownKind {
    /// Which enumeration was read.
    pub kind: &'static str,
    /// The code found.
    pub code: u64,
}

wire_kinds! {
    /// What the supervisor asks on `control`.
    pub enum RequestKind {
        /// Stop the clock: the plant ends the run after the current tick and tells every role.
        Stop = 1 => "stop the clock",
        /// Switch to `generation` at `tick` if its shadow is ready then ([`AS_SOON_AS_READY`]:
        /// as soon as it is).
        SwapAt = 2 => "swap",
        /// The controller of `generation` stops cleanly.
        StopController = 3 => "stop a controller",
        /// `generation` is the standby from now on (0: there is none).
        SetStandby = 4 => "set the standby",
        /// The controller of `generation` will not answer: it died, or it is stopped. If it is
        /// the active one, the plant fails over to the standby at the first tick the standby's
        /// command is there; if it is the standby, there is none; a shadow is rolled back.
        ControllerLost = 5 => "a controller was lost",
        /// The stopped controller of `generation` goes on again.
        ControllerBack = 6 => "a controller is back",
        /// The plant has ended after `tick` ticks: the monitor finishes what it has, even if it
        /// never saw the plant's STOP.
        FlightEnded = 7 => "the flight ended",
        /// Lockstep: hold the clock before the next tick until `ReleaseClock` (a controller is
        /// joining the running flight). Realtime ignores it.
        HoldClock = 8 => "hold the clock",
        /// Lockstep: the clock goes on.
        ReleaseClock = 9 => "release the clock",
        /// The plant, paused at a tick boundary (`--pause-every`, docs/architecture.md §5's
        /// interleaved bench), goes on: its clock re-anchored, the next tick two periods ahead.
        Resume = 10 => "resume after a pause",
        /// One change of a set of parameter changes (`kestrel set`): `generation` is the set's
        /// id, `tick` the parameter's index in the controllers' table, `count` the new value's
        /// IEEE 754 bits. Nothing happens until the set's `ApplyParameters`.
        SetParameter = 11 => "set a parameter",
        /// The set `generation` is whole, `count` changes: the plant applies them all at the
        /// next tick boundary, one `ParameterSet` each, or refuses the set.
        ApplyParameters = 12 => "apply the parameters set",
        /// Every process of the start-up, the plant included, is ready: the plant warms the
        /// chain up and starts the clock.
        StartClock = 13 => "start the clock",
    }
}

wire_kinds! {
    /// How a controller was lost (`ControllerLost`'s `count`).
    pub enum Loss {
        /// It is stopped (SIGSTOP, a debugger) and may go on again (`ControllerBack`).
        Stopped = 0 => "stopped",
        /// It died, or hung and was killed; nothing replaces it.
        Died = 1 => "died",
        /// It died, or hung and was killed, and the supervisor is starting a replacement,
        /// which it will set as the standby.
        Replaced = 2 => "died; a replacement is starting",
    }
}

wire_kinds! {
    /// What the plant acknowledges on `control_ack`.
    pub enum AckKind {
        /// The swap to `generation` is scheduled at `tick`.
        Scheduled = 9 => "swap scheduled",
        /// `generation` is active from `tick`.
        Swapped = 10 => "swapped",
        /// At `tick` the shadow `generation` had too few consecutive on-time commands.
        RolledBackNotReady = 11 => "rolled back: the shadow was not ready (too few consecutive on-time commands)",
        /// At `tick` the shadow `generation` disagreed beyond the tolerance.
        RolledBackDisagreed = 12 => "rolled back: the shadow disagreed beyond the tolerance",
        /// At `tick` the shadow `generation` sent a non-finite command.
        RolledBackNonFinite = 13 => "rolled back: the shadow sent a non-finite command",
        /// At `tick` the shadow `generation` was rolled back because its controller was lost
        /// (it died or was stopped).
        RolledBackLost = 14 => "rolled back: the shadow's controller was lost (it died or was stopped)",
        /// The active controller missed `count` consecutive deadlines (fewer once reported
        /// lost); the standby `generation` is active from `tick`.
        FailedOver = 20 => "failed over to the standby",
        /// No controller answered and there is no standby: the safe command from `tick`.
        SafeCommand = 21 => "no controller answered: the safe command is applied",
        /// `generation` is the standby from `tick`.
        StandbySet = 22 => "standby set",
        /// The request for `generation` was refused (its tick is taken or passed, or too many
        /// swaps are pending); nothing changed.
        Refused = 23 => "request refused by the plant (its tick is taken or passed, or too many swaps are pending)",
        /// The plant holds before `tick` (a pause it was started with, `--pause-every`) until
        /// `Resume`; `count` is the pauses so far, this one included.
        Paused = 24 => "paused at a tick boundary",
        /// The plant goes on at `tick` after a pause; `count` is how long it held, µs.
        Resumed = 25 => "resumed after a pause",
        /// From `tick` on, the parameter at index `count` of the controllers' table is `value`
        /// (set `generation`); every controller applies it before it steps that tick.
        ParameterSet = 26 => "parameter set",
        /// The set `generation` was refused (its changes did not all come, or too many): nothing
        /// changed.
        ParametersRefused = 27 => "parameters refused by the plant (the set was not whole, or too large)",
    }
}

impl AckKind {
    /// A switch decision that did not switch.
    pub fn is_rollback(self) -> bool {
        matches!(self, AckKind::RolledBackNotReady | AckKind::RolledBackDisagreed | AckKind::RolledBackNonFinite | AckKind::RolledBackLost)
    }

    /// A change of the active generation.
    pub fn activates(self) -> bool {
        matches!(self, AckKind::Swapped | AckKind::FailedOver)
    }
}

wire_kinds! {
    /// What became of a swap request, on `swap_reply`: `Scheduled`, then the outcome.
    pub enum ReplyKind {
        /// The shadow is ready; the switch is due at `tick`.
        Scheduled = 9 => "swap scheduled",
        /// The new controller is active from `tick`.
        Swapped = 10 => "swapped",
        /// Rolled back: the shadow was not ready in time.
        RolledBackNotReady = 11 => "rolled back: the shadow was not ready (too few consecutive on-time commands)",
        /// Rolled back: the shadow disagreed with the active controller.
        RolledBackDisagreed = 12 => "rolled back: the shadow disagreed beyond the tolerance",
        /// Rolled back: the shadow sent a non-finite command.
        RolledBackNonFinite = 13 => "rolled back: the shadow sent a non-finite command",
        /// Rolled back: the new controller died or was stopped before the switch.
        RolledBackLost = 14 => "rolled back: the shadow's controller was lost (it died or was stopped)",
        /// The plant refused the switch; nothing changed.
        Refused = 23 => "request refused by the plant (its tick is taken or passed, or too many swaps are pending)",
        /// The new controller did not start (it exited, or did not confirm it was ready).
        FailedToStart = 30 => "the new controller did not start: nothing changed",
        /// A set request: every change applies from `tick`.
        ParametersSet = 40 => "parameters set",
        /// A set request refused (a key, a value, the flight's state): the message says why;
        /// nothing changed.
        ParametersRefused = 41 => "parameters refused: nothing changed",
        /// A stop request: the plant is told to stop the clock; `tick` is the plant's tick as the
        /// supervisor read it, the last tick is at most a few later.
        Stopping = 50 => "stopping",
        /// A fault request carried out at `tick`: the message says what was done to whom.
        FaultInjected = 51 => "fault injected",
        /// A stop or fault request refused (the role, the action, the flight's state): the
        /// message says why; nothing was done.
        OperationRefused = 52 => "refused: nothing was done",
    }
}

impl ReplyKind {
    /// The reply for an acknowledgement about a requested shadow, if the requester is told.
    pub fn of_ack(ack: AckKind) -> Option<Self> {
        Some(match ack {
            AckKind::Scheduled => ReplyKind::Scheduled,
            AckKind::Swapped => ReplyKind::Swapped,
            AckKind::RolledBackNotReady => ReplyKind::RolledBackNotReady,
            AckKind::RolledBackDisagreed => ReplyKind::RolledBackDisagreed,
            AckKind::RolledBackNonFinite => ReplyKind::RolledBackNonFinite,
            AckKind::RolledBackLost => ReplyKind::RolledBackLost,
            AckKind::Refused => ReplyKind::Refused,
            AckKind::FailedOver
            | AckKind::SafeCommand
            | AckKind::StandbySet
            | AckKind::Paused
            | AckKind::Resumed
            | AckKind::ParameterSet
            | AckKind::ParametersRefused => return None,
        })
    }
}

/// `SwapAt` with this tick: switch as soon as the shadow is ready. Once it has sent N
/// consecutive on-time commands the plant names a switch tick [`SWAP_LEAD`] ticks ahead; a
/// shadow not ready within `count` ticks (0: [`READY_WITHIN`]) is rolled back. A request sent
/// at any moment, lockstep included, so never names a tick already gone.
pub const AS_SOON_AS_READY: u64 = 0;
/// Ticks between the shadow becoming ready and the switch ("a few ticks ahead").
pub const SWAP_LEAD: u64 = 5;
/// Ticks an as-soon-as-ready shadow gets to become ready by default.
pub const READY_WITHIN: u64 = 5000;

/// A request on `control`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct ControlRequest {
    /// A [`RequestKind`] code.
    pub kind: u64,
    /// The controller generation it is about (0 for none).
    pub generation: u64,
    /// `SwapAt`: the switch tick, or [`AS_SOON_AS_READY`].
    pub tick: u64,
    /// `SwapAt` as soon as ready: ticks the shadow has to become ready (0: the default).
    pub count: u64,
}

impl ControlRequest {
    /// A request of `kind` about `generation`.
    pub fn new(kind: RequestKind, generation: u64) -> Self {
        Self { kind: kind.code(), generation, ..Self::default() }
    }

    /// The controller of `generation` was lost, as `loss` says.
    pub fn lost(generation: u64, loss: Loss) -> Self {
        Self { kind: RequestKind::ControllerLost.code(), generation, count: loss.code(), ..Self::default() }
    }

    /// A request to switch to `generation` at `tick` ([`AS_SOON_AS_READY`] for as soon as it
    /// is ready, within `within` ticks, 0 for the default).
    pub fn swap_at(generation: u64, tick: u64, within: u64) -> Self {
        Self { kind: RequestKind::SwapAt.code(), generation, tick, count: within }
    }

    /// The change `index` = `value` of the parameter set `set`.
    pub fn set_parameter(set: u64, index: u64, value: f64) -> Self {
        Self { kind: RequestKind::SetParameter.code(), generation: set, tick: index, count: value.to_bits() }
    }

    /// The set `set` is whole: `changes` of them.
    pub fn apply_parameters(set: u64, changes: u64) -> Self {
        Self { kind: RequestKind::ApplyParameters.code(), generation: set, count: changes, ..Self::default() }
    }

    /// The request's kind.
    pub fn kind(&self) -> Result<RequestKind, UnknownKind> {
        RequestKind::try_from(self.kind)
    }
}

/// An acknowledgement on `control_ack`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct ControlAck {
    /// An [`AckKind`] code.
    pub kind: u64,
    /// The generation it is about.
    pub generation: u64,
    /// The tick it is about (the switch tick, the failover tick).
    pub tick: u64,
    /// Swapped / rolled back: the largest actuator difference between the generations over the
    /// shadow window.
    pub value: f64,
    /// Rolled back: consecutive on-time shadow commands; failed over / safe command: misses.
    pub count: u64,
}

impl ControlAck {
    /// An acknowledgement of `kind` about `generation` at `tick`.
    pub fn new(kind: AckKind, generation: u64, tick: u64) -> Self {
        Self { kind: kind.code(), generation, tick, ..Self::default() }
    }

    /// The acknowledgement's kind.
    pub fn kind(&self) -> Result<AckKind, UnknownKind> {
        AckKind::try_from(self.kind)
    }
}

/// Bytes of a path or an argument list in a swap request.
pub const SWAP_TEXT: usize = 4096;
/// Bytes of a law name in a swap request.
pub const LAW_TEXT: usize = 64;
/// Bytes of a reply's message.
pub const REPLY_TEXT: usize = 512;

/// Arguments of an executable are separated by U+001F (the ASCII unit separator), which no
/// argument may contain.
const ARGUMENT_SEPARATOR: &str = "\u{1f}";

/// `swap_request`: which controller to bring in — a law the supervisor knows by name, or an
/// executable with its arguments. Text travels NUL-terminated in fixed arrays, as every message
/// is fixed-size.
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
#[repr(C)]
pub struct SwapRequest {
    /// Chosen by the requester; every reply carries it.
    pub request_id: u64,
    /// A law's name ("" for an executable; [`SWAP_TO_REMOTE`] for the flight's remote role).
    pub law: [u8; LAW_TEXT],
    /// A configuration file whose controller gains the new controller uses ("" for the
    /// flight's own).
    pub config: [u8; SWAP_TEXT],
    /// An executable and its arguments, separated by U+001F.
    pub exec: [u8; SWAP_TEXT],
}

/// The law of a swap request back to the flight's remote controller (`kestrel swap --remote`):
/// a new stand-in waits for `kestrel join` on the other host (docs/architecture.md §13).
pub const SWAP_TO_REMOTE: &str = "remote";

/// A swap request whose texts do not fit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a swap request's {field} is too long or holds a NUL or U+001F ({limit} bytes at most)")]
pub struct RequestTooLong {
    /// Which text.
    pub field: &'static str,
    /// Its limit, bytes.
    pub limit: usize,
}

impl SwapRequest {
    /// A request for `law` (by name) or `exec`, with gains from `config` ("" for none).
    pub fn new(request_id: u64, law: &str, config: &str, exec: &[String]) -> Result<Self, RequestTooLong> {
        let joined = exec.join(ARGUMENT_SEPARATOR);
        let bad = |a: &String| a.contains('\0') || a.contains(ARGUMENT_SEPARATOR);
        if law.len() >= LAW_TEXT || law.contains('\0') {
            return Err(RequestTooLong { field: "law", limit: LAW_TEXT - 1 });
        }
        if config.len() >= SWAP_TEXT || config.contains('\0') {
            return Err(RequestTooLong { field: "configuration path", limit: SWAP_TEXT - 1 });
        }
        if joined.len() >= SWAP_TEXT || exec.iter().any(bad) {
            return Err(RequestTooLong { field: "argument list", limit: SWAP_TEXT - 1 });
        }
        let mut request = Self { request_id, law: [0; LAW_TEXT], config: [0; SWAP_TEXT], exec: [0; SWAP_TEXT] };
        write_text(&mut request.law, law.as_bytes());
        write_text(&mut request.config, config.as_bytes());
        write_text(&mut request.exec, joined.as_bytes());
        Ok(request)
    }

    /// The law's name ("" for an executable).
    pub fn law(&self) -> String {
        read_text(&self.law)
    }

    /// The configuration path ("" for the flight's own).
    pub fn config(&self) -> String {
        read_text(&self.config)
    }

    /// The executable and its arguments (empty for a law).
    pub fn exec(&self) -> Vec<String> {
        let text = read_text(&self.exec);
        if text.is_empty() {
            Vec::new()
        } else {
            text.split(ARGUMENT_SEPARATOR).map(String::from).collect()
        }
    }
}

/// `swap_reply`: what became of a request, in order: `Scheduled`, then the outcome.
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
#[repr(C)]
pub struct SwapReply {
    /// The request's id.
    pub request_id: u64,
    /// A [`ReplyKind`] code.
    pub kind: u64,
    /// The new controller's generation.
    pub generation: u64,
    /// The switch tick, or the tick of the outcome.
    pub tick: u64,
    /// The largest actuator difference over the shadow window.
    pub value: f64,
    /// Why, in words, for a failure.
    pub message: [u8; REPLY_TEXT],
}

impl SwapReply {
    /// A reply of `kind`.
    pub fn new(request_id: u64, kind: ReplyKind, generation: u64, tick: u64, value: f64, message: &str) -> Self {
        let mut reply = Self { request_id, kind: kind.code(), generation, tick, value, message: [0; REPLY_TEXT] };
        write_text(&mut reply.message, message.as_bytes());
        reply
    }

    /// The reply's kind.
    pub fn kind(&self) -> Result<ReplyKind, UnknownKind> {
        ReplyKind::try_from(self.kind)
    }

    /// The reply's message.
    pub fn message(&self) -> String {
        read_text(&self.message)
    }
}

/// Bytes of a set request's changes.
pub const SET_TEXT: usize = 4096;
/// The most changes one set request makes (and the plant takes in one set).
pub const MAX_CHANGES: usize = 32;

/// `set_request`: parameter changes for a running flight (`kestrel set`), `KEY=VALUE` texts
/// separated by U+001F, NUL-terminated.
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
#[repr(C)]
pub struct SetRequest {
    /// Chosen by the requester; the reply carries it.
    pub request_id: u64,
    /// The changes.
    pub changes: [u8; SET_TEXT],
}

impl SetRequest {
    /// A request for `changes` (`KEY=VALUE` each).
    pub fn new(request_id: u64, changes: &[String]) -> Result<Self, RequestTooLong> {
        let joined = changes.join(ARGUMENT_SEPARATOR);
        if joined.len() >= SET_TEXT || changes.iter().any(|c| c.contains('\0') || c.contains(ARGUMENT_SEPARATOR)) {
            return Err(RequestTooLong { field: "list of changes", limit: SET_TEXT - 1 });
        }
        let mut request = Self { request_id, changes: [0; SET_TEXT] };
        write_text(&mut request.changes, joined.as_bytes());
        Ok(request)
    }

    /// The changes, `KEY=VALUE` each.
    pub fn changes(&self) -> Vec<String> {
        let text = read_text(&self.changes);
        if text.is_empty() {
            Vec::new()
        } else {
            text.split(ARGUMENT_SEPARATOR).map(String::from).collect()
        }
    }
}

wire_kinds! {
    /// What an `operate_request` asks of a running flight.
    pub enum Operation {
        /// Stop the flight (as Ctrl-C on its supervisor does): the plant stops the clock at the
        /// next tick boundary and every role ends.
        Stop = 1 => "stop the flight",
        /// A fault now, `ACTION:ROLE[:DURATION]` in the request's text (`kestrel fault`).
        Fault = 2 => "inject a fault",
    }
}

/// The longest text of an operate request, bytes with its NUL.
pub const OPERATE_TEXT: usize = 256;

/// `operate_request`: stop a running flight, or inject a fault into it (`kestrel stop`,
/// `kestrel fault`, the live view's services).
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
#[repr(C)]
pub struct OperateRequest {
    /// Chosen by the requester; the reply carries it.
    pub request_id: u64,
    /// An [`Operation`] code.
    pub operation: u64,
    /// The operation's argument (a fault's `ACTION:ROLE[:DURATION]`; "" for a stop),
    /// NUL-terminated.
    pub text: [u8; OPERATE_TEXT],
}

impl OperateRequest {
    /// A request for `operation` with `text`.
    pub fn new(request_id: u64, operation: Operation, text: &str) -> Result<Self, RequestTooLong> {
        if text.len() >= OPERATE_TEXT || text.contains('\0') {
            return Err(RequestTooLong { field: "operation's text", limit: OPERATE_TEXT - 1 });
        }
        let mut request = Self { request_id, operation: operation.code(), text: [0; OPERATE_TEXT] };
        write_text(&mut request.text, text.as_bytes());
        Ok(request)
    }

    /// The operation asked for.
    pub fn operation(&self) -> Result<Operation, UnknownKind> {
        Operation::try_from(self.operation)
    }

    /// The operation's argument.
    pub fn text(&self) -> String {
        read_text(&self.text)
    }
}

/// `control`: supervisor to plant and controllers.
pub const CONTROL: Channel<ControlRequest> = Channel::new("control", 2, 2 * MAX_PORTS);
/// `control_ack`: plant to supervisor, controllers and monitor.
pub const CONTROL_ACK: Channel<ControlAck> = Channel::new("control_ack", 2, 2 * MAX_PORTS);
/// `kestrel swap` requesters a flight admits at once; one more waits for a slot (until its
/// `--timeout`). Cheap: a requester's segment holds [`SWAP_BUFFER`] requests per reader.
pub const MAX_REQUESTERS: usize = 32;
/// Requests or replies each reader of `swap_request` and `swap_reply` buffers: a requester
/// sends one request and reads a few replies, so a deep buffer would only cost memory (with
/// the tick's [`crate::channel::BUFFER`], each requester mapped 17 MB).
pub const SWAP_BUFFER: usize = 16;
/// `swap_request`: up to [`MAX_REQUESTERS`] requesters to the supervisor.
pub const SWAP_REQUEST: Channel<SwapRequest> = Channel::new("swap_request", MAX_REQUESTERS, 2).buffer(SWAP_BUFFER);
/// `swap_reply`: the supervisor to every requester.
pub const SWAP_REPLY: Channel<SwapReply> = Channel::new("swap_reply", 2, MAX_REQUESTERS + 2).buffer(SWAP_BUFFER);
/// `set_request`: up to [`MAX_REQUESTERS`] `kestrel set` requesters to the supervisor.
pub const SET_REQUEST: Channel<SetRequest> = Channel::new("set_request", MAX_REQUESTERS, 2).buffer(SWAP_BUFFER);
/// `set_reply`: the supervisor to every `kestrel set` requester (a [`SwapReply`] of kind
/// `ParametersSet` or `ParametersRefused`).
pub const SET_REPLY: Channel<SwapReply> = Channel::new("set_reply", 2, MAX_REQUESTERS + 2).buffer(SWAP_BUFFER);
/// `operate_request`: up to [`MAX_REQUESTERS`] stop and fault requesters to the supervisor.
pub const OPERATE_REQUEST: Channel<OperateRequest> = Channel::new("operate_request", MAX_REQUESTERS, 2).buffer(SWAP_BUFFER);
/// `operate_reply`: the supervisor to every stop and fault requester (a [`SwapReply`] of kind
/// `Stopping`, `FaultInjected` or `OperationRefused`).
pub const OPERATE_REPLY: Channel<SwapReply> = Channel::new("operate_reply", 2, MAX_REQUESTERS + 2).buffer(SWAP_BUFFER);
