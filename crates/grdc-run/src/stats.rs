//! Statistics for evaluation and reporting.
//!
//! Per-cell summaries use the sample mean, the sample standard deviation (1) and a Student-t
//! 95% confidence interval (2). Aggregates across tasks follow Agarwal et al. (2021,
//! "Deep RL at the edge of the statistical precipice") with rliable's estimators: the
//! interquartile mean (3), median and mean (3b), optimality gap (4), with percentile
//! confidence intervals from a stratified bootstrap (5), and the probability of improvement
//! (6). As in rliable, IQM and OG pool every run of every task, while the median and the
//! mean are those of the per-task means: a task with fewer seeds weighs as much as the
//! others.
//! A win rate over episodes (0/1 outcomes) gets the Wilson score interval (7), which stays
//! inside `[0, 1]` and keeps its coverage where the t interval (2) fails: few episodes, or
//! rates near 0 or 1 (Brown, Cai and DasGupta 2001, "Interval estimation for a binomial
//! proportion").
//!
//! ```text
//! s = sqrt( Σ (x_i − x̄)² / (n − 1) )                                     (1)
//! CI95 = x̄ ± t_{0.975, n−1} · s / sqrt(n)                                  (2)
//! IQM = mean of the sorted scores x_(k+1..n−k),  k = floor(n / 4)          (3)
//! median = median_t x̄_t,  mean = 1/T Σ_t x̄_t,  x̄_t the mean of task t's runs   (3b)
//! OG  = mean of max(γ − x_i, 0),  γ = 1 on normalised scores               (4)
//! bootstrap: for every task resample its runs with replacement (keeping each task's run
//!            count), recompute the aggregate on the resampled scores; the CI is the
//!            2.5th and 97.5th percentile (linear interpolation) of R replicates     (5)
//! P(X > Y) = 1/T Σ_t 1/(n_t m_t) Σ_i Σ_j [x_ti > y_tj] + ½ [x_ti = y_tj]     (6)
//! p̂ = k / n,  z = 1.959964:
//! Wilson = ( p̂ + z²/(2n) ± z · sqrt( p̂(1 − p̂)/n + z²/(4n²) ) ) / (1 + z²/n)      (7)
//! ```
//!
//! The bootstrap is seeded (ChaCha8) and therefore deterministic.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Arithmetic mean (NaN for no values).
pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() { f64::NAN } else { x.iter().sum::<f64>() / x.len() as f64 }
}

/// Sample standard deviation, equation (1); 0 for a single value, NaN for none.
pub fn std(x: &[f64]) -> f64 {
    match x.len() {
        0 => f64::NAN,
        1 => 0.0,
        n => {
            let m = mean(x);
            (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1) as f64).sqrt()
        }
    }
}

/// The 0.975 quantile of Student's t with `df` degrees of freedom (the factor of a
/// two-sided 95% interval).
///
/// Exact (to 9 digits) for `df ≤ 30` from a table; above, the Cornish–Fisher expansion in
/// `1/df` around the normal quantile (error < 2e-6, largest just above the table).
pub fn t975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706_204_736,
        4.302_652_730,
        3.182_446_305,
        2.776_445_105,
        2.570_581_836,
        2.446_911_851,
        2.364_624_252,
        2.306_004_135,
        2.262_157_163,
        2.228_138_852,
        2.200_985_160,
        2.178_812_830,
        2.160_368_656,
        2.144_786_688,
        2.131_449_546,
        2.119_905_299,
        2.109_815_578,
        2.100_922_040,
        2.093_024_054,
        2.085_963_447,
        2.079_613_845,
        2.073_873_068,
        2.068_657_610,
        2.063_898_562,
        2.059_538_553,
        2.055_529_439,
        2.051_830_516,
        2.048_407_142,
        2.045_229_642,
        2.042_272_456,
    ];
    if df == 0 {
        return f64::NAN;
    }
    if df <= 30 {
        return TABLE[df - 1];
    }
    let z: f64 = 1.959_963_984_540;
    let n = df as f64;
    let (z3, z5, z7) = (z.powi(3), z.powi(5), z.powi(7));
    z + (z3 + z) / (4.0 * n)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * n * n)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * n * n * n)
}

/// Half-width of the 95% Student-t CI of the mean, equation (2); 0 for one value.
pub fn ci95_half_width(x: &[f64]) -> f64 {
    match x.len() {
        0 => f64::NAN,
        1 => 0.0,
        n => t975(n - 1) * std(x) / (n as f64).sqrt(),
    }
}

/// Mean, standard deviation and 95% CI half-width of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Number of values.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
    /// Half-width of the 95% Student-t CI.
    pub ci95: f64,
}

impl Summary {
    /// Summarise `x`.
    pub fn of(x: &[f64]) -> Self {
        Self { n: x.len(), mean: mean(x), std: std(x), ci95: ci95_half_width(x) }
    }
}

/// Quantile `q ∈ [0, 1]` of **sorted** data with linear interpolation (NumPy's default).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn sorted(x: &[f64]) -> Vec<f64> {
    let mut v = x.to_vec();
    if !v.is_sorted_by(|a, b| a.total_cmp(b).is_le()) {
        v.sort_by(f64::total_cmp);
    }
    v
}

/// Whether `x` holds a NaN: the order statistics and the gap below are then NaN too (a
/// sort would put it last, where trimming could drop it, and `max` would skip it).
fn any_nan(x: &[f64]) -> bool {
    x.iter().any(|v| v.is_nan())
}

/// Median (NaN when a value is NaN).
pub fn median(x: &[f64]) -> f64 {
    if any_nan(x) {
        return f64::NAN;
    }
    quantile_sorted(&sorted(x), 0.5)
}

/// Interquartile mean, equation (3) (as `scipy.stats.trim_mean(x, 0.25)`; NaN when a value
/// is NaN).
pub fn iqm(x: &[f64]) -> f64 {
    if any_nan(x) {
        return f64::NAN;
    }
    let s = sorted(x);
    let k = s.len() / 4;
    mean(&s[k..s.len() - k])
}

/// Optimality gap with target `gamma`, equation (4) (NaN when a value is NaN).
pub fn optimality_gap(x: &[f64], gamma: f64) -> f64 {
    if x.is_empty() || any_nan(x) {
        return f64::NAN;
    }
    x.iter().map(|v| (gamma - v).max(0.0)).sum::<f64>() / x.len() as f64
}

/// A point estimate with a confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Estimate on the original data.
    pub point: f64,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
}

/// The 95% Wilson score interval of a proportion, equation (7): `successes` of `n` trials.
/// The point is `p̂ = successes / n`; for `n = 0` every field is NaN.
///
/// # Panics
/// If `successes > n`.
pub fn wilson95(successes: usize, n: usize) -> Interval {
    assert!(successes <= n, "wilson95: {successes} successes of {n} trials");
    if n == 0 {
        return Interval { point: f64::NAN, lo: f64::NAN, hi: f64::NAN };
    }
    const Z: f64 = 1.959_963_984_540;
    let (k, n) = (successes as f64, n as f64);
    let p = k / n;
    let z2n = Z * Z / n;
    let centre = (p + z2n / 2.0) / (1.0 + z2n);
    let half = Z * (p * (1.0 - p) / n + z2n / (4.0 * n)).sqrt() / (1.0 + z2n);
    // At k = 0 (k = n) the lower (upper) bound is 0 (1) exactly; rounding would leave ±1e-17.
    let lo = if successes == 0 { 0.0 } else { (centre - half).max(0.0) };
    let hi = if k == n { 1.0 } else { (centre + half).min(1.0) };
    Interval { point: p, lo, hi }
}

/// Settings of the stratified bootstrap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bootstrap {
    /// Number of replicates `R`.
    pub reps: usize,
    /// RNG seed.
    pub seed: u64,
}

impl Default for Bootstrap {
    /// marl-eval's 50,000 replicates, seed 0.
    fn default() -> Self {
        Self { reps: 50_000, seed: 0 }
    }
}

/// An aggregate over tasks of runs (rliable's `aggregate_*` functions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aggregate {
    /// Interquartile mean of every run, equation (3).
    Iqm,
    /// Median of the per-task means, equation (3b).
    Median,
    /// Mean of the per-task means, equation (3b).
    Mean,
    /// Optimality gap of every run below `γ`, equation (4).
    OptimalityGap(f64),
}

impl Aggregate {
    /// The aggregate of `tasks[t][run]`, given the same runs pooled and sorted and the
    /// per-task means (`task_means[t]`).
    fn of(self, pooled_sorted: &[f64], task_means: &[f64]) -> f64 {
        match self {
            Aggregate::Iqm => iqm(pooled_sorted),
            Aggregate::Median => median(task_means),
            Aggregate::Mean => mean(task_means),
            Aggregate::OptimalityGap(gamma) => optimality_gap(pooled_sorted, gamma),
        }
    }

    /// The aggregate of `scores[task][run]` (tasks without runs ignored).
    pub fn of_tasks(self, scores: &[Vec<f64>]) -> f64 {
        let tasks: Vec<&Vec<f64>> = scores.iter().filter(|t| !t.is_empty()).collect();
        let pooled = sorted(&tasks.iter().copied().flatten().copied().collect::<Vec<_>>());
        let means: Vec<f64> = tasks.iter().map(|t| mean(t)).collect();
        self.of(&pooled, &means)
    }
}

/// One stratified resample of `tasks` into `pooled` (every task's draws, in task order) and
/// `means` (each task's mean of its draws).
fn resample_into(
    rng: &mut ChaCha8Rng,
    tasks: &[Vec<f64>],
    pooled: &mut Vec<f64>,
    means: &mut Vec<f64>,
) {
    pooled.clear();
    means.clear();
    for runs in tasks {
        let start = pooled.len();
        for _ in 0..runs.len() {
            pooled.push(runs[rng.random_range(0..runs.len())]);
        }
        means.push(mean(&pooled[start..]));
    }
}

fn percentile_interval(point: f64, mut reps: Vec<f64>) -> Interval {
    reps.retain(|v| !v.is_nan());
    reps.sort_by(f64::total_cmp);
    Interval { point, lo: quantile_sorted(&reps, 0.025), hi: quantile_sorted(&reps, 0.975) }
}

/// Stratified-bootstrap 95% CI of `aggregate` over `scores[task][run]`, equation (5).
/// Tasks without runs are ignored.
pub fn stratified_bootstrap(scores: &[Vec<f64>], aggregate: Aggregate, cfg: Bootstrap) -> Interval {
    stratified_bootstrap_all(scores, &[aggregate], cfg)[0]
}

/// Stratified-bootstrap 95% CIs of several aggregates at once: every replicate resample is
/// shared by all of them (as rliable does), so the cost is one resampling per replicate.
/// The result of `aggregates[i]` is element `i`; the intervals of a given aggregate do not
/// depend on which others are computed alongside it.
pub fn stratified_bootstrap_all(
    scores: &[Vec<f64>],
    aggregates: &[Aggregate],
    cfg: Bootstrap,
) -> Vec<Interval> {
    let tasks: Vec<Vec<f64>> = scores.iter().filter(|t| !t.is_empty()).cloned().collect();
    let points: Vec<f64> = aggregates.iter().map(|a| a.of_tasks(&tasks)).collect();
    if tasks.is_empty() {
        return points
            .into_iter()
            .map(|point| Interval { point, lo: f64::NAN, hi: f64::NAN })
            .collect();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut pooled = Vec::with_capacity(tasks.iter().map(Vec::len).sum());
    let mut means = Vec::with_capacity(tasks.len());
    let mut reps: Vec<Vec<f64>> = aggregates.iter().map(|_| Vec::with_capacity(cfg.reps)).collect();
    for _ in 0..cfg.reps {
        resample_into(&mut rng, &tasks, &mut pooled, &mut means);
        // Sorting once lets order statistics (IQM) skip their own sort cheaply.
        pooled.sort_unstable_by(f64::total_cmp);
        for (a, r) in aggregates.iter().zip(&mut reps) {
            r.push(a.of(&pooled, &means));
        }
    }
    points.into_iter().zip(reps).map(|(p, r)| percentile_interval(p, r)).collect()
}

/// `P(X > Y)` for one task with ties counted half (the Mann–Whitney U statistic / (n m));
/// NaN when a value is NaN.
pub fn prob_greater(x: &[f64], y: &[f64]) -> f64 {
    if x.is_empty() || y.is_empty() || any_nan(x) || any_nan(y) {
        return f64::NAN;
    }
    let mut s = 0.0;
    for a in x {
        for b in y {
            s += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    s / (x.len() * y.len()) as f64
}

/// Probability of improvement of X over Y averaged over tasks, equation (6), with a
/// stratified-bootstrap CI (each task's runs of X and of Y resampled independently).
/// `x[t]` and `y[t]` are the runs of task `t`; tasks where either is empty are skipped.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>], cfg: Bootstrap) -> Interval {
    let pairs: Vec<(&Vec<f64>, &Vec<f64>)> =
        x.iter().zip(y).filter(|(a, b)| !a.is_empty() && !b.is_empty()).collect();
    let estimate = |pairs: &[(&Vec<f64>, &Vec<f64>)]| {
        mean(&pairs.iter().map(|(a, b)| prob_greater(a, b)).collect::<Vec<_>>())
    };
    let point = estimate(&pairs);
    if pairs.is_empty() {
        return Interval { point, lo: f64::NAN, hi: f64::NAN };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    let reps = (0..cfg.reps)
        .map(|_| {
            let mut acc = 0.0;
            for (a, b) in &pairs {
                ra.clear();
                ra.extend((0..a.len()).map(|_| a[rng.random_range(0..a.len())]));
                rb.clear();
                rb.extend((0..b.len()).map(|_| b[rng.random_range(0..b.len())]));
                acc += prob_greater(&ra, &rb);
            }
            acc / pairs.len() as f64
        })
        .collect();
    percentile_interval(point, reps)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b}");
    }

    #[test]
    fn mean_std_ci_by_hand() {
        let x = [1.0, 2.0, 3.0, 4.0];
        close(mean(&x), 2.5, 1e-15);
        // Σ(x−2.5)² = 5, /3 → 1.6667, sqrt = 1.2909944487
        close(std(&x), 1.290_994_448_7, 1e-10);
        // 3.182446305 · 1.2909944487 / 2 = 2.0542603
        close(ci95_half_width(&x), 3.182_446_305 * 1.290_994_448_7 / 2.0, 1e-9);
        close(ci95_half_width(&x), 2.054_260_3, 1e-6);
        assert_eq!(ci95_half_width(&[5.0]), 0.0);
        assert!(mean(&[]).is_nan());
    }

    #[test]
    fn wilson_interval_by_hand() {
        // k = 1, n = 3: p = 1/3, z²/n = 1.28049, centre = (1/3 + 0.64025) / 2.28049 = 0.42691,
        // half = 1.95996 · sqrt(0.07407 + 0.32012) / 2.28049 = 0.53948.
        let w = wilson95(1, 3);
        close(w.point, 1.0 / 3.0, 1e-15);
        close(w.lo, 0.061_492, 1e-5);
        close(w.hi, 0.792_340, 1e-5);
        // 8 of 10 (the textbook value 0.4902–0.9433).
        let w = wilson95(8, 10);
        close(w.lo, 0.490_162, 1e-5);
        close(w.hi, 0.943_318, 1e-5);
        // The ends: 0 of 32 is [0, 0.1072], 32 of 32 is [0.8928, 1].
        let (a, b) = (wilson95(0, 32), wilson95(32, 32));
        assert_eq!((a.point, a.lo), (0.0, 0.0));
        close(a.hi, 0.107_18, 1e-4);
        assert_eq!((b.point, b.hi), (1.0, 1.0));
        close(b.lo, 1.0 - a.hi, 1e-12);
        assert!(wilson95(0, 0).lo.is_nan());
    }

    proptest::proptest! {
        /// The interval holds the rate, stays in [0, 1], mirrors under k → n − k and moves up
        /// with k.
        #[test]
        fn wilson_interval_invariants(n in 1usize..2000, k_frac in 0.0f64..=1.0) {
            let k = ((n as f64) * k_frac).round() as usize;
            let w = wilson95(k, n);
            proptest::prop_assert!(0.0 <= w.lo && w.lo <= w.point && w.point <= w.hi && w.hi <= 1.0);
            let m = wilson95(n - k, n);
            proptest::prop_assert!((w.lo - (1.0 - m.hi)).abs() < 1e-12);
            if k < n {
                let up = wilson95(k + 1, n);
                proptest::prop_assert!(up.lo > w.lo && up.hi > w.hi);
            }
        }
    }

    #[test]
    fn t_quantiles() {
        close(t975(1), 12.706_204_736, 1e-9);
        close(t975(30), 2.042_272_456, 1e-9);
        // Reference values: t_{0.975}(40) = 2.021075, (60) = 2.000298, (120) = 1.979930.
        close(t975(40), 2.021_075_390, 2e-6);
        close(t975(60), 2.000_297_822, 1e-6);
        close(t975(120), 1.979_930_405, 1e-6);
        assert!(t975(31) < t975(30));
    }

    #[test]
    fn robust_aggregates_by_hand() {
        let x: Vec<f64> = (1..=8).map(f64::from).collect();
        close(iqm(&x), 4.5, 1e-15); // mean of 3, 4, 5, 6
        close(iqm(&[1.0, 2.0, 3.0, 4.0, 100.0]), 3.0, 1e-15); // k = 1: mean of 2, 3, 4
        close(median(&[3.0, 1.0, 2.0]), 2.0, 1e-15);
        close(median(&[4.0, 1.0, 2.0, 3.0]), 2.5, 1e-15);
        close(optimality_gap(&[0.5, 1.2, 0.9], 1.0), (0.5 + 0.0 + 0.1) / 3.0, 1e-15);
        close(quantile_sorted(&[0.0, 10.0], 0.25), 2.5, 1e-15);
        // A NaN score is NaN in every aggregate, not sorted last and trimmed away (IQM of 4
        // values drops one at each end), skipped by `max` (the gap) or a losing comparison.
        let nan = f64::NAN;
        assert!(iqm(&[1.0, 2.0, 3.0, nan]).is_nan());
        assert!(median(&[1.0, 2.0, nan]).is_nan());
        assert!(optimality_gap(&[nan], 1.0).is_nan());
        assert!(prob_greater(&[nan], &[0.0]).is_nan() && prob_greater(&[0.0], &[nan]).is_nan());
    }

    #[test]
    fn probability_of_improvement_by_hand() {
        close(prob_greater(&[3.0, 4.0], &[1.0, 2.0]), 1.0, 0.0);
        // (1,1)=½ (1,2)=0 (2,1)=1 (2,2)=½ → 2/4
        close(prob_greater(&[1.0, 2.0], &[1.0, 2.0]), 0.5, 0.0);
        let cfg = Bootstrap { reps: 200, seed: 1 };
        let p = probability_of_improvement(
            &[vec![3.0, 4.0], vec![1.0, 2.0]],
            &[vec![1.0, 2.0], vec![1.0, 2.0]],
            cfg,
        );
        close(p.point, 0.75, 1e-15);
        assert!(p.lo <= p.point && p.point <= p.hi);
    }

    #[test]
    fn bootstrap_is_deterministic_and_brackets() {
        let scores = vec![vec![0.1, 0.4, 0.3, 0.9], vec![0.5, 0.6, 0.7, 0.2], vec![1.0, 0.8]];
        let cfg = Bootstrap { reps: 2000, seed: 7 };
        let a = stratified_bootstrap(&scores, Aggregate::Iqm, cfg);
        let b = stratified_bootstrap(&scores, Aggregate::Iqm, cfg);
        assert_eq!(a, b);
        assert!(a.lo < a.point && a.point < a.hi, "{a:?}");
        let c = stratified_bootstrap(&scores, Aggregate::Iqm, Bootstrap { reps: 2000, seed: 8 });
        assert_ne!(a, c);
        // constant data: degenerate interval
        let k = stratified_bootstrap(&[vec![2.0; 3], vec![2.0; 2]], Aggregate::Mean, cfg);
        assert_eq!((k.point, k.lo, k.hi), (2.0, 2.0, 2.0));
    }

    #[test]
    fn shared_resamples_give_the_same_intervals() {
        let scores = vec![vec![0.1, 0.4, 0.3, 0.9], vec![0.5, 0.6, 0.7, 0.2]];
        let cfg = Bootstrap { reps: 500, seed: 4 };
        let all = stratified_bootstrap_all(
            &scores,
            &[Aggregate::Iqm, Aggregate::Mean, Aggregate::Median],
            cfg,
        );
        assert_eq!(all[0], stratified_bootstrap(&scores, Aggregate::Iqm, cfg));
        assert_eq!(all[1], stratified_bootstrap(&scores, Aggregate::Mean, cfg));
        assert_eq!(all[2], stratified_bootstrap(&scores, Aggregate::Median, cfg));
    }

    #[test]
    fn stratification_keeps_task_counts() {
        // Task 0 always 0, task 1 always 1, with 3 and 1 runs: every stratified replicate has
        // exactly three zeros and one one, so the pooled optimality gap is always 0.75, and
        // the mean of the task means always 0.5.
        let cfg = Bootstrap { reps: 500, seed: 3 };
        let scores = [vec![0.0; 3], vec![1.0]];
        let iv = stratified_bootstrap(&scores, Aggregate::OptimalityGap(1.0), cfg);
        assert_eq!((iv.point, iv.lo, iv.hi), (0.75, 0.75, 0.75));
        let iv = stratified_bootstrap(&scores, Aggregate::Mean, cfg);
        assert_eq!((iv.point, iv.lo, iv.hi), (0.5, 0.5, 0.5));
    }

    /// rliable's `aggregate_median` and `aggregate_mean` are those of the per-task means
    /// (a task with fewer seeds weighs the same); IQM and the optimality gap pool the runs.
    #[test]
    fn median_and_mean_are_over_task_means_as_in_rliable() {
        // Task A = [0, 0, 1], task B = [0.9, 0.9, 0.9]: rliable's median(1/3, 0.9); the
        // pooled median would be 0.9.
        let scores = [vec![0.0, 0.0, 1.0], vec![0.9; 3]];
        close(Aggregate::Median.of_tasks(&scores), (1.0 / 3.0 + 0.9) / 2.0, 1e-15);
        // Runs [[0, .5, .9], [.1, .5, .95], [.2, .6, 1]] (rows are runs, columns tasks):
        // np.median(np.mean(scores, axis=0)) = 0.5333…
        let by_task = [vec![0.0, 0.1, 0.2], vec![0.5, 0.5, 0.6], vec![0.9, 0.95, 1.0]];
        close(Aggregate::Median.of_tasks(&by_task), 1.6 / 3.0, 1e-12);
        // Missing seeds: A = [0, 0, 0, 0], B = [1] has mean of task means 0.5 (pooled 0.2).
        let uneven = [vec![0.0; 4], vec![1.0]];
        close(Aggregate::Mean.of_tasks(&uneven), 0.5, 1e-15);
        close(Aggregate::Iqm.of_tasks(&uneven), 0.0, 1e-15);
        close(Aggregate::OptimalityGap(1.0).of_tasks(&uneven), 0.8, 1e-15);
        // Equal seeds: the mean of task means is the pooled mean.
        close(Aggregate::Mean.of_tasks(&by_task), mean(&by_task.concat()), 1e-15);
    }

    /// scipy's `trim_mean(x, 0.25)` cuts `int(0.25 · n)` = floor(n / 4) values off each end;
    /// the sizes below are those where another rounding (e.g. (n + 2) / 4) trims more.
    #[test]
    fn iqm_trims_the_floor_of_a_quarter_from_each_end() {
        // n = 6, k = 1: mean of 0, 1, 2, 10 = 13 / 4 = 3.25 (k = 2 would give 1.5).
        close(iqm(&[0.0, 0.0, 1.0, 2.0, 10.0, 10.0]), 3.25, 1e-15);
        // n = 7, k = 1: mean of 1, 2, 3, 4, 50 = 60 / 5 = 12 (k = 2 would give 3).
        close(iqm(&[0.0, 1.0, 2.0, 3.0, 4.0, 50.0, 100.0]), 12.0, 1e-15);
        // n = 10, k = 2: sorted 0, 0, 0, 0, 6, 6, 6, 6, 30, 30 keeps 0, 0, 6, 6, 6, 6 → 24 / 6 = 4
        // (k = 3 would keep 0, 6, 6, 6 → 4.5).
        close(iqm(&[6.0, 0.0, 30.0, 6.0, 0.0, 6.0, 0.0, 30.0, 6.0, 0.0]), 4.0, 1e-15);
    }

    /// The bootstrap CI is the 2.5th–97.5th percentile range. For one task with runs
    /// 0, 1, …, 39 the resampled mean has SE = σ/√40 with the plug-in σ² = (40² − 1)/12 =
    /// 133.25, SE = 1.8251, so the 95% half-width is ≈ 1.96 · 1.8251 = 3.58 (3.575 for seed
    /// 0), a 90% interval would give 1.645 · 1.8251 = 3.00. With R = 20,000 the percentile
    /// noise is ≈ 0.03 and the resampled mean moves in steps of 1/40, so [3.40, 3.75] holds
    /// the 95% width and excludes the 90% one.
    #[test]
    fn bootstrap_interval_is_the_central_95_percent() {
        let runs: Vec<f64> = (0..40).map(f64::from).collect();
        let iv =
            stratified_bootstrap(&[runs], Aggregate::Mean, Bootstrap { reps: 20_000, seed: 0 });
        close(iv.point, 19.5, 1e-12);
        let half = (iv.hi - iv.lo) / 2.0;
        assert!((3.40..=3.75).contains(&half), "half-width {half} of {iv:?}");
        // Symmetric data: the interval is centred on the mean to within the noise.
        close((iv.lo + iv.hi) / 2.0, 19.5, 0.15);
    }

    /// Every replicate recomputes each task's mean from its resampled runs, so on scores that
    /// vary within tasks the intervals of the mean and median of the task means have width:
    /// the point lies strictly inside (for the data below, seed 7: Mean 0.608 in
    /// [0.492, 0.733], Median 0.5 in [0.35, 0.75]).
    #[test]
    fn mean_and_median_intervals_strictly_contain_the_point() {
        let scores = vec![vec![0.1, 0.4, 0.3, 0.9], vec![0.5, 0.6, 0.7, 0.2], vec![1.0, 0.8]];
        let cfg = Bootstrap { reps: 2000, seed: 7 };
        for agg in [Aggregate::Mean, Aggregate::Median] {
            let iv = stratified_bootstrap(&scores, agg, cfg);
            assert!(iv.lo < iv.point && iv.point < iv.hi, "{agg:?}: {iv:?}");
        }
        // The point estimates by hand: task means 0.425, 0.5, 0.9 → mean 0.6083, median 0.5.
        close(stratified_bootstrap(&scores, Aggregate::Mean, cfg).point, 1.825 / 3.0, 1e-12);
        close(stratified_bootstrap(&scores, Aggregate::Median, cfg).point, 0.5, 1e-15);
    }
}
