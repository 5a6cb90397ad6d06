//! Run folders: `runs/NAME-<time>/` with the resolved config, metrics, evaluations, logs and
//! checkpoints. Every file that replaces an earlier one is written under a temporary name and
//! renamed, and an existing run folder is never overwritten.
//!
//! ```text
//! runs/NAME-20261214-013000/
//!   config.toml          the resolved experiment
//!   metrics.csv          one row per epoch
//!   eval.jsonl           one line per periodic greedy evaluation
//!   train.log            the run's log
//!   checkpoints/latest/  model.bpk, model.json, optim.bpk, state.json
//!   checkpoints/best/    the same, at the best evaluation so far
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Resolved config file name.
pub const CONFIG_FILE: &str = "config.toml";
/// Per-epoch metrics file name.
pub const METRICS_FILE: &str = "metrics.csv";
/// Periodic evaluation file name.
pub const EVAL_FILE: &str = "eval.jsonl";
/// Log file name.
pub const LOG_FILE: &str = "train.log";
/// Trainer state file inside a checkpoint.
pub const STATE_FILE: &str = "state.json";
/// Optimiser state file inside a checkpoint.
pub const OPTIM_FILE: &str = "optim.bpk";

/// Writes `bytes` to `path` through a temporary sibling and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = tmp_sibling(path);
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// `dir/.name.tmp` for `dir/name`.
pub fn tmp_sibling(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// A run folder.
#[derive(Clone, Debug)]
pub struct RunDir {
    path: PathBuf,
}

/// `YYYYmmdd-HHMMSS` (UTC) of now.
fn timestamp() -> String {
    let s = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string();
    // 2026-12-14T01:30:00Z -> 20261214-013000
    s.trim_end_matches('Z').replace(['-', ':'], "").replace('T', "-")
}

/// Is `name` usable as a folder name component?
fn check_name(name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 100
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !name.starts_with('.');
    if ok { Ok(()) } else { Err(Error::input(format!("--name `{name}`: use letters, digits, '-', '_' and '.' only"))) }
}

impl RunDir {
    /// Creates `root/NAME-<time>` (with a `-2`, `-3`... suffix if that exists: nothing is
    /// ever overwritten) and its `checkpoints/` folder.
    pub fn create(root: &Path, name: &str) -> Result<Self> {
        check_name(name)?;
        std::fs::create_dir_all(root).map_err(|e| Error::io(root, e))?;
        let base = format!("{name}-{}", timestamp());
        for k in 1..1000 {
            let dir = if k == 1 { root.join(&base) } else { root.join(format!("{base}-{k}")) };
            match std::fs::create_dir(&dir) {
                Ok(()) => {
                    std::fs::create_dir(dir.join("checkpoints")).map_err(|e| Error::io(&dir, e))?;
                    return Ok(RunDir { path: dir });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(Error::io(&dir, e)),
            }
        }
        Err(Error::input(format!("{}: too many runs named {base}", root.display())))
    }

    /// An existing run folder (it must hold a config and a checkpoint).
    pub fn open(path: &Path) -> Result<Self> {
        let run = RunDir::existing(path)?;
        if run.checkpoint_path("latest").is_none() {
            return Err(Error::input(format!("{} has no checkpoint to resume from", path.display())));
        }
        Ok(run)
    }

    /// An existing run folder, checkpoints not required (evaluation, plots).
    pub fn existing(path: &Path) -> Result<Self> {
        if !path.join(CONFIG_FILE).is_file() {
            return Err(Error::input(format!("{} is not a run folder (no {CONFIG_FILE})", path.display())));
        }
        Ok(RunDir { path: path.to_path_buf() })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A file of the run.
    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// The folder of checkpoint `which` (`latest` or `best`), if it exists (also finds one left
    /// half-swapped by a crash during [`RunDir::commit_checkpoint`]).
    pub fn checkpoint_path(&self, which: &str) -> Option<PathBuf> {
        let dir = self.path.join("checkpoints").join(which);
        let old = self.path.join("checkpoints").join(format!(".{which}.old"));
        if dir.join(STATE_FILE).is_file() {
            Some(dir)
        } else if old.join(STATE_FILE).is_file() {
            Some(old)
        } else {
            None
        }
    }

    /// A fresh temporary folder to write checkpoint `which` into.
    pub fn staging_checkpoint(&self, which: &str) -> Result<PathBuf> {
        let tmp = self.path.join("checkpoints").join(format!(".{which}.tmp"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
        }
        std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
        Ok(tmp)
    }

    /// Moves a fully written staging folder into place as checkpoint `which`.
    pub fn commit_checkpoint(&self, which: &str, staged: &Path) -> Result<()> {
        let dir = self.path.join("checkpoints").join(which);
        let old = self.path.join("checkpoints").join(format!(".{which}.old"));
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
        }
        if dir.exists() {
            std::fs::rename(&dir, &old).map_err(|e| Error::io(&dir, e))?;
        }
        std::fs::rename(staged, &dir).map_err(|e| Error::io(&dir, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
        }
        Ok(())
    }

    /// Keeps the first `keep` data lines of a text file with a header of `header` lines
    /// (resume: drop what was logged after the checkpoint).
    pub fn truncate_lines(&self, name: &str, header: usize, keep: usize) -> Result<()> {
        let path = self.file(name);
        let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
        let kept: Vec<&str> = text.lines().take(header + keep).collect();
        let mut out = kept.join("\n");
        if !out.is_empty() {
            out.push('\n');
        }
        write_atomic(&path, out.as_bytes())
    }
}

/// Identity of the env a checkpoint was trained on, checked on resume and evaluation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EnvIdentity {
    /// Env name.
    pub env: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Agents during training.
    pub n_agents: usize,
    /// The battle clock of a SMAC env (`env.timing`); a checkpoint written before the key
    /// existed has none, which means `"smaclite"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<String>,
}

impl EnvIdentity {
    /// The identity of `env` with `obs_dim` and `n_agents`.
    pub fn of(env: &srsv_envs::EnvConfig, obs_dim: usize, n_agents: usize) -> Self {
        let timing = match env {
            srsv_envs::EnvConfig::Smac(c) => Some(c.timing.name().to_string()),
            _ => None,
        };
        EnvIdentity { env: env.name().to_string(), obs_dim, n_agents, timing }
    }

    /// The SMAC clock this identity stands for (old SMAC checkpoints: `"smaclite"`).
    pub fn timing(&self) -> Option<&str> {
        match (&self.timing, self.env.as_str()) {
            (Some(t), _) => Some(t),
            (None, "smac") => Some("smaclite"),
            (None, _) => None,
        }
    }

    /// Same env, comparing an old checkpoint's missing timing as `"smaclite"`.
    pub fn matches(&self, other: &EnvIdentity) -> bool {
        self.env == other.env
            && self.obs_dim == other.obs_dim
            && self.n_agents == other.n_agents
            && self.timing() == other.timing()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_folders_are_never_reused() {
        let root = std::env::temp_dir().join(format!("srsv-runs-{}", std::process::id()));
        let a = RunDir::create(&root, "x").unwrap();
        let b = RunDir::create(&root, "x").unwrap();
        assert_ne!(a.path(), b.path());
        assert!(a.path().join("checkpoints").is_dir());
        assert!(RunDir::create(&root, "../evil").is_err());
        assert!(RunDir::open(a.path()).is_err(), "no config yet");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn checkpoint_swap_keeps_one_valid_copy() {
        let root = std::env::temp_dir().join(format!("srsv-ckpt-{}", std::process::id()));
        let run = RunDir::create(&root, "c").unwrap();
        for k in 0..3 {
            let s = run.staging_checkpoint("latest").unwrap();
            std::fs::write(s.join(STATE_FILE), format!("{k}")).unwrap();
            run.commit_checkpoint("latest", &s).unwrap();
            let p = run.checkpoint_path("latest").unwrap();
            assert_eq!(std::fs::read_to_string(p.join(STATE_FILE)).unwrap(), format!("{k}"));
        }
        std::fs::remove_dir_all(&root).unwrap();
    }
}
