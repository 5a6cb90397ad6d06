//! `srsv plot`.

use std::path::PathBuf;

use clap::Args;
use srsv_lab::plot::{CurveSource, plot, primary_metric, read_curve};

use super::UsageError;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Run folders.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Output image, `.png` or `.svg`.
    #[arg(short, long)]
    output: PathBuf,
    /// Column to draw (default: the env's primary metric, e.g. reach_ratio or win_rate).
    #[arg(long)]
    metric: Option<String>,
    /// `train` (metrics.csv, every epoch) or `eval` (eval.jsonl, greedy evaluations). Default:
    /// `train`, or `eval` when no training episode of a run has finished yet (a short run).
    #[arg(long, value_parser = ["train", "eval"])]
    source: Option<String>,
}

pub fn run(a: PlotArgs) -> anyhow::Result<()> {
    srsv_train::run_dir::check_output_file(&a.output)?;
    if let Some(r) = a.runs.iter().find(|r| !r.is_dir()) {
        return Err(UsageError(format!("{}: no such run folder", r.display())).into());
    }
    let source = match a.source.as_deref() {
        Some("train") => CurveSource::Train,
        Some("eval") => CurveSource::Eval,
        Some(other) => return Err(UsageError(format!("--source {other}: expected train or eval")).into()),
        None => {
            let Some(first) = a.runs.first() else {
                return Err(UsageError("give at least one run folder".into()).into());
            };
            let metric = match &a.metric {
                Some(m) => m.clone(),
                None => primary_metric(first)?,
            };
            // A run shorter than one episode has no training episode to draw: its periodic
            // evaluations still make a curve.
            let empty: Vec<&PathBuf> =
                a.runs.iter().filter(|r| read_curve(r, &metric, CurveSource::Train).is_err()).collect();
            if empty.is_empty() {
                CurveSource::Train
            } else if a.runs.iter().all(|r| read_curve(r, &metric, CurveSource::Eval).is_ok()) {
                eprintln!(
                    "note: no training episode of {} has finished yet: drawing the periodic evaluations (--source eval)",
                    empty[0].display()
                );
                CurveSource::Eval
            } else {
                return Err(UsageError(format!(
                    "{}: no `{metric}` to draw yet, neither from a finished training episode nor from an evaluation (train longer, or set train.eval_every)",
                    empty[0].display()
                ))
                .into());
            }
        }
    };
    super::signals::remove_on_signal(srsv_lab::render::temp_sibling(&a.output));
    plot(&a.runs, a.metric.as_deref(), source, &a.output)?;
    println!("wrote {}", a.output.display());
    Ok(())
}
