//! srsv's trainer: experiment configs, rollouts, PPO, run folders, evaluation and plots.
#![warn(missing_docs)]

pub mod algo;
pub mod bench;
pub mod buffer;
pub mod clip;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod fault;
pub mod gae;
pub mod plot;
pub mod policy;
pub mod ppo;
pub mod profile;
pub mod render;
pub mod report;
pub mod rollout;
pub mod run_dir;
pub mod slurm;
pub mod stats;
pub mod sweep;
pub mod sweep_runner;
pub mod trainer;
pub mod value_norm;

pub use error::{ConfigError, Error, Result};
