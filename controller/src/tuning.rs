//! What can be changed in a flight while it flies (`kestrel set`, docs/architecture.md §7,
//! "Parameters in flight"): the built-in laws' gains, the outer loop's, and an offset of the
//! reference (a setpoint moved). Each is one number of the `[controller]` section, known by its
//! key and by its index in [`TUNABLE`], the order in which the protocol names it (a
//! `ParameterSet` acknowledgement carries the index and the value, docs/protocol.md).
//!
//! A law of one's own has its gains in its own table, `[controller.laws.NAME]`; a key of it is
//! tunable once the flight declares its range in `[controller.tunable.NAME]` (`KEY = [MIN, MAX]`,
//! checked against the law's own `LawGains::validate` when the law reads its table). Those keys
//! follow [`TUNABLE`]'s, in the order of the declarations' names and keys, as
//! `controller.laws.NAME.KEY` ([`ControllerConfig::tunables`]): their indices are the flight's.
//!
//! A change reaches a controller as a mask of the indices changed at its tick and their values
//! ([`crate::Controller::retune`]): fixed size, so that applying it allocates nothing.

use std::borrow::Cow;
use std::collections::BTreeMap;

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

/// `[controller.tunable.NAME]`, by NAME: the keys of the law table `[controller.laws.NAME]` that
/// may be set in flight, each with the range its value may take, `[MIN, MAX]`.
pub type LawTunables = BTreeMap<String, BTreeMap<String, [f64; 2]>>;

/// One number that can be changed in flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Tunable {
    /// Its key, as `kestrel set` takes it: `controller.pd.kp_z` (a channel's element of an
    /// array is named by the channel: `_z`, `_phi`, `_theta`, `_psi`, as docs/model.md §1 names them; the outer loop's `_x`,
    /// `_y`).
    pub key: Cow<'static, str>,
    /// Where it stands in the configuration file: `controller.pd.kp[0]`.
    pub config_key: Cow<'static, str>,
    /// The values allowed, as the configuration allows them.
    pub range: Range,
}

macro_rules! tunables {
    ($($key:literal, $config_key:literal, $range:expr, |$c:ident| $place:expr;)*) => {
        /// Every parameter that can be changed in flight, in index order (the protocol's).
        pub const TUNABLE: &[Tunable] = &[$(Tunable { key: Cow::Borrowed($key), config_key: Cow::Borrowed($config_key), range: $range }),*];

        /// The number at `index` of [`TUNABLE`] in `config`.
        fn builtin_place(config: &mut ControllerConfig, index: usize) -> Option<&mut f64> {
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
    /// A key of a law's own table whose range the flight does not declare.
    #[error(
        "{key:?} cannot be set in flight: [controller.tunable.{table}] declares {declared} (a key of a law's own table is tunable once the flight's configuration declares its range there, KEY = [MIN, MAX])"
    )]
    Undeclared {
        /// The key asked for.
        key: String,
        /// Its law's table.
        table: String,
        /// The keys the flight declares for that table, or `no key`.
        declared: String,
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

/// One change: the parameter at `index` of the flight's [`ControllerConfig::tunables`] takes
/// `value`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Change {
    pub index: usize,
    pub value: f64,
}

/// The key prefix of a law's own table: `controller.laws.NAME.KEY`.
const LAW_PREFIX: &str = "controller.laws.";

/// `KEY=VALUE` split in two, trimmed; neither looked at yet.
fn split_change(text: &str) -> Result<(&str, &str), TuningError> {
    let Some((key, value)) = text.split_once('=') else { return Err(TuningError::NotAChange { text: text.to_string() }) };
    Ok((key.trim(), value.trim()))
}

/// Whether `text` is a change that may be asked of some flight: `KEY=VALUE` with a number, the
/// key one of [`TUNABLE`] in its range, or a key of a law's own table (which only the flight,
/// knowing its declarations, can check further). What a requester checks before it sends.
pub fn precheck(text: &str) -> Result<(), TuningError> {
    let (key, value) = split_change(text)?;
    if key.starts_with(LAW_PREFIX) {
        let number = value.parse::<f64>().ok().filter(|v| v.is_finite());
        return number.map(|_| ()).ok_or_else(|| TuningError::Value(InvalidParameter::new(key, value, "a finite number")));
    }
    ControllerConfig::default().change(text).map(|_| ())
}

/// `controller.pd.kp_z = 30`: the change as a configuration file writes it, named by the
/// flight's `tunables`.
pub fn describe(tunables: &[Tunable], change: &Change) -> String {
    let value = vehicle::bounds::number(change.value);
    match tunables.get(change.index) {
        Some(tunable) => format!("{} = {value}", tunable.key),
        None => format!("parameter {} = {value}", change.index),
    }
}

/// The (table, key) of law-table parameter `index` (counted after [`TUNABLE`]) in `declared`.
fn law_key(declared: &LawTunables, index: usize) -> Option<(&str, &str)> {
    let nth = index.checked_sub(TUNABLE.len())?;
    declared.iter().flat_map(|(table, keys)| keys.keys().map(move |key| (table.as_str(), key.as_str()))).nth(nth)
}

/// A number of a law's table, as TOML holds it (an integer is read as the number it is).
fn as_number(value: &toml::Value) -> Option<f64> {
    match value {
        toml::Value::Float(v) => Some(*v),
        toml::Value::Integer(v) => Some(*v as f64),
        _ => None,
    }
}

impl ControllerConfig {
    /// Every parameter this flight can change, in index order: [`TUNABLE`], then the keys its
    /// `[controller.tunable.NAME]` tables declare, `controller.laws.NAME.KEY`.
    pub fn tunables(&self) -> Vec<Tunable> {
        let declared = self.tunable.iter().flat_map(|(table, keys)| keys.iter().map(move |(key, range)| (table, key, range)));
        let laws = declared.map(|(table, key, &[min, max])| {
            let key = format!("{LAW_PREFIX}{table}.{key}");
            Tunable { key: Cow::Owned(key.clone()), config_key: Cow::Owned(key), range: Range::new(min, max, "") }
        });
        TUNABLE.iter().cloned().chain(laws).collect()
    }

    /// The change `KEY=VALUE` asks of this flight, its value checked against the key's range.
    pub fn change(&self, text: &str) -> Result<Change, TuningError> {
        let (key, value) = split_change(text)?;
        let tunables = self.tunables();
        let index = match tunables.iter().position(|t| t.key == key) {
            Some(index) => index,
            None => return Err(self.unknown(key, &tunables)),
        };
        let range = &tunables[index].range;
        let number: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| TuningError::Value(InvalidParameter::new(key, value, &range.allowed())))?;
        range.check(key, number).map_err(TuningError::Value)?;
        Ok(Change { index, value: number })
    }

    /// Why `key` is not one of `tunables`: the keys of its section that are.
    fn unknown(&self, key: &str, tunables: &[Tunable]) -> TuningError {
        if let Some((table, _)) = key.strip_prefix(LAW_PREFIX).and_then(|rest| rest.rsplit_once('.')) {
            let declared = self.tunable.get(table).map(|keys| keys.keys().cloned().collect::<Vec<_>>().join(", "));
            let declared = declared.filter(|d| !d.is_empty()).unwrap_or_else(|| "no key".into());
            return TuningError::Undeclared { key: key.to_string(), table: table.to_string(), declared };
        }
        let section = key.rsplit_once('.').map_or(key, |(section, _)| section);
        let in_section = |k: &str| k.rsplit_once('.').is_some_and(|(s, _)| s == section);
        let near: Vec<&str> = tunables.iter().map(|t| t.key.as_ref()).filter(|k| in_section(k)).collect();
        let keys = if near.is_empty() { tunables.iter().map(|t| t.key.as_ref()).collect() } else { near };
        TuningError::UnknownKey { key: key.to_string(), allowed: keys.join(", ") }
    }

    /// The value of the parameter at `index` of [`ControllerConfig::tunables`].
    pub fn tunable(&self, index: usize) -> Option<f64> {
        if index < TUNABLE.len() {
            return builtin_place(&mut self.clone(), index).map(|v| *v);
        }
        let (table, key) = law_key(&self.tunable, index)?;
        self.laws.get(table)?.get(key).and_then(as_number)
    }

    /// Set the parameter at `index` to `value`; false if there is none. Allocation-free: a
    /// law table's number is replaced in place (as a float).
    fn set_tunable(&mut self, index: usize, value: f64) -> bool {
        if index < TUNABLE.len() {
            return builtin_place(self, index).map(|place| *place = value).is_some();
        }
        let Some((table, key)) = law_key(&self.tunable, index) else { return false };
        match self.laws.get_mut(table).and_then(|t| t.get_mut(key)) {
            Some(place) => {
                *place = toml::Value::Float(value);
                true
            }
            None => false,
        }
    }

    /// Apply `change`; the configuration as a whole is then checked, so that a change never
    /// leaves one that a file could not give.
    pub fn apply(&mut self, change: &Change) -> Result<(), TuningError> {
        let mut changed = self.clone();
        if !changed.set_tunable(change.index, change.value) {
            return Err(TuningError::UnknownKey {
                key: format!("index {}", change.index),
                allowed: format!("0..{}", TUNABLE.len() + self.law_tunable_count()),
            });
        }
        changed.validate().map_err(TuningError::Value)?;
        *self = changed;
        Ok(())
    }

    fn law_tunable_count(&self) -> usize {
        self.tunable.values().map(BTreeMap::len).sum()
    }

    /// Set every parameter whose bit is set in `changed` to its value in `values` (the indices
    /// of [`ControllerConfig::tunables`]); bits of no parameter are ignored. Allocation-free.
    pub fn retune(&mut self, changed: u64, values: &[f64; MAX_TUNABLE]) {
        let mut bits = changed;
        while bits != 0 {
            let index = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            self.set_tunable(index, values[index]);
        }
    }

    /// `[controller.tunable]` against the law tables: each declared range finite and ordered,
    /// of a key its table sets to a number within it; no more keys than a change's mask holds.
    /// Keys as the configuration names them within `[controller]`.
    pub(crate) fn validate_law_tunables(&self) -> Result<(), InvalidParameter> {
        let room = MAX_TUNABLE - TUNABLE.len();
        if self.law_tunable_count() > room {
            let allowed = format!("at most {room} keys in all, beside the {} built-in parameters", TUNABLE.len());
            return Err(InvalidParameter::new("tunable", format!("{} keys", self.law_tunable_count()), &allowed));
        }
        for (table, keys) in &self.tunable {
            for (key, &[min, max]) in keys {
                let declared = format!("tunable.{table}.{key}");
                if !(min.is_finite() && max.is_finite() && min <= max) {
                    let shown = format!("[{}, {}]", vehicle::bounds::number(min), vehicle::bounds::number(max));
                    return Err(InvalidParameter::new(&declared, shown, "a range [MIN, MAX] of finite numbers, MIN <= MAX"));
                }
                let Some(value) = self.laws.get(table).and_then(|t| t.get(key)).and_then(as_number) else {
                    let allowed = format!("a key that [controller.laws.{table}] sets to a number (the range of a value the flight has)");
                    return Err(InvalidParameter::new(&declared, format!("[{min}, {max}]"), &allowed));
                };
                let range = Range::new(min, max, "");
                let allowed = format!("{} (as [controller.tunable.{table}] declares)", range.allowed());
                if !range.contains(value) {
                    return Err(InvalidParameter::new(&format!("laws.{table}.{key}"), vehicle::bounds::number(value), &allowed));
                }
            }
        }
        Ok(())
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
            let midpoint = (tunable.range.min + tunable.range.max) / 2.0;
            assert_eq!(defaults.change(&format!("{}={midpoint}", tunable.key)).map(|c| c.index), Ok(index));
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
        let config = ControllerConfig::default();
        let tunables = config.tunables();
        let parsed = config.change("controller.pd.kp_z = 30").expect("a good change");
        assert_eq!(describe(&tunables, &parsed), "controller.pd.kp_z = 30");
        let out_of_range = config.change("controller.pd.kp_z=-1").unwrap_err().to_string();
        assert!(
            out_of_range.contains("controller.pd.kp_z") && out_of_range.contains("-1") && out_of_range.contains("[0, 100000]"),
            "{out_of_range}"
        );
        let not_a_number = config.change("controller.pd.kp_z=fast").unwrap_err().to_string();
        assert!(not_a_number.contains("fast"), "{not_a_number}");
        let unknown = config.change("controller.pd.kp_q=1").unwrap_err().to_string();
        assert!(unknown.contains("controller.pd.kp_q") && unknown.contains("controller.pd.kp_z"), "{unknown}");
        assert!(matches!(config.change("controller.pd.kp_z"), Err(TuningError::NotAChange { .. })));
        // A requester lets a law table's key through to the flight, which alone knows it.
        assert_eq!(precheck("controller.laws.mine.gain=2"), Ok(()));
        assert!(precheck("controller.laws.mine.gain=fast").is_err());
        assert!(precheck("controller.pd.kp_z=-1").is_err());
    }

    /// A flight with `[controller.laws.mine]` and `[controller.tunable.mine]`.
    fn with_law_table(table: &str, declared: &str) -> Result<ControllerConfig, String> {
        let text = format!("[laws.mine]\n{table}\n[tunable.mine]\n{declared}\n");
        let config: ControllerConfig = toml::from_str(&text).map_err(|e| e.to_string())?;
        config.validate().map_err(|e| e.to_string())?;
        Ok(config)
    }

    #[test]
    fn a_law_tables_declared_keys_follow_the_built_in_ones_and_change_in_place() {
        let mut config = with_law_table("gain = 2\nother = 0.5\nname = \"x\"", "other = [0.0, 1.0]\ngain = [1.0, 10.0]").expect("valid");
        let tunables = config.tunables();
        let keys: Vec<&str> = tunables[TUNABLE.len()..].iter().map(|t| t.key.as_ref()).collect();
        assert_eq!(keys, ["controller.laws.mine.gain", "controller.laws.mine.other"], "in the order of names");
        let gain = config.change("controller.laws.mine.gain=4.5").expect("in range");
        assert_eq!(gain.index, TUNABLE.len());
        assert_eq!(config.tunable(gain.index), Some(2.0), "an integer reads as its number");
        let mut values = [0.0; MAX_TUNABLE];
        values[gain.index] = 4.5;
        config.retune(1 << gain.index, &values);
        assert_eq!(config.laws["mine"]["gain"], toml::Value::Float(4.5));
        assert_eq!(config.laws["mine"]["other"], toml::Value::Float(0.5), "only its own number moved");

        let out_of_range = config.change("controller.laws.mine.gain=11").unwrap_err().to_string();
        assert!(out_of_range.contains("controller.laws.mine.gain") && out_of_range.contains("[1, 10]"), "{out_of_range}");
        let undeclared = config.change("controller.laws.mine.name=1").unwrap_err().to_string();
        assert!(undeclared.contains("[controller.tunable.mine] declares gain, other"), "{undeclared}");
        let no_table = config.change("controller.laws.theirs.gain=1").unwrap_err().to_string();
        assert!(no_table.contains("[controller.tunable.theirs] declares no key"), "{no_table}");
    }

    #[test]
    fn a_declaration_is_refused_unless_its_table_holds_the_number_within_it() {
        for (table, declared, says) in [
            ("gain = 2", "gain = [3.0, 1.0]", "tunable.mine.gain"),
            ("gain = 2", "gian = [1.0, 3.0]", "[controller.laws.mine] sets to a number"),
            ("gain = \"high\"", "gain = [1.0, 3.0]", "[controller.laws.mine] sets to a number"),
            ("gain = 5", "gain = [1.0, 3.0]", "laws.mine.gain = 5"),
        ] {
            let refused = with_law_table(table, declared).unwrap_err();
            assert!(refused.contains(says), "{table} / {declared}: {refused}");
        }
    }

    /// A law's gains: `gain` in [0, 5], as its own `validate` says.
    #[derive(Debug, Default, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Mine {
        gain: f64,
        other: f64,
    }

    impl crate::LawGains for Mine {
        const TABLE: &'static str = "mine";
        fn validate(&self) -> Result<(), InvalidParameter> {
            Range::new(0.0, 5.0, "").check("gain", self.gain)
        }
    }

    #[test]
    fn a_law_reading_its_table_refuses_a_declared_range_it_would_not_take() {
        let within = with_law_table("gain = 2\nother = 1", "gain = [1.0, 5.0]").expect("valid");
        let gains: Mine = within.law_gains().expect("the law takes both ends");
        assert_eq!((gains.gain, gains.other), (2.0, 1.0));
        let beyond = with_law_table("gain = 2", "gain = [1.0, 10.0]").expect("valid as a configuration");
        let refused = beyond.law_gains::<Mine>().unwrap_err().to_string();
        assert!(refused.contains("[controller.tunable.mine]") && refused.contains("refuses gain = 10"), "{refused}");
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
