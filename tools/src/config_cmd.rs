//! `kestrel config`: print the defaults, or check a file.

use std::path::PathBuf;

use clap::Args;
use graph::Config;

use crate::exit::bad_input;

#[derive(Args, Debug, Clone)]
pub struct ConfigArgs {
    /// Print every configuration field with its default, as TOML, each under a comment with
    /// its description and unit.
    #[arg(long)]
    pub print_defaults: bool,
    /// Check a configuration file: print it resolved, then a last line `# FILE: ok, ...` (a TOML
    /// comment, so that the output is still a configuration file). A bad file gets one line
    /// on stderr naming the key, the value and what is allowed, and exit status 2.
    #[arg(long)]
    pub check: Option<PathBuf>,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<()> {
    match (args.print_defaults, &args.check) {
        (true, None) => {
            print!("{}", Config::default().to_commented_toml());
            Ok(())
        }
        (false, Some(path)) => {
            let config = Config::from_file(path).map_err(bad_input)?;
            print!("{}", config.to_toml());
            // The verdict last, as a TOML comment: the output stays a configuration file.
            println!("# {}: ok, a valid configuration ({} with seed {})", path.display(), config.scenario.name, config.seed);
            for table in config.controller.laws.keys() {
                // Kestrel cannot know a law of one's own: its program checks its own table.
                println!("# [controller.laws.{table}]: carried unread to the controllers, whose program checks it as it starts");
            }
            for (table, keys) in &config.controller.tunable {
                let keys: Vec<&str> = keys.keys().map(String::as_str).collect();
                println!(
                    "# [controller.tunable.{table}]: kestrel set may change controller.laws.{table}.{{{}}} in flight",
                    keys.join(", ")
                );
            }
            Ok(())
        }
        _ => Err(bad_input(anyhow::anyhow!("kestrel config: give exactly one of --print-defaults or --check FILE"))),
    }
}
