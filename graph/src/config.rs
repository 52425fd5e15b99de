//! The one configuration file of a run (docs/architecture.md, "Configuration"): every field
//! has a default, every value is validated before anything starts, and a bad key or value gets
//! one message naming the key, the value and what is allowed.

use controller::{ControllerConfig, ControllerSetup, LawKind};
use observer::ObserverConfig;
use plant::{InvalidParameter, PlantConfig, SensorNoiseParams, VehicleParams, WindParams};
use runtime::channel::WaitStrategy;
use serde::{Deserialize, Serialize};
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
}

/// `[runtime]`: how the role processes run. It travels to every role with the run, so a
/// strategy needs no supervisor flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// How plant, observer and controller wait for their input: "event" (the default) or
    /// "busy" (poll and yield, for the normal scheduler; `kestrel bench` measures both).
    #[serde(deserialize_with = "wait_strategy")]
    pub wait: WaitStrategy,
}

/// `runtime.wait`, with a message that names the key, the value and what is allowed; the parse
/// error around it adds the file and the line.
fn wait_strategy<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<WaitStrategy, D::Error> {
    let text = String::deserialize(deserializer)?;
    WaitStrategy::parse(&text).ok_or_else(|| {
        serde::de::Error::custom(format!("key `runtime.wait` = {text:?} is not allowed: expected {}", WaitStrategy::ALLOWED))
    })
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
        }
    }
}

impl Config {
    /// Parse and validate TOML text; `origin` names it in messages (a path, or "defaults").
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { origin: origin.to_string(), message: e.message().to_string() + &location(text, e.span()) })?;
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
        toml::to_string(self).expect("a configuration always serialises")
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
            gains: self.controller,
        }
    }

    /// Check every value; the first bad one is reported with its full key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if ScenarioId::parse(&self.scenario.name).is_none() {
            return Err(ConfigError::Invalid {
                key: "scenario.name".into(),
                value: format!("{:?}", self.scenario.name),
                allowed: ScenarioId::ALLOWED.into(),
            });
        }
        let positive = |key: &str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Invalid { key: key.into(), value: value.to_string(), allowed: "a finite number > 0".into() })
            }
        };
        if let Some(wind) = self.scenario.wind {
            if !(wind.is_finite() && wind >= 0.0) {
                return Err(ConfigError::Invalid {
                    key: "scenario.wind".into(),
                    value: wind.to_string(),
                    allowed: "a wind speed W20 >= 0 m/s".into(),
                });
            }
        }
        if let Some(duration) = self.scenario.duration {
            positive("scenario.duration", duration)?;
        }
        positive("scenario.max_tilt", self.scenario.max_tilt)?;
        positive("scenario.max_position_error", self.scenario.max_position_error)?;
        self.plant.validate().map_err(|e| ConfigError::invalid("plant", e))?;
        self.vehicle.validate().map_err(|e| ConfigError::invalid("vehicle", e))?;
        self.wind.validate().map_err(|e| ConfigError::invalid("wind", e))?;
        self.noise.validate().map_err(|e| ConfigError::invalid("noise", e))?;
        self.observer.validate().map_err(|e| ConfigError::invalid("observer", e))?;
        self.controller.validate().map_err(|e| ConfigError::invalid("controller", e))?;
        if self.swap.shadow_commands == 0 || self.swap.shadow_commands > 1000 {
            return Err(ConfigError::Invalid {
                key: "swap.shadow_commands".into(),
                value: self.swap.shadow_commands.to_string(),
                allowed: "an integer from 1 to 1000 (the plant keeps 1024 ticks of history)".into(),
            });
        }
        if self.failover.misses == 0 || self.failover.misses > 1000 {
            return Err(ConfigError::Invalid {
                key: "failover.misses".into(),
                value: self.failover.misses.to_string(),
                allowed: "an integer from 1 to 1000".into(),
            });
        }
        if !(self.failover.safe_thrust.is_finite() && self.failover.safe_thrust >= 0.0) {
            return Err(ConfigError::Invalid {
                key: "failover.safe_thrust".into(),
                value: self.failover.safe_thrust.to_string(),
                allowed: "a thrust per rotor >= 0 N (0: the nominal hover thrust)".into(),
            });
        }
        if !(self.swap.tolerance.is_finite() && self.swap.tolerance >= 0.0) {
            return Err(ConfigError::Invalid {
                key: "swap.tolerance".into(),
                value: self.swap.tolerance.to_string(),
                allowed: "a finite thrust difference >= 0 N".into(),
            });
        }
        Ok(())
    }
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
