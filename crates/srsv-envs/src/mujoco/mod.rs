//! Multi-Agent MuJoCo HalfCheetah on real MuJoCo 3.17 (`mujoco` cargo feature).
//!
//! The single-agent task is gymnasium's HalfCheetah: frame skip 5 x 0.01 s, reward = forward
//! velocity - 0.1 * sum(a^2), 1000-step episodes that are truncated, never terminal, reset noise
//! U(-0.1, 0.1) on qpos and 0.1 N(0, 1) on qvel. The multi-agent wrapper splits the six
//! actuators into agents (`2x3`, `6x1`) with k-hop observations ([`partition`]). Actions are
//! clipped to the control range [-1, 1] before the cost and the physics.
//!
//! Without the feature the config still parses (so configs can be shown and checked), and
//! building the env says how to enable it.

pub mod partition;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::EnvError;
pub use partition::ObsVariant;
use partition::Partition;

/// `[env]` with `name = "mujoco-halfcheetah"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HalfCheetahConfig {
    /// Agent partition: `"2x3"` (back leg, front leg) or `"6x1"` (one joint each).
    pub partition: String,
    /// Observation depth: 0 (own joints) or 1 (plus neighbouring joints' positions).
    pub agent_obsk: usize,
    /// Observation convention (see [`ObsVariant`]).
    pub obs: ObsVariant,
    /// The MuJoCo model; default `$SRSV_MUJOCO_DIR/half_cheetah.xml` (scripts/setup-mujoco.sh).
    pub model_file: Option<PathBuf>,
    /// Physics steps per env step.
    pub frame_skip: usize,
    /// Episode length (truncated).
    pub max_steps: usize,
    /// Control cost weight.
    pub ctrl_cost: f32,
    /// Forward reward weight.
    pub forward_weight: f32,
    /// Reset noise scale.
    pub reset_noise: f32,
}

impl Default for HalfCheetahConfig {
    fn default() -> Self {
        HalfCheetahConfig {
            partition: "6x1".into(),
            agent_obsk: 0,
            obs: ObsVariant::MaMujoco,
            model_file: None,
            frame_skip: 5,
            max_steps: 1000,
            ctrl_cost: 0.1,
            forward_weight: 1.0,
            reset_noise: 0.1,
        }
    }
}

impl HalfCheetahConfig {
    /// The partition layout.
    pub fn partition(&self) -> Result<Partition, EnvError> {
        Partition::new(&self.partition, self.agent_obsk, self.obs)
    }

    /// The model file in use.
    pub fn model_path(&self) -> Result<PathBuf, EnvError> {
        match &self.model_file {
            Some(p) => Ok(p.clone()),
            None => match std::env::var_os("SRSV_MUJOCO_DIR") {
                Some(d) => Ok(PathBuf::from(d).join("half_cheetah.xml")),
                None => Err(EnvError::config(
                    "model_file",
                    "(unset)",
                    "set it, or run scripts/setup-mujoco.sh and source target/mujoco/env.sh (sets SRSV_MUJOCO_DIR)",
                )),
            },
        }
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), EnvError> {
        self.partition()?;
        if self.frame_skip == 0 {
            return Err(EnvError::config("frame_skip", 0, "must be at least 1"));
        }
        if self.max_steps == 0 {
            return Err(EnvError::config("max_steps", 0, "must be at least 1"));
        }
        for (k, v) in
            [("ctrl_cost", self.ctrl_cost), ("forward_weight", self.forward_weight), ("reset_noise", self.reset_noise)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(EnvError::config(k, v, "must be >= 0"));
            }
        }
        Ok(())
    }
}

#[cfg(feature = "mujoco")]
mod sim;
#[cfg(feature = "mujoco")]
pub use sim::HalfCheetah;

/// Builds the env, or explains how to enable MuJoCo.
pub fn build(cfg: &HalfCheetahConfig) -> Result<Box<dyn crate::env::MultiAgentEnv>, EnvError> {
    cfg.validate()?;
    #[cfg(feature = "mujoco")]
    {
        Ok(Box::new(sim::HalfCheetah::new(cfg.clone())?))
    }
    #[cfg(not(feature = "mujoco"))]
    {
        Err(EnvError::config(
            "name",
            "mujoco-halfcheetah",
            "this srsv was built without the `mujoco` feature: run scripts/setup-mujoco.sh, source target/mujoco/env.sh, then build with --features mujoco",
        ))
    }
}
