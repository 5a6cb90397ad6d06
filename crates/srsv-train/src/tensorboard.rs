//! TensorBoard event files beside `metrics.csv` and `eval.jsonl` (`train.tensorboard`, on by
//! default): `RUN/tensorboard/events.out.tfevents.srsv`, one scalar per column and epoch, the
//! step being the env steps trained so far (the x-axis of every MARL paper's curves).
//!
//! Tags: `train/<column>` for the rollout and update columns of `metrics.csv`, `time/<column>`
//! for its time columns, `eval/<metric>` and `eval/<metric>_std` for each periodic evaluation.
//!
//! The file is derived from the two text files, which stay the record: every start of a run
//! (fresh or resumed) writes it afresh from them (a resume has just trimmed them to its
//! checkpoint, so the file never holds an epoch the checkpoint does not), then appends as the
//! run goes, each event flushed as it is written. It is built under a temporary name without
//! `tfevents` in it (a TensorBoard watching the folder never reads half a file) and renamed.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use syntaxdot_summary::SummaryWriter;

use crate::error::{Error, Result};
use crate::run_dir::TIME_COLUMNS;
use crate::run_dir::{EVAL_FILE, METRICS_FILE, RunDir, create_exclusive};

/// The run's TensorBoard folder.
pub const TB_DIR: &str = "tensorboard";
/// The event file in it (TensorBoard reads every file whose name holds `tfevents`).
pub const TB_FILE: &str = "events.out.tfevents.srsv";
/// The event file while it is rebuilt.
const TB_TMP: &str = ".events.tmp";

/// The tag of a `metrics.csv` column, `None` for the step and epoch columns.
pub fn metric_tag(column: &str) -> Option<String> {
    match column {
        "epoch" | "env_steps" => None,
        c if TIME_COLUMNS.contains(&c) => Some(format!("time/{c}")),
        c => Some(format!("train/{c}")),
    }
}

/// An open event file.
pub struct Board {
    writer: SummaryWriter<BufWriter<File>>,
    path: PathBuf,
}

impl Board {
    /// Writes `RUN/tensorboard/events.out.tfevents.srsv` afresh from the run's `metrics.csv`
    /// and `eval.jsonl` and keeps it open for the epochs to come.
    pub fn open(run: &RunDir) -> Result<Board> {
        let dir = run.file(TB_DIR);
        match std::fs::symlink_metadata(&dir) {
            Ok(m) if m.is_dir() => {}
            Ok(_) => return Err(Error::input(format!("{}: not a folder", dir.display()))),
            Err(_) => std::fs::create_dir(&dir).map_err(|e| Error::io(&dir, e))?,
        }
        let path = dir.join(TB_FILE);
        let tmp = dir.join(TB_TMP);
        // A leftover of a killed rebuild is removed, never followed.
        if std::fs::symlink_metadata(&tmp).is_ok() {
            std::fs::remove_file(&tmp).map_err(|e| Error::io(&tmp, e))?;
        }
        let file = create_exclusive(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let writer = SummaryWriter::new(BufWriter::new(file)).map_err(|e| Error::io(&tmp, e))?;
        let mut board = Board { writer, path: tmp.clone() };
        board.replay(run)?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
        board.path = path;
        Ok(board)
    }

    fn replay(&mut self, run: &RunDir) -> Result<()> {
        let metrics = run.file(METRICS_FILE);
        let bad = |p: &Path, e: csv::Error| Error::input(format!("{}: {e}", p.display()));
        let mut reader = csv::Reader::from_path(&metrics).map_err(|e| bad(&metrics, e))?;
        let columns: Vec<String> = reader.headers().map_err(|e| bad(&metrics, e))?.iter().map(String::from).collect();
        for record in reader.records() {
            let record = record.map_err(|e| bad(&metrics, e))?;
            let row: Vec<&str> = record.iter().collect();
            self.metrics_row(&columns, &row)?;
        }
        let evals = run.file(EVAL_FILE);
        let text = std::fs::read_to_string(&evals).map_err(|e| Error::io(&evals, e))?;
        // A damaged line was reported and dropped by the resume that trimmed the file.
        for line in text.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()) {
            self.eval_line(&line)?;
        }
        Ok(())
    }

    fn scalar(&mut self, tag: String, step: i64, value: f32) -> Result<()> {
        self.writer.write_scalar(tag, step, value).map_err(|e| Error::io(&self.path, e))
    }

    /// One row of `metrics.csv` (`columns` its header): every column but the step and the
    /// epoch, at the row's `env_steps`; an empty cell (a mean over no episode) is left out.
    pub fn metrics_row<S: AsRef<str>>(&mut self, columns: &[String], row: &[S]) -> Result<()> {
        let cell = |name: &str| columns.iter().position(|c| c == name).and_then(|i| row.get(i)).map(|s| s.as_ref());
        let Some(step) = cell("env_steps").and_then(|s| s.parse::<i64>().ok()) else {
            return Err(Error::input(format!("{}: a row without env_steps", self.path.display())));
        };
        for (column, value) in columns.iter().zip(row) {
            if let (Some(tag), Ok(v)) = (metric_tag(column), value.as_ref().parse::<f32>()) {
                self.scalar(tag, step, v)?;
            }
        }
        Ok(())
    }

    /// One line of `eval.jsonl`: each metric's mean and spread at the line's `env_steps`.
    pub fn eval_line(&mut self, line: &serde_json::Value) -> Result<()> {
        let Some(step) = line["env_steps"].as_i64() else { return Ok(()) };
        if let Some(metrics) = line["metrics"].as_object() {
            for (name, m) in metrics {
                if let Some(mean) = m["mean"].as_f64() {
                    self.scalar(format!("eval/{name}"), step, mean as f32)?;
                }
                if let Some(std) = m["std"].as_f64() {
                    self.scalar(format!("eval/{name}_std"), step, std as f32)?;
                }
            }
        }
        Ok(())
    }
}
