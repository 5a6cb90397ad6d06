//! `srsv eval`.

use std::path::PathBuf;

use clap::Args;
use serde_json::json;
use srsv_train::config::env_with_overrides;
use srsv_train::evaluate::{Actor, EvalRequest, PopulationResult, ReferenceActor, ReferencePolicy, evaluate};

use super::output::print_table;
use super::{UsageError, parse_agents};

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Env to evaluate a reference policy on.
    #[arg(long, default_value = "dubins")]
    env: String,
    /// Reference policy: `nominal` (DubinsCar: zero residual, u = u_ref) or `random`.
    #[arg(long, default_value = "nominal")]
    policy: String,
    /// Populations, comma separated (e.g. 8,64,256,512,1024).
    #[arg(long, default_value = "8")]
    agents: String,
    /// Episodes per seed.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of consecutive seeds.
    #[arg(long, default_value_t = 1)]
    seeds: usize,
    /// Print one JSON object on stdout instead of a table.
    #[arg(long)]
    json: bool,
    /// Record episode 0 of the first seed to this JSONL file (see `srsv render`).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Override an env option, e.g. `--set env.area=10` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let populations = parse_agents(&a.agents)?;
    let policy: ReferencePolicy = a.policy.parse()?;
    if a.episodes == 0 {
        return Err(UsageError("--episodes must be at least 1".into()).into());
    }
    if a.seeds == 0 {
        return Err(UsageError("--seeds must be at least 1".into()).into());
    }
    let env = env_with_overrides(&a.env, &a.sets)?;
    let req = EvalRequest {
        env,
        populations,
        episodes: a.episodes,
        seed: a.seed,
        seeds: a.seeds,
        record: a.record.clone(),
        progress: !a.json,
    };
    let results = evaluate(&req, |_, seed| Ok(Box::new(ReferenceActor::new(policy, seed)) as Box<dyn Actor>))?;
    report(&req, &a.policy, &results, a.json);
    Ok(())
}

/// Prints results as a table (rows = populations) or one JSON object.
pub fn report(req: &EvalRequest, policy: &str, results: &[PopulationResult], as_json: bool) {
    if as_json {
        let pops: Vec<_> = results
            .iter()
            .map(|r| {
                let m: serde_json::Map<String, serde_json::Value> = r
                    .metrics
                    .iter()
                    .map(|(k, s)| (k.clone(), json!({"mean": s.mean, "std": s.std, "n": s.n})))
                    .collect();
                json!({"agents": r.agents, "episodes": r.episodes, "wall_s": r.wall_s, "metrics": m})
            })
            .collect();
        let seeds: Vec<u64> = (0..req.seeds as u64).map(|k| req.seed + k).collect();
        let out = json!({
            "env": req.env.name(),
            "policy": policy,
            "episodes_per_seed": req.episodes,
            "seeds": seeds,
            "populations": pops,
        });
        println!("{out}");
        return;
    }
    println!(
        "{} · policy {policy} · {} episodes x {} seeds (from seed {}) · mean ± std over episodes",
        req.env.name(),
        req.episodes,
        req.seeds,
        req.seed
    );
    let names: Vec<String> =
        results.first().map(|r| r.metrics.iter().map(|(k, _)| k.clone()).collect()).unwrap_or_default();
    let mut header = vec!["agents".to_string()];
    header.extend(names.iter().cloned());
    header.push("wall_s".into());
    let rows: Vec<Vec<String>> = results
        .iter()
        .map(|r| {
            let mut row = vec![r.agents.to_string()];
            for n in &names {
                let s = r.get(n).expect("same metrics for every population");
                let p = if n == "return" || n == "length" { 1 } else { 3 };
                row.push(format!("{s:.p$}"));
            }
            row.push(format!("{:.2}", r.wall_s));
            row
        })
        .collect();
    print_table(&header, &rows);
    if let Some(p) = &req.record {
        println!("recorded episode 0 of seed {} to {}", req.seed, p.display());
    }
}
