//! `kestrel`: the supervisor CLI. It parses the command line, builds what each command needs
//! from the libraries, and reports; the physics and control live in the pure crates.

mod open_loop;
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
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Wind(args) => wind::run(args),
        Command::OpenLoop(args) => open_loop::run(args),
    }
}
