//! Sweep files: a base experiment and the points of a grid over any config keys, resolved into
//! one checked [`Experiment`] per point, and the sweep folder's index of every point's state.
//!
//! ```toml
//! [sweep]
//! name = "smac3m"                       # the folder name (default: the file's stem)
//! config = "../configs/smac_3m.toml"    # base experiment, relative to this file (optional)
//! replicate = ["train.seed"]            # keys whose values are repeats of one experiment
//!
//! [set]                                 # overrides for every point
//! "train.epochs" = 100
//!
//! [[points]]                            # listed points (optional), each crossed with the axes
//! label = "srsv"
//! [[points]]
//! label = "mat"
//! "model.value" = "mat"
//!
//! [axes]                                # full grid: every combination, first axis outermost
//! "train.seed" = [1, 2, 3]
//!
//! [eval]                                # final evaluation of every run's `best` checkpoint
//! agents = [8, 64, 1024]                # default: the training population
//! episodes = 100                        # per seed; default: 10x the config's eval.episodes
//! seeds = 1
//! seed = 5000                           # must differ from the selection seed (eval.seed)
//! ```
//!
//! A point's run folder has a fixed name made of its label and axis values
//! (`mat_seed-2`); its group (the column of a report) is the same without the replicate keys.
//!
//! The sweep folder:
//! ```text
//! sweeps/NAME/
//!   sweep.toml          the sweep file as last run (its hash is in the index)
//!   index.json          every point: name, group, values, config hash, state, error
//!   sweep.lock          held by the `srsv sweep run` working in the folder
//!   configs/POINT.toml  each point's resolved experiment
//!   runs/POINT/         each point's run folder (`srsv train --out`)
//!   logs/POINT.log      each point's training and evaluation output
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use srsv_envs::error::quote_short;
use srsv_train::config::{Experiment, toml_error};
use srsv_train::error::{ConfigError, Error, Result};
use srsv_train::run_dir::{RunDir, STATE_FILE, check_component, open_lock_file, write_atomic};

/// Index file of a sweep folder.
pub const INDEX_FILE: &str = "index.json";
/// The copy of the sweep file in its folder.
pub const SWEEP_COPY: &str = "sweep.toml";
/// Lock file of a sweep folder.
pub const SWEEP_LOCK: &str = "sweep.lock";
/// Lock file held around every read-modify-write of the index.
pub const INDEX_LOCK: &str = "index.lock";
/// The final evaluation of a run's best checkpoint (`srsv eval --json` output), in the run.
pub const FINAL_EVAL_FILE: &str = "final_eval.json";

/// Seed of the final evaluation when the sweep file names none.
pub const DEFAULT_FINAL_SEED: u64 = 5000;

/// The most points a sweep may have.
pub const MAX_POINTS: usize = 100_000;

/// The first 12 characters of a hash (all of it when shorter), for messages.
fn short(hash: &str) -> &str {
    hash.char_indices().nth(12).map_or(hash, |(i, _)| &hash[..i])
}

/// Is `s` a hex SHA-256 (64 lower-case hex digits)?
fn is_sha256(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct Header {
    name: Option<String>,
    config: Option<PathBuf>,
    replicate: Option<Vec<String>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct EvalRaw {
    agents: Option<Vec<usize>>,
    episodes: Option<usize>,
    seeds: Option<usize>,
    seed: Option<u64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct Raw {
    sweep: Header,
    set: toml::Table,
    axes: toml::Table,
    points: Vec<toml::Table>,
    eval: EvalRaw,
}

/// The final evaluation of every finished run's `best` checkpoint.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FinalEval {
    /// Populations (empty: each run's training population).
    pub agents: Vec<usize>,
    /// Episodes per seed.
    pub episodes: usize,
    /// Consecutive seeds from `seed`.
    pub seeds: usize,
    /// First seed (never the runs' selection seed).
    pub seed: u64,
}

/// One point of the grid.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Point {
    /// Run folder name.
    pub name: String,
    /// The experiment this point repeats (its name without the replicate keys): the column
    /// of a report, the algorithm of a marl-eval export.
    pub group: String,
    /// Every key the sweep sets for this point, with its TOML value, in order.
    pub values: Vec<(String, String)>,
    /// SHA-256 of the resolved experiment.
    pub config_sha256: String,
}

/// A sweep file, resolved.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// The sweep's name (its folder).
    pub name: String,
    /// The points with their experiments, in grid order.
    pub points: Vec<(Point, Experiment)>,
    /// The final evaluation.
    pub eval: FinalEval,
    /// SHA-256 of the sweep file's bytes.
    pub file_sha256: String,
    /// The sweep file's text.
    pub text: String,
}

/// Hex SHA-256 of `bytes`.
pub fn sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// `a.b.c = v` pairs of a table, nested tables flattened into dotted keys.
fn flatten(prefix: &str, table: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in table {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            toml::Value::Table(t) => flatten(&key, t, out),
            other => out.push((key, other.clone())),
        }
    }
}

/// A value as a folder-name component: strings without quotes, anything outside
/// `[A-Za-z0-9._]` replaced by `-`.
fn name_part(v: &toml::Value) -> String {
    let raw = match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Array(a) => a.iter().map(name_part).collect::<Vec<_>>().join("+"),
        other => other.to_string(),
    };
    raw.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '+') { c } else { '-' }).collect()
}

/// The resolved config text of an experiment as the sweep stores it (`configs/POINT.toml`):
/// the thread count is the runner's business (it never changes the numbers), so it is left at 0.
fn stored_config(exp: &Experiment) -> String {
    let mut e = exp.clone();
    e.train.threads = 0;
    e.to_toml()
}

/// The hash of a point's experiment: SHA-256 of its stored config in the widened form
/// ([`Experiment::to_toml_widened`]), the text every sweep folder hashed before configs
/// printed their f32 values as written, so existing indexes stay valid.
pub fn config_sha256(exp: &Experiment) -> String {
    let mut e = exp.clone();
    e.train.threads = 0;
    sha256(e.to_toml_widened().as_bytes())
}

/// `key = value` assignments, in order.
type Assignments = Vec<(String, toml::Value)>;

/// A `[[points]]` entry: its label and its assignments.
struct Listed {
    label: Option<String>,
    sets: Assignments,
}

/// An `[axes]` key, its short name in run names, its values.
struct Axis {
    key: String,
    short: String,
    values: Vec<toml::Value>,
}

fn parse_axes(table: &toml::Table) -> std::result::Result<Vec<Axis>, String> {
    let mut flat = Vec::new();
    flatten("", table, &mut flat);
    let mut axes = Vec::new();
    for (key, v) in &flat {
        let toml::Value::Array(values) = v else {
            return Err(format!("`axes.{key}`: expected a non-empty list of values"));
        };
        if values.is_empty() {
            return Err(format!("`axes.{key}`: expected a non-empty list of values"));
        }
        // The key's last part, unless two axes share it.
        let last = key.rsplit('.').next().unwrap_or(key).to_string();
        let clash = flat.iter().filter(|(o, _)| o.rsplit('.').next() == Some(last.as_str())).count() > 1;
        let short = if clash { key.replace('.', "-") } else { last };
        axes.push(Axis { key: key.clone(), short, values: values.clone() });
    }
    Ok(axes)
}

fn parse_points(points: &[toml::Table]) -> std::result::Result<Vec<Listed>, String> {
    let mut listed = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let mut t = p.clone();
        let label = match t.remove("label") {
            None => None,
            // A label starts the point's folder name: it is refused, not rewritten, unless it
            // is one plain path component already.
            Some(toml::Value::String(s)) if !s.is_empty() => match check_component(&s) {
                Ok(()) => Some(s),
                Err(why) => return Err(format!("points[{i}].label = {:?}: {why}", quote_short(&s))),
            },
            Some(other) => return Err(format!("points[{i}].label = {other}: expected a non-empty string")),
        };
        let mut sets = Vec::new();
        flatten("", &t, &mut sets);
        listed.push(Listed { label, sets });
    }
    if listed.is_empty() {
        listed.push(Listed { label: None, sets: Vec::new() });
    }
    Ok(listed)
}

/// The `[eval]` table with its defaults, checked against every point's selection seeds.
fn final_eval(raw: &EvalRaw, points: &[(Point, Experiment)]) -> std::result::Result<FinalEval, String> {
    let first = &points[0].1;
    if raw.episodes == Some(0) {
        return Err("`eval.episodes` = 0: must be at least 1".into());
    }
    let eval = FinalEval {
        agents: raw.agents.clone().unwrap_or_default(),
        episodes: raw.episodes.unwrap_or(10 * first.eval.episodes),
        seeds: raw.seeds.unwrap_or(1),
        seed: raw.seed.unwrap_or(DEFAULT_FINAL_SEED),
    };
    if eval.seeds == 0 {
        return Err("`eval.seeds` = 0: must be at least 1".into());
    }
    if eval.agents.contains(&0) {
        return Err("`eval.agents`: every population needs at least one agent".into());
    }
    // Checked now, not after every point has trained: each population must be one the env
    // accepts.
    for &n in &eval.agents {
        for (p, e) in points {
            if let Err(why) = e.env.with_agents(n).and_then(|env| env.validate()) {
                return Err(format!("`eval.agents` = {n}: point {}: {why}", p.name));
            }
        }
    }
    let Some(hi) = eval.seed.checked_add(eval.seeds as u64) else {
        return Err(format!("`eval.seed` = {}: eval.seed + eval.seeds overflows a 64-bit seed", eval.seed));
    };
    for (p, e) in points {
        let lo = eval.seed;
        let (slo, shi) = (e.eval.seed, e.eval.seed + e.eval.seeds as u64);
        if lo < shi && slo < hi {
            return Err(format!(
                "`eval.seed` = {}: point {} selects its best checkpoint on eval seeds {slo}..{} (its eval.seed); the final evaluation needs other seeds",
                eval.seed,
                p.name,
                shi - 1
            ));
        }
    }
    Ok(eval)
}

impl Sweep {
    /// Reads and resolves a sweep file: every point's experiment is checked like a config
    /// file, and errors name the sweep file, the point and the key.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = srsv_envs::files::read_capped(path, srsv_envs::files::MAX_INPUT_BYTES)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let file = path.display().to_string();
        let raw: Raw = toml::from_str(&text).map_err(|e| toml_error(&file, &text, &e))?;
        let bad = |what: String| Error::Config(ConfigError::Other(format!("{file}: {what}")));
        let name = match &raw.sweep.name {
            Some(n) => n.clone(),
            None => path.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned()),
        };
        if let Err(why) = check_component(&name) {
            return Err(bad(format!("`sweep.name` = {:?}: {why}", quote_short(&name))));
        }
        let (base_text, base_name) = match &raw.sweep.config {
            Some(c) => {
                let p = path.parent().unwrap_or(Path::new(".")).join(c);
                let t = srsv_envs::files::read_text(&p)
                    .map_err(|e| bad(format!("`sweep.config` = {:?}: {}: {e}", c.display(), p.display())))?;
                (t, p.display().to_string())
            }
            None => (String::new(), file.clone()),
        };
        let replicate = raw.sweep.replicate.clone().unwrap_or_else(|| vec!["train.seed".into()]);

        let mut common = Vec::new();
        flatten("", &raw.set, &mut common);
        let axes = parse_axes(&raw.axes).map_err(&bad)?;
        let listed = parse_points(&raw.points).map_err(&bad)?;

        // The grid's size first, in checked arithmetic: a huge grid is refused before any
        // point is resolved.
        let combos = axes.iter().try_fold(1usize, |n, a| n.checked_mul(a.values.len()));
        let total = combos.and_then(|c| c.checked_mul(listed.len())).filter(|&n| n <= MAX_POINTS);
        let Some(total) = total else {
            let sizes: Vec<String> = axes.iter().map(|a| a.values.len().to_string()).collect();
            return Err(bad(format!(
                "{} listed point(s) x axes of {} values: more than {MAX_POINTS} points",
                listed.len(),
                if sizes.is_empty() { "no".to_string() } else { sizes.join(" x ") }
            )));
        };
        let combos = combos.expect("checked above");
        let mut points: Vec<(Point, Experiment)> = Vec::with_capacity(total);
        let mut names = std::collections::HashSet::with_capacity(total);
        for listed in &listed {
            for c in 0..combos {
                // Odometer over the axes, the last axis fastest.
                let mut rest = c;
                let mut choice = vec![0; axes.len()];
                for (j, a) in axes.iter().enumerate().rev() {
                    choice[j] = rest % a.values.len();
                    rest /= a.values.len();
                }
                let mut parts: Vec<String> = listed.label.iter().cloned().collect();
                let mut group = parts.clone();
                let mut values: Assignments = common.clone();
                values.extend(listed.sets.iter().cloned());
                for (j, a) in axes.iter().enumerate() {
                    let v = &a.values[choice[j]];
                    let part = format!("{}-{}", a.short, name_part(v));
                    if !replicate.contains(&a.key) {
                        group.push(part.clone());
                    }
                    parts.push(part);
                    values.push((a.key.clone(), v.clone()));
                }
                let name = if parts.is_empty() { "run".to_string() } else { parts.join("_") };
                let group = if group.is_empty() { "run".to_string() } else { group.join("_") };
                // The name becomes a folder: one plain path component (never `.` or `..`).
                if let Err(why) = check_component(&name) {
                    return Err(bad(format!(
                        "point name {:?} (from its label and axis values): {why}",
                        quote_short(&name)
                    )));
                }
                if !names.insert(name.clone()) {
                    return Err(bad(format!("two points are both named {name} (give the points distinct labels)")));
                }
                let sets: Vec<String> = values.iter().map(|(k, v)| format!("{k}={v}")).collect();
                let exp = Experiment::from_toml(&base_text, &base_name, &sets).map_err(|e| {
                    let why = match e {
                        ConfigError::BadSet { assignment, reason } => format!("{assignment}: {reason}"),
                        ConfigError::Invalid { key, value, reason, .. } => format!("`{key}` = {value}: {reason}"),
                        other => other.to_string(),
                    };
                    bad(format!("point {name}: {why}"))
                })?;
                let point = Point {
                    name,
                    group,
                    values: values.iter().map(|(k, v)| (k.clone(), v.to_string())).collect(),
                    config_sha256: config_sha256(&exp),
                };
                points.push((point, exp));
            }
        }
        let eval = final_eval(&raw.eval, &points).map_err(&bad)?;
        Ok(Sweep { name, points, eval, file_sha256: sha256(&bytes), text })
    }
}

/// Where a point stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PointState {
    /// Not started.
    Pending,
    /// Training or being evaluated.
    Running,
    /// Trained and evaluated.
    Done,
    /// Ended with an error (its one-line message is kept).
    Failed,
    /// Stopped by a signal or a kill: resumable.
    Interrupted,
    /// Its training diverged (exit code 3): a rerun leaves it alone unless asked to retry it
    /// (the same seed diverges the same way).
    Diverged,
}

impl PointState {
    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            PointState::Pending => "pending",
            PointState::Running => "running",
            PointState::Done => "done",
            PointState::Failed => "failed",
            PointState::Interrupted => "interrupted",
            PointState::Diverged => "diverged",
        }
    }
}

/// A point and its state in the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointEntry {
    /// The point.
    #[serde(flatten)]
    pub point: Point,
    /// Its state.
    pub state: PointState,
    /// One-line reason of a failed or interrupted point.
    pub error: Option<String>,
    /// Exit code (or 128 + signal) of the process that ended it last.
    pub exit_code: Option<i32>,
    /// Processes started for it (trainings and evaluations).
    pub attempts: u32,
    /// Epochs it trains.
    pub epochs: usize,
    /// Env steps it trains in all.
    pub env_steps: u64,
    /// The Slurm array task (`JOBID_TASK`) last submitted for it.
    #[serde(default)]
    pub slurm_job: Option<String>,
}

/// The index of a sweep folder: the single truth about its points, written only by the
/// process holding the folder's lock, by atomic replacement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Index {
    /// Format version.
    pub version: u32,
    /// The sweep's name.
    pub name: String,
    /// SHA-256 of the sweep file the points come from.
    pub file_sha256: String,
    /// The final evaluation.
    pub eval: FinalEval,
    /// Every point, in grid order.
    pub points: Vec<PointEntry>,
}

impl Index {
    /// Checks what the index says before anything acts on it.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.version != 1 {
            return Err(format!("`version` = {}: this srsv reads version 1", self.version));
        }
        check_component(&self.name).map_err(|why| format!("`name` = {:?}: {why}", quote_short(&self.name)))?;
        if !is_sha256(&self.file_sha256) {
            return Err(format!("`file_sha256` = {:?}: not a SHA-256", quote_short(&self.file_sha256)));
        }
        if self.points.len() > MAX_POINTS {
            return Err(format!("{} points: at most {MAX_POINTS}", self.points.len()));
        }
        let mut names = std::collections::HashSet::new();
        for (i, p) in self.points.iter().enumerate() {
            let name = &p.point.name;
            check_component(name).map_err(|why| format!("points[{i}].name = {:?}: {why}", quote_short(name)))?;
            if !names.insert(name.as_str()) {
                return Err(format!("points[{i}].name = {name:?}: two points have this name"));
            }
            if !is_sha256(&p.point.config_sha256) {
                return Err(format!(
                    "points[{i}].config_sha256 = {:?}: not a SHA-256",
                    quote_short(&p.point.config_sha256)
                ));
            }
            if p.point.group.is_empty() || p.point.group.chars().any(char::is_control) {
                return Err(format!(
                    "points[{i}].group = {:?}: a non-empty name without control characters",
                    quote_short(&p.point.group)
                ));
            }
            if let Some(j) = &p.slurm_job
                && !(j.chars().all(|c| c.is_ascii_digit() || c == '_') && !j.is_empty() && j.len() <= 40)
            {
                return Err(format!(
                    "points[{i}].slurm_job = {:?}: not a Slurm array task id (JOBID_TASK)",
                    quote_short(j)
                ));
            }
        }
        Ok(())
    }
}

/// The largest index file read (100,000 points take about 60 MB).
const MAX_INDEX_BYTES: u64 = 256 << 20;

/// Reads a text file of at most `cap` bytes (a larger one, or `/dev/zero`, is refused, not read).
fn read_capped(path: &Path, cap: u64) -> Result<String> {
    let bytes = srsv_envs::files::read_capped(path, cap).map_err(|e| match e.kind() {
        std::io::ErrorKind::InvalidData => Error::input(format!("{}: {e}", path.display())),
        _ => Error::io(path, e),
    })?;
    String::from_utf8(bytes).map_err(|_| Error::input(format!("{}: not UTF-8 text", path.display())))
}

/// A sweep folder.
#[derive(Clone, Debug)]
pub struct SweepDir {
    path: PathBuf,
}

fn entry(p: &Point, e: &Experiment) -> PointEntry {
    PointEntry {
        point: p.clone(),
        state: PointState::Pending,
        error: None,
        exit_code: None,
        attempts: 0,
        epochs: e.train.epochs,
        env_steps: (e.train.epochs * e.train.envs * e.train.steps) as u64,
        slurm_job: None,
    }
}

impl SweepDir {
    /// The folder at `path` (it need not exist yet).
    pub fn at(path: &Path) -> Self {
        SweepDir { path: path.to_path_buf() }
    }

    /// An existing sweep folder (it must hold an index).
    pub fn existing(path: &Path) -> Result<Self> {
        let d = SweepDir::at(path);
        if !d.file(INDEX_FILE).is_file() {
            return Err(Error::input(format!("{} is not a sweep folder (no {INDEX_FILE})", path.display())));
        }
        Ok(d)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A file of the folder.
    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Point `name`'s run folder.
    pub fn run(&self, name: &str) -> PathBuf {
        self.path.join("runs").join(name)
    }

    /// Point `name`'s resolved config.
    pub fn config(&self, name: &str) -> PathBuf {
        self.path.join("configs").join(format!("{name}.toml"))
    }

    /// Point `name`'s log.
    pub fn log(&self, name: &str) -> PathBuf {
        self.path.join("logs").join(format!("{name}.log"))
    }

    /// Checks that point `p`'s stored config (`configs/POINT.toml`) is the experiment the index
    /// resolved for it: an edited file is refused, never trained.
    pub fn check_stored_config(&self, p: &Point) -> Result<()> {
        let path = self.config(&p.name);
        let bytes = srsv_envs::files::read_capped(&path, srsv_envs::files::MAX_INPUT_BYTES)
            .map_err(|source| ConfigError::Read { path: path.clone(), source })?;
        // A folder written before f32 values printed as written hashed the file's own bytes;
        // a newer one hashes the widened form of the experiment the file reads as.
        if sha256(&bytes) == p.config_sha256 {
            return Ok(());
        }
        let exp = Experiment::load(&path, &[])?;
        let got = config_sha256(&exp);
        if got != p.config_sha256 {
            return Err(Error::input(format!(
                "{}: the config of point {} was edited after the sweep resolved it (sha256 {} in {INDEX_FILE}, {} now); start a new sweep folder (--out) to change a point",
                path.display(),
                p.name,
                short(&p.config_sha256),
                short(&got)
            )));
        }
        Ok(())
    }

    /// Checks that the copy of the sweep file in the folder is the one the index comes from.
    pub fn check_sweep_copy(&self, index: &Index) -> Result<()> {
        let path = self.file(SWEEP_COPY);
        let bytes =
            srsv_envs::files::read_capped(&path, srsv_envs::files::MAX_INPUT_BYTES).map_err(|e| Error::io(&path, e))?;
        let got = sha256(&bytes);
        if got != index.file_sha256 {
            return Err(Error::input(format!(
                "{}: sha256 {} but {INDEX_FILE} says {}: the sweep folder was edited",
                path.display(),
                short(&got),
                short(&index.file_sha256)
            )));
        }
        Ok(())
    }

    /// Reads the index and checks it: it is input (a person may have edited it), so every
    /// name that becomes a path is one plain component, names are unique and hashes are hashes.
    pub fn read_index(&self) -> Result<Index> {
        let p = self.file(INDEX_FILE);
        let text = read_capped(&p, MAX_INDEX_BYTES)?;
        let index: Index = serde_json::from_str(&text).map_err(|e| Error::input(format!("{}: {e}", p.display())))?;
        index.check().map_err(|why| Error::input(format!("{}: {why}", p.display())))?;
        Ok(index)
    }

    /// Replaces the index atomically.
    pub fn write_index(&self, index: &Index) -> Result<()> {
        let json = serde_json::to_vec_pretty(index).expect("the index serialises");
        write_atomic(&self.file(INDEX_FILE), &json)
    }

    /// Runs `f` holding the index lock (blocking): every read-modify-write of the index goes
    /// through it, so a local runner, Slurm array tasks and a submission never lose each
    /// other's updates.
    pub fn with_index_lock<T>(&self, f: impl FnOnce() -> Result<T>) -> Result<T> {
        self.check_not_foreign()?;
        std::fs::create_dir_all(&self.path).map_err(|e| srsv_train::run_dir::user_path_error(&self.path, e))?;
        let path = self.file(INDEX_LOCK);
        let file = open_lock_file(&path)?;
        file.lock().map_err(|e| Error::io(&path, e))?;
        let out = f();
        let _ = file.unlock();
        out
    }

    /// Applies `f` to point `name`'s entry of the index on disk, under the index lock; returns
    /// the updated index.
    pub fn update_point(&self, name: &str, f: impl FnOnce(&mut PointEntry)) -> Result<Index> {
        self.with_index_lock(|| {
            let mut index = self.read_index()?;
            let entry = index
                .points
                .iter_mut()
                .find(|p| p.point.name == name)
                .ok_or_else(|| Error::input(format!("{}: the sweep has no point {name}", self.path.display())))?;
            f(entry);
            self.write_index(&index)?;
            Ok(index)
        })
    }

    /// Refuses a folder that exists with files a sweep did not write (no index yet, and
    /// anything besides the locks, the sweep file's copy and the three subfolders a sweep
    /// creates first): a sweep never moves into someone else's folder.
    fn check_not_foreign(&self) -> Result<()> {
        if self.file(INDEX_FILE).is_file() {
            return Ok(());
        }
        let Ok(entries) = std::fs::read_dir(&self.path) else { return Ok(()) };
        // And the temporary files of the sweep file's copy and the index, which a kill during
        // the first `prepare` can leave.
        let tmp = |f: &str| srsv_train::run_dir::tmp_sibling(Path::new(f)).to_string_lossy().into_owned();
        let (copy_tmp, index_tmp) = (tmp(SWEEP_COPY), tmp(INDEX_FILE));
        let ours = [SWEEP_LOCK, INDEX_LOCK, SWEEP_COPY, "configs", "runs", "logs", &copy_tmp, &index_tmp];
        for e in entries.flatten() {
            let name = e.file_name();
            if !name.to_str().is_some_and(|n| ours.contains(&n)) {
                return Err(Error::input(format!(
                    "{}: not a sweep folder (it holds {:?} and no {INDEX_FILE}); give a new or empty folder",
                    self.path.display(),
                    name
                )));
            }
        }
        Ok(())
    }

    /// Takes the folder's lock: one sweep runner per folder.
    pub fn lock(&self) -> Result<std::fs::File> {
        self.check_not_foreign()?;
        std::fs::create_dir_all(&self.path).map_err(|e| srsv_train::run_dir::user_path_error(&self.path, e))?;
        let path = self.file(SWEEP_LOCK);
        let file = open_lock_file(&path)?;
        match file.try_lock() {
            Ok(()) => Ok(file),
            Err(std::fs::TryLockError::WouldBlock) => {
                Err(Error::input(format!("{}: another srsv sweep is running in this folder", self.path.display())))
            }
            Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, e)),
        }
    }

    /// Is a sweep runner holding the folder's lock now?
    pub fn is_locked(&self) -> bool {
        let Ok(file) = std::fs::OpenOptions::new().write(true).open(self.file(SWEEP_LOCK)) else { return false };
        matches!(file.try_lock(), Err(std::fs::TryLockError::WouldBlock))
    }

    /// Creates the folder for `sweep`, or checks that the existing one holds the same sweep:
    /// a sweep file with new points is refused unless `extend`, an existing point whose
    /// resolved config changed always (an edit that changes no point, such as a move that
    /// rewrites the base config's relative path, is taken: the folder records the new file). Returns the
    /// index to run, with points left `running` by a runner that is gone marked interrupted.
    pub fn prepare(&self, sweep: &Sweep, extend: bool) -> Result<Index> {
        self.with_index_lock(|| self.prepare_locked(sweep, extend))
    }

    fn prepare_locked(&self, sweep: &Sweep, extend: bool) -> Result<Index> {
        let fresh = || Index {
            version: 1,
            name: sweep.name.clone(),
            file_sha256: sweep.file_sha256.clone(),
            eval: sweep.eval.clone(),
            points: sweep.points.iter().map(|(p, e)| entry(p, e)).collect(),
        };
        let mut index = if self.file(INDEX_FILE).is_file() {
            let mut old = self.read_index()?;
            let where_ = self.path.display();
            for (p, _) in &sweep.points {
                if let Some(o) = old.points.iter().find(|o| o.point.name == p.name)
                    && o.point.config_sha256 != p.config_sha256
                {
                    return Err(Error::input(format!(
                        "{where_}: point {} resolves to another config than the one it ran with ({}): the sweep file or its base config was edited; start a new sweep folder (--out) to change a point",
                        p.name,
                        self.config(&p.name).display()
                    )));
                }
            }
            if let Some(gone) = old.points.iter().find(|o| !sweep.points.iter().any(|(p, _)| p.name == o.point.name)) {
                return Err(Error::input(format!(
                    "{where_}: the sweep file no longer has point {} (points are never removed from a sweep folder)",
                    gone.point.name
                )));
            }
            if old.eval != sweep.eval {
                return Err(Error::input(format!(
                    "{where_}: the sweep file's [eval] differs from the one the sweep ran with ({:?})",
                    old.eval
                )));
            }
            if old.file_sha256 != sweep.file_sha256 {
                let new: Vec<&str> = sweep
                    .points
                    .iter()
                    .filter(|(p, _)| !old.points.iter().any(|o| o.point.name == p.name))
                    .map(|(p, _)| p.name.as_str())
                    .collect();
                // Same points, same configs, same [eval] (a moved file, edited comments): the
                // sweep is the same, and the folder records the file it now comes from.
                if !extend && !new.is_empty() {
                    return Err(Error::input(format!(
                        "{where_}: the sweep file was edited since this sweep ran (sha256 {} -> {}); new points: {} (add --extend to run them)",
                        short(&old.file_sha256),
                        short(&sweep.file_sha256),
                        new.join(", ")
                    )));
                }
                for (p, e) in &sweep.points {
                    if !old.points.iter().any(|o| o.point.name == p.name) {
                        old.points.push(entry(p, e));
                    }
                }
                // Grid order of the new file.
                old.points.sort_by_key(|o| sweep.points.iter().position(|(p, _)| p.name == o.point.name));
                old.file_sha256 = sweep.file_sha256.clone();
            }
            old
        } else {
            fresh()
        };
        for dir in ["configs", "runs", "logs"] {
            let d = self.path.join(dir);
            std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
        }
        for (p, e) in &sweep.points {
            let path = self.config(&p.name);
            if !path.is_file() {
                write_atomic(&path, stored_config(e).as_bytes())?;
            }
        }
        // Points a Slurm task still runs keep their state.
        let live = crate::squeue::live_jobs();
        for o in &mut index.points {
            if o.state == PointState::Running && !o.slurm_job.as_ref().is_some_and(|j| live.contains(j)) {
                o.state = PointState::Interrupted;
                o.error = Some("the sweep runner stopped while it ran".into());
            }
        }
        write_atomic(&self.file(SWEEP_COPY), sweep.text.as_bytes())?;
        self.write_index(&index)?;
        Ok(index)
    }
}

/// What a point's run folder says about its progress.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunProgress {
    /// Completed epochs.
    pub epoch: usize,
    /// Env steps trained.
    pub env_steps: u64,
    /// Best selection evaluation: (epoch, value).
    pub best: Option<(usize, f64)>,
}

/// Reads the latest checkpoint's state of a run folder (all zero when it has none).
pub fn run_progress(run: &Path) -> RunProgress {
    #[derive(Deserialize)]
    struct State {
        epoch: usize,
        env_steps: u64,
        best: Option<(usize, f64)>,
    }
    let Ok(dir) = RunDir::existing(run) else { return RunProgress::default() };
    let Some(ck) = dir.checkpoint_path("latest") else { return RunProgress::default() };
    let Ok(text) = std::fs::read_to_string(ck.join(STATE_FILE)) else { return RunProgress::default() };
    match serde_json::from_str::<State>(&text) {
        Ok(s) => RunProgress { epoch: s.epoch, env_steps: s.env_steps, best: s.best },
        Err(_) => RunProgress::default(),
    }
}

/// One row of `srsv sweep status`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StatusRow {
    /// Point (run folder) name.
    pub name: String,
    /// Its group.
    pub group: String,
    /// Its state; `running` only while a runner holds the folder.
    pub state: PointState,
    /// Completed epochs.
    pub epoch: usize,
    /// Epochs it trains.
    pub epochs: usize,
    /// Env steps trained.
    pub env_steps: u64,
    /// Best selection evaluation: (epoch, value).
    pub best: Option<(usize, f64)>,
    /// Why it failed or stopped.
    pub error: Option<String>,
    /// Its Slurm array task and `squeue`'s state of it, while Slurm lists it.
    pub slurm: Option<String>,
}

/// The index with each point's progress read from its run folder. A point the index calls
/// running while no runner holds the folder is reported interrupted (its runner was killed).
pub fn status(dir: &SweepDir) -> Result<(Index, Vec<StatusRow>)> {
    let index = dir.read_index()?;
    let alive = dir.is_locked();
    let queued = crate::squeue::job_states();
    let rows = index
        .points
        .iter()
        .map(|p| {
            let prog = run_progress(&dir.run(&p.point.name));
            let slurm = p.slurm_job.as_ref().and_then(|j| queued.get(j).map(|s| format!("{j} {s}")));
            let gone = p.state == PointState::Running && !alive && slurm.is_none();
            StatusRow {
                name: p.point.name.clone(),
                group: p.point.group.clone(),
                state: if gone { PointState::Interrupted } else { p.state },
                epoch: prog.epoch,
                epochs: p.epochs,
                env_steps: prog.env_steps,
                best: prog.best,
                error: if gone { Some("its sweep runner is gone (killed?)".into()) } else { p.error.clone() },
                slurm,
            }
        })
        .collect();
    Ok((index, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every sweep folder archived under docs/results was hashed by an older srsv (f32 values
    /// widened in its configs): each point's stored config still hashes to its index entry, so
    /// those folders resume and extend unchanged.
    #[test]
    fn archived_sweep_folders_keep_their_config_hashes() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/results");
        fn indexes(dir: &Path, out: &mut Vec<PathBuf>) {
            for e in std::fs::read_dir(dir).unwrap().map(|e| e.unwrap()) {
                if e.file_type().unwrap().is_dir() {
                    if e.path().join(INDEX_FILE).is_file() {
                        out.push(e.path());
                    } else {
                        indexes(&e.path(), out);
                    }
                }
            }
        }
        let mut found = Vec::new();
        indexes(&docs, &mut found);
        assert!(found.len() >= 20, "{} archived sweep folders", found.len());
        let mut checked = 0;
        for path in &found {
            let dir = SweepDir::existing(path).unwrap();
            let index = dir.read_index().unwrap();
            for p in &index.points {
                if dir.config(&p.point.name).is_file() {
                    dir.check_stored_config(&p.point).unwrap();
                    checked += 1;
                }
            }
        }
        assert!(checked >= 40, "{checked} points checked");
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("srsv-sweep-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    const BASE: &str = "[env]\nname = \"dubins\"\nagents = 2\n[train]\nepochs = 3\nenvs = 2\nsteps = 4\n";

    #[test]
    fn points_times_axes_give_named_checked_experiments() {
        let d = tmp("grid");
        write(&d, "base.toml", BASE);
        let f = write(
            &d,
            "s.toml",
            "[sweep]\nconfig = \"base.toml\"\n[set]\n\"train.epochs\" = 2\n[[points]]\nlabel = \"srsv\"\n[[points]]\nlabel = \"mat\"\n\"model.value\" = \"mat\"\n[axes]\n\"env.agents\" = [2, 4]\n\"train.seed\" = [1, 2, 3]\n",
        );
        let s = Sweep::load(&f).unwrap();
        assert_eq!(s.name, "s");
        assert_eq!(s.points.len(), 12);
        let names: Vec<&str> = s.points.iter().map(|(p, _)| p.name.as_str()).collect();
        assert_eq!(
            &names[..4],
            ["srsv_agents-2_seed-1", "srsv_agents-2_seed-2", "srsv_agents-2_seed-3", "srsv_agents-4_seed-1"]
        );
        let (p, e) = &s.points[7];
        assert_eq!(p.name, "mat_agents-2_seed-2");
        assert_eq!(p.group, "mat_agents-2");
        assert_eq!(e.model.value, srsv_train::config::ValueMode::Mat);
        assert_eq!(e.train.epochs, 2);
        assert_eq!(e.train.seed, 2);
        assert_eq!(e.env.agents().unwrap(), 2);
        // Final evaluation defaults: 10x the config's episodes, seed 5000.
        assert_eq!(s.eval, FinalEval { agents: vec![], episodes: 100, seeds: 1, seed: DEFAULT_FINAL_SEED });
        // Same seed, different group -> different hashes; same resolved config -> same hash.
        assert_ne!(s.points[0].0.config_sha256, s.points[1].0.config_sha256);
    }

    #[test]
    fn bad_sweeps_name_the_file_point_and_key() {
        let d = tmp("bad");
        write(&d, "base.toml", BASE);
        let cases = [
            ("[axes]\n\"ppo.lr\" = [1e-3, -1.0]\n", "point lr--1.0: `ppo.lr` = -1"),
            ("[axes]\n\"ppo.lrr\" = [1e-3]\n", "unknown field `lrr`"),
            ("[axes]\n\"train.seed\" = 3\n", "`axes.train.seed`: expected a non-empty list"),
            ("[eval]\nseed = 1000\n", "`eval.seed` = 1000"),
            ("[sweep]\nconfig = \"nope.toml\"\n", "`sweep.config` = \"nope.toml\""),
            ("[[points]]\nlabel = \"a\"\n[[points]]\nlabel = \"a\"\n", "both named a"),
            ("[swep]\n", "unknown field `swep`"),
        ];
        for (k, (text, want)) in cases.iter().enumerate() {
            let full = if text.starts_with("[sweep]") {
                text.to_string()
            } else {
                format!("[sweep]\nconfig = \"base.toml\"\n{text}")
            };
            let f = write(&d, &format!("s{k}.toml"), &full);
            let err = Sweep::load(&f).unwrap_err().to_string();
            assert!(err.contains(&format!("s{k}.toml")) && err.contains(want), "case {k}: {err}");
        }
    }

    #[test]
    fn an_edited_sweep_is_refused_unless_it_changes_no_point_and_extend_only_adds_points() {
        let d = tmp("edit");
        write(&d, "base.toml", BASE);
        let f = write(&d, "s.toml", "[sweep]\nconfig = \"base.toml\"\n[axes]\n\"train.seed\" = [1, 2]\n");
        let dir = SweepDir::at(&d.join("out"));
        let idx = dir.prepare(&Sweep::load(&f).unwrap(), false).unwrap();
        assert_eq!(idx.points.len(), 2);
        assert!(dir.config("seed-1").is_file());
        // Re-running the same file: same index.
        assert_eq!(dir.prepare(&Sweep::load(&f).unwrap(), false).unwrap(), idx);
        // A new seed needs --extend.
        write(&d, "s.toml", "[sweep]\nconfig = \"base.toml\"\n[axes]\n\"train.seed\" = [1, 2, 3]\n");
        let err = dir.prepare(&Sweep::load(&f).unwrap(), false).unwrap_err().to_string();
        assert!(err.contains("edited") && err.contains("new points: seed-3") && err.contains("--extend"), "{err}");
        let ext = dir.prepare(&Sweep::load(&f).unwrap(), true).unwrap();
        assert_eq!(
            ext.points.iter().map(|p| p.point.name.as_str()).collect::<Vec<_>>(),
            ["seed-1", "seed-2", "seed-3"]
        );
        // An edit that changes no point (a comment) is taken, and the index records the file.
        write(&d, "s.toml", "# seeds\n[sweep]\nconfig = \"base.toml\"\n[axes]\n\"train.seed\" = [1, 2, 3]\n");
        let commented = Sweep::load(&f).unwrap();
        let same = dir.prepare(&commented, false).unwrap();
        assert_eq!(same.file_sha256, commented.file_sha256);
        assert_eq!(same.points, ext.points);
        // A changed point is refused even with --extend; so is a removed one.
        write(
            &d,
            "s.toml",
            "[sweep]\nconfig = \"base.toml\"\n[set]\n\"ppo.lr\" = 1e-3\n[axes]\n\"train.seed\" = [1, 2, 3]\n",
        );
        let err = dir.prepare(&Sweep::load(&f).unwrap(), true).unwrap_err().to_string();
        assert!(err.contains("point seed-1 resolves to another config"), "{err}");
        write(&d, "s.toml", "[sweep]\nconfig = \"base.toml\"\n[axes]\n\"train.seed\" = [1, 2]\n");
        let err = dir.prepare(&Sweep::load(&f).unwrap(), true).unwrap_err().to_string();
        assert!(err.contains("no longer has point seed-3"), "{err}");
        // A point left running by a runner that is gone is interrupted.
        let mut i = dir.read_index().unwrap();
        i.points[0].state = PointState::Running;
        dir.write_index(&i).unwrap();
        write(&d, "s.toml", "[sweep]\nconfig = \"base.toml\"\n[axes]\n\"train.seed\" = [1, 2, 3]\n");
        let again = dir.prepare(&Sweep::load(&f).unwrap(), false).unwrap();
        assert_eq!(again.points[0].state, PointState::Interrupted);
    }
}
