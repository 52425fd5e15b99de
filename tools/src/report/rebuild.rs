//! The figures of a run recomputed from its flight log ([`rebuild`]): tracking, the deadline
//! ledger, the misses by kind and the truth digest, in the layouts `rebuilt.json` writes.

use std::collections::HashMap;

use graph::flight_log::FlightRecord;
use graph::messages as pb;
use graph::metrics::{TrackedErrors, TrackingMetrics};
use hdrhistogram::Histogram;
use plant::{Digest, State, TruthRecord};
use runtime::ledger::{histogram, LedgerSummary, Stage};
use serde::{Deserialize, Serialize};

use crate::record::PlotPoint;

/// The figures of a run as recomputed from its flight log, under the names `report.json` gives
/// them in its `monitor` section.
#[derive(Debug, Clone)]
pub struct Rebuilt {
    pub ticks: u64,
    pub tracking: TrackingMetrics,
    pub histograms: Vec<Histogram<u64>>,
    pub miss_ticks: Vec<u64>,
    pub platform_miss_ticks: Vec<u64>,
    /// Misses the host explains (docs/architecture.md §5).
    pub host_miss_ticks: Vec<u64>,
    pub truth_digest: String,
    /// Every tick with its truth: references of the applied command, truth, d and d_hat.
    pub series: Vec<PlotPoint>,
    /// Simulated seconds per tick.
    pub dt: f64,
}

/// The figures of a run as rebuilt from its flight log, under the names and in the layout of
/// the monitor's report (`report.json`'s `monitor`), so that the two compare field by field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RebuiltFigures {
    pub ticks: u64,
    pub tracking_rms: TrackedErrors,
    pub tracking_max: TrackedErrors,
    pub saturation: f64,
    pub ledger: LedgerSummary,
    pub misses: u64,
    pub platform_misses: u64,
    #[serde(default)]
    pub host_misses: u64,
    pub runtime_misses: u64,
    pub miss_ticks: Vec<u64>,
    pub truth_digest: String,
    /// Set when the flight log is partial: the figures are of the ticks it holds only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partial: Option<PartialFigures>,
}

/// Where a partial flight log ends, in `rebuilt.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialFigures {
    /// The last tick the log holds.
    pub last_tick: Option<u64>,
    /// The byte offset at which its readable part ends.
    pub offset: u64,
    pub why: String,
}

/// Recompute a run's figures from its flight log, tick by tick in the monitor's order: the
/// command scored at tick k is the applied generation's command[k], or on a miss the command
/// applied before (the plant held it).
pub fn rebuild(flight: &FlightRecord) -> Rebuilt {
    let truth: HashMap<u64, &pb::Truth> = flight.truth.iter().map(|t| (t.header.tick, t)).collect();
    let estimate: HashMap<u64, [f64; 4]> = flight.estimate.iter().map(|e| (e.header.tick, e.to_array())).collect();
    let commands: HashMap<(u64, u64), &pb::Command> = flight.command.iter().map(|c| ((c.header.tick, c.header.generation), c)).collect();
    let mut tracking = TrackingMetrics::default();
    let mut histograms: Vec<Histogram<u64>> = Stage::ALL.iter().map(|_| histogram()).collect();
    let mut miss_ticks = Vec::new();
    let mut platform_miss_ticks = Vec::new();
    let mut host_miss_ticks = Vec::new();
    let mut series = Vec::with_capacity(flight.ledger.len());
    let mut applied: Option<controller::Command> = None;
    let mut applied_generation: Option<u64> = None;
    for row in &flight.ledger {
        let k = row.tick;
        for (h, value) in histograms.iter_mut().zip(row.latency_ns.to_array()) {
            if value != 0 {
                h.saturating_record(value);
            }
        }
        if row.missed {
            miss_ticks.push(k);
            if row.platform_miss {
                platform_miss_ticks.push(k);
            } else if row.host_miss {
                host_miss_ticks.push(k);
            }
        } else {
            let this = row.applied_generation.and_then(|g| commands.get(&(k, g))).map(|c| c.to_command());
            applied = this.or(applied);
            applied_generation = row.applied_generation.or(applied_generation);
        }
        let Some(truth) = truth.get(&k) else { continue };
        let state = State::from_array(&truth.state.to_array());
        if row.tracked {
            if let Some(command) = &applied {
                tracking.record(&state, command);
            }
        }
        let unknown = controller::Command {
            position_reference: [f64::NAN; 3],
            yaw_reference: f64::NAN,
            attitude_reference: [f64::NAN; 2],
            ..controller::Command::default()
        };
        // The plot's reference is the one being tracked at this tick: on a miss, the reference
        // of the active generation's command of this tick if it came late (the plant held the
        // previous command, whose reference stood still), or none, a gap in the plot, rather
        // than the held command's frozen reference, which drew a tracking error that never was.
        let command = if row.missed {
            applied_generation.and_then(|g| commands.get(&(k, g))).map(|c| c.to_command()).unwrap_or(unknown)
        } else {
            applied.unwrap_or(unknown)
        };
        let d = truth.disturbance_array();
        series.push(PlotPoint {
            t: truth.header.sim_time,
            reference: [command.position_reference[2], command.attitude_reference[0], command.attitude_reference[1], command.yaw_reference],
            actual: [state.position.z, state.attitude.x, state.attitude.y, state.attitude.z],
            position: [state.position.x, state.position.y, state.position.z],
            position_reference: command.position_reference,
            disturbance: [d[2], d[3], d[4], d[5]],
            estimate: estimate.get(&k).copied().unwrap_or([f64::NAN; 4]),
        });
    }
    // The plant's own digest, over the same records.
    let mut digest = Digest::new();
    for t in &flight.truth {
        digest.record_truth(&TruthRecord {
            tick: t.header.tick,
            time: t.header.sim_time,
            state: t.state.to_array(),
            disturbance: t.disturbance_array(),
            ground_effect: t.ground_effect,
            on_ground: t.on_ground,
        });
    }
    let dt = flight.truth.iter().find(|t| t.header.tick > 0).map_or(0.001, |t| t.header.sim_time / t.header.tick as f64);
    Rebuilt {
        ticks: flight.ledger.len() as u64,
        tracking,
        histograms,
        miss_ticks,
        platform_miss_ticks,
        host_miss_ticks,
        truth_digest: digest.hex(),
        series,
        dt,
    }
}
