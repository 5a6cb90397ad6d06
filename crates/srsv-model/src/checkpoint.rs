//! Model files: weights in Burn's burnpack format (`model.bpk`) with the model config next to
//! them (`model.json`).
//!
//! Nothing in the network depends on the number of agents, so a file trained with 8 agents
//! loads for any population. Both files are written under temporary names and renamed, so a
//! crash never leaves a half-written model. A file whose config differs from what the caller
//! expects is a clear error naming both configs, never a panic.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;

use crate::config::{ActionKind, SrsvConfig};
use crate::error::ModelError;
use crate::mappo::MappoConfig;
use crate::mappo::net::MappoNet;
use crate::net::SrsvNet;

/// Weights file name inside a model folder.
pub const WEIGHTS_FILE: &str = "model.bpk";
/// Config file name inside a model folder.
pub const CONFIG_FILE: &str = "model.json";

fn io(path: &Path, source: std::io::Error) -> ModelError {
    ModelError::Io { path: path.display().to_string(), source }
}

/// `path.tmp`, with any leftover there (a file, or a planted link) removed, never followed.
fn tmp_of(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    let tmp = PathBuf::from(s);
    if std::fs::symlink_metadata(&tmp).is_ok_and(|m| !m.is_dir()) {
        let _ = std::fs::remove_file(&tmp);
    }
    tmp
}

/// Writes `net` into folder `dir` (created if missing).
pub fn save_model(net: &SrsvNet, dir: &Path) -> Result<(), ModelError> {
    let text = serde_json::to_string_pretty(net.config()).expect("config serialises");
    save_module(net.clone(), &text, dir)
}

/// Writes a MAPPO network into folder `dir` (created if missing).
pub fn save_mappo(net: &MappoNet, dir: &Path) -> Result<(), ModelError> {
    let text = serde_json::to_string_pretty(net.config()).expect("config serialises");
    save_module(net.clone(), &text, dir)
}

/// One MAPPO network per agent (A2PO's separate policies) in one file: agent i's actor and
/// critic are the i-th entry.
#[derive(Module, Debug)]
pub struct MappoAgents {
    /// Agent i's network.
    pub agents: Vec<MappoNet>,
}

/// The key of `model.json` that marks one network per agent, with their count.
pub const AGENTS_KEY: &str = "agents";

/// Writes the per-agent networks `nets` (one config) into folder `dir`.
pub fn save_mappo_agents(nets: &[MappoNet], dir: &Path) -> Result<(), ModelError> {
    let mut v = serde_json::to_value(nets[0].config()).expect("config serialises");
    v[AGENTS_KEY] = serde_json::Value::from(nets.len());
    let text = serde_json::to_string_pretty(&v).expect("config serialises");
    save_module(MappoAgents { agents: nets.to_vec() }, &text, dir)
}

/// Loads the per-agent networks of folder `dir` (with `expected`, the config and the count
/// must equal it).
pub fn load_mappo_agents(
    dir: &Path,
    device: &Device,
    expected: Option<(&MappoConfig, usize)>,
) -> Result<Vec<MappoNet>, ModelError> {
    let path = dir.join(CONFIG_FILE);
    let (cfg, n) = match read_network(dir)? {
        StoredNetwork::MappoAgents(c, n) => (c, n),
        _ => {
            return Err(ModelError::Checkpoint {
                path: path.display().to_string(),
                reason: "the file holds one shared network, not one per agent".into(),
            });
        }
    };
    if let Some((want, m)) = expected
        && (want != &cfg || m != n)
    {
        return Err(ModelError::Checkpoint {
            path: dir.display().to_string(),
            reason: format!("the file holds {n} agents' models for {cfg:?}, but {m} for {want:?} were expected"),
        });
    }
    let nets = (0..n).map(|_| MappoNet::new(&cfg, 0, device)).collect::<Result<Vec<_>, _>>()?;
    let weights = dir.join(WEIGHTS_FILE);
    let loaded = MappoAgents { agents: nets }.try_load_file(&weights).map_err(|e| ModelError::Checkpoint {
        path: weights.display().to_string(),
        reason: format!(
            "the weights of {n} agents do not load ({e}): the file is damaged or not the models its config describes"
        ),
    })?;
    Ok(loaded.agents)
}

fn save_module<M: Module>(net: M, text: &str, dir: &Path) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let weights = dir.join(WEIGHTS_FILE);
    let tmp = tmp_of(&weights);
    net.into_record()
        .save(&tmp)
        .map_err(|e| ModelError::Checkpoint { path: tmp.display().to_string(), reason: e.to_string() })?;
    let config = dir.join(CONFIG_FILE);
    let ctmp = tmp_of(&config);
    std::fs::write(&ctmp, text).map_err(|e| io(&ctmp, e))?;
    std::fs::rename(&tmp, &weights).map_err(|e| io(&weights, e))?;
    std::fs::rename(&ctmp, &config).map_err(|e| io(&config, e))?;
    Ok(())
}

/// The network a model folder holds.
#[derive(Clone, Debug, PartialEq)]
pub enum StoredNetwork {
    /// SrSv, its ablations and MAT.
    Srsv(SrsvConfig),
    /// MAPPO / rMAPPO / A2PO with a shared policy.
    Mappo(MappoConfig),
    /// One MAPPO network per agent (A2PO's separate policies): the config and the agent count.
    MappoAgents(MappoConfig, usize),
}

/// Reads which network folder `dir` holds, and its config.
pub fn read_network(dir: &Path) -> Result<StoredNetwork, ModelError> {
    let path = dir.join(CONFIG_FILE);
    let net = parse_network(dir)?;
    check_sizes(&net).map_err(|why| ModelError::Checkpoint {
        path: path.display().to_string(),
        reason: format!("bad model config: {why}"),
    })?;
    Ok(net)
}

/// The most weights a stored network may have (16 GiB of f32): far above any real model, so a
/// file with absurd sizes is refused before anything is allocated.
pub const MAX_WEIGHTS: u128 = 1 << 32;

/// Bounds on every size a `model.json` gives (it is input: an edited file must not make an
/// evaluation allocate terabytes), checked with a weight count estimated from the sizes.
fn check_sizes(net: &StoredNetwork) -> Result<(), String> {
    let within = |key: &str, v: usize, lo: usize, hi: usize| {
        if (lo..=hi).contains(&v) { Ok(()) } else { Err(format!("`{key}` = {v}: must be in {lo}..={hi}")) }
    };
    let actions = |a: &ActionKind| match *a {
        ActionKind::Discrete { n } => within("action.n", n, 1, 1 << 16).map(|_| n),
        ActionKind::Continuous { dim } => within("action.dim", dim, 1, 1 << 12).map(|_| dim),
    };
    let (weights, copies) = match net {
        StoredNetwork::Srsv(c) => {
            within("obs_dim", c.obs_dim, 1, 1 << 20)?;
            within("n_embd", c.n_embd, 1, 4096)?;
            within("n_block", c.n_block, 1, 64)?;
            within("n_head", c.n_head, 1, c.n_embd)?;
            let (d, a) = (c.n_embd as u128, actions(&c.action)? as u128);
            // Embeddings of observations and actions, ~12 d^2 per encoder and decoder block.
            (2 * (c.obs_dim as u128 + a + 2) * d + 2 * c.n_block as u128 * 12 * d * d, 1)
        }
        StoredNetwork::Mappo(c) | StoredNetwork::MappoAgents(c, _) => {
            within("obs_dim", c.obs_dim, 1, 1 << 20)?;
            within("state_dim", c.state_dim, 1, 1 << 20)?;
            within("hidden", c.hidden, 1, 1 << 14)?;
            within("layers", c.layers, 1, 64)?;
            let (h, a) = (c.hidden as u128, actions(&c.action)? as u128);
            let copies = match net {
                StoredNetwork::MappoAgents(_, n) => within(AGENTS_KEY, *n, 1, 1 << 16).map(|_| *n as u128)?,
                _ => 1,
            };
            // Actor and critic: input layer, hidden layers, a GRU (3 x 2 h^2), heads.
            ((c.obs_dim as u128 + c.state_dim as u128 + a + 1) * h + 2 * (c.layers as u128 + 3) * h * h, copies)
        }
    };
    if weights * copies > MAX_WEIGHTS {
        return Err(format!("about {} weights: at most {MAX_WEIGHTS}", weights * copies));
    }
    Ok(())
}

fn parse_network(dir: &Path) -> Result<StoredNetwork, ModelError> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| io(&path, e))?;
    let bad = |e: serde_json::Error| ModelError::Checkpoint {
        path: path.display().to_string(),
        reason: format!("bad model config: {e}"),
    };
    let mut v: serde_json::Value = serde_json::from_str(&text).map_err(bad)?;
    if crate::mappo::is_mappo_config(&v) {
        match v.as_object_mut().and_then(|o| o.remove(AGENTS_KEY)) {
            Some(n) => {
                let n = n.as_u64().filter(|&n| n > 0).ok_or_else(|| ModelError::Checkpoint {
                    path: path.display().to_string(),
                    reason: format!("bad model config: `{AGENTS_KEY}` = {n} is not a count"),
                })?;
                serde_json::from_value(v).map(|c| StoredNetwork::MappoAgents(c, n as usize)).map_err(bad)
            }
            None => serde_json::from_value(v).map(StoredNetwork::Mappo).map_err(bad),
        }
    } else {
        serde_json::from_value(v).map(StoredNetwork::Srsv).map_err(bad)
    }
}

/// Reads the SrSv config stored in folder `dir` (an error for a MAPPO file).
pub fn read_config(dir: &Path) -> Result<SrsvConfig, ModelError> {
    match read_network(dir)? {
        StoredNetwork::Srsv(c) => Ok(c),
        StoredNetwork::Mappo(_) | StoredNetwork::MappoAgents(..) => Err(ModelError::Checkpoint {
            path: dir.join(CONFIG_FILE).display().to_string(),
            reason: "the file holds a MAPPO network, not an SrSv/MAT one".into(),
        }),
    }
}

/// Loads the MAPPO network in folder `dir` onto `device` (with `expected`, its stored config
/// must equal it).
pub fn load_mappo(dir: &Path, device: &Device, expected: Option<&MappoConfig>) -> Result<MappoNet, ModelError> {
    let cfg = match read_network(dir)? {
        StoredNetwork::Mappo(c) => c,
        StoredNetwork::Srsv(_) => {
            return Err(ModelError::Checkpoint {
                path: dir.join(CONFIG_FILE).display().to_string(),
                reason: "the file holds an SrSv/MAT network, not a MAPPO one".into(),
            });
        }
        StoredNetwork::MappoAgents(_, n) => {
            return Err(ModelError::Checkpoint {
                path: dir.join(CONFIG_FILE).display().to_string(),
                reason: format!("the file holds {n} separate per-agent networks, not one shared network"),
            });
        }
    };
    if let Some(want) = expected
        && want != &cfg
    {
        return Err(ModelError::Checkpoint {
            path: dir.display().to_string(),
            reason: format!("the file holds a model for {cfg:?}, but {want:?} was expected"),
        });
    }
    let net = MappoNet::new(&cfg, 0, device)?;
    let weights = dir.join(WEIGHTS_FILE);
    net.try_load_file(&weights).map_err(|e| ModelError::Checkpoint {
        path: weights.display().to_string(),
        reason: format!("the weights do not load ({e}): the file is damaged or not the model its config describes"),
    })
}

/// Loads the model in folder `dir` onto `device`.
///
/// With `expected`, the stored config must match it (same observation width, action space and
/// architecture); otherwise the error names both.
pub fn load_model(dir: &Path, device: &Device, expected: Option<&SrsvConfig>) -> Result<SrsvNet, ModelError> {
    let cfg = read_config(dir)?;
    if let Some(want) = expected
        && want != &cfg
    {
        return Err(ModelError::Checkpoint {
            path: dir.display().to_string(),
            reason: format!("the file holds a model for {cfg:?}, but {want:?} was expected"),
        });
    }
    let net = SrsvNet::new(&cfg, 0, device)?;
    let weights = dir.join(WEIGHTS_FILE);
    net.try_load_file(&weights).map_err(|e| ModelError::Checkpoint {
        path: weights.display().to_string(),
        reason: format!("the weights do not load ({e}): the file is damaged or not the model its config describes"),
    })
}

/// Every weight of the model in folder `dir`, in the flat arena's order (for comparing two
/// checkpoints by value: the files also hold Burn's random parameter ids, which differ).
pub fn load_weights(dir: &Path) -> Result<Vec<f32>, ModelError> {
    match read_network(dir)? {
        StoredNetwork::Srsv(_) => Ok(crate::flat::FlatParams::new(&load_model(dir, &Device::flex(), None)?).data),
        StoredNetwork::Mappo(_) => Ok(module_weights(&load_mappo(dir, &Device::flex(), None)?)),
        StoredNetwork::MappoAgents(..) => {
            Ok(load_mappo_agents(dir, &Device::flex(), None)?.iter().flat_map(module_weights).collect())
        }
    }
}

/// Every float parameter of `module`, in the module's visiting order.
pub fn module_weights<M: Module>(module: &M) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            self.0.extend(p.val().into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 parameters"));
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}
