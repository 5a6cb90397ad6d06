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

use crate::config::SrsvConfig;
use crate::error::ModelError;
use crate::net::SrsvNet;

/// Weights file name inside a model folder.
pub const WEIGHTS_FILE: &str = "model.bpk";
/// Config file name inside a model folder.
pub const CONFIG_FILE: &str = "model.json";

fn io(path: &Path, source: std::io::Error) -> ModelError {
    ModelError::Io { path: path.display().to_string(), source }
}

fn tmp_of(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

/// Writes `net` into folder `dir` (created if missing).
pub fn save_model(net: &SrsvNet, dir: &Path) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let weights = dir.join(WEIGHTS_FILE);
    let tmp = tmp_of(&weights);
    net.clone()
        .into_record()
        .save(&tmp)
        .map_err(|e| ModelError::Checkpoint { path: tmp.display().to_string(), reason: e.to_string() })?;
    let config = dir.join(CONFIG_FILE);
    let ctmp = tmp_of(&config);
    let text = serde_json::to_string_pretty(net.config()).expect("config serialises");
    std::fs::write(&ctmp, text).map_err(|e| io(&ctmp, e))?;
    std::fs::rename(&tmp, &weights).map_err(|e| io(&weights, e))?;
    std::fs::rename(&ctmp, &config).map_err(|e| io(&config, e))?;
    Ok(())
}

/// Reads the config stored in folder `dir`.
pub fn read_config(dir: &Path) -> Result<SrsvConfig, ModelError> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| ModelError::Checkpoint {
        path: path.display().to_string(),
        reason: format!("bad model config: {e}"),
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
        reason: format!("{e} (model config {cfg:?})"),
    })
}

/// Every weight of the model in folder `dir`, in the flat arena's order (for comparing two
/// checkpoints by value: the files also hold Burn's random parameter ids, which differ).
pub fn load_weights(dir: &Path) -> Result<Vec<f32>, ModelError> {
    let net = load_model(dir, &Device::flex(), None)?;
    Ok(crate::flat::FlatParams::new(&net).data)
}
