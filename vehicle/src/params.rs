//! Vehicle parameters (docs/model.md §2), with the true and nominal split that model uncertainty uses.

use serde::{Deserialize, Serialize};

pub use crate::bounds::InvalidParameter;
use crate::bounds::{number, Range};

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

    /// M: from a 10 g micro quadrotor to a 1 t one.
    pub const MASS: Range = Range::new(0.01, 100.0, "kg");
    /// g: from a small moon's to 10 g.
    pub const GRAVITY: Range = Range::new(0.1, 100.0, "m/s^2");
    /// Ix, Iy, Iz: a micro quadrotor's 1e-5 kg m^2 with margin, to a heavy lifter's.
    pub const INERTIA: Range = Range::new(1e-6, 10.0, "kg m^2");
    /// l.
    pub const ARM_LENGTH: Range = Range::new(0.01, 10.0, "m");
    /// r; also at most half of `rotor_spacing` (see [`VehicleParams::validate`]).
    pub const ROTOR_RADIUS: Range = Range::new(0.005, 5.0, "m");
    /// d_h.
    pub const ROTOR_SPACING: Range = Range::new(0.01, 20.0, "m");
    /// C_fm: typical rotors have 0.01 to 0.05 m.
    pub const DRAG_TORQUE_RATIO: Range = Range::new(1e-4, 1.0, "m");
    /// T_max per rotor, when not 0 (no limit); it must also exceed M g / 4.
    pub const THRUST_MAX: Range = Range::new(0.0, 1e6, "N");
    /// b.
    pub const SPAN: Range = Range::new(0.01, 20.0, "m");

    /// Reject values that make the model meaningless: each in its range (docs/model.md §2.1).
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::MASS.check("mass", self.mass)?;
        Self::GRAVITY.check("gravity", self.gravity)?;
        Self::INERTIA.check("inertia_x", self.inertia_x)?;
        Self::INERTIA.check("inertia_y", self.inertia_y)?;
        Self::INERTIA.check("inertia_z", self.inertia_z)?;
        Self::ARM_LENGTH.check("arm_length", self.arm_length)?;
        Self::ROTOR_RADIUS.check("rotor_radius", self.rotor_radius)?;
        Self::ROTOR_SPACING.check("rotor_spacing", self.rotor_spacing)?;
        Self::DRAG_TORQUE_RATIO.check("drag_torque_ratio", self.drag_torque_ratio)?;
        Self::THRUST_MAX.check("thrust_max", self.thrust_max)?;
        Self::SPAN.check("span", self.span)?;
        // docs/model.md §5: adjacent rotor discs that overlap make the ground-effect factor
        // singular at the ground (and are no vehicle).
        if self.rotor_spacing < 2.0 * self.rotor_radius {
            return Err(InvalidParameter::new(
                "rotor_spacing",
                number(self.rotor_spacing),
                &format!("at least 2 rotor_radius = {} m (adjacent rotor discs must not overlap)", number(2.0 * self.rotor_radius)),
            ));
        }
        if self.thrust_max > 0.0 && 4.0 * self.thrust_max <= self.mass * self.gravity {
            return Err(InvalidParameter::new(
                "thrust_max",
                number(self.thrust_max),
                &format!(
                    "0 (no limit) or more than M g / 4 = {} N (the vehicle must be able to hover)",
                    number(self.mass * self.gravity / 4.0)
                ),
            ));
        }
        Ok(())
    }
}
