//! Multi-head attention, the block of every attention slot: its Burn module (the reference,
//! which also returns the head-averaged weights), its fused forward and backward over a token
//! tree's key blocks, and its decode steps (one query over a KV cache; every agent over every
//! agent), all reading one flat layout ([`AttnL`]).
//!
//! Queries may be projected separately ([`Attention::project_query`]) so that the decoder's
//! cross-attention projects each agent's ô once and gathers the rows its tokens need.

use burn::nn::Linear;
use burn::prelude::*;

use crate::init::{GAIN_DEFAULT, Init};
use crate::kernels::{self, View, axpy, dot, matmul};
use crate::layers::lin3;
use crate::prim::{LinL, lin_apply, lin_fwd};
use crate::tree::KeyBlocks;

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
            let w = burn::tensor::activation::softmax(scores, 2);
            let ctx = w.clone().matmul(v);
            (lin3(&self.out, ctx), want_weights.then_some(w))
        } else {
            let split = |x: Tensor<3>, l: usize| x.reshape([b, l, h, dh]).swap_dims(1, 2);
            let (q4, k4, v4) = (split(q, lq), split(k, lk), split(v, lk));
            let mut scores = q4.matmul(k4.swap_dims(2, 3)).mul_scalar(scale);
            if let Some(m) = hidden {
                scores = scores.mask_fill(m.clone().unsqueeze::<4>().expand([b, h, lq, lk]), MASKED);
            }
            let w = burn::tensor::activation::softmax(scores, 3);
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

/// Flat slots of an [`Attention`].
#[derive(Clone, Debug)]
pub struct AttnL {
    /// Query.
    pub q: LinL,
    /// Key.
    pub k: LinL,
    /// Value.
    pub v: LinL,
    /// Output.
    pub o: LinL,
}

// ---------------------------------------------------------------------------------------------
// The fused training pass.

/// Attention tape: softmax weights `[R, H, blocks]` in the layout of the [`KeyBlocks`].
pub(crate) struct AttnTape {
    pub(crate) p: Vec<f32>,
}

/// Per-row, per-head attention of `q` `[R*Lq, d]` over `k`, `v` `[R*Lk, d]`, computed only on
/// the key blocks `kb` (every visible key, a few hidden ones); returns the context `[R*Lq, d]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fused_fwd(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    r: usize,
    lq: usize,
    lk: usize,
    d: usize,
    h: usize,
    kb: &KeyBlocks,
) -> (Vec<f32>, AttnTape) {
    let dh = d / h;
    let scale = 1.0 / (dh as f32).sqrt();
    let mut ctx = vec![0.0; r * lq * d];
    let mut p = vec![0.0; r * h * kb.size];
    for row in 0..r {
        for hh in 0..h {
            let base = (row * h + hh) * kb.size;
            let (qo, ko) = (row * lq * d + hh * dh, row * lk * d + hh * dh);
            for blk in &kb.blocks {
                let (m, cols, a, nb) = (blk.q.len(), blk.cols(), blk.a_len, blk.b.len());
                let s = &mut p[base + blk.off..base + blk.off + m * cols];
                let qv = View { data: &q[qo + blk.q.start * d..], rs: d, cs: 1 };
                matmul(m, dh, a, qv, View { data: &k[ko..], rs: 1, cs: d }, s, cols, false);
                if nb > 0 {
                    let kbv = View { data: &k[ko + blk.b.start * d..], rs: 1, cs: d };
                    matmul(m, dh, nb, qv, kbv, &mut s[a..], cols, false);
                }
                for i in 0..m {
                    let (_, va, vb) = kb.of_token[blk.q.start + i];
                    let sr = &mut s[i * cols..(i + 1) * cols];
                    // Hidden columns get weight exactly 0; every row sees at least one key.
                    let vis = |c: usize| if c < a { c < va } else { c - a < vb };
                    let mut mx = f32::NEG_INFINITY;
                    for (c, x) in sr.iter_mut().enumerate() {
                        if vis(c) {
                            *x *= scale;
                            mx = mx.max(*x);
                        }
                    }
                    // exp of every column at once (f32::exp's bits), then hidden ones zeroed: the
                    // sum adds the same terms in the same order (a hidden column adds +0).
                    sr.iter_mut().for_each(|x| *x -= mx);
                    kernels::exp_in_place(sr);
                    let mut z = 0.0;
                    for (c, x) in sr.iter_mut().enumerate() {
                        if !vis(c) {
                            *x = 0.0;
                        }
                        z += *x;
                    }
                    let iz = 1.0 / z;
                    sr.iter_mut().for_each(|x| *x *= iz);
                }
                let s = &*s;
                let co = qo + blk.q.start * d;
                matmul(m, a, dh, View::rows(s, cols), View { data: &v[ko..], rs: d, cs: 1 }, &mut ctx[co..], d, false);
                if nb > 0 {
                    let vb = View { data: &v[ko + blk.b.start * d..], rs: d, cs: 1 };
                    matmul(m, nb, dh, View { data: &s[a..], rs: cols, cs: 1 }, vb, &mut ctx[co..], d, true);
                }
            }
        }
    }
    (ctx, AttnTape { p })
}

/// Backward of [`fused_fwd`]: `(dq, dk, dv)`. `dw_mean` `[R, kb.size]` is an extra gradient on
/// the head-averaged weights (the SrSv value reads them).
#[allow(clippy::too_many_arguments)]
pub(crate) fn fused_bwd(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    t: &AttnTape,
    dctx: &[f32],
    dw_mean: Option<&[f32]>,
    r: usize,
    lq: usize,
    lk: usize,
    d: usize,
    h: usize,
    kb: &KeyBlocks,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let dh = d / h;
    let scale = 1.0 / (dh as f32).sqrt();
    let mut dq = vec![0.0; r * lq * d];
    let mut dk = vec![0.0; r * lk * d];
    let mut dv = vec![0.0; r * lk * d];
    let biggest = kb.blocks.iter().map(|b| b.q.len() * b.cols()).max().unwrap_or(0);
    let mut dp = vec![0.0; biggest];
    let inv_h = 1.0 / h as f32;
    for row in 0..r {
        for hh in 0..h {
            let base = (row * h + hh) * kb.size;
            let (qo, ko) = (row * lq * d + hh * dh, row * lk * d + hh * dh);
            for blk in &kb.blocks {
                let (m, cols, a, nb) = (blk.q.len(), blk.cols(), blk.a_len, blk.b.len());
                let p = &t.p[base + blk.off..base + blk.off + m * cols];
                let (qb, kbo) = (qo + blk.q.start * d, ko + blk.b.start * d);
                let own = nb > 0;
                let dc = View { data: &dctx[qb..], rs: d, cs: 1 };
                // dV += P^T dCtx.
                matmul(a, m, dh, View::transposed(p, cols), dc, &mut dv[ko..], d, true);
                if own {
                    matmul(nb, m, dh, View { data: &p[a..], rs: 1, cs: cols }, dc, &mut dv[kbo..], d, true);
                }
                // dP = dCtx V^T (+ the weights' own gradient).
                let dpb = &mut dp[..m * cols];
                matmul(m, dh, a, dc, View { data: &v[ko..], rs: 1, cs: d }, dpb, cols, false);
                if own {
                    matmul(m, dh, nb, dc, View { data: &v[kbo..], rs: 1, cs: d }, &mut dpb[a..], cols, false);
                }
                if let Some(dw) = dw_mean {
                    let dw = &dw[row * kb.size + blk.off..row * kb.size + blk.off + m * cols];
                    dpb.iter_mut().zip(dw).for_each(|(x, y)| *x += y * inv_h);
                }
                // dS = P (dP - rowsum(dP P)), scaled back through the 1/sqrt(dh); hidden
                // columns have P = 0 and so no gradient.
                for i in 0..m {
                    let (pr, dr) = (&p[i * cols..(i + 1) * cols], &mut dpb[i * cols..(i + 1) * cols]);
                    let dot: f32 = pr.iter().zip(dr.iter()).map(|(x, y)| x * y).sum();
                    for c in 0..cols {
                        dr[c] = pr[c] * (dr[c] - dot) * scale;
                    }
                }
                let ds = &*dpb;
                // dQ = dS K, dK += dS^T Q.
                matmul(m, a, dh, View::rows(ds, cols), View { data: &k[ko..], rs: d, cs: 1 }, &mut dq[qb..], d, true);
                let qv = View { data: &q[qb..], rs: d, cs: 1 };
                matmul(a, m, dh, View::transposed(ds, cols), qv, &mut dk[ko..], d, true);
                if own {
                    let kv = View { data: &k[kbo..], rs: d, cs: 1 };
                    matmul(m, nb, dh, View { data: &ds[a..], rs: cols, cs: 1 }, kv, &mut dq[qb..], d, true);
                    matmul(nb, m, dh, View { data: &ds[a..], rs: 1, cs: cols }, qv, &mut dk[kbo..], d, true);
                }
            }
        }
    }
    (dq, dk, dv)
}

/// The q, k and v projections of `x` `[m, d]`.
pub(crate) fn qkv_fwd(w: &[f32], a: &AttnL, m: usize, x: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    (lin_fwd(w, &a.q, m, x), lin_fwd(w, &a.k, m, x), lin_fwd(w, &a.v, m, x))
}

// ---------------------------------------------------------------------------------------------
// The decode steps.

/// From this many keys on, attention rows use gemm instead of plain loops.
const GEMM_KEYS: usize = 48;

/// One attention row: query `q` `[d]` over `len` cached keys/values `[len * d]`, `heads` heads.
/// Writes the output `[d]` and, with `weights`, the head-averaged weights `[len]`.
pub(crate) fn attend_cached(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    len: usize,
    heads: usize,
    out: &mut [f32],
    mut weights: Option<&mut [f32]>,
) {
    let d = q.len();
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let mut s = vec![0.0f32; len];
    if let Some(w) = weights.as_deref_mut() {
        w.fill(0.0);
    }
    for hh in 0..heads {
        let o = hh * dh;
        let qh = &q[o..o + dh];
        if len >= GEMM_KEYS {
            matmul(1, dh, len, View::rows(qh, dh), View { data: &k[o..], rs: 1, cs: d }, &mut s, len, false);
        } else {
            for (j, sj) in s.iter_mut().enumerate() {
                *sj = dot(qh, &k[j * d + o..j * d + o + dh]);
            }
        }
        s.iter_mut().for_each(|x| *x *= scale);
        kernels::softmax(&mut s);
        let oh = &mut out[o..o + dh];
        if len >= GEMM_KEYS {
            matmul(1, len, dh, View::rows(&s, len), View { data: &v[o..], rs: d, cs: 1 }, oh, dh, false);
        } else {
            oh.fill(0.0);
            for (j, &wj) in s.iter().enumerate() {
                axpy(wj, &v[j * d + o..j * d + o + dh], oh);
            }
        }
        if let Some(w) = weights.as_deref_mut() {
            axpy(1.0 / heads as f32, &s, w);
        }
    }
}

/// The encoder's unmasked self-attention over each row's `n` agents, `h` `[r * n * d]`:
/// the slot's output (after the output projection).
pub(crate) fn attend_all(w: &[f32], attn: &AttnL, heads: usize, r: usize, n: usize, d: usize, h: &[f32]) -> Vec<f32> {
    let m = r * n;
    let q = lin_apply(w, &attn.q, m, h);
    let k = lin_apply(w, &attn.k, m, h);
    let v = lin_apply(w, &attn.v, m, h);
    let mut ctx = vec![0.0; m * d];
    let mut scores = vec![0.0; n * n];
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    for row in 0..r {
        let base = row * n * d;
        for hh in 0..heads {
            let off = base + hh * dh;
            // scores[i, j] = q_i . k_j for this head.
            matmul(
                n,
                dh,
                n,
                View { data: &q[off..], rs: d, cs: 1 },
                View { data: &k[off..], rs: 1, cs: d },
                &mut scores,
                n,
                false,
            );
            for s in scores.chunks_mut(n) {
                s.iter_mut().for_each(|v| *v *= scale);
                kernels::softmax(s);
            }
            matmul(n, n, dh, View::rows(&scores, n), View { data: &v[off..], rs: d, cs: 1 }, &mut ctx[off..], d, false);
        }
    }
    lin_apply(w, &attn.o, m, &ctx)
}
