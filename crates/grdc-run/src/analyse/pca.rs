//! Principal components of a small row matrix, exactly: the eigendecomposition of the rows'
//! `K × K` Gram matrix by cyclic Jacobi rotations (`K` is a number of prototypes, so this is
//! cheaper than the `D × D` covariance and needs no iteration count to converge).

/// Projection of `K` rows onto their first principal components.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    /// Components computed (≤ 3, ≤ D).
    pub components: usize,
    /// Scores `[K, components]` row-major (0 along a component without variance).
    pub scores: Vec<f64>,
    /// Variance along each component (eigenvalue of the covariance), non-increasing.
    pub variance: Vec<f64>,
    /// Total variance of the fitted rows (trace of the covariance): `variance[j] / total` is
    /// the share component `j` explains.
    pub total_variance: f64,
}

/// Top `c` principal components of `x [k, d]` (row-major), fitted on every row.
///
/// # Shapes
/// `x [k, d]` → `scores [k, min(c, d)]`.
pub fn principal_components(x: &[f32], k: usize, d: usize, c: usize) -> Pca {
    principal_components_of(x, k, d, c, &vec![true; k])
}

/// Top `c` principal components of the rows of `x [k, d]` marked in `fit`, with every row
/// projected (a pruned prototype is shown where the active ones place it, without moving
/// their axes).
///
/// (1) `m = mean of the fitted rows`, `Xc = X_fit − m`, `n` fitted rows;
/// (2) `G = Xc Xcᵀ / max(n − 1, 1)` (`n × n`), `G = U Λ Uᵀ` by Jacobi rotations, `λ` sorted
///     descending; the covariance `Xcᵀ Xc / (n − 1)` has the same non-zero eigenvalues;
/// (3) component `v_j = Xcᵀ u_j / √((n − 1) λ_j)` (unit length), none where `λ_j ≤ 10⁻¹² · tr G`;
/// (4) score of row `i`: `(x_i − m) · v_j`, the sign chosen so that the fitted row with the
///     largest `|score|` (the first of equals) is positive.
///
/// # Shapes
/// `x [k, d]`, `fit [k]` → `scores [k, min(c, d)]`.
pub fn principal_components_of(x: &[f32], k: usize, d: usize, c: usize, fit: &[bool]) -> Pca {
    assert_eq!(x.len(), k * d, "x must be [k, d]");
    assert_eq!(fit.len(), k, "fit must be [k]");
    let c = c.min(d);
    let rows: Vec<usize> = (0..k).filter(|&i| fit[i]).collect();
    let n = rows.len();
    let at = |i: usize, j: usize| f64::from(x[i * d + j]);
    // (1)
    let mean: Vec<f64> =
        (0..d).map(|j| rows.iter().map(|&i| at(i, j)).sum::<f64>() / n.max(1) as f64).collect();
    let centred = |i: usize| -> Vec<f64> { (0..d).map(|j| at(i, j) - mean[j]).collect() };
    let xc: Vec<Vec<f64>> = rows.iter().map(|&i| centred(i)).collect();
    // (2)
    let denom = (n.max(2) - 1) as f64;
    let mut g = vec![0.0f64; n * n];
    for a in 0..n {
        for b in 0..n {
            g[a * n + b] = dot(&xc[a], &xc[b]) / denom;
        }
    }
    let total_variance: f64 = (0..n).map(|a| g[a * n + a]).sum();
    let (lambda, u) = symmetric_eigen(g, n);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&p, &q| lambda[q].total_cmp(&lambda[p]));
    // (3)
    let floor = 1e-12 * total_variance.max(f64::MIN_POSITIVE);
    let mut components = Vec::with_capacity(c);
    let mut variance = Vec::with_capacity(c);
    for &e in order.iter().take(c) {
        let l = lambda[e].max(0.0);
        if l <= floor {
            components.push(None);
            variance.push(0.0);
            continue;
        }
        let scale = 1.0 / ((n as f64 - 1.0).max(1.0) * l).sqrt();
        let v: Vec<f64> =
            (0..d).map(|j| (0..n).map(|a| xc[a][j] * u[a * n + e]).sum::<f64>() * scale).collect();
        components.push(Some(v));
        variance.push(l);
    }
    while components.len() < c {
        components.push(None);
        variance.push(0.0);
    }
    // (4)
    let all: Vec<Vec<f64>> = (0..k).map(centred).collect();
    for v in components.iter_mut().flatten() {
        let largest = rows
            .iter()
            .map(|&i| dot(&all[i], v))
            .fold(0.0f64, |best, s| if s.abs() > best.abs() { s } else { best });
        if largest < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
    }
    let scores = (0..k)
        .flat_map(|i| {
            let row = &all[i];
            components.iter().map(move |v| v.as_ref().map_or(0.0, |v| dot(row, v)))
        })
        .collect();
    Pca { components: c, scores, variance, total_variance }
}

/// The rows a prototype PCA is fitted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcaFit {
    /// The active prototypes (how many, at least two); pruned ones are projected.
    Active(usize),
    /// Every prototype (how many): fewer than two are active (`active` of them), and the
    /// active ones alone span no axis.
    All {
        /// Prototypes `K`, all fitted.
        k: usize,
        /// Active prototypes, 0 or 1.
        active: usize,
    },
}

impl PcaFit {
    /// What the figure says about its fit: nothing for the active prototypes, else
    /// `fitted on all K prototypes (n active)`.
    pub fn note(self) -> Option<String> {
        match self {
            PcaFit::Active(_) => None,
            PcaFit::All { k, active } => {
                Some(format!("fitted on all {k} prototypes ({active} active)"))
            }
        }
    }
}

/// The rows to fit a PCA of prototypes on, given their active flags: the active ones when
/// at least two are, else every prototype (a single point has no variance, and its PCA
/// would place every prototype at the origin).
pub fn pca_fit(active: &[bool]) -> (Vec<bool>, PcaFit) {
    let n = active.iter().filter(|&&a| a).count();
    if n >= 2 {
        (active.to_vec(), PcaFit::Active(n))
    } else {
        (vec![true; active.len()], PcaFit::All { k: active.len(), active: n })
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Eigenvalues and eigenvectors (the columns of `[n, n]`, row-major) of the symmetric
/// `a [n, n]` by cyclic Jacobi rotations: each rotation `A ← Jᵀ A J`, `V ← V J` zeroes one
/// off-diagonal pair, `t = sgn θ / (|θ| + √(θ² + 1))`, `θ = (a_qq − a_pp) / (2 a_pq)`,
/// until the off-diagonal mass is below `10⁻³⁰` of the whole (at most 100 sweeps).
fn symmetric_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let whole: f64 = a.iter().map(|x| x * x).sum();
    for _ in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|p| (0..n).filter(move |&q| q != p).map(move |q| (p, q)))
            .map(|(p, q)| a[p * n + q] * a[p * n + q])
            .sum();
        if off <= 1e-30 * whole {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = if theta == 0.0 {
                    1.0
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let cs = 1.0 / (t * t + 1.0).sqrt();
                let sn = t * cs;
                for r in 0..n {
                    let (x, y) = (a[r * n + p], a[r * n + q]);
                    a[r * n + p] = cs * x - sn * y;
                    a[r * n + q] = sn * x + cs * y;
                }
                for r in 0..n {
                    let (x, y) = (a[p * n + r], a[q * n + r]);
                    a[p * n + r] = cs * x - sn * y;
                    a[q * n + r] = sn * x + cs * y;
                }
                for r in 0..n {
                    let (x, y) = (v[r * n + p], v[r * n + q]);
                    v[r * n + p] = cs * x - sn * y;
                    v[r * n + q] = sn * x + cs * y;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_the_dominant_axis_and_ordered_variances() {
        // Rows spread mostly along (1, 1, 0, 0), less along (0, 0, 1, 0).
        let mut x = Vec::new();
        for i in 0..8 {
            let s = i as f32 - 3.5;
            // Pattern + − − + + − − +: uncorrelated with `s`.
            let t = if matches!(i % 4, 0 | 3) { 0.3 } else { -0.3 };
            x.extend_from_slice(&[s, s, t, 0.0]);
        }
        let p = principal_components(&x, 8, 4, 3);
        assert_eq!(p.components, 3);
        assert!(p.variance[0] > p.variance[1] && p.variance[1] >= p.variance[2] - 1e-9);
        // First scores are √2·s, the sign making the largest |score| positive.
        let first: Vec<f64> = (0..8).map(|i| p.scores[i * 3]).collect();
        assert!(first.windows(2).all(|w| w[1] > w[0]) || first.windows(2).all(|w| w[1] < w[0]));
        assert!(((first[7] - first[0]).abs() - 7.0 * std::f64::consts::SQRT_2).abs() < 1e-9);
        // Variances: 2·var(s) = 2·6 = 12, var(t) = 0.09·8/7, and nothing else.
        assert!((p.variance[0] - 12.0).abs() < 1e-9, "{:?}", p.variance);
        assert!((p.variance[1] - 0.09 * 8.0 / 7.0).abs() < 1e-6, "{:?}", p.variance);
        assert_eq!(p.variance[2], 0.0, "rank 2 data");
        assert!((0..8).all(|i| p.scores[i * 3 + 2] == 0.0), "no third axis to score on");
        assert!((p.total_variance - p.variance[0] - p.variance[1]).abs() < 1e-9);
    }

    #[test]
    fn a_flat_spectrum_gives_orthonormal_components_in_order() {
        // Ten points in 16 dims at nearly equal spreads along ten axes, rotated.
        let (k, d) = (10, 16);
        let mut x = vec![0.0f32; k * d];
        for i in 0..k {
            for j in 0..d {
                let base = if j == i { 1.0 + 0.001 * i as f32 } else { 0.0 };
                x[i * d + j] = base + 0.01 * ((i * 7 + j * 3) % 5) as f32;
            }
        }
        let p = principal_components(&x, k, d, 3);
        assert!(p.variance.windows(2).all(|w| w[0] >= w[1]), "{:?}", p.variance);
        // Scores of a unit component: Σ_i score² = (n − 1)·λ.
        for j in 0..3 {
            let ss: f64 = (0..k).map(|i| p.scores[i * 3 + j].powi(2)).sum();
            assert!((ss - 9.0 * p.variance[j]).abs() < 1e-9 * ss.max(1.0), "{j}");
        }
        // Distinct components are orthogonal: their score columns are uncorrelated.
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let cross: f64 = (0..k).map(|i| p.scores[i * 3 + a] * p.scores[i * 3 + b]).sum();
            assert!(cross.abs() < 1e-9, "{a} {b}: {cross}");
        }
    }

    #[test]
    fn two_rows_have_one_axis_and_unfitted_rows_are_projected() {
        let x = [0.0f32, 0.0, 2.0, 0.0, 5.0, 5.0];
        let p = principal_components_of(&x, 3, 2, 3, &[true, true, false]);
        assert_eq!(p.components, 2);
        assert_eq!(p.variance[1], 0.0);
        // Fitted on rows 0 and 1: axis ±x, mean (1, 0), scores ∓1; the first of the equally
        // large fitted scores is made positive, so the axis is −x and row 2 (x = 5) scores −4.
        let s: Vec<f64> = (0..3).map(|i| p.scores[i * 2]).collect();
        assert!((s[0] - 1.0).abs() < 1e-12 && (s[1] + 1.0).abs() < 1e-12, "{s:?}");
        assert!((s[2] + 4.0).abs() < 1e-12, "{s:?}");
        assert!((0..3).all(|i| p.scores[i * 2 + 1] == 0.0));
    }

    #[test]
    fn fewer_than_two_active_prototypes_fit_on_all_of_them() {
        assert_eq!(pca_fit(&[true, false, true]), (vec![true, false, true], PcaFit::Active(2)));
        for active in [[false, true, false, false], [false; 4]] {
            let n = active.iter().filter(|&&a| a).count();
            let (rows, fit) = pca_fit(&active);
            assert_eq!((rows, fit), (vec![true; 4], PcaFit::All { k: 4, active: n }));
            assert_eq!(fit.note().unwrap(), format!("fitted on all 4 prototypes ({n} active)"));
        }
        assert_eq!(PcaFit::Active(3).note(), None);
        // One active prototype among spread-out ones: the fit on all has axes with variance.
        let x = [0.0f32, 0.0, 2.0, 0.0, 0.0, 3.0, 1.0, 1.0];
        let (rows, _) = pca_fit(&[false, true, false, false]);
        let p = principal_components_of(&x, 4, 2, 3, &rows);
        assert!(p.variance[0] > 0.0 && p.variance[1] > 0.0, "{:?}", p.variance);
        assert!((0..4).any(|i| p.scores[i * 2] != 0.0), "not every prototype at the origin");
    }

    #[test]
    fn jacobi_diagonalises_a_symmetric_matrix() {
        let a = vec![4.0, 1.0, 2.0, 1.0, 3.0, 0.5, 2.0, 0.5, 1.0];
        let (l, v) = symmetric_eigen(a.clone(), 3);
        for r in 0..3 {
            for c in 0..3 {
                let back: f64 = (0..3).map(|e| v[r * 3 + e] * l[e] * v[c * 3 + e]).sum();
                assert!((back - a[r * 3 + c]).abs() < 1e-12, "({r}, {c})");
            }
        }
        assert!((l.iter().sum::<f64>() - 8.0).abs() < 1e-12, "the trace");
    }
}
