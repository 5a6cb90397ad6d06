//! Global gradient-norm clipping over every parameter (torch's `clip_grad_norm_`).
//!
//! Burn's `GradientClippingConfig::Norm` clips each tensor by its own norm; MAT and MAPPO clip
//! the norm of all gradients together, which keeps the direction of the update.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(p.id) {
            let s = g.square().sum();
            self.sum = Some(match self.sum.take() {
                Some(acc) => acc + s,
                None => s,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    coef: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(p.id) {
            self.grads.register::<D>(p.id, g.mul_scalar(self.coef));
        }
    }
}

/// The global L2 norm of all gradients of `module`.
pub fn global_norm<M: Module>(module: &M, grads: &GradientsParams) -> f32 {
    let mut v = SquaredNorm { grads, sum: None };
    module.visit(&mut v);
    v.sum.map_or(0.0, |s| s.into_scalar::<f32>().sqrt())
}

/// Scales all gradients so their global norm is at most `max_norm`; returns the norm before.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f32) -> f32 {
    let norm = global_norm(module, grads);
    if norm.is_finite() && norm > max_norm {
        let coef = crate::step::clip_coef(norm, max_norm);
        module.visit(&mut Scale { grads, coef });
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::TensorData;

    #[test]
    fn clips_the_norm_of_all_gradients_together() {
        let dev = Device::flex().autodiff();
        dev.seed(1);
        let lin = LinearConfig::new(3, 2).init(&dev);
        let x = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, -2.0, 3.0, 0.5, 0.1, -1.0], [2, 3]), &dev);
        let loss = lin.forward(x).mul_scalar(10.0).sum();
        let mut grads = GradientsParams::from_grads(loss.backward(), &lin);
        let before = global_norm(&lin, &grads);
        // By hand: d loss / d W = 10 * sum_rows x (per output column), d loss / d b = 10 * rows.
        let xs = [1.5f32, -1.9, 2.0];
        let want = (2.0 * xs.iter().map(|v| (10.0 * v).powi(2)).sum::<f32>() + 2.0 * 400.0).sqrt();
        assert!((before - want).abs() < 1e-3 * want, "{before} vs {want}");
        let reported = clip_global_norm(&lin, &mut grads, 1.0);
        assert_eq!(reported, before);
        let after = global_norm(&lin, &grads);
        assert!((after - 1.0).abs() < 1e-4, "{after}");
        // Directions are kept: the weight/bias gradient ratio is unchanged.
        let gw: Vec<f32> = grads.get::<2>(lin.weight.id).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let gb: Vec<f32> =
            grads.get::<1>(lin.bias.as_ref().unwrap().id).unwrap().into_data().try_to_vec::<f32>().unwrap();
        assert!((gw[0] / gb[0] - 1.5 / 2.0).abs() < 1e-4);
    }
}
