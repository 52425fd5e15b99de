//! The controller's messages on the wire (docs/architecture.md, "Channels"): what a controller
//! process reads — `sensors` from the plant, `estimate` from the observer — and what it writes,
//! `command`. Each is `#[repr(C)]`, fixed size, and plain old data ([`bytemuck::Pod`]), so
//! that the runtime's channels carry it through shared memory without a copy and any process
//! built from these definitions reads the same bytes. Simulated values only: timestamps, the
//! tick and the generation travel in the runtime's message header.

use bytemuck::{Pod, Zeroable};
use vehicle::State;

use crate::{Command, SharedState};

/// `sensors`: the measured state at tick k, the thrusts the plant applied over step k-1, and
/// the shared state of the command it applied then.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Sensors {
    /// x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot, psidot (`State::to_array`).
    pub measured: [f64; 12],
    /// T1..T4 applied over the previous step, after the plant's clamp, N.
    pub applied_thrusts: [f64; 4],
    /// The shared state ([`CommandMessage::filter_state`]) of the command applied over the
    /// previous step: what a shadow or standby controller adopts before each step, so that it
    /// stands exactly where the controller the plant follows stands.
    pub applied_filter_state: [f64; 4],
}

impl Sensors {
    /// The measured state.
    pub fn state(&self) -> State {
        State::from_array(&self.measured)
    }

    /// The shared state of the command applied over the previous step.
    pub fn applied_shared_state(&self) -> SharedState {
        SharedState::from_array(&self.applied_filter_state)
    }
}

/// `estimate`: the observer's d_hat for z, phi, theta, psi at tick k.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Estimate {
    /// d_hat_z (m/s^2), d_hat_phi, d_hat_theta, d_hat_psi (rad/s^2).
    pub disturbance: [f64; 4],
}

/// `command`: the thrusts of tick k and the references they track, so that the monitor scores
/// what was really tracked.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct CommandMessage {
    /// T1..T4, N.
    pub thrusts: [f64; 4],
    /// 1 when the mixer asked for a thrust outside [0, T_max], else 0.
    pub saturated: u64,
    /// x_d, y_d, z_d, m.
    pub position_reference: [f64; 3],
    /// psi_d, rad.
    pub yaw_reference: f64,
    /// The filtered attitude references phi_d^f, theta_d^f, rad.
    pub attitude_reference: [f64; 2],
    /// The controller's shared state after this step (roll filter x, x', pitch filter x, x'):
    /// the fixed-size snapshot a shadow controller is brought to the live state with.
    pub filter_state: [f64; 4],
}

impl CommandMessage {
    /// The message of a controller's `command` with its shared state after the step.
    pub fn from_command(command: &Command, shared: &SharedState) -> Self {
        Self {
            thrusts: command.thrusts,
            saturated: u64::from(command.saturated),
            position_reference: command.position_reference,
            yaw_reference: command.yaw_reference,
            attitude_reference: command.attitude_reference,
            filter_state: shared.to_array(),
        }
    }

    /// The command as the controller library knows it (for scoring against the truth).
    pub fn to_command(&self) -> Command {
        Command {
            thrusts: self.thrusts,
            saturated: self.saturated != 0,
            position_reference: self.position_reference,
            yaw_reference: self.yaw_reference,
            attitude_reference: self.attitude_reference,
        }
    }

    /// The shared state this command leaves behind.
    pub fn shared_state(&self) -> SharedState {
        SharedState::from_array(&self.filter_state)
    }

    /// The actuator values a plant checks and compares: the thrusts. A command with a
    /// non-finite thrust is refused; two generations agree when their thrusts do.
    pub fn actuators(&self) -> &[f64] {
        &self.thrusts
    }
}

impl<L: crate::ControlLaw> crate::Controller<L> {
    /// The command answering tick `tick`'s inputs, as a controller process publishes it
    /// (docs/architecture.md §7, §10): when `following` — a shadow before its switch, a standby
    /// before a failover — it first stands where the command the plant applied over the last
    /// step left the flight ([`crate::Controller::follow`], from what `sensors` carries; tick 0
    /// follows nothing: every controller starts at rest), then steps on the measured state and
    /// the disturbance estimate, and carries the state a successor adopts. Every controller of
    /// Kestrel's answers this way: the built-in role, `kestrel replay`, and a controller of
    /// one's own that reuses Kestrel's pipeline.
    pub fn answer(
        &mut self,
        tick: u64,
        following: bool,
        sim_time: f64,
        sensors: &Sensors,
        disturbance_estimate: &[f64; 4],
    ) -> CommandMessage {
        if following && tick > 0 {
            self.follow(&sensors.applied_thrusts, &sensors.applied_shared_state());
        }
        let command = self.step(sim_time, &sensors.state(), disturbance_estimate);
        CommandMessage::from_command(&command, &self.shared_state())
    }
}
