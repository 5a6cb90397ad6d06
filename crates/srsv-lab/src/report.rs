//! `srsv report`: the paper's tables from a sweep folder or from run folders.
//!
//! - The population table (Tables 1-2): rows = evaluation population, columns = groups
//!   (algorithm x training budget, or any other non-replicate axis), each cell the mean ± std of
//!   a metric over the episodes x seeds of every run's final evaluation (`final_eval.json`,
//!   written by `srsv sweep run`), pooled over the group's runs; the best mean of a row in bold.
//! - The SRT/ATT table (Table 3): for each threshold x of a metric, the env steps (SRT) and the
//!   training wall time (ATT) at a run's first periodic evaluation (`eval.jsonl`) at or above x;
//!   a cell is the mean over the seeds that reached x, with "k/n seeds", "-" when none did.
//!   Wall time is `metrics.csv`'s `wall_s` (rollouts and updates, cumulative across resumes;
//!   evaluations and checkpoints excluded); thresholds of 1 count y >= 1 - 1e-9.
//! - A marl-eval export: the grid in marl-eval's raw JSON layout, so that IQM, bootstrap
//!   confidence intervals and probabilities of improvement come from marl-eval itself.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::plot::steps_label;
use crate::sweep::{FINAL_EVAL_FILE, SweepDir};
use srsv_train::config::Experiment;
use srsv_train::error::{Error, Result};
use srsv_train::run_dir::{CONFIG_FILE, EVAL_FILE, METRICS_FILE};
use srsv_train::stats::Summary;

/// One periodic evaluation of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalPoint {
    /// Epoch.
    pub epoch: usize,
    /// Env steps trained.
    pub env_steps: u64,
    /// Mean of each metric.
    pub metrics: BTreeMap<String, f64>,
}

/// An evaluation's result: population -> metric -> summary.
pub type Populations = BTreeMap<usize, BTreeMap<String, Summary>>;

/// What a report reads of one run folder.
#[derive(Clone, Debug)]
pub struct RunData {
    /// The folder.
    pub path: PathBuf,
    /// Its resolved config.
    pub exp: Experiment,
    /// Its periodic evaluations, in order.
    pub evals: Vec<EvalPoint>,
    /// Training wall seconds at the end of each epoch (index = epoch - 1).
    pub wall_s: Vec<f64>,
    /// Final evaluation: population -> metric -> summary.
    pub final_eval: Option<Populations>,
    /// Cached evaluations of checkpoints (`RUN/evals/NAME.json`): folder name -> (what was
    /// evaluated, the result).
    pub checkpoint_evals: BTreeMap<String, (crate::eval_cache::EvalKey, Populations)>,
    /// The epoch of its `best` checkpoint (the selection evaluation it was saved at).
    pub best_epoch: Option<usize>,
}

impl RunData {
    /// Is its best checkpoint its first evaluation (every later one scored lower)? Such a
    /// policy is barely trained, however long the run.
    pub fn best_is_first_eval(&self) -> bool {
        matches!((self.best_epoch, self.evals.first()), (Some(b), Some(e)) if b == e.epoch)
    }
}

/// The epoch of run `path`'s `best` checkpoint, from its state file.
fn best_epoch(path: &Path) -> Option<usize> {
    let run = srsv_train::run_dir::RunDir::existing(path).ok()?;
    let ck = run.checkpoint_path("best")?;
    let text = std::fs::read_to_string(ck.join(srsv_train::run_dir::STATE_FILE)).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    v["best"][0].as_u64().or_else(|| v["epoch"].as_u64()).map(|e| e as usize)
}

/// Runs that repeat one experiment.
#[derive(Clone, Debug)]
pub struct Group {
    /// Column label.
    pub label: String,
    /// Its runs.
    pub runs: Vec<RunData>,
}

fn bad(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::input(format!("{}: {what}", path.display()))
}

/// Reads the report's view of a run folder.
pub fn read_run(path: &Path) -> Result<RunData> {
    let exp = Experiment::load_run(&path.join(CONFIG_FILE), &[])?;
    let eval_path = path.join(EVAL_FILE);
    let mut evals = Vec::new();
    if let Ok(text) = std::fs::read_to_string(&eval_path) {
        for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let v: Value = serde_json::from_str(line).map_err(|e| bad(&eval_path, format!("line {}: {e}", k + 1)))?;
            let (Some(epoch), Some(steps)) = (v["epoch"].as_u64(), v["env_steps"].as_u64()) else {
                return Err(bad(&eval_path, format!("line {}: no epoch or env_steps", k + 1)));
            };
            let metrics = v["metrics"]
                .as_object()
                .map(|m| m.iter().filter_map(|(k, s)| s["mean"].as_f64().map(|x| (k.clone(), x))).collect())
                .unwrap_or_default();
            evals.push(EvalPoint { epoch: epoch as usize, env_steps: steps, metrics });
        }
    }
    let metrics_path = path.join(METRICS_FILE);
    let mut wall_s = Vec::new();
    if let Ok(mut rdr) = csv::Reader::from_path(&metrics_path) {
        let headers = rdr.headers().map_err(|e| bad(&metrics_path, e))?.clone();
        let col = headers.iter().position(|h| h == "wall_s").ok_or_else(|| bad(&metrics_path, "no wall_s column"))?;
        for rec in rdr.records() {
            let rec = rec.map_err(|e| bad(&metrics_path, e))?;
            wall_s.push(rec.get(col).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN));
        }
    }
    let fe_path = path.join(FINAL_EVAL_FILE);
    let final_eval = match std::fs::read_to_string(&fe_path) {
        Err(_) => None,
        Ok(text) => {
            let v: Value = serde_json::from_str(&text).map_err(|e| bad(&fe_path, e))?;
            Some(parse_populations(&v, &fe_path)?)
        }
    };
    let mut checkpoint_evals = BTreeMap::new();
    for (name, key, result) in crate::eval_cache::read_all(path) {
        let p = path.join(crate::eval_cache::EVALS_DIR).join(format!("{name}.json"));
        checkpoint_evals.insert(name, (key, parse_populations(&result, &p)?));
    }
    Ok(RunData {
        path: path.to_path_buf(),
        exp,
        evals,
        wall_s,
        final_eval,
        best_epoch: best_epoch(path),
        checkpoint_evals,
    })
}

/// Population -> metric -> summary of an evaluation's JSON (`srsv eval --json`).
fn parse_populations(v: &Value, path: &Path) -> Result<Populations> {
    let mut pops = BTreeMap::new();
    for p in v["populations"].as_array().ok_or_else(|| bad(path, "no populations"))? {
        let agents = p["agents"].as_u64().ok_or_else(|| bad(path, "a population without agents"))?;
        let mut m = BTreeMap::new();
        for (k, s) in p["metrics"].as_object().into_iter().flatten() {
            if let (Some(mean), Some(std), Some(n)) = (s["mean"].as_f64(), s["std"].as_f64(), s["n"].as_u64()) {
                m.insert(k.clone(), Summary { mean, std, n: n as usize });
            }
        }
        pops.insert(agents as usize, m);
    }
    Ok(pops)
}

/// The groups of a sweep folder (its index's groups, in grid order; points without a run
/// folder yet are left out) or of run folders (runs whose configs differ only in the seed).
pub fn load_groups(inputs: &[PathBuf]) -> Result<Vec<Group>> {
    if inputs.is_empty() {
        return Err(Error::input("give a sweep folder or run folders"));
    }
    let mut groups: Vec<Group> = Vec::new();
    fn add(groups: &mut Vec<Group>, label: String, run: RunData) {
        match groups.iter_mut().find(|g| g.label == label) {
            Some(g) => g.runs.push(run),
            None => groups.push(Group { label, runs: vec![run] }),
        }
    }
    for input in inputs {
        if let Ok(dir) = SweepDir::existing(input) {
            for p in dir.read_index()?.points {
                let run = dir.run(&p.point.name);
                if run.join(CONFIG_FILE).is_file() {
                    add(&mut groups, p.point.group.clone(), read_run(&run)?);
                } else if p.state == crate::sweep::PointState::Done {
                    // A done point's seed is never left out silently.
                    return Err(Error::input(format!(
                        "{}: point {} is done but its run folder is gone",
                        run.display(),
                        p.point.name
                    )));
                }
            }
        } else if input.join(CONFIG_FILE).is_file() {
            let run = read_run(input)?;
            let mut key = run.exp.clone();
            key.train.seed = 0;
            key.train.threads = 0;
            let key = key.to_toml();
            let existing = groups.iter().position(|g| {
                let mut e = g.runs[0].exp.clone();
                e.train.seed = 0;
                e.train.threads = 0;
                e.to_toml() == key
            });
            match existing {
                Some(i) => groups[i].runs.push(run),
                None => {
                    let label = input.file_name().map_or("run".into(), |n| seedless(&n.to_string_lossy()));
                    groups.push(Group { label, runs: vec![run] });
                }
            }
        } else {
            return Err(Error::input(format!(
                "{}: neither a sweep folder (no index.json) nor a run folder (no {CONFIG_FILE})",
                input.display()
            )));
        }
    }
    if groups.is_empty() {
        return Err(Error::input("no run has started yet"));
    }
    Ok(groups)
}

/// One line per point of the sweep folders among `inputs` that is not done (state and
/// error): what a report leaves out.
pub fn unfinished_points(inputs: &[PathBuf]) -> Result<Vec<String>> {
    let mut out = Vec::new();
    for input in inputs {
        if let Ok(dir) = SweepDir::existing(input) {
            let (_, rows) = crate::sweep::status(&dir)?;
            for r in rows.iter().filter(|r| r.state != crate::sweep::PointState::Done) {
                let why = r.error.as_deref().map_or(String::new(), |e| format!(": {e}"));
                out.push(format!("{} {} at epoch {}/{}{why}", r.name, r.state.name(), r.epoch, r.epochs));
            }
        }
    }
    Ok(out)
}

/// Pools summaries of disjoint samples into the summary of their union (population std).
pub fn pool(parts: &[Summary]) -> Summary {
    let n: usize = parts.iter().map(|s| s.n).sum();
    if n == 0 {
        return Summary { mean: f64::NAN, std: f64::NAN, n: 0 };
    }
    let mean = parts.iter().map(|s| s.n as f64 * s.mean).sum::<f64>() / n as f64;
    let second = parts.iter().map(|s| s.n as f64 * (s.std * s.std + s.mean * s.mean)).sum::<f64>() / n as f64;
    Summary { mean, std: (second - mean * mean).max(0.0).sqrt(), n }
}

/// A table of text cells with a caption and notes.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    /// What the table shows.
    pub caption: String,
    /// Column headers (the first names the row labels).
    pub header: Vec<String>,
    /// Rows of cells; a cell marked bold is the best of its row.
    pub rows: Vec<Vec<Cell>>,
    /// Lines printed under the table.
    pub notes: Vec<String>,
}

/// One cell.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    /// Its text.
    pub text: String,
    /// Best of its row.
    pub bold: bool,
}

fn cell(text: impl Into<String>) -> Cell {
    Cell { text: text.into(), bold: false }
}

/// The populations of the groups' final evaluations, ascending.
fn populations(groups: &[Group]) -> Vec<usize> {
    let mut pops: Vec<usize> = groups
        .iter()
        .flat_map(|g| g.runs.iter())
        .filter_map(|r| r.final_eval.as_ref())
        .flat_map(|f| f.keys().copied())
        .collect();
    pops.sort_unstable();
    pops.dedup();
    pops
}

/// The population table of `metric` (see the module doc); `None` when no run has a final
/// evaluation. `lower_is_better` picks the bold cell.
pub fn population_table(groups: &[Group], metric: &str, lower_is_better: bool) -> Option<Table> {
    let pops = populations(groups);
    if pops.is_empty() {
        return None;
    }
    let mut header = vec!["agents".to_string()];
    header.extend(groups.iter().map(|g| g.label.clone()));
    let mut rows = Vec::new();
    for &n in &pops {
        let sums: Vec<(Summary, usize)> = groups
            .iter()
            .map(|g| {
                let parts: Vec<Summary> = g
                    .runs
                    .iter()
                    .filter_map(|r| r.final_eval.as_ref().and_then(|f| f.get(&n)).and_then(|m| m.get(metric)).copied())
                    .collect();
                (pool(&parts), parts.len())
            })
            .collect();
        let best =
            sums.iter().filter(|(s, _)| s.mean.is_finite()).map(|(s, _)| s.mean).fold(None, |b: Option<f64>, m| {
                Some(b.map_or(m, |b| if lower_is_better { b.min(m) } else { b.max(m) }))
            });
        let mut row = vec![cell(n.to_string())];
        for (g, (s, k)) in groups.iter().zip(&sums) {
            if s.n == 0 {
                row.push(cell("-"));
                continue;
            }
            let partial = if *k < g.runs.len() { format!(" ({k}/{} runs)", g.runs.len()) } else { String::new() };
            row.push(Cell { text: format!("{:.3} ± {:.3}{partial}", s.mean, s.std), bold: Some(s.mean) == best });
        }
        rows.push(row);
    }
    let episodes: Vec<usize> = groups
        .iter()
        .flat_map(|g| g.runs.iter())
        .filter_map(|r| r.final_eval.as_ref())
        .filter_map(|f| f.values().next().and_then(|m| m.get(metric)).map(|s| s.n))
        .collect();
    let runs: usize = groups.iter().map(|g| g.runs.len()).sum();
    let with = groups.iter().flat_map(|g| g.runs.iter()).filter(|r| r.final_eval.is_some()).count();
    let mut notes = vec![format!(
        "{metric}: mean ± std over the episodes of every run's best checkpoint, pooled over its group's runs ({} episodes per run)",
        episodes.first().map_or("-".into(), |e| e.to_string())
    )];
    if with < runs {
        notes.push(format!("{} of {runs} runs have no final evaluation yet", runs - with));
    }
    let first: Vec<String> = groups
        .iter()
        .flat_map(|g| g.runs.iter())
        .filter(|r| r.final_eval.is_some() && r.best_is_first_eval())
        .map(|r| {
            let name = r.path.file_name().map_or_else(|| r.path.display().to_string(), |n| n.to_string_lossy().into());
            format!("{name} (epoch {})", r.best_epoch.unwrap_or_default())
        })
        .collect();
    if !first.is_empty() {
        notes.push(format!(
            "best checkpoint = the run's first evaluation (every later one scored lower; barely trained): {}",
            first.join(", ")
        ));
    }
    Some(Table { caption: format!("{metric} by evaluation population"), header, rows, notes })
}

/// The population table over seeds, as tidy CSV: `(cells, seeds)`, where `cells` has one row
/// per (group, population) with the mean over seeds, the 95% bootstrap interval, `n`, the std
/// over seeds and the IQM (from 5 seeds), and `seeds` one row per (group, population, seed)
/// with the seed's value (its final evaluation's mean: episodes pooled within the seed), so the
/// statistics can be recomputed by anyone.
pub fn population_tidy(groups: &[Group], metric: &str) -> (String, String) {
    let table = format!("population:{metric}");
    let mut cells = csv::Writer::from_writer(Vec::new());
    let mut seeds = csv::Writer::from_writer(Vec::new());
    let written = "writing CSV to memory";
    cells.write_record(["table", "group", "column", "mean", "ci_low", "ci_high", "n", "std", "iqm"]).expect(written);
    seeds.write_record(["table", "group", "column", "seed", "value"]).expect(written);
    let pops = populations(groups);
    for g in groups {
        for &n in &pops {
            let per_seed: Vec<(u64, f64)> = g
                .runs
                .iter()
                .filter_map(|r| {
                    let s = r.final_eval.as_ref()?.get(&n)?.get(metric)?;
                    Some((r.exp.train.seed, s.mean))
                })
                .collect();
            if per_seed.is_empty() {
                continue;
            }
            for (seed, v) in &per_seed {
                seeds
                    .write_record([&table, &g.label, &n.to_string(), &seed.to_string(), &v.to_string()])
                    .expect(written);
            }
            let values: Vec<f64> = per_seed.iter().map(|(_, v)| *v).collect();
            let s = crate::seed_stats::cell(&values);
            let stats =
                [s.mean, s.ci_low, s.ci_high, s.n as f64, s.std, s.iqm.unwrap_or(f64::NAN)].map(|x| x.to_string());
            cells.write_record([table.clone(), g.label.clone(), n.to_string()].iter().chain(&stats)).expect(written);
        }
    }
    let text = |w: csv::Writer<Vec<u8>>| String::from_utf8(w.into_inner().expect(written)).expect("UTF-8 CSV");
    (text(cells), text(seeds))
}

/// A run folder's name without a trailing seed (`mat_seed-2` -> `mat`, `smac3m-mat-s2` ->
/// `smac3m-mat`): the column of the group its seeds pool into.
fn seedless(name: &str) -> String {
    for sep in ["_seed-", "-seed-", "-s"] {
        if let Some(at) = name.rfind(sep) {
            let tail = &name[at + sep.len()..];
            if !tail.is_empty() && tail.chars().all(|c| c.is_ascii_digit()) && at > 0 {
                return name[..at].to_string();
            }
        }
    }
    name.to_string()
}

fn duration_label(s: f64) -> String {
    if !s.is_finite() {
        return "-".into();
    }
    let s = s.round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// The first evaluation of `run` at or above `x` (`x >= 1`: within 1e-9 of 1): its env steps
/// and the training wall time at its epoch.
pub fn first_reach(run: &RunData, metric: &str, x: f64) -> Option<(u64, f64)> {
    let target = if x >= 1.0 { x - 1e-9 } else { x };
    let e = run.evals.iter().find(|e| e.metrics.get(metric).is_some_and(|&y| y >= target))?;
    let wall = e.epoch.checked_sub(1).and_then(|i| run.wall_s.get(i)).copied().unwrap_or(f64::NAN);
    Some((e.env_steps, wall))
}

/// The SRT/ATT table of `metric` at `thresholds` (see the module doc).
pub fn srt_table(groups: &[Group], metric: &str, thresholds: &[f64]) -> Table {
    let mut header = vec!["group".to_string()];
    header.extend(thresholds.iter().map(|x| format!("{metric} >= {x}")));
    header.push("total".into());
    let mut rows = Vec::new();
    for g in groups {
        let n = g.runs.len();
        let mut row = vec![cell(g.label.clone())];
        for &x in thresholds {
            let hits: Vec<(u64, f64)> = g.runs.iter().filter_map(|r| first_reach(r, metric, x)).collect();
            if hits.is_empty() {
                row.push(cell("-"));
                continue;
            }
            let steps = hits.iter().map(|h| h.0 as f64).sum::<f64>() / hits.len() as f64;
            let wall = hits.iter().map(|h| h.1).sum::<f64>() / hits.len() as f64;
            row.push(cell(format!("{} ({}) {}/{n}", steps_label(steps), duration_label(wall), hits.len())));
        }
        let steps: f64 =
            g.runs.iter().map(|r| r.evals.last().map_or(0.0, |e| e.env_steps as f64)).sum::<f64>() / n as f64;
        let wall: f64 = g.runs.iter().map(|r| r.wall_s.last().copied().unwrap_or(f64::NAN)).sum::<f64>() / n as f64;
        row.push(cell(format!("{} ({})", steps_label(steps), duration_label(wall))));
        rows.push(row);
    }
    let mut notes = vec![
        "SRT (ATT) k/n: env steps and training wall time at the first periodic greedy evaluation at or above the threshold, mean over the k of n seeds that reached it; - none did".to_string(),
        "wall time: rollouts + updates, cumulative across resumes, evaluations and checkpoints excluded; raw (unsmoothed) evaluation means".to_string(),
    ];
    let cadences: Vec<String> = groups
        .iter()
        .filter_map(|g| g.runs.first())
        .map(|r| {
            let t = &r.exp.train;
            format!(
                "every {} epochs = {} env steps, {} episodes x {} seed(s)",
                t.eval_every,
                steps_label((t.eval_every * t.envs * t.steps) as f64),
                r.exp.eval.episodes,
                r.exp.eval.seeds
            )
        })
        .collect();
    let mut uniq = cadences.clone();
    uniq.dedup();
    notes.push(format!("evaluation cadence: {}", uniq.join("; ")));
    // Wall times compare only between runs on the same machine with the same threads.
    let mut threads: Vec<usize> = groups.iter().flat_map(|g| &g.runs).map(|r| r.exp.train.threads).collect();
    threads.sort_unstable();
    threads.dedup();
    let threads: Vec<String> =
        threads.iter().map(|&t| if t == 0 { "all cores".to_string() } else { t.to_string() }).collect();
    notes.push(format!(
        "training threads per run: {} (ATT compares only runs of one machine and thread count)",
        threads.join(", ")
    ));
    Table { caption: format!("steps (SRT) and wall time (ATT) to reach {metric} thresholds"), header, rows, notes }
}

/// Output formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// GitHub Markdown.
    Markdown,
    /// LaTeX with booktabs.
    Latex,
    /// Comma-separated values.
    Csv,
}

impl std::str::FromStr for Format {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "md" | "markdown" => Ok(Format::Markdown),
            "latex" | "tex" => Ok(Format::Latex),
            "csv" => Ok(Format::Csv),
            other => Err(Error::input(format!("--format {other}: expected md, latex or csv"))),
        }
    }
}

fn latex_escape(s: &str) -> String {
    s.replace('\\', "\\textbackslash{}")
        .replace('_', "\\_")
        .replace('%', "\\%")
        .replace('&', "\\&")
        .replace('#', "\\#")
        .replace('±', "$\\pm$")
        .replace(">=", "$\\geq$")
}

impl Table {
    /// The table in `format`.
    pub fn render(&self, format: Format) -> String {
        let mut out = String::new();
        match format {
            Format::Markdown => {
                out.push_str(&format!("**{}**\n\n", self.caption));
                out.push_str(&format!("| {} |\n", self.header.join(" | ")));
                out.push_str(&format!("|{}\n", self.header.iter().map(|_| "---|").collect::<String>()));
                for r in &self.rows {
                    let cells: Vec<String> =
                        r.iter().map(|c| if c.bold { format!("**{}**", c.text) } else { c.text.clone() }).collect();
                    out.push_str(&format!("| {} |\n", cells.join(" | ")));
                }
                out.push('\n');
                for n in &self.notes {
                    out.push_str(&format!("- {n}\n"));
                }
            }
            Format::Latex => {
                out.push_str("\\begin{table}[t]\n\\centering\n");
                out.push_str(&format!("\\begin{{tabular}}{{l{}}}\n\\toprule\n", "c".repeat(self.header.len() - 1)));
                let h: Vec<String> = self.header.iter().map(|c| latex_escape(c)).collect();
                out.push_str(&format!("{} \\\\\n\\midrule\n", h.join(" & ")));
                for r in &self.rows {
                    let cells: Vec<String> = r
                        .iter()
                        .map(|c| {
                            let t = latex_escape(&c.text);
                            if c.bold { format!("\\textbf{{{t}}}") } else { t }
                        })
                        .collect();
                    out.push_str(&format!("{} \\\\\n", cells.join(" & ")));
                }
                out.push_str("\\bottomrule\n\\end{tabular}\n");
                out.push_str(&format!(
                    "\\caption{{{}. {}}}\n",
                    latex_escape(&self.caption),
                    latex_escape(&self.notes.join("; "))
                ));
                out.push_str("\\end{table}\n");
            }
            Format::Csv => {
                let mut w = csv::Writer::from_writer(Vec::new());
                w.write_record(&self.header).expect("in-memory csv");
                for r in &self.rows {
                    w.write_record(r.iter().map(|c| c.text.as_str())).expect("in-memory csv");
                }
                out.push_str(&String::from_utf8(w.into_inner().expect("in-memory csv")).expect("utf-8"));
            }
        }
        out
    }
}

/// marl-eval's task name of a run's env: the SMAC map, `<n>_cars` for DubinsCar, the MuJoCo
/// scenario.
fn task_name(exp: &Experiment) -> String {
    let v: Value = serde_json::to_value(&exp.env).unwrap_or(Value::Null);
    let name = exp.env.name();
    let task = match name {
        "smac" => v["map"].as_str().unwrap_or("map").to_string(),
        "dubins" => format!("{}_cars", exp.env.agents().unwrap_or(0)),
        _ => exp.env.agents().map(|n| format!("{n}_agents")).unwrap_or_else(|_| "task".into()),
    };
    task.to_lowercase()
}

/// The grid in marl-eval's raw JSON layout: `env -> task -> algorithm (group) -> seed_S ->
/// step_i {step_count, metric: [mean]}` in time order, then `absolute_metrics` = the final
/// evaluation of the best checkpoint at the training population. Every run of one task keeps
/// the same number of step entries (the fewest any of them has), as marl-eval requires.
pub fn marl_eval_export(groups: &[Group]) -> Result<Value> {
    let mut min_steps: BTreeMap<(String, String), usize> = BTreeMap::new();
    for g in groups {
        for r in &g.runs {
            let key = (r.exp.env.name().to_lowercase(), task_name(&r.exp));
            let e = min_steps.entry(key).or_insert(usize::MAX);
            *e = (*e).min(r.evals.len());
        }
    }
    let mut root = serde_json::Map::new();
    for g in groups {
        let algo = g.label.to_lowercase().replace(',', "-");
        for r in &g.runs {
            let env = r.exp.env.name().to_lowercase();
            let task = task_name(&r.exp);
            let keep = min_steps[&(env.clone(), task.clone())];
            let n = r.exp.env.agents()?;
            let absolute = r
                .final_eval
                .as_ref()
                .and_then(|f| f.get(&n))
                .ok_or_else(|| bad(&r.path, format!("no final evaluation at its training population ({n} agents): marl-eval needs absolute_metrics (run it through srsv sweep)")))?;
            let mut run = serde_json::Map::new();
            for (i, e) in r.evals.iter().take(keep).enumerate() {
                let mut step = serde_json::Map::new();
                step.insert("step_count".into(), json!(e.env_steps));
                for (k, v) in &e.metrics {
                    step.insert(k.clone(), json!([v]));
                }
                run.insert(format!("step_{i}"), Value::Object(step));
            }
            let abs: serde_json::Map<String, Value> =
                absolute.iter().map(|(k, s)| (k.clone(), json!([s.mean]))).collect();
            run.insert("absolute_metrics".into(), Value::Object(abs));
            let slot = root
                .entry(env)
                .or_insert_with(|| json!({}))
                .as_object_mut()
                .expect("object")
                .entry(task)
                .or_insert_with(|| json!({}))
                .as_object_mut()
                .expect("object")
                .entry(algo.clone())
                .or_insert_with(|| json!({}))
                .as_object_mut()
                .expect("object");
            let mut key = format!("seed_{}", r.exp.train.seed);
            while slot.contains_key(&key) {
                key.push('_');
            }
            slot.insert(key, Value::Object(run));
        }
    }
    Ok(Value::Object(root))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loose_runs_are_labelled_without_their_seed() {
        assert_eq!(seedless("mat_seed-2"), "mat");
        assert_eq!(seedless("smac3m-mat-s12"), "smac3m-mat");
        assert_eq!(seedless("dubins8-transformer-s1-20261215-193639"), "dubins8-transformer-s1-20261215-193639");
        assert_eq!(seedless("quickstart"), "quickstart");
        assert_eq!(seedless("-s1"), "-s1");
    }

    fn run(seed: u64, evals: &[(u64, f64)], walls: &[f64], final_mean: f64) -> RunData {
        let mut exp = Experiment::default();
        exp.train.seed = seed;
        RunData {
            path: PathBuf::from(format!("r{seed}")),
            exp,
            evals: evals
                .iter()
                .enumerate()
                .map(|(i, &(s, y))| EvalPoint {
                    epoch: i + 1,
                    env_steps: s,
                    metrics: [("win_rate".to_string(), y)].into_iter().collect(),
                })
                .collect(),
            wall_s: walls.to_vec(),
            final_eval: Some(
                [(
                    8usize,
                    [("win_rate".to_string(), Summary { mean: final_mean, std: 0.1, n: 10 })].into_iter().collect(),
                )]
                .into_iter()
                .collect(),
            ),
            best_epoch: None,
            checkpoint_evals: BTreeMap::new(),
        }
    }

    #[test]
    fn the_tidy_population_table_holds_every_seed_and_its_statistics() {
        let a = Group { label: "a,b".into(), runs: vec![run(1, &[], &[], 0.8), run(2, &[], &[], 0.6)] };
        let (cells, seeds) = population_tidy(&[a], "win_rate");
        let rows: Vec<&str> = seeds.lines().collect();
        assert_eq!(
            rows,
            [
                "table,group,column,seed,value",
                "population:win_rate,\"a,b\",8,1,0.8",
                "population:win_rate,\"a,b\",8,2,0.6"
            ]
        );
        let cell: Vec<&str> = cells.lines().nth(1).unwrap().rsplitn(7, ',').collect();
        // mean, ci_low, ci_high, n, std, iqm (from the right): all parse as floats.
        let nums: Vec<f64> = cell[..6].iter().rev().map(|x| x.parse().unwrap()).collect();
        assert!((nums[0] - 0.7).abs() < 1e-12 && nums[3] == 2.0 && (nums[4] - 0.1).abs() < 1e-12, "{cells}");
        assert!(nums[1] >= 0.6 && nums[2] <= 0.8 && nums[1] < nums[2], "{cells}");
        assert!(nums[5].is_nan(), "no IQM below 5 seeds");
    }

    #[test]
    fn a_report_names_the_runs_whose_best_is_their_first_evaluation() {
        let mut stuck = run(1, &[(100, 0.3), (200, 0.1), (300, 0.2)], &[], 0.3);
        stuck.best_epoch = Some(1);
        let mut learned = run(2, &[(100, 0.3), (200, 0.5), (300, 0.5)], &[], 0.5);
        learned.best_epoch = Some(3);
        assert!(stuck.best_is_first_eval() && !learned.best_is_first_eval());
        let t =
            population_table(&[Group { label: "a".into(), runs: vec![stuck, learned] }], "win_rate", false).unwrap();
        let note = t.notes.iter().find(|n| n.contains("first evaluation")).expect("a note");
        assert!(note.contains("r1 (epoch 1)") && !note.contains("r2"), "{note}");
    }

    #[test]
    fn pooling_equals_the_summary_of_the_union() {
        let a = [1.0, 2.0, 4.0];
        let b = [3.0, 7.0];
        let all: Vec<f64> = a.iter().chain(&b).copied().collect();
        let p = pool(&[Summary::of(&a), Summary::of(&b)]);
        let u = Summary::of(&all);
        assert_eq!(p.n, 5);
        assert!((p.mean - u.mean).abs() < 1e-12 && (p.std - u.std).abs() < 1e-12, "{p:?} vs {u:?}");
    }

    #[test]
    fn srt_is_the_first_evaluation_at_or_above_the_threshold() {
        let g = Group {
            label: "srsv".into(),
            runs: vec![
                run(1, &[(100, 0.2), (200, 0.6), (300, 1.0)], &[10.0, 20.0, 30.0], 0.9),
                run(2, &[(100, 0.5), (200, 0.4), (300, 0.7)], &[11.0, 22.0, 33.0], 0.7),
            ],
        };
        assert_eq!(first_reach(&g.runs[0], "win_rate", 0.5), Some((200, 20.0)));
        assert_eq!(first_reach(&g.runs[1], "win_rate", 0.5), Some((100, 11.0)));
        assert_eq!(first_reach(&g.runs[1], "win_rate", 1.0), None);
        let t = srt_table(&[g], "win_rate", &[0.5, 1.0]);
        // Mean over both seeds at 0.5: 150 steps, 15.5 s; only seed 1 reaches 1.0.
        assert_eq!(t.rows[0][1].text, "150 (16s) 2/2");
        assert_eq!(t.rows[0][2].text, "300 (30s) 1/2");
        assert_eq!(t.rows[0][3].text, "300 (32s)");
    }

    #[test]
    fn population_table_pools_runs_and_bolds_the_best() {
        let a = Group { label: "a".into(), runs: vec![run(1, &[], &[], 0.8), run(2, &[], &[], 0.6)] };
        let b = Group { label: "b".into(), runs: vec![run(1, &[], &[], 0.75)] };
        let t = population_table(&[a, b], "win_rate", false).unwrap();
        assert_eq!(t.header, ["agents", "a", "b"]);
        // Pooled: mean 0.7, std sqrt(0.1^2 + 0.1^2) = 0.141.
        assert_eq!(t.rows[0][1], Cell { text: "0.700 ± 0.141".into(), bold: false });
        assert_eq!(t.rows[0][2], Cell { text: "0.750 ± 0.100".into(), bold: true });
        let md = t.render(Format::Markdown);
        assert!(md.contains("| 8 | 0.700 ± 0.141 | **0.750 ± 0.100** |"), "{md}");
        let tex = t.render(Format::Latex);
        assert!(tex.contains("\\toprule") && tex.contains("\\textbf{0.750 $\\pm$ 0.100}"), "{tex}");
        let csv = t.render(Format::Csv);
        assert!(csv.starts_with("agents,a,b\n8,0.700 ± 0.141,0.750 ± 0.100\n"), "{csv}");
    }

    #[test]
    fn marl_eval_export_aligns_steps_and_keeps_absolute_metrics() {
        let a = Group { label: "SrSv".into(), runs: vec![run(1, &[(100, 0.2), (200, 0.6)], &[], 0.9)] };
        let b = Group { label: "mat".into(), runs: vec![run(1, &[(100, 0.1)], &[], 0.5)] };
        let v = marl_eval_export(&[a, b]).unwrap();
        let task = &v["dubins"]["8_cars"];
        assert_eq!(task["srsv"]["seed_1"]["step_0"]["step_count"], 100);
        assert!(task["srsv"]["seed_1"].get("step_1").is_none(), "steps are cut to the fewest of the task");
        assert_eq!(task["mat"]["seed_1"]["absolute_metrics"]["win_rate"], json!([0.5]));
    }
}
