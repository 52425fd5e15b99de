//! Every physical value of the configuration has a finite range (docs/model.md §2), and a value
//! at either end of its range still flies: the configuration passes `validate`, and a short
//! in-process run with it, for every law, does not diverge. Values outside are refused.
//!
//! Each case moves one key to one end of its range from the defaults (with the companions a
//! consistent vehicle needs: a thrust limit that can lift it, rotor discs that do not overlap,
//! the drag coupling for the drag coupling's keys) and flies 300 ticks of `s1`.

use controller::laws::{BOUNDARY_LAYER, PD_KD, PD_KP, SURFACE_GAIN, SWITCHING_GAIN};
use controller::{CommandFilterConfig, LawKind, OuterLoopConfig};
use graph::config::{FailoverConfig, Range, ScenarioConfig, SwapConfig, MAXIMUM_DURATION};
use graph::{run_inprocess, Config};
use observer::ObserverConfig;
use plant::{CouplingMode, PlantConfig, SensorNoiseParams, VehicleParams, WindParams};

/// Ticks each case flies.
const TICKS: f64 = 300.0;

type Set = fn(&mut Config, f64);

/// Every numeric key with its range and how to set it.
fn cases() -> Vec<(&'static str, Range, Set)> {
    fn each4(values: &mut [f64; 4], v: f64) {
        *values = [v; 4];
    }
    vec![
        ("vehicle.mass", VehicleParams::MASS, |c, v| c.vehicle.mass = v),
        ("vehicle.gravity", VehicleParams::GRAVITY, |c, v| c.vehicle.gravity = v),
        ("vehicle.inertia_x", VehicleParams::INERTIA, |c, v| c.vehicle.inertia_x = v),
        ("vehicle.inertia_y", VehicleParams::INERTIA, |c, v| c.vehicle.inertia_y = v),
        ("vehicle.inertia_z", VehicleParams::INERTIA, |c, v| c.vehicle.inertia_z = v),
        ("vehicle.arm_length", VehicleParams::ARM_LENGTH, |c, v| c.vehicle.arm_length = v),
        ("vehicle.rotor_radius", VehicleParams::ROTOR_RADIUS, |c, v| c.vehicle.rotor_radius = v),
        ("vehicle.rotor_spacing", VehicleParams::ROTOR_SPACING, |c, v| c.vehicle.rotor_spacing = v),
        ("vehicle.drag_torque_ratio", VehicleParams::DRAG_TORQUE_RATIO, |c, v| c.vehicle.drag_torque_ratio = v),
        ("vehicle.thrust_max", VehicleParams::THRUST_MAX, |c, v| c.vehicle.thrust_max = v),
        ("vehicle.span", VehicleParams::SPAN, |c, v| c.vehicle.span = v),
        ("plant.dt", PlantConfig::DT, |c, v| c.plant.dt = v),
        ("scenario.wind", WindParams::W20, |c, v| c.scenario.wind = Some(v)),
        ("scenario.max_tilt", ScenarioConfig::MAX_TILT, |c, v| c.scenario.max_tilt = v),
        ("scenario.max_position_error", ScenarioConfig::MAX_POSITION_ERROR, |c, v| c.scenario.max_position_error = v),
        ("wind.direction", WindParams::DIRECTION, |c, v| c.wind.direction = v),
        ("wind.translational_gain", WindParams::TRANSLATIONAL_GAIN, |c, v| c.wind.translational_gain = v),
        ("wind.translational_gain (horizontal gusts)", WindParams::TRANSLATIONAL_GAIN, |c, v| {
            c.wind.translational_gain = v;
            c.wind.horizontal_gusts = true;
        }),
        ("wind.rotational_gain", WindParams::ROTATIONAL_GAIN, |c, v| c.wind.rotational_gain = v),
        ("wind.drag_coefficient", WindParams::DRAG_COEFFICIENT, |c, v| {
            c.wind.coupling = CouplingMode::Drag;
            c.wind.drag_coefficient = v;
        }),
        ("wind.rotational_drag_coefficient", WindParams::ROTATIONAL_DRAG_COEFFICIENT, |c, v| {
            c.wind.coupling = CouplingMode::Drag;
            c.wind.rotational_drag_coefficient = v;
        }),
        ("wind.ramp_time", WindParams::RAMP_TIME, |c, v| {
            c.wind.coupling = CouplingMode::Drag;
            c.wind.ramp_time = v;
        }),
        ("wind.roughness_length", WindParams::ROUGHNESS_LENGTH, |c, v| {
            c.wind.coupling = CouplingMode::Drag;
            c.wind.roughness_length = v;
        }),
        ("wind.noise_sample_time", WindParams::NOISE_SAMPLE_TIME, |c, v| c.wind.noise_sample_time = v),
        ("noise.position", SensorNoiseParams::POSITION, |c, v| c.noise.position = v),
        ("noise.velocity", SensorNoiseParams::VELOCITY, |c, v| c.noise.velocity = v),
        ("noise.attitude", SensorNoiseParams::ATTITUDE, |c, v| c.noise.attitude = v),
        ("noise.rate", SensorNoiseParams::RATE, |c, v| c.noise.rate = v),
        ("noise.correlation_time", SensorNoiseParams::CORRELATION_TIME, |c, v| {
            c.noise = SensorNoiseParams { correlation_time: v, ..SensorNoiseParams::scenario3() }
        }),
        ("observer.eta", ObserverConfig::ETA, |c, v| each4(&mut c.observer.eta, v)),
        ("observer.w0", ObserverConfig::W0, |c, v| c.observer.w0 = v),
        ("controller.outer_loop.kp", OuterLoopConfig::KP, |c, v| c.controller.outer_loop.kp = [v; 2]),
        ("controller.outer_loop.kd", OuterLoopConfig::KD, |c, v| c.controller.outer_loop.kd = [v; 2]),
        ("controller.outer_loop.max_tilt", OuterLoopConfig::MAX_TILT, |c, v| c.controller.outer_loop.max_tilt = v),
        ("controller.outer_loop.min_vertical_acceleration", OuterLoopConfig::MIN_VERTICAL_ACCELERATION, |c, v| {
            c.controller.outer_loop.min_vertical_acceleration = v
        }),
        ("controller.command_filter.natural_frequency", CommandFilterConfig::NATURAL_FREQUENCY, |c, v| {
            c.controller.command_filter.natural_frequency = v
        }),
        ("controller.command_filter.damping", CommandFilterConfig::DAMPING, |c, v| c.controller.command_filter.damping = v),
        ("controller.dsmndobc.k1", SURFACE_GAIN, |c, v| each4(&mut c.controller.dsmndobc.k1, v)),
        ("controller.dsmndobc.k2", SURFACE_GAIN, |c, v| each4(&mut c.controller.dsmndobc.k2, v)),
        ("controller.dsmndobc.sigma", SURFACE_GAIN, |c, v| each4(&mut c.controller.dsmndobc.sigma, v)),
        ("controller.pd.kp", PD_KP, |c, v| each4(&mut c.controller.pd.kp, v)),
        ("controller.pd.kd", PD_KD, |c, v| each4(&mut c.controller.pd.kd, v)),
        ("controller.smc.k1", SURFACE_GAIN, |c, v| each4(&mut c.controller.smc.k1, v)),
        ("controller.smc.k2", SURFACE_GAIN, |c, v| each4(&mut c.controller.smc.k2, v)),
        ("controller.smc.switching_gain", SWITCHING_GAIN, |c, v| each4(&mut c.controller.smc.switching_gain, v)),
        ("controller.smc.boundary_layer", BOUNDARY_LAYER, |c, v| c.controller.smc.boundary_layer = v),
        ("swap.tolerance", SwapConfig::TOLERANCE, |c, v| c.swap.tolerance = v),
        ("failover.safe_thrust", FailoverConfig::SAFE_THRUST, |c, v| c.failover.safe_thrust = v),
    ]
}

/// The companions a vehicle needs to be one: a thrust limit that lifts it (the default's
/// thrust-to-weight of 2.5) and rotor discs that do not overlap. A mass at an end of its range
/// is flown as the default vehicle scaled to it (inertia and thrust limit in proportion): a
/// 10 g body with the 2.7 kg body's inertia cannot make a torque without lifting off.
fn consistent(config: &mut Config, key: &str) {
    let v = &mut config.vehicle;
    if key == "vehicle.mass" {
        let scale = v.mass / VehicleParams::default().mass;
        v.inertia_x *= scale;
        v.inertia_y *= scale;
        v.inertia_z *= scale;
        v.thrust_max *= scale;
    }
    if v.thrust_max > 0.0 && 4.0 * v.thrust_max <= v.mass * v.gravity {
        v.thrust_max = 2.5 * v.mass * v.gravity / 4.0;
    }
    if v.rotor_spacing < 2.0 * v.rotor_radius {
        if key == "vehicle.rotor_spacing" {
            v.rotor_radius = v.rotor_spacing / 2.0;
        } else {
            v.rotor_spacing = 2.0 * v.rotor_radius;
        }
    }
}

/// `key` at `value`, consistent, for a short run.
fn config_at(key: &str, set: Set, value: f64) -> Config {
    let mut config = Config::default();
    set(&mut config, value);
    consistent(&mut config, key);
    config.scenario.duration = Some(TICKS * config.plant.dt);
    config
}

#[test]
fn the_extremes_of_every_range_validate_and_fly() {
    let mut failures = Vec::new();
    for (key, range, set) in cases() {
        for value in [range.min, range.max] {
            let config = config_at(key, set, value);
            if let Err(error) = config.validate() {
                failures.push(format!("{key} = {value}: refused: {error}"));
                continue;
            }
            for law in LawKind::ALL {
                match run_inprocess(&config, law, |_| {}) {
                    Err(error) => failures.push(format!("{key} = {value}, {}: {error}", law.name())),
                    Ok(outcome) => {
                        if let Some(d) = outcome.divergence {
                            failures.push(format!("{key} = {value}, {}: diverged at tick {}: {}", law.name(), d.tick, d.cause));
                        } else if outcome.ticks != TICKS as u64 {
                            failures.push(format!("{key} = {value}, {}: {} ticks", law.name(), outcome.ticks));
                        }
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "{} extremes do not fly:\n{}", failures.len(), failures.join("\n"));
}

/// A run of a day validates; one step more than a day, or less than a step, does not.
#[test]
fn the_duration_is_bounded_by_a_day_and_a_step() {
    let with = |duration: f64, dt: f64| {
        let mut config = Config::default();
        config.plant.dt = dt;
        config.scenario.duration = Some(duration);
        config.validate()
    };
    with(MAXIMUM_DURATION, 0.001).expect("a day");
    with(ScenarioConfig::DURATION.min, PlantConfig::DT.min).expect("one step of the shortest dt");
    for (duration, dt) in
        [(MAXIMUM_DURATION + 1.0, 0.001), (0.0005, 0.001), (0.0, 0.001), (-1.0, 0.001), (f64::NAN, 0.001), (f64::INFINITY, 0.001)]
    {
        let error = with(duration, dt).expect_err("refused").to_string();
        assert!(error.contains("scenario.duration") && error.contains("86400"), "{duration}: {error}");
    }
}

/// Just outside each end, and the values that are never physical, are refused naming the key.
#[test]
fn values_outside_every_range_are_refused_naming_the_key() {
    for (key, range, set) in cases() {
        let below = range.min - range.min.abs().max(1.0) * 1e-9;
        let above = range.max + range.max.abs().max(1.0) * 1e-9;
        for value in [below, above, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e308, -1e308] {
            let mut config = Config::default();
            set(&mut config, value);
            let error = config.validate().expect_err(&format!("{key} = {value} accepted")).to_string();
            let bare = key.split(' ').next().unwrap();
            assert!(error.contains(&format!("`{bare}")), "{key} = {value}: {error}");
            assert!(error.contains("is not allowed: expected"), "{key} = {value}: {error}");
        }
    }
}
