//! Action embedding and the post-LN decoder with MAT's swapped cross-attention.

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::arch::{DecoderSpec, Fusion};
use crate::blocks::attention::Attention;
use crate::blocks::fusion_mlp::FusionMlp;
use crate::blocks::mean_agg::MeanAgg;
use crate::config::ActionKind;
use crate::encoder::{MixerRef, mixer_of, new_mixer};
use crate::init::{GAIN_ACT, Init};
use crate::layers::{Mlp, lin3};

/// A fusion slot's block.
#[derive(Clone, Copy, Debug)]
pub enum FusionRef<'a> {
    /// Cross-attention (query ô, keys/values the stream).
    Attention(&'a Attention),
    /// `MLP_f([x ; ô])`.
    Mlp(&'a FusionMlp),
    /// Mean aggregation with query ô.
    Mean(&'a MeanAgg),
}

/// `x = LN(x + self_mix(x))`; `x = LN(ô + fuse(q = ô, kv = x))`; `x = LN(x + MLP(x))`.
///
/// The transformer's slots are `self_attn` (causal) and `cross_attn` (MAT's swapped
/// cross-attention), the names older files use; SrSv-mlp and SrSv-gnn fill them with the
/// blocks of [`crate::blocks`].
#[derive(Module, Debug)]
pub struct DecoderBlock {
    /// Masked self-attention over the action stream.
    pub self_attn: Option<Attention>,
    /// Token-wise MLP in the self slot (SrSv-mlp).
    pub self_mlp: Option<Mlp>,
    /// Causal mean aggregation in the self slot (SrSv-gnn).
    pub self_mean: Option<MeanAgg>,
    /// Norm after it.
    pub ln1: LayerNorm,
    /// Masked attention with the encoder output as query and residual (MAT's deliberate swap).
    pub cross_attn: Option<Attention>,
    /// `MLP_f([x ; ô])` in the fusion slot (SrSv-mlp).
    pub fusion_mlp: Option<FusionMlp>,
    /// Causal mean aggregation with query ô in the fusion slot (SrSv-gnn).
    pub fusion_mean: Option<MeanAgg>,
    /// Norm after it.
    pub ln2: LayerNorm,
    /// MLP.
    pub mlp: Mlp,
    /// Norm after the MLP.
    pub ln3: LayerNorm,
}

impl DecoderBlock {
    /// A block of width `d` with the slots of `spec`.
    pub fn new(init: &mut Init, d: usize, n_head: usize, spec: &DecoderSpec) -> Self {
        let (self_attn, self_mlp, self_mean) = new_mixer(init, spec.self_mixer, d, n_head);
        let ln1 = init.layer_norm(d);
        let (cross_attn, fusion_mlp, fusion_mean) = match spec.fusion {
            Fusion::Attention => (Some(Attention::new(init, d, n_head)), None, None),
            Fusion::Mlp => (None, Some(FusionMlp::new(init, d)), None),
            Fusion::Mean => (None, None, Some(MeanAgg::new(init, d))),
        };
        DecoderBlock {
            self_attn,
            self_mlp,
            self_mean,
            ln1,
            cross_attn,
            fusion_mlp,
            fusion_mean,
            ln2: init.layer_norm(d),
            mlp: Mlp::new(init, d),
            ln3: init.layer_norm(d),
        }
    }

    /// The self slot's block.
    pub fn self_mixer(&self) -> MixerRef<'_> {
        mixer_of(&self.self_attn, &self.self_mlp, &self.self_mean)
    }

    /// The fusion slot's block.
    pub fn fusion(&self) -> FusionRef<'_> {
        match (&self.cross_attn, &self.fusion_mlp, &self.fusion_mean) {
            (Some(a), None, None) => FusionRef::Attention(a),
            (None, Some(m), None) => FusionRef::Mlp(m),
            (None, None, Some(g)) => FusionRef::Mean(g),
            _ => unreachable!("a fusion slot holds exactly one block"),
        }
    }

    /// The per-agent query part of the fusion slot, `ô` `[B, n, d] -> [B, n, d]` (gathered per
    /// token by the caller): the attention's query projection, the MLP's ô half, or ô itself.
    pub fn fusion_query(&self, rep: Tensor<3>) -> Tensor<3> {
        match self.fusion() {
            FusionRef::Attention(a) => a.project_query(rep),
            FusionRef::Mlp(m) => m.project_query(rep),
            FusionRef::Mean(_) => rep,
        }
    }

    /// One block over `L` tokens.
    ///
    /// - `x`: action stream `[B, L, d]`;
    /// - `rep_q`: each token's query agent ô `[B, L, d]` (the residual of the fusion slot);
    /// - `q_part`: the gathered [`Self::fusion_query`] `[B, L, d]`;
    /// - `hidden`: `[L, L]` visibility mask (`true` = hidden), `uniform` its uniform weights.
    ///
    /// Returns the new stream `[B, L, d]` and, if asked and the fusion slot is attention, its
    /// head-averaged weights `[B, L, L]`.
    pub fn forward(
        &self,
        x: Tensor<3>,
        rep_q: Tensor<3>,
        q_part: Tensor<3>,
        hidden: &Tensor<2, Bool>,
        uniform: &Tensor<2>,
        want_weights: bool,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        let a = match self.self_mixer() {
            MixerRef::Attention(a) => a.forward(x.clone(), x.clone(), Some(hidden), false).0,
            MixerRef::Mlp(m) => m.forward(x.clone()),
            MixerRef::Mean(g) => g.forward_masked(x.clone(), x.clone(), uniform),
        };
        let x = self.ln1.forward(x + a);
        let (c, w) = match self.fusion() {
            FusionRef::Attention(a) => a.attend(q_part, x, Some(hidden), want_weights),
            FusionRef::Mlp(m) => (m.forward(x, q_part), None),
            FusionRef::Mean(g) => (g.forward_masked(q_part, x, uniform), None),
        };
        let x = self.ln2.forward(rep_q + c);
        (self.ln3.forward(x.clone() + self.mlp.forward(x)), w)
    }
}

/// Embeds the shifted actions: discrete one-hot of width |A|+1 (channel 0 = start) through a
/// bias-free Linear, or the previous raw continuous action (zeros for the start) through a
/// Linear; then GELU and LayerNorm.
#[derive(Module, Debug)]
pub struct ActionEmbed {
    /// `[|A|+1, d]` without bias (discrete) or `[D_a, d]` with bias (continuous).
    pub fc: Linear,
    /// Norm of the embedding.
    pub ln: LayerNorm,
}

impl ActionEmbed {
    /// MAT's action encoder (gain sqrt 2).
    pub fn new(init: &mut Init, action: ActionKind, d: usize) -> Self {
        let fc = match action {
            ActionKind::Discrete { n } => init.linear(n + 1, d, GAIN_ACT, false),
            ActionKind::Continuous { dim } => init.linear(dim, d, GAIN_ACT, true),
        };
        ActionEmbed { fc, ln: init.layer_norm(d) }
    }

    /// Discrete tokens: `[B, L]` indices into the one-hot (0 = start, a + 1 = action a).
    ///
    /// A one-hot times a bias-free weight is a row lookup: `select` on the weight.
    pub fn forward_discrete(&self, idx: Tensor<2, Int>) -> Tensor<3> {
        let [b, l] = idx.dims();
        let w = self.fc.weight.val();
        let d = w.dims()[1];
        let e = w.select(0, idx.reshape([b * l])).reshape([b, l, d]);
        self.ln.forward(gelu(e))
    }

    /// Continuous tokens: `[B, L, D_a]` raw previous actions (zeros for the start).
    pub fn forward_continuous(&self, a: Tensor<3>) -> Tensor<3> {
        self.ln.forward(gelu(lin3(&self.fc, a)))
    }
}
