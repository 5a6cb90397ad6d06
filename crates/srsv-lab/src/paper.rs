//! `srsv paper report`: a claim file's report folder from its finished sweeps — the verdicts,
//! every measure's table over seeds, the tidy CSVs (`cells.csv`, `seeds.csv`,
//! `verdicts.csv`) from which anyone can recompute them, and the learning curves.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::claims::{Claim, ClaimFile, ClaimKind, Measure};
use crate::plot::steps_label;
use crate::report::Group;
use crate::seed_stats::{self, Relation, Verdict};
use crate::sweep::Sweep;
use crate::verdicts::{ClaimResult, MeasureCell, budget_steps, decide, group_values, measure_cell};
use srsv_train::error::{Error, Result};

/// Where a budget's sweeps train: `root/<sweep file stem>`, one folder per sweep file.
pub fn sweep_dirs(file: &ClaimFile, budget: &str, root: &Path) -> Result<Vec<(PathBuf, PathBuf)>> {
    let b = file.budget(budget)?;
    Ok(b.sweeps
        .iter()
        .map(|s| (s.clone(), root.join(s.file_stem().expect("a sweep file name").to_string_lossy().as_ref())))
        .collect())
}

/// Checks the budget's sweep files (each is loaded, so a bad one is named before any run) and
/// that every group a claim names is a group of exactly one of them.
pub fn check_groups(file: &ClaimFile, budget: &str) -> Result<Vec<Sweep>> {
    let b = file.budget(budget)?;
    let sweeps = b.sweeps.iter().map(|p| Sweep::load(p)).collect::<Result<Vec<_>>>()?;
    let mut owner: Vec<(String, usize)> = Vec::new();
    for (k, s) in sweeps.iter().enumerate() {
        for (p, _) in &s.points {
            match owner.iter().find(|(g, _)| *g == p.group) {
                Some((_, j)) if *j != k => {
                    return Err(Error::input(format!(
                        "{}: group {} is in two of its sweeps ({} and {}); give the points distinct labels",
                        file.path.display(),
                        p.group,
                        b.sweeps[*j].display(),
                        b.sweeps[k].display()
                    )));
                }
                Some(_) => {}
                None => owner.push((p.group.clone(), k)),
            }
        }
    }
    for (g, _) in &b.external {
        if owner.iter().any(|(o, _)| o == g) {
            return Err(Error::input(format!(
                "{}: external group {g} of budget {budget} is also a sweep's group",
                file.path.display()
            )));
        }
        owner.push((g.clone(), usize::MAX));
    }
    for g in file.groups_named() {
        if !owner.iter().any(|(o, _)| o == g) {
            let names: Vec<&str> = owner.iter().map(|(o, _)| o.as_str()).collect();
            return Err(Error::input(format!(
                "{}: a claim names group {g}, which no sweep or external folder of budget {budget} has (groups: {})",
                file.path.display(),
                names.join(", ")
            )));
        }
    }
    Ok(sweeps)
}

/// The budget's external groups (runs made outside srsv; [`crate::claims::Budget::external`]):
/// each folder's subfolders with a `config.toml`, in name order; a missing or empty folder is
/// an error naming it.
pub fn external_groups(file: &ClaimFile, budget: &str) -> Result<Vec<Group>> {
    let b = file.budget(budget)?;
    let mut groups = Vec::new();
    for (label, folder) in &b.external {
        let bad = |what: String| {
            Error::input(format!("{}: budget {budget}'s external group {label}: {what}", file.path.display()))
        };
        let entries = std::fs::read_dir(folder).map_err(|e| bad(format!("{}: {e}", folder.display())))?;
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(srsv_train::run_dir::CONFIG_FILE).is_file())
            .collect();
        dirs.sort();
        if dirs.is_empty() {
            return Err(bad(format!("{} holds no run folder (a subfolder with config.toml)", folder.display())));
        }
        let runs = dirs.iter().map(|d| crate::report::read_run(d)).collect::<Result<Vec<_>>>()?;
        groups.push(Group { label: label.clone(), runs });
    }
    Ok(groups)
}

/// What the report says about the run (its header).
#[derive(Clone, Debug, Default)]
pub struct Provenance {
    /// The commands that give the report.
    pub commands: Vec<String>,
    /// The commit the binary was built at, and the date.
    pub commit: String,
    /// Cores of the machine.
    pub cores: usize,
    /// Points of the sweeps not done (a partial report lists them).
    pub unfinished: Vec<String>,
}

/// A written report: its Markdown and tidy CSVs (the caller writes them and the curves).
#[derive(Clone, Debug)]
pub struct PaperReport {
    /// README.md.
    pub markdown: String,
    /// One row per (table, group, column): mean, ci_low, ci_high, n, std, iqm, censored.
    pub cells_csv: String,
    /// One row per (table, group, column, seed): value, censored.
    pub seeds_csv: String,
    /// One row per claim part: claim, comparison, diff, ci_low, ci_high (bootstrap), t_low, t_high
    /// (Welch), bound, n_a, n_b, verdict.
    pub verdicts_csv: String,
    /// The verdict of each claim, in the file's order (`None`: a group had no value).
    pub verdicts: Vec<(String, Option<Verdict>)>,
    /// `claims.json`: each claim with the paper's words and evidence, ours and the verdict
    /// (what `srsv paper summary` tabulates over every report folder).
    pub summary: serde_json::Value,
}

/// `holds`, `does not hold`, `undecided`.
pub fn verdict_word(v: Verdict) -> &'static str {
    match v {
        Verdict::Holds => "holds",
        Verdict::DoesNotHold => "does not hold",
        Verdict::Undecided { .. } => "undecided",
    }
}

fn verdict_text(v: Verdict) -> String {
    match v {
        Verdict::Undecided { seeds: Some(k) } => format!("undecided (≈; about {k} seeds per group would decide it)"),
        Verdict::Undecided { seeds: None } => "undecided (≈)".into(),
        other => verdict_word(other).into(),
    }
}

fn is_steps(m: Measure) -> bool {
    matches!(m, Measure::Srt { .. })
}

fn num(m: Measure, x: f64) -> String {
    if !x.is_finite() {
        "-".into()
    } else if is_steps(m) {
        steps_label(x)
    } else {
        format!("{x:.3}")
    }
}

fn signed(m: Measure, x: f64) -> String {
    if is_steps(m) {
        let s = steps_label(x.abs());
        if x < 0.0 { format!("-{s}") } else { format!("+{s}") }
    } else {
        format!("{x:+.3}")
    }
}

/// `0.812 [0.770, 0.850] n=12, IQM 0.820`, `>= 150k [...] n=12 (3 at the budget)`.
fn cell_text(m: Measure, c: &MeasureCell) -> String {
    let s = &c.stats;
    let lb = if c.censored > 0 { ">= " } else { "" };
    let mut t = format!("{lb}{}", num(m, s.mean));
    if s.ci_low.is_finite() {
        let _ = write!(t, " [{}, {}]", num(m, s.ci_low), num(m, s.ci_high));
    }
    let _ = write!(t, " n={}", s.n);
    if let Some(q) = s.iqm {
        let _ = write!(t, ", IQM {}", num(m, q));
    }
    if c.censored > 0 {
        let _ = write!(t, " ({} at the budget)", c.censored);
    }
    t
}

fn md_table(out: &mut String, header: &[String], rows: &[Vec<String>]) {
    let _ = writeln!(out, "| {} |", header.join(" | "));
    let _ = writeln!(out, "|{}", header.iter().map(|_| "---|").collect::<String>());
    for r in rows {
        let _ = writeln!(out, "| {} |", r.join(" | "));
    }
    out.push('\n');
}

/// One cell's rows of the tidy CSVs: every seed's value in `seeds`, the statistics in `cells`;
/// `key` is (table, group, column).
fn tidy_rows(
    cells: &mut csv::Writer<Vec<u8>>,
    seeds: &mut csv::Writer<Vec<u8>>,
    key: [&str; 3],
    values: &[crate::verdicts::SeedValue],
    c: &MeasureCell,
) {
    let written = "writing CSV to memory";
    for v in values {
        let rec = [v.seed.to_string(), v.value.to_string(), u8::from(v.censored).to_string()];
        seeds.write_record(key.iter().map(|k| k.to_string()).chain(rec)).expect(written);
    }
    let s = c.stats;
    let stats = [s.mean, s.ci_low, s.ci_high, s.n as f64, s.std, s.iqm.unwrap_or(f64::NAN)].map(|x| x.to_string());
    let rec = key.iter().map(|k| k.to_string()).chain(stats).chain([c.censored.to_string()]);
    cells.write_record(rec).expect(written);
}

/// The measures of the report's tables: each threshold's SRT, the window mean, each final
/// population, the instability, and any other a claim uses.
fn measures(file: &ClaimFile, budget: &crate::claims::Budget, groups: &[Group]) -> Vec<Measure> {
    let mut out: Vec<Measure> = file.thresholds.iter().map(|&t| Measure::Srt { threshold: t }).collect();
    out.push(Measure::Window { fraction: file.window });
    let mut pops: Vec<usize> = groups
        .iter()
        .flat_map(|g| g.runs.iter())
        .filter_map(|r| r.final_eval.as_ref())
        .flat_map(|f| f.keys().copied())
        .filter(|n| file.populations.is_empty() || file.populations.contains(n))
        .collect();
    pops.sort_unstable();
    pops.dedup();
    out.extend(pops.into_iter().map(|n| Measure::Final { agents: Some(n) }));
    for e in &budget.evaluate {
        out.extend(e.agents.iter().map(|&n| Measure::Checkpoint { agents: Some(n), at: e.checkpoint }));
    }
    out.push(Measure::Instability);
    for c in &file.claims {
        // A checkpoint this budget does not evaluate has no column (its claims are "not
        // measured" here).
        let evaluated = match c.measure {
            Measure::Checkpoint { at, .. } => budget.evaluate.iter().any(|e| e.checkpoint == at),
            _ => true,
        };
        if evaluated && !out.contains(&c.measure) && !matches!(c.kind, ClaimKind::GapGrows { .. }) {
            out.push(c.measure);
        }
    }
    out
}

fn kind_name(m: Measure) -> String {
    match m {
        Measure::Srt { .. } => "srt".into(),
        Measure::Window { .. } | Measure::WindowAt { .. } => "window".into(),
        Measure::Area => "area".into(),
        Measure::Final { .. } => "final".into(),
        Measure::Checkpoint { at, .. } => format!("checkpoint:{}", at.name()),
        Measure::Instability => "instability".into(),
    }
}

/// Builds the report of `file` at `budget` over `groups` (the runs of its sweeps, by group).
pub fn build(file: &ClaimFile, budget: &str, groups: &[Group], metric: &str, prov: &Provenance) -> Result<PaperReport> {
    let b = file.budget(budget)?;
    let written = "writing CSV to memory";
    let mut cells = csv::Writer::from_writer(Vec::new());
    let mut seeds = csv::Writer::from_writer(Vec::new());
    let mut verd = csv::Writer::from_writer(Vec::new());
    cells
        .write_record(["table", "group", "column", "mean", "ci_low", "ci_high", "n", "std", "iqm", "censored"])
        .expect(written);
    seeds.write_record(["table", "group", "column", "seed", "value", "censored"]).expect(written);
    verd.write_record([
        "claim",
        "comparison",
        "diff",
        "ci_low",
        "ci_high",
        "t_low",
        "t_high",
        "bound",
        "n_a",
        "n_b",
        "verdict",
    ])
    .expect(written);

    let mut md = String::new();
    let _ = writeln!(md, "# {} ({budget} budget)\n", file.title);
    if let Some(a) = &file.about {
        let _ = writeln!(md, "{}\n", a.trim());
    }
    for c in &prov.commands {
        let _ = writeln!(md, "- command: `{c}`");
    }
    let _ = writeln!(md, "- commit: {}, on {} cores", prov.commit, prov.cores);
    let _ = writeln!(md, "- budget: {}", b.summary);
    let files: Vec<String> = b.sweeps.iter().map(|p| format!("`{}`", lexical(p).display())).collect();
    let _ = writeln!(md, "- sweep files: {}", files.join(", "));
    for (label, folder) in &b.external {
        let n = groups.iter().find(|g| &g.label == label).map_or(0, |g| g.runs.len());
        let _ = writeln!(
            md,
            "- runs made outside srsv: `{label}`, {n} from `{}` (each run folder's `external.json` says how)",
            lexical(folder).display()
        );
    }
    let mut cpu_s = 0.0;
    let mut speed = Vec::new();
    for g in groups {
        let wall: Vec<f64> = g.runs.iter().filter_map(|r| r.wall_s.last().copied()).filter(|w| w.is_finite()).collect();
        let steps: f64 = g.runs.iter().map(|r| r.evals.last().map_or(0.0, |e| e.env_steps as f64)).sum();
        let total: f64 = wall.iter().sum();
        cpu_s += total;
        let threads = g.runs.first().map_or(0, |r| r.exp.train.threads);
        if total > 0.0 {
            speed.push(format!(
                "{} {:.0} ({} seeds, {} thread(s) each)",
                g.label,
                steps / total,
                g.runs.len(),
                threads
            ));
        }
    }
    let _ = writeln!(
        md,
        "- training wall time summed over runs (`metrics.csv` wall_s; evaluations excluded): {:.2} h",
        cpu_s / 3600.0
    );
    let _ = writeln!(md, "- env steps per second of training wall time: {}", speed.join("; "));
    let _ = writeln!(
        md,
        "- statistics: the seed is the unit; a cell is the mean over seeds, its 95% stratified-bootstrap interval ({} resamples, seed {}; with few seeds narrower than it says, see the verdicts), n, and the IQM from {} seeds; per-seed values in `seeds.csv`, cells in `cells.csv`, comparisons in `verdicts.csv`",
        thousands(seed_stats::RESAMPLES),
        seed_stats::BOOTSTRAP_SEED,
        seed_stats::IQM_FROM
    );
    if !prov.unfinished.is_empty() {
        let shown: Vec<&str> = prov.unfinished.iter().take(6).map(String::as_str).collect();
        let more = prov.unfinished.len() - shown.len();
        let more = if more > 0 { format!("; and {more} more") } else { String::new() };
        let _ = writeln!(
            md,
            "- **partial**: {} points not done, left out (their seeds are missing from every cell): {}{more}",
            prov.unfinished.len(),
            shown.join("; ")
        );
    }
    md.push('\n');

    // The verdicts.
    let _ = writeln!(md, "## Verdicts\n");
    // `~` is explained only where a claim uses it (the other reports read as they were written).
    let alike = file.claims.iter().any(
        |c| matches!(&c.kind, ClaimKind::All(list) if list.iter().any(|x| matches!(x.relation, Relation::Within(_)))),
    );
    let within = if alike {
        " `A ~ B` (the two alike) holds when the intervals lie within ±margin (default 0.10) and does not hold when they lie wholly outside;"
    } else {
        ""
    };
    let paired = if file.claims.iter().any(|c| c.paired) {
        " A comparison \"paired by seed\" is of two groups with the same seeds: its difference is the mean of each seed's difference, its bootstrap interval resamples the seeds in pairs and its t interval is the one-sample interval of the seeds' differences."
    } else {
        ""
    };
    let _ = writeln!(
        md,
        "A comparison `A >= B` holds when the 95% intervals of the difference (\"A better\" positive) lie above -margin, `A > B` above 0, `A >> B` above +margin; it does not hold when they lie wholly below that bound;{within} otherwise it is undecided (≈), with the seeds per group that would decide it at the observed spread (n x (half-width / distance to the bound)^2, the half-width of the two intervals' hull: a high guess). For the SRT, better is fewer steps, margins are fractions of the budget and a seed that never reaches the threshold counts as the budget. A claim holds when all its comparisons hold, does not hold when any does not. The intervals are two, and a verdict needs both: the stratified bootstrap's (the first, rliable's) and Welch's t interval (`t`; paired: the one-sample t interval of the seeds' differences), which keeps its 95% with few seeds, where the percentile bootstrap's covers 80% at 3 seeds per group, 86% at 5 and 92% at 12 (normal seeds, `cargo test --release -p srsv-lab under_covers -- --nocapture`).{paired}\n"
    );
    let mut verdicts = Vec::new();
    let mut rows = Vec::new();
    let mut details = String::new();
    let mut summary = Vec::new();
    let mut few_seeds = false;
    for claim in &file.claims {
        let res = decide(claim, groups, metric, file.lower_is_better);
        let (verdict_cell, ours) = match &res {
            Ok(r) => {
                for p in &r.parts {
                    let n = p.cmp.n;
                    few_seeds |= n.0.min(n.1) < seed_stats::MIN_SEEDS;
                    verd.write_record([
                        claim.id.clone(),
                        p.what.clone(),
                        p.cmp.diff.to_string(),
                        p.cmp.ci_low.to_string(),
                        p.cmp.ci_high.to_string(),
                        p.cmp.t_low.to_string(),
                        p.cmp.t_high.to_string(),
                        p.bound.to_string(),
                        n.0.to_string(),
                        n.1.to_string(),
                        verdict_word(p.cmp.verdict).to_string(),
                    ])
                    .expect(written);
                }
                (verdict_text(r.verdict), parts_text(claim, r))
            }
            Err(_) if matches!(claim.measure, Measure::Checkpoint { at, .. } if !b.evaluate.iter().any(|e| e.checkpoint == at)) =>
            {
                let Measure::Checkpoint { at, .. } = claim.measure else { unreachable!() };
                (format!("not measured (budget {budget} does not evaluate checkpoint {})", at.name()), String::new())
            }
            Err(m) => (format!("not measured ({})", m.0), String::new()),
        };
        verdicts.push((claim.id.clone(), res.as_ref().ok().map(|r| r.verdict)));
        summary.push(serde_json::json!({
            "id": claim.id,
            "paper": claim.paper.trim(),
            "evidence": claim.evidence.as_deref().map(str::trim),
            "measure": claim.measure.describe(claim.metric.as_deref().unwrap_or(metric)),
            "ours": ours.replace("<br>", "; "),
            "verdict": verdict_cell,
        }));
        rows.push(vec![
            format!("`{}`", claim.id),
            format!("\"{}\"", claim.paper.trim()),
            claim.measure.describe(claim.metric.as_deref().unwrap_or(metric)),
            ours,
            format!("**{verdict_cell}**"),
        ]);
        if let Some(e) = &claim.evidence {
            let _ = writeln!(details, "- `{}`: the paper's evidence: {}", claim.id, e.trim());
        }
        if let Some(n) = &claim.note {
            let _ = writeln!(details, "- `{}`: {}", claim.id, n.trim());
        }
    }
    let header: Vec<String> =
        ["claim", "the paper", "measure", "ours: difference [95% bootstrap CI], t [95% Welch CI] (bound)", "verdict"]
            .map(String::from)
            .to_vec();
    md_table(&mut md, &header, &rows);
    if few_seeds {
        let _ = writeln!(
            details,
            "- a comparison with fewer than {} seeds in a group is undecided whatever its interval: the bootstrap cannot see the spread of so few seeds",
            seed_stats::MIN_SEEDS
        );
    }
    if !details.is_empty() {
        md.push_str(&details);
        md.push('\n');
    }

    // Every measure, every group.
    let _ = writeln!(md, "## Measures over seeds\n");
    let all = measures(file, b, groups);
    let mut by_kind: Vec<(String, Vec<Measure>)> = Vec::new();
    for m in &all {
        match by_kind.iter_mut().find(|(k, _)| *k == kind_name(*m)) {
            Some((_, v)) => v.push(*m),
            None => by_kind.push((kind_name(*m), vec![*m])),
        }
    }
    for (kind, ms) in &by_kind {
        let caption = match kind.as_str() {
            "srt" => format!(
                "env steps to the first greedy evaluation with {metric} at or above the threshold (SRT; lower is better)"
            ),
            "window" if ms.len() == 1 => ms[0].describe(metric),
            "area" => format!(
                "{metric}, normalised area under each run's evaluation curve over its budget (linear between evaluations, held before the first and after the last): independent of the evaluation schedule"
            ),
            "window" => format!(
                "{metric}, mean of a window of periodic evaluations (window@F: the last fraction F of training; epoch@N+-w: epochs N-w to N+w)"
            ),
            k if k.starts_with("checkpoint:") => {
                let Measure::Checkpoint { at, .. } = ms[0] else { unreachable!("a checkpoint kind") };
                let e =
                    b.evaluate.iter().find(|e| e.checkpoint == at).expect("checkpoint measures come from [evaluate]");
                format!(
                    "{metric} of each run's checkpoint {} (cached evaluation: {} episodes x {} seed(s) from seed {}, {})",
                    e.checkpoint.name(),
                    e.episodes,
                    e.seeds,
                    e.seed,
                    if e.greedy { "greedy" } else { "sampled" }
                )
            }
            "final" => format!(
                "{metric} of each run's best checkpoint in its final evaluation, by population (a best-checkpoint number: the paper's tables report these)"
            ),
            _ => format!(
                "instability: {metric}'s largest drop below its running peak over the periodic evaluations (lower is steadier), every algorithm alike"
            ),
        };
        let _ = writeln!(md, "**{caption}**\n");
        let mut header = vec!["group".to_string()];
        header.extend(ms.iter().map(|m| match m {
            Measure::Srt { threshold } => format!("{metric} >= {threshold}"),
            Measure::Final { agents: Some(n) } | Measure::Checkpoint { agents: Some(n), .. } => format!("{n} agents"),
            other => other.key(),
        }));
        let mut rows = Vec::new();
        for g in groups {
            let mut row = vec![g.label.clone()];
            for &m in ms {
                let values = group_values(g, m, metric);
                if values.is_empty() {
                    row.push("-".into());
                    continue;
                }
                let c = measure_cell(&values);
                row.push(cell_text(m, &c));
                tidy_rows(&mut cells, &mut seeds, [kind, &g.label, &m.key()], &values, &c);
            }
            rows.push(row);
        }
        md_table(&mut md, &header, &rows);
    }
    // Claims on another metric than the file's: their measure of that metric, for every group.
    let mut shown: Vec<(String, Measure)> = Vec::new();
    for claim in &file.claims {
        let Some(m2) = claim.metric.as_deref().filter(|m2| *m2 != metric) else { continue };
        if shown.iter().any(|(m, x)| m == m2 && *x == claim.measure) || matches!(claim.kind, ClaimKind::GapGrows { .. })
        {
            continue;
        }
        shown.push((m2.to_string(), claim.measure));
        let lower = claim.measure.lower_is_better(claim.lower_is_better.unwrap_or(false));
        let _ = writeln!(
            md,
            "**{} ({}; claim `{}`)**\n",
            claim.measure.describe(m2),
            if lower { "lower is better" } else { "higher is better" },
            claim.id
        );
        let column = format!("{m2}:{}", claim.measure.key());
        let mut rows = Vec::new();
        for g in groups {
            let values = group_values(g, claim.measure, m2);
            if values.is_empty() {
                rows.push(vec![g.label.clone(), "-".into()]);
                continue;
            }
            let c = measure_cell(&values);
            rows.push(vec![g.label.clone(), cell_text(claim.measure, &c)]);
            tidy_rows(&mut cells, &mut seeds, [&kind_name(claim.measure), &g.label, &column], &values, &c);
        }
        md_table(&mut md, &["group".to_string(), column.clone()], &rows);
    }
    if let Some(r) = groups.iter().flat_map(|g| g.runs.first()).next() {
        let t = &r.exp.train;
        let _ = writeln!(
            md,
            "- evaluation: greedy, every {} epochs ({} env steps), {} episodes x {} seed(s); budget {} env steps per run",
            t.eval_every,
            steps_label((t.eval_every * t.envs * t.steps) as f64),
            r.exp.eval.episodes,
            r.exp.eval.seeds,
            steps_label(budget_steps(r))
        );
    }
    let text = |w: csv::Writer<Vec<u8>>| String::from_utf8(w.into_inner().expect(written)).expect("UTF-8 CSV");
    Ok(PaperReport {
        markdown: md,
        cells_csv: text(cells),
        seeds_csv: text(seeds),
        verdicts_csv: text(verd),
        verdicts,
        summary: serde_json::json!({
            "name": file.name,
            "title": file.title,
            "budget": budget,
            "budget_summary": b.summary,
            "partial": !prov.unfinished.is_empty(),
            "claims": summary,
        }),
    })
}

/// `10000` -> `10,000`.
fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// `a/b/../c` -> `a/c`, without touching the file system.
pub fn lexical(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir
                if matches!(out.components().next_back(), Some(std::path::Component::Normal(_))) =>
            {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

/// Whether two paths name one file (the same device and inode): false when either is missing.
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// Copies a sweep folder without its checkpoints and lock files into `dest` (what
/// `srsv report` and `srsv sweep status` read: the index, the sweep file, configs, logs, each
/// run's config, metrics, evaluations and final evaluation), small enough to commit.
pub fn archive_sweep(src: &Path, dest: &Path) -> Result<()> {
    let io = |p: &Path, e: std::io::Error| Error::input(format!("{}: {e}", p.display()));
    let copy = |from: PathBuf, to: PathBuf| -> Result<()> {
        // Never a file onto itself (a link, or a report re-decided from its own archive,
        // `--sweeps <report>/sweeps`): the copy would empty it.
        if from.is_file() && !same_file(&from, &to) {
            std::fs::copy(&from, &to).map_err(|e| io(&to, e))?;
        }
        Ok(())
    };
    // Into itself is a no-op (every copy is skipped); into a folder inside it would copy the
    // archive into the sweep it is reading.
    let (s, d) = (srsv_train::run_dir::resolved(src), srsv_train::run_dir::resolved(dest));
    if d != s && d.starts_with(&s) {
        return Err(Error::input(format!(
            "{}: inside the sweep folder it archives ({})",
            dest.display(),
            src.display()
        )));
    }
    std::fs::create_dir_all(dest).map_err(|e| io(dest, e))?;
    for f in ["index.json", "sweep.toml"] {
        copy(src.join(f), dest.join(f))?;
    }
    for sub in ["configs", "logs"] {
        let Ok(entries) = std::fs::read_dir(src.join(sub)) else { continue };
        std::fs::create_dir_all(dest.join(sub)).map_err(|e| io(&dest.join(sub), e))?;
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_file()) {
                copy(e.path(), dest.join(sub).join(e.file_name()))?;
            }
        }
    }
    let Ok(runs) = std::fs::read_dir(src.join("runs")) else { return Ok(()) };
    for run in runs.flatten().filter(|e| e.file_type().is_ok_and(|t| t.is_dir())) {
        let to = dest.join("runs").join(run.file_name());
        std::fs::create_dir_all(&to).map_err(|e| io(&to, e))?;
        for f in ["config.toml", "metrics.csv", "eval.jsonl", "final_eval.json", "train.log"] {
            copy(run.path().join(f), to.join(f))?;
        }
        if let Ok(evals) = std::fs::read_dir(run.path().join(crate::eval_cache::EVALS_DIR)) {
            let dir = to.join(crate::eval_cache::EVALS_DIR);
            std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
            for e in evals.flatten().filter(|e| e.file_type().is_ok_and(|t| t.is_file())) {
                copy(e.path(), dir.join(e.file_name()))?;
            }
        }
    }
    Ok(())
}

fn parts_text(claim: &Claim, r: &ClaimResult) -> String {
    let m = claim.measure;
    let m = if matches!(claim.kind, ClaimKind::GapGrows { .. }) { Measure::Window { fraction: 1.0 } } else { m };
    r.parts
        .iter()
        .map(|p| {
            let t = if p.cmp.t_low.is_nan() {
                String::new()
            } else {
                format!(", t [{}, {}]", signed(m, p.cmp.t_low), signed(m, p.cmp.t_high))
            };
            format!(
                "{}: {} [{}, {}]{t} (bound {}; n = {}/{}; {})",
                p.what,
                signed(m, p.cmp.diff),
                signed(m, p.cmp.ci_low),
                signed(m, p.cmp.ci_high),
                // `~`'s band is ±bound.
                if p.what.contains(" ~ ") { format!("±{}", num(m, p.bound)) } else { signed(m, p.bound) },
                p.cmp.n.0,
                p.cmp.n.1,
                verdict_word(p.cmp.verdict)
            )
        })
        .collect::<Vec<_>>()
        .join("<br>")
}

/// The verdict table over report folders (each `DIR/*/claims.json`, in name order): claim |
/// the paper | ours | verdict, each row linked to its report (links relative to `link_base`);
/// `brief` leaves out the paper's evidence.
pub fn summary_table(reports: &Path, link_base: &Path, brief: bool) -> Result<String> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(reports)
        .map_err(|e| Error::input(format!("{}: {e}", reports.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("claims.json").is_file())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(Error::input(format!("{}: no report folder with a claims.json", reports.display())));
    }
    let mut out = String::new();
    out.push_str("| claim | the paper | ours | verdict |\n|---|---|---|---|\n");
    for d in dirs {
        let p = d.join("claims.json");
        let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::input(format!("{}: {e}", p.display())))?;
        let link = pathdiff(&d.join("README.md"), link_base);
        let partial = if v["partial"].as_bool() == Some(true) { ", partial" } else { "" };
        for c in v["claims"].as_array().into_iter().flatten() {
            let s = |k: &str| c[k].as_str().unwrap_or("").replace('|', "\\|");
            let evidence = match c["evidence"].as_str() {
                Some(e) if !brief => format!(" ({})", e.replace('|', "\\|")),
                _ => String::new(),
            };
            let _ = writeln!(
                out,
                "| `{}`: {} | \"{}\"{evidence} | {} ([{}{partial}]({})) | {} |",
                s("id"),
                s("measure"),
                s("paper"),
                s("ours"),
                d.file_name().unwrap_or_default().to_string_lossy(),
                link.display(),
                s("verdict")
            );
        }
    }
    Ok(out)
}

/// `target` relative to the folder `base` (both relative to the working folder, or both
/// absolute), lexically.
fn pathdiff(target: &Path, base: &Path) -> PathBuf {
    let (t, b) = (lexical(target), lexical(base));
    let tc: Vec<_> = t.components().collect();
    let bc: Vec<_> = b.components().collect();
    let common = tc.iter().zip(&bc).take_while(|(x, y)| x == y).count();
    let mut out = PathBuf::new();
    for _ in common..bc.len() {
        out.push("..");
    }
    for c in &tc[common..] {
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_normalised_and_made_relative_without_the_file_system() {
        assert_eq!(lexical(Path::new("configs/paper/../../scripts/x.toml")), PathBuf::from("scripts/x.toml"));
        assert_eq!(lexical(Path::new("./a/./b")), PathBuf::from("a/b"));
        assert_eq!(lexical(Path::new("../a")), PathBuf::from("../a"), "a leading .. stays");
        assert_eq!(
            pathdiff(Path::new("docs/results/paper/t-laptop/README.md"), Path::new(".")),
            PathBuf::from("docs/results/paper/t-laptop/README.md")
        );
        assert_eq!(
            pathdiff(Path::new("docs/results/x/README.md"), Path::new("docs")),
            PathBuf::from("results/x/README.md")
        );
        assert_eq!(pathdiff(Path::new("a/x.md"), Path::new("b/c")), PathBuf::from("../../a/x.md"));
        assert_eq!(thousands(10_000), "10,000");
        assert_eq!(thousands(999), "999");
    }

    /// An archive whose files are links to the sweep's own (or the sweep folder itself) keeps
    /// them whole: a copy onto itself would empty each file.
    #[test]
    fn archiving_onto_the_same_files_keeps_them() {
        let d = std::env::temp_dir().join(format!("srsv-archive-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let (src, dest) = (d.join("sweep"), d.join("archive"));
        std::fs::create_dir_all(src.join("runs/a")).unwrap();
        std::fs::write(src.join("index.json"), "{}").unwrap();
        std::fs::write(src.join("runs/a/eval.jsonl"), "{\"epoch\":1}\n").unwrap();
        std::fs::create_dir_all(dest.join("runs/a")).unwrap();
        std::fs::hard_link(src.join("runs/a/eval.jsonl"), dest.join("runs/a/eval.jsonl")).unwrap();
        archive_sweep(&src, &dest).unwrap();
        assert_eq!(std::fs::read_to_string(dest.join("runs/a/eval.jsonl")).unwrap(), "{\"epoch\":1}\n");
        assert_eq!(std::fs::read_to_string(dest.join("index.json")).unwrap(), "{}");
        archive_sweep(&src, &src).unwrap();
        assert_eq!(std::fs::read_to_string(src.join("runs/a/eval.jsonl")).unwrap(), "{\"epoch\":1}\n");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
