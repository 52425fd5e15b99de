//! `kestrel report`: what a run directory holds (docs/architecture.md §11), rebuilt without re-running.
//! The figures — tracking (docs/model.md §16), the deadline ledger and the misses (docs/architecture.md §5), the
//! truth digest (docs/architecture.md §6) — are recomputed from the flight log (`flight.mcap`) and set
//! against the run's own `report.json`; the text report is rendered from them by
//! [`crate::flight::text::render`]; the plots and a self-contained `report.html` are written
//! beside. `--compare` sets two runs side by side: their tables, overlaid plots, and whether
//! their truth streams are equal or from which tick they differ.
//!
//! A flight log whose writer never finished it (the monitor killed, a full disk, a power cut)
//! is read up to its last complete chunk: the report says `partial: ends at tick N (why)`,
//! rebuilds and plots the ticks the log holds, and sets only those against `report.json`.

mod compare;
mod plotting;
mod rebuild;
mod run_dir;
mod single;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;

pub use compare::{compare_runs, first_difference};
pub use rebuild::{rebuild, PartialFigures, Rebuilt, RebuiltFigures};
pub use run_dir::Run;
pub use single::write_replayed_report;
use single::{report, write_trajectory};

#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// The run directory that `kestrel fly` wrote; with --compare, two of them.
    #[arg(required = true, num_args = 1..=2, value_name = "RUN")]
    pub runs: Vec<PathBuf>,
    /// Set two runs side by side: `kestrel report --compare RUN_A RUN_B`.
    #[arg(long)]
    pub compare: bool,
    /// Where the plots, `rebuilt.json` and the HTML page go (default: the run directory; with
    /// --compare, `RUN_A/compare-<name of RUN_B>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the run's `trajectory.csv` (a row per tick, the columns `kestrel sim
    /// --trajectory` writes) into the output directory, derived from a re-run of the flight log
    /// that is checked against it.
    #[arg(long, conflicts_with = "compare")]
    pub csv: bool,
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    match (args.compare, args.runs.as_slice()) {
        (false, [dir]) => {
            report(dir, args.out.as_deref())?;
            if args.csv {
                write_trajectory(dir, args.out.as_deref().unwrap_or(dir))?;
            }
            Ok(())
        }
        (true, [a, b]) => compare_runs(a, b, args.out.as_deref()),
        (false, _) => bail!("kestrel report takes one run directory; to set two side by side: kestrel report --compare RUN_A RUN_B"),
        (true, _) => bail!("--compare takes two run directories: kestrel report --compare RUN_A RUN_B"),
    }
}
