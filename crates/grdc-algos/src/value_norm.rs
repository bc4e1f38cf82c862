//! MAPPO's value normaliser (marlbenchmark/on-policy `ValueNorm`).
//!
//! Running first and second moments with a debiasing weight, `β = 0.99999`, `ε = 1e-5`:
//!
//! (1) `μ ← βμ + (1−β)·mean(x)`, `s ← βs + (1−β)·mean(x²)`, `w ← βw + (1−β)`
//! (2) `μ̂ = μ / max(w, ε)`, `σ̂² = max(s / max(w, ε) − μ̂², 0.01)`
//! (3) `normalize(x) = (x − μ̂) / σ̂`, `denormalize(y) = y·σ̂ + μ̂`
//!
//! One update per call, not per element. Statistics are kept in `f64`.

use serde::{Deserialize, Serialize};

/// Debiased running mean/variance of value targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    /// Decay `β`.
    pub beta: f64,
    /// Debiasing floor `ε`.
    pub epsilon: f64,
    /// Variance floor.
    pub var_floor: f64,
    mean: f64,
    mean_sq: f64,
    debias: f64,
}

impl Default for ValueNorm {
    fn default() -> Self {
        Self::new(0.99999)
    }
}

impl ValueNorm {
    /// A fresh normaliser with decay `beta`.
    pub fn new(beta: f64) -> Self {
        Self { beta, epsilon: 1e-5, var_floor: 1e-2, mean: 0.0, mean_sq: 0.0, debias: 0.0 }
    }

    /// Update the statistics with one batch, eq. (1). Only entries where `mask > 0.5` count
    /// (pass `None` for all).
    pub fn update(&mut self, x: &[f32], mask: Option<&[f32]>) {
        let (mut s1, mut s2, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for (i, &v) in x.iter().enumerate() {
            if mask.is_none_or(|m| m[i] > 0.5) {
                let v = f64::from(v);
                s1 += v;
                s2 += v * v;
                n += 1.0;
            }
        }
        if n == 0.0 {
            return;
        }
        let b = self.beta;
        self.mean = b * self.mean + (1.0 - b) * (s1 / n);
        self.mean_sq = b * self.mean_sq + (1.0 - b) * (s2 / n);
        self.debias = b * self.debias + (1.0 - b);
    }

    /// Debiased `(μ̂, σ̂)`, eq. (2).
    pub fn mean_std(&self) -> (f64, f64) {
        let w = self.debias.max(self.epsilon);
        let mu = self.mean / w;
        let var = (self.mean_sq / w - mu * mu).max(self.var_floor);
        (mu, var.sqrt())
    }

    /// Normalise in place, eq. (3).
    pub fn normalize(&self, x: &mut [f32]) {
        let (mu, sd) = self.mean_std();
        for v in x {
            *v = ((f64::from(*v) - mu) / sd) as f32;
        }
    }

    /// Denormalise in place, eq. (3).
    pub fn denormalize(&self, y: &mut [f32]) {
        let (mu, sd) = self.mean_std();
        for v in y {
            *v = (f64::from(*v) * sd + mu) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn first_update_is_exactly_debiased() {
        let mut vn = ValueNorm::default();
        vn.update(&[1.0, 3.0], None);
        let (mu, sd) = vn.mean_std();
        // μ̂ = 2, E[x²] = 5, σ̂² = 5 − 4 = 1.
        assert!((mu - 2.0).abs() < 1e-9);
        assert!((sd - 1.0).abs() < 1e-6);
    }

    #[test]
    fn variance_floor_applies() {
        let mut vn = ValueNorm::default();
        vn.update(&[4.0, 4.0], None);
        let (_, sd) = vn.mean_std();
        assert!((sd - 0.1).abs() < 1e-9);
    }

    #[test]
    fn masked_entries_are_ignored() {
        let mut a = ValueNorm::default();
        let mut b = ValueNorm::default();
        a.update(&[1.0, 3.0, 1000.0], Some(&[1.0, 1.0, 0.0]));
        b.update(&[1.0, 3.0], None);
        assert_eq!(a, b);
    }

    proptest! {
        #[test]
        fn normalize_then_denormalize_is_identity(
            batch in proptest::collection::vec(-50.0f32..50.0, 1..20),
            x in -100.0f32..100.0,
        ) {
            let mut vn = ValueNorm::default();
            vn.update(&batch, None);
            let mut v = [x];
            vn.normalize(&mut v);
            vn.denormalize(&mut v);
            prop_assert!((v[0] - x).abs() <= 1e-3 * (1.0 + x.abs()));
        }
    }

    #[test]
    fn default_decay_debiases_two_updates_with_beta_0_99999() {
        let mut vn = ValueNorm::default();
        vn.update(&[0.0], None);
        vn.update(&[10.0], None);
        let (mu, sd) = vn.mean_std();
        // μ = (1−β)·10, w = β(1−β) + (1−β) = (1−β)(1+β): μ̂ = 10/(1+β) = 10/1.99999
        // = 5.0000250001 (β = 0.999 would give 10/1.999 = 5.0025).
        assert!((mu - 5.000_025).abs() < 1e-6, "μ̂ = {mu}");
        // s/w = 100/(1+β): σ̂² = 100/(1+β) − 100/(1+β)² = 100β/(1+β)² = 25 − 6e-10.
        assert!((sd - 5.0).abs() < 1e-6, "σ̂ = {sd}");
    }
}
