//! Networks as data: each [`Arch`] is a composition of blocks, described once here.
//!
//! Every network has the same skeleton (MAT's post-LN blocks):
//!
//! ```text
//! observation stream  o -> LN -> Linear -> GELU -> LN -> [enc block] x enc_blocks   = ô
//!   enc block:        x = LN(x + mix(x)); x = LN(x + MLP(x))
//! action stream       shifted a -> embed -> GELU -> LN -> [dec block] x dec_blocks = h
//!   dec block:        x = LN(x + self_mix(x)); x = LN(ô_q + fuse(q = ô_q, kv = x)); x = LN(x + MLP(x))
//! policy head         on h (or on ô when there is no decoder)
//! ```
//!
//! and an architecture only chooses what fills the mixing slots ([`Mixer`], [`Fusion`]) and
//! which streams exist. The Burn model ([`crate::net`]), the fused training pass
//! ([`crate::fused`]) and the KV-cached decode ([`crate::infer`]) read a [`Network`] and
//! dispatch each slot to its block; none of them names an architecture.
//!
//! | arch          | enc blocks | enc mixer  | decoder self slot | decoder fusion slot | value weights w      |
//! |---------------|------------|------------|-------------------|---------------------|----------------------|
//! | `transformer` | n_block    | attention  | causal attention  | cross-attention     | attention row        |
//! | `enc`         | n_block    | attention  | (no decoder)      | (no decoder)        | (`mat` value only)   |
//! | `dec`         | 0          | -          | causal attention  | cross-attention     | attention row        |
//! | `mlp`         | n_block    | token MLP  | token MLP         | MLP on `[x; ô]`     | uniform over visible |
//! | `gnn`         | n_block    | mean (all) | causal mean       | causal mean, q = ô  | uniform over visible |

pub use crate::config::Arch;

/// What fills a self-mixing slot (the encoder's, and the decoder's first).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mixer {
    /// Multi-head scaled dot-product attention (causal in the decoder).
    Attention,
    /// Token-wise `Linear -> GELU -> Linear`: no mixing across agents.
    Mlp,
    /// GraphSAGE mean aggregation `W_s x_i + W_n mean_{j in N(i)} x_j` (N(i): every agent in
    /// the encoder, the visible tokens j <= i in the decoder).
    Mean,
}

/// What fills the decoder's fusion slot (query and residual: the query agent's ô).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fusion {
    /// MAT's swapped cross-attention: query ô, keys and values the action stream.
    Attention,
    /// Token-wise `MLP_f([x ; ô])`, `2d -> d -> d`.
    Mlp,
    /// Mean aggregation with query ô over the visible tokens of the action stream.
    Mean,
}

/// The decoder's description.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecoderSpec {
    /// Blocks.
    pub blocks: usize,
    /// Self-mixing slot.
    pub self_mixer: Mixer,
    /// Fusion slot.
    pub fusion: Fusion,
}

/// A network: the two streams and what fills their slots.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Network {
    /// Encoder blocks after the observation embedding (0: each agent's observation alone).
    pub enc_blocks: usize,
    /// The encoder's mixing slot.
    pub enc_mixer: Mixer,
    /// The autoregressive decoder (`None`: the policy head reads ô and samples in parallel).
    pub decoder: Option<DecoderSpec>,
}

impl Network {
    /// The description of `arch` with `n_block` blocks per stack.
    pub fn of(arch: Arch, n_block: usize) -> Self {
        let dec = |self_mixer, fusion| Some(DecoderSpec { blocks: n_block, self_mixer, fusion });
        match arch {
            Arch::Transformer => Network {
                enc_blocks: n_block,
                enc_mixer: Mixer::Attention,
                decoder: dec(Mixer::Attention, Fusion::Attention),
            },
            Arch::Enc => Network { enc_blocks: n_block, enc_mixer: Mixer::Attention, decoder: None },
            Arch::Dec => Network {
                enc_blocks: 0,
                enc_mixer: Mixer::Attention,
                decoder: dec(Mixer::Attention, Fusion::Attention),
            },
            Arch::Mlp => Network { enc_blocks: n_block, enc_mixer: Mixer::Mlp, decoder: dec(Mixer::Mlp, Fusion::Mlp) },
            Arch::Gnn => {
                Network { enc_blocks: n_block, enc_mixer: Mixer::Mean, decoder: dec(Mixer::Mean, Fusion::Mean) }
            }
        }
    }

    /// Whether actions are decoded agent by agent.
    pub fn autoregressive(&self) -> bool {
        self.decoder.is_some()
    }

    /// Whether the SrSv value weights are the last fusion slot's attention weights (otherwise
    /// uniform over the visible tokens: the GNN's normalised adjacency row, and the MLP's
    /// attention-free choice).
    pub fn attention_weights(&self) -> bool {
        matches!(self.decoder, Some(DecoderSpec { fusion: Fusion::Attention, .. }))
    }
}

/// Weights of `Linear(a -> b)`, with or without a bias.
fn linear(a: u64, b: u64, bias: bool) -> u64 {
    a * b + if bias { b } else { 0 }
}

impl Mixer {
    /// Weights of this slot at width `d`.
    fn weights(self, d: u64) -> u64 {
        match self {
            Mixer::Attention => 4 * linear(d, d, true),
            Mixer::Mlp => 2 * linear(d, d, true),
            Mixer::Mean => linear(d, d, true) + linear(d, d, false),
        }
    }
}

impl Fusion {
    /// Weights of this slot at width `d`.
    fn weights(self, d: u64) -> u64 {
        match self {
            Fusion::Attention => 4 * linear(d, d, true),
            Fusion::Mlp => linear(2 * d, d, true) + linear(d, d, true),
            Fusion::Mean => linear(d, d, true) + linear(d, d, false),
        }
    }
}

impl Network {
    /// The number of weights of this network for `cfg` (the memory estimate's count: the
    /// model is not built). Equal to the Burn model's parameter count (tested).
    pub fn weights(&self, cfg: &crate::SrsvConfig) -> u64 {
        use crate::{ActionKind, ValueMode};
        let d = cfg.n_embd as u64;
        let obs = cfg.obs_dim as u64;
        let ln = 2 * d;
        let (out, std) = match cfg.action {
            ActionKind::Discrete { n } => (n as u64, 0),
            ActionKind::Continuous { dim } => (dim as u64, dim as u64),
        };
        let mlp = 2 * linear(d, d, true);
        let head = |out| linear(d, d, true) + ln + linear(d, out, true);
        let encoder =
            2 * obs + linear(obs, d, true) + ln + self.enc_blocks as u64 * (self.enc_mixer.weights(d) + 2 * ln + mlp);
        let decoder = self.decoder.map_or(0, |dec| {
            let embed = match cfg.action {
                ActionKind::Discrete { n } => linear(n as u64 + 1, d, false),
                ActionKind::Continuous { dim } => linear(dim as u64, d, true),
            } + ln;
            embed + dec.blocks as u64 * (dec.self_mixer.weights(d) + dec.fusion.weights(d) + mlp + 3 * ln)
        });
        let value = match cfg.value {
            ValueMode::Mat => head(1),
            _ => linear(2 * d, d, true) + ln + linear(d, 1, true),
        };
        encoder + decoder + head(out) + value + std
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_decoder_architectures_take_appended_token_values() {
        for arch in Arch::ALL {
            let net = Network::of(arch, 2);
            for value in [crate::ValueMode::Srsv, crate::ValueMode::SrsvPrefix, crate::ValueMode::Mat] {
                let ok = arch.check_value(value).is_ok();
                assert_eq!(ok, net.autoregressive() || value == crate::ValueMode::Mat, "{arch:?} {value:?}");
            }
        }
        assert_eq!(Network::of(Arch::Dec, 3).enc_blocks, 0);
        assert!(Network::of(Arch::Transformer, 1).attention_weights());
        assert!(!Network::of(Arch::Gnn, 1).attention_weights());
    }

    #[test]
    fn the_weight_count_is_the_models() {
        use burn::module::Module;
        let device = burn::prelude::Device::flex();
        for arch in Arch::ALL {
            for value in [crate::ValueMode::Srsv, crate::ValueMode::SrsvPrefix, crate::ValueMode::Mat] {
                if arch.check_value(value).is_err() {
                    continue;
                }
                for action in [crate::ActionKind::Discrete { n: 5 }, crate::ActionKind::Continuous { dim: 3 }] {
                    let mut cfg = crate::SrsvConfig::new(11, action);
                    (cfg.arch, cfg.value, cfg.n_block, cfg.n_embd, cfg.n_head) = (arch, value, 2, 16, 2);
                    let net = crate::SrsvNet::new(&cfg, 0, &device).unwrap();
                    let want = net.num_params() as u64;
                    assert_eq!(Network::of(arch, 2).weights(&cfg), want, "{arch:?} {value:?} {action:?}");
                }
            }
        }
    }
}
