//! `kestrel open-loop`: drive the plant (docs/model.md §4-5) from a CSV of rotor thrusts and write the true
//! state after every step.
//!
//! Input: header `t,T1,T2,T3,T4`, one row per step, at a constant step dt inferred from the first
//! two rows (every row's t must lie on t0 + i dt to 1e-9 relative). The plant starts at rest at
//! (0, 0, z0), level, with the wind off (W20 = 0) and perfect sensors, and applies each row's
//! thrusts over one step (clamped to [0, T_max] as the plant does). Output: `t` (the row's t plus
//! dt: the state at the end of that step) and the 12 states, at full precision.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use plant::dryden::MAXIMUM_ALTITUDE;
use plant::{GroundEffectMode, Plant, PlantConfig, SensorNoiseParams, State, Thrusts, VehicleParams, WindParams};

use crate::checks::refuse_same_file;
use crate::exit::{bad_input, records_not_written};

const HEADER: [&str; 5] = ["t", "T1", "T2", "T3", "T4"];
/// Relative tolerance of each row's time against t0 + i dt.
const GRID_TOLERANCE: f64 = 1e-9;

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct OpenLoopArgs {
    /// CSV of rotor thrusts (N) with header t,T1,T2,T3,T4, one row per step at a constant step.
    #[arg(long)]
    pub thrusts: PathBuf,
    /// CSV of the true state to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Ground-effect model of the plant: off, sanchez-cuevas or paper (docs/model.md §5).
    #[arg(long, default_value = "sanchez-cuevas", value_parser = parse_ground_effect)]
    pub ground_effect: GroundEffectMode,
    /// Initial altitude, m (the vehicle starts at rest at (0, 0, z0)).
    #[arg(long, default_value_t = 2.0)]
    pub z0: f64,
}

fn parse_ground_effect(text: &str) -> Result<GroundEffectMode, String> {
    GroundEffectMode::parse(text).ok_or_else(|| format!("expected {}", GroundEffectMode::ALLOWED))
}

fn ground_effect_name(mode: GroundEffectMode) -> &'static str {
    match mode {
        GroundEffectMode::Off => "off",
        GroundEffectMode::SanchezCuevas => "sanchez-cuevas",
        GroundEffectMode::Paper => "paper",
    }
}

/// One input row: its line number in the file (1-based), its time and its thrusts.
struct Row {
    line: usize,
    t: f64,
    thrusts: Thrusts,
}

/// Parse the thrust CSV (the `csv` crate reads it), reporting the first malformed value by its
/// line and column: a field that is not a number, or not finite, is an error, never a NaN.
fn parse_thrusts(text: &str, path: &Path) -> Result<Vec<Row>> {
    let name = path.display();
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // A row of the wrong length is named by the check below, with its line, not by the reader.
    let mut reader = csv::ReaderBuilder::new().has_headers(false).flexible(true).trim(csv::Trim::All).from_reader(text.as_bytes());
    let mut records = reader.records();
    let header = match records.next() {
        Some(record) => record.with_context(|| format!("{name}: line 1: not CSV"))?,
        None => bail!("{name}: missing header: expected the first line to be {}", HEADER.join(",")),
    };
    if header.iter().collect::<Vec<_>>() != HEADER {
        bail!("{name}: line 1: expected the header {}, found {:?}", HEADER.join(","), header.iter().collect::<Vec<_>>().join(","));
    }
    let mut rows = Vec::new();
    for record in records {
        let record = record.with_context(|| format!("{name}: not CSV"))?;
        let number = record.position().map_or(0, |p| p.line() as usize);
        // Blank lines are not rows (the reader skips them).
        if record.len() != HEADER.len() {
            bail!("{name}: line {number}: expected {} columns ({}), found {}", HEADER.len(), HEADER.join(","), record.len());
        }
        let mut values = [0.0; 5];
        for (column, ((value, field), heading)) in values.iter_mut().zip(record.iter()).zip(HEADER).enumerate() {
            let at = format!("{name}: line {number}, column {} ({heading})", column + 1);
            let parsed: f64 = field.parse().map_err(|_| anyhow::anyhow!("{at}: {field:?} is not a number"))?;
            if !parsed.is_finite() {
                bail!("{at}: {field} is not finite");
            }
            *value = parsed;
        }
        rows.push(Row { line: number, t: values[0], thrusts: [values[1], values[2], values[3], values[4]] });
    }
    if rows.len() < 2 {
        bail!("{name}: {} data row(s); at least 2 are needed to infer the step", rows.len());
    }
    Ok(rows)
}

/// The constant step of `rows`, checked against every row's time.
fn infer_step(rows: &[Row], path: &Path) -> Result<f64> {
    let name = path.display();
    let (t0, dt) = (rows[0].t, rows[1].t - rows[0].t);
    let config = PlantConfig { dt, ..PlantConfig::default() };
    if let Err(error) = config.validate() {
        bail!("{name}: line {}: the step t1 - t0 = {dt} s from the first two rows is not usable ({error})", rows[1].line);
    }
    for (i, row) in rows.iter().enumerate() {
        let expected = t0 + i as f64 * dt;
        if (row.t - expected).abs() > GRID_TOLERANCE * expected.abs().max(dt) {
            bail!(
                "{name}: line {}: t = {} is not on the constant step t0 + {i} dt = {expected} (dt = {dt} s from the \
                 first two rows)",
                row.line,
                row.t
            );
        }
    }
    Ok(dt)
}

/// At rest, level, at (0, 0, z).
fn at_rest(z: f64) -> State {
    let mut values = [0.0; 12];
    values[2] = z;
    State::from_array(&values)
}

/// Simulate and write to `file`; returns how many rows had a thrust clamped by the plant.
fn simulate(rows: &[Row], dt: f64, args: &OpenLoopArgs, file: File) -> Result<usize> {
    let vehicle = VehicleParams::default();
    let config = PlantConfig { dt, substeps: 1, ground_effect: args.ground_effect };
    let wind = WindParams { w20: 0.0, ..WindParams::default() };
    let mut plant = Plant::new(vehicle, config, &wind, &SensorNoiseParams::default(), at_rest(args.z0), [0.0; 4], 1)?;
    let mut writer = BufWriter::with_capacity(1 << 20, file);
    writeln!(writer, "t,{}", State::COLUMNS.join(","))?;
    let mut clamped = 0;
    for row in rows {
        plant.sample().with_context(|| format!("line {}: the plant cannot take this step", row.line))?;
        if plant.apply(&row.thrusts) != row.thrusts {
            clamped += 1;
        }
        // Shortest round-trip representation (exponent notation only at extreme magnitudes).
        write!(writer, "{:?}", row.t + dt)?;
        for value in plant.state().to_array() {
            write!(writer, ",{value:?}")?;
        }
        writeln!(writer)?;
    }
    writer.flush()?;
    Ok(clamped)
}

/// Everything `open-loop` checks before it writes: the rows and their step.
fn plan(args: &OpenLoopArgs) -> Result<(Vec<Row>, f64)> {
    if !(args.z0.is_finite() && args.z0 >= 0.0 && args.z0 < MAXIMUM_ALTITUDE) {
        bail!("--z0 {} is not allowed: expected a start altitude in [0, {MAXIMUM_ALTITUDE}) m", graph::config::number(args.z0));
    }
    refuse_same_file(&[("--thrusts", &args.thrusts)], &[("--out", &args.out)])?;
    let text = std::fs::read_to_string(&args.thrusts).with_context(|| format!("cannot read --thrusts {}", args.thrusts.display()))?;
    let rows = parse_thrusts(&text, &args.thrusts)?;
    let dt = infer_step(&rows, &args.thrusts)?;
    Ok((rows, dt))
}

pub fn run(args: OpenLoopArgs) -> Result<()> {
    let (rows, dt) = plan(&args).map_err(bad_input)?;
    let file = File::create(&args.out).with_context(|| format!("cannot write --out {}", args.out.display())).map_err(bad_input)?;
    let clamped = match simulate(&rows, dt, &args, file) {
        Ok(clamped) => clamped,
        Err(error) => {
            // Leave no partial output behind.
            crate::checks::remove_partial(&args.out);
            let written = error.chain().any(|cause| cause.is::<std::io::Error>());
            return Err(if written { records_not_written(error) } else { error });
        }
    };
    println!(
        "open loop: {} steps of dt = {dt} s from z0 = {} m, ground effect {}, wind off; wrote {}",
        rows.len(),
        args.z0,
        ground_effect_name(args.ground_effect),
        args.out.display()
    );
    if clamped > 0 {
        println!("the plant clamped the thrusts of {clamped} row(s) to [0, T_max]");
    }
    Ok(())
}
