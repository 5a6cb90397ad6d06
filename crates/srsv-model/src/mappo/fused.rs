//! MAPPO's feed-forward training pass with a hand-written backward, on a flat copy of the
//! weights: the actor's and the critic's trunks walk the same [`TrunkL`] description that the
//! Burn module and the rollout path are built from (input LN, `[Linear -> act -> LN] x layers`).
//!
//! Rows are independent agent-steps, split into fixed chunks whose gradients are summed in
//! order, so the result is the same on any number of threads. What it differentiates is an
//! [`Objective`] of the actor's joint log-probability and entropy and the critic's value per
//! row (the training crate's PPO terms, tested there equal to Burn's autodiff).

use std::ops::Range;

use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::TensorData;
use rayon::prelude::*;

use super::net::{MappoNet, Trunk};
use super::{Activation, MappoConfig};
use crate::config::ActionKind;
use crate::error::ModelError;
use crate::flat::{Builder, Slot};
use crate::heads::UNAVAILABLE_LOGIT;
use crate::net::HostActions;
use crate::objective::{Objective, Tokens};
use crate::prim::{LinL, LnL, LnTape, add_into, lin_bwd, lin_fwd, ln_bwd, ln_fwd};

/// Rows per parallel chunk (fixed: the summation order never depends on the thread count).
const CHUNK_ROWS: usize = 256;
/// `ln(2 pi) / 2`.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// A trunk's slots.
#[derive(Clone, Debug)]
pub struct TrunkL {
    /// Input LayerNorm.
    pub input_norm: LnL,
    /// Hidden layers and their LayerNorms.
    pub layers: Vec<(LinL, LnL)>,
    /// The GRU's input and hidden maps and the LayerNorm after it (`rmappo`: the rollout path
    /// reads them; the fused pass refuses a recurrent network).
    pub gru: Option<(LinL, LinL, LnL)>,
}

/// Flat copy of a [`MappoNet`]: actor parameters first, then the critic's. [`MappoFlat::new`]
/// (the fused training pass) takes feed-forward networks only; [`MappoFlat::read`] (the rollout
/// path) also holds the GRU.
#[derive(Clone, Debug)]
pub struct MappoFlat {
    /// Network configuration.
    pub cfg: MappoConfig,
    /// Values.
    pub data: Vec<f32>,
    /// Every parameter, in arena order.
    pub slots: Vec<Slot>,
    /// Slots `0..actor_slots` belong to the actor, the rest to the critic.
    pub actor_slots: usize,
    pub(super) actor: TrunkL,
    pub(super) head: LinL,
    pub(super) log_std: Option<Range<usize>>,
    pub(super) critic: TrunkL,
    pub(super) value: LinL,
}

fn trunk_layout(b: &mut Builder, t: &Trunk) -> TrunkL {
    let input_norm = b.ln(&t.input_norm);
    let layers = t.linears.iter().zip(&t.norms).map(|(l, n)| (b.lin(l), b.ln(n))).collect();
    let gru = match (&t.gru, &t.gru_norm) {
        (Some(g), Some(n)) => Some((b.lin(&g.input), b.lin(&g.hidden), b.ln(n))),
        _ => None,
    };
    TrunkL { input_norm, layers, gru }
}

impl MappoFlat {
    /// Copies every parameter of `net` (feed-forward only: the GRU has no fused backward).
    pub fn new(net: &MappoNet) -> Result<Self, ModelError> {
        if net.config.recurrent {
            return Err(ModelError::Config("the fused MAPPO pass is feed-forward; rmappo trains with autodiff".into()));
        }
        Ok(MappoFlat::read(net))
    }

    /// Copies every parameter of `net`, the GRU's too (the rollout path's arena).
    pub(super) fn read(net: &MappoNet) -> Self {
        let mut b = Builder { data: Vec::new(), slots: Vec::new() };
        let actor = trunk_layout(&mut b, &net.actor.trunk);
        let head = b.lin(&net.actor.head);
        let log_std = net.actor.log_std.as_ref().map(|p| b.push(p));
        let actor_slots = b.slots.len();
        let critic = trunk_layout(&mut b, &net.critic.trunk);
        let value = b.lin(&net.critic.head);
        MappoFlat {
            cfg: net.config.clone(),
            data: b.data,
            slots: b.slots,
            actor_slots,
            actor,
            head,
            log_std,
            critic,
            value,
        }
    }

    /// Re-reads the values from `net` (same structure) after an optimiser step.
    pub fn refresh(&mut self, net: &MappoNet) -> Result<(), ModelError> {
        let fresh = MappoFlat::new(net)?;
        self.data = fresh.data;
        self.slots = fresh.slots;
        Ok(())
    }

    fn group(&self, actor: bool) -> &[Slot] {
        if actor { &self.slots[..self.actor_slots] } else { &self.slots[self.actor_slots..] }
    }

    /// The L2 norm of one group's gradients (`actor`: the actor's, else the critic's).
    pub fn group_norm(&self, grads: &[f32], actor: bool) -> f32 {
        let sq: f64 =
            self.group(actor).iter().flat_map(|s| &grads[s.range.clone()]).map(|&g| f64::from(g) * f64::from(g)).sum();
        sq.sqrt() as f32
    }

    /// One group's gradients as Burn's, scaled by `scale`, on `device`.
    pub fn gradients(&self, grads: &[f32], actor: bool, scale: f32, device: &Device) -> GradientsParams {
        let mut g = GradientsParams::new();
        for s in self.group(actor) {
            let v: Vec<f32> = grads[s.range.clone()].iter().map(|x| x * scale).collect();
            match s.shape.len() {
                1 => g.register::<1>(s.id, Tensor::<1>::from_data(TensorData::new(v, [s.shape[0]]), device)),
                2 => {
                    g.register::<2>(s.id, Tensor::<2>::from_data(TensorData::new(v, [s.shape[0], s.shape[1]]), device))
                }
                r => unreachable!("MAPPO parameters are 1-D or 2-D, got rank {r}"),
            }
        }
        g
    }
}

/// A minibatch of agent-steps: the inputs of both networks (`[rows]` unless said otherwise).
#[derive(Clone, Copy, Debug)]
pub struct MappoRows<'a> {
    /// Agent-steps.
    pub rows: usize,
    /// `[rows * obs_dim]`.
    pub obs: &'a [f32],
    /// `[rows * state_dim]`.
    pub states: &'a [f32],
    /// Taken actions `[rows]` or `[rows * D]`.
    pub actions: HostActions<'a>,
    /// `[rows * A]` availability (discrete).
    pub available: Option<&'a [bool]>,
}

struct TrunkTape {
    input: LnTape,
    layers: Vec<(Vec<f32>, Vec<f32>, LnTape)>,
    out: Vec<f32>,
}

fn trunk_fwd(w: &[f32], t: &TrunkL, act: Activation, m: usize, d_in: usize, x: &[f32]) -> TrunkTape {
    debug_assert!(t.gru.is_none(), "the fused MAPPO pass is feed-forward (MappoFlat::new refuses a GRU)");
    let (mut h, input) = ln_fwd(w, &t.input_norm, d_in, x);
    let mut layers = Vec::with_capacity(t.layers.len());
    for (lin, ln) in &t.layers {
        let mut a = lin_fwd(w, lin, m, &h);
        a.iter_mut().for_each(|v| *v = act.apply(*v));
        let (next, tape) = ln_fwd(w, ln, lin.d_out, &a);
        layers.push((std::mem::replace(&mut h, next), a, tape));
    }
    TrunkTape { input, layers, out: h }
}

#[allow(clippy::too_many_arguments)] // the forward's inputs and its tape, as at the call sites
fn trunk_bwd(
    w: &[f32],
    g: &mut [f32],
    t: &TrunkL,
    act: Activation,
    m: usize,
    d_in: usize,
    tape: &TrunkTape,
    dout: Vec<f32>,
) {
    let mut dh = dout;
    for ((lin, ln), (h_in, a, lt)) in t.layers.iter().zip(&tape.layers).rev() {
        let mut dz = ln_bwd(w, g, ln, lin.d_out, lt, &dh);
        dz.iter_mut().zip(a).for_each(|(d, &y)| *d *= act.grad_from_output(y));
        dh = lin_bwd(w, g, lin, m, h_in, &dz, true).expect("dx requested");
    }
    ln_bwd(w, g, &t.input_norm, d_in, &tape.input, &dh);
}

fn chunk<O: Objective>(
    p: &MappoFlat,
    b: &MappoRows<'_>,
    obj: &O,
    rows: &[usize],
    r0: usize,
    m: usize,
) -> (Vec<f32>, O::Sums) {
    let cfg = &p.cfg;
    let (w, act) = (&p.data[..], cfg.activation);
    let mut g = vec![0.0f32; p.data.len()];
    let mut sums = O::Sums::default();
    let toks = Tokens { rows, n: 1, units: 1 };

    // Actor: the joint log-probability and entropy of each row, the objective's gradients.
    let obs = &b.obs[r0 * cfg.obs_dim..(r0 + m) * cfg.obs_dim];
    let tape = trunk_fwd(w, &p.actor, act, m, cfg.obs_dim, obs);
    let mut out = lin_fwd(w, &p.head, m, &tape.out);
    // The Gaussian mean (`mean_tanh`, continuous actions only: `MappoConfig::validate`): tanh of
    // the head, whose derivative is 1 - mean^2.
    let tanh_mean = cfg.mean_tanh;
    if tanh_mean {
        out.iter_mut().for_each(|x| *x = x.tanh());
    }
    let mut dout = vec![0.0f32; out.len()];
    let (mut lp, mut ent) = (vec![0.0f32; m], vec![0.0f32; m]);
    let (mut g_lp, mut g_h) = (vec![0.0f32; m], vec![0.0f32; m]);
    match (cfg.action, b.actions) {
        (ActionKind::Discrete { n: na }, HostActions::Discrete(actions)) => {
            let mut logits = out.clone();
            let mut lse = vec![0.0f32; m];
            for k in 0..m {
                let lk = &mut logits[k * na..(k + 1) * na];
                if let Some(av) = b.available {
                    for (l, &ok) in lk.iter_mut().zip(&av[(r0 + k) * na..(r0 + k + 1) * na]) {
                        if !ok {
                            *l = UNAVAILABLE_LOGIT;
                        }
                    }
                }
                let mx = lk.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                lse[k] = mx + lk.iter().map(|l| (l - mx).exp()).sum::<f32>().ln();
                lp[k] = lk[actions[r0 + k] as usize] - lse[k];
                ent[k] = -lk.iter().map(|l| (l - lse[k]).exp() * (l - lse[k])).sum::<f32>();
            }
            obj.policy(toks, &lp, &ent, &mut g_lp, &mut g_h, &mut sums);
            for k in 0..m {
                let a = actions[r0 + k] as usize;
                let d = &mut dout[k * na..(k + 1) * na];
                for (j, (dj, &l)) in d.iter_mut().zip(&logits[k * na..(k + 1) * na]).enumerate() {
                    let (lpj, pj) = (l - lse[k], (l - lse[k]).exp());
                    let onehot = if j == a { 1.0 } else { 0.0 };
                    *dj = g_lp[k] * (onehot - pj) + g_h[k] * (-pj * (lpj + ent[k]));
                }
            }
        }
        (ActionKind::Continuous { dim }, HostActions::Continuous(actions)) => {
            let ls_range = p.log_std.clone().expect("continuous actions have a log-std");
            let ls = &w[ls_range.clone()];
            let mut dls = vec![0.0f32; dim];
            let ent_row: f32 = ls.iter().map(|l| l + 0.5 + HALF_LN_2PI).sum();
            let mut z = vec![0.0f32; m * dim];
            for k in 0..m {
                let mut lpk = 0.0f32;
                for j in 0..dim {
                    let sigma = ls[j].exp();
                    let zj = (actions[(r0 + k) * dim + j] - out[k * dim + j]) / sigma;
                    z[k * dim + j] = zj;
                    lpk += -0.5 * zj * zj - ls[j] - HALF_LN_2PI;
                }
                lp[k] = lpk;
                ent[k] = ent_row;
            }
            obj.policy(toks, &lp, &ent, &mut g_lp, &mut g_h, &mut sums);
            for k in 0..m {
                for j in 0..dim {
                    let (sigma, zj) = (ls[j].exp(), z[k * dim + j]);
                    let dmean = if tanh_mean { 1.0 - out[k * dim + j] * out[k * dim + j] } else { 1.0 };
                    dout[k * dim + j] = g_lp[k] * zj / sigma * dmean;
                    dls[j] += g_lp[k] * (zj * zj - 1.0) + g_h[k];
                }
            }
            add_into(&mut g[ls_range], &dls);
        }
        _ => unreachable!("checked by loss_and_grad"),
    }
    let dh = lin_bwd(w, &mut g, &p.head, m, &tape.out, &dout, true).expect("dx requested");
    trunk_bwd(w, &mut g, &p.actor, act, m, cfg.obs_dim, &tape, dh);

    // Critic: one value per row.
    let states = &b.states[r0 * cfg.state_dim..(r0 + m) * cfg.state_dim];
    let tape = trunk_fwd(w, &p.critic, act, m, cfg.state_dim, states);
    let values = lin_fwd(w, &p.value, m, &tape.out);
    let mut dvalues = vec![0.0f32; m];
    obj.value(toks, &values, &[1.0], &mut dvalues, &mut sums);
    let dh = lin_bwd(w, &mut g, &p.value, m, &tape.out, &dvalues, true).expect("dx requested");
    trunk_bwd(w, &mut g, &p.critic, act, m, cfg.state_dim, &tape, dh);
    (g, sums)
}

/// The gradient of `obj` over a minibatch of agent-steps (the arena layout of the
/// [`MappoFlat`]: each group's part is the gradient of its own terms, as they share no
/// parameter) and its sums.
pub fn loss_and_grad<O: Objective>(
    p: &MappoFlat,
    b: &MappoRows<'_>,
    obj: &O,
) -> Result<(Vec<f32>, O::Sums), ModelError> {
    let cfg = &p.cfg;
    let rows = b.rows;
    let bad = |m: String| Err(ModelError::Input(m));
    if rows == 0 || b.obs.len() != rows * cfg.obs_dim || b.states.len() != rows * cfg.state_dim {
        return bad(format!("{rows} rows do not fit obs {} / critic inputs {}", b.obs.len(), b.states.len()));
    }
    match (b.actions, cfg.action) {
        (HostActions::Discrete(a), ActionKind::Discrete { n }) if a.len() == rows => {
            if let Some(x) = a.iter().find(|&&x| x as usize >= n) {
                return bad(format!("action {x} out of range 0..{n}"));
            }
            if b.available.is_some_and(|av| av.len() != rows * n) {
                return bad("availability does not match the actions".into());
            }
        }
        (HostActions::Continuous(a), ActionKind::Continuous { dim }) if a.len() == rows * dim => {}
        _ => return bad("actions do not match the model's action space".into()),
    }
    let order: Vec<usize> = (0..rows).collect();
    let chunks: Vec<(usize, usize)> = (0..rows).step_by(CHUNK_ROWS).map(|r0| (r0, CHUNK_ROWS.min(rows - r0))).collect();
    let parts: Vec<(Vec<f32>, O::Sums)> =
        chunks.par_iter().map(|&(r0, m)| chunk(p, b, obj, &order[r0..r0 + m], r0, m)).collect();
    let mut grads = vec![0.0f32; p.data.len()];
    let mut sums = O::Sums::default();
    for (g, cs) in parts {
        add_into(&mut grads, &g);
        O::merge(&mut sums, cs);
    }
    Ok((grads, sums))
}
