//! The plant's own flags, as the supervisor passes them and the plant reads them: its
//! scheduled switches, its standby, the recording it plays, its pauses.

use serde::{Deserialize, Serialize};

/// A switch the plant knows before it starts the clock (`kestrel fly --swap-at`): exact in
/// every mode, since no message has to race the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScheduledSwitch {
    /// The shadow's generation.
    pub generation: u64,
    /// Its switch tick.
    pub tick: u64,
}

/// The plant's own flags: its scheduled switches and its standby, or the recording it plays.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlantArgs {
    /// `--switch GENERATION:TICK`, repeatable.
    pub switches: Vec<ScheduledSwitch>,
    /// `--standby-generation N`.
    pub standby: Option<u64>,
    /// `--play LOG --play-ticks N`: publish the first N ticks of truth and sensors of a flight
    /// log instead of simulating (`kestrel replay --open-loop --exec`).
    pub play: Option<Play>,
    /// `--pause-every N`: pause before tick 0 and every N ticks, each time until the
    /// supervisor's `Resume` (`kestrel bench`'s interleaved slices, docs/architecture.md §5).
    pub pause_every: Option<u64>,
    /// `--paced on`: a lockstep clock that goes no faster than real time (a flight watched
    /// live, `kestrel fly --mode lockstep --live`); realtime is paced by definition.
    pub paced: bool,
}

/// A recording a plant or an observer plays instead of computing: what a controller of one's
/// own is driven with in `kestrel replay --open-loop --exec`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Play {
    /// The flight log.
    pub log: std::path::PathBuf,
    /// Its first ticks that are played.
    pub ticks: u64,
}

impl PlantArgs {
    /// The flags as the supervisor passes them.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        for switch in &self.switches {
            args.extend(["--switch".to_string(), format!("{}:{}", switch.generation, switch.tick)]);
        }
        if let Some(standby) = self.standby {
            args.extend(["--standby-generation".to_string(), standby.to_string()]);
        }
        if let Some(play) = &self.play {
            args.extend(["--play".to_string(), play.log.display().to_string(), "--play-ticks".to_string(), play.ticks.to_string()]);
        }
        if let Some(every) = self.pause_every {
            args.extend(["--pause-every".to_string(), every.to_string()]);
        }
        if self.paced {
            args.extend(["--paced".to_string(), "on".to_string()]);
        }
        args
    }

    /// Read what [`PlantArgs::to_args`] wrote.
    pub fn parse(args: &[String]) -> Result<Self, String> {
        let mut plant = PlantArgs::default();
        let mut args = args.iter();
        while let Some(flag) = args.next() {
            let value = args.next().ok_or_else(|| format!("the plant's {flag} needs a value"))?;
            match flag.as_str() {
                "--switch" => {
                    let parsed = value.split_once(':').and_then(|(g, t)| Some((g.parse().ok()?, t.parse().ok()?)));
                    let (generation, tick) = parsed.ok_or_else(|| format!("--switch {value:?}: expected GENERATION:TICK"))?;
                    plant.switches.push(ScheduledSwitch { generation, tick });
                }
                "--standby-generation" => {
                    plant.standby = Some(value.parse().map_err(|_| format!("--standby-generation {value:?}: expected a generation"))?)
                }
                "--play" => plant.play = Some(Play { log: value.into(), ticks: plant.play.map_or(0, |p| p.ticks) }),
                "--play-ticks" => {
                    let ticks = value.parse().map_err(|_| format!("--play-ticks {value:?}: expected a number of ticks"))?;
                    let log = plant.play.take().map(|p| p.log).ok_or("--play-ticks follows --play LOG")?;
                    plant.play = Some(Play { log, ticks });
                }
                "--pause-every" => {
                    let every = value.parse().ok().filter(|&n: &u64| n > 0);
                    plant.pause_every = Some(every.ok_or_else(|| format!("--pause-every {value:?}: expected a number of ticks > 0"))?);
                }
                "--paced" if value == "on" => plant.paced = true,
                other => return Err(format!("unexpected argument {other:?} for the plant")),
            }
        }
        Ok(plant)
    }
}
