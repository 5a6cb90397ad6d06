//! The token-wise MLP `Linear(d -> d) -> GELU -> Linear(d -> d)` as a mixing slot (SrSv-mlp):
//! the same module as a block's MLP ([`crate::layers::Mlp`]), MAT's gains sqrt 2 and 0.01. It
//! mixes nothing across agents, so token i sees only o_i and the previous action a^{i-1}.
//!
//! The fused forward/backward here are for the slot; the decode step is the same two linears on
//! the decode path's arithmetic ([`decode_into`]).

use crate::kernels::gelu_all;
pub use crate::layers::Mlp as TokenMlp;
use crate::prim::LinL;
use crate::prim::{gelu_bwd, gelu_fwd, lin_apply, lin_apply_into, lin_bwd, lin_bwd_into, lin_fwd};

/// Flat slots of a [`TokenMlp`].
#[derive(Clone, Debug)]
pub struct TokenMlpL {
    /// First layer.
    pub fc1: LinL,
    /// Second layer.
    pub fc2: LinL,
}

/// What the backward needs: the pre-activation and the activation `[m * d]`.
pub struct TokenMlpTape {
    z: Vec<f32>,
    g: Vec<f32>,
}

/// `x` `[m * d]` -> `[m * d]`.
pub fn fused_fwd(w: &[f32], l: &TokenMlpL, m: usize, x: &[f32]) -> (Vec<f32>, TokenMlpTape) {
    let z = lin_fwd(w, &l.fc1, m, x);
    let g = gelu_fwd(&z);
    (lin_fwd(w, &l.fc2, m, &g), TokenMlpTape { z, g })
}

/// The decode step over `m` tokens: `out` `[m * d]` = the slot's output of `x` `[m * d]`.
pub(crate) fn decode_into(w: &[f32], l: &TokenMlpL, m: usize, x: &[f32], out: &mut [f32]) {
    let mut z = lin_apply(w, &l.fc1, m, x);
    gelu_all(&mut z);
    lin_apply_into(w, &l.fc2, m, &z, out);
}

/// Accumulates the weight gradients into `g` and `dx` into `dx_acc`.
#[allow(clippy::too_many_arguments)]
pub fn fused_bwd(
    w: &[f32],
    g: &mut [f32],
    l: &TokenMlpL,
    m: usize,
    x: &[f32],
    t: &TokenMlpTape,
    dout: &[f32],
    dx_acc: &mut [f32],
) {
    let dg = lin_bwd(w, g, &l.fc2, m, &t.g, dout, true).expect("dx");
    let dz = gelu_bwd(&t.z, &dg);
    lin_bwd_into(w, g, &l.fc1, m, x, &dz, dx_acc);
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::nn::Linear;
    use burn::optim::GradientsParams;
    use burn::prelude::*;
    use burn::tensor::TensorData;

    use super::*;
    use crate::blocks::test_util::{lin_l, max_diff, vec_of};
    use crate::init::Init;

    /// Fused forward/backward equal Burn autodiff; a few input-gradient entries equal finite
    /// differences.
    #[test]
    fn fused_equals_autodiff_and_finite_differences() {
        let dev = Device::flex().autodiff();
        let (m, d) = (11, 8);
        let t = TokenMlp::new(&mut Init::new(5, &dev), d);
        let fc2 = Linear {
            weight: Param::from_tensor(t.fc2.weight.val().mul_scalar(50.0).detach().require_grad()),
            bias: t.fc2.bias.clone(),
        };
        let t = TokenMlp { fc2, ..t };
        let mut data = Vec::new();
        let lay = TokenMlpL { fc1: lin_l(&t.fc1, &mut data), fc2: lin_l(&t.fc2, &mut data) };
        let x: Vec<f32> = (0..m * d).map(|k| ((k as f32) * 0.41).sin()).collect();
        let dout: Vec<f32> = (0..m * d).map(|k| ((k as f32) * 0.29).cos()).collect();
        let xt = Tensor::<3>::from_data(TensorData::new(x.clone(), [1, m, d]), &dev).require_grad();
        let y = t.forward(xt.clone());
        let loss = (y.clone() * Tensor::<3>::from_data(TensorData::new(dout.clone(), [1, m, d]), &dev)).sum();
        let grads = loss.backward();
        let gx = vec_of(xt.grad(&grads).unwrap());
        let gp = GradientsParams::from_grads(grads, &t);
        let (out, tape) = fused_fwd(&data, &lay, m, &x);
        assert!(max_diff(&out, &vec_of(y)) < 1e-4, "forward");
        let mut g = vec![0.0; data.len()];
        let mut dx = vec![0.0; m * d];
        fused_bwd(&data, &mut g, &lay, m, &x, &tape, &dout, &mut dx);
        assert!(max_diff(&dx, &gx) < 1e-3, "dx");
        for (name, p, l) in [("fc1", &t.fc1, &lay.fc1), ("fc2", &t.fc2, &lay.fc2)] {
            let want = vec_of(gp.get::<2>(p.weight.id).unwrap());
            assert!(max_diff(&g[l.w.clone()], &want) < 1e-3, "d{name}");
        }
        let loss_at = |x: &[f32]| -> f64 {
            let (o, _) = fused_fwd(&data, &lay, m, x);
            o.iter().zip(&dout).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
        };
        for k in [0usize, 17, m * d - 1] {
            let (mut p, mut q) = (x.clone(), x.clone());
            p[k] += 1e-2;
            q[k] -= 1e-2;
            let fd = (loss_at(&p) - loss_at(&q)) / 2e-2;
            assert!((fd - f64::from(dx[k])).abs() < 2e-2 * fd.abs().max(1.0), "entry {k}: fd {fd} vs {}", dx[k]);
        }
    }
}
