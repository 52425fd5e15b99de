//! Equations of motion and their RK4 integration (docs/model.md §4), run through `plant::Plant`.

use nalgebra::Vector3;
use plant::{mix, GroundEffectMode, Plant, PlantConfig, SensorNoiseParams, State, Thrusts, VehicleParams, WindParams, Wrench};

/// Wind off: W20 = 0 gives zero gust scales, so the disturbance is exactly zero (docs/model.md §6).
fn still_air() -> WindParams {
    WindParams { w20: 0.0, ..WindParams::default() }
}

fn plant_at(z: f64, ground_effect: GroundEffectMode, dt: f64, substeps: u32) -> Plant {
    let config = PlantConfig { dt, substeps, ground_effect };
    let start = State::at_rest(Vector3::new(0.0, 0.0, z), 0.0);
    Plant::new(VehicleParams::default(), config, &still_air(), &SensorNoiseParams::default(), start, [0.0; 4], 1)
        .expect("altitude inside the wind model")
}

/// One tick in the order of the plant's contract: sample, then apply the thrusts over the step.
fn tick(plant: &mut Plant, thrusts: &Thrusts) {
    plant.sample().expect("altitude inside the wind model");
    plant.apply(thrusts);
}

/// docs/model.md §4: with delta = 1 (ground effect off), no wind and T_i = M g / 4 on every rotor, zdd = 0
/// and no torque acts, so a vehicle at rest at z = 2 m stays there: checked at every one of the
/// 10 000 ticks of 10 s at dt = 1 ms, to 1e-9 m, with the attitude exactly level.
#[test]
fn exact_hover_thrust_holds_position() {
    let vehicle = VehicleParams::default();
    let hover = vehicle.mass * vehicle.gravity / 4.0;
    let mut plant = plant_at(2.0, GroundEffectMode::Off, 0.001, 1);
    for _ in 0..10_000 {
        tick(&mut plant, &[hover; 4]);
        let state = plant.state();
        let error = (state.position - Vector3::new(0.0, 0.0, 2.0)).abs().max();
        assert!(error <= 1e-9, "at t = {} s the vehicle moved {error:e} m", plant.time());
        assert_eq!(state.attitude, Vector3::zeros());
        assert_eq!(state.attitude_rate, Vector3::zeros());
    }
    assert!((plant.time() - 10.0).abs() < 1e-9);
}

/// docs/model.md §4: with zero thrust the only force is gravity, so z(t) = z0 - g t^2 / 2 and
/// vz(t) = -g t. RK4 is exact on this quadratic, so the plant follows it to 1e-9 m at every
/// tick of 4 s from 100 m (ground effect off, wind off).
#[test]
fn free_fall_follows_the_parabola() {
    let g = VehicleParams::default().gravity;
    let dt = 0.001;
    let mut plant = plant_at(100.0, GroundEffectMode::Off, dt, 1);
    for _ in 0..4000 {
        tick(&mut plant, &[0.0; 4]);
        let t = plant.tick() as f64 * dt;
        let state = plant.state();
        let z_error = state.position.z - (100.0 - 0.5 * g * t * t);
        assert!(z_error.abs() <= 1e-9, "z off the parabola by {z_error:e} m at t = {t}");
        assert!((state.velocity.z + g * t).abs() <= 1e-9, "vz = {} at t = {t}", state.velocity.z);
        assert_eq!((state.position.x, state.position.y), (0.0, 0.0));
    }
    assert!(plant.touchdown().is_none());
}

/// The true state after `duration` under constant `thrusts`, stepping at `dt` with `substeps`.
fn final_state(thrusts: &Thrusts, dt: f64, substeps: u32, duration: f64) -> [f64; 12] {
    let mut plant = plant_at(0.25, GroundEffectMode::SanchezCuevas, dt, substeps);
    let steps = (duration / dt).round() as u64;
    for _ in 0..steps {
        tick(&mut plant, thrusts);
    }
    assert!(plant.touchdown().is_none(), "the manoeuvre must stay airborne (contact is not smooth)");
    plant.state().to_array()
}

fn max_difference(a: &[f64; 12], b: &[f64; 12]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// docs/model.md §4 "classical RK4": the global error is O(dt^4), so halving dt divides it by about 16.
/// Manoeuvre: constant, asymmetric thrusts (collective 34 N and roll, pitch and yaw torques),
/// from rest at z = 0.25 m with ground effect on, for 1.2 s: the vehicle climbs through the
/// region where delta(z) changes fastest while it rolls, pitches and yaws, so every term of the
/// equations of motion (including the gyroscopic couplings and delta inside each RK4 stage) is
/// exercised. The errors at dt = 10 ms and 5 ms are measured against the same plant at 10 ms
/// with 50 RK4 substeps (h = 0.2 ms, whose own error is 1/15 625 of the 5 ms one).
#[test]
fn rk4_error_shrinks_sixteenfold_when_dt_halves() {
    let vehicle = VehicleParams::default();
    let wrench = Wrench { thrust: 34.0, roll_torque: 0.008, pitch_torque: -0.01, yaw_torque: 0.006 };
    let thrusts = mix(&wrench, &vehicle);
    let duration = 1.2;
    let reference = final_state(&thrusts, 0.01, 50, duration);
    // The manoeuvre does rotate and translate.
    assert!(reference[6].abs() > 0.2 && reference[7].abs() > 0.2 && reference[8].abs() > 0.1, "{reference:?}");
    assert!(reference[2] > 0.5 && reference[0].abs() > 0.05 && reference[1].abs() > 0.05, "{reference:?}");
    let coarse = max_difference(&final_state(&thrusts, 0.01, 1, duration), &reference);
    let fine = max_difference(&final_state(&thrusts, 0.005, 1, duration), &reference);
    assert!(fine > 1e-11, "the 5 ms error {fine:e} must stand well above rounding for the ratio to mean anything");
    let ratio = coarse / fine;
    assert!((12.0..=20.0).contains(&ratio), "error ratio {ratio} (10 ms: {coarse:e}, 5 ms: {fine:e})");
}

/// docs/model.md §4, optional integer substeps: n substeps of dt/n are the same arithmetic as n plant steps
/// of dt/n, bit for bit, when no wind acts.
#[test]
fn substeps_equal_finer_plant_steps() {
    let vehicle = VehicleParams::default();
    let thrusts = mix(&Wrench { thrust: 30.0, roll_torque: 0.004, pitch_torque: 0.003, yaw_torque: -0.002 }, &vehicle);
    let mut split = plant_at(1.0, GroundEffectMode::SanchezCuevas, 0.004, 4);
    let mut fine = plant_at(1.0, GroundEffectMode::SanchezCuevas, 0.001, 1);
    for _ in 0..250 {
        tick(&mut split, &thrusts);
        for _ in 0..4 {
            tick(&mut fine, &thrusts);
        }
        assert_eq!(split.state().to_array().map(f64::to_bits), fine.state().to_array().map(f64::to_bits));
    }
}
