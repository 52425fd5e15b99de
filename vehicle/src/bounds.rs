//! What a configuration value may be, in one place for every section (docs/model.md §2): the
//! finite range of each physical value, and the deserializer of every fixed-length array key.
//!
//! Each range is generous (it covers every vehicle from a 10 g micro quadrotor to a 1 t one) but
//! finite, so that no accepted value overflows or diverges in the first tick because of its
//! size. A check names the key relative to its section; the configuration layer prefixes the
//! section (`mass` becomes `vehicle.mass`).

use serde::{Deserialize, Deserializer};

/// A configuration value outside what the model allows. `key` is relative to the section that
/// holds it; the configuration layer prefixes the section name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {allowed}")]
pub struct InvalidParameter {
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl InvalidParameter {
    pub fn new(key: &str, value: impl ToString, allowed: &str) -> Self {
        Self { key: key.to_string(), value: value.to_string(), allowed: allowed.to_string() }
    }
}

/// The phrase between a rejected value and what is allowed, in every message about a value:
/// `VALUE is not allowed: expected ALLOWED`. The configuration layer recognises it in a parse
/// error to name the full key (see [`split_not_allowed`]).
pub const NOT_ALLOWED: &str = " is not allowed: expected ";

/// `VALUE is not allowed: expected ALLOWED`.
pub fn not_allowed(value: &str, allowed: &str) -> String {
    format!("{value}{NOT_ALLOWED}{allowed}")
}

/// The (value, allowed) of a message [`not_allowed`] wrote, if it is one.
pub fn split_not_allowed(message: &str) -> Option<(&str, &str)> {
    message.split_once(NOT_ALLOWED)
}

/// A number as a person writes it in a configuration file: `2.7`, `-2`, `1e-300`, `1e308`,
/// `NaN`, `inf`. Rust's `Display` writes 1e-300 with three hundred digits.
pub fn number(value: f64) -> String {
    let magnitude = value.abs();
    if value.is_finite() && magnitude != 0.0 && !(1e-4..1e16).contains(&magnitude) {
        format!("{value:e}")
    } else {
        format!("{value}")
    }
}

/// A closed range [min, max] of finite values in `unit`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
    /// The unit as docs/model.md writes it (`kg`, `m/s`, `1/s`); empty for a pure number.
    pub unit: &'static str,
}

impl Range {
    pub const fn new(min: f64, max: f64, unit: &'static str) -> Self {
        Self { min, max, unit }
    }

    /// Whether `value` lies in the range (NaN and the infinities never do).
    pub fn contains(&self, value: f64) -> bool {
        value >= self.min && value <= self.max
    }

    /// `a number in [0.01, 1000] kg`: what the messages say is allowed.
    pub fn allowed(&self) -> String {
        let unit = if self.unit.is_empty() { String::new() } else { format!(" {}", self.unit) };
        format!("a number in [{}, {}]{unit}", number(self.min), number(self.max))
    }

    /// Check `value` of `key`.
    pub fn check(&self, key: &str, value: f64) -> Result<(), InvalidParameter> {
        if self.contains(value) {
            Ok(())
        } else {
            Err(InvalidParameter::new(key, number(value), &self.allowed()))
        }
    }

    /// Check every value of a per-channel array `key`; a bad one is named `key[i]`.
    pub fn check_each(&self, key: &str, values: &[f64]) -> Result<(), InvalidParameter> {
        for (i, &value) in values.iter().enumerate() {
            self.check(&format!("{key}[{i}]"), value)?;
        }
        Ok(())
    }
}

/// The channels of a per-channel array key, in order (docs/model.md §1).
pub const CHANNELS: [&str; 4] = ["z", "phi", "theta", "psi"];
/// The axes of the outer loop's arrays.
pub const HORIZONTAL: [&str; 2] = ["x", "y"];
/// The axes of a position.
pub const POSITION: [&str; 3] = ["x", "y", "z"];

/// `4 values (z, phi, theta, psi)`: what a fixed-length array key must hold.
pub fn expected_values(names: &[&str]) -> String {
    format!("{} values ({})", names.len(), names.join(", "))
}

/// Most values of a wrong-length array that a message shows.
const SHOWN: usize = 8;

/// An array of exactly `N` numbers, or an error that says how many it must hold and shows what
/// was given: serde reads `[f64; N]` by taking the first N values, and the TOML reader does not
/// check for more, so a fifth gain would be dropped without a word.
fn exactly<'de, D: Deserializer<'de>, const N: usize>(deserializer: D, names: [&str; N]) -> Result<[f64; N], D::Error> {
    let values = Vec::<f64>::deserialize(deserializer)?;
    <[f64; N]>::try_from(values).map_err(|values| {
        let mut shown: Vec<String> = values.iter().take(SHOWN).map(|&v| number(v)).collect();
        if values.len() > SHOWN {
            shown.push(format!("... ({} values)", values.len()));
        }
        serde::de::Error::custom(not_allowed(&format!("[{}]", shown.join(", ")), &expected_values(&names)))
    })
}

/// `#[serde(deserialize_with = "vehicle::bounds::channels")]`: one value per channel z, phi,
/// theta, psi.
pub fn channels<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 4], D::Error> {
    exactly(deserializer, CHANNELS)
}

/// `#[serde(deserialize_with = "vehicle::bounds::horizontal")]`: one value per axis x, y.
pub fn horizontal<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 2], D::Error> {
    exactly(deserializer, HORIZONTAL)
}

/// `#[serde(deserialize_with = "vehicle::bounds::position")]`: a position x, y, z.
pub fn position<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 3], D::Error> {
    exactly(deserializer, POSITION)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_written_as_a_person_writes_them() {
        assert_eq!(number(2.7), "2.7");
        assert_eq!(number(-2.0), "-2");
        assert_eq!(number(0.0), "0");
        assert_eq!(number(1e-300), "1e-300");
        assert_eq!(number(1e308), "1e308");
        assert_eq!(number(0.001), "0.001");
        assert_eq!(number(f64::NAN), "NaN");
        assert_eq!(number(f64::INFINITY), "inf");
        assert_eq!(number(f64::NEG_INFINITY), "-inf");
    }

    #[test]
    fn a_range_is_closed_and_finite() {
        let range = Range::new(0.01, 1000.0, "kg");
        assert!(range.contains(0.01) && range.contains(1000.0) && range.contains(2.7));
        for bad in [0.0, 0.009, 1000.1, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e308, 1e-300] {
            assert!(!range.contains(bad), "{bad}");
        }
        assert_eq!(range.allowed(), "a number in [0.01, 1000] kg");
        let error = range.check("mass", 1e-300).unwrap_err();
        assert_eq!((error.key.as_str(), error.value.as_str()), ("mass", "1e-300"));
        assert_eq!(Range::new(0.0, 1e5, "").allowed(), "a number in [0, 100000]");
        assert_eq!(range.check_each("m", &[1.0, 2.0, 0.0]).unwrap_err().key, "m[2]");
    }

    #[test]
    fn a_not_allowed_message_splits_back() {
        let message = not_allowed("[1, 2]", &expected_values(&CHANNELS));
        assert_eq!(message, "[1, 2] is not allowed: expected 4 values (z, phi, theta, psi)");
        assert_eq!(split_not_allowed(&message), Some(("[1, 2]", "4 values (z, phi, theta, psi)")));
        assert_eq!(split_not_allowed("invalid type: string"), None);
    }
}
