//! PPO's loss terms, once: the clipped surrogate, the entropy bonus and the clipped Huber value
//! loss with their gradients, as the fused passes of every algorithm differentiate them
//! ([`PpoTerms`], an [`Objective`]); and the same value terms on Burn tensors for the autodiff
//! engine ([`huber`], [`value_loss`]). Tests check the two forms against each other through
//! whole networks (`ppo.rs`, `algo/mappo.rs`).
//!
//! Per log-probability unit (a token's, or one per action dimension) with
//! `rho = exp(lp - lp_old)`, advantage `A` and mask `m`, divided by the active count `P`:
//!
//! ```text
//! policy  = -m min(rho A, clip(rho, 1 - eps, 1 + eps) A) / P
//! entropy = -c_ent m H / P
//! value   =  c_v m w max(huber(R~ - v), huber(R~ - v_clip)) / V,  v_clip = v_old + clip(v - v_old, -eps, eps)
//! ```
//! (`w`: the weight of a sampled value branch, else 1; `V`: the value mask's count).

use burn::prelude::*;
use srsv_model::objective::{Objective, Tokens};

use crate::config::{Huber, PpoSection};
use crate::error::{Error, Result};

/// PPO's loss settings, as the fused passes read them.
#[derive(Clone, Copy, Debug)]
pub struct LossCoefs {
    /// Ratio (and value) clip epsilon.
    pub clip: f32,
    /// Entropy bonus coefficient (divided by the action dimensions where
    /// `ppo.entropy_mean_over_dims` averages).
    pub entropy_coef: f32,
    /// Value loss coefficient.
    pub value_coef: f32,
    /// Huber delta.
    pub huber_delta: f32,
    /// Clip the value change.
    pub value_clip: bool,
    /// MAT's Huber: no loss below `-huber_delta` (its linear branch only covers `e > delta`).
    pub huber_mat: bool,
}

impl LossCoefs {
    /// The coefficients of `[ppo]` for actions of `width` dimensions.
    pub fn new(c: &PpoSection, width: usize) -> Self {
        LossCoefs {
            clip: c.clip,
            entropy_coef: entropy_coef(c, width),
            value_coef: c.value_coef,
            huber_delta: c.huber_delta,
            value_clip: c.value_clip,
            huber_mat: c.huber == Huber::Mat,
        }
    }
}

/// The entropy coefficient applied to the per-agent entropy summed over `width` action
/// dimensions: `ppo.entropy_mean_over_dims` averages instead (MAT's MuJoCo runs), the same
/// gradient as the sum with the coefficient divided by the dimensions.
pub fn entropy_coef(c: &PpoSection, width: usize) -> f32 {
    if c.entropy_mean_over_dims { c.entropy_coef / width.max(1) as f32 } else { c.entropy_coef }
}

/// Huber loss of an error and its derivative (`mat`: MAT's version, zero below `-delta`).
pub fn huber_term(e: f32, delta: f32, mat: bool) -> (f32, f32) {
    let a = e.abs();
    if a <= delta {
        (0.5 * e * e, e)
    } else if mat && e < 0.0 {
        (0.0, 0.0)
    } else {
        (delta * (a - 0.5 * delta), delta * e.signum())
    }
}

/// Clipped surrogate of one log-prob: its gradient and (loss, kl, clipped) contributions.
pub fn surrogate_term(lp: f32, old: f32, adv: f32, mask: f32, count: f32, clip: f32) -> (f32, (f64, f64, f64)) {
    let lr = lp - old;
    let ratio = lr.exp();
    let s1 = ratio * adv;
    let rc = ratio.clamp(1.0 - clip, 1.0 + clip);
    let s2 = rc * adv;
    let inside = ratio > 1.0 - clip && ratio < 1.0 + clip;
    // d min(s1, s2) / d lp: rho A through the unclipped branch, or through the clipped one
    // while the ratio is inside the clip range; 0 where the clip is active.
    let dmin = if s1 <= s2 || inside { ratio * adv } else { 0.0 };
    let grad = -mask / count * dmin;
    let loss = -f64::from(mask * s1.min(s2));
    let kl = f64::from(mask * ((ratio - 1.0) - lr));
    let clipped = if (ratio - 1.0).abs() > clip { f64::from(mask) } else { 0.0 };
    (grad, (loss, kl, clipped))
}

/// The value loss of one prediction `v` (rollout value `v_old`, normalised return `target`)
/// and its derivative with respect to `v`: the larger of the Huber losses of the prediction
/// and of its clipped change (`value_clip`), else the prediction's.
pub fn value_term(v: f32, v_old: f32, target: f32, c: &LossCoefs) -> (f32, f32) {
    let (he, de) = huber_term(target - v, c.huber_delta, c.huber_mat);
    if !c.value_clip {
        return (he, -de);
    }
    let dlt = v - v_old;
    let inside = dlt > -c.clip && dlt < c.clip;
    let vc = v_old + dlt.clamp(-c.clip, c.clip);
    let (hc, dc) = huber_term(target - vc, c.huber_delta, c.huber_mat);
    if he >= hc { (he, -de) } else { (hc, if inside { -dc } else { 0.0 }) }
}

/// One minibatch's PPO data, per batch token (`[tokens]`; log-probs `[tokens * units]`).
#[derive(Clone, Copy, Debug)]
pub struct PpoData<'a> {
    /// Rollout log-probs.
    pub old_log_prob: &'a [f32],
    /// Normalised advantages.
    pub advantages: &'a [f32],
    /// Rollout values (normalised scale).
    pub old_values: &'a [f32],
    /// Normalised returns.
    pub targets: &'a [f32],
    /// 1 where a token's policy loss counts.
    pub policy_mask: &'a [f32],
    /// 1 where a token's value loss counts.
    pub value_mask: &'a [f32],
    /// Per-token ratio clip (A2PO's per-agent epsilon); `None`: [`LossCoefs::clip`].
    pub ratio_clip: Option<&'a [f32]>,
}

/// The PPO objective of one minibatch: what the fused passes differentiate.
#[derive(Clone, Copy, Debug)]
pub struct PpoTerms<'a> {
    data: PpoData<'a>,
    coefs: LossCoefs,
    units: usize,
    p_count: f32,
    v_count: f32,
}

/// Sums of the loss terms over tokens (means once divided by the counts: [`PpoTerms::means`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct PpoSums {
    policy: f64,
    value: f64,
    entropy: f64,
    kl: f64,
    clipped: f64,
}

/// A minibatch's losses, as means.
#[derive(Clone, Copy, Debug)]
pub struct PpoLosses {
    /// `L_pi - c_ent H + c_v L_v`.
    pub total: f64,
    /// Clipped surrogate loss.
    pub policy: f64,
    /// Value loss.
    pub value: f64,
    /// Mean entropy.
    pub entropy: f64,
    /// Approximate KL, `E[(rho - 1) - log rho]` per unit.
    pub approx_kl: f64,
    /// Fraction of units whose ratio is outside the clip range.
    pub clip_fraction: f64,
}

impl<'a> PpoTerms<'a> {
    /// The objective over `tokens` tokens of `units` log-probabilities each; every slice of
    /// `data` is checked against those sizes.
    pub fn new(data: PpoData<'a>, coefs: LossCoefs, tokens: usize, units: usize) -> Result<Self> {
        for (name, len, want) in [
            ("old_log_prob", data.old_log_prob.len(), tokens * units),
            ("advantages", data.advantages.len(), tokens),
            ("old_values", data.old_values.len(), tokens),
            ("targets", data.targets.len(), tokens),
            ("policy_mask", data.policy_mask.len(), tokens),
            ("value_mask", data.value_mask.len(), tokens),
            ("ratio_clip", data.ratio_clip.map_or(tokens, <[f32]>::len), tokens),
        ] {
            if len != want {
                return Err(Error::Internal(format!("{name} has {len} values, expected {want}")));
            }
        }
        Ok(PpoTerms {
            data,
            coefs,
            units,
            p_count: data.policy_mask.iter().sum::<f32>().max(1.0),
            v_count: data.value_mask.iter().sum::<f32>().max(1.0),
        })
    }

    /// The means of summed terms: policy and entropy over the policy count, the value over
    /// the value count, the diagnostics per unit.
    pub fn means(&self, s: &PpoSums) -> PpoLosses {
        let (pc, vc) = (f64::from(self.p_count), f64::from(self.v_count));
        let (policy, value, entropy) = (s.policy / pc, s.value / vc, s.entropy / pc);
        let c = &self.coefs;
        PpoLosses {
            total: policy - f64::from(c.entropy_coef) * entropy + f64::from(c.value_coef) * value,
            policy,
            value,
            entropy,
            approx_kl: s.kl / (pc * self.units as f64),
            clip_fraction: s.clipped / (pc * self.units as f64),
        }
    }
}

impl Objective for PpoTerms<'_> {
    type Sums = PpoSums;

    fn merge(total: &mut PpoSums, part: PpoSums) {
        total.policy += part.policy;
        total.value += part.value;
        total.entropy += part.entropy;
        total.kl += part.kl;
        total.clipped += part.clipped;
    }

    fn policy(&self, t: Tokens<'_>, lp: &[f32], ent: &[f32], dlp: &mut [f32], dent: &mut [f32], s: &mut PpoSums) {
        let (d, c, u) = (&self.data, &self.coefs, t.units);
        debug_assert_eq!(u, self.units, "the pass's units per token");
        for (k, bk) in t.pairs() {
            let (adv, pm) = (d.advantages[bk], d.policy_mask[bk]);
            let eps = d.ratio_clip.map_or(c.clip, |rc| rc[bk]);
            for j in 0..u {
                let (g, (loss, kl, clipped)) =
                    surrogate_term(lp[k * u + j], d.old_log_prob[bk * u + j], adv, pm, self.p_count, eps);
                dlp[k * u + j] = g;
                s.policy += loss;
                s.kl += kl;
                s.clipped += clipped;
                s.entropy += f64::from(ent[k * u + j] * pm);
            }
            dent[k] = -c.entropy_coef * pm / self.p_count;
        }
    }

    fn value(&self, t: Tokens<'_>, values: &[f32], weight: &[f32], dvalues: &mut [f32], s: &mut PpoSums) {
        let (d, c) = (&self.data, &self.coefs);
        for (k, bk) in t.pairs() {
            let wk = weight[k % t.n];
            if wk == 0.0 {
                continue;
            }
            let (hv, dv) = value_term(values[k], d.old_values[bk], d.targets[bk], c);
            let vm = d.value_mask[bk];
            s.value += f64::from(hv * vm * wk);
            dvalues[k] = c.value_coef * vm * wk / self.v_count * dv;
        }
    }
}

/// The error of a gradient step whose total loss is not finite (every engine's message).
pub fn diverged(total: f64, policy: f64, value: f64, entropy: f64) -> Error {
    Error::Diverged(format!(
        "non-finite loss {total} (policy {policy}, value {value}, entropy {entropy}) (lower ppo.lr or ppo.max_grad_norm)"
    ))
}

/// The Huber loss of each error (`mat`: MAT's, zero below `-delta`), on tensors.
pub fn huber<const D: usize>(e: Tensor<D>, delta: f32, mat: bool) -> Tensor<D> {
    // quad = min(|e|, delta): huber = quad^2 / 2 + delta * (|e| - quad).
    let a = e.clone().abs();
    let quad = a.clone().clamp_max(delta);
    let h = quad.clone().square().mul_scalar(0.5) + (a - quad).mul_scalar(delta);
    if mat { h * e.greater_equal_elem(-delta).float() } else { h }
}

/// [`value_term`]'s loss on tensors: `max(huber(R~ - v), huber(R~ - v_clip))` elementwise
/// (`ppo.value_clip`), else `huber(R~ - v)`.
pub fn value_loss<const D: usize>(values: Tensor<D>, old: Tensor<D>, targets: Tensor<D>, c: &PpoSection) -> Tensor<D> {
    let mat = c.huber == Huber::Mat;
    let err = targets.clone() - values.clone();
    if c.value_clip {
        let v_clip = old.clone() + (values - old).clamp(-c.clip, c.clip);
        huber(err, c.huber_delta, mat).max_pair(huber(targets - v_clip, c.huber_delta, mat))
    } else {
        huber(err, c.huber_delta, mat)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coefs(value_clip: bool, huber_mat: bool) -> LossCoefs {
        LossCoefs { clip: 0.2, entropy_coef: 0.01, value_coef: 1.0, huber_delta: 10.0, value_clip, huber_mat }
    }

    #[test]
    fn huber_is_quadratic_then_linear_on_tensors_and_scalars() {
        let dev = Device::flex();
        let e = Tensor::<2>::from_data(TensorData::new(vec![-30.0f32, -3.0, 0.5, 30.0], [1, 4]), &dev);
        let h: Vec<f32> = huber(e.clone(), 10.0, false).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(h, vec![250.0, 4.5, 0.125, 250.0]);
        let h: Vec<f32> = huber(e, 10.0, true).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(h, vec![0.0, 4.5, 0.125, 250.0]);
        for (x, want) in [(-30.0, (0.0, 0.0)), (-3.0, (4.5, -3.0)), (0.5, (0.125, 0.5)), (12.0, (70.0, 10.0))] {
            assert_eq!(huber_term(x, 10.0, true), want);
        }
        assert_eq!(huber_term(-30.0, 10.0, false), (250.0, -10.0));
    }

    /// Each scalar term's derivative is its loss's slope (central differences), on every branch
    /// of the clips; the tensor value loss equals the scalar one.
    #[test]
    fn scalar_terms_have_their_losses_slopes() {
        let h = 1e-3f64;
        for &(lp, old, adv) in
            &[(0.1f32, 0.0f32, 1.5f32), (0.5, 0.0, 1.0), (-0.5, 0.0, 1.0), (0.5, 0.0, -1.0), (-0.5, 0.0, -2.0)]
        {
            let f = |x: f32| surrogate_term(x, old, adv, 1.0, 4.0, 0.2).1.0 / 4.0;
            let num = (f(lp + h as f32) - f(lp - h as f32)) / (2.0 * h);
            let (g, _) = surrogate_term(lp, old, adv, 1.0, 4.0, 0.2);
            assert!((f64::from(g) - num).abs() < 1e-3, "surrogate at {lp}/{adv}: {g} vs {num}");
        }
        let dev = Device::flex();
        for (clip, mat) in [(true, false), (true, true), (false, false)] {
            let c = coefs(clip, mat);
            let ppo = PpoSection {
                value_clip: clip,
                huber: if mat { Huber::Mat } else { Huber::Symmetric },
                ..PpoSection::default()
            };
            let cases =
                [(0.3f32, 0.0f32, 0.5f32), (0.05, 0.0, 0.5), (-0.4, 0.0, -25.0), (0.1, 0.0, 30.0), (-0.1, 0.3, -0.2)];
            for &(v, v_old, tgt) in &cases {
                let f = |x: f32| f64::from(value_term(x, v_old, tgt, &c).0);
                let num = (f(v + h as f32) - f(v - h as f32)) / (2.0 * h);
                let (_, d) = value_term(v, v_old, tgt, &c);
                assert!((f64::from(d) - num).abs() < 2e-2, "value at {v}/{v_old}/{tgt}: {d} vs {num}");
            }
            let t = |i: usize| {
                let x: Vec<f32> = cases.iter().map(|c| [c.0, c.1, c.2][i]).collect();
                Tensor::<1>::from_data(TensorData::new(x, [cases.len()]), &dev)
            };
            let tensor: Vec<f32> = value_loss(t(0), t(1), t(2), &ppo).into_data().try_to_vec::<f32>().unwrap();
            let scalar: Vec<f32> = cases.iter().map(|&(v, o, g)| value_term(v, o, g, &c).0).collect();
            let ppo_coefs = LossCoefs::new(&ppo, 1);
            assert_eq!((ppo_coefs.value_clip, ppo_coefs.huber_mat), (clip, mat));
            for (a, b) in tensor.iter().zip(&scalar) {
                assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "tensor {a} vs scalar {b}");
            }
        }
    }

    #[test]
    fn terms_check_their_sizes() {
        let x = [0.0f32; 4];
        let data = PpoData {
            old_log_prob: &x,
            advantages: &x,
            old_values: &x,
            targets: &x,
            policy_mask: &x,
            value_mask: &x[..3],
            ratio_clip: None,
        };
        let e = PpoTerms::new(data, coefs(true, false), 4, 1).unwrap_err().to_string();
        assert!(e.contains("value_mask has 3 values, expected 4"), "{e}");
        assert!(PpoTerms::new(PpoData { value_mask: &x, ..data }, coefs(true, false), 4, 1).is_ok());
    }
}
