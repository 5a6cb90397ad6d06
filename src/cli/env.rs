//! `srsv env info` and `srsv env maps`.

use clap::Subcommand;
use serde_json::json;
use srsv_envs::MultiAgentEnv;
use srsv_envs::smac::Smac;
use srsv_train::config::env_with_overrides;

use super::output::print_table;

#[derive(Debug, Subcommand)]
pub enum EnvCommand {
    /// Agents, actions, observation and state sizes of an env (per map for SMAC).
    #[command(
        after_help = "Examples:\n  srsv env info --env dubins --set env.agents=1024\n  srsv env info --env smac --map 3m,3s5z,MMM2"
    )]
    Info {
        /// Env.
        #[arg(long, default_value = "dubins")]
        env: String,
        /// SMAC maps, comma separated.
        #[arg(long)]
        map: Option<String>,
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
        /// Override an env option (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// The built-in SMAC maps with their sizes: units per side, actions, observation and state
    /// widths, episode limit (a map of your own is `env.map_file`).
    #[command(after_help = "Example:\n  srsv env maps\n  srsv env maps --json")]
    Maps {
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(what: EnvCommand) -> anyhow::Result<()> {
    match what {
        EnvCommand::Info { env, map, json, sets } => info(&env, map.as_deref(), json, &sets),
        EnvCommand::Maps { json } => {
            let all = srsv_envs::smac::maps::built_in_names().join(",");
            info("smac", Some(&all), json, &[])
        }
    }
}

fn info(env: &str, map: Option<&str>, as_json: bool, sets: &[String]) -> anyhow::Result<()> {
    let cfg = env_with_overrides(env, sets)?;
    let configs = match (&cfg, &map) {
        (srsv_envs::EnvConfig::Smac(_), Some(m)) => super::with_maps(&cfg, m)?,
        (_, Some(_)) => return Err(super::UsageError("--map applies to --env smac".into()).into()),
        _ => vec![cfg],
    };
    let mut rows = Vec::new();
    for c in &configs {
        let e = c.build()?;
        let s = e.spec();
        let (n_actions, continuous) = match s.action {
            srsv_envs::ActionSpace::Discrete { n } => (n, false),
            srsv_envs::ActionSpace::Continuous { dim } => (dim, true),
        };
        let mut row = json!({
            "env": c.label(),
            "n_agents": s.n_agents,
            "n_actions": n_actions,
            "continuous": continuous,
            "obs": s.obs_dim,
            "state": s.state_dim,
            "episode_limit": s.max_steps,
        });
        if let srsv_envs::EnvConfig::Smac(sc) = c {
            let m = sc.map_spec()?;
            let plain = Smac::new(srsv_envs::smac::SmacConfig { obs_agent_id: false, ..sc.clone() })?;
            let with_id = Smac::new(srsv_envs::smac::SmacConfig { obs_agent_id: true, ..sc.clone() })?;
            row["obs_smac"] = json!(plain.spec().obs_dim);
            row["obs_with_agent_id"] = json!(with_id.spec().obs_dim);
            row["max_reward"] = json!(m.max_reward(sc.reward_death, sc.reward_win));
            row["timing"] = json!(sc.timing.name());
            let groups = |g: &Vec<srsv_envs::smac::maps::Group>| {
                g.iter().map(|g| format!("{} {}", g.count, g.unit.name())).collect::<Vec<_>>().join(" + ")
            };
            row["allies"] = json!(groups(&m.allies));
            row["size"] = json!(format!("{} x {}", m.size[0], m.size[1]));
            row["enemies"] = json!(groups(&m.enemies));
        }
        rows.push(row);
    }
    if as_json {
        for r in &rows {
            println!("{r}");
        }
        return Ok(());
    }
    let smac = rows.iter().any(|r| r.get("obs_smac").is_some());
    let mut header: Vec<String> =
        ["env", "n_agents", "n_actions", "obs", "state", "episode_limit"].map(String::from).to_vec();
    if smac {
        header.splice(3..4, ["obs (SMAC)".to_string(), "obs (+agent id)".to_string()]);
        header.extend(["max_reward", "timing", "allies", "enemies", "size"].map(String::from));
    }
    let body: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let cell = |k: &str| match &r[k] {
                serde_json::Value::String(s) => s.clone(),
                v => v.to_string(),
            };
            let mut row = vec![cell("env"), cell("n_agents"), cell("n_actions")];
            if smac {
                row.extend([cell("obs_smac"), cell("obs_with_agent_id")]);
            } else {
                row.push(cell("obs"));
            }
            row.extend([cell("state"), cell("episode_limit")]);
            if smac {
                row.extend([cell("max_reward"), cell("timing"), cell("allies"), cell("enemies"), cell("size")]);
            }
            row
        })
        .collect();
    print_table(&header, &body);
    Ok(())
}
