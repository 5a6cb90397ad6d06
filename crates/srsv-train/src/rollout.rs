//! Rollout collection: E env copies stepped in parallel for T steps, actions from the KV-cached
//! decode of the current policy.
//!
//! Each copy owns a policy generator (stream `("policy", k)`), so sampling does not depend on
//! the thread count. With `shuffle_agents`, each copy draws a new agent order at every episode
//! start: the model sees the agents in that order, the env gets the actions back in its own.

use std::time::Instant;

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use srsv_envs::{ActionBuf, EnvRng, EpisodeMetrics, VecEnv, stream_rng};
use srsv_model::infer::{ActionsOut, DecodeRequest, Decoded, Inference};

use crate::buffer::Buffer;
use crate::error::{Error, Result};

/// What one rollout measured.
#[derive(Clone, Debug, Default)]
pub struct RolloutStats {
    /// Episodes that ended during the rollout, with their metrics.
    pub episodes: Vec<EpisodeMetrics>,
    /// Seconds spent stepping envs.
    pub env_s: f64,
    /// Seconds spent decoding (actions, values, bootstraps).
    pub decode_s: f64,
}

/// Collector state that must survive a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CollectorState {
    /// Env copies (state, generators, counters).
    pub envs: serde_json::Value,
    /// Policy generators, one per copy.
    pub rngs: Vec<EnvRng>,
    /// Agent order per copy (model position -> env agent), when shuffling.
    pub orders: Option<Vec<Vec<usize>>>,
}

/// Steps the env copies with the policy.
pub struct Collector {
    /// The env copies.
    pub envs: VecEnv,
    rngs: Vec<EnvRng>,
    orders: Option<Vec<Vec<usize>>>,
}

/// A diverged policy decodes NaN values, log-probs or actions: a training failure, caught here
/// before the env would refuse the action as bad input.
fn check_finite(dec: &Decoded, t: usize) -> Result<()> {
    let bad = |what: &str| Err(Error::Diverged(format!("the policy produced a non-finite {what} at rollout step {t}")));
    if dec.values.iter().any(|v| !v.is_finite()) {
        return bad("value");
    }
    if dec.log_prob.iter().any(|v| v.is_nan()) {
        return bad("log-probability");
    }
    if let ActionsOut::Continuous(a) = &dec.actions
        && a.iter().any(|v| !v.is_finite())
    {
        return bad("action");
    }
    Ok(())
}

fn model_err(e: srsv_model::ModelError) -> Error {
    Error::Internal(format!("decode: {e}"))
}

impl Collector {
    /// A collector over `envs` (already reset), policy streams from `seed`.
    pub fn new(envs: VecEnv, seed: u64, shuffle_agents: bool) -> Self {
        let copies = envs.copies();
        let mut rngs: Vec<EnvRng> = (0..copies).map(|k| stream_rng(seed, "policy", k as u64)).collect();
        let n = envs.spec().n_agents;
        let orders = shuffle_agents.then(|| {
            rngs.iter_mut()
                .map(|r| {
                    let mut o: Vec<usize> = (0..n).collect();
                    o.shuffle(r);
                    o
                })
                .collect()
        });
        Collector { envs, rngs, orders }
    }

    /// Everything needed to continue exactly.
    pub fn state(&self) -> CollectorState {
        CollectorState { envs: self.envs.snapshot(), rngs: self.rngs.clone(), orders: self.orders.clone() }
    }

    /// Restores [`Collector::state`].
    pub fn restore(&mut self, s: &CollectorState) -> Result<()> {
        self.envs.restore(&s.envs)?;
        if s.rngs.len() != self.rngs.len() {
            return Err(Error::input(format!(
                "checkpoint has {} policy streams, run has {} env copies",
                s.rngs.len(),
                self.rngs.len()
            )));
        }
        self.rngs = s.rngs.clone();
        self.orders = s.orders.clone();
        Ok(())
    }

    /// Permutes per-agent rows of `src` (env order) into model order, `per` values per agent.
    fn to_model<T: Copy>(&self, src: &[T], per: usize) -> Vec<T> {
        let Some(orders) = &self.orders else { return src.to_vec() };
        let n = self.envs.spec().n_agents;
        let mut out = Vec::with_capacity(src.len());
        for (k, order) in orders.iter().enumerate() {
            for &agent in order {
                let at = (k * n + agent) * per;
                out.extend_from_slice(&src[at..at + per]);
            }
        }
        out
    }

    /// Decodes the current observations (in model order).
    fn decode(&mut self, inf: &Inference, obs: &[f32], greedy: bool, values: bool) -> Result<Decoded> {
        let spec = self.envs.spec();
        let (copies, n) = (self.envs.copies(), spec.n_agents);
        let av = self.envs.masks().map(|m| self.to_model(m, m.len() / (copies * n)));
        let req = DecodeRequest { rows: copies, n, obs, available: av.as_deref(), greedy, values, keep_logits: false };
        inf.decode(&req, &mut self.rngs).map_err(model_err)
    }

    /// Writes decoded actions (model order) into the env action buffer (env order).
    fn to_env_actions(&self, actions: &ActionsOut, out: &mut ActionBuf) {
        let n = self.envs.spec().n_agents;
        let w = self.envs.spec().action.width();
        match (actions, out) {
            (ActionsOut::Discrete(a), ActionBuf::Discrete(o)) => match &self.orders {
                None => o.copy_from_slice(a),
                Some(orders) => {
                    for (k, order) in orders.iter().enumerate() {
                        for (p, &agent) in order.iter().enumerate() {
                            o[k * n + agent] = a[k * n + p];
                        }
                    }
                }
            },
            (ActionsOut::Continuous(a), ActionBuf::Continuous(o)) => match &self.orders {
                None => o.copy_from_slice(a),
                Some(orders) => {
                    for (k, order) in orders.iter().enumerate() {
                        for (p, &agent) in order.iter().enumerate() {
                            let (src, dst) = ((k * n + p) * w, (k * n + agent) * w);
                            o[dst..dst + w].copy_from_slice(&a[src..src + w]);
                        }
                    }
                }
            },
            _ => unreachable!("the model's action kind matches the env's"),
        }
    }

    /// Fills `buf` with `buf.shape.steps` steps of every copy; bootstraps truncated episodes
    /// and the last observation with fresh decodes.
    pub fn collect(&mut self, inf: &Inference, buf: &mut Buffer) -> Result<RolloutStats> {
        let spec = self.envs.spec().clone();
        let (copies, n, d) = (self.envs.copies(), spec.n_agents, spec.obs_dim);
        let mut stats = RolloutStats::default();
        let mut act = ActionBuf::for_spec(&spec, copies);
        for t in 0..buf.shape.steps {
            let t0 = Instant::now();
            let obs = self.to_model(self.envs.obs(), d);
            let active = self.to_model(self.envs.active(), 1);
            let dec = self.decode(inf, &obs, false, true)?;
            check_finite(&dec, t)?;
            let av = self.envs.masks().map(|m| self.to_model(m, m.len() / (copies * n)));
            buf.push_decode(t, &obs, av.as_deref(), &active, &dec);
            self.to_env_actions(&dec.actions, &mut act);
            stats.decode_s += t0.elapsed().as_secs_f64();

            let t1 = Instant::now();
            let steps = self.envs.step(act.as_batch())?.to_vec();
            stats.env_s += t1.elapsed().as_secs_f64();

            let t2 = Instant::now();
            let mut truncated = Vec::new();
            for (k, s) in steps.iter().enumerate() {
                buf.push_outcome(t, k, s.reward, s.terminated, s.truncated);
                if s.truncated {
                    truncated.push(k);
                }
                if let Some(m) = &s.episode {
                    stats.episodes.push(m.clone());
                }
            }
            if !truncated.is_empty() {
                self.bootstrap_truncated(inf, buf, t, &truncated)?;
            }
            // New episodes get a new agent order.
            if let Some(orders) = self.orders.as_mut() {
                for (k, s) in steps.iter().enumerate() {
                    if s.episode.is_some() {
                        orders[k].shuffle(&mut self.rngs[k]);
                    }
                }
            }
            stats.decode_s += t2.elapsed().as_secs_f64();
        }
        let t3 = Instant::now();
        let obs = self.to_model(self.envs.obs(), d);
        let last = self.decode(inf, &obs, false, true)?;
        buf.last_values.copy_from_slice(&last.values);
        stats.decode_s += t3.elapsed().as_secs_f64();
        Ok(stats)
    }

    /// Values of the final observations of the copies truncated at step t (before their new
    /// episode's agent order is drawn).
    fn bootstrap_truncated(&mut self, inf: &Inference, buf: &mut Buffer, t: usize, copies: &[usize]) -> Result<()> {
        let spec = self.envs.spec();
        let (n, d) = (spec.n_agents, spec.obs_dim);
        let fin = self.to_model(self.envs.final_obs(), d);
        let rows = copies.len();
        let mut obs = Vec::with_capacity(rows * n * d);
        for &k in copies {
            obs.extend_from_slice(&fin[k * n * d..(k + 1) * n * d]);
        }
        let av = self.envs.final_masks().map(|m| {
            let per = m.len() / (self.envs.copies() * n);
            let fm = self.to_model(m, per);
            copies.iter().flat_map(|&k| fm[k * n * per..(k + 1) * n * per].iter().copied()).collect::<Vec<bool>>()
        });
        let req = DecodeRequest {
            rows,
            n,
            obs: &obs,
            available: av.as_deref(),
            greedy: false,
            values: true,
            keep_logits: false,
        };
        let mut rngs: Vec<EnvRng> = copies.iter().map(|&k| self.rngs[k].clone()).collect();
        let dec = inf.decode(&req, &mut rngs).map_err(model_err)?;
        for (j, &k) in copies.iter().enumerate() {
            self.rngs[k] = rngs[j].clone();
            buf.push_final_values(t, k, &dec.values[j * n..(j + 1) * n]);
        }
        Ok(())
    }
}
