//! SrSv-mlp's fusion slot: `MLP_f([x ; ô]) = Linear(d -> d)(GELU(Linear(2d -> d)([x ; ô])))`,
//! read with the query agent's ô as residual, `LN(ô + MLP_f([x ; ô]))`.
//!
//! The first layer is stored as its two halves, `W_x x + W_q ô + b`, so the ô half is computed
//! once per agent and gathered for every token that queries that agent (as the cross-attention
//! projects its queries once).

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::flat::LinL;
use crate::fused::{gelu_bwd, gelu_fwd, lin_bwd, lin_bwd_into, lin_fwd};
use crate::init::{GAIN_ACT, GAIN_DEFAULT, Init};
use crate::layers::lin3;

/// The fusion MLP.
#[derive(Module, Debug)]
pub struct FusionMlp {
    /// Action-stream half of the first layer (with the bias).
    pub fc_x: Linear,
    /// ô half of the first layer (no bias).
    pub fc_q: Linear,
    /// Second layer.
    pub fc2: Linear,
}

impl FusionMlp {
    /// One orthogonal `[2d, d]` first layer (gain sqrt 2) split in halves, second layer gain 0.01.
    pub fn new(init: &mut Init, d: usize) -> Self {
        let (fc_x, fc_q) = init.split_linear(d, d, d, GAIN_ACT);
        FusionMlp { fc_x, fc_q, fc2: init.linear(d, d, GAIN_DEFAULT, true) }
    }

    /// The ô half for every agent, `[B, n, d] -> [B, n, d]`.
    pub fn project_query(&self, rep: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc_q, rep)
    }

    /// `x` `[B, L, d]` with the gathered ô halves `q_part` `[B, L, d]`: `[B, L, d]`.
    pub fn forward(&self, x: Tensor<3>, q_part: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc2, gelu(lin3(&self.fc_x, x) + q_part))
    }
}

/// Flat slots of a [`FusionMlp`].
#[derive(Clone, Debug)]
pub struct FusionMlpL {
    /// Stream half (bias).
    pub fc_x: LinL,
    /// ô half.
    pub fc_q: LinL,
    /// Second layer.
    pub fc2: LinL,
}

/// What the backward needs.
pub struct FusionMlpTape {
    z: Vec<f32>,
    g: Vec<f32>,
}

/// `x` `[m * d]` and the gathered ô halves `qg` `[m * d]` -> `[m * d]`.
pub fn fused_fwd(w: &[f32], l: &FusionMlpL, m: usize, x: &[f32], qg: &[f32]) -> (Vec<f32>, FusionMlpTape) {
    let mut z = lin_fwd(w, &l.fc_x, m, x);
    crate::fused::add_into(&mut z, qg);
    let g = gelu_fwd(&z);
    (lin_fwd(w, &l.fc2, m, &g), FusionMlpTape { z, g })
}

/// Accumulates the weight gradients of `fc_x`, `fc2` into `g` and `dx` into `dx_acc`; returns
/// the gradient of the gathered ô halves (the caller scatters it and runs `fc_q`'s backward).
#[allow(clippy::too_many_arguments)]
pub fn fused_bwd(
    w: &[f32],
    g: &mut [f32],
    l: &FusionMlpL,
    m: usize,
    x: &[f32],
    t: &FusionMlpTape,
    dout: &[f32],
    dx_acc: &mut [f32],
) -> Vec<f32> {
    let dg = lin_bwd(w, g, &l.fc2, m, &t.g, dout, true).expect("dx");
    let dz = gelu_bwd(&t.z, &dg);
    lin_bwd_into(w, g, &l.fc_x, m, x, &dz, dx_acc);
    dz
}
