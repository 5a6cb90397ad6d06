//! MAPPO and rMAPPO (marlbenchmark/on-policy `r_mappo.py`): each agent's action is sampled
//! independently from the shared actor; one value per agent from the centralised critic.
//!
//! For a minibatch of agent-steps (MAPPO) or of chunks of `chunk_len` consecutive steps of one
//! agent (rMAPPO, the GRU started from the state stored at the chunk's first step), with
//! `rho = exp(log pi(a_i) - log pi_old(a_i))` per agent (log-probs summed over dimensions) and
//! normalised advantages `A`:
//!
//! ```text
//! L_pi = -mean_active min(rho A, clip(rho, 1 - eps, 1 + eps) A)       (active: alive agents)
//! H    = mean_active entropy
//! L_v  = mean max(huber(R~ - v), huber(R~ - v_clip)),  v_clip = v_old + clip(v - v_old, -eps, eps)
//! actor step  on L_pi - c_ent H  (Adam, lr,        its own grad-norm clip)
//! critic step on c_v L_v         (Adam, critic_lr, its own grad-norm clip)
//! ```
//!
//! The two losses touch disjoint parameters, so one backward pass of their sum gives both
//! steps' gradients exactly as MAPPO's two backward passes do.

use std::path::Path;
use std::sync::Arc;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::seq::SliceRandom;
use srsv_envs::{EnvRng, EnvSpec};
use srsv_model::checkpoint;
use srsv_model::infer::ActionsOut;
use srsv_model::mappo::MappoConfig;
use srsv_model::mappo::fused::{self as mappo_fused, MappoFlat, MappoRows};
use srsv_model::mappo::infer::MappoInference;
use srsv_model::mappo::net::{MappoBatch, MappoNet};

use super::{Algorithm, action_kind, model_err};
use crate::buffer::{Buffer, BufferShape, host};
use crate::clip::clip_global_norm;
use crate::config::{Engine, Experiment, PpoSection};
use crate::error::{Error, Result};
use crate::loss::{LossCoefs, PpoData, PpoTerms, diverged, entropy_coef, value_loss};
use crate::policy::RolloutPolicy;
use crate::ppo::UpdateStats;
use crate::run_dir::OPTIM_FILE;
use crate::step::{self, GroupStep};
use crate::value_norm::ValueNorm;

/// The critic's optimiser state in a checkpoint folder (the actor's is [`OPTIM_FILE`]).
pub const CRITIC_OPTIM_FILE: &str = "critic_optim.bpk";

/// MAPPO's network configuration for an experiment on envs of `spec` (the algorithm is MAPPO,
/// rMAPPO or A2PO: [`super::kind`] sends only those here).
pub fn mappo_config(exp: &Experiment, spec: &EnvSpec) -> MappoConfig {
    let (n, recurrent) = exp.algo.mappo_net().expect("an algorithm with MAPPO's networks");
    let mut c = MappoConfig::new(spec.obs_dim, spec.agent_state_dim, action_kind(spec));
    c.recurrent = recurrent;
    c.hidden = n.hidden;
    c.layers = n.layers;
    c.activation = n.activation;
    c.policy_gain = n.policy_gain;
    c.log_std_init = n.log_std_init;
    c.mean_tanh = n.mean_tanh;
    c
}

/// MAPPO's and rMAPPO's [`super::Kind`].
pub struct MappoKind;

impl super::Kind for MappoKind {
    fn create(&self, exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Box<dyn Algorithm>> {
        Ok(Box::new(Mappo::create(exp, spec, seed, device)?))
    }

    fn load(&self, exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Box<dyn Algorithm>> {
        Ok(Box::new(Mappo::load(exp, spec, dir, device)?))
    }

    fn memory(&self, exp: &Experiment, spec: &EnvSpec, at: super::MemorySizes, est: &mut crate::memory::Estimate) {
        memory(exp, spec, at, 1, est);
    }

    fn cpu_only(&self) -> bool {
        true
    }
}

/// MAPPO's, rMAPPO's and A2PO's part of the memory estimate (the same networks), for `nets`
/// copies of the network (A2PO without a shared policy holds one per agent).
pub(crate) fn memory(
    exp: &Experiment,
    spec: &EnvSpec,
    at: super::MemorySizes,
    nets: usize,
    est: &mut crate::memory::Estimate,
) {
    let cfg = mappo_config(exp, spec);
    let per = if at.training { super::TRAIN_FLOATS_PER_WEIGHT } else { super::EVAL_FLOATS_PER_WEIGHT };
    est.add("the weights and their copies", cfg.weights() as f64 * nets as f64 * per * 4.0);
    let (n, h) = (at.agents as f64, cfg.hidden as f64);
    let layers = (cfg.layers + if cfg.recurrent { 3 } else { 0 }) as f64;
    // Each agent's actor pass over its row, and while training its critic's over its state.
    let state = if at.training { spec.agent_state_dim as f64 + 2.0 * h * layers } else { 0.0 };
    let per_row = spec.obs_dim as f64 + 2.0 * h * layers + state;
    est.add("the rollout decode", at.copies as f64 * n * per_row * 4.0);
    if !at.training {
        return;
    }
    let (rows, common) = super::buffer_rows(exp, spec, at.agents);
    // MAPPO stores each agent's critic input, and rMAPPO two hidden states, per step.
    let stored = common + spec.agent_state_dim as f64 + 2.0 * h;
    est.add("the rollout buffer", rows * stored * 4.0);
    // Actor and critic: activations and their gradients, about 6 floats per layer and unit.
    let tokens = rows / exp.ppo.minibatches.max(1) as f64;
    est.add("the update", tokens * 2.0 * 6.0 * h * layers * 4.0);
}

/// MAPPO / rMAPPO.
pub struct Mappo {
    net: Option<MappoNet>,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    pub(super) value_norm: ValueNorm,
    pub(super) ppo: PpoSection,
    pub(super) critic_lr: f64,
    /// Steps per training sequence (1: feed-forward).
    pub(super) chunk_len: usize,
    /// Flat weights for the fused engine (feed-forward MAPPO with `ppo.engine = "fused"`).
    flat: Option<MappoFlat>,
}

/// MAPPO's two parameter groups: the actor's step (unless `update_actor` is false: A2PO's
/// critic-only stage), then the critic's.
fn groups<'a>(
    actor: &'a mut ModuleOptimizer,
    critic: &'a mut ModuleOptimizer,
    update_actor: bool,
    lr: f64,
    critic_lr: f64,
    actor_grads: GradientsParams,
    critic_grads: GradientsParams,
) -> Vec<GroupStep<'a>> {
    let mut g = Vec::with_capacity(2);
    if update_actor {
        g.push(GroupStep { optim: actor, lr, grads: actor_grads });
    }
    g.push(GroupStep { optim: critic, lr: critic_lr, grads: critic_grads });
    g
}

fn adam(ppo: &PpoSection) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(ppo.adam_eps as f32).init()
}

/// The host arrays of one minibatch, time-major (`row = l * seqs + c`).
pub(super) struct Chunk {
    steps: usize,
    seqs: usize,
    obs: Vec<f32>,
    states: Vec<f32>,
    actions: ActionsOut,
    available: Option<Vec<bool>>,
    keep: Vec<f32>,
    h0_actor: Vec<f32>,
    h0_critic: Vec<f32>,
    pub(super) old_log_prob: Vec<f32>,
    old_values: Vec<f32>,
    pub(super) returns: Vec<f32>,
    pub(super) advantages: Vec<f32>,
    active: Vec<f32>,
    /// Per-row ratio clip (A2PO); `None`: `ppo.clip`.
    pub(super) ratio_clip: Option<Vec<f32>>,
}

impl Mappo {
    pub(super) fn build(exp: &Experiment, net: MappoNet) -> Self {
        let recurrent = net.config().recurrent;
        let flat = (exp.ppo.engine == Engine::Fused && !recurrent)
            .then(|| MappoFlat::new(&net).expect("a feed-forward network has a flat copy"));
        Mappo {
            flat,
            net: Some(net),
            actor_optim: adam(&exp.ppo),
            critic_optim: adam(&exp.ppo),
            value_norm: ValueNorm::new(exp.ppo.value_norm),
            ppo: exp.ppo.clone(),
            critic_lr: exp.algo.mappo_net().expect("an algorithm with MAPPO's networks").0.critic_lr,
            chunk_len: if recurrent { exp.algo.chunk_len() } else { 1 },
        }
    }

    /// A fresh network drawn from `seed`.
    pub fn create(exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Self> {
        let net = MappoNet::new(&mappo_config(exp, spec), seed, device).map_err(model_err)?;
        Ok(Self::build(exp, net))
    }

    /// The network and both optimisers of checkpoint folder `dir`.
    pub fn load(exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Self> {
        let net = checkpoint::load_mappo(dir, device, Some(&mappo_config(exp, spec))).map_err(model_err)?;
        let mut m = Self::build(exp, net);
        m.load_optims(exp, dir, OPTIM_FILE, CRITIC_OPTIM_FILE)?;
        Ok(m)
    }

    /// Loads both optimisers' states from files `actor` and `critic` of folder `dir`.
    pub(super) fn load_optims(&mut self, exp: &Experiment, dir: &Path, actor: &str, critic: &str) -> Result<()> {
        let load = |file: &str| {
            let path = dir.join(file);
            adam(&exp.ppo).load(&path).map_err(|e| Error::input(format!("{}: {e}", path.display())))
        };
        self.actor_optim = load(actor)?;
        self.critic_optim = load(critic)?;
        Ok(())
    }

    /// Saves both optimisers' states as files `actor` and `critic` of folder `dir` (each a
    /// fault point).
    pub(super) fn save_optims(&self, dir: &Path, actor: &str, critic: &str) -> Result<()> {
        for (optim, file) in [(&self.actor_optim, actor), (&self.critic_optim, critic)] {
            let path = dir.join(file);
            optim
                .save(&path)
                .map_err(|e| Error::Internal(format!("saving the optimiser to {}: {e}", path.display())))?;
            crate::fault::point();
        }
        Ok(())
    }

    pub(super) fn net(&self) -> &MappoNet {
        self.net.as_ref().expect("the learner holds its model between steps")
    }

    /// Gathers the training units `units` (agent-steps, or chunks of one agent's steps) of `buf`.
    fn gather(&self, buf: &Buffer, units: &[usize]) -> Chunk {
        self.gather_with(buf, units, &buf.returns, &buf.advantages)
    }

    /// [`Mappo::gather`] with the returns and advantages `[rows * n]` of `returns` and
    /// `advantages` instead of the buffer's (A2PO recomputes them between stages).
    pub(super) fn gather_with(&self, buf: &Buffer, units: &[usize], returns: &[f32], advantages: &[f32]) -> Chunk {
        let s = buf.shape;
        let (n, e, l_len) = (s.n, s.copies, self.chunk_len);
        let w = s.action.width();
        let (od, sd) = (s.obs_dim, s.state_dim.expect("MAPPO stores critic inputs"));
        let seqs = units.len();
        let rows = seqs * l_len;
        // Unit u: chunk c of copy k, agent i, u = (c * E + k) * n + i (feed-forward: c = t).
        let agent_row = |u: usize, l: usize| {
            let (c, rest) = (u / (e * n), u % (e * n));
            let (k, i) = (rest / n, rest % n);
            let t = c * l_len + l;
            ((t * e + k) * n + i, t * e + k)
        };
        let mut ch = Chunk {
            steps: l_len,
            seqs,
            obs: Vec::with_capacity(rows * od),
            states: Vec::with_capacity(rows * sd),
            actions: match s.action {
                srsv_model::ActionKind::Discrete { .. } => ActionsOut::Discrete(Vec::with_capacity(rows)),
                srsv_model::ActionKind::Continuous { .. } => ActionsOut::Continuous(Vec::with_capacity(rows * w)),
            },
            available: buf.available.as_ref().map(|_| Vec::new()),
            keep: Vec::with_capacity(rows),
            h0_actor: Vec::new(),
            h0_critic: Vec::new(),
            old_log_prob: Vec::with_capacity(rows),
            old_values: Vec::with_capacity(rows),
            returns: Vec::with_capacity(rows),
            advantages: Vec::with_capacity(rows),
            active: Vec::with_capacity(rows),
            ratio_clip: None,
        };
        let states = buf.states.as_ref().expect("MAPPO stores critic inputs");
        for l in 0..l_len {
            for &u in units {
                let (ar, row) = agent_row(u, l);
                ch.obs.extend_from_slice(&buf.obs[ar * od..(ar + 1) * od]);
                ch.states.extend_from_slice(&states[ar * sd..(ar + 1) * sd]);
                match (&mut ch.actions, &buf.actions) {
                    (ActionsOut::Discrete(dst), ActionsOut::Discrete(src)) => dst.push(src[ar]),
                    (ActionsOut::Continuous(dst), ActionsOut::Continuous(src)) => {
                        dst.extend_from_slice(&src[ar * w..(ar + 1) * w])
                    }
                    _ => unreachable!("one action kind per run"),
                }
                if let (Some(dst), Some(src)) = (ch.available.as_mut(), buf.available.as_ref()) {
                    let na = src.len() / (s.rows() * n);
                    dst.extend_from_slice(&src[ar * na..(ar + 1) * na]);
                }
                ch.keep.push(if buf.episode_start[row] { 0.0 } else { 1.0 });
                ch.old_log_prob.push(buf.log_prob[ar * w..(ar + 1) * w].iter().sum());
                ch.old_values.push(buf.values[ar]);
                ch.returns.push(returns[ar]);
                ch.advantages.push(advantages[ar]);
                ch.active.push(if buf.active[ar] { 1.0 } else { 0.0 });
            }
        }
        if let (Some((ha, hc)), Some(h)) = (buf.hidden.as_ref(), s.hidden) {
            for &u in units {
                let (ar, _) = agent_row(u, 0);
                ch.h0_actor.extend_from_slice(&ha[ar * h..(ar + 1) * h]);
                ch.h0_critic.extend_from_slice(&hc[ar * h..(ar + 1) * h]);
            }
        }
        ch
    }

    /// Fused engine: losses and gradients on flat buffers, then the two Adams.
    fn step_fused(&mut self, ch: &Chunk, lr: f64, critic_lr: f64, update_actor: bool) -> Result<UpdateStats> {
        let c = self.ppo.clone();
        self.value_norm.update(&ch.returns);
        let targets: Vec<f32> = ch.returns.iter().map(|&r| self.value_norm.normalize(r)).collect();
        let ones = vec![1.0f32; ch.active.len()];
        let width = self.net().config().action.width();
        let flat = self.flat.as_mut().expect("the fused engine keeps flat weights");
        let rows = ch.old_log_prob.len();
        let terms = PpoTerms::new(
            PpoData {
                old_log_prob: &ch.old_log_prob,
                advantages: &ch.advantages,
                old_values: &ch.old_values,
                targets: &targets,
                policy_mask: if c.policy_active_masks { &ch.active } else { &ones },
                value_mask: if c.value_active_masks { &ch.active } else { &ones },
                ratio_clip: ch.ratio_clip.as_deref(),
            },
            LossCoefs::new(&c, width),
            rows,
            1,
        )?;
        let batch = MappoRows {
            rows,
            obs: &ch.obs,
            states: &ch.states,
            actions: host(&ch.actions),
            available: ch.available.as_deref(),
        };
        let (grads, sums) =
            mappo_fused::loss_and_grad(flat, &batch, &terms).map_err(|e| Error::Internal(e.to_string()))?;
        let out = terms.means(&sums);
        if !out.total.is_finite() {
            return Err(diverged(out.total, out.policy, out.value, out.entropy));
        }
        let (norm, critic_norm) = (flat.group_norm(&grads, true), flat.group_norm(&grads, false));
        step::check_norms(&[("actor", norm), ("critic", critic_norm)])?;
        // Each group clipped to its own norm, as MAPPO's two clip_grad_norm_ calls.
        let net = self.net.take().expect("model present");
        let device = net.device().without_autodiff();
        let ga = flat.gradients(&grads, true, step::clip_coef(norm, c.max_grad_norm), &device);
        let gc = flat.gradients(&grads, false, step::clip_coef(critic_norm, c.max_grad_norm), &device);
        let net = step::apply(
            net,
            groups(&mut self.actor_optim, &mut self.critic_optim, update_actor, lr, critic_lr, ga, gc),
        );
        flat.refresh(&net).map_err(|e| Error::Internal(e.to_string()))?;
        self.net = Some(net);
        Ok(UpdateStats {
            policy_loss: out.policy,
            value_loss: out.value,
            entropy: out.entropy,
            approx_kl: out.approx_kl,
            clip_fraction: out.clip_fraction,
            grad_norm: f64::from(norm),
            steps: 1,
        })
    }

    /// One actor step (unless `update_actor` is false: A2PO's critic-only stage) and one critic
    /// step on a minibatch.
    pub(super) fn step(&mut self, ch: &Chunk, lr: f64, critic_lr: f64, update_actor: bool) -> Result<UpdateStats> {
        if self.flat.is_some() {
            return self.step_fused(ch, lr, critic_lr, update_actor);
        }
        let c = self.ppo.clone();
        let net = self.net.take().expect("model present");
        let device = net.device();
        let recurrent = net.config().recurrent;
        let batch = MappoBatch {
            steps: ch.steps,
            seqs: ch.seqs,
            obs: &ch.obs,
            states: &ch.states,
            actions: host(&ch.actions),
            available: ch.available.as_deref(),
            keep: recurrent.then_some(&ch.keep[..]),
            h0_actor: recurrent.then_some(&ch.h0_actor[..]),
            h0_critic: recurrent.then_some(&ch.h0_critic[..]),
        };
        let out = match net.forward_train(&batch) {
            Ok(o) => o,
            Err(e) => {
                self.net = Some(net);
                return Err(Error::Internal(e.to_string()));
            }
        };
        let rows = ch.old_log_prob.len();
        let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [rows]), &device);
        let ones = Tensor::<1>::ones([rows], &device);
        // ValueNorm folds this minibatch's returns in first, then normalises them (MAPPO's order).
        self.value_norm.update(&ch.returns);
        let targets: Vec<f32> = ch.returns.iter().map(|&r| self.value_norm.normalize(r)).collect();
        let width = net.config().action.width();
        let losses = mappo_losses(
            MappoLossInputs {
                log_prob: out.log_prob,
                old_log_prob: t1(&ch.old_log_prob),
                advantages: t1(&ch.advantages),
                entropy: out.entropy,
                values: out.values,
                old_values: t1(&ch.old_values),
                targets: t1(&targets),
                policy_mask: if c.policy_active_masks { t1(&ch.active) } else { ones.clone() },
                value_mask: if c.value_active_masks { t1(&ch.active) } else { ones },
                ratio_clip: ch.ratio_clip.as_deref().map(t1),
            },
            &c,
            width,
        );
        let scalar = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
        let stats = UpdateStats {
            policy_loss: scalar(losses.policy),
            value_loss: scalar(losses.value),
            entropy: scalar(losses.entropy),
            approx_kl: scalar(losses.approx_kl),
            clip_fraction: scalar(losses.clip_fraction),
            grad_norm: 0.0,
            steps: 1,
        };
        let (actor_loss, critic_loss) = (losses.actor, losses.critic);
        let total = actor_loss + critic_loss;
        let total_v = scalar(total.clone().detach());
        if !total_v.is_finite() {
            self.net = Some(net);
            return Err(diverged(total_v, stats.policy_loss, stats.value_loss, stats.entropy));
        }
        let mut grads = total.backward();
        let mut actor_g = GradientsParams::from_module(&mut grads, &net.actor);
        let mut critic_g = GradientsParams::from_module(&mut grads, &net.critic);
        let norm = clip_global_norm(&net.actor, &mut actor_g, c.max_grad_norm);
        let critic_norm = clip_global_norm(&net.critic, &mut critic_g, c.max_grad_norm);
        if let Err(e) = step::check_norms(&[("actor", norm), ("critic", critic_norm)]) {
            self.net = Some(net);
            return Err(e);
        }
        let groups =
            groups(&mut self.actor_optim, &mut self.critic_optim, update_actor, lr, critic_lr, actor_g, critic_g);
        self.net = Some(step::apply(net, groups));
        Ok(UpdateStats { grad_norm: f64::from(norm), ..stats })
    }
}

/// Everything MAPPO's losses read, one entry per agent-step `[rows]`.
pub struct MappoLossInputs {
    /// Current log-probs (summed over action dimensions), with gradients.
    pub log_prob: Tensor<1>,
    /// Rollout log-probs.
    pub old_log_prob: Tensor<1>,
    /// Normalised advantages.
    pub advantages: Tensor<1>,
    /// Entropies (summed over dimensions), with gradients.
    pub entropy: Tensor<1>,
    /// Current values, normalised scale, with gradients.
    pub values: Tensor<1>,
    /// Rollout values.
    pub old_values: Tensor<1>,
    /// Normalised returns.
    pub targets: Tensor<1>,
    /// 1 where the policy loss counts.
    pub policy_mask: Tensor<1>,
    /// 1 where the value loss counts.
    pub value_mask: Tensor<1>,
    /// Per-row ratio clip (A2PO's per-agent epsilon); `None`: `ppo.clip`.
    pub ratio_clip: Option<Tensor<1>>,
}

/// MAPPO's losses; `actor` and `critic` carry the gradients of the two steps.
pub struct MappoLosses {
    /// `L_pi - c_ent H`.
    pub actor: Tensor<1>,
    /// `c_v L_v`.
    pub critic: Tensor<1>,
    /// Clipped surrogate loss (detached).
    pub policy: Tensor<1>,
    /// Value loss (detached).
    pub value: Tensor<1>,
    /// Mean entropy (detached).
    pub entropy: Tensor<1>,
    /// `E[(rho - 1) - log rho]` (detached).
    pub approx_kl: Tensor<1>,
    /// Fraction of clipped ratios (detached).
    pub clip_fraction: Tensor<1>,
}

/// MAPPO's losses, reading top to bottom like the math in the module doc; `width`: action
/// dimensions (for `ppo.entropy_mean_over_dims`).
pub fn mappo_losses(x: MappoLossInputs, c: &PpoSection, width: usize) -> MappoLosses {
    let p_count = x.policy_mask.clone().sum().clamp_min(1.0);
    let v_count = x.value_mask.clone().sum().clamp_min(1.0);

    // Policy: clipped surrogate per agent, entropy bonus.
    let log_ratio = x.log_prob - x.old_log_prob;
    let ratio = log_ratio.clone().exp();
    let (clipped, clip) = match x.ratio_clip {
        Some(eps) => (ratio.clone().max_pair(eps.clone().neg() + 1.0).min_pair(eps.clone() + 1.0), eps),
        None => (ratio.clone().clamp(1.0 - c.clip, 1.0 + c.clip), x.policy_mask.zeros_like() + c.clip),
    };
    let surr = (ratio.clone() * x.advantages.clone()).min_pair(clipped * x.advantages);
    let policy = (surr.neg() * x.policy_mask.clone()).sum() / p_count.clone();
    let entropy = (x.entropy * x.policy_mask.clone()).sum() / p_count.clone();

    // Value: clipped Huber on the ValueNorm scale.
    let value = (value_loss(x.values, x.old_values, x.targets, c) * x.value_mask).sum() / v_count;

    let actor = policy.clone() - entropy.clone().mul_scalar(entropy_coef(c, width));
    let critic = value.clone().mul_scalar(c.value_coef);
    let (lr_d, r_d) = (log_ratio.detach(), ratio.detach());
    let approx_kl = ((r_d.clone() - 1.0 - lr_d) * x.policy_mask.clone()).sum() / p_count.clone();
    let clip_fraction = ((r_d - 1.0).abs().greater(clip).float() * x.policy_mask).sum() / p_count;
    MappoLosses {
        actor,
        critic,
        policy: policy.detach(),
        value: value.detach(),
        entropy: entropy.detach(),
        approx_kl,
        clip_fraction,
    }
}

impl Algorithm for Mappo {
    fn policy(&self) -> Arc<dyn RolloutPolicy> {
        Arc::new(MappoInference::new(self.net()))
    }

    fn update(&mut self, buf: &Buffer, lr: f64, rng: &mut EnvRng) -> Result<UpdateStats> {
        let s = buf.shape;
        // The critic's rate follows the actor's schedule.
        let critic_lr = self.critic_lr * lr / self.ppo.lr;
        let units = (s.steps / self.chunk_len) * s.copies * s.n;
        let per = units.div_ceil(self.ppo.minibatches);
        let mut order: Vec<usize> = (0..units).collect();
        let mut total = UpdateStats::default();
        for _ in 0..self.ppo.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(per) {
                let ch = self.gather(buf, chunk);
                total.add(&self.step(&ch, lr, critic_lr, true)?);
            }
        }
        Ok(total.averaged())
    }

    fn value_norm(&self) -> &ValueNorm {
        &self.value_norm
    }

    fn set_value_norm(&mut self, vn: ValueNorm) {
        self.value_norm = vn;
    }

    fn save(&self, dir: &Path) -> Result<()> {
        checkpoint::save_mappo(self.net(), dir).map_err(model_err)?;
        crate::fault::point();
        self.save_optims(dir, OPTIM_FILE, CRITIC_OPTIM_FILE)
    }

    fn weights_finite(&self) -> bool {
        checkpoint::module_weights(self.net()).iter().all(|w| w.is_finite())
    }

    fn buffer_shape(&self, steps: usize, copies: usize, spec: &EnvSpec) -> BufferShape {
        let cfg = self.net().config();
        BufferShape {
            steps,
            copies,
            n: spec.n_agents,
            obs_dim: spec.obs_dim,
            action: cfg.action,
            branches: false,
            state_dim: Some(cfg.state_dim),
            hidden: cfg.recurrent.then_some(cfg.hidden),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Huber;

    fn t(v: &[f32]) -> Tensor<1> {
        Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), &Device::flex())
    }

    fn s(x: Tensor<1>) -> f32 {
        x.into_scalar::<f32>()
    }

    /// rMAPPO's rollout: the stored hidden state is zero exactly where an episode starts, the
    /// training chunks start from the stored state and reset where the rollout did.
    #[test]
    fn the_recurrent_state_resets_at_episode_starts() {
        use srsv_envs::VecEnv;
        let text = "[env]\nname = \"dubins\"\nagents = 3\nmax_steps = 7\n[algo]\nname = \"rmappo\"\nhidden = 8\nchunk_len = 4\n[train]\nenvs = 3\nsteps = 16\n";
        let exp = Experiment::from_toml(text, "x.toml", &[]).unwrap();
        let mut envs = VecEnv::new(3, 1, "env", true, |_| exp.env.build()).unwrap();
        envs.reset().unwrap();
        let spec = envs.spec().clone();
        let algo = super::super::kind(exp.algo.name()).create(&exp, &spec, 5, &Device::flex().autodiff()).unwrap();
        let policy = algo.policy();
        let mut col =
            crate::rollout::Collector::new(envs, 9, false, policy.memory_width(), policy.needs_states(), true);
        let mut buf = Buffer::new(algo.buffer_shape(16, 3, &spec));
        col.collect(policy.as_ref(), &mut buf).unwrap();
        let (ha, hc) = buf.hidden.as_ref().unwrap();
        let (n, h) = (3, 8);
        let starts = buf.episode_start.iter().filter(|&&s| s).count();
        // Episodes of 7 steps in a 16-step rollout: starts at t = 0, 7 and 14 in every copy.
        assert_eq!(starts, 9, "{:?}", buf.episode_start);
        for row in 0..buf.shape.rows() {
            let block = |v: &[f32]| v[row * n * h..(row + 1) * n * h].iter().all(|&x| x == 0.0);
            assert_eq!(block(ha), buf.episode_start[row], "actor state of row {row}");
            assert_eq!(block(hc), buf.episode_start[row], "critic state of row {row}");
        }
        // Chunk 1 of copy 0 covers t = 4..8: it resets at t = 7 (its step l = 3) only.
        let m = Mappo::create(&exp, &spec, 5, &Device::flex().autodiff()).unwrap();
        let ch = m.gather(&buf, &[9]);
        assert_eq!(ch.keep, vec![1.0, 1.0, 1.0, 0.0]);
        let stored = &ha[(4 * 3 * n) * h..(4 * 3 * n + 1) * h];
        assert_eq!(&ch.h0_actor[..], stored);
    }

    /// The fused pass's losses and gradients equal Burn autodiff's on the same batch: both
    /// action kinds, masked agents, unavailable actions, both sides of the ratio and value clips,
    /// both parts of the Huber (MAT's too), a tanh mean, two fused chunks.
    #[test]
    fn fused_gradients_equal_autodiff() {
        use burn::module::{Module, ModuleVisitor, Param};
        use rand::SeedableRng;
        use srsv_model::ActionKind;
        for (action, mat, mean_tanh) in [
            (ActionKind::Discrete { n: 5 }, false, false),
            (ActionKind::Continuous { dim: 2 }, true, false),
            (ActionKind::Continuous { dim: 2 }, false, true),
        ] {
            let mut cfg = MappoConfig::new(7, 9, action);
            cfg.mean_tanh = mean_tanh;
            cfg.hidden = 16;
            cfg.policy_gain = 1.0;
            cfg.log_std_init = -0.3;
            let dev = Device::flex().autodiff();
            let net = MappoNet::new(&cfg, 3, &dev).unwrap();
            let rows = 300;
            let obs: Vec<f32> = (0..rows * 7).map(|k| ((k as f32) * 0.37).sin() * 2.0).collect();
            let states: Vec<f32> = (0..rows * 9).map(|k| ((k as f32) * 0.21).cos() * 3.0).collect();
            let avail: Option<Vec<bool>> = matches!(action, ActionKind::Discrete { .. })
                .then(|| (0..rows * 5).map(|k| k % 5 == 0 || (k * 7) % 3 != 0).collect());
            let inf = MappoInference::new(&net);
            let mut rngs = vec![rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(4)];
            let acts = inf.act(&obs, avail.as_deref(), false, None, &mut rngs, rows);
            let w = action.width();
            let logp: Vec<f32> = acts.log_prob.chunks(w).map(|c| c.iter().sum()).collect();
            let values = inf.values(&states, None);
            let old_log_prob: Vec<f32> =
                logp.iter().enumerate().map(|(k, l)| l + ((k % 7) as f32 - 3.0) * 0.1).collect();
            let old_values: Vec<f32> =
                values.iter().enumerate().map(|(k, v)| v - ((k % 5) as f32 - 2.0) * 0.15).collect();
            let targets: Vec<f32> = values.iter().enumerate().map(|(k, v)| v + ((k % 3) as f32 - 1.0) * 0.8).collect();
            let advantages: Vec<f32> = (0..rows).map(|k| ((k * 13 % 11) as f32 - 5.0) / 5.0).collect();
            let pm: Vec<f32> = (0..rows).map(|k| if k % 5 == 0 { 0.0 } else { 1.0 }).collect();
            let vm: Vec<f32> = (0..rows).map(|k| if k % 4 == 1 { 0.0 } else { 1.0 }).collect();
            let ppo = PpoSection {
                huber_delta: 0.5,
                entropy_coef: 0.05,
                huber: if mat { Huber::Mat } else { Huber::Symmetric },
                ..PpoSection::default()
            };
            let host = host(&acts.actions);
            // Autodiff.
            let out = net
                .forward_train(&MappoBatch {
                    steps: 1,
                    seqs: rows,
                    obs: &obs,
                    states: &states,
                    actions: host,
                    available: avail.as_deref(),
                    keep: None,
                    h0_actor: None,
                    h0_critic: None,
                })
                .unwrap();
            let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [rows]), &dev);
            let l = mappo_losses(
                MappoLossInputs {
                    log_prob: out.log_prob,
                    old_log_prob: t1(&old_log_prob),
                    advantages: t1(&advantages),
                    entropy: out.entropy,
                    values: out.values,
                    old_values: t1(&old_values),
                    targets: t1(&targets),
                    policy_mask: t1(&pm),
                    value_mask: t1(&vm),
                    ratio_clip: None,
                },
                &ppo,
                w,
            );
            let (policy_ref, value_ref) = (s(l.policy.clone()), s(l.value.clone()));
            let grads = GradientsParams::from_grads((l.actor + l.critic).backward(), &net);
            // Fused.
            let flat = MappoFlat::new(&net).unwrap();
            let terms = PpoTerms::new(
                PpoData {
                    old_log_prob: &old_log_prob,
                    advantages: &advantages,
                    old_values: &old_values,
                    targets: &targets,
                    policy_mask: &pm,
                    value_mask: &vm,
                    ratio_clip: None,
                },
                LossCoefs::new(&ppo, w),
                rows,
                1,
            )
            .unwrap();
            let batch = MappoRows { rows, obs: &obs, states: &states, actions: host, available: avail.as_deref() };
            let (fused_grads, sums) = mappo_fused::loss_and_grad(&flat, &batch, &terms).unwrap();
            let fo = terms.means(&sums);
            assert!((fo.policy as f32 - policy_ref).abs() < 1e-5, "{action:?} policy {} vs {policy_ref}", fo.policy);
            assert!((fo.value as f32 - value_ref).abs() < 1e-5, "{action:?} value {} vs {value_ref}", fo.value);
            struct Cmp<'a> {
                grads: &'a GradientsParams,
                flat: &'a MappoFlat,
                fused: &'a [f32],
                worst: f32,
                seen: usize,
            }
            impl ModuleVisitor for Cmp<'_> {
                fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                    let slot = self.flat.slots.iter().find(|s| s.id == p.id).expect("every parameter has a slot");
                    let reference: Vec<f32> = match self.grads.get::<D>(p.id) {
                        Some(g) => g.into_data().try_to_vec::<f32>().unwrap(),
                        None => vec![0.0; slot.range.len()],
                    };
                    for (a, b) in reference.iter().zip(&self.fused[slot.range.clone()]) {
                        self.worst = self.worst.max((a - b).abs() / (1e-3 + a.abs()));
                    }
                    self.seen += 1;
                }
            }
            let mut cmp = Cmp { grads: &grads, flat: &flat, fused: &fused_grads, worst: 0.0, seen: 0 };
            net.visit(&mut cmp);
            assert_eq!(cmp.seen, flat.slots.len());
            eprintln!("{action:?}: worst relative gradient difference {} over {} slots", cmp.worst, cmp.seen);
            assert!(cmp.worst < 2e-3, "{action:?}: worst relative gradient difference {}", cmp.worst);
        }
    }

    #[test]
    fn losses_match_a_hand_computed_batch() {
        // Ratios 1.5, 1, 0.5 against advantages 1, -1, 2 (clip 0.2); the third agent is dead.
        let inputs = || MappoLossInputs {
            log_prob: t(&[1.5f32.ln(), 0.0, 0.5f32.ln()]),
            old_log_prob: t(&[0.0, 0.0, 0.0]),
            advantages: t(&[1.0, -1.0, 2.0]),
            entropy: t(&[1.0, 2.0, 3.0]),
            values: t(&[0.5, 0.0, 3.0]),
            old_values: t(&[0.0, 0.0, 0.0]),
            targets: t(&[1.0, -2.0, 0.0]),
            policy_mask: t(&[1.0, 1.0, 0.0]),
            value_mask: t(&[1.0, 1.0, 1.0]),
            ratio_clip: None,
        };
        let c = PpoSection { huber_delta: 1.0, entropy_coef: 0.01, ..PpoSection::default() };
        let l = mappo_losses(inputs(), &c, 1);
        // min(1.5, 1.2) * 1 = 1.2 and -1: L_pi = -(1.2 - 1) / 2; H = (1 + 2) / 2.
        assert!((s(l.policy) + 0.1).abs() < 1e-6);
        assert!((s(l.entropy) - 1.5).abs() < 1e-6);
        assert!((s(l.actor) + 0.115).abs() < 1e-6);
        // Value rows: max(h(0.5), h(0.8)) = 0.32; h(-2) = 1.5; max(h(-3), h(-0.2)) = 2.5.
        assert!((s(l.value) - (0.32 + 1.5 + 2.5) / 3.0).abs() < 1e-5);
        assert!((s(l.critic) - 1.44).abs() < 1e-5);
        assert!((s(l.approx_kl) - (0.5 - 1.5f32.ln()) / 2.0).abs() < 1e-6);
        assert!((s(l.clip_fraction) - 0.5).abs() < 1e-6);
        // MAT's Huber drops the errors below -delta: rows 2 and 3 give 0 and h(-0.2) = 0.02.
        let mat = PpoSection { huber: Huber::Mat, ..c };
        let l = mappo_losses(inputs(), &mat, 1);
        assert!((s(l.value) - (0.32 + 0.0 + 0.02) / 3.0).abs() < 1e-5);
    }
}
