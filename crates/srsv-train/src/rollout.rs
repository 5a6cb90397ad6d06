//! Rollout collection: E env copies stepped in parallel for T steps, actions from the current
//! policy ([`RolloutPolicy`]: SrSv/MAT's KV-cached decode, MAPPO's actor and critic).
//!
//! Each copy owns a policy generator (stream `("policy", k)`), so sampling does not depend on
//! the thread count. With `shuffle_agents`, each copy draws a new agent order at every episode
//! start: the model sees the agents in that order, the env gets the actions back in its own.
//! A recurrent policy's memory lives here, one state per agent, reset when its copy starts an
//! episode, and is saved with the collector so a resume continues it exactly.

use std::time::Instant;

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use srsv_envs::{ActionBuf, EnvRng, EpisodeMetrics, VecEnv, stream_rng};
use srsv_model::infer::{ActionsOut, Decoded};

use crate::buffer::Buffer;
use crate::error::{Error, Result};
use crate::policy::{Memory, PolicyInput, RolloutPolicy};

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
    /// A recurrent policy's state per agent (model order).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub memory: Option<Memory>,
    /// Which copies start an episode at their next step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<Vec<bool>>,
}

/// Steps the env copies with the policy.
pub struct Collector {
    /// The env copies.
    pub envs: VecEnv,
    rngs: Vec<EnvRng>,
    orders: Option<Vec<Vec<usize>>>,
    memory: Option<Memory>,
    starts: Vec<bool>,
    /// Bootstrap time-limited episodes from their last state (else: terminal).
    bootstrap_truncation: bool,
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

impl Collector {
    /// A collector over `envs` (already reset), policy streams from `seed`; `memory_width`:
    /// the hidden width of a recurrent policy; `bootstrap_truncation`: bootstrap time limits.
    pub fn new(
        mut envs: VecEnv,
        seed: u64,
        shuffle_agents: bool,
        memory_width: Option<usize>,
        needs_states: bool,
        bootstrap_truncation: bool,
    ) -> Self {
        if needs_states {
            envs.track_agent_states();
        }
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
        let memory = memory_width.map(|w| Memory::zeros(copies * n, w));
        Collector { envs, rngs, orders, memory, starts: vec![true; copies], bootstrap_truncation }
    }

    /// Everything needed to continue exactly.
    pub fn state(&self) -> CollectorState {
        CollectorState {
            envs: self.envs.snapshot(),
            rngs: self.rngs.clone(),
            orders: self.orders.clone(),
            memory: self.memory.clone(),
            starts: self.memory.is_some().then(|| self.starts.clone()),
        }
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
        if self.memory.is_some() {
            match (&s.memory, &s.starts) {
                (Some(m), Some(st))
                    if Some(m.actor.len()) == self.memory.as_ref().map(|x| x.actor.len())
                        && st.len() == self.starts.len() =>
                {
                    self.memory = Some(m.clone());
                    self.starts = st.clone();
                }
                _ => return Err(Error::input("the checkpoint has no recurrent state for this policy".to_string())),
            }
        }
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

    /// Decodes the current observations (in model order), advancing `memory`.
    fn decode(
        &mut self,
        policy: &dyn RolloutPolicy,
        obs: &[f32],
        states: Option<&[f32]>,
        values: bool,
        memory: Option<&mut Memory>,
    ) -> Result<Decoded> {
        let spec = self.envs.spec();
        let (copies, n) = (self.envs.copies(), spec.n_agents);
        let av = self.envs.masks().map(|m| self.to_model(m, m.len() / (copies * n)));
        let x = PolicyInput { rows: copies, n, obs, available: av.as_deref(), states, greedy: false, values };
        policy.decode(&x, &mut self.rngs, memory)
    }

    /// The critic inputs of every agent (model order), when the policy has a centralised critic.
    fn states(&self, policy: &dyn RolloutPolicy, final_step: bool) -> Option<Vec<f32>> {
        if !policy.needs_states() {
            return None;
        }
        let d = self.envs.spec().agent_state_dim;
        let src = if final_step { self.envs.final_agent_states() } else { self.envs.agent_states() };
        src.map(|s| self.to_model(s, d))
    }

    /// Zeroes the memory of the copies that start an episode at their next step.
    fn reset_memory(memory: &mut Option<Memory>, starts: &[bool], n: usize) {
        if let Some(m) = memory.as_mut() {
            for (k, _) in starts.iter().enumerate().filter(|(_, s)| **s) {
                m.reset(k * n..(k + 1) * n);
            }
        }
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
    pub fn collect(&mut self, policy: &dyn RolloutPolicy, buf: &mut Buffer) -> Result<RolloutStats> {
        let spec = self.envs.spec().clone();
        let (copies, n, d) = (self.envs.copies(), spec.n_agents, spec.obs_dim);
        let mut stats = RolloutStats::default();
        let mut act = ActionBuf::for_spec(&spec, copies);
        for t in 0..buf.shape.steps {
            let t0 = Instant::now();
            let obs = self.to_model(self.envs.obs(), d);
            let active = self.to_model(self.envs.active(), 1);
            let states = self.states(policy, false);
            Self::reset_memory(&mut self.memory, &self.starts, n);
            buf.push_memory(t, self.memory.as_ref(), &self.starts);
            let mut memory = self.memory.take();
            let dec = self.decode(policy, &obs, states.as_deref(), true, memory.as_mut());
            self.memory = memory;
            let dec = dec?;
            check_finite(&dec, t)?;
            let av = self.envs.masks().map(|m| self.to_model(m, m.len() / (copies * n)));
            buf.push_decode(t, &obs, av.as_deref(), &active, &dec);
            if let Some(st) = &states {
                buf.push_states(t, st);
            }
            self.to_env_actions(&dec.actions, &mut act);
            stats.decode_s += t0.elapsed().as_secs_f64();

            let t1 = Instant::now();
            let steps = self.envs.step(act.as_batch())?.to_vec();
            stats.env_s += t1.elapsed().as_secs_f64();

            let t2 = Instant::now();
            let mut truncated = Vec::new();
            for (k, s) in steps.iter().enumerate() {
                if self.bootstrap_truncation {
                    buf.push_outcome(t, k, s.reward, s.terminated, s.truncated);
                    if s.truncated {
                        truncated.push(k);
                    }
                } else {
                    // Time limits are terminal: nothing to bootstrap.
                    buf.push_outcome(t, k, s.reward, s.terminated || s.truncated, false);
                }
                if let Some(m) = &s.episode {
                    stats.episodes.push(m.clone());
                }
                self.starts[k] = s.episode.is_some();
            }
            if !truncated.is_empty() {
                self.bootstrap_truncated(policy, buf, t, &truncated)?;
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
        let states = self.states(policy, false);
        // The values of the next step's observations, from the state the next step will start
        // with (a copy: the next epoch's first step advances the real memory).
        let mut memory = self.memory.clone();
        Self::reset_memory(&mut memory, &self.starts, n);
        let mut rngs = self.rngs.clone();
        let av = self.envs.masks().map(|m| self.to_model(m, m.len() / (copies * n)));
        let x = PolicyInput {
            rows: copies,
            n,
            obs: &obs,
            available: av.as_deref(),
            states: states.as_deref(),
            greedy: false,
            values: true,
        };
        let last = if policy.needs_states() || memory.is_some() {
            policy.decode(&x, &mut rngs, memory.as_mut())?
        } else {
            // SrSv/MAT: the values' decode draws from the policy streams like any step.
            self.decode(policy, &obs, None, true, None)?
        };
        buf.last_values.copy_from_slice(&last.values);
        stats.decode_s += t3.elapsed().as_secs_f64();
        Ok(stats)
    }

    /// Values of the final observations of the copies truncated at step t (before their new
    /// episode's agent order is drawn).
    fn bootstrap_truncated(
        &mut self,
        policy: &dyn RolloutPolicy,
        buf: &mut Buffer,
        t: usize,
        copies: &[usize],
    ) -> Result<()> {
        let spec = self.envs.spec();
        let (n, d, sd) = (spec.n_agents, spec.obs_dim, spec.agent_state_dim);
        let fin = self.to_model(self.envs.final_obs(), d);
        let rows = copies.len();
        let mut obs = Vec::with_capacity(rows * n * d);
        for &k in copies {
            obs.extend_from_slice(&fin[k * n * d..(k + 1) * n * d]);
        }
        let states = self.states(policy, true).map(|all| {
            copies.iter().flat_map(|&k| all[k * n * sd..(k + 1) * n * sd].iter().copied()).collect::<Vec<f32>>()
        });
        let av = self.envs.final_masks().map(|m| {
            let per = m.len() / (self.envs.copies() * n);
            let fm = self.to_model(m, per);
            copies.iter().flat_map(|&k| fm[k * n * per..(k + 1) * n * per].iter().copied()).collect::<Vec<bool>>()
        });
        // The state after the final step is the one the final observation's value reads.
        let mut memory = self.memory.as_ref().map(|m| {
            let mut sub = Memory::zeros(rows * n, m.width);
            for (j, &k) in copies.iter().enumerate() {
                let part = m.slice(k * n..(k + 1) * n);
                sub.actor[j * n * m.width..(j + 1) * n * m.width].copy_from_slice(&part.actor);
                sub.critic[j * n * m.width..(j + 1) * n * m.width].copy_from_slice(&part.critic);
            }
            sub
        });
        let x = PolicyInput {
            rows,
            n,
            obs: &obs,
            available: av.as_deref(),
            states: states.as_deref(),
            greedy: false,
            values: true,
        };
        let mut rngs: Vec<EnvRng> = copies.iter().map(|&k| self.rngs[k].clone()).collect();
        let dec = policy.decode(&x, &mut rngs, memory.as_mut())?;
        for (j, &k) in copies.iter().enumerate() {
            self.rngs[k] = rngs[j].clone();
            buf.push_final_values(t, k, &dec.values[j * n..(j + 1) * n]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A diverged policy's NaN action, value or log-prob is a training failure (exit 3), caught
    /// before the env would refuse the action as bad input (exit 2).
    #[test]
    fn non_finite_decodes_are_divergence_not_bad_input() {
        let ok = Decoded {
            actions: ActionsOut::Continuous(vec![0.1, -0.2]),
            log_prob: vec![-1.0, -1.2],
            values: vec![0.5],
            branch: None,
            logits: vec![],
        };
        assert!(check_finite(&ok, 0).is_ok());
        for bad in [
            Decoded { actions: ActionsOut::Continuous(vec![f32::NAN, 0.0]), ..ok.clone() },
            Decoded { actions: ActionsOut::Continuous(vec![f32::INFINITY, 0.0]), ..ok.clone() },
            Decoded { values: vec![f32::NAN], ..ok.clone() },
            Decoded { log_prob: vec![f32::NAN, 0.0], ..ok.clone() },
        ] {
            let err = check_finite(&bad, 7).unwrap_err();
            assert!(matches!(err, Error::Diverged(_)), "{err}");
            assert_eq!(err.exit_code(), 3, "{err}");
            assert!(err.to_string().contains("rollout step 7"), "{err}");
        }
    }
}
