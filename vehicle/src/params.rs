//! Vehicle parameters (docs/model.md §2), with the true and nominal split that model uncertainty uses.

use serde::{Deserialize, Serialize};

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

/// Check that `value` is finite and strictly positive.
pub fn require_positive(key: &str, value: f64) -> Result<(), InvalidParameter> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(InvalidParameter::new(key, value, "a finite number > 0"))
    }
}

/// Check that `value` is finite and not negative.
pub fn require_non_negative(key: &str, value: f64) -> Result<(), InvalidParameter> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(InvalidParameter::new(key, value, "a finite number >= 0"))
    }
}

/// Physical parameters of the quadrotor (docs/model.md §2). The plant integrates with the *true* set; the
/// observer and controllers use a *nominal* set, which differ when a scenario applies model
/// uncertainty (docs/model.md §14, `s3`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    /// M, kg.
    pub mass: f64,
    /// g, m/s^2.
    pub gravity: f64,
    /// Ix, kg m^2.
    pub inertia_x: f64,
    /// Iy, kg m^2.
    pub inertia_y: f64,
    /// Iz, kg m^2.
    pub inertia_z: f64,
    /// l, centre to rotor axis, m.
    pub arm_length: f64,
    /// r, m.
    pub rotor_radius: f64,
    /// d_h, distance between adjacent rotor axes, m (sqrt(2) l on an X frame).
    pub rotor_spacing: f64,
    /// C_fm, rotor drag torque over thrust, m. Not given by the paper (docs/model.md §2).
    pub drag_torque_ratio: f64,
    /// T_max per rotor, N; `0` disables the limit. Not given by the paper (docs/model.md §2).
    pub thrust_max: f64,
    /// b, the span of the Dryden angular-rate filters, m.
    pub span: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass: 2.7,
            gravity: 9.81,
            inertia_x: 0.0173,
            inertia_y: 0.0173,
            inertia_z: 0.0223,
            arm_length: 0.225,
            rotor_radius: 0.127,
            rotor_spacing: 0.32,
            drag_torque_ratio: 0.016,
            thrust_max: 16.5,
            span: 0.45,
        }
    }
}

impl VehicleParams {
    /// The vehicle as it really is when the nominal model is off by the given relative factors:
    /// true M = M_nom (1 + mass_error), true I = I_nom (1 + inertia_error) (docs/model.md §14, `s3`).
    pub fn with_uncertainty(&self, mass_error: f64, inertia_error: f64) -> Self {
        Self {
            mass: self.mass * (1.0 + mass_error),
            inertia_x: self.inertia_x * (1.0 + inertia_error),
            inertia_y: self.inertia_y * (1.0 + inertia_error),
            inertia_z: self.inertia_z * (1.0 + inertia_error),
            ..*self
        }
    }

    /// Per-rotor thrust that holds the vehicle still with ground-effect factor `ground_effect`.
    pub fn hover_thrust(&self, ground_effect: f64) -> f64 {
        self.mass * self.gravity / (4.0 * ground_effect)
    }

    /// Reject values that make the model meaningless.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        require_positive("mass", self.mass)?;
        require_positive("gravity", self.gravity)?;
        require_positive("inertia_x", self.inertia_x)?;
        require_positive("inertia_y", self.inertia_y)?;
        require_positive("inertia_z", self.inertia_z)?;
        require_positive("arm_length", self.arm_length)?;
        require_positive("rotor_radius", self.rotor_radius)?;
        require_positive("rotor_spacing", self.rotor_spacing)?;
        require_positive("drag_torque_ratio", self.drag_torque_ratio)?;
        require_non_negative("thrust_max", self.thrust_max)?;
        require_positive("span", self.span)?;
        if self.thrust_max > 0.0 && 4.0 * self.thrust_max <= self.mass * self.gravity {
            return Err(InvalidParameter::new(
                "thrust_max",
                self.thrust_max,
                "0 (no limit) or more than M g / 4 (the vehicle must be able to hover)",
            ));
        }
        Ok(())
    }
}
