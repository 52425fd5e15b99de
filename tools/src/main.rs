//! `kestrel`: the supervisor CLI. It parses the command line, builds what each command needs
//! from the libraries, and reports; the physics and control live in the pure crates.

mod bench;
mod bench_role;
mod config_cmd;
mod fly;
mod fly_report;
mod open_loop;
mod plots;
mod progress;
mod record;
mod report;
mod report_json;
mod sim;
mod summary;
mod swap_cmd;
mod sweep;
mod table;
mod wind;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "kestrel", version, about = "Real-time shared-memory quadrotor control runtime (DSMNDOBC)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a Dryden turbulence series to CSV and compare its statistics with the model.
    Wind(wind::WindArgs),
    /// Drive the plant open loop from a CSV of rotor thrusts and write the true state.
    OpenLoop(open_loop::OpenLoopArgs),
    /// Run scenarios in process, controllers side by side, in the layout of the paper's tables.
    Sim(sim::SimArgs),
    /// Sweep the wind speed: divergence, error and rotor saturation per controller.
    Sweep(sweep::SweepArgs),
    /// Print the default configuration, or check a configuration file.
    Config(config_cmd::ConfigArgs),
    /// Fly the process graph: plant, observer and controller as processes over iceoryx2.
    Fly(fly::FlyArgs),
    /// Rebuild a run directory's report, tables, plots and HTML page without re-running it;
    /// `--compare RUN_A RUN_B` sets two runs side by side.
    Report(report::ReportArgs),
    /// Replace the controller of a running flight: a law (`--to`) or an executable (`--exec`).
    Swap(swap_cmd::SwapArgs),
    /// Latency and deadline compliance of the graph against the machine's own timer and
    /// transport floors, per waiting strategy and placement.
    Bench(bench::BenchArgs),
    /// One bare process of `kestrel bench`'s floors (started by `kestrel bench`).
    #[command(hide = true)]
    BenchRole(bench_role::BenchRoleArgs),
    /// One role process of a flight (started by `kestrel fly`).
    #[command(hide = true)]
    Role(fly::RoleArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // One message a person can act on: the error and its causes, no backtrace.
            eprintln!("error: {error:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Wind(args) => wind::run(args),
        Command::OpenLoop(args) => open_loop::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Config(args) => config_cmd::run(args),
        Command::Fly(args) => fly::run(args),
        Command::Report(args) => report::run(args),
        Command::Swap(args) => swap_cmd::run(args),
        Command::Role(args) => fly::run_role(args),
        Command::Bench(args) => bench::run(args),
        Command::BenchRole(args) => bench_role::run(args),
    }
}
