//! # A law of your own: LQR with integral action at hover
//!
//! This is the tutorial for flying a control law of one's own in Kestrel. The law is the part you
//! write; Kestrel's controller runs the rest around it (the reference, the x/y outer loop, the
//! attitude command filters, the mixer, the thrust clamp, the hand-over on a swap or failover),
//! and Kestrel's runtime runs the process around that (`src/main.rs`, ten lines).
//!
//! The law: each channel (z, roll, pitch, yaw) after the nominal model's feedback linearisation
//! is a double integrator, e'' = r'' - a, with a the channel's acceleration. On z it carries an
//! integrator of the error too (state [integral of e, e, e']), so that a steady push — a mass
//! the model has wrong, a steady wind — leaves no offset. Its gains are the linear-quadratic
//! regulator's for that model, computed when the process starts: Q from the errors one accepts
//! (Bryson's rule, `Weights`), R from the acceleration the vehicle can give each channel (its
//! mass, inertia, arm length and rotor thrust limit), the Riccati equation solved with nalgebra
//! ([`lqr`]). The command is a = r'' + K x for each channel, then the wrench that gives it.
//!
//! What makes it a good citizen of a flight is [`ControlLaw::follow`]: while it shadows or stands
//! by, the plant applies another controller's thrusts, and the integrator is rebuilt from them at
//! every tick, so that when it takes over it continues the applied command instead of jumping to
//! its own.
//!
//! Its weights can be tuned in flight: a flight that declares their ranges,
//!
//! ```toml
//! [controller.laws.lqr_hover]
//! z_error = 0.15
//!
//! [controller.tunable.lqr_hover]
//! z_error = [0.01, 1.0]
//! ```
//!
//! takes `kestrel set --run RUN controller.laws.lqr_hover.z_error=0.05`, and at the tick the
//! plant names [`ControlLaw::retune`] solves the gains again from the new weights, keeping the
//! integrator: about 0.11 ms on that one tick, allocating (nalgebra's dynamic matrices;
//! docs/benchmarks/2026-12-25-law-retune.md).

use controller::{ChannelError, ControlLaw, LawGains, LawInput};
use nalgebra::{DMatrix, DVector};
use serde::Deserialize;
use vehicle::{InvalidParameter, Range, VehicleParams, Wrench};

/// What one accepts of each channel (Bryson's rule: each state's weight is 1 / its largest
/// acceptable value squared): the law's own table of the flight's configuration,
/// `[controller.laws.lqr_hover]`, which Kestrel hands to the controller's setup file unread.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// Largest acceptable altitude error, m.
    pub z_error: f64,
    /// Largest acceptable vertical speed error, m/s.
    pub z_rate: f64,
    /// Largest acceptable integral of the altitude error, m s.
    pub z_integral: f64,
    /// Largest acceptable roll and pitch error, rad.
    pub tilt_error: f64,
    /// Largest acceptable roll and pitch rate error, rad/s.
    pub tilt_rate: f64,
    /// Largest acceptable yaw error, rad.
    pub yaw_error: f64,
    /// Largest acceptable yaw rate error, rad/s.
    pub yaw_rate: f64,
    /// The integrator's bound, m s (anti-windup).
    pub integral_limit: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            z_error: 0.15,
            z_rate: 0.4,
            z_integral: 0.1,
            tilt_error: 0.5,
            tilt_rate: 2.0,
            yaw_error: 0.5,
            yaw_rate: 2.0,
            integral_limit: 1.0,
        }
    }
}

/// Every weight's range.
const ERROR: Range = Range::new(1e-4, 100.0, "m, rad, m/s, rad/s or m s");

/// The table `[controller.laws.lqr_hover]`; `ControllerConfig::law_gains` reads it (a misspelt
/// key is refused by serde naming the keys allowed) and calls `validate`.
impl LawGains for Weights {
    const TABLE: &'static str = "lqr_hover";

    fn validate(&self) -> Result<(), InvalidParameter> {
        for (key, value) in [
            ("z_error", self.z_error),
            ("z_rate", self.z_rate),
            ("z_integral", self.z_integral),
            ("tilt_error", self.tilt_error),
            ("tilt_rate", self.tilt_rate),
            ("yaw_error", self.yaw_error),
            ("yaw_rate", self.yaw_rate),
            ("integral_limit", self.integral_limit),
        ] {
            ERROR.check(key, value)?;
        }
        Ok(())
    }
}

/// The continuous-time LQR gain K (u = -K x) of x' = A x + B u with costs Q and R, by Kleinman's
/// iteration: from a stabilising `k0`, solve the Lyapunov equation of the closed loop for P,
/// take K = R^-1 B^T P, and repeat until K stands still. Each Lyapunov equation is solved as
/// the linear system of its Kronecker form. For the small systems here (2 or 3 states) it
/// converges in a few steps.
pub fn lqr(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>, k0: DMatrix<f64>) -> Result<DMatrix<f64>, String> {
    let n = a.nrows();
    let identity = DMatrix::<f64>::identity(n, n);
    let r_inverse = r.clone().try_inverse().ok_or("R is singular")?;
    let mut k = k0;
    for _ in 0..100 {
        let closed = a - b * &k;
        let cost = q + k.transpose() * r * &k;
        // closed^T P + P closed = -cost, as (I (x) closed^T + closed^T (x) I) vec(P) = -vec(cost).
        let system = identity.kronecker(&closed.transpose()) + closed.transpose().kronecker(&identity);
        let rhs = -DVector::from_column_slice(cost.as_slice());
        let p = system.lu().solve(&rhs).ok_or("the closed loop's Lyapunov equation has no solution (K0 does not stabilise)")?;
        let p = DMatrix::from_column_slice(n, n, p.as_slice());
        let next = &r_inverse * b.transpose() * p;
        let change = (&next - &k).abs().max();
        k = next;
        if change < 1e-12 * (1.0 + k.abs().max()) {
            return Ok(k);
        }
    }
    Err("Kleinman's iteration did not converge".into())
}

/// The gains of one channel: a = r'' + ki * integral + kp * e + kd * e'.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelGains {
    pub ki: f64,
    pub kp: f64,
    pub kd: f64,
}

/// LQR of a double integrator with an integrator of its error (`integral: Some(weight)`) or
/// without; `authority` is the largest acceleration the channel can be given.
fn channel_gains(error: f64, rate: f64, integral: Option<f64>, authority: f64) -> Result<ChannelGains, String> {
    let r = DMatrix::from_element(1, 1, 1.0 / (authority * authority));
    let weight = |largest: f64| 1.0 / (largest * largest);
    match integral {
        Some(integral) => {
            // x = [integral of e, e, e'], x' = A x + B u with u = e'' = r'' - a.
            let a = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
            let b = DMatrix::from_column_slice(3, 1, &[0.0, 0.0, 1.0]);
            let q = DMatrix::from_diagonal(&DVector::from_column_slice(&[weight(integral), weight(error), weight(rate)]));
            // All three poles at -1: (s + 1)^3.
            let k = lqr(&a, &b, &q, &r, DMatrix::from_row_slice(1, 3, &[1.0, 3.0, 3.0]))?;
            Ok(ChannelGains { ki: k[(0, 0)], kp: k[(0, 1)], kd: k[(0, 2)] })
        }
        None => {
            let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
            let b = DMatrix::from_column_slice(2, 1, &[0.0, 1.0]);
            let q = DMatrix::from_diagonal(&DVector::from_column_slice(&[weight(error), weight(rate)]));
            let k = lqr(&a, &b, &q, &r, DMatrix::from_row_slice(1, 2, &[1.0, 2.0]))?;
            Ok(ChannelGains { ki: 0.0, kp: k[(0, 0)], kd: k[(0, 1)] })
        }
    }
}

/// What the last tick's z command was made of, for [`ControlLaw::follow`] to rebuild the
/// integrator from the thrust the plant applied instead.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LastZ {
    /// r'' + kp e + kd e': the command's acceleration but its integral term.
    without_integral: f64,
    /// The nominal model's drift and input gain of z at that tick: a = f + b U1.
    drift: f64,
    gain: f64,
    /// The error the integrator then took in.
    error: f64,
}

/// The law: per-channel LQR gains, the z integrator and what the last command was made of.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrHover {
    /// z, roll, pitch, yaw.
    pub gains: [ChannelGains; 4],
    integral: f64,
    integral_limit: f64,
    dt: f64,
    last_z: Option<LastZ>,
    /// What the gains were solved from, to solve them again when the weights change.
    weights: Weights,
    vehicle: VehicleParams,
}

impl LqrHover {
    /// The law for `vehicle` with `weights`, stepped every `dt` seconds. Each channel's
    /// authority is what the vehicle can give it: all rotors at full thrust less gravity for z;
    /// one arm's full thrust for roll and pitch; the rotors' drag torque at full thrust for yaw.
    pub fn new(weights: &Weights, vehicle: &VehicleParams, dt: f64) -> Result<Self, String> {
        let v = vehicle;
        let z_authority = 4.0 * v.thrust_max / v.mass - v.gravity;
        if z_authority <= 0.0 {
            return Err(format!("the vehicle cannot lift itself: 4 x {} N against {} kg", v.thrust_max, v.mass));
        }
        let roll = v.arm_length * v.thrust_max / v.inertia_x;
        let pitch = v.arm_length * v.thrust_max / v.inertia_y;
        let yaw = 2.0 * v.drag_torque_ratio * v.thrust_max / v.inertia_z;
        let w = weights;
        let gains = [
            channel_gains(w.z_error, w.z_rate, Some(w.z_integral), z_authority)?,
            channel_gains(w.tilt_error, w.tilt_rate, None, roll)?,
            channel_gains(w.tilt_error, w.tilt_rate, None, pitch)?,
            channel_gains(w.yaw_error, w.yaw_rate, None, yaw)?,
        ];
        Ok(Self { gains, integral: 0.0, integral_limit: w.integral_limit, dt, last_z: None, weights: *w, vehicle: *vehicle })
    }

    /// The integrator of the z error, m s.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    fn without_integral(&self, channel: usize, e: &ChannelError) -> f64 {
        let g = &self.gains[channel];
        e.reference_acceleration + g.kp * e.error + g.kd * e.error_rate
    }

    fn take_in(&mut self, integral: f64, error: f64) {
        self.integral = (integral + error * self.dt).clamp(-self.integral_limit, self.integral_limit);
    }
}

impl ControlLaw for LqrHover {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        self.without_integral(0, z) + self.gains[0].ki * self.integral
    }

    fn wrench(&mut self, input: &LawInput) -> Wrench {
        let z = &input.errors[0];
        let without_integral = self.without_integral(0, z);
        let accelerations = [
            without_integral + self.gains[0].ki * self.integral,
            self.without_integral(1, &input.errors[1]),
            self.without_integral(2, &input.errors[2]),
            self.without_integral(3, &input.errors[3]),
        ];
        let drift = input.model.drift(input.measured)[0];
        let gain = input.model.input_gain(input.measured)[0];
        self.last_z = Some(LastZ { without_integral, drift, gain, error: z.error });
        self.take_in(self.integral, z.error);
        input.wrench_for(accelerations)
    }

    /// The integrator that would have given the applied thrust at the last tick, then that
    /// tick's error taken in, as if this law had flown it.
    fn follow(&mut self, applied: &Wrench) {
        let (Some(last), ki) = (self.last_z, self.gains[0].ki) else { return };
        if ki <= 0.0 {
            return;
        }
        let applied_acceleration = last.drift + last.gain * applied.thrust;
        self.take_in((applied_acceleration - last.without_integral) / ki, last.error);
    }

    /// The weights changed in flight: the gains solved again, the integrator kept (within the
    /// new bound). The flight checked the change against the declared range, which
    /// `law_gains` checked against [`Weights::validate`] when the process started; were the
    /// weights refused all the same, the law keeps flying the gains it has.
    fn retune(&mut self, gains: &controller::ControllerConfig) {
        let Ok(weights) = gains.law_gains_as_tuned::<Weights>() else { return };
        if weights == self.weights {
            return;
        }
        if let Ok(retuned) = Self::new(&weights, &self.vehicle, self.dt) {
            let integral = self.integral.clamp(-retuned.integral_limit, retuned.integral_limit);
            *self = Self { integral, last_z: self.last_z, ..retuned };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_double_integrator_gains_are_the_closed_form_ones() {
        // For x'' = u with Q = diag(q1, q2), R = r: kp = sqrt(q1 / r), kd = sqrt(q2 / r + 2 kp).
        let g = channel_gains(0.5, 2.0, None, 10.0).expect("gains");
        let (q1, q2, r): (f64, f64, f64) = (4.0, 0.25, 0.01);
        let kp: f64 = (q1 / r).sqrt();
        assert!((g.kp - kp).abs() < 1e-9 * kp, "{g:?}");
        assert!((g.kd - (q2 / r + 2.0 * kp).sqrt()).abs() < 1e-9 * g.kd, "{g:?}");
    }

    #[test]
    fn the_gains_with_an_integrator_make_a_stable_loop() {
        let law = LqrHover::new(&Weights::default(), &VehicleParams::default(), 0.001).expect("the law");
        let ChannelGains { ki, kp, kd } = law.gains[0];
        // s^3 + kd s^2 + kp s + ki is Hurwitz iff all are positive and kd kp > ki.
        assert!(ki > 0.0 && kp > 0.0 && kd > 0.0 && kd * kp > ki, "{:?}", law.gains[0]);
    }

    /// After `follow`, the integrator is the one with which this law would have commanded the
    /// thrust the plant applied, and then taken in that tick's error, as a law that flew does.
    #[test]
    fn following_rebuilds_the_integrator_from_the_applied_thrust() {
        let model = vehicle::NominalModel { params: VehicleParams::default(), ground_effect: vehicle::GroundEffectMode::Off };
        let mut measured = vehicle::State::default();
        measured.position.z = 1.0;
        let z = ChannelError { error: 0.2, error_rate: -0.1, reference_acceleration: 0.0 };
        let input = LawInput {
            errors: [z, ChannelError::default(), ChannelError::default(), ChannelError::default()],
            disturbance_estimate: [0.0; 4],
            measured: &measured,
            model: &model,
        };
        let mut law = LqrHover::new(&Weights::default(), &model.params, 0.001).expect("the law");
        let own = law.wrench(&input);
        // The plant applied 2 N more than this law asked for.
        let applied = Wrench { thrust: own.thrust + 2.0, ..own };
        law.follow(&applied);
        let mut flown = law.clone();
        flown.integral -= z.error * flown.dt;
        let again = flown.wrench(&input);
        assert!((again.thrust - applied.thrust).abs() < 1e-9, "{} against the applied {}", again.thrust, applied.thrust);
        // Without following, it would have kept its own integrator: another command.
        assert!((own.thrust - applied.thrust).abs() > 1.0);
    }

    #[test]
    fn a_bad_weight_is_refused_naming_it_its_value_and_the_range() {
        let setup_with = |table: &str| {
            let mut gains = controller::ControllerConfig::default();
            gains.laws.insert(Weights::TABLE.into(), toml::from_str(table).expect("a table"));
            gains
        };
        let weights: Weights = setup_with("z_error = 0.2").law_gains().expect("accepted");
        assert_eq!(weights, Weights { z_error: 0.2, ..Weights::default() });
        let error = setup_with("z_error = -1.0").law_gains::<Weights>().expect_err("refused").to_string();
        assert!(error.contains("[controller.laws.lqr_hover]: z_error = -1") && error.contains("100"), "{error}");
        let error = setup_with("z_eror = 0.1").law_gains::<Weights>().expect_err("refused").to_string();
        assert!(error.contains("z_eror") && error.contains("z_error"), "{error}");
        let none: Weights = setup_with("").law_gains().expect("the defaults");
        assert_eq!(none, Weights::default());
    }

    #[test]
    fn a_weight_set_in_flight_solves_the_gains_again_and_keeps_the_integrator() {
        let mut gains: controller::ControllerConfig =
            toml::from_str("[laws.lqr_hover]\nz_error = 0.15\n[tunable.lqr_hover]\nz_error = [0.01, 1.0]\n").expect("a section");
        gains.validate().expect("valid");
        let vehicle = VehicleParams::default();
        let mut law = LqrHover::new(&gains.law_gains().expect("accepted"), &vehicle, 0.001).expect("the law");
        law.integral = 0.3;
        let before = law.gains[0];
        let change = gains.change("controller.laws.lqr_hover.z_error=0.05").expect("within the declared range");
        let mut values = [0.0; controller::MAX_TUNABLE];
        values[change.index] = change.value;
        gains.retune(1 << change.index, &values);
        law.retune(&gains);
        // A third of the altitude error accepted: a stiffer z channel, the others as they were.
        assert!(law.gains[0].kp > 2.0 * before.kp, "{before:?} -> {:?}", law.gains[0]);
        assert_eq!(law.gains[1..], LqrHover::new(&Weights::default(), &vehicle, 0.001).unwrap().gains[1..]);
        assert_eq!(law.integral(), 0.3);
        // A declared range the law would not take is refused when the process reads its table.
        let mut beyond = gains.clone();
        beyond.tunable.get_mut("lqr_hover").unwrap().insert("z_error".into(), [0.0, 1.0]);
        let refused = beyond.law_gains::<Weights>().expect_err("the law refuses z_error = 0").to_string();
        assert!(refused.contains("refuses z_error = 0"), "{refused}");
    }
}
