//! The program that writes a flight log, as the log names it (docs/architecture.md §11): the
//! crate version, and the git commit when it was built from a checkout (`build.rs`).

/// The workspace's version (every Kestrel crate shares it).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The commit the build started from; empty when it was not built from a git checkout.
pub const COMMIT: &str = env!("KESTREL_COMMIT");

/// `0.1.0 (commit 0123abcd…)`, or `0.1.0` outside a checkout: what a log's writer was.
pub fn program() -> String {
    describe(VERSION, COMMIT)
}

/// A program of `version` built from `commit` (empty: not from a checkout), as logs name it.
pub fn describe(version: &str, commit: &str) -> String {
    if commit.is_empty() {
        version.to_string()
    } else {
        format!("{version} (commit {commit})")
    }
}
