//! Algorithms behind one small interface: the training loop ([`crate::trainer`]) collects,
//! computes advantages, calls [`Algorithm::update`], evaluates and checkpoints, whatever the
//! algorithm is. A new algorithm is a new module here.
//!
//! - [`sequence`]: PPO over the joint sequence (SrSv, its ablations, MAT);
//! - [`mappo`]: MAPPO and rMAPPO (independent actor per agent, centralised critic, two Adams);
//! - [`a2po`]: A2PO (MAPPO's networks, agents updated block by block with the preceding agents'
//!   off-policy correction).

pub mod a2po;
pub mod mappo;
pub mod sequence;

use std::path::Path;
use std::sync::Arc;

use burn::prelude::*;
use srsv_envs::{ActionSpace, EnvRng, EnvSpec};
use srsv_model::ActionKind;

use crate::buffer::{Buffer, BufferShape};
use crate::config::{AlgoName, Experiment};
use crate::error::Result;
use crate::policy::RolloutPolicy;
use crate::ppo::UpdateStats;
use crate::value_norm::ValueNorm;

/// A trainable algorithm: its networks, optimisers and value normaliser.
pub trait Algorithm: Send + Sync {
    /// A rollout policy of the current weights (a copy: the update does not change it).
    fn policy(&self) -> Arc<dyn RolloutPolicy>;

    /// One update on a filled buffer (advantages computed and normalised) at learning rate
    /// `lr` (the schedule's value of `ppo.lr`); `rng` shuffles the minibatches.
    fn update(&mut self, buf: &Buffer, lr: f64, rng: &mut EnvRng) -> Result<UpdateStats>;

    /// The running statistics of the value targets.
    fn value_norm(&self) -> &ValueNorm;

    /// Replaces them (new runs, resume).
    fn set_value_norm(&mut self, vn: ValueNorm);

    /// Writes the model and optimiser files into checkpoint folder `dir` (each file a fault
    /// point for the reliability tests).
    fn save(&self, dir: &Path) -> Result<()>;

    /// Whether every weight is finite (a diverged update is refused before a checkpoint).
    fn weights_finite(&self) -> bool;

    /// What the buffer must store for this algorithm.
    fn buffer_shape(&self, steps: usize, copies: usize, spec: &EnvSpec) -> BufferShape;
}

/// Sizes the memory estimate is made for ([`memory`]).
#[derive(Clone, Copy, Debug)]
pub struct MemorySizes {
    /// Agents per env copy.
    pub agents: usize,
    /// Env copies decoded together (`train.envs`, or an evaluation's episodes).
    pub copies: usize,
    /// Threads decoding chunks of copies at once.
    pub threads: usize,
    /// Training (optimiser, rollout buffer, update) or evaluation only.
    pub training: bool,
}

/// What algorithm `exp` holds at these sizes, declared by the algorithm's module: its weights
/// with their copies, and, for training, its rollout buffer and update activations; both add
/// the decode of a rollout. The env copies and the process are added by the caller.
pub fn memory(exp: &Experiment, spec: &EnvSpec, at: MemorySizes, est: &mut crate::memory::Estimate) {
    match exp.algo.name {
        AlgoName::Srsv | AlgoName::Mat => sequence::memory(exp, spec, at, est),
        AlgoName::Mappo | AlgoName::Rmappo | AlgoName::A2po => mappo::memory(exp, spec, at, est),
    }
}

/// The agent steps a training rollout buffer of `exp` holds at `agents` agents, and the floats
/// each stores whatever the algorithm (its observation, its action or the action's mean and
/// std, and 16 scalars: reward, value, return, advantage, log-probability, flags).
fn buffer_rows(exp: &Experiment, spec: &EnvSpec, agents: usize) -> (f64, f64) {
    let width = match spec.action {
        ActionSpace::Discrete { n } => n,
        ActionSpace::Continuous { dim } => 2 * dim,
    };
    ((exp.train.steps * exp.train.envs * agents) as f64, (spec.obs_dim + width + 16) as f64)
}

/// Floats per weight held while training: the weight, its gradient, Adam's two moments, the
/// fused engine's flat weights and gradients, the rollout copy, and a checkpoint's bytes being
/// written.
pub const TRAIN_FLOATS_PER_WEIGHT: f64 = 8.0;
/// Floats per weight held while evaluating: the loaded weights, the rollout copy, the file read.
pub const EVAL_FLOATS_PER_WEIGHT: f64 = 3.0;

/// The model's action kind for an env's action space.
pub fn action_kind(spec: &EnvSpec) -> ActionKind {
    match spec.action {
        ActionSpace::Discrete { n } => ActionKind::Discrete { n },
        ActionSpace::Continuous { dim } => ActionKind::Continuous { dim },
    }
}

/// A fresh algorithm for `exp` on envs of `spec`, weights drawn from `seed`.
pub fn create(exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Box<dyn Algorithm>> {
    Ok(match exp.algo.name {
        AlgoName::Srsv | AlgoName::Mat => Box::new(sequence::SequencePpo::create(exp, spec, seed, device)?),
        AlgoName::Mappo | AlgoName::Rmappo => Box::new(mappo::Mappo::create(exp, spec, seed, device)?),
        AlgoName::A2po => Box::new(a2po::A2po::create(exp, spec, seed, device)?),
    })
}

/// The algorithm saved in checkpoint folder `dir` (every file loaded: any failure is damage).
pub fn load(exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Box<dyn Algorithm>> {
    Ok(match exp.algo.name {
        AlgoName::Srsv | AlgoName::Mat => Box::new(sequence::SequencePpo::load(exp, spec, dir, device)?),
        AlgoName::Mappo | AlgoName::Rmappo => Box::new(mappo::Mappo::load(exp, spec, dir, device)?),
        AlgoName::A2po => Box::new(a2po::A2po::load(exp, spec, dir, device)?),
    })
}

/// Minibatch passes (gradient steps) one update of `exp` makes with `n` agents: PPO's
/// `epochs x minibatches`; A2PO's `ceil(epochs / blocks) x blocks x (2 with two_stage) x
/// minibatches` (the critic-only passes included).
pub fn passes_per_update(exp: &Experiment, n: usize) -> usize {
    let p = &exp.ppo;
    if exp.algo.name != AlgoName::A2po {
        return p.epochs * p.minibatches;
    }
    let o = a2po::A2poOptions::of(exp);
    let blocks = o.blocks.clamp(1, n.max(1));
    p.epochs.div_ceil(blocks) * blocks * if o.two_stage { 2 } else { 1 } * p.minibatches
}

/// Maps a model error: a bad file or config is the user's input, anything else a bug.
pub(crate) fn model_err(e: srsv_model::ModelError) -> crate::error::Error {
    use crate::error::Error;
    match e {
        srsv_model::ModelError::Checkpoint { .. } | srsv_model::ModelError::Config(_) => Error::input(e.to_string()),
        other => Error::Internal(other.to_string()),
    }
}
