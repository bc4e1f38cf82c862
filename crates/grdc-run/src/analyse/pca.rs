//! Principal components of a small row matrix by power iteration with deflation.

/// Projection of `K` rows onto their first principal components.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    /// Components computed (≤ 3, ≤ D).
    pub components: usize,
    /// Scores `[K, components]` row-major.
    pub scores: Vec<f64>,
    /// Variance along each component (eigenvalue of the covariance).
    pub variance: Vec<f64>,
}

/// Top `c` principal components of `x [k, d]` (row-major).
///
/// (1) `C = Xcᵀ Xc / max(K − 1, 1)` with `Xc` the column-centred rows;
/// (2) `v ← C v / ‖C v‖` (200 iterations from a fixed start), `λ = vᵀ C v`;
/// (3) `C ← C − λ v vᵀ`, repeat for the next component; scores `Xc v`.
///
/// # Shapes
/// `x [k, d]` → `scores [k, min(c, d)]`.
pub fn principal_components(x: &[f32], k: usize, d: usize, c: usize) -> Pca {
    assert_eq!(x.len(), k * d, "x must be [k, d]");
    let c = c.min(d);
    let mean: Vec<f64> = (0..d)
        .map(|j| (0..k).map(|i| f64::from(x[i * d + j])).sum::<f64>() / k.max(1) as f64)
        .collect();
    let xc: Vec<f64> = (0..k * d).map(|idx| f64::from(x[idx]) - mean[idx % d]).collect();
    let denom = (k.max(2) - 1) as f64;
    let mut cov = vec![0.0f64; d * d];
    for i in 0..k {
        let row = &xc[i * d..(i + 1) * d];
        for a in 0..d {
            for b in 0..d {
                cov[a * d + b] += row[a] * row[b] / denom;
            }
        }
    }
    let mut vecs = Vec::with_capacity(c);
    let mut variance = Vec::with_capacity(c);
    for comp in 0..c {
        let mut v: Vec<f64> = (0..d).map(|j| 1.0 + ((j + comp) % 7) as f64 * 0.1).collect();
        let mut lambda = 0.0;
        for _ in 0..200 {
            let w: Vec<f64> = (0..d).map(|a| (0..d).map(|b| cov[a * d + b] * v[b]).sum()).collect();
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-12 {
                break;
            }
            v = w.iter().map(|x| x / norm).collect();
            lambda = norm;
        }
        for a in 0..d {
            for b in 0..d {
                cov[a * d + b] -= lambda * v[a] * v[b];
            }
        }
        variance.push(lambda);
        vecs.push(v);
    }
    let scores = (0..k)
        .flat_map(|i| {
            let row = &xc[i * d..(i + 1) * d];
            vecs.iter().map(move |v| row.iter().zip(v).map(|(a, b)| a * b).sum::<f64>())
        })
        .collect();
    Pca { components: c, scores, variance }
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
        // First scores are ±√2·s: monotone in the row index.
        let first: Vec<f64> = (0..8).map(|i| p.scores[i * 3]).collect();
        let increasing = first.windows(2).all(|w| w[1] > w[0]);
        let decreasing = first.windows(2).all(|w| w[1] < w[0]);
        assert!(increasing || decreasing, "{first:?}");
        assert!(((first[7] - first[0]).abs() - 7.0 * std::f64::consts::SQRT_2).abs() < 1e-6);
        assert!(p.variance[2] < 1e-9, "rank 2 data: {:?}", p.variance);
    }
}
