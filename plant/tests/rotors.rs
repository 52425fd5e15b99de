//! The rotor wrench (P-1..P-4), the mixer that inverts it, and the plant's thrust clamp
//! (docs/model.md §2-4).

use plant::rng::Stream;
use plant::{clamp_thrusts, mix, VehicleParams, Wrench};

fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-12 * scale
}

/// docs/model.md §4: the mixer is the exact inverse of P-1..P-4. For random wrenches (seeded), mixing and
/// then forming the wrench of the mixed thrusts gives the wrench back, and for random thrusts the
/// other way round, on the default vehicle and on one with other arm length and C_fm.
#[test]
fn mixer_and_wrench_round_trip() {
    let mut stream = Stream::new(42, "test.mixer");
    let vehicles = [VehicleParams::default(), VehicleParams { arm_length: 0.31, drag_torque_ratio: 0.023, ..VehicleParams::default() }];
    for vehicle in &vehicles {
        for _ in 0..200 {
            let wrench = Wrench {
                thrust: 30.0 + 10.0 * stream.standard_normal(),
                roll_torque: 0.5 * stream.standard_normal(),
                pitch_torque: 0.5 * stream.standard_normal(),
                yaw_torque: 0.05 * stream.standard_normal(),
            };
            let back = Wrench::from_thrusts(&mix(&wrench, vehicle), vehicle);
            assert!(close(back.thrust, wrench.thrust, 40.0), "{wrench:?} -> {back:?}");
            assert!(close(back.roll_torque, wrench.roll_torque, 1.0), "{wrench:?} -> {back:?}");
            assert!(close(back.pitch_torque, wrench.pitch_torque, 1.0), "{wrench:?} -> {back:?}");
            assert!(close(back.yaw_torque, wrench.yaw_torque, 1.0), "{wrench:?} -> {back:?}");

            let thrusts = [0.0; 4].map(|_: f64| 6.6 + 3.0 * stream.standard_normal());
            let again = mix(&Wrench::from_thrusts(&thrusts, vehicle), vehicle);
            for (a, b) in again.iter().zip(&thrusts) {
                assert!(close(*a, *b, 20.0), "{thrusts:?} -> {again:?}");
            }
        }
    }
}

/// P-1..P-4 on single rotors: each rotor's thrust enters U1 with +1, the roll torque with
/// l (0, +1, 0, -1), the pitch torque with l (-1, 0, +1, 0) and the yaw torque with
/// C_fm (-1, +1, -1, +1).
#[test]
fn wrench_signs_of_each_rotor() {
    let vehicle = VehicleParams::default();
    let (l, c) = (vehicle.arm_length, vehicle.drag_torque_ratio);
    let expected = [(0.0, -l, -c), (l, 0.0, c), (0.0, l, -c), (-l, 0.0, c)];
    for (rotor, &(roll, pitch, yaw)) in expected.iter().enumerate() {
        let mut thrusts = [0.0; 4];
        thrusts[rotor] = 1.0;
        let w = Wrench::from_thrusts(&thrusts, &vehicle);
        assert_eq!((w.thrust, w.roll_torque, w.pitch_torque, w.yaw_torque), (1.0, roll, pitch, yaw), "rotor {}", rotor + 1);
    }
}

/// docs/model.md §4 "each clamped to [0, T_max] by the plant" and docs/model.md §16's saturation: thrusts inside the
/// range pass unchanged and report no saturation; values below 0 or above T_max are clamped to the
/// bound and reported; the bounds themselves are not saturation; a NaN becomes 0 and is reported.
#[test]
fn clamp_thrusts_at_both_limits() {
    let t_max = VehicleParams::default().thrust_max;
    assert_eq!(clamp_thrusts(&[0.0, 3.0, 10.0, t_max], t_max), ([0.0, 3.0, 10.0, t_max], false));
    assert_eq!(clamp_thrusts(&[-0.5, 3.0, 10.0, 4.0], t_max), ([0.0, 3.0, 10.0, 4.0], true));
    assert_eq!(clamp_thrusts(&[1.0, t_max + 1e-9, 10.0, 4.0], t_max), ([1.0, t_max, 10.0, 4.0], true));
    assert_eq!(clamp_thrusts(&[-1e3, 1e3, -1.0, 1e9], t_max), ([0.0, t_max, 0.0, t_max], true));
    assert_eq!(clamp_thrusts(&[1.0, f64::NAN, 1.0, 1.0], t_max), ([1.0, 0.0, 1.0, 1.0], true));
    assert_eq!(clamp_thrusts(&[f64::INFINITY, 1.0, 1.0, 1.0], t_max), ([t_max, 1.0, 1.0, 1.0], true));
}

/// docs/model.md §2 "`0` disables the limit": with thrust_max = 0 large thrusts pass unchanged and are not
/// saturation, while negative thrusts are still clamped to 0.
#[test]
fn zero_thrust_max_disables_the_upper_limit() {
    assert_eq!(clamp_thrusts(&[1e6, 50.0, 16.6, 0.0], 0.0), ([1e6, 50.0, 16.6, 0.0], false));
    assert_eq!(clamp_thrusts(&[1e6, -2.0, 16.6, 0.0], 0.0), ([1e6, 0.0, 16.6, 0.0], true));
}
