//! The quadrotor as every role sees it: its 12-element state, its physical parameters, the
//! rotor wrench and the mixer that inverts it, the ground-effect factor, and the nominal channel
//! model the observer and the controllers assume (docs/model.md, sections 2-5 and 8).
//!
//! The simulator (`plant`) and the control math (`observer`, `controller`) share this crate and
//! nothing else: a controller links no random generator and no turbulence model.

pub mod bounds;
pub mod ground_effect;
pub mod nominal;
pub mod params;
pub mod rotors;
pub mod state;

pub use bounds::Range;
pub use ground_effect::{ground_effect_factor, GroundEffectMode};
pub use nominal::NominalModel;
pub use params::{InvalidParameter, VehicleParams};
pub use rotors::{clamp_thrusts, mix, Thrusts, Wrench};
pub use state::State;
