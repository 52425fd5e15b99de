//! The altitude/attitude control laws: DSMNDOBC (docs/model.md §12) and our PD and SMC baselines
//! (docs/model.md §13), behind one trait.

use serde::{Deserialize, Serialize};
use vehicle::NominalModel;
use vehicle::{InvalidParameter, Range, State, Wrench};

/// One channel's tracking error: e = r - y, edot = rdot - ydot, and the reference's second
/// derivative (the feed-forward).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChannelError {
    pub error: f64,
    pub error_rate: f64,
    pub reference_acceleration: f64,
}

/// What every law sees at a tick.
#[derive(Debug, Clone, Copy)]
pub struct LawInput<'a> {
    /// z, phi, theta, psi.
    pub errors: [ChannelError; 4],
    /// d_hat for z, phi, theta, psi (zero for laws that ignore it).
    pub disturbance_estimate: [f64; 4],
    pub measured: &'a State,
    pub model: &'a NominalModel,
}

/// A control law: the outer loop asks it for its vertical feedback, then it computes the wrench.
/// Kestrel's controller ([`crate::Controller`]) runs the rest around it: the reference, the outer
/// loop, the command filters, the mixer and the clamp, and the hand-over.
///
/// The hand-over contract (docs/architecture.md §7): a law that keeps state between ticks (an
/// integrator, a filter) must be able to stand where the law it replaces stood. While its
/// controller follows — a shadow before its switch, a standby before a failover — it computes a
/// command every tick as if it were flying, but the plant applies another's; [`ControlLaw::follow`]
/// is then told, before each tick, the wrench the plant applied over the last step, and rebuilds
/// its state from it, so that whenever it takes over it continues that command instead of its
/// own. A law that ignores it keeps state the flight never had, and bumps at takeover (an
/// integrator wound up against commands it never flew); its flights then differ from run to run
/// with the tick the handover falls on. Kestrel's three laws keep no state: for them it is
/// nothing.
pub trait ControlLaw {
    /// U_zc of docs/model.md §11: the z law's feedback acceleration without d_hat_z and without g.
    fn vertical_feedback(&self, z: &ChannelError) -> f64;
    /// U1..U4 at this tick (the law's state, if it keeps any, steps here).
    fn wrench(&mut self, input: &LawInput) -> Wrench;
    /// While following: `applied` is the wrench of the command the plant applied over the last
    /// step (from its thrusts), in place of the one this law computed for it.
    fn follow(&mut self, applied: &Wrench) {
        let _ = applied;
    }
    /// The flight's gains changed (`kestrel set`), at the tick this law is about to step: a
    /// law takes its gains from `gains` again. Kestrel's three read their sections; a law of
    /// one's own reads its table, `gains.laws[NAME]` (with
    /// [`crate::ControllerConfig::law_gains_as_tuned`]; the change has already replaced its
    /// numbers). It runs on the real-time path, at that
    /// tick only: what it costs, the tick pays.
    fn retune(&mut self, gains: &crate::ControllerConfig) {
        let _ = gains;
    }
}

/// k1, k2 and sigma of DSMNDOBC and SMC, 1/s: each multiplies a rate error into an acceleration.
pub const SURFACE_GAIN: Range = Range::new(0.0, 1000.0, "1/s");
/// PD's kp, 1/s^2: up to the largest k1 k2 that [`SURFACE_GAIN`] allows, roughly.
pub const PD_KP: Range = Range::new(0.0, 1e5, "1/s^2");
/// PD's kd, 1/s: up to the largest k1 + k2 + sigma, roughly.
pub const PD_KD: Range = Range::new(0.0, 3000.0, "1/s");
/// SMC's K, in the channel's acceleration (m/s^2 for z, rad/s^2 for the angles).
pub const SWITCHING_GAIN: Range = Range::new(0.0, 1000.0, "m/s^2 or rad/s^2");
/// SMC's Phi, in the surface's unit (m/s for z, rad/s for the angles).
pub const BOUNDARY_LAYER: Range = Range::new(1e-4, 10.0, "m/s or rad/s");

impl LawInput<'_> {
    /// The wrench that gives each channel (z, phi, theta, psi) its desired acceleration on the
    /// nominal model: u = (a - f) / b (docs/model.md §12), what every law of Kestrel's ends with.
    pub fn wrench_for(&self, accelerations: [f64; 4]) -> Wrench {
        let drift = self.model.drift(self.measured);
        let gain = self.model.input_gain(self.measured);
        let u = |i: usize| (accelerations[i] - drift[i]) / gain[i];
        Wrench { thrust: u(0), roll_torque: u(1), pitch_torque: u(2), yaw_torque: u(3) }
    }
}

/// DSMNDOBC gains (docs/model.md §12), per channel z, phi, theta, psi.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Dsmndobc {
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub k1: [f64; 4],
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub k2: [f64; 4],
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub sigma: [f64; 4],
}

impl Default for Dsmndobc {
    fn default() -> Self {
        Self { k1: [5.0; 4], k2: [30.0, 10.0, 10.0, 10.0], sigma: [50.0, 10.0, 10.0, 10.0] }
    }
}

impl Dsmndobc {
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        SURFACE_GAIN.check_each("k1", &self.k1)?;
        SURFACE_GAIN.check_each("k2", &self.k2)?;
        SURFACE_GAIN.check_each("sigma", &self.sigma)
    }

    /// k1 edot + k2 s + sigma edot with s = edot + k1 e (docs/model.md, departure 5: the
    /// paper prints s = edot - k1 e, which is unstable; a test flies that one as a law of its own).
    fn feedback(&self, channel: usize, e: &ChannelError) -> f64 {
        let surface = e.error_rate + self.k1[channel] * e.error;
        self.k1[channel] * e.error_rate + self.k2[channel] * surface + self.sigma[channel] * e.error_rate
    }
}

impl ControlLaw for Dsmndobc {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        z.reference_acceleration + self.feedback(0, z)
    }

    /// U_a = (r_dd - f_a - d_hat_a + k1 edot + k2 s + sigma edot) / b_a (docs/model.md §12).
    fn wrench(&mut self, input: &LawInput) -> Wrench {
        let acceleration = |i: usize| {
            let e = &input.errors[i];
            e.reference_acceleration - input.disturbance_estimate[i] + self.feedback(i, e)
        };
        input.wrench_for([0, 1, 2, 3].map(acceleration))
    }
}

/// PD baseline (ours, docs/model.md §13): DSMNDOBC's nominal poles, no feed-forward, no ground effect,
/// no observer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Pd {
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub kp: [f64; 4],
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub kd: [f64; 4],
}

impl Default for Pd {
    /// kp = k1 k2 and kd = k1 + k2 + sigma of DSMNDOBC's default gains.
    fn default() -> Self {
        let d = Dsmndobc::default();
        Self { kp: [0, 1, 2, 3].map(|i| d.k1[i] * d.k2[i]), kd: [0, 1, 2, 3].map(|i| d.k1[i] + d.k2[i] + d.sigma[i]) }
    }
}

impl Pd {
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        PD_KP.check_each("kp", &self.kp)?;
        PD_KD.check_each("kd", &self.kd)
    }

    fn feedback(&self, channel: usize, e: &ChannelError) -> f64 {
        self.kp[channel] * e.error + self.kd[channel] * e.error_rate
    }
}

impl ControlLaw for Pd {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        self.feedback(0, z)
    }

    /// U1 = M/(cos phi cos theta) (g + kp e + kd edot), U2..U4 = I (kp e + kd edot).
    fn wrench(&mut self, input: &LawInput) -> Wrench {
        let p = &input.model.params;
        let attitude = &input.measured.attitude;
        let tilt = attitude.x.cos() * attitude.y.cos();
        let fb = |i: usize| self.feedback(i, &input.errors[i]);
        Wrench {
            thrust: p.mass / tilt * (p.gravity + fb(0)),
            roll_torque: p.inertia_x * fb(1),
            pitch_torque: p.inertia_y * fb(2),
            yaw_torque: p.inertia_z * fb(3),
        }
    }
}

/// SMC baseline (ours, docs/model.md §13): DSMNDOBC without d_hat and without sigma edot, plus a
/// boundary-layer switching term K sat(s / Phi).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Smc {
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub k1: [f64; 4],
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub k2: [f64; 4],
    /// K per channel.
    #[serde(deserialize_with = "vehicle::bounds::channels")]
    pub switching_gain: [f64; 4],
    /// Phi, the boundary-layer width (a pure sign function chatters at 1 kHz).
    pub boundary_layer: f64,
}

impl Default for Smc {
    fn default() -> Self {
        let d = Dsmndobc::default();
        Self { k1: d.k1, k2: d.k2, switching_gain: [3.0, 2.0, 2.0, 1.0], boundary_layer: 0.05 }
    }
}

impl Smc {
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        SURFACE_GAIN.check_each("k1", &self.k1)?;
        SURFACE_GAIN.check_each("k2", &self.k2)?;
        SWITCHING_GAIN.check_each("switching_gain", &self.switching_gain)?;
        BOUNDARY_LAYER.check("boundary_layer", self.boundary_layer)
    }

    fn feedback(&self, channel: usize, e: &ChannelError) -> f64 {
        let surface = e.error_rate + self.k1[channel] * e.error;
        let saturated = (surface / self.boundary_layer).clamp(-1.0, 1.0);
        self.k1[channel] * e.error_rate + self.k2[channel] * surface + self.switching_gain[channel] * saturated
    }
}

impl ControlLaw for Smc {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        z.reference_acceleration + self.feedback(0, z)
    }

    fn wrench(&mut self, input: &LawInput) -> Wrench {
        let acceleration = |i: usize| input.errors[i].reference_acceleration + self.feedback(i, &input.errors[i]);
        input.wrench_for([0, 1, 2, 3].map(acceleration))
    }
}

/// Which law a controller carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, PartialOrd, Ord, Hash)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum LawKind {
    Dsmndobc,
    Pd,
    Smc,
}

impl LawKind {
    pub const ALL: [LawKind; 3] = [LawKind::Dsmndobc, LawKind::Pd, LawKind::Smc];
    pub const ALLOWED: &'static str = "dsmndobc, pd or smc";

    pub fn name(self) -> &'static str {
        match self {
            Self::Dsmndobc => "dsmndobc",
            Self::Pd => "pd",
            Self::Smc => "smc",
        }
    }

    /// The name in reports: the baselines are ours, not the paper's (docs/model.md §13).
    pub fn label(self) -> &'static str {
        match self {
            Self::Dsmndobc => "DSMNDOBC",
            Self::Pd => "PD (ours)",
            Self::Smc => "SMC (ours)",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == text)
    }

    /// Whether the law uses the observer's estimate.
    pub fn uses_observer(self) -> bool {
        matches!(self, Self::Dsmndobc)
    }
}

/// Any of the three laws, by value (no allocation, copyable for hand-over).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    Dsmndobc(Dsmndobc),
    Pd(Pd),
    Smc(Smc),
}

impl Law {
    pub fn kind(&self) -> LawKind {
        match self {
            Self::Dsmndobc(_) => LawKind::Dsmndobc,
            Self::Pd(_) => LawKind::Pd,
            Self::Smc(_) => LawKind::Smc,
        }
    }
}

impl ControlLaw for Law {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        match self {
            Self::Dsmndobc(l) => l.vertical_feedback(z),
            Self::Pd(l) => l.vertical_feedback(z),
            Self::Smc(l) => l.vertical_feedback(z),
        }
    }

    fn wrench(&mut self, input: &LawInput) -> Wrench {
        match self {
            Self::Dsmndobc(l) => l.wrench(input),
            Self::Pd(l) => l.wrench(input),
            Self::Smc(l) => l.wrench(input),
        }
    }

    fn retune(&mut self, gains: &crate::ControllerConfig) {
        *self = gains.law(self.kind());
    }
}
