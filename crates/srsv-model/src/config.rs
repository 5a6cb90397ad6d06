//! Model configuration: what the network is, independent of the number of agents.

use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// Which value estimate the critic uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub enum ValueMode {
    /// SrSv (paper Eq. v_pi): for agent i an appended token n+1 with query ô^i reads an action
    /// sequence S_i (see [`Successors`]); `V^i = sum_j w_{n+1,j} f_j` with the weights of the
    /// last decoder block's cross-attention row n+1.
    #[default]
    #[serde(rename = "srsv")]
    Srsv,
    /// SrSv w/o pi (paper Eq. v_a): `V^i = sum_{j<=i} w_{i,j} f_j` from the causal rows of the
    /// main pass; no appended tokens.
    #[serde(rename = "srsv-prefix")]
    SrsvPrefix,
    /// MAT: a per-token value head on the encoder output ô^i.
    #[serde(rename = "mat")]
    Mat,
}

impl ValueMode {
    /// Config spelling.
    pub fn name(&self) -> &'static str {
        match self {
            ValueMode::Srsv => "srsv",
            ValueMode::SrsvPrefix => "srsv-prefix",
            ValueMode::Mat => "mat",
        }
    }
}

/// The action sequence S_i the appended token of `value = "srsv"` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Successors {
    /// The paper's approximation of E over a^{i:n} ~ pi by argmax: S_i = taken actions
    /// a^{1:i-1}, then agents i..n act greedily given that prefix. Agent i's baseline does not
    /// see its own sampled a^i. The greedy branch actions are decoded at rollout (sharing the
    /// KV-cached prefix) and stored as data for the PPO epochs.
    #[default]
    Greedy,
    /// S_i = the sampled joint action for every i: one shared sequence, n appended tokens.
    /// Cheaper, but agent i's baseline then depends on its own sampled a^i, which biases the
    /// policy gradient. An ablation only.
    Taken,
}

/// Which network: the paper's encoder-decoder or one of its architecture ablations.
///
/// Each name is a composition of blocks described once in [`crate::arch`]; the Burn model,
/// the fused training pass and the KV-cached decode all walk that description.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    /// MAT's encoder-decoder (SrSv and MAT).
    #[default]
    Transformer,
    /// SrSv-enc: the encoder and a policy head on ô^i, actions sampled in parallel.
    Enc,
    /// SrSv-dec: no encoder (each agent's observation embedded alone), the decoder kept.
    Dec,
    /// SrSv-mlp: a token-wise MLP in every attention slot (no mixing across agents).
    Mlp,
    /// SrSv-gnn: GraphSAGE-style mean aggregation on the complete (causal in the decoder) graph.
    Gnn,
}

impl Arch {
    /// Every architecture, in the order of docs/algorithms.md.
    pub const ALL: [Arch; 5] = [Arch::Transformer, Arch::Enc, Arch::Dec, Arch::Mlp, Arch::Gnn];

    /// Config spelling.
    pub fn name(&self) -> &'static str {
        match self {
            Arch::Transformer => "transformer",
            Arch::Enc => "enc",
            Arch::Dec => "dec",
            Arch::Mlp => "mlp",
            Arch::Gnn => "gnn",
        }
    }

    /// Whether a value mode is defined for this architecture (`Err` says why not).
    pub fn check_value(&self, value: ValueMode) -> Result<(), String> {
        match (self, value) {
            (Arch::Enc, ValueMode::Srsv | ValueMode::SrsvPrefix) => Err(format!(
                "model.arch = \"enc\" has no decoder, so there is no decoder attention for model.value = \"{}\"; \
                 use model.value = \"mat\" (SrSv-enc's value f_theta(ô^i), as in MAT's encoder-only code)",
                value.name()
            )),
            _ => Ok(()),
        }
    }
}

/// Every value estimate, as (mode, successors): MAT's head, SrSv w/o pi, SrSv with the taken
/// and with the greedy successors (the order benchmarks and tests walk them in).
pub const VALUE_MODES: [(ValueMode, Successors); 4] = [
    (ValueMode::Mat, Successors::Greedy),
    (ValueMode::SrsvPrefix, Successors::Greedy),
    (ValueMode::Srsv, Successors::Taken),
    (ValueMode::Srsv, Successors::Greedy),
];

/// Kind and size of the per-agent action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionKind {
    /// One of `n` actions (masked logits).
    Discrete {
        /// Number of actions.
        n: usize,
    },
    /// A Gaussian vector of `dim` components with a state-independent std.
    Continuous {
        /// Number of components.
        dim: usize,
    },
}

impl ActionKind {
    /// Floats per agent in the log-prob / action layout: 1 (discrete) or `dim`.
    pub fn width(&self) -> usize {
        match self {
            ActionKind::Discrete { .. } => 1,
            ActionKind::Continuous { dim } => *dim,
        }
    }
}

/// The SrSv network's configuration (stored next to every weights file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SrsvConfig {
    /// Width of one agent's observation.
    pub obs_dim: usize,
    /// Per-agent action.
    pub action: ActionKind,
    /// Encoder blocks and decoder blocks (each).
    pub n_block: usize,
    /// Embedding width d.
    pub n_embd: usize,
    /// Attention heads (divide d).
    pub n_head: usize,
    /// Value estimate.
    pub value: ValueMode,
    /// Successor actions of `value = "srsv"`.
    pub successors: Successors,
    /// Initial pre-sigmoid std parameter p of continuous actions: sigma = 0.5 sigmoid(p)
    /// (MAT initialises p to 1, sigma = 0.366).
    pub std_init: f32,
    /// The network (files written before architectures existed hold none: the transformer).
    #[serde(default)]
    pub arch: Arch,
}

impl SrsvConfig {
    /// MAT's defaults (1 block, d = 64, 1 head) with SrSv greedy values.
    pub fn new(obs_dim: usize, action: ActionKind) -> Self {
        SrsvConfig {
            obs_dim,
            action,
            n_block: 1,
            n_embd: 64,
            n_head: 1,
            value: ValueMode::Srsv,
            successors: Successors::Greedy,
            std_init: 1.0,
            arch: Arch::Transformer,
        }
    }

    /// Builder: architecture.
    pub fn with_arch(mut self, arch: Arch) -> Self {
        self.arch = arch;
        self
    }

    /// Builder: value mode.
    pub fn with_value(mut self, value: ValueMode) -> Self {
        self.value = value;
        self
    }

    /// Builder: successors.
    pub fn with_successors(mut self, s: Successors) -> Self {
        self.successors = s;
        self
    }

    /// Builder: sizes.
    pub fn with_sizes(mut self, n_block: usize, n_embd: usize, n_head: usize) -> Self {
        self.n_block = n_block;
        self.n_embd = n_embd;
        self.n_head = n_head;
        self
    }

    /// Does the value need the greedy branch actions of every agent?
    ///
    /// (Only decoder architectures accept `value = "srsv"`, see [`Arch::check_value`].)
    pub fn needs_branches(&self) -> bool {
        self.value == ValueMode::Srsv && self.successors == Successors::Greedy
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |what: &str| Err(ModelError::Config(format!("{what} in {self:?}")));
        if self.obs_dim == 0 {
            return bad("obs_dim must be > 0");
        }
        if self.action.width() == 0 || matches!(self.action, ActionKind::Discrete { n: 0 }) {
            return bad("the action space must not be empty");
        }
        if self.n_block == 0 || self.n_embd == 0 || self.n_head == 0 {
            return bad("n_block, n_embd and n_head must be > 0");
        }
        if !self.n_embd.is_multiple_of(self.n_head) {
            return bad("n_head must divide n_embd");
        }
        if !self.std_init.is_finite() {
            return bad("std_init must be finite");
        }
        if let Err(why) = self.arch.check_value(self.value) {
            return Err(ModelError::Config(why));
        }
        Ok(())
    }
}

/// Number of greedy branch actions per row at `n` agents: branch i holds agents i..n.
pub fn branch_len(n: usize) -> usize {
    n * (n + 1) / 2
}

/// Offset of branch `i` (0-based) in the branch-action layout.
pub fn branch_offset(n: usize, i: usize) -> usize {
    // sum_{k < i} (n - k)
    i * n - i * (i.saturating_sub(1)) / 2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn branch_layout_is_contiguous() {
        for n in 1..10 {
            let mut off = 0;
            for i in 0..n {
                assert_eq!(branch_offset(n, i), off, "n={n} i={i}");
                off += n - i;
            }
            assert_eq!(off, branch_len(n));
        }
    }

    #[test]
    fn serde_names_match_the_config_file() {
        let c = SrsvConfig::new(82, ActionKind::Continuous { dim: 2 }).with_value(ValueMode::SrsvPrefix);
        let j = serde_json::to_string(&c).unwrap();
        assert!(j.contains("\"srsv-prefix\"") && j.contains("\"greedy\"") && j.contains("\"continuous\""), "{j}");
        assert_eq!(serde_json::from_str::<SrsvConfig>(&j).unwrap(), c);
    }
}
