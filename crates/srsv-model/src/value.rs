//! Value heads: MAT's per-token head on ô, and SrSv's shared individual value MLP f_theta.

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::gelu;

use crate::blocks::head::Head;
use crate::init::{GAIN_ACT, GAIN_DEFAULT, Init};
use crate::layers::lin3;

/// MAT's value head: `Linear -> GELU -> LN -> Linear(d -> 1)` on ô^i (normalised values).
#[derive(Module, Debug)]
pub struct MatValueHead {
    /// The head.
    pub head: Head,
}

impl MatValueHead {
    /// A head on `d` features.
    pub fn new(init: &mut Init, d: usize) -> Self {
        MatValueHead { head: Head::new(init, d, 1) }
    }

    /// `[B, n, d] -> [B, n]`.
    pub fn forward(&self, rep: Tensor<3>) -> Tensor<2> {
        self.head.forward(rep).squeeze_dim::<2>(2)
    }
}

/// The individual value `f_j = f_theta([ô^j ; h_j])`, shared by all agents:
/// `Linear(2d -> d) -> GELU -> LN -> Linear(d -> 1)`.
///
/// The first layer is stored as its two halves, `W_o ô + W_h h + b`, so the ô half is computed
/// once per agent and gathered for every token that queries that agent.
#[derive(Module, Debug)]
pub struct ValueMlp {
    /// ô half of the first layer (with the bias).
    pub fc_obs: Linear,
    /// h half of the first layer (no bias).
    pub fc_emb: Linear,
    /// Norm.
    pub ln: LayerNorm,
    /// Output layer.
    pub fc_out: Linear,
}

impl ValueMlp {
    /// An MLP on `[ô; h]` of width `2d`.
    pub fn new(init: &mut Init, d: usize) -> Self {
        // One orthogonal [2d, d] matrix split in halves (the same init as the concatenation).
        let full = init.linear(2 * d, d, GAIN_ACT, true);
        let w: Vec<f32> = full.weight.val().into_data().try_to_vec::<f32>().expect("f32 weights");
        let device = init.device().clone();
        let half = |rows: std::ops::Range<usize>| {
            let data = TensorData::new(w[rows.start * d..rows.end * d].to_vec(), [rows.len(), d]);
            burn::module::Param::from_tensor(Tensor::<2>::from_data(data, &device))
        };
        let fc_obs = Linear { weight: half(0..d), bias: full.bias };
        let fc_emb = Linear { weight: half(d..2 * d), bias: None };
        ValueMlp { fc_obs, fc_emb, ln: init.layer_norm(d), fc_out: init.linear(d, 1, GAIN_DEFAULT, true) }
    }

    /// The ô half for every agent, `[B, n, d] -> [B, n, d]`.
    pub fn obs_part(&self, rep: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc_obs, rep)
    }

    /// `f` for tokens with gathered ô halves `obs_part` `[B, L, d]` and embeddings `h` `[B, L, d]`:
    /// `[B, L]`.
    pub fn forward(&self, obs_part: Tensor<3>, h: Tensor<3>) -> Tensor<2> {
        let x = self.ln.forward(gelu(obs_part + lin3(&self.fc_emb, h)));
        lin3(&self.fc_out, x).squeeze_dim::<2>(2)
    }
}
