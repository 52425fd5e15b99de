//! The quadrotor simulator of Kestrel: everything the physical world does, and nothing else.
//!
//! This crate is the pure part of the `plant` role: the 12-state rigid-body equations
//! integrated by RK4, ground contact, Dryden turbulence and its coupling into disturbance
//! accelerations, sensor noise, the seeded random streams that make all of it reproducible, and
//! the truth and command digests (docs/model.md, sections 4-7 and 17). The vehicle itself —
//! state, parameters, mixer, ground effect — is `kestrel-vehicle`, shared with the observer and
//! the controllers. It performs no I/O and allocates nothing per step.

pub mod digest;
pub mod dryden;
pub mod dynamics;
pub mod plant;
pub mod rng;
pub mod sensors;
pub mod wind;

pub use digest::{Digest, TruthRecord};
pub use dryden::{DrydenTurbulence, Gust, TurbulenceError};
pub use dynamics::{Disturbance, Integrator};
pub use plant::{Plant, PlantConfig, StepSample, Touchdown};
pub use sensors::{SensorNoise, SensorNoiseParams};
pub use wind::{CouplingMode, Wind, WindParams};
// The vehicle types of the plant's own API, so that a user of the simulator needs one crate.
pub use vehicle::{clamp_thrusts, ground_effect_factor, mix, GroundEffectMode, InvalidParameter, State, Thrusts, VehicleParams, Wrench};
