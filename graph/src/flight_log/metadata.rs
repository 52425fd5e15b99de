//! The metadata records that make a flight log enough to reproduce its flight: the flight's
//! ([`FlightInfo`]: configuration, seed, run, mode, program) and each controller generation's
//! ([`ControllerInfo`]: its program and setup).

use super::*;

/// The name of the metadata record that makes a log enough to reproduce its flight
/// ([`FlightInfo`]).
pub const FLIGHT_METADATA: &str = "kestrel.flight";

/// The name of the metadata record of controller generation `generation` ([`ControllerInfo`]).
pub fn controller_metadata(generation: u64) -> String {
    format!("kestrel.controller.{generation}")
}

/// What reproduces a flight (docs/architecture.md §11), in its log's [`FLIGHT_METADATA`]
/// record, written before the first message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FlightInfo {
    /// The writer's crate version ([`crate::version::VERSION`]).
    pub version: String,
    /// The git commit it was built from ([`crate::version::COMMIT`]); empty outside a checkout.
    pub commit: String,
    pub run_id: String,
    /// lockstep, realtime or inprocess.
    pub mode: String,
    /// The one seed of every random stream (also in `config`).
    pub seed: u64,
    /// The resolved configuration, as the run's `config.toml` holds it.
    pub config: String,
    /// The plant program of one's own that flew (`exec PATH ARGS`, `kestrel fly --plant-exec`);
    /// None for Kestrel's simulator. A replay cannot re-run such a plant: it replays the flight
    /// on its controller side ([`crate::replay::controller_side`]).
    pub plant: Option<String>,
    /// When the flight started, on the wall clock (ns since the Unix epoch, as the monitor read
    /// it when it opened the log): a log's times are simulated time from 0, and this is where a
    /// reader finds the day and hour they began. None in a log written before it was kept.
    pub started_unix_ns: Option<u64>,
}

impl FlightInfo {
    /// This program's record of a flight.
    pub fn new(run_id: &str, mode: &str, seed: u64, config: String) -> Self {
        FlightInfo {
            version: crate::version::VERSION.into(),
            commit: crate::version::COMMIT.into(),
            run_id: run_id.into(),
            mode: mode.into(),
            seed,
            config,
            plant: None,
            started_unix_ns: None,
        }
    }

    /// The record of a flight that started at `unix_ns` on the wall clock.
    pub fn started_at(self, unix_ns: u64) -> Self {
        FlightInfo { started_unix_ns: Some(unix_ns), ..self }
    }

    /// The record of a flight whose plant was the program `plant` (`exec PATH ARGS`).
    pub fn with_plant(self, plant: Option<String>) -> Self {
        FlightInfo { plant, ..self }
    }

    pub fn to_entries(&self) -> BTreeMap<String, String> {
        [
            ("version", self.version.clone()),
            ("commit", self.commit.clone()),
            ("run_id", self.run_id.clone()),
            ("mode", self.mode.clone()),
            ("seed", self.seed.to_string()),
            ("config", self.config.clone()),
        ]
        .into_iter()
        .chain(self.plant.clone().map(|plant| ("plant", plant)))
        .chain(self.started_unix_ns.map(|ns| ("started_unix_ns", ns.to_string())))
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// The record of `log`: None when it has none (a log of a Kestrel before 0.1.0's replay),
    /// an error naming the entry that is missing or not what it should be.
    pub fn of(log: &FlightRecord) -> Result<Option<Self>, String> {
        let Some(entries) = log.metadata.get(FLIGHT_METADATA) else { return Ok(None) };
        let entry =
            |key: &str| entries.get(key).cloned().ok_or_else(|| format!("the metadata record {FLIGHT_METADATA:?} has no {key:?} entry"));
        let seed = entry("seed")?;
        Ok(Some(FlightInfo {
            version: entry("version")?,
            commit: entry("commit")?,
            run_id: entry("run_id")?,
            mode: entry("mode")?,
            seed: seed.parse().map_err(|_| format!("the metadata record {FLIGHT_METADATA:?} has seed {seed:?}, not a whole number"))?,
            config: entry("config")?,
            // A log of a Kestrel before plants of one's own, or of Kestrel's simulator: no entry.
            plant: entries.get("plant").cloned(),
            started_unix_ns: match entries.get("started_unix_ns") {
                None => None,
                Some(ns) => Some(
                    ns.parse()
                        .map_err(|_| format!("the metadata record {FLIGHT_METADATA:?} has started_unix_ns {ns:?}, not a whole number"))?,
                ),
            },
        }))
    }

    /// `0.1.0 (commit 0123…)`: the program that wrote the log, as [`crate::version::program`] names this one.
    pub fn program(&self) -> String {
        crate::version::describe(&self.version, &self.commit)
    }
}

/// What controller generation `generation` ran, in its log's [`controller_metadata`] record,
/// written when its first command is logged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControllerInfo {
    pub generation: u64,
    /// A built-in law's name (`dsmndobc`), or `exec PATH ARGS` for a program of one's own.
    pub program: String,
    /// Its setup (`controller-N.toml`): law, reference, nominal model and gains.
    pub setup: String,
}

impl ControllerInfo {
    pub fn to_entries(&self) -> BTreeMap<String, String> {
        [("generation", self.generation.to_string()), ("program", self.program.clone()), ("setup", self.setup.clone())]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect()
    }

    /// Every generation's record in `log`, in generation order.
    pub fn all(log: &FlightRecord) -> Result<Vec<Self>, String> {
        let mut all = Vec::new();
        for (name, entries) in &log.metadata {
            let Some(generation) = name.strip_prefix("kestrel.controller.") else { continue };
            let generation: u64 = generation.parse().map_err(|_| format!("a metadata record named {name:?}: not a generation"))?;
            let entry = |key: &str| entries.get(key).cloned().ok_or_else(|| format!("the metadata record {name:?} has no {key:?} entry"));
            all.push(ControllerInfo { generation, program: entry("program")?, setup: entry("setup")? });
        }
        all.sort_by_key(|c| c.generation);
        Ok(all)
    }
}
