//! MAPPO's rollout path: the actor and the critic on plain `f32` buffers (no autodiff, no
//! tensors), tested equal to the Burn forward.
//!
//! Every agent is a row: rows are independent, so a batch of `copies * n` agents is one matrix
//! product per layer, whatever `n` is.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::fused::{MappoFlat, TrunkL};
use super::net::MappoNet;
use super::{Activation, MappoConfig};
use crate::config::ActionKind;
use crate::infer::{ActionsOut, gauss_logp, mask, pick_discrete};
use crate::prim::{lin_fwd, ln_apply};

/// Features `[rows, hidden]` of a trunk's inputs `x` `[rows, d_in]`; with a GRU, `hidden`
/// `[rows, hidden]` is the state before the step (already reset where an episode starts) and
/// becomes the state after it.
fn trunk_forward(
    w: &[f32],
    t: &TrunkL,
    x: &[f32],
    rows: usize,
    act: Activation,
    hidden: Option<&mut [f32]>,
) -> Vec<f32> {
    let mut h = x.to_vec();
    ln_apply(w, &t.input_norm, &mut h);
    for (l, n) in &t.layers {
        h = lin_fwd(w, l, rows, &h);
        h.iter_mut().for_each(|v| *v = act.apply(*v));
        ln_apply(w, n, &mut h);
    }
    let Some((wi, wh, norm)) = &t.gru else { return h };
    let state = hidden.expect("a recurrent trunk needs its hidden state");
    let d = wh.d_in;
    let gx = lin_fwd(w, wi, rows, &h);
    let gh = lin_fwd(w, wh, rows, state);
    let sig = |x: f32| 1.0 / (1.0 + (-x).exp());
    for r in 0..rows {
        let (gx, gh) = (&gx[r * 3 * d..(r + 1) * 3 * d], &gh[r * 3 * d..(r + 1) * 3 * d]);
        for j in 0..d {
            let rg = sig(gx[j] + gh[j]);
            let z = sig(gx[d + j] + gh[d + j]);
            let n = (gx[2 * d + j] + rg * gh[2 * d + j]).tanh();
            let hj = &mut state[r * d + j];
            *hj = (1.0 - z) * n + z * *hj;
        }
    }
    let mut out = state.to_vec();
    ln_apply(w, norm, &mut out);
    out
}

/// MAPPO's rollout path: a [`MappoNet`]'s parameters in the flat arena of its fused training
/// pass ([`MappoFlat`], the GRU's included), walked without tensors.
#[derive(Clone, Debug)]
pub struct MappoInference {
    p: MappoFlat,
}

/// Actions of a batch of agents.
#[derive(Clone, Debug, PartialEq)]
pub struct MappoActions {
    /// `[rows]` indices or `[rows * D]` raw actions.
    pub actions: ActionsOut,
    /// Log-prob of each action `[rows * W]` (per dimension for continuous actions; their sum
    /// is the agent's log-prob).
    pub log_prob: Vec<f32>,
}

impl MappoInference {
    /// Reads the parameters of `net` (any device) into a flat arena.
    pub fn new(net: &MappoNet) -> Self {
        MappoInference { p: MappoFlat::read(net) }
    }

    /// The configuration.
    pub fn config(&self) -> &MappoConfig {
        &self.p.cfg
    }

    /// The actor's logits or means `[rows * out]` of `obs` `[rows * obs_dim]`.
    fn policy_out(&self, obs: &[f32], rows: usize, hidden: Option<&mut [f32]>) -> Vec<f32> {
        let feats = trunk_forward(&self.p.data, &self.p.actor, obs, rows, self.p.cfg.activation, hidden);
        let mut out = lin_fwd(&self.p.data, &self.p.head, rows, &feats);
        if self.p.cfg.mean_tanh {
            out.iter_mut().for_each(|x| *x = x.tanh());
        }
        out
    }

    /// The Gaussian policy's log-std per dimension.
    fn log_std(&self) -> &[f32] {
        &self.p.data[self.p.log_std.clone().expect("continuous actions have a log-std")]
    }

    /// Samples (or, `greedy`, takes the argmax / mean of) the action of each of `rows` agents
    /// from `obs` `[rows * obs_dim]`; agent row `r` draws from `rngs[r / per_rng]`. `hidden`:
    /// the actor's recurrent state `[rows * hidden]` (rmappo), updated in place.
    pub fn act<R: Rng>(
        &self,
        obs: &[f32],
        available: Option<&[bool]>,
        greedy: bool,
        hidden: Option<&mut [f32]>,
        rngs: &mut [R],
        per_rng: usize,
    ) -> MappoActions {
        let rows = obs.len() / self.p.cfg.obs_dim;
        let mut out = self.policy_out(obs, rows, hidden);
        match self.p.cfg.action {
            ActionKind::Discrete { n } => {
                let mut actions = Vec::with_capacity(rows);
                let mut log_prob = Vec::with_capacity(rows);
                for r in 0..rows {
                    let logits = &mut out[r * n..(r + 1) * n];
                    if let Some(av) = available {
                        mask(logits, &av[r * n..(r + 1) * n]);
                    }
                    let (a, lp) = pick_discrete(logits, greedy, &mut rngs[r / per_rng]);
                    actions.push(a);
                    log_prob.push(lp);
                }
                MappoActions { actions: ActionsOut::Discrete(actions), log_prob }
            }
            ActionKind::Continuous { dim } => {
                let log_std = self.log_std();
                let mut log_prob = vec![0.0; rows * dim];
                for r in 0..rows {
                    for j in 0..dim {
                        let sigma = log_std[j].exp();
                        let mean = out[r * dim + j];
                        let eps: f32 = if greedy { 0.0 } else { StandardNormal.sample(&mut rngs[r / per_rng]) };
                        let a = mean + sigma * eps;
                        out[r * dim + j] = a;
                        log_prob[r * dim + j] = gauss_logp(a, mean, sigma);
                    }
                }
                MappoActions { actions: ActionsOut::Continuous(out), log_prob }
            }
        }
    }

    /// The log-prob (summed over dimensions) of the taken `actions` of each of `rows` agents under
    /// the current weights: `obs` `[rows * obs_dim]`, `actions` `[rows]` indices or `[rows * D]`;
    /// `hidden`: the actor's recurrent state `[rows * hidden]`, advanced in place. A2PO's ratios
    /// of the other agents, and of the trace, read these (no gradient).
    pub fn log_probs(
        &self,
        obs: &[f32],
        actions: crate::net::HostActions<'_>,
        available: Option<&[bool]>,
        hidden: Option<&mut [f32]>,
    ) -> Vec<f32> {
        use crate::net::HostActions;
        let rows = obs.len() / self.p.cfg.obs_dim;
        let mut out = self.policy_out(obs, rows, hidden);
        match (self.p.cfg.action, actions) {
            (ActionKind::Discrete { n }, HostActions::Discrete(a)) => (0..rows)
                .map(|r| {
                    let logits = &mut out[r * n..(r + 1) * n];
                    if let Some(av) = available {
                        mask(logits, &av[r * n..(r + 1) * n]);
                    }
                    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let log_z = m + logits.iter().map(|l| (l - m).exp()).sum::<f32>().ln();
                    logits[a[r] as usize] - log_z
                })
                .collect(),
            (ActionKind::Continuous { dim }, HostActions::Continuous(a)) => {
                let log_std = self.log_std();
                (0..rows)
                    .map(|r| (0..dim).map(|j| gauss_logp(a[r * dim + j], out[r * dim + j], log_std[j].exp())).sum())
                    .collect()
            }
            _ => panic!("actions of another kind than the network's"),
        }
    }

    /// The critic's value (normalised scale) of each agent row of `states`
    /// `[rows * state_dim]`; `hidden`: the critic's recurrent state, updated in place.
    pub fn values(&self, states: &[f32], hidden: Option<&mut [f32]>) -> Vec<f32> {
        let rows = states.len() / self.p.cfg.state_dim;
        let feats = trunk_forward(&self.p.data, &self.p.critic, states, rows, self.p.cfg.activation, hidden);
        lin_fwd(&self.p.data, &self.p.value, rows, &feats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mappo::net::MappoBatch;
    use crate::net::HostActions;
    use burn::prelude::*;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn data(len: usize, salt: f32) -> Vec<f32> {
        (0..len).map(|i| ((i as f32 + salt) * 0.37).sin() * 2.0).collect()
    }

    /// With `mean_tanh` the greedy action is tanh of the plain network's (the same weights:
    /// the option does not change the initialisation), inside (-1, 1) where the plain one is not.
    #[test]
    fn a_tanh_mean_squashes_the_greedy_action() {
        let action = ActionKind::Continuous { dim: 3 };
        let mut cfg = MappoConfig::new(7, 9, action);
        cfg.policy_gain = 4.0;
        let plain = MappoInference::new(&MappoNet::new(&cfg, 11, &Device::flex()).unwrap());
        cfg.mean_tanh = true;
        let squashed = MappoInference::new(&MappoNet::new(&cfg, 11, &Device::flex()).unwrap());
        let obs = data(20 * 7, 0.5);
        let mut rngs = vec![Xoshiro256PlusPlus::seed_from_u64(1)];
        let act = |inf: &MappoInference, rngs: &mut [Xoshiro256PlusPlus]| match inf
            .act(&obs, None, true, None, rngs, 20)
            .actions
        {
            ActionsOut::Continuous(a) => a,
            ActionsOut::Discrete(_) => unreachable!(),
        };
        let (a, b) = (act(&plain, &mut rngs), act(&squashed, &mut rngs));
        assert!(a.iter().any(|x| x.abs() > 1.0), "the test needs a plain mean outside [-1, 1]: {a:?}");
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.tanh(), *y);
        }
        cfg.action = ActionKind::Discrete { n: 4 };
        assert!(MappoNet::new(&cfg, 11, &Device::flex()).is_err(), "a discrete policy has no mean to squash");
    }

    /// The plain path's log-probs and values equal the Burn forward's, over a recurrent
    /// sequence with a reset in the middle, for both action kinds and a tanh mean.
    #[test]
    fn plain_path_equals_the_burn_forward() {
        for (action, recurrent, mean_tanh) in [
            (ActionKind::Discrete { n: 5 }, false, false),
            (ActionKind::Discrete { n: 5 }, true, false),
            (ActionKind::Continuous { dim: 2 }, true, false),
            (ActionKind::Continuous { dim: 2 }, true, true),
            (ActionKind::Continuous { dim: 2 }, false, true),
        ] {
            let mut cfg = MappoConfig::new(7, 9, action);
            cfg.recurrent = recurrent;
            cfg.mean_tanh = mean_tanh;
            cfg.hidden = 8;
            cfg.policy_gain = 1.0;
            let net = MappoNet::new(&cfg, 3, &Device::flex()).unwrap();
            let inf = MappoInference::new(&net);
            let (seqs, steps) = (3, if recurrent { 4 } else { 1 });
            let rows = seqs * steps;
            let obs = data(rows * 7, 0.0);
            let states = data(rows * 9, 1.0);
            let available: Vec<bool> = (0..rows * 5).map(|i| i % 5 != 3 || i % 2 == 0).collect();
            let keep: Vec<f32> = (0..rows).map(|r| if r == 2 * seqs + 1 { 0.0 } else { 1.0 }).collect();
            let h0a = data(seqs * 8, 2.0).iter().map(|v| v * 0.3).collect::<Vec<_>>();
            let h0c = data(seqs * 8, 3.0).iter().map(|v| v * 0.3).collect::<Vec<_>>();
            let (mut ha, mut hc) = (h0a.clone(), h0c.clone());
            let mut rngs = vec![Xoshiro256PlusPlus::seed_from_u64(9); seqs];
            let (mut acts, mut logp, mut values) = (Vec::new(), Vec::new(), Vec::new());
            let mut cont = Vec::new();
            for l in 0..steps {
                let rs = l * seqs..(l + 1) * seqs;
                for (k, r) in rs.clone().enumerate() {
                    if keep[r] == 0.0 {
                        ha[k * 8..(k + 1) * 8].fill(0.0);
                        hc[k * 8..(k + 1) * 8].fill(0.0);
                    }
                }
                let av = matches!(action, ActionKind::Discrete { .. }).then(|| &available[rs.start * 5..rs.end * 5]);
                let o = &obs[rs.start * 7..rs.end * 7];
                let a = inf.act(o, av, false, recurrent.then_some(&mut ha[..]), &mut rngs, 1);
                let w = action.width();
                for k in 0..seqs {
                    logp.push(a.log_prob[k * w..(k + 1) * w].iter().sum::<f32>());
                }
                match a.actions {
                    ActionsOut::Discrete(x) => acts.extend(x),
                    ActionsOut::Continuous(x) => cont.extend(x),
                }
                values.extend(inf.values(&states[rs.start * 9..rs.end * 9], recurrent.then_some(&mut hc[..])));
            }
            let batch = MappoBatch {
                steps,
                seqs,
                obs: &obs,
                states: &states,
                actions: if cont.is_empty() { HostActions::Discrete(&acts) } else { HostActions::Continuous(&cont) },
                available: matches!(action, ActionKind::Discrete { .. }).then_some(&available[..]),
                keep: recurrent.then_some(&keep[..]),
                h0_actor: recurrent.then_some(&h0a[..]),
                h0_critic: recurrent.then_some(&h0c[..]),
            };
            let out = net.forward_train(&batch).unwrap();
            let lp = out.log_prob.into_data().try_to_vec::<f32>().unwrap();
            let v = out.values.into_data().try_to_vec::<f32>().unwrap();
            for r in 0..rows {
                assert!(
                    (lp[r] - logp[r]).abs() < 1e-4,
                    "{action:?} {recurrent} logp row {r}: {} vs {}",
                    lp[r],
                    logp[r]
                );
                assert!(
                    (v[r] - values[r]).abs() < 1e-4,
                    "{action:?} {recurrent} value row {r}: {} vs {}",
                    v[r],
                    values[r]
                );
            }
            // Re-evaluating the taken actions over the same sequence gives the sampled log-probs.
            let mut ha = h0a.clone();
            for l in 0..steps {
                let rs = l * seqs..(l + 1) * seqs;
                for (k, r) in rs.clone().enumerate() {
                    if keep[r] == 0.0 {
                        ha[k * 8..(k + 1) * 8].fill(0.0);
                    }
                }
                let av = matches!(action, ActionKind::Discrete { .. }).then(|| &available[rs.start * 5..rs.end * 5]);
                let a = if cont.is_empty() {
                    HostActions::Discrete(&acts[rs.clone()])
                } else {
                    HostActions::Continuous(&cont[rs.start * 2..rs.end * 2])
                };
                let again = inf.log_probs(&obs[rs.start * 7..rs.end * 7], a, av, recurrent.then_some(&mut ha[..]));
                for (k, r) in rs.enumerate() {
                    assert!((again[k] - logp[r]).abs() < 1e-5, "{action:?} {recurrent} re-evaluated row {r}");
                }
            }
        }
    }
}
