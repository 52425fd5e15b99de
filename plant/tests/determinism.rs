//! Reproducibility (docs/model.md §6): all randomness derives from one `u64` seed through named,
//! independent streams, so the same seed gives the same bits and one stream's use does not
//! move another's.

use nalgebra::Vector3;
use plant::{mix, Plant, PlantConfig, SensorNoiseParams, State, StepSample, VehicleParams, WindParams, Wrench};

/// A windy, noisy run (W20 = 20 m/s with horizontal gusts, scenario 3's sensors) under a
/// deterministic open-loop command that makes the vehicle manoeuvre; returns every sample.
fn run(seed: u64, noise: &SensorNoiseParams, ticks: usize) -> (Plant, Vec<StepSample>) {
    let vehicle = VehicleParams::default();
    let wind = WindParams { w20: 20.0, horizontal_gusts: true, ..WindParams::default() };
    let start = State::at_rest(Vector3::new(0.0, 0.0, 30.0), 0.0);
    let hover = vehicle.hover_thrust(1.0);
    let mut plant = Plant::new(vehicle, PlantConfig::default(), &wind, noise, start, [hover; 4], seed).expect("valid altitude");
    let mut samples = Vec::with_capacity(ticks);
    for k in 0..ticks {
        let t = k as f64 * 1e-3;
        samples.push(plant.sample().expect("valid altitude"));
        let wrench =
            Wrench { thrust: 4.0 * hover, roll_torque: 0.002 * (3.0 * t).sin(), pitch_torque: 0.002 * (2.0 * t).cos(), yaw_torque: 0.0005 };
        plant.apply(&mix(&wrench, &vehicle));
    }
    (plant, samples)
}

fn bits(values: &[f64]) -> Vec<u64> {
    values.iter().map(|v| v.to_bits()).collect()
}

fn truth_bits(s: &StepSample) -> Vec<u64> {
    bits(&s.truth.to_array())
}

fn measured_bits(s: &StepSample) -> Vec<u64> {
    bits(&s.measured.to_array())
}

fn wind_bits(s: &StepSample) -> Vec<u64> {
    let mut out = bits(&s.gust.to_array());
    out.extend(bits(s.disturbance.translational.as_slice()));
    out.extend(bits(s.disturbance.angular.as_slice()));
    out
}

/// Same seed, same inputs: bit-identical samples (truth, measurements, gusts, disturbances) and
/// digests, run after run.
#[test]
fn same_seed_gives_identical_bits() {
    let noise = SensorNoiseParams::scenario3();
    let (a, samples_a) = run(17, &noise, 3000);
    let (b, samples_b) = run(17, &noise, 3000);
    assert_eq!(a.truth_digest(), b.truth_digest());
    assert_eq!(a.command_digest(), b.command_digest());
    for (x, y) in samples_a.iter().zip(&samples_b) {
        assert_eq!(truth_bits(x), truth_bits(y), "truth at tick {}", x.tick);
        assert_eq!(measured_bits(x), measured_bits(y), "measurement at tick {}", x.tick);
        assert_eq!(wind_bits(x), wind_bits(y), "wind at tick {}", x.tick);
    }
    // The run is not trivially constant: the wind moves the vehicle.
    let last = samples_a.last().expect("samples");
    assert!((last.truth.position - Vector3::new(0.0, 0.0, 30.0)).norm() > 1e-3);
}

/// Different seeds give different gusts, measurements and truth (and so digests).
#[test]
fn different_seeds_differ() {
    let noise = SensorNoiseParams::scenario3();
    let (a, samples_a) = run(17, &noise, 2000);
    let (b, samples_b) = run(18, &noise, 2000);
    assert_ne!(a.truth_digest(), b.truth_digest());
    let last = (samples_a.last().expect("samples"), samples_b.last().expect("samples"));
    assert_ne!(wind_bits(last.0), wind_bits(last.1));
    assert_ne!(measured_bits(last.0), measured_bits(last.1));
    assert_ne!(truth_bits(last.0), truth_bits(last.1));
}

/// docs/model.md §6 "named, independent streams": changing the sensor-noise level (off, scenario 3,
/// doubled) changes the measurements but not a single bit of the gusts, the disturbances or the
/// true trajectory (the run is open loop), and the truth digest stays the same.
#[test]
fn sensor_noise_level_does_not_move_the_wind() {
    let scenario3 = SensorNoiseParams::scenario3();
    let doubled = SensorNoiseParams {
        position: 2.0 * scenario3.position,
        velocity: 2.0 * scenario3.velocity,
        attitude: 2.0 * scenario3.attitude,
        rate: 2.0 * scenario3.rate,
        ..scenario3
    };
    let (reference, reference_samples) = run(23, &SensorNoiseParams::default(), 3000);
    for noise in [scenario3, doubled] {
        let (plant, samples) = run(23, &noise, 3000);
        assert_eq!(plant.truth_digest(), reference.truth_digest());
        for (x, y) in samples.iter().zip(&reference_samples) {
            assert_eq!(wind_bits(x), wind_bits(y), "wind at tick {}", x.tick);
            assert_eq!(truth_bits(x), truth_bits(y), "truth at tick {}", x.tick);
        }
        let last = (samples.last().expect("samples"), reference_samples.last().expect("samples"));
        assert_ne!(measured_bits(last.0), measured_bits(last.1), "the noise level does change the measurements");
    }
}
