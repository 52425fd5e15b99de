//! Kestrel's commands as a library: the flight supervisor (`flight`), which `kestrel fly`,
//! `kestrel bench` and the tests call; and one module per command of the `kestrel` program
//! (`cli`), each a thin layer over the graph (`kestrel-graph`) and the runtime
//! (`kestrel-runtime`).

/// Write with `$how` (`writeln` or `write`) to `$stream` and ignore the error: the one body of
/// [`say!`], [`say_text!`], [`note!`] and [`note_text!`].
macro_rules! write_or_lose {
    ($stream:expr, $how:ident, $($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = $how!($stream, $($arg)*);
    }};
}

/// A line to stdout for a command that supervises processes (`fly`, `swap`, `bench`, `join`):
/// such a command ignores SIGPIPE (`cli.rs`), so a reader that went away (`kestrel fly | head
/// -1`) loses the text, never the flight or its clean-up; the records hold what it said.
/// `println!` would panic there instead.
macro_rules! say {
    ($($arg:tt)*) => { write_or_lose!(std::io::stdout(), writeln, $($arg)*) };
}

/// [`say!`] without the line's end.
macro_rules! say_text {
    ($($arg:tt)*) => { write_or_lose!(std::io::stdout(), write, $($arg)*) };
}

/// [`say!`] for stderr: a flight's notes (a failover, a lost process) to a reader that may be
/// gone (`kestrel fly 2>&1 | head`).
macro_rules! note {
    ($($arg:tt)*) => { write_or_lose!(std::io::stderr(), writeln, $($arg)*) };
}

/// [`note!`] without the line's end.
macro_rules! note_text {
    ($($arg:tt)*) => { write_or_lose!(std::io::stderr(), write, $($arg)*) };
}

pub mod bench;
pub mod checks;
pub mod clean;
pub mod cli;
pub mod config_cmd;
pub mod exit;
pub mod flight;
pub mod fly;
pub mod hosts;
pub mod join;
pub mod open_loop;
pub mod operate_cmd;
pub mod page;
pub mod plots;
pub mod progress;
pub mod record;
pub mod replay;
pub mod report;
pub mod report_json;
pub mod set_cmd;
pub mod sim;
pub mod summary;
pub mod swap_cmd;
pub mod sweep;
pub mod table;
pub mod wind;
