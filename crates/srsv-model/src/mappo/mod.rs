//! MAPPO's actor and critic (marlbenchmark/on-policy, `r_actor_critic.py`, `mlp.py`, `rnn.py`,
//! `act.py`), described once as a [`MappoConfig`]:
//!
//! ```text
//! trunk(x)  = LN(x) -> [Linear -> act -> LN] x layers -> (GRU -> LN)      (rmappo: the GRU)
//! actor     = trunk(o_i)  -> Linear(gain policy_gain) -> masked logits | Gaussian mean
//!                                                     (mean_tanh: tanh of it, the A2PO repo's mu_tanh)
//! critic    = trunk(s_i)  -> Linear(gain 1) -> V_i                       (s_i: agent i's critic input)
//! ```
//!
//! One actor and one critic shared by every agent (`share_policy`), so a policy trained with 8
//! agents acts for 1024. The actor reads only the agent's own observation (SMAC's carries the
//! agent id when the env adds it); the critic reads the env's centralised input (SMAC: MAPPO's
//! agent-specific state). Continuous actions: a state-independent log-std (init
//! `log_std_init`), log-probs summed over dimensions (one ratio per agent, as MAPPO).
//!
//! - [`net::MappoNet`]: the Burn module (autodiff training pass, the reference);
//! - [`infer::MappoInference`]: the rollout path on plain `f32` buffers;

pub mod fused;
pub mod infer;
pub mod net;

use serde::{Deserialize, Serialize};

use crate::config::ActionKind;
use crate::error::ModelError;

/// The hidden activation (MAPPO's `use_ReLU`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// ReLU (MAPPO's default; hidden gain sqrt 2).
    #[default]
    Relu,
    /// Tanh (hidden gain 5/3).
    Tanh,
}

impl Activation {
    /// PyTorch's `calculate_gain` of the activation (the hidden layers' orthogonal gain).
    pub fn gain(self) -> f64 {
        match self {
            Activation::Relu => std::f64::consts::SQRT_2,
            Activation::Tanh => 5.0 / 3.0,
        }
    }

    /// The activation of one value.
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
        }
    }

    /// Its derivative, from the activation's output `y`.
    pub fn grad_from_output(self, y: f32) -> f32 {
        match self {
            Activation::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::Tanh => 1.0 - y * y,
        }
    }
}

/// Marks a `model.json` as MAPPO's (an SrSv/MAT file has no such key).
pub const NETWORK_TAG: &str = "mappo";

/// MAPPO's network configuration (stored next to every MAPPO weights file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappoConfig {
    /// Always [`NETWORK_TAG`]: tells a MAPPO model file from an SrSv one.
    pub network: String,
    /// Width of one agent's observation (the actor's input).
    pub obs_dim: usize,
    /// Width of one agent's critic input.
    pub state_dim: usize,
    /// Per-agent action.
    pub action: ActionKind,
    /// Hidden width (MAPPO's `hidden_size`, 64).
    pub hidden: usize,
    /// Hidden Linear layers of each trunk (MAPPO: `layer_N + 1` = 2).
    pub layers: usize,
    /// A GRU after the MLP in both trunks (`rmappo`).
    pub recurrent: bool,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal gain of the policy head (MAPPO's `gain`, 0.01).
    pub policy_gain: f64,
    /// Initial log-std of continuous actions (MAPPO: 0).
    pub log_std_init: f32,
    /// The Gaussian mean is `tanh` of the policy head (continuous actions; the A2PO repository's
    /// `mu_tanh`). Absent from files written without it (false), so they read and hash as before.
    #[serde(default, skip_serializing_if = "is_false")]
    pub mean_tanh: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl MappoConfig {
    /// MAPPO's defaults for an env of `obs_dim`/`state_dim` and `action`.
    pub fn new(obs_dim: usize, state_dim: usize, action: ActionKind) -> Self {
        MappoConfig {
            network: NETWORK_TAG.into(),
            obs_dim,
            state_dim,
            action,
            hidden: 64,
            layers: 2,
            recurrent: false,
            activation: Activation::Relu,
            policy_gain: 0.01,
            log_std_init: 0.0,
            mean_tanh: false,
        }
    }

    /// Outputs of the policy head: logits (discrete) or means (continuous).
    pub fn policy_out(&self) -> usize {
        match self.action {
            ActionKind::Discrete { n } => n,
            ActionKind::Continuous { dim } => dim,
        }
    }

    /// Weights of the actor and the critic for this config (the memory estimate's count: the
    /// model is not built). Equal to the Burn model's parameter count (tested).
    pub fn weights(&self) -> u64 {
        let h = self.hidden as u64;
        let trunk = |d_in: u64| {
            let mlp = 2 * d_in + (d_in * h + h) + (self.layers as u64 - 1) * (h * h + h) + self.layers as u64 * 2 * h;
            mlp + if self.recurrent { 2 * (h * 3 * h + 3 * h) + 2 * h } else { 0 }
        };
        let out = self.policy_out() as u64;
        let std = match self.action {
            ActionKind::Continuous { dim } => dim as u64,
            ActionKind::Discrete { .. } => 0,
        };
        trunk(self.obs_dim as u64) + h * out + out + std + trunk(self.state_dim as u64) + h + 1
    }

    /// Checks sizes.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.network != NETWORK_TAG {
            return bad(format!("network {:?} is not {NETWORK_TAG:?}", self.network));
        }
        if self.obs_dim == 0 || self.state_dim == 0 {
            return bad(format!("obs_dim {} and state_dim {} must be positive", self.obs_dim, self.state_dim));
        }
        if self.hidden == 0 || self.layers == 0 {
            return bad(format!("hidden {} and layers {} must be positive", self.hidden, self.layers));
        }
        if self.policy_out() == 0 {
            return bad("the action space is empty".into());
        }
        if self.mean_tanh && matches!(self.action, ActionKind::Discrete { .. }) {
            return bad("mean_tanh: a discrete action space has no Gaussian mean".into());
        }
        if !(self.policy_gain.is_finite() && self.policy_gain > 0.0 && self.log_std_init.is_finite()) {
            return bad(format!("policy_gain {} / log_std_init {} out of range", self.policy_gain, self.log_std_init));
        }
        Ok(())
    }
}

/// Whether the `model.json` text `json` describes a MAPPO network.
pub fn is_mappo_config(json: &serde_json::Value) -> bool {
    json.get("network").and_then(|v| v.as_str()) == Some(NETWORK_TAG)
}
