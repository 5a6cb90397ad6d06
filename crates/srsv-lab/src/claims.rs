//! The paper as data: a claim file names one table or figure's sweeps per budget, what each
//! run is measured by (the step to a threshold, a window mean, a final evaluation) and the
//! paper's claims about it, each a list of comparisons between groups (`"srsv >= mat"`) or a
//! gap that grows with the population. `srsv paper run|report NAME` reads it
//! (`configs/paper/NAME.toml`); `verdicts` decides the claims over seeds.
//!
//! ```toml
//! title = "SrSv, SrSv w/o pi and MAT on 3m"
//! [budgets.laptop]
//! sweeps = ["../sweeps/smac3m_claims_mat.toml"]   # relative to this file
//! summary = "3m, 60 epochs of 3,200 env steps (0.19 M), 12 seeds"
//! [measures]
//! metric = "win_rate"          # default: the env's selection metric
//! thresholds = [0.5, 0.75]     # the SRT table's thresholds
//! window = 0.2                 # the window mean: the last 20% of training's evaluations
//! [[claims]]
//! id = "wo-pi-between"
//! paper = "the paper's own words"
//! measure = "srt"              # srt (with threshold), window (last `window` of training, or
//!                              # window_epochs = [N, w]: epochs N-w..N+w), area (under the
//!                              # evaluation curve), final (with agents), checkpoint (an
//!                              # [evaluate]'s), instability
//! threshold = 0.5
//! compare = ["srsv > srsv-wo-pi", "srsv-wo-pi > mat"]
//! # metric = "dead_ratio"     # a claim's own metric, with
//! # lower_is_better = true
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use srsv_envs::error::quote_short;
use srsv_train::config::toml_error;
use srsv_train::error::{ConfigError, Error, Result};

use crate::seed_stats::Relation;

/// Default margin of `A >= B` (the difference's interval above -0.05).
pub const AT_LEAST_MARGIN: f64 = 0.05;
/// Default margin of `A >> B` (the difference's interval above +0.10).
pub const MUCH_GREATER_MARGIN: f64 = 0.10;
/// Default half-width of `~`'s band (the cross-check's: learns like the original within ±0.10).
pub const WITHIN_MARGIN: f64 = 0.10;
/// Default window of the window mean: the last 20% of training.
pub const WINDOW: f64 = 0.2;

/// What one run is measured by: one number per seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Measure {
    /// Env steps at the first periodic greedy evaluation at or above `threshold` (SRT); a run
    /// that never reaches it is censored at its budget. Lower is better.
    Srt {
        /// The metric's threshold.
        threshold: f64,
    },
    /// The normalised area under the periodic evaluations' curve over the run's budget: linear
    /// between evaluations, held at the first (last) value before (after) them, integrated over
    /// `[0, budget]` env steps and divided by the budget. Unlike a window mean it does not depend
    /// on where the evaluations fall, so runs evaluated on different schedules (another code's
    /// runs) compare on the same footing.
    Area,
    /// Mean of the periodic evaluations in the last `fraction` of training (by env steps).
    Window {
        /// Fraction of the run's env steps, from its end.
        fraction: f64,
    },
    /// Mean of the periodic evaluations at epochs `epoch - half ..= epoch + half` (a window
    /// around one point of training, where a table reads "after N epochs" off a curve that
    /// oscillates).
    WindowAt {
        /// The centre epoch.
        epoch: usize,
        /// Epochs either side.
        half: usize,
    },
    /// The final evaluation of the run's `best` checkpoint at `agents` (none: the first
    /// population evaluated, the training one).
    Final {
        /// Evaluation population.
        agents: Option<usize>,
    },
    /// The cached evaluation of checkpoint `at` at `agents` (none: the first population), as
    /// the file's `[evaluate]` settings wrote it (`srsv eval --sweep DIR --checkpoint NAME`).
    Checkpoint {
        /// Evaluation population.
        agents: Option<usize>,
        /// Which checkpoint.
        at: Ckpt,
    },
    /// The largest drop of the greedy curve below its running peak. Lower is better.
    Instability,
}

/// A checkpoint of every run: `latest`, `best` or `epoch-N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ckpt {
    /// The last epoch's.
    Latest,
    /// The selection's best.
    Best,
    /// A numbered copy (`train.checkpoint_every`).
    Epoch(usize),
}

impl Ckpt {
    /// Parses `latest`, `best` or `epoch-N`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "latest" => Some(Ckpt::Latest),
            "best" => Some(Ckpt::Best),
            _ => s.strip_prefix("epoch-")?.parse().ok().map(Ckpt::Epoch),
        }
    }

    /// Its folder under `checkpoints/` (and its cache's file stem under `evals/`).
    pub fn folder(self) -> String {
        match self {
            Ckpt::Latest => "latest".into(),
            Ckpt::Best => "best".into(),
            Ckpt::Epoch(n) => format!("epoch-{n:04}"),
        }
    }

    /// As written: `latest`, `best`, `epoch-N`.
    pub fn name(self) -> String {
        match self {
            Ckpt::Epoch(n) => format!("epoch-{n}"),
            other => other.folder(),
        }
    }
}

/// `[evaluate]`: the evaluation of one checkpoint of every run that `srsv paper run` adds
/// after training (cached in each run folder), for `measure = "checkpoint"`.
#[derive(Clone, Debug, PartialEq)]
pub struct EvaluateSpec {
    /// Which checkpoint.
    pub checkpoint: Ckpt,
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

impl Measure {
    /// Is a smaller value better?
    pub fn lower_is_better(self, metric_lower: bool) -> bool {
        match self {
            Measure::Srt { .. } | Measure::Instability => true,
            Measure::Area
            | Measure::Window { .. }
            | Measure::WindowAt { .. }
            | Measure::Final { .. }
            | Measure::Checkpoint { .. } => metric_lower,
        }
    }

    /// A short name, also the `column` of the tidy CSVs: `srt@0.5`, `window@0.2`,
    /// `final@1024`, `final`, `instability`.
    pub fn key(self) -> String {
        match self {
            Measure::Srt { threshold } => format!("srt@{threshold}"),
            Measure::Area => "area".into(),
            Measure::Window { fraction } => format!("window@{fraction}"),
            Measure::WindowAt { epoch, half } => format!("epoch@{epoch}+-{half}"),
            Measure::Final { agents: Some(n) } => format!("final@{n}"),
            Measure::Final { agents: None } => "final".into(),
            Measure::Checkpoint { agents: Some(n), at } => format!("{}@{n}", at.name()),
            Measure::Checkpoint { agents: None, at } => at.name(),
            Measure::Instability => "instability".into(),
        }
    }

    /// What it is, in words.
    pub fn describe(self, metric: &str) -> String {
        match self {
            Measure::Srt { threshold } => format!("env steps to {metric} >= {threshold} (SRT)"),
            Measure::Area => format!("{metric}, normalised area under the evaluation curve over the budget"),
            Measure::WindowAt { epoch, half } => {
                format!("{metric}, mean of the evaluations at epochs {}-{}", epoch.saturating_sub(half), epoch + half)
            }
            Measure::Window { fraction } => {
                format!("{metric}, mean of the evaluations in the last {:.0}% of training", fraction * 100.0)
            }
            Measure::Final { agents: Some(n) } => format!("{metric} of the best checkpoint at {n} agents"),
            Measure::Final { agents: None } => format!("{metric} of the best checkpoint"),
            Measure::Checkpoint { agents: Some(n), at } => {
                format!("{metric} of checkpoint {} at {n} agents", at.name())
            }
            Measure::Checkpoint { agents: None, at } => format!("{metric} of checkpoint {}", at.name()),
            Measure::Instability => format!("{metric}'s largest drop below its running peak"),
        }
    }
}

/// One comparison of a claim: `a RELATION b`.
#[derive(Clone, Debug, PartialEq)]
pub struct Compare {
    /// Left group.
    pub a: String,
    /// The relation, with its margin.
    pub relation: Relation,
    /// Right group.
    pub b: String,
}

impl std::fmt::Display for Compare {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} {}", self.a, self.relation.symbol(), self.b)
    }
}

/// What a claim says.
#[derive(Clone, Debug, PartialEq)]
pub enum ClaimKind {
    /// Every comparison holds ("better" in the measure's direction).
    All(Vec<Compare>),
    /// `a`'s lead over `b` is larger at `to` agents than at `from` (the interval of
    /// gap(to) - gap(from) above 0), on the final evaluations or a checkpoint's.
    GapGrows {
        /// The group ahead.
        a: String,
        /// The group behind.
        b: String,
        /// Smaller population.
        from: usize,
        /// Larger population.
        to: usize,
    },
}

/// One claim of the paper.
#[derive(Clone, Debug, PartialEq)]
pub struct Claim {
    /// A short name (one path component).
    pub id: String,
    /// The paper's words.
    pub paper: String,
    /// The paper's evidence for it (seeds, budget, numbers), as the paper gives them.
    pub evidence: Option<String>,
    /// What each run is measured by.
    pub measure: Measure,
    /// What is claimed.
    pub kind: ClaimKind,
    /// A note printed with the verdict.
    pub note: Option<String>,
    /// The metric, when not the file's (`measures.metric`).
    pub metric: Option<String>,
    /// A smaller value of `metric` is better (with `metric`).
    pub lower_is_better: Option<bool>,
    /// `compare` on each seed's difference (`paired = true`: the groups have the same seeds,
    /// seed s of each the same training or the same env seeds), the seeds resampled in pairs.
    pub paired: bool,
}

/// One budget's sweeps.
#[derive(Clone, Debug, PartialEq)]
pub struct Budget {
    /// Sweep files, resolved against the claim file's folder.
    pub sweeps: Vec<PathBuf>,
    /// The budget in words.
    pub summary: String,
    /// The checkpoint evaluations `srsv paper run` adds after training (the budget's own
    /// `evaluate`, else the file's).
    pub evaluate: Vec<EvaluateSpec>,
    /// Groups of runs made outside srsv (`external = { GROUP = "FOLDER" }`, resolved against
    /// the claim file's folder): every subfolder of FOLDER with a `config.toml` and an
    /// `eval.jsonl` is one run (`scripts/xcheck/run_original.py --out` writes them from the
    /// original MAT's and MAPPO's logs), in name order.
    pub external: Vec<(String, PathBuf)>,
}

/// A claim file.
#[derive(Clone, Debug, PartialEq)]
pub struct ClaimFile {
    /// Its name (the file stem).
    pub name: String,
    /// Where it was read.
    pub path: PathBuf,
    /// The table or figure.
    pub title: String,
    /// A paragraph under the title.
    pub about: Option<String>,
    /// Budgets by name (`laptop`, `paper`).
    pub budgets: BTreeMap<String, Budget>,
    /// The metric (none: the env's selection metric).
    pub metric: Option<String>,
    /// A smaller metric is better.
    pub lower_is_better: bool,
    /// The SRT table's thresholds.
    pub thresholds: Vec<f64>,
    /// The window of the window-mean table.
    pub window: f64,
    /// Populations of the final-evaluation table (empty: every one evaluated).
    pub populations: Vec<usize>,
    /// The claims.
    pub claims: Vec<Claim>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBudget {
    sweeps: Vec<PathBuf>,
    summary: String,
    evaluate: Option<OneOrMany>,
    #[serde(default)]
    external: BTreeMap<String, PathBuf>,
}

/// `[evaluate]` or `[[evaluate]]`.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(RawEvaluate),
    Many(Vec<RawEvaluate>),
}

impl OneOrMany {
    fn into_vec(self) -> Vec<RawEvaluate> {
        match self {
            OneOrMany::One(e) => vec![e],
            OneOrMany::Many(v) => v,
        }
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct RawMeasures {
    metric: Option<String>,
    lower_is_better: bool,
    thresholds: Option<Vec<f64>>,
    window: Option<f64>,
    populations: Vec<usize>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvaluate {
    checkpoint: String,
    agents: Vec<usize>,
    #[serde(default = "ten")]
    episodes: usize,
    #[serde(default)]
    seed: u64,
    #[serde(default = "one")]
    seeds: usize,
    #[serde(default = "yes")]
    greedy: bool,
}

fn ten() -> usize {
    10
}
fn one() -> usize {
    1
}
fn yes() -> bool {
    true
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGap {
    a: String,
    b: String,
    from: usize,
    to: usize,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClaim {
    id: String,
    paper: String,
    evidence: Option<String>,
    measure: String,
    threshold: Option<f64>,
    window: Option<f64>,
    window_epochs: Option<[usize; 2]>,
    agents: Option<usize>,
    checkpoint: Option<String>,
    compare: Option<Vec<String>>,
    gap_grows: Option<RawGap>,
    margin: Option<f64>,
    #[serde(default)]
    paired: bool,
    note: Option<String>,
    metric: Option<String>,
    lower_is_better: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    title: String,
    about: Option<String>,
    budgets: BTreeMap<String, RawBudget>,
    #[serde(default)]
    measures: RawMeasures,
    evaluate: Option<OneOrMany>,
    claims: Vec<RawClaim>,
}

/// Parses `"a >= b"`, `"a > b"`, `"a >> b"` or `"a ~ b"` (the margin of `>=`, `>>` and `~`
/// from `margin` or the defaults).
pub fn parse_compare(s: &str, margin: Option<f64>) -> std::result::Result<Compare, String> {
    let parts: Vec<&str> = s.split_whitespace().collect();
    let [a, rel, b] = parts[..] else {
        return Err("expected `GROUP RELATION GROUP`, e.g. \"srsv >= mat\"".into());
    };
    let relation = match rel {
        ">=" => Relation::AtLeast(margin.unwrap_or(AT_LEAST_MARGIN)),
        ">" if margin.is_some() => return Err("`>` has no margin (use `>=` or `>>`)".into()),
        ">" => Relation::Greater,
        ">>" => Relation::MuchGreater(margin.unwrap_or(MUCH_GREATER_MARGIN)),
        "~" => Relation::Within(margin.unwrap_or(WITHIN_MARGIN)),
        other => return Err(format!("relation {:?}: expected >=, >, >> or ~", quote_short(other))),
    };
    if a == b {
        return Err(format!("compares {a} with itself"));
    }
    Ok(Compare { a: a.to_string(), relation, b: b.to_string() })
}

impl ClaimFile {
    /// Finds `name`: a path (with a `/` or ending `.toml`), or `configs/paper/NAME.toml`.
    pub fn resolve(name: &str) -> PathBuf {
        if name.contains('/') || name.ends_with(".toml") {
            PathBuf::from(name)
        } else {
            Path::new("configs").join("paper").join(format!("{name}.toml"))
        }
    }

    /// Reads and checks a claim file; every error is one line naming the file and the key.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = srsv_envs::files::read_capped(path, srsv_envs::files::MAX_INPUT_BYTES)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let file = path.display().to_string();
        let raw: Raw = toml::from_str(&text).map_err(|e| toml_error(&file, &text, &e))?;
        let bad = |what: String| Error::Config(ConfigError::Other(format!("{file}: {what}")));
        let name = path.file_stem().map_or("claims".into(), |s| s.to_string_lossy().into_owned());
        srsv_train::run_dir::check_component(&name).map_err(|why| bad(format!("the file name: {why}")))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut raw_budgets = Vec::new();
        if raw.budgets.is_empty() {
            return Err(bad("`budgets`: give at least one budget (`[budgets.laptop]`)".into()));
        }
        for (b, rb) in raw.budgets {
            srsv_train::run_dir::check_component(&b)
                .map_err(|why| bad(format!("`budgets.{}`: {why}", quote_short(&b))))?;
            if rb.sweeps.is_empty() {
                return Err(bad(format!("`budgets.{b}.sweeps`: no sweep file")));
            }
            let sweeps: Vec<PathBuf> = rb.sweeps.iter().map(|s| dir.join(s)).collect();
            for (s, p) in rb.sweeps.iter().zip(&sweeps) {
                if !p.is_file() {
                    return Err(bad(format!(
                        "`budgets.{b}.sweeps`: {:?}: no such file ({})",
                        s.display(),
                        p.display()
                    )));
                }
            }
            let mut stems: Vec<String> =
                sweeps.iter().map(|p| p.file_stem().unwrap_or_default().to_string_lossy().into_owned()).collect();
            // Each stem names the sweep's folder under `--sweeps`: one plain path component.
            for (s, stem) in rb.sweeps.iter().zip(&stems) {
                srsv_train::run_dir::check_component(stem).map_err(|why| {
                    bad(format!("`budgets.{b}.sweeps`: {:?}: its file name names a folder: {why}", s.display()))
                })?;
            }
            stems.sort();
            if let Some(w) = stems.windows(2).find(|w| w[0] == w[1]) {
                return Err(bad(format!("`budgets.{b}.sweeps`: two sweep files named {}", w[0])));
            }
            for g in rb.external.keys() {
                srsv_train::run_dir::check_component(g)
                    .map_err(|why| bad(format!("`budgets.{b}.external.{}`: {why}", quote_short(g))))?;
            }
            let external = rb.external.into_iter().map(|(g, f)| (g, dir.join(f))).collect();
            raw_budgets.push((b, RawBudget { sweeps, summary: rb.summary, evaluate: rb.evaluate, external }));
        }
        let m = raw.measures;
        let thresholds = m.thresholds.unwrap_or_else(|| vec![0.25, 0.5, 0.75, 1.0]);
        if let Some(x) = thresholds.iter().find(|x| !x.is_finite()) {
            return Err(bad(format!("`measures.thresholds`: {x} is not a number")));
        }
        let window = m.window.unwrap_or(WINDOW);
        let check_window = |w: f64, key: &str| {
            if w > 0.0 && w <= 1.0 { Ok(w) } else { Err(bad(format!("`{key}` = {w}: expected a fraction in (0, 1]"))) }
        };
        let window = check_window(window, "measures.window")?;
        let evaluations = |raw: Option<OneOrMany>, key: &str| -> Result<Vec<EvaluateSpec>> {
            let mut out: Vec<EvaluateSpec> = Vec::new();
            for e in raw.map(OneOrMany::into_vec).unwrap_or_default() {
                let Some(checkpoint) = Ckpt::parse(&e.checkpoint) else {
                    return Err(bad(format!(
                        "`{key}.checkpoint` = {:?}: expected latest, best or epoch-N",
                        quote_short(&e.checkpoint)
                    )));
                };
                if e.agents.is_empty() || e.agents.contains(&0) {
                    return Err(bad(format!("`{key}.agents`: give populations of at least one agent")));
                }
                if e.episodes == 0 || e.seeds == 0 {
                    return Err(bad(format!("`{key}`: `episodes` and `seeds` must be at least 1")));
                }
                if out.iter().any(|o| o.checkpoint == checkpoint) {
                    return Err(bad(format!("`{key}`: checkpoint {} evaluated twice", checkpoint.name())));
                }
                out.push(EvaluateSpec {
                    checkpoint,
                    agents: e.agents,
                    episodes: e.episodes,
                    seed: e.seed,
                    seeds: e.seeds,
                    greedy: e.greedy,
                });
            }
            Ok(out)
        };
        let default_evaluate = evaluations(raw.evaluate, "evaluate")?;
        let mut budgets = BTreeMap::new();
        for (b, rb) in raw_budgets {
            let own = evaluations(rb.evaluate, &format!("budgets.{b}.evaluate"))?;
            let evaluate = if own.is_empty() { default_evaluate.clone() } else { own };
            let external = rb.external.into_iter().collect();
            budgets.insert(b, Budget { sweeps: rb.sweeps, summary: rb.summary, evaluate, external });
        }
        let every: Vec<&EvaluateSpec> = budgets.values().flat_map(|b: &Budget| b.evaluate.iter()).collect();
        if raw.claims.is_empty() {
            return Err(bad("`claims`: no claim".into()));
        }
        let mut claims = Vec::new();
        for (k, c) in raw.claims.into_iter().enumerate() {
            let at = format!("claims[{k}] ({})", quote_short(&c.id));
            srsv_train::run_dir::check_component(&c.id).map_err(|why| bad(format!("{at}: `id`: {why}")))?;
            if claims.iter().any(|d: &Claim| d.id == c.id) {
                return Err(bad(format!("{at}: `id` used twice")));
            }
            let measure = match c.measure.as_str() {
                "srt" => {
                    let Some(threshold) = c.threshold.filter(|t| t.is_finite()) else {
                        return Err(bad(format!("{at}: `measure` = \"srt\" needs a `threshold`")));
                    };
                    Measure::Srt { threshold }
                }
                "window" => match c.window_epochs {
                    Some([epoch, half]) if c.window.is_none() => Measure::WindowAt { epoch, half },
                    Some(_) => return Err(bad(format!("{at}: give `window` or `window_epochs`, not both"))),
                    None => Measure::Window { fraction: check_window(c.window.unwrap_or(window), "window")? },
                },
                "area" => Measure::Area,
                "final" => Measure::Final { agents: c.agents },
                "instability" => Measure::Instability,
                "checkpoint" => {
                    let named = match &c.checkpoint {
                        Some(n) => Some(Ckpt::parse(n).ok_or_else(|| {
                            bad(format!("{at}: `checkpoint` = {:?}: expected latest, best or epoch-N", quote_short(n)))
                        })?),
                        None => None,
                    };
                    let mut kinds: Vec<Ckpt> = every.iter().map(|e| e.checkpoint).collect();
                    kinds.dedup();
                    let ck = match (named, kinds.as_slice()) {
                        (_, []) => {
                            return Err(bad(format!("{at}: `measure` = \"checkpoint\" needs an `[evaluate]`")));
                        }
                        (Some(n), _) if kinds.contains(&n) => n,
                        (Some(n), _) => {
                            return Err(bad(format!(
                                "{at}: `checkpoint` = {:?}: no `[evaluate]` evaluates it",
                                n.name()
                            )));
                        }
                        (None, [one]) => *one,
                        (None, _) => {
                            return Err(bad(format!("{at}: `checkpoint`: say which evaluated checkpoint")));
                        }
                    };
                    if let Some(n) =
                        c.agents.filter(|n| !every.iter().any(|e| e.checkpoint == ck && e.agents.contains(n)))
                    {
                        return Err(bad(format!("{at}: `agents` = {n}: no `[evaluate]` of {} has it", ck.name())));
                    }
                    Measure::Checkpoint { agents: c.agents, at: ck }
                }
                other => {
                    return Err(bad(format!(
                        "{at}: `measure` = {:?}: expected srt, window, area, final, checkpoint or instability",
                        quote_short(other)
                    )));
                }
            };
            let unused = |key: &str, set: bool| {
                if set { Err(bad(format!("{at}: `{key}` does not apply to measure {:?}", c.measure))) } else { Ok(()) }
            };
            unused("threshold", c.threshold.is_some() && !matches!(measure, Measure::Srt { .. }))?;
            unused("window", c.window.is_some() && !matches!(measure, Measure::Window { .. }))?;
            unused("window_epochs", c.window_epochs.is_some() && !matches!(measure, Measure::WindowAt { .. }))?;
            unused(
                "agents",
                c.agents.is_some() && !matches!(measure, Measure::Final { .. } | Measure::Checkpoint { .. }),
            )?;
            unused("checkpoint", c.checkpoint.is_some() && !matches!(measure, Measure::Checkpoint { .. }))?;
            if let Some(m) = c.margin.filter(|m| !(m.is_finite() && *m >= 0.0)) {
                return Err(bad(format!("{at}: `margin` = {m}: expected a number >= 0")));
            }
            let kind = match (c.compare, c.gap_grows) {
                (Some(list), None) if !list.is_empty() => {
                    let parsed: std::result::Result<Vec<Compare>, String> =
                        list.iter().map(|s| parse_compare(s, c.margin)).collect();
                    ClaimKind::All(parsed.map_err(|why| bad(format!("{at}: `compare`: {why}")))?)
                }
                (None, Some(g)) => {
                    if !matches!(measure, Measure::Final { agents: None } | Measure::Checkpoint { agents: None, .. }) {
                        return Err(bad(format!(
                            "{at}: `gap_grows` needs measure = \"final\" or \"checkpoint\" without `agents`"
                        )));
                    }
                    if g.from >= g.to || g.a == g.b {
                        return Err(bad(format!("{at}: `gap_grows`: expected two groups and from < to")));
                    }
                    if c.margin.is_some() || c.paired {
                        return Err(bad(format!("{at}: `margin` and `paired` do not apply to `gap_grows`")));
                    }
                    ClaimKind::GapGrows { a: g.a, b: g.b, from: g.from, to: g.to }
                }
                _ => return Err(bad(format!("{at}: give either `compare` (a list) or `gap_grows`"))),
            };
            if c.lower_is_better.is_some() && c.metric.is_none() {
                return Err(bad(format!("{at}: `lower_is_better` needs the claim's own `metric`")));
            }
            claims.push(Claim {
                id: c.id,
                paper: c.paper,
                evidence: c.evidence,
                measure,
                kind,
                note: c.note,
                metric: c.metric,
                lower_is_better: c.lower_is_better,
                paired: c.paired,
            });
        }
        Ok(ClaimFile {
            name,
            path: path.to_path_buf(),
            title: raw.title,
            about: raw.about,
            budgets,
            metric: m.metric,
            lower_is_better: m.lower_is_better,
            thresholds,
            window,
            populations: m.populations,
            claims,
        })
    }

    /// The budget `name`, or an error listing the file's budgets.
    pub fn budget(&self, name: &str) -> Result<&Budget> {
        self.budgets.get(name).ok_or_else(|| {
            let names: Vec<&str> = self.budgets.keys().map(String::as_str).collect();
            Error::input(format!(
                "{}: no budget {:?} (budgets: {})",
                self.path.display(),
                quote_short(name),
                names.join(", ")
            ))
        })
    }

    /// Every group a claim names, in order of first mention.
    pub fn groups_named(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for c in &self.claims {
            let names: Vec<&str> = match &c.kind {
                ClaimKind::All(list) => list.iter().flat_map(|p| [p.a.as_str(), p.b.as_str()]).collect(),
                ClaimKind::GapGrows { a, b, .. } => vec![a, b],
            };
            for n in names {
                if !out.contains(&n) {
                    out.push(n);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("srsv-claims-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const GOOD: &str = r#"
title = "t"
[budgets.laptop]
sweeps = ["s.toml"]
summary = "short"
[measures]
thresholds = [0.5, 1]
[[claims]]
id = "between"
paper = "w/o pi lies between"
measure = "srt"
threshold = 0.5
compare = ["srsv > wo", "wo > mat"]
[[claims]]
id = "grows"
paper = "the gap grows"
measure = "final"
gap_grows = { a = "srsv", b = "mat", from = 8, to = 1024 }
[[claims]]
id = "ge"
paper = "at least"
measure = "window"
margin = 0.02
compare = ["srsv >= mat", "mat >> mappo"]
"#;

    #[test]
    fn a_claim_file_reads_into_measures_and_comparisons() {
        let dir = scratch("read");
        write(&dir, "s.toml", "");
        let f = ClaimFile::load(&write(&dir, "c.toml", GOOD)).unwrap();
        assert_eq!(f.name, "c");
        assert_eq!(f.thresholds, vec![0.5, 1.0]);
        assert_eq!(f.window, WINDOW);
        assert_eq!(f.claims[0].measure, Measure::Srt { threshold: 0.5 });
        let ClaimKind::All(cmp) = &f.claims[0].kind else { panic!() };
        assert_eq!(cmp[1], Compare { a: "wo".into(), relation: Relation::Greater, b: "mat".into() });
        assert!(matches!(f.claims[1].kind, ClaimKind::GapGrows { from: 8, to: 1024, .. }));
        let ClaimKind::All(cmp) = &f.claims[2].kind else { panic!() };
        assert_eq!(cmp[0].relation, Relation::AtLeast(0.02));
        assert_eq!(cmp[1].relation, Relation::MuchGreater(0.02));
        assert!(!f.claims[2].paired, "unpaired unless asked");
        let p =
            ClaimFile::load(&write(&dir, "p.toml", &GOOD.replacen("margin = 0.02", "margin = 0.02\npaired = true", 1)))
                .unwrap();
        assert!(p.claims[2].paired);
        assert_eq!(parse_compare("ours ~ original", None).unwrap().relation, Relation::Within(WITHIN_MARGIN));
        assert_eq!(parse_compare("ours ~ original", Some(0.2)).unwrap().relation, Relation::Within(0.2));
        assert_eq!(f.groups_named(), vec!["srsv", "wo", "mat", "mappo"]);
        assert!(f.budget("paper").unwrap_err().to_string().contains("no budget \"paper\" (budgets: laptop)"));
    }

    #[test]
    fn each_budget_evaluates_its_own_checkpoints_or_the_files() {
        let dir = scratch("evaluate");
        write(&dir, "s.toml", "");
        let text = r#"
title = "t"
[evaluate]
checkpoint = "latest"
agents = [8]
[budgets.laptop]
sweeps = ["s.toml"]
summary = "short"
[budgets.paper]
sweeps = ["s.toml"]
summary = "long"
[[budgets.paper.evaluate]]
checkpoint = "epoch-100"
agents = [8, 1024]
[[budgets.paper.evaluate]]
checkpoint = "epoch-300"
agents = [8, 1024]
episodes = 20
[[claims]]
id = "late"
paper = "p"
measure = "checkpoint"
checkpoint = "epoch-300"
agents = 1024
compare = ["a >= b"]
"#;
        let f = ClaimFile::load(&write(&dir, "e.toml", text)).unwrap();
        let laptop = &f.budget("laptop").unwrap().evaluate;
        assert_eq!(
            (laptop.len(), laptop[0].checkpoint, laptop[0].episodes, laptop[0].greedy),
            (1, Ckpt::Latest, 10, true)
        );
        let paper = &f.budget("paper").unwrap().evaluate;
        assert_eq!(paper.iter().map(|e| e.checkpoint.folder()).collect::<Vec<_>>(), ["epoch-0100", "epoch-0300"]);
        assert_eq!(paper[1].episodes, 20);
        assert_eq!(f.claims[0].measure, Measure::Checkpoint { agents: Some(1024), at: Ckpt::Epoch(300) });
        // Several evaluated checkpoints: a claim must say which; one nobody evaluates is refused.
        for (from, to, want) in [
            ("checkpoint = \"epoch-300\"\nagents = 1024", "agents = 8", "`checkpoint`: say which evaluated checkpoint"),
            (
                "checkpoint = \"epoch-300\"\nagents = 1024",
                "checkpoint = \"epoch-200\"\nagents = 1024",
                "\"epoch-200\": no `[evaluate]` evaluates it",
            ),
            ("agents = 1024\ncompare", "agents = 64\ncompare", "`agents` = 64: no `[evaluate]` of epoch-300 has it"),
        ] {
            assert!(text.contains(from), "{from}");
            let msg = ClaimFile::load(&write(&dir, "bad.toml", &text.replacen(from, to, 1))).unwrap_err().to_string();
            assert!(msg.contains(want), "{msg}");
        }
    }

    #[test]
    fn a_typo_in_a_claim_file_is_one_line_naming_the_file_and_key() {
        let dir = scratch("typo");
        write(&dir, "s.toml", "");
        write(&dir, "a b.toml", "");
        write(&dir, "..toml", "");
        for (from, to, want) in [
            // A sweep file's stem names its folder under --sweeps.
            ("[\"s.toml\"]", "[\"a b.toml\"]", "\"a b.toml\": its file name names a folder: use letters"),
            ("[\"s.toml\"]", "[\"..toml\"]", "\"..toml\": its file name names a folder: a name starting with '.'"),
            ("measure = \"srt\"", "measure = \"str\"", "claims[0] (between): `measure` = \"str\": expected srt"),
            ("\"srsv > wo\"", "\"srsv => wo\"", "relation \"=>\": expected >=, >, >> or ~"),
            ("thresholds", "threshold", "unknown field `threshold`"),
            ("[\"s.toml\"]", "[\"nope.toml\"]", "`budgets.laptop.sweeps`: \"nope.toml\": no such file"),
            ("id = \"ge\"", "id = \"between\"", "claims[2] (between): `id` used twice"),
            ("id = \"ge\"", "id = \"../x\"", "claims[2] (../x): `id`:"),
            ("measure = \"window\"", "measure = \"window\"\nthreshold = 3", "`threshold` does not apply"),
            ("gap_grows =", "paired = true\ngap_grows =", "`margin` and `paired` do not apply to `gap_grows`"),
            ("gap_grows =", "paired = 1\ngap_grows =", "invalid type: integer `1`, expected a boolean"),
        ] {
            assert!(GOOD.contains(from), "{from}");
            let p = write(&dir, "bad.toml", &GOOD.replacen(from, to, 1));
            let msg = ClaimFile::load(&p).unwrap_err().to_string();
            assert!(msg.contains("bad.toml") && msg.contains(want), "{to}: {msg}");
            assert!(!msg.contains('\n'), "one line: {msg}");
        }
    }
}
