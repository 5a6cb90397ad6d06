//! Action distributions: masked categorical and state-independent Gaussian.
//!
//! Log-probs and entropies are written by hand (Burn has no distributions): categorical via
//! `log_softmax` + `gather`, Gaussian per dimension (MAT keeps one ratio per dimension).

use burn::prelude::*;
use burn::tensor::activation::{log_softmax, sigmoid};

/// Logit given to unavailable actions (MAT's -1e10): they get probability 0.
pub const UNAVAILABLE_LOGIT: f32 = -1e10;

/// `ln(2 pi) / 2`.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// Sets unavailable actions' logits to [`UNAVAILABLE_LOGIT`]; `available` `[B, n, A]`.
pub fn mask_logits(logits: Tensor<3>, available: Option<Tensor<3, Bool>>) -> Tensor<3> {
    match available {
        Some(m) => logits.mask_fill(m.bool_not(), UNAVAILABLE_LOGIT),
        None => logits,
    }
}

/// Log-prob of `actions` `[B, n]` and entropy, both `[B, n]`, under masked `logits` `[B, n, A]`.
pub fn categorical_logp_entropy(masked_logits: Tensor<3>, actions: Tensor<2, Int>) -> (Tensor<2>, Tensor<2>) {
    let logp_all = log_softmax(masked_logits, 2);
    let logp = logp_all.clone().gather(2, actions.unsqueeze_dim::<3>(2)).squeeze_dim::<2>(2);
    // p = 0 exactly for masked actions, and their log-prob is finite, so 0 * log p = 0.
    let entropy = logp_all.clone().exp().mul(logp_all).sum_dim(2).squeeze_dim::<2>(2).neg();
    (logp, entropy)
}

/// MAT's std: `sigma = 0.5 * sigmoid(p)` for the pre-sigmoid parameter `p` `[D]`.
pub fn gaussian_std(p: Tensor<1>) -> Tensor<1> {
    sigmoid(p).mul_scalar(0.5)
}

/// Per-dimension log-prob and entropy `[B, n, D]` of `actions` under N(mean, sigma^2).
pub fn gaussian_logp_entropy(mean: Tensor<3>, sigma: Tensor<1>, actions: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let [b, n, d] = mean.dims();
    let s = sigma.reshape([1, 1, d]).expand([b, n, d]);
    let log_s = s.clone().log();
    let z = (actions - mean).div(s);
    let logp = z.square().mul_scalar(-0.5) - log_s.clone() - HALF_LN_2PI;
    let entropy = log_s + (0.5 + HALF_LN_2PI);
    (logp, entropy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn dev() -> Device {
        Device::flex()
    }

    #[test]
    fn categorical_matches_hand_computation_and_ignores_masked_actions() {
        let logits = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 0.5, 0.5, 9.0], [1, 2, 3]), &dev());
        let avail =
            Tensor::<3, Bool>::from_data(TensorData::new(vec![true, true, true, true, true, false], [1, 2, 3]), &dev());
        let acts = Tensor::<2, Int>::from_data(TensorData::new(vec![2i32, 1], [1, 2]), &dev());
        let (lp, ent) = categorical_logp_entropy(mask_logits(logits, Some(avail)), acts);
        let lp: Vec<f32> = lp.into_data().try_to_vec::<f32>().unwrap();
        let ent: Vec<f32> = ent.into_data().try_to_vec::<f32>().unwrap();
        let z = 1f32.exp() + 2f32.exp() + 3f32.exp();
        assert!((lp[0] - (3.0 - z.ln())).abs() < 1e-5);
        assert!((lp[1] - 0.5f32.ln()).abs() < 1e-5, "two equal available actions: p = 1/2");
        let p: Vec<f32> = [1f32, 2.0, 3.0].iter().map(|x| x.exp() / z).collect();
        let h: f32 = -p.iter().map(|p| p * p.ln()).sum::<f32>();
        assert!((ent[0] - h).abs() < 1e-5);
        assert!((ent[1] - 2f32.ln()).abs() < 1e-5);
    }

    #[test]
    fn gaussian_matches_hand_computation() {
        let mean = Tensor::<3>::from_data(TensorData::new(vec![0.0f32, 1.0], [1, 1, 2]), &dev());
        let p = Tensor::<1>::from_data(TensorData::new(vec![0.0f32, 2.0], [2]), &dev());
        let sigma = gaussian_std(p);
        let acts = Tensor::<3>::from_data(TensorData::new(vec![0.5f32, 0.0], [1, 1, 2]), &dev());
        let (lp, ent) = gaussian_logp_entropy(mean, sigma, acts);
        let lp: Vec<f32> = lp.into_data().try_to_vec::<f32>().unwrap();
        let ent: Vec<f32> = ent.into_data().try_to_vec::<f32>().unwrap();
        let s0 = 0.25f32;
        let s1 = 0.5 / (1.0 + (-2f32).exp());
        let want =
            |x: f32, m: f32, s: f32| -((x - m) / s).powi(2) / 2.0 - s.ln() - 0.5 * (2.0 * std::f32::consts::PI).ln();
        assert!((lp[0] - want(0.5, 0.0, s0)).abs() < 1e-5);
        assert!((lp[1] - want(0.0, 1.0, s1)).abs() < 1e-4);
        assert!((ent[0] - (0.5 + 0.5 * (2.0 * std::f32::consts::PI).ln() + s0.ln())).abs() < 1e-5);
    }
}
