//! The f32 primitives of the fused engine and the blocks, forward and backward on row-major
//! buffers: linear, LayerNorm, GELU and accumulation, with the parameter layouts they read
//! (`LinL`, `LnL`: ranges into a flat arena). This module imports no block, network or engine:
//! everything else builds on it.

use std::ops::Range;

use crate::kernels::{View, axpy, gelu, layer_norm_rows, matmul};

const LN_EPS: f32 = 1e-5;

/// A linear layer's slots: weight `[d_in, d_out]` (row-major, y = x W + b) and bias.
#[derive(Clone, Debug)]
pub struct LinL {
    /// Weight.
    pub w: Range<usize>,
    /// Bias.
    pub b: Option<Range<usize>>,
    /// Input width.
    pub d_in: usize,
    /// Output width.
    pub d_out: usize,
}

/// A LayerNorm's slots.
#[derive(Clone, Debug)]
pub struct LnL {
    /// Gain.
    pub g: Range<usize>,
    /// Bias.
    pub b: Range<usize>,
}

pub(crate) fn lin_fwd(w: &[f32], l: &LinL, m: usize, x: &[f32]) -> Vec<f32> {
    // Start from the bias rows and accumulate the product: no separate zeroing or bias pass.
    let (mut y, acc) = match &l.b {
        Some(b) => (w[b.clone()].repeat(m), true),
        None => (vec![0.0; m * l.d_out], false),
    };
    matmul(m, l.d_in, l.d_out, View::rows(x, l.d_in), View::rows(&w[l.w.clone()], l.d_out), &mut y, l.d_out, acc);
    y
}

/// The decode paths' linear: `out[m, d_out] = x[m, d_in] W + b`, the product first and then the
/// bias row by row ([`lin_fwd`], the training pass's, starts from the bias rows; each path keeps
/// its order, so its numbers stay as they were).
pub(crate) fn lin_apply_into(w: &[f32], l: &LinL, m: usize, x: &[f32], out: &mut [f32]) {
    matmul(m, l.d_in, l.d_out, View::rows(x, l.d_in), View::rows(&w[l.w.clone()], l.d_out), out, l.d_out, false);
    if let Some(b) = &l.b {
        for row in out[..m * l.d_out].chunks_mut(l.d_out) {
            axpy(1.0, &w[b.clone()], row);
        }
    }
}

/// [`lin_apply_into`] into a new buffer.
pub(crate) fn lin_apply(w: &[f32], l: &LinL, m: usize, x: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0; m * l.d_out];
    lin_apply_into(w, l, m, x, &mut y);
    y
}

/// The decode paths' LayerNorm of every row of `x`, in place ([`layer_norm_rows`]; the training
/// pass's is [`ln_fwd`], which keeps a tape).
pub(crate) fn ln_apply(w: &[f32], l: &LnL, x: &mut [f32]) {
    layer_norm_rows(x, l.g.len(), &w[l.g.clone()], &w[l.b.clone()], LN_EPS);
}

/// Accumulates dW, db of `y = x W + b` into `g` and `dx = dy W^T` into `dx_acc`.
pub(crate) fn lin_bwd_into(w: &[f32], g: &mut [f32], l: &LinL, m: usize, x: &[f32], dy: &[f32], dx_acc: &mut [f32]) {
    lin_bwd(w, g, l, m, x, dy, false);
    matmul(
        m,
        l.d_out,
        l.d_in,
        View::rows(dy, l.d_out),
        View::transposed(&w[l.w.clone()], l.d_out),
        dx_acc,
        l.d_in,
        true,
    );
}

/// Accumulates dW, db of `y = x W + b` into `g`; returns dx when `want_dx`.
pub(crate) fn lin_bwd(
    w: &[f32],
    g: &mut [f32],
    l: &LinL,
    m: usize,
    x: &[f32],
    dy: &[f32],
    want_dx: bool,
) -> Option<Vec<f32>> {
    matmul(
        l.d_in,
        m,
        l.d_out,
        View::transposed(x, l.d_in),
        View::rows(dy, l.d_out),
        &mut g[l.w.clone()],
        l.d_out,
        true,
    );
    if let Some(b) = &l.b {
        let gb = &mut g[b.clone()];
        for row in dy.chunks(l.d_out) {
            gb.iter_mut().zip(row).for_each(|(g, d)| *g += d);
        }
    }
    want_dx.then(|| {
        let mut dx = vec![0.0; m * l.d_in];
        matmul(
            m,
            l.d_out,
            l.d_in,
            View::rows(dy, l.d_out),
            View::transposed(&w[l.w.clone()], l.d_out),
            &mut dx,
            l.d_in,
            false,
        );
        dx
    })
}

pub(crate) fn add_into(acc: &mut [f32], x: &[f32]) {
    acc.iter_mut().zip(x).for_each(|(a, b)| *a += b);
}

/// LayerNorm tape: normalised input and inverse std per row.
pub(crate) struct LnTape {
    xhat: Vec<f32>,
    inv: Vec<f32>,
}

/// Sum in eight interleaved lanes so the loop vectorises; the order is fixed, so the result is
/// the same on every run and thread count.
#[inline]
fn lane_sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = a.chunks_exact(8);
    let rest = chunks.remainder().iter().sum::<f32>();
    for c in chunks {
        for (s, v) in acc.iter_mut().zip(c) {
            *s += v;
        }
    }
    acc.iter().sum::<f32>() + rest
}

/// Dot product in eight interleaved lanes (see [`lane_sum`]).
#[inline]
fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let rest = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum::<f32>();
    for (x, y) in ca.zip(cb) {
        for ((s, u), v) in acc.iter_mut().zip(x).zip(y) {
            *s += u * v;
        }
    }
    acc.iter().sum::<f32>() + rest
}

pub(crate) fn ln_fwd(w: &[f32], l: &LnL, d: usize, x: &[f32]) -> (Vec<f32>, LnTape) {
    let rows = x.len() / d;
    let (g, b) = (&w[l.g.clone()], &w[l.b.clone()]);
    let mut xhat = x[..rows * d].to_vec();
    let mut y = vec![0.0f32; rows * d];
    let mut inv = vec![0.0f32; rows];
    ln_fwd_rows(&mut xhat, &mut y, &mut inv, g, b, d);
    (y, LnTape { xhat, inv })
}

/// [`ln_fwd`]'s rows, `xhat` holding the input on entry. Compiled for AVX2 as well and picked
/// at run time (the same operations in every version, so the same bits); plain loops only,
/// since a generic callee (`extend`, `collect`) would not be inlined into the AVX2 version.
#[allow(unsafe_code)] // `multiversion`'s run-time dispatch
#[multiversion::multiversion(targets("x86_64+avx2", "x86_64+avx"))]
fn ln_fwd_rows(xhat: &mut [f32], y: &mut [f32], inv: &mut [f32], g: &[f32], b: &[f32], d: usize) {
    for ((xh, yr), iv) in xhat.chunks_exact_mut(d).zip(y.chunks_exact_mut(d)).zip(inv.iter_mut()) {
        let mean = lane_sum(xh) / d as f32;
        for h in xh.iter_mut() {
            *h -= mean;
        }
        let v = 1.0 / (lane_dot(xh, xh) / d as f32 + LN_EPS).sqrt();
        for h in xh.iter_mut() {
            *h *= v;
        }
        for (((o, h), g), b) in yr.iter_mut().zip(xh.iter()).zip(g).zip(b) {
            *o = h * g + b;
        }
        *iv = v;
    }
}

pub(crate) fn ln_bwd(w: &[f32], gr: &mut [f32], l: &LnL, d: usize, t: &LnTape, dy: &[f32]) -> Vec<f32> {
    let g = &w[l.g.clone()];
    let rows = t.inv.len().min(dy.len() / d);
    let mut dx = vec![0.0f32; rows * d];
    let mut dg = vec![0.0f32; d];
    let mut db = vec![0.0f32; d];
    ln_bwd_rows(&mut dx, &mut dg, &mut db, g, &t.xhat, &t.inv, dy, d);
    add_into(&mut gr[l.g.clone()], &dg);
    add_into(&mut gr[l.b.clone()], &db);
    dx
}

/// [`ln_bwd`]'s rows (see [`ln_fwd_rows`] on the AVX2 version).
#[allow(unsafe_code, clippy::too_many_arguments)] // `multiversion`'s run-time dispatch
#[multiversion::multiversion(targets("x86_64+avx2", "x86_64+avx"))]
fn ln_bwd_rows(
    dx: &mut [f32],
    dg: &mut [f32],
    db: &mut [f32],
    g: &[f32],
    xhat: &[f32],
    inv: &[f32],
    dy: &[f32],
    d: usize,
) {
    let mut dxh = vec![0.0f32; d];
    for (((dxr, dyr), xh), &iv) in dx.chunks_exact_mut(d).zip(dy.chunks_exact(d)).zip(xhat.chunks_exact(d)).zip(inv) {
        for (((o, &u), &h), (gj, bj)) in dxh.iter_mut().zip(dyr).zip(xh).zip(dg.iter_mut().zip(db.iter_mut())) {
            *gj += u * h;
            *bj += u;
            *o = u;
        }
        for (o, gj) in dxh.iter_mut().zip(g) {
            *o *= gj;
        }
        let m1 = lane_sum(&dxh) / d as f32;
        let m2 = lane_dot(&dxh, xh) / d as f32;
        for ((o, u), h) in dxr.iter_mut().zip(&dxh).zip(xh) {
            *o = iv * (u - m1 - h * m2);
        }
    }
}

/// `gelu` of every element.
pub(crate) fn gelu_fwd(x: &[f32]) -> Vec<f32> {
    let mut y = x.to_vec();
    gelu_in_place(&mut y);
    y
}

/// In-place `gelu`, compiled for AVX2 as well and picked at run time (the same operations in
/// every version, element by element, so the same bits). A plain loop: a generic callee such
/// as `collect` would not be inlined into the AVX2 version and would run the SSE code.
#[allow(unsafe_code)] // `multiversion`'s run-time dispatch
#[multiversion::multiversion(targets("x86_64+avx2", "x86_64+avx"))]
fn gelu_in_place(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = gelu(*v);
    }
}

pub(crate) fn gelu_bwd(x: &[f32], dy: &[f32]) -> Vec<f32> {
    // exp(-x^2 / 2) first (f32::exp's bits, four lanes at a time); then the rest, which
    // vectorises once the call is out of the loop. Each element sees the same operations in the
    // same order.
    let mut e: Vec<f32> = x.iter().map(|&v| -0.5 * v * v).collect();
    crate::expf::exp_in_place(&mut e);
    let mut dx = dy.to_vec();
    gelu_bwd_rest(&mut dx, x, &e);
    dx
}

#[allow(unsafe_code)] // `multiversion`'s run-time dispatch
#[multiversion::multiversion(targets("x86_64+avx2", "x86_64+avx"))]
fn gelu_bwd_rest(dx: &mut [f32], x: &[f32], e: &[f32]) {
    for ((d, &v), &ev) in dx.iter_mut().zip(x).zip(e) {
        let cdf = 0.5 * (1.0 + crate::kernels::erf(v * std::f32::consts::FRAC_1_SQRT_2));
        let pdf = ev * 0.398_942_3;
        *d *= cdf + v * pdf;
    }
}
