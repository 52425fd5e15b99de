//! The exit status of every `kestrel` command (README, "Exit status"): one documented code per
//! kind of outcome, so that a script can tell a run that diverged from a typo in a flag.
//!
//! A command returns `anyhow::Result<()>`. The edge of the program (`cli.rs`) maps its error to
//! a code with [`exit_code_of`]: an error that carries an [`Exit`] (an [`ExitError`], made with
//! [`failure`] or [`with_exit`]) ends with that code; a configuration, placement, controller
//! setup or command-line error is bad input (2); anything else is 1.

use std::fmt;

/// How a command ended, as its exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Exit {
    /// 0: the run (or the command) completed as asked.
    Completed = 0,
    /// 1: any other failure (an error of the machine, the transport, or a bug).
    Failed = 1,
    /// 2: bad input (a flag, the configuration, an input file); nothing started.
    BadInput = 2,
    /// 3: a run diverged (`kestrel sim` and `sweep` print their tables first).
    Diverged = 3,
    /// 4: a flight lost a process it could not carry on without.
    LostProcess = 4,
    /// 5: the run completed, but its records could not be written whole (a full disk; a flight's
    /// monitor lost, so that its log has a gap).
    RecordsNotWritten = 5,
    /// 6: `kestrel replay`: everything it re-ran is bit-exact, but a controller generation is a
    /// program of one's own whose commands it took from the log instead of re-running them.
    NotRerun = 6,
    /// 130: interrupted by a signal (Ctrl-C, SIGTERM) or a stop request (`kestrel stop`), 128 +
    /// SIGINT as a shell reports it.
    Interrupted = 130,
}

impl Exit {
    /// Every status, in the order of the README's table.
    pub const ALL: [Exit; 8] = [
        Exit::Completed,
        Exit::Failed,
        Exit::BadInput,
        Exit::Diverged,
        Exit::LostProcess,
        Exit::RecordsNotWritten,
        Exit::NotRerun,
        Exit::Interrupted,
    ];

    /// The process exit code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// What the code means, in words.
    pub fn meaning(self) -> &'static str {
        match self {
            Exit::Completed => "completed",
            Exit::Failed => "failed",
            Exit::BadInput => "bad input, nothing started",
            Exit::Diverged => "diverged",
            Exit::LostProcess => "lost a process",
            Exit::RecordsNotWritten => "records not written whole",
            Exit::NotRerun => "replayed, an outside controller's commands taken from the log",
            Exit::Interrupted => "interrupted by a signal or a stop request",
        }
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(exit: Exit) -> Self {
        std::process::ExitCode::from(exit.code())
    }
}

impl fmt::Display for Exit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.code(), self.meaning())
    }
}

/// An error that says which exit status it ends the program with. It shows exactly as the
/// error it wraps (message and causes), so wrapping changes no message.
#[derive(Debug)]
pub struct ExitError {
    exit: Exit,
    error: anyhow::Error,
}

impl ExitError {
    pub fn exit(&self) -> Exit {
        self.exit
    }
}

impl fmt::Display for ExitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The wrapped error's own message; its causes follow as this error's sources.
        fmt::Display::fmt(&self.error, f)
    }
}

impl std::error::Error for ExitError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.error.source()
    }
}

/// `error`, ending the program with `exit` — unless it already carries a status of its own
/// (the more specific one, set where the failure happened, wins).
pub fn with_exit(error: impl Into<anyhow::Error>, exit: Exit) -> anyhow::Error {
    let error = error.into();
    if carried(&error).is_some() {
        return error;
    }
    ExitError { exit, error }.into()
}

/// A new error with `message`, ending the program with `exit`.
pub fn failure(exit: Exit, message: impl fmt::Display) -> anyhow::Error {
    ExitError { exit, error: anyhow::anyhow!("{message}") }.into()
}

/// `error` as bad input (2), unless it carries a status already: for `map_err` over the checks
/// a command makes before it starts anything.
pub fn bad_input(error: impl Into<anyhow::Error>) -> anyhow::Error {
    with_exit(error, Exit::BadInput)
}

/// `error` as records that could not be written (5), unless it carries a status already.
pub fn records_not_written(error: impl Into<anyhow::Error>) -> anyhow::Error {
    with_exit(error, Exit::RecordsNotWritten)
}

/// The status an [`ExitError`] in `error`'s chain carries (the outermost one).
fn carried(error: &anyhow::Error) -> Option<Exit> {
    error.chain().find_map(|cause| cause.downcast_ref::<ExitError>()).map(ExitError::exit)
}

/// The exit status `error` ends the program with: the status it carries; else 2 for the
/// library errors that mean bad input (a configuration, a placement or priority spec, a
/// controller setup file, a command line); else 1.
pub fn exit_code_of(error: &anyhow::Error) -> Exit {
    if let Some(exit) = carried(error) {
        return exit;
    }
    let bad_input = error.chain().any(|cause| {
        cause.is::<graph::ConfigError>()
            || cause.is::<runtime::placement::PlacementError>()
            || cause.is::<controller::SetupError>()
            || cause.is::<clap::Error>()
    });
    if bad_input {
        Exit::BadInput
    } else {
        Exit::Failed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_the_documented_ones() {
        let codes: Vec<u8> = Exit::ALL.iter().map(|e| e.code()).collect();
        assert_eq!(codes, [0, 1, 2, 3, 4, 5, 6, 130]);
    }

    #[test]
    fn an_error_ends_with_the_status_it_carries_and_shows_as_before() {
        let plain = anyhow::anyhow!("disk on fire");
        assert_eq!(exit_code_of(&plain), Exit::Failed);

        let diverged = failure(Exit::Diverged, "1 of 3 runs diverged");
        assert_eq!(exit_code_of(&diverged), Exit::Diverged);
        assert_eq!(format!("{diverged:#}"), "1 of 3 runs diverged");

        let caused = anyhow::anyhow!("root cause").context("cannot write trajectory.csv");
        let records = records_not_written(caused);
        assert_eq!(exit_code_of(&records), Exit::RecordsNotWritten);
        assert_eq!(format!("{records:#}"), "cannot write trajectory.csv: root cause");

        // A status set where the failure happened wins over a command's default.
        assert_eq!(exit_code_of(&bad_input(records)), Exit::RecordsNotWritten);
        // Context added above keeps the status.
        let lost = failure(Exit::LostProcess, "the observer died").context("flight 12");
        assert_eq!(exit_code_of(&lost), Exit::LostProcess);
        assert_eq!(format!("{lost:#}"), "flight 12: the observer died");
    }

    #[test]
    fn library_errors_of_bad_input_are_bad_input() {
        let config = graph::Config::from_toml("[vehicle]\nmass = -2\n", "test").unwrap_err();
        assert_eq!(exit_code_of(&anyhow::Error::from(config)), Exit::BadInput);
        let placement = runtime::placement::GraphPlacement::defaults_for(&[0, 1]).with_placement_among("pilot=0", &[0, 1]).unwrap_err();
        assert_eq!(exit_code_of(&anyhow::Error::from(placement).context("--placement")), Exit::BadInput);
    }
}
