//! Pure properties of the controller's building blocks (docs/model.md §10, 6.3, 7): the outer loop's
//! exact inversion checked against the plant's own equations of motion, the attitude command
//! filter against an independent integration of its ODE, and the analytic references against
//! their stated end conditions and their own finite differences. The closed-loop properties
//! (error poles, scenarios) are in `runtime/tests/closed_loop.rs`, which can build the whole
//! loop without a dependency cycle.

use controller::{attitude_for_acceleration, CommandFilter, CommandFilterConfig, Quintic, Setpoint, Trajectory};
use nalgebra::Vector3;
use plant::dynamics::state_derivative;
use plant::{Disturbance, GroundEffectMode, State, VehicleParams, Wrench};

/// docs/model.md §11: phi_d = asin((U_x sin psi - U_y cos psi)/a), theta_d = atan2(U_x cos psi + U_y
/// sin psi, a_z) is the exact inverse of docs/model.md §4's translational rows (the printed P-42/P-43 are
/// not, docs/model.md §18.6). For requested accelerations (U_x, U_y, a_z) — small, large, of both signs —
/// at psi = 0 and psi = 1 rad, a vehicle at that attitude with total thrust M a
/// (a = |(U_x, U_y, a_z)|) has, by `plant::dynamics::state_derivative` (ground effect off, no
/// disturbance), xdd = U_x, ydd = U_y and zdd = a_z - g to 1e-12.
#[test]
fn outer_loop_inversion_reproduces_the_requested_acceleration() {
    let params = VehicleParams::default();
    let requests = [(0.0, 0.0, 9.81), (1.5, -0.7, 9.81), (-3.0, 2.0, 12.0), (4.0, 4.0, 4.0), (-0.2, -5.0, 2.943), (7.0, -6.0, 20.0)];
    for psi in [0.0, 1.0] {
        for &(ux, uy, az) in &requests {
            let (phi, theta) = attitude_for_acceleration([ux, uy], az, psi);
            let magnitude = (ux * ux + uy * uy + az * az).sqrt();
            let state = State {
                position: Vector3::new(0.0, 0.0, 50.0),
                velocity: Vector3::zeros(),
                attitude: Vector3::new(phi, theta, psi),
                attitude_rate: Vector3::zeros(),
            };
            let wrench = Wrench { thrust: params.mass * magnitude, ..Wrench::default() };
            let rate = state_derivative(&params, GroundEffectMode::Off, &state, &wrench, &Disturbance::default());
            let got = rate.velocity;
            let want = Vector3::new(ux, uy, az - params.gravity);
            assert!(
                (got - want).abs().max() < 1e-12,
                "psi {psi}, request ({ux}, {uy}, {az}): phi {phi}, theta {theta} give {got:?}, want {want:?}"
            );
        }
    }
}

/// The command filter's ODE x'' = wn^2 (u - x) - 2 zeta wn x' as (x, x')' for a held u.
fn filter_rhs(config: &CommandFilterConfig, state: [f64; 2], u: f64) -> [f64; 2] {
    let wn = config.natural_frequency;
    [state[1], wn * wn * (u - state[0]) - 2.0 * config.damping * wn * state[1]]
}

/// Classical RK4 of the filter's ODE over `span` with u held, in `steps` substeps.
fn rk4(config: &CommandFilterConfig, mut x: [f64; 2], u: f64, span: f64, steps: usize) -> [f64; 2] {
    let h = span / steps as f64;
    let add = |a: [f64; 2], b: [f64; 2], s: f64| [a[0] + s * b[0], a[1] + s * b[1]];
    for _ in 0..steps {
        let k1 = filter_rhs(config, x, u);
        let k2 = filter_rhs(config, add(x, k1, 0.5 * h), u);
        let k3 = filter_rhs(config, add(x, k2, 0.5 * h), u);
        let k4 = filter_rhs(config, add(x, k3, h), u);
        x = [x[0] + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]), x[1] + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])];
    }
    x
}

/// docs/model.md §10: the filter's step response (wn = 20 rad/s, zeta = 0.9, from rest at 0 to a
/// 0.3 rad command) converges to the command: after 1.5 s (27 time constants 1/(zeta wn)) its
/// value is within 1e-9 of it, its rate and acceleration within 1e-8 of zero. Its overshoot is
/// that of a zeta = 0.9 second-order system, exp(-pi zeta / sqrt(1 - zeta^2)) = 0.15%, within
/// 20% of that.
#[test]
fn command_filter_step_response_converges_to_the_command() {
    let config = CommandFilterConfig::default();
    let dt = 0.001;
    let mut filter = CommandFilter::new(&config, dt, 0.0);
    let command = 0.3;
    let mut peak: f64 = 0.0;
    let mut last = Setpoint::default();
    for _ in 0..1500 {
        last = filter.step(command);
        peak = peak.max(last.value);
    }
    assert!((last.value - command).abs() < 1e-9, "value {} after 1.5 s", last.value);
    assert!(last.rate.abs() < 1e-8 && last.acceleration.abs() < 1e-8, "{last:?}");
    let zeta = config.damping;
    let overshoot = (peak - command) / command;
    let expected = (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
    println!("command filter overshoot {overshoot:.5} (second-order theory {expected:.5})");
    assert!((overshoot - expected).abs() < 0.2 * expected, "overshoot {overshoot}, expected {expected}");
}

/// docs/model.md §10: the filter is discretised exactly with the command held over each step, so its
/// state follows an independent fine integration (RK4, 200 substeps per tick, command held per
/// tick) of the continuous ODE to 1e-11 over 2000 ticks of a varying command (steps, a ramp and
/// a sine, both signs). Its outputs at tick k are consistent with that solution: value = x_k,
/// rate = x'_k, and acceleration = wn^2 (u_k - x_k) - 2 zeta wn x'_k with the tick's own
/// command. And for a smooth command the rate output is the central difference of the value
/// output (to 1e-4 of the rate's range), and the rate's forward difference is the trapezoid
/// of the acceleration at both ends of the step (to 2e-3 of its range: the trapezoid's own
/// error, dt^2/12 x'''' with x'''' ~ 2 zeta wn^3 u', is about 1e-3 of it here).
#[test]
fn command_filter_matches_the_continuous_filter() {
    let config = CommandFilterConfig::default();
    let dt = 0.001;
    let command = |k: usize| {
        let t = k as f64 * dt;
        match k {
            0..=299 => 0.2,
            300..=799 => -0.35,
            800..=1299 => -0.35 + 0.5 * (t - 0.8),
            _ => 0.1 * (7.0 * t).sin(),
        }
    };
    let mut filter = CommandFilter::new(&config, dt, 0.05);
    let mut reference = [0.05, 0.0];
    let mut worst: f64 = 0.0;
    for k in 0..2000 {
        let u = command(k);
        let out = filter.step(u);
        let acceleration = filter_rhs(&config, reference, u)[1];
        worst = worst
            .max((out.value - reference[0]).abs())
            .max((out.rate - reference[1]).abs())
            .max((out.acceleration - acceleration).abs() / config.natural_frequency.powi(2));
        assert!((out.value - reference[0]).abs() < 1e-11, "tick {k}: value {} vs {}", out.value, reference[0]);
        assert!((out.rate - reference[1]).abs() < 1e-10, "tick {k}: rate {} vs {}", out.rate, reference[1]);
        assert!((out.acceleration - acceleration).abs() < 1e-8, "tick {k}: acceleration {} vs {acceleration}", out.acceleration);
        reference = rk4(&config, reference, u, dt, 200);
        let state = filter.state();
        assert!((state[0] - reference[0]).abs() < 1e-11 && (state[1] - reference[1]).abs() < 1e-10, "tick {k}");
    }
    println!("command filter: worst difference from RK4 {worst:.2e}");

    // For a smooth command, the outputs against differences of themselves: the rate is the
    // central difference of the value; the acceleration jumps by wn^2 (u_k - u_{k-1}) at each
    // tick (the command is held), so the rate's forward difference over [t_k, t_{k+1}] is the
    // trapezoid of x''(t_k+) (the output) and x''(t_{k+1}-) (the ODE with u_k at x_{k+1}).
    let mut filter = CommandFilter::new(&config, dt, 0.0);
    let smooth = |k: usize| 0.2 * (3.0 * k as f64 * dt).sin();
    let outputs: Vec<Setpoint> = (0..3000).map(|k| filter.step(smooth(k))).collect();
    let rate_range = outputs.iter().map(|o| o.rate.abs()).fold(0.0, f64::max);
    let acceleration_range = outputs.iter().map(|o| o.acceleration.abs()).fold(0.0, f64::max);
    for k in 1000..2999 {
        let difference = (outputs[k + 1].value - outputs[k - 1].value) / (2.0 * dt);
        assert!((difference - outputs[k].rate).abs() < 1e-4 * rate_range, "tick {k}: {difference} vs {}", outputs[k].rate);
        let next = [outputs[k + 1].value, outputs[k + 1].rate];
        let trapezoid = 0.5 * (outputs[k].acceleration + filter_rhs(&config, next, smooth(k))[1]);
        let difference = (outputs[k + 1].rate - outputs[k].rate) / dt;
        assert!((difference - trapezoid).abs() < 2e-3 * acceleration_range, "tick {k}: {difference} vs {trapezoid}");
    }
}

/// `Setpoint` fields as an array, for comparisons.
fn parts(s: Setpoint) -> [f64; 3] {
    [s.value, s.rate, s.acceleration]
}

/// The first and second derivatives that `sample` reports at `t` agree with central
/// differences of the reported value and rate (step 1e-4 s), to `tolerance` times the
/// magnitude scale `scale`.
fn assert_derivatives_match(name: &str, sample: impl Fn(f64) -> Setpoint, times: &[f64], scale: f64, tolerance: f64) {
    let h = 1e-4;
    for &t in times {
        let s = sample(t);
        let rate = (sample(t + h).value - sample(t - h).value) / (2.0 * h);
        let acceleration = (sample(t + h).rate - sample(t - h).rate) / (2.0 * h);
        assert!((rate - s.rate).abs() <= tolerance * scale, "{name} at t = {t}: rate {} vs difference {rate}", s.rate);
        assert!(
            (acceleration - s.acceleration).abs() <= tolerance * scale,
            "{name} at t = {t}: acceleration {} vs difference {acceleration}",
            s.acceleration
        );
    }
}

/// docs/model.md §14: a quintic meets its end conditions — value, rate and acceleration at t = 0 and at
/// t = duration — to 1e-12 (relative to the values involved), for rest-to-rest (`s1`'s line,
/// 0 to 10 m over 80 s) and for general ends; its reported derivatives match finite
/// differences of its value (to 1e-6 of the scale); past the end it goes on at the end rate
/// with zero acceleration.
#[test]
fn quintic_meets_its_end_conditions() {
    let cases = [
        (Setpoint::constant(0.0), Setpoint::constant(10.0), 80.0),
        (Setpoint::constant(2.0), Setpoint { value: 0.0, rate: -0.1, acceleration: 0.0 }, 15.0),
        (Setpoint { value: -1.0, rate: 0.5, acceleration: -0.2 }, Setpoint { value: 3.0, rate: -0.25, acceleration: 0.4 }, 4.0),
    ];
    for (start, end, duration) in cases {
        let q = Quintic::new(start, end, duration);
        for (got, want) in [(q.sample(0.0), start), (q.sample(duration), end)] {
            for (g, w) in parts(got).into_iter().zip(parts(want)) {
                assert!((g - w).abs() < 1e-12 * (1.0 + w.abs()), "{start:?} -> {end:?}: {got:?} vs {want:?}");
            }
        }
        let times: Vec<f64> = (1..40).map(|i| duration * i as f64 / 40.0).collect();
        let scale = 1.0 + [start, end].iter().map(|s| s.value.abs() + s.rate.abs()).sum::<f64>();
        assert_derivatives_match("quintic", |t| q.sample(t), &times, scale, 1e-6);
        let after = q.sample(duration + 3.0);
        assert!((after.value - (end.value + 3.0 * end.rate)).abs() < 1e-12 * (1.0 + end.value.abs()), "{after:?}");
        assert!((after.rate - end.rate).abs() < 1e-12 && after.acceleration == 0.0, "{after:?}");
    }
    // s1's line: each axis rest to rest.
    let line = Trajectory::line(Vector3::new(0.0, 0.0, 2.0), Vector3::new(10.0, 10.0, 2.0), 80.0, 0.0);
    let end = line.sample(80.0);
    for (axis, target) in end.position.iter().zip([10.0, 10.0, 2.0]) {
        assert!((axis.value - target).abs() < 1e-12 && axis.rate.abs() < 1e-12 && axis.acceleration.abs() < 1e-12, "{axis:?}");
    }
    assert_eq!(line.start(), (Vector3::new(0.0, 0.0, 2.0), 0.0));
}

/// docs/model.md §14 `land`: `Trajectory::land` holds (0, 0, 2) still for the hold time, then descends by
/// a quintic that arrives at z = 0 at t = hold + descent with rate -0.1 m/s and zero
/// acceleration, and goes on straight down at -0.1 m/s (below the pad). x_d = y_d = 0 and psi_d
/// = yaw throughout; the reported z derivatives match finite differences of z (including
/// across the hold/descent and descent/continuation joins, where rate and acceleration are
/// continuous). The `s2` circle's derivatives match too.
#[test]
fn landing_reference_arrives_at_the_pad_descending() {
    let (hold, descent, rate) = (5.0, 15.0, 0.1);
    let land = Trajectory::land(Vector3::new(0.0, 0.0, 2.0), hold, descent, rate, 0.0);
    let z = |t: f64| land.sample(t).position[2];
    for t in [0.0, 2.5, 4.999] {
        assert_eq!(parts(z(t)), [2.0, 0.0, 0.0], "t = {t}");
    }
    let arrival = z(hold + descent);
    assert!(arrival.value.abs() < 1e-12, "z at arrival {}", arrival.value);
    assert!((arrival.rate + rate).abs() < 1e-12, "rate at arrival {}", arrival.rate);
    assert!(arrival.acceleration.abs() < 1e-12, "acceleration at arrival {}", arrival.acceleration);
    for extra in [0.5, 2.0, 10.0] {
        let s = z(hold + descent + extra);
        assert!((s.value + rate * extra).abs() < 1e-12, "z {} at {extra} s past the pad", s.value);
        assert!((s.rate + rate).abs() < 1e-12 && s.acceleration == 0.0, "{s:?} at {extra} s past the pad");
    }
    for t in [0.0, 7.0, 19.0, 30.0] {
        let s = land.sample(t);
        assert_eq!([s.position[0], s.position[1], s.yaw].map(parts), [[0.0; 3]; 3], "t = {t}");
    }
    // z only descends, and never below the pad before the arrival time.
    let mut previous = 2.0;
    for i in 0..=2000 {
        let value = z(hold + descent * i as f64 / 2000.0).value;
        assert!(value <= previous + 1e-15 && value >= -1e-12, "z = {value} at step {i}");
        previous = value;
    }
    let times: Vec<f64> = (0..=60).map(|i| 0.5 * i as f64).collect();
    assert_derivatives_match("land z", z, &times, 2.0, 1e-6);

    let w = 2.0 * std::f64::consts::PI / 2100.0;
    let circle = Trajectory::Circle { radius: 20.0, angular_rate: w, altitude: 1.9, yaw: 0.0 };
    let times: Vec<f64> = (0..50).map(|i| 43.0 * i as f64).collect();
    for axis in 0..3 {
        assert_derivatives_match("circle", |t| circle.sample(t).position[axis], &times, 20.0 * w, 1e-6);
    }
    assert_eq!(circle.start(), (Vector3::new(0.0, 20.0, 1.9), 0.0));
}
