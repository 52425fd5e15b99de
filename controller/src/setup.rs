//! What the supervisor tells a controller process to build: the law, the gains, the reference,
//! the nominal vehicle and the control period, in one small TOML file that the process is
//! handed with `--config` (docs/architecture.md, "Bring your own controller"). Every controller
//! of a flight — built in, or an executable of one's own — builds itself from such a file, so
//! that none needs the flight's whole configuration or the scenarios behind it.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use vehicle::{InvalidParameter, NominalModel};

use crate::{ControlLaw, Controller, ControllerConfig, LawKind, Reference};

/// A controller setup file that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// The file could not be read.
    #[error("cannot read the controller setup {path}: {reason}")]
    Read {
        /// The file.
        path: String,
        /// The operating system's reason.
        reason: String,
    },
    /// The file is not a controller setup.
    #[error("the controller setup {path} is not valid: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong, with the line.
        reason: String,
    },
    /// A law of one's own refused its table of gains.
    #[error("[controller.laws.{table}]: {reason}")]
    LawGains {
        /// The table's name.
        table: String,
        /// The key, its value and what is allowed.
        reason: String,
    },
}

/// The gains of a law of one's own: its table `[controller.laws.TABLE]` of the flight's
/// configuration, which Kestrel carries unread to every controller's setup file. The type is
/// the law's (with `#[serde(default, deny_unknown_fields)]`, so that a misspelt key is refused
/// naming the keys allowed), and so are the ranges, checked by `validate` as the built-in laws
/// check theirs.
pub trait LawGains: DeserializeOwned + Default {
    /// The table's name: `[controller.laws.TABLE]`.
    const TABLE: &'static str;
    /// Every value within its range, or the first that is not (its key within the table).
    fn validate(&self) -> Result<(), InvalidParameter>;
}

/// Everything a controller process needs, and nothing of the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSetup {
    /// The law the supervisor asked for (an external controller may carry its own).
    pub law: LawKind,
    /// Control period, s.
    pub dt: f64,
    /// The reference to track.
    pub reference: Reference,
    /// The vehicle the controller assumes (nominal parameters, ground-effect mode).
    pub nominal: NominalModel,
    /// The `[controller]` section of the flight's configuration: gains of every law.
    pub gains: ControllerConfig,
}

impl ControllerSetup {
    /// Read a setup file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, SetupError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| SetupError::Read { path: path.display().to_string(), reason: e.to_string() })?;
        toml::from_str(&text).map_err(|e| SetupError::Parse { path: path.display().to_string(), reason: e.to_string() })
    }

    /// The setup as the file holds it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a controller setup always serialises")
    }

    /// The controller of this setup, carrying `law`, at hover.
    pub fn controller_with(&self, law: LawKind) -> Controller {
        Controller::new(self.gains.law(law), &self.gains, self.reference.trajectory(), self.nominal, self.dt)
    }

    /// The controller of this setup with its own law.
    pub fn controller(&self) -> Controller {
        self.controller_with(self.law)
    }

    /// The controller of this setup carrying a law of one's own: Kestrel's reference, outer
    /// loop, command filters, mixer and clamp around `law`.
    pub fn controller_of<L: ControlLaw>(&self, law: L) -> Controller<L> {
        Controller::new(law, &self.gains, self.reference.trajectory(), self.nominal, self.dt)
    }
}
