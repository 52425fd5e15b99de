//! A progress bar over a batch of in-process runs.

use graph::{run_batch, Job, RunOutcome};
use indicatif::{ProgressBar, ProgressStyle};

/// Run `jobs` on `threads` workers with a progress bar in ticks; fail on the first run error.
pub fn run_with_progress(jobs: &[Job], threads: usize) -> anyhow::Result<Vec<RunOutcome>> {
    let total: u64 = jobs.iter().map(|j| j.config.scenario().ticks(j.config.plant.dt)).sum();
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {percent:>3}% {human_pos}/{human_len} ticks, eta {eta}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let results = run_batch(jobs, threads, &|ticks| bar.inc(ticks));
    bar.finish_and_clear();
    results.into_iter().map(|r| r.map_err(anyhow::Error::from)).collect()
}
