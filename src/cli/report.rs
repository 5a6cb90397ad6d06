//! `srsv report`.

use std::path::PathBuf;

use clap::Args;
use srsv_lab::plot::{Band, CurveSource, plot_groups, selection_metric};
use srsv_lab::report::{Format, load_groups, marl_eval_export, population_table, srt_table, unfinished_points};
use srsv_train::run_dir::write_atomic;

use super::UsageError;

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A sweep folder, or run folders (runs that differ only in the seed form one group).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// `md`, `latex` or `csv`.
    #[arg(long, default_value = "md", value_parser = ["md", "latex", "csv"])]
    format: String,
    /// Metric of the tables (default: the env's selection metric, the one that picks `best`:
    /// success_ratio on DubinsCar, win_rate on SMAC).
    #[arg(long)]
    metric: Option<String>,
    /// A group's label in the tables and curves, `GROUP=NAME` (repeatable; default: the
    /// sweep's group names, or the first run folder's name without its seed).
    #[arg(long = "label", value_name = "GROUP=NAME")]
    labels: Vec<String>,
    /// The smallest mean is the best of a population row (e.g. for a collision rate).
    #[arg(long)]
    lower_is_better: bool,
    /// Thresholds of the SRT/ATT table, comma separated.
    #[arg(long, default_value = "0.25,0.5,0.75,1")]
    thresholds: String,
    /// Which tables: `all`, `population` or `srt`.
    #[arg(long, default_value = "all", value_parser = ["all", "population", "srt"])]
    table: String,
    /// Write learning curves (periodic evaluations vs env steps) into this folder, one
    /// `<metric>.png` (or `.svg`) per metric.
    #[arg(long, value_name = "DIR")]
    curves: Option<PathBuf>,
    /// Metrics of the curves, comma separated (default: the table metric, and dead_ratio when
    /// the runs have it: the paper's SMAC figure).
    #[arg(long)]
    curve_metrics: Option<String>,
    /// Image format of the curves: `png` or `svg`.
    #[arg(long, default_value = "png", value_parser = ["png", "svg"])]
    curve_format: String,
    /// Band of the curves: `std` (over seeds) or `ci95` (95% CI of the mean, Student's t).
    #[arg(long, default_value = "std", value_parser = ["std", "ci95"])]
    band: String,
    /// Write the grid in marl-eval's raw JSON layout to this file (scripts/marl_eval.py).
    #[arg(long, value_name = "FILE")]
    marl_eval: Option<PathBuf>,
    /// Also write the population table over seeds as tidy CSV into this folder: `cells.csv`
    /// (mean over seeds, 95% bootstrap interval, n, population std, IQM from 5 seeds) and `seeds.csv`
    /// (every seed's value), so anyone can recompute the statistics.
    #[arg(long, value_name = "DIR")]
    tidy: Option<PathBuf>,
    /// Write the tables to this file instead of stdout.
    #[arg(short, long, value_name = "FILE")]
    output: Option<PathBuf>,
}

pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let format: Format = a.format.parse()?;
    // Output paths are checked before any work, so a typo costs nothing.
    for p in [&a.output, &a.marl_eval].into_iter().flatten() {
        srsv_train::run_dir::check_output_file(p)?;
    }
    for d in [&a.tidy, &a.curves].into_iter().flatten() {
        srsv_train::run_dir::check_output_dir(d)?;
    }
    let band = match a.band.as_str() {
        "std" => Band::Std,
        "ci95" => Band::Ci95,
        other => return Err(UsageError(format!("--band {other}: expected std or ci95")).into()),
    };
    let (population, srt) = match a.table.as_str() {
        "all" => (true, true),
        "population" => (true, false),
        "srt" => (false, true),
        other => return Err(UsageError(format!("--table {other}: expected all, population or srt")).into()),
    };
    if !matches!(a.curve_format.as_str(), "png" | "svg") {
        return Err(UsageError(format!("--curve-format {}: expected png or svg", a.curve_format)).into());
    }
    let thresholds: Vec<f64> = a
        .thresholds
        .split(',')
        .map(|x| x.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<Vec<_>>>()
        .filter(|v| !v.is_empty())
        .ok_or_else(|| UsageError(format!("--thresholds {}: expected numbers, e.g. 0.25,0.5,0.75,1", a.thresholds)))?;
    // Never over a file of the runs being read (a sweep's index, a run's metrics, ...).
    use srsv_lab::sweep::{FINAL_EVAL_FILE, INDEX_FILE, SWEEP_COPY};
    use srsv_train::run_dir::{CONFIG_FILE, EVAL_FILE, METRICS_FILE, STATE_FILE};
    const READ: [&str; 7] = [INDEX_FILE, SWEEP_COPY, CONFIG_FILE, METRICS_FILE, EVAL_FILE, FINAL_EVAL_FILE, STATE_FILE];
    for p in [&a.output, &a.marl_eval].into_iter().flatten() {
        let out = srsv_train::run_dir::resolved(p);
        let named = out.file_name().and_then(|n| n.to_str()).is_some_and(|n| READ.contains(&n));
        if let Some(input) = a.inputs.iter().find(|i| named && out.starts_with(srsv_train::run_dir::resolved(i))) {
            return Err(UsageError(format!(
                "{}: a file of {} that the report reads; write the report elsewhere",
                p.display(),
                input.display()
            ))
            .into());
        }
    }
    let mut groups = load_groups(&a.inputs)?;
    // One env per report: runs of different envs share no metric scale, and a table over them
    // would silently drop the ones without the metric.
    let mut envs: Vec<(String, String)> = Vec::new();
    for g in &groups {
        let env = g.runs[0].exp.env.name().to_string();
        if !envs.iter().any(|(e, _)| *e == env) {
            envs.push((env, g.label.clone()));
        }
    }
    if envs.len() > 1 {
        let list: Vec<String> = envs.iter().map(|(e, g)| format!("{e} ({g}, ...)")).collect();
        return Err(UsageError(format!(
            "the runs are of {} envs: {}; report each env on its own",
            envs.len(),
            list.join(", ")
        ))
        .into());
    }
    for l in &a.labels {
        let Some((from, to)) = l.split_once('=').filter(|(f, t)| !f.is_empty() && !t.trim().is_empty()) else {
            return Err(UsageError(format!("--label {l}: expected GROUP=NAME")).into());
        };
        let Some(g) = groups.iter_mut().find(|g| g.label == from) else {
            let names: Vec<&str> = groups.iter().map(|g| g.label.as_str()).collect();
            return Err(UsageError(format!("--label {l}: no group {from} (groups: {})", names.join(", "))).into());
        };
        g.label = to.trim().to_string();
    }
    let first = &groups[0].runs[0];
    let metric = match &a.metric {
        Some(m) => m.clone(),
        None => selection_metric(&first.path)?,
    };
    let known = groups.iter().flat_map(|g| &g.runs).any(|r| {
        r.evals.iter().any(|e| e.metrics.contains_key(&metric))
            || r.final_eval.as_ref().is_some_and(|f| f.values().any(|m| m.contains_key(&metric)))
    });
    if !known {
        return Err(UsageError(format!("--metric {metric}: no run has evaluated it")).into());
    }
    let mut out = String::new();
    let sep = if format == Format::Csv { "\n" } else { "\n\n" };
    if population {
        match population_table(&groups, &metric, a.lower_is_better) {
            Some(t) => out.push_str(&t.render(format)),
            None if !srt => {
                return Err(UsageError("no run has a final evaluation (srsv sweep run writes it)".into()).into());
            }
            None => {}
        }
    }
    if srt {
        if !out.is_empty() {
            out.push_str(sep);
        }
        out.push_str(&srt_table(&groups, &metric, &thresholds).render(format));
    }
    let unfinished = unfinished_points(&a.inputs)?;
    if !unfinished.is_empty() && format != Format::Csv {
        let mark = if format == Format::Latex { "% " } else { "- " };
        out.push_str(&format!("{sep}{mark}points not done (left out of the tables):\n"));
        for u in &unfinished {
            out.push_str(&format!("{mark}{u}\n"));
        }
    }
    // Everything is computed and checked before the first file is written: a refused input
    // leaves every output as it was.
    let tidy = a.tidy.as_ref().map(|dir| (dir, srsv_lab::report::population_tidy(&groups, &metric)));
    let marl = match &a.marl_eval {
        Some(p) => Some((p, serde_json::to_vec_pretty(&marl_eval_export(&groups)?)?)),
        None => None,
    };
    let curve_metrics: Vec<String> = match &a.curve_metrics {
        Some(list) => list.split(',').map(|m| m.trim().to_string()).filter(|m| !m.is_empty()).collect(),
        None => {
            let mut m = vec![metric.clone()];
            if first.evals.iter().any(|e| e.metrics.contains_key("dead_ratio")) && metric != "dead_ratio" {
                m.push("dead_ratio".into());
            }
            m
        }
    };
    // Every run of a curve needs the metric in its evaluations (as the plot does).
    if a.curves.is_some() {
        for m in &curve_metrics {
            if let Some(r) = groups
                .iter()
                .flat_map(|g| &g.runs)
                .find(|r| !r.evals.iter().any(|e| e.metrics.contains_key(m.as_str())))
            {
                let flag = if a.curve_metrics.is_some() { "--curve-metrics" } else { "--curves" };
                return Err(UsageError(format!(
                    "{flag}: {} has no evaluation of `{m}` to draw (train.eval_every)",
                    r.path.display()
                ))
                .into());
            }
        }
    }
    match &a.output {
        Some(p) => {
            write_atomic(p, out.as_bytes())?;
            println!("wrote {}", p.display());
        }
        None => print!("{out}"),
    }
    if let Some((dir, (cells, seeds))) = tidy {
        std::fs::create_dir_all(dir).map_err(|e| srsv_train::run_dir::user_path_error(dir, e))?;
        for (name, text) in [("cells.csv", cells), ("seeds.csv", seeds)] {
            let p = dir.join(name);
            write_atomic(&p, text.as_bytes())?;
            println!("wrote {}", p.display());
        }
    }
    if let Some(dir) = &a.curves {
        std::fs::create_dir_all(dir).map_err(|e| srsv_train::run_dir::user_path_error(dir, e))?;
        let runs: Vec<(String, Vec<PathBuf>)> =
            groups.iter().map(|g| (g.label.clone(), g.runs.iter().map(|r| r.path.clone()).collect())).collect();
        for m in &curve_metrics {
            let file = dir.join(format!("{m}.{}", a.curve_format));
            super::signals::remove_on_signal(srsv_lab::render::temp_sibling(&file));
            plot_groups(&runs, Some(m), CurveSource::Eval, band, &file)?;
            println!("wrote {}", file.display());
        }
    }
    if let Some((p, json)) = marl {
        write_atomic(p, &json)?;
        println!("wrote {}", p.display());
    }
    Ok(())
}
