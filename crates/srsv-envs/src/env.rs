//! The multi-agent environment interface every srsv env implements.
//!
//! An env holds `n` agents that act at the same time and share one team reward. Each agent sees a
//! fixed-width observation (the width does not depend on `n`, so a policy trained with 8 agents
//! runs with 1024). Envs are plain Rust: no tensors, no model; the trainer converts batches.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;
use crate::rng::EnvRng;

/// What one agent's action is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ActionSpace {
    /// One of `n` actions; the env publishes which are available (see [`MultiAgentEnv::action_mask`]).
    Discrete {
        /// Number of actions.
        n: usize,
    },
    /// A real vector of `dim` unbounded components (envs squash or clip themselves).
    Continuous {
        /// Number of components.
        dim: usize,
    },
}

impl ActionSpace {
    /// Floats per agent in a continuous action, 1 for a discrete one.
    pub fn width(&self) -> usize {
        match self {
            ActionSpace::Discrete { .. } => 1,
            ActionSpace::Continuous { dim } => *dim,
        }
    }
}

/// Static description of an env instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Env name as used in configs (`"dubins"`, `"smac"`).
    pub name: String,
    /// Number of agents `n`.
    pub n_agents: usize,
    /// Width of one agent's observation.
    pub obs_dim: usize,
    /// Width of the global state.
    pub state_dim: usize,
    /// Width of one agent's centralised-critic input ([`MultiAgentEnv::agent_states`]): SMAC's
    /// agent-specific state (MAPPO's `state_agent`), elsewhere the global state.
    #[serde(default)]
    pub agent_state_dim: usize,
    /// Per-agent action space.
    pub action: ActionSpace,
    /// Time limit in steps (the episode is truncated there).
    pub max_steps: usize,
    /// The metric progress bars show (e.g. `"reach_ratio"`, `"win_rate"`).
    pub primary_metric: String,
    /// The metric that picks the best checkpoint (DubinsCar: success ratio, since the nominal
    /// controller alone already reaches every goal).
    pub selection_metric: String,
}

impl EnvSpec {
    /// Number of discrete actions (None for continuous envs).
    pub fn action_count(&self) -> Option<usize> {
        match self.action {
            ActionSpace::Discrete { n } => Some(n),
            ActionSpace::Continuous { .. } => None,
        }
    }
}

/// The joint action of all `n` agents of one env, agent-major.
#[derive(Clone, Copy, Debug)]
pub enum Actions<'a> {
    /// `n` action indices.
    Discrete(&'a [u32]),
    /// `n * dim` floats.
    Continuous(&'a [f32]),
}

/// A mutable joint-action buffer of one env, agent-major.
#[derive(Debug)]
pub enum ActionsMut<'a> {
    /// `n` action indices.
    Discrete(&'a mut [u32]),
    /// `n * dim` floats.
    Continuous(&'a mut [f32]),
}

/// What one step returns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// Team reward shared by every agent.
    pub reward: f32,
    /// The episode ended in a terminal state (no bootstrap).
    pub terminated: bool,
    /// The episode hit its time limit; the last state is not terminal (bootstrap from it).
    pub truncated: bool,
}

impl StepOutcome {
    /// The episode is over, for either reason.
    pub fn finished(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Named episode metrics, in a fixed order (so tables and CSV columns are stable).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics(pub Vec<(String, f64)>);

impl EpisodeMetrics {
    /// Value of a metric by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.0.iter().find(|(k, _)| k == name).map(|(_, v)| *v)
    }

    /// Adds (or replaces) a metric.
    pub fn set(&mut self, name: &str, value: f64) {
        match self.0.iter_mut().find(|(k, _)| k == name) {
            Some(slot) => slot.1 = value,
            None => self.0.push((name.to_string(), value)),
        }
    }

    /// Metric names in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(k, _)| k.as_str())
    }
}

/// The multi-agent env interface.
///
/// Life cycle: `reset`, then `step` until the outcome says `finished`, then `reset` again.
/// After `reset` and after every `step`, [`obs`](Self::obs) holds the current observations.
pub trait MultiAgentEnv: Send + Sync {
    /// Static description.
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode, drawing everything random from `rng`.
    fn reset(&mut self, rng: &mut EnvRng) -> Result<(), EnvError>;

    /// Applies one joint action. Illegal actions are errors, never silently replaced.
    fn step(&mut self, actions: Actions<'_>, rng: &mut EnvRng) -> Result<StepOutcome, EnvError>;

    /// Current per-agent observations, `[n_agents * obs_dim]`, agent-major.
    fn obs(&self) -> &[f32];

    /// Current global state, `[state_dim]`.
    fn state(&self) -> Vec<f32>;

    /// Each agent's centralised-critic input, `[n_agents * agent_state_dim]`, agent-major.
    ///
    /// The default gives every agent the global state (DubinsCar: every car's state and goal
    /// plus the obstacles; HalfCheetah: the full joint state), as MAPPO does on MPE; SMAC
    /// overrides it with MAPPO's agent-specific state with death masking.
    fn agent_states(&self, out: &mut [f32]) {
        let s = self.state();
        for chunk in out.chunks_mut(s.len().max(1)) {
            chunk.copy_from_slice(&s);
        }
    }

    /// Current availability of each action, `[n_agents * n_actions]`, for discrete envs.
    fn action_mask(&self) -> Option<&[bool]> {
        None
    }

    /// Which agents still act (`[n_agents]`); a finished agent keeps its token but its policy
    /// loss is masked (DubinsCar: stopped at the goal; SMAC: dead).
    fn active_agents(&self) -> &[bool];

    /// Per-agent rewards of the last step (diagnostics; training uses the team reward).
    fn agent_rewards(&self) -> &[f32];

    /// The named terms of the last step's team reward (diagnostics).
    fn reward_terms(&self) -> Vec<(&'static str, f32)>;

    /// Metrics of the episode so far (complete once the episode has finished).
    fn metrics(&self) -> EpisodeMetrics;

    /// Actions of the env's scripted reference policy (DubinsCar: the nominal controller;
    /// SMAC: attack the closest enemy).
    fn reference_actions(&self, out: ActionsMut<'_>) -> Result<(), EnvError>;

    /// The static part of a recording (map, obstacles, goals), written once per episode.
    fn record_header(&self) -> serde_json::Value;

    /// One recorded frame of the current state (and the last applied actions).
    fn record_frame(&self) -> serde_json::Value;

    /// Serialises the full dynamic state, so a run can stop mid-episode and continue exactly.
    fn snapshot(&self) -> serde_json::Value;

    /// Restores a state written by [`snapshot`](Self::snapshot).
    fn restore(&mut self, snapshot: &serde_json::Value) -> Result<(), EnvError>;
}
