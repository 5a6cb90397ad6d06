//! Many env copies stepped in parallel with rayon, one seed stream per copy.
//!
//! Copy `k` owns the generator `stream_rng(master, domain, k)`, so the trajectories do not
//! depend on the thread count or on scheduling. Observations of all copies are gathered into
//! one `[copies, n_agents, obs_dim]` buffer, the layout the trainer turns into a tensor.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::{ActionSpace, Actions, ActionsMut, EnvSpec, EpisodeMetrics, MultiAgentEnv};
use crate::error::EnvError;
use crate::rng::{EnvRng, stream_rng};

/// One copy with its own generator and episode counters.
struct Slot {
    env: Box<dyn MultiAgentEnv>,
    rng: EnvRng,
    ret: f64,
    len: usize,
    active: bool,
}

/// What happened to one copy in one batched step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SlotStep {
    /// Team reward.
    pub reward: f32,
    /// Terminal state reached (no bootstrap).
    pub terminated: bool,
    /// Time limit hit; [`VecEnv::final_obs`] holds the last observation for bootstrapping.
    pub truncated: bool,
    /// Metrics (with `return` and `length`) of the episode that ended in this step.
    pub episode: Option<EpisodeMetrics>,
}

/// An owned joint-action buffer for every copy of a batch, copy-major.
#[derive(Clone, Debug, PartialEq)]
pub enum ActionBuf {
    /// `[copies * n_agents]` action indices.
    Discrete(Vec<u32>),
    /// `[copies * n_agents * dim]` raw actions.
    Continuous(Vec<f32>),
}

impl ActionBuf {
    /// A zeroed buffer for `copies` copies of `spec`.
    pub fn for_spec(spec: &EnvSpec, copies: usize) -> Self {
        match spec.action {
            ActionSpace::Discrete { .. } => ActionBuf::Discrete(vec![0; copies * spec.n_agents]),
            ActionSpace::Continuous { dim } => ActionBuf::Continuous(vec![0.0; copies * spec.n_agents * dim]),
        }
    }

    /// The buffer as a batch for [`VecEnv::step`].
    pub fn as_batch(&self) -> BatchActions<'_> {
        match self {
            ActionBuf::Discrete(a) => BatchActions::Discrete(a),
            ActionBuf::Continuous(a) => BatchActions::Continuous(a),
        }
    }
}

/// Joint actions of every copy, copy-major.
#[derive(Clone, Copy, Debug)]
pub enum BatchActions<'a> {
    /// `[copies * n_agents]` indices.
    Discrete(&'a [u32]),
    /// `[copies * n_agents * dim]` floats.
    Continuous(&'a [f32]),
}

#[derive(Serialize, Deserialize)]
struct SlotSnapshot {
    env: serde_json::Value,
    rng: EnvRng,
    ret: f64,
    len: usize,
    active: bool,
}

/// A batch of env copies.
pub struct VecEnv {
    spec: EnvSpec,
    slots: Vec<Slot>,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    masks: Option<Vec<bool>>,
    final_masks: Option<Vec<bool>>,
    active: Vec<bool>,
    out: Vec<SlotStep>,
    auto_reset: bool,
    /// Centralised-critic inputs `[copies, n_agents, agent_state_dim]` (and at the end of the
    /// episodes that finished in the last step), gathered only for algorithms that use them.
    states: Option<(Vec<f32>, Vec<f32>)>,
}

impl VecEnv {
    /// `copies` envs made by `make(k)`, copy `k` seeded with stream `k` of `domain`.
    ///
    /// With `auto_reset`, a finished copy starts its next episode in the same step (training).
    /// Without it, a finished copy stays finished and is skipped (evaluation of one episode each).
    pub fn new(
        copies: usize,
        master_seed: u64,
        domain: &str,
        auto_reset: bool,
        make: impl Fn(usize) -> Result<Box<dyn MultiAgentEnv>, EnvError>,
    ) -> Result<Self, EnvError> {
        if copies == 0 {
            return Err(EnvError::config("copies", 0, "need at least one env copy"));
        }
        let slots = (0..copies)
            .map(|k| {
                Ok(Slot {
                    env: make(k)?,
                    rng: stream_rng(master_seed, domain, k as u64),
                    ret: 0.0,
                    len: 0,
                    active: true,
                })
            })
            .collect::<Result<Vec<_>, EnvError>>()?;
        let spec = slots[0].env.spec().clone();
        if let Some(k) = slots.iter().position(|s| s.env.spec() != &spec) {
            return Err(EnvError::config("copies", k, "every copy must have the same spec"));
        }
        let per = spec.n_agents * spec.obs_dim;
        let masks = match spec.action {
            ActionSpace::Discrete { n } => Some(vec![true; copies * spec.n_agents * n]),
            ActionSpace::Continuous { .. } => None,
        };
        Ok(VecEnv {
            obs: vec![0.0; copies * per],
            final_obs: vec![0.0; copies * per],
            final_masks: masks.clone(),
            masks,
            active: vec![true; copies * spec.n_agents],
            out: vec![SlotStep::default(); copies],
            slots,
            spec,
            auto_reset,
            states: None,
        })
    }

    /// Also gathers every agent's centralised-critic input after each reset and step
    /// ([`agent_states`](Self::agent_states)); filled at once from the copies' current state.
    ///
    /// # Panics
    /// If the env has no critic input (`agent_state_dim = 0`): every srsv env has one.
    pub fn track_agent_states(&mut self) {
        assert!(self.spec.agent_state_dim > 0, "{} has no centralised-critic input", self.spec.name);
        let per = self.spec.n_agents * self.spec.agent_state_dim;
        let mut cur = vec![0.0; self.slots.len() * per];
        for (slot, c) in self.slots.iter().zip(cur.chunks_mut(per.max(1))) {
            slot.env.agent_states(c);
        }
        self.states = Some((cur, vec![0.0; self.slots.len() * per]));
    }

    /// Current centralised-critic inputs `[copies, n_agents, agent_state_dim]`, when tracked.
    pub fn agent_states(&self) -> Option<&[f32]> {
        self.states.as_ref().map(|(c, _)| c.as_slice())
    }

    /// Centralised-critic inputs at the end of the episodes that finished in the last step
    /// (see [`final_obs`](Self::final_obs)), when tracked.
    pub fn final_agent_states(&self) -> Option<&[f32]> {
        self.states.as_ref().map(|(_, f)| f.as_slice())
    }

    /// Spec shared by every copy.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Number of copies.
    pub fn copies(&self) -> usize {
        self.slots.len()
    }

    /// Resets every copy.
    pub fn reset(&mut self) -> Result<(), EnvError> {
        let per = self.spec.n_agents * self.spec.obs_dim;
        let width = self.mask_width();
        let n = self.spec.n_agents.max(1);
        let mut masks = self.masks.take();
        let mask_chunks: Vec<Option<&mut [bool]>> = split_opt(masks.as_deref_mut(), width, self.slots.len());
        let mut states = self.states.take();
        let state_chunks = split_states(states.as_mut(), (n * self.spec.agent_state_dim).max(1), self.slots.len()).0;
        let res: Vec<Result<(), EnvError>> = self
            .slots
            .par_iter_mut()
            .zip(self.obs.par_chunks_mut(per))
            .zip(self.active.par_chunks_mut(n))
            .zip(mask_chunks.into_par_iter().zip(state_chunks.into_par_iter()))
            .map(|(((slot, obs), act), (mask, st))| {
                slot.env.reset(&mut slot.rng)?;
                if let Some(st) = st {
                    slot.env.agent_states(st);
                }
                slot.ret = 0.0;
                slot.len = 0;
                slot.active = true;
                obs.copy_from_slice(slot.env.obs());
                act.copy_from_slice(slot.env.active_agents());
                if let (Some(m), Some(src)) = (mask, slot.env.action_mask()) {
                    m.copy_from_slice(src);
                }
                Ok(())
            })
            .collect();
        self.masks = masks;
        self.states = states;
        res.into_iter().collect()
    }

    fn mask_width(&self) -> usize {
        match self.spec.action {
            ActionSpace::Discrete { n } => self.spec.n_agents * n,
            ActionSpace::Continuous { .. } => 0,
        }
    }

    /// Steps every active copy with its slice of `actions`.
    pub fn step(&mut self, actions: BatchActions<'_>) -> Result<&[SlotStep], EnvError> {
        let e = self.slots.len();
        let n = self.spec.n_agents;
        let per = n * self.spec.obs_dim;
        let (chunks, width): (Vec<Actions<'_>>, usize) = match (actions, &self.spec.action) {
            (BatchActions::Discrete(a), ActionSpace::Discrete { .. }) => {
                (a.chunks(n.max(1)).map(Actions::Discrete).collect(), n)
            }
            (BatchActions::Continuous(a), ActionSpace::Continuous { dim }) => {
                (a.chunks((n * dim).max(1)).map(Actions::Continuous).collect(), n * dim)
            }
            _ => return Err(EnvError::BadAction(format!("{} takes {:?} actions", self.spec.name, self.spec.action))),
        };
        let len = match actions {
            BatchActions::Discrete(a) => a.len(),
            BatchActions::Continuous(a) => a.len(),
        };
        if len != e * width {
            return Err(EnvError::BadAction(format!("{e} copies need {} action values, got {len}", e * width)));
        }
        let auto_reset = self.auto_reset;
        let mw = self.mask_width();
        let mut masks = self.masks.take();
        let mask_chunks = split_opt(masks.as_deref_mut(), mw, e);
        let mut final_masks = self.final_masks.take();
        let final_chunks = split_opt(final_masks.as_deref_mut(), mw, e);
        let mut states = self.states.take();
        let (st_chunks, st_final) = split_states(states.as_mut(), (n * self.spec.agent_state_dim).max(1), e);
        let res: Vec<Result<(), EnvError>> = self
            .slots
            .par_iter_mut()
            .zip(chunks.into_par_iter())
            .zip(self.obs.par_chunks_mut(per))
            .zip(self.final_obs.par_chunks_mut(per))
            .zip(self.active.par_chunks_mut(n.max(1)))
            .zip(mask_chunks.into_par_iter().zip(final_chunks.into_par_iter()))
            .zip(self.out.par_iter_mut().zip(st_chunks.into_par_iter().zip(st_final.into_par_iter())))
            .map(|((((((slot, act), obs), fin), alive), (mask, fin_mask)), (out, (st, st_fin)))| {
                *out = SlotStep::default();
                if !slot.active {
                    return Ok(());
                }
                let o = slot.env.step(act, &mut slot.rng)?;
                slot.ret += f64::from(o.reward);
                slot.len += 1;
                *out = SlotStep { reward: o.reward, terminated: o.terminated, truncated: o.truncated, episode: None };
                if o.finished() {
                    let mut m = EpisodeMetrics(vec![("return".into(), slot.ret), ("length".into(), slot.len as f64)]);
                    m.0.extend(slot.env.metrics().0);
                    out.episode = Some(m);
                    fin.copy_from_slice(slot.env.obs());
                    if let (Some(m), Some(src)) = (fin_mask, slot.env.action_mask()) {
                        m.copy_from_slice(src);
                    }
                    if let Some(f) = st_fin {
                        slot.env.agent_states(f);
                    }
                    if auto_reset {
                        slot.env.reset(&mut slot.rng)?;
                        slot.ret = 0.0;
                        slot.len = 0;
                    } else {
                        slot.active = false;
                    }
                }
                obs.copy_from_slice(slot.env.obs());
                alive.copy_from_slice(slot.env.active_agents());
                if let (Some(m), Some(src)) = (mask, slot.env.action_mask()) {
                    m.copy_from_slice(src);
                }
                if let Some(st) = st {
                    slot.env.agent_states(st);
                }
                Ok(())
            })
            .collect();
        self.masks = masks;
        self.final_masks = final_masks;
        self.states = states;
        res.into_iter().collect::<Result<(), EnvError>>()?;
        Ok(&self.out)
    }

    /// Current observations `[copies, n_agents, obs_dim]`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Observations at the end of the episodes that finished in the last step (rows of copies
    /// whose last [`SlotStep`] is finished; other rows are stale).
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }

    /// Which agents still act `[copies, n_agents]`.
    pub fn active(&self) -> &[bool] {
        &self.active
    }

    /// Action masks at the end of the episodes that finished in the last step (see
    /// [`final_obs`](Self::final_obs)).
    pub fn final_masks(&self) -> Option<&[bool]> {
        self.final_masks.as_deref()
    }

    /// Current action masks `[copies, n_agents, n_actions]` (discrete envs).
    pub fn masks(&self) -> Option<&[bool]> {
        self.masks.as_deref()
    }

    /// Whether every copy has finished (only without auto-reset).
    pub fn all_done(&self) -> bool {
        self.slots.iter().all(|s| !s.active)
    }

    /// The env of copy `k` (recording, reference actions).
    pub fn env(&self, k: usize) -> &dyn MultiAgentEnv {
        self.slots[k].env.as_ref()
    }

    /// Is copy `k` still running its episode?
    pub fn is_active(&self, k: usize) -> bool {
        self.slots[k].active
    }

    /// Reference-policy actions of every active copy into `out`.
    pub fn reference_actions(&self, out: &mut ActionBuf) -> Result<(), EnvError> {
        let n = self.spec.n_agents.max(1);
        match out {
            ActionBuf::Discrete(a) => {
                for (slot, o) in self.slots.iter().zip(a.chunks_mut(n)).filter(|(s, _)| s.active) {
                    slot.env.reference_actions(ActionsMut::Discrete(o))?;
                }
            }
            ActionBuf::Continuous(a) => {
                let w = n * self.spec.action.width();
                for (slot, o) in self.slots.iter().zip(a.chunks_mut(w)).filter(|(s, _)| s.active) {
                    slot.env.reference_actions(ActionsMut::Continuous(o))?;
                }
            }
        }
        Ok(())
    }

    /// Serialises every copy (env state, generator, counters).
    pub fn snapshot(&self) -> serde_json::Value {
        let s: Vec<SlotSnapshot> = self
            .slots
            .iter()
            .map(|s| SlotSnapshot {
                env: s.env.snapshot(),
                rng: s.rng.clone(),
                ret: s.ret,
                len: s.len,
                active: s.active,
            })
            .collect();
        serde_json::to_value(s).expect("snapshots serialise")
    }

    /// Restores a [`snapshot`](Self::snapshot) taken from a batch with the same spec and size.
    pub fn restore(&mut self, v: &serde_json::Value) -> Result<(), EnvError> {
        let snaps: Vec<SlotSnapshot> =
            serde_json::from_value(v.clone()).map_err(|e| EnvError::BadSnapshot(e.to_string()))?;
        if snaps.len() != self.slots.len() {
            return Err(EnvError::BadSnapshot(format!("{} copies saved, {} here", snaps.len(), self.slots.len())));
        }
        let per = self.spec.n_agents * self.spec.obs_dim;
        let mw = self.mask_width();
        for (k, (slot, s)) in self.slots.iter_mut().zip(snaps).enumerate() {
            slot.env.restore(&s.env)?;
            slot.rng = s.rng;
            slot.ret = s.ret;
            slot.len = s.len;
            slot.active = s.active;
            self.obs[k * per..(k + 1) * per].copy_from_slice(slot.env.obs());
            let n = self.spec.n_agents;
            self.active[k * n..(k + 1) * n].copy_from_slice(slot.env.active_agents());
            if let (Some(m), Some(src)) = (self.masks.as_mut(), slot.env.action_mask()) {
                m[k * mw..(k + 1) * mw].copy_from_slice(src);
            }
            if let Some((c, _)) = self.states.as_mut() {
                let per = n * self.spec.agent_state_dim;
                slot.env.agent_states(&mut c[k * per..(k + 1) * per]);
            }
        }
        Ok(())
    }
}

type StateChunks<'a> = (Vec<Option<&'a mut [f32]>>, Vec<Option<&'a mut [f32]>>);

/// Splits the tracked critic inputs (current, final) into `k` chunks of `width` each.
fn split_states(states: Option<&mut (Vec<f32>, Vec<f32>)>, width: usize, k: usize) -> StateChunks<'_> {
    match states {
        Some((c, f)) => (c.chunks_mut(width).map(Some).collect(), f.chunks_mut(width).map(Some).collect()),
        None => ((0..k).map(|_| None).collect(), (0..k).map(|_| None).collect()),
    }
}

/// Splits an optional buffer into `k` chunks of `width` (all `None` without a buffer).
fn split_opt(buf: Option<&mut [bool]>, width: usize, k: usize) -> Vec<Option<&mut [bool]>> {
    match buf {
        Some(b) if width > 0 => b.chunks_mut(width).map(Some).collect(),
        _ => (0..k).map(|_| None).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dubins::{DubinsCar, DubinsConfig};

    fn batch(seed: u64, copies: usize) -> VecEnv {
        let cfg = DubinsConfig { max_steps: 20, ..DubinsConfig::default() };
        let mut v =
            VecEnv::new(copies, seed, "env", true, |_| Ok(Box::new(DubinsCar::new(cfg.clone())?) as _)).unwrap();
        v.reset().unwrap();
        v
    }

    fn rollout(v: &mut VecEnv, steps: usize) -> (Vec<f32>, Vec<f32>, usize) {
        let mut rewards = vec![];
        let mut episodes = 0;
        let n = v.copies() * v.spec().n_agents * 2;
        for t in 0..steps {
            let a: Vec<f32> = (0..n).map(|k| ((k + t) as f32 * 0.61).sin()).collect();
            for s in v.step(BatchActions::Continuous(&a)).unwrap() {
                rewards.push(s.reward);
                episodes += usize::from(s.episode.is_some());
            }
        }
        (rewards, v.obs().to_vec(), episodes)
    }

    #[test]
    fn same_seed_same_batch_whatever_the_thread_count() {
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let a = one.install(|| rollout(&mut batch(3, 6), 45));
        let b = two.install(|| rollout(&mut batch(3, 6), 45));
        assert_eq!(a, b);
        assert_eq!(a.2, 12, "two complete episodes of 20 steps per copy, auto-reset");
        let c = rollout(&mut batch(4, 6), 45);
        assert_ne!(a.0, c.0);
    }

    #[test]
    fn copies_get_different_episodes() {
        let v = batch(0, 2);
        let per = v.spec().n_agents * v.spec().obs_dim;
        assert_ne!(&v.obs()[..per], &v.obs()[per..]);
    }

    #[test]
    fn snapshot_round_trip_continues_identically() {
        let mut a = batch(8, 3);
        rollout(&mut a, 7);
        let snap = a.snapshot();
        let mut b = batch(99, 3);
        b.restore(&snap).unwrap();
        assert_eq!(rollout(&mut a, 30), rollout(&mut b, 30));
    }

    #[test]
    fn without_auto_reset_each_copy_runs_one_episode() {
        let cfg = DubinsConfig { max_steps: 5, ..DubinsConfig::default() };
        let mut v = VecEnv::new(2, 0, "eval", false, |_| Ok(Box::new(DubinsCar::new(cfg.clone())?) as _)).unwrap();
        v.reset().unwrap();
        let a = vec![0.0; 32];
        let mut ends = 0;
        for _ in 0..8 {
            ends += v.step(BatchActions::Continuous(&a)).unwrap().iter().filter(|s| s.episode.is_some()).count();
        }
        assert_eq!(ends, 2);
        assert!(v.all_done());
    }
}
