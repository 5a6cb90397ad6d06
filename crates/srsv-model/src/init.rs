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

/// A `[rows, cols]` (row-major) matrix with orthonormal rows or columns, times `gain`, as
/// PyTorch's `orthogonal_`: QR of a Gaussian matrix with the signs of R's diagonal made positive
/// (here by modified Gram-Schmidt in f64, which yields exactly that factor).
///
/// Gram-Schmidt runs right-looking: once column `k` is normalised, every later column loses its
/// projection on it. Each column sees the same operations in the same order as the textbook
/// left-looking loop (projections `k = 0, 1, ...`, each dot product summed over rows in order),
/// so the weights are bit-identical to it, but the later columns sit side by side in a row-major
/// tall matrix: the inner loops run across columns (vectorised) and split over threads.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<f32> {
    use rayon::prelude::*;
    let (r, c) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    // Tall r x c Gaussian, drawn column by column, stored row-major: a[i * c + j].
    let mut a = vec![0.0f64; r * c];
    for j in 0..c {
        for i in 0..r {
            a[i * c + j] = StandardNormal.sample(rng);
        }
    }
    // The value `Iterator::sum` starts from, so each dot product equals `(0..r).map(..).sum()`.
    let start: f64 = std::iter::empty::<f64>().sum();
    // Columns per task: enough work to be worth a thread, few enough to share it out.
    const CHUNK: usize = 64;
    for k in 0..c {
        let norm = (0..r).map(|i| a[i * c + k] * a[i * c + k]).sum::<f64>().sqrt().max(1e-300);
        for i in 0..r {
            a[i * c + k] /= norm;
        }
        let rest = c - k - 1;
        if rest == 0 {
            break;
        }
        let q: Vec<f64> = (0..r).map(|i| a[i * c + k]).collect();
        let a_ref = &a;
        // dots[j - k - 1] = <q, a_j>, summed over rows in order.
        let mut dots = vec![start; rest];
        dots.par_chunks_mut(CHUNK).enumerate().for_each(|(t, d)| {
            let j0 = k + 1 + t * CHUNK;
            for (i, &qi) in q.iter().enumerate() {
                let row = &a_ref[i * c + j0..i * c + j0 + d.len()];
                for (s, &x) in d.iter_mut().zip(row) {
                    *s += qi * x;
                }
            }
        });
        a.par_chunks_mut(c).zip(q.par_iter()).for_each(|(row, &qi)| {
            for (x, &dot) in row[k + 1..].iter_mut().zip(&dots) {
                *x -= dot * qi;
            }
        });
    }
    let mut out = vec![0.0f32; rows * cols];
    for row in 0..rows {
        for col in 0..cols {
            // Tall case: out = Q (r = rows); wide case: out = Q^T (r = cols).
            let v = if rows >= cols { a[row * c + col] } else { a[col * c + row] };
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

    /// The textbook left-looking modified Gram-Schmidt `orthogonal` replaced: its weights are
    /// what every stored config and checkpoint was made with.
    fn orthogonal_left_looking(rows: usize, cols: usize, gain: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<f32> {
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

    #[test]
    fn orthogonal_is_bit_identical_to_the_left_looking_loop() {
        for (seed, (rows, cols)) in
            [(1, 1), (1, 7), (7, 1), (64, 64), (200, 65), (65, 200), (3, 130), (300, 129)].into_iter().enumerate()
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
