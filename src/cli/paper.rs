//! `srsv paper run|report|list`: the paper's tables and figures as claim files
//! (`configs/paper/NAME.toml`).

use std::path::{Path, PathBuf};

use clap::Subcommand;
use srsv_lab::claims::ClaimFile;
use srsv_lab::paper::{Provenance, build, check_groups, sweep_dirs, verdict_word};
use srsv_lab::plot::{Band, CurveSource, plot_groups, selection_metric};
use srsv_lab::report::{load_groups, unfinished_points};
use srsv_lab::slurm::SlurmOptions;
use srsv_train::run_dir::{check_output_dir, write_atomic};

use super::UsageError;

/// Where `paper run` puts the sweep folders and `paper report` reads them, unless told.
const DEFAULT_SWEEPS: &str = "sweeps/paper";

#[derive(Debug, Subcommand)]
pub enum PaperCommand {
    /// Train a claim file's sweeps at a budget, here or on Slurm (resumable: run it again).
    #[command(after_help = "Examples:
  srsv paper run table3 --budget laptop --jobs 2
  srsv paper run table1 --budget paper --slurm --partition cpu --time 8:00:00")]
    Run {
        /// A claim file: NAME (configs/paper/NAME.toml) or a path.
        name: String,
        /// Which of its budgets (`laptop`, `paper`).
        #[arg(long, default_value = "laptop")]
        budget: String,
        /// Runs at a time here (sweep run --jobs).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Where the sweep folders go, one per sweep file.
        #[arg(long, value_name = "DIR", default_value = DEFAULT_SWEEPS)]
        sweeps: PathBuf,
        /// Submit the sweeps with `srsv sweep slurm` instead.
        #[arg(long)]
        slurm: bool,
        /// Slurm partition.
        #[arg(long, requires = "slurm")]
        partition: Option<String>,
        /// Slurm time limit per task.
        #[arg(long, requires = "slurm")]
        time: Option<String>,
        /// CPUs per Slurm task.
        #[arg(long, default_value_t = 1)]
        cpus_per_task: usize,
        /// Memory per Slurm task.
        #[arg(long, requires = "slurm")]
        mem: Option<String>,
        /// Tasks of an array running at once.
        #[arg(long, requires = "slurm")]
        array_limit: Option<usize>,
        /// With --slurm: write the scripts, submit nothing.
        #[arg(long, requires = "slurm")]
        dry_run: bool,
    },
    /// Write a claim file's report folder from its sweeps: the verdicts, every measure over
    /// seeds, tidy CSVs and curves.
    #[command(after_help = "Examples:
  srsv paper report table3 --budget laptop
  srsv paper report table3 --budget laptop --partial --results /tmp/table3
  srsv paper report table2 --sweeps docs/results/paper/table2-laptop/sweeps   # re-decide a committed report from its archive")]
    Report {
        /// A claim file: NAME (configs/paper/NAME.toml) or a path.
        name: String,
        /// Which of its budgets.
        #[arg(long, default_value = "laptop")]
        budget: String,
        /// Where its sweep folders are.
        #[arg(long, value_name = "DIR", default_value = DEFAULT_SWEEPS)]
        sweeps: PathBuf,
        /// The report folder (default: docs/results/paper/NAME-BUDGET).
        #[arg(long, value_name = "DIR")]
        results: Option<PathBuf>,
        /// Report the points that are done while others are not (said in the report).
        #[arg(long)]
        partial: bool,
        /// The commit the runs trained with, for the report's header (default: unsaid).
        #[arg(long, value_name = "COMMIT")]
        trained_at: Option<String>,
    },
    /// The claim files in configs/paper and their budgets.
    #[command(after_help = "Example:\n  srsv paper list")]
    List,
    /// The verdict table over every report folder (README's results table).
    #[command(after_help = "Example:\n  srsv paper summary -o /tmp/verdicts.md")]
    Summary {
        /// Where the report folders are.
        #[arg(long, value_name = "DIR", default_value = "docs/results/paper")]
        results: PathBuf,
        /// Links relative to this folder (README's).
        #[arg(long, value_name = "DIR", default_value = ".")]
        link_base: PathBuf,
        /// Leave out the paper's evidence (its numbers and seeds) beside each quote.
        #[arg(long)]
        brief: bool,
        /// Write the table to this file instead of stdout.
        #[arg(short, long, value_name = "FILE")]
        output: Option<PathBuf>,
    },
}

/// Why run `r`'s cached evaluation of `e.checkpoint` is not current (none: it is).
fn stale(r: &srsv_lab::report::RunData, e: &srsv_lab::claims::EvaluateSpec) -> Option<String> {
    let folder = e.checkpoint.folder();
    let Some((key, _)) = r.checkpoint_evals.get(&folder) else {
        return Some(format!("no evaluation of checkpoint {} yet", e.checkpoint.name()));
    };
    if key.agents != e.agents
        || key.episodes != e.episodes
        || key.seed != e.seed
        || key.seeds != e.seeds
        || key.greedy != e.greedy
    {
        return Some(format!("its evaluation of {} has other settings than [evaluate]", e.checkpoint.name()));
    }
    let ckpt = r.path.join("checkpoints").join(&folder);
    // An archived sweep has no checkpoints: its caches are what there is.
    if ckpt.is_dir() && srsv_lab::eval_cache::weights_sha256(&ckpt).ok().as_deref() != Some(key.weights_sha256.as_str())
    {
        return Some(format!("checkpoint {} changed since it was evaluated", e.checkpoint.name()));
    }
    None
}

fn git_commit() -> String {
    let out = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match out(&["rev-parse", "--short", "HEAD"]) {
        Some(c) => {
            let dirty = out(&["status", "--porcelain", "--untracked-files=no", "--", ".", ":!README.md", ":!docs"])
                .is_some_and(|s| !s.is_empty());
            format!("`{c}`{}", if dirty { " (with uncommitted changes)" } else { "" })
        }
        None => "unknown (not a git checkout)".into(),
    }
}

pub fn run(what: PaperCommand) -> anyhow::Result<()> {
    match what {
        PaperCommand::Summary { results, link_base, brief, output } => {
            if let Some(p) = &output {
                srsv_train::run_dir::check_output_file(p)?;
            }
            let table = srsv_lab::paper::summary_table(&results, &link_base, brief)?;
            match output {
                Some(p) => {
                    write_atomic(&p, table.as_bytes())?;
                    println!("wrote {}", p.display());
                }
                None => print!("{table}"),
            }
            Ok(())
        }
        PaperCommand::List => {
            let dir = std::path::Path::new("configs/paper");
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| srsv_train::run_dir::user_path_error(dir, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect();
            files.sort();
            for p in files {
                let f = ClaimFile::load(&p)?;
                let budgets: Vec<String> = f.budgets.iter().map(|(k, b)| format!("{k}: {}", b.summary)).collect();
                println!("{}  {} ({} claims)\n    {}", f.name, f.title, f.claims.len(), budgets.join("\n    "));
            }
            Ok(())
        }
        PaperCommand::Run {
            name,
            budget,
            jobs,
            sweeps,
            slurm,
            partition,
            time,
            cpus_per_task,
            mem,
            array_limit,
            dry_run,
        } => {
            if jobs == 0 {
                return Err(UsageError("--jobs must be at least 1".into()).into());
            }
            let file = ClaimFile::load(&ClaimFile::resolve(&name))?;
            check_groups(&file, &budget)?;
            check_output_dir(&sweeps)?;
            let dirs = sweep_dirs(&file, &budget, &sweeps)?;
            for (f, out) in &dirs {
                println!("== {} -> {}", srsv_lab::paper::lexical(f).display(), out.display());
                if slurm {
                    let o = SlurmOptions {
                        partition: partition.clone(),
                        time: time.clone(),
                        cpus_per_task,
                        mem: mem.clone(),
                        array_limit,
                        signal_lead_s: 120,
                        dry_run,
                        retry_diverged: false,
                        exe: std::env::current_exe()?,
                    };
                    super::sweep::slurm_file(f, Some(out.clone()), false, &o)?;
                } else {
                    super::sweep::run_file(f, jobs, Some(out.clone()), false, false)?;
                    for e in &file.budget(&budget)?.evaluate {
                        println!("== evaluating every run's {} checkpoint", e.checkpoint.name());
                        super::eval::eval_sweep(out, &super::eval::sweep_args(out, e))?;
                    }
                }
            }
            let report = format!("srsv paper report {name} --budget {budget} --sweeps {}", sweeps.display());
            if slurm {
                let evaluate = if !file.budget(&budget)?.evaluate.is_empty() {
                    format!(
                        "srsv paper run {name} --budget {budget} --sweeps {} (here: the evaluations), then ",
                        sweeps.display()
                    )
                } else {
                    String::new()
                };
                println!("once `srsv sweep status` says every point is done: {evaluate}{report}");
            } else {
                println!("every sweep is done: {report}");
            }
            Ok(())
        }
        PaperCommand::Report { name, budget, sweeps, results, partial, trained_at } => {
            let file = ClaimFile::load(&ClaimFile::resolve(&name))?;
            check_groups(&file, &budget)?;
            let default_results = PathBuf::from("docs/results/paper").join(format!("{}-{budget}", file.name));
            let results = results.unwrap_or_else(|| default_results.clone());
            check_output_dir(&results)?;
            // A report replaces its own files only: a folder with other files and no report in
            // it is someone else's (a first report stopped while drawing leaves only `curves/`
            // and temporary files, and may be rerun).
            if !results.join("claims.json").is_file()
                && let Some(other) = std::fs::read_dir(&results).ok().and_then(|entries| {
                    entries
                        .flatten()
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .find(|n| n != "curves" && !(n.starts_with('.') && n.contains(".tmp")))
                })
            {
                return Err(UsageError(format!(
                    "{}: not a report folder (it holds {other:?} and no claims.json); give a new or empty folder",
                    results.display()
                ))
                .into());
            }
            let dirs: Vec<PathBuf> = sweep_dirs(&file, &budget, &sweeps)?.into_iter().map(|(_, d)| d).collect();
            let (dirs, missing): (Vec<PathBuf>, Vec<PathBuf>) =
                dirs.into_iter().partition(|d| d.join("index.json").is_file());
            if let Some(d) = missing.first().filter(|_| !partial) {
                return Err(UsageError(format!(
                    "{}: no sweep folder yet (srsv paper run {name} --budget {budget}), or pass --partial",
                    d.display()
                ))
                .into());
            }
            if dirs.is_empty() {
                return Err(UsageError("no sweep folder yet".into()).into());
            }
            let mut unfinished: Vec<String> = missing.iter().map(|d| format!("{}: not started", d.display())).collect();
            unfinished.extend(unfinished_points(&dirs)?);
            if !unfinished.is_empty() && !partial {
                return Err(UsageError(format!(
                    "{} points are not done ({}...); finish them (srsv paper run {name} --budget {budget}) or pass --partial",
                    unfinished.len(),
                    unfinished[0]
                ))
                .into());
            }
            let all = load_groups(&dirs)?;
            // Points not done are left out of every cell.
            let groups: Vec<_> = all
                .into_iter()
                .map(|mut g| {
                    g.runs.retain(|r| r.final_eval.is_some());
                    g
                })
                .filter(|g| !g.runs.is_empty())
                .collect();
            if groups.is_empty() {
                return Err(UsageError("no point is done yet".into()).into());
            }
            // The cached checkpoint evaluations must be of these settings and these weights.
            let mut groups = groups;
            let evaluations = &file.budget(&budget)?.evaluate;
            if !evaluations.is_empty() {
                for g in &mut groups {
                    let mut kept = Vec::new();
                    for r in std::mem::take(&mut g.runs) {
                        match evaluations.iter().find_map(|e| stale(&r, e)) {
                            None => kept.push(r),
                            Some(why) if partial => unfinished.push(format!("{}: {why}", r.path.display())),
                            Some(why) => {
                                return Err(UsageError(format!(
                                    "{}: {why} (srsv paper run {name} --budget {budget} evaluates it)",
                                    r.path.display()
                                ))
                                .into());
                            }
                        }
                    }
                    g.runs = kept;
                }
                groups.retain(|g| !g.runs.is_empty());
                if groups.is_empty() {
                    return Err(UsageError("no run has a current evaluation yet".into()).into());
                }
            }
            // Runs made outside srsv (the original MAT / MAPPO): no final or checkpoint
            // evaluation, only their periodic ones.
            groups.extend(srsv_lab::paper::external_groups(&file, &budget)?);
            let metric = match &file.metric {
                Some(m) => m.clone(),
                None => selection_metric(&groups[0].runs[0].path)?,
            };
            let prov = Provenance {
                commands: vec![
                    format!("srsv paper run {name} --budget {budget} --jobs 2"),
                    format!(
                        "srsv paper report {name} --budget {budget}{}{}{}{}",
                        if sweeps == Path::new(DEFAULT_SWEEPS) {
                            String::new()
                        } else {
                            format!(" --sweeps {}", shell_word(&sweeps.display().to_string()))
                        },
                        if results == default_results {
                            String::new()
                        } else {
                            format!(" --results {}", shell_word(&results.display().to_string()))
                        },
                        if partial { " --partial" } else { "" },
                        trained_at.as_ref().map_or(String::new(), |c| format!(" --trained-at {}", shell_word(c)))
                    ),
                ],
                commit: format!(
                    "{}report written at {}, {}",
                    trained_at.as_ref().map_or(String::new(), |c| format!("runs trained with `{c}`; ")),
                    git_commit(),
                    today()
                ),
                cores: std::thread::available_parallelism().map_or(1, |c| c.get()),
                unfinished,
            };
            let rep = build(&file, &budget, &groups, &metric, &prov)?;
            // marl-eval's export holds the groups whose runs have a final evaluation at their
            // training population (its absolute_metrics): not external runs, nor sweeps whose
            // final evaluation is at other populations only (Table 2 trains 16 and 32 cars and
            // evaluates 8). Made before any file is written: a failure leaves the folder as it was.
            let at_training = |r: &srsv_lab::report::RunData| {
                let n = r.exp.env.agents().ok();
                r.final_eval.as_ref().is_some_and(|f| n.is_some_and(|n| f.contains_key(&n)))
            };
            let (trained_here, left_out): (Vec<srsv_lab::report::Group>, Vec<srsv_lab::report::Group>) =
                groups.iter().cloned().partition(|g| g.runs.iter().all(at_training));
            let marl_json = serde_json::to_string_pretty(&srsv_lab::report::marl_eval_export(&trained_here)?)?;
            std::fs::create_dir_all(&results).map_err(|e| srsv_train::run_dir::user_path_error(&results, e))?;
            let curves = results.join("curves");
            std::fs::create_dir_all(&curves).map_err(|e| srsv_train::run_dir::user_path_error(&curves, e))?;
            let runs: Vec<(String, Vec<PathBuf>)> =
                groups.iter().map(|g| (g.label.clone(), g.runs.iter().map(|r| r.path.clone()).collect())).collect();
            let mut md = rep.markdown.clone();
            md.push_str("\n## Curves (mean and 95% interval over seeds, Student's t)\n\n");
            let mut metrics = vec![metric.clone()];
            if groups[0].runs[0].evals.iter().any(|e| e.metrics.contains_key("dead_ratio")) && metric != "dead_ratio" {
                metrics.push("dead_ratio".into());
            }
            for m in &metrics {
                // A group without the metric (an external run logs only the win rate) is left
                // out of that metric's figure.
                let has = |g: &srsv_lab::report::Group| {
                    g.runs.iter().all(|r| r.evals.iter().any(|e| e.metrics.contains_key(m.as_str())))
                };
                let with: Vec<(String, Vec<PathBuf>)> =
                    groups.iter().zip(&runs).filter(|(g, _)| has(g)).map(|(_, r)| r.clone()).collect();
                if with.is_empty() {
                    continue;
                }
                let p = curves.join(format!("{m}.png"));
                super::signals::remove_on_signal(srsv_lab::render::temp_sibling(&p));
                plot_groups(&with, Some(m), CurveSource::Eval, Band::Ci95, &p)?;
                md.push_str(&format!("![{m}](curves/{m}.png)\n"));
            }
            if !left_out.is_empty() {
                let names: Vec<&str> = left_out.iter().map(|g| g.label.as_str()).collect();
                md.push_str(&format!(
                    "\nmarl-eval's export (`marl_eval.json`, a cross-check) leaves out {}: no final evaluation at the training population.\n",
                    names.join(", ")
                ));
            }
            for (f, text) in [
                ("README.md", md.as_str()),
                ("cells.csv", rep.cells_csv.as_str()),
                ("seeds.csv", rep.seeds_csv.as_str()),
                ("verdicts.csv", rep.verdicts_csv.as_str()),
                ("claims.json", &serde_json::to_string_pretty(&rep.summary).expect("JSON")),
                // marl-eval's cross-check (scripts/marl_eval.py): the Rust bootstrap decides.
                ("marl_eval.json", marl_json.as_str()),
            ] {
                write_atomic(&results.join(f), text.as_bytes())?;
            }
            for d in &dirs {
                let dest = results.join("sweeps").join(d.file_name().expect("a sweep folder name"));
                srsv_lab::paper::archive_sweep(d, &dest)?;
            }
            for (id, v) in &rep.verdicts {
                println!("{id}: {}", v.map_or("not measured", verdict_word));
            }
            println!("wrote {}", results.join("README.md").display());
            Ok(())
        }
    }
}

/// `s` as one shell word for a command line written into a report: as it is when it is plain,
/// else single-quoted.
fn shell_word(s: &str) -> String {
    let plain = !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "/._-+,=:@".contains(c));
    if plain { s.to_string() } else { format!("'{}'", s.replace('\'', "'\\''")) }
}

/// Today's date (UTC), `YYYY-MM-DD`.
fn today() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()[..10].to_string()
}
