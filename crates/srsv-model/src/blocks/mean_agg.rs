//! GraphSAGE mean aggregation, the GNN in SrSv-gnn's attention slots:
//! `g(q, kv)_i = W_s q_i + b + W_n mean_{j in N(i)} kv_j`.
//!
//! On the complete agent graph (the encoder) N(i) is every agent; in the decoder it is the
//! tokens i sees (j <= i, causal), computed with running sums in O(L d), not O(L^2 d). Separate
//! self and neighbour weights keep agents apart: a plain GCN on a complete graph with
//! self-loops gives every node the same output (its normalised adjacency is (1/n) 1 1^T).
//!
//! - Burn module [`MeanAgg`] (the reference: the mean as a product with the uniform weight
//!   matrix of the visibility mask);
//! - fused forward/backward on flat buffers ([`fused_fwd`], [`fused_bwd`]) for the training pass;
//! - [`MeanCache`]: the running sum of one decoder slot for the token-by-token decode.

use std::ops::Range;

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::TensorData;

use crate::init::{GAIN_DEFAULT, Init};
use crate::kernels::axpy;
use crate::layers::lin3;
use crate::prim::LinL;
use crate::prim::{add_into, lin_apply, lin_apply_into, lin_bwd, lin_fwd};

/// `W_s` (with the bias) and `W_n` (without).
#[derive(Module, Debug)]
pub struct MeanAgg {
    /// Self weight and bias.
    pub self_fc: Linear,
    /// Neighbour weight.
    pub neigh_fc: Linear,
}

impl MeanAgg {
    /// Both weights orthogonal with MAT's attention gain 0.01 (the slot starts near the
    /// identity of its residual, as MAT's attention does).
    pub fn new(init: &mut Init, d: usize) -> Self {
        MeanAgg { self_fc: init.linear(d, d, GAIN_DEFAULT, true), neigh_fc: init.linear(d, d, GAIN_DEFAULT, false) }
    }

    /// Complete graph: `x` `[B, n, d] -> [B, n, d]`.
    pub fn forward_complete(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, n, d] = x.dims();
        let mean = lin3(&self.neigh_fc, x.clone().mean_dim(1)).expand([b, n, d]);
        lin3(&self.self_fc, x) + mean
    }

    /// Masked graph: queries `q` `[B, Lq, d]` over `kv` `[B, Lk, d]` with the uniform weights
    /// `weights` `[Lq, Lk]` of [`uniform_weights`].
    pub fn forward_masked(&self, q: Tensor<3>, kv: Tensor<3>, weights: &Tensor<2>) -> Tensor<3> {
        let [b, lq, _] = q.dims();
        let lk = kv.dims()[1];
        let w = weights.clone().unsqueeze::<3>().expand([b, lq, lk]);
        lin3(&self.self_fc, q) + w.matmul(lin3(&self.neigh_fc, kv))
    }
}

/// `[L, L]` weights `1 / |visible(t)|` on the keys token `t` sees (`hidden[t * L + s]` false),
/// 0 elsewhere: the GNN's normalised adjacency, and the SrSv value weights of architectures
/// without attention.
pub fn uniform_weights(hidden: &[bool], l: usize, device: &Device) -> Tensor<2> {
    let mut w = vec![0.0f32; l * l];
    for t in 0..l {
        let row = &hidden[t * l..(t + 1) * l];
        let cnt = row.iter().filter(|&&h| !h).count().max(1) as f32;
        for (s, &h) in row.iter().enumerate() {
            if !h {
                w[t * l + s] = 1.0 / cnt;
            }
        }
    }
    Tensor::<2>::from_data(TensorData::new(w, [l, l]), device)
}

/// Flat slots of a [`MeanAgg`].
#[derive(Clone, Debug)]
pub struct MeanAggL {
    /// `W_s`, `b`.
    pub self_fc: LinL,
    /// `W_n`.
    pub neigh: LinL,
}

/// Which keys each query averages, per row of `lq` queries over `lk` keys.
#[derive(Clone, Copy, Debug)]
pub enum Neighbours<'a> {
    /// Every key (the complete graph; `lq == lk`).
    All,
    /// Query `t` sees keys `0..prefix[t]` and `own[t]` (a [`crate::tree::TokenTree`]).
    Visible {
        /// Shared prefix lengths `[lq]`.
        prefix: &'a [usize],
        /// Own ranges `[lq]`.
        own: &'a [Range<usize>],
    },
}

impl Neighbours<'_> {
    fn prefix(&self, t: usize, lk: usize) -> usize {
        match self {
            Neighbours::All => lk,
            Neighbours::Visible { prefix, .. } => prefix[t],
        }
    }

    fn own(&self, t: usize) -> Range<usize> {
        match self {
            Neighbours::All => 0..0,
            Neighbours::Visible { own, .. } => own[t].clone(),
        }
    }

    /// Query `t`'s shared prefix length, own range and neighbour count (at least 1).
    fn of(&self, t: usize, lk: usize) -> (usize, Range<usize>, f32) {
        let (p, own) = (self.prefix(t, lk), self.own(t));
        let cnt = (p + own.len()).max(1) as f32;
        (p, own, cnt)
    }

    fn max_prefix(&self, lq: usize, lk: usize) -> usize {
        (0..lq).map(|t| self.prefix(t, lk)).max().unwrap_or(0)
    }
}

/// Means over the neighbours of `y` `[r * lk * d]`: `[r * lq * d]`.
fn neighbour_means(y: &[f32], r: usize, lq: usize, lk: usize, d: usize, nb: Neighbours<'_>) -> Vec<f32> {
    let mp = nb.max_prefix(lq, lk);
    let mut out = vec![0.0f32; r * lq * d];
    let mut cum = vec![0.0f32; (mp + 1) * d];
    for row in 0..r {
        let yr = &y[row * lk * d..(row + 1) * lk * d];
        // cum[k] = sum_{j < k} y_j, in key order.
        for k in 0..mp {
            let (done, next) = cum.split_at_mut((k + 1) * d);
            next[..d].copy_from_slice(&done[k * d..]);
            add_into(&mut next[..d], &yr[k * d..(k + 1) * d]);
        }
        for t in 0..lq {
            let o = &mut out[(row * lq + t) * d..(row * lq + t + 1) * d];
            let (p, own, cnt) = nb.of(t, lk);
            o.copy_from_slice(&cum[p * d..(p + 1) * d]);
            for s in own {
                add_into(o, &yr[s * d..(s + 1) * d]);
            }
            o.iter_mut().for_each(|v| *v /= cnt);
        }
    }
    out
}

/// Backward of [`neighbour_means`]: `dy` `[r * lk * d]` from `dm` `[r * lq * d]`.
fn neighbour_means_bwd(dm: &[f32], r: usize, lq: usize, lk: usize, d: usize, nb: Neighbours<'_>) -> Vec<f32> {
    let mp = nb.max_prefix(lq, lk);
    let mut dy = vec![0.0f32; r * lk * d];
    let mut at = vec![0.0f32; (mp + 1) * d];
    let mut g = vec![0.0f32; d];
    for row in 0..r {
        at.fill(0.0);
        let dyr = &mut dy[row * lk * d..(row + 1) * lk * d];
        for t in 0..lq {
            let (p, own, cnt) = nb.of(t, lk);
            g.copy_from_slice(&dm[(row * lq + t) * d..(row * lq + t + 1) * d]);
            g.iter_mut().for_each(|v| *v /= cnt);
            add_into(&mut at[p * d..(p + 1) * d], &g);
            for s in own {
                add_into(&mut dyr[s * d..(s + 1) * d], &g);
            }
        }
        // Key j < k receives at[k] for every k > j: a suffix sum.
        let mut run = vec![0.0f32; d];
        for j in (0..mp).rev() {
            add_into(&mut run, &at[(j + 1) * d..(j + 2) * d]);
            add_into(&mut dyr[j * d..(j + 1) * d], &run);
        }
    }
    dy
}

/// Forward over `r` rows: queries `q` `[r * lq * d]`, keys `kv` `[r * lk * d]`; returns the
/// output `[r * lq * d]`. Nothing needs a tape: the backward reads the inputs.
#[allow(clippy::too_many_arguments)]
pub fn fused_fwd(
    w: &[f32],
    l: &MeanAggL,
    r: usize,
    lq: usize,
    lk: usize,
    q: &[f32],
    kv: &[f32],
    nb: Neighbours<'_>,
) -> Vec<f32> {
    let d = l.self_fc.d_out;
    let y = lin_fwd(w, &l.neigh, r * lk, kv);
    let m = neighbour_means(&y, r, lq, lk, d, nb);
    let mut out = lin_fwd(w, &l.self_fc, r * lq, q);
    add_into(&mut out, &m);
    out
}

/// Backward of [`fused_fwd`]: accumulates the weight gradients into `g`, returns `(dq, dkv)`.
#[allow(clippy::too_many_arguments)]
pub fn fused_bwd(
    w: &[f32],
    g: &mut [f32],
    l: &MeanAggL,
    r: usize,
    lq: usize,
    lk: usize,
    q: &[f32],
    kv: &[f32],
    nb: Neighbours<'_>,
    dout: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let d = l.self_fc.d_out;
    let dq = lin_bwd(w, g, &l.self_fc, r * lq, q, dout, true).expect("dx");
    let dy = neighbour_means_bwd(dout, r, lq, lk, d, nb);
    let dkv = lin_bwd(w, g, &l.neigh, r * lk, kv, &dy, true).expect("dx");
    (dq, dkv)
}

/// The running sum of one decoder slot, per row and cache position: `sum[pos] = sum_{j <= pos}
/// W_n x_j` along the sequence the position belongs to (a branch continues the shared prefix
/// and is overwritten by the next main token, like a KV cache).
#[derive(Clone, Debug)]
pub struct MeanCache {
    sums: Vec<f32>,
    cap: usize,
    d: usize,
}

impl MeanCache {
    /// A cache for `r` rows of `cap` positions.
    pub fn new(r: usize, cap: usize, d: usize) -> Self {
        MeanCache { sums: vec![0.0; r * cap * d], cap, d }
    }

    /// A cache holding `sums` `[r * cap * d]` (the running sums of each row's positions).
    pub fn from_sums(sums: Vec<f32>, cap: usize, d: usize) -> Self {
        MeanCache { sums, cap, d }
    }

    /// The running sums `[r * cap * d]`.
    pub fn sums(&self) -> &[f32] {
        &self.sums
    }

    /// Adds the projected key `y` `[r * d]` at position `pos` (after `0..pos`) and returns the
    /// means `[r * d]` over positions `0..=pos`.
    pub fn push(&mut self, pos: usize, y: &[f32]) -> Vec<f32> {
        let (d, cap) = (self.d, self.cap);
        let r = y.len() / d;
        let mut out = vec![0.0f32; r * d];
        for row in 0..r {
            let base = row * cap * d;
            let (before, here) = self.sums.split_at_mut(base + pos * d);
            let cur = &mut here[..d];
            if pos == 0 {
                cur.copy_from_slice(&y[row * d..(row + 1) * d]);
            } else {
                cur.copy_from_slice(&before[base + (pos - 1) * d..]);
                add_into(cur, &y[row * d..(row + 1) * d]);
            }
            let inv = (pos + 1) as f32;
            for (o, s) in out[row * d..(row + 1) * d].iter_mut().zip(cur.iter()) {
                *o = s / inv;
            }
        }
        out
    }
}

/// The encoder's decode step over `r` rows of `n` agents `h` `[r * n * d]`: `W_s x_i + b + mean_j
/// W_n x_j` over each row's agents.
pub(crate) fn decode_all(w: &[f32], l: &MeanAggL, r: usize, n: usize, h: &[f32]) -> Vec<f32> {
    let (m, d) = (r * n, l.neigh.d_out);
    let y = lin_apply(w, &l.neigh, m, h);
    let mut a = lin_apply(w, &l.self_fc, m, h);
    for row in 0..r {
        let mut mean = vec![0.0f32; d];
        for j in 0..n {
            axpy(1.0, &y[(row * n + j) * d..(row * n + j + 1) * d], &mut mean);
        }
        mean.iter_mut().for_each(|v| *v /= n as f32);
        for j in 0..n {
            axpy(1.0, &mean, &mut a[(row * n + j) * d..(row * n + j + 1) * d]);
        }
    }
    a
}

/// The decoder's self slot, one token per row at cache position `pos`: `out` `[r * d]` =
/// `W_s x + b` plus the mean of `W_n x` over positions `0..=pos` (`x` added to `cache` first).
pub(crate) fn decode_self_into(w: &[f32], l: &MeanAggL, cache: &mut MeanCache, pos: usize, x: &[f32], out: &mut [f32]) {
    let r = x.len() / l.neigh.d_in;
    let mean = cache.push(pos, &lin_apply(w, &l.neigh, r, x));
    lin_apply_into(w, &l.self_fc, r, x, out);
    axpy(1.0, &mean, out);
}

/// The decoder's fusion slot, one token per row at cache position `pos`: `out[row]` = the query
/// part of agent `qi[row]` (`q_part` `[agents * d]`, `W_s ô + b`) plus the mean of `W_n x` over
/// positions `0..=pos` (`x` added to `cache` first).
#[allow(clippy::too_many_arguments)]
pub(crate) fn decode_fusion_into(
    w: &[f32],
    l: &MeanAggL,
    cache: &mut MeanCache,
    pos: usize,
    x: &[f32],
    q_part: &[f32],
    qi: &[usize],
    out: &mut [f32],
) {
    let (r, d) = (qi.len(), l.neigh.d_out);
    let mean = cache.push(pos, &lin_apply(w, &l.neigh, r, x));
    for row in 0..r {
        let qa = &q_part[qi[row] * d..(qi[row] + 1) * d];
        for ((o, q), m) in out[row * d..(row + 1) * d].iter_mut().zip(qa).zip(&mean[row * d..]) {
            *o = q + m;
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::optim::GradientsParams;

    use super::*;
    use crate::blocks::test_util::{lin_l, max_diff};
    use crate::tree::TokenTree;

    fn grad_of(p: &Param<Tensor<2>>, g: &GradientsParams) -> Vec<f32> {
        g.get::<2>(p.id).unwrap().into_data().try_to_vec::<f32>().unwrap()
    }

    /// Fused forward and backward equal Burn autodiff over a greedy value tree and the complete
    /// graph; a few backward entries equal finite differences.
    #[test]
    fn fused_equals_autodiff_and_finite_differences() {
        let dev = Device::flex().autodiff();
        let d = 8;
        let mut init = Init::new(7, &dev);
        let agg = MeanAgg::new(&mut init, d);
        // Large weights so that the check is not trivially satisfied by tiny outputs.
        let scale = |l: &Linear| {
            let w = l.weight.val().mul_scalar(40.0).detach().require_grad();
            Linear { weight: Param::from_tensor(w), bias: l.bias.clone() }
        };
        let agg = MeanAgg { self_fc: scale(&agg.self_fc), neigh_fc: scale(&agg.neigh_fc) };
        let mut data = Vec::new();
        let lay = MeanAggL { self_fc: lin_l(&agg.self_fc, &mut data), neigh: lin_l(&agg.neigh_fc, &mut data) };
        let cfg = crate::SrsvConfig::new(3, crate::ActionKind::Discrete { n: 2 });
        let tree = TokenTree::for_config(&cfg, 4);
        let (r, l) = (3, tree.len());
        let q: Vec<f32> = (0..r * l * d).map(|k| ((k as f32) * 0.37).sin()).collect();
        let kv: Vec<f32> = (0..r * l * d).map(|k| ((k as f32) * 0.23).cos()).collect();
        let dout: Vec<f32> = (0..r * l * d).map(|k| ((k as f32) * 0.11).sin()).collect();
        for complete in [false, true] {
            let nb =
                if complete { Neighbours::All } else { Neighbours::Visible { prefix: &tree.prefix, own: &tree.own } };
            let t3 = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [r, l, d]), &dev).require_grad();
            let (qt, kt) = (t3(&q), t3(&kv));
            let y = if complete {
                agg.forward_complete(qt.clone())
            } else {
                agg.forward_masked(qt.clone(), kt.clone(), &uniform_weights(&tree.hidden, l, &dev))
            };
            let loss = (y.clone() * Tensor::<3>::from_data(TensorData::new(dout.clone(), [r, l, d]), &dev)).sum();
            let grads = loss.backward();
            let gq: Vec<f32> = qt.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
            let gk: Option<Vec<f32>> = kt.grad(&grads).map(|g| g.into_data().try_to_vec::<f32>().unwrap());
            let gp = GradientsParams::from_grads(grads, &agg);
            let kv_in = if complete { &q } else { &kv };
            let out = fused_fwd(&data, &lay, r, l, l, &q, kv_in, nb);
            let want: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
            assert!(max_diff(&out, &want) < 1e-4, "forward (complete = {complete})");
            let mut g = vec![0.0; data.len()];
            let (dq, dkv) = fused_bwd(&data, &mut g, &lay, r, l, l, &q, kv_in, nb, &dout);
            let gw_n = grad_of(&agg.neigh_fc.weight, &gp);
            let gw_s = grad_of(&agg.self_fc.weight, &gp);
            assert!(max_diff(&g[lay.neigh.w.clone()], &gw_n) < 1e-3, "dW_n (complete = {complete})");
            assert!(max_diff(&g[lay.self_fc.w.clone()], &gw_s) < 1e-3, "dW_s");
            if complete {
                let both: Vec<f32> = dq.iter().zip(&dkv).map(|(a, b)| a + b).collect();
                assert!(max_diff(&both, &gq) < 1e-3, "dx (complete graph: q = kv)");
            } else {
                let gk = gk.expect("kv has a gradient");
                assert!(max_diff(&dq, &gq) < 1e-3, "dq");
                assert!(max_diff(&dkv, &gk) < 1e-3, "dkv");
                // Finite differences of a few key entries (f64 loss from the f32 forward).
                let loss_at = |kv: &[f32]| -> f64 {
                    let o = fused_fwd(&data, &lay, r, l, l, &q, kv, nb);
                    o.iter().zip(&dout).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
                };
                for k in [0usize, 17, 8 * d + 3, r * l * d - 1] {
                    let (mut p, mut m) = (kv.clone(), kv.clone());
                    p[k] += 1e-2;
                    m[k] -= 1e-2;
                    let fd = (loss_at(&p) - loss_at(&m)) / 2e-2;
                    assert!(
                        (fd - f64::from(dkv[k])).abs() < 2e-2 * fd.abs().max(1.0),
                        "entry {k}: fd {fd} vs {}",
                        dkv[k]
                    );
                }
            }
        }
    }

    #[test]
    fn running_sums_follow_the_cache_positions() {
        let d = 2;
        let mut c = MeanCache::new(1, 4, d);
        assert_eq!(c.push(0, &[1.0, 2.0]), vec![1.0, 2.0]);
        assert_eq!(c.push(1, &[3.0, 4.0]), vec![2.0, 3.0]);
        assert_eq!(c.push(2, &[5.0, 0.0]), vec![3.0, 2.0]);
        // A new token at position 1 replaces the old branch from there on.
        assert_eq!(c.push(1, &[-1.0, 0.0]), vec![0.0, 1.0]);
    }
}
