//! SrSv-mlp's fusion slot: `MLP_f([x ; ô]) = Linear(d -> d)(GELU(Linear(2d -> d)([x ; ô])))`,
//! read with the query agent's ô as residual, `LN(ô + MLP_f([x ; ô]))`.
//!
//! The first layer is stored as its two halves, `W_x x + W_q ô + b`, so the ô half is computed
//! once per agent and gathered for every token that queries that agent (as the cross-attention
//! projects its queries once).

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::gelu;

use crate::init::{GAIN_ACT, GAIN_DEFAULT, Init};
use crate::kernels::{axpy, gelu_all};
use crate::layers::lin3;
use crate::prim::LinL;
use crate::prim::{gelu_bwd, gelu_fwd, lin_apply, lin_apply_into, lin_bwd, lin_bwd_into, lin_fwd};

/// The fusion MLP.
#[derive(Module, Debug)]
pub struct FusionMlp {
    /// Action-stream half of the first layer (with the bias).
    pub fc_x: Linear,
    /// ô half of the first layer (no bias).
    pub fc_q: Linear,
    /// Second layer.
    pub fc2: Linear,
}

impl FusionMlp {
    /// One orthogonal `[2d, d]` first layer (gain sqrt 2) split in halves, second layer gain 0.01.
    pub fn new(init: &mut Init, d: usize) -> Self {
        let (fc_x, fc_q) = init.split_linear(d, d, d, GAIN_ACT);
        FusionMlp { fc_x, fc_q, fc2: init.linear(d, d, GAIN_DEFAULT, true) }
    }

    /// The ô half for every agent, `[B, n, d] -> [B, n, d]`.
    pub fn project_query(&self, rep: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc_q, rep)
    }

    /// `x` `[B, L, d]` with the gathered ô halves `q_part` `[B, L, d]`: `[B, L, d]`.
    pub fn forward(&self, x: Tensor<3>, q_part: Tensor<3>) -> Tensor<3> {
        lin3(&self.fc2, gelu(lin3(&self.fc_x, x) + q_part))
    }
}

/// Flat slots of a [`FusionMlp`].
#[derive(Clone, Debug)]
pub struct FusionMlpL {
    /// Stream half (bias).
    pub fc_x: LinL,
    /// ô half.
    pub fc_q: LinL,
    /// Second layer.
    pub fc2: LinL,
}

/// The decode step over `r` tokens `x` `[r * d]`: token `row` reads the ô half `q_part` of agent
/// `qi[row]` (`q_part` `[agents * d]`, [`FusionMlpL::fc_q`] of each agent's ô); writes `out`
/// `[r * d]`.
pub(crate) fn decode_into(w: &[f32], l: &FusionMlpL, x: &[f32], q_part: &[f32], qi: &[usize], out: &mut [f32]) {
    let (r, d) = (qi.len(), l.fc_x.d_out);
    let mut z = lin_apply(w, &l.fc_x, r, x);
    for row in 0..r {
        axpy(1.0, &q_part[qi[row] * d..(qi[row] + 1) * d], &mut z[row * d..(row + 1) * d]);
    }
    gelu_all(&mut z);
    lin_apply_into(w, &l.fc2, r, &z, out);
}

/// What the backward needs.
pub struct FusionMlpTape {
    z: Vec<f32>,
    g: Vec<f32>,
}

/// `x` `[m * d]` and the gathered ô halves `qg` `[m * d]` -> `[m * d]`.
pub fn fused_fwd(w: &[f32], l: &FusionMlpL, m: usize, x: &[f32], qg: &[f32]) -> (Vec<f32>, FusionMlpTape) {
    let mut z = lin_fwd(w, &l.fc_x, m, x);
    crate::prim::add_into(&mut z, qg);
    let g = gelu_fwd(&z);
    (lin_fwd(w, &l.fc2, m, &g), FusionMlpTape { z, g })
}

/// Accumulates the weight gradients of `fc_x`, `fc2` into `g` and `dx` into `dx_acc`; returns
/// the gradient of the gathered ô halves (the caller scatters it and runs `fc_q`'s backward).
#[allow(clippy::too_many_arguments)]
pub fn fused_bwd(
    w: &[f32],
    g: &mut [f32],
    l: &FusionMlpL,
    m: usize,
    x: &[f32],
    t: &FusionMlpTape,
    dout: &[f32],
    dx_acc: &mut [f32],
) -> Vec<f32> {
    let dg = lin_bwd(w, g, &l.fc2, m, &t.g, dout, true).expect("dx");
    let dz = gelu_bwd(&t.z, &dg);
    lin_bwd_into(w, g, &l.fc_x, m, x, &dz, dx_acc);
    dz
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::optim::GradientsParams;
    use burn::tensor::TensorData;

    use super::*;
    use crate::blocks::test_util::{lin_l, max_diff, vec_of};

    /// Fused forward/backward equal Burn autodiff; a few input-gradient entries equal finite
    /// differences.
    #[test]
    fn fused_equals_autodiff_and_finite_differences() {
        let dev = Device::flex().autodiff();
        let (m, d) = (13, 8);
        let f = FusionMlp::new(&mut Init::new(3, &dev), d);
        // Larger output weights so that the check is not satisfied by tiny outputs.
        let fc2 = Linear {
            weight: Param::from_tensor(f.fc2.weight.val().mul_scalar(50.0).detach().require_grad()),
            bias: f.fc2.bias.clone(),
        };
        let f = FusionMlp { fc2, ..f };
        let mut data = Vec::new();
        let lay = FusionMlpL {
            fc_x: lin_l(&f.fc_x, &mut data),
            fc_q: lin_l(&f.fc_q, &mut data),
            fc2: lin_l(&f.fc2, &mut data),
        };
        let x: Vec<f32> = (0..m * d).map(|k| ((k as f32) * 0.37).sin()).collect();
        let rep: Vec<f32> = (0..m * d).map(|k| ((k as f32) * 0.19).cos()).collect();
        let dout: Vec<f32> = (0..m * d).map(|k| ((k as f32) * 0.53).sin()).collect();
        let t3 = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [1, m, d]), &dev).require_grad();
        let (xt, rt) = (t3(&x), t3(&rep));
        let y = f.forward(xt.clone(), f.project_query(rt.clone()));
        let loss = (y.clone() * Tensor::<3>::from_data(TensorData::new(dout.clone(), [1, m, d]), &dev)).sum();
        let grads = loss.backward();
        let (gx, gr) = (vec_of(xt.grad(&grads).unwrap()), vec_of(rt.grad(&grads).unwrap()));
        let gp = GradientsParams::from_grads(grads, &f);
        let qg = lin_fwd(&data, &lay.fc_q, m, &rep);
        let (out, tape) = fused_fwd(&data, &lay, m, &x, &qg);
        assert!(max_diff(&out, &vec_of(y)) < 1e-4, "forward");
        let mut g = vec![0.0; data.len()];
        let mut dx = vec![0.0; m * d];
        let dqg = fused_bwd(&data, &mut g, &lay, m, &x, &tape, &dout, &mut dx);
        let mut drep = vec![0.0; m * d];
        crate::prim::lin_bwd_into(&data, &mut g, &lay.fc_q, m, &rep, &dqg, &mut drep);
        assert!(max_diff(&dx, &gx) < 1e-3, "dx");
        assert!(max_diff(&drep, &gr) < 1e-3, "d ô");
        for (name, p, l) in [("fc_x", &f.fc_x, &lay.fc_x), ("fc_q", &f.fc_q, &lay.fc_q), ("fc2", &f.fc2, &lay.fc2)] {
            let want = vec_of(gp.get::<2>(p.weight.id).unwrap());
            assert!(max_diff(&g[l.w.clone()], &want) < 1e-3, "d{name}");
        }
        let loss_at = |x: &[f32]| -> f64 {
            let (o, _) = fused_fwd(&data, &lay, m, x, &qg);
            o.iter().zip(&dout).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
        };
        for k in [0usize, 9, m * d - 1] {
            let (mut p, mut q) = (x.clone(), x.clone());
            p[k] += 1e-2;
            q[k] -= 1e-2;
            let fd = (loss_at(&p) - loss_at(&q)) / 2e-2;
            assert!((fd - f64::from(dx[k])).abs() < 2e-2 * fd.abs().max(1.0), "entry {k}: fd {fd} vs {}", dx[k]);
        }
    }
}
