//! Benchmarks behind `srsv bench ...`: env stepping throughput (and, with the model, decode and
//! training-step times). Figures are medians or totals over repeated runs in one process, so
//! ratios printed side by side come from the same machine state.

use std::time::Instant;

use burn::module::Module;
use serde::Serialize;
use srsv_envs::{ActionBuf, EnvConfig, VecEnv};

use crate::evaluate::{Actor, ReferenceActor, ReferencePolicy};

use crate::error::{Error, Result};

/// One row of `srsv bench env`.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBenchRow {
    /// Env (and map).
    pub env: String,
    /// Agents per env copy.
    pub agents: usize,
    /// Env copies stepped together.
    pub copies: usize,
    /// Worker threads.
    pub threads: usize,
    /// Env steps timed (all copies).
    pub steps: usize,
    /// Agent-steps per second (copies x agents x steps / s).
    pub agent_steps_per_s: f64,
    /// Env steps per second (copies x steps / s).
    pub env_steps_per_s: f64,
    /// Wall time of one full episode of one copy, reset included, with these threads (s).
    pub episode_s: f64,
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Internal(format!("thread pool: {e}")))
}

/// Steps `copies` copies of `cfg` under `policy`, one episode each, in rounds until `min_s`
/// seconds have passed; returns (env steps actually taken, seconds) of the stepping alone (the
/// policy's time is excluded; finished copies are not counted).
fn time_batch(cfg: &EnvConfig, policy: ReferencePolicy, copies: usize, seed: u64, min_s: f64) -> Result<(usize, f64)> {
    let mut steps = 0usize;
    let mut secs = 0.0f64;
    let mut round = 0u64;
    while secs < min_s || round == 0 {
        let mut envs = VecEnv::new(copies, seed + round, "bench", false, |_| cfg.build())?;
        envs.reset()?;
        let mut acts = ActionBuf::for_spec(envs.spec(), copies);
        let mut actor = ReferenceActor::new(policy, seed + round);
        while !envs.all_done() {
            actor.act(&envs, &mut acts)?;
            let active = (0..copies).filter(|&k| envs.is_active(k)).count();
            let t0 = Instant::now();
            envs.step(acts.as_batch())?;
            secs += t0.elapsed().as_secs_f64();
            steps += active;
        }
        round += 1;
    }
    Ok((steps, secs))
}

/// Wall time of reset + one full episode of one copy, the policy included.
fn time_episode(cfg: &EnvConfig, policy: ReferencePolicy, seed: u64) -> Result<f64> {
    let t0 = Instant::now();
    time_batch(cfg, policy, 1, seed, 0.0)?;
    Ok(t0.elapsed().as_secs_f64())
}

/// Measures every population with 1 thread and with `all_threads`.
///
/// Each population steps enough copies for about `target_agents` agents in total, so small
/// populations are not measured on a handful of agents.
pub fn bench_env(
    envs: &[EnvConfig],
    policy: ReferencePolicy,
    target_agents: usize,
    all_threads: usize,
    min_s: f64,
) -> Result<Vec<EnvBenchRow>> {
    let mut rows = Vec::new();
    let mut thread_counts = vec![1];
    if all_threads > 1 {
        thread_counts.push(all_threads);
    }
    for cfg in envs {
        cfg.validate()?;
        let n = cfg.agents()?;
        let copies = target_agents.div_ceil(n).max(1);
        for &threads in &thread_counts {
            let p = pool(threads)?;
            let (steps, secs) = p.install(|| time_batch(cfg, policy, copies, 1, min_s))?;
            let episode_s = p.install(|| time_episode(cfg, policy, 7))?;
            rows.push(EnvBenchRow {
                env: cfg.label(),
                agents: n,
                copies,
                threads,
                steps,
                agent_steps_per_s: (n * steps) as f64 / secs,
                env_steps_per_s: steps as f64 / secs,
                episode_s,
            });
        }
    }
    Ok(rows)
}

/// The MAT-shaped network the PyTorch yardstick (`mat_torch.py`) times: obs 64, 5 discrete
/// actions, d = 64, 1 head, 1 block.
pub fn yardstick_config(value: srsv_model::ValueMode, successors: srsv_model::Successors) -> srsv_model::SrsvConfig {
    srsv_model::SrsvConfig::new(64, srsv_model::ActionKind::Discrete { n: 5 })
        .with_value(value)
        .with_successors(successors)
        .with_sizes(1, 64, 1)
}

fn bench_obs(rows: usize, n: usize, obs_dim: usize, seed: u64) -> Vec<f32> {
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = srsv_envs::stream_rng(seed, "bench", 0);
    (0..rows * n * obs_dim).map(|_| StandardNormal.sample(&mut rng)).collect()
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(|a, b| a.partial_cmp(b).expect("finite timings"));
    xs[xs.len() / 2]
}

/// Median wall time of `reps` runs of `f` after one warm-up.
fn time_median(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut ts = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        f()?;
        ts.push(t0.elapsed().as_secs_f64());
    }
    Ok(median(ts))
}

/// Median seconds of each of `fs` over `reps` rounds; each round runs every function once, in
/// order, after one untimed warm-up round.
fn time_round_robin(reps: usize, fs: &mut [Box<dyn FnMut() -> Result<()> + '_>]) -> Result<Vec<f64>> {
    for f in fs.iter_mut() {
        f()?;
    }
    let mut ts = vec![Vec::with_capacity(reps); fs.len()];
    for _ in 0..reps.max(1) {
        for (f, t) in fs.iter_mut().zip(ts.iter_mut()) {
            let t0 = Instant::now();
            f()?;
            t.push(t0.elapsed().as_secs_f64());
        }
    }
    Ok(ts.into_iter().map(median).collect())
}

/// One row of `srsv bench decode`.
#[derive(Clone, Debug, Serialize)]
pub struct DecodeBenchRow {
    /// Agents.
    pub agents: usize,
    /// Env copies decoded together.
    pub envs: usize,
    /// KV-cached decode, actions only (what evaluation runs), s per joint action.
    pub cached_s: f64,
    /// KV-cached decode with SrSv greedy values and branches (what a rollout runs), s.
    pub cached_values_s: Option<f64>,
    /// MAT's decode in Burn: the whole decoder re-run per agent, s.
    pub naive_s: Option<f64>,
}

/// Times one joint action per population (1 env) and for a batch of `batch_envs` at n = 8.
pub fn bench_decode(
    populations: &[usize],
    naive_max: usize,
    values_max: usize,
    batch_envs: usize,
    reps: usize,
) -> Result<Vec<DecodeBenchRow>> {
    use srsv_model::infer::{DecodeRequest, Inference};
    use srsv_model::{SrsvNet, Successors, ValueMode};
    let dev = burn::prelude::Device::flex();
    let cfg = yardstick_config(ValueMode::Srsv, Successors::Greedy);
    let net = SrsvNet::new(&cfg, 1, &dev).map_err(|e| Error::Internal(e.to_string()))?;
    let inf = Inference::new(&net);
    let mut shapes: Vec<(usize, usize)> = populations.iter().map(|&n| (n, 1)).collect();
    if batch_envs > 1 {
        shapes.push((8, batch_envs));
    }
    let mut rows = Vec::new();
    for (n, envs) in shapes {
        if n == 0 {
            return Err(Error::input("--agents: population 0 is not allowed"));
        }
        let obs = bench_obs(envs, n, cfg.obs_dim, n as u64);
        let mut rngs: Vec<srsv_envs::EnvRng> =
            (0..envs).map(|k| srsv_envs::stream_rng(1, "bench-policy", k as u64)).collect();
        let mut run = |values: bool| {
            let req =
                DecodeRequest { rows: envs, n, obs: &obs, available: None, greedy: false, values, keep_logits: false };
            let reps = if n >= 256 { reps.min(3) } else { reps };
            let rngs = &mut rngs;
            time_median(reps, || inf.decode(&req, rngs).map(|_| ()).map_err(|e| Error::Internal(e.to_string())))
        };
        let cached_s = run(false)?;
        let cached_values_s = if n <= values_max { Some(run(true)?) } else { None };
        let naive_s = if n <= naive_max {
            let r = if n >= 256 { 1 } else { reps.min(5) };
            Some(time_median(r, || {
                net.decode_naive(envs, n, &obs).map(|_| ()).map_err(|e| Error::Internal(e.to_string()))
            })?)
        } else {
            None
        };
        rows.push(DecodeBenchRow { agents: n, envs, cached_s, cached_values_s, naive_s });
    }
    Ok(rows)
}

/// One row of `srsv bench train-step`.
#[derive(Clone, Debug, Serialize)]
pub struct TrainStepBenchRow {
    /// Value mode (`mat`, `srsv-prefix`, `srsv/taken`, `srsv/greedy`).
    pub mode: String,
    /// Gradient engine (`fused` or `autodiff`).
    pub engine: String,
    /// Rows in the minibatch.
    pub rows: usize,
    /// Agents.
    pub agents: usize,
    /// Decoder tokens per row in the training pass.
    pub tokens_per_row: usize,
    /// Median seconds of one step: forward, backward, global clip, Adam.
    pub step_s: f64,
    /// This step's time over the `mat` step at the same shape.
    pub vs_mat: f64,
}

/// Times one PPO gradient step per value mode, shape and engine, in a pool of `threads` threads;
/// the greedy SrSv value once per entry of `value_branches` (`model.value_branches`, each step
/// drawing its branches as training does).
#[allow(clippy::too_many_arguments)]
pub fn bench_train_step(
    shapes: &[(usize, usize)],
    engines: &[crate::config::Engine],
    modes_filter: Option<&[String]>,
    value_branches: &[crate::config::ValueBranches],
    threads: usize,
    reps: usize,
    device: &str,
) -> Result<Vec<TrainStepBenchRow>> {
    use srsv_model::infer::{DecodeRequest, Inference};
    use srsv_model::{SrsvNet, Successors, ValueMode};
    let modes = [
        (ValueMode::Mat, Successors::Greedy, "mat"),
        (ValueMode::SrsvPrefix, Successors::Greedy, "srsv-prefix"),
        (ValueMode::Srsv, Successors::Taken, "srsv/taken"),
        (ValueMode::Srsv, Successors::Greedy, "srsv/greedy"),
    ];
    let p = pool(threads)?;
    let mut out = Vec::new();
    for &engine in engines {
        for &(rows, n) in shapes {
            // Every mode of this shape is set up first and then timed in round-robin, so a
            // disturbance of the machine hits all modes alike and the ratios stay fair.
            let mut cases = Vec::new();
            let all = [crate::config::ValueBranches::all()];
            for (value, successors, name) in modes {
                if value != ValueMode::Mat && modes_filter.is_some_and(|f| !f.iter().any(|m| m == name)) {
                    continue;
                }
                let greedy = value == ValueMode::Srsv && successors == Successors::Greedy;
                for vb in if greedy { value_branches } else { &all[..] } {
                    let cfg = yardstick_config(value, successors);
                    // The learner's parameters on `train.device`'s device ("gpu": the GPU backend of
                    // this build); the decode that makes the data runs on the CPU as in training.
                    let dev = crate::ppo::named_device(device)?;
                    let net = SrsvNet::new(&cfg, 2, &dev).map_err(|e| Error::Internal(e.to_string()))?;
                    // Realistic data: actions, log-probs, values and branches from a real decode.
                    let obs = bench_obs(rows, n, cfg.obs_dim, 3);
                    let inf = Inference::new(&net.valid());
                    let mut rngs: Vec<srsv_envs::EnvRng> =
                        (0..rows).map(|k| srsv_envs::stream_rng(2, "bench-policy", k as u64)).collect();
                    let req = DecodeRequest {
                        rows,
                        n,
                        obs: &obs,
                        available: None,
                        greedy: false,
                        values: true,
                        keep_logits: false,
                    };
                    let dec = inf.decode(&req, &mut rngs).map_err(|e| Error::Internal(e.to_string()))?;
                    let mb = crate::buffer::Minibatch {
                        rows,
                        n,
                        obs,
                        actions: dec.actions,
                        branch: dec.branch,
                        available: None,
                        active: vec![true; rows * n],
                        old_log_prob: dec.log_prob,
                        old_values: dec.values.clone(),
                        returns: dec.values.iter().map(|v| v + 0.5).collect(),
                        advantages: (0..rows * n).map(|k| ((k * 37 % 17) as f32 - 8.0) / 8.0).collect(),
                    };
                    let ppo = crate::config::PpoSection { engine, ..crate::config::PpoSection::default() };
                    let learner = crate::ppo::Learner::new(net, &ppo).with_value_branches(vb);
                    // Tokens per row: n main tokens and, per trained branch i, n - i more (on
                    // average (n + 1) / 2 for a drawn one).
                    let (label, tokens) = match vb.per_row(n).filter(|_| greedy) {
                        Some(k) => (format!("{name} K={k}"), n + (k * (n + 1)).div_ceil(2)),
                        None if greedy => (format!("{name} K=all"), srsv_model::net::tokens_per_row(&cfg, n)),
                        None => (name.to_string(), srsv_model::net::tokens_per_row(&cfg, n)),
                    };
                    let rng = srsv_envs::stream_rng(2, "bench-branches", cases.len() as u64);
                    cases.push((label, tokens, learner, mb, rng));
                }
            }
            let times = p.install(|| {
                let mut steps: Vec<Box<dyn FnMut() -> Result<()> + '_>> = cases
                    .iter_mut()
                    .map(|(_, _, learner, mb, rng)| {
                        Box::new(move || {
                            let branches = learner.draw(mb.rows, mb.n, rng);
                            learner.step(mb, branches.as_deref(), 5e-4).map(|_| ())
                        }) as Box<dyn FnMut() -> Result<()>>
                    })
                    .collect();
                time_round_robin(reps, &mut steps)
            })?;
            let mat_s = times[0]; // `mat` is always the first case
            for ((name, tokens_per_row, _, _, _), step_s) in cases.iter().zip(times) {
                out.push(TrainStepBenchRow {
                    mode: name.clone(),
                    engine: format!("{engine:?}").to_lowercase(),
                    rows,
                    agents: n,
                    tokens_per_row: *tokens_per_row,
                    step_s,
                    vs_mat: step_s / mat_s,
                });
            }
        }
    }
    Ok(out)
}

/// One row of `srsv bench train`.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBenchRow {
    /// Architecture.
    pub arch: String,
    /// Value mode.
    pub mode: String,
    /// Epochs timed (after one warm-up epoch).
    pub epochs: usize,
    /// Env steps per second over the timed epochs (rollout + update).
    pub env_steps_per_s: f64,
    /// Seconds per epoch.
    pub epoch_s: f64,
    /// Share of the time stepping envs.
    pub env_share: f64,
    /// Share of the time decoding (actions, values, branches, bootstraps).
    pub decode_share: f64,
    /// Share of the time in the PPO update.
    pub update_share: f64,
    /// Minibatch passes (gradient steps) per update.
    pub passes: usize,
}

/// One configuration `srsv bench train` times, with its row labels.
#[derive(Clone, Debug)]
pub struct TrainBenchVariant {
    /// The `arch` column (`-` for MAPPO's own networks).
    pub arch: String,
    /// The `mode` column (value mode, or the algorithm).
    pub mode: String,
    /// The resolved experiment.
    pub exp: crate::config::Experiment,
}

/// The SrSv/MAT variants of `exp`: one per architecture x value mode.
pub fn sequence_variants(
    exp: &crate::config::Experiment,
    modes: &[(srsv_model::Arch, srsv_model::ValueMode, srsv_model::Successors)],
) -> Vec<TrainBenchVariant> {
    modes
        .iter()
        .map(|&(arch, value, successors)| {
            let mut e = exp.clone();
            e.model.arch = arch;
            e.model.value = value;
            e.model.successors = successors;
            let name = if value == srsv_model::ValueMode::Mat {
                crate::config::AlgoName::Mat
            } else {
                crate::config::AlgoName::Srsv
            };
            e.algo = crate::config::AlgoSection::sequence(name, e.algo.profile());
            let mode = match (value, successors) {
                (srsv_model::ValueMode::Srsv, s) => {
                    format!("srsv/{}", if s == srsv_model::Successors::Greedy { "greedy" } else { "taken" })
                }
                (v, _) => v.name().to_string(),
            };
            TrainBenchVariant { arch: arch.name().to_string(), mode, exp: e }
        })
        .collect()
}

/// Trains each variant for `epochs` + 1 epochs in a scratch folder and reports the throughput
/// of the last `epochs` (evaluation off; the per-epoch checkpoint is written outside the timed
/// epoch).
pub fn bench_train(variants: &[TrainBenchVariant], epochs: usize) -> Result<Vec<TrainBenchRow>> {
    let scratch = std::env::temp_dir().join(format!("srsv-bench-train-{}", std::process::id()));
    // The scratch folder goes however the bench ends (an error, or SIGINT/SIGTERM stopping a
    // training).
    let rows = bench_train_in(&scratch, variants, epochs);
    let _ = std::fs::remove_dir_all(&scratch);
    rows
}

fn bench_train_in(
    scratch: &std::path::Path,
    variants: &[TrainBenchVariant],
    epochs: usize,
) -> Result<Vec<TrainBenchRow>> {
    let mut rows = Vec::new();
    for v in variants {
        let mut e = v.exp.clone();
        e.train.epochs = epochs + 1;
        e.train.eval_every = 0;
        e.train.checkpoint_every = 0;
        let run = crate::run_dir::RunDir::create(scratch, "bench")?;
        crate::trainer::train(crate::trainer::TrainRun {
            run: &run,
            exp: &e,
            resume: false,
            progress: indicatif::ProgressBar::hidden(),
            before_writes: Box::new(|| Ok(())),
        })?;
        let path = run.file(crate::run_dir::METRICS_FILE);
        let mut rdr =
            csv::Reader::from_path(&path).map_err(|err| Error::Internal(format!("{}: {err}", path.display())))?;
        let headers = rdr.headers().map_err(|err| Error::Internal(err.to_string()))?.clone();
        let col = |name: &str| headers.iter().position(|h| h == name).expect("metrics column");
        let (c_env, c_dec, c_upd, c_wall) = (col("env_s"), col("decode_s"), col("update_s"), col("wall_s"));
        let recs: Vec<csv::StringRecord> =
            rdr.records().collect::<std::result::Result<_, _>>().map_err(|err| Error::Internal(err.to_string()))?;
        let num = |r: &csv::StringRecord, c: usize| r.get(c).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        let timed = &recs[1..];
        let wall = num(&recs[recs.len() - 1], c_wall) - num(&recs[0], c_wall);
        let (env_s, dec_s, upd_s) = timed
            .iter()
            .fold((0.0, 0.0, 0.0), |(a, b, c), r| (a + num(r, c_env), b + num(r, c_dec), c + num(r, c_upd)));
        let parts = env_s + dec_s + upd_s;
        let steps = (e.train.steps * e.train.envs * epochs) as f64;
        rows.push(TrainBenchRow {
            arch: v.arch.clone(),
            mode: v.mode.clone(),
            epochs,
            env_steps_per_s: steps / wall,
            epoch_s: wall / epochs as f64,
            env_share: env_s / parts,
            decode_share: dec_s / parts,
            update_share: upd_s / parts,
            passes: crate::algo::kind(e.algo.name())
                .passes_per_update(&e, e.env.build().map_err(Error::from)?.spec().n_agents),
        });
        let _ = std::fs::remove_dir_all(run.path());
    }
    Ok(rows)
}

/// One row of `srsv bench init`: one orthogonal matrix, or one whole network.
#[derive(Clone, Debug, Serialize)]
pub struct InitBenchRow {
    /// `matrix` (one `orthogonal` draw) or `network` (an `SrsvNet` built from a seed).
    pub what: String,
    /// Matrix shape `ROWSxCOLS`, or the network's `n_embd`/`n_block`.
    pub shape: String,
    /// Worker threads.
    pub threads: usize,
    /// Median seconds of the project's init (right-looking, vectorised, threaded).
    pub fast_s: f64,
    /// Median seconds of the textbook left-looking loop it replaced (matrices up to the
    /// reference limit only).
    pub reference_s: Option<f64>,
    /// `reference_s / fast_s`.
    pub speedup: Option<f64>,
    /// Both produced the same bits (matrices timed against the reference only).
    pub identical: Option<bool>,
}

/// Times the orthogonal init on each `(rows, cols)` shape against the left-looking loop it
/// replaced (for shapes of at most `reference_max` columns and rows, as that loop is slow),
/// checking that both give the same bits, then the construction of the yardstick network
/// (`yardstick_config`) at each `(n_embd, n_block)`; all in a pool of `threads` threads.
pub fn bench_init(
    shapes: &[(usize, usize)],
    networks: &[(usize, usize)],
    reference_max: usize,
    reps: usize,
    threads: usize,
) -> Result<Vec<InitBenchRow>> {
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;
    use srsv_model::init::{orthogonal, orthogonal_left_looking};
    let pool = pool(threads)?;
    pool.install(|| {
        let mut rows = Vec::new();
        for &(r, c) in shapes {
            let seed = Xoshiro256PlusPlus::seed_from_u64((r * 31 + c) as u64);
            let fast_s = time_median(reps, || {
                std::hint::black_box(orthogonal(r, c, 1.0, &mut seed.clone()));
                Ok(())
            })?;
            let (reference_s, identical) = if r.max(c) <= reference_max {
                let t = time_median(reps.min(3), || {
                    std::hint::black_box(orthogonal_left_looking(r, c, 1.0, &mut seed.clone()));
                    Ok(())
                })?;
                let a = orthogonal(r, c, 1.0, &mut seed.clone());
                let b = orthogonal_left_looking(r, c, 1.0, &mut seed.clone());
                let same = a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits());
                (Some(t), Some(same))
            } else {
                (None, None)
            };
            rows.push(InitBenchRow {
                what: "matrix".into(),
                shape: format!("{r}x{c}"),
                threads,
                fast_s,
                reference_s,
                speedup: reference_s.map(|t| t / fast_s),
                identical,
            });
        }
        let dev = burn::prelude::Device::flex();
        for &(embd, blocks) in networks {
            let cfg = yardstick_config(srsv_model::ValueMode::Srsv, srsv_model::Successors::Greedy)
                .with_sizes(blocks, embd, 1);
            let fast_s = time_median(reps.min(3), || {
                let net = srsv_model::SrsvNet::new(&cfg, 1, &dev).map_err(|e| Error::input(e.to_string()))?;
                std::hint::black_box(net.num_params());
                Ok(())
            })?;
            rows.push(InitBenchRow {
                what: "network".into(),
                shape: format!("n_embd {embd}, n_block {blocks}"),
                threads,
                fast_s,
                reference_s: None,
                speedup: None,
                identical: None,
            });
        }
        Ok(rows)
    })
}
