//! `kestrel sim --plot`: the paper's figure set with every controller asked for overlaid, or one
//! controller's figures alone; each a PNG, read back for what a reader relies on: every run's
//! line in every panel of every figure (none hidden under another), the reference in the tracking
//! figures, a legend swatch for each, and axis titles that name their units.

mod common;

use std::ops::Range;
use std::path::Path;

use common::{kestrel, temp_dir};
use kestrel::plots::{run_colour, Figure, RGBColor, REFERENCE_COLOUR};
use kestrel::record::PlotPoint;

/// The controllers of `--controller all`, in the order the figures draw them.
const CONTROLLERS: [&str; 3] = ["DSMNDOBC", "PD (ours)", "SMC (ours)"];

/// The fewest pixels of a line's own colour in a panel for the line to count as seen there: a
/// 2-pixel line 60 pixels long. A line drawn over by another leaves none, as the controllers'
/// coinciding estimates did.
const VISIBLE_PIXELS: usize = 120;

/// A decoded PNG.
struct Picture {
    width: usize,
    height: usize,
    /// Row by row, from the top left.
    pixels: Vec<[u8; 3]>,
}

impl Picture {
    fn read(path: &Path) -> Picture {
        let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut decoder = png::Decoder::new(file);
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let mut reader = decoder.read_info().unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
        let mut buffer = vec![0; reader.output_buffer_size()];
        let frame = reader.next_frame(&mut buffer).unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()));
        let channels = match frame.color_type {
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            other => panic!("{}: {other:?}, not the RGB figures are drawn in", path.display()),
        };
        let pixels = buffer[..frame.buffer_size()].chunks_exact(channels).map(|p| [p[0], p[1], p[2]]).collect();
        Picture { width: frame.width as usize, height: frame.height as usize, pixels }
    }

    fn at(&self, x: usize, y: usize) -> [u8; 3] {
        self.pixels[y * self.width + x]
    }

    /// The pixels of exactly `colour` in `rows`.
    fn count(&self, colour: [u8; 3], rows: Range<usize>) -> usize {
        self.pixels[rows.start * self.width..rows.end * self.width].iter().filter(|p| **p == colour).count()
    }

    /// The columns and rows the patch of `colour` that holds the pixel `from` spans: the pixels of
    /// that colour reached from it through neighbours, diagonal ones too.
    fn patch(&self, from: (usize, usize), colour: [u8; 3]) -> (Range<usize>, Range<usize>) {
        let mut seen = vec![false; self.pixels.len()];
        let mut todo = vec![from];
        seen[from.1 * self.width + from.0] = true;
        let (mut columns, mut rows) = (from.0..from.0 + 1, from.1..from.1 + 1);
        while let Some((x, y)) = todo.pop() {
            (columns.start, columns.end) = (columns.start.min(x), columns.end.max(x + 1));
            (rows.start, rows.end) = (rows.start.min(y), rows.end.max(y + 1));
            for (nx, ny) in (x.saturating_sub(1)..(x + 2).min(self.width))
                .flat_map(|nx| (y.saturating_sub(1)..(y + 2).min(self.height)).map(move |ny| (nx, ny)))
            {
                if !seen[ny * self.width + nx] && self.at(nx, ny) == colour {
                    seen[ny * self.width + nx] = true;
                    todo.push((nx, ny));
                }
            }
        }
        (columns, rows)
    }

    /// The rows of the panels' x axes: black lines across at least half the picture.
    fn x_axes(&self) -> Vec<usize> {
        let across = |y: usize| {
            let (mut longest, mut run) = (0, 0);
            for x in 0..self.width {
                run = if self.at(x, y) == [0, 0, 0] { run + 1 } else { 0 };
                longest = longest.max(run);
            }
            longest >= self.width / 2
        };
        let rows: Vec<usize> = (0..self.height).filter(|y| across(*y)).collect();
        // A line a few pixels thick is one axis.
        rows.iter().enumerate().filter(|(i, y)| *i == 0 || rows[i - 1] + 1 != **y).map(|(_, y)| *y).collect()
    }
}

fn rgb(colour: RGBColor) -> [u8; 3] {
    [colour.0, colour.1, colour.2]
}

/// How many panels a figure is drawn in: four (z, phi, theta, psi over time), or the 3-D path's
/// one.
fn panel_count(figure: Figure) -> usize {
    match figure {
        Figure::Path3d => 1,
        Figure::PathPlanes => 2,
        _ => 4,
    }
}

/// What a reader of `figure` in `dir` would miss: each of `lines` (its name, its colour) must
/// have a swatch in the legend above the panels and be seen in every panel below it.
fn unseen(dir: &Path, figure: Figure, lines: &[(String, RGBColor)]) -> Vec<String> {
    let file = figure.file();
    let picture = Picture::read(&dir.join(file));
    let mut missed = Vec::new();
    // The legend strip, under the title: down to the lowest of the swatches, each line's topmost
    // patch of its colour, a bar.
    let mut legend_end = 0;
    for (name, colour) in lines {
        let Some(top) = picture.pixels.iter().position(|p| *p == rgb(*colour)) else {
            missed.push(format!("{file}: not one pixel of {name}'s colour {:?}, in the legend or the panels", rgb(*colour)));
            continue;
        };
        let (columns, rows) = picture.patch((top % picture.width, top / picture.width), rgb(*colour));
        if columns.len() > rows.len() && rows.len() <= 12 && rows.end < picture.height / 8 {
            legend_end = legend_end.max(rows.end);
        } else {
            missed.push(format!("{file}: {name}'s topmost patch of colour (columns {columns:?}, rows {rows:?}) is no legend swatch"));
        }
    }
    let bands: Vec<Range<usize>> = if panel_count(figure) == 1 {
        // The 3-D path's one panel: all below the legend.
        std::iter::once(legend_end..picture.height).collect()
    } else {
        let axes = picture.x_axes();
        assert_eq!(axes.len(), panel_count(figure), "{file}: the x axes of its panels at rows {axes:?}");
        std::iter::once(legend_end).chain(axes.iter().map(|y| y + 1)).zip(&axes).map(|(start, end)| start..*end).collect()
    };
    for (name, colour) in lines {
        for (panel, rows) in bands.iter().enumerate() {
            let pixels = picture.count(rgb(*colour), rows.clone());
            if pixels < VISIBLE_PIXELS {
                missed.push(format!(
                    "{file}: {name} is not seen in panel {} of {} (rows {rows:?}): {pixels} pixels of its colour {:?}, fewer than {VISIBLE_PIXELS}",
                    panel + 1,
                    bands.len(),
                    rgb(*colour)
                ));
            }
        }
    }
    missed
}

/// Every figure of `figures` in `dir` shows every run of `runs` and the lines it draws them
/// against ([`lines_of`]); the message lists all that a reader would miss.
fn assert_every_line_seen(dir: &Path, figures: &[Figure], runs: &[&str]) {
    let missed: Vec<String> = figures.iter().flat_map(|figure| unseen(dir, *figure, &lines_of(*figure, runs))).collect();
    assert!(missed.is_empty(), "in {}:\n{}", dir.display(), missed.join("\n"));
}

/// The lines each figure of `runs` (their names, in the order drawn) must show: every run, and
/// the reference in the figures of tracking, the injected disturbance in the disturbance's.
fn lines_of(figure: Figure, runs: &[&str]) -> Vec<(String, RGBColor)> {
    let mut lines: Vec<(String, RGBColor)> = runs.iter().enumerate().map(|(i, name)| (name.to_string(), run_colour(i))).collect();
    match figure {
        Figure::Tracking | Figure::Path3d | Figure::PathPlanes => lines.push(("the reference".into(), REFERENCE_COLOUR)),
        Figure::Disturbance => lines.push(("the injected disturbance".into(), REFERENCE_COLOUR)),
        Figure::TrackingError | Figure::EstimateError => {}
    }
    lines
}

/// The files in `dir`, sorted.
fn files_in(dir: &Path) -> Vec<String> {
    let mut files: Vec<String> =
        std::fs::read_dir(dir).expect("plots").map(|e| e.expect("entry").file_name().to_string_lossy().into_owned()).collect();
    files.sort();
    files
}

#[test]
fn sim_plots_the_three_controllers_overlaid_or_one_alone() {
    let dir = temp_dir("plots");
    let all = dir.join("all");
    let output = kestrel(&["sim", "--scenario", "s1", "--controller", "all", "--duration", "2", "--plot", all.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains(&format!("plots of s1, W20 = 10 m/s, seed 1 ({})", CONTROLLERS.join(", "))), "{stdout}");
    assert_eq!(
        files_in(&all),
        ["disturbance.png", "estimate-error.png", "path-planes.png", "path3d.png", "tracking-error.png", "tracking.png"]
    );
    assert_every_line_seen(&all, &Figure::ALL, &CONTROLLERS);

    let one = dir.join("one");
    let output = kestrel(&["sim", "--scenario", "s1", "--controller", "pd", "--duration", "2", "--plot", one.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    assert_eq!(files_in(&one), ["disturbance.png", "path-planes.png", "path3d.png", "tracking-error.png", "tracking.png"]);
    assert_every_line_seen(
        &one,
        &[Figure::Tracking, Figure::TrackingError, Figure::Path3d, Figure::PathPlanes, Figure::Disturbance],
        &["PD (ours)"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The worst case of an overlay: three runs that are the same to the bit, so that every line lies
/// exactly on the others. Each must still be seen in every panel of every figure.
#[test]
fn runs_that_coincide_are_each_seen() {
    let series: Vec<PlotPoint> = (0..4000)
        .map(|k| {
            let t = k as f64 * 5e-4;
            let channel = |i: usize| (2.0 * t + i as f64).sin();
            PlotPoint {
                t,
                reference: [2.0, 0.0, 0.0, 0.0],
                actual: std::array::from_fn(|i| [2.0, 0.0, 0.0, 0.0][i] + 0.01 * channel(i)),
                position: [0.01 * (3.0 * t).sin(), 0.01 * (3.0 * t).cos(), 2.0 + 0.01 * channel(0)],
                position_reference: [0.0, 0.0, 2.0],
                disturbance: std::array::from_fn(|i| channel(i) + 0.3 * (40.0 * t + i as f64).sin()),
                estimate: std::array::from_fn(channel),
            }
        })
        .collect();
    let runs: Vec<(String, &[PlotPoint])> = CONTROLLERS.iter().map(|name| (name.to_string(), series.as_slice())).collect();
    let dir = temp_dir("plots-coinciding");
    let written = kestrel::plots::write_overlay_plots(&dir, "three runs alike", &runs).expect("plots");
    assert_eq!(written, Figure::ALL.map(|f| f.file().to_string()));
    assert_every_line_seen(&dir, &Figure::ALL, &CONTROLLERS);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every axis title a figure draws names its quantity and its unit in parentheses: the time axis
/// and each panel's value axis, or the 3-D path's x, y and z. (`Figure::axis_titles` is the text
/// the figures are drawn with, which a test of pixels cannot read.)
#[test]
fn every_axis_title_names_its_unit() {
    for figure in Figure::ALL {
        let titles = figure.axis_titles();
        let axes = if panel_count(figure) == 1 { 3 } else { 1 + panel_count(figure) };
        assert_eq!(titles.len(), axes, "{}: {titles:?}", figure.file());
        for title in titles {
            let unit = title
                .strip_suffix(')')
                .and_then(|t| t.rsplit_once(" ("))
                .filter(|(quantity, unit)| !quantity.trim().is_empty() && !unit.trim().is_empty());
            assert!(unit.is_some(), "{}: the axis title {title:?} names no quantity and unit \"q (unit)\"", figure.file());
        }
    }
}
