//! Per-tick records of one run: the trajectory CSV of `kestrel sim --trajectory` and the
//! decimated series its plots draw.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::Context;
use runtime::{Config, TickRecord};

/// The CSV header of a trajectory (the same columns for every execution mode).
pub const TRAJECTORY_HEADER: &str = "t,x_d,y_d,z_d,phi_d,theta_d,psi_d,x,y,z,vx,vy,vz,phi,theta,psi,phidot,thetadot,psidot,\
x_m,y_m,z_m,phi_m,theta_m,psi_m,d_x,d_y,d_z,d_phi,d_theta,d_psi,dhat_z,dhat_phi,dhat_theta,dhat_psi,T1,T2,T3,T4,ground_effect";

/// Most points a plotted series keeps (longer runs are decimated).
const PLOT_POINTS: usize = 20_000;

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
    csv: Option<BufWriter<File>>,
    plot: bool,
    decimation: u64,
    thrust_max: f64,
    pub series: Vec<PlotPoint>,
}

impl Recorder {
    /// Fail early, before any run, when `path` cannot be created.
    pub fn check_writable(path: &Path) -> anyhow::Result<()> {
        File::create(path).with_context(|| format!("cannot write --trajectory {}", path.display()))?;
        Ok(())
    }

    pub fn new(csv: Option<&Path>, plot: bool, config: &Config) -> anyhow::Result<Self> {
        let csv = match csv {
            Some(path) => {
                let mut file = BufWriter::new(File::create(path).with_context(|| format!("cannot write {}", path.display()))?);
                writeln!(file, "{TRAJECTORY_HEADER}")?;
                Some(file)
            }
            None => None,
        };
        let ticks = runtime::Scenario::resolve(config).ticks(config.plant.dt);
        Ok(Self {
            csv,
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
        if self.plot && tick.sample.tick % self.decimation == 0 {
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
        Ok(())
    }
}

/// One row of [`TRAJECTORY_HEADER`]: every value at time t, full precision.
pub fn write_row(out: &mut impl Write, tick: &TickRecord, thrust_max: f64) -> std::io::Result<()> {
    let s = tick.sample;
    let c = tick.command;
    let (applied, _) = plant::clamp_thrusts(&c.thrusts, thrust_max);
    let d = &s.disturbance;
    let mut values: Vec<f64> = Vec::with_capacity(40);
    values.push(s.time);
    values.extend_from_slice(&c.position_reference);
    values.extend_from_slice(&c.attitude_reference);
    values.push(c.yaw_reference);
    values.extend_from_slice(&s.truth.to_array());
    values.extend_from_slice(s.measured.position.as_slice());
    values.extend_from_slice(s.measured.attitude.as_slice());
    values.extend_from_slice(d.translational.as_slice());
    values.extend_from_slice(d.angular.as_slice());
    values.extend_from_slice(tick.estimate);
    values.extend_from_slice(&applied);
    values.push(s.ground_effect);
    let mut first = true;
    for v in values {
        if !first {
            out.write_all(b",")?;
        }
        first = false;
        write!(out, "{v}")?;
    }
    out.write_all(b"\n")
}
