//! The shared-memory [`Namespace`] of one run: making it and its nodes, and finding and removing
//! what a run left behind (its own at the end, a dead supervisor's runs).

use iceoryx2::prelude::*;

use super::declare::{service_name, Channel, MAX_NODES};
use super::error::{ipc, ipc_error, IpcError};
use super::node::Node;
use crate::service::KestrelService;

/// The shared-memory namespace of one run.
#[derive(Debug, Clone)]
pub struct Namespace {
    run_id: String,
    config: iceoryx2::config::Config,
}

/// What a run left behind: its files in `/dev/shm` and under its iceoryx2 root.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Leftovers {
    /// Files of its prefix in `/dev/shm`.
    pub shm_files: usize,
    /// Their size, bytes.
    pub shm_bytes: u64,
    /// Its iceoryx2 root.
    pub root: std::path::PathBuf,
    /// Files under it (directories not counted).
    pub root_files: usize,
    /// Its dead iceoryx2 nodes, whose resources iceoryx2's dead-node cleanup removed first.
    pub dead_nodes: usize,
}

/// What [`Namespace::reclaim_dead_runs`] found a run to be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunFate {
    /// Its supervisor is alive: left alone.
    Alive,
    /// Its supervisor is dead, but these processes still use its namespace (a `kestrel swap`
    /// waiting for an answer): left alone; the last of them removes it.
    InUse(Vec<u32>),
    /// Its supervisor is dead: what it left was removed (in a dry run: would be).
    Reclaimed(Leftovers),
}

/// A run [`Namespace::reclaim_dead_runs`] looked at.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunReport {
    /// Its id.
    pub run_id: String,
    /// What it was found to be, and what was done.
    pub fate: RunFate,
}

impl Namespace {
    /// The iceoryx2 prefix of a run: `kestrel_<run-id>_`.
    pub fn prefix(run_id: &str) -> String {
        format!("kestrel_{run_id}_")
    }

    /// The iceoryx2 root path of a run: a private directory of its own in memory
    /// ([`crate::runs::root`]).
    pub fn root(run_id: &str) -> std::path::PathBuf {
        crate::runs::root(run_id)
    }

    /// The namespace of `run_id`. Every file the process creates from now on is its owner's
    /// alone ([`crate::runs::owner_only_files`]); the base is made if missing, and the base and
    /// the run's root (made by [`Namespace::node`]) are refused if they are not private
    /// directories of this user's.
    pub fn new(run_id: &str) -> Result<Self, IpcError> {
        crate::runs::owner_only_files();
        // Kestrel configures iceoryx2 in code; its notice about a missing config file is noise.
        set_log_level(LogLevel::Error);
        if !crate::runs::valid_run_id(run_id) {
            return Err(IpcError::kestrel(format!("run id {run_id:?}: expected up to 64 letters, digits, - and _")));
        }
        // The base holds the run's lock; the root, iceoryx2's files.
        crate::runs::ensure_base().map_err(|e| IpcError::kestrel(e.to_string()))?;
        let root = crate::runs::check_root(run_id).map_err(|e| IpcError::kestrel(e.to_string()))?;
        crate::runs::check_socket_paths(&root, run_id).map_err(IpcError::kestrel)?;
        let mut config = iceoryx2::config::Config::default();
        // Processes that may open one channel: every role, every controller generation, every
        // `kestrel swap` waiting (iceoryx2's defaults are 20 and 36).
        config.defaults.publish_subscribe.max_nodes = MAX_NODES;
        config.defaults.event.max_nodes = MAX_NODES;
        config.global.prefix = ipc!(FileName::new(Self::prefix(run_id).as_bytes()), "prefix for run {run_id}")?;
        let root_text = format!("{}/", root.display());
        config.global.set_root_path(&ipc!(Path::new(root_text.as_bytes()), "root path {root_text}")?);
        Ok(Self { run_id: run_id.to_string(), config })
    }

    /// The run's id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// A node of this namespace that leaves signals to Kestrel. The run's root is made here
    /// (0700) if it is missing, not before: a process that only looks a run up leaves nothing.
    pub fn node(&self, name: &str) -> Result<Node, IpcError> {
        crate::runs::ensure_root(&self.run_id).map_err(|e| IpcError::kestrel(e.to_string()))?;
        let node_name = ipc!(NodeName::new(name), "node name {name}")?;
        let inner = NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<KestrelService>()
            .map_err(|e| {
                let mut error = ipc_error(format!("create node {name} in run {}", self.run_id))(&e);
                let untrusted = Self::untrusted(&self.run_id);
                if !untrusted.is_empty() {
                    error.detail = format!(
                        "{}; another user made files of this run, which it refuses: {} (remove them as root, and fly again)",
                        error.detail,
                        untrusted.join("; ")
                    );
                }
                error
            })?;
        Ok(Node { inner, run_id: self.run_id.clone() })
    }

    /// The run's files in `/dev/shm` that are not its owner's alone, and why.
    pub fn untrusted(run_id: &str) -> Vec<String> {
        Self::shm_files(run_id).iter().filter_map(|(path, _)| crate::service::untrusted_shm_file(path)).collect()
    }

    /// The run's files in `/dev/shm`, with their sizes.
    fn shm_files(run_id: &str) -> Vec<(std::path::PathBuf, u64)> {
        let prefix = Self::prefix(run_id);
        let Ok(entries) = std::fs::read_dir("/dev/shm") else { return Vec::new() };
        entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| {
                let size = e.metadata().map_or(0, |m| m.len());
                (e.path(), size)
            })
            .collect()
    }

    /// Take run id `run_id` for a new run: its lock ([`crate::runs::RunLock`]), whose release
    /// removes what is left of the run's namespace ([`Namespace::cleanup`]).
    pub fn take_run(run_id: &str) -> std::io::Result<crate::runs::RunLock> {
        crate::runs::RunLock::acquire(run_id, Self::cleanup)
    }

    /// Remove everything the run left in `/dev/shm` and its root path. Call it when no process
    /// of the run is alive. The base stays: it is this user's, and holds only locks.
    pub fn cleanup(run_id: &str) {
        use std::os::unix::fs::MetadataExt;
        let euid = crate::runs::euid();
        for (path, _) in Self::shm_files(run_id) {
            // Only this user's own: another user's file is theirs to remove.
            if std::fs::symlink_metadata(&path).is_ok_and(|m| m.uid() == euid) {
                let _ = std::fs::remove_file(path);
            }
        }
        let _ = std::fs::remove_dir_all(Self::root(run_id));
    }

    /// Whether the run's `channel` exists, without creating it: how a requester tells a
    /// running flight from an unknown run id.
    pub fn has_channel<T>(&self, channel: &Channel<T>) -> Result<bool, IpcError> {
        let name = service_name(&self.run_id, channel.name)?;
        ipc!(
            <KestrelService as iceoryx2::service::Service>::does_exist(
                &name,
                &self.config,
                iceoryx2::service::messaging_pattern::MessagingPattern::PublishSubscribe
            ),
            "look up channel {} of run {}",
            channel.name,
            self.run_id
        )
    }

    /// What the run still holds in `/dev/shm` (empty after a clean exit).
    pub fn leftovers(run_id: &str) -> Vec<String> {
        Self::shm_files(run_id).into_iter().filter_map(|(path, _)| path.file_name().map(|n| n.to_string_lossy().into_owned())).collect()
    }

    /// The processes of the run whose iceoryx2 nodes are alive (or cannot be judged), and the
    /// dead nodes.
    fn nodes(&self) -> (Vec<u32>, Vec<iceoryx2::node::DeadNodeView<KestrelService>>) {
        use iceoryx2::node::{NodeState, NodeView};
        let mut alive = Vec::new();
        let mut dead = Vec::new();
        let _ = iceoryx2::node::Node::<KestrelService>::list(&self.config, |state| {
            match state {
                NodeState::Alive(view) => alive.push(view.details().as_ref().map_or(0, |d| d.process_id().value() as u32)),
                NodeState::Inaccessible(_) => alive.push(0),
                NodeState::Dead(view) => dead.push(view),
                // Half made or half removed: what the prefix and root hold goes anyway.
                NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        });
        (alive, dead)
    }

    /// What run `run_id` holds now in `/dev/shm` and under its iceoryx2 root: after its flight
    /// has ended, what it left behind (nothing, after a clean end).
    pub fn left_behind(run_id: &str) -> Leftovers {
        fn count(dir: &std::path::Path) -> usize {
            std::fs::read_dir(dir).map_or(0, |entries| {
                entries.flatten().map(|e| if e.file_type().is_ok_and(|t| t.is_dir()) { count(&e.path()) } else { 1 }).sum()
            })
        }
        let shm = Self::shm_files(run_id);
        let root = Self::root(run_id);
        Leftovers { shm_files: shm.len(), shm_bytes: shm.iter().map(|(_, size)| size).sum(), root_files: count(&root), root, dead_nodes: 0 }
    }

    /// Remove what run `run_id` left, its supervisor being dead (the caller holds its lock, or
    /// the lock is gone), unless a process still uses it: iceoryx2's dead-node cleanup for its
    /// nodes, then whatever else its prefix and root hold.
    fn reclaim_run(run_id: &str, dry_run: bool) -> RunFate {
        let Ok(namespace) = Self::new(run_id) else { return RunFate::InUse(Vec::new()) };
        let (alive, dead) = namespace.nodes();
        if !alive.is_empty() {
            return RunFate::InUse(alive);
        }
        let mut leftovers = Self::left_behind(run_id);
        leftovers.dead_nodes = dead.len();
        if !dry_run {
            for node in dead {
                let _ = node.try_remove_stale_resources();
            }
            Self::cleanup(run_id);
        }
        RunFate::Reclaimed(leftovers)
    }

    /// Find this user's runs whose supervisor is dead (their lock can be taken,
    /// [`crate::runs::RunLock`]) and remove what each left — its namespace's files in
    /// `/dev/shm` and its iceoryx2 root, then its lock — unless a process still uses it. A run
    /// whose supervisor lives is never touched. `dry_run`: only say what would go. Every run
    /// that has a lock is reported.
    pub fn reclaim_dead_runs(dry_run: bool) -> Vec<RunReport> {
        use crate::runs::{lock_path, lock_state, locked_runs, remove_stale_temporary, LockState};
        let (runs, temporaries) = locked_runs();
        if !dry_run {
            for temporary in &temporaries {
                remove_stale_temporary(temporary);
            }
        }
        let mut reports = Vec::new();
        for run_id in runs {
            let fate = match lock_state(&run_id) {
                LockState::Held => RunFate::Alive,
                // Removed meanwhile by another cleaner, or the run just ended.
                LockState::Missing => continue,
                LockState::Free(lock) => {
                    let fate = Self::reclaim_run(&run_id, dry_run);
                    if !dry_run && matches!(fate, RunFate::Reclaimed(_)) {
                        // The lock goes last, while still held: a cleaner that dies half-way
                        // leaves the run for the next one.
                        let _ = std::fs::remove_file(lock_path(&run_id));
                    }
                    drop(lock);
                    fate
                }
            };
            reports.push(RunReport { run_id, fate });
        }
        reports
    }

    /// After a process of run `run_id` has closed its own node (a `kestrel swap` that outlived
    /// its flight): if the flight is over, remove what is left of its namespace, unless another
    /// process still uses it. None if the flight still runs.
    pub fn reclaim_ended(run_id: &str) -> Option<RunFate> {
        use crate::runs::{lock_path, lock_state, LockState};
        match lock_state(run_id) {
            LockState::Held => None,
            LockState::Missing => Some(Self::reclaim_run(run_id, false)),
            LockState::Free(lock) => {
                let fate = Self::reclaim_run(run_id, false);
                if matches!(fate, RunFate::Reclaimed(_)) {
                    let _ = std::fs::remove_file(lock_path(run_id));
                }
                drop(lock);
                Some(fate)
            }
        }
    }
}
