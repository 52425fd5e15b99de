//! PNG figures of a run (plotters, docs/architecture.md §11): tracking as the paper's Figures 5-6 and
//! 8-9, the 3-D path (Figures 7, 10), the disturbance with its estimate (Figure 4), the latency
//! percentile distribution and the misses over a flight (docs/architecture.md §5), the window around
//! each swap or failover (docs/architecture.md §7), and two runs overlaid.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use crate::record::PlotPoint;

const CHANNELS: [&str; 4] = ["z (m)", "phi (rad)", "theta (rad)", "psi (rad)"];
const DISTURBANCES: [&str; 4] = ["d_z (m/s^2)", "d_phi (rad/s^2)", "d_theta (rad/s^2)", "d_psi (rad/s^2)"];

fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad)..(hi + pad)
}

/// One line of a panel plot: its name, colour, points and the value it draws of panel `i`.
pub struct Line<'a> {
    pub name: String,
    pub color: RGBColor,
    pub points: &'a [PlotPoint],
    pub value: &'a dyn Fn(&PlotPoint, usize) -> f64,
}

/// Four stacked panels, one per channel, each with every line over time.
pub fn panels(path: &Path, title: &str, labels: [&str; 4], lines: &[Line]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1200, 1400)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 24))?;
    let time = range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.t)));
    for (i, area) in root.split_evenly((4, 1)).iter().enumerate() {
        let y = range(lines.iter().flat_map(|l| l.points.iter().map(|p| (l.value)(p, i))));
        let mut chart =
            ChartBuilder::on(area).margin(10).x_label_area_size(35).y_label_area_size(80).build_cartesian_2d(time.clone(), y)?;
        chart.configure_mesh().x_desc("t (s)").y_desc(labels[i]).draw()?;
        for line in lines {
            let color = line.color;
            chart
                .draw_series(LineSeries::new(line.points.iter().map(|p| (p.t, (line.value)(p, i))).filter(|(_, v)| v.is_finite()), &color))?
                .label(line.name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    }
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The tracking panels (z, phi, theta, psi) of one run: reference and actual.
pub fn tracking(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    panels(
        path,
        &format!("{title}: reference and actual"),
        CHANNELS,
        &[
            Line { name: "reference".into(), color: BLACK, points: series, value: &|p, i| p.reference[i] },
            Line { name: "actual".into(), color: RED, points: series, value: &|p, i| p.actual[i] },
        ],
    )
}

/// Two runs' tracking overlaid: the first run's reference and both runs' actual values.
pub fn tracking_compare(
    path: &Path,
    title: &str,
    (name_a, a): (&str, &[PlotPoint]),
    (name_b, b): (&str, &[PlotPoint]),
) -> anyhow::Result<()> {
    panels(
        path,
        &format!("{title}: reference and both runs"),
        CHANNELS,
        &[
            Line { name: format!("reference ({name_a})"), color: BLACK, points: a, value: &|p, i| p.reference[i] },
            Line { name: name_a.to_string(), color: RED, points: a, value: &|p, i| p.actual[i] },
            Line { name: name_b.to_string(), color: BLUE, points: b, value: &|p, i| p.actual[i] },
        ],
    )
}

/// The disturbance and its estimate (Figure 4).
pub fn disturbance(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    panels(
        path,
        &format!("{title}: disturbance and its estimate"),
        DISTURBANCES,
        &[
            Line { name: "d (injected)".into(), color: BLACK, points: series, value: &|p, i| p.disturbance[i] },
            Line { name: "d_hat (observer)".into(), color: RED, points: series, value: &|p, i| p.estimate[i] },
        ],
    )
}

fn path_3d(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let all = |axis: usize| series.iter().flat_map(move |p| [p.position[axis], p.position_reference[axis]]);
    let mut chart = ChartBuilder::on(&root).caption(title, ("sans-serif", 24)).margin(20).build_cartesian_3d(
        range(all(0)),
        range(all(2)),
        range(all(1)),
    )?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.6;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().draw()?;
    chart
        .draw_series(LineSeries::new(
            series.iter().map(|p| (p.position_reference[0], p.position_reference[2], p.position_reference[1])),
            &BLACK,
        ))?
        .label("reference")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    chart
        .draw_series(LineSeries::new(series.iter().map(|p| (p.position[0], p.position[2], p.position[1])), &RED))?
        .label("actual (x, z up, y)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Write `tracking.png`, `path3d.png` and `disturbance.png` into `dir`; returns the file names.
pub fn write_run_plots(dir: &Path, series: &[PlotPoint], title: &str) -> anyhow::Result<Vec<String>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the plot folder {}", dir.display()))?;
    tracking(&dir.join("tracking.png"), title, series)?;
    path_3d(&dir.join("path3d.png"), &format!("{title}: 3-D path"), series)?;
    disturbance(&dir.join("disturbance.png"), title, series)?;
    Ok(vec!["tracking.png".into(), "path3d.png".into(), "disturbance.png".into()])
}

/// One distribution of a percentile plot: its label and its (percentile, µs) points.
pub struct PercentileSeries {
    pub label: String,
    /// (percentile in [0, 1), latency µs), increasing in percentile.
    pub points: Vec<(f64, f64)>,
}

/// The (percentile, µs) points of an HDR histogram of ns values, as HdrHistogram's plotter
/// samples them: quantile iteration, 5 ticks per half distance, up to the largest value.
pub fn percentile_points(histogram: &hdrhistogram::Histogram<u64>) -> Vec<(f64, f64)> {
    let mut points: Vec<(f64, f64)> = histogram
        .iter_quantiles(5)
        .map(|v| (v.quantile_iterated_to(), histogram.highest_equivalent(v.value_iterated_to()) as f64 / 1000.0))
        .filter(|(q, _)| *q < 1.0)
        .collect();
    // The maximum, at the last percentile the count can resolve (1 - 1/count).
    if !histogram.is_empty() {
        let last = 1.0 - 1.0 / histogram.len() as f64;
        points.push((last.max(points.last().map_or(0.0, |p| p.0)), histogram.max() as f64 / 1000.0));
    }
    points
}

/// A percentile plot as HdrHistogram's plotter draws it (docs/architecture.md §5): latency against
/// 1/(1 - percentile) on a logarithmic x axis labelled in percentiles. The latency axis is
/// logarithmic too (HdrHistogram's is linear), so that a median of tens of µs stays readable
/// beside a host preemption of milliseconds; nothing is trimmed.
pub fn percentile_plot(path: &Path, title: &str, series: &[PercentileSeries]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let x_max = series.iter().flat_map(|s| s.points.iter().map(|(q, _)| 1.0 / (1.0 - q))).fold(10.0f64, f64::max).max(10.0);
    let values = || series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let y_max = values().fold(1.0f64, f64::max) * 1.2;
    let y_min = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min).min(y_max / 10.0) * 0.8;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d((1.0f64..x_max).log_scale(), (y_min..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency (µs)")
        .x_label_formatter(&|x| {
            let percentile = 100.0 * (1.0 - 1.0 / x);
            if percentile < 99.0 {
                format!("{percentile:.0}%")
            } else {
                let digits = (-(1.0 - percentile / 100.0).log10()).round() as usize;
                format!("{percentile:.*}%", digits.saturating_sub(2))
            }
        })
        .draw()?;
    let colours = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK, RGBColor(255, 140, 0), RGBColor(128, 0, 128)];
    for (i, s) in series.iter().enumerate() {
        let colour = colours[i % colours.len()];
        chart
            .draw_series(LineSeries::new(s.points.iter().map(|(q, v)| (1.0 / (1.0 - q), *v)), colour.stroke_width(2)))?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart.configure_series_labels().position(SeriesLabelPosition::UpperLeft).background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Misses over the flight: cumulative platform and runtime misses against simulated time.
pub fn misses(path: &Path, title: &str, duration: f64, platform: &[f64], runtime: &[f64]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let top = (platform.len().max(runtime.len()).max(1) as f64) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{title}: misses ({} platform, {} runtime)", platform.len(), runtime.len()), ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..duration.max(1e-3), 0.0..top)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("misses so far").draw()?;
    for (name, times, color) in [("platform misses", platform, BLUE), ("runtime misses", runtime, RED)] {
        // A step up at every miss.
        let mut points = vec![(0.0, 0.0)];
        for (n, t) in times.iter().enumerate() {
            points.push((*t, n as f64));
            points.push((*t, n as f64 + 1.0));
        }
        points.push((duration, times.len() as f64));
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(times.iter().enumerate().map(|(n, t)| Circle::new((*t, n as f64 + 1.0), 3, color.filled())))?;
    }
    chart.configure_series_labels().position(SeriesLabelPosition::UpperLeft).background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The commands of one generation in an event window: (t, T1..T4).
pub type GenerationCommands = (u64, Vec<(f64, [f64; 4])>);

/// The window around a swap or failover at `event_time`: each generation's commanded thrusts
/// (one panel per generation) and the tracking error before and after.
pub fn event_window(
    path: &Path,
    title: &str,
    event_time: f64,
    commands: &[GenerationCommands],
    series: &[PlotPoint],
) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1200, 400 * (commands.len() + 1) as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 24))?;
    let time = range(series.iter().map(|p| p.t).chain(commands.iter().flat_map(|(_, c)| c.iter().map(|(t, _)| *t))));
    let areas = root.split_evenly((commands.len() + 1, 1));
    let marker = |y: &std::ops::Range<f64>| PathElement::new([(event_time, y.start), (event_time, y.end)], BLACK.stroke_width(1));
    for ((generation, points), area) in commands.iter().zip(&areas) {
        let y = range(points.iter().flat_map(|(_, t)| t.iter().copied()));
        let mut chart =
            ChartBuilder::on(area).margin(10).x_label_area_size(35).y_label_area_size(80).build_cartesian_2d(time.clone(), y.clone())?;
        chart.configure_mesh().x_desc("t (s)").y_desc(format!("generation {generation} thrust (N)")).draw()?;
        for rotor in 0..4 {
            let color = Palette99::pick(rotor).to_rgba();
            chart
                .draw_series(LineSeries::new(points.iter().map(|(t, th)| (*t, th[rotor])), color))?
                .label(format!("T{}", rotor + 1))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
        }
        chart.draw_series(std::iter::once(marker(&y)))?;
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    }
    let area = areas.last().expect("one area for the tracking error");
    let error_z = |p: &PlotPoint| p.reference[0] - p.actual[0];
    let error_position = |p: &PlotPoint| (0..3).map(|a| (p.position_reference[a] - p.position[a]).powi(2)).sum::<f64>().sqrt();
    let y = range(series.iter().flat_map(|p| [error_z(p), error_position(p)]));
    let mut chart = ChartBuilder::on(area).margin(10).x_label_area_size(35).y_label_area_size(80).build_cartesian_2d(time, y.clone())?;
    chart.configure_mesh().x_desc("t (s)").y_desc("tracking error (m)").draw()?;
    for (name, color, f) in [("e_z", RED, &error_z as &dyn Fn(&PlotPoint) -> f64), ("3-D position error", BLUE, &error_position)] {
        chart
            .draw_series(LineSeries::new(series.iter().map(|p| (p.t, f(p))).filter(|(_, v)| v.is_finite()), &color))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
    }
    chart.draw_series(std::iter::once(marker(&y)))?;
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
