//! The program that writes a flight log, as the log names it (docs/architecture.md §11): the
//! crate version, and the git commit when it was built from a checkout (`build.rs`).

/// The workspace's version (every Kestrel crate shares it).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The commit the build started from; empty when it was not built from a git checkout.
pub const COMMIT: &str = env!("KESTREL_COMMIT");

/// `0.1.0 (commit 0123abcd…)`, or `0.1.0` outside a checkout: what a log's writer was.
pub fn program() -> String {
    if COMMIT.is_empty() {
        VERSION.to_string()
    } else {
        format!("{VERSION} (commit {COMMIT})")
    }
}
