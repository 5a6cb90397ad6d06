//! The TOML experiment schema: `[env]`, `[algo]`, `[model]`, `[ppo]`, `[train]`, `[eval]`.
//!
//! Every key has a default (serde `default`), unknown keys are errors (`deny_unknown_fields`),
//! and [`Experiment::validate`] checks every value's domain. `--set a.b=value` overrides any key
//! with the same checks. Errors name the file, the key and the value (with line and column for
//! TOML errors in a file).

use std::path::Path;

use serde::{Deserialize, Serialize};
use srsv_envs::EnvConfig;

use crate::error::ConfigError;

pub use srsv_model::mappo::Activation;
pub use srsv_model::{Arch, Successors, ValueMode};

pub use crate::profile::{AlgoName, Profile, Provenance};

/// `[algo]`: which algorithm trains (`name`), whose hyperparameters (`profile`) and the
/// algorithm's own settings, one options struct per algorithm.
///
/// [`crate::profile::resolve`] fills every key its algorithm reads before the table is
/// deserialised (and refuses a key it does not read), so the options hold values, not
/// defaults; a table without them is not a resolved config ([`AlgoKeys`] reads any file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AlgoKeys", into = "AlgoKeys")]
pub enum AlgoSection {
    /// SrSv (and its architecture ablations).
    Srsv(SequenceOptions),
    /// MAT.
    Mat(SequenceOptions),
    /// MAPPO.
    Mappo(MappoOptions),
    /// rMAPPO.
    Rmappo(RmappoOptions),
    /// A2PO.
    A2po(A2poOptions),
}

impl Default for AlgoSection {
    fn default() -> Self {
        AlgoSection::Srsv(SequenceOptions::default())
    }
}

impl AlgoSection {
    /// The algorithm's name.
    pub fn name(&self) -> AlgoName {
        match self {
            AlgoSection::Srsv(_) => AlgoName::Srsv,
            AlgoSection::Mat(_) => AlgoName::Mat,
            AlgoSection::Mappo(_) => AlgoName::Mappo,
            AlgoSection::Rmappo(_) => AlgoName::Rmappo,
            AlgoSection::A2po(_) => AlgoName::A2po,
        }
    }

    /// Whose hyperparameters it trains with.
    pub fn profile(&self) -> Profile {
        match self {
            AlgoSection::Srsv(o) | AlgoSection::Mat(o) => o.profile,
            AlgoSection::Mappo(o) => o.profile,
            AlgoSection::Rmappo(o) => o.profile,
            AlgoSection::A2po(o) => o.profile,
        }
    }

    /// The sequence algorithms (SrSv, MAT) of `profile`.
    pub fn sequence(name: AlgoName, profile: Profile) -> Self {
        let o = SequenceOptions { profile };
        match name {
            AlgoName::Mat => AlgoSection::Mat(o),
            _ => AlgoSection::Srsv(o),
        }
    }

    /// MAPPO's networks and whether they hold a GRU, for the algorithms that train them
    /// (MAPPO, rMAPPO, A2PO); `None` for the sequence algorithms.
    pub fn mappo_net(&self) -> Option<(&MappoNetOptions, bool)> {
        match self {
            AlgoSection::Srsv(_) | AlgoSection::Mat(_) => None,
            AlgoSection::Mappo(o) => Some((&o.net, false)),
            AlgoSection::Rmappo(o) => Some((&o.net, true)),
            AlgoSection::A2po(o) => Some((&o.net, o.recurrent)),
        }
    }

    /// Steps per training chunk of the GRU (1 without one).
    pub fn chunk_len(&self) -> usize {
        match self {
            AlgoSection::Rmappo(o) => o.chunk_len,
            AlgoSection::A2po(o) if o.recurrent => o.chunk_len.expect("a recurrent A2PO reads its chunk length"),
            _ => 1,
        }
    }
}

/// `[algo]` as a file writes it: every key optional, so that a file's types are checked (with
/// positions) before [`crate::profile::resolve`] fills in the keys its algorithm reads, and so
/// that a key the algorithm does not read can be refused. The typed [`AlgoSection`] is read
/// from it and written back through it, so stored configs keep their form and hashes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct AlgoKeys {
    /// `"srsv"`, `"mat"`, `"mappo"`, `"rmappo"` or `"a2po"` (configs without it: `"mat"` when
    /// `model.value = "mat"`, else `"srsv"`).
    pub name: AlgoName,
    /// `"srsv"` (one shared recipe, the default) or `"original"` (the algorithm's own).
    pub profile: Profile,
    /// MAPPO: the critic's Adam learning rate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critic_lr: Option<f64>,
    /// MAPPO: hidden width of actor and critic.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hidden: Option<usize>,
    /// MAPPO: hidden Linear layers per trunk.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub layers: Option<usize>,
    /// MAPPO: `"relu"` or `"tanh"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub activation: Option<Activation>,
    /// MAPPO: orthogonal gain of the policy head.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy_gain: Option<f64>,
    /// MAPPO: initial log-std of continuous actions.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log_std_init: Option<f32>,
    /// MAPPO: the Gaussian mean is tanh of the policy head (continuous actions; the A2PO
    /// repository's `mu_tanh`). Off unless set; a written config leaves it out while off, so
    /// configs stored before it existed read and hash as before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_tanh: Option<bool>,
    /// rMAPPO (and recurrent A2PO): steps per training chunk of the GRU.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chunk_len: Option<usize>,
    /// A2PO: a GRU in actor and critic (its SMAC and MuJoCo recipes are rMAPPO's networks).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recurrent: Option<bool>,
    /// A2PO: one policy shared by all agents (`true`: acts with any population) or one network
    /// per agent (`false`, its MuJoCo recipe: acts only with the training population).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shared_policy: Option<bool>,
    /// A2PO: how the agents are ordered each update.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub order: Option<AgentOrder>,
    /// A2PO: the order is split into this many blocks, updated one after another (`block_num`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blocks: Option<usize>,
    /// A2PO: block s updates the agents of blocks 1..=s (`use_cum_sequence`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cumulative_blocks: Option<bool>,
    /// A2PO: a critic-only pass before each block's actor pass (`use_two_stage`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub two_stage: Option<bool>,
    /// A2PO: per-agent clip parameters (`clip_param_tuner`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clip_tuner: Option<ClipTuner>,
    /// A2PO: clip of the other agents' ratio product, `[1 - d, 1 + d]` (`others_clip_param`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub others_clip: Option<f32>,
    /// A2PO: recompute the advantage of each block with the preceding agents' off-policy trace
    /// (`--adv gae_trace`); off: the rollout's GAE throughout.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trace: Option<bool>,
    /// A2PO: how lambda enters the trace (`"double"`: the code's, `"single"`: Retrace's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trace_lambda: Option<TraceLambda>,
}

impl TryFrom<AlgoKeys> for AlgoSection {
    type Error = String;

    /// The typed section of a resolved `[algo]`: every key the algorithm reads present, no other.
    fn try_from(k: AlgoKeys) -> Result<Self, String> {
        fn need<T>(v: Option<T>, key: &str, name: AlgoName) -> Result<T, String> {
            v.ok_or_else(|| {
                format!("algo.{key}: missing (algorithm \"{}\"; a config is resolved before it is read)", name.name())
            })
        }
        let name = k.name;
        let net = |k: &AlgoKeys| -> Result<MappoNetOptions, String> {
            Ok(MappoNetOptions {
                critic_lr: need(k.critic_lr, "critic_lr", name)?,
                hidden: need(k.hidden, "hidden", name)?,
                layers: need(k.layers, "layers", name)?,
                activation: need(k.activation, "activation", name)?,
                policy_gain: need(k.policy_gain, "policy_gain", name)?,
                log_std_init: need(k.log_std_init, "log_std_init", name)?,
                mean_tanh: k.mean_tanh.unwrap_or(false),
            })
        };
        let section = match name {
            AlgoName::Srsv | AlgoName::Mat => AlgoSection::sequence(name, k.profile),
            AlgoName::Mappo => AlgoSection::Mappo(MappoOptions { profile: k.profile, net: net(&k)? }),
            AlgoName::Rmappo => AlgoSection::Rmappo(RmappoOptions {
                profile: k.profile,
                net: net(&k)?,
                chunk_len: need(k.chunk_len, "chunk_len", name)?,
            }),
            AlgoName::A2po => AlgoSection::A2po(A2poOptions {
                profile: k.profile,
                net: net(&k)?,
                // A GRU trains on chunks: a recurrent A2PO must have its length.
                chunk_len: if k.recurrent == Some(true) {
                    Some(need(k.chunk_len, "chunk_len", name)?)
                } else {
                    k.chunk_len
                },
                recurrent: need(k.recurrent, "recurrent", name)?,
                shared_policy: need(k.shared_policy, "shared_policy", name)?,
                order: need(k.order, "order", name)?,
                blocks: need(k.blocks, "blocks", name)?,
                cumulative_blocks: need(k.cumulative_blocks, "cumulative_blocks", name)?,
                two_stage: need(k.two_stage, "two_stage", name)?,
                clip_tuner: need(k.clip_tuner, "clip_tuner", name)?,
                others_clip: need(k.others_clip, "others_clip", name)?,
                trace: need(k.trace, "trace", name)?,
                trace_lambda: need(k.trace_lambda, "trace_lambda", name)?,
            }),
        };
        // A key of another algorithm (resolve refuses these in files; this guards other tables).
        // `mean_tanh = false` is its absence.
        let back = AlgoKeys::from(section.clone());
        let k = AlgoKeys { mean_tanh: k.mean_tanh.filter(|&on| on), ..k };
        if back != k {
            return Err(format!("[algo]: keys that algorithm \"{}\" does not read", name.name()));
        }
        Ok(section)
    }
}

impl From<AlgoSection> for AlgoKeys {
    fn from(a: AlgoSection) -> Self {
        let name = a.name();
        let mut k = AlgoKeys { name, profile: a.profile(), ..AlgoKeys::default() };
        let set_net = |k: &mut AlgoKeys, n: MappoNetOptions| {
            k.critic_lr = Some(n.critic_lr);
            k.hidden = Some(n.hidden);
            k.layers = Some(n.layers);
            k.activation = Some(n.activation);
            k.policy_gain = Some(n.policy_gain);
            k.log_std_init = Some(n.log_std_init);
            k.mean_tanh = n.mean_tanh.then_some(true);
        };
        match a {
            AlgoSection::Srsv(_) | AlgoSection::Mat(_) => {}
            AlgoSection::Mappo(o) => set_net(&mut k, o.net),
            AlgoSection::Rmappo(o) => {
                set_net(&mut k, o.net);
                k.chunk_len = Some(o.chunk_len);
            }
            AlgoSection::A2po(o) => {
                set_net(&mut k, o.net);
                k.chunk_len = o.chunk_len;
                k.recurrent = Some(o.recurrent);
                k.shared_policy = Some(o.shared_policy);
                k.order = Some(o.order);
                k.blocks = Some(o.blocks);
                k.cumulative_blocks = Some(o.cumulative_blocks);
                k.two_stage = Some(o.two_stage);
                k.clip_tuner = Some(o.clip_tuner);
                k.others_clip = Some(o.others_clip);
                k.trace = Some(o.trace);
                k.trace_lambda = Some(o.trace_lambda);
            }
        }
        k
    }
}

/// SrSv's and MAT's `[algo]` keys: their settings live under `[model]` and `[ppo]`.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct SequenceOptions {
    /// `"srsv"` (one shared recipe, the default) or `"original"` (the algorithm's own).
    pub profile: Profile,
}

/// MAPPO's networks and critic optimiser (MAPPO, rMAPPO and A2PO read them).
#[derive(Clone, Debug, PartialEq)]
pub struct MappoNetOptions {
    /// The critic's Adam learning rate.
    pub critic_lr: f64,
    /// Hidden width of actor and critic.
    pub hidden: usize,
    /// Hidden Linear layers per trunk.
    pub layers: usize,
    /// `"relu"` or `"tanh"`.
    pub activation: Activation,
    /// Orthogonal gain of the policy head.
    pub policy_gain: f64,
    /// Initial log-std of continuous actions.
    pub log_std_init: f32,
    /// The Gaussian mean is tanh of the policy head (continuous actions).
    pub mean_tanh: bool,
}

/// MAPPO's `[algo]` keys.
#[derive(Clone, Debug, PartialEq)]
pub struct MappoOptions {
    /// Whose hyperparameters.
    pub profile: Profile,
    /// The networks.
    pub net: MappoNetOptions,
}

/// rMAPPO's `[algo]` keys.
#[derive(Clone, Debug, PartialEq)]
pub struct RmappoOptions {
    /// Whose hyperparameters.
    pub profile: Profile,
    /// The networks (with a GRU).
    pub net: MappoNetOptions,
    /// Steps per training chunk of the GRU.
    pub chunk_len: usize,
}

/// A2PO's `[algo]` keys.
#[derive(Clone, Debug, PartialEq)]
pub struct A2poOptions {
    /// Whose hyperparameters.
    pub profile: Profile,
    /// MAPPO's networks.
    pub net: MappoNetOptions,
    /// Steps per training chunk of the GRU (only with `recurrent`).
    pub chunk_len: Option<usize>,
    /// A GRU in actor and critic (its SMAC and MuJoCo recipes are rMAPPO's networks).
    pub recurrent: bool,
    /// One policy shared by all agents (`true`: acts with any population) or one network per
    /// agent (`false`, its MuJoCo recipe: acts only with the training population).
    pub shared_policy: bool,
    /// How the agents are ordered each update.
    pub order: AgentOrder,
    /// The order is split into this many blocks, updated one after another (`block_num`).
    pub blocks: usize,
    /// Block s updates the agents of blocks 1..=s (`use_cum_sequence`).
    pub cumulative_blocks: bool,
    /// A critic-only pass before each block's actor pass (`use_two_stage`).
    pub two_stage: bool,
    /// Per-agent clip parameters (`clip_param_tuner`).
    pub clip_tuner: ClipTuner,
    /// Clip of the other agents' ratio product, `[1 - d, 1 + d]` (`others_clip_param`).
    pub others_clip: f32,
    /// Recompute the advantage of each block with the preceding agents' off-policy trace
    /// (`--adv gae_trace`); off: the rollout's GAE throughout.
    pub trace: bool,
    /// How lambda enters the trace (`"double"`: the code's, `"single"`: Retrace's).
    pub trace_lambda: TraceLambda,
}

/// A2PO's agent order (`seq_strategy`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentOrder {
    /// Descending advantage score.
    Greedy,
    /// The top remaining agent, then a uniformly random one of the rest, and so on.
    SemiGreedy,
    /// A uniformly random permutation.
    Random,
    /// 0, 1, ..., n - 1.
    Cyclic,
}

/// A2PO's per-agent clip parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClipTuner {
    /// `ppo.clip` for every agent.
    None,
    /// From the current-vs-rollout ratios of the agents at and after each index (SMAC).
    WeightRp,
    /// Linear in the order position: tighter for earlier agents (MuJoCo).
    NearLinear,
}

/// How lambda enters A2PO's trace `A_t = delta_t + gamma lambda c_{t+1} A_{t+1}`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TraceLambda {
    /// `c = lambda min(1, rho)`: lambda twice, as A2PO's code (with `rho = 1` it decays as
    /// `(gamma lambda^2)^k`).
    Double,
    /// `c = min(1, rho)`: Retrace (with `rho = 1` exactly GAE).
    Single,
}

/// The value loss's Huber function.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Huber {
    /// `e^2/2` for `|e| <= delta`, else `delta (|e| - delta/2)` (MAPPO's `huber_loss`).
    #[default]
    Symmetric,
    /// MAT's `huber_loss`, whose linear branch only covers `e > delta`: zero loss (and
    /// gradient) for `e < -delta`.
    Mat,
}

/// `[model]`: the network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSection {
    /// The network: `transformer` (SrSv and MAT) or an architecture ablation (`enc`, `dec`,
    /// `mlp`, `gnn`).
    pub arch: Arch,
    /// Encoder and decoder blocks.
    pub n_block: usize,
    /// Embedding width d.
    pub n_embd: usize,
    /// Attention heads (must divide `n_embd`).
    pub n_head: usize,
    /// Value estimate.
    pub value: ValueMode,
    /// Successor actions for `value = "srsv"`.
    pub successors: Successors,
    /// Initial pre-sigmoid std parameter of continuous actions (sigma = 0.5 sigmoid(p); MAT: 1).
    pub std_init: f32,
    /// Greedy branches whose value each PPO minibatch row trains (`value = "srsv"` with
    /// `successors = "greedy"` only; other values ignore it): `"all"`, a count K (capped at
    /// n), or a fraction of n (rounded up). The rest of the branches are not computed in the
    /// update; rollout values are unchanged.
    pub value_branches: ValueBranches,
}

/// `model.value_branches`: `"all"`, a count, or a fraction of the agents.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ValueBranches {
    /// A count K (checked: at least 1).
    Count(i64),
    /// A fraction of n in (0, 1] (checked).
    Fraction(f64),
    /// `"all"` (checked: no other word).
    Word(String),
}

impl Default for ValueBranches {
    fn default() -> Self {
        ValueBranches::Count(DEFAULT_VALUE_BRANCHES)
    }
}

/// The default `model.value_branches` (chosen by `srsv bench train-step`, docs/performance.md).
pub const DEFAULT_VALUE_BRANCHES: i64 = 1;

impl ValueBranches {
    /// Every branch (the value loss without sampling).
    pub fn all() -> Self {
        ValueBranches::Word("all".into())
    }

    /// Why the value is out of its domain, if it is.
    pub fn check(&self) -> Option<&'static str> {
        match self {
            ValueBranches::Count(k) if *k < 1 => Some("a count must be at least 1"),
            ValueBranches::Fraction(f) if !(f.is_finite() && *f > 0.0 && *f <= 1.0) => {
                Some("a fraction must be in (0, 1]")
            }
            ValueBranches::Word(w) if w != "all" => Some("expected \"all\", a count K >= 1 or a fraction in (0, 1]"),
            _ => None,
        }
    }

    /// The branches K per row at `n` agents, or `None` where that is every branch.
    pub fn per_row(&self, n: usize) -> Option<usize> {
        let k = match self {
            ValueBranches::Count(k) => usize::try_from(*k).unwrap_or(usize::MAX).clamp(1, n.max(1)),
            ValueBranches::Fraction(f) => ((f * n as f64).ceil() as usize).clamp(1, n.max(1)),
            ValueBranches::Word(_) => n,
        };
        (k < n).then_some(k)
    }
}

impl std::fmt::Display for ValueBranches {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ValueBranches::Count(k) => write!(f, "{k}"),
            ValueBranches::Fraction(x) => write!(f, "{x}"),
            ValueBranches::Word(w) => write!(f, "{w:?}"),
        }
    }
}

impl Default for ModelSection {
    fn default() -> Self {
        ModelSection {
            arch: Arch::Transformer,
            n_block: 1,
            n_embd: 64,
            n_head: 1,
            value: ValueMode::Srsv,
            successors: Successors::Greedy,
            std_init: 1.0,
            value_branches: ValueBranches::default(),
        }
    }
}

/// How the gradients of a PPO step are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// srsv's fused CPU pass: forward and hand-written backward on flat buffers (fast;
    /// tested equal to `autodiff`).
    #[default]
    Fused,
    /// Burn's autodiff on the flex backend (the reference).
    Autodiff,
}

/// `[ppo]`: the update (MAT's names and defaults unless said otherwise).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoSection {
    /// Adam learning rate.
    pub lr: f64,
    /// Adam epsilon (MAT's `opti_eps`).
    pub adam_eps: f64,
    /// Linear learning-rate decay to 0 over the run.
    pub lr_decay: bool,
    /// Discount.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// PPO ratio clip epsilon (also the value clip).
    pub clip: f32,
    /// Passes over the rollout per update (MAT's `ppo_epoch`).
    pub epochs: usize,
    /// Minibatches per pass (rows of all agents stay together).
    pub minibatches: usize,
    /// Entropy bonus coefficient.
    pub entropy_coef: f32,
    /// Value loss coefficient.
    pub value_coef: f32,
    /// Global gradient-norm clip over all parameters.
    pub max_grad_norm: f32,
    /// Huber delta of the value loss.
    pub huber_delta: f32,
    /// Clip the value change like the ratio.
    pub value_clip: bool,
    /// Normalise value targets with a running mean/variance (ValueNorm).
    pub value_norm: bool,
    /// Mask the policy loss of finished agents.
    pub policy_active_masks: bool,
    /// Mask the value loss of finished agents.
    pub value_active_masks: bool,
    /// Gradient engine.
    pub engine: Engine,
    /// Huber function of the value loss.
    pub huber: Huber,
    /// Bootstrap the value of a time-limited episode's last state (`false`: time limits are
    /// terminal, as MAT's and MAPPO's SMAC runs treat them).
    pub bootstrap_truncation: bool,
    /// Average the entropy over action dimensions instead of summing it (MAT's unmasked
    /// MuJoCo runs; the same gradient as the sum with `entropy_coef / D`).
    pub entropy_mean_over_dims: bool,
}

impl Default for PpoSection {
    fn default() -> Self {
        PpoSection {
            lr: 5e-4,
            adam_eps: 1e-5,
            lr_decay: false,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            epochs: 10,
            minibatches: 1,
            entropy_coef: 0.01,
            value_coef: 1.0,
            max_grad_norm: 10.0,
            huber_delta: 10.0,
            value_clip: true,
            value_norm: true,
            policy_active_masks: true,
            value_active_masks: false,
            engine: Engine::Fused,
            huber: Huber::Symmetric,
            bootstrap_truncation: true,
            entropy_mean_over_dims: false,
        }
    }
}

/// `[train]`: the loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainSection {
    /// Epochs (one epoch = one rollout of `steps` steps in every env copy + one PPO update).
    pub epochs: usize,
    /// Env copies stepped in parallel.
    pub envs: usize,
    /// Rollout length per epoch, in env steps per copy.
    pub steps: usize,
    /// Master seed.
    pub seed: u64,
    /// Greedy evaluation every this many epochs (0 = never).
    pub eval_every: usize,
    /// Keep a numbered copy `checkpoints/epoch-NNNN` every this many epochs (0: none); `latest`
    /// is written after every epoch regardless.
    pub checkpoint_every: usize,
    /// Threads for env stepping (0 = all cores).
    pub threads: usize,
    /// Shuffle the agent order per episode (MAT's `random_agent_order`).
    pub shuffle_agents: bool,
    /// Where the learner's parameters live: `"cpu"` (Burn's flex backend), or `"gpu"`, the
    /// first GPU backend this srsv was built with (`--features cuda` or `wgpu`). Rollouts and
    /// the fused engine's arithmetic always run on the CPU.
    pub device: String,
    /// Write TensorBoard event files (`RUN/tensorboard/`) beside `metrics.csv`. Left out of
    /// the stored config while on (the default), so the configs and hashes of runs and sweeps
    /// made before the key existed are unchanged.
    #[serde(skip_serializing_if = "is_true")]
    pub tensorboard: bool,
}

fn is_true(b: &bool) -> bool {
    *b
}

impl Default for TrainSection {
    fn default() -> Self {
        TrainSection {
            epochs: 300,
            envs: 16,
            steps: 256,
            seed: 1,
            eval_every: 10,
            checkpoint_every: 10,
            threads: 0,
            shuffle_agents: false,
            device: "cpu".into(),
            tensorboard: true,
        }
    }
}

/// `[eval]`: periodic and final evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSection {
    /// Episodes per seed.
    pub episodes: usize,
    /// Seeds (consecutive from the eval seed).
    pub seeds: usize,
    /// Greedy (argmax / mean) actions.
    pub greedy: bool,
    /// Seed of the first eval stream (independent of training streams).
    pub seed: u64,
}

impl Default for EvalSection {
    fn default() -> Self {
        EvalSection { episodes: 10, seeds: 1, greedy: true, seed: 1000 }
    }
}

/// A whole experiment. `A` is how `[algo]` is read: typed ([`AlgoSection`], a resolved
/// config) or as written ([`AlgoKeys`], the schema check of a file before it is resolved).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Experiment<A = AlgoSection> {
    /// The env and its options (`name` selects it).
    pub env: EnvConfig,
    /// The algorithm.
    pub algo: A,
    /// The network (SrSv, its ablations and MAT; MAPPO's is under `[algo]`).
    pub model: ModelSection,
    /// The PPO update.
    pub ppo: PpoSection,
    /// The training loop.
    pub train: TrainSection,
    /// Evaluation.
    pub eval: EvalSection,
    /// Where each value came from (not part of the config).
    #[serde(skip)]
    pub provenance: Provenance,
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rfind('\n').map_or(before.len(), |p| before.len() - p - 1) + 1;
    (line, column)
}

/// A TOML parse error of `text` (read from `source`) as a [`ConfigError`] naming the line and
/// column.
pub fn toml_error(source: &str, text: &str, e: &toml::de::Error) -> ConfigError {
    let (line, column) = e.span().map_or((1, 1), |s| line_col(text, s.start));
    ConfigError::Parse { path: source.to_string(), line, column, message: e.message().trim().replace('\n', " ") }
}

/// Parses `value` of a `--set` as a TOML value, or as a bare string when it is not one.
fn parse_set_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) if t.len() == 1 => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Ok(_) => toml::Value::String(raw.to_string()),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// Applies one `--set a.b.c=value` to a TOML table.
pub fn apply_set(table: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let bad = |reason: &str| ConfigError::BadSet { assignment: assignment.to_string(), reason: reason.to_string() };
    let (path, raw) = assignment.split_once('=').ok_or_else(|| bad("expected key=value"))?;
    let keys: Vec<&str> = path.trim().split('.').map(str::trim).collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(bad("empty key in the dotted path"));
    }
    let mut cur = table;
    for (depth, k) in keys[..keys.len() - 1].iter().enumerate() {
        let entry = cur.entry(k.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry
            .as_table_mut()
            .ok_or_else(|| bad(&format!("`{}` is a value, not a table", keys[..=depth].join("."))))?;
    }
    let last = keys[keys.len() - 1];
    // One `--set` is one key: a newline would let the value's text carry more TOML lines.
    if raw.contains(['\n', '\r']) {
        return Err(bad("a newline in the value (give one key=value per --set)"));
    }
    let value = parse_set_value(raw.trim());
    // A section is set key by key: an array in its place would fill its fields by position
    // (serde reads a struct from a sequence), an empty one reset them all, and an inline table
    // (`ppo={lr=1e-3}`) would drop every key of the file's section.
    let section = cur.get(last).is_some_and(toml::Value::is_table) || is_default_section(&keys);
    if value.is_table() && !section {
        return Err(bad(&format!("`{}` takes a value, not a table", keys.join("."))));
    }
    if section {
        return Err(bad(&format!("`{}` is a section: set its keys (`{}.KEY=VALUE`)", keys.join("."), keys.join("."))));
    }
    cur.insert(last.to_string(), value);
    Ok(())
}

/// Removes dotted `key` (a value or a whole section) from `table`; why not, if it is not there.
fn unset(table: &mut toml::Table, key: &str) -> Result<(), String> {
    let keys: Vec<&str> = key.trim().split('.').map(str::trim).collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err("empty key in the dotted path".into());
    }
    let mut cur = table;
    for k in &keys[..keys.len() - 1] {
        cur = match cur.get_mut(*k) {
            Some(toml::Value::Table(t)) => t,
            _ => return Err("the file does not set it".into()),
        };
    }
    cur.remove(keys[keys.len() - 1]).map(|_| ()).ok_or_else(|| "the file does not set it".into())
}

/// Is dotted path `keys` a table (section) of the default experiment?
fn is_default_section(keys: &[&str]) -> bool {
    // Computed once: a sweep resolves every point's `--set`s through here.
    static DEFAULTS: std::sync::OnceLock<toml::Table> = std::sync::OnceLock::new();
    let mut cur = DEFAULTS
        .get_or_init(|| toml::Table::try_from(Experiment::<AlgoSection>::default()).expect("experiment serialises"));
    for (i, k) in keys.iter().enumerate() {
        match cur.get(*k) {
            Some(toml::Value::Table(_)) if i + 1 == keys.len() => return true,
            Some(toml::Value::Table(t)) => cur = t,
            _ => return false,
        }
    }
    false
}

/// The default options of env `name` with `--set env.key=value` overrides applied and checked.
pub fn env_with_overrides(name: &str, sets: &[String]) -> Result<EnvConfig, ConfigError> {
    let env = EnvConfig::by_name(name).map_err(|e| ConfigError::Other(format!("--env {name}: {e}")))?;
    if let Some(s) = sets.iter().find(|s| !s.trim_start().starts_with("env.")) {
        return Err(ConfigError::BadSet { assignment: s.clone(), reason: "only env.* keys apply here".into() });
    }
    let exp = Experiment { env, ..Experiment::default() };
    Ok(Experiment::from_toml(&exp.to_toml(), "--env", sets)?.env)
}

/// Replaces every float of `t` by the number at the same place of `j` (the same value
/// serialised by serde_json, whose f32s are their shortest decimals).
fn shortest_floats(t: &mut toml::Value, j: &serde_json::Value) {
    match t {
        toml::Value::Float(f) => {
            if let Some(x) = j.as_f64() {
                *f = x;
            }
        }
        toml::Value::Table(table) => {
            for (k, v) in table.iter_mut() {
                if let Some(jv) = j.get(k) {
                    shortest_floats(v, jv);
                }
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter_mut().enumerate() {
                if let Some(jv) = j.get(i) {
                    shortest_floats(v, jv);
                }
            }
        }
        _ => {}
    }
}

impl Experiment {
    /// Reads `path`, applies `sets` in order, deserialises and validates.
    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        let text = srsv_envs::files::read_text(path)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(&text, &path.display().to_string(), sets)
    }

    /// Reads `path`, removes each key of `unsets` from it (so it takes its default, or its
    /// profile's), then applies `sets` in order, deserialises and validates. A key the file
    /// does not hold is an error (a typo would otherwise change nothing silently).
    pub fn load_unset(path: &Path, sets: &[String], unsets: &[String]) -> Result<Self, ConfigError> {
        let text = srsv_envs::files::read_text(path)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let source = path.display().to_string();
        if unsets.is_empty() {
            return Self::from_toml(&text, &source, sets);
        }
        let mut table: toml::Table = toml::from_str(&text).map_err(|e| toml_error(&source, &text, &e))?;
        for key in unsets {
            unset(&mut table, key).map_err(|reason| ConfigError::BadUnset { key: key.clone(), reason })?;
            if let Err(e) = table.clone().try_into::<Experiment<AlgoKeys>>() {
                let reason = format!("{source} without it: {}", e.message().trim().replace('\n', " "));
                return Err(ConfigError::BadUnset { key: key.clone(), reason });
            }
        }
        let text = toml::to_string_pretty(&table).expect("a parsed table serialises");
        Self::from_toml(&text, &source, sets)
    }

    /// Reads a run folder's stored config: like [`Experiment::load`], except that a SMAC env
    /// stored before `env.timing` existed keeps the clock it ran on, `"smaclite"` (the default
    /// of new configs is `"smac"`), and a model stored before `model.value_branches` existed
    /// keeps training every branch (`"all"`; the default of new configs is 1), so resuming or
    /// evaluating an old run changes nothing.
    pub fn load_run(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        let text = srsv_envs::files::read_text(path)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let mut table: toml::Table =
            toml::from_str(&text).map_err(|e| toml_error(&path.display().to_string(), &text, &e))?;
        let mut patched = false;
        if let Some(env) = table.get_mut("env").and_then(|e| e.as_table_mut())
            && env.get("name").and_then(|n| n.as_str()) == Some("smac")
            && !env.contains_key("timing")
        {
            env.insert("timing".into(), toml::Value::String("smaclite".into()));
            patched = true;
        }
        // Runs from before `model.value_branches` trained every branch's value.
        if let Some(model) = table.get_mut("model").and_then(|m| m.as_table_mut())
            && !model.contains_key("value_branches")
        {
            model.insert("value_branches".into(), toml::Value::String("all".into()));
            patched = true;
        }
        let text = if patched { toml::to_string_pretty(&table).expect("a parsed table serialises") } else { text };
        Self::from_toml(&text, &path.display().to_string(), sets)
    }

    /// Parses TOML `text` (named `source` in errors), applies `sets`, validates.
    pub fn from_toml(text: &str, source: &str, sets: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| toml_error(source, text, &e))?;
        // Schema errors of the file itself, with positions.
        let _: Experiment<AlgoKeys> = toml::from_str(text).map_err(|e| toml_error(source, text, &e))?;
        // Apply the overrides one by one, so an error names the assignment that caused it.
        for s in sets {
            apply_set(&mut table, s)?;
            let _: Experiment<AlgoKeys> = table.clone().try_into().map_err(|e: toml::de::Error| {
                ConfigError::BadSet { assignment: s.clone(), reason: e.message().trim().replace('\n', " ") }
            })?;
        }
        let origin = if sets.is_empty() { source.to_string() } else { format!("{source} + --set") };
        let set_keys: Vec<String> =
            sets.iter().filter_map(|s| s.split_once('=').map(|(k, _)| k.trim().to_string())).collect();
        let defaults = crate::profile::Defaults { lr: PpoSection::default().lr, steps: TrainSection::default().steps };
        let provenance = crate::profile::resolve(&mut table, &origin, &set_keys, defaults)?;
        let mut exp: Experiment = table
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Other(format!("{origin}: {}", e.message().trim())))?;
        exp.provenance = provenance;
        // A relative map file is resolved against the working folder now, so the run's stored
        // config names the same file when it is resumed or evaluated from another folder.
        if let EnvConfig::Smac(c) = &mut exp.env
            && let Some(p) = &c.map_file
            && p.is_relative()
            && let Ok(abs) = std::path::absolute(p)
        {
            c.map_file = Some(abs);
        }
        exp.validate(&origin)?;
        Ok(exp)
    }

    /// The resolved config as TOML with each value's origin as a trailing comment (`srsv config
    /// show`): the file, `--set`, the profile (with its source), an algorithm default, or
    /// nothing for a global default.
    pub fn to_toml_with_provenance(&self) -> String {
        let mut out = String::new();
        let mut section = String::new();
        for line in self.to_toml().lines() {
            let t = line.trim();
            if t.starts_with('[') && t.ends_with(']') {
                section = t.trim_matches(|c| c == '[' || c == ']').to_string();
            }
            match t.split_once(" = ").map(|(k, _)| format!("{section}.{}", k.trim())) {
                Some(key) if !section.is_empty() => match self.provenance.0.get(&key) {
                    Some(origin) => out.push_str(&format!("{line}  # {origin}\n")),
                    None => out.push_str(&format!("{line}  # default\n")),
                },
                _ => {
                    out.push_str(line);
                    out.push('\n');
                }
            }
        }
        out
    }

    /// The resolved config as TOML (what runs store and `config show` prints), each `f32` as
    /// written (`gamma = 0.99`, the shortest decimal that reads back to the same `f32`):
    /// MAPPO's configs leave out the `[model]` section it does not read.
    pub fn to_toml(&self) -> String {
        let mut table = self.table();
        // serde_json writes an f32 as its shortest decimal, toml as the f64 it widens to
        // (0.9900000095367432): take each float from the JSON form, in toml's key order.
        let json = serde_json::to_string(self).expect("experiment serialises");
        let json: serde_json::Value = serde_json::from_str(&json).expect("experiment reads back");
        for (k, v) in table.iter_mut() {
            if let Some(j) = json.get(k) {
                shortest_floats(v, j);
            }
        }
        toml::to_string_pretty(&table).expect("experiment serialises")
    }

    /// The resolved config as TOML with each `f32` widened to the `f64` it equals
    /// (`gamma = 0.9900000095367432`), as srsv wrote every config before it printed them as
    /// written. Sweep folders hash this form ([`Experiment::to_toml`] reads back to the same
    /// experiment), so the hashes in existing sweep indexes stay valid.
    pub fn to_toml_widened(&self) -> String {
        toml::to_string_pretty(&self.table()).expect("experiment serialises")
    }

    fn table(&self) -> toml::Table {
        let mut table = toml::Table::try_from(self).expect("experiment serialises");
        if self.algo.name().is_mappo() {
            table.remove("model");
        }
        table
    }

    /// Checks every value's domain.
    pub fn validate(&self, source: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, value: &dyn std::fmt::Display, reason: &str| invalid(source, key, value, reason);
        self.env.validate().map_err(|e| match e {
            srsv_envs::EnvError::InvalidConfig { key, value, reason } => bad(&format!("env.{key}"), &value, &reason),
            other => ConfigError::Other(format!("{source}: {other}")),
        })?;
        let m = &self.model;
        if m.n_block == 0 {
            return Err(bad("model.n_block", &m.n_block, "must be at least 1"));
        }
        if m.n_embd == 0 {
            return Err(bad("model.n_embd", &m.n_embd, "must be at least 1"));
        }
        if m.n_head == 0 || !m.n_embd.is_multiple_of(m.n_head) {
            return Err(bad("model.n_head", &m.n_head, &format!("must divide n_embd = {}", m.n_embd)));
        }
        if !m.std_init.is_finite() {
            return Err(bad("model.std_init", &m.std_init, "must be finite"));
        }
        if let Some(why) = m.value_branches.check() {
            return Err(bad("model.value_branches", &m.value_branches, why));
        }
        if let Err(why) = m.arch.check_value(m.value) {
            return Err(bad("model.arch", &format!("\"{}\"", m.arch.name()), &why));
        }
        let p = &self.ppo;
        if !(p.lr.is_finite() && p.lr > 0.0) {
            return Err(bad("ppo.lr", &p.lr, "must be > 0"));
        }
        if !(p.adam_eps.is_finite() && p.adam_eps > 0.0) {
            return Err(bad("ppo.adam_eps", &p.adam_eps, "must be > 0"));
        }
        if !(0.0..=1.0).contains(&p.gamma) {
            return Err(bad("ppo.gamma", &p.gamma, "must be in [0, 1]"));
        }
        if !(0.0..=1.0).contains(&p.gae_lambda) {
            return Err(bad("ppo.gae_lambda", &p.gae_lambda, "must be in [0, 1]"));
        }
        if !(p.clip > 0.0 && p.clip < 1.0) {
            return Err(bad("ppo.clip", &p.clip, "must be in (0, 1)"));
        }
        if p.epochs == 0 {
            return Err(bad("ppo.epochs", &p.epochs, "must be at least 1"));
        }
        if p.minibatches == 0 {
            return Err(bad("ppo.minibatches", &p.minibatches, "must be at least 1"));
        }
        for (k, v) in [("ppo.entropy_coef", p.entropy_coef), ("ppo.value_coef", p.value_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(k, &v, "must be >= 0"));
            }
        }
        for (k, v) in [("ppo.max_grad_norm", p.max_grad_norm), ("ppo.huber_delta", p.huber_delta)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(k, &v, "must be > 0"));
            }
        }
        let t = &self.train;
        if t.epochs == 0 {
            return Err(bad("train.epochs", &t.epochs, "must be at least 1"));
        }
        if t.envs == 0 {
            return Err(bad("train.envs", &t.envs, "must be at least 1"));
        }
        if t.steps == 0 {
            return Err(bad("train.steps", &t.steps, "must be at least 1"));
        }
        if !matches!(t.device.as_str(), "cpu" | "gpu") {
            return Err(bad("train.device", &t.device, "expected \"cpu\" or \"gpu\""));
        }
        // Bounds far above any real use, so that a typo is an error, not an allocation failure.
        for (k, v, max) in [
            ("model.n_block", m.n_block, 64),
            ("model.n_embd", m.n_embd, 4096),
            ("ppo.epochs", p.epochs, 100_000),
            ("train.epochs", t.epochs, 100_000_000),
            ("train.envs", t.envs, 65_536),
            ("train.steps", t.steps, 10_000_000),
            ("train.threads", t.threads, 4096),
            ("eval.episodes", self.eval.episodes, 1_000_000),
            ("eval.seeds", self.eval.seeds, 100_000),
        ] {
            if v > max {
                return Err(bad(k, &v, &format!("must be at most {max}")));
            }
        }
        let Some(rows) = t.envs.checked_mul(t.steps).filter(|&r| r <= 1 << 32) else {
            return Err(bad(
                "train.steps",
                &t.steps,
                &format!("train.envs * train.steps = {} x {} is too large", t.envs, t.steps),
            ));
        };
        if !rows.is_multiple_of(p.minibatches) {
            return Err(bad(
                "ppo.minibatches",
                &p.minibatches,
                &format!("must divide the batch of train.envs * train.steps = {rows} rows"),
            ));
        }
        self.validate_algo(source)?;
        let e = &self.eval;
        if e.episodes == 0 {
            return Err(bad("eval.episodes", &e.episodes, "must be at least 1"));
        }
        if e.seeds == 0 {
            return Err(bad("eval.seeds", &e.seeds, "must be at least 1"));
        }
        if e.seed.checked_add(e.seeds as u64).is_none() {
            return Err(bad("eval.seed", &e.seed, "eval.seed + eval.seeds overflows a 64-bit seed"));
        }
        Ok(())
    }

    /// Checks the `[algo]` options' domains.
    fn validate_algo(&self, source: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, value: &dyn std::fmt::Display, reason: &str| invalid(source, key, value, reason);
        let t = &self.train;
        if let Some((n, _)) = self.algo.mappo_net() {
            if !(n.critic_lr.is_finite() && n.critic_lr > 0.0) {
                return Err(bad("algo.critic_lr", &n.critic_lr, "must be > 0"));
            }
            if !(1..=4096).contains(&n.hidden) {
                return Err(bad("algo.hidden", &n.hidden, "must be in 1..=4096"));
            }
            if !(1..=16).contains(&n.layers) {
                return Err(bad("algo.layers", &n.layers, "must be in 1..=16"));
            }
            if !(n.policy_gain.is_finite() && n.policy_gain > 0.0) {
                return Err(bad("algo.policy_gain", &n.policy_gain, "must be > 0"));
            }
            if !(n.log_std_init.is_finite() && n.log_std_init.abs() <= 20.0) {
                return Err(bad("algo.log_std_init", &n.log_std_init, "must be in [-20, 20]"));
            }
            if n.mean_tanh && matches!(self.env, EnvConfig::Smac(_)) {
                return Err(bad(
                    "algo.mean_tanh",
                    &n.mean_tanh,
                    "SMAC's actions are discrete: no Gaussian mean to squash",
                ));
            }
        }
        if let AlgoSection::A2po(a) = &self.algo {
            if a.blocks == 0 {
                return Err(bad("algo.blocks", &a.blocks, "must be at least 1"));
            }
            if !(a.others_clip.is_finite() && a.others_clip > 0.0 && a.others_clip < 1.0) {
                return Err(bad("algo.others_clip", &a.others_clip, "must be in (0, 1)"));
            }
        }
        let chunk = match &self.algo {
            AlgoSection::Rmappo(o) => Some(o.chunk_len),
            AlgoSection::A2po(o) => o.chunk_len,
            _ => None,
        };
        if let Some(c) = chunk
            && (c == 0 || c > t.steps || !t.steps.is_multiple_of(c))
        {
            let hint = (1..=c.min(t.steps)).rev().find(|d| t.steps.is_multiple_of(*d)).unwrap_or(1);
            return Err(bad(
                "algo.chunk_len",
                &c,
                &format!("must be at least 1 and divide train.steps = {} (e.g. {hint})", t.steps),
            ));
        }
        Ok(())
    }
}

/// The error of a value outside its domain.
fn invalid(source: &str, key: &str, value: &dyn std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        source_name: source.to_string(),
        key: key.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str, sets: &[&str]) -> Result<Experiment, ConfigError> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Experiment::from_toml(text, "x.toml", &sets)
    }

    #[test]
    fn defaults_fill_missing_keys_and_round_trip() {
        let e = load("[env]\nname = \"dubins\"\nagents = 4\n[ppo]\nlr = 1e-3\n", &[]).unwrap();
        assert_eq!(e.env.agents().unwrap(), 4);
        assert_eq!(e.ppo.lr, 1e-3);
        assert_eq!(e.ppo.gamma, 0.99);
        let again = load(&e.to_toml(), &[]).unwrap();
        assert_eq!(e, again);
    }

    #[test]
    fn f32_values_print_as_written_and_read_back_the_same() {
        let e = load("[ppo]\nlr = 3e-4\nclip = 0.2\n[model]\nstd_init = 0.7\n", &["ppo.gae_lambda=0.95"]).unwrap();
        let text = e.to_toml();
        for line in ["gamma = 0.99", "gae_lambda = 0.95", "clip = 0.2", "std_init = 0.7", "lr = 0.0003"] {
            assert!(text.lines().any(|l| l == line), "{line} not in:\n{text}");
        }
        assert!(!text.contains("00000"), "a widened f32 in:\n{text}");
        assert_eq!(load(&text, &[]).unwrap(), e);
        // The widened form (what every stored config said before) reads back the same, too.
        let widened = e.to_toml_widened();
        assert!(widened.lines().any(|l| l == "gamma = 0.9900000095367432"), "{widened}");
        assert_eq!(load(&widened, &[]).unwrap(), e);
        assert_eq!(widened.lines().count(), text.lines().count(), "the same keys in the same order");
    }

    #[test]
    fn an_array_where_a_section_is_expected_is_an_error() {
        for set in ["train=[]", "ppo=[0.7]", "env=1"] {
            let err = load("", &[set]).unwrap_err().to_string();
            assert!(err.contains("is a section"), "{set}: {err}");
        }
        assert!(load("", &["train.epochs=3"]).is_ok());
    }

    #[test]
    fn unknown_keys_are_errors_with_position() {
        let err = load("[ppo]\nlr = 1e-3\nlearning_rate = 3\n", &[]).unwrap_err().to_string();
        assert!(err.starts_with("x.toml:3:1:"), "{err}");
        assert!(err.contains("learning_rate"), "{err}");
        let err = load("[env]\nname = \"dubins\"\nagnets = 3\n", &[]).unwrap_err().to_string();
        assert!(err.starts_with("x.toml:3:") && err.contains("unknown field `agnets`"), "{err}");
        let err = load("[env]\nname = \"dubins\"\nagents = \"x\"\n", &[]).unwrap_err().to_string();
        assert!(err.starts_with("x.toml:3:") && err.contains("expected usize"), "{err}");
        let err = load("[env]\nagents = 4\nname = \"smac\"\n", &[]).unwrap_err().to_string();
        assert!(err.contains("first key"), "{err}");
    }

    #[test]
    fn syntax_and_type_errors_name_line_and_column() {
        let err = load("[ppo]\nlr = = 3\n", &[]).unwrap_err().to_string();
        assert!(err.starts_with("x.toml:2:"), "{err}");
        let err = load("[ppo]\nlr = \"fast\"\n", &[]).unwrap_err().to_string();
        assert!(err.starts_with("x.toml:2:"), "{err}");
    }

    #[test]
    fn value_checks_name_key_and_value() {
        let err = load("[ppo]\nlr = -1.0\n", &[]).unwrap_err().to_string();
        assert!(err.contains("`ppo.lr` = -1"), "{err}");
        let err = load("[ppo]\nclip = 1.5\n", &[]).unwrap_err().to_string();
        assert!(err.contains("`ppo.clip` = 1.5"), "{err}");
        let err = load("[ppo]\nminibatches = 3\n[train]\nenvs = 2\nsteps = 4\n", &[]).unwrap_err().to_string();
        assert!(err.contains("must divide"), "{err}");
        let err = load("[env]\nname = \"dubins\"\nagents = 0\n", &[]).unwrap_err().to_string();
        assert!(err.contains("env.agents"), "{err}");
        let err = load("[env]\nname = \"dubins\"\narea = -2.0\n", &[]).unwrap_err().to_string();
        assert!(err.contains("env.area"), "{err}");
        let err = load("[env]\nname = \"nope\"\n", &[]).unwrap_err().to_string();
        assert!(err.starts_with("x.toml:2:") && err.contains("unknown env `nope`"), "{err}");
        let err = load("[train]\ndevice = \"tpu\"\n", &[]).unwrap_err().to_string();
        assert!(err.contains("`train.device` = tpu"), "{err}");
    }

    /// `algo.mean_tanh` is written only when on (configs stored before it read and hash as
    /// before), round-trips, reaches the network, and is refused where it cannot apply.
    #[test]
    fn a_tanh_mean_is_written_only_when_on() {
        let mappo = "[env]\nname = \"dubins\"\nagents = 3\n[algo]\nname = \"mappo\"\n";
        let off = load(mappo, &[]).unwrap();
        assert!(!off.to_toml().contains("mean_tanh"), "{}", off.to_toml());
        assert_eq!(load(mappo, &["algo.mean_tanh=false"]).unwrap(), off, "false is its absence");
        let on = load(mappo, &["algo.mean_tanh=true"]).unwrap();
        assert!(on.to_toml().lines().any(|l| l == "mean_tanh = true"), "{}", on.to_toml());
        assert_eq!(load(&on.to_toml(), &[]).unwrap(), on);
        assert!(on.algo.mappo_net().unwrap().0.mean_tanh && !off.algo.mappo_net().unwrap().0.mean_tanh);
        let smac = "[env]\nname = \"smac\"\nmap = \"3m\"\n[algo]\nname = \"mappo\"\n";
        let err = load(smac, &["algo.mean_tanh=true"]).unwrap_err().to_string();
        assert!(err.contains("algo.mean_tanh") && err.contains("discrete"), "{err}");
        let err = load("[algo]\nname = \"srsv\"\nmean_tanh = true\n", &[]).unwrap_err().to_string();
        assert!(err.contains("algo.mean_tanh") && err.contains("not used by algorithm"), "{err}");
    }

    #[test]
    fn set_overrides_with_the_same_checks() {
        let e = load("", &["ppo.lr=3e-4", "env.agents=16", "model.value=\"mat\"", "model.successors=taken"]).unwrap();
        assert_eq!(e.ppo.lr, 3e-4);
        assert_eq!(e.env.agents().unwrap(), 16);
        assert_eq!(e.model.value, ValueMode::Mat);
        assert_eq!(e.model.successors, Successors::Taken);
        let err = load("", &["ppo.lr=1e-3", "ppo.cilp=0.1"]).unwrap_err().to_string();
        assert!(err.starts_with("--set ppo.cilp=0.1:") && err.contains("unknown field `cilp`"), "{err}");
        let err = load("", &["ppo.lr"]).unwrap_err().to_string();
        assert!(err.contains("key=value"), "{err}");
        // A section given whole would replace the file's section (and reset its other keys).
        for set in ["ppo={lr=1e-3}", "ppo={}", "env={name=\"smac\"}"] {
            let err = load("[ppo]\nepochs = 5\n", &[set]).unwrap_err().to_string();
            assert!(err.contains("is a section: set its keys"), "{set}: {err}");
        }
        // A huge value stays a readable line.
        let err = load("", &[&format!("ppo.lr={}", "x".repeat(5000))]).unwrap_err().to_string();
        assert!(err.len() < 700 && err.contains("(5007 bytes)"), "{} bytes: {err}", err.len());
        let err = load("", &["ppo.lr={x=1}"]).unwrap_err().to_string();
        assert!(err.contains("`ppo.lr` takes a value, not a table"), "{err}");
        let err = load("[ppo]\nlr = 1e-3\n", &["ppo.lr.x=1"]).unwrap_err().to_string();
        assert!(err.contains("`ppo.lr` is a value"), "{err}");
        let err = load("", &["ppo.lr=0"]).unwrap_err().to_string();
        assert!(err.contains("`ppo.lr` = 0"), "{err}");
        // One --set is one key: the lines after a newline used to be dropped unread.
        for set in ["ppo.lr=1e-3\nzzz=5", "ppo.lr=1e-3\n[train]\nepochs=5", "ppo.lr=1e-3\r"] {
            let err = load("", &[set]).unwrap_err().to_string();
            assert!(err.contains("a newline in the value"), "{set:?}: {err}");
        }
    }

    #[test]
    fn config_show_names_the_origin_of_nested_keys() {
        let e = load("[env]\nname = \"dubins\"\n[env.reward]\ncollision = 3.5\n", &["env.reward.reach=2"]).unwrap();
        let shown = e.to_toml_with_provenance();
        let line =
            |k: &str| shown.lines().find(|l| l.starts_with(&format!("{k} = "))).unwrap_or_else(|| panic!("{shown}"));
        assert!(line("collision").ends_with("# the config file"), "{shown}");
        assert!(line("reach").ends_with("# --set"), "{shown}");
        assert!(line("progress").ends_with("# default"), "{shown}");
    }

    #[test]
    fn value_branches_take_all_a_count_or_a_fraction() {
        let k = |sets: &[&str], n: usize| load("", sets).unwrap().model.value_branches.per_row(n);
        assert_eq!(k(&[], 8), Some(DEFAULT_VALUE_BRANCHES as usize));
        assert_eq!(k(&["model.value_branches=\"all\""], 8), None);
        assert_eq!(k(&["model.value_branches=3"], 8), Some(3));
        // Capped at n: every branch, so no sampling.
        assert_eq!(k(&["model.value_branches=3"], 3), None);
        assert_eq!(k(&["model.value_branches=0.25"], 8), Some(2));
        assert_eq!(k(&["model.value_branches=0.25"], 10), Some(3), "rounded up");
        assert_eq!(k(&["model.value_branches=1.0"], 8), None);
        for (bad, why) in [("0", "at least 1"), ("-2", "at least 1"), ("1.5", "(0, 1]"), ("\"most\"", "\"all\"")] {
            let err = load("", &[&format!("model.value_branches={bad}")]).unwrap_err().to_string();
            assert!(err.contains("`model.value_branches`") && err.contains(why), "{bad}: {err}");
        }
        // SrSv's own recipe trains every branch; a key in the file still wins.
        assert_eq!(k(&["algo.profile=\"original\""], 8), None);
        assert_eq!(k(&["algo.profile=\"original\"", "model.value_branches=2"], 8), Some(2));
        // A run stored before the key existed trained every branch, and resumes so.
        let dir = std::env::temp_dir().join(format!("srsv-vb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let old = dir.join("config.toml");
        let mut stored = load("", &[]).unwrap().to_toml();
        stored = stored.lines().filter(|l| !l.starts_with("value_branches")).collect::<Vec<_>>().join("\n");
        std::fs::write(&old, &stored).unwrap();
        assert_eq!(Experiment::load_run(&old, &[]).unwrap().model.value_branches, ValueBranches::all());
        std::fs::write(&old, load("", &[]).unwrap().to_toml()).unwrap();
        assert_eq!(Experiment::load_run(&old, &[]).unwrap().model.value_branches, ValueBranches::default());
        std::fs::remove_dir_all(&dir).unwrap();
        // A stored config keeps the value's type: it reloads the same.
        let e = load("", &["model.value_branches=0.5"]).unwrap();
        let again: Experiment = toml::from_str(&toml::to_string(&e).unwrap()).unwrap();
        assert_eq!(again.model.value_branches, ValueBranches::Fraction(0.5));
    }
}
