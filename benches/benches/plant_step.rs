//! Cost of one plant tick at the 1 kHz settings: `Plant::sample()` (Dryden turbulence and its
//! coupling, docs/model.md §6; sensor noise, docs/model.md §7) followed by `Plant::apply()` (clamp, RK4 over the step
//! with ground effect, ground contact, docs/model.md §4-5), with W20 = 20 m/s and scenario 3's sensor noise.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use plant::{Plant, PlantConfig, SensorNoiseParams, State, VehicleParams, WindParams};

fn plant_step(c: &mut Criterion) {
    let vehicle = VehicleParams::default();
    let config = PlantConfig::default();
    let wind = WindParams { w20: 20.0, ..WindParams::default() };
    let noise = SensorNoiseParams::scenario3();
    let hover = vehicle.hover_thrust(1.0);
    let mut position = [0.0; 12];
    position[2] = 2.0;
    let start = State::from_array(&position);
    let fresh = || Plant::new(vehicle, config, &wind, &noise, start, [hover; 4], 1).expect("plant at 2 m");
    let mut plant = fresh();
    // A fixed open-loop command: the vehicle drifts under the wind, so the run is restarted from
    // hover every 10 s of simulated time to keep the state (and the filters' altitude) realistic.
    let thrusts = [hover; 4];
    c.bench_function("plant_step (sample + apply, W20 = 20, scenario-3 noise, dt = 1 ms)", |b| {
        b.iter(|| {
            if plant.tick() >= 10_000 {
                plant = fresh();
            }
            let sample = plant.sample().expect("altitude within the Dryden model");
            black_box(&sample);
            black_box(plant.apply(black_box(&thrusts)))
        })
    });

    // For comparison: still air and perfect sensors at an exact hover, so the altitude never
    // moves and the Dryden coefficients (a matrix exponential per filter, recomputed whenever the
    // altitude has moved by 1 cm) are never recomputed.
    let still = WindParams { w20: 0.0, ..WindParams::default() };
    let hover_config = PlantConfig { ground_effect: plant::GroundEffectMode::Off, ..config };
    let mut calm = Plant::new(vehicle, hover_config, &still, &SensorNoiseParams::default(), start, [hover; 4], 1).expect("plant at 2 m");
    c.bench_function("plant_step (sample + apply, still air, perfect sensors, dt = 1 ms)", |b| {
        b.iter(|| {
            let sample = calm.sample().expect("altitude within the Dryden model");
            black_box(&sample);
            black_box(calm.apply(black_box(&thrusts)))
        })
    });
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
