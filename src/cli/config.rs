//! `srsv config ...`.

use std::path::PathBuf;

use clap::Subcommand;
use srsv_train::config::Experiment;

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the fully resolved config (defaults filled in, overrides applied).
    #[command(after_help = "Example:\n  srsv config show --config configs/smac_3m.toml --set ppo.clip=0.1")]
    Show {
        /// Experiment TOML.
        #[arg(long)]
        config: PathBuf,
        /// Override a key, e.g. `--set ppo.lr=3e-4` (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Remove a key of the file before the `--set`s (repeatable; a whole section too).
        #[arg(long, value_name = "KEY")]
        unset: Vec<String>,
    },
}

pub fn run(what: ConfigCommand) -> anyhow::Result<()> {
    match what {
        ConfigCommand::Show { config, sets, unset } => {
            let exp = Experiment::load_unset(&config, &sets, &unset)?;
            print!("{}", exp.to_toml_with_provenance());
            Ok(())
        }
    }
}
