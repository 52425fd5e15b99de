//! Ground effect (docs/model.md §5) and ground contact (docs/model.md §4, "Ground"; docs/model.md §14 `land`'s latch).

use nalgebra::Vector3;
use plant::{ground_effect_factor, GroundEffectMode, Plant, PlantConfig, SensorNoiseParams, State, Thrusts, VehicleParams, WindParams};

fn still_air() -> WindParams {
    WindParams { w20: 0.0, ..WindParams::default() }
}

fn plant_at(z: f64, ground_effect: GroundEffectMode) -> Plant {
    let config = PlantConfig { dt: 0.001, substeps: 1, ground_effect };
    let start = State::at_rest(Vector3::new(0.3, -0.2, z), 0.4);
    Plant::new(VehicleParams::default(), config, &still_air(), &SensorNoiseParams::default(), start, [0.0; 4], 1)
        .expect("altitude inside the wind model")
}

fn tick(plant: &mut Plant, thrusts: &Thrusts) -> Thrusts {
    plant.sample().expect("altitude inside the wind model");
    plant.apply(thrusts)
}

fn delta(mode: GroundEffectMode, z: f64) -> f64 {
    let v = VehicleParams::default();
    ground_effect_factor(mode, z, v.rotor_radius, v.rotor_spacing)
}

/// docs/model.md §5's reference values of the Sanchez-Cuevas model with the default vehicle:
/// delta(0.2) = 1.060, delta(1) = 1.004, delta(10) = 1.000.
#[test]
fn sanchez_cuevas_reference_values() {
    for (z, expected) in [(0.2, 1.060), (1.0, 1.004), (10.0, 1.000)] {
        let value = delta(GroundEffectMode::SanchezCuevas, z);
        assert!((value - expected).abs() < 1e-3, "delta({z}) = {value}, docs/model.md §5 says {expected}");
    }
}

/// docs/model.md §5 "use h = max(z, 0.5 r) ... which caps delta at about 1.39": on a dense grid of z >= 0
/// (0 included, 0.1 mm spacing up to 2 m, then coarser to 100 m) delta is finite, at least 1, at
/// most its value at h = r/2, falls monotonically with height, and equals the cap on the ground.
/// Below the ground (z < 0) it stays at the cap too.
#[test]
fn sanchez_cuevas_is_finite_and_capped_everywhere() {
    let r = VehicleParams::default().rotor_radius;
    let cap = delta(GroundEffectMode::SanchezCuevas, 0.5 * r);
    assert!((cap - 1.39).abs() < 0.01, "cap {cap}");
    assert_eq!(delta(GroundEffectMode::SanchezCuevas, 0.0), cap);
    assert_eq!(delta(GroundEffectMode::SanchezCuevas, -3.0), cap);
    let grid = (0..=20_000).map(|i| i as f64 * 1e-4).chain((1..=980).map(|i| 2.0 + i as f64 * 0.1));
    let mut previous = f64::INFINITY;
    for z in grid {
        let value = delta(GroundEffectMode::SanchezCuevas, z);
        assert!(value.is_finite() && value >= 1.0 && value <= cap, "delta({z}) = {value}");
        assert!(value <= previous, "delta rises from {previous} to {value} at z = {z}");
        previous = value;
    }
}

/// docs/model.md §5 mode `paper` (P-15 as printed, d_v = 0.65 m inside the square roots) "grows with
/// altitude" away from the ground, unlike the source model; mode `off` is delta = 1 everywhere.
#[test]
fn paper_mode_grows_and_off_is_one() {
    let mut previous = delta(GroundEffectMode::Paper, 1.0);
    for i in 1..=490 {
        let z = 1.0 + i as f64 * 0.1;
        let value = delta(GroundEffectMode::Paper, z);
        assert!(value > previous, "paper delta falls from {previous} to {value} at z = {z}");
        previous = value;
    }
    assert!(delta(GroundEffectMode::Paper, 10.0) > delta(GroundEffectMode::SanchezCuevas, 10.0) + 0.05);
    for z in [-1.0, 0.0, 0.01, 0.2, 1.0, 10.0, 300.0] {
        assert_eq!(delta(GroundEffectMode::Off, z), 1.0);
    }
}

/// docs/model.md §4 with docs/model.md §5: the plant multiplies the thrust by delta(z), so at z = 0.3 m in ground
/// effect the hover thrust is M g / (4 delta(0.3)): it holds the vehicle to 1e-9 m for 5 s, while
/// the out-of-ground-effect hover thrust M g / 4 makes it climb.
#[test]
fn plant_applies_ground_effect_to_the_thrust() {
    let v = VehicleParams::default();
    let z0 = 0.3;
    let in_ground_effect = v.mass * v.gravity / (4.0 * delta(GroundEffectMode::SanchezCuevas, z0));
    let mut held = plant_at(z0, GroundEffectMode::SanchezCuevas);
    let mut lifted = plant_at(z0, GroundEffectMode::SanchezCuevas);
    for _ in 0..5000 {
        tick(&mut held, &[in_ground_effect; 4]);
        tick(&mut lifted, &[v.mass * v.gravity / 4.0; 4]);
        assert!((held.state().position.z - z0).abs() <= 1e-9, "z = {} at t = {}", held.state().position.z, held.time());
    }
    assert!(lifted.state().position.z > z0 + 0.05, "z = {}", lifted.state().position.z);
}

/// docs/model.md §4 "Ground": dropped with zero thrust from 1 m, the vehicle ends on the plane z = 0 with
/// every velocity zero and its attitude held; the touchdown is the first tick whose step ends
/// below the ground, at t in [sqrt(2h/g), sqrt(2h/g) + dt], with the vertical speed just before
/// contact -sqrt(2 g h) to within one step of gravity.
#[test]
fn dropped_vehicle_lands_and_touchdown_is_recorded() {
    let v = VehicleParams::default();
    let (h, dt) = (1.0, 0.001);
    let mut plant = plant_at(h, GroundEffectMode::Off);
    for _ in 0..1500 {
        tick(&mut plant, &[0.0; 4]);
    }
    let state = plant.state();
    assert_eq!(state.position, Vector3::new(0.3, -0.2, 0.0));
    assert_eq!(state.velocity, Vector3::zeros());
    assert_eq!(state.attitude, Vector3::new(0.0, 0.0, 0.4));
    assert_eq!(state.attitude_rate, Vector3::zeros());
    assert!(plant.sample().expect("on the ground").on_ground);

    let touchdown = *plant.touchdown().expect("touchdown recorded");
    let fall_time = (2.0 * h / v.gravity).sqrt();
    assert!(touchdown.time >= fall_time && touchdown.time <= fall_time + dt, "touchdown at {} s", touchdown.time);
    assert!((touchdown.time - touchdown.tick as f64 * dt).abs() < 1e-12);
    assert_eq!(touchdown.position, Vector3::new(0.3, -0.2, 0.0));
    let impact_speed = -(2.0 * v.gravity * h).sqrt();
    assert!(
        (touchdown.vertical_speed - impact_speed).abs() <= v.gravity * dt + 1e-9,
        "vertical speed {} m/s, free fall gives {impact_speed}",
        touchdown.vertical_speed
    );
}

/// docs/model.md §14 `land`: with `latch_on_touchdown(true)` the vehicle stays on the ground with the motors
/// cut even under full thrust (and reports the cut: the applied thrusts are zero), while an
/// unlatched plant lifts off again under the same command.
#[test]
fn latched_vehicle_stays_down_under_full_thrust() {
    let t_max = VehicleParams::default().thrust_max;
    let mut latched = plant_at(1.0, GroundEffectMode::SanchezCuevas).latch_on_touchdown(true);
    let mut free = plant_at(1.0, GroundEffectMode::SanchezCuevas);
    while latched.touchdown().is_none() {
        tick(&mut latched, &[0.0; 4]);
        tick(&mut free, &[0.0; 4]);
    }
    let touchdown = *latched.touchdown().expect("touched down");
    for _ in 0..1000 {
        let applied = tick(&mut latched, &[t_max; 4]);
        assert_eq!(applied, [0.0; 4]);
        assert_eq!(latched.state().position.z, 0.0);
        assert_eq!(latched.state().velocity, Vector3::zeros());
        assert_eq!(tick(&mut free, &[t_max; 4]), [t_max; 4]);
    }
    assert_eq!(latched.touchdown(), Some(&touchdown), "touchdown is the first contact only");
    assert!(free.state().position.z > 1.0, "unlatched plant at z = {}", free.state().position.z);
}
