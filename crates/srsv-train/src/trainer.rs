//! The epoch loop: collect, advantages, update, metrics, evaluation, checkpoints — the same for
//! every algorithm ([`crate::algo::Algorithm`]).
//!
//! One epoch = one rollout of `train.steps` steps in each of `train.envs` env copies + one
//! update (the paper's tables count these). Everything a run needs to continue exactly is saved
//! at epoch boundaries: model, optimisers, ValueNorm, env states, every random stream, counters.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use srsv_envs::{EnvRng, EpisodeMetrics, VecEnv, derive_seed, stream_rng};
use srsv_model::checkpoint;
use tracing::info;

use crate::algo::{self, Algorithm};
use crate::buffer::Buffer;
use crate::config::Experiment;
use crate::error::{Error, Result};
use crate::evaluate::{EvalRequest, PolicyActor, PopulationResult, evaluate};
use crate::policy::{LoadedModel, RolloutPolicy};
use crate::ppo::UpdateStats;
use crate::rollout::{Collector, CollectorState};
use crate::run_dir::{CONFIG_FILE, EVAL_FILE, EnvIdentity, METRICS_FILE, RunDir, STATE_FILE, WRITE_LOCK, write_atomic};
use crate::value_norm::ValueNorm;

pub use crate::algo::sequence::model_config;

/// Trainer state at an epoch boundary (`state.json` of a checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainState {
    /// srsv version that wrote it.
    pub version: String,
    /// Completed epochs.
    pub epoch: usize,
    /// Env steps so far (per copy summed over copies).
    pub env_steps: u64,
    /// Finished episodes so far.
    pub episodes: u64,
    /// Training wall time so far (s).
    pub wall_s: f64,
    /// The env the model was trained on.
    pub env: EnvIdentity,
    /// ValueNorm statistics.
    pub value_norm: ValueNorm,
    /// Minibatch shuffling stream.
    pub trainer_rng: EnvRng,
    /// Env copies and policy streams.
    pub collector: CollectorState,
    /// Best evaluation so far: (epoch, selection metric mean).
    pub best: Option<(usize, f64)>,
    /// This epoch's evaluation is still to run (the checkpoint is written before it, so a
    /// resume runs it first).
    #[serde(default)]
    pub pending_eval: bool,
    /// The epoch count the lr schedule decays over, fixed when the run starts: extending
    /// `train.epochs` on resume continues at the final lr (old checkpoints: the run's epochs).
    #[serde(default)]
    pub lr_epochs: Option<usize>,
}

/// The learning rate of epoch `epoch` (1-based): constant, or linear decay from `lr` over
/// `total` epochs (MAT's schedule, `lr * (1 - (epoch - 1) / total)`); past `total` it stays
/// at the final epoch's value, never below it.
pub fn scheduled_lr(lr: f64, decay: bool, epoch: usize, total: usize) -> f64 {
    if !decay {
        return lr;
    }
    let total = total.max(1);
    let done = (epoch.max(1) - 1).min(total - 1);
    lr * (1.0 - done as f64 / total as f64)
}

/// How a training run ended.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// Completed epochs.
    pub epochs: usize,
    /// Env steps.
    pub env_steps: u64,
    /// Last evaluation.
    pub last_eval: Option<PopulationResult>,
}

/// Inputs of a training run.
pub struct TrainRun<'a> {
    /// The run folder (new, or the one being resumed).
    pub run: &'a RunDir,
    /// The resolved experiment.
    pub exp: &'a Experiment,
    /// Continue from the run's latest checkpoint.
    pub resume: bool,
    /// Progress display (hidden when stderr is not a terminal).
    pub progress: ProgressBar,
    /// Called once the envs, the device and (on resume) the checkpoint have been checked, and
    /// before anything is written to the run folder: bad input writes nothing.
    pub before_writes: Box<dyn FnOnce() -> Result<()> + 'a>,
}

pub use crate::run_dir::TIME_COLUMNS;

fn metric_columns(env_metrics: &[String]) -> Vec<String> {
    let mut h: Vec<String> =
        ["epoch", "env_steps", "episodes", "wall_s", "env_steps_per_s", "episode_return", "episode_length"]
            .map(String::from)
            .to_vec();
    h.extend(env_metrics.iter().cloned());
    h.extend(
        [
            "policy_loss",
            "value_loss",
            "entropy",
            "approx_kl",
            "clip_fraction",
            "grad_norm",
            "explained_variance",
            "lr",
            "env_s",
            "decode_s",
            "update_s",
        ]
        .map(String::from),
    );
    h
}

fn mean_of(eps: &[EpisodeMetrics], name: &str) -> f64 {
    let xs: Vec<f64> = eps.iter().filter_map(|m| m.get(name)).collect();
    if xs.is_empty() { f64::NAN } else { xs.iter().sum::<f64>() / xs.len() as f64 }
}

/// Three decimals, or "-" when no episode finished in this epoch (long episodes span epochs).
fn fmt_or_dash(x: f64) -> String {
    if x.is_nan() { "-".to_string() } else { format!("{x:.3}") }
}

fn fmt(x: f64) -> String {
    if x.is_nan() { String::new() } else { format!("{x:.6}") }
}

/// At most this many threads per core: more only make the cores thrash (the numbers do not
/// depend on the thread count). 4096 threads on 2 cores took the machine for half an hour.
pub const MAX_THREADS_PER_CORE: usize = 4;

/// Refuses `train.threads` above [`MAX_THREADS_PER_CORE`] per core of this machine.
pub fn check_threads(threads: usize) -> Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if threads > MAX_THREADS_PER_CORE * cores {
        return Err(Error::input(format!(
            "train.threads = {threads}: more than {MAX_THREADS_PER_CORE} per core of the {cores} here (0 uses every core; the numbers do not depend on it)"
        )));
    }
    Ok(())
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    check_threads(threads)?;
    let mut b = rayon::ThreadPoolBuilder::new();
    if threads > 0 {
        b = b.num_threads(threads);
    }
    b.build().map_err(|e| Error::input(format!("train.threads = {threads}: cannot start the threads ({e})")))
}

/// Everything the loop holds.
struct Session<'a> {
    exp: &'a Experiment,
    run: &'a RunDir,
    spec: srsv_envs::EnvSpec,
    metric_names: Vec<String>,
    algo: Box<dyn Algorithm>,
    collector: Collector,
    trainer_rng: EnvRng,
    state: TrainState,
    /// The TensorBoard event file (`train.tensorboard`).
    board: Option<crate::tensorboard::Board>,
}

impl Session<'_> {
    fn save_checkpoint(&self, which: &str, state: &TrainState) -> Result<()> {
        let _guard = WRITE_LOCK.lock().unwrap_or_else(|p| p.into_inner());
        let staged = self.run.staging_checkpoint(which)?;
        self.algo.save(&staged)?;
        // The state file last: a folder without it is never taken for a checkpoint.
        let json = serde_json::to_vec(state).expect("state serialises");
        write_atomic(&staged.join(STATE_FILE), &json)?;
        self.run.commit_checkpoint(which, &staged)
    }

    fn evaluate(&self, policy: &std::sync::Arc<dyn RolloutPolicy>) -> Result<PopulationResult> {
        let e = &self.exp.eval;
        let req = EvalRequest {
            env: self.exp.env.clone(),
            populations: vec![self.spec.n_agents],
            episodes: e.episodes,
            seed: e.seed,
            seeds: e.seeds,
            record: None,
            progress: false,
        };
        let greedy = e.greedy;
        let mut res =
            evaluate(&req, |spec, seed| Ok(Box::new(PolicyActor::new(policy.clone(), spec, seed, greedy)?) as _))?;
        Ok(res.remove(0))
    }

    /// The pending evaluation of the current epoch: a line in `eval.jsonl`, `best` if it is at
    /// least as good as the best so far (a tie goes to the later checkpoint: more training, the
    /// same score), then `latest` again with the evaluation no longer pending.
    fn evaluate_epoch(
        &mut self,
        pool: &rayon::ThreadPool,
        out: &mut std::fs::File,
        path: &Path,
    ) -> Result<PopulationResult> {
        let epoch = self.state.epoch;
        let policy = self.algo.policy();
        let res = pool.install(|| self.evaluate(&policy))?;
        let m: serde_json::Map<String, serde_json::Value> =
            res.metrics.iter().map(|(k, v)| (k.clone(), serde_json::json!({"mean": v.mean, "std": v.std}))).collect();
        let line = serde_json::json!({
            "epoch": epoch, "env_steps": self.state.env_steps, "agents": res.agents,
            "episodes": res.episodes, "greedy": self.exp.eval.greedy, "metrics": m,
        });
        {
            let _guard = WRITE_LOCK.lock().unwrap_or_else(|p| p.into_inner());
            writeln!(out, "{line}").map_err(|e| Error::io(path, e))?;
            out.flush().and_then(|_| out.sync_data()).map_err(|e| Error::io(path, e))?;
        }
        if let Some(board) = &mut self.board {
            board.eval_line(&line)?;
        }
        let summary: Vec<String> = res.metrics.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
        info!(epoch, "evaluation: {}", summary.join(", "));
        self.state.pending_eval = false;
        if let Some(p) = res.get(&self.spec.selection_metric)
            && self.state.best.is_none_or(|(_, b)| p.mean >= b)
        {
            self.state.best = Some((epoch, p.mean));
            self.save_checkpoint("best", &self.state)?;
        }
        self.save_checkpoint("latest", &self.state)?;
        Ok(res)
    }
}

/// The memory estimate of training `exp` ([`crate::memory`]): the process, the env copies and
/// what the algorithm declares for its weights, buffer, update and rollout decode.
pub fn training_memory(exp: &Experiment) -> Result<crate::memory::Estimate> {
    let env = exp.env.build()?;
    let spec = env.spec();
    let n = spec.n_agents;
    let mut est = crate::memory::Estimate::new();
    est.add("the env copies", crate::memory::env_bytes(spec, exp.train.envs));
    let at = algo::MemorySizes { agents: n, copies: exp.train.envs, threads: threads_of(exp), training: true };
    algo::kind(exp.algo.name()).memory(exp, spec, at, &mut est);
    Ok(est)
}

/// The memory estimate of evaluating `exp`'s model with `agents` agents and `episodes` env
/// copies at once.
pub fn eval_memory(exp: &Experiment, agents: usize, episodes: usize) -> Result<crate::memory::Estimate> {
    let env = exp.env.with_agents(agents)?.build()?;
    let spec = env.spec();
    let mut est = crate::memory::Estimate::new();
    est.add("the env copies", crate::memory::env_bytes(spec, episodes));
    let threads = rayon::current_num_threads();
    let at = algo::MemorySizes { agents, copies: episodes, threads, training: false };
    algo::kind(exp.algo.name()).memory(exp, spec, at, &mut est);
    Ok(est)
}

/// Threads a run of `exp` decodes with (`train.threads`, 0: every core).
fn threads_of(exp: &Experiment) -> usize {
    match exp.train.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        t => t,
    }
}

/// Refuses, before anything is allocated or written, a run whose estimate
/// ([`training_memory`]) is above the memory available or `limit`, naming the sizes and the
/// largest part.
pub fn check_memory(exp: &Experiment, limit: crate::memory::Limit) -> Result<()> {
    let est = training_memory(exp)?;
    let t = &exp.train;
    let what = format!(
        "train.envs = {}, train.steps = {}, {} agents, model.n_embd = {}",
        t.envs,
        t.steps,
        exp.env.agents()?,
        exp.model.n_embd
    );
    est.check(&what, limit)
}

/// A checkpoint loaded for resuming.
struct Resumed {
    algo: Box<dyn Algorithm>,
    state: TrainState,
    /// Loaded from the previous checkpoint because `latest` is damaged.
    fell_back: bool,
}

/// Loads every file of checkpoint folder `dir` (any failure means the checkpoint is damaged).
fn load_checkpoint(
    dir: &Path,
    exp: &Experiment,
    spec: &srsv_envs::EnvSpec,
    device: &burn::prelude::Device,
) -> Result<Resumed> {
    let algo = algo::kind(exp.algo.name()).load(exp, spec, dir, device)?;
    let path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let state: TrainState =
        serde_json::from_str(&text).map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
    Ok(Resumed { algo, state, fell_back: false })
}

/// The run's latest checkpoint, or the previous one when the latest is damaged (with a warning
/// naming what is wrong). A checkpoint of another env is an error, not damage.
fn load_latest(
    run: &RunDir,
    exp: &Experiment,
    spec: &srsv_envs::EnvSpec,
    device: &burn::prelude::Device,
    identity: &EnvIdentity,
) -> Result<Resumed> {
    let candidates = run.checkpoint_candidates("latest");
    if candidates.is_empty() {
        return Err(Error::input(format!("{} has no checkpoint to resume from", run.path().display())));
    }
    let mut damage = Vec::new();
    for dir in &candidates {
        match load_checkpoint(dir, exp, spec, device) {
            Ok(r) if !r.state.env.matches(identity) => {
                return Err(Error::input(format!(
                    "{}: the checkpoint was trained on {:?}, the config gives {:?}",
                    dir.display(),
                    r.state.env,
                    identity
                )));
            }
            Ok(r) => {
                if !damage.is_empty() {
                    tracing::warn!("{}; resuming from {} (epoch {})", damage.join("; "), dir.display(), r.state.epoch);
                }
                return Ok(Resumed { fell_back: !damage.is_empty(), ..r });
            }
            Err(e) => damage.push(format!("damaged checkpoint: {e}")),
        }
    }
    Err(Error::input(format!("{}: no usable checkpoint ({})", run.path().display(), damage.join("; "))))
}

/// Keeps the lines of `eval.jsonl` up to `epoch` (before it when its evaluation is pending):
/// lines written after the checkpoint are dropped, and a damaged line is reported and dropped
/// while the good ones after it are kept.
fn trim_eval_file(run: &RunDir, epoch: usize, pending: bool) -> Result<()> {
    let path = run.file(EVAL_FILE);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
    let mut kept = String::new();
    let mut damaged = Vec::new();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<serde_json::Value>(line).ok().and_then(|v| v["epoch"].as_u64()) {
            Some(e) if (e as usize) < epoch || (e as usize == epoch && !pending) => {
                kept.push_str(line);
                kept.push('\n');
            }
            Some(_) => {}
            None => damaged.push(k + 1),
        }
    }
    if !damaged.is_empty() {
        tracing::warn!("{}: dropped damaged line(s) {:?}, kept the others", path.display(), damaged);
    }
    if kept != text {
        write_atomic(&path, kept.as_bytes())?;
    }
    Ok(())
}

/// The run's starting point: its latest checkpoint when resuming (refused where `train.epochs`
/// would cut it or a file its checkpoint counts is missing), else a fresh model and state.
fn starting_point(
    opts: &TrainRun<'_>,
    spec: &srsv_envs::EnvSpec,
    device: &burn::prelude::Device,
    identity: EnvIdentity,
) -> Result<Resumed> {
    let t = &opts.exp.train;
    let exp = opts.exp;
    if opts.resume {
        let r = load_latest(opts.run, exp, spec, device, &identity)?;
        if t.epochs < r.state.epoch {
            return Err(Error::input(format!(
                "train.epochs = {}: {} has trained {} epochs already (a run is extended, never cut)",
                t.epochs,
                opts.run.path().display(),
                r.state.epoch
            )));
        }
        for f in [METRICS_FILE, EVAL_FILE] {
            let p = opts.run.file(f);
            if !p.is_file() {
                return Err(Error::input(format!(
                    "{}: missing, so the run cannot be resumed (its checkpoint counts its rows)",
                    p.display()
                )));
            }
        }
        return Ok(r);
    }
    let algo = algo::kind(exp.algo.name()).create(exp, spec, derive_seed(t.seed, "model", 0), device)?;
    let state = TrainState {
        version: env!("CARGO_PKG_VERSION").to_string(),
        epoch: 0,
        env_steps: 0,
        episodes: 0,
        wall_s: 0.0,
        env: identity,
        value_norm: ValueNorm::new(exp.ppo.value_norm),
        trainer_rng: stream_rng(t.seed, "trainer", 0),
        collector: CollectorState {
            envs: serde_json::Value::Null,
            rngs: vec![],
            orders: None,
            memory: None,
            starts: None,
        },
        best: None,
        pending_eval: false,
        lr_epochs: Some(t.epochs),
    };
    Ok(Resumed { algo, state, fell_back: false })
}

/// One `metrics.csv` row of an epoch (the columns of [`metric_columns`]): counters, the
/// rollout's episode means, the update's statistics and the timings.
fn metrics_row(
    s: &Session<'_>,
    rollout: &crate::rollout::RolloutStats,
    stats: &UpdateStats,
    ev: f64,
    lr: f64,
    (steps, epoch_s, update_s): (u64, f64, f64),
) -> Vec<String> {
    let mut row = vec![
        s.state.epoch.to_string(),
        s.state.env_steps.to_string(),
        s.state.episodes.to_string(),
        format!("{:.3}", s.state.wall_s),
        format!("{:.1}", steps as f64 / epoch_s),
        fmt(mean_of(&rollout.episodes, "return")),
        fmt(mean_of(&rollout.episodes, "length")),
    ];
    row.extend(s.metric_names.iter().map(|m| fmt(mean_of(&rollout.episodes, m))));
    row.extend([
        fmt(stats.policy_loss),
        fmt(stats.value_loss),
        fmt(stats.entropy),
        fmt(stats.approx_kl),
        fmt(stats.clip_fraction),
        fmt(stats.grad_norm),
        fmt(ev),
        format!("{lr:e}"),
        format!("{:.3}", rollout.env_s),
        format!("{:.3}", rollout.decode_s),
        format!("{update_s:.3}"),
    ]);
    row
}

/// Opens `metrics.csv` and `eval.jsonl` for appending: a resumed run first drops the rows
/// logged after its checkpoint (a crash may have left some), a new one writes its config and
/// the headers.
fn open_logs(s: &Session<'_>, columns: &[String], resume: bool) -> Result<(std::fs::File, std::fs::File)> {
    let metrics_path = s.run.file(METRICS_FILE);
    if resume {
        s.run.truncate_lines(METRICS_FILE, 1, s.state.epoch)?;
        trim_eval_file(s.run, s.state.epoch, s.state.pending_eval)?;
    } else {
        write_atomic(&s.run.file(CONFIG_FILE), s.exp.to_toml().as_bytes())?;
        write_atomic(&metrics_path, format!("{}\n", columns.join(",")).as_bytes())?;
        write_atomic(&s.run.file(EVAL_FILE), b"")?;
    }
    let open = |p: &Path| std::fs::OpenOptions::new().append(true).open(p).map_err(|e| Error::io(p, e));
    Ok((open(&metrics_path)?, open(&s.run.file(EVAL_FILE))?))
}

/// Runs (or resumes) a training run to `train.epochs` epochs.
///
/// The `latest` checkpoint is written after every epoch (the epoch's evaluation, when due,
/// runs after it and is marked pending in it), so a kill at any moment loses at most the epoch
/// in flight. Signals are the binary's business: it exits once [`WRITE_LOCK`] is free.
pub fn train(opts: TrainRun<'_>) -> Result<TrainSummary> {
    let exp = opts.exp;
    let t = &exp.train;
    let env_pool = pool(t.threads)?;
    // The fused engine splits rows into fixed chunks and sums them in order, so it may use every
    // thread and stay bit-reproducible; Burn's autodiff runs single-threaded (faster at these
    // sizes, and reproducible).
    let learner_pool = match exp.ppo.engine {
        crate::config::Engine::Fused => pool(t.threads)?,
        crate::config::Engine::Autodiff => pool(1)?,
    };
    let make = |_: usize| exp.env.build();
    let mut envs = VecEnv::new(t.envs, t.seed, "env", true, make)?;
    env_pool.install(|| envs.reset())?;
    let spec = envs.spec().clone();
    let metric_names: Vec<String> = envs.env(0).metrics().names().map(String::from).collect();
    let device = crate::ppo::named_device(&t.device)?;
    if algo::kind(exp.algo.name()).cpu_only() && t.device != "cpu" {
        return Err(Error::input(format!(
            "train.device = {:?}: {} trains on the CPU only",
            t.device,
            exp.algo.name().name()
        )));
    }
    let identity = EnvIdentity::of(&exp.env, spec.obs_dim, spec.n_agents);
    let Resumed { mut algo, state, fell_back } = starting_point(&opts, &spec, &device, identity)?;
    algo.set_value_norm(state.value_norm.clone());
    let policy = algo.policy();
    let mut collector = Collector::new(
        envs,
        derive_seed(t.seed, "policy", 0),
        t.shuffle_agents,
        policy.memory_width(),
        policy.needs_states(),
        exp.ppo.bootstrap_truncation,
    );
    if opts.resume {
        collector.restore(&state.collector)?;
    }
    // Everything is checked: from here on the run folder may be written.
    (opts.before_writes)()?;
    if fell_back {
        // The damaged `latest` is set aside before anything is saved, so the next save cannot
        // take the only good checkpoint (`.latest.prev`) for the one to replace.
        opts.run.set_aside_damaged("latest")?;
    }
    let lr_epochs = state.lr_epochs.unwrap_or(t.epochs);
    let mut s = Session {
        exp,
        run: opts.run,
        trainer_rng: state.trainer_rng.clone(),
        spec: spec.clone(),
        metric_names,
        algo,
        collector,
        state,
        board: None,
    };
    let columns = metric_columns(&s.metric_names);
    let (metrics_path, eval_path) = (s.run.file(METRICS_FILE), s.run.file(EVAL_FILE));
    let (mut metrics_out, mut eval_out) = open_logs(&s, &columns, opts.resume)?;
    if t.tensorboard {
        s.board = Some(crate::tensorboard::Board::open(s.run)?);
    }

    let mut buf = Buffer::new(s.algo.buffer_shape(t.steps, t.envs, &spec));
    let bar = opts.progress;
    bar.set_length(t.epochs as u64);
    bar.set_position(s.state.epoch as u64);
    // The progress line shows the metric that selects `best` (DubinsCar: success ratio, not the
    // reach ratio that saturates early).
    let selection = spec.selection_metric.clone();
    let mut last_eval = None;
    let what = algo::kind(exp.algo.name()).describe(exp);
    info!(run = %s.run.path().display(), env = %spec.name, agents = spec.n_agents, obs = spec.obs_dim, algo = %what, "training");

    if s.state.pending_eval {
        // Killed during the last epoch's evaluation: run it now, as the uninterrupted run did.
        last_eval = Some(s.evaluate_epoch(&env_pool, &mut eval_out, &eval_path)?);
    }
    if opts.resume {
        // Killed while the last epoch's numbered copy was written: write it now (the state is
        // the one that copy would have held).
        let epoch = s.state.epoch;
        let name = format!("epoch-{epoch:04}");
        if t.checkpoint_every > 0
            && epoch > 0
            && epoch.is_multiple_of(t.checkpoint_every)
            && s.run.checkpoint_candidates(&name).is_empty()
        {
            s.save_checkpoint(&name, &s.state)?;
        }
    }
    while s.state.epoch < t.epochs {
        let epoch = s.state.epoch + 1;
        let t_epoch = Instant::now();
        let policy = s.algo.policy();
        // Rollout.
        let rollout =
            env_pool.install(|| s.collector.collect(policy.as_ref(), &mut buf)).map_err(diverged_at(epoch))?;
        // Advantages and update.
        let t_update = Instant::now();
        buf.compute_returns(s.algo.value_norm(), exp.ppo.gamma, exp.ppo.gae_lambda);
        let ev = buf.explained_variance(s.algo.value_norm());
        buf.normalize_advantages();
        let lr = scheduled_lr(exp.ppo.lr, exp.ppo.lr_decay, epoch, lr_epochs);
        let (algo, rng) = (&mut s.algo, &mut s.trainer_rng);
        let stats: UpdateStats = learner_pool.install(|| algo.update(&buf, lr, rng)).map_err(diverged_at(epoch))?;
        let update_s = t_update.elapsed().as_secs_f64();
        check_update(&stats, s.algo.as_ref(), epoch).map_err(diverged_at(epoch))?;

        // Bookkeeping.
        let steps = (t.steps * t.envs) as u64;
        s.state.epoch = epoch;
        s.state.env_steps += steps;
        s.state.episodes += rollout.episodes.len() as u64;
        let epoch_s = t_epoch.elapsed().as_secs_f64();
        s.state.wall_s += epoch_s;
        s.state.value_norm = s.algo.value_norm().clone();
        s.state.trainer_rng = s.trainer_rng.clone();
        let row = metrics_row(&s, &rollout, &stats, ev, lr, (steps, epoch_s, update_s));
        // The row is durable before the checkpoint that counts it.
        writeln!(metrics_out, "{}", row.join(",")).map_err(|e| Error::io(&metrics_path, e))?;
        metrics_out.flush().and_then(|_| metrics_out.sync_data()).map_err(|e| Error::io(&metrics_path, e))?;
        if let Some(board) = &mut s.board {
            board.metrics_row(&columns, &row)?;
        }
        let train_selection = mean_of(&rollout.episodes, &selection);

        // Checkpoint every epoch, then the evaluation if due (marked pending in the checkpoint).
        let last = epoch == t.epochs;
        let do_eval = (t.eval_every > 0 && epoch.is_multiple_of(t.eval_every)) || last;
        s.state.collector = s.collector.state();
        s.state.pending_eval = do_eval;
        s.save_checkpoint("latest", &s.state)?;
        if do_eval {
            last_eval = Some(s.evaluate_epoch(&env_pool, &mut eval_out, &eval_path)?);
        }
        if t.checkpoint_every > 0 && epoch.is_multiple_of(t.checkpoint_every) {
            s.save_checkpoint(&format!("epoch-{epoch:04}"), &s.state)?;
        }
        info!(
            epoch,
            env_steps = s.state.env_steps,
            sps = format!("{:.0}", steps as f64 / epoch_s),
            ret = fmt_or_dash(mean_of(&rollout.episodes, "return")),
            selection = format!("{selection} {}", fmt_or_dash(train_selection)),
            kl = format!("{:.4}", stats.approx_kl),
            "epoch"
        );
        bar.set_position(epoch as u64);
        bar.set_message(format!(
            "{:.0} env-steps/s | {selection} {}",
            steps as f64 / epoch_s,
            fmt_or_dash(train_selection)
        ));
    }
    bar.finish_and_clear();
    Ok(TrainSummary { epochs: s.state.epoch, env_steps: s.state.env_steps, last_eval })
}

/// What the run folder holds when epoch `epoch` diverges: a diverged first epoch has no
/// checkpoint to point at.
fn checkpoints_held(epoch: usize) -> String {
    if epoch > 1 {
        format!("the checkpoints hold epoch {}", epoch - 1)
    } else {
        "it diverged in its first epoch, before any checkpoint".to_string()
    }
}

/// A diverged rollout or update says what the checkpoints hold.
fn diverged_at(epoch: usize) -> impl Fn(Error) -> Error {
    move |e| match e {
        Error::Diverged(m) => Error::Diverged(format!("{m}; {}", checkpoints_held(epoch))),
        other => other,
    }
}

/// A diverged update is a training failure (exit 3): nothing of it reaches a checkpoint.
fn check_update(stats: &UpdateStats, algo: &dyn Algorithm, epoch: usize) -> Result<()> {
    if !algo.weights_finite() {
        return Err(Error::Diverged(format!(
            "a weight is not finite after the update of epoch {epoch} (lower ppo.lr)"
        )));
    }
    for (name, v) in [
        ("policy loss", stats.policy_loss),
        ("value loss", stats.value_loss),
        ("entropy", stats.entropy),
        ("gradient norm", stats.grad_norm),
    ] {
        if !v.is_finite() {
            return Err(Error::Diverged(format!(
                "{name} is {v} at epoch {epoch} (lower ppo.lr or raise ppo.max_grad_norm)"
            )));
        }
    }
    Ok(())
}

/// Loads the model a run folder (or a checkpoint folder) holds, for evaluation.
///
/// A run folder gives its `best` checkpoint, or `latest` when there is no best.
pub fn load_for_eval(path: &std::path::Path) -> Result<(Experiment, LoadedModel, TrainState)> {
    let (run_root, ckpt) = if path.join(checkpoint::WEIGHTS_FILE).is_file() {
        let root = path.parent().and_then(|p| p.parent()).map(|p| p.to_path_buf());
        (root, path.to_path_buf())
    } else {
        let run = RunDir::existing(path)?;
        let ck = run.checkpoint_path("best").or_else(|| run.checkpoint_path("latest"));
        (
            Some(run.path().to_path_buf()),
            ck.ok_or_else(|| Error::input(format!("{} has no checkpoint", path.display())))?,
        )
    };
    let root =
        run_root.ok_or_else(|| Error::input(format!("{}: cannot find the run's {CONFIG_FILE}", path.display())))?;
    let exp = Experiment::load_run(&root.join(CONFIG_FILE), &[])?;
    let model = LoadedModel::load(&ckpt)?;
    let text = std::fs::read_to_string(ckpt.join(STATE_FILE)).map_err(|e| Error::io(ckpt.join(STATE_FILE), e))?;
    let state: TrainState =
        serde_json::from_str(&text).map_err(|e| Error::input(format!("{}: {e}", ckpt.display())))?;
    Ok((exp, model, state))
}
