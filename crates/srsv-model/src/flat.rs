//! All parameters of an [`SrsvNet`] in one flat `f32` arena, with a typed layout.
//!
//! The fused training pass reads weights from the arena and writes gradients into an arena of
//! the same layout; [`FlatParams::gradients`] turns those into Burn's `GradientsParams` (keyed
//! by the parameters' ids) so that Burn's optimiser updates the module.

use std::ops::Range;

use burn::module::{Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::TensorData;

use crate::blocks::fusion_mlp::FusionMlpL;
use crate::blocks::mean_agg::MeanAggL;
use crate::blocks::token_mlp::TokenMlpL;
use crate::config::SrsvConfig;
use crate::decoder::FusionRef;
use crate::encoder::MixerRef;
use crate::net::SrsvNet;

/// One parameter tensor in the arena.
#[derive(Clone, Debug)]
pub struct Slot {
    /// Burn's id of the parameter.
    pub id: ParamId,
    /// Shape.
    pub shape: Vec<usize>,
    /// Where its values live in the arena.
    pub range: Range<usize>,
}

pub use crate::blocks::attention::AttnL;
pub use crate::blocks::head::HeadL;
pub use crate::prim::{LinL, LnL};

/// A self-mixing slot's layout.
#[derive(Clone, Debug)]
pub enum MixL {
    /// Attention.
    Attn(AttnL),
    /// Token-wise MLP.
    Mlp(TokenMlpL),
    /// Mean aggregation.
    Mean(MeanAggL),
}

/// A fusion slot's layout.
#[derive(Clone, Debug)]
pub enum FuseL {
    /// Cross-attention.
    Attn(AttnL),
    /// `MLP_f([x ; ô])`.
    Mlp(FusionMlpL),
    /// Mean aggregation with query ô.
    Mean(MeanAggL),
}

/// Encoder block slots.
#[derive(Clone, Debug)]
pub struct EncL {
    /// Mixing slot.
    pub mix: MixL,
    /// Norm 1.
    pub ln1: LnL,
    /// MLP 1.
    pub fc1: LinL,
    /// MLP 2.
    pub fc2: LinL,
    /// Norm 2.
    pub ln2: LnL,
}

/// Decoder block slots.
#[derive(Clone, Debug)]
pub struct DecL {
    /// Self-mixing slot.
    pub mix: MixL,
    /// Norm 1.
    pub ln1: LnL,
    /// Fusion slot.
    pub fuse: FuseL,
    /// Norm 2.
    pub ln2: LnL,
    /// MLP 1.
    pub fc1: LinL,
    /// MLP 2.
    pub fc2: LinL,
    /// Norm 3.
    pub ln3: LnL,
}

/// f_theta slots.
#[derive(Clone, Debug)]
pub struct ValueL {
    /// ô half.
    pub obs: LinL,
    /// h half.
    pub emb: LinL,
    /// Norm.
    pub ln: LnL,
    /// Output.
    pub out: LinL,
}

/// The layout of every parameter.
#[derive(Clone, Debug)]
pub struct Layout {
    /// Observation norm.
    pub obs_ln: LnL,
    /// Observation embedding.
    pub obs_fc: LinL,
    /// Embedding norm.
    pub emb_ln: LnL,
    /// Encoder blocks.
    pub enc: Vec<EncL>,
    /// MAT value head.
    pub mat_value: Option<HeadL>,
    /// Action embedding (architectures with a decoder).
    pub act: Option<LinL>,
    /// Action embedding norm.
    pub act_ln: Option<LnL>,
    /// Decoder blocks.
    pub dec: Vec<DecL>,
    /// Policy head.
    pub policy: HeadL,
    /// f_theta.
    pub value: Option<ValueL>,
    /// Pre-sigmoid std parameter.
    pub std: Option<Range<usize>>,
}

/// The arena and its layout.
#[derive(Clone, Debug)]
pub struct FlatParams {
    /// Model configuration.
    pub cfg: SrsvConfig,
    /// Values.
    pub data: Vec<f32>,
    /// Every parameter, in arena order.
    pub slots: Vec<Slot>,
    /// Typed layout.
    pub layout: Layout,
}

pub(crate) struct Builder {
    pub(crate) data: Vec<f32>,
    pub(crate) slots: Vec<Slot>,
}

impl Builder {
    pub(crate) fn push<const D: usize>(&mut self, p: &Param<Tensor<D>>) -> Range<usize> {
        let t = p.val();
        let shape = t.dims().to_vec();
        let v: Vec<f32> = t.into_data().try_to_vec::<f32>().expect("f32 parameters");
        let start = self.data.len();
        self.data.extend_from_slice(&v);
        let range = start..self.data.len();
        self.slots.push(Slot { id: p.id, shape, range: range.clone() });
        range
    }

    pub(crate) fn lin(&mut self, l: &burn::nn::Linear) -> LinL {
        let [d_in, d_out] = l.weight.val().dims();
        let w = self.push(&l.weight);
        let b = l.bias.as_ref().map(|b| self.push(b));
        LinL { w, b, d_in, d_out }
    }

    pub(crate) fn ln(&mut self, l: &burn::nn::LayerNorm) -> LnL {
        let g = self.push(&l.gamma);
        let b = self.push(l.beta.as_ref().expect("LayerNorm with bias"));
        LnL { g, b }
    }

    fn attn(&mut self, a: &crate::blocks::attention::Attention) -> AttnL {
        AttnL { q: self.lin(&a.query), k: self.lin(&a.key), v: self.lin(&a.value), o: self.lin(&a.out) }
    }

    fn mlp(&mut self, m: &crate::layers::Mlp) -> TokenMlpL {
        TokenMlpL { fc1: self.lin(&m.fc1), fc2: self.lin(&m.fc2) }
    }

    fn mean(&mut self, g: &crate::blocks::mean_agg::MeanAgg) -> MeanAggL {
        MeanAggL { self_fc: self.lin(&g.self_fc), neigh: self.lin(&g.neigh_fc) }
    }

    fn mixer(&mut self, m: MixerRef<'_>) -> MixL {
        match m {
            MixerRef::Attention(a) => MixL::Attn(self.attn(a)),
            MixerRef::Mlp(m) => MixL::Mlp(self.mlp(m)),
            MixerRef::Mean(g) => MixL::Mean(self.mean(g)),
        }
    }

    fn fusion(&mut self, f: FusionRef<'_>) -> FuseL {
        match f {
            FusionRef::Attention(a) => FuseL::Attn(self.attn(a)),
            FusionRef::Mlp(m) => {
                FuseL::Mlp(FusionMlpL { fc_x: self.lin(&m.fc_x), fc_q: self.lin(&m.fc_q), fc2: self.lin(&m.fc2) })
            }
            FusionRef::Mean(g) => FuseL::Mean(self.mean(g)),
        }
    }

    fn head(&mut self, h: &crate::blocks::head::Head) -> HeadL {
        HeadL { fc1: self.lin(&h.fc1), ln: self.ln(&h.ln), fc2: self.lin(&h.fc2) }
    }
}

impl FlatParams {
    /// Copies every parameter of `net`.
    pub fn new(net: &SrsvNet) -> Self {
        let mut b = Builder { data: Vec::new(), slots: Vec::new() };
        let obs_ln = b.ln(&net.encoder.obs_ln);
        let obs_fc = b.lin(&net.encoder.obs_fc);
        let emb_ln = b.ln(&net.encoder.emb_ln);
        let enc = net
            .encoder
            .blocks
            .iter()
            .map(|e| EncL {
                mix: b.mixer(e.mixer()),
                ln1: b.ln(&e.ln1),
                fc1: b.lin(&e.mlp.fc1),
                fc2: b.lin(&e.mlp.fc2),
                ln2: b.ln(&e.ln2),
            })
            .collect();
        let mat_value = net.mat_value.as_ref().map(|h| b.head(&h.head));
        let act = net.action_embed.as_ref().map(|a| b.lin(&a.fc));
        let act_ln = net.action_embed.as_ref().map(|a| b.ln(&a.ln));
        let dec = net
            .blocks
            .iter()
            .map(|d| DecL {
                mix: b.mixer(d.self_mixer()),
                ln1: b.ln(&d.ln1),
                fuse: b.fusion(d.fusion()),
                ln2: b.ln(&d.ln2),
                fc1: b.lin(&d.mlp.fc1),
                fc2: b.lin(&d.mlp.fc2),
                ln3: b.ln(&d.ln3),
            })
            .collect();
        let policy = b.head(&net.policy_head);
        let value = net.value_mlp.as_ref().map(|v| ValueL {
            obs: b.lin(&v.fc_obs),
            emb: b.lin(&v.fc_emb),
            ln: b.ln(&v.ln),
            out: b.lin(&v.fc_out),
        });
        let std = net.std_param.as_ref().map(|p| b.push(p));
        let layout = Layout { obs_ln, obs_fc, emb_ln, enc, mat_value, act, act_ln, dec, policy, value, std };
        FlatParams { cfg: net.config.clone(), data: b.data, slots: b.slots, layout }
    }

    /// Re-reads the values from `net` (same structure) after an optimiser step.
    pub fn refresh(&mut self, net: &SrsvNet) {
        let fresh = FlatParams::new(net);
        debug_assert_eq!(fresh.data.len(), self.data.len());
        self.data = fresh.data;
        self.slots = fresh.slots;
    }

    /// Burn gradients from a gradient arena of this layout, on `device`.
    pub fn gradients(&self, grads: &[f32], device: &Device) -> GradientsParams {
        let mut g = GradientsParams::new();
        for s in &self.slots {
            let v = grads[s.range.clone()].to_vec();
            match s.shape.len() {
                1 => g.register::<1>(s.id, Tensor::<1>::from_data(TensorData::new(v, [s.shape[0]]), device)),
                2 => {
                    g.register::<2>(s.id, Tensor::<2>::from_data(TensorData::new(v, [s.shape[0], s.shape[1]]), device))
                }
                r => unreachable!("SrSv parameters are 1-D or 2-D, got rank {r}"),
            }
        }
        g
    }
}
