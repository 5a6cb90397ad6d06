//! `srsv eval`.

use std::path::PathBuf;

use clap::Args;
use serde_json::json;
use srsv_train::config::{Experiment, env_with_overrides};
use srsv_train::evaluate::{
    Actor, EvalRequest, PolicyActor, PopulationResult, ReferenceActor, ReferencePolicy, evaluate,
};
use srsv_train::trainer::{eval_memory, load_for_eval};

use super::output::print_table;
use super::{UsageError, parse_agents};

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A trained model: a run folder (its best checkpoint, else the latest) or a checkpoint folder.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "policy")]
    checkpoint: Option<PathBuf>,
    /// Env to evaluate a reference policy on (with a checkpoint: the run's env).
    #[arg(long)]
    env: Option<String>,
    /// SMAC map (same as `--set env.map="M"`).
    #[arg(long)]
    map: Option<String>,
    /// Reference policy: `nominal`/`heuristic` (the env's scripted policy: DubinsCar's zero
    /// residual, u = u_ref; SMAC's attack-the-closest heuristic) or `random`.
    #[arg(long)]
    policy: Option<String>,
    /// Populations, comma separated (e.g. 8,64,256,512,1024); default: the run's or 8.
    #[arg(long)]
    agents: Option<String>,
    /// Greedy actions (argmax / mean); the default is the run's `eval.greedy`.
    #[arg(long, conflicts_with = "sample")]
    greedy: bool,
    /// Sampled actions.
    #[arg(long)]
    sample: bool,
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
    /// Evaluate a SMAC checkpoint on another clock than the one it was trained on (with
    /// `--set env.timing=...`); without it a mismatch is an error.
    #[arg(long)]
    cross_timing: bool,
    /// Override an env option, e.g. `--set env.area=10` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Refuse a population whose memory estimate is above this (e.g. `8G`); the memory
    /// available is always a limit.
    #[arg(long, value_name = "SIZE", value_parser = super::parse_max_memory)]
    max_memory: Option<u64>,
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    if a.episodes == 0 {
        return Err(UsageError("--episodes must be at least 1".into()).into());
    }
    if a.seeds == 0 {
        return Err(UsageError("--seeds must be at least 1".into()).into());
    }
    if let Some(p) = &a.record {
        srsv_train::run_dir::check_output_file(p)?;
    }
    let mut sets = a.sets.clone();
    if let Some(m) = &a.map {
        sets.push(format!("env.map=\"{m}\""));
    }
    let mut exp_of_model = None;
    let (env, policy_name, actor): (_, String, ActorKind) = match &a.checkpoint {
        Some(dir) => {
            if a.env.is_some() {
                return Err(UsageError(
                    "--env: a checkpoint is evaluated on its own run's env (use --set env.k=v)".into(),
                )
                .into());
            }
            let (exp, model, state) = load_for_eval(dir)?;
            let env = if sets.is_empty() { exp.env.clone() } else { env_overrides(&exp, &sets)? };
            if let (srsv_envs::EnvConfig::Smac(c), Some(trained)) = (&env, state.env.timing())
                && trained != c.timing.name()
                && !a.cross_timing
            {
                return Err(UsageError(format!(
                    "env.timing = \"{}\": {} was trained with timing \"{trained}\" (add --cross-timing to evaluate it anyway)",
                    c.timing.name(),
                    dir.display()
                ))
                .into());
            }
            let greedy = if a.greedy {
                true
            } else if a.sample {
                false
            } else {
                exp.eval.greedy
            };
            let name =
                format!("{} epoch {} ({})", dir.display(), state.epoch, if greedy { "greedy" } else { "sampled" });
            exp_of_model = Some(exp);
            (env, name, ActorKind::Model(model.policy(), greedy))
        }
        None => {
            if a.greedy || a.sample {
                return Err(UsageError("--greedy/--sample need --checkpoint".into()).into());
            }
            let name = a.policy.clone().unwrap_or_else(|| "nominal".into());
            let policy: ReferencePolicy = name.parse()?;
            let env = env_with_overrides(a.env.as_deref().unwrap_or("dubins"), &sets)?;
            (env, name, ActorKind::Reference(policy))
        }
    };
    let populations = match &a.agents {
        Some(s) => parse_agents(s)?,
        None => vec![env.agents()?],
    };
    if let Some(p) = &a.record {
        // The recorder writes `FILE.tmp` and renames it when the episode is done.
        let mut tmp = p.as_os_str().to_owned();
        tmp.push(".tmp");
        super::signals::remove_on_signal(PathBuf::from(tmp));
    }
    let req = EvalRequest {
        env,
        populations,
        episodes: a.episodes,
        seed: a.seed,
        seeds: a.seeds,
        record: a.record.clone(),
        progress: !a.json,
    };
    let limit = srsv_train::memory::Limit { max: a.max_memory };
    for &n in &req.populations {
        let what = format!("--agents {n}, --episodes {}", req.episodes);
        let est = match &actor {
            ActorKind::Model(..) => {
                let mut e = exp_of_model.clone().expect("a model's run config");
                e.env = req.env.clone();
                eval_memory(&e, n, req.episodes)?
            }
            ActorKind::Reference(_) => {
                let spec = req.env.with_agents(n)?.build()?.spec().clone();
                let mut est = srsv_train::memory::Estimate::new();
                est.add("the env copies", srsv_train::memory::env_bytes(&spec, req.episodes));
                est
            }
        };
        est.check(&what, limit)?;
    }
    let results = match actor {
        ActorKind::Reference(p) => {
            evaluate(&req, |_, seed| Ok(Box::new(ReferenceActor::new(p, seed)) as Box<dyn Actor>))?
        }
        ActorKind::Model(policy, greedy) => evaluate(&req, |spec, seed| {
            Ok(Box::new(PolicyActor::new(policy.clone(), spec, seed, greedy)?) as Box<dyn Actor>)
        })?,
    };
    report(&req, &policy_name, &results, a.json);
    Ok(())
}

enum ActorKind {
    Reference(ReferencePolicy),
    Model(std::sync::Arc<dyn srsv_train::policy::RolloutPolicy>, bool),
}

/// The run's env with `--set env.k=v` applied (checked like a config).
fn env_overrides(exp: &Experiment, sets: &[String]) -> anyhow::Result<srsv_envs::EnvConfig> {
    if let Some(s) = sets.iter().find(|s| !s.trim_start().starts_with("env.")) {
        return Err(UsageError(format!("--set {s}: only env.* keys apply to evaluation")).into());
    }
    Ok(Experiment::from_toml(&exp.to_toml(), "the run's config", sets)?.env)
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
