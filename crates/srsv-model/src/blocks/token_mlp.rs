//! The token-wise MLP `Linear(d -> d) -> GELU -> Linear(d -> d)` as a mixing slot (SrSv-mlp):
//! the same module as a block's MLP ([`crate::layers::Mlp`]), MAT's gains sqrt 2 and 0.01. It
//! mixes nothing across agents, so token i sees only o_i and the previous action a^{i-1}.
//!
//! The fused forward/backward here are for the slot; the decode step is two linears.

use crate::flat::LinL;
use crate::fused::{gelu_bwd, gelu_fwd, lin_bwd, lin_bwd_into, lin_fwd};
pub use crate::layers::Mlp as TokenMlp;

/// Flat slots of a [`TokenMlp`].
#[derive(Clone, Debug)]
pub struct TokenMlpL {
    /// First layer.
    pub fc1: LinL,
    /// Second layer.
    pub fc2: LinL,
}

/// What the backward needs: the pre-activation and the activation `[m * d]`.
pub struct TokenMlpTape {
    z: Vec<f32>,
    g: Vec<f32>,
}

/// `x` `[m * d]` -> `[m * d]`.
pub fn fused_fwd(w: &[f32], l: &TokenMlpL, m: usize, x: &[f32]) -> (Vec<f32>, TokenMlpTape) {
    let z = lin_fwd(w, &l.fc1, m, x);
    let g = gelu_fwd(&z);
    (lin_fwd(w, &l.fc2, m, &g), TokenMlpTape { z, g })
}

/// Accumulates the weight gradients into `g` and `dx` into `dx_acc`.
#[allow(clippy::too_many_arguments)]
pub fn fused_bwd(
    w: &[f32],
    g: &mut [f32],
    l: &TokenMlpL,
    m: usize,
    x: &[f32],
    t: &TokenMlpTape,
    dout: &[f32],
    dx_acc: &mut [f32],
) {
    let dg = lin_bwd(w, g, &l.fc2, m, &t.g, dout, true).expect("dx");
    let dz = gelu_bwd(&t.z, &dg);
    lin_bwd_into(w, g, &l.fc1, m, x, &dz, dx_acc);
}
