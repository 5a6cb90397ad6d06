//! `srsv sweep run` and `srsv sweep status`.

use std::path::{Path, PathBuf};

use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use srsv_lab::slurm::{SlurmOptions, submit};
use srsv_lab::sweep::{PointState, Sweep, SweepDir, status};
use srsv_lab::sweep_runner::{RunOptions, run as run_sweep, run_task};

use super::UsageError;
use super::output::print_table;
use crate::logging;

#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Run (or continue) every point of a sweep file: done points are skipped, interrupted
    /// ones resumed from their latest checkpoint.
    #[command(after_help = "Example:\n  srsv sweep run configs/sweeps/dubins8_srsv_mat.toml --jobs 2")]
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
        /// Train diverged points again (by default a rerun leaves them alone: the same seed
        /// diverges the same way).
        #[arg(long)]
        retry_diverged: bool,
    },
    /// Send the points that are neither done nor queued to Slurm as one job array (one task
    /// per point), and the report as a job that runs after it (afterany).
    #[command(
        after_help = "Example:\n  srsv sweep slurm configs/sweeps/smac3m_srsv_mat.toml --out /shared/sweeps/smac3m \\\n      --partition cpu --time 4:00:00 --cpus-per-task 4 --mem 8G --array-limit 16"
    )]
    Slurm {
        /// Sweep TOML.
        file: PathBuf,
        /// The sweep folder (default: `sweeps/<sweep.name>`; on a cluster: a shared file system).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Accept an edited sweep file that only adds points.
        #[arg(long)]
        extend: bool,
        /// Slurm partition.
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per task (Slurm's format, e.g. 4:00:00).
        #[arg(long)]
        time: Option<String>,
        /// CPUs per task, also each task's `train.threads`.
        #[arg(long, default_value_t = 1)]
        cpus_per_task: usize,
        /// Memory per task (e.g. 8G).
        #[arg(long)]
        mem: Option<String>,
        /// At most this many tasks at once.
        #[arg(long)]
        array_limit: Option<usize>,
        /// Seconds before the time limit at which Slurm sends SIGTERM (the task checkpoints).
        #[arg(long, default_value_t = 120)]
        signal_lead: u32,
        /// Write the scripts into DIR/slurm/ without submitting them.
        #[arg(long)]
        dry_run: bool,
        /// Submit diverged points again.
        #[arg(long)]
        retry_diverged: bool,
    },
    /// Run one point of a sweep folder (what each Slurm array task runs).
    #[command(after_help = "Example:\n  srsv sweep task sweeps/smac3m_srsv_mat mat_seed-2 --threads 4")]
    Task {
        /// Sweep folder.
        dir: PathBuf,
        /// Point name.
        point: String,
        /// Training threads (default: SLURM_CPUS_PER_TASK, else all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Copy a sweep folder without its checkpoints and lock files (what `srsv report`, `srsv
    /// paper report` and `srsv sweep status` read), small enough to commit or to bring back
    /// from a cluster.
    #[command(after_help = "Example:\n  srsv sweep archive /shared/sweeps/smac3m docs/results/sweeps/smac3m")]
    Archive {
        /// The sweep folder.
        dir: PathBuf,
        /// Where the copy goes (created; files there are overwritten).
        dest: PathBuf,
    },
    /// Every point's state, progress, best evaluation and error.
    #[command(after_help = "Example:\n  srsv sweep status sweeps/smac3m_srsv_mat")]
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
        SweepCommand::Run { file, jobs, out, extend, retry_diverged } => {
            run_file(&file, jobs, out, extend, retry_diverged)
        }
        SweepCommand::Slurm {
            file,
            out,
            extend,
            partition,
            time,
            cpus_per_task,
            mem,
            array_limit,
            signal_lead,
            dry_run,
            retry_diverged,
        } => {
            let o = SlurmOptions {
                partition,
                time,
                cpus_per_task,
                mem,
                array_limit,
                signal_lead_s: signal_lead,
                dry_run,
                retry_diverged,
                exe: std::env::current_exe()?,
            };
            slurm_file(&file, out, extend, &o)
        }
        SweepCommand::Task { dir, point, threads } => {
            let dir = SweepDir::existing(&dir)?;
            let threads = threads
                .or_else(|| std::env::var("SLURM_CPUS_PER_TASK").ok().and_then(|v| v.parse().ok()))
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |c| c.get()));
            let stop = super::signals::defer_to_caller();
            let exe = std::env::current_exe()?;
            let outcome = run_task(&dir, &point, threads, &exe, stop)?;
            if let Some(sig) = outcome.signal {
                eprintln!("{point}: interrupted by signal {sig}; submit the sweep again to continue it");
                std::process::exit(128 + sig);
            }
            let (_, rows) = status(&dir)?;
            let row = rows.iter().find(|r| r.name == point).expect("the point exists");
            match row.state {
                PointState::Done => {
                    println!("{point}: done");
                    Ok(())
                }
                PointState::Interrupted => {
                    eprintln!("{point}: interrupted ({})", row.error.clone().unwrap_or_default());
                    std::process::exit(143);
                }
                PointState::Diverged => {
                    eprintln!("error: {point}: diverged ({})", row.error.clone().unwrap_or_default());
                    std::process::exit(srsv_train::error::DIVERGED_EXIT_CODE.into());
                }
                other => anyhow::bail!("{point}: {} ({})", other.name(), row.error.clone().unwrap_or_default()),
            }
        }
        SweepCommand::Archive { dir, dest } => {
            let dir = SweepDir::existing(&dir)?;
            srsv_train::run_dir::check_output_dir(&dest)?;
            srsv_lab::paper::archive_sweep(dir.path(), &dest)?;
            println!("archived {} -> {}", dir.path().display(), dest.display());
            Ok(())
        }
        SweepCommand::Status { dir, json } => {
            let dir = SweepDir::existing(&dir)?;
            let (index, rows) = status(&dir)?;
            // The metric that picks each run's `best` (the env's selection metric).
            let selection = index.points.first().and_then(|p| {
                let exp = srsv_train::config::Experiment::load(&dir.config(&p.point.name), &[]).ok()?;
                Some(exp.env.build().ok()?.spec().selection_metric.clone())
            });
            if json {
                let out = serde_json::json!({
                    "name": index.name, "file_sha256": index.file_sha256, "eval": index.eval,
                    "selection_metric": selection, "points": rows,
                });
                println!("{out}");
                return Ok(());
            }
            let best = format!("best {} (epoch)", selection.as_deref().unwrap_or("selection metric"));
            let header: Vec<String> =
                ["point", "group", "state", "epoch", "env steps", &best, "note"].map(String::from).to_vec();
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
                        [r.slurm.clone(), r.error.clone()].into_iter().flatten().collect::<Vec<_>>().join("; "),
                    ]
                })
                .collect();
            println!(
                "{} · {} points · sweep file sha256 {}",
                index.name,
                rows.len(),
                index.file_sha256.get(..12).unwrap_or(&index.file_sha256)
            );
            print_table(&header, &table);
            Ok(())
        }
    }
}

/// `srsv sweep run FILE`: runs (or continues) every point of a sweep file into `out` (default
/// `sweeps/<name>`).
pub fn run_file(
    file: &Path,
    jobs: usize,
    out: Option<PathBuf>,
    extend: bool,
    retry_diverged: bool,
) -> anyhow::Result<()> {
    if jobs == 0 {
        return Err(UsageError("--jobs must be at least 1".into()).into());
    }
    let sweep = Sweep::load(file)?;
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
    let o = RunOptions { dir: &dir, sweep: &sweep, jobs, extend, retry_diverged, exe, stop, progress: bar.clone() };
    let outcome = run_sweep(&o)?;
    bar.finish_and_clear();
    println!(
        "{}: {} done, {} failed, {} interrupted, {} diverged, {} pending (srsv sweep status {})",
        dir.path().display(),
        outcome.done,
        outcome.failed,
        outcome.interrupted,
        outcome.diverged,
        outcome.pending,
        dir.path().display()
    );
    if let Some(sig) = outcome.signal {
        eprintln!("interrupted by signal {sig}: run the same command again to continue");
        std::process::exit(128 + sig);
    }
    let unfinished = outcome.failed + outcome.interrupted + outcome.diverged;
    if unfinished > 0 {
        anyhow::bail!(
            "{unfinished} of {} points did not finish (srsv sweep status {})",
            unfinished + outcome.done + outcome.pending,
            dir.path().display()
        );
    }
    Ok(())
}

/// `srsv sweep slurm FILE`: submits the points that are neither done nor queued.
pub fn slurm_file(file: &Path, out: Option<PathBuf>, extend: bool, o: &SlurmOptions) -> anyhow::Result<()> {
    let sweep = Sweep::load(file)?;
    let dir = SweepDir::at(&out.unwrap_or_else(|| PathBuf::from("sweeps").join(&sweep.name)));
    let sub = submit(&dir, &sweep, extend, o)?;
    if sub.points.is_empty() {
        println!("{}: nothing to submit (every point is done or queued)", dir.path().display());
        return Ok(());
    }
    let script = sub.script.as_ref().expect("a script for the points");
    match (&sub.array_job, &sub.report_job) {
        (Some(a), Some(r)) => println!(
            "submitted {} point(s) as job array {a} ({}), report job {r} after it; srsv sweep status {}",
            sub.points.len(),
            script.display(),
            dir.path().display()
        ),
        _ => println!(
            "dry run: wrote {} and {} for {} point(s); submit with: sbatch {}",
            script.display(),
            sub.report_script.as_ref().expect("a report script").display(),
            sub.points.len(),
            script.display()
        ),
    }
    Ok(())
}
