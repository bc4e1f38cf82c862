//! Row-wise neural-net ops: masked softmax / log-softmax, LayerNorm, categorical entropy,
//! straight-through Gumbel-softmax.

use rand_chacha::ChaCha8Rng;

use crate::kernels::{self, exp_approx, ln_approx};
use crate::tape::{Backward, GradSink, Tape, Values, Var, put};
use crate::tensor::Shape;

/// The value a masked log-probability takes (as PyTorch's `-1e10` logit fill gives).
pub const MASKED_LOGP: f32 = -1e10;

/// Softmax of one row over entries with `mask ≠ 0`; writes 0 at masked entries and an
/// all-zero row when every entry is masked.
#[inline]
fn softmax_row(x: &[f32], mask: Option<&[f32]>, y: &mut [f32]) {
    let allowed = |j: usize| mask.is_none_or(|m| m[j] != 0.0);
    let mut mx = f32::NEG_INFINITY;
    for j in 0..x.len() {
        if allowed(j) {
            mx = mx.max(x[j]);
        }
    }
    if mx == f32::NEG_INFINITY {
        y.fill(0.0);
        return;
    }
    let mut s = 0.0f32;
    for j in 0..x.len() {
        let e = if allowed(j) { exp_approx(x[j] - mx) } else { 0.0 };
        y[j] = e;
        s += e;
    }
    let inv = 1.0 / s;
    y.iter_mut().for_each(|v| *v *= inv);
}

/// Log-softmax of one row over entries with `mask ≠ 0`; [`MASKED_LOGP`] at masked entries,
/// an all-zero row when every entry is masked. Returns false for a fully masked row.
#[inline]
fn log_softmax_row(x: &[f32], mask: Option<&[f32]>, y: &mut [f32]) -> bool {
    let allowed = |j: usize| mask.is_none_or(|m| m[j] != 0.0);
    let mut mx = f32::NEG_INFINITY;
    for j in 0..x.len() {
        if allowed(j) {
            mx = mx.max(x[j]);
        }
    }
    if mx == f32::NEG_INFINITY {
        y.fill(0.0);
        return false;
    }
    let mut s = 0.0f32;
    for j in 0..x.len() {
        if allowed(j) {
            s += exp_approx(x[j] - mx);
        }
    }
    let lse = mx + ln_approx(s);
    for j in 0..x.len() {
        y[j] = if allowed(j) { x[j] - lse } else { MASKED_LOGP };
    }
    true
}

struct SoftmaxBackward {
    x: Var,
    y: Var,
    cols: usize,
}

impl Backward for SoftmaxBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let y = vals.data(self.y);
        let c = self.cols;
        let Some((dx, first)) = sink.slot(self.x) else { return };
        for ((dx, y), g) in dx.chunks_exact_mut(c).zip(y.chunks_exact(c)).zip(g.chunks_exact(c)) {
            let dot: f32 = kernels::dot(g, y);
            put(dx, first, |j| y[j] * (g[j] - dot));
        }
    }
}

struct LogSoftmaxBackward {
    x: Var,
    y: Var,
    mask: Option<Var>,
    cols: usize,
}

impl Backward for LogSoftmaxBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (x, y) = (vals.data(self.x), vals.data(self.y));
        let mask = self.mask.map(|m| vals.data(m));
        let c = self.cols;
        let Some((dx, first)) = sink.slot(self.x) else { return };
        for r in 0..y.len() / c {
            let rows = r * c..(r + 1) * c;
            let (xr, yr, gr) = (&x[rows.clone()], &y[rows.clone()], &g[rows.clone()]);
            let mr = mask.map(|m| &m[rows.clone()]);
            let allowed = |j: usize| mr.is_none_or(|m| m[j] != 0.0);
            // The forward's test for a fully masked row (no allowed entry above −∞), whose
            // all-zero output has gradient 0.
            let live = (0..c).any(|j| allowed(j) && xr[j] > f32::NEG_INFINITY);
            let gs: f32 = if live { gr.iter().sum() } else { 0.0 };
            put(&mut dx[rows], first, |j| {
                if live && allowed(j) { gr[j] - exp_approx(yr[j]) * gs } else { 0.0 }
            });
        }
    }
}

struct LayerNormBackward {
    x: Var,
    gamma: Option<Var>,
    beta: Option<Var>,
    xhat: Var,
    rstd: Var,
    cols: usize,
}

impl Backward for LayerNormBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let c = self.cols;
        let xhat = vals.data(self.xhat);
        let rstd = vals.data(self.rstd);
        let gamma = self.gamma.map(|v| vals.data(v));
        if let Some(b) = self.beta
            && let Some((db, first)) = sink.slot(b)
        {
            kernels::col_sum(g, c, db, !first);
        }
        if let Some(gm) = self.gamma
            && let Some((dg, first)) = sink.slot(gm)
        {
            kernels::col_dot(g, xhat, c, first, dg);
        }
        let mut gh = sink.scratch(c);
        if let Some((dx, first)) = sink.slot(self.x) {
            let gm = gamma.unwrap_or(&[]);
            kernels::layer_norm_backward_rows(g, xhat, rstd, gm, c, first, &mut gh, dx);
        }
        sink.give(gh);
    }
}

/// `p log p` of one log-probability, 0 where `p = 0` (the limit, also for `lp = −∞`, where
/// the product would be `0 · −∞ = NaN`).
#[inline]
fn entropy_term(lp: f32) -> f32 {
    let p = exp_approx(lp);
    if p == 0.0 { 0.0 } else { p * lp }
}

struct EntropyBackward {
    logp: Var,
    cols: usize,
}

impl Backward for EntropyBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let lp = vals.data(self.logp);
        let c = self.cols;
        let Some((d, first)) = sink.slot(self.logp) else { return };
        put(d, first, |i| {
            // A zero-probability entry (`lp = −∞` included) adds nothing, as p·log p → 0.
            let p = exp_approx(lp[i]);
            if p == 0.0 { 0.0 } else { -g[i / c] * p * (lp[i] + 1.0) }
        });
    }
}

struct GumbelBackward {
    logits: Var,
    soft: Var,
    inv_tau: f32,
    cols: usize,
}

impl Backward for GumbelBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let y = vals.data(self.soft);
        let c = self.cols;
        let Some((dx, first)) = sink.slot(self.logits) else { return };
        for ((dx, y), g) in dx.chunks_exact_mut(c).zip(y.chunks_exact(c)).zip(g.chunks_exact(c)) {
            let dot = kernels::dot(g, y);
            put(dx, first, |j| self.inv_tau * y[j] * (g[j] - dot));
        }
    }
}

/// Log-probabilities and entropies of a masked categorical distribution.
#[derive(Clone, Copy, Debug)]
pub struct Categorical {
    /// `log π(a|s)` of every action, [`MASKED_LOGP`] where unavailable. `[*, A]`.
    pub logp_all: Var,
    /// `log π(a_taken|s)`. `[*]`.
    pub logp: Var,
    /// `−Σ_a π log π`. `[*]`.
    pub entropy: Var,
}

impl Tape<'_> {
    /// Softmax along the last axis over entries with `mask ≠ 0` (all if `None`); masked
    /// entries get 0 and a fully masked row is all zeros.
    ///
    /// # Shapes
    /// `x [*, C]`, `mask [*, C]` → `[*, C]`.
    pub fn softmax(&mut self, x: Var, mask: Option<Var>) -> Var {
        let s = self.shape(x);
        let c = s.last();
        if let Some(m) = mask {
            assert_eq!(self.shape(m), s, "softmax: mask {:?} vs x {s:?}", self.shape(m));
        }
        let mut y = self.alloc(s);
        {
            let xd = self.data(x);
            let md = mask.map(|m| self.data(m));
            for (r, yr) in y.data_mut().chunks_exact_mut(c).enumerate() {
                softmax_row(&xd[r * c..(r + 1) * c], md.map(|m| &m[r * c..(r + 1) * c]), yr);
            }
        }
        self.record(y, &[x], |yv| SoftmaxBackward { x, y: yv, cols: c })
    }

    /// Log-softmax along the last axis over entries with `mask ≠ 0`; masked entries get
    /// [`MASKED_LOGP`] and a fully masked row is all zeros (gradient 0).
    ///
    /// The backward is that of PyTorch's `log_softmax(x.masked_fill(~mask, -1e10))`, the
    /// masking of on-policy's MAPPO: `∂L/∂x_j = g_j − p_j Σ_k g_k` on the allowed entries,
    /// the sum running over *every* entry, the masked ones included (their upstream gradient
    /// reaches the allowed logits through the normaliser, as in torch, although their value
    /// here is the constant [`MASKED_LOGP`]); masked logits get 0. The losses read only
    /// the log-probabilities of allowed actions, where both readings agree.
    ///
    /// # Shapes
    /// `x [*, C]`, `mask [*, C]` → `[*, C]`.
    pub fn log_softmax(&mut self, x: Var, mask: Option<Var>) -> Var {
        let s = self.shape(x);
        let c = s.last();
        if let Some(m) = mask {
            assert_eq!(self.shape(m), s, "log_softmax: mask {:?} vs x {s:?}", self.shape(m));
        }
        let mut y = self.alloc(s);
        {
            let xd = self.data(x);
            let md = mask.map(|m| self.data(m));
            for (r, yr) in y.data_mut().chunks_exact_mut(c).enumerate() {
                log_softmax_row(&xd[r * c..(r + 1) * c], md.map(|m| &m[r * c..(r + 1) * c]), yr);
            }
        }
        self.record(y, &[x], |yv| LogSoftmaxBackward { x, y: yv, mask, cols: c })
    }

    /// Entropy `−Σ_j e^{lp_j} lp_j` of rows of log-probabilities.
    ///
    /// # Shapes
    /// `logp [*, C]` → `[*]`.
    pub fn categorical_entropy(&mut self, logp: Var) -> Var {
        let s = self.shape(logp);
        let c = s.last();
        let out_shape = if s.rank() <= 1 { Shape::new(&[1]) } else { s.without(s.rank() - 1) };
        let mut y = self.alloc(out_shape);
        {
            let lp = self.data(logp);
            for (r, h) in y.data_mut().iter_mut().enumerate() {
                let row = &lp[r * c..(r + 1) * c];
                *h = -row.iter().map(|&l| entropy_term(l)).sum::<f32>();
            }
        }
        self.record(y, &[logp], |_| EntropyBackward { logp, cols: c })
    }

    /// A masked categorical over logits: unavailable actions (`avail = 0`) get probability 0.
    /// Returns the log-probs of all actions, of `actions`, and the entropies.
    ///
    /// # Shapes
    /// `logits [*, A]`, `avail [*, A]`, `actions [rows(*)]` → `logp_all [*, A]`, `logp [*]`,
    /// `entropy [*]`.
    pub fn masked_categorical(
        &mut self,
        logits: Var,
        avail: Option<Var>,
        actions: &[u32],
    ) -> Categorical {
        let logp_all = self.log_softmax(logits, avail);
        let logp = self.gather_last(logp_all, actions);
        let entropy = self.categorical_entropy(logp_all);
        Categorical { logp_all, logp, entropy }
    }

    /// Layer normalisation over the last axis, eq. (1):
    /// `y = (x − μ) / √(σ² + eps) · γ + β` with the biased variance.
    ///
    /// # Shapes
    /// `x [*, C]`, `gamma [C]`, `beta [C]` → `[*, C]`.
    pub fn layer_norm(&mut self, x: Var, gamma: Option<Var>, beta: Option<Var>, eps: f32) -> Var {
        let s = self.shape(x);
        let c = s.last();
        let rows = s.rows();
        for p in [gamma, beta].into_iter().flatten() {
            assert_eq!(
                self.shape(p).numel(),
                c,
                "layer_norm: affine {:?} vs x {s:?}",
                self.shape(p)
            );
        }
        let rec = self.any_needs_grad(&[x, gamma.unwrap_or(x), beta.unwrap_or(x)]);
        let mut y = self.alloc(s);
        let mut xhat = self.alloc(s);
        let mut rstd = self.alloc(Shape::new(&[rows]));
        {
            let xd = self.data(x);
            let gd = gamma.map_or(&[][..], |v| self.data(v));
            let bd = beta.map_or(&[][..], |v| self.data(v));
            kernels::layer_norm_rows(
                xd,
                c,
                gd,
                bd,
                eps,
                y.data_mut(),
                xhat.data_mut(),
                rstd.data_mut(),
            );
        }
        if !rec {
            self.arena.give(xhat.into_vec());
            self.arena.give(rstd.into_vec());
            return self.save(y);
        }
        let xhat = self.save(xhat);
        let rstd = self.save(rstd);
        let inputs = [x, gamma.unwrap_or(x), beta.unwrap_or(x)];
        self.record(y, &inputs, |_| LayerNormBackward { x, gamma, beta, xhat, rstd, cols: c })
    }

    /// Straight-through Gumbel-softmax: `soft = softmax((logits + noise)/tau)` over `mask`;
    /// the value is `one_hot(argmax soft)` when `hard` (else `soft`), the gradient is that of
    /// `soft`.
    ///
    /// # Shapes
    /// `logits [*, C]`, `noise [*, C]`, `mask [*, C]` → `[*, C]`.
    pub fn gumbel_softmax(
        &mut self,
        logits: Var,
        noise: Var,
        tau: f32,
        hard: bool,
        mask: Option<Var>,
    ) -> Var {
        let s = self.shape(logits);
        assert_eq!(
            self.shape(noise),
            s,
            "gumbel_softmax: noise {:?} vs logits {s:?}",
            self.shape(noise)
        );
        let c = s.last();
        let inv_tau = 1.0 / tau;
        let mut soft = self.alloc(s);
        let mut z = self.arena.take(c);
        {
            let (ld, nd) = (self.data(logits), self.data(noise));
            let md = mask.map(|m| self.data(m));
            for (r, yr) in soft.data_mut().chunks_exact_mut(c).enumerate() {
                for j in 0..c {
                    z[j] = (ld[r * c + j] + nd[r * c + j]) * inv_tau;
                }
                softmax_row(&z, md.map(|m| &m[r * c..(r + 1) * c]), yr);
            }
        }
        self.arena.give(z);
        let mut y = self.alloc(s);
        if hard {
            for (yr, sr) in y.data_mut().chunks_exact_mut(c).zip(soft.data().chunks_exact(c)) {
                yr.fill(0.0);
                if sr.iter().any(|&v| v > 0.0) {
                    yr[argmax(sr)] = 1.0;
                }
            }
        } else {
            y.data_mut().copy_from_slice(soft.data());
        }
        if !self.any_needs_grad(&[logits]) {
            self.arena.give(soft.into_vec());
            return self.save(y);
        }
        let soft = self.save(soft);
        self.record(y, &[logits], |_| GumbelBackward { logits, soft, inv_tau, cols: c })
    }

    /// [`Tape::gumbel_softmax`] with standard Gumbel noise drawn from `rng`.
    ///
    /// # Shapes
    /// `logits [*, K]`, `mask [*, K]` → `[*, K]`.
    pub fn gumbel_softmax_rng(
        &mut self,
        logits: Var,
        tau: f32,
        hard: bool,
        mask: Option<Var>,
        rng: &mut ChaCha8Rng,
    ) -> Var {
        let noise = crate::params::gumbel(self.shape(logits), rng);
        let nv = self.constant_owned(noise);
        self.gumbel_softmax(logits, nv, tau, hard, mask)
    }
}

/// Sample one action per row of `logits [rows, a]` from the masked categorical (inverse CDF
/// with one uniform draw per row from `rng`), writing the actions and their log-probs.
/// Rows with no available action get action 0 and log-prob 0. No tape is involved.
///
/// # Shapes
/// `logits [rows, a]`, `avail [rows, a]` → `actions [rows]`, `logp [rows]`.
pub fn sample_categorical(
    logits: &[f32],
    avail: Option<&[f32]>,
    a: usize,
    rng: &mut ChaCha8Rng,
    actions: &mut [u32],
    logp: &mut [f32],
) {
    use rand::Rng;
    let rows = logits.len() / a;
    assert_eq!(
        actions.len(),
        rows,
        "sample_categorical: {} action slots for {rows} rows",
        actions.len()
    );
    assert_eq!(
        logp.len(),
        rows,
        "sample_categorical: {} log-prob slots for {rows} rows",
        logp.len()
    );
    // A stack row for the usual action counts, so a rollout step allocates nothing.
    let mut stack = [0.0f32; 64];
    let mut heap = Vec::new();
    let lp: &mut [f32] = if a <= stack.len() {
        &mut stack[..a]
    } else {
        heap.resize(a, 0.0);
        &mut heap
    };
    for r in 0..rows {
        let m = avail.map(|m| &m[r * a..(r + 1) * a]);
        let u: f32 = rng.random();
        if !log_softmax_row(&logits[r * a..(r + 1) * a], m, lp) {
            actions[r] = 0;
            logp[r] = 0.0;
            continue;
        }
        let mut acc = 0.0f32;
        let mut pick = None;
        let mut last_ok = 0;
        for j in 0..a {
            if m.is_none_or(|m| m[j] != 0.0) {
                last_ok = j;
                acc += exp_approx(lp[j]);
                if pick.is_none() && u < acc {
                    pick = Some(j);
                }
            }
        }
        let j = pick.unwrap_or(last_ok);
        actions[r] = j as u32;
        logp[r] = lp[j];
    }
}

/// Index of the largest element (first on ties).
pub fn argmax(x: &[f32]) -> usize {
    let mut best = 0;
    for (j, &v) in x.iter().enumerate() {
        if v > x[best] {
            best = j;
        }
    }
    best
}
