//! `srsv plot`: learning curves of one or more runs (metric vs env steps) with plotters.
//!
//! Runs whose resolved configs are equal apart from the seed form one group, drawn as the mean
//! with a ± std band; other runs get one line each.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::render::{Drawing, draw_to_file};
use srsv_train::config::Experiment;
use srsv_train::error::{Error, Result};
use srsv_train::run_dir::{CONFIG_FILE, EVAL_FILE, METRICS_FILE};

/// Where the curve comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CurveSource {
    /// `metrics.csv` (training episodes, every epoch).
    Train,
    /// `eval.jsonl` (periodic greedy evaluation, means).
    Eval,
}

/// One run's curve.
#[derive(Clone, Debug)]
pub struct Curve {
    /// Run folder name.
    pub name: String,
    /// (env steps, value) points.
    pub points: Vec<(f64, f64)>,
}

/// The spec of a run's env.
fn env_spec(run: &Path) -> Result<srsv_envs::EnvSpec> {
    let exp = Experiment::load_run(&run.join(CONFIG_FILE), &[])?;
    Ok(exp.env.build()?.spec().clone())
}

/// The env's primary metric for a run (what `plot` draws by default).
pub fn primary_metric(run: &Path) -> Result<String> {
    Ok(env_spec(run)?.primary_metric)
}

/// The env's selection metric for a run (the one that picks its `best` checkpoint: DubinsCar's
/// success ratio, SMAC's win rate), what a report shows by default.
pub fn selection_metric(run: &Path) -> Result<String> {
    Ok(env_spec(run)?.selection_metric)
}

/// Reads `metric` of a run.
pub fn read_curve(run: &Path, metric: &str, source: CurveSource) -> Result<Curve> {
    let name = run.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| run.display().to_string());
    let mut points = Vec::new();
    match source {
        CurveSource::Train => {
            let path = run.join(METRICS_FILE);
            let mut rdr =
                csv::Reader::from_path(&path).map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
            let headers = rdr.headers().map_err(|e| Error::input(format!("{}: {e}", path.display())))?.clone();
            let col = |c: &str| headers.iter().position(|h| h == c);
            let (Some(xs), Some(ys)) = (col("env_steps"), col(metric)) else {
                let known: Vec<&str> = headers.iter().collect();
                return Err(Error::input(format!(
                    "{}: no column `{metric}` (columns: {})",
                    path.display(),
                    known.join(", ")
                )));
            };
            for (k, rec) in rdr.records().enumerate() {
                let rec = rec.map_err(|e| Error::input(format!("{}: row {}: {e}", path.display(), k + 2)))?;
                let x: f64 = rec.get(xs).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
                let y: f64 = rec.get(ys).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
                if x.is_finite() && y.is_finite() {
                    points.push((x, y));
                }
            }
        }
        CurveSource::Eval => {
            let path = run.join(EVAL_FILE);
            let text = std::fs::read_to_string(&path).map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
            for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
                let v: serde_json::Value = serde_json::from_str(line)
                    .map_err(|e| Error::input(format!("{}:{}: {e}", path.display(), k + 1)))?;
                if let (Some(x), Some(y)) = (v["env_steps"].as_f64(), v["metrics"][metric]["mean"].as_f64()) {
                    points.push((x, y));
                }
            }
        }
    }
    if points.is_empty() {
        return Err(Error::input(format!("{}: no values of `{metric}` yet", run.display())));
    }
    Ok(Curve { name, points })
}

/// A group of runs with the same config but the seed.
#[derive(Clone, Debug)]
struct Group {
    label: String,
    /// (x, mean, std) at the steps every run of the group has.
    points: Vec<(f64, f64, f64)>,
    runs: usize,
}

fn config_key(run: &Path) -> Option<String> {
    let mut exp = Experiment::load_run(&run.join(CONFIG_FILE), &[]).ok()?;
    exp.train.seed = 0;
    // The thread count changes speed, never the numbers: runs that differ only in it are seeds
    // of one experiment.
    exp.train.threads = 0;
    Some(exp.to_toml())
}

/// The band drawn around a group's mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Band {
    /// ± the population standard deviation over seeds.
    Std,
    /// The 95% confidence interval of the mean over seeds (Student's t).
    Ci95,
}

/// Runs grouped by config (all but the seed and the thread count), labelled by their first
/// run's folder name.
fn config_groups(runs: &[PathBuf]) -> Vec<(String, Vec<PathBuf>)> {
    let keys: Vec<Option<String>> = runs.iter().map(|r| config_key(r)).collect();
    let mut out: Vec<(String, Vec<PathBuf>)> = Vec::new();
    let mut taken = vec![false; runs.len()];
    for i in 0..runs.len() {
        if taken[i] {
            continue;
        }
        let members: Vec<usize> =
            (i..runs.len()).filter(|&j| !taken[j] && keys[j].is_some() && keys[j] == keys[i]).collect();
        let members = if members.is_empty() { vec![i] } else { members };
        for &j in &members {
            taken[j] = true;
        }
        let name = runs[i]
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| runs[i].display().to_string());
        out.push((name, members.iter().map(|&j| runs[j].clone()).collect()));
    }
    out
}

/// A group's mean and band at the steps every run of it has.
fn group_curve(label: &str, curves: &[Curve], band: Band) -> Group {
    let first = &curves[0];
    let mut pts = Vec::new();
    for (k, &(x, _)) in first.points.iter().enumerate() {
        let ys: Vec<f64> = curves.iter().filter_map(|c| c.points.get(k).filter(|p| p.0 == x).map(|p| p.1)).collect();
        if ys.len() == curves.len() {
            let s = srsv_train::stats::Summary::of(&ys);
            let half = match band {
                Band::Std => s.std,
                // Sample std (n - 1) for the interval of the mean.
                Band::Ci95 if s.n > 1 => {
                    crate::seed_stats::t975((s.n - 1) as f64) * s.std * (s.n as f64 / (s.n - 1) as f64).sqrt()
                        / (s.n as f64).sqrt()
                }
                Band::Ci95 => 0.0,
            };
            pts.push((x, s.mean, half));
        }
    }
    let label = if curves.len() > 1 {
        let what = match band {
            Band::Std => "mean ± std",
            Band::Ci95 => "mean, 95% CI",
        };
        format!("{label} ({what}, {} seeds)", curves.len())
    } else {
        label.to_string()
    };
    Group { label, points: pts, runs: curves.len() }
}

/// The largest magnitude a curve may reach (the axes' span must stay a finite number).
const MAX_DRAWN: f64 = 1e100;

struct Plot {
    metric: String,
    groups: Vec<Group>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Axis label for an env-step count: `0`, `250k`, `1.5M`.
pub fn steps_label(x: f64) -> String {
    let trim = |v: f64| format!("{v:.2}").trim_end_matches('0').trim_end_matches('.').to_string();
    if x.abs() >= 1e6 {
        format!("{}M", trim(x / 1e6))
    } else if x.abs() >= 1e3 {
        format!("{}k", trim(x / 1e3))
    } else {
        trim(x)
    }
}

impl Drawing for Plot {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> std::result::Result<(), String> {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
        root.fill(&WHITE).map_err(e)?;
        let all = self.groups.iter().flat_map(|g| g.points.iter());
        let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, m, s) in all {
            x1 = x1.max(x);
            y0 = y0.min(m - s);
            y1 = y1.max(m + s);
        }
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.05).max(1e-6);
        let mut chart = ChartBuilder::on(root)
            .caption(format!("{} vs env steps", self.metric), ("sans-serif", 20))
            .margin(14)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..x1 * 1.02, (y0 - pad)..(y1 + pad))
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .x_label_formatter(&|x| steps_label(*x))
            .y_desc(self.metric.as_str())
            .draw()
            .map_err(e)?;
        for (k, g) in self.groups.iter().enumerate() {
            let col = PALETTE[k % PALETTE.len()];
            if g.runs > 1 {
                let mut band: Vec<(f64, f64)> = g.points.iter().map(|&(x, m, s)| (x, m + s)).collect();
                band.extend(g.points.iter().rev().map(|&(x, m, s)| (x, m - s)));
                chart.draw_series(std::iter::once(Polygon::new(band, col.mix(0.2).filled()))).map_err(e)?;
            }
            chart
                .draw_series(LineSeries::new(g.points.iter().map(|&(x, m, _)| (x, m)), col.stroke_width(2)))
                .map_err(e)?
                .label(g.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(e)?;
        Ok(())
    }
}

/// Draws `metric` (default: the first run's primary metric) of `runs` into `out`, runs whose
/// configs differ only in the seed drawn as one mean with a ± std band.
pub fn plot(runs: &[PathBuf], metric: Option<&str>, source: CurveSource, out: &Path) -> Result<()> {
    for r in runs {
        if !r.join(CONFIG_FILE).is_file() {
            return Err(Error::input(format!("{} is not a run folder (no {CONFIG_FILE})", r.display())));
        }
    }
    plot_groups(&config_groups(runs), metric, source, Band::Std, out)
}

/// Draws `metric` of labelled groups of runs (mean and `band` over each group's runs).
pub fn plot_groups(
    groups: &[(String, Vec<PathBuf>)],
    metric: Option<&str>,
    source: CurveSource,
    band: Band,
    out: &Path,
) -> Result<()> {
    crate::render::ImageFormat::of(out)?;
    let Some(first) = groups.iter().find_map(|(_, r)| r.first()) else {
        return Err(Error::input("give at least one run folder"));
    };
    let metric = match metric {
        Some(m) => m.to_string(),
        None => primary_metric(first)?,
    };
    let mut drawn = Vec::new();
    for (label, runs) in groups.iter().filter(|(_, r)| !r.is_empty()) {
        let curves = runs.iter().map(|r| read_curve(r, &metric, source)).collect::<Result<Vec<_>>>()?;
        drawn.push(group_curve(label, &curves, band));
    }
    // Axes span the values: a span that is not a finite number (values near ±1e308) would make
    // the tick search run forever.
    let extreme = drawn
        .iter()
        .flat_map(|g| g.points.iter())
        .flat_map(|&(x, m, s)| [x, m - s, m + s])
        .find(|v| !v.is_finite() || v.abs() > MAX_DRAWN);
    if let Some(v) = extreme {
        return Err(Error::input(format!("`{metric}`: a value of {v:e} is too large to draw (at most {MAX_DRAWN:e})")));
    }
    let plot = Plot { metric, groups: drawn };
    draw_to_file(out, (1000, 640), &plot)
}

#[cfg(test)]
mod tests {
    use super::steps_label;

    #[test]
    fn step_labels_are_short() {
        assert_eq!(steps_label(0.0), "0");
        assert_eq!(steps_label(250_000.0), "250k");
        assert_eq!(steps_label(1_500_000.0), "1.5M");
        assert_eq!(steps_label(10_000_000.0), "10M");
    }
}
