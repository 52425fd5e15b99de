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
//!
//! Overlaid runs are drawn nested, each wider than the one drawn after it, and the reference dashed
//! over them (`run_strokes`, `REFERENCE`): runs that coincide to the pixel still show every one.
//! The colours and the axis titles are public ([`run_colour`], [`REFERENCE_COLOUR`],
//! [`Figure::axis_titles`]) for the test that reads the figures back.

use std::path::Path;
use std::sync::Once;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::record::PlotPoint;

/// The type of the figures' colours, for reading them ([`run_colour`], [`REFERENCE_COLOUR`]).
pub use plotters::style::RGBColor;

/// The time axis's title, under every panel.
const TIME_AXIS: &str = "t (s)";
const CHANNELS: [&str; 4] = ["z (m)", "phi (rad)", "theta (rad)", "psi (rad)"];
const ERRORS: [&str; 4] = ["e_z (m)", "e_phi (rad)", "e_theta (rad)", "e_psi (rad)"];
const DISTURBANCES: [&str; 4] = ["d_z (m/s^2)", "d_phi (rad/s^2)", "d_theta (rad/s^2)", "d_psi (rad/s^2)"];
const ESTIMATE_ERRORS: [&str; 4] =
    ["d_hat_z - d_z (m/s^2)", "d_hat_phi - d_phi (rad/s^2)", "d_hat_theta - d_theta (rad/s^2)", "d_hat_psi - d_psi (rad/s^2)"];
/// The 3-D path's axis titles, drawn at the ends of its x, y and z axes.
const PATH_AXES: [&str; 3] = ["x (m)", "y (m)", "z, up (m)"];
/// The path's two planes: x along both, y seen from above, z from the side.
const PLANE_AXES: [&str; 3] = ["x (m)", "y, seen from above (m)", "z, seen from the side (m)"];

/// The colours of overlaid runs, in order ([`run_colour`]).
const RUN_COLOURS: [RGBColor; 6] =
    [RGBColor(214, 39, 40), RGBColor(31, 119, 180), RGBColor(44, 160, 44), RGBColor(255, 127, 14), RGBColor(148, 103, 189), CYAN];

/// The colour of what a figure's runs are drawn against: the reference they track, the injected
/// disturbance their estimates follow. A near-black slate rather than the black of the axes and
/// the text, so that the reference's pixels can be told from the lettering's (the figure test
/// counts them).
pub const REFERENCE_COLOUR: RGBColor = RGBColor(40, 40, 56);

/// How a line is drawn: its colour, its width in pixels, solid or dashed.
#[derive(Clone, Copy, Debug)]
pub struct Stroke {
    pub colour: RGBColor,
    pub width: u32,
    pub dashed: bool,
}

impl Stroke {
    /// A solid line of `colour`, `width` pixels wide.
    pub const fn solid(colour: RGBColor, width: u32) -> Self {
        Self { colour, width, dashed: false }
    }

    fn style(self) -> ShapeStyle {
        self.colour.stroke_width(self.width)
    }
}

/// A dashed line's pattern: the pixels of each dash, then the pixels of the gap after it (a
/// legend's swatch of 28 pixels: three dashes).
const DASH: (i32, i32) = (6, 5);

/// The reference's stroke: dashed and drawn over the runs, so that it never hides under a trace
/// and a run that follows it closely still shows between its dashes.
const REFERENCE: Stroke = Stroke { colour: REFERENCE_COLOUR, width: 2, dashed: true };

/// The injected disturbance's stroke: the reference's colour, solid and one pixel wide, drawn
/// over the estimates: dashes would break its noise into specks, and one pixel crossing the
/// estimates' lines hides none of them.
const INJECTED: Stroke = Stroke::solid(REFERENCE_COLOUR, 1);

/// The width of the last run's line, and how much wider each run's line is than the next one's
/// ([`run_strokes`]).
const RUN_WIDTH: u32 = 2;
const RUN_WIDTH_STEP: u32 = 3;

/// The colour of a figure's `index`-th run (from 0; the colours repeat after six runs).
pub fn run_colour(index: usize) -> RGBColor {
    RUN_COLOURS[index % RUN_COLOURS.len()]
}

/// The strokes of a figure's `count` runs, in the order they are drawn. Runs can coincide to the
/// pixel (the controllers' d_hat of one wind, and their observer errors, differ by less than a
/// pixel), and a line drawn over another as wide hides it: the last controller drawn was all a
/// reader saw. So each run is drawn [`RUN_WIDTH_STEP`] pixels wider than the run drawn after it:
/// where runs coincide each still shows as an edge either side of the later, narrower ones, and
/// where they part each is a line of its own. The legend's swatches have the same widths.
fn run_strokes(count: usize) -> Vec<Stroke> {
    (0..count).map(|i| Stroke::solid(run_colour(i), RUN_WIDTH + RUN_WIDTH_STEP * (count - 1 - i) as u32)).collect()
}

/// A figure of the set `kestrel sim --plot` writes (one run alone: all but the observer error).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Figure {
    /// z, phi, theta and psi against the reference.
    Tracking,
    /// The tracking error actual - reference.
    TrackingError,
    /// The disturbance and the estimates d_hat.
    Disturbance,
    /// The observer's error d_hat - d.
    EstimateError,
    /// The 3-D path and its reference.
    Path3d,
    /// The path and its reference in two planes to scale: x-y from above, x-z from the side.
    PathPlanes,
}

impl Figure {
    /// Every figure of the set.
    pub const ALL: [Figure; 6] =
        [Figure::Tracking, Figure::TrackingError, Figure::Disturbance, Figure::EstimateError, Figure::Path3d, Figure::PathPlanes];

    /// The figure's file name.
    pub fn file(self) -> &'static str {
        match self {
            Figure::Tracking => "tracking.png",
            Figure::TrackingError => "tracking-error.png",
            Figure::Disturbance => "disturbance.png",
            Figure::EstimateError => "estimate-error.png",
            Figure::Path3d => "path3d.png",
            Figure::PathPlanes => "path-planes.png",
        }
    }

    /// The titles of the figure's axes as it draws them, each with its unit: the time axis and
    /// then the value axis of each panel (z, phi, theta, psi), or the 3-D path's x, y and z.
    pub fn axis_titles(self) -> Vec<&'static str> {
        let panels = |labels: [&'static str; 4]| std::iter::once(TIME_AXIS).chain(labels).collect();
        match self {
            Figure::Tracking => panels(CHANNELS),
            Figure::TrackingError => panels(ERRORS),
            Figure::Disturbance => panels(DISTURBANCES),
            Figure::EstimateError => panels(ESTIMATE_ERRORS),
            Figure::Path3d => PATH_AXES.to_vec(),
            Figure::PathPlanes => PLANE_AXES.to_vec(),
        }
    }
}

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

/// A line through `points` on `chart` (2-D or 3-D), drawn with `stroke`. A line wider than two
/// pixels is drawn segment by segment with round joins: plotters joins the segments of a wide
/// path with mitres, which at each reversal of a noisy signal (an observer's error, a wind's
/// gusts) shoot a spike across the panel.
fn draw_line<'a, Coordinates>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, Coordinates>,
    points: impl Iterator<Item = Coordinates::From>,
    stroke: Stroke,
) -> anyhow::Result<()>
where
    Coordinates: CoordTranslate,
    Coordinates::From: Clone + 'static,
{
    // One point per pixel the line passes: a panel's thousands of points per column would only
    // draw the same pixels again (the backend draws at whole pixels).
    let mut kept: Vec<Coordinates::From> = Vec::new();
    let mut last_pixel = None;
    for point in points {
        let pixel = chart.plotting_area().map_coordinate(&point);
        if last_pixel != Some(pixel) {
            kept.push(point);
            last_pixel = Some(pixel);
        }
    }
    if stroke.dashed {
        chart.draw_series(DashedLineSeries::new(kept, DASH.0, DASH.1, stroke.style()))?;
    } else if stroke.width == 1 {
        chart.draw_series(LineSeries::new(kept, stroke.style()))?;
    } else {
        chart.draw_series(kept.windows(2).map(|segment| PathElement::new(segment.to_vec(), stroke.style())))?;
        if stroke.width > 2 {
            chart.draw_series(kept.iter().map(|joint| Circle::new(joint.clone(), stroke.width / 2, stroke.colour.filled())))?;
        }
    }
    Ok(())
}

/// The figure's title and a legend strip above its panels (wrapped into rows as the names
/// need), each swatch drawn with its line's stroke (at least 3 pixels wide, to be seen); returns
/// the area left for the panels.
fn titled_with_legend<'a>(root: &Area<'a>, title: &str, entries: &[(String, Stroke)]) -> anyhow::Result<Area<'a>> {
    let root = root.titled(title, ("sans-serif", 24))?;
    if entries.is_empty() {
        return Ok(root);
    }
    let font = TextStyle::from(("sans-serif", 17).into_font());
    let width = root.dim_in_pixel().0 as i32;
    let (swatch, gap, row_height) = (28, 26, 24);
    let mut placed = Vec::new();
    let (mut x, mut row) = (20, 0);
    for (name, stroke) in entries {
        let text = root.estimate_text_size(name, &font)?.0 as i32;
        if x + swatch + 6 + text > width - 20 && x > 20 {
            (x, row) = (20, row + 1);
        }
        placed.push((x, row, name, *stroke));
        x += swatch + 6 + text + gap;
    }
    let (strip, rest) = root.split_vertically(((row + 1) * row_height + 8) as u32);
    for (x, row, name, stroke) in placed {
        let y = row * row_height + row_height / 2;
        let style = stroke.colour.stroke_width(stroke.width.max(3));
        if stroke.dashed {
            strip.draw(&DashedPathElement::new([(x, y), (x + swatch, y)], DASH.0, DASH.1, style))?;
        } else {
            strip.draw(&PathElement::new([(x, y), (x + swatch, y)], style))?;
        }
        strip.draw(&Text::new(name.clone(), (x + swatch + 6, y - 9), font.clone()))?;
    }
    Ok(rest)
}

/// One line of a panel plot: its name, stroke, points and the value it draws of panel `i`.
pub struct Line<'a> {
    pub name: String,
    pub stroke: Stroke,
    pub points: &'a [PlotPoint],
    pub value: &'a dyn Fn(&PlotPoint, usize) -> f64,
}

/// Four stacked panels, one per channel, each with every line over time; the lines are drawn
/// in order, so the last one lies on top.
pub fn panels(path: &Path, title: &str, labels: [&str; 4], lines: &[Line]) -> anyhow::Result<()> {
    let root = canvas(path, (1200, 1400))?;
    let legend: Vec<(String, Stroke)> = lines.iter().map(|l| (l.name.clone(), l.stroke)).collect();
    let area = titled_with_legend(&root, title, &legend)?;
    let time = range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.t)));
    for (i, panel) in area.split_evenly((4, 1)).iter().enumerate() {
        let y = range(lines.iter().flat_map(|l| l.points.iter().map(|p| (l.value)(p, i))));
        let mut chart =
            ChartBuilder::on(panel).margin(10).x_label_area_size(35).y_label_area_size(90).build_cartesian_2d(time.clone(), y)?;
        chart.configure_mesh().x_desc(TIME_AXIS).y_desc(labels[i]).draw()?;
        for line in lines {
            let points = line.points.iter().map(|p| (p.t, (line.value)(p, i))).filter(|(_, v)| v.is_finite());
            draw_line(&mut chart, points, line.stroke)?;
        }
    }
    finish(root, path)
}

/// The lines of `runs`, nested ([`run_strokes`]), each drawing `value`.
fn run_lines<'a>(runs: &'a [(String, &'a [PlotPoint])], value: &'a dyn Fn(&PlotPoint, usize) -> f64) -> Vec<Line<'a>> {
    runs.iter().zip(run_strokes(runs.len())).map(|((name, points), stroke)| Line { name: name.clone(), stroke, points, value }).collect()
}

/// The reference's legend entry: whose reference it is when several runs are drawn.
fn reference_name(runs: &[(String, &[PlotPoint])]) -> String {
    if runs.len() > 1 {
        format!("reference ({})", runs[0].0)
    } else {
        "reference".into()
    }
}

/// The tracking panels (z, phi, theta, psi) of one run: the actual values, and the reference
/// drawn over them so that it never hides under the trace.
pub fn tracking(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    tracking_overlay(path, &format!("{title}: reference and actual"), &[("actual".into(), series)])
}

/// The tracking error actual - reference of z, phi, theta and psi, where a hover's millimetres
/// are visible (on the tracking plot they sit under ticks of 2.0002).
pub fn tracking_error(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    panels(path, title, ERRORS, &run_lines(runs, &|p, i| p.actual[i] - p.reference[i]))
}

/// Runs' tracking overlaid: each run's actual values, then the first run's reference on top.
pub fn tracking_overlay(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let Some((_, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", path.display()) };
    let mut lines = run_lines(runs, &|p, i| p.actual[i]);
    lines.push(Line { name: reference_name(runs), stroke: REFERENCE, points: first, value: &|p, i| p.reference[i] });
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

/// The disturbance and its estimate (Figure 4): the estimate, and the injected disturbance over
/// it ([`INJECTED`]).
pub fn disturbance(path: &Path, title: &str, series: &[PlotPoint]) -> anyhow::Result<()> {
    panels(
        path,
        &format!("{title}: disturbance and its estimate"),
        DISTURBANCES,
        &[
            Line { name: "d_hat (observer)".into(), stroke: run_strokes(1)[0], points: series, value: &|p, i| p.estimate[i] },
            Line { name: "d (injected)".into(), stroke: INJECTED, points: series, value: &|p, i| p.disturbance[i] },
        ],
    )
}

/// Several runs' estimates d_hat, nested, and over them the disturbance the first run's flight
/// met ([`INJECTED`]; Figure 4 with the runs overlaid).
pub fn disturbance_overlay(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let Some((first_name, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", path.display()) };
    let names: Vec<(String, &[PlotPoint])> = runs.iter().map(|(name, points)| (format!("d_hat ({name})"), *points)).collect();
    let mut lines = run_lines(&names, &|p, i| p.estimate[i]);
    lines.push(Line { name: format!("d ({first_name}'s flight)"), stroke: INJECTED, points: first, value: &|p, i| p.disturbance[i] });
    panels(path, title, DISTURBANCES, &lines)
}

/// Several runs' observer error d_hat - d (each against the disturbance its own flight met).
pub fn estimate_error(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    panels(path, title, ESTIMATE_ERRORS, &run_lines(runs, &|p, i| p.estimate[i] - p.disturbance[i]))
}

/// A path figure's title and legend: each run's stroke, nested ([`run_strokes`]), and the first
/// run's reference, circled at its start and end; the area left and the runs' strokes.
fn path_legend<'a>(root: &Area<'a>, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<(Area<'a>, Vec<Stroke>)> {
    let strokes = run_strokes(runs.len());
    let mut legend: Vec<(String, Stroke)> = runs.iter().zip(&strokes).map(|((name, _), stroke)| (name.clone(), *stroke)).collect();
    legend.push((format!("{}, circled at its start and end", reference_name(runs)), REFERENCE));
    Ok((titled_with_legend(root, title, &legend)?, strokes))
}

/// The 3-D path of each run and the first run's reference, in a cube: every axis spans the
/// same length, so a hover's millimetre of z is drawn as the millimetre it is and not stretched
/// into a wall beside centimetres of x and y. Axis titles at the axes' ends. The reference is
/// circled at its start and its end: a hover's reference is a single point, which a dashed line
/// alone does not draw.
pub fn path_3d(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let Some((_, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", path.display()) };
    let root = canvas(path, (1000, 950))?;
    let (area, strokes) = path_legend(&root, title, runs)?;
    let points = || runs.iter().flat_map(|(_, s)| s.iter()).flat_map(|p| [p.position, p.position_reference]);
    let ranges: Vec<std::ops::Range<f64>> = (0..3).map(|axis| range(points().map(|p| p[axis]))).collect();
    let span = ranges.iter().map(|r| r.end - r.start).fold(0.0, f64::max);
    let cube = |r: &std::ops::Range<f64>| {
        let centre = 0.5 * (r.start + r.end);
        (centre - 0.5 * span)..(centre + 0.5 * span)
    };
    let (x, y, z) = (cube(&ranges[0]), cube(&ranges[1]), cube(&ranges[2]));
    // plotters' 3-D y axis points up: it carries z.
    let up = |p: [f64; 3]| (p[0], p[2], p[1]);
    let mut chart = ChartBuilder::on(&area).margin(30).build_cartesian_3d(x.clone(), z.clone(), y.clone())?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.6;
        p.scale = 0.8;
        p.into_matrix()
    });
    chart.configure_axes().draw()?;
    let label = ("sans-serif", 18).into_font();
    let [x_title, y_title, z_title] = PATH_AXES;
    for (text, at) in [(x_title, (x.end, z.start, y.start)), (y_title, (x.start, z.start, y.end)), (z_title, (x.start, z.end, y.start))] {
        chart.draw_series(std::iter::once(Text::new(text, at, label.clone())))?;
    }
    for ((_, series), stroke) in runs.iter().zip(strokes) {
        draw_line(&mut chart, series.iter().map(|p| up(p.position)), stroke)?;
    }
    draw_line(&mut chart, first.iter().map(|p| up(p.position_reference)), REFERENCE)?;
    let ends = [first.first(), first.last()].into_iter().flatten().map(|p| up(p.position_reference));
    chart.draw_series(ends.map(|at| Circle::new(at, 12, REFERENCE_COLOUR.stroke_width(REFERENCE.width))))?;
    finish(root, path)
}

/// The path of each run and the first run's reference in two planes, x-y seen from above and x-z
/// seen from the side, each to scale (a metre as long across as up), so that a level path reads
/// level and a straight one straight, where the 3-D projection can make either look like a climb.
/// The reference is circled at its start and end, as in [`path_3d`].
pub fn path_planes(path: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<()> {
    let Some((_, first)) = runs.first() else { anyhow::bail!("no run to plot in {}", path.display()) };
    let root = canvas(path, (1200, 1400))?;
    let (area, strokes) = path_legend(&root, title, runs)?;
    let points = || runs.iter().flat_map(|(_, s)| s.iter()).flat_map(|p| [p.position, p.position_reference]);
    let (margin, x_labels, y_labels) = (10, 35, 90);
    for (panel, axis) in area.split_evenly((2, 1)).iter().zip([1, 2]) {
        // To scale: both ranges widened about their centres to one length per pixel.
        let (width, height) = panel.dim_in_pixel();
        let pixels = ((width as i32 - 2 * margin - y_labels).max(1) as f64, (height as i32 - 2 * margin - x_labels).max(1) as f64);
        let (across, up) = (range(points().map(|p| p[0])), range(points().map(|p| p[axis])));
        let per_pixel = ((across.end - across.start) / pixels.0).max((up.end - up.start) / pixels.1);
        let widened = |r: std::ops::Range<f64>, pixels: f64| {
            let centre = 0.5 * (r.start + r.end);
            (centre - 0.5 * per_pixel * pixels)..(centre + 0.5 * per_pixel * pixels)
        };
        let mut chart = ChartBuilder::on(panel)
            .margin(margin)
            .x_label_area_size(x_labels)
            .y_label_area_size(y_labels)
            .build_cartesian_2d(widened(across, pixels.0), widened(up, pixels.1))?;
        chart.configure_mesh().x_desc(PLANE_AXES[0]).y_desc(PLANE_AXES[axis]).draw()?;
        for ((_, series), stroke) in runs.iter().zip(&strokes) {
            draw_line(&mut chart, series.iter().map(|p| (p.position[0], p.position[axis])), *stroke)?;
        }
        draw_line(&mut chart, first.iter().map(|p| (p.position_reference[0], p.position_reference[axis])), REFERENCE)?;
        let ends = [first.first(), first.last()].into_iter().flatten().map(|p| (p.position_reference[0], p.position_reference[axis]));
        chart.draw_series(ends.map(|at| Circle::new(at, 12, REFERENCE_COLOUR.stroke_width(REFERENCE.width))))?;
    }
    finish(root, path)
}

/// The plots of one run in `dir`: tracking, its error, the 3-D path and the disturbance with its
/// estimate; (file, caption) of each.
pub fn write_run_plots(dir: &Path, series: &[PlotPoint], title: &str) -> anyhow::Result<Vec<(String, String)>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the plot folder {}", dir.display()))?;
    let run = [("actual".to_string(), series)];
    tracking(&dir.join(Figure::Tracking.file()), title, series)?;
    tracking_error(&dir.join(Figure::TrackingError.file()), &format!("{title}: tracking error (actual - reference)"), &run)?;
    path_3d(&dir.join(Figure::Path3d.file()), &format!("{title}: 3-D path"), &run)?;
    path_planes(&dir.join(Figure::PathPlanes.file()), &format!("{title}: path from above and from the side"), &run)?;
    disturbance(&dir.join(Figure::Disturbance.file()), title, series)?;
    Ok([
        (Figure::Tracking, "tracking of z, phi, theta and psi against the reference"),
        (Figure::TrackingError, "the tracking error of z, phi, theta and psi (actual - reference)"),
        (Figure::Path3d, "the 3-D path, every axis to the same scale"),
        (Figure::PathPlanes, "the path from above (x-y) and from the side (x-z), each to scale"),
        (Figure::Disturbance, "the disturbance d and the observer's d_hat"),
    ]
    .map(|(figure, caption)| (figure.file().to_string(), caption.to_string()))
    .to_vec())
}

/// The paper's figure set with several runs overlaid (`kestrel sim --controller all --plot`):
/// tracking of z, phi, theta and psi (Figures 5-6, 8-9), their errors, the disturbance against
/// each run's estimate (Figure 4) and the observer's error, the 3-D path (Figures 7, 10); file
/// names of each.
pub fn write_overlay_plots(dir: &Path, title: &str, runs: &[(String, &[PlotPoint])]) -> anyhow::Result<Vec<String>> {
    if runs.is_empty() {
        anyhow::bail!("no run to plot in {}", dir.display());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the plot folder {}", dir.display()))?;
    tracking_overlay(&dir.join(Figure::Tracking.file()), &format!("{title}: reference and actual"), runs)?;
    tracking_error(&dir.join(Figure::TrackingError.file()), &format!("{title}: tracking error (actual - reference)"), runs)?;
    disturbance_overlay(&dir.join(Figure::Disturbance.file()), &format!("{title}: disturbance and the estimates"), runs)?;
    estimate_error(&dir.join(Figure::EstimateError.file()), &format!("{title}: observer error d_hat - d, each in its own flight"), runs)?;
    path_3d(&dir.join(Figure::Path3d.file()), &format!("{title}: 3-D path"), runs)?;
    path_planes(&dir.join(Figure::PathPlanes.file()), &format!("{title}: path from above and from the side"), runs)?;
    Ok(Figure::ALL.map(|figure| figure.file().to_string()).to_vec())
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
    let legend: Vec<(String, Stroke)> =
        series.iter().zip(colours.iter().cycle()).map(|(s, c)| (s.label.clone(), Stroke::solid(*c, 2))).collect();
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
    for (s, (_, stroke)) in series.iter().zip(&legend) {
        chart.draw_series(LineSeries::new(s.points.iter().map(|(q, v)| (1.0 / (1.0 - q), *v)), stroke.style()))?;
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
    let legend = [("platform misses", BLUE), ("host misses", MAGENTA), ("runtime misses", RED)]
        .map(|(name, colour)| (name.to_string(), Stroke::solid(colour, 2)));
    let area = titled_with_legend(&root, &title, &legend)?;
    let top = (platform.len().max(host.len()).max(runtime.len()) as f64 * 1.1).ceil().max(2.0);
    let mut chart = ChartBuilder::on(&area)
        .margin(20)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..duration.max(1e-3), 0.0..top)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("misses so far").y_label_formatter(&whole).draw()?;
    for (times, (_, stroke)) in [platform, host, runtime].into_iter().zip(legend) {
        // A step up at every miss.
        let mut points = vec![(0.0, 0.0)];
        for (n, t) in times.iter().enumerate() {
            points.push((*t, n as f64));
            points.push((*t, n as f64 + 1.0));
        }
        points.push((duration, times.len() as f64));
        chart.draw_series(LineSeries::new(points, stroke.style()))?;
        chart.draw_series(times.iter().enumerate().map(|(n, t)| Circle::new((*t, n as f64 + 1.0), 3, stroke.colour.filled())))?;
    }
    finish(root, path)
}

/// The commands of one generation in an event window: (t, T1..T4).
pub type GenerationCommands = (u64, Vec<(f64, [f64; 4])>);

/// The window around a swap or failover at `event_time`: the thrusts the plant applied (what
/// flew: a held command, the safe command, the generation switched to), each generation's
/// commanded thrusts (one panel per generation) and the tracking error before and after.
pub fn event_window(
    path: &Path,
    title: &str,
    event_time: f64,
    applied: &[(f64, [f64; 4])],
    commands: &[GenerationCommands],
    series: &[PlotPoint],
) -> anyhow::Result<()> {
    let root = canvas(path, (1200, 400 * (commands.len() + 2) as u32))?;
    let rotors: Vec<RGBColor> = (0..4).map(|r| RUN_COLOURS[r]).collect();
    let mut legend: Vec<(String, Stroke)> = rotors.iter().enumerate().map(|(r, c)| (format!("T{}", r + 1), Stroke::solid(*c, 1))).collect();
    legend.extend([("e_z".to_string(), Stroke::solid(RUN_COLOURS[4], 1)), ("3-D position error".to_string(), Stroke::solid(BLACK, 1))]);
    let area = titled_with_legend(&root, title, &legend)?;
    let time = range(series.iter().map(|p| p.t).chain(commands.iter().flat_map(|(_, c)| c.iter().map(|(t, _)| *t))));
    let areas = area.split_evenly((commands.len() + 2, 1));
    let marker = |y: &std::ops::Range<f64>| PathElement::new([(event_time, y.start), (event_time, y.end)], BLACK.stroke_width(1));
    let panels = std::iter::once(("applied thrust (N)".to_string(), applied))
        .chain(commands.iter().map(|(generation, points)| (format!("generation {generation} thrust (N)"), points.as_slice())));
    for ((label, points), area) in panels.zip(&areas) {
        let y = range(points.iter().flat_map(|(_, t)| t.iter().copied()));
        let mut chart =
            ChartBuilder::on(area).margin(10).x_label_area_size(35).y_label_area_size(80).build_cartesian_2d(time.clone(), y.clone())?;
        chart.configure_mesh().x_desc("t (s)").y_desc(label).draw()?;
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
