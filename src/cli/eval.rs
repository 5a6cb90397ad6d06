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

#[derive(Clone, Debug, Args)]
pub struct EvalArgs {
    /// A trained model: a run folder (its best checkpoint, else the latest) or a checkpoint
    /// folder; with `--sweep`, a checkpoint name of every run: `latest`, `best` or `epoch-N`.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "policy")]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate checkpoint `--checkpoint NAME` of every run of this sweep folder, each cached
    /// in `RUN/evals/NAME.json` and evaluated again only when its weights or these settings
    /// change.
    #[arg(long, value_name = "DIR", requires = "checkpoint", conflicts_with_all = ["record", "env", "policy"])]
    pub sweep: Option<PathBuf>,
    /// Env to evaluate a reference policy on (with a checkpoint: the run's env).
    #[arg(long)]
    pub env: Option<String>,
    /// SMAC map (same as `--set env.map="M"`).
    #[arg(long)]
    pub map: Option<String>,
    /// Reference policy: `nominal`/`heuristic` (the env's scripted policy: DubinsCar's zero
    /// residual, u = u_ref; SMAC's attack-the-closest heuristic) or `random`.
    #[arg(long)]
    pub policy: Option<String>,
    /// Populations, comma separated (e.g. 8,64,256,512,1024); default: the run's or 8.
    #[arg(long)]
    pub agents: Option<String>,
    /// Greedy actions (argmax / mean); the default is the run's `eval.greedy`.
    #[arg(long, conflicts_with = "sample")]
    pub greedy: bool,
    /// Sampled actions.
    #[arg(long)]
    pub sample: bool,
    /// Episodes per seed.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of consecutive seeds.
    #[arg(long, default_value_t = 1)]
    pub seeds: usize,
    /// Print one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Record episode 0 of the first seed to this JSONL file (see `srsv render`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Evaluate a SMAC checkpoint on another clock than the one it was trained on (with
    /// `--set env.timing=...`); without it a mismatch is an error.
    #[arg(long)]
    pub cross_timing: bool,
    /// Override an env option, e.g. `--set env.area=10` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Refuse a population whose memory estimate is above this (e.g. `8G`); the memory
    /// available is always a limit.
    #[arg(long, value_name = "SIZE", value_parser = super::parse_max_memory)]
    pub max_memory: Option<u64>,
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    if let Some(dir) = &a.sweep {
        return eval_sweep(dir, &a);
    }
    let (req, policy_name, results, _) = evaluate_args(&a, !a.json)?;
    report(&req, &policy_name, &results, a.json);
    Ok(())
}

/// Evaluates what `a` names: `(request, policy name, results, greedy of a model)`.
fn evaluate_args(
    a: &EvalArgs,
    progress: bool,
) -> anyhow::Result<(EvalRequest, String, Vec<PopulationResult>, Option<bool>)> {
    if a.episodes == 0 {
        return Err(UsageError("--episodes must be at least 1".into()).into());
    }
    if a.seeds == 0 {
        return Err(UsageError("--seeds must be at least 1".into()).into());
    }
    if let Some(p) = &a.record {
        srsv_train::run_dir::check_output_file(p)?;
        // Never into the run being evaluated (its config, metrics or checkpoints).
        if let Some(dir) = &a.checkpoint {
            let ckpt = srsv_train::run_dir::resolved(dir);
            // RUN, RUN/checkpoints or RUN/checkpoints/NAME: the run is at most two levels up.
            let run = ckpt.ancestors().take(3).find(|d| d.join("config.toml").is_file()).unwrap_or(&ckpt);
            if srsv_train::run_dir::resolved(p).starts_with(run) {
                return Err(UsageError(format!(
                    "--record {}: inside the run it evaluates ({}); record elsewhere",
                    p.display(),
                    run.display()
                ))
                .into());
            }
        }
    }
    let mut sets = a.sets.clone();
    if let Some(m) = &a.map {
        sets.push(format!("env.map=\"{m}\""));
    }
    let mut exp_of_model = None;
    let mut model_greedy = None;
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
            let greedy = greedy_of(a, &exp);
            let name =
                format!("{} epoch {} ({})", dir.display(), state.epoch, if greedy { "greedy" } else { "sampled" });
            exp_of_model = Some(exp);
            model_greedy = Some(greedy);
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
        progress,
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
    Ok((req, policy_name, results, model_greedy))
}

/// `srsv eval --sweep DIR --checkpoint NAME`: every run's checkpoint NAME evaluated once (see
/// [`srsv_lab::eval_cache`]); prints one line per run, or a JSON list with `--json`.
pub fn eval_sweep(dir: &std::path::Path, a: &EvalArgs) -> anyhow::Result<()> {
    use srsv_lab::eval_cache::{EvalKey, cache_path, cached, checkpoint_folder, store, weights_sha256};
    let name = a.checkpoint.as_ref().expect("clap: --sweep requires --checkpoint").to_string_lossy().into_owned();
    let folder = checkpoint_folder(&name)?;
    let sweep = srsv_lab::sweep::SweepDir::existing(dir)?;
    let index = sweep.read_index()?;
    let mut out = Vec::new();
    let (mut fresh, mut reused, mut missing) = (0, 0, Vec::new());
    for p in &index.points {
        let run = sweep.run(&p.point.name);
        let ckpt = run.join("checkpoints").join(&folder);
        if !ckpt.join(srsv_train::run_dir::STATE_FILE).is_file() {
            missing.push(p.point.name.clone());
            continue;
        }
        let mut one = a.clone();
        one.sweep = None;
        one.checkpoint = Some(ckpt.clone());
        one.record = None;
        let (exp, _, state) = srsv_train::trainer::load_for_eval(&ckpt)?;
        let env = if a.sets.is_empty() && a.map.is_none() {
            exp.env.clone()
        } else {
            let mut sets = a.sets.clone();
            if let Some(m) = &a.map {
                sets.push(format!("env.map=\"{m}\""));
            }
            env_overrides(&exp, &sets)?
        };
        let agents = match &a.agents {
            Some(s) => parse_agents(s)?,
            None => vec![env.agents()?],
        };
        let greedy = greedy_of(a, &exp);
        let env_toml = toml::to_string(&env).map_err(|e| anyhow::anyhow!("the env config as TOML: {e}"))?;
        let key = EvalKey {
            checkpoint: folder.clone(),
            weights_sha256: weights_sha256(&ckpt)?,
            epoch: state.epoch,
            env: env_toml,
            agents,
            episodes: a.episodes,
            seed: a.seed,
            seeds: a.seeds,
            greedy,
        };
        let result = match cached(&run, &key) {
            Some(r) => {
                reused += 1;
                r
            }
            None => {
                let (req, policy, results, _) = evaluate_args(&one, false)?;
                let r = results_json(&req, &policy, &results);
                store(&run, &key, &r)?;
                fresh += 1;
                r
            }
        };
        if !a.json {
            let first = &result["populations"][0];
            let metrics: Vec<String> = first["metrics"]
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(k, v)| v["mean"].as_f64().map(|m| format!("{k} {m:.3}")))
                .collect();
            println!("{} epoch {} at {} agents: {}", p.point.name, state.epoch, first["agents"], metrics.join(", "));
        }
        out.push(
            json!({"point": p.point.name, "epoch": state.epoch, "cache": cache_path(&run, &folder)?, "result": result}),
        );
    }
    if out.is_empty() {
        return Err(UsageError(format!("{}: no run has a checkpoint {name}", dir.display())).into());
    }
    if a.json {
        println!("{}", serde_json::Value::Array(out));
    } else {
        let skipped =
            if missing.is_empty() { String::new() } else { format!("; without {name}: {}", missing.join(", ")) };
        println!("{fresh} evaluated, {reused} cached (RUN/evals/{folder}.json){skipped}");
    }
    Ok(())
}

/// The arguments of `srsv eval --sweep DIR --checkpoint NAME` for a claim file's `[evaluate]`.
pub fn sweep_args(dir: &std::path::Path, e: &srsv_lab::claims::EvaluateSpec) -> EvalArgs {
    let agents: Vec<String> = e.agents.iter().map(|n| n.to_string()).collect();
    EvalArgs {
        checkpoint: Some(PathBuf::from(e.checkpoint.name())),
        sweep: Some(dir.to_path_buf()),
        env: None,
        map: None,
        policy: None,
        agents: Some(agents.join(",")),
        greedy: e.greedy,
        sample: !e.greedy,
        episodes: e.episodes,
        seed: e.seed,
        seeds: e.seeds,
        json: false,
        record: None,
        cross_timing: false,
        sets: Vec::new(),
        max_memory: None,
    }
}

/// `--greedy`, `--sample`, or the run's `eval.greedy`.
fn greedy_of(a: &EvalArgs, exp: &Experiment) -> bool {
    a.greedy || (!a.sample && exp.eval.greedy)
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
        println!("{}", results_json(req, policy, results));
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

/// The JSON of `srsv eval --json` (also what a sweep's `final_eval.json` and the evaluation
/// cache hold).
pub fn results_json(req: &EvalRequest, policy: &str, results: &[PopulationResult]) -> serde_json::Value {
    let pops: Vec<_> = results
        .iter()
        .map(|r| {
            let m: serde_json::Map<String, serde_json::Value> =
                r.metrics.iter().map(|(k, s)| (k.clone(), json!({"mean": s.mean, "std": s.std, "n": s.n}))).collect();
            json!({"agents": r.agents, "episodes": r.episodes, "wall_s": r.wall_s, "metrics": m})
        })
        .collect();
    let seeds: Vec<u64> = (0..req.seeds as u64).map(|k| req.seed + k).collect();
    json!({
        "env": req.env.name(),
        "policy": policy,
        "episodes_per_seed": req.episodes,
        "seeds": seeds,
        "populations": pops,
    })
}
