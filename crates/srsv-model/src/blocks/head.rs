//! MAT's head, `Linear(d -> d) -> GELU -> LayerNorm -> Linear(d -> out)` (the policy head and
//! MAT's value head): its Burn module, its fused forward and backward, and its decode step, on
//! one flat layout ([`HeadL`]).

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::init::{GAIN_ACT, GAIN_DEFAULT, Init};
use crate::kernels::gelu_all;
use crate::layers::lin3;
use crate::prim::{LinL, LnL, LnTape, gelu_bwd, gelu_fwd, lin_apply, lin_bwd, lin_fwd, ln_apply, ln_bwd, ln_fwd};

/// `Linear(d -> d) -> GELU -> LayerNorm -> Linear(d -> out)`, MAT's head shape.
#[derive(Module, Debug)]
pub struct Head {
    /// Hidden layer (gain sqrt 2).
    pub fc1: Linear,
    /// Norm.
    pub ln: LayerNorm,
    /// Output layer (gain 0.01).
    pub fc2: Linear,
}

impl Head {
    /// A head from `d` features to `out`.
    pub fn new(init: &mut Init, d: usize, out: usize) -> Self {
        Head {
            fc1: init.linear(d, d, GAIN_ACT, true),
            ln: init.layer_norm(d),
            fc2: init.linear(d, out, GAIN_DEFAULT, true),
        }
    }

    /// `[B, L, d] -> [B, L, out]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc2, self.ln.forward(gelu(lin3(&self.fc1, x))))
    }
}

/// Flat slots of a [`Head`].
#[derive(Clone, Debug)]
pub struct HeadL {
    /// Hidden layer.
    pub fc1: LinL,
    /// Norm.
    pub ln: LnL,
    /// Output layer.
    pub fc2: LinL,
}

/// What the backward needs.
pub(crate) struct HeadTape {
    z1: Vec<f32>,
    ln: LnTape,
    y: Vec<f32>,
}

/// The head over `m` rows of `x` `[m, d]`.
pub(crate) fn fused_fwd(w: &[f32], hl: &HeadL, m: usize, x: &[f32]) -> (Vec<f32>, HeadTape) {
    let d = hl.fc1.d_out;
    let z1 = lin_fwd(w, &hl.fc1, m, x);
    let g1 = gelu_fwd(&z1);
    let (y, ln) = ln_fwd(w, &hl.ln, d, &g1);
    let out = lin_fwd(w, &hl.fc2, m, &y);
    (out, HeadTape { z1, ln, y })
}

/// Backward of [`fused_fwd`]: accumulates the weight gradients into `g`, returns dx.
pub(crate) fn fused_bwd(
    w: &[f32],
    g: &mut [f32],
    hl: &HeadL,
    m: usize,
    x: &[f32],
    t: &HeadTape,
    dout: &[f32],
) -> Vec<f32> {
    let d = hl.fc1.d_out;
    let dy = lin_bwd(w, g, &hl.fc2, m, &t.y, dout, true).expect("dx");
    let dg1 = ln_bwd(w, g, &hl.ln, d, &t.ln, &dy);
    let dz1 = gelu_bwd(&t.z1, &dg1);
    lin_bwd(w, g, &hl.fc1, m, x, &dz1, true).expect("dx")
}

/// The decode path's head over `m` rows (its linear and LayerNorm order, [`lin_apply`]).
pub(crate) fn decode(w: &[f32], h: &HeadL, m: usize, x: &[f32]) -> Vec<f32> {
    let mut z = lin_apply(w, &h.fc1, m, x);
    gelu_all(&mut z);
    ln_apply(w, &h.ln, &mut z);
    lin_apply(w, &h.fc2, m, &z)
}
