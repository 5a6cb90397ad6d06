//! `srsv sweep run` and `srsv sweep status`.

use std::path::PathBuf;

use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use srsv_train::sweep::{Sweep, SweepDir, status};
use srsv_train::sweep_runner::{RunOptions, run as run_sweep};

use super::UsageError;
use super::output::print_table;
use crate::logging;

#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Run (or continue) every point of a sweep file: done points are skipped, interrupted
    /// ones resumed from their latest checkpoint.
    Run {
        /// Sweep TOML (see configs/sweeps/).
        file: PathBuf,
        /// Runs at a time (each gets cores / K threads).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// The sweep folder (default: `sweeps/<sweep.name>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Accept an edited sweep file that only adds points, and run them.
        #[arg(long)]
        extend: bool,
    },
    /// Every point's state, progress, best evaluation and error.
    Status {
        /// Sweep folder.
        dir: PathBuf,
        /// One JSON object on stdout instead of a table.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(what: SweepCommand) -> anyhow::Result<()> {
    match what {
        SweepCommand::Run { file, jobs, out, extend } => {
            if jobs == 0 {
                return Err(UsageError("--jobs must be at least 1".into()).into());
            }
            let sweep = Sweep::load(&file)?;
            let dir = SweepDir::at(&out.unwrap_or_else(|| PathBuf::from("sweeps").join(&sweep.name)));
            let stop = super::signals::defer_to_caller();
            let bar = logging::bars().add(ProgressBar::new(1));
            bar.set_style(
                ProgressStyle::with_template(
                    "sweep [{bar:30}] {human_pos}/{human_len} env steps | {msg} | {elapsed_precise} ETA {eta_precise}",
                )
                .expect("valid template"),
            );
            let exe = std::env::current_exe()?;
            let o = RunOptions { dir: &dir, sweep: &sweep, jobs, extend, exe, stop, progress: bar.clone() };
            let outcome = run_sweep(&o)?;
            bar.finish_and_clear();
            println!(
                "{}: {} done, {} failed, {} interrupted, {} pending (srsv sweep status {})",
                dir.path().display(),
                outcome.done,
                outcome.failed,
                outcome.interrupted,
                outcome.pending,
                dir.path().display()
            );
            if let Some(sig) = outcome.signal {
                eprintln!("interrupted by signal {sig}: run the same command again to continue");
                std::process::exit(128 + sig);
            }
            if outcome.failed + outcome.interrupted > 0 {
                anyhow::bail!(
                    "{} of {} points did not finish (srsv sweep status {})",
                    outcome.failed + outcome.interrupted,
                    outcome.done + outcome.failed + outcome.interrupted + outcome.pending,
                    dir.path().display()
                );
            }
            Ok(())
        }
        SweepCommand::Status { dir, json } => {
            let dir = SweepDir::existing(&dir)?;
            let (index, rows) = status(&dir)?;
            if json {
                let out = serde_json::json!({
                    "name": index.name, "file_sha256": index.file_sha256, "eval": index.eval, "points": rows,
                });
                println!("{out}");
                return Ok(());
            }
            let header: Vec<String> =
                ["point", "group", "state", "epoch", "env steps", "best (epoch)", "note"].map(String::from).to_vec();
            let table: Vec<Vec<String>> = rows
                .iter()
                .map(|r| {
                    vec![
                        r.name.clone(),
                        r.group.clone(),
                        r.state.name().to_string(),
                        format!("{}/{}", r.epoch, r.epochs),
                        r.env_steps.to_string(),
                        r.best.map_or("-".into(), |(e, v)| format!("{v:.3} ({e})")),
                        r.error.clone().unwrap_or_default(),
                    ]
                })
                .collect();
            println!("{} · {} points · sweep file sha256 {}", index.name, rows.len(), &index.file_sha256[..12]);
            print_table(&header, &table);
            Ok(())
        }
    }
}
