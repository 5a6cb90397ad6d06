//! Which algorithm a config trains, which keys it uses, and where every value comes from.
//!
//! `[algo] name` picks the algorithm; `[algo] profile` picks its hyperparameters:
//!
//! - `"srsv"` (the default): one shared recipe for a like-for-like comparison — every algorithm
//!   trains with the config's `[ppo]`/`[train]` values (the global defaults where the config is
//!   silent), time-limit bootstrapping and the symmetric Huber loss; MAPPO's critic lr is the
//!   actor's.
//! - `"original"`: the hyperparameters and loss details of the algorithm's own code and scripts
//!   for the env family (the table in [`profile_values`], each entry with its source).
//!
//! Precedence: a key in the file or in `--set` > the profile's value for this algorithm and env
//! family > the algorithm's network default > the global default. [`resolve`] fills the table
//! with the profile's values before it is deserialised, so a stored run config holds every value
//! explicitly and reloads the same whatever the defaults become. A key the chosen algorithm does
//! not read is an error naming the key and the algorithm.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use srsv_envs::dubins::{PresetScalar, ScenarioPreset};

use crate::error::ConfigError;

/// The algorithm a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, Hash)]
#[serde(rename_all = "lowercase")]
pub enum AlgoName {
    /// SrSv (and its architecture ablations, `model.arch`): PPO over the joint sequence with the
    /// sequential value.
    #[default]
    Srsv,
    /// MAT: the same sequence PPO with MAT's value head (`model.value = "mat"`).
    Mat,
    /// MAPPO: shared MLP actor, centralised MLP critic, two Adams.
    Mappo,
    /// rMAPPO: MAPPO with a GRU in actor and critic, trained on chunks of `algo.chunk_len` steps.
    Rmappo,
    /// A2PO: MAPPO's networks, the agents updated one block after another with the preceding
    /// agents' off-policy correction.
    A2po,
}

impl AlgoName {
    /// Every algorithm, in the order tables list them.
    pub const ALL: [AlgoName; 5] = [AlgoName::Srsv, AlgoName::Mat, AlgoName::Mappo, AlgoName::Rmappo, AlgoName::A2po];

    /// The name used in configs.
    pub fn name(self) -> &'static str {
        match self {
            AlgoName::Srsv => "srsv",
            AlgoName::Mat => "mat",
            AlgoName::Mappo => "mappo",
            AlgoName::Rmappo => "rmappo",
            AlgoName::A2po => "a2po",
        }
    }

    /// Whether it trains MAPPO's networks (MLP actor + centralised critic, set under `[algo]`):
    /// MAPPO, rMAPPO and A2PO.
    pub fn is_mappo(self) -> bool {
        matches!(self, AlgoName::Mappo | AlgoName::Rmappo | AlgoName::A2po)
    }

    fn parse(s: &str) -> Option<Self> {
        AlgoName::ALL.into_iter().find(|a| a.name() == s)
    }
}

/// Whose hyperparameters a run uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// One shared recipe for every algorithm (the config's values).
    #[default]
    Srsv,
    /// Each algorithm as its own code and scripts train it.
    Original,
}

impl Profile {
    fn name(self) -> &'static str {
        match self {
            Profile::Srsv => "srsv",
            Profile::Original => "original",
        }
    }
}

/// Where each resolved value came from (dotted key -> origin), for `srsv config show`.
/// Keys not listed take their global default. Always equal, so it never changes a config's
/// identity.
#[derive(Clone, Debug, Default)]
pub struct Provenance(pub BTreeMap<String, String>);

impl PartialEq for Provenance {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// `[algo]` keys only MAPPO's variants read.
pub const MAPPO_KEYS: &[&str] =
    &["critic_lr", "hidden", "layers", "activation", "policy_gain", "log_std_init", "mean_tanh"];
/// `[algo]` keys only rMAPPO reads (and A2PO with `recurrent = true`).
pub const RMAPPO_KEYS: &[&str] = &["chunk_len"];
/// `[algo]` keys only A2PO reads.
pub const A2PO_KEYS: &[&str] = &[
    "recurrent",
    "shared_policy",
    "order",
    "blocks",
    "cumulative_blocks",
    "two_stage",
    "clip_tuner",
    "others_clip",
    "trace",
    "trace_lambda",
];

/// The `[algo]` keys `algo` reads (besides `name` and `profile`).
fn algo_keys(algo: AlgoName) -> Vec<&'static str> {
    match algo {
        AlgoName::Srsv | AlgoName::Mat => vec![],
        AlgoName::Mappo => MAPPO_KEYS.to_vec(),
        AlgoName::Rmappo => MAPPO_KEYS.iter().chain(RMAPPO_KEYS).copied().collect(),
        AlgoName::A2po => MAPPO_KEYS.iter().chain(RMAPPO_KEYS).chain(A2PO_KEYS).copied().collect(),
    }
}

/// The env family of a config table (`dubins`, `smac`, `mujoco-halfcheetah`) and its SMAC map.
fn env_family(table: &toml::Table) -> (String, Option<String>) {
    let env = table.get("env").and_then(|e| e.as_table());
    let name = env.and_then(|e| e.get("name")).and_then(|v| v.as_str()).unwrap_or("dubins").to_string();
    let map = env.and_then(|e| e.get("map")).and_then(|v| v.as_str()).map(String::from);
    let map = if name == "smac" { Some(map.unwrap_or_else(|| "3m".into())) } else { None };
    (name, map)
}

/// One profile entry: dotted key, value, where it comes from.
pub type ProfileEntry = (&'static str, toml::Value, String);

fn f(x: f64) -> toml::Value {
    toml::Value::Float(x)
}
fn i(x: i64) -> toml::Value {
    toml::Value::Integer(x)
}
fn b(x: bool) -> toml::Value {
    toml::Value::Boolean(x)
}
fn s(x: &str) -> toml::Value {
    toml::Value::String(x.into())
}

/// MAPPO's SMAC script for `map` (marlbenchmark/on-policy `train_smac_<map>.sh`, 8 threads x 400
/// steps, `--use_value_active_masks` = value loss unmasked): (ppo_epoch, clip, num_mini_batch,
/// gain, which script).
fn mappo_smac_script(map: &str) -> (i64, f64, i64, f64, String) {
    let (epochs, clip, mb, gain, script) = match map {
        "3s5z" | "27m_vs_30m" => (5, 0.2, 1, 0.01, map),
        "MMM2" => (5, 0.2, 2, 1.0, map),
        "8m_vs_9m" | "3s_vs_5z" => (15, 0.05, 1, 0.01, map),
        "5m_vs_6m" => (10, 0.05, 1, 0.01, map),
        "10m_vs_11m" => (10, 0.2, 1, 0.01, map),
        "3m" | "8m" | "MMM" => (15, 0.2, 1, 0.01, map),
        // No script for 2s3z: the nearest map's (3s5z, the other zealot/stalker map).
        "2s3z" => (5, 0.2, 1, 0.01, "3s5z (no 2s3z script; nearest map)"),
        _ => (15, 0.2, 1, 0.01, "3m (no script for this map; defaults of config.py)"),
    };
    (epochs, clip, mb, gain, format!("on-policy train_smac_{script}.sh"))
}

/// The `"original"` profile's values for `algo` on the env family of `table`.
///
/// Sources: `../shared/research/mappo.md` and `mat.md` (marlbenchmark/on-policy and
/// PKU-MARL/Multi-Agent-Transformer), `a2po.md` §5 for MAPPO on MuJoCo.
pub fn profile_values(algo: AlgoName, table: &toml::Table) -> Vec<ProfileEntry> {
    let (env, map) = env_family(table);
    let mut v: Vec<ProfileEntry> = Vec::new();
    match algo {
        AlgoName::Srsv => {
            // SrSv's own recipe is the shared one except for the value's branch sampling, an
            // srsv speed-up (`model.value_branches`): the paper trains every agent's value.
            v.push((
                "model.value_branches",
                s("all"),
                "SrSv (the paper's Alg. 1): every agent's sequential value trained in each minibatch".into(),
            ));
        }
        AlgoName::Mat => {
            let why = "MAT (mat/algorithms/utils/util.py huber_loss, mat_trainer.py)".to_string();
            v.push(("ppo.huber", s("mat"), format!("{why}: zero loss below -delta")));
            v.push(("ppo.bootstrap_truncation", b(false), format!("{why}: time limits are terminal")));
            if env == "mujoco-halfcheetah" {
                // MAT averages the entropy over action dimensions when neither mask is on (its
                // MuJoCo script): the same gradient as our sum with the coefficient over D.
                v.push(("ppo.entropy_mean_over_dims", b(true), format!("{why}: entropy averaged over dims")));
            }
        }
        AlgoName::Mappo | AlgoName::Rmappo => {
            let common = |v: &mut Vec<ProfileEntry>, src: &str| {
                on_policy_common(v, src, 5e-4, 0.01, 0.95, true, false);
                let why = src.to_string();
                v.push(("train.envs", i(8), why.clone()));
                v.push(("train.steps", i(400), why.clone()));
                v.push(("train.eval_every", i(25), format!("{why} (eval_interval)")));
            };
            match env.as_str() {
                "smac" => {
                    let (epochs, clip, mb, gain, src) = mappo_smac_script(map.as_deref().unwrap_or("3m"));
                    common(&mut v, &src);
                    v.push(("ppo.epochs", i(epochs), src.clone()));
                    v.push(("ppo.clip", f(clip), src.clone()));
                    v.push(("ppo.minibatches", i(mb), src.clone()));
                    v.push(("algo.policy_gain", f(gain), src.clone()));
                    v.push(("eval.episodes", i(32), src));
                }
                "mujoco-halfcheetah" => {
                    let src = "A2PO repo's MAPPO recipe (run_scripts/MUJOCO/halfcheetah.sh, config/mujoco.yaml)";
                    let why = src.to_string();
                    v.push(("ppo.lr", f(3e-4), why.clone()));
                    v.push(("algo.critic_lr", f(3e-4), why.clone()));
                    v.push(("ppo.clip", f(0.2), why.clone()));
                    v.push(("ppo.entropy_coef", f(0.0), why.clone()));
                    v.push(("ppo.epochs", i(5), why.clone()));
                    v.push(("ppo.minibatches", i(1), why.clone()));
                    v.push(("algo.layers", i(3), format!("{why} (layer_N 2)")));
                    v.push(("algo.log_std_init", f(-0.5), why.clone()));
                    v.push(("ppo.bootstrap_truncation", b(true), format!("{why} (use_proper_time_limits)")));
                    v.push(("ppo.policy_active_masks", b(false), why.clone()));
                    v.push(("ppo.value_active_masks", b(false), why.clone()));
                    v.push(("train.envs", i(16), why.clone()));
                    v.push(("train.steps", i(250), why.clone()));
                    v.push(("eval.episodes", i(10), why));
                }
                _ => {
                    // DubinsCar: no MAPPO recipe in the anchor; the nearest is its SMAC default
                    // script (train_smac_3m.sh, config.py's defaults).
                    let src = "on-policy train_smac_3m.sh (no DubinsCar recipe; nearest: the defaults script)";
                    common(&mut v, src);
                    v.push(("ppo.epochs", i(15), src.into()));
                    v.push(("ppo.clip", f(0.2), src.into()));
                    v.push(("ppo.minibatches", i(1), src.into()));
                    v.push(("algo.policy_gain", f(0.01), src.into()));
                }
            }
        }
        AlgoName::A2po => a2po_profile(&mut v, &env, map.as_deref()),
    }
    v
}

/// A2PO's SMAC recipe for `map` (the trailing `# A2PO` line of `run_scripts/SMAC/<map>.sh` with
/// `config/smac.yaml`, `../shared/research/a2po.md` §6): (ppo_epoch, clip, num_mini_batch, gain,
/// others_clip, block_num, which script).
fn a2po_smac_script(map: &str) -> (i64, f64, i64, f64, f64, i64, String) {
    let (e, clip, mb, gain, oc, blocks, script) = match map {
        "3s5z" => (8, 0.2, 1, 0.01, 0.1, 3, "3s5z.sh"),
        "MMM2" => (5, 0.2, 2, 1.0, 0.1, 2, "MMM2.sh"),
        "8m_vs_9m" => (15, 0.05, 1, 0.01, 0.025, 5, "8m_vs_9m.sh"),
        _ => (8, 0.2, 1, 0.01, 0.1, 3, "3s5z.sh (no script for this map; the 3s5z recipe)"),
    };
    (e, clip, mb, gain, oc, blocks, format!("A2PO run_scripts/SMAC/{script} + config/smac.yaml"))
}

/// The `"original"` profile of A2PO: its SMAC recipe (DubinsCar: the 3s5z recipe, 8 agents
/// like `dubins8`; the anchor has no DubinsCar script) or its HalfCheetah recipe. Both sit on
/// marlbenchmark/on-policy's PPO values ([`on_policy_common`]).
fn a2po_profile(v: &mut Vec<ProfileEntry>, env: &str, map: Option<&str>) {
    let (src, rest) = if env == "mujoco-halfcheetah" {
        let src = "A2PO run_scripts/MUJOCO/halfcheetah.sh (# A2PO line) + config/mujoco.yaml".to_string();
        on_policy_common(v, &src, 3e-4, 0.0, 0.93, false, true);
        let rest = vec![
            ("ppo.clip", f(0.2)),
            ("ppo.epochs", i(5)),
            ("ppo.minibatches", i(1)),
            ("train.envs", i(16)),
            ("train.steps", i(250)),
            ("eval.episodes", i(10)),
            ("algo.log_std_init", f(-0.5)),
            ("algo.shared_policy", b(false)),
            // use_agent_block False: every agent its own block (blocks above n are one per agent).
            ("algo.blocks", i(64)),
            ("algo.cumulative_blocks", b(false)),
            ("algo.clip_tuner", s("near_linear")),
            ("algo.others_clip", f(0.1)),
        ];
        (src, rest)
    } else {
        let (epochs, clip, mb, gain, oc, blocks, src) = if env == "smac" {
            a2po_smac_script(map.unwrap_or("3m"))
        } else {
            let (e, c, m, g, o, bl, _) = a2po_smac_script("3s5z");
            (e, c, m, g, o, bl, "A2PO run_scripts/SMAC/3s5z.sh (no DubinsCar recipe; 3s5z has 8 agents)".to_string())
        };
        on_policy_common(v, &src, 5e-4, 0.01, 0.95, true, false);
        let rest = vec![
            ("train.envs", i(10)),
            ("train.steps", i(320)),
            ("train.eval_every", i(25)),
            ("eval.episodes", i(32)),
            ("ppo.epochs", i(epochs)),
            ("ppo.clip", f(clip)),
            ("ppo.minibatches", i(mb)),
            ("algo.policy_gain", f(gain)),
            ("algo.blocks", i(blocks)),
            ("algo.cumulative_blocks", b(true)),
            ("algo.clip_tuner", s("weight_rp")),
            ("algo.others_clip", f(oc)),
        ];
        (src, rest)
    };
    // Both recipes: rMAPPO's GRU networks with layer_N 2, semi-greedy order, two-stage critic
    // passes, the trace with the code's double lambda.
    let both = [
        ("algo.layers", i(3)),
        ("algo.recurrent", b(true)),
        ("algo.order", s("semi_greedy")),
        ("algo.two_stage", b(true)),
        ("algo.trace", b(true)),
        ("algo.trace_lambda", s("double")),
    ];
    v.extend(rest.into_iter().chain(both).map(|(key, value)| (key, value, src.clone())));
}

/// marlbenchmark/on-policy's PPO values that MAPPO's and A2PO's recipes share (both Adams at
/// `lr`, value loss unmasked), with the recipe's entropy, GAE lambda, policy mask and
/// time-limit handling; `src` names the recipe.
fn on_policy_common(
    v: &mut Vec<ProfileEntry>,
    src: &str,
    lr: f64,
    entropy: f64,
    lambda: f64,
    policy_masks: bool,
    bootstrap_truncation: bool,
) {
    let why = src.to_string();
    v.push(("ppo.lr", f(lr), why.clone()));
    v.push(("algo.critic_lr", f(lr), why.clone()));
    v.push(("ppo.adam_eps", f(1e-5), why.clone()));
    v.push(("ppo.lr_decay", b(false), why.clone()));
    v.push(("ppo.gamma", f(0.99), why.clone()));
    v.push(("ppo.gae_lambda", f(lambda), why.clone()));
    v.push(("ppo.entropy_coef", f(entropy), why.clone()));
    v.push(("ppo.value_coef", f(1.0), why.clone()));
    v.push(("ppo.max_grad_norm", f(10.0), why.clone()));
    v.push(("ppo.huber_delta", f(10.0), why.clone()));
    v.push(("ppo.value_clip", b(true), why.clone()));
    v.push(("ppo.value_norm", b(true), why.clone()));
    v.push(("ppo.policy_active_masks", b(policy_masks), why.clone()));
    v.push(("ppo.value_active_masks", b(false), format!("{why} (--use_value_active_masks turns it off)")));
    let limits = if bootstrap_truncation { "on" } else { "off" };
    v.push(("ppo.bootstrap_truncation", b(bootstrap_truncation), format!("{why} (use_proper_time_limits {limits})")));
}

/// The global defaults that some profile values follow (the config's `Default`s, passed in so
/// this module needs nothing of the config's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Defaults {
    /// `ppo.lr`'s default.
    pub lr: f64,
    /// `train.steps`'s default.
    pub steps: usize,
}

/// The network defaults of an algorithm's `[algo]` keys (the same under both profiles).
fn algo_defaults(algo: AlgoName, table: &toml::Table, defaults: Defaults) -> Vec<ProfileEntry> {
    let mut v: Vec<ProfileEntry> = Vec::new();
    if algo.is_mappo() {
        let why = || format!("{} network default (on-policy config.py)", algo.name());
        // The shared recipe: the critic learns at the actor's rate.
        let lr = table.get("ppo").and_then(|p| p.get("lr")).cloned().unwrap_or(f(defaults.lr));
        v.push(("algo.critic_lr", lr, "the shared recipe: ppo.lr".into()));
        v.push(("algo.hidden", i(64), why()));
        v.push(("algo.layers", i(2), why()));
        v.push(("algo.activation", s("relu"), why()));
        v.push(("algo.policy_gain", f(0.01), why()));
        v.push(("algo.log_std_init", f(0.0), why()));
        if algo == AlgoName::A2po {
            let why = |what: &str| format!("a2po default: {what}");
            let env = env_family(table).0;
            v.push(("algo.recurrent", b(false), why("feed-forward, like mappo (the original profile: a GRU)")));
            v.push((
                "algo.shared_policy",
                b(env != "mujoco-halfcheetah"),
                why("shared on SMAC and DubinsCar; one per agent on HalfCheetah, as its MuJoCo recipe"),
            ));
            v.push(("algo.order", s("semi_greedy"), why("its recipes' seq_strategy")));
            v.push(("algo.blocks", i(3), why("3s5z's block_num")));
            v.push((
                "algo.cumulative_blocks",
                b(env != "mujoco-halfcheetah"),
                why("config/smac.yaml use_cum_sequence"),
            ));
            v.push(("algo.two_stage", b(true), why("its recipes' use_two_stage")));
            let tuner = if env == "mujoco-halfcheetah" { "near_linear" } else { "weight_rp" };
            v.push(("algo.clip_tuner", s(tuner), why("its recipe for the env family")));
            v.push(("algo.others_clip", f(0.1), why("others_clip_param")));
            v.push(("algo.trace", b(true), why("--adv gae_trace")));
            v.push((
                "algo.trace_lambda",
                s("single"),
                why("Retrace's single lambda (the original profile: the code's double)"),
            ));
        }
        let recurrent = algo == AlgoName::Rmappo
            || (algo == AlgoName::A2po && get(table, "algo.recurrent").and_then(|r| r.as_bool()) == Some(true));
        if recurrent {
            // No fused backward for the GRU: Burn's autodiff.
            v.push((
                "ppo.engine",
                s("autodiff"),
                format!("{}: a GRU trains with Burn's autodiff (no fused GRU backward)", algo.name()),
            ));
            // After the profile's values are in the table: the chunk tiles its train.steps.
            let (len, fit) = chunk_len(table, defaults.steps);
            v.push(("algo.chunk_len", i(len), format!("on-policy config.py data_chunk_length{fit}")));
        }
    }
    v
}

/// MAPPO's chunk of 10 steps, or the largest divisor of `train.steps` below 10 when 10 does not
/// divide it (chunks tile the rollout), with a note saying so.
fn chunk_len(table: &toml::Table, default_steps: usize) -> (i64, String) {
    let steps = get(table, "train.steps").and_then(|v| v.as_integer()).unwrap_or(default_steps as i64).max(1);
    let len = (1..=10).rev().find(|d| steps % d == 0).unwrap_or(1);
    let why = if len == 10 { String::new() } else { format!(" (10 does not divide train.steps = {steps}: {len})") };
    (len, why)
}

fn get<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let (sec, k) = key.split_once('.')?;
    table.get(sec)?.as_table()?.get(k)
}

fn get_table<'a>(table: &'a toml::Table, sec: &str) -> Option<&'a toml::Table> {
    table.get(sec)?.as_table()
}

fn insert(table: &mut toml::Table, key: &str, value: toml::Value) {
    let (sec, k) = key.split_once('.').expect("dotted key");
    let t = table.entry(sec.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(t) = t.as_table_mut() {
        t.insert(k.to_string(), value);
    }
}

fn bad(source: &str, key: &str, value: &dyn std::fmt::Display, reason: String) -> ConfigError {
    ConfigError::Invalid { source_name: source.into(), key: key.into(), value: value.to_string(), reason }
}

/// Fills the keys of a DubinsCar `env.scenario` preset where the table is silent (the stored
/// config then holds them explicitly, with the preset's name).
fn env_scenario(table: &mut toml::Table, prov: &mut Provenance) {
    // Another env, or a value that is not a preset: deserialisation reports it with its position.
    if env_family(table).0 != "dubins" {
        return;
    }
    let Some(Ok(preset)) = get(table, "env.scenario").map(|v| v.clone().try_into::<ScenarioPreset>()) else {
        return;
    };
    for p in preset.settings() {
        let key = format!("env.{}", p.key);
        if get(table, &key).is_none() {
            let value = match p.value {
                PresetScalar::Str(x) => s(x),
                PresetScalar::Int(x) => i(x),
                PresetScalar::Float(x) => f(x),
            };
            insert(table, &key, value);
            prov.0.insert(key, format!("scenario {}: {}", preset.name(), p.why));
        }
    }
}

/// Refuses a key of `[algo]` the algorithm does not read (naming why: another algorithm's, or
/// unknown) and, for MAPPO, any `[model]` key (its network is set under `[algo]`).
fn refuse_unread_keys(table: &toml::Table, source: &str, algo: AlgoName) -> Result<(), ConfigError> {
    if let Some(t) = table.get("algo").and_then(|a| a.as_table()) {
        for k in t.keys() {
            if !matches!(k.as_str(), "name" | "profile") && !algo_keys(algo).contains(&k.as_str()) {
                let known = [MAPPO_KEYS, RMAPPO_KEYS, A2PO_KEYS].iter().any(|keys| keys.contains(&k.as_str()));
                let why = if known {
                    format!("not used by algorithm \"{}\"", algo.name())
                } else {
                    "unknown key".to_string()
                };
                return Err(bad(source, &format!("algo.{k}"), &t[k], why));
            }
        }
    }
    if algo.is_mappo()
        && let Some(t) = table.get("model").and_then(|m| m.as_table())
        && let Some(k) = t.keys().next()
    {
        return Err(bad(
            source,
            &format!("model.{k}"),
            &t[k],
            format!("not used by algorithm \"{}\" (its network is set under [algo])", algo.name()),
        ));
    }
    Ok(())
}

/// Resolves the algorithm of `table` (a config file with its `--set`s applied), refuses keys
/// it does not use, and fills in its profile's values where the table is silent. `set_keys`
/// are the dotted keys given by `--set` (for the provenance).
pub fn resolve(
    table: &mut toml::Table,
    source: &str,
    set_keys: &[String],
    defaults: Defaults,
) -> Result<Provenance, ConfigError> {
    let mut prov = Provenance::default();
    // Every key the file or `--set` gives, nested tables (`[env.reward]`) key by key too.
    fn given(prefix: &str, t: &toml::Table, set_keys: &[String], prov: &mut Provenance) {
        for (k, v) in t {
            let key = format!("{prefix}.{k}");
            let origin = if set_keys.contains(&key) { "--set" } else { "the config file" };
            if let Some(sub) = v.as_table() {
                given(&key, sub, set_keys, prov);
            }
            prov.0.insert(key, origin.into());
        }
    }
    for (sec, t) in table.iter() {
        if let Some(t) = t.as_table() {
            given(sec, t, set_keys, &mut prov);
        }
    }
    env_scenario(table, &mut prov);
    let value_mode = get(table, "model.value").and_then(|v| v.as_str()).map(String::from);
    let algo = match get(table, "algo.name") {
        Some(v) => {
            let name = v.as_str().unwrap_or_default();
            AlgoName::parse(name).ok_or_else(|| {
                bad(source, "algo.name", v, "expected \"srsv\", \"mat\", \"mappo\", \"rmappo\" or \"a2po\"".into())
            })?
        }
        // Configs written before `[algo]` existed: the value mode says SrSv or MAT.
        None if value_mode.as_deref() == Some("mat") => AlgoName::Mat,
        None => AlgoName::Srsv,
    };
    let profile = match get(table, "algo.profile") {
        Some(v) => match v.as_str() {
            Some("srsv") => Profile::Srsv,
            Some("original") => Profile::Original,
            _ => return Err(bad(source, "algo.profile", v, "expected \"srsv\" or \"original\"".into())),
        },
        None => Profile::Srsv,
    };
    // Switching the algorithm on the command line (`--set algo.name=...`) works from any config:
    // a key of the file that belongs only to another algorithm is set aside (one warning line
    // names them all); a key typed with `--set` that does not fit is still refused.
    let switching = set_keys.iter().any(|k| k == "algo.name");
    let mut set_aside: Vec<String> = Vec::new();
    let mut aside = |table: &mut toml::Table, key: &str| -> bool {
        if !switching || set_keys.iter().any(|k| k == key) {
            return false;
        }
        let (sec, k) = key.split_once('.').expect("dotted key");
        if let Some(t) = table.get_mut(sec).and_then(|t| t.as_table_mut())
            && let Some(v) = t.remove(k)
        {
            set_aside.push(format!("{key} = {v}"));
        }
        true
    };
    let value_mode = match (algo, value_mode.as_deref()) {
        (AlgoName::Mat, Some(m)) if m != "mat" && aside(table, "model.value") => None,
        (AlgoName::Srsv, Some("mat")) if aside(table, "model.value") => None,
        _ => value_mode,
    };
    if algo.is_mappo() {
        let keys: Vec<String> =
            get_table(table, "model").map(|t| t.keys().map(|k| format!("model.{k}")).collect()).unwrap_or_default();
        for k in keys {
            aside(table, &k);
        }
    }
    let used = algo_keys(algo);
    let unused: Vec<String> = get_table(table, "algo")
        .map(|t| {
            t.keys()
                .filter(|k| !matches!(k.as_str(), "name" | "profile") && !used.contains(&k.as_str()))
                .filter(|k| [MAPPO_KEYS, RMAPPO_KEYS, A2PO_KEYS].iter().any(|keys| keys.contains(&k.as_str())))
                .map(|k| format!("algo.{k}"))
                .collect()
        })
        .unwrap_or_default();
    for k in unused {
        aside(table, &k);
    }
    if get_table(table, "model").is_some_and(|t| t.is_empty()) {
        table.remove("model");
    }
    if !set_aside.is_empty() {
        tracing::warn!("{source}: algo.name = \"{}\" does not use {} (set aside)", algo.name(), set_aside.join(", "));
    }
    // The value head follows the algorithm: `algo.name = "mat"` is `model.value = "mat"`.
    match (algo, value_mode.as_deref()) {
        (AlgoName::Mat, None) => {
            insert(table, "model.value", s("mat"));
            prov.0.insert("model.value".into(), "algo.name = \"mat\"".into());
        }
        (AlgoName::Mat, Some(m)) if m != "mat" => {
            return Err(bad(
                source,
                "model.value",
                &format!("\"{m}\""),
                "algo.name = \"mat\" trains MAT's value head: set model.value = \"mat\" or leave it out".into(),
            ));
        }
        (AlgoName::Srsv, Some("mat")) if get(table, "algo.name").is_some() => {
            return Err(bad(
                source,
                "model.value",
                &"\"mat\"",
                "model.value = \"mat\" is MAT: set algo.name = \"mat\"".into(),
            ));
        }
        _ => {}
    }
    refuse_unread_keys(table, source, algo)?;
    insert(table, "algo.name", s(algo.name()));
    insert(table, "algo.profile", s(profile.name()));
    prov.0.entry("algo.name".into()).or_insert_with(|| "derived from model.value".into());
    prov.0.entry("algo.profile".into()).or_insert_with(|| "default".into());
    if profile == Profile::Original {
        for (key, value, why) in profile_values(algo, table) {
            if get(table, key).is_none() {
                insert(table, key, value);
                prov.0.insert(key.into(), format!("profile original: {why}"));
            }
        }
    }
    for (key, value, why) in algo_defaults(algo, table, defaults) {
        if get(table, key).is_none() {
            insert(table, key, value);
            prov.0.insert(key.into(), why);
        }
    }
    // Checks that need the profile's values: a GRU has no fused backward, and only a GRU has chunks.
    let recurrent = algo == AlgoName::Rmappo || get(table, "algo.recurrent").and_then(|r| r.as_bool()) == Some(true);
    if recurrent && get(table, "ppo.engine").and_then(|v| v.as_str()) == Some("fused") {
        return Err(bad(
            source,
            "ppo.engine",
            &"\"fused\"",
            format!("{} with a GRU trains with Burn's autodiff (no fused GRU backward)", algo.name()),
        ));
    }
    if algo == AlgoName::A2po
        && !recurrent
        && let Some(v) = get(table, "algo.chunk_len")
    {
        return Err(bad(source, "algo.chunk_len", v, "used only with algo.recurrent = true".into()));
    }
    Ok(prov)
}

#[cfg(test)]
mod tests {
    use crate::config::{AlgoName, Engine, Experiment, Huber, Profile};

    fn net(e: &Experiment) -> &crate::config::MappoNetOptions {
        e.algo.mappo_net().expect("MAPPO's networks").0
    }

    fn a2po(e: &Experiment) -> &crate::config::A2poOptions {
        match &e.algo {
            crate::config::AlgoSection::A2po(o) => o,
            other => panic!("not A2PO: {other:?}"),
        }
    }

    fn load(text: &str, sets: &[&str]) -> Result<Experiment, String> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Experiment::from_toml(text, "x.toml", &sets).map_err(|e| e.to_string())
    }

    const SMAC: &str = "[env]\nname = \"smac\"\nmap = \"8m_vs_9m\"\n";

    #[test]
    fn switching_the_algorithm_sets_aside_the_other_algorithms_keys() {
        let quickstart =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/quickstart.toml")).unwrap();
        // From the quickstart (model.value = "srsv-prefix") to MAT and to each MAPPO variant.
        let mat = load(&quickstart, &["algo.name=\"mat\""]).unwrap();
        assert_eq!((mat.algo.name(), mat.model.value), (AlgoName::Mat, crate::config::ValueMode::Mat));
        for name in ["mappo", "rmappo", "a2po"] {
            let e = load(&quickstart, &[&format!("algo.name=\"{name}\"")]).unwrap();
            assert_eq!(e.algo.name().name(), name);
            assert_eq!(e.ppo.lr, 5e-4, "the rest of the file still applies");
        }
        // From a run's stored config (every key written out) and back.
        let stored = load(&quickstart, &[]).unwrap().to_toml();
        let mappo = load(&stored, &["algo.name=\"mappo\""]).unwrap();
        let a2po = load(&mappo.to_toml(), &["algo.name=\"a2po\""]).unwrap();
        let back = load(&a2po.to_toml(), &["algo.name=\"srsv\""]).unwrap();
        assert_eq!(back.algo.name(), AlgoName::Srsv);
        // A key typed on the command line that does not fit is still refused.
        let err = load(&quickstart, &["algo.name=\"mat\"", "model.value=\"srsv\""]).unwrap_err();
        assert!(err.contains("`model.value`"), "{err}");
        let err = load(&quickstart, &["algo.name=\"mappo\"", "model.n_embd=32"]).unwrap_err();
        assert!(err.contains("`model.n_embd`"), "{err}");
        // Without a switch on the command line, a file that contradicts itself is refused.
        let err = load("[algo]\nname = \"mappo\"\n[model]\nvalue = \"srsv\"\n", &[]).unwrap_err();
        assert!(err.contains("`model.value`"), "{err}");
    }

    #[test]
    fn old_configs_keep_their_algorithm() {
        assert_eq!(load("", &[]).unwrap().algo.name(), AlgoName::Srsv);
        let mat = load("[model]\nvalue = \"mat\"\n", &[]).unwrap();
        assert_eq!((mat.algo.name(), mat.model.value), (AlgoName::Mat, crate::config::ValueMode::Mat));
        // algo.name = "mat" is the same run as model.value = "mat".
        let by_name = load("[algo]\nname = \"mat\"\n", &[]).unwrap();
        assert_eq!(by_name, mat);
        assert_eq!(by_name.algo.profile(), Profile::Srsv);
    }

    #[test]
    fn profile_precedence_is_key_then_profile_then_default() {
        // The original profile: MAPPO's 8m_vs_9m script (15 epochs, clip 0.05, 8 x 400).
        let e = load(SMAC, &["algo.name=\"mappo\"", "algo.profile=\"original\""]).unwrap();
        assert_eq!((e.ppo.epochs, e.ppo.clip, e.train.envs, e.train.steps), (15, 0.05, 8, 400));
        assert!(!e.ppo.bootstrap_truncation && !e.ppo.value_active_masks && e.ppo.policy_active_masks);
        assert_eq!(net(&e).critic_lr, 5e-4);
        assert!(e.provenance.0["ppo.clip"].contains("train_smac_8m_vs_9m.sh"), "{:?}", e.provenance.0);
        // A key in the file wins over the profile, a --set over the file.
        let file = format!("{SMAC}[ppo]\nclip = 0.1\n");
        let e = load(&file, &["algo.name=\"mappo\"", "algo.profile=\"original\""]).unwrap();
        assert_eq!(e.ppo.clip, 0.1);
        assert_eq!(e.provenance.0["ppo.clip"], "the config file");
        let e = load(&file, &["algo.name=\"mappo\"", "algo.profile=\"original\"", "ppo.clip=0.3"]).unwrap();
        assert_eq!(e.ppo.clip, 0.3);
        assert_eq!(e.provenance.0["ppo.clip"], "--set");
        // The shared profile leaves the global defaults; MAPPO's network defaults fill [algo].
        let e = load(SMAC, &["algo.name=\"rmappo\"", "train.steps=200"]).unwrap();
        assert_eq!((e.ppo.epochs, e.train.envs), (10, 16));
        assert_eq!((net(&e).hidden, net(&e).layers, e.algo.chunk_len()), (64, 2, 10));
        // 256 steps: chunks of 8 tile the rollout.
        let e = load(SMAC, &["algo.name=\"rmappo\""]).unwrap();
        assert_eq!(e.algo.chunk_len(), 8);
        assert!(e.provenance.0["algo.chunk_len"].contains("train.steps = 256"));
        assert_eq!(e.ppo.engine, Engine::Autodiff);
        assert!(e.ppo.bootstrap_truncation);
        // MAT's original loss details.
        let e = load(SMAC, &["algo.name=\"mat\"", "algo.profile=\"original\""]).unwrap();
        assert_eq!((e.ppo.huber, e.ppo.bootstrap_truncation), (Huber::Mat, false));
        let show = e.to_toml_with_provenance();
        assert!(show.contains("huber = \"mat\"  # profile original: MAT"), "{show}");
    }

    #[test]
    fn keys_the_algorithm_does_not_use_are_refused() {
        let err = load("[algo]\nname = \"mappo\"\nchunk_len = 5\n", &[]).unwrap_err();
        assert!(err.contains("`algo.chunk_len`") && err.contains("not used by algorithm \"mappo\""), "{err}");
        let err = load("[algo]\ncritic_lr = 1e-3\n", &[]).unwrap_err();
        assert!(err.contains("`algo.critic_lr`") && err.contains("\"srsv\""), "{err}");
        // Switched on the command line, the file's [model] is set aside (issue 34); typed with
        // --set, it is refused.
        assert!(load("[model]\nn_embd = 32\n", &["algo.name=\"rmappo\""]).is_ok());
        let err = load("", &["algo.name=\"rmappo\"", "model.n_embd=32"]).unwrap_err();
        assert!(err.starts_with("x.toml + --set: `model.n_embd`") && err.contains("\"rmappo\""), "{err}");
        let err = load("[algo]\nname = \"mat\"\n[model]\nvalue = \"srsv\"\n", &[]).unwrap_err();
        assert!(err.contains("`model.value`"), "{err}");
        let err = load("[algo]\nname = \"rmappo\"\n[ppo]\nengine = \"fused\"\n", &[]).unwrap_err();
        assert!(err.contains("`ppo.engine`"), "{err}");
        let err = load("[algo]\nname = \"ppo\"\n", &[]).unwrap_err();
        assert!(err.starts_with("x.toml:2:") && err.contains("unknown variant `ppo`"), "{err}");
        let err = load("[algo]\nname = \"rmappo\"\nchunk_len = 7\n[train]\nsteps = 20\n", &[]).unwrap_err();
        assert!(err.contains("`algo.chunk_len` = 7"), "{err}");
    }

    #[test]
    fn a2po_recipes_and_keys() {
        use crate::config::{AgentOrder, ClipTuner, TraceLambda};
        // The original profile on 3s5z: its script's trailing "# A2PO" line.
        let e = load("[env]\nname = \"smac\"\nmap = \"3s5z\"\n", &["algo.name=\"a2po\"", "algo.profile=\"original\""])
            .unwrap();
        let a = a2po(&e);
        assert_eq!((e.ppo.epochs, e.ppo.clip, e.ppo.minibatches, e.train.envs, e.train.steps), (8, 0.2, 1, 10, 320));
        assert_eq!((a.blocks, a.others_clip, a.recurrent, a.chunk_len), (3, 0.1, true, Some(10)));
        assert_eq!(
            (a.order, a.clip_tuner, a.trace_lambda),
            (AgentOrder::SemiGreedy, ClipTuner::WeightRp, TraceLambda::Double)
        );
        assert_eq!((a.cumulative_blocks, a.two_stage, a.trace, a.net.layers), (true, true, true, 3));
        assert_eq!(e.ppo.engine, Engine::Autodiff);
        assert!(e.provenance.0["algo.blocks"].contains("3s5z.sh"), "{:?}", e.provenance.0);
        // 8m_vs_9m: 15 epochs, clip 0.05, others 0.025, 5 blocks; another map: 3s5z's, said so.
        let e = load(SMAC, &["algo.name=\"a2po\"", "algo.profile=\"original\""]).unwrap();
        assert_eq!((e.ppo.epochs, e.ppo.clip, a2po(&e).others_clip, a2po(&e).blocks), (15, 0.05, 0.025, 5));
        let e = load("[env]\nname = \"smac\"\nmap = \"3m\"\n", &["algo.name=\"a2po\"", "algo.profile=\"original\""])
            .unwrap();
        assert!(e.provenance.0["ppo.epochs"].contains("no script for this map"), "{:?}", e.provenance.0);
        let e = load("", &["algo.name=\"a2po\"", "algo.profile=\"original\""]).unwrap();
        assert!(e.provenance.0["algo.blocks"].contains("no DubinsCar recipe"), "{:?}", e.provenance.0);
        // HalfCheetah: 16 x 250 steps, so GRU chunks of 10; near_linear, no cumulative blocks.
        let e = load("[env]\nname = \"mujoco-halfcheetah\"\n", &["algo.name=\"a2po\"", "algo.profile=\"original\""])
            .unwrap();
        assert_eq!((e.train.steps, a2po(&e).chunk_len, e.ppo.gae_lambda), (250, Some(10), 0.93));
        assert_eq!((a2po(&e).clip_tuner, a2po(&e).cumulative_blocks), (ClipTuner::NearLinear, false));
        assert!(!a2po(&e).shared_policy);
        // One policy per agent on HalfCheetah under the shared profile too (A2PO's structure);
        // shared on SMAC and DubinsCar.
        let e = load("[env]\nname = \"mujoco-halfcheetah\"\n", &["algo.name=\"a2po\""]).unwrap();
        assert!(!a2po(&e).shared_policy);
        assert!(a2po(&load("", &["algo.name=\"a2po\""]).unwrap()).shared_policy);
        // rMAPPO's original SMAC chunk tiles its 400 steps.
        let e = load(SMAC, &["algo.name=\"rmappo\"", "algo.profile=\"original\""]).unwrap();
        assert_eq!((e.train.steps, e.algo.chunk_len()), (400, 10));
        // The shared profile: feed-forward, fused, Retrace's single lambda.
        let e = load(SMAC, &["algo.name=\"a2po\""]).unwrap();
        assert_eq!((a2po(&e).recurrent, a2po(&e).chunk_len, e.ppo.engine), (false, None, Engine::Fused));
        assert_eq!(a2po(&e).trace_lambda, TraceLambda::Single);
        assert_eq!(load(&e.to_toml(), &[]).unwrap(), e);
        // Keys A2PO does not have, and A2PO's keys elsewhere.
        let err = load("[algo]\nname = \"a2po\"\nchunk_len = 4\n", &[]).unwrap_err();
        assert!(err.contains("`algo.chunk_len`") && err.contains("recurrent"), "{err}");
        let err = load("[algo]\nname = \"mappo\"\norder = \"greedy\"\n", &[]).unwrap_err();
        assert!(err.contains("`algo.order`") && err.contains("not used by algorithm \"mappo\""), "{err}");
        let err = load("[algo]\nname = \"a2po\"\nrecurrent = true\n[ppo]\nengine = \"fused\"\n", &[]).unwrap_err();
        assert!(err.contains("`ppo.engine`") && err.contains("a2po"), "{err}");
        let err = load("[algo]\nname = \"a2po\"\norder = \"best\"\n", &[]).unwrap_err();
        assert!(err.contains("unknown variant `best`"), "{err}");
        let err = load("[algo]\nname = \"a2po\"\nothers_clip = 1.5\n", &[]).unwrap_err();
        assert!(err.contains("`algo.others_clip`"), "{err}");
    }

    #[test]
    fn each_algorithms_keys_are_its_typed_options() {
        // The key lists that resolve sets aside and refuses by are the typed options' fields.
        for name in AlgoName::ALL {
            for recurrent in [false, true] {
                if recurrent && name != AlgoName::A2po {
                    continue;
                }
                let mut sets = vec![format!("algo.name=\"{}\"", name.name())];
                if recurrent {
                    sets.push("algo.recurrent=true".into());
                }
                let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
                let e = load(SMAC, &sets).unwrap();
                let table = toml::Table::try_from(&e).unwrap();
                let mut keys: Vec<&str> = table["algo"].as_table().unwrap().keys().map(String::as_str).collect();
                let mut want = vec!["name", "profile"];
                want.extend(
                    super::algo_keys(name)
                        .into_iter()
                        .filter(|k| *k != "chunk_len" || name != AlgoName::A2po || recurrent)
                        // Written only when on.
                        .filter(|k| *k != "mean_tanh"),
                );
                keys.sort_unstable();
                want.sort_unstable();
                assert_eq!(keys, want, "{} (recurrent {recurrent})", name.name());
            }
        }
    }

    #[test]
    fn a_resolved_config_reloads_to_itself() {
        for sets in [
            vec!["algo.name=\"mappo\"", "algo.profile=\"original\""],
            vec!["algo.name=\"rmappo\"", "train.steps=100"],
            vec![],
        ] {
            let e = load(SMAC, &sets).unwrap();
            let text = e.to_toml();
            assert_eq!(e.algo.name().is_mappo(), !text.contains("[model]"), "{text}");
            assert_eq!(load(&text, &[]).unwrap(), e, "{sets:?}");
        }
    }

    #[test]
    fn the_paper_scenario_fills_its_keys_where_the_config_is_silent() {
        use srsv_envs::EnvConfig;
        use srsv_envs::dubins::{DubinsConfig, ScenarioPreset};
        let paper = load("[env]\nname = \"dubins\"\nscenario = \"paper\"\n", &[]).unwrap();
        assert_eq!(paper.env, EnvConfig::Dubins(DubinsConfig::preset(ScenarioPreset::Paper)));
        // The preset really differs from ours, and an explicit key wins over it.
        let ours = load("", &[]).unwrap();
        assert_ne!(paper.env, ours.env);
        let e = load("[env]\nscenario = \"paper\"\nobstacles = 16\n", &[]).unwrap();
        let EnvConfig::Dubins(c) = &e.env else { panic!() };
        assert_eq!((c.obstacles, c.freeze_radius), (Some(16), 0.025));
        // The stored config holds every value and reloads to itself.
        assert_eq!(load(&paper.to_toml(), &[]).unwrap(), paper);
        // Scenarios are DubinsCar's (SMAC's table has no such key); a typo names the key.
        let err = load(SMAC, &["env.scenario=\"paper\""]).unwrap_err();
        assert!(err.contains("scenario") && err.contains("unknown field"), "{err}");
        let err = load("[env]\nscenario = \"papr\"\n", &[]).unwrap_err();
        assert!(err.contains("x.toml:2:") && err.contains("papr") && err.contains("`paper`"), "{err}");
    }
}
