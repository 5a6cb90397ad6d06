//! Evaluations of a run's numbered (or `latest`/`best`) checkpoint, cached in the run folder
//! (`RUN/evals/NAME.json`): `srsv eval --sweep DIR --checkpoint epoch-N` evaluates every run's
//! checkpoint once, and again only when the checkpoint's weights or the evaluation's settings
//! differ from the cached ones; reports read the caches.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use srsv_train::error::{Error, Result};
use srsv_train::run_dir::write_atomic;

/// The folder of a run's cached evaluations.
pub const EVALS_DIR: &str = "evals";

/// What an evaluation depends on: the weights and every setting.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvalKey {
    /// The checkpoint's name (`latest`, `best`, `epoch-N`).
    pub checkpoint: String,
    /// SHA-256 of its weights file.
    pub weights_sha256: String,
    /// The epoch it was saved at.
    pub epoch: usize,
    /// The evaluated env's config (TOML), overrides applied.
    pub env: String,
    /// Populations.
    pub agents: Vec<usize>,
    /// Episodes per seed.
    pub episodes: usize,
    /// First seed.
    pub seed: u64,
    /// Seeds.
    pub seeds: usize,
    /// Greedy actions.
    pub greedy: bool,
}

/// The checkpoint folder of a name: `latest`, `best` or `epoch-N` (`epoch-0100` on disk).
pub fn checkpoint_folder(name: &str) -> Result<String> {
    match name {
        "latest" | "best" => Ok(name.to_string()),
        _ => match name.strip_prefix("epoch-").and_then(|n| n.parse::<usize>().ok()) {
            Some(n) => Ok(format!("epoch-{n:04}")),
            None => Err(Error::input(format!(
                "--checkpoint {}: expected latest, best or epoch-N",
                srsv_envs::error::quote_short(name)
            ))),
        },
    }
}

/// The cache file of checkpoint `name` (as given: `epoch-100` and `epoch-0100` share one).
pub fn cache_path(run: &Path, name: &str) -> Result<PathBuf> {
    Ok(run.join(EVALS_DIR).join(format!("{}.json", checkpoint_folder(name)?)))
}

/// SHA-256 of a checkpoint folder's weights.
pub fn weights_sha256(ckpt: &Path) -> Result<String> {
    let p = ckpt.join(srsv_model::checkpoint::WEIGHTS_FILE);
    let bytes = std::fs::read(&p).map_err(|e| Error::io(&p, e))?;
    Ok(crate::sweep::sha256(&bytes))
}

/// The cached result of `key` in `run`, if its key matches exactly.
pub fn cached(run: &Path, key: &EvalKey) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(cache_path(run, &key.checkpoint).ok()?).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let stored: EvalKey = serde_json::from_value(v.get("key")?.clone()).ok()?;
    (stored == *key).then(|| v["result"].clone())
}

/// Stores `result` under `key` (atomically: a kill leaves the old cache or the new one).
pub fn store(run: &Path, key: &EvalKey, result: &serde_json::Value) -> Result<()> {
    let p = cache_path(run, &key.checkpoint)?;
    let dir = p.parent().expect("a cache folder");
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let v = serde_json::json!({ "key": key, "result": result });
    write_atomic(&p, serde_json::to_string_pretty(&v).expect("JSON").as_bytes())
}

/// Every cached evaluation of `run`: checkpoint folder name -> (key, result).
pub fn read_all(run: &Path) -> Vec<(String, EvalKey, serde_json::Value)> {
    let Ok(entries) = std::fs::read_dir(run.join(EVALS_DIR)) else { return Vec::new() };
    let mut out = Vec::new();
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let Some(v) = std::fs::read_to_string(&p).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        else {
            continue;
        };
        if let Some(key) = v.get("key").and_then(|k| serde_json::from_value::<EvalKey>(k.clone()).ok()) {
            let name = p.file_stem().unwrap_or_default().to_string_lossy().into_owned();
            out.push((name, key, v["result"].clone()));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> EvalKey {
        EvalKey {
            checkpoint: "epoch-100".into(),
            weights_sha256: "ab".into(),
            epoch: 100,
            env: "name = \"dubins\"".into(),
            agents: vec![8, 64],
            episodes: 10,
            seed: 0,
            seeds: 1,
            greedy: true,
        }
    }

    #[test]
    fn a_cached_evaluation_is_reused_only_when_weights_and_settings_match() {
        let run = std::env::temp_dir().join(format!("srsv-eval-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&run);
        std::fs::create_dir_all(&run).unwrap();
        let result = serde_json::json!({"populations": [{"agents": 8}]});
        assert_eq!(cached(&run, &key()), None);
        store(&run, &key(), &result).unwrap();
        assert!(run.join("evals/epoch-0100.json").is_file(), "epoch-100 is the epoch-0100 folder's");
        assert_eq!(cached(&run, &key()), Some(result.clone()));
        // Other weights, another population list, another seed, sampled actions: evaluate again.
        let changes: [fn(&mut EvalKey); 4] =
            [|k| k.weights_sha256 = "cd".into(), |k| k.agents.push(1024), |k| k.seed = 1, |k| k.greedy = false];
        for change in changes {
            let mut k = key();
            change(&mut k);
            assert_eq!(cached(&run, &k), None, "{k:?}");
        }
        let all = read_all(&run);
        assert_eq!(all.len(), 1);
        assert_eq!((all[0].0.as_str(), &all[0].1), ("epoch-0100", &key()));
        assert!(checkpoint_folder("epoch-x").is_err() && checkpoint_folder("../x").is_err());
        assert_eq!(checkpoint_folder("epoch-7").unwrap(), "epoch-0007");
    }
}
