//! The plots of one run (tracking, latency, misses, a window per event that changes what flies)
//! and the series and figures they are drawn from.

use std::path::Path;

use runtime::ledger::Stage;
use runtime::protocol::AckKind;

use super::run_dir::Run;
use crate::page::Figure;
use crate::plots::{percentile_points, PercentileSeries};
use crate::record::{PlotPoint, PLOT_POINTS};

/// At most [`PLOT_POINTS`] evenly spaced points of a series, for whole-run plots.
pub(super) fn decimated(series: &[PlotPoint]) -> Vec<PlotPoint> {
    let step = series.len().div_ceil(PLOT_POINTS).max(1);
    series.iter().step_by(step).copied().collect()
}

/// The distributions the latency plot draws: the loop's own that have samples (the monitor's
/// lag is not the loop's; lockstep has no wake-up lateness).
pub(super) fn loop_distributions(run: &Run, prefix: &str) -> Vec<PercentileSeries> {
    Stage::ALL
        .iter()
        .zip(&run.rebuilt.histograms)
        .filter(|(stage, h)| **stage != Stage::MonitorLag && !h.is_empty())
        .map(|(stage, h)| PercentileSeries { label: format!("{prefix}{}", stage.name()), points: percentile_points(h) })
        .collect()
}

/// Ticks either side of an event that its window shows.
const EVENT_WINDOW: u64 = 300;

/// Every plot of one run into `dir`; (file, caption) of each.
pub(super) fn run_plots(run: &Run, dir: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let title = run.title();
    let series = decimated(&run.rebuilt.series);
    let mut files = crate::plots::write_run_plots(dir, &series, &title)?;
    crate::plots::percentile_plot(
        &dir.join("latency.png"),
        &format!("{title}: latency percentile distribution"),
        &loop_distributions(run, ""),
    )?;
    files.push(("latency.png".into(), "latency percentile distribution of the deadline ledger".into()));
    let dt = run.rebuilt.dt;
    let r = &run.rebuilt;
    let explained = |k: &&u64| r.platform_miss_ticks.binary_search(k).is_ok() || r.host_miss_ticks.binary_search(k).is_ok();
    let runtime: Vec<f64> = r.miss_ticks.iter().filter(|k| !explained(k)).map(|k| *k as f64 * dt).collect();
    let platform: Vec<f64> = r.platform_miss_ticks.iter().map(|k| *k as f64 * dt).collect();
    let host: Vec<f64> = r.host_miss_ticks.iter().map(|k| *k as f64 * dt).collect();
    crate::plots::misses(&dir.join("misses.png"), &title, r.ticks as f64 * dt, &platform, &host, &runtime)?;
    files.push(("misses.png".into(), "misses over the flight".into()));
    // A window for each event that changes what flies (docs/architecture.md §7): a swap, a rollback,
    // a failover, the safe command, a parameter set (one window for its changes, which share their
    // tick); a scheduling or a refusal changes nothing.
    let changes_what_flies = |kind: u64| {
        AckKind::try_from(kind).is_ok_and(|k| {
            k == AckKind::Swapped || k.is_rollback() || k == AckKind::FailedOver || k == AckKind::SafeCommand || k == AckKind::ParameterSet
        })
    };
    let mut windowed: Vec<(u64, u64)> = Vec::new();
    for event in run.flight.events.iter().filter(|e| changes_what_flies(e.kind)) {
        if windowed.contains(&(event.tick, event.kind)) {
            continue;
        }
        windowed.push((event.tick, event.kind));
        let (from, to) = (event.tick.saturating_sub(EVENT_WINDOW), event.tick + EVENT_WINDOW);
        let window: Vec<PlotPoint> = run
            .rebuilt
            .series
            .iter()
            .filter(|p| ((p.t / dt).round() as u64) >= from && ((p.t / dt).round() as u64) <= to)
            .copied()
            .collect();
        let mut generations: Vec<crate::plots::GenerationCommands> = Vec::new();
        for c in run.flight.command.iter().filter(|c| c.header.tick >= from && c.header.tick <= to) {
            let point = (c.header.sim_time, c.thrusts.to_array());
            match generations.iter_mut().find(|(g, _)| *g == c.header.generation) {
                Some((_, points)) => points.push(point),
                None => generations.push((c.header.generation, vec![point])),
            }
        }
        generations.sort_by_key(|(g, _)| *g);
        // What flew: `sensors[k]` carries the thrusts applied over the step before it.
        let applied: Vec<(f64, [f64; 4])> = run
            .flight
            .sensors
            .iter()
            .filter(|s| s.header.tick > from && s.header.tick <= to + 1)
            .map(|s| (s.header.sim_time - dt, s.applied_thrusts.to_array()))
            .collect();
        let file = format!("event-{}-{}.png", event.tick, event.kind);
        let caption = format!(
            "tick {} ({:.3} s): {} (generation {}), ±{EVENT_WINDOW} ticks",
            event.tick, event.sim_time, event.name, event.generation
        );
        crate::plots::event_window(&dir.join(&file), &format!("{title}: {caption}"), event.sim_time, &applied, &generations, &window)?;
        files.push((file, caption));
    }
    Ok(files)
}

/// The plots of a page, each with its caption.
pub(super) fn page_figures(dir: &Path, plots: &[(String, String)]) -> Vec<Figure> {
    plots.iter().map(|(file, caption)| Figure { path: dir.join(file), caption: caption.clone() }).collect()
}
