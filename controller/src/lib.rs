//! The control math of Kestrel (docs/model.md, sections 10-13): scenario references, the x/y
//! outer loop, the attitude command filter, the three altitude/attitude laws (DSMNDOBC and our
//! PD and SMC baselines), the mixer and the thrust clamp.
//!
//! Pure and allocation-free: [`Controller::step`] is the whole per-tick work of a controller
//! process, whatever law it carries. Two small parts face the outside: [`wire`], the plain-data
//! messages a controller process reads and writes, and [`setup`], the file in which the
//! supervisor tells a controller process what to build. With them and `kestrel-runtime`, a
//! controller of one's own is a short program (`examples/external_pd`).

pub mod command_filter;
pub mod laws;
pub mod outer_loop;
pub mod reference;
pub mod setup;
pub mod tuning;
pub mod wire;

use serde::{Deserialize, Serialize};
use vehicle::NominalModel;
use vehicle::{clamp_thrusts, mix, InvalidParameter, State, Thrusts, Wrench};

pub use command_filter::{CommandFilter, CommandFilterConfig};
pub use laws::{ChannelError, ControlLaw, Dsmndobc, Law, LawInput, LawKind, Pd, Smc};
pub use outer_loop::{attitude_for_acceleration, OuterLoopConfig};
pub use reference::{Quintic, Reference, ReferenceSample, Setpoint, Trajectory};
pub use setup::{ControllerSetup, LawGains, SetupError};
pub use tuning::{Change, LawTunables, ReferenceOffset, Tunable, TuningError, MAX_TUNABLE, TUNABLE};

/// The `[controller]` section: everything but the choice of law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    pub outer_loop: OuterLoopConfig,
    pub command_filter: CommandFilterConfig,
    pub dsmndobc: Dsmndobc,
    pub pd: Pd,
    pub smc: Smc,
    /// `[controller.reference_offset]`: the scenario's reference moved (a setpoint of one's
    /// own, or one moved in flight with `kestrel set`).
    #[serde(skip_serializing_if = "ReferenceOffset::is_zero")]
    pub reference_offset: ReferenceOffset,
    /// `[controller.laws.NAME]`: the gains of a law of one's own, a table its program reads
    /// with its own type and ranges ([`ControllerConfig::law_gains`]). Kestrel carries each to
    /// the controllers' setup files as it is, unread.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub laws: std::collections::BTreeMap<String, toml::Table>,
    /// `[controller.tunable.NAME]`: the keys of `[controller.laws.NAME]` that `kestrel set` may
    /// change in flight, each with its range, `KEY = [MIN, MAX]` ([`tuning`]).
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub tunable: tuning::LawTunables,
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        let prefix = |section: &str, e: InvalidParameter| InvalidParameter { key: format!("{section}.{}", e.key), ..e };
        self.outer_loop.validate().map_err(|e| prefix("outer_loop", e))?;
        self.command_filter.validate().map_err(|e| prefix("command_filter", e))?;
        self.dsmndobc.validate().map_err(|e| prefix("dsmndobc", e))?;
        self.pd.validate().map_err(|e| prefix("pd", e))?;
        self.smc.validate().map_err(|e| prefix("smc", e))?;
        self.reference_offset.validate().map_err(|e| prefix("reference_offset", e))?;
        self.validate_law_tunables()
    }

    /// The gains of a law of one's own from its `[controller.laws.TABLE]` table (the defaults
    /// when the flight has none): read as `G` and validated; a bad key or value is refused
    /// naming the key, its value and what is allowed. The ranges `[controller.tunable.TABLE]`
    /// declares for `kestrel set` are checked too: the law must take each end of each (its
    /// own `validate` is the judge), so that no change the flight accepts is one the law
    /// refuses.
    pub fn law_gains<G: LawGains>(&self) -> Result<G, SetupError> {
        let refused = |reason: String| SetupError::LawGains { table: G::TABLE.to_string(), reason };
        let gains = self.law_gains_as_tuned::<G>()?;
        let Some(table) = self.laws.get(G::TABLE) else { return Ok(gains) };
        for (key, &[min, max]) in self.tunable.get(G::TABLE).into_iter().flatten() {
            for end in [min, max] {
                let mut at_end = table.clone();
                at_end.insert(key.clone(), toml::Value::Float(end));
                read_law_table::<G>(&at_end).map_err(|why| {
                    let range = format!("[{}, {}]", vehicle::bounds::number(min), vehicle::bounds::number(max));
                    refused(format!(
                        "[controller.tunable.{}] lets kestrel set take {key} to {range}, but the law refuses {key} = {}: {why}",
                        G::TABLE,
                        vehicle::bounds::number(end)
                    ))
                })?;
            }
        }
        Ok(gains)
    }

    /// [`ControllerConfig::law_gains`] without the check of the declared ranges: for a law's
    /// [`ControlLaw::retune`], on the tick of a change, where those ranges were checked when the
    /// process started and the flight has checked the change against them.
    pub fn law_gains_as_tuned<G: LawGains>(&self) -> Result<G, SetupError> {
        let refused = |reason: String| SetupError::LawGains { table: G::TABLE.to_string(), reason };
        match self.laws.get(G::TABLE) {
            Some(table) => read_law_table(table).map_err(refused),
            None => {
                let gains = G::default();
                gains.validate().map_err(|e| refused(e.to_string()))?;
                Ok(gains)
            }
        }
    }

    /// The law of `kind` with this configuration's gains.
    pub fn law(&self, kind: LawKind) -> Law {
        match kind {
            LawKind::Dsmndobc => Law::Dsmndobc(self.dsmndobc),
            LawKind::Pd => Law::Pd(self.pd),
            LawKind::Smc => Law::Smc(self.smc),
        }
    }
}

/// What a controller sends at tick k: the thrusts, and the references they track (so that the
/// monitor scores what was really tracked, docs/architecture.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    pub thrusts: Thrusts,
    /// Whether the mixer asked for a thrust outside [0, T_max] (docs/model.md §16, rotor saturation).
    pub saturated: bool,
    /// x_d, y_d, z_d.
    pub position_reference: [f64; 3],
    /// psi_d.
    pub yaw_reference: f64,
    /// The filtered attitude references phi_d^f, theta_d^f the attitude loop tracks.
    pub attitude_reference: [f64; 2],
}

/// The state every law shares, handed over on a swap (docs/architecture.md, "Swap and
/// failover"): the command filters. The reference phase is the simulated time, which travels in
/// every message.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SharedState {
    pub roll_filter: [f64; 2],
    pub pitch_filter: [f64; 2],
}

impl SharedState {
    /// The fixed-size snapshot the wire carries: roll filter x, x', pitch filter x, x'.
    pub fn to_array(&self) -> [f64; 4] {
        [self.roll_filter[0], self.roll_filter[1], self.pitch_filter[0], self.pitch_filter[1]]
    }

    /// The shared state of a snapshot written by [`SharedState::to_array`].
    pub fn from_array(f: &[f64; 4]) -> Self {
        Self { roll_filter: [f[0], f[1]], pitch_filter: [f[2], f[3]] }
    }
}

/// A controller: reference, outer loop, command filters, one law, mixer and clamp. The law is
/// any [`ControlLaw`]; Kestrel's own three by value ([`Law`]) unless said otherwise.
#[derive(Debug, Clone)]
pub struct Controller<L: ControlLaw = Law> {
    law: L,
    trajectory: Trajectory,
    model: NominalModel,
    /// The `[controller]` section it was built with, as changed in flight since
    /// ([`Controller::retune`]).
    gains: ControllerConfig,
    outer_loop: OuterLoopConfig,
    roll_filter: CommandFilter,
    pitch_filter: CommandFilter,
}

impl<L: ControlLaw> Controller<L> {
    /// A controller at hover: the command filters at rest at level attitude.
    pub fn new(law: L, config: &ControllerConfig, trajectory: Trajectory, model: NominalModel, dt: f64) -> Self {
        Self {
            law,
            trajectory,
            model,
            gains: config.clone(),
            outer_loop: config.outer_loop,
            roll_filter: CommandFilter::new(&config.command_filter, dt, 0.0),
            pitch_filter: CommandFilter::new(&config.command_filter, dt, 0.0),
        }
    }

    pub fn law(&self) -> &L {
        &self.law
    }

    /// Carry another law from now on, keeping the shared state (filters, reference): the
    /// in-process equivalent of a hot swap at this tick (docs/architecture.md §7). The laws themselves
    /// are stateless, so this is exactly where a new controller handed the snapshot stands.
    pub fn set_law(&mut self, law: L) {
        self.law = law;
    }

    /// The gains it flies with: those it was built with and every change since.
    pub fn gains(&self) -> &ControllerConfig {
        &self.gains
    }

    /// The changes of a tick (`kestrel set`, docs/architecture.md §7): the parameters of
    /// [`TUNABLE`] whose bit is set in `changed` take their `values`, from this tick's step on.
    /// The outer loop and the reference offset are Kestrel's, so they change whatever the law;
    /// the law is told the gains ([`ControlLaw::retune`]), its own table's numbers among them.
    /// Kestrel's part is allocation-free (what a law of one's own does in its `retune` is its
    /// own); nothing when `changed` is 0.
    pub fn retune(&mut self, changed: u64, values: &[f64; MAX_TUNABLE]) {
        if changed == 0 {
            return;
        }
        self.gains.retune(changed, values);
        self.outer_loop = self.gains.outer_loop;
        self.law.retune(&self.gains);
    }

    /// The reference at `time`: the scenario's, moved by the offset.
    pub fn reference(&self, time: f64) -> ReferenceSample {
        self.gains.reference_offset.applied_to(self.trajectory.sample(time))
    }

    pub fn shared_state(&self) -> SharedState {
        SharedState { roll_filter: self.roll_filter.state(), pitch_filter: self.pitch_filter.state() }
    }

    pub fn set_shared_state(&mut self, state: &SharedState) {
        self.roll_filter.set_state(state.roll_filter);
        self.pitch_filter.set_state(state.pitch_filter);
    }

    /// While following (docs/architecture.md §7): stand where the command the plant applied
    /// over the last step left the flight — its command filters' state (`applied`), and the
    /// law's own, rebuilt from the wrench of the applied thrusts ([`ControlLaw::follow`]).
    pub fn follow(&mut self, applied_thrusts: &Thrusts, applied: &SharedState) {
        self.set_shared_state(applied);
        self.law.follow(&Wrench::from_thrusts(applied_thrusts, &self.model.params));
    }

    /// Tick k at simulated time `time`: the measured state and the observer's d_hat_k.
    pub fn step(&mut self, time: f64, measured: &State, disturbance_estimate: &[f64; 4]) -> Command {
        let reference = self.reference(time);
        let z = vertical_error(&reference, measured);
        let [x_ref, y_ref, _] = reference.position;
        let horizontal = self.outer_loop.horizontal_acceleration(
            [x_ref.value - measured.position.x, y_ref.value - measured.position.y],
            [x_ref.rate - measured.velocity.x, y_ref.rate - measured.velocity.y],
            [x_ref.acceleration, y_ref.acceleration],
        );
        // docs/model.md, section 11: U_zc without d_hat_z, floored at 0.3 g.
        let g = self.model.params.gravity;
        let vertical = (self.law.vertical_feedback(&z) + g).max(self.outer_loop.min_vertical_acceleration * g);
        let (phi, theta) = attitude_for_acceleration(horizontal, vertical, measured.attitude.z);
        let limit = self.outer_loop.max_tilt;
        self.inner_loop(&reference, z, [phi.clamp(-limit, limit), theta.clamp(-limit, limit)], measured, disturbance_estimate)
    }

    /// Tick k in attitude mode: the caller gives the raw roll and pitch references (phi_d,
    /// theta_d, rad) in place of the outer loop's; the command filters, the law, the mixer and
    /// the clamp run as in [`Controller::step`] (the inner loop of docs/model.md §11-12 alone).
    pub fn step_attitude(&mut self, time: f64, measured: &State, disturbance_estimate: &[f64; 4], attitude_reference: [f64; 2]) -> Command {
        let reference = self.reference(time);
        let z = vertical_error(&reference, measured);
        self.inner_loop(&reference, z, attitude_reference, measured, disturbance_estimate)
    }

    /// The command filters on the raw attitude references, then the law, the mixer and the clamp.
    fn inner_loop(
        &mut self,
        reference: &ReferenceSample,
        z: ChannelError,
        [phi_raw, theta_raw]: [f64; 2],
        measured: &State,
        disturbance_estimate: &[f64; 4],
    ) -> Command {
        let [x_ref, y_ref, z_ref] = reference.position;
        let roll = self.roll_filter.step(phi_raw);
        let pitch = self.pitch_filter.step(theta_raw);
        let channel = |r: Setpoint, y: f64, ydot: f64| ChannelError {
            error: r.value - y,
            error_rate: r.rate - ydot,
            reference_acceleration: r.acceleration,
        };
        let errors = [
            z,
            channel(roll, measured.attitude.x, measured.attitude_rate.x),
            channel(pitch, measured.attitude.y, measured.attitude_rate.y),
            channel(reference.yaw, measured.attitude.z, measured.attitude_rate.z),
        ];
        let wrench = self.law.wrench(&LawInput { errors, disturbance_estimate: *disturbance_estimate, measured, model: &self.model });
        let (thrusts, saturated) = clamp_thrusts(&mix(&wrench, &self.model.params), self.model.params.thrust_max);
        Command {
            thrusts,
            saturated,
            position_reference: [x_ref.value, y_ref.value, z_ref.value],
            yaw_reference: reference.yaw.value,
            attitude_reference: [roll.value, pitch.value],
        }
    }
}

/// A law's table read as `G` and validated: why not, as serde or `validate` says.
fn read_law_table<G: LawGains>(table: &toml::Table) -> Result<G, String> {
    let gains: G = toml::Value::Table(table.clone()).try_into().map_err(|e: toml::de::Error| e.message().to_string())?;
    gains.validate().map_err(|e| e.to_string())?;
    Ok(gains)
}

/// The z channel's tracking error at `reference`: what the outer loop and the law both use.
fn vertical_error(reference: &ReferenceSample, measured: &State) -> ChannelError {
    let z_ref = reference.position[2];
    ChannelError {
        error: z_ref.value - measured.position.z,
        error_rate: z_ref.rate - measured.velocity.z,
        reference_acceleration: z_ref.acceleration,
    }
}
