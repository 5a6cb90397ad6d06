//! srsv's trainer: experiment configs, rollouts, PPO, run folders, evaluation and plots.
#![warn(missing_docs)]

pub mod bench;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod render;
pub mod stats;

pub use error::{ConfigError, Error, Result};
