//! MAT's initialisation: orthogonal weights with per-layer gains, zero biases, LayerNorm (1, 0).
//!
//! Weights are drawn from our own seeded generator (not Burn's global one), so a model seed gives
//! the same weights whatever else the process has drawn.

use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear};
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Gain of layers followed by an activation (PyTorch's `calculate_gain('relu')`).
pub const GAIN_ACT: f64 = std::f64::consts::SQRT_2;
/// MAT's default gain (attention projections, second MLP layers, output layers).
pub const GAIN_DEFAULT: f64 = 0.01;

/// A seeded source of initial parameters on one device.
pub struct Init {
    rng: Xoshiro256PlusPlus,
    device: Device,
}

impl Init {
    /// Parameters drawn from `seed`, created on `device`.
    pub fn new(seed: u64, device: &Device) -> Self {
        Init { rng: Xoshiro256PlusPlus::seed_from_u64(seed), device: device.clone() }
    }

    /// The device parameters are created on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The two halves of one orthogonal `Linear(a + b -> d_out)` (gain `gain`): the first
    /// `a` input rows with the zero bias, the last `b` rows without a bias.
    pub fn split_linear(&mut self, a: usize, b: usize, d_out: usize, gain: f64) -> (Linear, Linear) {
        let full = self.linear(a + b, d_out, gain, true);
        let w: Vec<f32> = full.weight.val().into_data().try_to_vec::<f32>().expect("f32 weights");
        let half = |rows: std::ops::Range<usize>| {
            let data = TensorData::new(w[rows.start * d_out..rows.end * d_out].to_vec(), [rows.len(), d_out]);
            Param::from_tensor(Tensor::<2>::from_data(data, &self.device))
        };
        let first = Linear { weight: half(0..a), bias: full.bias };
        let second = Linear { weight: half(a..a + b), bias: None };
        (first, second)
    }

    /// A `Linear(d_in -> d_out)` with an orthogonal weight times `gain` and a zero bias.
    pub fn linear(&mut self, d_in: usize, d_out: usize, gain: f64, bias: bool) -> Linear {
        let w = orthogonal(d_out, d_in, gain, &mut self.rng);
        // Burn stores [d_in, d_out] (y = x W): transpose PyTorch's [d_out, d_in].
        let mut wt = vec![0.0f32; d_in * d_out];
        for o in 0..d_out {
            for i in 0..d_in {
                wt[i * d_out + o] = w[o * d_in + i];
            }
        }
        let weight = Tensor::<2>::from_data(TensorData::new(wt, [d_in, d_out]), &self.device);
        let bias = bias.then(|| Param::from_tensor(Tensor::<1>::zeros([d_out], &self.device)));
        Linear { weight: Param::from_tensor(weight), bias }
    }

    /// A LayerNorm over `d` features (eps 1e-5, weight 1, bias 0).
    pub fn layer_norm(&self, d: usize) -> LayerNorm {
        LayerNormConfig::new(d).with_epsilon(1e-5).init(&self.device)
    }

    /// A constant vector parameter.
    pub fn constant(&self, len: usize, value: f32) -> Param<Tensor<1>> {
        Param::from_tensor(Tensor::<1>::full([len], value, &self.device))
    }
}

/// Columns per block of `orthogonal`'s blocked Gram-Schmidt.
const BLOCK: usize = 32;

/// A `[rows, cols]` (row-major) matrix with orthonormal rows or columns, times `gain`, as
/// PyTorch's `orthogonal_`: QR of a Gaussian matrix with the signs of R's diagonal made positive
/// (here by modified Gram-Schmidt in f64, which yields exactly that factor).
///
/// Gram-Schmidt runs blocked and right-looking: the tall `r x c` matrix is stored as blocks of
/// `BLOCK` columns (each block row-major and contiguous). Block by block, its columns are
/// normalised and projected out of the block's later columns, then all of the block's
/// projections are applied to every later block, one block per task, while that block sits in
/// cache; each pass over a block applies projection `k` and sums the dot products of projection
/// `k + 1` on the updated values. Every column still sees the textbook left-looking loop's
/// operations in its order (projections `k = 0, 1, ...`, each dot product summed over rows in
/// order, no fused multiply-add), so the weights are bit-identical to it
/// (`orthogonal_left_looking`), whatever the thread count.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<f32> {
    use rayon::prelude::*;
    let (r, c) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    let width = |b: usize| BLOCK.min(c - b * BLOCK);
    // Block b holds columns b*BLOCK .. b*BLOCK + width(b), element (i, j) at i * width + j.
    let mut blocks: Vec<Vec<f64>> = (0..c.div_ceil(BLOCK)).map(|b| vec![0.0; r * width(b)]).collect();
    // The Gaussian is drawn column by column (the generator's order of the old loop).
    for col in 0..c {
        let (b, j) = (col / BLOCK, col % BLOCK);
        let w = width(b);
        for i in 0..r {
            blocks[b][i * w + j] = StandardNormal.sample(rng);
        }
    }
    // The value `Iterator::sum` starts from, so each dot product equals `(0..r).map(..).sum()`.
    let start: f64 = std::iter::empty::<f64>().sum();
    for p in 0..blocks.len() {
        let (done, rest) = blocks.split_at_mut(p + 1);
        let panel = &mut done[p];
        let wp = width(p);
        // The panel's own columns, right-looking: normalise k, project it out of k + 1 ...
        for k in 0..wp {
            let norm = (0..r).map(|i| panel[i * wp + k] * panel[i * wp + k]).sum::<f64>().sqrt().max(1e-300);
            for i in 0..r {
                panel[i * wp + k] /= norm;
            }
            let mut dots = vec![start; wp - k - 1];
            for i in 0..r {
                let row = &panel[i * wp..(i + 1) * wp];
                for (d, &x) in dots.iter_mut().zip(&row[k + 1..]) {
                    *d += row[k] * x;
                }
            }
            for i in 0..r {
                let row = &mut panel[i * wp..(i + 1) * wp];
                let qi = row[k];
                for (x, &d) in row[k + 1..].iter_mut().zip(&dots) {
                    *x -= d * qi;
                }
            }
        }
        // The panel's q vectors, one contiguous column each.
        let q: Vec<f64> = (0..wp).flat_map(|k| (0..r).map(move |i| (k, i))).map(|(k, i)| panel[i * wp + k]).collect();
        let q = &q;
        rest.par_iter_mut().for_each(|blk| project_block(blk, r, q, start));
    }
    let mut out = vec![0.0f32; rows * cols];
    for row in 0..rows {
        for col in 0..cols {
            // Tall case: out = Q (r = rows); wide case: out = Q^T (r = cols).
            let (i, j) = if rows >= cols { (row, col) } else { (col, row) };
            let (b, jj) = (j / BLOCK, j % BLOCK);
            out[row * cols + col] = (gain * blocks[b][i * width(b) + jj]) as f32;
        }
    }
    out
}

/// Applies the projections of a panel's `q` vectors (`q.len() / r` of them, each `r` long, in
/// order) to one block of `blk.len() / r <= BLOCK` columns stored row-major: a pass over the rows
/// subtracts projection `k` and sums the dot products of projection `k + 1` on the updated
/// values, every sum in row order from `start`. Compiled for AVX2 / AVX as well, picked at run
/// time: the operations are the same in every version (independent lanes, no fused multiply-add),
/// so are the bits.
#[allow(unsafe_code)] // `multiversion`'s run-time dispatch
#[multiversion::multiversion(targets("x86_64+avx2", "x86_64+avx"))]
fn project_block(blk: &mut [f64], r: usize, q: &[f64], start: f64) {
    let w = blk.len() / r;
    let wp = q.len() / r;
    let mut dots = [start; BLOCK];
    let dots = &mut dots[..w];
    for (i, row) in blk.chunks_exact(w).enumerate() {
        let qi = q[i];
        for (d, &x) in dots.iter_mut().zip(row) {
            *d += qi * x;
        }
    }
    for k in 0..wp {
        let qk = &q[k * r..(k + 1) * r];
        let next = (k + 1 < wp).then(|| &q[(k + 1) * r..(k + 2) * r]);
        let mut next_dots = [start; BLOCK];
        let next_dots = &mut next_dots[..w];
        for (i, row) in blk.chunks_exact_mut(w).enumerate() {
            let qi = qk[i];
            for (x, &d) in row.iter_mut().zip(dots.iter()) {
                *x -= d * qi;
            }
            if let Some(qn) = next {
                let qn = qn[i];
                for (s, &x) in next_dots.iter_mut().zip(row.iter()) {
                    *s += qn * x;
                }
            }
        }
        dots.copy_from_slice(next_dots);
    }
}

/// The textbook left-looking modified Gram-Schmidt that `orthogonal` replaced, column-major and
/// single-threaded: every stored checkpoint's initial weights were made with it. Kept as the
/// reference of the bit-identity test and the yardstick of `srsv bench init`.
pub fn orthogonal_left_looking(rows: usize, cols: usize, gain: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<f32> {
    let (r, c) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    let mut a: Vec<f64> = (0..r * c).map(|_| StandardNormal.sample(rng)).collect();
    for j in 0..c {
        for k in 0..j {
            let dot: f64 = (0..r).map(|i| a[k * r + i] * a[j * r + i]).sum();
            for i in 0..r {
                a[j * r + i] -= dot * a[k * r + i];
            }
        }
        let norm = (0..r).map(|i| a[j * r + i] * a[j * r + i]).sum::<f64>().sqrt().max(1e-300);
        for i in 0..r {
            a[j * r + i] /= norm;
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for row in 0..rows {
        for col in 0..cols {
            let v = if rows >= cols { a[col * r + row] } else { a[row * r + col] };
            out[row * cols + col] = (gain * v) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gram(m: &[f32], rows: usize, cols: usize, by_rows: bool) -> Vec<f64> {
        let (k, len) = if by_rows { (rows, cols) } else { (cols, rows) };
        let at = |a: usize, i: usize| if by_rows { m[a * cols + i] } else { m[i * cols + a] } as f64;
        let mut g = vec![0.0; k * k];
        for a in 0..k {
            for b in 0..k {
                g[a * k + b] = (0..len).map(|i| at(a, i) * at(b, i)).sum();
            }
        }
        g
    }

    #[test]
    fn orthogonal_is_bit_identical_to_the_left_looking_loop() {
        for (seed, (rows, cols)) in
            [(1, 1), (1, 7), (7, 1), (32, 32), (33, 33), (64, 64), (200, 65), (65, 200), (3, 130), (300, 129), (97, 96)]
                .into_iter()
                .enumerate()
        {
            let mut r1 = Xoshiro256PlusPlus::seed_from_u64(seed as u64);
            let mut r2 = r1.clone();
            let fast = orthogonal(rows, cols, 0.7, &mut r1);
            let slow = orthogonal_left_looking(rows, cols, 0.7, &mut r2);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&slow), "{rows}x{cols}");
            assert_eq!(r1, r2, "{rows}x{cols}: the generator advanced alike");
        }
    }

    #[test]
    fn orthogonal_has_orthonormal_rows_or_columns_times_gain() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        for (rows, cols) in [(8, 8), (16, 5), (5, 16)] {
            let m = orthogonal(rows, cols, 2.0, &mut rng);
            let by_rows = rows < cols;
            let g = gram(&m, rows, cols, by_rows);
            let k = rows.min(cols);
            for a in 0..k {
                for b in 0..k {
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((g[a * k + b] - want).abs() < 1e-4, "{rows}x{cols} [{a},{b}] = {}", g[a * k + b]);
                }
            }
        }
    }
}
