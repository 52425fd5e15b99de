//! The flight log's `kestrel.*` messages (docs/architecture.md §11): the prost types that
//! graph/build.rs generates from `graph/proto/kestrel.proto`, the file that documents them field
//! by field, and the FileDescriptorSet that is their MCAP schema; with the conversions from the
//! channels' payloads (docs/architecture.md §3) and back.

use runtime::ledger::Stage;

use crate::channels::Truth as TruthSample;

include!(concat!(env!("OUT_DIR"), "/kestrel.rs"));

/// The compiled `kestrel.proto` (a `google.protobuf.FileDescriptorSet`, without its comments):
/// the schema data of every `kestrel.*` channel (schema encoding `protobuf`).
pub const DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/kestrel.fds"));

/// The schema encoding and the message encoding of every channel of the log.
pub const ENCODING: &str = "protobuf";

impl From<&runtime::wire::Header> for Header {
    fn from(h: &runtime::wire::Header) -> Self {
        Header {
            tick: h.tick,
            sim_time: h.sim_time,
            generation: h.generation,
            flags: h.flags,
            scheduled_ns: h.scheduled_ns,
            wake_ns: h.wake_ns,
            receive_ns: h.receive_ns,
            publish_ns: h.publish_ns,
            previous_receive_ns: h.previous_receive_ns,
        }
    }
}

impl State {
    /// A state in `plant::State::to_array` order.
    pub fn from_array(v: &[f64; 12]) -> Self {
        let [x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot, psidot] = *v;
        Self { x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot, psidot }
    }

    pub fn to_array(&self) -> [f64; 12] {
        [self.x, self.y, self.z, self.vx, self.vy, self.vz, self.phi, self.theta, self.psi, self.phidot, self.thetadot, self.psidot]
    }
}

impl Thrusts {
    pub fn from_array(v: &[f64; 4]) -> Self {
        let [t1, t2, t3, t4] = *v;
        Self { t1, t2, t3, t4 }
    }

    pub fn to_array(&self) -> [f64; 4] {
        [self.t1, self.t2, self.t3, self.t4]
    }
}

impl FilterState {
    /// Roll, roll rate, pitch, pitch rate (`controller::wire`'s `filter_state` order).
    pub fn from_array(v: &[f64; 4]) -> Self {
        let [roll, roll_rate, pitch, pitch_rate] = *v;
        Self { roll, roll_rate, pitch, pitch_rate }
    }

    pub fn to_array(&self) -> [f64; 4] {
        [self.roll, self.roll_rate, self.pitch, self.pitch_rate]
    }
}

impl Truth {
    /// The logged form of `truth[k]` with its header.
    pub fn of(header: &runtime::wire::Header, truth: &TruthSample) -> Self {
        let [x, y, z, phi, theta, psi] = truth.disturbance;
        Truth {
            header: header.into(),
            state: State::from_array(&truth.state),
            disturbance: Disturbance { x, y, z, phi, theta, psi },
            ground_effect: truth.ground_effect,
            on_ground: truth.on_ground != 0,
        }
    }

    pub fn disturbance_array(&self) -> [f64; 6] {
        let d = &self.disturbance;
        [d.x, d.y, d.z, d.phi, d.theta, d.psi]
    }
}

impl Sensors {
    /// The logged form of `sensors[k]` with its header.
    pub fn of(header: &runtime::wire::Header, sensors: &controller::wire::Sensors) -> Self {
        Sensors {
            header: header.into(),
            measured: State::from_array(&sensors.measured),
            applied_thrusts: Thrusts::from_array(&sensors.applied_thrusts),
            applied_filter_state: FilterState::from_array(&sensors.applied_filter_state),
        }
    }
}

impl Estimate {
    /// The logged form of `estimate[k]` with its header.
    pub fn of(header: &runtime::wire::Header, estimate: &controller::wire::Estimate) -> Self {
        let [z, phi, theta, psi] = estimate.disturbance;
        Estimate { header: header.into(), d_hat: Channels { z, phi, theta, psi } }
    }

    pub fn to_array(&self) -> [f64; 4] {
        let d = &self.d_hat;
        [d.z, d.phi, d.theta, d.psi]
    }
}

impl Command {
    /// The logged form of a generation's `command[k]` with its header.
    pub fn of(header: &runtime::wire::Header, command: &controller::wire::CommandMessage) -> Self {
        let [x, y, z] = command.position_reference;
        let [phi, theta] = command.attitude_reference;
        Command {
            header: header.into(),
            thrusts: Thrusts::from_array(&command.thrusts),
            saturated: command.saturated != 0,
            position_reference: Position { x, y, z },
            yaw_reference: command.yaw_reference,
            attitude_reference: AttitudeReference { phi, theta },
            filter_state: FilterState::from_array(&command.filter_state),
        }
    }

    /// The command as the controller library knows it (for scoring against the truth).
    pub fn to_command(&self) -> controller::Command {
        let p = &self.position_reference;
        controller::Command {
            thrusts: self.thrusts.to_array(),
            saturated: self.saturated,
            position_reference: [p.x, p.y, p.z],
            yaw_reference: self.yaw_reference,
            attitude_reference: [self.attitude_reference.phi, self.attitude_reference.theta],
        }
    }
}

impl Latencies {
    /// One value per distribution in [`Stage::ALL`] order, ns; 0 where the tick had none (left
    /// out of the message).
    pub fn from_array(v: &[u64; Stage::COUNT]) -> Self {
        let [plant_wake_lateness, hop_plant_to_observer, hop_observer_to_controller, hop_controller_to_plant, stage_plant, stage_observer, stage_controller, end_to_end, data_age, monitor_lag, host_noise] =
            v.map(|ns| (ns != 0).then_some(ns));
        Latencies {
            plant_wake_lateness,
            hop_plant_to_observer,
            hop_observer_to_controller,
            hop_controller_to_plant,
            stage_plant,
            stage_observer,
            stage_controller,
            end_to_end,
            data_age,
            monitor_lag,
            host_noise,
        }
    }

    /// [`Stage::ALL`] order, 0 where the tick had none.
    pub fn to_array(&self) -> [u64; Stage::COUNT] {
        [
            self.plant_wake_lateness,
            self.hop_plant_to_observer,
            self.hop_observer_to_controller,
            self.hop_controller_to_plant,
            self.stage_plant,
            self.stage_observer,
            self.stage_controller,
            self.end_to_end,
            self.data_age,
            self.monitor_lag,
            self.host_noise,
        ]
        .map(|ns| ns.unwrap_or(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    /// The descriptor set names the fields as `runtime::ledger::Stage` and `plant::State` do, so
    /// that `/deadline_ledger.latency_ns.end_to_end` and `/truth.state.z` hold.
    #[test]
    fn the_descriptor_names_every_stage_and_state_column() {
        let set = prost_types::FileDescriptorSet::decode(DESCRIPTOR_SET).expect("a FileDescriptorSet");
        let file = &set.file[0];
        assert_eq!(file.package(), "kestrel");
        let fields = |message: &str| -> Vec<String> {
            let m = file.message_type.iter().find(|m| m.name() == message).unwrap_or_else(|| panic!("{message}"));
            m.field.iter().map(|f| f.name().to_string()).collect()
        };
        assert_eq!(fields("Latencies"), Stage::ALL.map(|s| s.name().to_string()));
        assert_eq!(fields("State"), plant::State::COLUMNS.map(String::from));
        assert_eq!(fields("Thrusts"), ["T1", "T2", "T3", "T4"]);
        let stages: [u64; Stage::COUNT] = std::array::from_fn(|i| i as u64 * 3);
        assert_eq!(Latencies::from_array(&stages).to_array(), stages);
        assert_eq!(Latencies::from_array(&stages).plant_wake_lateness, None, "0: the tick had none");
    }
}
