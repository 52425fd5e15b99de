//! Per-tick records of one in-process run: the trajectory CSV of `kestrel sim --trajectory`,
//! the flight log of `kestrel sim --flight-log` (docs/architecture.md §11) and the decimated series its
//! plots draw.

use std::fs::File;
use std::path::Path;

use anyhow::Context;
use controller::wire::{CommandMessage, Estimate, Sensors};
use graph::channels::Truth;
use graph::flight_log::{FlightInfo, FlightLog, Source, FLIGHT_METADATA};
use graph::{trajectory, Config, TickRecord};
use runtime::wire::Header;

/// Most points a plotted series keeps (longer runs are decimated).
pub const PLOT_POINTS: usize = 20_000;

/// One plotted tick.
#[derive(Debug, Clone, Copy)]
pub struct PlotPoint {
    pub t: f64,
    /// z, phi, theta, psi references and actual values.
    pub reference: [f64; 4],
    pub actual: [f64; 4],
    pub position: [f64; 3],
    pub position_reference: [f64; 3],
    /// d and d_hat for z, phi, theta, psi.
    pub disturbance: [f64; 4],
    pub estimate: [f64; 4],
}

pub struct Recorder {
    csv: Option<csv::Writer<File>>,
    flight_log: Option<FlightLog>,
    /// The shared state of the command applied over the previous step, as the plant carries it
    /// in `sensors` (zero before the first command, as the plant's).
    applied_filter_state: [f64; 4],
    plot: bool,
    decimation: u64,
    thrust_max: f64,
    pub series: Vec<PlotPoint>,
}

impl Recorder {
    /// Fail early, before any run, when `path` cannot be created.
    pub fn check_writable(path: &Path) -> anyhow::Result<()> {
        File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }

    pub fn new(csv: Option<&Path>, flight_log: Option<&Path>, plot: bool, config: &Config) -> anyhow::Result<Self> {
        let csv = match csv {
            Some(path) => Some(trajectory::create(path).with_context(|| format!("cannot write {}", path.display()))?),
            None => None,
        };
        let ticks = config.scenario().ticks(config.plant.dt);
        let flight_log = match flight_log {
            Some(path) => {
                let mut log = FlightLog::create(path, Source::InProcess)?;
                log.set_vehicle(config.vehicle.arm_length);
                let info = FlightInfo::new("sim", "inprocess", config.seed, config.to_toml());
                log.metadata(FLIGHT_METADATA, info.to_entries());
                Some(log)
            }
            None => None,
        };
        Ok(Self {
            csv,
            flight_log,
            applied_filter_state: [0.0; 4],
            plot,
            decimation: (ticks / PLOT_POINTS as u64).max(1),
            thrust_max: config.vehicle.thrust_max,
            series: Vec::new(),
        })
    }

    pub fn record(&mut self, tick: &TickRecord) {
        if let Some(csv) = &mut self.csv {
            // Write errors surface at `finish` through the BufWriter's flush.
            let _ = write_row(csv, tick, self.thrust_max);
        }
        if let Some(log) = &mut self.flight_log {
            self.applied_filter_state = log_tick(log, tick, self.applied_filter_state);
        }
        if self.plot && tick.sample.tick.is_multiple_of(self.decimation) {
            let s = tick.sample;
            let c = tick.command;
            let d = &s.disturbance;
            self.series.push(PlotPoint {
                t: s.time,
                reference: [c.position_reference[2], c.attitude_reference[0], c.attitude_reference[1], c.yaw_reference],
                actual: [s.truth.position.z, s.truth.attitude.x, s.truth.attitude.y, s.truth.attitude.z],
                position: [s.truth.position.x, s.truth.position.y, s.truth.position.z],
                position_reference: c.position_reference,
                disturbance: [d.translational.z, d.angular.x, d.angular.y, d.angular.z],
                estimate: *tick.estimate,
            });
        }
    }

    pub fn finish(&mut self) -> anyhow::Result<()> {
        if let Some(csv) = &mut self.csv {
            csv.flush().context("cannot finish writing the trajectory")?;
        }
        if let Some(log) = self.flight_log.take() {
            log.finish()?;
        }
        Ok(())
    }
}

/// One in-process tick as the four Kestrel channels would carry it; returns the command's
/// shared state (the next tick's `applied_filter_state`). There is no clock: the publish time
/// is the CLOCK_MONOTONIC stamp of the moment the tick was recorded.
fn log_tick(log: &mut FlightLog, tick: &TickRecord, applied_filter_state: [f64; 4]) -> [f64; 4] {
    let s = tick.sample;
    let header = Header {
        tick: s.tick,
        sim_time: s.time,
        generation: runtime::pipeline::FIRST_GENERATION,
        publish_ns: runtime::clock::monotonic_ns(),
        ..Header::default()
    };
    log.sensors(&header, &Sensors { measured: s.measured.to_array(), applied_thrusts: s.applied_thrusts, applied_filter_state });
    log.truth(&header, &Truth::of(s));
    log.estimate(&header, &Estimate { disturbance: *tick.estimate });
    let command = CommandMessage::from_command(tick.command, tick.shared);
    // Before the command: in process the command is the tick's last message and ends a chunk.
    log.reference(s.time, header.publish_ns, &command.position_reference, command.yaw_reference);
    log.command(&header, &command);
    command.filter_state
}

/// One row of the trajectory CSV for an in-process tick: the plant applies the command's
/// thrusts after its own clamp.
fn write_row(out: &mut csv::Writer<File>, tick: &TickRecord, thrust_max: f64) -> csv::Result<()> {
    let s = tick.sample;
    let (applied, _) = plant::clamp_thrusts(&tick.command.thrusts, thrust_max);
    let disturbance = s.disturbance.to_array();
    trajectory::write_row(
        out,
        &trajectory::Row {
            time: s.time,
            command: tick.command,
            truth: &s.truth,
            measured: &s.measured,
            disturbance: &disturbance,
            estimate: tick.estimate,
            applied: &applied,
            ground_effect: s.ground_effect,
            touched_down: s.on_ground,
        },
    )
}
