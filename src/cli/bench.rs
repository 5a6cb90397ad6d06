//! `srsv bench ...`.

use clap::{Args, Subcommand};
use srsv_train::bench::bench_env;
use srsv_train::config::env_with_overrides;

use super::output::print_table;
use super::parse_agents;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Env stepping throughput (reference policy) with 1 thread and with all threads.
    Env(EnvBenchArgs),
}

#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    /// Env.
    #[arg(long, default_value = "dubins")]
    env: String,
    /// Populations, comma separated.
    #[arg(long, default_value = "8,64,256,1024")]
    agents: String,
    /// Copies per population: enough for about this many agents in total.
    #[arg(long, default_value_t = 2048)]
    target_agents: usize,
    /// Seconds of stepping to time per row (whole episodes, at least one).
    #[arg(long, default_value_t = 1.0)]
    min_seconds: f64,
    /// Threads of the "all threads" rows (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    json: bool,
    /// Override an env option (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

pub fn run(what: BenchCommand) -> anyhow::Result<()> {
    match what {
        BenchCommand::Env(a) => {
            let env = env_with_overrides(&a.env, &a.sets)?;
            let pops = parse_agents(&a.agents)?;
            let all = a.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let rows = bench_env(&env, &pops, a.target_agents, all, a.min_seconds)?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            let header: Vec<String> =
                ["env", "agents", "copies", "threads", "steps", "agent-steps/s", "env-steps/s", "episode_s"]
                    .map(String::from)
                    .to_vec();
            let body: Vec<Vec<String>> = rows
                .iter()
                .map(|r| {
                    vec![
                        r.env.clone(),
                        r.agents.to_string(),
                        r.copies.to_string(),
                        r.threads.to_string(),
                        r.steps.to_string(),
                        format!("{:.0}", r.agent_steps_per_s),
                        format!("{:.0}", r.env_steps_per_s),
                        format!("{:.3}", r.episode_s),
                    ]
                })
                .collect();
            print_table(&header, &body);
            Ok(())
        }
    }
}
