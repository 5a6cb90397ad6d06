//! Algorithms behind one small interface: the training loop ([`crate::trainer`]) collects,
//! computes advantages, calls [`Algorithm::update`], evaluates and checkpoints, whatever the
//! algorithm is. Before it has weights, an algorithm declares through its [`Kind`] how it is
//! created and loaded, its memory estimate, its gradient steps per update and its devices;
//! [`kind`] is the one place that maps a name to it. A new algorithm is a new module here and one
//! arm there.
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

/// What an algorithm declares before it has weights (one unit struct per algorithm module).
pub trait Kind: Sync {
    /// A fresh algorithm for `exp` on envs of `spec`, weights drawn from `seed`.
    fn create(&self, exp: &Experiment, spec: &EnvSpec, seed: u64, device: &Device) -> Result<Box<dyn Algorithm>>;

    /// The algorithm saved in checkpoint folder `dir` (every file loaded: any failure is damage).
    fn load(&self, exp: &Experiment, spec: &EnvSpec, dir: &Path, device: &Device) -> Result<Box<dyn Algorithm>>;

    /// What it holds at these sizes: its weights with their copies, and, for training, its
    /// rollout buffer and update activations; both add the decode of a rollout. The env copies
    /// and the process are added by the caller.
    fn memory(&self, exp: &Experiment, spec: &EnvSpec, at: MemorySizes, est: &mut crate::memory::Estimate);

    /// Minibatch passes (gradient steps) one update makes with `n` agents: PPO's `epochs x
    /// minibatches` unless the algorithm says otherwise.
    fn passes_per_update(&self, exp: &Experiment, _n: usize) -> usize {
        exp.ppo.epochs * exp.ppo.minibatches
    }

    /// Whether it trains on the CPU only (another `train.device` is refused).
    fn cpu_only(&self) -> bool {
        false
    }

    /// How the training log names it.
    fn describe(&self, exp: &Experiment) -> String {
        exp.algo.name().name().to_string()
    }
}

/// The [`Kind`] of algorithm `name`.
pub fn kind(name: AlgoName) -> &'static dyn Kind {
    match name {
        AlgoName::Srsv | AlgoName::Mat => &sequence::SequenceKind,
        AlgoName::Mappo | AlgoName::Rmappo => &mappo::MappoKind,
        AlgoName::A2po => &a2po::A2poKind,
    }
}

/// Sizes the memory estimate is made for ([`Kind::memory`]).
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

/// Maps a model error: a bad file or config is the user's input, anything else a bug.
pub(crate) fn model_err(e: srsv_model::ModelError) -> crate::error::Error {
    use crate::error::Error;
    match e {
        srsv_model::ModelError::Checkpoint { .. } | srsv_model::ModelError::Config(_) => Error::input(e.to_string()),
        other => Error::Internal(other.to_string()),
    }
}
