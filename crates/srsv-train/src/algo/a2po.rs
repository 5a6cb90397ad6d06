//! A2PO (xihuai18/A2PO-ICLR2023, `r_mappo.py` `sequential_train`): MAPPO's shared networks,
//! the agents updated one block after another, each block's surrogate corrected for the
//! agents updated before it. Read from `../shared/research/a2po.md`.
//!
//! One update (the "ppo loop" of a shared policy):
//!
//! ```text
//! E = ceil(ppo.epochs / blocks)
//! for p in 0..E:
//!   eps_i    = per-agent clip (weight_rp: from the current ratios; near_linear: by position)
//!   if p > 0 and trace: A_i <- trace advantage of every agent, renormalised
//!   order    = strategy(score_i = mean_t |A_i,t / v_i,t|)         (seeded: the run's stream)
//!   for each block B_s of the order (cumulative: B_1 u .. u B_s):
//!     if s > 0 and trace: A_i <- trace advantage of the agents of B_s, renormalised
//!     for stage in (critic only, actor + critic) if two_stage else (actor + critic):
//!       for each minibatch of (time, env copy) groups:
//!         r_j = pi(a_j) / pi_old(a_j) for every agent j (current weights, no gradient)
//!         P_k = clip(prod_{j != k} r_j, 1 - d_o, 1 + d_o)
//!         rho_k = (pi(a_k) / pi_old(a_k)) P_k            (the clip acts on the joint ratio)
//!         L = -mean_{k in B_s} min(rho_k A_k, clip(rho_k, 1 +- eps_k) A_k) - c_ent H
//!             + c_v L_v(k in B_s)
//! ```
//!
//! The trace: `A_t = delta_t + gamma lambda c_{t+1} m_{t+1} A_{t+1}` ([`trace_advantages`]) with
//! `c_t = lambda min(1, rho_t)` (the code's double lambda, `algo.trace_lambda = "double"`) or
//! `min(1, rho_t)` (Retrace, `"single"`), `rho_t` the product of every agent's current ratio;
//! the returns of the recomputed agents become `A + V_old` (`approx_trace`), the critic's
//! targets too. The values are the rollout's, de-normalised with the current ValueNorm (the
//! code refreshes the bootstrap after the last step with the current critic; we keep the
//! rollout's: one value per env copy and agent).
//!
//! With separate policies (`algo.shared_policy = false`, its MuJoCo recipe: one network and
//! two Adams per agent, one ValueNorm for all — the code keeps one per agent) the loops turn
//! around (the "agent loop"): one order per update, and each agent k in turn trains for every
//! PPO epoch with `P_k` the clipped product of the ratios of the agents before it (their
//! networks are final by then, so `P_k` is computed once) and the trace's `rho` over those
//! agents only.
//!
//! Other differences from the code (docs/algorithms.md): agents not yet recomputed keep the
//! rollout's raw advantages when all are renormalised (the code re-derives them with the
//! current ValueNorm); time limits bootstrap from the final observation's value like every
//! algorithm here; no `reverse_*` / `*_r` orders; `blocks` is clamped to n (the code's empty
//! blocks would lower the epoch count).
//!
//! `rho_k = r_k P_k` is folded into the fused/autodiff MAPPO loss as a shifted old log-prob,
//! `log pi_old(a_k) - log P_k`, so the MAPPO pass computes the joint ratio and its clip
//! unchanged; `eps_k` is a per-row clip.

use std::path::Path;
use std::sync::Arc;

use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, RngExt};
use srsv_envs::{EnvRng, EnvSpec};
use srsv_model::checkpoint;
use srsv_model::infer::ActionsOut;
use srsv_model::mappo::infer::MappoInference;
use srsv_model::mappo::net::MappoNet;
use srsv_model::net::HostActions;

use super::Algorithm;
use super::mappo::Mappo;
use crate::buffer::{Buffer, BufferShape};
use crate::config::{A2poOptions, AgentOrder, AlgoSection, ClipTuner, Experiment, TraceLambda};
use crate::error::{Error, Result};
use crate::gae::trace_advantages;
use crate::policy::{RolloutPolicy, SeparateMappoInference};
use crate::ppo::UpdateStats;
use crate::value_norm::ValueNorm;

/// A2PO's own settings (the algorithm is A2PO: [`super::kind`] sends only it here).
fn options(exp: &Experiment) -> A2poOptions {
    match &exp.algo {
        AlgoSection::A2po(o) => o.clone(),
        other => unreachable!("A2PO's options of algorithm {}", other.name().name()),
    }
}

/// A2PO's [`super::Kind`].
pub struct A2poKind;

impl super::Kind for A2poKind {
    fn create(&self, exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Box<dyn Algorithm>> {
        Ok(Box::new(A2po::create(exp, spec, seed, device)?))
    }

    fn load(&self, exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Box<dyn Algorithm>> {
        Ok(Box::new(A2po::load(exp, spec, dir, device)?))
    }

    fn memory(&self, exp: &Experiment, spec: &EnvSpec, at: super::MemorySizes, est: &mut crate::memory::Estimate) {
        let nets = if A2po::shared(exp) { 1 } else { at.agents };
        super::mappo::memory(exp, spec, at, nets, est);
    }

    /// `ceil(epochs / blocks) x blocks x (2 with two_stage) x minibatches` (the critic-only
    /// passes included).
    fn passes_per_update(&self, exp: &Experiment, n: usize) -> usize {
        let o = options(exp);
        let blocks = o.blocks.clamp(1, n.max(1));
        exp.ppo.epochs.div_ceil(blocks) * blocks * if o.two_stage { 2 } else { 1 } * exp.ppo.minibatches
    }

    fn cpu_only(&self) -> bool {
        true
    }
}

/// A2PO: one shared MAPPO network, or one per agent.
pub struct A2po {
    /// The networks with their optimisers: one (shared policy) or one per agent.
    agents: Vec<Mappo>,
    /// The value normaliser (one for every agent's critic, also with separate policies).
    value_norm: ValueNorm,
    opts: A2poOptions,
    gamma: f32,
    lambda: f32,
    chunk_len: usize,
}

/// The update's working copy of the advantages: raw (real scale) and normalised, and the
/// returns the critic regresses on.
struct Work {
    raw: Vec<f32>,
    adv: Vec<f32>,
    returns: Vec<f32>,
}

/// Agent `i`'s optimiser files with separate policies.
fn optim_files(i: usize) -> (String, String) {
    (format!("optim_agent{i}.bpk"), format!("critic_optim_agent{i}.bpk"))
}

/// Agent `i`'s initialisation seed with separate policies.
fn agent_seed(seed: u64, i: usize) -> u64 {
    seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

impl A2po {
    fn wrap(exp: &Experiment, agents: Vec<Mappo>) -> Self {
        A2po {
            value_norm: agents[0].value_norm.clone(),
            chunk_len: agents[0].chunk_len,
            agents,
            opts: options(exp),
            gamma: exp.ppo.gamma,
            lambda: exp.ppo.gae_lambda,
        }
    }

    fn shared(exp: &Experiment) -> bool {
        options(exp).shared_policy
    }

    /// Fresh networks drawn from `seed`.
    pub fn create(exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Self> {
        if Self::shared(exp) {
            return Ok(Self::wrap(exp, vec![Mappo::create(exp, spec, seed, device)?]));
        }
        let agents = (0..spec.n_agents)
            .map(|i| Mappo::create(exp, spec, agent_seed(seed, i), device))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self::wrap(exp, agents))
    }

    /// The networks and optimisers of checkpoint folder `dir`.
    pub fn load(exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Self> {
        if Self::shared(exp) {
            return Ok(Self::wrap(exp, vec![Mappo::load(exp, spec, dir, device)?]));
        }
        let cfg = super::mappo::mappo_config(exp, spec);
        let nets = checkpoint::load_mappo_agents(dir, device, Some((&cfg, spec.n_agents))).map_err(super::model_err)?;
        let mut agents = Vec::with_capacity(nets.len());
        for (i, net) in nets.into_iter().enumerate() {
            let mut m = Mappo::build(exp, net);
            let (a, c) = optim_files(i);
            m.load_optims(exp, dir, &a, &c)?;
            agents.push(m);
        }
        Ok(Self::wrap(exp, agents))
    }

    fn separate(&self) -> bool {
        self.agents.len() > 1
    }

    /// The network slot of agent `i`.
    fn slot(&self, i: usize) -> usize {
        if self.separate() { i } else { 0 }
    }

    fn inferences(&self) -> Vec<MappoInference> {
        self.agents.iter().map(|m| MappoInference::new(m.net())).collect()
    }

    /// Current log-probs `[groups.len() * L * n]` (order: group, step of the chunk, agent) of the
    /// taken actions of every agent in the (chunk, env copy) groups `groups` (`g = c * E + k`),
    /// a recurrent actor started from the stored state at each chunk's first step; `infs`: one
    /// inference per network slot; `only`: the slots to compute (the others' entries stay 0).
    fn current_log_probs(
        &self,
        infs: &[MappoInference],
        buf: &Buffer,
        groups: &[usize],
        only: Option<&[usize]>,
    ) -> Vec<f32> {
        let s = buf.shape;
        let (n, e, l_len, od) = (s.n, s.copies, self.chunk_len, s.obs_dim);
        let w = s.action.width();
        let na = buf.available.as_ref().map(|a| a.len() / (s.rows() * n));
        let hw = s.hidden.filter(|_| buf.hidden.is_some());
        let mut out = vec![0.0f32; groups.len() * l_len * n];
        for (slot, inf) in infs.iter().enumerate() {
            // The agents this network acts for: all (shared) or agent `slot`; a separate
            // agent whose ratio is not needed is skipped (its entries stay 0).
            let agents = if infs.len() == 1 { 0..n } else { slot..slot + 1 };
            if only.is_some_and(|o| !o.contains(&slot)) {
                continue;
            }
            let m = agents.len();
            let mut h: Option<Vec<f32>> = hw.map(|hw| {
                let (ha, _) = buf.hidden.as_ref().expect("checked");
                let mut v = Vec::with_capacity(groups.len() * m * hw);
                for &g in groups {
                    let row = (g / e) * l_len * e + g % e;
                    v.extend_from_slice(&ha[(row * n + agents.start) * hw..(row * n + agents.end) * hw]);
                }
                v
            });
            let mut obs = Vec::with_capacity(groups.len() * m * od);
            let (mut avail, mut disc, mut cont) = (Vec::new(), Vec::new(), Vec::new());
            for l in 0..l_len {
                obs.clear();
                avail.clear();
                disc.clear();
                cont.clear();
                for (gi, &g) in groups.iter().enumerate() {
                    let row = ((g / e) * l_len + l) * e + g % e;
                    if let (Some(hv), Some(hw)) = (h.as_mut(), hw)
                        && l > 0
                        && buf.episode_start[row]
                    {
                        hv[gi * m * hw..(gi + 1) * m * hw].fill(0.0);
                    }
                    let ars = row * n + agents.start..row * n + agents.end;
                    obs.extend_from_slice(&buf.obs[ars.start * od..ars.end * od]);
                    if let (Some(src), Some(na)) = (buf.available.as_ref(), na) {
                        avail.extend_from_slice(&src[ars.start * na..ars.end * na]);
                    }
                    match &buf.actions {
                        ActionsOut::Discrete(a) => disc.extend_from_slice(&a[ars.clone()]),
                        ActionsOut::Continuous(a) => cont.extend_from_slice(&a[ars.start * w..ars.end * w]),
                    }
                }
                let actions = match &buf.actions {
                    ActionsOut::Discrete(_) => HostActions::Discrete(&disc),
                    ActionsOut::Continuous(_) => HostActions::Continuous(&cont),
                };
                let lp = inf.log_probs(&obs, actions, na.map(|_| &avail[..]), h.as_deref_mut());
                for gi in 0..groups.len() {
                    let dst = (gi * l_len + l) * n + agents.start;
                    out[dst..dst + m].copy_from_slice(&lp[gi * m..(gi + 1) * m]);
                }
            }
        }
        out
    }

    /// The rollout log-probs in the layout of [`A2po::current_log_probs`].
    fn old_log_probs(&self, buf: &Buffer, groups: &[usize]) -> Vec<f32> {
        let s = buf.shape;
        let (n, e, l_len, w) = (s.n, s.copies, self.chunk_len, s.action.width());
        let mut out = Vec::with_capacity(groups.len() * l_len * n);
        for &g in groups {
            let (c, k) = (g / e, g % e);
            for l in 0..l_len {
                let row = (c * l_len + l) * e + k;
                for i in 0..n {
                    let ar = row * n + i;
                    out.push(buf.log_prob[ar * w..(ar + 1) * w].iter().sum());
                }
            }
        }
        out
    }

    /// Every (chunk, env copy) group of the buffer, in buffer order.
    fn all_groups(&self, s: BufferShape) -> Vec<usize> {
        (0..(s.steps / self.chunk_len) * s.copies).collect()
    }

    /// Log-ratios over the whole buffer `[rows * n]` in buffer order of every agent (shared
    /// policy) or of the separate agents `agents` (the others' entries 0: not computed).
    fn buffer_log_ratios(&self, buf: &Buffer, agents: &[usize]) -> Vec<f32> {
        let s = buf.shape;
        let groups = self.all_groups(s);
        let only = self.separate().then_some(agents);
        let cur = self.current_log_probs(&self.inferences(), buf, &groups, only);
        let old = self.old_log_probs(buf, &groups);
        let (n, e, l_len) = (s.n, s.copies, self.chunk_len);
        let mut out = vec![0.0f32; s.rows() * n];
        for (gi, &g) in groups.iter().enumerate() {
            let (c, k) = (g / e, g % e);
            for l in 0..l_len {
                let row = (c * l_len + l) * e + k;
                let src = (gi * l_len + l) * n;
                for i in 0..n {
                    if !self.separate() || agents.contains(&i) {
                        out[row * n + i] = cur[src + i] - old[src + i];
                    }
                }
            }
        }
        out
    }

    /// Replaces the advantages and returns of `agents` with the trace advantage, `rho_t` the
    /// product of the ratios of agents `mask` (`log_ratio`: every agent's, buffer order), then
    /// renormalises every agent's.
    fn retrace(&self, buf: &Buffer, log_ratio: &[f32], mask: &[usize], agents: &[usize], work: &mut Work) {
        let s = buf.shape;
        let (t_len, e, n) = (s.steps, s.copies, s.n);
        let vn = &self.value_norm;
        let double = self.opts.trace_lambda == TraceLambda::Double;
        for k in 0..e {
            let series = buf.copy_series(vn, k);
            let mut coef = vec![0.0f32; t_len * n];
            for t in 0..t_len {
                let row = t * e + k;
                let rho = mask.iter().map(|&j| log_ratio[row * n + j]).sum::<f32>().exp();
                let c = if double { self.lambda } else { 1.0 } * rho.min(1.0);
                coef[t * n..(t + 1) * n].fill(c);
            }
            let adv = trace_advantages(&series.input(), &coef, agents, self.gamma, self.lambda);
            for t in 0..t_len {
                let row = t * e + k;
                for &i in agents {
                    let (ar, a) = (row * n + i, adv[t * n + i]);
                    work.raw[ar] = a;
                    work.returns[ar] = a + series.values[t * n + i];
                }
            }
        }
        normalize(&work.raw, &buf.active, &mut work.adv);
    }

    /// Every agent's clip parameter for this order: `weight_rp` from the current ratios
    /// `log_ratio` (none yet: every one is 1), `near_linear` by position in `seq`.
    fn clips(&self, seq: &[usize], log_ratio: Option<&[f32]>, n: usize, clip: f32) -> Vec<f32> {
        match (self.opts.clip_tuner, log_ratio) {
            (ClipTuner::WeightRp, Some(lr_all)) => weight_rp_clips(lr_all, n, clip),
            (ClipTuner::NearLinear, _) => near_linear_clips(seq, clip),
            _ => vec![clip; n],
        }
    }

    /// One pass of minibatches over agents `ids` (`update_actor` false: critic only). The other
    /// agents' product is `fixed_others` (separate policies: the preceding agents, whose
    /// networks no longer change, `[rows * n]` log-products per agent row) or, with a shared
    /// policy, recomputed per minibatch from every other agent's current ratio.
    #[allow(clippy::too_many_arguments)] // the stage's whole state, as at the call sites
    fn stage(
        &mut self,
        buf: &Buffer,
        work: &Work,
        ids: &[usize],
        eps: &[f32],
        fixed_others: Option<&[f32]>,
        update_actor: bool,
        lr: f64,
        critic_lr: f64,
        rng: &mut EnvRng,
        total: &mut UpdateStats,
    ) -> Result<()> {
        let s = buf.shape;
        let (n, e, l_len) = (s.n, s.copies, self.chunk_len);
        let slot = self.slot(ids[0]);
        let mut groups = self.all_groups(s);
        groups.shuffle(rng);
        let per = groups.len().div_ceil(self.agents[slot].ppo.minibatches);
        for mb in groups.chunks(per) {
            let units: Vec<usize> = mb.iter().flat_map(|&g| ids.iter().map(move |&i| g * n + i)).collect();
            let mut ch = self.agents[slot].gather_with(buf, &units, &work.returns, &work.adv);
            if update_actor {
                let seqs = units.len();
                let mut clip = Vec::with_capacity(ch.old_log_prob.len());
                match fixed_others {
                    Some(others) => {
                        let (lo, hi) = ((1.0 - self.opts.others_clip).ln(), (1.0 + self.opts.others_clip).ln());
                        for l in 0..l_len {
                            for (ui, &i) in (0..seqs).zip(ids.iter().cycle()) {
                                let g = mb[ui / ids.len()];
                                let row = ((g / e) * l_len + l) * e + g % e;
                                ch.old_log_prob[l * seqs + ui] -= others[row * n + i].clamp(lo, hi);
                                clip.push(eps[i]);
                            }
                        }
                    }
                    None => {
                        let cur = self.current_log_probs(&self.inferences(), buf, mb, None);
                        let old = self.old_log_probs(buf, mb);
                        let log_ratio: Vec<f32> = cur.iter().zip(&old).map(|(c, o)| c - o).collect();
                        for l in 0..l_len {
                            for (ui, &i) in (0..seqs).zip(ids.iter().cycle()) {
                                let base = ((ui / ids.len()) * l_len + l) * n;
                                let row = l * seqs + ui;
                                ch.old_log_prob[row] = joint_old_log_prob(
                                    ch.old_log_prob[row],
                                    &log_ratio[base..base + n],
                                    i,
                                    self.opts.others_clip,
                                );
                                clip.push(eps[i]);
                            }
                        }
                    }
                }
                ch.ratio_clip = Some(clip);
            }
            // One value normaliser for every critic: the network's copy follows it.
            let agent = &mut self.agents[slot];
            agent.value_norm = self.value_norm.clone();
            let stats = agent.step(&ch, lr, critic_lr, update_actor);
            self.value_norm = agent.value_norm.clone();
            total.add(&stats?);
        }
        Ok(())
    }

    /// The "ppo loop" of a shared policy (SMAC, DubinsCar): epochs outside, blocks inside.
    fn update_shared(
        &mut self,
        buf: &Buffer,
        work: &mut Work,
        lr: f64,
        critic_lr: f64,
        rng: &mut EnvRng,
    ) -> Result<UpdateStats> {
        let n = buf.shape.n;
        let ppo = self.agents[0].ppo.clone();
        let initial = buf.advantages.clone();
        let blocks = self.opts.blocks.min(n);
        let all: Vec<usize> = (0..n).collect();
        let mut total = UpdateStats::default();
        for p in 0..ppo.epochs.div_ceil(blocks) {
            // Ratios at the start of the epoch (every one is 1 at p = 0).
            let log_ratio = (p > 0 && (self.opts.trace || self.opts.clip_tuner == ClipTuner::WeightRp))
                .then(|| self.buffer_log_ratios(buf, &all));
            if let (true, Some(lr_all)) = (self.opts.trace, log_ratio.as_ref()) {
                self.retrace(buf, lr_all, &all, &all, work);
            }
            let seq = agent_order(self.opts.order, &agent_scores(&initial, &buf.values, n), rng);
            let eps = self.clips(&seq, log_ratio.as_deref(), n, ppo.clip);
            for (b, ids) in agent_blocks(&seq, blocks, self.opts.cumulative_blocks).iter().enumerate() {
                if b > 0 && self.opts.trace {
                    let lr_now = self.buffer_log_ratios(buf, &all);
                    self.retrace(buf, &lr_now, &all, ids, work);
                }
                if self.opts.two_stage {
                    self.stage(buf, work, ids, &eps, None, false, lr, critic_lr, rng, &mut total)?;
                }
                self.stage(buf, work, ids, &eps, None, true, lr, critic_lr, rng, &mut total)?;
            }
        }
        Ok(total)
    }

    /// The "agent loop" of separate policies (HalfCheetah): one order per update, each agent
    /// trained for every PPO epoch against the preceding agents' (final) ratios.
    fn update_separate(
        &mut self,
        buf: &Buffer,
        work: &mut Work,
        lr: f64,
        critic_lr: f64,
        rng: &mut EnvRng,
    ) -> Result<UpdateStats> {
        let n = buf.shape.n;
        let ppo = self.agents[0].ppo.clone();
        let seq = agent_order(self.opts.order, &agent_scores(&buf.advantages, &buf.values, n), rng);
        let mut total = UpdateStats::default();
        for (pos, &k) in seq.iter().enumerate() {
            let preceding = &seq[..pos];
            // Only the preceding agents' ratios are needed (weight_rp reads every agent's).
            let needed: Vec<usize> =
                if self.opts.clip_tuner == ClipTuner::WeightRp { (0..n).collect() } else { preceding.to_vec() };
            let log_ratio = (pos > 0).then(|| self.buffer_log_ratios(buf, &needed));
            if let (true, Some(lr_all)) = (self.opts.trace, log_ratio.as_ref()) {
                self.retrace(buf, lr_all, preceding, &[k], work);
            }
            // log prod_{j preceding} r_j per agent row (k's own entry; the others unused).
            let others = log_ratio.as_ref().map(|lr_all| {
                let rows = buf.shape.rows();
                let mut o = vec![0.0f32; rows * n];
                for r in 0..rows {
                    o[r * n + k] = preceding.iter().map(|&j| lr_all[r * n + j]).sum();
                }
                o
            });
            let zero = vec![0.0f32; buf.shape.rows() * n];
            let eps = self.clips(&seq, log_ratio.as_deref(), n, ppo.clip);
            for _ in 0..ppo.epochs {
                let fixed = others.as_deref().unwrap_or(&zero);
                if self.opts.two_stage {
                    self.stage(buf, work, &[k], &eps, Some(fixed), false, lr, critic_lr, rng, &mut total)?;
                }
                self.stage(buf, work, &[k], &eps, Some(fixed), true, lr, critic_lr, rng, &mut total)?;
            }
        }
        Ok(total)
    }
}

/// The old log-prob of agent `k` that makes the MAPPO loss's ratio A2PO's joint ratio
/// `rho_k = r_k P_k`: `log pi_old(a_k) - log P_k` with `P_k = clip(prod_{j != k} r_j, 1 - d, 1 + d)`;
/// `log_ratios` `[n]`: every agent's current log-ratio at this step (no gradient).
pub fn joint_old_log_prob(old_k: f32, log_ratios: &[f32], k: usize, others_clip: f32) -> f32 {
    let others: f32 = log_ratios.iter().enumerate().filter(|(j, _)| *j != k).map(|(_, x)| x).sum();
    old_k - others.clamp((1.0 - others_clip).ln(), (1.0 + others_clip).ln())
}

/// Normalises `raw` with the mean and population std of its active entries into `out`.
fn normalize(raw: &[f32], active: &[bool], out: &mut [f32]) {
    match crate::buffer::active_mean_inv_std(raw, active) {
        Some((mean, inv)) => {
            for (o, &x) in out.iter_mut().zip(raw) {
                *o = ((f64::from(x) - mean) * inv) as f32;
            }
        }
        None => out.copy_from_slice(raw),
    }
}

/// A2PO's order score per agent: `mean_t |A_i,t / v_i,t|` over the buffer's rows, `v` the
/// stored (normalised) value prediction, as the code (it grows large where `v` is near 0; a
/// non-finite ratio counts as the largest finite one).
pub fn agent_scores(adv: &[f32], values: &[f32], n: usize) -> Vec<f64> {
    let rows = adv.len() / n;
    (0..n)
        .map(|i| {
            let sum: f64 = (0..rows)
                .map(|r| {
                    let x = f64::from(adv[r * n + i] / values[r * n + i]).abs();
                    if x.is_finite() { x } else { f64::from(f32::MAX) }
                })
                .sum();
            sum / rows.max(1) as f64
        })
        .collect()
}

/// The agent order of `strategy` for scores `score` (descending = greedy); draws from `rng`.
pub fn agent_order<R: Rng>(strategy: AgentOrder, score: &[f64], rng: &mut R) -> Vec<usize> {
    let n = score.len();
    let mut sorted: Vec<usize> = (0..n).collect();
    // Stable: ties keep the agent index order.
    sorted.sort_by(|&a, &b| score[b].total_cmp(&score[a]));
    match strategy {
        AgentOrder::Greedy => sorted,
        AgentOrder::Cyclic => (0..n).collect(),
        AgentOrder::Random => {
            let mut p: Vec<usize> = (0..n).collect();
            p.shuffle(rng);
            p
        }
        AgentOrder::SemiGreedy => {
            // The top remaining agent, then a uniformly random one of the rest, repeated.
            let mut rest = sorted;
            let mut seq = Vec::with_capacity(n);
            let mut greedy = true;
            while !rest.is_empty() {
                let k = if greedy { 0 } else { rng.random_range(0..rest.len()) };
                seq.push(rest.remove(k));
                greedy = !greedy;
            }
            seq
        }
    }
}

/// `np.array_split(seq, blocks)` (the first `len % blocks` blocks one longer; at most one agent
/// per block), made cumulative (`[B1], [B1 u B2], ...`) when asked.
pub fn agent_blocks(seq: &[usize], blocks: usize, cumulative: bool) -> Vec<Vec<usize>> {
    let k = blocks.clamp(1, seq.len().max(1));
    let (base, extra) = (seq.len() / k, seq.len() % k);
    let mut out = Vec::with_capacity(k);
    let mut at = 0;
    for b in 0..k {
        let len = base + usize::from(b < extra);
        let start = if cumulative { 0 } else { at };
        out.push(seq[start..at + len].to_vec());
        at += len;
    }
    out
}

/// Per-agent clip of `weight_rp` (`r_mappo.py` 1231-1237): with `x_j = 1 + |1 - r_j|` per row
/// and `c_i = prod_{j >= i} x_j` (agent index), `eps_i = eps E[1/c_i] / max_i E[1/c_i]`;
/// `log_ratio` `[rows * n]`.
pub fn weight_rp_clips(log_ratio: &[f32], n: usize, eps: f32) -> Vec<f32> {
    let rows = log_ratio.len() / n;
    let mut mean_inv = vec![0.0f64; n];
    for r in 0..rows {
        let mut c = 1.0f64;
        for i in (0..n).rev() {
            c *= 1.0 + (1.0 - f64::from(log_ratio[r * n + i]).exp()).abs();
            mean_inv[i] += 1.0 / c;
        }
    }
    let max = mean_inv.iter().copied().fold(0.0f64, f64::max);
    mean_inv.iter().map(|&m| if max > 0.0 { (f64::from(eps) * m / max) as f32 } else { eps }).collect()
}

/// Per-agent clip of `near_linear` (`tune_constant.py`): `eps ((pos / n) w + 1 - w)`, `w = 0.5`,
/// `pos` the agent's 1-based position in the order.
pub fn near_linear_clips(seq: &[usize], eps: f32) -> Vec<f32> {
    let n = seq.len();
    let mut out = vec![eps; n];
    for (pos, &i) in seq.iter().enumerate() {
        out[i] = eps * (((pos + 1) as f32 / n as f32) * 0.5 + 0.5);
    }
    out
}

impl Algorithm for A2po {
    fn policy(&self) -> Arc<dyn RolloutPolicy> {
        if self.separate() {
            let nets: Vec<MappoNet> = self.agents.iter().map(|m| m.net().clone()).collect();
            Arc::new(SeparateMappoInference::new(&nets))
        } else {
            self.agents[0].policy()
        }
    }

    fn update(&mut self, buf: &Buffer, lr: f64, rng: &mut EnvRng) -> Result<UpdateStats> {
        let ppo = self.agents[0].ppo.clone();
        let critic_lr = self.agents[0].critic_lr * lr / ppo.lr;
        let vn = &self.value_norm;
        // The raw advantages as the rollout's GAE gave them (returns - V_old).
        let raw: Vec<f32> = buf.returns.iter().zip(&buf.values).map(|(&r, &v)| r - vn.denormalize(v)).collect();
        let mut work = Work { raw, adv: buf.advantages.clone(), returns: buf.returns.clone() };
        if self.separate() && buf.shape.n != self.agents.len() {
            return Err(Error::Internal(format!(
                "{} separate policies, a buffer of {} agents",
                self.agents.len(),
                buf.shape.n
            )));
        }
        let total = if self.separate() {
            self.update_separate(buf, &mut work, lr, critic_lr, rng)?
        } else {
            self.update_shared(buf, &mut work, lr, critic_lr, rng)?
        };
        if total.steps == 0 {
            return Err(Error::Internal("an A2PO update without a step".into()));
        }
        Ok(total.averaged())
    }

    fn value_norm(&self) -> &ValueNorm {
        &self.value_norm
    }

    fn set_value_norm(&mut self, vn: ValueNorm) {
        for a in &mut self.agents {
            a.set_value_norm(vn.clone());
        }
        self.value_norm = vn;
    }

    fn save(&self, dir: &Path) -> Result<()> {
        if !self.separate() {
            return self.agents[0].save(dir);
        }
        let nets: Vec<MappoNet> = self.agents.iter().map(|m| m.net().clone()).collect();
        checkpoint::save_mappo_agents(&nets, dir).map_err(super::model_err)?;
        crate::fault::point();
        for (i, m) in self.agents.iter().enumerate() {
            let (a, c) = optim_files(i);
            m.save_optims(dir, &a, &c)?;
        }
        Ok(())
    }

    fn weights_finite(&self) -> bool {
        self.agents.iter().all(|a| a.weights_finite())
    }

    fn buffer_shape(&self, steps: usize, copies: usize, spec: &EnvSpec) -> BufferShape {
        self.agents[0].buffer_shape(steps, copies, spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> rand_xoshiro::Xoshiro256PlusPlus {
        rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3)
    }

    /// Scores, each strategy and the blocks on a fixed advantage table.
    #[test]
    fn orders_and_blocks_on_a_fixed_table() {
        // 2 rows x 4 agents: |A / v| means 1.5, 0.5, 3, 1 -> greedy 2, 0, 3, 1.
        let adv = [1.0, 1.0, -3.0, 2.0, 2.0, 0.0, 3.0, 0.0];
        let values = [1.0, 2.0, 1.0, 2.0, 1.0, 1.0, -1.0, 1.0];
        let score = agent_scores(&adv, &values, 4);
        assert_eq!(score, vec![1.5, 0.25, 3.0, 0.5]);
        assert_eq!(agent_order(AgentOrder::Greedy, &score, &mut rng()), vec![2, 0, 3, 1]);
        assert_eq!(agent_order(AgentOrder::Cyclic, &score, &mut rng()), vec![0, 1, 2, 3]);
        // Semi-greedy: positions 0 and 2 are the best remaining agents.
        for seed in 0..20 {
            let mut r = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
            let seq = agent_order(AgentOrder::SemiGreedy, &score, &mut r);
            assert_eq!(seq[0], 2);
            let rest: Vec<usize> = [0, 3, 1].into_iter().filter(|a| *a != seq[1]).collect();
            assert_eq!(seq[2], rest[0], "{seq:?}");
            let mut sorted = seq.clone();
            sorted.sort();
            assert_eq!(sorted, vec![0, 1, 2, 3]);
        }
        // Random: a permutation, seeded, not always the same.
        let perms: std::collections::BTreeSet<Vec<usize>> = (0..20)
            .map(|seed| {
                agent_order(AgentOrder::Random, &score, &mut rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed))
            })
            .collect();
        assert!(perms.len() > 5 && perms.iter().all(|p| p.len() == 4));
        assert_eq!(
            agent_order(AgentOrder::Random, &score, &mut rng()),
            agent_order(AgentOrder::Random, &score, &mut rng())
        );
        // A zero value counts as the largest score, not NaN.
        let s0 = agent_scores(&[1.0, 1.0], &[0.0, 1.0], 2);
        assert!(s0[0] > s0[1] && s0[0].is_finite());
        // Blocks: np.array_split of 8 agents into 3 = 3, 3, 2; cumulative unions.
        let seq = [5, 1, 7, 0, 2, 6, 3, 4];
        assert_eq!(agent_blocks(&seq, 3, false), vec![vec![5, 1, 7], vec![0, 2, 6], vec![3, 4]]);
        assert_eq!(
            agent_blocks(&seq, 3, true),
            vec![vec![5, 1, 7], vec![5, 1, 7, 0, 2, 6], vec![5, 1, 7, 0, 2, 6, 3, 4]]
        );
        assert_eq!(agent_blocks(&[2, 0, 1], 64, false), vec![vec![2], vec![0], vec![1]]);
    }

    /// The other agents' product is clipped, then the clip of the surrogate acts on the joint
    /// ratio (hand-made batch of 3 agents with ratios 1.5, 0.8, 1.2, d_o = 0.1, eps = 0.2).
    #[test]
    fn the_clipped_ratio_product_on_a_hand_made_batch() {
        use crate::algo::mappo::{MappoLossInputs, mappo_losses};
        use burn::tensor::TensorData;
        let lr = [1.5f32.ln(), 0.8f32.ln(), 1.2f32.ln()];
        // P_0 = 0.96 (inside), P_1 = 1.8 -> 1.1, P_2 = 1.2 -> 1.1.
        let joint: Vec<f32> = (0..3).map(|k| (lr[k] - joint_old_log_prob(0.0, &lr, k, 0.1)).exp()).collect();
        let want = [1.5 * 0.96, 0.8 * 1.1, 1.2 * 1.1];
        for k in 0..3 {
            assert!((joint[k] - want[k]).abs() < 1e-5, "agent {k}: {} vs {}", joint[k], want[k]);
        }
        // Through MAPPO's loss with per-agent clips 0.2, 0.2, 0.1 and advantages 1, -1, 1:
        // min(1.44, 1.2) = 1.2; min(-0.88, -0.88) = -0.88; min(1.32, 1.1) = 1.1.
        let dev = Device::flex();
        let t = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), &dev);
        let old: Vec<f32> = (0..3).map(|k| joint_old_log_prob(0.0, &lr, k, 0.1)).collect();
        let l = mappo_losses(
            MappoLossInputs {
                log_prob: t(&lr),
                old_log_prob: t(&old),
                advantages: t(&[1.0, -1.0, 1.0]),
                entropy: t(&[0.0; 3]),
                values: t(&[0.0; 3]),
                old_values: t(&[0.0; 3]),
                targets: t(&[0.0; 3]),
                policy_mask: t(&[1.0; 3]),
                value_mask: t(&[1.0; 3]),
                ratio_clip: Some(t(&[0.2, 0.2, 0.1])),
            },
            &crate::config::PpoSection::default(),
            1,
        );
        let policy = l.policy.into_scalar::<f32>();
        assert!((policy + (1.2 - 0.88 + 1.1) / 3.0).abs() < 1e-5, "{policy}");
        // Clipped: agents 0 (|1.44 - 1| > 0.2) and 2 (|1.32 - 1| > 0.1).
        assert!((l.clip_fraction.into_scalar::<f32>() - 2.0 / 3.0).abs() < 1e-6);
    }

    /// Separate policies: one network per agent, each its own weights, saved and loaded with
    /// both optimisers of every agent; the loaded policy acts exactly as the saved one.
    #[test]
    fn separate_policy_checkpoints_save_and_load() {
        use crate::policy::{Memory, PolicyInput};
        let text = "[env]\nname = \"dubins\"\nagents = 3\n[algo]\nname = \"a2po\"\nshared_policy = false\nhidden = 8\n";
        let exp = Experiment::from_toml(text, "x.toml", &[]).unwrap();
        let spec = exp.env.build().unwrap().spec().clone();
        let dev = Device::flex().autodiff();
        let a = A2po::create(&exp, &spec, 7, &dev).unwrap();
        assert_eq!(a.agents.len(), 3);
        let w: Vec<Vec<f32>> = a.agents.iter().map(|m| checkpoint::module_weights(m.net())).collect();
        assert!(w[0] != w[1] && w[1] != w[2], "each agent draws its own weights");
        let dir = std::env::temp_dir().join(format!("srsv-a2po-separate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        a.save(&dir).unwrap();
        for i in 0..3 {
            let (oa, oc) = optim_files(i);
            assert!(dir.join(oa).is_file() && dir.join(oc).is_file());
        }
        let b = A2po::load(&exp, &spec, &dir, &dev).unwrap();
        let wb: Vec<Vec<f32>> = b.agents.iter().map(|m| checkpoint::module_weights(m.net())).collect();
        assert_eq!(w, wb);
        // Acting: both policies give the same actions and values on the same input.
        let (rows, n) = (2, 3);
        let obs: Vec<f32> = (0..rows * n * spec.obs_dim).map(|k| ((k as f32) * 0.3).sin()).collect();
        let states: Vec<f32> = (0..rows * n * spec.agent_state_dim).map(|k| ((k as f32) * 0.2).cos()).collect();
        let x = PolicyInput { rows, n, obs: &obs, available: None, states: Some(&states), greedy: false, values: true };
        let mut r1: Vec<EnvRng> = (0..rows).map(|k| rand::SeedableRng::seed_from_u64(k as u64)).collect();
        let mut r2 = r1.clone();
        let da = a.policy().decode(&x, &mut r1, None::<&mut Memory>).unwrap();
        let db = b.policy().decode(&x, &mut r2, None::<&mut Memory>).unwrap();
        assert_eq!((da.actions, da.log_prob, da.values), (db.actions, db.log_prob, db.values));
        // Another population is refused; a shared-policy loader refuses the file.
        let err = b.policy().decode(&PolicyInput { n: 1, rows: 6, ..x }, &mut r1, None).unwrap_err().to_string();
        assert!(err.contains("one policy per agent") && err.contains("not 1"), "{err}");
        let shared = Experiment::from_toml(&text.replace("shared_policy = false\n", ""), "x.toml", &[]).unwrap();
        let err = A2po::load(&shared, &spec, &dir, &dev).err().unwrap().to_string();
        assert!(err.contains("separate per-agent networks"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn per_agent_clips() {
        // Every ratio 1: every agent gets eps.
        assert_eq!(weight_rp_clips(&[0.0; 6], 3, 0.2), vec![0.2; 3]);
        // One row, ratios 1, 1.5, 0.5: x = 1, 1.5, 1.5; c_2 = 1.5, c_1 = 2.25, c_0 = 2.25.
        let lr = [0.0, 1.5f32.ln(), 0.5f32.ln()];
        let e = weight_rp_clips(&lr, 3, 0.2);
        let want = [0.2 * (1.0 / 2.25) / (1.0 / 1.5), 0.2 * (1.0 / 2.25) / (1.0 / 1.5), 0.2];
        for (a, b) in e.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{e:?}");
        }
        // near_linear, 2 agents ordered [1, 0]: agent 1 first (0.75 eps), agent 0 last (eps).
        assert_eq!(near_linear_clips(&[1, 0], 0.2), vec![0.2, 0.15]);
    }
}
