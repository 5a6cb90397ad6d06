//! Run folders: `runs/NAME-<time>/` with the resolved config, metrics, evaluations, logs and
//! checkpoints. An existing run folder is never overwritten; one process at a time holds it
//! (`run.lock`).
//!
//! ```text
//! runs/NAME-20261214-013000/
//!   config.toml               the resolved experiment
//!   metrics.csv               one row per epoch
//!   eval.jsonl                one line per periodic greedy evaluation
//!   train.log                 the run's log
//!   run.lock                  held (flock) by the process training in the folder
//!   checkpoints/latest/       model.bpk, model.json, optim.bpk, state.json: every epoch
//!   checkpoints/.latest.prev/ the checkpoint before it, the fallback if `latest` is damaged
//!   checkpoints/.latest.damaged/ a damaged `latest` set aside by the resume that fell back
//!   checkpoints/best/         the same, at the best evaluation so far (+ `.best.prev/`)
//!   checkpoints/epoch-NNNN/   numbered copies every `train.checkpoint_every` epochs
//! ```
//!
//! Durability: a file that replaces an earlier one is written under a temporary name, synced,
//! renamed and its folder synced. A checkpoint is written into a temporary folder, every file
//! and the folder synced, then the current one becomes the previous one and the new one takes
//! its place by renames: a crash at any moment leaves a complete `latest` or a complete
//! previous checkpoint.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Resolved config file name.
pub const CONFIG_FILE: &str = "config.toml";
/// Per-epoch metrics file name.
pub const METRICS_FILE: &str = "metrics.csv";

/// Time columns of `metrics.csv` (everything else is reproducible from the seed).
pub const TIME_COLUMNS: &[&str] = &["wall_s", "env_steps_per_s", "env_s", "decode_s", "update_s"];
/// Periodic evaluation file name.
pub const EVAL_FILE: &str = "eval.jsonl";
/// Log file name.
pub const LOG_FILE: &str = "train.log";
/// Trainer state file inside a checkpoint.
pub const STATE_FILE: &str = "state.json";
/// Optimiser state file inside a checkpoint.
pub const OPTIM_FILE: &str = "optim.bpk";

/// Held while a checkpoint or an evaluation line is being written. A signal handler takes it
/// before it exits the process, so a first Ctrl-C or SIGTERM never lands mid-write.
pub static WRITE_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Lock file of a run folder.
pub const LOCK_FILE: &str = "run.lock";

/// Writes `bytes` to `path` through a temporary sibling, an fsync and a rename (then syncs the
/// folder, so the rename itself survives a power cut).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = tmp_sibling(path);
    {
        use std::io::Write;
        let mut f = create_exclusive(&tmp).map_err(|e| Error::io(&tmp, e))?;
        f.write_all(bytes).map_err(|e| Error::io(&tmp, e))?;
        f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    }
    crate::fault::point();
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    sync_parent(path)
}

pub use srsv_envs::files::create_exclusive;

/// Checks that `name` can be one plain path component of a folder srsv writes (a run, a
/// sweep, a sweep point): 1-200 letters, digits, `-`, `_`, `.` or `+`, not starting with a
/// dot (so never `.` or `..`) or a dash (a command line would read it as an option). Returns
/// why not.
pub fn check_component(name: &str) -> std::result::Result<(), String> {
    if name.is_empty() {
        return Err("an empty name".into());
    }
    if name.len() > 200 {
        return Err(format!("{} characters (at most 200)", name.len()));
    }
    if name.starts_with('.') {
        return Err("a name starting with '.'".into());
    }
    if name.starts_with('-') {
        return Err("a name starting with '-'".into());
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+')) {
        return Err("use letters, digits, '-', '_', '.' and '+' only".into());
    }
    Ok(())
}

/// `p` made absolute with its existing part's links resolved (the rest as written).
pub fn resolved(p: &Path) -> PathBuf {
    use std::path::Component;
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    // The longest prefix that exists, with its links resolved; the rest applied as written,
    // `..` taking back a part.
    let parts: Vec<Component> = abs.components().collect();
    let mut k = parts.len();
    let mut out = loop {
        let prefix: PathBuf = parts[..k].iter().collect();
        if let Ok(c) = std::fs::canonicalize(&prefix) {
            break c;
        }
        if k == 0 {
            return abs;
        }
        k -= 1;
    };
    for part in &parts[k..] {
        match part {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other.as_os_str()),
        }
    }
    out
}

/// Checks, before any work, that a file can be written at `path`: it is not a folder and its
/// folder exists. The message names the user's path (bad input, exit code 2).
pub fn check_output_file(path: &Path) -> Result<()> {
    if path.as_os_str().is_empty() || path.is_dir() {
        return Err(Error::input(format!("{}: a folder, not a file name", path.display())));
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if parent.exists() && !parent.is_dir() {
        return Err(Error::input(format!("{}: {} is a file, not a folder", path.display(), parent.display())));
    }
    if !parent.is_dir() {
        return Err(Error::input(format!(
            "{}: the folder {} does not exist (create it first)",
            path.display(),
            parent.display()
        )));
    }
    check_writable(path, parent)
}

/// Checks that output folder `dir` (`--tidy`, `--curves`) exists as a folder we can write in,
/// or can be created: its nearest existing ancestor is a folder we can write in.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    if dir.as_os_str().is_empty() {
        return Err(Error::input("an empty folder name".to_string()));
    }
    let mut at = dir;
    loop {
        match std::fs::metadata(at) {
            Ok(m) if m.is_dir() => return check_writable(dir, at),
            Ok(_) => return Err(Error::input(format!("{}: {} is a file, not a folder", dir.display(), at.display()))),
            Err(_) => match at.parent() {
                Some(p) if !p.as_os_str().is_empty() => at = p,
                _ => return check_writable(dir, Path::new(".")),
            },
        }
    }
}

/// Whether a file can be created in `folder` (a probe created exclusively and removed), for
/// output `path`: a folder we may not write in (permissions, a read-only or virtual file
/// system) is bad input, named before any work.
fn check_writable(path: &Path, folder: &Path) -> Result<()> {
    let probe = folder.join(format!(".srsv-write-check-{}", std::process::id()));
    match srsv_envs::files::create_exclusive(&probe) {
        Ok(f) => {
            drop(f);
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(Error::input(format!("{}: cannot write in {} ({e})", path.display(), folder.display()))),
    }
}

/// An I/O failure on a path the user named: bad input (exit 2) when the path is the cause
/// (missing, not a folder, a folder in the way, no permission, a read-only file system), a
/// failure (exit 1) otherwise (a full disk, a device error).
pub fn user_path_error(path: &Path, e: std::io::Error) -> Error {
    use std::io::ErrorKind::*;
    match e.kind() {
        NotFound | PermissionDenied | ReadOnlyFilesystem | NotADirectory | IsADirectory | AlreadyExists
        | InvalidFilename | InvalidInput | DirectoryNotEmpty => Error::input(format!("{}: {e}", path.display())),
        _ => Error::io(path, e),
    }
}

/// fsync of a file already written.
pub fn sync_file(path: &Path) -> Result<()> {
    std::fs::File::open(path).and_then(|f| f.sync_all()).map_err(|e| Error::io(path, e))
}

/// fsync of a folder (makes creations, renames and removals in it durable).
pub fn sync_dir(path: &Path) -> Result<()> {
    std::fs::File::open(path).and_then(|f| f.sync_all()).map_err(|e| Error::io(path, e))
}

fn sync_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => sync_dir(p),
        _ => sync_dir(Path::new(".")),
    }
}

/// `dir/.name.tmp` for `dir/name`.
pub fn tmp_sibling(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// Checks that the folder at `run` holds only what `srsv train` creates before it writes the
/// run's config: an empty `checkpoints/`, `run.lock` and the config's temporary sibling. Only
/// such a folder may be removed (a training stopped that early trained nothing); returns what
/// else is in it.
pub fn unstarted(run: &Path) -> std::result::Result<(), String> {
    let meta = std::fs::symlink_metadata(run).map_err(|e| e.to_string())?;
    if !meta.is_dir() {
        return Err("not a folder".into());
    }
    let tmp_config = format!(".{CONFIG_FILE}.tmp");
    for entry in std::fs::read_dir(run).map_err(|e| e.to_string())? {
        let entry = entry.map_err(|e| e.to_string())?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let kind = entry.file_type().map_err(|e| e.to_string())?;
        let ok = match name.as_str() {
            "checkpoints" => {
                kind.is_dir() && std::fs::read_dir(entry.path()).map_err(|e| e.to_string())?.next().is_none()
            }
            n if n == LOCK_FILE || n == tmp_config => kind.is_file(),
            _ => false,
        };
        if !ok {
            return Err(format!("it holds {name}, which srsv train does not write before the run's config"));
        }
    }
    Ok(())
}

/// A run folder.
#[derive(Clone, Debug)]
pub struct RunDir {
    path: PathBuf,
}

/// The lock on a run folder, held until dropped (or the process dies: the kernel releases it).
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// `YYYYmmdd-HHMMSS` (UTC) of now.
fn timestamp() -> String {
    let s = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string();
    // 2026-12-14T01:30:00Z -> 20261214-013000
    s.trim_end_matches('Z').replace(['-', ':'], "").replace('T', "-")
}

/// Opens (creating it if needed, never truncating) a file used only for its lock.
pub fn open_lock_file(path: &Path) -> Result<std::fs::File> {
    if std::fs::symlink_metadata(path).is_ok_and(|m| !m.is_file()) {
        return Err(Error::input(format!("{}: not a file (srsv keeps its lock there; move it away)", path.display())));
    }
    std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(path).map_err(|e| Error::io(path, e))
}

/// Is `name` usable as a folder name component?
fn check_name(name: &str) -> Result<()> {
    // A time stamp and a counter are appended: at most 100 characters of the name itself.
    check_component(name)
        .and_then(|()| if name.len() <= 100 { Ok(()) } else { Err(format!("{} characters (at most 100)", name.len())) })
        .map_err(|why| Error::input(format!("--name `{}`: {why}", srsv_envs::error::quote_short(name))))
}

impl RunDir {
    /// Creates `root/NAME-<time>` (with a `-2`, `-3`... suffix if that exists: nothing is
    /// ever overwritten) and its `checkpoints/` folder.
    pub fn create(root: &Path, name: &str) -> Result<Self> {
        check_name(name)?;
        if root.exists() && !root.is_dir() {
            return Err(Error::input(format!("--runs {}: not a folder", root.display())));
        }
        std::fs::create_dir_all(root).map_err(|e| user_path_error(root, e))?;
        let base = format!("{name}-{}", timestamp());
        for k in 1..1000 {
            let dir = if k == 1 { root.join(&base) } else { root.join(format!("{base}-{k}")) };
            match std::fs::create_dir(&dir) {
                Ok(()) => {
                    std::fs::create_dir(dir.join("checkpoints")).map_err(|e| Error::io(&dir, e))?;
                    return Ok(RunDir { path: dir });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(user_path_error(&dir, e)),
            }
        }
        Err(Error::input(format!("{}: too many runs named {base}", root.display())))
    }

    /// Creates exactly `path` (its parent folders as needed) and its `checkpoints/` folder; an
    /// existing `path` is an error, never reused (`srsv train --out`, the sweep's fixed names).
    pub fn create_at(path: &Path) -> Result<Self> {
        if let Some(name) = path.file_name() {
            check_name(&name.to_string_lossy())?;
        }
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| user_path_error(parent, e))?;
        }
        match std::fs::create_dir(path) {
            Ok(()) => {
                std::fs::create_dir(path.join("checkpoints")).map_err(|e| Error::io(path, e))?;
                Ok(RunDir { path: path.to_path_buf() })
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Err(Error::input(format!(
                "--out {}: the folder exists (resume it with --resume, or pick another)",
                path.display()
            ))),
            Err(e) => Err(user_path_error(path, e)),
        }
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

    /// Takes the run folder's lock: a second process training in the same folder is refused.
    pub fn lock(&self) -> Result<RunLock> {
        let path = self.file(LOCK_FILE);
        let file = open_lock_file(&path)?;
        match file.try_lock() {
            Ok(()) => Ok(RunLock { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => Err(Error::input(format!(
                "{}: another srsv process is training in this run folder",
                self.path.display()
            ))),
            Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, e)),
        }
    }

    /// The folder of checkpoint `which` (`latest` or `best`), if one exists: the current one,
    /// else the previous one (a crash between the two renames of a commit leaves only that).
    pub fn checkpoint_path(&self, which: &str) -> Option<PathBuf> {
        self.checkpoint_candidates(which).into_iter().next()
    }

    /// The current and previous folders of checkpoint `which` that exist, newest first.
    pub fn checkpoint_candidates(&self, which: &str) -> Vec<PathBuf> {
        let dir = self.path.join("checkpoints").join(which);
        let prev = self.path.join("checkpoints").join(format!(".{which}.prev"));
        [dir, prev].into_iter().filter(|d| d.join(STATE_FILE).is_file()).collect()
    }

    /// Does `checkpoints/` hold anything but the temporary folders of unfinished writes? A run
    /// without (killed before its first checkpoint) has trained nothing; one with a damaged
    /// checkpoint still counts as started (its resume falls back or refuses, never restarts).
    pub fn has_checkpoints(&self) -> bool {
        let root = self.path.join("checkpoints");
        let Ok(entries) = std::fs::read_dir(&root) else { return root.exists() };
        entries.into_iter().any(|e| e.map_or(true, |e| !e.file_name().to_string_lossy().ends_with(".tmp")))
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

    /// Makes a fully written staging folder durable and moves it into place as checkpoint
    /// `which`; the checkpoint it replaces becomes the previous one.
    pub fn commit_checkpoint(&self, which: &str, staged: &Path) -> Result<()> {
        let root = self.path.join("checkpoints");
        for entry in std::fs::read_dir(staged).map_err(|e| Error::io(staged, e))? {
            let p = entry.map_err(|e| Error::io(staged, e))?.path();
            sync_file(&p)?;
        }
        sync_dir(staged)?;
        crate::fault::point();
        let dir = root.join(which);
        let prev = root.join(format!(".{which}.prev"));
        if dir.join(STATE_FILE).is_file() {
            // The current checkpoint is complete: it becomes the previous one.
            if prev.exists() {
                std::fs::remove_dir_all(&prev).map_err(|e| Error::io(&prev, e))?;
            }
            crate::fault::point();
            std::fs::rename(&dir, &prev).map_err(|e| Error::io(&dir, e))?;
        } else if dir.exists() {
            // A leftover without its state file (never a valid checkpoint): drop it.
            std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        }
        crate::fault::point();
        std::fs::rename(staged, &dir).map_err(|e| Error::io(&dir, e))?;
        sync_dir(&root)
    }

    /// Moves checkpoint `which`, found damaged, to `.which.damaged` (replacing an older one)
    /// and syncs the folder: its previous checkpoint, the good one, is then the only candidate,
    /// and the next commit puts the new checkpoint beside it instead of replacing it.
    pub fn set_aside_damaged(&self, which: &str) -> Result<()> {
        let root = self.path.join("checkpoints");
        let dir = root.join(which);
        if !dir.exists() {
            return Ok(());
        }
        let aside = root.join(format!(".{which}.damaged"));
        if aside.exists() {
            std::fs::remove_dir_all(&aside).map_err(|e| Error::io(&aside, e))?;
        }
        crate::fault::point();
        std::fs::rename(&dir, &aside).map_err(|e| Error::io(&dir, e))?;
        sync_dir(&root)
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
    fn resolved_follows_links_and_takes_back_parts_after_a_missing_one() {
        let root = std::env::temp_dir().join(format!("srsv-resolved-{}", std::process::id()));
        std::fs::create_dir_all(root.join("s")).unwrap();
        std::os::unix::fs::symlink(root.join("s"), root.join("link")).unwrap();
        let canon = std::fs::canonicalize(&root).unwrap();
        assert_eq!(resolved(&root.join("s/new/../x")), canon.join("s/x"));
        assert_eq!(resolved(&root.join("nonexist/../../y")), canon.parent().unwrap().join("y"));
        assert_eq!(resolved(&root.join("link/new")), canon.join("s/new"));
        assert!(resolved(&root.join("link/new/../x")).starts_with(canon.join("s")));
        std::fs::remove_dir_all(&root).unwrap();
    }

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
