//! Attention over explicit edge lists (CSR): the sparse neighbourhood and same-role
//! communication ops of GRDC, and the mean over a row's edges (CommNet's broadcast).
//!
//! An [`EdgeList`] holds, for every query row `i`, the key rows `t(e)` of its edges
//! `e ∈ offsets[i]..offsets[i+1]`. With optional per-edge coefficients `c_e ≥ 0`:
//!
//! ```text
//! (E1) s_e = scale · q_i · k_{t(e)}
//! (E2) w_e = c_e exp(s_e) / Σ_{f ∈ edges(i)} c_f exp(s_f)          (c ≡ 1 without coefficients)
//! (E3) out_i = Σ_{e ∈ edges(i)} w_e v_{t(e)}                       (0 for a row without edges
//!                                                                   or with Σ c = 0)
//! (E4) c_e = a_i · b_{t(e)}                                        (edge_dot)
//! (E6) out_i = |edges(i)|⁻¹ Σ_{e ∈ edges(i)} v_{t(e)}              (edge_mean; 0 without edges)
//! ```
//! With `c ∈ {0, 1}` (E2) is the masked softmax over the edges with `c_e = 1`; the
//! coefficients stay differentiable, so a mask built from straight-through one-hots passes
//! gradients back to them. The cost is `O(E · D)`, linear in the number of edges.
//!
//! ```text
//! (E5) e_f = exp(min(s_f − max_{c_e > 0} s_e, 0)),  w_f = c_f e_f / Σ c e,
//!      ∂w_e/∂c_f = (δ_ef e_e − w_e e_f) / Σ c e
//! ```
//! The cap in (E5) leaves every edge with `c > 0` unchanged (their exponent is ≤ 0 anyway)
//! and bounds the gradient towards an excluded edge (`c_f = 0`) whose score exceeds the
//! included ones: without it `∂w/∂c_f ∝ e^{s_f − max}` explodes with unscaled scores.

use std::sync::Arc;

use crate::kernels::{self, exp_approx};
use crate::tape::{Backward, GradSink, Tape, Values, Var};
use crate::tensor::Shape;

/// Edge lists in compressed-sparse-row form: row `i` owns `targets[offsets[i]..offsets[i+1]]`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EdgeList {
    /// `rows + 1` monotone offsets into `targets`, starting at 0.
    pub offsets: Vec<u32>,
    /// Target (key/value) row of every edge.
    pub targets: Vec<u32>,
}

impl EdgeList {
    /// An empty list over zero rows.
    pub fn new() -> Self {
        Self { offsets: vec![0], targets: Vec::new() }
    }

    /// Capacity of the edge buffer: ops size their per-edge buffers by it, so a producer
    /// that reserves the most edges it can emit keeps those buffers' sizes stable.
    pub fn capacity(&self) -> usize {
        self.targets.capacity()
    }

    /// Reserve room for `edges` edges in total.
    pub fn reserve_total(&mut self, edges: usize) {
        self.targets.reserve(edges.saturating_sub(self.targets.len()));
    }

    /// Remove all rows and edges (keeps the buffers).
    pub fn clear(&mut self) {
        self.offsets.clear();
        self.offsets.push(0);
        self.targets.clear();
    }

    /// Append edges to `targets` of the current row (call [`EdgeList::end_row`] after).
    pub fn push(&mut self, target: u32) {
        self.targets.push(target);
    }

    /// Close the current row.
    pub fn end_row(&mut self) {
        self.offsets.push(self.targets.len() as u32);
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Number of edges.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether there is no edge.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// The edge range of row `i`.
    pub fn range(&self, i: usize) -> std::ops::Range<usize> {
        self.offsets[i] as usize..self.offsets[i + 1] as usize
    }

    /// The targets of row `i`.
    pub fn row(&self, i: usize) -> &[u32] {
        &self.targets[self.range(i)]
    }

    fn check(&self, rows: usize, key_rows: usize, what: &str) {
        assert_eq!(self.rows(), rows, "{what}: edge list has {} rows, queries {rows}", self.rows());
        assert_eq!(self.offsets[0], 0, "{what}: offsets must start at 0");
        assert_eq!(
            *self.offsets.last().expect("non-empty") as usize,
            self.targets.len(),
            "{what}: last offset"
        );
        assert!(self.offsets.windows(2).all(|w| w[0] <= w[1]), "{what}: offsets must be monotone");
        assert!(
            self.targets.iter().all(|&t| (t as usize) < key_rows),
            "{what}: an edge target exceeds the {key_rows} key rows"
        );
    }
}

struct EdgeAttnBackward {
    q: Var,
    k: Var,
    v: Var,
    coef: Option<Var>,
    /// `exp(s_e − max) / Z_i` per edge (saved).
    ez: Var,
    /// `w_e` per edge (saved).
    w: Var,
    edges: Arc<EdgeList>,
    d: usize,
    dv: usize,
    scale: f32,
}

impl Backward for EdgeAttnBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (q, k, v) = (vals.data(self.q), vals.data(self.k), vals.data(self.v));
        let (ez, w) = (vals.data(self.ez), vals.data(self.w));
        let el = &*self.edges;
        let (d, dv) = (self.d, self.dv);
        let ne = el.len();
        // dw_e = g_i · v_t, then ds_e = w_e (dw_e − S_i), dc_e = ez_e (dw_e − S_i).
        let mut ds = sink.scratch(ne);
        let mut dc = sink.scratch(ne);
        for i in 0..el.rows() {
            let gi = &g[i * dv..(i + 1) * dv];
            let r = el.range(i);
            let mut s = 0.0f32;
            for e in r.clone() {
                let t = el.targets[e] as usize;
                let dw = kernels::dot(gi, &v[t * dv..(t + 1) * dv]);
                ds[e] = dw;
                s += w[e] * dw;
            }
            for e in r {
                let dw = ds[e];
                ds[e] = self.scale * w[e] * (dw - s);
                dc[e] = ez[e] * (dw - s);
            }
        }
        if let Some(dvv) = sink.slot_zeroed(self.v) {
            for i in 0..el.rows() {
                let gi = &g[i * dv..(i + 1) * dv];
                for e in el.range(i) {
                    let t = el.targets[e] as usize;
                    if w[e] != 0.0 {
                        kernels::axpy(&mut dvv[t * dv..(t + 1) * dv], w[e], gi);
                    }
                }
            }
        }
        if let Some(dq) = sink.slot_zeroed(self.q) {
            for i in 0..el.rows() {
                let dqi = &mut dq[i * d..(i + 1) * d];
                for e in el.range(i) {
                    if ds[e] != 0.0 {
                        let t = el.targets[e] as usize;
                        kernels::axpy(dqi, ds[e], &k[t * d..(t + 1) * d]);
                    }
                }
            }
        }
        if let Some(dk) = sink.slot_zeroed(self.k) {
            for i in 0..el.rows() {
                let qi = &q[i * d..(i + 1) * d];
                for e in el.range(i) {
                    if ds[e] != 0.0 {
                        let t = el.targets[e] as usize;
                        kernels::axpy(&mut dk[t * d..(t + 1) * d], ds[e], qi);
                    }
                }
            }
        }
        if let Some(c) = self.coef {
            sink.accumulate(c, &dc[..ne]);
        }
        sink.give(ds);
        sink.give(dc);
    }
}

struct EdgeDotBackward {
    a: Var,
    b: Var,
    edges: Arc<EdgeList>,
    k: usize,
}

impl Backward for EdgeDotBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (a, b) = (vals.data(self.a), vals.data(self.b));
        let (el, k) = (&*self.edges, self.k);
        if let Some(da) = sink.slot_zeroed(self.a) {
            for i in 0..el.rows() {
                for e in el.range(i) {
                    let t = el.targets[e] as usize;
                    kernels::axpy(&mut da[i * k..(i + 1) * k], g[e], &b[t * k..(t + 1) * k]);
                }
            }
        }
        if let Some(db) = sink.slot_zeroed(self.b) {
            for i in 0..el.rows() {
                for e in el.range(i) {
                    let t = el.targets[e] as usize;
                    kernels::axpy(&mut db[t * k..(t + 1) * k], g[e], &a[i * k..(i + 1) * k]);
                }
            }
        }
    }
}

struct EdgeMeanBackward {
    v: Var,
    edges: Arc<EdgeList>,
    dv: usize,
}

impl Backward for EdgeMeanBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (el, dv) = (&*self.edges, self.dv);
        if let Some(dvs) = sink.slot_zeroed(self.v) {
            for i in 0..el.rows() {
                let range = el.range(i);
                if range.is_empty() {
                    continue;
                }
                let w = 1.0 / range.len() as f32;
                let gi = &g[i * dv..(i + 1) * dv];
                for e in range {
                    let t = el.targets[e] as usize;
                    kernels::axpy(&mut dvs[t * dv..(t + 1) * dv], w, gi);
                }
            }
        }
    }
}

impl Tape<'_> {
    /// Attention over explicit edge lists, eqs. (E1)–(E3). Returns `(out, weights)`; the
    /// weights are a constant of the tape (no gradient flows back through them). The
    /// coefficients must be `≥ 0` (checked in debug builds; `edge_dot` of one-hot or softmax
    /// rows is).
    ///
    /// # Shapes
    /// `q [R, D]`, `k [M, D]`, `v [M, Dv]`, `coef [E]` (optional, `E = edges.len()`)
    /// → `out [R, Dv]`, `weights [E]`.
    pub fn edge_attention(
        &mut self,
        q: Var,
        k: Var,
        v: Var,
        edges: &Arc<EdgeList>,
        coef: Option<Var>,
        scale: f32,
    ) -> (Var, Var) {
        let (qs, ks, vs) = (self.shape(q), self.shape(k), self.shape(v));
        assert!(
            qs.rank() == 2 && ks.rank() == 2 && vs.rank() == 2,
            "edge_attention: q {qs:?}, k {ks:?}, v {vs:?}"
        );
        let (r, d) = (qs.dims()[0], qs.dims()[1]);
        let (m, dv) = (vs.dims()[0], vs.dims()[1]);
        assert!(ks.dims() == [m, d], "edge_attention: k {ks:?} vs q {qs:?}, v {vs:?}");
        edges.check(r, m, "edge_attention");
        let ne = edges.len();
        if let Some(c) = coef {
            assert_eq!(
                self.shape(c).numel(),
                ne,
                "edge_attention: {ne} edges, coef {:?}",
                self.shape(c)
            );
        }
        // Edge buffers sized by the list's capacity class, stable while the graph changes.
        let mut ez = self.alloc_with_capacity(Shape::new(&[ne]), edges.capacity());
        let mut w = self.alloc_with_capacity(Shape::new(&[ne]), edges.capacity());
        let mut out = self.alloc(Shape::new(&[r, dv]));
        {
            let (qd, kd, vd) = (self.data(q), self.data(k), self.data(v));
            let cd = coef.map(|c| self.data(c));
            debug_assert!(
                cd.is_none_or(|c| c.iter().all(|&x| x >= 0.0)),
                "edge_attention: negative coefficient"
            );
            let (ezd, wd, od) = (ez.data_mut(), w.data_mut(), out.data_mut());
            od.fill(0.0);
            for i in 0..r {
                let qi = &qd[i * d..(i + 1) * d];
                let range = edges.range(i);
                let mut mx = f32::NEG_INFINITY;
                for e in range.clone() {
                    let t = edges.targets[e] as usize;
                    let s = scale * kernels::dot(qi, &kd[t * d..(t + 1) * d]);
                    ezd[e] = s;
                    if cd.is_none_or(|c| c[e] > 0.0) {
                        mx = mx.max(s);
                    }
                }
                if mx == f32::NEG_INFINITY {
                    ezd[range.clone()].fill(0.0);
                    wd[range].fill(0.0);
                    continue;
                }
                let mut z = 0.0f32;
                for e in range.clone() {
                    // (E5): capping the exponent at the row maximum over c > 0 edges changes
                    // nothing for those edges and bounds ∂w/∂c of the excluded ones.
                    let ex = exp_approx((ezd[e] - mx).min(0.0));
                    ezd[e] = ex;
                    z += cd.map_or(1.0, |c| c[e]) * ex;
                }
                let inv = 1.0 / z;
                let oi = &mut od[i * dv..(i + 1) * dv];
                for e in range {
                    ezd[e] *= inv;
                    wd[e] = cd.map_or(1.0, |c| c[e]) * ezd[e];
                    if wd[e] != 0.0 {
                        let t = edges.targets[e] as usize;
                        kernels::axpy(oi, wd[e], &vd[t * dv..(t + 1) * dv]);
                    }
                }
            }
        }
        let all = [q, k, v, coef.unwrap_or(q)];
        let inputs = &all[..if coef.is_some() { 4 } else { 3 }];
        if !self.any_needs_grad(inputs) {
            self.arena.give(ez.into_vec());
            let out = self.save(out);
            let w = self.save(w);
            return (out, w);
        }
        let ezv = self.save(ez);
        let wv = self.save(w);
        let edges = Arc::clone(edges);
        let out = self.record(out, inputs, |_| EdgeAttnBackward {
            q,
            k,
            v,
            coef,
            ez: ezv,
            w: wv,
            edges,
            d,
            dv,
            scale,
        });
        (out, wv)
    }

    /// The mean of the edge targets' rows, eq. (E6): uniform weights over a row's edges, 0
    /// for a row without edges.
    ///
    /// # Shapes
    /// `v [M, Dv]` → `[R, Dv]` (`R = edges.rows()`).
    pub fn edge_mean(&mut self, v: Var, edges: &Arc<EdgeList>) -> Var {
        let vs = self.shape(v);
        assert!(vs.rank() == 2, "edge_mean: v {vs:?}");
        let (m, dv) = (vs.dims()[0], vs.dims()[1]);
        let r = edges.rows();
        edges.check(r, m, "edge_mean");
        let mut out = self.alloc(Shape::new(&[r, dv]));
        {
            let vd = self.data(v);
            let od = out.data_mut();
            od.fill(0.0);
            for i in 0..r {
                let range = edges.range(i);
                if range.is_empty() {
                    continue;
                }
                let w = 1.0 / range.len() as f32;
                let oi = &mut od[i * dv..(i + 1) * dv];
                for e in range {
                    let t = edges.targets[e] as usize;
                    kernels::axpy(oi, w, &vd[t * dv..(t + 1) * dv]);
                }
            }
        }
        let edges = Arc::clone(edges);
        self.record(out, &[v], |_| EdgeMeanBackward { v, edges, dv })
    }

    /// Per-edge dot products, eq. (E4): `c_e = a_i · b_{t(e)}` (a same-role indicator when `a`
    /// and `b` are one-hot role assignments).
    ///
    /// # Shapes
    /// `a [R, K]`, `b [M, K]` → `[E]`.
    pub fn edge_dot(&mut self, a: Var, b: Var, edges: &Arc<EdgeList>) -> Var {
        let (as_, bs) = (self.shape(a), self.shape(b));
        assert!(
            as_.rank() == 2 && bs.rank() == 2 && as_.dims()[1] == bs.dims()[1],
            "edge_dot: a {as_:?}, b {bs:?}"
        );
        let (r, k) = (as_.dims()[0], as_.dims()[1]);
        edges.check(r, bs.dims()[0], "edge_dot");
        let mut out = self.alloc_with_capacity(Shape::new(&[edges.len()]), edges.capacity());
        {
            let (ad, bd) = (self.data(a), self.data(b));
            let od = out.data_mut();
            for i in 0..r {
                for e in edges.range(i) {
                    let t = edges.targets[e] as usize;
                    od[e] = kernels::dot(&ad[i * k..(i + 1) * k], &bd[t * k..(t + 1) * k]);
                }
            }
        }
        let edges = Arc::clone(edges);
        self.record(out, &[a, b], |_| EdgeDotBackward { a, b, edges, k })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Grads, ParamStore};
    use crate::tensor::Tensor;

    fn lcg(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(12345);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
            })
            .collect()
    }

    fn edges() -> Arc<EdgeList> {
        // 4 rows; row 2 has no edge.
        let mut el = EdgeList::new();
        for row in [&[1u32, 2, 3][..], &[0], &[], &[0, 1]] {
            row.iter().for_each(|&t| el.push(t));
            el.end_row();
        }
        Arc::new(el)
    }

    /// loss = Σ out ⊙ probe for edge_attention with coefficients from edge_dot(r, r).
    fn loss(
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        r: &Tensor,
        probe: &Tensor,
        grads: Option<&mut Grads>,
    ) -> (f32, Vec<Tensor>) {
        let store = ParamStore::new();
        let mut tape = Tape::new(&store);
        let el = edges();
        let (qv, kv, vv, rv) = (
            tape.input_with_grad(q),
            tape.input_with_grad(k),
            tape.input_with_grad(v),
            tape.input_with_grad(r),
        );
        let c = tape.edge_dot(rv, rv, &el);
        let (out, _) = tape.edge_attention(qv, kv, vv, &el, Some(c), 0.7);
        let p = tape.constant(probe);
        let prod = tape.mul(out, p);
        let l = tape.sum(prod);
        let value = tape.item(l);
        let mut gs = Vec::new();
        if let Some(g) = grads {
            tape.backward(l, 1.0, g);
            gs = [qv, kv, vv, rv].iter().map(|&x| tape.grad(x).expect("grad")).collect();
        }
        (value, gs)
    }

    #[test]
    fn edge_attention_gradients_match_finite_differences() {
        let (r, d, dv, kk) = (4, 3, 2, 3);
        let q = Tensor::from_vec([r, d], lcg(r * d, 1));
        let k = Tensor::from_vec([r, d], lcg(r * d, 2));
        let v = Tensor::from_vec([r, dv], lcg(r * dv, 3));
        // Soft-ish role assignments so that coefficients are in (0, 1).
        let rr = Tensor::from_vec([r, kk], lcg(r * kk, 4).iter().map(|x| 0.5 + 0.4 * x).collect());
        let probe = Tensor::from_vec([r, dv], lcg(r * dv, 5));
        let mut g = Grads::new();
        let (_, grads) = loss(&q, &k, &v, &rr, &probe, Some(&mut g));
        let inputs = [q.clone(), k.clone(), v.clone(), rr.clone()];
        let eps = 1e-2f32;
        for (which, base) in inputs.iter().enumerate() {
            for idx in 0..base.numel() {
                let mut plus = inputs.clone();
                plus[which].data_mut()[idx] += eps;
                let mut minus = inputs.clone();
                minus[which].data_mut()[idx] -= eps;
                let lp = loss(&plus[0], &plus[1], &plus[2], &plus[3], &probe, None).0;
                let lm = loss(&minus[0], &minus[1], &minus[2], &minus[3], &probe, None).0;
                let fd = (lp - lm) / (2.0 * eps);
                let an = grads[which].data()[idx];
                assert!(
                    (fd - an).abs() < 2e-3 + 2e-2 * an.abs(),
                    "input {which}[{idx}]: fd {fd} vs analytic {an}"
                );
            }
        }
    }

    #[test]
    fn edge_attention_without_coefficients_is_the_masked_softmax() {
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let el = edges();
        let q = tape.constant(&Tensor::from_vec([4, 1], vec![1.0, 0.0, 0.0, 2.0]));
        let k = tape.constant(&Tensor::from_vec([4, 1], vec![0.0, 1.0, 2.0, 0.0]));
        let v = tape.constant(&Tensor::from_vec([4, 1], vec![10.0, 20.0, 30.0, 40.0]));
        let (out, w) = tape.edge_attention(q, k, v, &el, None, 1.0);
        let (o, w) = (tape.data(out), tape.data(w));
        // Row 0 attends to 1, 2, 3 with scores 1, 2, 0.
        let z = 1f32.exp() + 2f32.exp() + 1.0;
        let expect = (20.0 * 1f32.exp() + 30.0 * 2f32.exp() + 40.0) / z;
        assert!((o[0] - expect).abs() < 1e-3, "{} vs {expect}", o[0]);
        // Row 1 has a single neighbour: weight 1.
        assert!((w[3] - 1.0).abs() < 1e-6 && (o[1] - 10.0).abs() < 1e-5);
        // Row 2 has no edge: zero output.
        assert_eq!(o[2], 0.0);
        // Row 3: scores 0, 2 → softmax.
        let w31 = 2f32.exp() / (1.0 + 2f32.exp());
        assert!((w[5] - w31).abs() < 1e-4);
    }

    #[test]
    fn gradient_towards_an_excluded_high_score_edge_is_bounded() {
        let store = ParamStore::new();
        let mut tape = Tape::new(&store);
        let el = edges();
        // Row 0: edge 0→1 excluded (c = 0) with score 100 above the included 0→2, 0→3.
        let q = tape.constant(&Tensor::from_vec([4, 1], vec![1.0, 1.0, 1.0, 1.0]));
        let k = tape.constant(&Tensor::from_vec([4, 1], vec![0.0, 100.0, 0.0, 0.0]));
        let v = tape.constant(&Tensor::from_vec([4, 1], vec![1.0, 2.0, 3.0, 4.0]));
        let c = tape.input_with_grad(&Tensor::from_vec([6], vec![0.0, 1.0, 1.0, 1.0, 1.0, 1.0]));
        let (out, _) = tape.edge_attention(q, k, v, &el, Some(c), 1.0);
        let o0 = tape.narrow(out, 0, 0, 1);
        let l = tape.sum(o0);
        assert!((tape.item(l) - 3.5).abs() < 1e-5, "mean of v_2, v_3");
        tape.backward(l, 1.0, &mut Grads::new());
        let g = tape.grad(c).unwrap();
        // e_1 capped at 1: ∂o_0/∂c_1 = e_1 (v_1 − o_0) / Z = (2 − 3.5) / 2.
        assert!((g.data()[0] + 0.75).abs() < 1e-5, "{}", g.data()[0]);
    }

    #[test]
    fn zero_coefficients_exclude_edges_and_an_all_zero_row_gives_zero() {
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let el = edges();
        let q = tape.constant(&Tensor::from_vec([4, 1], vec![1.0, 1.0, 1.0, 1.0]));
        let k = tape.constant(&Tensor::from_vec([4, 1], vec![0.0, 5.0, 1.0, 0.0]));
        let v = tape.constant(&Tensor::from_vec([4, 1], vec![1.0, 2.0, 3.0, 4.0]));
        // Edges: (0→1, 0→2, 0→3, 1→0, 3→0, 3→1). Keep only 0→2 in row 0; none in row 1.
        let c = tape.constant(&Tensor::from_vec([6], vec![0.0, 1.0, 0.0, 0.0, 1.0, 1.0]));
        let (out, _) = tape.edge_attention(q, k, v, &el, Some(c), 1.0);
        let o = tape.data(out);
        assert!((o[0] - 3.0).abs() < 1e-6, "only 0→2 survives: {}", o[0]);
        assert_eq!(o[1], 0.0);
    }

    #[test]
    fn edge_mean_averages_the_targets_and_its_gradient_matches_finite_differences() {
        let el = edges();
        let v = Tensor::from_vec([4, 2], lcg(8, 7));
        let probe = Tensor::from_vec([4, 2], lcg(8, 8));
        let run = |v: &Tensor, grads: Option<&mut Grads>| {
            let store = ParamStore::new();
            let mut tape = Tape::new(&store);
            let vv = tape.input_with_grad(v);
            let out = tape.edge_mean(vv, &el);
            let o = tape.data(out).to_vec();
            let p = tape.constant(&probe);
            let prod = tape.mul(out, p);
            let l = tape.sum(prod);
            let value = tape.item(l);
            let g = grads.map(|g| {
                tape.backward(l, 1.0, g);
                tape.grad(vv).expect("grad")
            });
            (value, o, g)
        };
        let (_, o, g) = run(&v, Some(&mut Grads::new()));
        let d = v.data();
        // Row 0 → {1, 2, 3}, row 1 → {0}, row 2 → {}, row 3 → {0, 1}.
        assert!((o[0] - (d[2] + d[4] + d[6]) / 3.0).abs() < 1e-6);
        assert_eq!((o[2], o[3]), (d[0], d[1]));
        assert_eq!((o[4], o[5]), (0.0, 0.0));
        assert!((o[7] - (d[1] + d[3]) / 2.0).abs() < 1e-6);
        let g = g.unwrap();
        let eps = 1e-2f32;
        for idx in 0..v.numel() {
            let (mut plus, mut minus) = (v.clone(), v.clone());
            plus.data_mut()[idx] += eps;
            minus.data_mut()[idx] -= eps;
            let fd = (run(&plus, None).0 - run(&minus, None).0) / (2.0 * eps);
            let an = g.data()[idx];
            assert!((fd - an).abs() < 1e-3, "v[{idx}]: fd {fd} vs analytic {an}");
        }
    }
}
