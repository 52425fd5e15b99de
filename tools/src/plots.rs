//! PNG figures of a run (plotters, docs/architecture.md §11): tracking as the paper's Figures 5-6 and
//! 8-9 with the tracking error beside it, the 3-D path (Figures 7, 10), the disturbance with its
//! estimate (Figure 4), the latency percentile distribution and the misses over a flight
//! (docs/architecture.md §5), the window around each swap or failover (docs/architecture.md §7),
//! and several runs overlaid (two runs of `kestrel report --compare`, the three controllers of
//! `kestrel sim --controller all --plot`).
//!
//! Every figure's legend is a strip above its panels, never over the data, and the text is drawn
//! with the font bundled in `tools/fonts` (the system font's rasteriser dropped glyphs that reach
//! left of their origin, such as "j").

use std::path::Path;
use std::sync::Once;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::record::PlotPoint;

const CHANNELS: [&str; 4] = ["z (m)", "phi (rad)", "theta (rad)", "psi (rad)"];
const ERRORS: [&str; 4] = ["e_z (m)", "e_phi (rad)", "e_theta (rad)", "e_psi (rad)"];
const DISTURBANCES: [&str; 4] = ["d_z (m/s^2)", "d_phi (rad/s^2)", "d_theta (rad/s^2)", "d_psi (rad/s^2)"];
const ESTIMATE_ERRORS: [&str; 4] = ["d_hat_z - d_z (m/s^2)", "d_hat_phi - d_phi", "d_hat_theta - d_theta", "d_hat_psi - d_psi"];
/// The colours of overlaid runs, in order (black is the reference's).
const RUN_COLOURS: [RGBColor; 6] =
    [RGBColor(214, 39, 40), RGBColor(31, 119, 180), RGBColor(44, 160, 44), RGBColor(255, 127, 14), RGBColor(148, 103, 189), CYAN];

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// The bundled font as plotters' "sans-serif", registered once.
fn register_font() {
    static FONT: Once = Once::new();
    FONT.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, include_bytes!("../fonts/DejaVuSans.ttf"))
            .unwrap_or_else(|_| panic!("the bundled font tools/fonts/DejaVuSans.ttf is a TrueType font"));
    });
}

/// A white canvas of `size` pixels for the PNG at `path`, with the bundled font registered.
fn canvas(path: &Path, size: (u32, u32)) -> anyhow::Result<Area<'_>> {
    register_font();
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    Ok(root)
}

fn finish(root: Area, path: &Path) -> anyhow::Result<()> {
    root.present().with_context(|| format!("cannot write {}", path.display()))
}

fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad)..(hi + pad)
}

/// An axis label without a fraction when the axis counts (misses, ticks).
fn whole(v: &f64) -> String {
    format!("{v:.0}")
}

/// The figure's title and a legend strip above its panels (wrapped into rows as the names
/// need); returns the area left for the panels.
fn titled_with_legend<'a>(root: &Area<'a>, title: &str, entries: &[(String, RGBColor)]) -> anyhow::Result<Area<'a>> {
    let root = root.titled(title, ("sans-serif", 24))?;
    if entries.is_empty() {
        return Ok(root);
    }
    let font = TextStyle::from(("sans-serif", 17).into_font());
    let width = root.dim_in_pixel().0 as i32;
    let (swatch, gap, row_height) = (28, 26, 24);
    let mut placed = Vec::new();
    let (mut x, mut row) = (20, 0);
    for (name, colour) in entries {
        let text = root.estimate_text_size(name, &font)?.0 as i32;
        if x + swatch + 6 + text > width - 20 && x > 20 {
            (x, row) = (20, row + 1);
        }
        placed.push((x, row, name, *colour));
        x += swatch + 6 + text + gap;
    }
    let (strip, rest) = root.split_vertically(((row + 1) * row_height + 8) as u32);
    for (x, row, name, colour) in placed {
        let y = row * row_height + row_height / 2;
        strip.draw(&PathElement::new([(x, y), (x + swatch, y)], colour.stroke_width(3)))?;
        strip.draw(&Text::new(name.clone(), (x + swatch + 6, y - 9), font.clone()))?;
    }
    Ok(rest)
}

/// One line of a panel plot: its name, colour, points and the value it draws of panel `i`.
pub struct Line<'a> {
    pub name: String,
    pub color: RGBColor,
    pub points: &'a [PlotPoint],
    pub value: &'a dyn Fn(&PlotPoint, usize) -> f64,
}

/// Four stacked panels, one per channel, each with every line over time; the lines are drawn
/// in order, so the last one lies on top.
pub fn panels(path: &Path, title: &str, labels: [&str; 4], lines: &[Line]) -> anyhow::Result<()> {
    let root = canvas(path, (1200, 1400))?;
    let legend: Vec<(String, RGBColor)> = lines.iter().map(|l| (l.name.clone(), l.color)).collect();
    let area = titled_with_legend(&root, title, &legend)?;
    let time = range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.t)));
    for (i, panel) in area.split_evenly((4, 1)).iter().enumerate() {
        let y = range(lines.iter().flat_map(|l| l.points.iter().map(|p| (l.value)(p, i))));
        let mut chart =
            ChartBuilder::on(panel).margin(10).x_label_area_size(35).y_label_area_size(90).build_cartesian_2d(time.clone(), y)?;
        chart.configure_mesh().x_desc("t (s)").y_desc(labels[i]).draw()?;
        for line in lines {
            let points = line.points.iter().map(|p| (p.t, (line.value)(p, i))).filter(|(_, v)| v.is_finite());
            chart.draw_series(LineSeries::new(points, line.color))?;
        }
    }
    finish(root, path)
}

/// The tracking panels (z, phi, theta, psi) of one run: the actual values, and the reference
/// drawn over them so that it never hides under the trace.
pub fn tracking(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    tracking_overlay(path, &format!("{title}: reference and actual"), &[("actual".into(), series)])
}

/// The tracking error actual - reference of z, phi, theta and psi, where a hover's millimetres
/// are visible (on the tracking plot they sit under ticks of 2.0002).
pub fn tracking_error(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let lines: Vec<Line> = runs
        .iter()
        .zip(RUN_COLOURS.iter().cycle())
        .map(|((name, points), colour)| Line { name: name.clone(), color: *colour, points, value: &|p, i| p.actual[i] - p.reference[i] })
        .collect();
    panels(path, title, ERRORS, &lines)
}

/// Runs' tracking overlaid: each run's actual values, then the first run's reference on top.
pub fn tracking_overlay(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let Some((_, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", path.display()) };
    let mut lines: Vec<Line> = runs
        .iter()
        .zip(RUN_COLOURS.iter().cycle())
        .map(|((name, points), colour)| Line { name: name.clone(), color: *colour, points, value: &|p, i| p.actual[i] })
        .collect();
    let reference = if runs.len() > 1 { format!("reference ({})", runs[0].0) } else { "reference".into() };
    lines.push(Line { name: reference, color: BLACK, points: first, value: &|p, i| p.reference[i] });
    panels(path, title, CHANNELS, &lines)
}

/// Two runs' tracking overlaid: the first run's reference and both runs' actual values.
pub fn tracking_compare(
    path: &Path,
    title: &str,
    (name_a, a): (&str, &[PlotPoint]),
    (name_b, b): (&str, &[PlotPoint]),
) -> anyhow::Result<()> {
    tracking_overlay(path, &format!("{title}: reference and both runs"), &[(name_a.to_string(), a), (name_b.to_string(), b)])
}

/// The disturbance and its estimate (Figure 4).
pub fn disturbance(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    panels(
        path,
        &format!("{title}: disturbance and its estimate"),
        DISTURBANCES,
        &[
            Line { name: "d (injected)".into(), color: BLACK, points: series, value: &|p, i| p.disturbance[i] },
            Line { name: "d_hat (observer)".into(), color: RUN_COLOURS[0], points: series, value: &|p, i| p.estimate[i] },
        ],
    )
}

/// Several runs' observer error d_hat - d (each against the disturbance its own flight met).
pub fn estimate_error(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let lines: Vec<Line> = runs
        .iter()
        .zip(RUN_COLOURS.iter().cycle())
        .map(|((name, points), colour)| Line {
            name: name.clone(),
            color: *colour,
            points,
            value: &|p, i| p.estimate[i] - p.disturbance[i],
        })
        .collect();
    panels(path, title, ESTIMATE_ERRORS, &lines)
}

/// The 3-D path of each run and the first run's reference, in a cube: every axis spans the
/// same length, so a hover's millimetre of z is drawn as the millimetre it is and not stretched
/// into a wall beside centimetres of x and y. Axis titles at the axes' ends.
pub fn path_3d(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let Some((_, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", path.display()) };
    let root = canvas(path, (1000, 950))?;
    let mut legend: Vec<(String, RGBColor)> = runs.iter().zip(RUN_COLOURS.iter().cycle()).map(|((n, _), c)| (n.clone(), *c)).collect();
    legend.push((if runs.len() > 1 { format!("reference ({})", runs[0].0) } else { "reference".into() }, BLACK));
    let area = titled_with_legend(&root, title, &legend)?;
    let points = || runs.iter().flat_map(|(_, s)| s.iter()).flat_map(|p| [p.position, p.position_reference]);
    let ranges: Vec<std::ops::Range<f64>> = (0..3).map(|axis| range(points().map(|p| p[axis]))).collect();
    let span = ranges.iter().map(|r| r.end - r.start).fold(0.0, f64::max);
    let cube = |r: &std::ops::Range<f64>| {
        let centre = 0.5 * (r.start + r.end);
        (centre - 0.5 * span)..(centre + 0.5 * span)
    };
    let (x, y, z) = (cube(&ranges[0]), cube(&ranges[1]), cube(&ranges[2]));
    // plotters' 3-D y axis points up: it carries z.
    let mut chart = ChartBuilder::on(&area).margin(30).build_cartesian_3d(x.clone(), z.clone(), y.clone())?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.6;
        p.scale = 0.8;
        p.into_matrix()
    });
    chart.configure_axes().draw()?;
    let label = ("sans-serif", 18).into_font();
    for (text, at) in [("x (m)", (x.end, z.start, y.start)), ("y (m)", (x.start, z.start, y.end)), ("z (m), up", (x.start, z.end, y.start))]
    {
        chart.draw_series(std::iter::once(Text::new(text, at, label.clone())))?;
    }
    for ((_, series), colour) in runs.iter().zip(RUN_COLOURS.iter().cycle()) {
        chart.draw_series(LineSeries::new(series.iter().map(|p| (p.position[0], p.position[2], p.position[1])), colour))?;
    }
    // Dashed, so that a run that follows it closely still shows beneath it.
    chart.draw_series(DashedLineSeries::new(
        first.iter().map(|p| (p.position_reference[0], p.position_reference[2], p.position_reference[1])),
        6,
        4,
        BLACK.stroke_width(1),
    ))?;
    finish(root, path)
}

/// The plots of one run in `dir`: tracking, its error, the 3-D path and the disturbance with its
/// estimate; (file, caption) of each.
pub fn write_run_plots(dir: &Path, series: &[PlotPoint], title: &str) -> anyhow::Result<Vec<(String, String)>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the plot folder {}", dir.display()))?;
    let run = [("actual".to_string(), series)];
    tracking(&dir.join("tracking.png"), title, series)?;
    tracking_error(&dir.join("tracking-error.png"), &format!("{title}: tracking error (actual - reference)"), &run)?;
    path_3d(&dir.join("path3d.png"), &format!("{title}: 3-D path"), &run)?;
    disturbance(&dir.join("disturbance.png"), title, series)?;
    Ok([
        ("tracking.png", "tracking of z, phi, theta and psi against the reference"),
        ("tracking-error.png", "the tracking error of z, phi, theta and psi (actual - reference)"),
        ("path3d.png", "the 3-D path, every axis to the same scale"),
        ("disturbance.png", "the disturbance d and the observer's d_hat"),
    ]
    .map(|(f, c)| (f.to_string(), c.to_string()))
    .to_vec())
}

/// The paper's figure set with several runs overlaid (`kestrel sim --controller all --plot`):
/// tracking of z, phi, theta and psi (Figures 5-6, 8-9), their errors, the disturbance against
/// each run's estimate (Figure 4) and the observer's error, the 3-D path (Figures 7, 10); file
/// names of each.
pub fn write_overlay_plots(dir: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<Vec<String>> {
    let Some((first_name, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", dir.display()) };
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the plot folder {}", dir.display()))?;
    tracking_overlay(&dir.join("tracking.png"), &format!("{title}: reference and actual"), runs)?;
    tracking_error(&dir.join("tracking-error.png"), &format!("{title}: tracking error (actual - reference)"), runs)?;
    let mut lines =
        vec![Line { name: format!("d ({first_name}'s flight)"), color: BLACK, points: first, value: &|p: &PlotPoint, i| p.disturbance[i] }];
    for ((name, points), colour) in runs.iter().zip(RUN_COLOURS.iter().cycle()) {
        lines.push(Line { name: format!("d_hat ({name})"), color: *colour, points, value: &|p, i| p.estimate[i] });
    }
    panels(&dir.join("disturbance.png"), &format!("{title}: disturbance and the estimates"), DISTURBANCES, &lines)?;
    estimate_error(&dir.join("estimate-error.png"), &format!("{title}: observer error d_hat - d, each in its own flight"), runs)?;
    path_3d(&dir.join("path3d.png"), &format!("{title}: 3-D path"), runs)?;
    Ok(["tracking.png", "tracking-error.png", "disturbance.png", "estimate-error.png", "path3d.png"].map(String::from).to_vec())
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
    let root = canvas(path, (1200, 800))?;
    let colours = [
        BLUE,
        RED,
        GREEN,
        MAGENTA,
        CYAN,
        BLACK,
        RGBColor(255, 140, 0),
        RGBColor(128, 0, 128),
        RGBColor(140, 86, 75),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
    ];
    let legend: Vec<(String, RGBColor)> = series.iter().zip(colours.iter().cycle()).map(|(s, c)| (s.label.clone(), *c)).collect();
    let area = titled_with_legend(&root, title, &legend)?;
    let x_max = series.iter().flat_map(|s| s.points.iter().map(|(q, _)| 1.0 / (1.0 - q))).fold(10.0f64, f64::max).max(10.0);
    let values = || series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let y_max = values().fold(1.0f64, f64::max) * 1.2;
    let y_min = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min).min(y_max / 10.0) * 0.8;
    let mut chart = ChartBuilder::on(&area)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d((1.0f64..x_max).log_scale(), (y_min..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency (µs)")
        .y_label_formatter(&|v| if *v >= 10.0 { format!("{v:.0}") } else { format!("{v:.1}") })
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
    for (s, (_, colour)) in series.iter().zip(&legend) {
        chart.draw_series(LineSeries::new(s.points.iter().map(|(q, v)| (1.0 / (1.0 - q), *v)), colour.stroke_width(2)))?;
    }
    finish(root, path)
}

/// Misses over the flight: cumulative platform and runtime misses against simulated time; a
/// flight without a miss says so instead of drawing an empty axis.
pub fn misses(path: &Path, title: &str, duration: f64, platform: &[f64], host: &[f64], runtime: &[f64]) -> anyhow::Result<()> {
    let root = canvas(path, (1200, 600))?;
    let title = format!("{title}: misses ({} platform, {} host, {} runtime)", platform.len(), host.len(), runtime.len());
    if platform.is_empty() && host.is_empty() && runtime.is_empty() {
        let area = root.titled(&title, ("sans-serif", 24))?;
        let (w, h) = area.dim_in_pixel();
        let style = ("sans-serif", 30).into_font().color(&BLACK).pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Center,
        ));
        area.draw(&Text::new(format!("no misses in {duration:.1} s"), ((w / 2) as i32, (h / 2) as i32), style))?;
        return finish(root, path);
    }
    let legend = [("platform misses".to_string(), BLUE), ("host misses".to_string(), MAGENTA), ("runtime misses".to_string(), RED)];
    let area = titled_with_legend(&root, &title, &legend)?;
    let top = (platform.len().max(host.len()).max(runtime.len()) as f64 * 1.1).ceil().max(2.0);
    let mut chart = ChartBuilder::on(&area)
        .margin(20)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..duration.max(1e-3), 0.0..top)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("misses so far").y_label_formatter(&whole).draw()?;
    for (times, (_, color)) in [platform, host, runtime].into_iter().zip(legend) {
        // A step up at every miss.
        let mut points = vec![(0.0, 0.0)];
        for (n, t) in times.iter().enumerate() {
            points.push((*t, n as f64));
            points.push((*t, n as f64 + 1.0));
        }
        points.push((duration, times.len() as f64));
        chart.draw_series(LineSeries::new(points, color.stroke_width(2)))?;
        chart.draw_series(times.iter().enumerate().map(|(n, t)| Circle::new((*t, n as f64 + 1.0), 3, color.filled())))?;
    }
    finish(root, path)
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
    let root = canvas(path, (1200, 400 * (commands.len() + 1) as u32))?;
    let rotors: Vec<RGBColor> = (0..4).map(|r| RUN_COLOURS[r]).collect();
    let mut legend: Vec<(String, RGBColor)> = rotors.iter().enumerate().map(|(r, c)| (format!("T{}", r + 1), *c)).collect();
    legend.extend([("e_z".to_string(), RUN_COLOURS[4]), ("3-D position error".to_string(), BLACK)]);
    let area = titled_with_legend(&root, title, &legend)?;
    let time = range(series.iter().map(|p| p.t).chain(commands.iter().flat_map(|(_, c)| c.iter().map(|(t, _)| *t))));
    let areas = area.split_evenly((commands.len() + 1, 1));
    let marker = |y: &std::ops::Range<f64>| PathElement::new([(event_time, y.start), (event_time, y.end)], BLACK.stroke_width(1));
    for ((generation, points), area) in commands.iter().zip(&areas) {
        let y = range(points.iter().flat_map(|(_, t)| t.iter().copied()));
        let mut chart =
            ChartBuilder::on(area).margin(10).x_label_area_size(35).y_label_area_size(80).build_cartesian_2d(time.clone(), y.clone())?;
        chart.configure_mesh().x_desc("t (s)").y_desc(format!("generation {generation} thrust (N)")).draw()?;
        for (rotor, colour) in rotors.iter().enumerate() {
            chart.draw_series(LineSeries::new(points.iter().map(|(t, th)| (*t, th[rotor])), colour))?;
        }
        chart.draw_series(std::iter::once(marker(&y)))?;
    }
    let area = areas.last().expect("one area for the tracking error");
    let error_z = |p: &PlotPoint| p.reference[0] - p.actual[0];
    let error_position = |p: &PlotPoint| (0..3).map(|a| (p.position_reference[a] - p.position[a]).powi(2)).sum::<f64>().sqrt();
    let y = range(series.iter().flat_map(|p| [error_z(p), error_position(p)]));
    let mut chart = ChartBuilder::on(area).margin(10).x_label_area_size(35).y_label_area_size(80).build_cartesian_2d(time, y.clone())?;
    chart.configure_mesh().x_desc("t (s)").y_desc("tracking error (m)").draw()?;
    for (color, f) in [(RUN_COLOURS[4], &error_z as &dyn Fn(&PlotPoint) -> f64), (BLACK, &error_position)] {
        chart.draw_series(LineSeries::new(series.iter().map(|p| (p.t, f(p))).filter(|(_, v)| v.is_finite()), &color))?;
    }
    chart.draw_series(std::iter::once(marker(&y)))?;
    finish(root, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every character the figures' text uses leaves ink, "j" among them (the system font's
    /// rasteriser dropped it: "injected" read "in ected").
    #[test]
    fn every_glyph_of_the_figures_is_drawn() {
        register_font();
        let characters = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_^()-+%.,:/µ";
        for c in characters.chars() {
            let mut buffer = vec![255u8; 60 * 60 * 3];
            {
                let root = BitMapBackend::with_buffer(&mut buffer, (60, 60)).into_drawing_area();
                root.draw(&Text::new(c.to_string(), (20, 10), ("sans-serif", 36))).expect("draws");
                root.present().expect("presents");
            }
            assert!(buffer.iter().any(|b| *b < 128), "{c:?} is drawn");
        }
    }
}
