//! Multi-head attention that also returns its head-averaged weights.
//!
//! One module for every attention of the network. Queries may be projected separately
//! ([`Attention::project_query`]) so that the decoder's cross-attention projects each agent's
//! ô once and gathers the rows its tokens need.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::softmax;

use crate::init::{GAIN_DEFAULT, Init};
use crate::layers::lin3;

/// Value written into hidden scores before the softmax.
const MASKED: f32 = -1e9;

/// Scaled dot-product attention with `n_head` heads and separate q/k/v/out projections.
#[derive(Module, Debug)]
pub struct Attention {
    /// Query projection.
    pub query: Linear,
    /// Key projection.
    pub key: Linear,
    /// Value projection.
    pub value: Linear,
    /// Output projection.
    pub out: Linear,
    /// Number of heads.
    #[module(skip)]
    pub n_head: usize,
}

impl Attention {
    /// MAT's attention: all four projections orthogonal with gain 0.01, zero biases.
    pub fn new(init: &mut Init, d: usize, n_head: usize) -> Self {
        Attention {
            query: init.linear(d, d, GAIN_DEFAULT, true),
            key: init.linear(d, d, GAIN_DEFAULT, true),
            value: init.linear(d, d, GAIN_DEFAULT, true),
            out: init.linear(d, d, GAIN_DEFAULT, true),
            n_head,
        }
    }

    /// The query projection of `x`, `[B, L, d] -> [B, L, d]`.
    pub fn project_query(&self, x: Tensor<3>) -> Tensor<3> {
        lin3(&self.query, x)
    }

    /// Attention of projected queries `q` `[B, Lq, d]` over `kv` `[B, Lk, d]`.
    ///
    /// `hidden` `[Lq, Lk]` marks the key positions each query must not see (`true` = hidden;
    /// every row must keep at least one key). Returns the output `[B, Lq, d]` and, if asked, the
    /// weights averaged over heads `[B, Lq, Lk]`.
    pub fn attend(
        &self,
        q: Tensor<3>,
        kv: Tensor<3>,
        hidden: Option<&Tensor<2, Bool>>,
        want_weights: bool,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        let [b, lq, d] = q.dims();
        let lk = kv.dims()[1];
        let h = self.n_head;
        let dh = d / h;
        let scale = 1.0 / (dh as f32).sqrt();
        let k = lin3(&self.key, kv.clone());
        let v = lin3(&self.value, kv);
        if h == 1 {
            let mut scores = q.matmul(k.swap_dims(1, 2)).mul_scalar(scale);
            if let Some(m) = hidden {
                scores = scores.mask_fill(m.clone().unsqueeze::<3>().expand([b, lq, lk]), MASKED);
            }
            let w = softmax(scores, 2);
            let ctx = w.clone().matmul(v);
            (lin3(&self.out, ctx), want_weights.then_some(w))
        } else {
            let split = |x: Tensor<3>, l: usize| x.reshape([b, l, h, dh]).swap_dims(1, 2);
            let (q4, k4, v4) = (split(q, lq), split(k, lk), split(v, lk));
            let mut scores = q4.matmul(k4.swap_dims(2, 3)).mul_scalar(scale);
            if let Some(m) = hidden {
                scores = scores.mask_fill(m.clone().unsqueeze::<4>().expand([b, h, lq, lk]), MASKED);
            }
            let w = softmax(scores, 3);
            let ctx = w.clone().matmul(v4).swap_dims(1, 2).reshape([b, lq, d]);
            let weights = want_weights.then(|| w.mean_dim(1).squeeze_dim::<3>(1));
            (lin3(&self.out, ctx), weights)
        }
    }

    /// Self- or cross-attention with the query projection included.
    pub fn forward(
        &self,
        q_src: Tensor<3>,
        kv: Tensor<3>,
        hidden: Option<&Tensor<2, Bool>>,
        want_weights: bool,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        self.attend(self.project_query(q_src), kv, hidden, want_weights)
    }
}
