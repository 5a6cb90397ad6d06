//! Small building blocks shared by the encoder, decoder and heads.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::init::{GAIN_ACT, GAIN_DEFAULT, Init};

/// Applies `l` to the last axis of a 3-D tensor through a 2-D reshape.
///
/// Burn's `Linear` on a 3-D input is about 4x slower in backward than on `[B*L, d]`.
pub fn lin3(l: &Linear, x: Tensor<3>) -> Tensor<3> {
    let [b, t, d] = x.dims();
    let y = l.forward(x.reshape([b * t, d]));
    let out = y.dims()[1];
    y.reshape([b, t, out])
}

/// `Linear(d -> d) -> GELU -> Linear(d -> d)`, the 1·d-wide MLP of MAT's blocks.
#[derive(Module, Debug)]
pub struct Mlp {
    /// First layer (gain sqrt 2).
    pub fc1: Linear,
    /// Second layer (gain 0.01).
    pub fc2: Linear,
}

impl Mlp {
    /// MAT's block MLP.
    pub fn new(init: &mut Init, d: usize) -> Self {
        Mlp { fc1: init.linear(d, d, GAIN_ACT, true), fc2: init.linear(d, d, GAIN_DEFAULT, true) }
    }

    /// `[B, L, d] -> [B, L, d]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc2, gelu(lin3(&self.fc1, x)))
    }
}
