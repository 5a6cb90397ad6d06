//! `srsv plot`.

use std::path::PathBuf;

use clap::Args;
use srsv_lab::plot::{CurveSource, plot};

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
    /// `train` (metrics.csv, every epoch) or `eval` (eval.jsonl, greedy evaluations).
    #[arg(long, default_value = "train", value_parser = ["train", "eval"])]
    source: String,
}

pub fn run(a: PlotArgs) -> anyhow::Result<()> {
    let source = match a.source.as_str() {
        "train" => CurveSource::Train,
        "eval" => CurveSource::Eval,
        other => return Err(UsageError(format!("--source {other}: expected train or eval")).into()),
    };
    srsv_train::run_dir::check_output_file(&a.output)?;
    plot(&a.runs, a.metric.as_deref(), source, &a.output)?;
    println!("wrote {}", a.output.display());
    Ok(())
}
