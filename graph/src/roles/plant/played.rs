//! A recording played instead of a simulation (`--play LOG --play-ticks N`): the truth and
//! sensors of a flight log's first ticks, drawn as the simulator would have drawn them, with the
//! digests of what is published and applied; and the flight's parameter sets (`kestrel set`),
//! acknowledged at their ticks as its plant did.

use controller::wire::Sensors;
use plant::StepSample;
use runtime::protocol::{AckKind, ControlAck};

use super::Play;
use crate::channels::Truth;
use crate::roles::RoleProcessError;

/// The truth and sensors of every tick played, and the digests of what is published and applied.
pub(super) struct Played {
    pub(super) ticks: Vec<(Truth, Sensors, f64)>,
    /// The log's `ParameterSet` acknowledgements of the ticks played.
    pub(super) parameters: Vec<ControlAck>,
    pub(super) truth_digest: plant::Digest,
    pub(super) command_digest: plant::Digest,
}

impl Played {
    pub(super) fn read(play: &Play) -> Result<Self, RoleProcessError> {
        let log = crate::replay::read_each_tick(&play.log).map_err(|e| RoleProcessError::Flag(format!("--play: {e}")))?;
        let mut ticks = Vec::with_capacity(play.ticks as usize);
        let truth: std::collections::HashMap<u64, &crate::messages::Truth> = log.truth.iter().map(|t| (t.header.tick, t)).collect();
        let sensors: std::collections::HashMap<u64, &crate::messages::Sensors> = log.sensors.iter().map(|s| (s.header.tick, s)).collect();
        for k in 0..play.ticks {
            let (Some(t), Some(s)) = (truth.get(&k), sensors.get(&k)) else {
                return Err(RoleProcessError::Flag(format!("--play: {} lacks the truth or the sensors of tick {k}", play.log.display())));
            };
            let f = &s.applied_filter_state;
            let logged_truth = Truth {
                state: t.state.to_array(),
                disturbance: t.disturbance_array(),
                ground_effect: t.ground_effect,
                on_ground: u64::from(t.on_ground),
            };
            let logged_sensors = Sensors {
                measured: s.measured.to_array(),
                applied_thrusts: s.applied_thrusts.to_array(),
                applied_filter_state: f.to_array(),
            };
            ticks.push((logged_truth, logged_sensors, t.header.sim_time));
        }
        let parameters = log
            .events
            .iter()
            .filter(|e| AckKind::try_from(e.kind) == Ok(AckKind::ParameterSet) && e.tick < play.ticks)
            .map(|e| ControlAck { value: e.value, count: e.count, ..ControlAck::new(AckKind::ParameterSet, e.generation, e.tick) })
            .collect();
        Ok(Played { ticks, parameters, truth_digest: plant::Digest::new(), command_digest: plant::Digest::new() })
    }

    /// Tick `tick`'s sample as the plant would have drawn it.
    pub(super) fn sample(&mut self, tick: u64) -> Option<(StepSample, Truth, Sensors)> {
        let &(truth, sensors, time) = self.ticks.get(tick as usize)?;
        let d = truth.disturbance;
        self.truth_digest.record_truth(&plant::TruthRecord {
            tick,
            time,
            state: truth.state,
            disturbance: d,
            ground_effect: truth.ground_effect,
            on_ground: truth.on_ground != 0,
        });
        let sample = StepSample {
            tick,
            time,
            truth: plant::State::from_array(&truth.state),
            measured: plant::State::from_array(&sensors.measured),
            applied_thrusts: sensors.applied_thrusts,
            disturbance: plant::Disturbance {
                translational: nalgebra::Vector3::new(d[0], d[1], d[2]),
                angular: nalgebra::Vector3::new(d[3], d[4], d[5]),
            },
            gust: plant::Gust::default(),
            ground_effect: truth.ground_effect,
            on_ground: truth.on_ground != 0,
        };
        Some((sample, truth, sensors))
    }
}
