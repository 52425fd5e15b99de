//! Kestrel's commands as a library: the flight supervisor (`flight`), which `kestrel fly`,
//! `kestrel bench` and the tests call; and one module per command of the `kestrel` program
//! (`cli`), each a thin layer over the graph (`kestrel-graph`) and the runtime
//! (`kestrel-runtime`).

pub mod bench;
pub mod bench_role;
pub mod checks;
pub mod clean;
pub mod cli;
pub mod config_cmd;
pub mod exit;
pub mod fault_bench;
pub mod flight;
pub mod fly;
pub mod hosts;
pub mod join;
pub mod loop_bench;
pub mod open_loop;
pub mod page;
pub mod plots;
pub mod progress;
pub mod record;
pub mod remote_bench;
pub mod replay;
pub mod report;
pub mod report_json;
pub mod sim;
pub mod summary;
pub mod swap_cmd;
pub mod sweep;
pub mod table;
pub mod wind;
