//! Multi-agent environments for srsv: DubinsCar navigation (and the SMAC-like combat sim).
//!
//! Plain Rust, no tensors: envs read and write flat `f32` buffers; the trainer converts them.
#![warn(missing_docs)]

pub mod dubins;
pub mod env;
pub mod error;
pub mod files;
pub mod grid;
pub mod mujoco;
pub mod record;
pub mod registry;
pub mod rng;
pub mod smac;
pub mod vec_env;

pub use env::{ActionSpace, Actions, ActionsMut, EnvSpec, EpisodeMetrics, MultiAgentEnv, StepOutcome};
pub use error::EnvError;
pub use registry::EnvConfig;
pub use rng::{EnvRng, derive_seed, stream_rng};
pub use vec_env::{ActionBuf, BatchActions, SlotStep, VecEnv};
