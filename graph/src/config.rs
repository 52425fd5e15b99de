//! The one configuration file of a run (docs/architecture.md, "Configuration"): every field
//! has a default, every value is validated before anything starts, and a bad key or value gets
//! one message naming the key, the value and what is allowed.

use controller::{ControllerConfig, ControllerSetup, LawKind};
use observer::ObserverConfig;
use plant::{InvalidParameter, PlantConfig, SensorNoiseParams, VehicleParams, WindParams};
use runtime::channel::WaitStrategy;
use serde::{Deserialize, Serialize};
use vehicle::bounds::{not_allowed, split_not_allowed};
pub use vehicle::bounds::{number, Range};
use vehicle::NominalModel;

use crate::scenario::{Scenario, ScenarioId};

/// A configuration that cannot be used, with what to do about it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read configuration file {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("configuration {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("configuration key `{key}` = {value} is not allowed: expected {allowed}")]
    Invalid { key: String, value: String, allowed: String },
}

impl ConfigError {
    fn invalid(section: &str, error: InvalidParameter) -> Self {
        let key = if section.is_empty() { error.key } else { format!("{section}.{}", error.key) };
        Self::Invalid { key, value: error.value, allowed: error.allowed }
    }
}

/// `[scenario]`: which scenario, and its two free parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// s1, s2, s3+, s3-, land or sweep (docs/model.md §14).
    pub name: String,
    /// W20, m/s; when absent, the scenario's own (docs/model.md §14).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wind: Option<f64>,
    /// Run length, s; when absent, the scenario's own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// Divergence: largest |phi| or |theta|, rad (docs/model.md §14).
    pub max_tilt: f64,
    /// Divergence: largest 3-D position error, m (docs/model.md §14).
    pub max_position_error: f64,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self { name: "s1".into(), wind: None, duration: None, max_tilt: 1.2, max_position_error: 5.0 }
    }
}

impl ScenarioConfig {
    /// A run's length, s: at most a day. The longest scenario (s2) lasts 2100 s; a day is room
    /// for a soak flight, and bounds every tick count (8.64e8 at 10 kHz) and every record a run
    /// writes. It must also hold at least one step `plant.dt`.
    pub const DURATION: Range = Range::new(PlantConfig::DT.min, MAXIMUM_DURATION, "s");
    /// The divergence limit on |phi| and |theta|.
    pub const MAX_TILT: Range = Range::new(0.01, std::f64::consts::PI, "rad");
    /// The divergence limit on the 3-D position error.
    pub const MAX_POSITION_ERROR: Range = Range::new(0.01, 1000.0, "m");
}

/// The longest run, s (a day): [`ScenarioConfig::DURATION`], and `--duration`'s bound in every
/// command that takes it.
pub const MAXIMUM_DURATION: f64 = 86_400.0;

/// The whole configuration of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// The one seed every random stream derives from (docs/model.md §6).
    pub seed: u64,
    pub scenario: ScenarioConfig,
    pub plant: PlantConfig,
    /// The *nominal* vehicle; scenario uncertainty makes the true one differ (docs/model.md §2, 7).
    pub vehicle: VehicleParams,
    pub wind: WindParams,
    pub noise: SensorNoiseParams,
    pub observer: ObserverConfig,
    pub controller: ControllerConfig,
    pub swap: SwapConfig,
    pub failover: FailoverConfig,
    pub runtime: RuntimeConfig,
    pub record: RecordConfig,
    /// `[resolved]`: what the scenario made of the keys above, as the roles flew it. A run
    /// directory's `config.toml` carries it so that it tells the truth about the flight (in
    /// `s3+` and `s3-` the scenario's sensor noise and the true vehicle differ from `[noise]`
    /// and the nominal `[vehicle]`). It is derived, never an input: reading checks it against
    /// what the keys above resolve to and refuses a mismatch, so that the scenario is never
    /// applied twice and an edited value is never silently ignored.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resolved: Option<ResolvedConfig>,
}

/// The `[resolved]` section: the scenario's effects on a configuration, written out
/// ([`Config::resolved_config`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolvedConfig {
    /// W20 flown, m/s: `scenario.wind`, or the scenario's own.
    pub wind: f64,
    /// Run length, s: `scenario.duration`, or the scenario's own (`land`: the limit; the run
    /// stops two seconds after touchdown).
    pub duration: f64,
    /// Relative error of the true mass against the nominal `vehicle.mass`.
    pub mass_error: f64,
    /// Relative error of each true moment of inertia against the nominal one.
    pub inertia_error: f64,
    /// The true vehicle the plant flies, kg.
    pub true_mass: f64,
    /// The true moments of inertia, kg m^2.
    pub true_inertia_x: f64,
    pub true_inertia_y: f64,
    pub true_inertia_z: f64,
    /// The sensor noise the plant applies (`s3+`, `s3-`: the scenario's, with
    /// `noise.correlation_time`).
    pub noise: SensorNoiseParams,
}

/// `[runtime]`: how the role processes run. It travels to every role with the run, so a
/// strategy needs no supervisor flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// How plant, observer and controller wait for their input: "event", "busy" (poll and
    /// yield) or "hybrid" (poll and yield up to 200 µs, then sleep on the doorbell); the polling
    /// two for the normal scheduler. Unset: each mode's measured default ([`RuntimeConfig::wait_in`]).
    #[serde(deserialize_with = "wait_strategy", skip_serializing_if = "Option::is_none")]
    pub wait: Option<WaitStrategy>,
}

impl RuntimeConfig {
    /// The waiting strategy of a realtime flight when `wait` is unset: `kestrel bench` measures
    /// the strategies against each other and recommends event-driven waiting under SCHED_FIFO
    /// (docs/architecture.md §5).
    pub const REALTIME_WAIT: WaitStrategy = WaitStrategy::Event;
    /// The waiting strategy of a lockstep flight when `wait` is unset: `kestrel bench --lockstep`
    /// measures the three under the normal scheduler, and `hybrid` ticks fastest (a hand-off
    /// that comes within microseconds is caught without a wake-up; docs/architecture.md §5).
    pub const LOCKSTEP_WAIT: WaitStrategy = WaitStrategy::Hybrid;

    /// How the roles of a flight in `mode` wait: `wait` if given, else the mode's default.
    pub fn wait_in(&self, mode: runtime::clock::Mode) -> WaitStrategy {
        self.wait.unwrap_or(match mode {
            runtime::clock::Mode::Realtime => Self::REALTIME_WAIT,
            runtime::clock::Mode::Lockstep => Self::LOCKSTEP_WAIT,
        })
    }
}

/// `runtime.wait`, with a message that says the value and what is allowed; [`Config::from_toml`]
/// names the key.
fn wait_strategy<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Option<WaitStrategy>, D::Error> {
    let text = String::deserialize(deserializer)?;
    WaitStrategy::parse(&text).map(Some).ok_or_else(|| serde::de::Error::custom(not_allowed(&format!("{text:?}"), WaitStrategy::ALLOWED)))
}

/// `[record]`: what a flight writes to its run directory (docs/architecture.md §11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordConfig {
    /// The flight log holds every this many ticks whole: sensors, truth, estimate, a built-in
    /// law's commands and the poses. At the ticks between, the ledger row carries digests of
    /// them, which a replay recomputes and checks; an outside program's commands, a refused
    /// command and a message that came late are logged at every tick. 1: every tick whole.
    pub sample_every: u64,
    /// Write `trajectory.csv` as the flight goes (`kestrel report --csv RUN` derives it from
    /// the flight log afterwards, the same rows).
    pub trajectory: bool,
}

impl Default for RecordConfig {
    fn default() -> Self {
        // Ten: 100 samples a second, twice the live view's rate, and a run directory of about
        // 7 MB a minute in realtime (docs/benchmarks/2026-12-24-storage.md).
        Self { sample_every: 10, trajectory: false }
    }
}

impl RecordConfig {
    /// The most ticks between whole ones: a second at the default step.
    pub const MAX_SAMPLE_EVERY: u64 = 1000;
}

/// `[failover]`: what the plant does when the active controller misses (docs/architecture.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FailoverConfig {
    /// M: consecutive misses after which the standby takes over, or, without one, after which
    /// the plant stops holding the last command and applies the safe command.
    pub misses: u64,
    /// The safe command's thrust per rotor, N; 0 means the nominal hover thrust M g / 4.
    pub safe_thrust: f64,
}

impl Default for FailoverConfig {
    fn default() -> Self {
        Self { misses: 3, safe_thrust: 0.0 }
    }
}

impl FailoverConfig {
    /// The safe command's thrust per rotor: as [`VehicleParams::THRUST_MAX`].
    pub const SAFE_THRUST: Range = VehicleParams::THRUST_MAX;
}

/// `[swap]`: hot swaps (docs/architecture.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SwapConfig {
    /// N: consecutive on-time shadow commands before a switch.
    pub shadow_commands: u64,
    /// Largest thrust difference between old and new over the shadow window, N.
    pub tolerance: f64,
}

impl Default for SwapConfig {
    fn default() -> Self {
        Self { shadow_commands: 200, tolerance: 5.0 }
    }
}

impl SwapConfig {
    /// The largest thrust difference: up to the largest thrust.
    pub const TOLERANCE: Range = Range::new(0.0, 1e6, "N");
}

impl Default for Config {
    fn default() -> Self {
        Self {
            seed: 1,
            scenario: ScenarioConfig::default(),
            plant: PlantConfig::default(),
            vehicle: VehicleParams::default(),
            wind: WindParams::default(),
            noise: SensorNoiseParams::default(),
            observer: ObserverConfig::default(),
            controller: ControllerConfig::default(),
            swap: SwapConfig::default(),
            failover: FailoverConfig::default(),
            runtime: RuntimeConfig::default(),
            record: RecordConfig::default(),
            resolved: None,
        }
    }
}

impl Config {
    /// Parse and validate TOML text; `origin` names it in messages (a path, or "defaults").
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| parse_error(text, origin, &e))?;
        config.validate()?;
        Ok(config)
    }

    /// Read, parse and validate a configuration file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| ConfigError::Read { path: path.display().to_string(), reason: e.to_string() })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// The configuration as TOML, every field written out (what a run directory keeps).
    pub fn to_toml(&self) -> String {
        let text = toml::to_string(self).expect("a configuration always serialises");
        // A reader of a run's config.toml must not take [resolved] for keys to edit.
        text.replacen(
            "\n[resolved]\n",
            "\n# [resolved]: what the scenario made of the keys above, as the roles flew it (the true vehicle, the sensor\n# noise applied). Derived: checked against the keys above on reading, never applied again.\n[resolved]\n",
            1,
        )
    }

    /// What the scenario makes of this configuration: the `[resolved]` section.
    pub fn resolved_config(&self) -> ResolvedConfig {
        let scenario = self.scenario();
        let (mass_error, inertia_error) = scenario.uncertainty;
        let true_vehicle = self.vehicle.with_uncertainty(mass_error, inertia_error);
        ResolvedConfig {
            wind: scenario.wind_speed,
            duration: scenario.duration,
            mass_error,
            inertia_error,
            true_mass: true_vehicle.mass,
            true_inertia_x: true_vehicle.inertia_x,
            true_inertia_y: true_vehicle.inertia_y,
            true_inertia_z: true_vehicle.inertia_z,
            noise: scenario.noise,
        }
    }

    /// This configuration with its `[resolved]` section written out: what a run directory
    /// keeps, and what its roles and `kestrel replay` read back (the section changes nothing
    /// they fly).
    pub fn with_resolved(&self) -> Self {
        Self { resolved: Some(self.resolved_config()), ..self.clone() }
    }

    /// The scenario this configuration flies, resolved (docs/model.md, section 14).
    pub fn scenario(&self) -> Scenario {
        let id = ScenarioId::parse(&self.scenario.name).expect("a validated configuration names a known scenario");
        Scenario::resolve(id, self.scenario.wind, self.scenario.duration, self.noise)
    }

    /// The model the observer and the controllers assume: the nominal vehicle, the plant's
    /// ground-effect mode.
    pub fn nominal_model(&self) -> NominalModel {
        NominalModel { params: self.vehicle, ground_effect: self.plant.ground_effect }
    }

    /// What a controller process carrying `law` is told to build (its `--config` file).
    pub fn controller_setup(&self, law: LawKind) -> ControllerSetup {
        ControllerSetup {
            law,
            dt: self.plant.dt,
            reference: self.scenario().reference,
            nominal: self.nominal_model(),
            gains: self.controller.clone(),
        }
    }

    /// Check every value; the first bad one is reported with its full key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &str, value: String, allowed: String| ConfigError::Invalid { key: key.into(), value, allowed };
        let check = |key: &str, range: Range, value: f64| -> Result<(), ConfigError> {
            range.check(key, value).map_err(|e| ConfigError::invalid("", e))
        };
        if ScenarioId::parse(&self.scenario.name).is_none() {
            return Err(invalid("scenario.name", format!("{:?}", self.scenario.name), ScenarioId::ALLOWED.into()));
        }
        if let Some(wind) = self.scenario.wind {
            if !WindParams::W20.contains(wind) {
                return Err(invalid("scenario.wind", number(wind), format!("a wind speed W20 in {}", interval(WindParams::W20))));
            }
        }
        self.plant.validate().map_err(|e| ConfigError::invalid("plant", e))?;
        if let Some(duration) = self.scenario.duration {
            if !(ScenarioConfig::DURATION.contains(duration) && duration >= self.plant.dt) {
                return Err(invalid(
                    "scenario.duration",
                    number(duration),
                    format!(
                        "a run length in {} of at least one step (plant.dt = {} s)",
                        interval(ScenarioConfig::DURATION),
                        number(self.plant.dt)
                    ),
                ));
            }
        }
        check("scenario.max_tilt", ScenarioConfig::MAX_TILT, self.scenario.max_tilt)?;
        check("scenario.max_position_error", ScenarioConfig::MAX_POSITION_ERROR, self.scenario.max_position_error)?;
        self.vehicle.validate().map_err(|e| ConfigError::invalid("vehicle", e))?;
        self.wind.validate().map_err(|e| ConfigError::invalid("wind", e))?;
        self.noise.validate().map_err(|e| ConfigError::invalid("noise", e))?;
        self.observer.validate().map_err(|e| ConfigError::invalid("observer", e))?;
        self.controller.validate().map_err(|e| ConfigError::invalid("controller", e))?;
        if self.swap.shadow_commands == 0 || self.swap.shadow_commands > 1000 {
            return Err(invalid(
                "swap.shadow_commands",
                self.swap.shadow_commands.to_string(),
                "an integer from 1 to 1000 (the plant keeps 1024 ticks of history)".into(),
            ));
        }
        check("swap.tolerance", SwapConfig::TOLERANCE, self.swap.tolerance)?;
        if self.failover.misses == 0 || self.failover.misses > 1000 {
            return Err(invalid("failover.misses", self.failover.misses.to_string(), "an integer from 1 to 1000".into()));
        }
        if !FailoverConfig::SAFE_THRUST.contains(self.failover.safe_thrust) {
            return Err(invalid(
                "failover.safe_thrust",
                number(self.failover.safe_thrust),
                format!("a thrust per rotor in {} (0: the nominal hover thrust)", interval(FailoverConfig::SAFE_THRUST)),
            ));
        }
        if self.record.sample_every == 0 || self.record.sample_every > RecordConfig::MAX_SAMPLE_EVERY {
            return Err(invalid(
                "record.sample_every",
                self.record.sample_every.to_string(),
                format!("an integer from 1 to {} (ticks between whole ticks in the flight log)", RecordConfig::MAX_SAMPLE_EVERY),
            ));
        }
        if let Some(written) = &self.resolved {
            check_resolved(written, &self.resolved_config())?;
        }
        Ok(())
    }
}

/// One line of description and the unit of every key `kestrel config --print-defaults` writes,
/// by dotted key (docs/model.md §2 has the ranges and the reasons). A key without a line here
/// makes [`Config::to_commented_toml`] panic in the tests, so a new key cannot go undescribed.
pub const KEY_DOCS: &[(&str, &str)] = &[
    ("seed", "the one seed every random stream derives from (unitless, 0 to 2^64 - 1)"),
    ("scenario.name", "scenario: s1, s2, s3+, s3-, land or sweep (docs/model.md §14)"),
    ("scenario.max_tilt", "divergence limit on |phi| and |theta|, rad"),
    ("scenario.max_position_error", "divergence limit on the 3-D position error, m"),
    ("plant.dt", "plant step, equal to the control period, s"),
    ("plant.substeps", "RK4 substeps per plant step (count)"),
    ("plant.ground_effect", "ground-effect model of the plant and the nominal model: off, sanchez-cuevas or paper"),
    ("vehicle.mass", "nominal mass M, kg (s3+/s3- fly it x 1.5 / x 0.5)"),
    ("vehicle.gravity", "gravity g, m/s^2"),
    ("vehicle.inertia_x", "nominal moment of inertia Ix, kg m^2"),
    ("vehicle.inertia_y", "nominal moment of inertia Iy, kg m^2"),
    ("vehicle.inertia_z", "nominal moment of inertia Iz, kg m^2"),
    ("vehicle.arm_length", "centre to rotor axis l, m"),
    ("vehicle.rotor_radius", "rotor radius r, m"),
    ("vehicle.rotor_spacing", "distance between adjacent rotor axes d_h, m (at least 2 rotor_radius)"),
    ("vehicle.drag_torque_ratio", "rotor drag torque per unit thrust C_fm, m"),
    ("vehicle.thrust_max", "thrust limit per rotor T_max, N (0: no limit)"),
    ("vehicle.span", "span b of the Dryden angular-rate filters, m"),
    ("wind.direction", "mean-wind direction chi, from +x towards +y, rad"),
    ("wind.coupling", "how gusts act on the vehicle: paper or drag (docs/model.md §6.3)"),
    ("wind.horizontal_gusts", "paper coupling: gusts also push sideways (true or false)"),
    ("wind.translational_gain", "paper coupling: gust velocity to acceleration K_t, 1/s"),
    ("wind.rotational_gain", "paper coupling: gust rate to angular acceleration K_r, 1/s"),
    ("wind.drag_coefficient", "drag coupling: linear drag k_d, N s/m"),
    ("wind.rotational_drag_coefficient", "drag coupling: rotational drag k_tau, N m s"),
    ("wind.ramp_time", "drag coupling: time for the mean wind to ramp in T_ramp, s (0: at once)"),
    ("wind.roughness_length", "drag coupling: log-profile roughness z0, m"),
    ("wind.noise_sample_time", "hold time of each turbulence noise sample Ts, s (0: one plant step)"),
    ("noise.position", "position error standard deviation, m (s3+/s3- use their own)"),
    ("noise.velocity", "velocity error standard deviation, m/s (s3+/s3- use their own)"),
    ("noise.attitude", "attitude error standard deviation, rad (s3+/s3- use their own)"),
    ("noise.rate", "Euler-rate error standard deviation, rad/s (s3+/s3- use their own)"),
    ("noise.correlation_time", "correlation time tau of position and velocity errors, s"),
    ("observer.mode", "disturbance model: harmonic or first-order"),
    ("observer.eta", "double pole of each channel's estimation error (z, phi, theta, psi), rad/s"),
    ("observer.w0", "frequency of the harmonic disturbance model, rad/s"),
    ("controller.outer_loop.kp", "x, y position gains, 1/s^2"),
    ("controller.outer_loop.kd", "x, y velocity gains, 1/s"),
    ("controller.outer_loop.max_tilt", "clamp of phi_d and theta_d, rad"),
    ("controller.outer_loop.min_vertical_acceleration", "floor of the vertical acceleration command, in g"),
    ("controller.command_filter.natural_frequency", "attitude command filter natural frequency wn, rad/s"),
    ("controller.command_filter.damping", "attitude command filter damping zeta (unitless)"),
    ("controller.dsmndobc.k1", "DSMNDOBC k1 (z, phi, theta, psi), 1/s"),
    ("controller.dsmndobc.k2", "DSMNDOBC k2 (z, phi, theta, psi), 1/s"),
    ("controller.dsmndobc.sigma", "DSMNDOBC varsigma (z, phi, theta, psi), 1/s"),
    ("controller.pd.kp", "PD proportional gains (z, phi, theta, psi), 1/s^2"),
    ("controller.pd.kd", "PD derivative gains (z, phi, theta, psi), 1/s"),
    ("controller.smc.k1", "SMC k1 (z, phi, theta, psi), 1/s"),
    ("controller.smc.k2", "SMC k2 (z, phi, theta, psi), 1/s"),
    ("controller.smc.switching_gain", "SMC switching gain K (z, phi, theta, psi), m/s^2 or rad/s^2"),
    ("controller.smc.boundary_layer", "SMC boundary layer Phi, m/s or rad/s"),
    ("swap.shadow_commands", "consecutive on-time shadow commands before a switch (count)"),
    ("swap.tolerance", "largest thrust difference between old and new controller over the shadow window, N"),
    ("failover.misses", "consecutive misses before the standby or the safe command takes over (count)"),
    ("failover.safe_thrust", "the safe command's thrust per rotor, N (0: the nominal hover thrust M g / 4)"),
    ("runtime.wait", "how plant, observer and controller wait for their input: event, busy or hybrid"),
    ("record.sample_every", "the flight log holds every this many ticks whole, digests stand for the rest (1 to 1000; 1: every tick)"),
    ("record.trajectory", "write trajectory.csv during the flight (true or false; kestrel report --csv RUN derives it later)"),
];

/// The optional keys, absent from the defaults, shown as comments where they belong.
const OPTIONAL_KEY_DOCS: &[(&str, &str)] = &[
    ("scenario", "wind = W20, the wind speed at 6 m, m/s (absent: the scenario's own)"),
    ("scenario", "duration = run length, s (absent: the scenario's own; land: the limit)"),
    (
        "runtime",
        "wait = how plant, observer and controller wait for their input: \"event\", \"busy\" or \"hybrid\" (absent: event in realtime, hybrid in lockstep)",
    ),
];

impl Config {
    /// [`Config::to_toml`] with a comment line above every key: its description and unit
    /// ([`KEY_DOCS`]), and the optional keys as comments. Still a configuration file: comments
    /// are all it adds.
    pub fn to_commented_toml(&self) -> String {
        let mut out = String::new();
        let mut section = String::new();
        for line in self.to_toml().lines() {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_string();
                out += line;
                out += "\n";
                for (_, doc) in OPTIONAL_KEY_DOCS.iter().filter(|(s, _)| *s == section) {
                    out += &format!("# optional: {doc}\n");
                }
                continue;
            }
            if let Some((key, _)) = line.split_once(" = ").filter(|_| !line.starts_with('#')) {
                let dotted = if section.is_empty() { key.to_string() } else { format!("{section}.{key}") };
                let doc = KEY_DOCS
                    .iter()
                    .find(|(k, _)| *k == dotted)
                    .map(|(_, doc)| doc)
                    .unwrap_or_else(|| panic!("configuration key `{dotted}` has no line in KEY_DOCS"));
                out += &format!("# {doc}\n");
            }
            out += line;
            out += "\n";
        }
        out
    }
}

/// A `[resolved]` section must be what the rest of the configuration resolves to: it records
/// the flight, it cannot change it. The first key that differs is named.
fn check_resolved(written: &ResolvedConfig, expected: &ResolvedConfig) -> Result<(), ConfigError> {
    let table = |r: &ResolvedConfig| toml::Table::try_from(r).expect("a resolved section serialises");
    let (written, expected) = (table(written), table(expected));
    let mut differing = expected.iter().flat_map(|(key, value)| match (value, written.get(key)) {
        (toml::Value::Table(inner), Some(toml::Value::Table(got))) => inner
            .iter()
            .filter(|(k, v)| got.get(*k) != Some(v))
            .map(|(k, v)| (format!("{key}.{k}"), got.get(k).cloned(), v.clone()))
            .collect::<Vec<_>>(),
        (value, got) if got != Some(value) => vec![(key.clone(), got.cloned(), value.clone())],
        _ => Vec::new(),
    });
    match differing.next() {
        None => Ok(()),
        Some((key, got, value)) => Err(ConfigError::Invalid {
            key: format!("resolved.{key}"),
            value: got.map_or_else(|| "absent".to_string(), |v| v.to_string()),
            allowed: format!(
                "{value}, what the rest of the configuration resolves to ([resolved] records a flight and is never applied: remove the section to fly other values)"
            ),
        }),
    }
}

/// `[0, 100] m/s`.
fn interval(range: Range) -> String {
    range.allowed().trim_start_matches("a number in ").to_string()
}

/// A TOML error as one message. The reader knows the dotted key of the value it failed on: a
/// value refused by its own deserializer (`VALUE is not allowed: expected ALLOWED`, e.g. an
/// array of the wrong length) becomes [`ConfigError::Invalid`] with that key, like a value that
/// fails [`Config::validate`]; any other error names the key and the line.
fn parse_error(text: &str, origin: &str, error: &toml::de::Error) -> ConfigError {
    let key = error_key(error);
    if let (Some(key), Some((value, allowed))) = (&key, split_not_allowed(error.message())) {
        return ConfigError::Invalid { key: key.clone(), value: value.to_string(), allowed: allowed.to_string() };
    }
    let within = key.map_or_else(String::new, |key| format!("in `{key}`: "));
    ConfigError::Parse { origin: origin.to_string(), message: within + error.message() + &location(text, error.span()) }
}

/// The dotted key a TOML error is about. The `toml` crate keeps it private and shows it only in
/// an error rendered without its source text (a last line "in `a.b`"), so render it so.
fn error_key(error: &toml::de::Error) -> Option<String> {
    let mut bare = error.clone();
    bare.set_input(None);
    let rendered = bare.to_string();
    rendered.lines().rev().find_map(|line| Some(line.strip_prefix("in `")?.strip_suffix('`')?.to_string())).filter(|key| !key.is_empty())
}

/// " at line L: `the line`" for a byte span of `text`, so that the message shows the key and
/// the value as written.
fn location(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    let Some(span) = span else { return String::new() };
    let start = span.start.min(text.len());
    let line_number = text[..start].matches('\n').count() + 1;
    let line = text.lines().nth(line_number - 1).unwrap_or("").trim();
    format!(" at line {line_number}: `{line}`")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Why every fixed-length array key has its own deserializer: serde reads `[f64; 4]` by
    /// taking the first four values, and the TOML reader does not check for more, so a fifth
    /// value is dropped without a word. (A fewer-values array is an error already.)
    #[test]
    fn serde_and_toml_truncate_a_plain_fixed_array() {
        #[derive(Deserialize)]
        struct Plain {
            gains: [f64; 4],
        }
        let plain: Plain = toml::from_str("gains = [1, 2, 3, 4, 5]").expect("a fifth value is silently accepted");
        assert_eq!(plain.gains, [1.0, 2.0, 3.0, 4.0]);
        assert!(toml::from_str::<Plain>("gains = [1, 2, 3]").is_err());
    }

    fn refusal(text: &str) -> (String, String, String) {
        match Config::from_toml(text, "test") {
            Err(ConfigError::Invalid { key, value, allowed }) => (key, value, allowed),
            other => panic!("{text:?}: expected a refused value, got {other:?}"),
        }
    }

    #[test]
    fn an_array_of_the_wrong_length_is_refused_with_its_full_key() {
        let (key, value, allowed) = refusal("[controller.dsmndobc]\nsigma = [1,2,3,4,5]\n");
        assert_eq!(
            (key.as_str(), value.as_str(), allowed.as_str()),
            ("controller.dsmndobc.sigma", "[1, 2, 3, 4, 5]", "4 values (z, phi, theta, psi)")
        );
        let message = Config::from_toml("[controller.dsmndobc]\nsigma = [1,2,3,4,5]\n", "test").unwrap_err().to_string();
        assert_eq!(
            message,
            "configuration key `controller.dsmndobc.sigma` = [1, 2, 3, 4, 5] is not allowed: expected 4 values (z, phi, theta, psi)"
        );
        for (text, key, expected) in [
            ("[controller.pd]\nkp = [1, 2, 3]\n", "controller.pd.kp", "4 values (z, phi, theta, psi)"),
            ("[observer]\neta = []\n", "observer.eta", "4 values (z, phi, theta, psi)"),
            ("[controller.outer_loop]\nkd = [1, 2, 3]\n", "controller.outer_loop.kd", "2 values (x, y)"),
            ("[controller.smc]\nswitching_gain = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n", "controller.smc.switching_gain", "4 values"),
            ("controller.smc.k2 = [1]\n", "controller.smc.k2", "4 values"),
            ("controller = { pd = { kd = [1, 2, 3, 4, 5] } }\n", "controller.pd.kd", "4 values"),
        ] {
            let (got, _, allowed) = refusal(text);
            assert_eq!(got, key, "{text:?}");
            assert!(allowed.starts_with(expected), "{text:?}: {allowed}");
        }
        let (_, value, _) = refusal("[controller.smc]\nswitching_gain = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n");
        assert_eq!(value, "[1, 2, 3, 4, 5, 6, 7, 8, ... (10 values)]");
    }

    #[test]
    fn a_value_of_the_wrong_type_names_its_key_and_line() {
        for (text, key) in [
            ("[vehicle]\nmass = \"heavy\"\n", "vehicle.mass"),
            ("[controller.dsmndobc]\nsigma = [1, \"a\", 3, 4]\n", "controller.dsmndobc.sigma"),
            ("[plant]\nsubsteps = 1.5\n", "plant.substeps"),
            ("seed = -1\n", "seed"),
        ] {
            let message = Config::from_toml(text, "test").unwrap_err().to_string();
            assert!(message.contains(&format!("`{key}`")), "{text:?}: {message}");
            assert!(message.contains("at line"), "{text:?}: {message}");
            assert_eq!(message.lines().count(), 1, "{message}");
        }
    }

    /// `s3+`: the run directory's configuration says what was flown — the scenario's noise and
    /// the true vehicle — reads back to the same configuration, and flies the same (the section
    /// is never applied); an edited `[resolved]` value is refused by name, never ignored.
    #[test]
    fn a_resolved_section_records_the_scenario_and_refuses_edits() {
        let config = Config { scenario: ScenarioConfig { name: "s3+".into(), ..ScenarioConfig::default() }, ..Config::default() };
        let written = config.with_resolved();
        let resolved = written.resolved.clone().expect("written out");
        assert_eq!(resolved.true_mass, config.vehicle.mass * 1.5);
        assert_eq!(resolved.true_inertia_z, config.vehicle.inertia_z * 1.2);
        assert_eq!(resolved.noise, SensorNoiseParams { correlation_time: config.noise.correlation_time, ..SensorNoiseParams::scenario3() });
        assert_ne!(resolved.noise, config.noise, "s3 replaces [noise]");
        let text = written.to_toml();
        assert!(text.contains("# [resolved]: what the scenario made of the keys above"), "{text}");
        let read = Config::from_toml(&text, "run").expect("a resolved configuration reads back");
        assert_eq!(read, written);
        assert_eq!(read.scenario(), config.scenario(), "the section changes nothing flown");
        assert_eq!(read.nominal_model(), config.nominal_model(), "the nominal vehicle stays nominal");
        let edited: String = text
            .lines()
            .map(|line| if line.starts_with("true_mass = ") { "true_mass = 5.0\n".to_string() } else { format!("{line}\n") })
            .collect();
        assert_ne!(edited, text);
        let (key, value, allowed) = refusal(&edited);
        assert_eq!((key.as_str(), value.as_str()), ("resolved.true_mass", "5.0"));
        assert!(allowed.contains("remove the section"), "{allowed}");
        let (key, _, _) = refusal(&text.replace("position = 0.025", "position = 0.5"));
        assert_eq!(key, "resolved.noise.position");
    }

    #[test]
    fn a_bad_waiting_strategy_names_its_key() {
        let (key, value, allowed) = refusal("[runtime]\nwait = \"spin\"\n");
        assert_eq!((key.as_str(), value.as_str()), ("runtime.wait", "\"spin\""));
        assert_eq!(allowed, WaitStrategy::ALLOWED);
    }

    #[test]
    fn an_unset_waiting_strategy_is_each_modes_own_and_a_set_one_applies_to_both() {
        use runtime::clock::Mode;
        let unset = Config::default();
        assert_eq!(unset.runtime.wait, None);
        assert_eq!(
            (unset.runtime.wait_in(Mode::Realtime), unset.runtime.wait_in(Mode::Lockstep)),
            (WaitStrategy::Event, WaitStrategy::Hybrid)
        );
        assert!(!unset.to_toml().contains("wait ="), "an unset strategy is not written: {}", unset.to_toml());
        assert_eq!(Config::from_toml(&unset.to_toml(), "test").expect("the defaults parse back").runtime.wait, None);
        for strategy in [WaitStrategy::Event, WaitStrategy::Busy, WaitStrategy::Hybrid] {
            let set = Config::from_toml(&format!("[runtime]\nwait = \"{}\"\n", strategy.name()), "test").expect("a strategy parses");
            assert_eq!((set.runtime.wait_in(Mode::Realtime), set.runtime.wait_in(Mode::Lockstep)), (strategy, strategy));
            assert!(set.to_commented_toml().contains(&format!("wait = \"{}\"", strategy.name())));
        }
    }

    #[test]
    fn huge_and_tiny_values_are_refused() {
        for (text, key) in [
            ("[vehicle]\nmass = 1e-300\n", "vehicle.mass"),
            ("[controller.dsmndobc]\nk2 = [1e308, 10, 10, 10]\n", "controller.dsmndobc.k2[0]"),
            ("[scenario]\nduration = 1e9\n", "scenario.duration"),
            ("[scenario]\nwind = 1000\n", "scenario.wind"),
            ("[noise]\nposition = inf\n", "noise.position"),
            ("[observer]\nw0 = nan\n", "observer.w0"),
        ] {
            assert_eq!(refusal(text).0, key, "{text:?}");
        }
        assert_eq!(refusal("[vehicle]\nmass = 1e-300\n").1, "1e-300");
    }
}
