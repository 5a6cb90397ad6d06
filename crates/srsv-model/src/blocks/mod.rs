//! The blocks networks are made of: what fills the mixing slots of the architecture ablations
//! (attention, token MLP, fusion MLP, mean aggregation; see [`crate::arch`]) and MAT's head.
//!
//! Each file holds one block: its Burn module (the reference), its fused forward and backward
//! on flat buffers, and its decode step, all on one flat layout. They build on the primitives
//! of [`crate::prim`] (linear, LayerNorm, GELU) and import no engine; the engines
//! ([`crate::fused`], [`crate::infer`]) compose them into encoder and decoder blocks, and the
//! tests of every architecture's composition are in `fused` and the crate's integration tests.

pub mod attention;
pub mod fusion_mlp;
pub mod head;
pub mod mean_agg;
pub mod token_mlp;

/// Helpers of the blocks' tests: flat layouts from Burn modules, tensor contents.
#[cfg(test)]
pub(crate) mod test_util {
    use burn::nn::Linear;
    use burn::prelude::*;

    use crate::prim::LinL;

    /// Appends `l`'s weight (and bias) to `data`; returns its slots.
    pub fn lin_l(l: &Linear, data: &mut Vec<f32>) -> LinL {
        let [d_in, d_out] = l.weight.val().dims();
        let s = data.len();
        data.extend(l.weight.val().into_data().try_to_vec::<f32>().unwrap());
        let w = s..data.len();
        let b = l.bias.as_ref().map(|b| {
            let s = data.len();
            data.extend(b.val().into_data().try_to_vec::<f32>().unwrap());
            s..data.len()
        });
        LinL { w, b, d_in, d_out }
    }

    /// A tensor's values.
    pub fn vec_of<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Largest absolute difference.
    pub fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }
}
