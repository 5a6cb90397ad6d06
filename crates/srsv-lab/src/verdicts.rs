//! A claim file's measures per seed and its claims decided over seeds.
//!
//! Each run gives one number per measure (its episodes already pooled in each evaluation):
//! the SRT (censored at the run's budget when it never reaches the threshold: the budget
//! stands in for the unknown step, so a mean with censored seeds is a lower bound, shown
//! `>=`), a window mean, a final evaluation or its instability. A cell is the mean over
//! seeds with its 95% stratified-bootstrap interval ([`crate::seed_stats`]); a comparison is
//! decided on the hull of two intervals of the difference, the bootstrap's and Welch's,
//! oriented so that "better" is positive (for the SRT: fewer steps), with `>=` and `>>` margins
//! for the SRT taken as fractions of the budget; an SRT comparison where no seed of either
//! group reached the threshold is undecided.

use std::collections::BTreeMap;

use crate::claims::{Claim, ClaimKind, Compare, Measure};
use crate::report::{Group, RunData, first_reach};
use crate::seed_stats::{self, Comparison, Relation, SeedStats, Verdict};

/// One seed's value of a measure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeedValue {
    /// The run's seed.
    pub seed: u64,
    /// Its value (an SRT that was never reached: the budget).
    pub value: f64,
    /// Never reached the threshold: `value` is the budget, a lower bound.
    pub censored: bool,
}

/// The env steps of `run`'s whole budget.
pub fn budget_steps(run: &RunData) -> f64 {
    let t = &run.exp.train;
    (t.epochs * t.envs * t.steps) as f64
}

/// `run`'s value of `measure` on `metric`; `None` when the run has nothing to measure (no
/// evaluation of the metric, no final evaluation at that population).
pub fn measure_run(run: &RunData, measure: Measure, metric: &str) -> Option<SeedValue> {
    let seed = run.exp.train.seed;
    let curve: Vec<(u64, f64)> =
        run.evals.iter().filter_map(|e| e.metrics.get(metric).map(|&y| (e.env_steps, y))).collect();
    let (value, censored) = match measure {
        Measure::Srt { threshold } => {
            if curve.is_empty() {
                return None;
            }
            match first_reach(run, metric, threshold) {
                Some((steps, _)) => (steps as f64, false),
                None => (budget_steps(run), true),
            }
        }
        Measure::Area => (area(&curve, budget_steps(run))?, false),
        Measure::Window { fraction } => {
            let end = curve.last()?.0 as f64;
            let from = end * (1.0 - fraction);
            let inside: Vec<f64> = curve.iter().filter(|(s, _)| *s as f64 >= from - 1e-9).map(|(_, y)| *y).collect();
            (inside.iter().sum::<f64>() / inside.len() as f64, false)
        }
        Measure::WindowAt { epoch, half } => {
            let inside: Vec<f64> = run
                .evals
                .iter()
                .filter(|e| e.epoch + half >= epoch && e.epoch <= epoch + half)
                .filter_map(|e| e.metrics.get(metric).copied())
                .collect();
            if inside.is_empty() {
                return None;
            }
            (inside.iter().sum::<f64>() / inside.len() as f64, false)
        }
        Measure::Final { agents } => {
            let fe = run.final_eval.as_ref()?;
            let pop = match agents {
                Some(n) => fe.get(&n)?,
                None => fe.values().next()?,
            };
            (pop.get(metric)?.mean, false)
        }
        Measure::Checkpoint { agents, at } => {
            let (_, pops) = run.checkpoint_evals.get(&at.folder())?;
            let pop = match agents {
                Some(n) => pops.get(&n)?,
                None => pops.values().next()?,
            };
            (pop.get(metric)?.mean, false)
        }
        Measure::Instability => {
            if curve.is_empty() {
                return None;
            }
            (instability(&curve.iter().map(|(_, y)| *y).collect::<Vec<_>>()), false)
        }
    };
    Some(SeedValue { seed, value, censored })
}

/// [`Measure::Area`] of `curve` (env steps, value; in step order) over `[0, budget]`; `None`
/// without evaluations or budget.
pub fn area(curve: &[(u64, f64)], budget: f64) -> Option<f64> {
    let (first, last) = (curve.first()?, curve.last()?);
    if budget <= 0.0 {
        return None;
    }
    let at = |s: u64| (s as f64).min(budget);
    // Held at the first value from 0, at the last value to the budget, linear in between.
    let mut sum = first.1 * at(first.0) + last.1 * (budget - at(last.0)).max(0.0);
    for w in curve.windows(2) {
        let (x0, x1) = (at(w[0].0), at(w[1].0));
        sum += (x1 - x0).max(0.0) * (w[0].1 + w[1].1) / 2.0;
    }
    Some(sum / budget)
}

/// The largest drop of a curve below its running peak (0 for a curve that never falls).
pub fn instability(ys: &[f64]) -> f64 {
    let mut peak = f64::NEG_INFINITY;
    let mut drop: f64 = 0.0;
    for &y in ys {
        peak = peak.max(y);
        drop = drop.max(peak - y);
    }
    drop
}

/// A group's values of a measure, one per seed, in seed order.
pub fn group_values(g: &Group, measure: Measure, metric: &str) -> Vec<SeedValue> {
    let mut v: Vec<SeedValue> = g.runs.iter().filter_map(|r| measure_run(r, measure, metric)).collect();
    v.sort_by_key(|s| s.seed);
    v
}

/// A table cell: the statistics over seeds and how many seeds are censored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasureCell {
    /// Over seeds.
    pub stats: SeedStats,
    /// Seeds censored at the budget.
    pub censored: usize,
}

/// The cell of values.
pub fn measure_cell(values: &[SeedValue]) -> MeasureCell {
    let v: Vec<f64> = values.iter().map(|s| s.value).collect();
    MeasureCell { stats: seed_stats::cell(&v), censored: values.iter().filter(|s| s.censored).count() }
}

/// One comparison of a claim, decided.
#[derive(Clone, Debug, PartialEq)]
pub struct Decided {
    /// What was compared.
    pub what: String,
    /// The statistics of the difference ("better" positive) and its verdict.
    pub cmp: Comparison,
    /// The bound the interval had to clear, in the measure's units.
    pub bound: f64,
}

/// A claim decided.
#[derive(Clone, Debug, PartialEq)]
pub struct ClaimResult {
    /// Its comparisons.
    pub parts: Vec<Decided>,
    /// Every part holds: holds; any does not: does not hold; else undecided (the most seeds
    /// any part needs).
    pub verdict: Verdict,
}

/// A claim cannot be decided, and why (a group it names has no value, ...).
#[derive(Clone, Debug, PartialEq)]
pub struct Missing(pub String);

impl Missing {
    fn no_value(group: &str) -> Missing {
        Missing(format!("{group} has no value"))
    }
}

fn scale(measure: Measure, groups: &[&Group]) -> f64 {
    match measure {
        // SRT margins are fractions of the budget.
        Measure::Srt { .. } => groups.iter().flat_map(|g| g.runs.iter()).map(budget_steps).fold(0.0, f64::max).max(1.0),
        _ => 1.0,
    }
}

fn combine(parts: &[Decided]) -> Verdict {
    if parts.iter().all(|p| p.cmp.verdict == Verdict::Holds) {
        Verdict::Holds
    } else if parts.iter().any(|p| p.cmp.verdict == Verdict::DoesNotHold) {
        Verdict::DoesNotHold
    } else {
        let seeds = parts
            .iter()
            .filter_map(|p| match p.cmp.verdict {
                Verdict::Undecided { seeds } => Some(seeds),
                _ => None,
            })
            .try_fold(0usize, |m, s| s.map(|s| m.max(s)));
        Verdict::Undecided { seeds }
    }
}

/// Decides `claim` over `groups` by their labels.
pub fn decide(claim: &Claim, groups: &[Group], metric: &str, metric_lower: bool) -> Result<ClaimResult, Missing> {
    let metric = claim.metric.as_deref().unwrap_or(metric);
    let metric_lower = claim.lower_is_better.unwrap_or(if claim.metric.is_some() { false } else { metric_lower });
    let find = |name: &str| groups.iter().find(|g| g.label == name).ok_or_else(|| Missing::no_value(name));
    let lower = claim.measure.lower_is_better(metric_lower);
    let sign = if lower { -1.0 } else { 1.0 };
    let parts = match &claim.kind {
        ClaimKind::All(list) => {
            let mut parts = Vec::new();
            for Compare { a, relation, b } in list {
                let (ga, gb) = (find(a)?, find(b)?);
                // SRT margins are fractions of the budget: the relation in steps.
                let s = scale(claim.measure, &[ga, gb]);
                let rel = match *relation {
                    Relation::AtLeast(m) => Relation::AtLeast(m * s),
                    Relation::MuchGreater(m) => Relation::MuchGreater(m * s),
                    Relation::Within(m) => Relation::Within(m * s),
                    Relation::Greater => Relation::Greater,
                };
                // One (seed, value) per run, in seed order.
                let (sa, sb) = (group_values(ga, claim.measure, metric), group_values(gb, claim.measure, metric));
                let per_seed =
                    |v: &[SeedValue]| -> Vec<(u64, f64)> { v.iter().map(|v| (v.seed, sign * v.value)).collect() };
                let all_censored = |v: &[SeedValue]| !v.is_empty() && v.iter().all(|s| s.censored);
                let (va, vb) = (per_seed(&sa), per_seed(&sb));
                if va.is_empty() {
                    return Err(Missing::no_value(a));
                }
                if vb.is_empty() {
                    return Err(Missing::no_value(b));
                }
                let what = format!("{a} {} {b}", relation.symbol());
                let (cmp, what) = if claim.paired {
                    // Both groups hold exactly the same seeds, each once (sorted, so zip pairs them).
                    let seeds = |v: &[(u64, f64)]| v.iter().map(|p| p.0).collect::<Vec<_>>();
                    let (sa, sb) = (seeds(&va), seeds(&vb));
                    if sa != sb || sa.windows(2).any(|w| w[0] == w[1]) {
                        return Err(Missing(format!(
                            "{a} and {b} do not have the same seeds, each once (the claim is paired)"
                        )));
                    }
                    let d: Vec<f64> = va.iter().zip(&vb).map(|(x, y)| x.1 - y.1).collect();
                    (seed_stats::compare_paired(&d, rel), format!("{what}, paired by seed"))
                } else {
                    let values = |v: &[(u64, f64)]| v.iter().map(|p| p.1).collect::<Vec<f64>>();
                    (seed_stats::compare(&values(&va), &values(&vb), rel), what)
                };
                // No seed of either group reached the threshold: both stand at the budget, their
                // true steps unknown beyond it, so the budget decides nothing (a point interval
                // would otherwise make `>=` and `~` hold).
                let mut cmp = cmp;
                if all_censored(&sa) && all_censored(&sb) {
                    cmp.verdict = Verdict::Undecided { seeds: None };
                }
                parts.push(Decided { what, cmp, bound: rel.threshold() });
            }
            parts
        }
        ClaimKind::GapGrows { a, b, from, to } => {
            let (ga, gb) = (find(a)?, find(b)?);
            let at = |g: &Group, n: usize| -> BTreeMap<u64, f64> {
                let m = match claim.measure {
                    Measure::Checkpoint { at, .. } => Measure::Checkpoint { agents: Some(n), at },
                    _ => Measure::Final { agents: Some(n) },
                };
                group_values(g, m, metric).into_iter().map(|v| (v.seed, sign * v.value)).collect()
            };
            // Seeds with both populations evaluated: each seed carries its pair.
            let pairs = |g: &Group| -> Vec<(f64, f64)> {
                let (f, t) = (at(g, *from), at(g, *to));
                f.iter().filter_map(|(s, x)| t.get(s).map(|y| (*x, *y))).collect()
            };
            let (pa, pb) = (pairs(ga), pairs(gb));
            if pa.is_empty() {
                return Err(Missing::no_value(&format!("{a} at {from} and {to} agents")));
            }
            if pb.is_empty() {
                return Err(Missing::no_value(&format!("{b} at {from} and {to} agents")));
            }
            let cmp = gap_growth(&pa, &pb);
            vec![Decided { what: format!("gap({a} - {b}) at {to} > at {from}"), cmp, bound: 0.0 }]
        }
    };
    let verdict = combine(&parts);
    Ok(ClaimResult { parts, verdict })
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

/// The growth of the gap between two groups from one population to another,
/// `(mean_a(to) - mean_b(to)) - (mean_a(from) - mean_b(from))`, with its stratified-bootstrap
/// interval (seeds resampled within each group, each seed keeping both its populations) and
/// Welch's t interval of the seeds' own growths. Holds when both lie above 0.
pub fn gap_growth(a: &[(f64, f64)], b: &[(f64, f64)]) -> Comparison {
    let growth = |a: &[(f64, f64)], b: &[(f64, f64)]| {
        (mean(a.iter().map(|p| p.1)) - mean(b.iter().map(|p| p.1)))
            - (mean(a.iter().map(|p| p.0)) - mean(b.iter().map(|p| p.0)))
    };
    let diff = growth(a, b);
    // Resample seed indices; each index picks its seed's pair.
    let ia: Vec<f64> = (0..a.len()).map(|i| i as f64).collect();
    let ib: Vec<f64> = (0..b.len()).map(|i| i as f64).collect();
    let (ci_low, ci_high) = seed_stats::stratified_ci(
        &[&ia, &ib],
        |d| {
            let ra: Vec<(f64, f64)> = d[0].iter().map(|&i| a[i as usize]).collect();
            let rb: Vec<(f64, f64)> = d[1].iter().map(|&i| b[i as usize]).collect();
            growth(&ra, &rb)
        },
        seed_stats::RESAMPLES,
        seed_stats::BOOTSTRAP_SEED,
    );
    // Welch's interval on each seed's own growth: the mean of those is the growth above.
    let da: Vec<f64> = a.iter().map(|p| p.1 - p.0).collect();
    let db: Vec<f64> = b.iter().map(|p| p.1 - p.0).collect();
    seed_stats::decided(diff, (ci_low, ci_high), seed_stats::welch_ci(&da, &db), (a.len(), b.len()), Relation::Greater)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::EvalPoint;
    use srsv_train::config::Experiment;
    use srsv_train::stats::Summary;

    /// A run of `seed` trained 10 epochs of 100 steps, evaluated every other epoch.
    fn run(seed: u64, curve: &[f64], final_mean: f64) -> RunData {
        let mut exp = Experiment::default();
        exp.train.seed = seed;
        exp.train.epochs = 10;
        exp.train.envs = 1;
        exp.train.steps = 100;
        let evals = curve
            .iter()
            .enumerate()
            .map(|(k, &y)| EvalPoint {
                epoch: 2 * (k + 1),
                env_steps: 200 * (k as u64 + 1),
                metrics: [("win_rate".to_string(), y)].into(),
            })
            .collect();
        let fin = [("win_rate".to_string(), Summary { mean: final_mean, std: 0.0, n: 10 })].into();
        RunData {
            path: format!("run-{seed}").into(),
            exp,
            evals,
            wall_s: vec![1.0; 10],
            final_eval: Some([(3usize, fin)].into()),
            best_epoch: None,
            checkpoint_evals: Default::default(),
        }
    }

    #[test]
    fn a_seed_that_never_reaches_a_threshold_is_censored_at_its_budget() {
        let r = run(1, &[0.1, 0.4, 0.6, 0.3, 0.7], 0.6);
        let at = |t| measure_run(&r, Measure::Srt { threshold: t }, "win_rate").unwrap();
        assert_eq!(at(0.5), SeedValue { seed: 1, value: 600.0, censored: false });
        assert_eq!(at(0.8), SeedValue { seed: 1, value: 1000.0, censored: true }, "the budget: 10 x 100 steps");
        // Censored seeds stay in the mean (as the budget), counted in the cell.
        let g = Group { label: "a".into(), runs: vec![r.clone(), run(2, &[0.9; 5], 0.9)] };
        let c = measure_cell(&group_values(&g, Measure::Srt { threshold: 0.8 }, "win_rate"));
        assert_eq!((c.stats.mean, c.stats.n, c.censored), ((1000.0 + 200.0) / 2.0, 2, 1));
        // No evaluation of the metric: nothing to measure.
        assert_eq!(measure_run(&r, Measure::Srt { threshold: 0.5 }, "nope"), None);
    }

    #[test]
    fn the_window_mean_averages_the_evaluations_of_the_last_part_of_training() {
        // Evaluations at 200 .. 1000 steps: the last 40% (>= 600 steps) are 0.6, 0.3, 0.7.
        let r = run(1, &[0.1, 0.4, 0.6, 0.3, 0.7], 0.6);
        let w = measure_run(&r, Measure::Window { fraction: 0.4 }, "win_rate").unwrap();
        assert!((w.value - (0.6 + 0.3 + 0.7) / 3.0).abs() < 1e-12, "{w:?}");
        // Around epoch 6 (evaluations at epochs 2, 4, .., 10): epochs 4-8 hold 0.4, 0.6, 0.3.
        let at = measure_run(&r, Measure::WindowAt { epoch: 6, half: 2 }, "win_rate").unwrap();
        assert!((at.value - (0.4 + 0.6 + 0.3) / 3.0).abs() < 1e-12, "{at:?}");
        assert_eq!(measure_run(&r, Measure::WindowAt { epoch: 50, half: 2 }, "win_rate"), None);
        let last = measure_run(&r, Measure::Window { fraction: 0.01 }, "win_rate").unwrap();
        assert_eq!(last.value, 0.7);
        let fin = measure_run(&r, Measure::Final { agents: Some(3) }, "win_rate").unwrap();
        assert_eq!(fin.value, 0.6);
        assert_eq!(measure_run(&r, Measure::Final { agents: Some(8) }, "win_rate"), None);
        assert_eq!(measure_run(&r, Measure::Instability, "win_rate").unwrap().value, 0.6 - 0.3);
    }

    #[test]
    fn the_area_does_not_depend_on_where_the_evaluations_fall() {
        // The same line y = s / 1000 over a budget of 1000 steps, sampled on two grids: the
        // area is 1/2 on both (held flat before the first and after the last evaluation, so
        // the grid's ends cost only what the held parts differ from the line).
        let line = |xs: &[u64]| xs.iter().map(|&s| (s, s as f64 / 1000.0)).collect::<Vec<_>>();
        let a = area(&line(&[0, 200, 400, 600, 800, 1000]), 1000.0).unwrap();
        let b = area(&line(&[0, 100, 350, 500, 900, 1000]), 1000.0).unwrap();
        assert!((a - 0.5).abs() < 1e-12 && (b - 0.5).abs() < 1e-12, "{a} {b}");
        // A mean over the evaluations would differ (0.5 and 0.475); a constant's area is itself.
        assert!((area(&[(300, 0.8), (700, 0.8)], 1000.0).unwrap() - 0.8).abs() < 1e-12);
        // Held values: 0.2 until step 500, then a jump to 1.0 by step 600 and held.
        let held = area(&[(500, 0.2), (600, 1.0)], 1000.0).unwrap();
        assert!((held - (0.2 * 500.0 + 0.6 * 100.0 + 1.0 * 400.0) / 1000.0).abs() < 1e-12, "{held}");
        assert_eq!(area(&[], 1000.0), None);
        // Through measure_run: the run helper's evaluations at 200 .. 1000 of a 1000-step budget.
        let r = run(1, &[0.1, 0.4, 0.6, 0.3, 0.7], 0.6);
        let v = measure_run(&r, Measure::Area, "win_rate").unwrap().value;
        let want =
            (0.1 * 200.0 + (0.1 + 0.4) * 100.0 + (0.4 + 0.6) * 100.0 + (0.6 + 0.3) * 100.0 + (0.3 + 0.7) * 100.0)
                / 1000.0;
        assert!((v - want).abs() < 1e-12, "{v} vs {want}");
    }

    #[test]
    fn an_srt_claim_is_decided_in_steps_with_fewer_steps_better() {
        let fast: Vec<RunData> = (1..=6).map(|s| run(s, &[0.2, 0.6, 0.9, 0.9, 0.9], 0.9)).collect();
        let slow: Vec<RunData> = (1..=6).map(|s| run(s, &[0.1, 0.2, 0.3, 0.6, 0.9], 0.9)).collect();
        let never: Vec<RunData> = (1..=6).map(|s| run(s, &[0.0; 5], 0.0)).collect();
        let groups = vec![
            Group { label: "fast".into(), runs: fast },
            Group { label: "slow".into(), runs: slow },
            Group { label: "never".into(), runs: never },
        ];
        let claim = |compare: &[&str]| Claim {
            id: "c".into(),
            paper: "p".into(),
            evidence: None,
            measure: Measure::Srt { threshold: 0.5 },
            kind: ClaimKind::All(compare.iter().map(|c| crate::claims::parse_compare(c, None).unwrap()).collect()),
            note: None,
            metric: None,
            lower_is_better: None,
            paired: false,
        };
        let r = decide(&claim(&["fast > slow"]), &groups, "win_rate", false).unwrap();
        assert_eq!(r.verdict, Verdict::Holds);
        assert_eq!(r.parts[0].cmp.diff, 800.0 - 400.0, "steps saved, positive");
        let r = decide(&claim(&["slow > fast"]), &groups, "win_rate", false).unwrap();
        assert_eq!(r.verdict, Verdict::DoesNotHold);
        // Against a group that never reaches it (every seed at the budget, 1000 steps).
        let r = decide(&claim(&["slow > never", "fast > slow"]), &groups, "win_rate", false).unwrap();
        assert_eq!(r.verdict, Verdict::Holds);
        // Two groups at the budget on every seed: nothing separates them.
        let both = vec![groups[2].clone(), Group { label: "never2".into(), runs: groups[2].runs.clone() }];
        let r = decide(&claim(&["never > never2"]), &both, "win_rate", false).unwrap();
        assert!(matches!(r.verdict, Verdict::Undecided { .. }), "{r:?}");
        // Not `>=` or `~` either, though their interval is the point 0 inside the margin.
        for c in ["never >= never2", "never ~ never2"] {
            let r = decide(&claim(&[c]), &both, "win_rate", false).unwrap();
            assert_eq!(r.verdict, Verdict::Undecided { seeds: None }, "{c}: {r:?}");
        }
        // `>=` margins are fractions of the budget: 5% of 1000 steps.
        let r = decide(&claim(&["slow >= fast"]), &groups, "win_rate", false).unwrap();
        assert_eq!(r.parts[0].bound, -50.0);
        assert_eq!(r.verdict, Verdict::DoesNotHold);
        assert_eq!(
            decide(&claim(&["fast > nope"]), &groups, "win_rate", false).unwrap_err(),
            Missing("nope has no value".into())
        );
    }

    /// One training measured two ways: seeds far apart, each seed's two values 0.01 apart. The
    /// unpaired interval sees the seeds' spread; the paired one only the 0.01.
    #[test]
    fn a_paired_claim_is_decided_on_each_seeds_difference() {
        let level = [0.2, 0.8, 0.4, 0.9, 0.5, 0.6];
        let group = |label: &str, shift: f64, seeds: &[u64]| Group {
            label: label.into(),
            runs: seeds.iter().map(|&s| run(s, &[level[s as usize - 1] + shift; 5], 0.0)).collect(),
        };
        let groups = vec![
            group("a", 0.0, &[1, 2, 3, 4, 5]),
            group("b", -0.01, &[1, 2, 3, 4, 5]),
            group("c", 0.0, &[1, 2, 3, 4, 6]),
        ];
        let claim = |compare: &str, paired: bool| Claim {
            id: "c".into(),
            paper: "p".into(),
            evidence: None,
            measure: Measure::Area,
            kind: ClaimKind::All(vec![crate::claims::parse_compare(compare, Some(0.05)).unwrap()]),
            note: None,
            metric: None,
            lower_is_better: None,
            paired,
        };
        let unpaired = decide(&claim("a ~ b", false), &groups, "win_rate", false).unwrap();
        assert!(matches!(unpaired.verdict, Verdict::Undecided { .. }), "{unpaired:?}");
        let paired = decide(&claim("a ~ b", true), &groups, "win_rate", false).unwrap();
        assert_eq!(paired.verdict, Verdict::Holds, "{paired:?}");
        let c = &paired.parts[0].cmp;
        assert!(
            (c.diff - 0.01).abs() < 1e-9 && (c.ci_low - 0.01).abs() < 1e-9 && (c.ci_high - 0.01).abs() < 1e-9,
            "{c:?}"
        );
        assert_eq!(paired.parts[0].what, "a ~ b, paired by seed");
        assert!((unpaired.parts[0].cmp.diff - c.diff).abs() < 1e-12, "the same difference of means");
        // Pairs need the same seeds on both sides.
        let e = decide(&claim("a ~ c", true), &groups, "win_rate", false).unwrap_err();
        assert!(e.0.contains("do not have the same seeds"), "{e:?}");
    }

    #[test]
    fn instability_is_the_largest_fall_below_the_running_peak() {
        assert_eq!(instability(&[0.1, 0.5, 0.3, 0.9, 0.2, 0.8]), 0.9 - 0.2);
        assert_eq!(instability(&[0.1, 0.2, 0.3]), 0.0);
        assert_eq!(instability(&[]), 0.0);
    }

    #[test]
    fn a_growing_gap_is_decided_on_paired_seeds() {
        // a leads b by 0.1 at 8 agents and by 0.5 at 1024, on every seed.
        let a = [(0.9, 0.8), (0.85, 0.75), (0.95, 0.85), (0.9, 0.82), (0.88, 0.8)];
        let b: Vec<(f64, f64)> = a.iter().map(|(x, y)| (x - 0.1 - 0.01, y - 0.5 + 0.01)).collect();
        let c = gap_growth(&a, &b);
        assert!((c.diff - 0.38).abs() < 1e-9, "{c}");
        assert_eq!(c.verdict, Verdict::Holds, "{c}");
        // The same gap at both populations: never "holds".
        let same: Vec<(f64, f64)> = a.iter().map(|(x, y)| (x - 0.1, y - 0.1)).collect();
        assert_ne!(gap_growth(&a, &same).verdict, Verdict::Holds);
    }
}
