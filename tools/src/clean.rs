//! `kestrel clean`: remove what flights whose supervisor died left in shared memory — their
//! files in `/dev/shm` and their iceoryx2 roots (docs/architecture.md §9). A run is dead when
//! its lock, which its supervisor holds for its whole life, can be taken; a live run is never
//! touched, nor a dead one that a process still uses (a `kestrel swap` waiting for an answer:
//! it removes the run itself when it ends). `kestrel fly` does the same at its start.

use clap::Args;
use runtime::channel::{Namespace, RunFate};

#[derive(Args, Debug, Clone)]
pub struct CleanArgs {
    /// Only list what would be removed.
    #[arg(long)]
    pub dry_run: bool,
}

pub fn run(args: CleanArgs) -> anyhow::Result<()> {
    let base = runtime::runs::ensure_base()?;
    let verb = if args.dry_run { "would remove" } else { "removed" };
    let mut reclaimed = 0;
    for report in Namespace::reclaim_dead_runs(args.dry_run) {
        match report.fate {
            RunFate::Reclaimed(left) => {
                reclaimed += 1;
                println!(
                    "{verb} run {} (its supervisor is dead): {} files ({:.1} MB) in /dev/shm, {} files under {}",
                    report.run_id,
                    left.shm_files,
                    left.shm_bytes as f64 / 1e6,
                    left.root_files,
                    left.root.display()
                );
            }
            RunFate::InUse(pids) => {
                let pids: Vec<String> = pids.iter().filter(|p| **p != 0).map(u32::to_string).collect();
                let who = if pids.is_empty() { "a process it cannot inspect".to_string() } else { format!("process {}", pids.join(", ")) };
                println!("kept run {}: its supervisor is dead, but {who} still uses it", report.run_id);
            }
            RunFate::Alive => println!("kept run {}: it is flying", report.run_id),
        }
    }
    // What a `kestrel join` of an earlier version left when it failed: `join-<run>-<generation>`
    // beside the roots (a join's files now live in its namespace's root, reclaimed above).
    for entry in std::fs::read_dir(&base).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(run) = name.strip_prefix("join-").and_then(|rest| rest.rsplit_once('-')).map(|(run, _)| run.to_string()) else { continue };
        if !entry.file_type().is_ok_and(|t| t.is_dir()) || runtime::runs::is_running(&run) {
            continue;
        }
        if !args.dry_run {
            let _ = std::fs::remove_dir_all(entry.path());
        }
        reclaimed += 1;
        println!("{verb} {} (left by a `kestrel join` of run {run} that ended)", entry.path().display());
    }
    if reclaimed == 0 {
        println!("nothing to remove: no dead run in {}", base.display());
    }
    Ok(())
}
