//! Observation embedding and the post-LN encoder (MAT's, without a value head for SrSv).

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::attention::Attention;
use crate::init::{GAIN_ACT, Init};
use crate::layers::{Mlp, lin3};

/// `x = LN(x + SelfAttn(x))`, `x = LN(x + MLP(x))`, unmasked.
#[derive(Module, Debug)]
pub struct EncoderBlock {
    /// Self-attention over all agents.
    pub attn: Attention,
    /// Norm after attention.
    pub ln1: LayerNorm,
    /// MLP.
    pub mlp: Mlp,
    /// Norm after the MLP.
    pub ln2: LayerNorm,
}

impl EncoderBlock {
    /// A block of width `d`.
    pub fn new(init: &mut Init, d: usize, n_head: usize) -> Self {
        EncoderBlock {
            attn: Attention::new(init, d, n_head),
            ln1: init.layer_norm(d),
            mlp: Mlp::new(init, d),
            ln2: init.layer_norm(d),
        }
    }

    /// `[B, n, d] -> [B, n, d]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let (a, _) = self.attn.forward(x.clone(), x.clone(), None, false);
        let x = self.ln1.forward(x + a);
        self.ln2.forward(x.clone() + self.mlp.forward(x))
    }
}

/// `ô = Blocks(LN(GELU(Linear(LN(obs)))))`.
#[derive(Module, Debug)]
pub struct Encoder {
    /// Norm of the raw observation.
    pub obs_ln: LayerNorm,
    /// Observation embedding (gain sqrt 2).
    pub obs_fc: Linear,
    /// Norm of the embedding.
    pub emb_ln: LayerNorm,
    /// Blocks.
    pub blocks: Vec<EncoderBlock>,
}

impl Encoder {
    /// An encoder of `n_block` blocks.
    pub fn new(init: &mut Init, obs_dim: usize, d: usize, n_block: usize, n_head: usize) -> Self {
        Encoder {
            obs_ln: init.layer_norm(obs_dim),
            obs_fc: init.linear(obs_dim, d, GAIN_ACT, true),
            emb_ln: init.layer_norm(d),
            blocks: (0..n_block).map(|_| EncoderBlock::new(init, d, n_head)).collect(),
        }
    }

    /// Observations `[B, n, obs_dim]` to representations ô `[B, n, d]`.
    pub fn forward(&self, obs: Tensor<3>) -> Tensor<3> {
        let x = self.emb_ln.forward(gelu(lin3(&self.obs_fc, self.obs_ln.forward(obs))));
        self.blocks.iter().fold(x, |x, b| b.forward(x))
    }
}
