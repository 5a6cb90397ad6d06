//! Command-line interface: argument structs and dispatch.

mod bench;
mod config;
mod env;
mod eval;
mod output;
mod paper;
mod plot;
mod render;
mod report;
pub mod signals;
mod sweep;
mod train;

use clap::{Parser, Subcommand};
use srsv_envs::EnvError;

/// SrSv multi-agent reinforcement learning on Burn.
#[derive(Debug, Parser)]
#[command(name = "srsv", version, about, long_about = None, after_help = EXIT_CODES)]
pub struct Cli {
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    command: Command,
}

/// What `srsv --help` says about exit codes.
const EXIT_CODES: &str = "Exit codes:
  0    success
  1    an internal failure (a bug, or the file system)
  2    bad input: a file, key, value or flag (one line names it; nothing is written)
  3    training diverged (the checkpoints keep the last good epoch)
  130  stopped by SIGINT, 143 by SIGTERM (a run keeps its last epoch: resume it)";

#[derive(Debug, Subcommand)]
enum Command {
    /// Train from a TOML experiment config (or resume a run).
    #[command(after_help = "Examples:
  srsv train --config configs/quickstart.toml
  srsv train --config configs/smac_3m.toml --seed 2 --set ppo.lr=3e-4
  srsv train --resume runs/quickstart-20261220-130000 --set train.epochs=200")]
    Train(train::TrainArgs),
    /// Evaluate a policy at one or more populations (mean ± std over episodes x seeds).
    #[command(after_help = "Examples:
  srsv eval --checkpoint runs/RUN --agents 8,64,256,1024 --episodes 20
  srsv eval --checkpoint runs/RUN --agents 1024 --episodes 1 --record ep.jsonl
  srsv eval --sweep sweeps/paper/table1_claims_laptop --checkpoint epoch-100 --agents 8,1024
  srsv eval --env smac --map 3m --policy heuristic --episodes 10")]
    Eval(eval::EvalArgs),
    /// Draw a recorded episode (`--record`) as SVG or PNG, or animate it as a GIF.
    #[command(after_help = "Examples:
  srsv eval --checkpoint runs/RUN --episodes 1 --record ep.jsonl && srsv render ep.jsonl -o ep.png
  srsv render ep.jsonl -o ep.gif --stride 4 --trail 30 --width 560")]
    Render(render::RenderArgs),
    /// Draw learning curves of runs.
    #[command(after_help = "Examples:
  srsv plot runs/RUN -o curves.png
  srsv plot runs/A runs/B --metric success_ratio --source eval -o curves.svg")]
    Plot(plot::PlotArgs),
    /// Benchmarks.
    #[command(after_help = "Examples:
  srsv bench env --env dubins --agents 1024
  srsv bench train-step --shapes 3200x8 --threads 2")]
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
    /// Describe an env: agents, actions, observation and state sizes.
    #[command(after_help = "Examples:
  srsv env info --env smac --map 3s5z
  srsv env maps")]
    Env {
        #[command(subcommand)]
        what: env::EnvCommand,
    },
    /// The paper's tables (population, SRT/ATT), curves and a marl-eval export of a sweep.
    #[command(after_help = "Examples:
  srsv report sweeps/NAME
  srsv report sweeps/NAME --table population --label srsv=SrSv --tidy tidy/ -o report.md
  srsv report sweeps/NAME --format latex --curves curves/ --marl-eval export.json")]
    Report(report::ReportArgs),
    /// The paper's tables and figures as claim files (configs/paper): train their sweeps and
    /// decide their claims over seeds.
    #[command(after_help = "Examples:
  srsv paper list
  srsv paper run table3 --budget laptop --jobs 2 && srsv paper report table3")]
    Paper {
        #[command(subcommand)]
        what: paper::PaperCommand,
    },
    /// Run a grid of experiments from a sweep file, or show a sweep's state.
    #[command(after_help = "Examples:
  srsv sweep run configs/sweeps/dubins8_srsv_mat.toml --jobs 2
  srsv sweep status sweeps/dubins8_srsv_mat")]
    Sweep {
        #[command(subcommand)]
        what: sweep::SweepCommand,
    },
    /// Inspect experiment configs.
    #[command(after_help = "Example:
  srsv config show --config configs/quickstart.toml")]
    Config {
        #[command(subcommand)]
        what: config::ConfigCommand,
    },
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Render(a) => render::run(a),
        Command::Bench { what } => bench::run(what),
        Command::Config { what } => config::run(what),
        Command::Sweep { what } => sweep::run(what),
        Command::Paper { what } => paper::run(what),
        Command::Report(a) => report::run(a),
        Command::Env { what } => env::run(what),
    }
}

/// 2 for bad input, 1 for internal failures.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if let Some(t) = e.downcast_ref::<srsv_train::Error>() {
        return t.exit_code();
    }
    if e.downcast_ref::<srsv_train::ConfigError>().is_some() || e.downcast_ref::<EnvError>().is_some() {
        return 2;
    }
    if e.downcast_ref::<UsageError>().is_some() {
        return 2;
    }
    1
}

/// A bad flag value found after clap's own parsing.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// The SMAC env `env` on each map of a comma-separated list.
pub fn with_maps(env: &srsv_envs::EnvConfig, maps: &str) -> Result<Vec<srsv_envs::EnvConfig>, anyhow::Error> {
    let srsv_envs::EnvConfig::Smac(c) = env else {
        return Err(UsageError("--map applies to --env smac".into()).into());
    };
    maps.split(',')
        .map(|m| m.trim())
        .map(|m| {
            if m.is_empty() {
                return Err(UsageError(format!("--map {maps:?}: an empty map name in the list")).into());
            }
            let cfg = srsv_envs::EnvConfig::Smac(srsv_envs::smac::SmacConfig {
                map: m.to_string(),
                map_file: None,
                ..c.clone()
            });
            cfg.validate()?;
            Ok(cfg)
        })
        .collect()
}

/// `--max-memory SIZE` (clap value parser).
pub fn parse_max_memory(s: &str) -> Result<u64, String> {
    srsv_train::memory::parse_size(s)
}

/// Parses a comma-separated list of populations, e.g. `8,64,1024`.
pub fn parse_agents(s: &str) -> Result<Vec<usize>, UsageError> {
    s.split(',')
        .map(|x| x.trim())
        .map(|x| x.parse::<usize>().map_err(|_| UsageError(format!("--agents: `{x}` is not a number of agents"))))
        .collect::<Result<Vec<_>, _>>()
        .and_then(|v| match v.iter().find(|&&n| n == 0) {
            Some(_) => Err(UsageError(format!("--agents {s}: every population needs at least one agent"))),
            None if v.is_empty() => Err(UsageError("--agents: empty list".into())),
            None => Ok(v),
        })
}
