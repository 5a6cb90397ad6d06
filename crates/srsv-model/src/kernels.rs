//! Dense kernels of the inference path on plain `f32` slices.
//!
//! Matrix products go through the `gemm` crate (already built for Burn's flex backend), which
//! picks AVX-512 / AVX2 / SSE kernels at run time. Everything else is simple loops. Every
//! function here is deterministic for given sizes, so results never depend on thread counts.
#![allow(unsafe_code)]

pub use crate::expf::exp_in_place;

/// A strided matrix view: element `(i, j)` is `data[i * rs + j * cs]`.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    /// Storage.
    pub data: &'a [f32],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

impl<'a> View<'a> {
    /// A row-major `[.., cols]` matrix.
    pub fn rows(data: &'a [f32], cols: usize) -> Self {
        View { data, rs: cols, cs: 1 }
    }

    /// The transpose of a row-major `[.., cols]` matrix.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        View { data, rs: 1, cs: cols }
    }

    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// `c = a · b` (or `c += a · b` with `accumulate`), `a` `[m, k]`, `b` `[k, n]`, `c` `[m, n]`
/// row-major with row stride `c_rs`.
///
/// # Panics
/// If a view is too short for its shape.
#[allow(clippy::too_many_arguments)] // a BLAS-style signature reads best at the call sites
pub fn matmul(m: usize, k: usize, n: usize, a: View<'_>, b: View<'_>, c: &mut [f32], c_rs: usize, accumulate: bool) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.fits(m, k), "lhs view too short for [{m}, {k}]");
    assert!(b.fits(k, n), "rhs view too short for [{k}, {n}]");
    assert!((m - 1) * c_rs + n <= c.len(), "output too short for [{m}, {n}]");
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                c[i * c_rs..i * c_rs + n].fill(0.0);
            }
        }
        return;
    }
    // SAFETY: the asserts above bound every index gemm reads ((m-1)rs + (k-1)cs for the lhs,
    // (k-1)rs + (n-1)cs for the rhs) and writes ((m-1)c_rs + n-1) inside the slices, the
    // output does not alias the inputs (it is a distinct `&mut`), and no thread is spawned.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            c_rs as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Dot product (8 partial sums, so the compiler vectorises it).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; 8];
    let chunks = n / 8;
    for c in 0..chunks {
        for l in 0..8 {
            acc[l] += a[c * 8 + l] * b[c * 8 + l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for i in chunks * 8..n {
        s += a[i] * b[i];
    }
    s
}

/// `y += alpha * x`.
#[inline]
pub fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * x;
    }
}

/// erf(x) in single precision by a rational minimax approximation on [-4, 4] (erf is +-1 in
/// f32 outside): `x P(x^2) / Q(x^2)`, a few ulp from the exact value, branch-free so loops
/// over it vectorise. These are the published coefficients of Eigen's fast float erf.
#[inline]
pub fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10f32;
    p = p * x2 + 2.770_681_4e-8;
    p = p * x2 + -2.101_024e-6;
    p = p * x2 + -5.692_506_4e-5;
    p = p * x2 + -7.349_906_3e-4;
    p = p * x2 + -2.954_6e-3;
    p = p * x2 + -1.609_603_3e-2;
    let mut q = -1.456_607_2e-5f32;
    q = q * x2 + -2.133_740_6e-4;
    q = q * x2 + -1.682_827e-3;
    q = q * x2 + -7.373_329e-3;
    q = q * x2 + -1.426_474e-2;
    x * p / q
}

/// Exact GELU, `x/2 (1 + erf(x / sqrt 2))`, as PyTorch's and Burn's default.
#[inline]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// In-place GELU.
pub fn gelu_all(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = gelu(*v));
}

/// In-place LayerNorm of each `d`-row: `(x - mean) / sqrt(var + eps) * g + b` (population var).
///
/// Each row's sums add its elements in order, as `Iterator::sum` does (from -0.0); eight rows
/// go at a time so that their additions overlap instead of waiting on one another (the same
/// bits as one row after another).
pub fn layer_norm_rows(x: &mut [f32], d: usize, g: &[f32], b: &[f32], eps: f32) {
    const R: usize = 8;
    if d == 0 {
        return;
    }
    let mut blocks = x.chunks_exact_mut(R * d);
    for blk in &mut blocks {
        let mut mean = [-0.0f32; R];
        for i in 0..d {
            for (j, m) in mean.iter_mut().enumerate() {
                *m += blk[j * d + i];
            }
        }
        mean.iter_mut().for_each(|m| *m /= d as f32);
        let mut var = [-0.0f32; R];
        for i in 0..d {
            for (j, q) in var.iter_mut().enumerate() {
                let t = blk[j * d + i] - mean[j];
                *q += t * t;
            }
        }
        for (j, row) in blk.chunks_exact_mut(d).enumerate() {
            let inv = 1.0 / (var[j] / d as f32 + eps).sqrt();
            normalize_row(row, mean[j], inv, g, b);
        }
    }
    for row in blocks.into_remainder().chunks_mut(d) {
        let mean = row.iter().sum::<f32>() / d as f32;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
        normalize_row(row, mean, 1.0 / (var + eps).sqrt(), g, b);
    }
}

#[inline]
fn normalize_row(row: &mut [f32], mean: f32, inv: f32, g: &[f32], b: &[f32]) {
    for ((v, g), b) in row.iter_mut().zip(g).zip(b) {
        *v = (*v - mean) * inv * g + b;
    }
}

/// In-place softmax of a slice (max-subtracted).
pub fn softmax(x: &mut [f32]) {
    let m = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    x.iter_mut().for_each(|v| *v -= m);
    exp_in_place(x);
    let s: f32 = x.iter().fold(0.0, |s, v| s + v);
    let inv = 1.0 / s;
    x.iter_mut().for_each(|v| *v *= inv);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eight rows at a time give the bits of the row-by-row LayerNorm (sums from -0.0 in
    /// order), for any row count and width, zero rows included.
    #[test]
    fn layer_norm_in_blocks_equals_row_by_row() {
        fn reference(x: &mut [f32], d: usize, g: &[f32], b: &[f32], eps: f32) {
            for row in x.chunks_mut(d) {
                let mean = row.iter().sum::<f32>() / d as f32;
                let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
                let inv = 1.0 / (var + eps).sqrt();
                for ((v, g), b) in row.iter_mut().zip(g).zip(b) {
                    *v = (*v - mean) * inv * g + b;
                }
            }
        }
        for d in [1usize, 3, 8, 16, 64, 65] {
            for rows in [0usize, 1, 7, 8, 9, 17, 40] {
                let mut x: Vec<f32> = (0..rows * d).map(|i| ((i as f32 * 0.731).sin() * 3.0).powi(3)).collect();
                if rows > 2 {
                    x[2 * d..3 * d].fill(-0.0); // an all -0 row: its mean keeps the sign
                }
                let g: Vec<f32> = (0..d).map(|i| 1.0 + (i as f32).cos()).collect();
                let b: Vec<f32> = (0..d).map(|i| if i % 2 == 0 { 0.0 } else { 0.1 * i as f32 }).collect();
                let mut want = x.clone();
                reference(&mut want, d, &g, &b, 1e-5);
                layer_norm_rows(&mut x, d, &g, &b, 1e-5);
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&x), bits(&want), "d = {d}, rows = {rows}");
            }
        }
    }

    /// The softmax's weights are `exp(x - max) / sum` with the sum in order.
    #[test]
    fn softmax_equals_the_scalar_loop() {
        for n in [1usize, 3, 4, 8, 9, 33] {
            let x: Vec<f32> = (0..n).map(|i| (i as f32 * 1.37).sin() * 7.0).collect();
            let mut want = x.clone();
            let m = want.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut s = 0.0;
            for v in want.iter_mut() {
                *v = (*v - m).exp();
                s += *v;
            }
            let inv = 1.0 / s;
            want.iter_mut().for_each(|v| *v *= inv);
            let mut got = x;
            softmax(&mut got);
            assert_eq!(
                got.iter().map(|f| f.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|f| f.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn matmul_matches_naive_with_strides() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let naive = |i: usize, j: usize| (0..k).map(|t| a[i * k + t] * b[t * n + j]).sum::<f32>();
        let mut c = vec![0.0; m * n];
        matmul(m, k, n, View::rows(&a, k), View::rows(&b, n), &mut c, n, false);
        // The transpose of b stored row-major as [n, k].
        let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
        let mut c2 = vec![1.0; m * n];
        matmul(m, k, n, View::rows(&a, k), View::transposed(&bt, k), &mut c2, n, true);
        for i in 0..m {
            for j in 0..n {
                assert!((c[i * n + j] - naive(i, j)).abs() < 1e-5);
                assert!((c2[i * n + j] - 1.0 - naive(i, j)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn fast_erf_matches_libm() {
        let mut worst = 0.0f32;
        for k in -6000..=6000 {
            let x = k as f32 * 1e-3;
            worst = worst.max((erf(x) - libm::erff(x)).abs());
        }
        assert!(worst < 5e-7, "max |erf - libm::erff| = {worst}");
    }

    #[test]
    fn gelu_and_softmax_and_layer_norm() {
        assert!((gelu(1.0) - 0.841_344_7).abs() < 1e-6);
        assert!((gelu(-2.0) - (-0.045_500_26)).abs() < 1e-6);
        let mut s = vec![1.0, 2.0, 3.0];
        softmax(&mut s);
        assert!((s.iter().sum::<f32>() - 1.0).abs() < 1e-6 && s[2] > s[1]);
        let mut x = vec![1.0, 2.0, 3.0, 4.0];
        layer_norm_rows(&mut x, 4, &[1.0; 4], &[0.0; 4], 1e-5);
        assert!(x.iter().sum::<f32>().abs() < 1e-5);
        assert!((x.iter().map(|v| v * v).sum::<f32>() / 4.0 - 1.0).abs() < 1e-3);
    }
}
