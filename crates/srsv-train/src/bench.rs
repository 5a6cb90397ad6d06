//! Benchmarks behind `srsv bench ...`: env stepping throughput (and, with the model, decode and
//! training-step times). Figures are medians or totals over repeated runs in one process, so
//! ratios printed side by side come from the same machine state.

use std::time::Instant;

use serde::Serialize;
use srsv_envs::{ActionBuf, EnvConfig, VecEnv};

use crate::error::{Error, Result};

/// One row of `srsv bench env`.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBenchRow {
    /// Env name.
    pub env: String,
    /// Agents per env copy.
    pub agents: usize,
    /// Env copies stepped together.
    pub copies: usize,
    /// Worker threads.
    pub threads: usize,
    /// Env steps timed (per copy).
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

/// Steps `copies` copies of `cfg` under the reference policy until `min_s` seconds have passed
/// (whole episodes, at least one); returns (steps per copy, seconds) of the stepping alone.
fn time_batch(cfg: &EnvConfig, copies: usize, seed: u64, min_s: f64) -> Result<(usize, f64)> {
    let mut steps = 0usize;
    let mut secs = 0.0f64;
    let mut round = 0u64;
    while secs < min_s || round == 0 {
        let mut envs = VecEnv::new(copies, seed + round, "bench", false, |_| cfg.build())?;
        envs.reset()?;
        let mut acts = ActionBuf::for_spec(envs.spec(), copies);
        let t0 = Instant::now();
        while !envs.all_done() {
            envs.reference_actions(&mut acts)?;
            envs.step(acts.as_batch())?;
            steps += 1;
        }
        secs += t0.elapsed().as_secs_f64();
        round += 1;
    }
    Ok((steps, secs))
}

/// Wall time of reset + one full reference-policy episode of one copy.
fn time_episode(cfg: &EnvConfig, seed: u64) -> Result<f64> {
    let t0 = Instant::now();
    time_batch(cfg, 1, seed, 0.0)?;
    Ok(t0.elapsed().as_secs_f64())
}

/// Measures every population with 1 thread and with `all_threads`.
///
/// Each population steps enough copies for about `target_agents` agents in total, so small
/// populations are not measured on a handful of agents.
pub fn bench_env(
    env: &EnvConfig,
    populations: &[usize],
    target_agents: usize,
    all_threads: usize,
    min_s: f64,
) -> Result<Vec<EnvBenchRow>> {
    let mut rows = Vec::new();
    let mut thread_counts = vec![1];
    if all_threads > 1 {
        thread_counts.push(all_threads);
    }
    for &n in populations {
        if n == 0 {
            return Err(Error::input("--agents: population 0 is not allowed"));
        }
        let cfg = env.with_agents(n);
        cfg.validate()?;
        let copies = target_agents.div_ceil(n).max(1);
        for &threads in &thread_counts {
            let p = pool(threads)?;
            let (steps, secs) = p.install(|| time_batch(&cfg, copies, 1, min_s))?;
            let episode_s = p.install(|| time_episode(&cfg, 7))?;
            rows.push(EnvBenchRow {
                env: cfg.name().to_string(),
                agents: n,
                copies,
                threads,
                steps,
                agent_steps_per_s: (copies * n * steps) as f64 / secs,
                env_steps_per_s: (copies * steps) as f64 / secs,
                episode_s,
            });
        }
    }
    Ok(rows)
}
