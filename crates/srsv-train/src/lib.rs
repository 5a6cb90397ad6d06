//! srsv's learner: experiment configs, rollouts, PPO, run folders, checkpoints and evaluation.
#![warn(missing_docs)]
#![warn(clippy::too_many_lines)]

pub mod algo;
pub mod bench;
pub mod buffer;
pub mod clip;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod fault;
pub mod gae;
pub mod loss;
pub mod memory;
pub mod policy;
pub mod ppo;
pub mod profile;
pub mod rollout;
pub mod run_dir;
pub mod stats;
pub mod step;
pub mod tensorboard;
pub mod trainer;
pub mod value_norm;

pub use error::{ConfigError, Error, Result};
