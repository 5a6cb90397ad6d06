//! `srsv train`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use srsv_train::config::Experiment;
use srsv_train::run_dir::{CONFIG_FILE, LOG_FILE, RunDir};
use srsv_train::trainer::{TrainRun, train};

use super::UsageError;
use crate::logging;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Experiment TOML (see configs/).
    #[arg(long, value_name = "FILE", conflicts_with = "resume", required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Continue an interrupted run from its latest checkpoint.
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// Override a key, e.g. `--set ppo.lr=3e-4` (repeatable). On resume only `train.epochs`,
    /// `train.eval_every`, `train.checkpoint_every` and `train.threads` may change.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Run name (default: the config file's stem); the folder is `<runs>/<name>-<time>`.
    #[arg(long)]
    name: Option<String>,
    /// Master seed (same as `--set train.seed=S`).
    #[arg(long)]
    seed: Option<u64>,
    /// Folder that holds the runs.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
}

/// Keys that may change when resuming (they do not alter the trajectory of the run).
const RESUMABLE_KEYS: &[&str] = &["train.epochs", "train.eval_every", "train.checkpoint_every", "train.threads"];

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C aborts at once.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            tracing::warn!("interrupted: finishing this step, writing a checkpoint (Ctrl-C again to abort)");
        });
    }
    let (run, exp, resume) = match (&a.config, &a.resume) {
        (Some(cfg), None) => {
            let mut sets = a.sets.clone();
            if let Some(s) = a.seed {
                sets.push(format!("train.seed={s}"));
            }
            let exp = Experiment::load(cfg, &sets)?;
            // Fail before creating the run folder if the env cannot be built here.
            exp.env.build()?;
            let name = a
                .name
                .clone()
                .unwrap_or_else(|| cfg.file_stem().map_or("run".into(), |s| s.to_string_lossy().into_owned()));
            let run = RunDir::create(&a.runs, &name)?;
            (run, exp, false)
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
            let run = RunDir::open(dir)?;
            let exp = Experiment::load_run(&run.file(CONFIG_FILE), &a.sets)?;
            // The extended limits become part of the run's config.
            srsv_train::run_dir::write_atomic(&run.file(CONFIG_FILE), exp.to_toml().as_bytes())?;
            (run, exp, true)
        }
        _ => unreachable!("clap enforces exactly one of --config and --resume"),
    };
    logging::log_to_file(&run.file(LOG_FILE))?;
    tracing::info!("run folder {}", run.path().display());
    let bar = logging::bars().add(ProgressBar::new(exp.train.epochs as u64));
    bar.set_style(
        ProgressStyle::with_template("epoch {pos}/{len} [{bar:30}] {msg} | {elapsed_precise} ETA {eta_precise}")
            .expect("valid template"),
    );
    let summary = train(TrainRun { run: &run, exp: &exp, resume, progress: bar, stop })?;
    let eval = summary
        .last_eval
        .as_ref()
        .map(|r| r.metrics.iter().map(|(k, s)| format!("{k} {s:.3}")).collect::<Vec<_>>().join(", "))
        .unwrap_or_default();
    if summary.interrupted {
        println!(
            "interrupted after epoch {} ({} env steps); continue with: srsv train --resume {}",
            summary.epochs,
            summary.env_steps,
            run.path().display()
        );
    } else {
        println!("finished {} epochs ({} env steps) in {}", summary.epochs, summary.env_steps, run.path().display());
        if !eval.is_empty() {
            println!("last evaluation: {eval}");
        }
    }
    Ok(())
}
