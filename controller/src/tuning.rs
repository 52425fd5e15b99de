//! What can be changed in a flight while it flies (`kestrel set`, docs/architecture.md §7,
//! "Parameters in flight"): the built-in laws' gains, the outer loop's, and an offset of the
//! reference (a setpoint moved). Each is one number of the `[controller]` section, known by its
//! key and by its index in [`TUNABLE`], the order in which the protocol names it (a
//! `ParameterSet` acknowledgement carries the index and the value, docs/protocol.md).
//!
//! A change reaches a controller as a mask of the indices changed at its tick and their values
//! ([`crate::Controller::retune`]): fixed size, so that applying it allocates nothing.

use serde::{Deserialize, Serialize};
use vehicle::{InvalidParameter, Range};

use crate::laws::{BOUNDARY_LAYER, PD_KD, PD_KP, SURFACE_GAIN, SWITCHING_GAIN};
use crate::{ControllerConfig, OuterLoopConfig, ReferenceSample};

/// The most tunable parameters a flight has: the width of a change's mask.
pub const MAX_TUNABLE: usize = 64;

/// `[controller.reference_offset]`: added to the scenario's reference, x, y, z in m and yaw in
/// rad; zero by default. Moving it in flight moves the setpoint (a step in the reference, which
/// the controller tracks as it would any step).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReferenceOffset {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

impl ReferenceOffset {
    /// How far the reference may be moved, m.
    pub const POSITION: Range = Range::new(-100.0, 100.0, "m");
    /// How far the heading may be turned, rad.
    pub const YAW: Range = Range::new(-std::f64::consts::PI, std::f64::consts::PI, "rad");

    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::POSITION.check("x", self.x)?;
        Self::POSITION.check("y", self.y)?;
        Self::POSITION.check("z", self.z)?;
        Self::YAW.check("yaw", self.yaw)
    }

    /// `sample` moved by the offset. A zero component adds nothing, not even `+ 0.0` (which
    /// would turn a reference of -0.0 into +0.0): a flight without an offset is bit for bit
    /// the flight before offsets existed.
    pub fn applied_to(&self, mut sample: ReferenceSample) -> ReferenceSample {
        for (axis, offset) in [self.x, self.y, self.z].into_iter().enumerate() {
            if offset != 0.0 {
                sample.position[axis].value += offset;
            }
        }
        if self.yaw != 0.0 {
            sample.yaw.value += self.yaw;
        }
        sample
    }
}

/// One number that can be changed in flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tunable {
    /// Its key, as `kestrel set` takes it: `controller.pd.kp_z` (a channel's element of an
    /// array is named by the channel: `_z`, `_phi`, `_theta`, `_psi`, as docs/model.md §1 names them; the outer loop's `_x`,
    /// `_y`).
    pub key: &'static str,
    /// Where it stands in the configuration file: `controller.pd.kp[0]`.
    pub config_key: &'static str,
    /// The values allowed, as the configuration allows them.
    pub range: Range,
}

macro_rules! tunables {
    ($($key:literal, $config_key:literal, $range:expr, |$c:ident| $place:expr;)*) => {
        /// Every parameter that can be changed in flight, in index order (the protocol's).
        pub const TUNABLE: &[Tunable] = &[$(Tunable { key: $key, config_key: $config_key, range: $range }),*];

        /// The number at `index` of [`TUNABLE`] in `config`.
        fn place(config: &mut ControllerConfig, index: usize) -> Option<&mut f64> {
            let mut next = 0..;
            $(
                if next.next() == Some(index) {
                    let $c = config;
                    return Some(&mut $place);
                }
            )*
            None
        }
    };
}

tunables! {
    "controller.dsmndobc.k1_z", "controller.dsmndobc.k1[0]", SURFACE_GAIN, |c| c.dsmndobc.k1[0];
    "controller.dsmndobc.k1_phi", "controller.dsmndobc.k1[1]", SURFACE_GAIN, |c| c.dsmndobc.k1[1];
    "controller.dsmndobc.k1_theta", "controller.dsmndobc.k1[2]", SURFACE_GAIN, |c| c.dsmndobc.k1[2];
    "controller.dsmndobc.k1_psi", "controller.dsmndobc.k1[3]", SURFACE_GAIN, |c| c.dsmndobc.k1[3];
    "controller.dsmndobc.k2_z", "controller.dsmndobc.k2[0]", SURFACE_GAIN, |c| c.dsmndobc.k2[0];
    "controller.dsmndobc.k2_phi", "controller.dsmndobc.k2[1]", SURFACE_GAIN, |c| c.dsmndobc.k2[1];
    "controller.dsmndobc.k2_theta", "controller.dsmndobc.k2[2]", SURFACE_GAIN, |c| c.dsmndobc.k2[2];
    "controller.dsmndobc.k2_psi", "controller.dsmndobc.k2[3]", SURFACE_GAIN, |c| c.dsmndobc.k2[3];
    "controller.dsmndobc.sigma_z", "controller.dsmndobc.sigma[0]", SURFACE_GAIN, |c| c.dsmndobc.sigma[0];
    "controller.dsmndobc.sigma_phi", "controller.dsmndobc.sigma[1]", SURFACE_GAIN, |c| c.dsmndobc.sigma[1];
    "controller.dsmndobc.sigma_theta", "controller.dsmndobc.sigma[2]", SURFACE_GAIN, |c| c.dsmndobc.sigma[2];
    "controller.dsmndobc.sigma_psi", "controller.dsmndobc.sigma[3]", SURFACE_GAIN, |c| c.dsmndobc.sigma[3];
    "controller.pd.kp_z", "controller.pd.kp[0]", PD_KP, |c| c.pd.kp[0];
    "controller.pd.kp_phi", "controller.pd.kp[1]", PD_KP, |c| c.pd.kp[1];
    "controller.pd.kp_theta", "controller.pd.kp[2]", PD_KP, |c| c.pd.kp[2];
    "controller.pd.kp_psi", "controller.pd.kp[3]", PD_KP, |c| c.pd.kp[3];
    "controller.pd.kd_z", "controller.pd.kd[0]", PD_KD, |c| c.pd.kd[0];
    "controller.pd.kd_phi", "controller.pd.kd[1]", PD_KD, |c| c.pd.kd[1];
    "controller.pd.kd_theta", "controller.pd.kd[2]", PD_KD, |c| c.pd.kd[2];
    "controller.pd.kd_psi", "controller.pd.kd[3]", PD_KD, |c| c.pd.kd[3];
    "controller.smc.k1_z", "controller.smc.k1[0]", SURFACE_GAIN, |c| c.smc.k1[0];
    "controller.smc.k1_phi", "controller.smc.k1[1]", SURFACE_GAIN, |c| c.smc.k1[1];
    "controller.smc.k1_theta", "controller.smc.k1[2]", SURFACE_GAIN, |c| c.smc.k1[2];
    "controller.smc.k1_psi", "controller.smc.k1[3]", SURFACE_GAIN, |c| c.smc.k1[3];
    "controller.smc.k2_z", "controller.smc.k2[0]", SURFACE_GAIN, |c| c.smc.k2[0];
    "controller.smc.k2_phi", "controller.smc.k2[1]", SURFACE_GAIN, |c| c.smc.k2[1];
    "controller.smc.k2_theta", "controller.smc.k2[2]", SURFACE_GAIN, |c| c.smc.k2[2];
    "controller.smc.k2_psi", "controller.smc.k2[3]", SURFACE_GAIN, |c| c.smc.k2[3];
    "controller.smc.switching_gain_z", "controller.smc.switching_gain[0]", SWITCHING_GAIN, |c| c.smc.switching_gain[0];
    "controller.smc.switching_gain_phi", "controller.smc.switching_gain[1]", SWITCHING_GAIN, |c| c.smc.switching_gain[1];
    "controller.smc.switching_gain_theta", "controller.smc.switching_gain[2]", SWITCHING_GAIN, |c| c.smc.switching_gain[2];
    "controller.smc.switching_gain_psi", "controller.smc.switching_gain[3]", SWITCHING_GAIN, |c| c.smc.switching_gain[3];
    "controller.smc.boundary_layer", "controller.smc.boundary_layer", BOUNDARY_LAYER, |c| c.smc.boundary_layer;
    "controller.outer_loop.kp_x", "controller.outer_loop.kp[0]", OuterLoopConfig::KP, |c| c.outer_loop.kp[0];
    "controller.outer_loop.kp_y", "controller.outer_loop.kp[1]", OuterLoopConfig::KP, |c| c.outer_loop.kp[1];
    "controller.outer_loop.kd_x", "controller.outer_loop.kd[0]", OuterLoopConfig::KD, |c| c.outer_loop.kd[0];
    "controller.outer_loop.kd_y", "controller.outer_loop.kd[1]", OuterLoopConfig::KD, |c| c.outer_loop.kd[1];
    "controller.outer_loop.max_tilt", "controller.outer_loop.max_tilt", OuterLoopConfig::MAX_TILT, |c| c.outer_loop.max_tilt;
    "controller.outer_loop.min_vertical_acceleration", "controller.outer_loop.min_vertical_acceleration", OuterLoopConfig::MIN_VERTICAL_ACCELERATION, |c| c.outer_loop.min_vertical_acceleration;
    "controller.reference_offset.x", "controller.reference_offset.x", ReferenceOffset::POSITION, |c| c.reference_offset.x;
    "controller.reference_offset.y", "controller.reference_offset.y", ReferenceOffset::POSITION, |c| c.reference_offset.y;
    "controller.reference_offset.z", "controller.reference_offset.z", ReferenceOffset::POSITION, |c| c.reference_offset.z;
    "controller.reference_offset.yaw", "controller.reference_offset.yaw", ReferenceOffset::YAW, |c| c.reference_offset.yaw;
}

/// A change asked for that cannot be made: the key, or its value, with what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuningError {
    /// No parameter has this key.
    #[error("{key:?} is not a parameter that can be set in flight: expected one of {allowed} (every key: kestrel set --list)")]
    UnknownKey {
        /// The key asked for.
        key: String,
        /// The keys of its section that can be set (every key when the section has none),
        /// comma-separated.
        allowed: String,
    },
    /// `KEY=VALUE` without its `=`.
    #[error("{text:?} is not a change: expected KEY=VALUE, e.g. controller.pd.kp_z=30")]
    NotAChange {
        /// What was given.
        text: String,
    },
    /// The value is not a number, or not within the key's range.
    #[error("{0}")]
    Value(InvalidParameter),
}

/// One change: the parameter at `index` of [`TUNABLE`] takes `value`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Change {
    pub index: usize,
    pub value: f64,
}

impl Change {
    /// The change `KEY=VALUE` asks for, its value checked against the key's range.
    pub fn parse(text: &str) -> Result<Self, TuningError> {
        let Some((key, value)) = text.split_once('=') else { return Err(TuningError::NotAChange { text: text.to_string() }) };
        let (key, value) = (key.trim(), value.trim());
        let index = index_of(key)?;
        let tunable = &TUNABLE[index];
        let number: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| TuningError::Value(InvalidParameter::new(key, value, &tunable.range.allowed())))?;
        tunable.range.check(key, number).map_err(TuningError::Value)?;
        Ok(Self { index, value: number })
    }

    pub fn key(&self) -> &'static str {
        TUNABLE[self.index].key
    }
}

/// `controller.pd.kp_z = 30`, the value as a configuration file writes it.
impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match TUNABLE.get(self.index) {
            Some(tunable) => write!(f, "{} = {}", tunable.key, vehicle::bounds::number(self.value)),
            None => write!(f, "parameter {} = {}", self.index, vehicle::bounds::number(self.value)),
        }
    }
}

/// The index in [`TUNABLE`] of `key`.
pub fn index_of(key: &str) -> Result<usize, TuningError> {
    TUNABLE.iter().position(|t| t.key == key).ok_or_else(|| {
        let section = key.rsplit_once('.').map_or(key, |(section, _)| section);
        let near: Vec<&str> = TUNABLE.iter().map(|t| t.key).filter(|k| k.rsplit_once('.').is_some_and(|(s, _)| s == section)).collect();
        let keys = if near.is_empty() { TUNABLE.iter().map(|t| t.key).collect() } else { near };
        TuningError::UnknownKey { key: key.to_string(), allowed: keys.join(", ") }
    })
}

impl ControllerConfig {
    /// The value of the parameter at `index` of [`TUNABLE`].
    pub fn tunable(&self, index: usize) -> Option<f64> {
        place(&mut self.clone(), index).map(|v| *v)
    }

    /// Apply `change`; the configuration as a whole is then checked, so that a change never
    /// leaves one that a file could not give.
    pub fn apply(&mut self, change: &Change) -> Result<(), TuningError> {
        let mut changed = self.clone();
        *place(&mut changed, change.index).ok_or_else(|| TuningError::UnknownKey {
            key: format!("index {}", change.index),
            allowed: format!("0..{}", TUNABLE.len()),
        })? = change.value;
        changed.validate().map_err(TuningError::Value)?;
        *self = changed;
        Ok(())
    }

    /// Set every parameter whose bit is set in `changed` to its value in `values` (the indices
    /// of [`TUNABLE`]); bits of no parameter are ignored. Allocation-free.
    pub fn retune(&mut self, changed: u64, values: &[f64; MAX_TUNABLE]) {
        let mut bits = changed;
        while bits != 0 {
            let index = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            if let Some(place) = place(self, index) {
                *place = values[index];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_tunable_key_is_one_number_of_the_configuration_and_fits_the_mask() {
        assert!(TUNABLE.len() <= MAX_TUNABLE);
        let defaults = ControllerConfig::default();
        for (index, tunable) in TUNABLE.iter().enumerate() {
            assert_eq!(index_of(tunable.key), Ok(index));
            // Each index moves its own number and no other.
            let mut config = defaults.clone();
            let mut values = [0.0; MAX_TUNABLE];
            values[index] = (tunable.range.min + tunable.range.max) / 2.0;
            config.retune(1 << index, &values);
            assert_eq!(config.tunable(index), Some(values[index]), "{}", tunable.key);
            let moved = (0..TUNABLE.len()).filter(|&i| config.tunable(i) != defaults.tunable(i)).count();
            assert!(moved <= 1, "{} moved {moved} numbers", tunable.key);
        }
        assert_eq!(defaults.tunable(TUNABLE.len()), None);
    }

    #[test]
    fn a_change_is_refused_naming_its_key_its_value_and_what_is_allowed() {
        assert_eq!(Change::parse("controller.pd.kp_z = 30").map(|c| (c.key(), c.value)), Ok(("controller.pd.kp_z", 30.0)));
        let out_of_range = Change::parse("controller.pd.kp_z=-1").unwrap_err().to_string();
        assert!(
            out_of_range.contains("controller.pd.kp_z") && out_of_range.contains("-1") && out_of_range.contains("[0, 100000]"),
            "{out_of_range}"
        );
        let not_a_number = Change::parse("controller.pd.kp_z=fast").unwrap_err().to_string();
        assert!(not_a_number.contains("fast"), "{not_a_number}");
        let unknown = Change::parse("controller.pd.kp_q=1").unwrap_err().to_string();
        assert!(unknown.contains("controller.pd.kp_q") && unknown.contains("controller.pd.kp_z"), "{unknown}");
        assert!(matches!(Change::parse("controller.pd.kp_z"), Err(TuningError::NotAChange { .. })));
    }

    #[test]
    fn a_zero_offset_leaves_the_reference_bit_for_bit() {
        let mut sample = ReferenceSample::default();
        sample.position[2].value = -0.0;
        let moved = ReferenceOffset::default().applied_to(sample);
        assert_eq!(moved.position[2].value.to_bits(), (-0.0f64).to_bits());
        let up = ReferenceOffset { z: 0.5, ..ReferenceOffset::default() }.applied_to(sample);
        assert_eq!(up.position[2].value, 0.5);
    }
}
