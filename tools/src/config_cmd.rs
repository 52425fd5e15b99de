//! `kestrel config`: print the defaults, or check a file.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;
use graph::Config;

#[derive(Args, Debug, Clone)]
pub struct ConfigArgs {
    /// Print every configuration field with its default, as TOML.
    #[arg(long)]
    pub print_defaults: bool,
    /// Check a configuration file and print it resolved.
    #[arg(long)]
    pub check: Option<PathBuf>,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<()> {
    match (args.print_defaults, &args.check) {
        (true, None) => {
            print!("{}", Config::default().to_toml());
            Ok(())
        }
        (false, Some(path)) => {
            let config = Config::from_file(path)?;
            print!("{}", config.to_toml());
            Ok(())
        }
        _ => bail!("kestrel config: give exactly one of --print-defaults or --check FILE"),
    }
}
