//! `srsv train`.

use std::path::PathBuf;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use srsv_train::config::Experiment;
use srsv_train::run_dir::{CONFIG_FILE, LOG_FILE, RunDir};
use srsv_train::trainer::{TrainRun, train};

use super::{UsageError, signals};
use crate::logging;

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("start").required(true).args(["config", "resume"])))]
pub struct TrainArgs {
    /// Experiment TOML (see configs/): a new run.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Continue a run from its latest checkpoint (from epoch 0 if it was killed before one).
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// Override a key, e.g. `--set ppo.lr=3e-4` (repeatable). On resume only `train.epochs`,
    /// `train.eval_every`, `train.checkpoint_every` and `train.threads` may change.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Remove a key of the config file before the `--set`s, so it takes its default (or its
    /// profile's), e.g. `--unset model.value` (repeatable; a whole section too). New runs only.
    #[arg(long, value_name = "KEY", conflicts_with = "resume")]
    unset: Vec<String>,
    /// Run name (default: the config file's stem); the folder is `<runs>/<name>-<time>`.
    #[arg(long)]
    name: Option<String>,
    /// Master seed (same as `--set train.seed=S`).
    #[arg(long)]
    seed: Option<u64>,
    /// Folder that holds the runs.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// The run folder itself, exactly this path (no time stamp; it must not exist). Used by
    /// `srsv sweep` for its fixed run names.
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["resume", "name"])]
    out: Option<PathBuf>,
    /// Refuse a run whose memory estimate is above this (e.g. `8G`, `512M`); the memory
    /// available is always a limit.
    #[arg(long, value_name = "SIZE", value_parser = super::parse_max_memory)]
    max_memory: Option<u64>,
}

/// Keys that may change when resuming (they do not alter the trajectory of the run).
const RESUMABLE_KEYS: &[&str] = &["train.epochs", "train.eval_every", "train.checkpoint_every", "train.threads"];

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let limit = srsv_train::memory::Limit { max: a.max_memory };
    // Everything is checked before anything is written: a new run folder is created only for
    // a config whose env and device work here; a resumed run's config is rewritten and its log
    // opened only once its checkpoint has loaded (`before_writes`).
    let (run, exp, resume, _lock) = match (&a.config, &a.resume) {
        (Some(cfg), None) => {
            let mut sets = a.sets.clone();
            if let Some(s) = a.seed {
                sets.push(format!("train.seed={s}"));
            }
            let exp = Experiment::load_unset(cfg, &sets, &a.unset)?;
            exp.env.build()?;
            srsv_train::ppo::named_device(&exp.train.device)?;
            srsv_train::trainer::check_threads(exp.train.threads)?;
            srsv_train::trainer::check_memory(&exp, limit)?;
            let run = match &a.out {
                Some(out) => RunDir::create_at(out)?,
                None => {
                    let name = a
                        .name
                        .clone()
                        .unwrap_or_else(|| cfg.file_stem().map_or("run".into(), |s| s.to_string_lossy().into_owned()));
                    RunDir::create(&a.runs, &name)?
                }
            };
            let lock = run.lock()?;
            (run, exp, false, lock)
        }
        (None, Some(dir)) => {
            if a.seed.is_some() || a.name.is_some() {
                return Err(UsageError("--seed and --name cannot change when resuming".into()).into());
            }
            if let Some(s) =
                a.sets.iter().find(|s| !RESUMABLE_KEYS.iter().any(|k| s.trim_start().starts_with(&format!("{k}="))))
            {
                return Err(UsageError(format!(
                    "--set {s}: only {} may change when resuming (start a new run to change anything else)",
                    RESUMABLE_KEYS.join(", ")
                ))
                .into());
            }
            let run = RunDir::existing(dir)?;
            let lock = run.lock()?;
            let exp = Experiment::load_run(&run.file(CONFIG_FILE), &a.sets)?;
            srsv_train::ppo::named_device(&exp.train.device)?;
            srsv_train::trainer::check_threads(exp.train.threads)?;
            // Killed before its first checkpoint: nothing was trained, so it starts from epoch 0
            // with its stored config (the same numbers as an uninterrupted run). A checkpoint
            // that exists but is damaged is not this case: the trainer falls back or refuses.
            let started = run.has_checkpoints();
            if !started {
                exp.env.build()?;
                srsv_train::trainer::check_memory(&exp, limit)?;
                tracing::info!("{} has no checkpoint yet: training it from epoch 0", run.path().display());
            }
            (run, exp, started, lock)
        }
        _ => unreachable!("clap enforces exactly one of --config and --resume"),
    };
    signals::set_resume_hint(run.path().to_path_buf());
    let bar = logging::bars().add(ProgressBar::new(exp.train.epochs as u64));
    bar.set_style(
        ProgressStyle::with_template("epoch {pos}/{len} [{bar:30}] {msg} | {elapsed_precise} ETA {eta_precise}")
            .expect("valid template"),
    );
    // Set once the trainer starts writing: a new run folder that fails before that holds
    // nothing of value and is removed, so the same --out can be used again.
    let wrote = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let before_writes = {
        let (run, exp, wrote) = (run.clone(), exp.clone(), wrote.clone());
        Box::new(move || -> srsv_train::Result<()> {
            wrote.store(true, std::sync::atomic::Ordering::SeqCst);
            if resume {
                // The extended limits become part of the run's config (the trainer has checked
                // that they only extend it).
                srsv_train::run_dir::write_atomic(&run.file(CONFIG_FILE), exp.to_toml().as_bytes())?;
            }
            logging::log_to_file(&run.file(LOG_FILE)).map_err(|e| srsv_train::Error::io(run.file(LOG_FILE), e))?;
            tracing::info!("run folder {}", run.path().display());
            Ok(())
        })
    };
    let created = a.config.is_some();
    let summary = match train(TrainRun { run: &run, exp: &exp, resume, progress: bar, before_writes }) {
        Ok(s) => s,
        Err(e) => {
            if created && !wrote.load(std::sync::atomic::Ordering::SeqCst) {
                drop(_lock);
                if srsv_train::run_dir::unstarted(run.path()).is_ok() {
                    let _ = std::fs::remove_dir_all(run.path());
                }
            }
            return Err(e.into());
        }
    };
    let eval = summary
        .last_eval
        .as_ref()
        .map(|r| r.metrics.iter().map(|(k, s)| format!("{k} {s:.3}")).collect::<Vec<_>>().join(", "))
        .unwrap_or_default();
    println!("finished {} epochs ({} env steps) in {}", summary.epochs, summary.env_steps, run.path().display());
    if !eval.is_empty() {
        println!("last evaluation: {eval}");
    }
    Ok(())
}
