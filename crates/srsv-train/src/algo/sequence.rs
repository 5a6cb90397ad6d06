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
