//! The rollout buffer: T steps x E env copies, every row keeping its n agents together.

use srsv_model::infer::{ActionsOut, Decoded};
use srsv_model::{ActionKind, HostActions, TrainBatch, branch_len};

use crate::gae::{GaeInput, gae};
use crate::value_norm::ValueNorm;

/// Sizes of a buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferShape {
    /// Steps per env copy T.
    pub steps: usize,
    /// Env copies E.
    pub copies: usize,
    /// Agents n.
    pub n: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action kind.
    pub action: ActionKind,
    /// Store the greedy branch actions (`srsv` + `greedy`).
    pub branches: bool,
    /// Width of each agent's stored critic input (centralised critics), if stored.
    pub state_dim: Option<usize>,
    /// Hidden width of each agent's stored recurrent state (actor and critic), if stored.
    pub hidden: Option<usize>,
}

impl BufferShape {
    /// Rows (T x E).
    pub fn rows(&self) -> usize {
        self.steps * self.copies
    }
}

fn empty_actions(kind: ActionKind, count: usize) -> ActionsOut {
    match kind {
        ActionKind::Discrete { .. } => ActionsOut::Discrete(vec![0; count]),
        ActionKind::Continuous { dim } => ActionsOut::Continuous(vec![0.0; count * dim]),
    }
}

/// The mean and `1 / (std + 1e-5)` (population std) of the entries of `values` where `active`;
/// `None` when none is active.
pub fn active_mean_inv_std(values: &[f32], active: &[bool]) -> Option<(f64, f64)> {
    let sel: Vec<f64> = values.iter().zip(active).filter(|(_, a)| **a).map(|(&x, _)| f64::from(x)).collect();
    if sel.is_empty() {
        return None;
    }
    let mean = sel.iter().sum::<f64>() / sel.len() as f64;
    let var = sel.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / sel.len() as f64;
    Some((mean, 1.0 / (var.sqrt() + 1e-5)))
}

/// One env copy's rollout as owned time series (see [`Buffer::copy_series`]).
pub struct CopySeries {
    /// Steps T.
    pub steps: usize,
    /// Agents n.
    pub n: usize,
    /// Values (real scale) `[T * n]`.
    pub values: Vec<f32>,
    /// Bootstrap values of truncated episodes (real scale) `[T * n]`.
    pub final_values: Vec<f32>,
    /// Values after the last step (real scale) `[n]`.
    pub last_values: Vec<f32>,
    /// Team rewards `[T]`.
    pub rewards: Vec<f32>,
    /// Terminal flags `[T]`.
    pub terminated: Vec<bool>,
    /// Truncation flags `[T]`.
    pub truncated: Vec<bool>,
}

impl CopySeries {
    /// The series as GAE's input.
    pub fn input(&self) -> GaeInput<'_> {
        GaeInput {
            steps: self.steps,
            n: self.n,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            values: &self.values,
            final_values: &self.final_values,
            last_values: &self.last_values,
        }
    }
}

/// Rollout storage; row `t * E + k` is step t of copy k.
pub struct Buffer {
    /// Sizes.
    pub shape: BufferShape,
    /// `[rows * n * obs_dim]`.
    pub obs: Vec<f32>,
    /// Taken actions `[rows * n (* D)]`.
    pub actions: ActionsOut,
    /// Log-probs at rollout `[rows * n * W]`.
    pub log_prob: Vec<f32>,
    /// Value predictions at rollout, normalised scale `[rows * n]`.
    pub values: Vec<f32>,
    /// Greedy branch actions `[rows * n(n+1)/2 (* D)]`.
    pub branch: Option<ActionsOut>,
    /// Availability `[rows * n * A]` (discrete).
    pub available: Option<Vec<bool>>,
    /// Agents still acting `[rows * n]`.
    pub active: Vec<bool>,
    /// Team rewards `[rows]`.
    pub rewards: Vec<f32>,
    /// Terminal flags `[rows]`.
    pub terminated: Vec<bool>,
    /// Truncation flags `[rows]`.
    pub truncated: Vec<bool>,
    /// Values of the final observation of truncated episodes, normalised `[rows * n]`.
    pub final_values: Vec<f32>,
    /// Values after the last step, normalised `[E * n]`.
    pub last_values: Vec<f32>,
    /// GAE advantages `[rows * n]` (after [`Buffer::compute_returns`]).
    pub advantages: Vec<f32>,
    /// Returns, real scale `[rows * n]`.
    pub returns: Vec<f32>,
    /// Critic inputs `[rows * n * state_dim]` (centralised critics).
    pub states: Option<Vec<f32>>,
    /// Recurrent state before each step, actor and critic `[rows * n * hidden]` each.
    pub hidden: Option<(Vec<f32>, Vec<f32>)>,
    /// Whether step t of copy k starts an episode (the recurrent state is reset there) `[rows]`.
    pub episode_start: Vec<bool>,
}

impl Buffer {
    /// An empty buffer.
    pub fn new(shape: BufferShape) -> Self {
        let rows = shape.rows();
        let n = shape.n;
        let w = shape.action.width();
        Buffer {
            obs: vec![0.0; rows * n * shape.obs_dim],
            actions: empty_actions(shape.action, rows * n),
            log_prob: vec![0.0; rows * n * w],
            values: vec![0.0; rows * n],
            branch: shape.branches.then(|| empty_actions(shape.action, rows * branch_len(n))),
            available: match shape.action {
                ActionKind::Discrete { n: na } => Some(vec![true; rows * n * na]),
                ActionKind::Continuous { .. } => None,
            },
            active: vec![true; rows * n],
            rewards: vec![0.0; rows],
            terminated: vec![false; rows],
            truncated: vec![false; rows],
            final_values: vec![0.0; rows * n],
            last_values: vec![0.0; shape.copies * n],
            advantages: vec![0.0; rows * n],
            returns: vec![0.0; rows * n],
            states: shape.state_dim.map(|d| vec![0.0; rows * n * d]),
            hidden: shape.hidden.map(|h| (vec![0.0; rows * n * h], vec![0.0; rows * n * h])),
            episode_start: vec![false; rows],
            shape,
        }
    }

    /// Stores the critic inputs `[E * n * state_dim]` of step t.
    pub fn push_states(&mut self, t: usize, states: &[f32]) {
        let s = self.shape;
        if let (Some(dst), Some(d)) = (self.states.as_mut(), s.state_dim) {
            let per = s.copies * s.n * d;
            dst[t * per..(t + 1) * per].copy_from_slice(states);
        }
    }

    /// Stores the recurrent state before step t and which copies start an episode there.
    pub fn push_memory(&mut self, t: usize, memory: Option<&crate::policy::Memory>, starts: &[bool]) {
        let s = self.shape;
        self.episode_start[t * s.copies..(t + 1) * s.copies].copy_from_slice(starts);
        if let (Some((a, c)), Some(m), Some(h)) = (self.hidden.as_mut(), memory, s.hidden) {
            let per = s.copies * s.n * h;
            a[t * per..(t + 1) * per].copy_from_slice(&m.actor);
            c[t * per..(t + 1) * per].copy_from_slice(&m.critic);
        }
    }

    /// Stores the inputs and decode of step `t` for all copies.
    pub fn push_decode(&mut self, t: usize, obs: &[f32], available: Option<&[bool]>, active: &[bool], dec: &Decoded) {
        let s = self.shape;
        let (e, n) = (s.copies, s.n);
        let row0 = t * e;
        let w = s.action.width();
        let span = |per_row: usize| row0 * per_row..(row0 + e) * per_row;
        self.obs[span(n * s.obs_dim)].copy_from_slice(obs);
        copy_actions(&mut self.actions, &dec.actions, row0 * n, e * n, w);
        self.log_prob[span(n * w)].copy_from_slice(&dec.log_prob);
        self.values[span(n)].copy_from_slice(&dec.values);
        if let (Some(dst), Some(src)) = (self.branch.as_mut(), dec.branch.as_ref()) {
            let t_len = branch_len(n);
            copy_actions(dst, src, row0 * t_len, e * t_len, w);
        }
        if let (Some(dst), Some(src)) = (self.available.as_mut(), available) {
            let per = src.len() / e;
            dst[row0 * per..(row0 + e) * per].copy_from_slice(src);
        }
        self.active[span(n)].copy_from_slice(active);
    }

    /// Stores what stepping the envs at step t returned for copy k.
    pub fn push_outcome(&mut self, t: usize, k: usize, reward: f32, terminated: bool, truncated: bool) {
        let row = t * self.shape.copies + k;
        self.rewards[row] = reward;
        self.terminated[row] = terminated;
        self.truncated[row] = truncated;
    }

    /// Stores the bootstrap values of copy k's episode truncated at step t.
    pub fn push_final_values(&mut self, t: usize, k: usize, values: &[f32]) {
        let n = self.shape.n;
        let row = t * self.shape.copies + k;
        self.final_values[row * n..(row + 1) * n].copy_from_slice(values);
    }

    /// Env copy `k`'s rollout as time series, values de-normalised with `vn` (GAE's input).
    pub fn copy_series(&self, vn: &ValueNorm, k: usize) -> CopySeries {
        let s = self.shape;
        let (t_len, e, n) = (s.steps, s.copies, s.n);
        let pick = |src: &[f32]| -> Vec<f32> {
            (0..t_len)
                .flat_map(|t| src[(t * e + k) * n..(t * e + k + 1) * n].iter().map(|&x| vn.denormalize(x)))
                .collect()
        };
        CopySeries {
            steps: t_len,
            n,
            values: pick(&self.values),
            final_values: pick(&self.final_values),
            last_values: self.last_values[k * n..(k + 1) * n].iter().map(|&x| vn.denormalize(x)).collect(),
            rewards: (0..t_len).map(|t| self.rewards[t * e + k]).collect(),
            terminated: (0..t_len).map(|t| self.terminated[t * e + k]).collect(),
            truncated: (0..t_len).map(|t| self.truncated[t * e + k]).collect(),
        }
    }

    /// Per-agent GAE on the de-normalised values; fills `advantages` and `returns`.
    pub fn compute_returns(&mut self, vn: &ValueNorm, gamma: f32, lambda: f32) {
        let s = self.shape;
        let (t_len, e, n) = (s.steps, s.copies, s.n);
        for k in 0..e {
            let (adv, ret) = gae(&self.copy_series(vn, k).input(), gamma, lambda);
            for t in 0..t_len {
                let row = t * e + k;
                self.advantages[row * n..(row + 1) * n].copy_from_slice(&adv[t * n..(t + 1) * n]);
                self.returns[row * n..(row + 1) * n].copy_from_slice(&ret[t * n..(t + 1) * n]);
            }
        }
    }

    /// Normalises the advantages with the mean and (population) std of the active tokens.
    pub fn normalize_advantages(&mut self) {
        if let Some((mean, inv)) = active_mean_inv_std(&self.advantages, &self.active) {
            for a in &mut self.advantages {
                *a = ((f64::from(*a) - mean) * inv) as f32;
            }
        }
    }

    /// Explained variance of the rollout values (real scale) for the returns.
    pub fn explained_variance(&self, vn: &ValueNorm) -> f64 {
        let v: Vec<f64> = self.values.iter().map(|&x| f64::from(vn.denormalize(x))).collect();
        let r: Vec<f64> = self.returns.iter().map(|&x| f64::from(x)).collect();
        let var = |x: &[f64]| {
            let m = x.iter().sum::<f64>() / x.len() as f64;
            x.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / x.len() as f64
        };
        let diff: Vec<f64> = r.iter().zip(&v).map(|(a, b)| a - b).collect();
        let vr = var(&r);
        if vr == 0.0 { f64::NAN } else { 1.0 - var(&diff) / vr }
    }

    /// Gathers the given rows into a minibatch.
    pub fn minibatch(&self, rows: &[usize]) -> Minibatch {
        let s = self.shape;
        let n = s.n;
        let w = s.action.width();
        let gather_f = |src: &[f32], per: usize| -> Vec<f32> {
            let mut out = Vec::with_capacity(rows.len() * per);
            for &r in rows {
                out.extend_from_slice(&src[r * per..(r + 1) * per]);
            }
            out
        };
        let gather_b = |src: &[bool], per: usize| -> Vec<bool> {
            let mut out = Vec::with_capacity(rows.len() * per);
            for &r in rows {
                out.extend_from_slice(&src[r * per..(r + 1) * per]);
            }
            out
        };
        let gather_a = |src: &ActionsOut, per_row: usize| match src {
            ActionsOut::Discrete(a) => {
                let mut out = Vec::with_capacity(rows.len() * per_row);
                for &r in rows {
                    out.extend_from_slice(&a[r * per_row..(r + 1) * per_row]);
                }
                ActionsOut::Discrete(out)
            }
            ActionsOut::Continuous(a) => ActionsOut::Continuous(gather_f(a, per_row * w)),
        };
        Minibatch {
            rows: rows.len(),
            n,
            obs: gather_f(&self.obs, n * s.obs_dim),
            actions: gather_a(&self.actions, n),
            branch: self.branch.as_ref().map(|b| gather_a(b, branch_len(n))),
            available: self.available.as_ref().map(|a| gather_b(a, a.len() / s.rows())),
            active: gather_b(&self.active, n),
            old_log_prob: gather_f(&self.log_prob, n * w),
            old_values: gather_f(&self.values, n),
            returns: gather_f(&self.returns, n),
            advantages: gather_f(&self.advantages, n),
        }
    }
}

fn copy_actions(dst: &mut ActionsOut, src: &ActionsOut, at: usize, count: usize, w: usize) {
    match (dst, src) {
        (ActionsOut::Discrete(d), ActionsOut::Discrete(s)) => d[at..at + count].copy_from_slice(&s[..count]),
        (ActionsOut::Continuous(d), ActionsOut::Continuous(s)) => {
            d[at * w..(at + count) * w].copy_from_slice(&s[..count * w])
        }
        _ => unreachable!("one action kind per run"),
    }
}

/// Host arrays of a minibatch of rows.
#[derive(Clone, Debug)]
pub struct Minibatch {
    /// Rows.
    pub rows: usize,
    /// Agents per row.
    pub n: usize,
    /// `[rows * n * obs_dim]`.
    pub obs: Vec<f32>,
    /// Taken actions.
    pub actions: ActionsOut,
    /// Greedy branch actions.
    pub branch: Option<ActionsOut>,
    /// Availability.
    pub available: Option<Vec<bool>>,
    /// Agents still acting `[rows * n]`.
    pub active: Vec<bool>,
    /// Rollout log-probs `[rows * n * W]`.
    pub old_log_prob: Vec<f32>,
    /// Rollout values, normalised `[rows * n]`.
    pub old_values: Vec<f32>,
    /// Returns, real scale `[rows * n]`.
    pub returns: Vec<f32>,
    /// Normalised advantages `[rows * n]`.
    pub advantages: Vec<f32>,
}

/// The host view of rollout actions.
pub(crate) fn host(a: &ActionsOut) -> HostActions<'_> {
    match a {
        ActionsOut::Discrete(x) => HostActions::Discrete(x),
        ActionsOut::Continuous(x) => HostActions::Continuous(x),
    }
}

impl Minibatch {
    /// The model's view of the minibatch.
    pub fn batch(&self) -> TrainBatch<'_> {
        TrainBatch {
            rows: self.rows,
            n: self.n,
            obs: &self.obs,
            actions: host(&self.actions),
            available: self.available.as_deref(),
            branch: self.branch.as_ref().map(host),
        }
    }
}
