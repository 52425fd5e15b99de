//! The quadrotor plant of Kestrel: everything the physical world does, and nothing else.
//!
//! This crate is the pure part of the `plant` role (ARCHITECTURE 1): vehicle parameters
//! (SPEC 1), the rotor mixer and the 12-state rigid-body equations integrated by RK4 (SPEC 2),
//! ground effect (SPEC 3), Dryden turbulence and its coupling into disturbance accelerations
//! (SPEC 4), sensor noise (SPEC 5), and the seeded random streams that make all of it
//! reproducible (SPEC 4.2). It performs no I/O and allocates nothing per step; the process glue
//! lives in `runtime`.

pub mod digest;
pub mod dryden;
pub mod dynamics;
pub mod ground_effect;
pub mod nominal;
pub mod params;
pub mod plant;
pub mod rng;
pub mod rotors;
pub mod sensors;
pub mod state;
pub mod wind;

pub use digest::Digest;
pub use dryden::{DrydenTurbulence, Gust, TurbulenceError};
pub use dynamics::{Disturbance, Integrator};
pub use ground_effect::{ground_effect_factor, GroundEffectMode};
pub use params::{InvalidParameter, VehicleParams};
pub use plant::{Plant, PlantConfig, StepSample, Touchdown};
pub use rotors::{clamp_thrusts, mix, Thrusts, Wrench};
pub use sensors::{SensorNoise, SensorNoiseParams};
pub use state::State;
pub use wind::{CouplingMode, Wind, WindParams};
