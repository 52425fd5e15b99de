//! `kestrel wind`: write a Dryden turbulence series (docs/model.md §6) to CSV and set its sample
//! statistics beside the model's.
//!
//! The series is what `plant::dryden::DrydenTurbulence` produces at a fixed altitude: columns
//! `t,u,v,w,p,q,r` in s, m/s and rad/s, u downwind, v to its left, w positive *down* (as the
//! spec's block outputs them). The model's standard deviations are sigma_u, sigma_v, sigma_w of
//! docs/model.md §6 and, for the angular rates, the square root of (1/2pi) * integral of pi |H(j omega)|^2
//! over all omega (docs/model.md §6's noise of power pi), by quadrature.
//!
//! Numbers are written with Rust's shortest round-trip representation (`{:?}`: plain decimals,
//! exponent notation only for very small or large magnitudes), so a reader gets the bits back.

use std::f64::consts::PI;
use std::fs::File;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use graph::config::{number, Range, MAXIMUM_DURATION};
use plant::dryden::{DrydenTurbulence, TurbulenceScales, MAXIMUM_ALTITUDE};
use plant::{Gust, VehicleParams, WindParams};

use crate::checks::whole;
use crate::exit::{bad_input, records_not_written};

/// Most rows one run writes (at about 130 bytes a row, 130 GB).
const MAXIMUM_ROWS: f64 = 1e9;
/// `--dt`: the filters are discretised exactly, so any step from 10 kHz to 1 Hz.
const DT: Range = Range::new(1e-4, 1.0, "s");
/// `--duration`: as every command's, at most a day.
const DURATION: Range = Range::new(1e-4, MAXIMUM_DURATION, "s");

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct WindArgs {
    /// W20, the wind speed at 6 m (20 ft), m/s, 0 to 100; also the airspeed V = max(W20, 1 m/s).
    #[arg(long, default_value_t = 10.0)]
    pub w20: f64,
    /// Altitude of the vehicle, m (h_w = max(altitude, 0.5 m); below 1000 ft = 304.8 m).
    #[arg(long, default_value_t = 2.0)]
    pub altitude: f64,
    /// Length of the series, s, at most 86400 (a day): rows at t = 0, dt, 2 dt, ... before this time.
    #[arg(long, default_value_t = 600.0)]
    pub duration: f64,
    /// Filter step and noise sample time, s, 0.0001 to 1.
    #[arg(long, default_value_t = 0.001)]
    pub dt: f64,
    /// Seed of the four turbulence noise streams.
    #[arg(long, default_value_t = 1, value_parser = whole(0, u64::MAX))]
    pub seed: u64,
    /// CSV file to write.
    #[arg(long, default_value = "wind.csv")]
    pub out: PathBuf,
    /// b, the span of the angular-rate filters, m (default 2 l of the default vehicle).
    #[arg(long, default_value_t = VehicleParams::default().span)]
    pub span: f64,
}

/// Check every argument before anything is written; returns the number of rows.
fn validate(args: &WindArgs) -> Result<u64> {
    let check = |flag: &str, range: Range, value: f64| {
        if range.contains(value) {
            Ok(())
        } else {
            Err(anyhow::anyhow!("{flag} {} is not allowed: expected {}", number(value), range.allowed()))
        }
    };
    check("--w20", WindParams::W20, args.w20)?;
    if !(args.altitude.is_finite() && args.altitude >= 0.0 && args.altitude < MAXIMUM_ALTITUDE) {
        bail!(
            "--altitude {} is not allowed: expected a height in [0, {MAXIMUM_ALTITUDE}) m (the low-altitude Dryden model holds \
             below 1000 ft)",
            number(args.altitude)
        );
    }
    check("--dt", DT, args.dt)?;
    check("--duration", DURATION, args.duration)?;
    check("--span", VehicleParams::SPAN, args.span)?;
    // Rows at t = i dt for t < duration; the 1e-9 keeps 600 / 0.001 at 600 000, not 600 001.
    let rows = (args.duration / args.dt - 1e-9).ceil();
    if rows < 2.0 {
        bail!("--duration {} is not allowed: with --dt {} that is {rows} row(s); at least 2 steps are needed", args.duration, args.dt);
    }
    if rows > MAXIMUM_ROWS {
        bail!(
            "--duration {} is not allowed: with --dt {} that is {rows:e} rows; at most {MAXIMUM_ROWS:e} are allowed",
            args.duration,
            args.dt
        );
    }
    Ok(rows as u64)
}

/// Running mean and variance (Welford), per channel.
#[derive(Default, Clone, Copy)]
struct Moments {
    count: u64,
    mean: f64,
    m2: f64,
}

impl Moments {
    fn push(&mut self, x: f64) {
        self.count += 1;
        let delta = x - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (x - self.mean);
    }

    fn sample_std(&self) -> f64 {
        (self.m2 / (self.count - 1) as f64).sqrt()
    }
}

/// |H_c(j omega)|^2 of docs/model.md §6 for the angular-rate channels c = p, q, r.
fn rate_gain_squared(channel: char, scales: &TurbulenceScales, span: f64, omega: f64) -> f64 {
    let v = scales.airspeed;
    let second_order = |sigma: f64, length: f64| {
        let a = length / v * omega;
        sigma * sigma * length / (PI * v) * (1.0 + 3.0 * a * a) / (1.0 + a * a).powi(2)
    };
    match channel {
        'p' => {
            let a = 4.0 * span / (PI * v) * omega;
            scales.sigma_w.powi(2) * (0.8 / v) * (PI / (4.0 * span)).powf(1.0 / 3.0) / (scales.length_w.powf(2.0 / 3.0) * (1.0 + a * a))
        }
        'q' => {
            let a = 4.0 * span / (PI * v) * omega;
            (omega / v).powi(2) / (1.0 + a * a) * second_order(scales.sigma_w, scales.length_w)
        }
        'r' => {
            let a = 3.0 * span / (PI * v) * omega;
            (omega / v).powi(2) / (1.0 + a * a) * second_order(scales.sigma_v, scales.length_v)
        }
        _ => unreachable!("angular-rate channels are p, q and r"),
    }
}

/// sigma^2 = (1/2pi) * integral over (-inf, inf) of pi |H|^2 = integral over (0, inf) of |H|^2,
/// by Simpson's rule in ln(omega) from 1e-9 to 1e9 rad/s (the integrands are flat or rising below
/// and fall at least as 1/omega^2 above, so the cut tails are negligible).
fn rate_std(channel: char, scales: &TurbulenceScales, span: f64) -> f64 {
    let (lo, hi) = ((1e-9f64).ln(), (1e9f64).ln());
    let n = 7200;
    let h = (hi - lo) / n as f64;
    let sum: f64 = (0..=n)
        .map(|i| {
            let omega = (lo + i as f64 * h).exp();
            let weight = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            weight * rate_gain_squared(channel, scales, span, omega) * omega
        })
        .sum();
    (sum * h / 3.0).sqrt()
}

fn write_series(file: File, turbulence: &mut DrydenTurbulence, args: &WindArgs, rows: u64) -> Result<[Moments; 6]> {
    let mut writer = csv::WriterBuilder::new().buffer_capacity(1 << 20).from_writer(file);
    let mut moments = [Moments::default(); 6];
    writer.write_record(std::iter::once("t").chain(Gust::COLUMNS.iter().copied()))?;
    for i in 0..rows {
        let gust = turbulence.step(args.altitude)?;
        let values = gust.to_array();
        for (m, &x) in moments.iter_mut().zip(&values) {
            m.push(x);
        }
        for value in std::iter::once(i as f64 * args.dt).chain(values) {
            graph::trajectory::write_number(&mut writer, value)?;
        }
        writer.write_record(None::<&[u8]>)?;
    }
    writer.flush()?;
    Ok(moments)
}

pub fn run(args: WindArgs) -> Result<()> {
    let rows = validate(&args).map_err(bad_input)?;
    let scales = TurbulenceScales::new(args.w20, args.altitude).map_err(bad_input)?;
    let mut turbulence = DrydenTurbulence::new(args.w20, args.span, args.dt, 1, args.altitude, args.seed).map_err(bad_input)?;
    let file = File::create(&args.out).with_context(|| format!("cannot write --out {}", args.out.display())).map_err(bad_input)?;
    let moments = match write_series(file, &mut turbulence, &args, rows) {
        Ok(moments) => moments,
        Err(error) => {
            // Leave no partial file behind.
            crate::checks::remove_partial(&args.out);
            return Err(records_not_written(error.context(format!("writing {} failed", args.out.display()))));
        }
    };
    println!(
        "wrote {rows} rows to {} (W20 = {} m/s, altitude {} m, V = {} m/s, span {} m, dt = {} s, seed {})",
        args.out.display(),
        args.w20,
        args.altitude,
        scales.airspeed,
        args.span,
        args.dt,
        args.seed
    );
    println!("the filters start at rest: a record of a few correlation times reads low");
    println!("{:<8}{:>14}{:>14}  unit", "channel", "sample std", "model std");
    let model = [
        scales.sigma_u,
        scales.sigma_v,
        scales.sigma_w,
        rate_std('p', &scales, args.span),
        rate_std('q', &scales, args.span),
        rate_std('r', &scales, args.span),
    ];
    for (i, name) in Gust::COLUMNS.iter().enumerate() {
        let unit = if i < 3 { "m/s" } else { "rad/s" };
        println!("{name:<8}{:>14.6}{:>14.6}  {unit}", moments[i].sample_std(), model[i]);
    }
    Ok(())
}
