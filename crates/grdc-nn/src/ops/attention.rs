//! Masked dot-product attention weights over the agents of an env.
//!
//! ```text
//! (A1) s_ij = scale · q_i · k_j
//! (A2) w_ij = exp(s_ij) / Σ_{j': mask_ij' ≠ 0} exp(s_ij')   for mask_ij ≠ 0, else 0
//! ```
//! A row with no visible `j` gets all-zero weights (and zero gradient).

use crate::kernels::{self, dot16, exp_approx, simd_fn};
use crate::tape::{Backward, GradSink, Tape, Values, Var};
use crate::tensor::Shape;

struct AttnBackward {
    q: Var,
    k: Var,
    w: Var,
    dims: (usize, usize, usize, usize),
    scale: f32,
}

impl Backward for AttnBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (groups, n, m, d) = self.dims;
        let (q, k, w) = (vals.data(self.q), vals.data(self.k), vals.data(self.w));
        // dS = scale · W ⊙ (dW − Σ_j dW ⊙ W)
        let mut ds = sink.scratch(groups * n * m);
        for r in 0..groups * n {
            let (wr, gr) = (&w[r * m..(r + 1) * m], &g[r * m..(r + 1) * m]);
            let dot = kernels::dot(wr, gr);
            for j in 0..m {
                ds[r * m + j] = self.scale * wr[j] * (gr[j] - dot);
            }
        }
        if let Some(dq) = sink.slot_zeroed(self.q) {
            // dQ_i = Σ_j dS_ij K_j
            for gi in 0..groups {
                for i in 0..n {
                    let dqi = &mut dq[(gi * n + i) * d..(gi * n + i + 1) * d];
                    for j in 0..m {
                        let s = ds[(gi * n + i) * m + j];
                        if s != 0.0 {
                            kernels::axpy(dqi, s, &k[(gi * m + j) * d..(gi * m + j + 1) * d]);
                        }
                    }
                }
            }
        }
        if let Some(dk) = sink.slot_zeroed(self.k) {
            // dK_j = Σ_i dS_ij Q_i
            for gi in 0..groups {
                for i in 0..n {
                    let qi = &q[(gi * n + i) * d..(gi * n + i + 1) * d];
                    for j in 0..m {
                        let s = ds[(gi * n + i) * m + j];
                        if s != 0.0 {
                            kernels::axpy(&mut dk[(gi * m + j) * d..(gi * m + j + 1) * d], s, qi);
                        }
                    }
                }
            }
        }
        sink.give(ds);
    }
}

simd_fn! {
    /// (A1)–(A3) for one group: `qkv [N, 3E]` rows `[q | k | v]`, `mask [N, N]` (empty = all
    /// visible) → `out [N, E]`, `w [N, N]`.
    fn fused_forward(qkv: &[f32], mask: &[f32], n: usize, e: usize, scale: f32, out: &mut [f32], w: &mut [f32]) {
        let row = 3 * e;
        for i in 0..n {
            let q = &qkv[i * row..i * row + e];
            let wr = &mut w[i * n..(i + 1) * n];
            let mut mx = f32::NEG_INFINITY;
            for j in 0..n {
                let vis = mask.is_empty() || mask[i * n + j] != 0.0;
                if vis {
                    let s = scale * dot16(q, &qkv[j * row + e..j * row + 2 * e]);
                    wr[j] = s;
                    mx = mx.max(s);
                } else {
                    wr[j] = f32::NEG_INFINITY;
                }
            }
            let o = &mut out[i * e..(i + 1) * e];
            o.fill(0.0);
            if mx == f32::NEG_INFINITY {
                wr.fill(0.0);
                continue;
            }
            let mut sum = 0.0f32;
            for j in 0..n {
                let p = if wr[j] == f32::NEG_INFINITY { 0.0 } else { exp_approx(wr[j] - mx) };
                wr[j] = p;
                sum += p;
            }
            let inv = 1.0 / sum;
            for j in 0..n {
                wr[j] *= inv;
                let p = wr[j];
                if p != 0.0 {
                    let v = &qkv[j * row + 2 * e..(j + 1) * row];
                    for (o, &v) in o.iter_mut().zip(v) { *o = p.mul_add(v, *o); }
                }
            }
        }
    }
}

simd_fn! {
    /// Backward of [`fused_forward`] for one group: from `dout [N, E]` writes the gradient of
    /// `qkv` into `d [N, 3E]` (overwritten).
    fn fused_backward(qkv: &[f32], w: &[f32], dout: &[f32], n: usize, e: usize, scale: f32, d: &mut [f32]) {
        let row = 3 * e;
        d[..n * row].fill(0.0);
        for i in 0..n {
            let wr = &w[i * n..(i + 1) * n];
            let go = &dout[i * e..(i + 1) * e];
            // dW_ij = dout_i · v_j ; dS = scale · W ⊙ (dW − Σ W ⊙ dW)
            let mut dw = [0.0f32; 64];
            let mut dot = 0.0f32;
            for j in 0..n {
                if wr[j] != 0.0 {
                    dw[j] = dot16(go, &qkv[j * row + 2 * e..(j + 1) * row]);
                    dot += wr[j] * dw[j];
                }
            }
            for j in 0..n {
                let p = wr[j];
                if p == 0.0 { continue; }
                let ds = scale * p * (dw[j] - dot);
                // dq_i += ds k_j ; dk_j += ds q_i ; dv_j += p dout_i
                let k = &qkv[j * row + e..j * row + 2 * e];
                let q = &qkv[i * row..i * row + e];
                {
                    let (_, dkv) = d[j * row..(j + 1) * row].split_at_mut(e);
                    let (dk, dv) = dkv.split_at_mut(e);
                    for (x, &y) in dk.iter_mut().zip(q) { *x = ds.mul_add(y, *x); }
                    for (x, &y) in dv.iter_mut().zip(go) { *x = p.mul_add(y, *x); }
                }
                let di = &mut d[i * row..i * row + e];
                for (x, &y) in di.iter_mut().zip(k) { *x = ds.mul_add(y, *x); }
            }
        }
    }
}

struct FusedBackward {
    qkv: Var,
    w: Var,
    groups: usize,
    n: usize,
    e: usize,
    scale: f32,
}

impl Backward for FusedBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (n, e) = (self.n, self.e);
        let (qkv, w) = (vals.data(self.qkv), vals.data(self.w));
        let gs = n * 3 * e;
        let Some((dst, first)) = sink.slot(self.qkv) else { return };
        if first {
            for gi in 0..self.groups {
                fused_backward(
                    &qkv[gi * gs..(gi + 1) * gs],
                    &w[gi * n * n..(gi + 1) * n * n],
                    &g[gi * n * e..(gi + 1) * n * e],
                    n,
                    e,
                    self.scale,
                    &mut dst[gi * gs..(gi + 1) * gs],
                );
            }
        } else {
            let mut tmp = vec![0.0f32; gs];
            for gi in 0..self.groups {
                fused_backward(
                    &qkv[gi * gs..(gi + 1) * gs],
                    &w[gi * n * n..(gi + 1) * n * n],
                    &g[gi * n * e..(gi + 1) * n * e],
                    n,
                    e,
                    self.scale,
                    &mut tmp,
                );
                kernels::add_assign(&mut dst[gi * gs..(gi + 1) * gs], &tmp);
            }
        }
    }
}

/// Largest number of agents [`Tape::attention_qkv`] handles.
pub const MAX_FUSED_AGENTS: usize = 64;

impl Tape<'_> {
    /// Fused masked attention reading `q`, `k`, `v` from one projection, eqs. (A1)–(A3) with
    /// `(A3) out_i = Σ_j w_ij v_j`. Returns `(out, weights)`; the weights are for inspection
    /// only (no gradient flows through them; use [`Tape::masked_attention`] for that).
    ///
    /// # Shapes
    /// `qkv [G, N, 3E]` (last axis `[q | k | v]`), `mask [G, N, N]` → `out [G, N, E]`,
    /// `weights [G, N, N]`; `N ≤ 64`.
    pub fn attention_qkv(&mut self, qkv: Var, mask: Option<Var>, scale: f32) -> (Var, Var) {
        let s = self.shape(qkv);
        assert!(
            s.rank() == 3 && s.dims()[2].is_multiple_of(3),
            "attention_qkv: qkv must be [G, N, 3E], got {s:?}"
        );
        let (groups, n, e) = (s.dims()[0], s.dims()[1], s.dims()[2] / 3);
        assert!(n <= MAX_FUSED_AGENTS, "attention_qkv: {n} agents exceed {MAX_FUSED_AGENTS}");
        if let Some(m) = mask {
            assert_eq!(
                self.shape(m).dims(),
                &[groups, n, n],
                "attention_qkv: mask {:?} vs qkv {s:?}",
                self.shape(m)
            );
        }
        let mut out = self.alloc(Shape::new(&[groups, n, e]));
        let mut w = self.alloc(Shape::new(&[groups, n, n]));
        {
            let qd = self.data(qkv);
            let md = mask.map(|m| self.data(m));
            let (od, wd) = (out.data_mut(), w.data_mut());
            let gs = n * 3 * e;
            for gi in 0..groups {
                let m: &[f32] = md.map_or(&[], |m| &m[gi * n * n..(gi + 1) * n * n]);
                fused_forward(
                    &qd[gi * gs..(gi + 1) * gs],
                    m,
                    n,
                    e,
                    scale,
                    &mut od[gi * n * e..(gi + 1) * n * e],
                    &mut wd[gi * n * n..(gi + 1) * n * n],
                );
            }
        }
        let w = self.save(w);
        let out = self.record(out, &[qkv], |_| FusedBackward { qkv, w, groups, n, e, scale });
        (out, w)
    }

    /// Masked scaled dot-product attention weights, eqs. (A1)–(A2).
    ///
    /// # Shapes
    /// `q [G, N, D]`, `k [G, M, D]`, `mask [G, N, M]` (nonzero = `i` may attend to `j`)
    /// → `[G, N, M]`.
    pub fn attention_weights(&mut self, q: Var, k: Var, mask: Option<Var>, scale: f32) -> Var {
        let (qs, ks) = (self.shape(q), self.shape(k));
        assert!(
            qs.rank() == 3 && ks.rank() == 3,
            "attention_weights: q {qs:?}, k {ks:?} must be 3-D"
        );
        let (groups, n, d) = (qs.dims()[0], qs.dims()[1], qs.dims()[2]);
        let m = ks.dims()[1];
        assert!(
            ks.dims()[0] == groups && ks.dims()[2] == d,
            "attention_weights: k {ks:?} does not match q {qs:?}"
        );
        if let Some(mv) = mask {
            assert_eq!(
                self.shape(mv).dims(),
                &[groups, n, m],
                "attention_weights: mask {:?}",
                self.shape(mv)
            );
        }
        let mut w = self.alloc(Shape::new(&[groups, n, m]));
        {
            let (qd, kd) = (self.data(q), self.data(k));
            let md = mask.map(|mv| self.data(mv));
            let wd = w.data_mut();
            for gi in 0..groups {
                for i in 0..n {
                    let r = gi * n + i;
                    let qi = &qd[r * d..(r + 1) * d];
                    let row = &mut wd[r * m..(r + 1) * m];
                    let mut mx = f32::NEG_INFINITY;
                    for j in 0..m {
                        let vis = md.is_none_or(|mm| mm[r * m + j] != 0.0);
                        row[j] = if vis {
                            let s = scale
                                * kernels::dot(qi, &kd[(gi * m + j) * d..(gi * m + j + 1) * d]);
                            mx = mx.max(s);
                            s
                        } else {
                            f32::NEG_INFINITY
                        };
                    }
                    if mx == f32::NEG_INFINITY {
                        row.fill(0.0);
                        continue;
                    }
                    let mut sum = 0.0;
                    for v in row.iter_mut() {
                        let e = if *v == f32::NEG_INFINITY { 0.0 } else { exp_approx(*v - mx) };
                        *v = e;
                        sum += e;
                    }
                    let inv = 1.0 / sum;
                    row.iter_mut().for_each(|v| *v *= inv);
                }
            }
        }
        self.record(w, &[q, k], |wv| AttnBackward { q, k, w: wv, dims: (groups, n, m, d), scale })
    }

    /// Masked attention: `out = attention_weights(q, k, mask, scale) · v`.
    /// Returns `(out, weights)`.
    ///
    /// # Shapes
    /// `q [G, N, D]`, `k [G, M, D]`, `v [G, M, Dv]`, `mask [G, N, M]` → `out [G, N, Dv]`,
    /// `weights [G, N, M]`.
    pub fn masked_attention(
        &mut self,
        q: Var,
        k: Var,
        v: Var,
        mask: Option<Var>,
        scale: f32,
    ) -> (Var, Var) {
        let w = self.attention_weights(q, k, mask, scale);
        let out = self.bmm(w, v);
        (out, w)
    }
}
