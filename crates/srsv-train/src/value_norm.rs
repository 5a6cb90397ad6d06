//! ValueNorm (MAT / MAPPO): a debiased running mean and variance of the value targets.
//!
//! The critic predicts normalised values; targets are normalised with the running statistics,
//! predictions de-normalised for GAE. `beta = 0.99999`, variance floor `1e-2`, updated with every
//! minibatch's raw returns.

use serde::{Deserialize, Serialize};

/// Running statistics of value targets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    beta: f64,
    mean: f64,
    mean_sq: f64,
    debias: f64,
    /// When false, normalise and denormalise are the identity.
    enabled: bool,
}

const EPS: f64 = 1e-5;
const VAR_FLOOR: f64 = 1e-2;

impl ValueNorm {
    /// MAT's ValueNorm (or the identity when `enabled` is false).
    pub fn new(enabled: bool) -> Self {
        ValueNorm { beta: 0.99999, mean: 0.0, mean_sq: 0.0, debias: 0.0, enabled }
    }

    /// Folds a batch of raw returns into the statistics.
    pub fn update(&mut self, returns: &[f32]) {
        if !self.enabled || returns.is_empty() {
            return;
        }
        let n = returns.len() as f64;
        let m = returns.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let sq = returns.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>() / n;
        let w = self.beta;
        self.mean = w * self.mean + (1.0 - w) * m;
        self.mean_sq = w * self.mean_sq + (1.0 - w) * sq;
        self.debias = w * self.debias + (1.0 - w);
    }

    /// Debiased (mean, variance).
    pub fn stats(&self) -> (f64, f64) {
        if !self.enabled {
            return (0.0, 1.0);
        }
        let b = self.debias.max(EPS);
        let mean = self.mean / b;
        let var = (self.mean_sq / b - mean * mean).max(VAR_FLOOR);
        (mean, var)
    }

    /// `(x - mean) / std`.
    pub fn normalize(&self, x: f32) -> f32 {
        let (m, v) = self.stats();
        ((f64::from(x) - m) / v.sqrt()) as f32
    }

    /// `y * std + mean`.
    pub fn denormalize(&self, y: f32) -> f32 {
        let (m, v) = self.stats();
        (f64::from(y) * v.sqrt() + m) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_update_gives_the_batch_statistics_exactly() {
        let mut vn = ValueNorm::new(true);
        vn.update(&[1.0, 3.0, 5.0, 7.0]);
        let (m, v) = vn.stats();
        assert!((m - 4.0).abs() < 1e-9, "debiasing removes the zero start: {m}");
        assert!((v - 5.0).abs() < 1e-6, "{v}");
        assert!((vn.normalize(4.0 + 5f32.sqrt()) - 1.0).abs() < 1e-5);
        assert!((vn.denormalize(vn.normalize(2.5)) - 2.5).abs() < 1e-5);
    }

    #[test]
    fn variance_has_a_floor_and_later_batches_average_in() {
        let mut vn = ValueNorm::new(true);
        vn.update(&[2.0, 2.0]);
        assert!((vn.stats().1 - 1e-2).abs() < 1e-12);
        vn.update(&[4.0, 4.0]);
        // beta ~ 1: two batches weigh (almost) equally after debiasing.
        assert!((vn.stats().0 - 3.0).abs() < 1e-4, "{:?}", vn.stats());
        let off = ValueNorm::new(false);
        assert_eq!(off.normalize(3.0), 3.0);
    }
}
