//! Minimum-cost assignment (Hungarian algorithm with potentials, `O(n²m)`).

/// Reusable buffers of [`Hungarian::solve`].
#[derive(Debug, Default, Clone)]
pub struct Hungarian {
    u: Vec<f64>,
    v: Vec<f64>,
    p: Vec<usize>,
    way: Vec<usize>,
    minv: Vec<f64>,
    used: Vec<bool>,
}

impl Hungarian {
    /// Assign each of `n` rows to a distinct one of `m ≥ n` columns minimising the total cost;
    /// `cost` is row-major `[n, m]`. Writes `row_to_col[i]` (`len n`).
    ///
    /// (6) `min_σ Σ_i cost[i, σ(i)]` over injective `σ: rows → columns`.
    pub fn solve(&mut self, cost: &[f64], n: usize, m: usize, row_to_col: &mut [usize]) {
        assert!(n <= m && cost.len() == n * m && row_to_col.len() == n);
        // 1-based potentials as in the classic formulation; column 0 is a sentinel.
        self.u.clear();
        self.u.resize(n + 1, 0.0);
        self.v.clear();
        self.v.resize(m + 1, 0.0);
        self.p.clear();
        self.p.resize(m + 1, 0);
        self.way.clear();
        self.way.resize(m + 1, 0);
        for i in 1..=n {
            self.p[0] = i;
            let mut j0 = 0;
            self.minv.clear();
            self.minv.resize(m + 1, f64::INFINITY);
            self.used.clear();
            self.used.resize(m + 1, false);
            loop {
                self.used[j0] = true;
                let i0 = self.p[j0];
                let mut delta = f64::INFINITY;
                let mut j1 = 0;
                for j in 1..=m {
                    if self.used[j] {
                        continue;
                    }
                    let cur = cost[(i0 - 1) * m + (j - 1)] - self.u[i0] - self.v[j];
                    if cur < self.minv[j] {
                        self.minv[j] = cur;
                        self.way[j] = j0;
                    }
                    if self.minv[j] < delta {
                        delta = self.minv[j];
                        j1 = j;
                    }
                }
                for j in 0..=m {
                    if self.used[j] {
                        self.u[self.p[j]] += delta;
                        self.v[j] -= delta;
                    } else {
                        self.minv[j] -= delta;
                    }
                }
                j0 = j1;
                if self.p[j0] == 0 {
                    break;
                }
            }
            loop {
                let j1 = self.way[j0];
                self.p[j0] = self.p[j1];
                j0 = j1;
                if j0 == 0 {
                    break;
                }
            }
        }
        for j in 1..=m {
            if self.p[j] != 0 {
                row_to_col[self.p[j] - 1] = j - 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute(cost: &[f64], n: usize, m: usize) -> f64 {
        fn rec(cost: &[f64], n: usize, m: usize, i: usize, used: &mut Vec<bool>) -> f64 {
            if i == n {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..m {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[i * m + j] + rec(cost, n, m, i + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        rec(cost, n, m, 0, &mut vec![false; m])
    }

    proptest! {
        #[test]
        fn hungarian_matches_brute_force(
            n in 1usize..6, extra in 0usize..3, seed in proptest::collection::vec(0.0f64..10.0, 64)
        ) {
            let m = n + extra;
            let cost: Vec<f64> = seed[..n * m].to_vec();
            let mut h = Hungarian::default();
            let mut a = vec![0; n];
            h.solve(&cost, n, m, &mut a);
            let mut seen = vec![false; m];
            for &j in &a {
                prop_assert!(!seen[j]);
                seen[j] = true;
            }
            let total: f64 = a.iter().enumerate().map(|(i, &j)| cost[i * m + j]).sum();
            prop_assert!((total - brute(&cost, n, m)).abs() < 1e-9);
        }
    }
}
