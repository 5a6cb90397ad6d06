//! Observation embedding and the post-LN encoder (MAT's, without a value head for SrSv), with
//! the self-mixing slot of [`crate::arch::Mixer`].

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::arch::Mixer;
use crate::blocks::attention::Attention;
use crate::blocks::mean_agg::MeanAgg;
use crate::init::{GAIN_ACT, Init};
use crate::layers::{Mlp, lin3};

/// A self-mixing slot's block (exactly one of a block's `Option` slots is set).
#[derive(Clone, Copy, Debug)]
pub enum MixerRef<'a> {
    /// Attention.
    Attention(&'a Attention),
    /// Token-wise MLP.
    Mlp(&'a Mlp),
    /// Mean aggregation.
    Mean(&'a MeanAgg),
}

/// The set slot of three options.
pub fn mixer_of<'a>(a: &'a Option<Attention>, m: &'a Option<Mlp>, g: &'a Option<MeanAgg>) -> MixerRef<'a> {
    match (a, m, g) {
        (Some(a), None, None) => MixerRef::Attention(a),
        (None, Some(m), None) => MixerRef::Mlp(m),
        (None, None, Some(g)) => MixerRef::Mean(g),
        _ => unreachable!("a mixing slot holds exactly one block"),
    }
}

/// Draws the block of a self-mixing slot.
pub fn new_mixer(
    init: &mut Init,
    mixer: Mixer,
    d: usize,
    n_head: usize,
) -> (Option<Attention>, Option<Mlp>, Option<MeanAgg>) {
    match mixer {
        Mixer::Attention => (Some(Attention::new(init, d, n_head)), None, None),
        Mixer::Mlp => (None, Some(Mlp::new(init, d)), None),
        Mixer::Mean => (None, None, Some(MeanAgg::new(init, d))),
    }
}

/// `x = LN(x + mix(x))`, `x = LN(x + MLP(x))`, over all agents (the complete graph).
///
/// The slot `mix` is self-attention (transformer; field `attn`, the name older files use), a
/// token-wise MLP (`mix_mlp`) or a mean aggregation (`mix_mean`).
#[derive(Module, Debug)]
pub struct EncoderBlock {
    /// Self-attention over all agents.
    pub attn: Option<Attention>,
    /// Token-wise MLP in the attention slot (SrSv-mlp).
    pub mix_mlp: Option<Mlp>,
    /// Mean aggregation over all agents in the attention slot (SrSv-gnn).
    pub mix_mean: Option<MeanAgg>,
    /// Norm after attention.
    pub ln1: LayerNorm,
    /// MLP.
    pub mlp: Mlp,
    /// Norm after the MLP.
    pub ln2: LayerNorm,
}

impl EncoderBlock {
    /// A block of width `d` with `mixer` in its slot.
    pub fn new(init: &mut Init, d: usize, n_head: usize, mixer: Mixer) -> Self {
        let (attn, mix_mlp, mix_mean) = new_mixer(init, mixer, d, n_head);
        EncoderBlock {
            attn,
            mix_mlp,
            mix_mean,
            ln1: init.layer_norm(d),
            mlp: Mlp::new(init, d),
            ln2: init.layer_norm(d),
        }
    }

    /// The slot's block.
    pub fn mixer(&self) -> MixerRef<'_> {
        mixer_of(&self.attn, &self.mix_mlp, &self.mix_mean)
    }

    /// `[B, n, d] -> [B, n, d]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let a = match self.mixer() {
            MixerRef::Attention(a) => a.forward(x.clone(), x.clone(), None, false).0,
            MixerRef::Mlp(m) => m.forward(x.clone()),
            MixerRef::Mean(g) => g.forward_complete(x.clone()),
        };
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
    /// An encoder of `n_block` blocks (0: each observation embedded alone) with `mixer` slots.
    pub fn new(init: &mut Init, obs_dim: usize, d: usize, n_block: usize, n_head: usize, mixer: Mixer) -> Self {
        Encoder {
            obs_ln: init.layer_norm(obs_dim),
            obs_fc: init.linear(obs_dim, d, GAIN_ACT, true),
            emb_ln: init.layer_norm(d),
            blocks: (0..n_block).map(|_| EncoderBlock::new(init, d, n_head, mixer)).collect(),
        }
    }

    /// Observations `[B, n, obs_dim]` to representations ô `[B, n, d]`.
    pub fn forward(&self, obs: Tensor<3>) -> Tensor<3> {
        let x = self.emb_ln.forward(gelu(lin3(&self.obs_fc, self.obs_ln.forward(obs))));
        self.blocks.iter().fold(x, |x, b| b.forward(x))
    }
}
