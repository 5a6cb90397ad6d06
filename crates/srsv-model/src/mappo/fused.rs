//! MAPPO's feed-forward training pass with a hand-written backward, on a flat copy of the
//! weights: the actor's and the critic's trunks walk the same [`TrunkL`] description that the
//! Burn module and the rollout path are built from (input LN, `[Linear -> act -> LN] x layers`).
//!
//! Rows are independent agent-steps, split into fixed chunks whose gradients are summed in
//! order, so the result is the same on any number of threads. The losses are those of
//! `srsv_train::algo::mappo::mappo_losses` (tested equal to Burn's autodiff there).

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
use crate::fused::{huber, surrogate};
use crate::heads::UNAVAILABLE_LOGIT;
use crate::net::HostActions;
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
}

/// Flat copy of a feed-forward [`MappoNet`]: actor parameters first, then the critic's.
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
    actor: TrunkL,
    head: LinL,
    log_std: Option<Range<usize>>,
    critic: TrunkL,
    value: LinL,
}

fn trunk_layout(b: &mut Builder, t: &Trunk) -> TrunkL {
    let input_norm = b.ln(&t.input_norm);
    let layers = t.linears.iter().zip(&t.norms).map(|(l, n)| (b.lin(l), b.ln(n))).collect();
    TrunkL { input_norm, layers }
}

impl MappoFlat {
    /// Copies every parameter of `net` (feed-forward only: the GRU has no fused backward).
    pub fn new(net: &MappoNet) -> Result<Self, ModelError> {
        if net.config.recurrent {
            return Err(ModelError::Config("the fused MAPPO pass is feed-forward; rmappo trains with autodiff".into()));
        }
        let mut b = Builder { data: Vec::new(), slots: Vec::new() };
        let actor = trunk_layout(&mut b, &net.actor.trunk);
        let head = b.lin(&net.actor.head);
        let log_std = net.actor.log_std.as_ref().map(|p| b.push(p));
        let actor_slots = b.slots.len();
        let critic = trunk_layout(&mut b, &net.critic.trunk);
        let value = b.lin(&net.critic.head);
        Ok(MappoFlat {
            cfg: net.config.clone(),
            data: b.data,
            slots: b.slots,
            actor_slots,
            actor,
            head,
            log_std,
            critic,
            value,
        })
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

/// A minibatch of agent-steps, everything the losses read (`[rows]` unless said otherwise).
#[derive(Clone, Copy, Debug)]
pub struct MappoLossBatch<'a> {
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
    /// Rollout log-probs (summed over dimensions).
    pub old_log_prob: &'a [f32],
    /// Normalised advantages.
    pub advantages: &'a [f32],
    /// Rollout values (normalised scale).
    pub old_values: &'a [f32],
    /// Normalised returns.
    pub targets: &'a [f32],
    /// 1 where the policy loss counts.
    pub policy_mask: &'a [f32],
    /// 1 where the value loss counts.
    pub value_mask: &'a [f32],
    /// Per-row ratio clip (A2PO's per-agent epsilon); `None`: [`MappoCoefs::clip`] everywhere.
    pub ratio_clip: Option<&'a [f32]>,
}

/// Loss settings.
#[derive(Clone, Copy, Debug)]
pub struct MappoCoefs {
    /// Ratio and value clip.
    pub clip: f32,
    /// Entropy bonus coefficient (already over the dimensions when averaging).
    pub entropy_coef: f32,
    /// Value loss coefficient.
    pub value_coef: f32,
    /// Huber delta.
    pub huber_delta: f32,
    /// Clip the value change.
    pub value_clip: bool,
    /// MAT's Huber.
    pub huber_mat: bool,
}

/// Losses (means) and the gradients of `L_pi - c_ent H + c_v L_v` (each group's part is the
/// gradient of its own loss: they share no parameter).
#[derive(Clone, Debug)]
pub struct MappoFusedOutput {
    /// Gradient arena (layout of the [`MappoFlat`]).
    pub grads: Vec<f32>,
    /// Clipped surrogate loss.
    pub policy: f64,
    /// Value loss.
    pub value: f64,
    /// Mean entropy.
    pub entropy: f64,
    /// Approximate KL.
    pub approx_kl: f64,
    /// Fraction of clipped ratios.
    pub clip_fraction: f64,
}

struct TrunkTape {
    input: LnTape,
    layers: Vec<(Vec<f32>, Vec<f32>, LnTape)>,
    out: Vec<f32>,
}

fn trunk_fwd(w: &[f32], t: &TrunkL, act: Activation, m: usize, d_in: usize, x: &[f32]) -> TrunkTape {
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

#[derive(Default)]
struct Sums {
    policy: f64,
    value: f64,
    entropy: f64,
    kl: f64,
    clipped: f64,
}

fn chunk(
    p: &MappoFlat,
    b: &MappoLossBatch<'_>,
    c: MappoCoefs,
    counts: (f32, f32),
    r0: usize,
    m: usize,
) -> (Vec<f32>, Sums) {
    let cfg = &p.cfg;
    let (w, act) = (&p.data[..], cfg.activation);
    let (p_count, v_count) = counts;
    let mut g = vec![0.0f32; p.data.len()];
    let mut sums = Sums::default();
    let rs = r0..r0 + m;

    // Actor.
    let obs = &b.obs[r0 * cfg.obs_dim..(r0 + m) * cfg.obs_dim];
    let tape = trunk_fwd(w, &p.actor, act, m, cfg.obs_dim, obs);
    let out = lin_fwd(w, &p.head, m, &tape.out);
    let (adv, old, pm) = (&b.advantages[rs.clone()], &b.old_log_prob[rs.clone()], &b.policy_mask[rs.clone()]);
    let mut dout = vec![0.0f32; out.len()];
    // Row k's surrogate and entropy terms, folded into the sums; their gradients with respect to
    // the log-prob and the entropy.
    let policy_row = |k: usize, lp: f32, ent: f32, sums: &mut Sums| {
        let eps = b.ratio_clip.map_or(c.clip, |rc| rc[r0 + k]);
        let (g_lp, (loss, kl, clipped)) = surrogate(lp, old[k], adv[k], pm[k], p_count, eps);
        sums.policy += loss;
        sums.kl += kl;
        sums.clipped += clipped;
        sums.entropy += f64::from(pm[k] * ent);
        (g_lp, -c.entropy_coef * pm[k] / p_count)
    };
    match (cfg.action, b.actions) {
        (ActionKind::Discrete { n: na }, HostActions::Discrete(actions)) => {
            let mut logits = vec![0.0f32; na];
            for k in 0..m {
                logits.copy_from_slice(&out[k * na..(k + 1) * na]);
                if let Some(av) = b.available {
                    for (l, &ok) in logits.iter_mut().zip(&av[(r0 + k) * na..(r0 + k + 1) * na]) {
                        if !ok {
                            *l = UNAVAILABLE_LOGIT;
                        }
                    }
                }
                let mx = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let lse = mx + logits.iter().map(|l| (l - mx).exp()).sum::<f32>().ln();
                let a = actions[r0 + k] as usize;
                let lp = logits[a] - lse;
                let ent: f32 = -logits.iter().map(|l| (l - lse).exp() * (l - lse)).sum::<f32>();
                let (g_lp, g_h) = policy_row(k, lp, ent, &mut sums);
                let d = &mut dout[k * na..(k + 1) * na];
                for (j, (dj, &l)) in d.iter_mut().zip(&logits).enumerate() {
                    let (lpj, pj) = (l - lse, (l - lse).exp());
                    let onehot = if j == a { 1.0 } else { 0.0 };
                    *dj = g_lp * (onehot - pj) + g_h * (-pj * (lpj + ent));
                }
            }
        }
        (ActionKind::Continuous { dim }, HostActions::Continuous(actions)) => {
            let ls_range = p.log_std.clone().expect("continuous actions have a log-std");
            let ls = &w[ls_range.clone()];
            let mut dls = vec![0.0f32; dim];
            let ent: f32 = ls.iter().map(|l| l + 0.5 + HALF_LN_2PI).sum();
            for k in 0..m {
                let mut lp = 0.0f32;
                let mut z = vec![0.0f32; dim];
                for j in 0..dim {
                    let sigma = ls[j].exp();
                    z[j] = (actions[(r0 + k) * dim + j] - out[k * dim + j]) / sigma;
                    lp += -0.5 * z[j] * z[j] - ls[j] - HALF_LN_2PI;
                }
                let (g_lp, g_h) = policy_row(k, lp, ent, &mut sums);
                for j in 0..dim {
                    let sigma = ls[j].exp();
                    dout[k * dim + j] = g_lp * z[j] / sigma;
                    dls[j] += g_lp * (z[j] * z[j] - 1.0) + g_h;
                }
            }
            add_into(&mut g[ls_range], &dls);
        }
        _ => unreachable!("checked by loss_and_grad"),
    }
    let dh = lin_bwd(w, &mut g, &p.head, m, &tape.out, &dout, true).expect("dx requested");
    trunk_bwd(w, &mut g, &p.actor, act, m, cfg.obs_dim, &tape, dh);

    // Critic: clipped Huber on the normalised scale.
    let states = &b.states[r0 * cfg.state_dim..(r0 + m) * cfg.state_dim];
    let tape = trunk_fwd(w, &p.critic, act, m, cfg.state_dim, states);
    let values = lin_fwd(w, &p.value, m, &tape.out);
    let (v_old, tgt, vm) = (&b.old_values[rs.clone()], &b.targets[rs.clone()], &b.value_mask[rs]);
    let mut dvalues = vec![0.0f32; m];
    for k in 0..m {
        let vv = values[k];
        let (he, de) = huber(tgt[k] - vv, c.huber_delta, c.huber_mat);
        let (hv, dv) = if c.value_clip {
            let dlt = vv - v_old[k];
            let inside = dlt > -c.clip && dlt < c.clip;
            let vc = v_old[k] + dlt.clamp(-c.clip, c.clip);
            let (hc, dc) = huber(tgt[k] - vc, c.huber_delta, c.huber_mat);
            if he >= hc { (he, -de) } else { (hc, if inside { -dc } else { 0.0 }) }
        } else {
            (he, -de)
        };
        sums.value += f64::from(hv * vm[k]);
        dvalues[k] = c.value_coef * vm[k] / v_count * dv;
    }
    let dh = lin_bwd(w, &mut g, &p.value, m, &tape.out, &dvalues, true).expect("dx requested");
    trunk_bwd(w, &mut g, &p.critic, act, m, cfg.state_dim, &tape, dh);
    (g, sums)
}

/// Losses and gradients of a minibatch of agent-steps.
pub fn loss_and_grad(p: &MappoFlat, b: &MappoLossBatch<'_>, c: MappoCoefs) -> Result<MappoFusedOutput, ModelError> {
    let cfg = &p.cfg;
    let rows = b.rows;
    let bad = |m: String| Err(ModelError::Input(m));
    if rows == 0 || b.obs.len() != rows * cfg.obs_dim || b.states.len() != rows * cfg.state_dim {
        return bad(format!("{rows} rows do not fit obs {} / critic inputs {}", b.obs.len(), b.states.len()));
    }
    for (name, len) in [
        ("old_log_prob", b.old_log_prob.len()),
        ("advantages", b.advantages.len()),
        ("old_values", b.old_values.len()),
        ("targets", b.targets.len()),
        ("policy_mask", b.policy_mask.len()),
        ("value_mask", b.value_mask.len()),
    ] {
        if len != rows {
            return bad(format!("{name} has {len} values, expected {rows}"));
        }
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
    let counts = (b.policy_mask.iter().sum::<f32>().max(1.0), b.value_mask.iter().sum::<f32>().max(1.0));
    let chunks: Vec<(usize, usize)> = (0..rows).step_by(CHUNK_ROWS).map(|r0| (r0, CHUNK_ROWS.min(rows - r0))).collect();
    let parts: Vec<(Vec<f32>, Sums)> = chunks.par_iter().map(|&(r0, m)| chunk(p, b, c, counts, r0, m)).collect();
    let mut grads = vec![0.0f32; p.data.len()];
    let mut s = Sums::default();
    for (g, cs) in parts {
        add_into(&mut grads, &g);
        s.policy += cs.policy;
        s.value += cs.value;
        s.entropy += cs.entropy;
        s.kl += cs.kl;
        s.clipped += cs.clipped;
    }
    let (pc, vc) = (f64::from(counts.0), f64::from(counts.1));
    Ok(MappoFusedOutput {
        grads,
        policy: s.policy / pc,
        value: s.value / vc,
        entropy: s.entropy / pc,
        approx_kl: s.kl / pc,
        clip_fraction: s.clipped / pc,
    })
}
