//! The rollout side of an algorithm: what acts in the envs, during training and evaluation.
//!
//! [`RolloutPolicy`] is the one interface the collector and the evaluator call: SrSv/MAT's
//! KV-cached decode ([`Inference`]) and MAPPO's independent actor with its centralised critic
//! ([`MappoInference`]) implement it. A recurrent policy (rMAPPO) carries a [`Memory`] per
//! agent, owned by the caller, reset by the caller when an episode starts.

use std::path::Path;

use burn::prelude::*;
use serde::{Deserialize, Serialize};
use srsv_envs::{ActionSpace, EnvRng, EnvSpec};
use srsv_model::checkpoint::{self, StoredNetwork};
use srsv_model::infer::{DecodeRequest, Decoded, Inference};
use srsv_model::mappo::infer::MappoInference;
use srsv_model::mappo::net::MappoNet;
use srsv_model::{ActionKind, SrsvNet};

use crate::error::{Error, Result};

/// One decode: `rows` env copies of `n` agents each.
#[derive(Clone, Copy, Debug)]
pub struct PolicyInput<'a> {
    /// Env copies.
    pub rows: usize,
    /// Agents per copy.
    pub n: usize,
    /// `[rows * n * obs_dim]`.
    pub obs: &'a [f32],
    /// `[rows * n * A]` availability (discrete envs).
    pub available: Option<&'a [bool]>,
    /// `[rows * n * state_dim]` critic inputs (policies whose [`RolloutPolicy::needs_states`]).
    pub states: Option<&'a [f32]>,
    /// Argmax / mean actions.
    pub greedy: bool,
    /// Also compute the values.
    pub values: bool,
}

/// Recurrent state of every agent of every copy (actor and critic), `[rows * n * width]` each.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Memory {
    /// Hidden width per agent.
    pub width: usize,
    /// The actor's hidden states.
    pub actor: Vec<f32>,
    /// The critic's hidden states.
    pub critic: Vec<f32>,
}

impl Memory {
    /// Zero state for `agents` agents.
    pub fn zeros(agents: usize, width: usize) -> Self {
        Memory { width, actor: vec![0.0; agents * width], critic: vec![0.0; agents * width] }
    }

    /// Zeroes the state of agents `agents` (an episode starts).
    pub fn reset(&mut self, agents: std::ops::Range<usize>) {
        let w = self.width;
        self.actor[agents.start * w..agents.end * w].fill(0.0);
        self.critic[agents.start * w..agents.end * w].fill(0.0);
    }

    /// The state of agents `agents` as a memory of its own.
    pub fn slice(&self, agents: std::ops::Range<usize>) -> Memory {
        let w = self.width;
        Memory {
            width: w,
            actor: self.actor[agents.start * w..agents.end * w].to_vec(),
            critic: self.critic[agents.start * w..agents.end * w].to_vec(),
        }
    }
}

/// A policy that acts in envs.
pub trait RolloutPolicy: Send + Sync {
    /// Actions (and, with `values`, values) of every agent; advances `memory` for a recurrent
    /// policy. Copy `k` samples from `rngs[k]`.
    fn decode(&self, x: &PolicyInput<'_>, rngs: &mut [EnvRng], memory: Option<&mut Memory>) -> Result<Decoded>;

    /// Whether [`PolicyInput::states`] must be given (a centralised critic) when values are asked.
    fn needs_states(&self) -> bool {
        false
    }

    /// Hidden width per agent of a recurrent policy.
    fn memory_width(&self) -> Option<usize> {
        None
    }

    /// The policy's observation width and action kind, for checking an env against it.
    fn io(&self) -> (usize, ActionKind);

    /// Refuses an env whose observations or actions the policy was not built for.
    fn check_env(&self, spec: &EnvSpec) -> Result<()> {
        check_io(self.io(), spec)
    }
}

/// Refuses an env whose observation width or action kind is not `io`'s.
fn check_io((obs_dim, action): (usize, ActionKind), spec: &EnvSpec) -> Result<()> {
    let kind_ok = match (action, &spec.action) {
        (ActionKind::Discrete { n }, ActionSpace::Discrete { n: m }) => n == *m,
        (ActionKind::Continuous { dim }, ActionSpace::Continuous { dim: m }) => dim == *m,
        _ => false,
    };
    if obs_dim != spec.obs_dim || !kind_ok {
        let model = match action {
            ActionKind::Discrete { n } => format!("{n} discrete actions"),
            ActionKind::Continuous { dim } => format!("{dim} continuous action components"),
        };
        let env = match &spec.action {
            ActionSpace::Discrete { n } => format!("{n} discrete actions"),
            ActionSpace::Continuous { dim } => format!("{dim} continuous action components"),
        };
        return Err(Error::input(format!(
            "the model takes observations of width {obs_dim} and {model}, but this env ({}) gives width {} and {env} (another map or env options than the model was trained on)",
            spec.name, spec.obs_dim
        )));
    }
    Ok(())
}

fn decode_err(e: srsv_model::ModelError) -> Error {
    Error::Internal(format!("decode: {e}"))
}

impl RolloutPolicy for Inference {
    fn decode(&self, x: &PolicyInput<'_>, rngs: &mut [EnvRng], _: Option<&mut Memory>) -> Result<Decoded> {
        let req = DecodeRequest {
            rows: x.rows,
            n: x.n,
            obs: x.obs,
            available: x.available,
            greedy: x.greedy,
            values: x.values,
            keep_logits: false,
        };
        Inference::decode(self, &req, rngs).map_err(decode_err)
    }

    fn io(&self) -> (usize, ActionKind) {
        (self.config().obs_dim, self.config().action)
    }
}

impl RolloutPolicy for MappoInference {
    fn decode(&self, x: &PolicyInput<'_>, rngs: &mut [EnvRng], memory: Option<&mut Memory>) -> Result<Decoded> {
        let cfg = self.config();
        if cfg.recurrent && memory.is_none() {
            return Err(Error::Internal("a recurrent policy needs its memory".into()));
        }
        let agents = x.rows * x.n;
        if let Some(m) = memory.as_ref()
            && m.actor.len() != agents * m.width
        {
            return Err(Error::Internal(format!(
                "memory for {} agents, decode of {agents}",
                m.actor.len() / m.width.max(1)
            )));
        }
        let (actor_h, critic_h) = match memory {
            Some(m) if cfg.recurrent => (Some(&mut m.actor[..]), Some(&mut m.critic[..])),
            _ => (None, None),
        };
        let a = self.act(x.obs, x.available, x.greedy, actor_h, rngs, x.n.max(1));
        let values = if x.values {
            let states = x.states.ok_or_else(|| Error::Internal("MAPPO's critic needs the critic inputs".into()))?;
            if states.len() != agents * cfg.state_dim {
                return Err(Error::Internal(format!(
                    "critic inputs: {} values for {agents} agents of width {}",
                    states.len(),
                    cfg.state_dim
                )));
            }
            self.values(states, critic_h)
        } else {
            Vec::new()
        };
        Ok(Decoded { actions: a.actions, log_prob: a.log_prob, values, branch: None, logits: Vec::new() })
    }

    fn needs_states(&self) -> bool {
        true
    }

    fn memory_width(&self) -> Option<usize> {
        self.config().recurrent.then_some(self.config().hidden)
    }

    fn io(&self) -> (usize, ActionKind) {
        (self.config().obs_dim, self.config().action)
    }
}

/// One MAPPO network per agent (A2PO's separate policies): agent `i` of every copy acts with
/// network `i`, so it acts only with its training population.
#[derive(Clone, Debug)]
pub struct SeparateMappoInference {
    agents: Vec<MappoInference>,
}

impl SeparateMappoInference {
    /// Copies the weights of every agent's network.
    pub fn new(nets: &[MappoNet]) -> Self {
        SeparateMappoInference { agents: nets.iter().map(MappoInference::new).collect() }
    }

    fn population_err(&self, n: usize) -> Error {
        let m = self.agents.len();
        Error::input(format!(
            "the model has one policy per agent (A2PO's separate policies) for {m} agents: it acts only with {m} agents, not {n}"
        ))
    }
}

/// Rows of agent `i` of every copy of a `[rows * n * width]` array.
fn agent_rows<T: Copy>(src: &[T], rows: usize, n: usize, i: usize) -> Vec<T> {
    let width = src.len() / (rows * n).max(1);
    (0..rows).flat_map(|r| src[(r * n + i) * width..(r * n + i + 1) * width].iter().copied()).collect()
}

/// Writes agent `i`'s rows back into a `[rows * n * width]` array.
fn put_agent_rows<T: Copy>(dst: &mut [T], part: &[T], rows: usize, n: usize, i: usize) {
    let width = dst.len() / (rows * n).max(1);
    for r in 0..rows {
        dst[(r * n + i) * width..(r * n + i + 1) * width].copy_from_slice(&part[r * width..(r + 1) * width]);
    }
}

impl RolloutPolicy for SeparateMappoInference {
    fn decode(&self, x: &PolicyInput<'_>, rngs: &mut [EnvRng], mut memory: Option<&mut Memory>) -> Result<Decoded> {
        let n = self.agents.len();
        if x.n != n {
            return Err(self.population_err(x.n));
        }
        let cfg = self.agents[0].config();
        let (rows, w) = (x.rows, cfg.action.width());
        if cfg.recurrent && memory.is_none() {
            return Err(Error::Internal("a recurrent policy needs its memory".into()));
        }
        let mut actions = match cfg.action {
            ActionKind::Discrete { .. } => srsv_model::infer::ActionsOut::Discrete(vec![0; rows * n]),
            ActionKind::Continuous { dim } => srsv_model::infer::ActionsOut::Continuous(vec![0.0; rows * n * dim]),
        };
        let mut log_prob = vec![0.0f32; rows * n * w];
        let mut values = if x.values { vec![0.0f32; rows * n] } else { Vec::new() };
        for (i, net) in self.agents.iter().enumerate() {
            let obs = agent_rows(x.obs, rows, n, i);
            let avail = x.available.map(|a| agent_rows(a, rows, n, i));
            let mut hidden = memory
                .as_ref()
                .filter(|_| cfg.recurrent)
                .map(|m| (agent_rows(&m.actor, rows, n, i), agent_rows(&m.critic, rows, n, i)));
            // Copy r is row r of this agent's batch: it draws from rngs[r].
            let a = net.act(&obs, avail.as_deref(), x.greedy, hidden.as_mut().map(|h| &mut h.0[..]), rngs, 1);
            match (&mut actions, a.actions) {
                (srsv_model::infer::ActionsOut::Discrete(d), srsv_model::infer::ActionsOut::Discrete(p)) => {
                    put_agent_rows(d, &p, rows, n, i)
                }
                (srsv_model::infer::ActionsOut::Continuous(d), srsv_model::infer::ActionsOut::Continuous(p)) => {
                    put_agent_rows(d, &p, rows, n, i)
                }
                _ => unreachable!("one action kind per model"),
            }
            put_agent_rows(&mut log_prob, &a.log_prob, rows, n, i);
            if x.values {
                let states =
                    x.states.ok_or_else(|| Error::Internal("MAPPO's critic needs the critic inputs".into()))?;
                let s = agent_rows(states, rows, n, i);
                let v = net.values(&s, hidden.as_mut().map(|h| &mut h.1[..]));
                put_agent_rows(&mut values, &v, rows, n, i);
            }
            if let (Some(m), Some((ha, hc))) = (memory.as_deref_mut(), hidden) {
                put_agent_rows(&mut m.actor, &ha, rows, n, i);
                put_agent_rows(&mut m.critic, &hc, rows, n, i);
            }
        }
        Ok(Decoded { actions, log_prob, values, branch: None, logits: Vec::new() })
    }

    fn needs_states(&self) -> bool {
        true
    }

    fn memory_width(&self) -> Option<usize> {
        let c = self.agents[0].config();
        c.recurrent.then_some(c.hidden)
    }

    fn io(&self) -> (usize, ActionKind) {
        (self.agents[0].config().obs_dim, self.agents[0].config().action)
    }

    fn check_env(&self, spec: &EnvSpec) -> Result<()> {
        if spec.n_agents != self.agents.len() {
            return Err(self.population_err(spec.n_agents));
        }
        check_io(self.io(), spec)
    }
}

/// A trained network loaded from a model folder, whichever algorithm trained it.
#[derive(Clone, Debug)]
pub enum LoadedModel {
    /// SrSv, its ablations, MAT.
    Srsv(Box<SrsvNet>),
    /// MAPPO / rMAPPO / A2PO with a shared policy.
    Mappo(Box<MappoNet>),
    /// A2PO's separate policies: one network per agent.
    MappoAgents(Vec<MappoNet>),
}

impl LoadedModel {
    /// Loads the network in model folder `dir` (CPU).
    pub fn load(dir: &Path) -> Result<Self> {
        let input = |e: srsv_model::ModelError| Error::input(e.to_string());
        match checkpoint::read_network(dir).map_err(input)? {
            StoredNetwork::Srsv(_) => {
                Ok(LoadedModel::Srsv(Box::new(checkpoint::load_model(dir, &Device::flex(), None).map_err(input)?)))
            }
            StoredNetwork::Mappo(_) => {
                Ok(LoadedModel::Mappo(Box::new(checkpoint::load_mappo(dir, &Device::flex(), None).map_err(input)?)))
            }
            StoredNetwork::MappoAgents(..) => {
                Ok(LoadedModel::MappoAgents(checkpoint::load_mappo_agents(dir, &Device::flex(), None).map_err(input)?))
            }
        }
    }

    /// The rollout policy of these weights.
    pub fn policy(&self) -> std::sync::Arc<dyn RolloutPolicy> {
        match self {
            LoadedModel::Srsv(net) => std::sync::Arc::new(Inference::new(net)),
            LoadedModel::Mappo(net) => std::sync::Arc::new(MappoInference::new(net)),
            LoadedModel::MappoAgents(nets) => std::sync::Arc::new(SeparateMappoInference::new(nets)),
        }
    }

    /// A one-line description (`srsv eval` prints it).
    pub fn describe(&self) -> String {
        match self {
            LoadedModel::Srsv(net) => {
                let c = net.config();
                format!("{} network, value {}", c.arch.name(), c.value.name())
            }
            LoadedModel::Mappo(net) => {
                let c = net.config();
                format!("{} network, hidden {} x {}", if c.recurrent { "rmappo" } else { "mappo" }, c.hidden, c.layers)
            }
            LoadedModel::MappoAgents(nets) => {
                let c = nets[0].config();
                let kind = if c.recurrent { "rmappo" } else { "mappo" };
                format!("{} separate {kind} networks (one per agent), hidden {} x {}", nets.len(), c.hidden, c.layers)
            }
        }
    }
}
