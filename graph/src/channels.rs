//! The channels of Kestrel's quadrotor graph, declared once (docs/architecture.md,
//! "Channels"): the pipeline's `sensors`, `estimate` and `command` carry the controller's wire
//! messages (`controller::wire`); `truth`, which only the monitor reads, carries the physical
//! truth. Controllers never receive `truth`.

use bytemuck::{Pod, Zeroable};
use controller::wire::{CommandMessage, Estimate, Sensors};
use runtime::channel::{Channel, MAX_PORTS};
use runtime::pipeline;

/// `sensors`: the plant to the observer, the controllers and the monitor.
pub const SENSORS: Channel<Sensors> = pipeline::sensors();
/// `estimate`: the observer to the controllers and the monitor.
pub const ESTIMATE: Channel<Estimate> = pipeline::estimate();
/// `command`: every controller generation to the plant and the monitor.
pub const COMMAND: Channel<CommandMessage> = pipeline::command();
/// `truth`: the plant to the monitor.
pub const TRUTH: Channel<Truth> = Channel::new("truth", 2, 2 * MAX_PORTS);

/// `truth[k]`: what the plant knows and nobody else may see.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Truth {
    /// The true state (`State::to_array`).
    pub state: [f64; 12],
    /// d_x, d_y, d_z, d_phi, d_theta, d_psi held over the step that starts now.
    pub disturbance: [f64; 6],
    /// The true ground-effect factor.
    pub ground_effect: f64,
    /// 1 when the vehicle is on the ground.
    pub on_ground: u64,
}

impl Truth {
    /// The truth of a plant sample.
    pub fn of(sample: &plant::StepSample) -> Self {
        Self {
            state: sample.truth.to_array(),
            disturbance: sample.disturbance.to_array(),
            ground_effect: sample.ground_effect,
            on_ground: u64::from(sample.on_ground),
        }
    }

    /// The record the truth digest covers, with the tick and its simulated time.
    pub fn record(&self, tick: u64, time: f64) -> plant::TruthRecord {
        plant::TruthRecord {
            tick,
            time,
            state: self.state,
            disturbance: self.disturbance,
            ground_effect: self.ground_effect,
            on_ground: self.on_ground != 0,
        }
    }
}
