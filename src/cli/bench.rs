//! `srsv bench ...`.

use clap::{Args, Subcommand};
use srsv_train::bench::{bench_decode, bench_env, bench_train_step};
use srsv_train::config::ValueBranches;
use srsv_train::config::env_with_overrides;

use super::output::print_table;
use super::parse_agents;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Env stepping throughput (reference policy) with 1 thread and with all threads.
    #[command(after_help = "Example:\n  srsv bench env --env dubins --agents 8,1024")]
    Env(EnvBenchArgs),
    /// Time of one joint action: KV-cached decode vs MAT's full re-run per agent.
    #[command(after_help = "Example:\n  srsv bench decode --agents 8,64,1024")]
    Decode(DecodeBenchArgs),
    /// One teacher-forced PPO step (forward, backward, global clip, Adam) per value mode.
    #[command(after_help = "Example:\n  srsv bench train-step --threads 2")]
    TrainStep(TrainStepBenchArgs),
    /// Training throughput (rollout + update) of a config per value mode, with time shares.
    #[command(
        after_help = "Examples:\n  srsv bench train --epochs 2\n  srsv bench train --config configs/smac_3m.toml --algos srsv,mat,mappo"
    )]
    Train(TrainBenchArgs),
    /// Orthogonal weight init (vs the textbook loop it replaced) and network construction times.
    #[command(after_help = "Example:\n  srsv bench init --shapes 256x256,1024x1024 --networks 64x1,1024x2")]
    Init(InitBenchArgs),
}

#[derive(Debug, Args)]
pub struct InitBenchArgs {
    /// Matrix shapes as ROWSxCOLS, comma separated.
    #[arg(long, default_value = "64x64,256x64,256x256,1024x1024,2048x2048")]
    shapes: String,
    /// Networks to build as N_EMBDxN_BLOCK (the yardstick network, obs 64, 5 actions, 1 head),
    /// comma separated; empty to skip.
    #[arg(long, default_value = "64x1,256x2,1024x2")]
    networks: String,
    /// Largest matrix side timed with the old loop too (it is slow).
    #[arg(long, default_value_t = 1024)]
    reference_max: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Timed repetitions (median).
    #[arg(long, default_value_t = 3)]
    reps: usize,
    /// Print JSON lines.
    #[arg(long)]
    json: bool,
}

/// `configs/dubins8.toml`, the default of `srsv bench train`.
const DUBINS8: &str = include_str!("../../configs/dubins8.toml");

#[derive(Debug, Args)]
pub struct TrainBenchArgs {
    /// Experiment TOML (default: `configs/dubins8.toml`, built into the binary, so the
    /// benchmark runs from any folder).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Epochs timed per mode (after one warm-up epoch).
    #[arg(long, default_value_t = 3)]
    epochs: usize,
    /// Architectures, comma separated (`transformer`, `enc`, `dec`, `mlp`, `gnn`, or `all`);
    /// each is timed with every value mode it accepts. Default: the config's.
    #[arg(long)]
    archs: Option<String>,
    /// Algorithms, comma separated (`srsv`, `mat`, `mappo`, `rmappo`, `a2po`, or `all`): `srsv` times
    /// every SrSv value mode of each architecture, `mat` MAT's. Default: every value mode of
    /// each architecture (SrSv's and MAT's).
    #[arg(long)]
    algos: Option<String>,
    /// `model.value_branches` settings to time the greedy SrSv value at, comma separated (`all`,
    /// `default`, a count or a fraction; default: the config's).
    #[arg(long)]
    value_branches: Option<String>,
    /// Override a key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Print JSON lines.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct DecodeBenchArgs {
    /// Populations (1 env each), comma separated.
    #[arg(long, default_value = "8,64,256,1024")]
    agents: String,
    /// Also time a batch of this many envs at n = 8 (0 = skip).
    #[arg(long, default_value_t = 32)]
    batch_envs: usize,
    /// Largest population for MAT's naive decode.
    #[arg(long, default_value_t = 256)]
    naive_max: usize,
    /// Largest population for the decode with SrSv greedy values.
    #[arg(long, default_value_t = 64)]
    values_max: usize,
    /// Timed repetitions (median).
    #[arg(long, default_value_t = 10)]
    reps: usize,
    /// Print JSON lines.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct TrainStepBenchArgs {
    /// Shapes as ROWSxAGENTS, comma separated (the yardstick is 3200x8, obs 64).
    #[arg(long, default_value = "320x8,320x16,320x32,3200x8")]
    shapes: String,
    /// Learner threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Gradient engines, comma separated: fused (srsv's), autodiff (Burn's).
    #[arg(long, default_value = "fused,autodiff")]
    engines: String,
    /// Value modes to time besides `mat` (the reference of the ratios), comma separated:
    /// srsv-prefix, srsv/taken, srsv/greedy (default: all).
    #[arg(long)]
    modes: Option<String>,
    /// `model.value_branches` settings to time the greedy value at, comma separated: `all`,
    /// `default`, a count K or a fraction of n (e.g. `all,1,2,0.25`).
    #[arg(long, default_value = "all,default")]
    value_branches: String,
    /// Learner device, as `train.device`: `cpu`, or `gpu` (a build with `--features wgpu` or
    /// `cuda`; use `--engines autodiff`, the engine that runs on it).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Timed repetitions (median).
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Print JSON lines.
    #[arg(long)]
    json: bool,
}

/// `AxB` pairs, comma separated, for flag `flag` whose pairs read `form` (e.g. `ROWSxAGENTS`).
fn parse_pairs(flag: &str, form: &str, s: &str) -> Result<Vec<(usize, usize)>, super::UsageError> {
    s.split(',')
        .map(|x| {
            let (r, n) =
                x.trim().split_once('x').ok_or_else(|| super::UsageError(format!("{flag}: `{x}` is not {form}")))?;
            match (r.parse::<usize>(), n.parse::<usize>()) {
                (Ok(r), Ok(n)) if r > 0 && n > 0 => Ok((r, n)),
                _ => Err(super::UsageError(format!("{flag}: `{x}` needs two positive numbers"))),
            }
        })
        .collect()
}

fn parse_value_branches(s: &str) -> Result<Vec<ValueBranches>, super::UsageError> {
    s.split(',')
        .map(|x| {
            let x = x.trim();
            let vb = match x {
                "all" => ValueBranches::all(),
                "default" => ValueBranches::default(),
                _ if x.contains('.') => ValueBranches::Fraction(x.parse().map_err(|_| {
                    super::UsageError(format!("--value-branches: `{x}` is not all, default, a count or a fraction"))
                })?),
                _ => ValueBranches::Count(x.parse().map_err(|_| {
                    super::UsageError(format!("--value-branches: `{x}` is not all, default, a count or a fraction"))
                })?),
            };
            match vb.check() {
                Some(why) => Err(super::UsageError(format!("--value-branches: `{x}`: {why}"))),
                None => Ok(vb),
            }
        })
        .collect()
}

/// Refuses a count flag of 0 (a bench of no repetitions, epochs or agents times nothing).
fn at_least_one(flag: &str, v: usize) -> Result<(), super::UsageError> {
    if v == 0 { Err(super::UsageError(format!("{flag} 0: must be at least 1"))) } else { Ok(()) }
}

fn opt(x: Option<f64>, scale: f64, prec: usize) -> String {
    x.map_or_else(|| "-".to_string(), |v| format!("{:.prec$}", v * scale))
}

#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    /// Env.
    #[arg(long, default_value = "dubins")]
    env: String,
    /// Populations, comma separated (DubinsCar).
    #[arg(long, default_value = "8,64,256,1024")]
    agents: String,
    /// Maps, comma separated (SMAC), e.g. 3m,2s3z,27m_vs_30m.
    #[arg(long, default_value = "3m,2s3z,27m_vs_30m")]
    map: String,
    /// Actions: nominal / heuristic (the env's scripted policy) or random; default nominal for
    /// DubinsCar, random otherwise (as the SMAX figures were measured).
    #[arg(long)]
    policy: Option<String>,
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
            at_least_one("--target-agents", a.target_agents)?;
            if !(a.min_seconds.is_finite() && a.min_seconds > 0.0) {
                return Err(super::UsageError(format!(
                    "--min-seconds {}: a positive number of seconds",
                    a.min_seconds
                ))
                .into());
            }
            let env = env_with_overrides(&a.env, &a.sets)?;
            let envs = match &env {
                srsv_envs::EnvConfig::Smac(_) => super::with_maps(&env, &a.map)?,
                srsv_envs::EnvConfig::Dubins(_) => {
                    parse_agents(&a.agents)?.into_iter().map(|n| env.with_agents(n)).collect::<Result<Vec<_>, _>>()?
                }
                srsv_envs::EnvConfig::MujocoHalfcheetah(_) => vec![env.clone()],
            };
            let default_policy = if matches!(env, srsv_envs::EnvConfig::Dubins(_)) { "nominal" } else { "random" };
            let policy: srsv_train::evaluate::ReferencePolicy =
                a.policy.as_deref().unwrap_or(default_policy).parse()?;
            let all = a.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let rows = bench_env(&envs, policy, a.target_agents, all, a.min_seconds)?;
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
        BenchCommand::Decode(a) => {
            at_least_one("--reps", a.reps)?;
            let pops = parse_agents(&a.agents)?;
            let rows = bench_decode(&pops, a.naive_max, a.values_max, a.batch_envs, a.reps)?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!("one joint action, obs 64, 5 actions, d 64, 1 head, 1 block (ms; median of {} runs)", a.reps);
            let header: Vec<String> = ["agents", "envs", "cached_ms", "cached+values_ms", "naive_ms", "naive/cached"]
                .map(String::from)
                .to_vec();
            let body: Vec<Vec<String>> = rows
                .iter()
                .map(|r| {
                    vec![
                        r.agents.to_string(),
                        r.envs.to_string(),
                        format!("{:.3}", r.cached_s * 1e3),
                        opt(r.cached_values_s, 1e3, 3),
                        opt(r.naive_s, 1e3, 1),
                        opt(r.naive_s.map(|v| v / r.cached_s), 1.0, 0),
                    ]
                })
                .collect();
            print_table(&header, &body);
            Ok(())
        }
        BenchCommand::Train(a) => {
            use srsv_model::Arch;
            at_least_one("--epochs", a.epochs)?;
            let load = |sets: &[String]| match &a.config {
                Some(path) => srsv_train::config::Experiment::load(path, sets),
                None => srsv_train::config::Experiment::from_toml(DUBINS8, "configs/dubins8.toml (built in)", sets),
            };
            let config_name =
                a.config.as_ref().map_or("configs/dubins8.toml (built in)".to_string(), |p| p.display().to_string());
            let exp = load(&a.sets)?;
            let archs: Vec<Arch> = match a.archs.as_deref() {
                None => vec![exp.model.arch],
                Some("all") => Arch::ALL.to_vec(),
                Some(list) => list
                    .split(',')
                    .map(|x| {
                        Arch::ALL.into_iter().find(|a| a.name() == x.trim()).ok_or_else(|| {
                            super::UsageError(format!(
                                "--archs: `{x}` is not one of transformer, enc, dec, mlp, gnn, all"
                            ))
                        })
                    })
                    .collect::<Result<_, _>>()?,
            };
            use srsv_train::config::AlgoName;
            let algos: Vec<AlgoName> = match a.algos.as_deref() {
                None => vec![AlgoName::Srsv, AlgoName::Mat],
                Some("all") => AlgoName::ALL.to_vec(),
                Some(list) => list
                    .split(',')
                    .map(|x| {
                        AlgoName::ALL.into_iter().find(|n| n.name() == x.trim()).ok_or_else(|| {
                            super::UsageError(format!(
                                "--algos: `{x}` is not one of srsv, mat, mappo, rmappo, a2po, all"
                            ))
                        })
                    })
                    .collect::<Result<_, _>>()?,
            };
            let mut modes = Vec::new();
            for arch in archs {
                for (value, succ) in srsv_model::VALUE_MODES {
                    let algo = if value == srsv_model::ValueMode::Mat { AlgoName::Mat } else { AlgoName::Srsv };
                    if arch.check_value(value).is_ok() && algos.contains(&algo) {
                        modes.push((arch, value, succ));
                    }
                }
            }
            let mut variants = srsv_train::bench::sequence_variants(&exp, &modes);
            // The greedy value once per value-branch setting, labelled with its K.
            let settings = match &a.value_branches {
                Some(list) => parse_value_branches(list)?,
                None => vec![exp.model.value_branches.clone()],
            };
            let agents = exp.env.agents().unwrap_or(0);
            variants = variants
                .into_iter()
                .flat_map(|v| {
                    if v.mode != "srsv/greedy" {
                        return vec![v];
                    }
                    settings
                        .iter()
                        .map(|vb| {
                            let mut g = v.clone();
                            g.exp.model.value_branches = vb.clone();
                            let k = vb.per_row(agents).map_or_else(|| "all".to_string(), |k| k.to_string());
                            g.mode = format!("srsv/greedy K={k}");
                            g
                        })
                        .collect()
                })
                .collect();
            for algo in algos.into_iter().filter(|a| a.is_mappo()) {
                // MAPPO's networks read [algo], not [model]: the config resolved again for it.
                let mut sets = a.sets.clone();
                sets.push(format!("algo.name=\"{}\"", algo.name()));
                let e = load(&sets)?;
                variants.push(srsv_train::bench::TrainBenchVariant {
                    arch: "-".into(),
                    mode: algo.name().into(),
                    exp: e,
                });
            }
            let rows = srsv_train::bench::bench_train(&variants, a.epochs)?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!(
                "{}: {} envs x {} steps per epoch, {} PPO epochs x {} minibatches",
                config_name, exp.train.envs, exp.train.steps, exp.ppo.epochs, exp.ppo.minibatches
            );
            let header: Vec<String> = ["arch", "mode", "env-steps/s", "epoch_s", "env", "decode", "update", "passes"]
                .map(String::from)
                .to_vec();
            let body: Vec<Vec<String>> = rows
                .iter()
                .map(|r| {
                    vec![
                        r.arch.clone(),
                        r.mode.clone(),
                        format!("{:.0}", r.env_steps_per_s),
                        format!("{:.2}", r.epoch_s),
                        format!("{:.1}%", 100.0 * r.env_share),
                        format!("{:.1}%", 100.0 * r.decode_share),
                        format!("{:.1}%", 100.0 * r.update_share),
                        r.passes.to_string(),
                    ]
                })
                .collect();
            print_table(&header, &body);
            Ok(())
        }
        BenchCommand::Init(a) => {
            at_least_one("--reps", a.reps)?;
            // An empty list skips that part.
            let pairs =
                |flag, form, s: &str| if s.trim().is_empty() { Ok(Vec::new()) } else { parse_pairs(flag, form, s) };
            let shapes = pairs("--shapes", "ROWSxCOLS", &a.shapes)?;
            let networks = pairs("--networks", "N_EMBDxN_BLOCK", &a.networks)?;
            let threads = a.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            if threads == 0 {
                return Err(super::UsageError("--threads: must be at least 1".into()).into());
            }
            let rows = srsv_train::bench::bench_init(&shapes, &networks, a.reference_max, a.reps, threads)?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!("orthogonal init, {threads} threads (s; median of {} runs)", a.reps);
            let header: Vec<String> =
                ["what", "shape", "srsv_s", "textbook_s", "speed-up", "same bits"].map(String::from).to_vec();
            let body: Vec<Vec<String>> = rows
                .iter()
                .map(|r| {
                    vec![
                        r.what.clone(),
                        r.shape.clone(),
                        format!("{:.4}", r.fast_s),
                        opt(r.reference_s, 1.0, 4),
                        opt(r.speedup, 1.0, 1),
                        r.identical.map_or("-".into(), |b| if b { "yes".into() } else { "NO".into() }),
                    ]
                })
                .collect();
            print_table(&header, &body);
            Ok(())
        }
        BenchCommand::TrainStep(a) => {
            at_least_one("--reps", a.reps)?;
            let shapes = parse_pairs("--shapes", "ROWSxAGENTS", &a.shapes)?;
            let engines = a
                .engines
                .split(',')
                .map(|e| match e.trim() {
                    "fused" => Ok(srsv_train::config::Engine::Fused),
                    "autodiff" => Ok(srsv_train::config::Engine::Autodiff),
                    other => Err(super::UsageError(format!("--engines: unknown engine `{other}` (fused, autodiff)"))),
                })
                .collect::<Result<Vec<_>, _>>()?;
            let modes: Option<Vec<String>> =
                a.modes.as_ref().map(|m| m.split(',').map(|x| x.trim().to_string()).collect());
            const MODES: [&str; 4] = ["mat", "srsv-prefix", "srsv/taken", "srsv/greedy"];
            if let Some(bad) = modes.iter().flatten().find(|m| !MODES.contains(&m.as_str())) {
                return Err(super::UsageError(format!(
                    "--modes: unknown value mode `{bad}` ({})",
                    MODES[1..].join(", ")
                ))
                .into());
            }
            let value_branches = parse_value_branches(&a.value_branches)?;
            let rows =
                bench_train_step(&shapes, &engines, modes.as_deref(), &value_branches, a.threads, a.reps, &a.device)?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!(
                "one PPO step (forward, backward, global clip, Adam), obs 64, d 64; {} learner thread(s)",
                a.threads
            );
            let header: Vec<String> =
                ["engine", "mode", "rows", "agents", "tokens/row", "step_s", "vs_mat"].map(String::from).to_vec();
            let body: Vec<Vec<String>> = rows
                .iter()
                .map(|r| {
                    vec![
                        r.engine.clone(),
                        r.mode.clone(),
                        r.rows.to_string(),
                        r.agents.to_string(),
                        r.tokens_per_row.to_string(),
                        format!("{:.4}", r.step_s),
                        format!("{:.2}", r.vs_mat),
                    ]
                })
                .collect();
            print_table(&header, &body);
            Ok(())
        }
    }
}
