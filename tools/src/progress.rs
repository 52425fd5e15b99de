//! Progress over a batch of in-process runs: a bar on a terminal; elsewhere (a pipe, a job
//! array's log) a line on stderr at every tenth, so that a long sweep is never silent.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};

use graph::{run_batch, Job, RunOutcome, Scoring};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Run `jobs` on `threads` workers, scored as `scoring` says, with progress in ticks; fail on
/// the first run error.
pub fn run_with_progress(jobs: &[Job], threads: usize, scoring: Scoring) -> anyhow::Result<Vec<RunOutcome>> {
    let total: u64 = jobs.iter().map(|j| j.config.scenario().ticks(j.config.plant.dt)).sum();
    let on_terminal = std::io::stderr().is_terminal();
    let bar =
        ProgressBar::with_draw_target(Some(total), if on_terminal { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() });
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {percent:>3}% {human_pos}/{human_len} ticks, eta {eta}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    // The next tenth to tell of, off a terminal; workers race for it, one wins.
    let next_tenth = AtomicU64::new(1);
    let progress = |ticks: u64| {
        bar.inc(ticks);
        if on_terminal {
            return;
        }
        let tenth = bar.position().saturating_mul(10) / total.max(1);
        let next = next_tenth.load(Ordering::Relaxed);
        if tenth >= next && tenth < 10 && next_tenth.compare_exchange(next, tenth + 1, Ordering::Relaxed, Ordering::Relaxed).is_ok() {
            eprintln!("progress: {}% of {} ticks after {:.0} s", tenth * 10, total, bar.elapsed().as_secs_f64());
        }
    };
    let results = run_batch(jobs, threads, scoring, &progress);
    bar.finish_and_clear();
    results.into_iter().map(|r| r.map_err(anyhow::Error::from)).collect()
}
