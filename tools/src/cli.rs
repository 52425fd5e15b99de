//! The `kestrel` command line: one subcommand per job, each a thin layer over this crate's
//! library and the graph's; every bad flag gets one line naming it, its value and what is
//! allowed, and nothing starts. The exit status says what happened (`exit.rs`, README "Exit
//! status"); errors become codes here, at the edge of the program.

use clap::error::{ContextKind, ContextValue, ErrorKind};
use clap::{CommandFactory, Parser, Subcommand};

use crate::bench::{self, loops, remote, role, soak};
use crate::exit::{exit_code_of, with_exit, Exit};
use crate::{clean, config_cmd, fly, join, open_loop, operate_cmd, replay, report, set_cmd, sim, swap_cmd, sweep, wind};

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
    /// Run a role of a flight whose plant is on another host (`kestrel fly --listen ADDR
    /// --remote ROLE` there): this host runs it against its own shared memory, and the link
    /// carries its channels.
    Join(join::JoinArgs),
    /// Rebuild a run directory's report, tables, plots and HTML page without re-running it;
    /// `--compare RUN_A RUN_B` sets two runs side by side.
    Report(report::ReportArgs),
    /// Re-simulate a flight from its records in process, bit for bit, and say whether it
    /// reproduces the flight (`bit-exact`) or where it first differs.
    Replay(replay::ReplayArgs),
    /// Replace the controller of a running flight: a law (`--to`) or an executable (`--exec`).
    Swap(swap_cmd::SwapArgs),
    /// Change parameters of a running flight (a law's gains, the outer loop's, the reference's
    /// offset), all at one tick, recorded so that `kestrel replay` reproduces the flight.
    Set(set_cmd::SetArgs),
    /// Stop a running flight at the next tick boundary, as Ctrl-C on it would.
    Stop(operate_cmd::StopArgs),
    /// Do a fault to a process of a running flight, now: kill it, or stop it for a while.
    Fault(operate_cmd::FaultArgs),
    /// Remove what flights whose supervisor died left in shared memory (`--dry-run`: list it).
    Clean(clean::CleanArgs),
    /// Latency and deadline compliance of the graph against the machine's own timer and
    /// transport floors, per waiting strategy and placement.
    Bench(bench::BenchArgs),
    /// One bare process of `kestrel bench`'s floors (started by `kestrel bench`).
    #[command(hide = true)]
    BenchRole(role::BenchRoleArgs),
    /// The stand-in of a role on another host (started by `kestrel fly --remote`).
    #[command(hide = true)]
    Link(join::LinkArgs),
    /// One role process of a flight (started by `kestrel fly`).
    #[command(hide = true)]
    Role(RoleArgs),
}

/// `kestrel role NAME <protocol flags>`.
#[derive(clap::Args, Debug)]
pub struct RoleArgs {
    /// plant, observer, controller or monitor.
    role: String,
    /// The runtime's protocol flags, and the role's own.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    args: Vec<String>,
}

/// The `kestrel` command line as clap describes it: every subcommand and argument, with its
/// help text (what `--help` prints, and what the tests walk).
pub fn command() -> clap::Command {
    Cli::command()
}

/// Run `kestrel` with this process's arguments; the exit code (`exit::Exit`).
pub fn main() -> std::process::ExitCode {
    // Whatever this process creates — shared memory, run directories, records — is its
    // owner's alone (docs/architecture.md §9).
    runtime::runs::owner_only_files();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(error) if matches!(error.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) => error.exit(),
        Err(error) => {
            eprintln!("error: {}", one_line(&error));
            return Exit::BadInput.into();
        }
    };
    // A command that only prints ends quietly when its reader goes (`kestrel sim | head`), as
    // other Unix tools do, instead of panicking on the broken pipe. The supervisors (`fly`,
    // `swap`, `bench`) and the roles keep ignoring SIGPIPE: a dead reader must not kill a
    // flight without its clean-up.
    if !matches!(
        cli.command,
        Command::Fly(_)
            | Command::Join(_)
            | Command::Link(_)
            | Command::Swap(_)
            | Command::Set(_)
            | Command::Stop(_)
            | Command::Fault(_)
            | Command::Bench(_)
            | Command::BenchRole(_)
            | Command::Role(_)
    ) {
        // SAFETY: setting a signal's disposition to its default, before any other thread runs.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    // A panic is a bug: its message is printed by the panic hook, and it ends as a failure.
    match std::panic::catch_unwind(move || run(cli.command)) {
        Ok(Ok(())) => Exit::Completed.into(),
        Ok(Err(error)) => {
            // One message a person can act on: the error and its causes, no backtrace.
            eprintln!("error: {error:#}");
            exit_code_of(&error).into()
        }
        Err(_) => Exit::Failed.into(),
    }
}

/// A command-line error as one line: the flag, the value and what is allowed.
fn one_line(error: &clap::Error) -> String {
    let text = |kind| match error.get(kind) {
        Some(ContextValue::String(s)) => Some(s.clone()),
        _ => None,
    };
    let flag = text(ContextKind::InvalidArg).map(|arg| arg.split(' ').next().unwrap_or_default().to_string());
    match (error.kind(), flag, text(ContextKind::InvalidValue), error.get(ContextKind::ValidValue)) {
        // A value parser of ours (`checks::whole`) says what it expected.
        (ErrorKind::ValueValidation, Some(flag), Some(value), _)
            if std::error::Error::source(error).is_some_and(|e| e.to_string().starts_with("expected ")) =>
        {
            let expected = std::error::Error::source(error).map(|e| e.to_string()).unwrap_or_default();
            format!("{flag} {value:?} is not allowed: {expected}")
        }
        (ErrorKind::InvalidValue, Some(flag), Some(value), Some(ContextValue::Strings(valid))) => {
            let allowed = match valid.split_last() {
                Some((last, [])) => last.clone(),
                Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
                None => String::new(),
            };
            format!("{flag} {value:?} is not allowed: expected {allowed}")
        }
        _ => {
            // clap's message up to its usage, as one line (a missing argument is named on the
            // line after "were not provided:").
            let rendered = error.render().to_string();
            let message: Vec<&str> = rendered
                .lines()
                .map(str::trim)
                .skip_while(|l| l.is_empty())
                .take_while(|l| !l.is_empty() && !l.starts_with("Usage:"))
                .collect();
            message.join(" ").trim_start_matches("error: ").to_string()
        }
    }
}

fn run(command: Command) -> anyhow::Result<()> {
    // The commands whose failures do not carry their own exit status yet end with 2, bad input,
    // as every failure did before the codes were told apart; `sim`, `sweep`, `wind`,
    // `open-loop`, `config` and `fly` tell theirs.
    let untyped_is_bad_input = |result: anyhow::Result<()>| result.map_err(|e| with_exit(e, Exit::BadInput));
    match command {
        Command::Wind(args) => wind::run(args),
        Command::OpenLoop(args) => open_loop::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Config(args) => config_cmd::run(args),
        Command::Fly(args) => fly::run(args),
        Command::Join(args) => join::run_join(args),
        Command::Link(args) => join::run_link(args),
        Command::Report(args) => untyped_is_bad_input(report::run(args)),
        Command::Replay(args) => replay::run(args),
        Command::Swap(args) => untyped_is_bad_input(swap_cmd::run(args)),
        Command::Set(args) => untyped_is_bad_input(set_cmd::run(args)),
        Command::Stop(args) => untyped_is_bad_input(operate_cmd::run_stop(args)),
        Command::Fault(args) => untyped_is_bad_input(operate_cmd::run_fault(args)),
        Command::Clean(args) => clean::run(args),
        Command::Role(args) => {
            let role = graph::roles::RoleKind::parse(&args.role)
                .ok_or_else(|| anyhow::anyhow!("role {:?}: expected plant, observer, controller or monitor", args.role))?;
            Ok(graph::roles::run_role_process(role, args.args)?)
        }
        Command::Bench(args) if args.soak => soak::run(&args),
        Command::Bench(args) if args.remote => untyped_is_bad_input(remote::run(&args)),
        Command::Bench(args) if args.inprocess || args.lockstep => untyped_is_bad_input(loops::run(&args)),
        Command::Bench(args) => untyped_is_bad_input(bench::run(args)),
        Command::BenchRole(args) => role::run(args),
    }
}
