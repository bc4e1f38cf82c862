//! Fused losses: PPO clipped surrogate, clipped Huber value loss, MSE.

use crate::kernels::exp_approx;
use crate::tape::{Backward, GradSink, Tape, Values, Var, put};
use crate::tensor::Shape;

/// Diagnostics of one PPO surrogate evaluation (plain numbers, no gradient).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoStats {
    /// `mean(logp_old − logp_new)`, the k1 KL estimate.
    pub approx_kl: f32,
    /// Fraction of samples with `|ratio − 1| > clip_eps`.
    pub clipfrac: f32,
    /// Mean ratio.
    pub ratio_mean: f32,
}

/// Per-sample weights normalised to sum 1 over the batch: `m_i / Σ m` or `1 / n`.
fn weights(mask: Option<&[f32]>, n: usize) -> (f32, f32) {
    match mask {
        Some(m) => {
            let s: f32 = m.iter().sum();
            (if s > 0.0 { 1.0 / s } else { 0.0 }, s)
        }
        None => (1.0 / n as f32, n as f32),
    }
}

struct PpoBackward {
    logp: Var,
    old: Var,
    adv: Var,
    mask: Option<Var>,
    clip: f32,
    inv: f32,
}

impl Backward for PpoBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (lp, old, adv) = (vals.data(self.logp), vals.data(self.old), vals.data(self.adv));
        let m = self.mask.map(|m| vals.data(m));
        let (lo, hi) = (1.0 - self.clip, 1.0 + self.clip);
        let s = -g[0] * self.inv;
        let Some((d, first)) = sink.slot(self.logp) else { return };
        put(d, first, |i| {
            let r = exp_approx(lp[i] - old[i]);
            let a = adv[i];
            let w = m.map_or(1.0, |m| m[i]);
            // d/dlp min(rA, clip(r)A) = rA where the unclipped term is the minimum.
            if r * a <= r.clamp(lo, hi) * a { s * w * a * r } else { 0.0 }
        });
    }
}

struct ValueBackward {
    values: Var,
    old: Option<Var>,
    returns: Var,
    mask: Option<Var>,
    cfg: ValueLossConfig,
    inv: f32,
}

/// Options of [`Tape::value_loss`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValueLossConfig {
    /// Clip range `ε` of `v_clip = v_old + clip(v − v_old, −ε, ε)`; `None` disables clipping.
    pub clip: Option<f32>,
    /// Huber threshold `δ`; `None` uses the squared error `e²/2`.
    pub huber_delta: Option<f32>,
}

impl Default for ValueLossConfig {
    fn default() -> Self {
        Self { clip: Some(0.2), huber_delta: Some(10.0) }
    }
}

#[inline]
fn huber(e: f32, delta: Option<f32>) -> f32 {
    match delta {
        Some(d) if e.abs() > d => d * (e.abs() - 0.5 * d),
        _ => 0.5 * e * e,
    }
}

#[inline]
fn huber_grad(e: f32, delta: Option<f32>) -> f32 {
    match delta {
        Some(d) if e.abs() > d => d * e.signum(),
        _ => e,
    }
}

impl Backward for ValueBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (v, ret) = (vals.data(self.values), vals.data(self.returns));
        let old = self.old.map(|o| vals.data(o));
        let m = self.mask.map(|m| vals.data(m));
        let s = g[0] * self.inv;
        let cfg = self.cfg;
        let Some((d, first)) = sink.slot(self.values) else { return };
        put(d, first, |i| {
            let w = m.map_or(1.0, |m| m[i]) * s;
            let e = ret[i] - v[i];
            match (cfg.clip, old) {
                (Some(c), Some(old)) => {
                    let delta = v[i] - old[i];
                    let vc = old[i] + delta.clamp(-c, c);
                    let ec = ret[i] - vc;
                    let (lu, lc) = (huber(e, cfg.huber_delta), huber(ec, cfg.huber_delta));
                    if lu >= lc {
                        -w * huber_grad(e, cfg.huber_delta)
                    } else if delta.abs() < c {
                        -w * huber_grad(ec, cfg.huber_delta)
                    } else {
                        0.0
                    }
                }
                _ => -w * huber_grad(e, cfg.huber_delta),
            }
        });
    }
}

struct MseBackward {
    a: Var,
    b: Var,
    inv: f32,
}

impl Backward for MseBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (a, b) = (vals.data(self.a), vals.data(self.b));
        let s = 2.0 * g[0] * self.inv;
        if let Some((d, first)) = sink.slot(self.a) {
            put(d, first, |i| s * (a[i] - b[i]));
        }
        if let Some((d, first)) = sink.slot(self.b) {
            put(d, first, |i| -s * (a[i] - b[i]));
        }
    }
}

impl Tape<'_> {
    /// PPO's clipped surrogate, eq. (PPO-7):
    /// `L = −Σ_i w_i min(r_i A_i, clip(r_i, 1−ε, 1+ε) A_i) / Σ_i w_i`, `r = exp(logp − logp_old)`,
    /// with `w = mask` (all ones when `None`).
    ///
    /// # Shapes
    /// `logp`, `logp_old`, `adv`, `mask`: `[*]` with equal element counts → `[]`.
    pub fn ppo_clip_loss(
        &mut self,
        logp: Var,
        logp_old: Var,
        adv: Var,
        clip_eps: f32,
        mask: Option<Var>,
    ) -> (Var, PpoStats) {
        let n = self.shape(logp).numel();
        for v in [Some(logp_old), Some(adv), mask].into_iter().flatten() {
            assert_eq!(
                self.shape(v).numel(),
                n,
                "ppo_clip_loss: {:?} vs logp {:?}",
                self.shape(v),
                self.shape(logp)
            );
        }
        let (lp, old, a) = (self.data(logp), self.data(logp_old), self.data(adv));
        let m = mask.map(|m| self.data(m));
        let (inv, _) = weights(m, n);
        let (mut loss, mut kl, mut cf, mut rm) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for i in 0..n {
            let w = m.map_or(1.0, |m| m[i]) as f64;
            let r = exp_approx(lp[i] - old[i]);
            let s = (r * a[i]).min(r.clamp(1.0 - clip_eps, 1.0 + clip_eps) * a[i]);
            loss += w * s as f64;
            kl += w * (old[i] - lp[i]) as f64;
            cf += w * f64::from(u8::from((r - 1.0).abs() > clip_eps));
            rm += w * r as f64;
        }
        let inv64 = inv as f64;
        let stats = PpoStats {
            approx_kl: (kl * inv64) as f32,
            clipfrac: (cf * inv64) as f32,
            ratio_mean: (rm * inv64) as f32,
        };
        let mut y = self.alloc(Shape::scalar());
        y.data_mut()[0] = (-loss * inv64) as f32;
        let v = self.record(y, &[logp], |_| PpoBackward {
            logp,
            old: logp_old,
            adv,
            mask,
            clip: clip_eps,
            inv,
        });
        (v, stats)
    }

    /// The (optionally clipped, optionally Huber) value loss of MAPPO:
    /// `L = Σ_i w_i max(ℓ(R_i − V_i), ℓ(R_i − V^clip_i)) / Σ_i w_i` with
    /// `V^clip = V_old + clip(V − V_old, −ε, ε)`, `ℓ` Huber(δ) or `e²/2`.
    ///
    /// # Shapes
    /// `values`, `old_values`, `returns`, `mask`: `[*]` with equal element counts → `[]`.
    pub fn value_loss(
        &mut self,
        values: Var,
        old_values: Option<Var>,
        returns: Var,
        cfg: ValueLossConfig,
        mask: Option<Var>,
    ) -> Var {
        let n = self.shape(values).numel();
        for v in [old_values, Some(returns), mask].into_iter().flatten() {
            assert_eq!(
                self.shape(v).numel(),
                n,
                "value_loss: {:?} vs values {:?}",
                self.shape(v),
                self.shape(values)
            );
        }
        assert!(
            cfg.clip.is_none() || old_values.is_some(),
            "value_loss: clipping needs old_values"
        );
        let (v, ret) = (self.data(values), self.data(returns));
        let old = old_values.map(|o| self.data(o));
        let m = mask.map(|m| self.data(m));
        let (inv, _) = weights(m, n);
        let mut loss = 0.0f64;
        for i in 0..n {
            let w = m.map_or(1.0, |m| m[i]) as f64;
            let lu = huber(ret[i] - v[i], cfg.huber_delta);
            let l = match (cfg.clip, old) {
                (Some(c), Some(old)) => {
                    let vc = old[i] + (v[i] - old[i]).clamp(-c, c);
                    lu.max(huber(ret[i] - vc, cfg.huber_delta))
                }
                _ => lu,
            };
            loss += w * l as f64;
        }
        let mut y = self.alloc(Shape::scalar());
        y.data_mut()[0] = (loss * inv as f64) as f32;
        self.record(y, &[values], |_| ValueBackward {
            values,
            old: old_values,
            returns,
            mask,
            cfg,
            inv,
        })
    }

    /// Mean squared error `mean((a − b)²)`.
    ///
    /// # Shapes
    /// `a [*]`, `b [*]` (equal element counts) → `[]`.
    pub fn mse(&mut self, a: Var, b: Var) -> Var {
        let n = self.shape(a).numel();
        assert_eq!(self.shape(b).numel(), n, "mse: {:?} vs {:?}", self.shape(a), self.shape(b));
        let (ad, bd) = (self.data(a), self.data(b));
        let s: f64 = ad.iter().zip(bd).map(|(&x, &y)| ((x - y) as f64).powi(2)).sum();
        let inv = 1.0 / n as f32;
        let mut y = self.alloc(Shape::scalar());
        y.data_mut()[0] = (s * inv as f64) as f32;
        self.record(y, &[a, b], |_| MseBackward { a, b, inv })
    }
}

#[cfg(test)]
mod tests {
    use crate::{ParamStore, Tape};

    /// Ratios 0.5, 1.0, 1.5 (`logp − logp_old = ln r`) with clip 0.2 and advantages 1.
    #[test]
    fn ppo_stats_count_clipping_on_both_sides_and_kl_is_old_minus_new() {
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let new = [0.5f32.ln(), 0.0, 1.5f32.ln()];
        let lp = tape.constant_slice([3], &new);
        let old = tape.constant_slice([3], &[0.0; 3]);
        let adv = tape.constant_slice([3], &[1.0; 3]);
        let (loss, stats) = tape.ppo_clip_loss(lp, old, adv, 0.2, None);
        // |0.5 − 1| and |1.5 − 1| exceed 0.2, |1 − 1| does not: clipfrac = 2/3.
        assert!((stats.clipfrac - 2.0 / 3.0).abs() < 1e-6, "clipfrac {}", stats.clipfrac);
        // approx_kl = mean(old − new) = (ln 2 + 0 − ln 1.5)/3 = ln(4/3)/3 = 0.0958940.
        assert!((stats.approx_kl - 0.095_894).abs() < 1e-5, "approx_kl {}", stats.approx_kl);
        // ratio_mean = (0.5 + 1 + 1.5)/3 = 1.
        assert!((stats.ratio_mean - 1.0).abs() < 1e-5, "ratio_mean {}", stats.ratio_mean);
        // L = −mean(min(r, clip(r, 0.8, 1.2))) = −(0.5 + 1 + 1.2)/3 = −0.9.
        assert!((tape.item(loss) + 0.9).abs() < 1e-5, "loss {}", tape.item(loss));

        // With mask [1, 0, 1] only the two clipped samples count: clipfrac = 1,
        // approx_kl = (ln 2 − ln 1.5)/2 = 0.1438410.
        let mask = tape.constant_slice([3], &[1.0, 0.0, 1.0]);
        let (_, stats) = tape.ppo_clip_loss(lp, old, adv, 0.2, Some(mask));
        assert!((stats.clipfrac - 1.0).abs() < 1e-6, "masked clipfrac {}", stats.clipfrac);
        assert!((stats.approx_kl - 0.143_841).abs() < 1e-5, "masked kl {}", stats.approx_kl);
    }
}
