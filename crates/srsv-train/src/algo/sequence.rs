//! PPO over the joint sequence: SrSv (and its architecture ablations) and MAT. One network
//! decodes the agents in order; the update is [`crate::ppo::Learner`]'s (one Adam, the fused
//! engine or Burn's autodiff).

use std::path::Path;
use std::sync::Arc;

use burn::optim::AdamConfig;
use burn::prelude::*;
use srsv_envs::{EnvRng, EnvSpec};
use srsv_model::infer::Inference;
use srsv_model::{SrsvConfig, SrsvNet, checkpoint};

use super::{Algorithm, action_kind, model_err};
use crate::buffer::{Buffer, BufferShape};
use crate::config::Experiment;
use crate::error::{Error, Result};
use crate::policy::RolloutPolicy;
use crate::ppo::{Learner, UpdateStats};
use crate::run_dir::OPTIM_FILE;
use crate::value_norm::ValueNorm;

/// The SrSv network configuration an experiment gives for an env.
pub fn model_config(exp: &Experiment, spec: &EnvSpec) -> SrsvConfig {
    let m = &exp.model;
    SrsvConfig {
        obs_dim: spec.obs_dim,
        action: action_kind(spec),
        n_block: m.n_block,
        n_embd: m.n_embd,
        n_head: m.n_head,
        value: m.value,
        successors: m.successors,
        std_init: m.std_init,
        arch: m.arch,
    }
}

/// SrSv's and MAT's [`super::Kind`].
pub struct SequenceKind;

impl super::Kind for SequenceKind {
    fn create(&self, exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Box<dyn Algorithm>> {
        Ok(Box::new(SequencePpo::create(exp, spec, seed, device)?))
    }

    fn load(&self, exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Box<dyn Algorithm>> {
        Ok(Box::new(SequencePpo::load(exp, spec, dir, device)?))
    }

    fn memory(&self, exp: &Experiment, spec: &EnvSpec, at: super::MemorySizes, est: &mut crate::memory::Estimate) {
        memory(exp, spec, at, est);
    }

    fn describe(&self, exp: &Experiment) -> String {
        format!("{} (value {})", exp.algo.name().name(), exp.model.value.name())
    }
}

/// SrSv's and MAT's part of the memory estimate.
fn memory(exp: &Experiment, spec: &EnvSpec, at: super::MemorySizes, est: &mut crate::memory::Estimate) {
    let cfg = model_config(exp, spec);
    let net = srsv_model::arch::Network::of(cfg.arch, cfg.n_block);
    let weights = net.weights(&cfg) as f64;
    let per = if at.training { super::TRAIN_FLOATS_PER_WEIGHT } else { super::EVAL_FLOATS_PER_WEIGHT };
    est.add("the weights and their copies", weights * per * 4.0);
    let (n, d) = (at.agents as f64, cfg.n_embd as f64);
    // One decode chunk: the encoder's activations and attention scores (n x n), the decoder's
    // keys and values per block and slot, the chunk's outputs.
    let r = at.copies.min(srsv_model::infer::CHUNK_ROWS) as f64;
    let dec_blocks = net.decoder.map_or(0, |s| s.blocks) as f64;
    let scores = if net.enc_blocks > 0 && net.enc_mixer == srsv_model::arch::Mixer::Attention { n * n } else { 0.0 };
    let chunk = r * n * d * (8.0 + 6.0 * dec_blocks) + scores;
    let chunks = at.copies.div_ceil(srsv_model::infer::CHUNK_ROWS).min(at.threads.max(1)) as f64;
    // Greedy value branches decode in groups of at most 16 MiB of cache per chunk.
    let branches = if at.training && cfg.needs_branches() { (16u64 << 20) as f64 } else { 0.0 };
    est.add("the rollout decode", chunks * (chunk * 4.0 + branches));
    if !at.training {
        return;
    }
    let (rows, common) = super::buffer_rows(exp, spec, at.agents);
    let branch_floats = if cfg.needs_branches() { n + 1.0 } else { 0.0 };
    est.add("the rollout buffer", rows * (common + branch_floats) * 4.0);
    // A minibatch's tokens (each trained greedy branch re-decodes about half the sequence) and
    // about 24 floats of activations and their gradients per token, width and block.
    let k = if cfg.needs_branches() { exp.model.value_branches.per_row(at.agents).unwrap_or(at.agents) } else { 0 };
    let tokens = rows / exp.ppo.minibatches.max(1) as f64 * (1.0 + k as f64 / 2.0);
    est.add("the update", tokens * 24.0 * d * cfg.n_block.max(1) as f64 * 4.0);
}

/// SrSv / MAT.
pub struct SequencePpo {
    learner: Learner,
}

impl SequencePpo {
    /// A fresh network drawn from `seed`.
    pub fn create(exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Self> {
        let net = SrsvNet::new(&model_config(exp, spec), seed, device).map_err(model_err)?;
        Ok(SequencePpo { learner: Learner::new(net, &exp.ppo).with_value_branches(&exp.model.value_branches) })
    }

    /// The network and optimiser of checkpoint folder `dir`.
    pub fn load(exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Self> {
        let net = checkpoint::load_model(dir, device, Some(&model_config(exp, spec))).map_err(model_err)?;
        let path = dir.join(OPTIM_FILE);
        let optim = AdamConfig::new()
            .with_epsilon(exp.ppo.adam_eps as f32)
            .init()
            .load(&path)
            .map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
        let mut learner = Learner::new(net, &exp.ppo).with_value_branches(&exp.model.value_branches);
        learner.set_optimizer(optim);
        Ok(SequencePpo { learner })
    }

    /// The network (benchmarks, tests).
    pub fn net(&self) -> &SrsvNet {
        self.learner.net()
    }
}

impl Algorithm for SequencePpo {
    fn policy(&self) -> Arc<dyn RolloutPolicy> {
        Arc::new(Inference::new(&self.learner.net().valid()))
    }

    fn update(&mut self, buf: &Buffer, lr: f64, rng: &mut EnvRng) -> Result<UpdateStats> {
        self.learner.update(buf, lr, rng)
    }

    fn value_norm(&self) -> &ValueNorm {
        &self.learner.value_norm
    }

    fn set_value_norm(&mut self, vn: ValueNorm) {
        self.learner.value_norm = vn;
    }

    fn save(&self, dir: &Path) -> Result<()> {
        checkpoint::save_model(self.learner.net(), dir).map_err(model_err)?;
        crate::fault::point();
        let optim = dir.join(OPTIM_FILE);
        self.learner
            .optimizer()
            .save(&optim)
            .map_err(|e| Error::Internal(format!("saving the optimiser to {}: {e}", optim.display())))?;
        crate::fault::point();
        Ok(())
    }

    fn weights_finite(&self) -> bool {
        srsv_model::flat::FlatParams::new(self.learner.net()).data.iter().all(|w| w.is_finite())
    }

    fn buffer_shape(&self, steps: usize, copies: usize, spec: &EnvSpec) -> BufferShape {
        let cfg = self.learner.net().config();
        BufferShape {
            steps,
            copies,
            n: spec.n_agents,
            obs_dim: spec.obs_dim,
            action: cfg.action,
            branches: cfg.needs_branches(),
            state_dim: None,
            hidden: None,
        }
    }
}
