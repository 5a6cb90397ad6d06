//! Statistics over seeds, the unit of evidence: a cell of a table is the mean over its runs'
//! seeds (each seed's episodes pooled first) with a 95% percentile-bootstrap interval over
//! seeds, `n`, the standard deviation over seeds and, from 5 seeds up, the interquartile mean;
//! a comparison of two groups is decided only when the 95% intervals of their difference clear
//! the comparison's margin, and is otherwise "undecided" with the seeds that would decide it at
//! the observed spread.
//!
//! The bootstrap follows rliable's stratified bootstrap: runs are resampled with replacement
//! within each stratum (task), never across, with a fixed bootstrap seed so that a report is
//! reproducible; [`RESAMPLES`] resamples unless asked otherwise. With few seeds the percentile
//! bootstrap is too narrow (the variance of a resampled mean is (n - 1) / n of the sample
//! mean's, and its quantiles are normal ones: for normal seeds it covers 80% where it says 95% at 3 seeds
//! per group, 86% at 5 and 92% at 12; Welch's 95-96%), so a comparison also carries Welch's t
//! interval of the difference and is decided on the hull of the two (see [`Comparison`]).

use rand::RngExt;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Bootstrap resamples of every interval.
pub const RESAMPLES: usize = 10_000;

/// The bootstrap's seed (fixed: the same values always give the same interval).
pub const BOOTSTRAP_SEED: u64 = 20_261_220;

/// Seeds from which a cell also shows its interquartile mean.
pub const IQM_FROM: usize = 5;

/// A cell over seeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeedStats {
    /// Mean over seeds.
    pub mean: f64,
    /// Lower end of the 95% bootstrap interval of the mean (NaN below 2 seeds).
    pub ci_low: f64,
    /// Upper end of the interval (NaN below 2 seeds).
    pub ci_high: f64,
    /// Seeds.
    pub n: usize,
    /// Population standard deviation over seeds.
    pub std: f64,
    /// Interquartile mean over seeds, from [`IQM_FROM`] seeds.
    pub iqm: Option<f64>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Linear-interpolation quantile `q` in [0, 1] of sorted values (numpy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The interquartile mean: the mean of the middle 50% of the values, the quarter at each end
/// trimmed (as `scipy.stats.trim_mean(x, 0.25)`, rliable's IQM).
pub fn iqm(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// The 95% percentile-bootstrap interval of `stat` over strata resampled with replacement
/// within each stratum (rliable's stratified bootstrap). Every stratum needs a value; an
/// interval needs two values in some stratum (else NaN).
pub fn stratified_ci(strata: &[&[f64]], stat: impl Fn(&[Vec<f64>]) -> f64, resamples: usize, seed: u64) -> (f64, f64) {
    if strata.iter().any(|s| s.is_empty()) || strata.iter().all(|s| s.len() < 2) || resamples == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = srsv_envs::stream_rng(seed, "bootstrap", 0);
    let mut draws: Vec<Vec<f64>> = strata.iter().map(|s| vec![0.0; s.len()]).collect();
    let mut stats = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        for (s, d) in strata.iter().zip(draws.iter_mut()) {
            for x in d.iter_mut() {
                *x = s[rng.random_range(0..s.len())];
            }
        }
        stats.push(stat(&draws));
    }
    stats.sort_by(f64::total_cmp);
    (quantile(&stats, 0.025), quantile(&stats, 0.975))
}

/// The statistics of one cell: `values` holds one number per seed.
pub fn cell(values: &[f64]) -> SeedStats {
    let n = values.len();
    if n == 0 {
        return SeedStats { mean: f64::NAN, ci_low: f64::NAN, ci_high: f64::NAN, n, std: f64::NAN, iqm: None };
    }
    let m = mean(values);
    let std = (values.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64).sqrt();
    let (ci_low, ci_high) = stratified_ci(&[values], |d| mean(&d[0]), RESAMPLES, BOOTSTRAP_SEED);
    SeedStats { mean: m, ci_low, ci_high, n, std, iqm: (n >= IQM_FROM).then(|| iqm(values)) }
}

/// The two-sided 95% quantile of Student's t (its 97.5% point) with `df` degrees of freedom,
/// fractional for Welch's; NaN below one degree of freedom.
pub fn t975(df: f64) -> f64 {
    if df.is_nan() || df < 1.0 {
        return f64::NAN;
    }
    StudentsT::new(0.0, 1.0, df).map_or(f64::NAN, |t| t.inverse_cdf(0.975))
}

/// Sample variance (n - 1 in the denominator).
fn sample_var(v: &[f64]) -> f64 {
    let m = mean(v);
    v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64
}

/// Welch's 95% t interval of mean(a) - mean(b) (unequal variances, Welch-Satterthwaite degrees
/// of freedom), as `scipy.stats.ttest_ind(a, b, equal_var=False).confidence_interval()`. NaN
/// while a group has fewer than 2 values; a point when neither group varies (scipy: NaN; the
/// bootstrap's interval is that point too).
pub fn welch_ci(a: &[f64], b: &[f64]) -> (f64, f64) {
    if a.len() < 2 || b.len() < 2 {
        return (f64::NAN, f64::NAN);
    }
    let diff = mean(a) - mean(b);
    let (va, vb) = (sample_var(a) / a.len() as f64, sample_var(b) / b.len() as f64);
    let se2 = va + vb;
    if se2 == 0.0 {
        return (diff, diff);
    }
    let df = se2 * se2 / (va * va / (a.len() - 1) as f64 + vb * vb / (b.len() - 1) as f64);
    let half = t975(df) * se2.sqrt();
    (diff - half, diff + half)
}

/// The one-sample 95% t interval of the mean of `d` (n - 1 degrees of freedom), for paired
/// differences. NaN below 2 values.
pub fn t_ci(d: &[f64]) -> (f64, f64) {
    if d.len() < 2 {
        return (f64::NAN, f64::NAN);
    }
    let half = t975((d.len() - 1) as f64) * (sample_var(d) / d.len() as f64).sqrt();
    (mean(d) - half, mean(d) + half)
}

/// How one group must stand to another for a claim to hold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Relation {
    /// `A >= B`: mean(A) - mean(B) above `-margin` (default margin 0.05).
    AtLeast(f64),
    /// `A > B`: the difference above 0.
    Greater,
    /// `A >> B`: the difference above `margin` (default 0.10).
    MuchGreater(f64),
    /// `A ~ B`: the difference within `±margin` (default 0.10): holds when the whole interval
    /// lies inside, does not hold when it lies wholly outside (the two differ).
    Within(f64),
}

impl Relation {
    /// The bound the difference's interval must clear (`~`: its half-width, the band being
    /// `±bound`).
    pub fn threshold(self) -> f64 {
        match self {
            Relation::AtLeast(m) => -m,
            Relation::Greater => 0.0,
            Relation::MuchGreater(m) | Relation::Within(m) => m,
        }
    }

    /// `>=`, `>`, `>>` or `~`.
    pub fn symbol(self) -> &'static str {
        match self {
            Relation::AtLeast(_) => ">=",
            Relation::Greater => ">",
            Relation::MuchGreater(_) => ">>",
            Relation::Within(_) => "~",
        }
    }
}

/// What the seeds say about a claim.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The whole interval clears the bound.
    Holds,
    /// The whole interval lies below the bound.
    DoesNotHold,
    /// The interval straddles the bound; `seeds` per group would decide it at the observed
    /// spread (n x (half-width / distance to the bound)^2, rounded up; `None` when the
    /// difference sits on the bound).
    Undecided {
        /// Seeds per group that would decide it.
        seeds: Option<usize>,
    },
}

/// A comparison of two groups over seeds. Its verdict reads the hull of the two intervals
/// (from the lower of their lower ends to the higher of their upper ends): the stratified
/// bootstrap's, rliable's, and Welch's t interval, which keeps its 95% at 3-5 seeds where the
/// percentile bootstrap does not.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    /// mean(A) - mean(B).
    pub diff: f64,
    /// 95% bootstrap interval of the difference (A and B resampled separately).
    pub ci_low: f64,
    /// Upper end.
    pub ci_high: f64,
    /// Welch's 95% t interval of the difference (paired: the one-sample t interval of the
    /// seeds' differences); NaN where it is not defined.
    pub t_low: f64,
    /// Upper end.
    pub t_high: f64,
    /// Seeds of A and of B.
    pub n: (usize, usize),
    /// The verdict.
    pub verdict: Verdict,
}

/// Compares groups `a` and `b` (one value per seed each) under `rel`.
pub fn compare(a: &[f64], b: &[f64], rel: Relation) -> Comparison {
    let diff = mean(a) - mean(b);
    let boot = stratified_ci(&[a, b], |d| mean(&d[0]) - mean(&d[1]), RESAMPLES, BOOTSTRAP_SEED);
    decided(diff, boot, welch_ci(a, b), (a.len(), b.len()), rel)
}

/// Compares two groups seed by seed: `d` holds each seed's A - B (the groups have the same
/// seeds, e.g. one training measured two ways). The interval resamples the seeds, each keeping
/// its pair, so what the seeds share cancels out of the difference.
pub fn compare_paired(d: &[f64], rel: Relation) -> Comparison {
    let boot = stratified_ci(&[d], |x| mean(&x[0]), RESAMPLES, BOOTSTRAP_SEED);
    decided(mean(d), boot, t_ci(d), (d.len(), d.len()), rel)
}

/// Fewer seeds than this in either group decide nothing: the bootstrap cannot see the spread of
/// a group of one or two seeds, so its interval would be the other group's alone.
pub const MIN_SEEDS: usize = 3;

/// The verdict on a difference `diff` with bootstrap interval `boot` and t interval `t` over
/// `n` seeds under `rel` (see [`Verdict`]), read on the hull of the two intervals (the bootstrap
/// alone where the t interval is NaN); undecided while either group has fewer than
/// [`MIN_SEEDS`].
pub fn decided(diff: f64, boot: (f64, f64), t: (f64, f64), n: (usize, usize), rel: Relation) -> Comparison {
    // `min` / `max` skip a NaN end: without a t interval the hull is the bootstrap's.
    let (lo, hi) = (boot.0.min(t.0), boot.1.max(t.1));
    let mut c = decided_any_n(diff, lo, hi, n, rel);
    (c.ci_low, c.ci_high, c.t_low, c.t_high) = (boot.0, boot.1, t.0, t.1);
    if n.0.min(n.1) < MIN_SEEDS && c.verdict != (Verdict::Undecided { seeds: None }) {
        let seeds = match c.verdict {
            Verdict::Undecided { seeds: Some(k) } => k.max(MIN_SEEDS),
            _ => MIN_SEEDS,
        };
        c.verdict = Verdict::Undecided { seeds: Some(seeds) };
    }
    c
}

fn decided_any_n(diff: f64, ci_low: f64, ci_high: f64, n: (usize, usize), rel: Relation) -> Comparison {
    let k = n.0.max(n.1) as f64;
    let half = (ci_high - ci_low) / 2.0;
    if let Relation::Within(m) = rel {
        let verdict = if ci_low > -m && ci_high < m {
            Verdict::Holds
        } else if ci_low > m || ci_high < -m {
            Verdict::DoesNotHold
        } else {
            // The interval must shrink to fit inside the band, or to clear its nearer edge.
            let distance = (diff.abs() - m).abs();
            let seeds = (distance > 0.0 && half.is_finite()).then(|| (k * (half / distance).powi(2)).ceil() as usize);
            Verdict::Undecided { seeds }
        };
        return Comparison { diff, ci_low, ci_high, t_low: f64::NAN, t_high: f64::NAN, n, verdict };
    }
    let bound = rel.threshold();
    let verdict = if ci_low > bound {
        Verdict::Holds
    } else if ci_high < bound {
        Verdict::DoesNotHold
    } else {
        let distance = (diff - bound).abs();
        let seeds = (distance > 0.0 && half.is_finite()).then(|| (k * (half / distance).powi(2)).ceil() as usize);
        Verdict::Undecided { seeds }
    };
    Comparison { diff, ci_low, ci_high, t_low: f64::NAN, t_high: f64::NAN, n, verdict }
}

impl std::fmt::Display for Comparison {
    /// `holds (+0.120 [+0.040, +0.200], n = 5/5)`, or `≈ (undecided: ...; about 12 seeds per
    /// group would decide it)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t =
            if self.t_low.is_nan() { String::new() } else { format!("; t [{:+.3}, {:+.3}]", self.t_low, self.t_high) };
        let numbers =
            format!("{:+.3} [{:+.3}, {:+.3}]{t}, n = {}/{}", self.diff, self.ci_low, self.ci_high, self.n.0, self.n.1);
        match self.verdict {
            Verdict::Holds => write!(f, "holds ({numbers})"),
            Verdict::DoesNotHold => write!(f, "does not hold ({numbers})"),
            Verdict::Undecided { seeds: Some(k) } => {
                write!(f, "≈ (undecided: {numbers}; about {k} seeds per group would decide it)")
            }
            Verdict::Undecided { seeds: None } => write!(f, "≈ (undecided: {numbers})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// No t interval: the verdict reads the bootstrap interval alone.
    const NO_T: (f64, f64) = (f64::NAN, f64::NAN);

    /// The exact bootstrap distribution of the mean of 3 values: all 27 equally likely
    /// resamples.
    fn exact_ci(v: &[f64; 3]) -> (f64, f64) {
        let mut means = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    means.push((v[i] + v[j] + v[k]) / 3.0);
                }
            }
        }
        means.sort_by(f64::total_cmp);
        // The 2.5% and 97.5% points of the discrete distribution (each mean has mass 1/27).
        let at = |q: f64| means[((q * 27.0).ceil() as usize).clamp(1, 27) - 1];
        (at(0.025), at(0.975))
    }

    #[test]
    fn the_bootstrap_interval_matches_the_exact_bootstrap_distribution() {
        let v = [0.1, 0.5, 0.9];
        let s = cell(&v);
        let (lo, hi) = exact_ci(&v);
        assert!((s.mean - 0.5).abs() < 1e-12);
        // Only 10,000 resamples of a 10-point distribution: within one of its steps.
        assert!((s.ci_low - lo).abs() <= 0.134 && (s.ci_high - hi).abs() <= 0.134, "{s:?} vs ({lo}, {hi})");
        assert!(s.ci_low < s.mean && s.mean < s.ci_high);
        assert_eq!(s.n, 3);
        assert!((s.std - (0.32f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.iqm, None, "no IQM below 5 seeds");
        // Reproducible: a fixed bootstrap seed.
        assert_eq!(cell(&v), s);
        // One seed: no interval.
        let one = cell(&[0.7]);
        assert!(one.ci_low.is_nan() && one.ci_high.is_nan() && one.mean == 0.7);
    }

    #[test]
    fn the_stratified_bootstrap_resamples_within_each_stratum() {
        // Two strata of constant values: any within-stratum resample keeps each stratum's mean,
        // so the interval of the mean of the two means is a point.
        let (a, b) = ([1.0, 1.0, 1.0], [3.0, 3.0]);
        let (lo, hi) = stratified_ci(&[&a, &b], |d| (mean(&d[0]) + mean(&d[1])) / 2.0, 1000, 1);
        assert_eq!((lo, hi), (2.0, 2.0));
    }

    #[test]
    fn the_iqm_trims_a_quarter_at_each_end() {
        // Sorted 1 2 | 3 4 5 6 | 9 100: the middle four.
        assert_eq!(iqm(&[9.0, 1.0, 2.0, 3.0, 100.0, 4.0, 5.0, 6.0]), 4.5);
        let s = cell(&[0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.iqm, Some(2.0));
    }

    #[test]
    fn overlapping_groups_are_undecided_and_separated_ones_are_decided() {
        let a = [0.80, 0.85, 0.90, 0.82, 0.88];
        let b = [0.30, 0.35, 0.40, 0.32, 0.38];
        for rel in [Relation::AtLeast(0.05), Relation::Greater, Relation::MuchGreater(0.10)] {
            let c = compare(&a, &b, rel);
            assert_eq!(c.verdict, Verdict::Holds, "{} {c}", rel.symbol());
            assert_eq!(compare(&b, &a, rel).verdict, Verdict::DoesNotHold, "{}", rel.symbol());
        }
        // Overlapping: a difference of 0.02 with a spread of 0.1.
        let c = [0.70, 0.90, 0.80, 0.60, 1.00];
        let d = [0.68, 0.88, 0.78, 0.58, 0.98];
        let cmp = compare(&c, &d, Relation::Greater);
        let Verdict::Undecided { seeds: Some(k) } = cmp.verdict else { panic!("{cmp}") };
        // The half-width of the hull of the two intervals (Welch's is the wider at 5 seeds).
        assert!(cmp.t_low < cmp.ci_low && cmp.t_high > cmp.ci_high, "{cmp:?}");
        let half = (cmp.t_high - cmp.t_low) / 2.0;
        assert_eq!(k, (5.0 * (half / 0.02f64).powi(2)).ceil() as usize);
        assert!(k > 5, "more seeds than the 5 given: {k}");
        assert!(cmp.to_string().starts_with("≈ (undecided: +0.020 ["), "{cmp}");
        // `A >= B` with B a little ahead, within the margin: holds.
        let e = [0.80, 0.81, 0.79, 0.80, 0.80];
        let f = [0.82, 0.83, 0.81, 0.82, 0.82];
        assert_eq!(compare(&e, &f, Relation::AtLeast(0.05)).verdict, Verdict::Holds);
        assert_eq!(compare(&e, &f, Relation::Greater).verdict, Verdict::DoesNotHold);
    }

    #[test]
    fn within_holds_inside_the_band_and_fails_wholly_outside_it() {
        let r = Relation::Within(0.1);
        assert_eq!(decided(0.02, (-0.05, 0.08), NO_T, (5, 5), r).verdict, Verdict::Holds);
        assert_eq!(decided(0.30, (0.15, 0.45), NO_T, (5, 5), r).verdict, Verdict::DoesNotHold);
        assert_eq!(decided(-0.30, (-0.45, -0.15), NO_T, (5, 5), r).verdict, Verdict::DoesNotHold);
        // Straddling an edge: undecided, with the seeds that would shrink it to one side.
        let Verdict::Undecided { seeds: Some(k) } = decided(0.05, (-0.03, 0.13), NO_T, (5, 5), r).verdict else {
            panic!("undecided expected")
        };
        // half-width 0.08, distance to the band's edge 0.05: 5 x (0.08 / 0.05)^2 = 12.8.
        assert_eq!(k, 13);
        assert_eq!(r.symbol(), "~");
    }

    #[test]
    fn the_t_intervals_match_scipy() {
        // scipy.stats.ttest_ind(a, b, equal_var=False).confidence_interval() and
        // ttest_1samp(d, 0).confidence_interval(), scipy 1.16.
        let close = |x: (f64, f64), y: (f64, f64)| (x.0 - y.0).abs() < 1e-9 && (x.1 - y.1).abs() < 1e-9;
        let w = welch_ci(&[0.924, 0.832, 0.746], &[0.572, 0.761, 0.62]);
        assert!(close(w, (-0.030_320_120_187_422_417, 0.396_320_120_187_422_5)), "{w:?}");
        let w = welch_ci(&[1.0, 2.0, 3.0, 4.0, 10.0], &[2.0, 2.5, 2.0]);
        assert!(close(w, (-2.543_555_659_596_343, 6.210_222_326_263_009)), "{w:?}");
        let p = t_ci(&[0.01, 0.02, 0.04]);
        assert!(close(p, (-0.014_612_497_002_634_26, 0.061_279_163_669_300_93)), "{p:?}");
        assert!((t975(4.0) - 2.776_445_105).abs() < 1e-8 && t975(0.5).is_nan());
        // Neither group varies: a point; a group of one: undefined.
        assert_eq!(welch_ci(&[1.0, 1.0], &[0.5, 0.5, 0.5]), (0.5, 0.5));
        assert!(welch_ci(&[1.0], &[0.5, 0.6]).0.is_nan());
    }

    /// Coverage of the 95% intervals of a difference of two groups of `n` normal seeds with
    /// equal means, over `trials` draws: (percentile bootstrap, Welch).
    fn coverage(n: usize, trials: usize, resamples: usize) -> (f64, f64) {
        let mut rng = srsv_envs::stream_rng(7, "coverage", n as u64);
        let mut normal = || {
            // Box-Muller.
            let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let mut hits = (0, 0);
        for t in 0..trials {
            let a: Vec<f64> = (0..n).map(|_| normal()).collect();
            let b: Vec<f64> = (0..n).map(|_| normal()).collect();
            let boot = stratified_ci(&[&a, &b], |d| mean(&d[0]) - mean(&d[1]), resamples, t as u64);
            let w = welch_ci(&a, &b);
            hits.0 += usize::from(boot.0 < 0.0 && 0.0 < boot.1);
            hits.1 += usize::from(w.0 < 0.0 && 0.0 < w.1);
        }
        let f = |h: usize| h as f64 / trials as f64;
        (f(hits.0), f(hits.1))
    }

    /// Why a verdict needs Welch's interval too: with 3 or 5 seeds per group the percentile
    /// bootstrap's "95%" interval misses the true difference far more often than 5% of the
    /// time. `cargo test --release -p srsv-lab under_covers -- --nocapture` prints the figures the
    /// docs quote.
    #[test]
    fn the_bootstrap_under_covers_with_few_seeds_and_welch_does_not() {
        for (n, boot_range) in [(3, 0.75..0.85), (5, 0.84..0.92), (12, 0.91..0.96)] {
            let (boot, welch) = coverage(n, 4000, 1000);
            println!("{n} seeds per group: bootstrap {boot:.3}, Welch {welch:.3}");
            assert!(boot_range.contains(&boot), "{n}: bootstrap covers {boot}");
            assert!((0.93..0.975).contains(&welch), "{n}: Welch covers {welch}");
        }
    }

    #[test]
    fn three_seeds_the_bootstrap_separates_but_welch_does_not_are_undecided() {
        // HalfCheetah 2x3's SrSv and MAT at 0.2 M steps with their first 3 seeds (rounded; the
        // 5-seed report decides it): the percentile bootstrap's interval lies above 0, Welch's
        // does not.
        let (a, b) = ([0.924, 0.832, 0.746], [0.572, 0.761, 0.62]);
        let c = compare(&a, &b, Relation::Greater);
        assert!(c.ci_low > 0.0 && c.t_low < 0.0, "{c:?}");
        assert!(matches!(c.verdict, Verdict::Undecided { seeds: Some(_) }), "{c}");
        assert!(c.to_string().contains("; t [-0.030, +0.396]"), "{c}");
        // Far apart, both intervals clear the bound: holds.
        assert_eq!(compare(&a, &[0.21, 0.06, 0.38], Relation::Greater).verdict, Verdict::Holds);
    }

    #[test]
    fn a_group_of_fewer_than_three_seeds_decides_nothing() {
        // Clearly apart, but one group has a single seed: undecided, asking for 3.
        let c = compare(&[0.9, 0.91, 0.92, 0.9], &[0.1], Relation::Greater);
        assert_eq!(c.verdict, Verdict::Undecided { seeds: Some(MIN_SEEDS) });
        let c = compare(&[0.9, 0.91, 0.92], &[0.1, 0.12, 0.11], Relation::Greater);
        assert_eq!(c.verdict, Verdict::Holds);
    }
}
