//! Action embedding and the post-LN decoder with MAT's swapped cross-attention.

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::attention::Attention;
use crate::config::ActionKind;
use crate::init::{GAIN_ACT, Init};
use crate::layers::{Mlp, lin3};

/// `x = LN(x + CausalSelfAttn(x))`; `x = LN(ô + CausalAttn(q = ô, kv = x))`; `x = LN(x + MLP(x))`.
#[derive(Module, Debug)]
pub struct DecoderBlock {
    /// Masked self-attention over the action stream.
    pub self_attn: Attention,
    /// Norm after it.
    pub ln1: LayerNorm,
    /// Masked attention with the encoder output as query and residual (MAT's deliberate swap).
    pub cross_attn: Attention,
    /// Norm after it.
    pub ln2: LayerNorm,
    /// MLP.
    pub mlp: Mlp,
    /// Norm after the MLP.
    pub ln3: LayerNorm,
}

impl DecoderBlock {
    /// A block of width `d`.
    pub fn new(init: &mut Init, d: usize, n_head: usize) -> Self {
        DecoderBlock {
            self_attn: Attention::new(init, d, n_head),
            ln1: init.layer_norm(d),
            cross_attn: Attention::new(init, d, n_head),
            ln2: init.layer_norm(d),
            mlp: Mlp::new(init, d),
            ln3: init.layer_norm(d),
        }
    }

    /// One block over `L` tokens.
    ///
    /// - `x`: action stream `[B, L, d]`;
    /// - `rep_q`: each token's query agent ô `[B, L, d]` (the residual of the second attention);
    /// - `hidden`: `[L, L]` visibility mask (`true` = hidden).
    ///
    /// Returns the new stream `[B, L, d]` and, if asked, the second attention's head-averaged
    /// weights `[B, L, L]`.
    pub fn forward(
        &self,
        x: Tensor<3>,
        rep_q: Tensor<3>,
        q_cross: Tensor<3>,
        hidden: &Tensor<2, Bool>,
        want_weights: bool,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        let (a, _) = self.self_attn.forward(x.clone(), x.clone(), Some(hidden), false);
        let x = self.ln1.forward(x + a);
        let (c, w) = self.cross_attn.attend(q_cross, x, Some(hidden), want_weights);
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
