//! The role processes of the quadrotor graph (docs/architecture.md, "Roles"): the plant, the
//! observer and the built-in controllers, each a loop over its runtime endpoint that only
//! steps and moves data; and what each reports when it ends.

pub mod controller;
pub mod observer;
pub mod plant;

use runtime::role::{RoleArgs, RoleArgsError, RoleError};
use serde::{Deserialize, Serialize};

pub use self::controller::run_controller;
pub use self::observer::{run_observer, ObserverReport};
pub use self::plant::{join_plant_loop, PlantArgs, PlantReport, PlantRole, Play, ScheduledSwitch};

/// A role process that cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum RoleProcessError {
    /// Its protocol flags.
    #[error(transparent)]
    Args(#[from] RoleArgsError),
    /// Its configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// A controller's setup file.
    #[error(transparent)]
    Setup(#[from] ::controller::SetupError),
    /// The protocol.
    #[error(transparent)]
    Role(#[from] RoleError),
    /// The plant's wind model.
    #[error(transparent)]
    Run(#[from] crate::inprocess::RunError),
    /// The monitor.
    #[error(transparent)]
    Monitor(#[from] crate::monitor::MonitorError),
    /// A flag of the role's own.
    #[error("{0}")]
    Flag(String),
}

/// The roles `kestrel role NAME` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoleKind {
    Plant,
    Observer,
    Controller,
    Monitor,
}

impl RoleKind {
    /// The role named `text`.
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "plant" => Some(Self::Plant),
            "observer" => Some(Self::Observer),
            "controller" => Some(Self::Controller),
            "monitor" => Some(Self::Monitor),
            _ => None,
        }
    }
}

/// Run the role process `role` with its command line (the protocol flags, and for the plant
/// its own): the body of `kestrel role`. It prints `ready`, then its final `report` line.
pub fn run_role_process(role: RoleKind, args: Vec<String>) -> Result<(), RoleProcessError> {
    runtime::role::prepare_role_process();
    let (args, rest) = RoleArgs::parse(args)?;
    let unexpected = |rest: &[String]| match rest.first() {
        Some(flag) => Err(RoleProcessError::Flag(format!("unexpected argument {flag:?} for the {role:?} role"))),
        None => Ok(()),
    };
    match role {
        RoleKind::Plant => {
            let plant = PlantArgs::parse(&rest).map_err(RoleProcessError::Flag)?;
            let report = PlantRole::new(&args, &plant)?.run(runtime::role::say_ready)?;
            runtime::role::say_report(&report);
        }
        RoleKind::Observer => {
            let play = match rest.as_slice() {
                [] => None,
                [flag, log] if flag == "--play" => Some(std::path::PathBuf::from(log)),
                _ => return unexpected(&rest),
            };
            runtime::role::say_report(&run_observer(&args, play.as_deref(), runtime::role::say_ready)?);
        }
        RoleKind::Controller => {
            unexpected(&rest)?;
            // Its endpoint prints the report as it finishes.
            run_controller(&args, runtime::role::say_ready)?;
        }
        RoleKind::Monitor => {
            let own = crate::monitor::MonitorArgs::parse(&rest).map_err(RoleProcessError::Flag)?;
            let report = crate::monitor::run_monitor(&args, &own)?;
            runtime::role::say_report(&report);
        }
    }
    Ok(())
}
