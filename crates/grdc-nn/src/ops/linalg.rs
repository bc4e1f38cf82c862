//! Matrix products: `matmul`, batched `bmm`, and the fused `linear` (+ activation).

use crate::kernels::{self, gemm};
use crate::tape::{Backward, GradSink, Tape, Values, Var};
use crate::tensor::Shape;

/// An activation fused into [`Tape::linear_act`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// None (identity).
    Identity,
    /// `max(z, 0)`.
    Relu,
    /// `tanh z`.
    Tanh,
}

struct LinearBackward {
    x: Var,
    w: Var,
    b: Option<Var>,
    y: Var,
    act: Activation,
    rows: usize,
    inp: usize,
    out: usize,
}

impl Backward for LinearBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (rows, inp, out) = (self.rows, self.inp, self.out);
        // dz = g ⊙ act'(y)
        let mut tmp = None;
        let dz: &[f32] = match self.act {
            Activation::Identity => g,
            Activation::Relu | Activation::Tanh => {
                let y = vals.data(self.y);
                let mut d = sink.scratch(g.len());
                if self.act == Activation::Relu {
                    relu_grad(g, y, &mut d);
                } else {
                    for i in 0..g.len() {
                        d[i] = g[i] * (1.0 - y[i] * y[i]);
                    }
                }
                tmp = Some(d);
                tmp.as_deref().expect("just set")
            }
        };
        // dx = dz · W        [rows, out] x [out, in]
        if let Some((dx, first)) = sink.slot(self.x) {
            gemm(rows, out, inp, 1.0, dz, false, vals.data(self.w), false, beta(first), dx);
        }
        // dW += dzᵀ · x      [out, rows] x [rows, in]
        if let Some((dw, first)) = sink.slot(self.w) {
            gemm(out, rows, inp, 1.0, dz, true, vals.data(self.x), false, beta(first), dw);
        }
        // db += Σ_rows dz
        if let Some(b) = self.b
            && let Some((db, first)) = sink.slot(b)
        {
            kernels::col_sum(dz, out, db, !first);
        }
        if let Some(t) = tmp {
            sink.give(t);
        }
    }
}

kernels::simd_fn! {
    fn relu_grad(g: &[f32], y: &[f32], d: &mut [f32]) {
        for ((d, &g), &y) in d.iter_mut().zip(g).zip(y) {
            *d = if y > 0.0 { g } else { 0.0 };
        }
    }
}

#[inline]
pub(crate) fn beta(first: bool) -> f32 {
    if first { 0.0 } else { 1.0 }
}

struct MatmulBackward {
    a: Var,
    b: Var,
    batch: usize,
    m: usize,
    k: usize,
    n: usize,
    ta: bool,
    tb: bool,
}

impl Backward for MatmulBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let Self { a, b, batch, m, k, n, ta, tb } = *self;
        let (ad, bd) = (vals.data(a), vals.data(b));
        // C = op(A) op(B).  d op(A) = G op(B)ᵀ ; d op(B) = op(A)ᵀ G.
        if let Some((da, first)) = sink.slot(a) {
            for i in 0..batch {
                let gi = &g[i * m * n..(i + 1) * m * n];
                let bi = &bd[i * k * n..(i + 1) * k * n];
                let dai = &mut da[i * m * k..(i + 1) * m * k];
                if ta {
                    // dA (stored [k, m]) = op(B) Gᵀ
                    gemm(k, n, m, 1.0, bi, tb, gi, true, beta(first), dai);
                } else {
                    gemm(m, n, k, 1.0, gi, false, bi, !tb, beta(first), dai);
                }
            }
        }
        if let Some((db, first)) = sink.slot(b) {
            for i in 0..batch {
                let gi = &g[i * m * n..(i + 1) * m * n];
                let ai = &ad[i * m * k..(i + 1) * m * k];
                let dbi = &mut db[i * k * n..(i + 1) * k * n];
                if tb {
                    // dB (stored [n, k]) = Gᵀ op(A)
                    gemm(n, m, k, 1.0, gi, true, ai, ta, beta(first), dbi);
                } else {
                    gemm(k, m, n, 1.0, ai, !ta, gi, false, beta(first), dbi);
                }
            }
        }
    }
}

impl Tape<'_> {
    /// `y = act(x Wᵀ + b)`, PyTorch's `nn.Linear` with a fused activation.
    ///
    /// # Shapes
    /// `x [*, in]`, `w [out, in]`, `b [out]` → `[*, out]`.
    pub fn linear_act(&mut self, x: Var, w: Var, b: Option<Var>, act: Activation) -> Var {
        let xs = self.shape(x);
        let ws = self.shape(w);
        assert_eq!(ws.rank(), 2, "linear: weight must be [out, in], got {ws:?}");
        let (out, inp) = (ws.dims()[0], ws.dims()[1]);
        assert_eq!(
            xs.last(),
            inp,
            "linear: input {xs:?} has last axis {}, weight {ws:?} expects {inp}",
            xs.last()
        );
        let rows = xs.rows();
        let yshape =
            if xs.rank() == 0 { Shape::new(&[out]) } else { xs.with_dim(xs.rank() - 1, out) };
        let mut y = self.alloc(yshape);
        {
            let yd = y.data_mut();
            gemm(rows, inp, out, 1.0, self.data(x), false, self.data(w), true, 0.0, yd);
            let bd: &[f32] = match b {
                Some(b) => {
                    let bd = self.data(b);
                    assert_eq!(
                        bd.len(),
                        out,
                        "linear: bias has {} elements, expected {out}",
                        bd.len()
                    );
                    bd
                }
                None => &[],
            };
            let code = match act {
                Activation::Identity => 0,
                Activation::Relu => 1,
                Activation::Tanh => 2,
            };
            if code != 0 || !bd.is_empty() {
                kernels::bias_act(yd, bd, out, code);
            }
        }
        let inputs = [x, w, b.unwrap_or(x)];
        self.record(y, &inputs, |yv| LinearBackward { x, w, b, y: yv, act, rows, inp, out })
    }

    /// `y = x Wᵀ + b`.
    ///
    /// # Shapes
    /// `x [*, in]`, `w [out, in]`, `b [out]` → `[*, out]`.
    pub fn linear(&mut self, x: Var, w: Var, b: Option<Var>) -> Var {
        self.linear_act(x, w, b, Activation::Identity)
    }

    /// Matrix product with optional transposes.
    ///
    /// # Shapes
    /// `op(a) [m, k]`, `op(b) [k, n]` → `[m, n]`, where `op(a) = aᵀ` if `ta` (a stored `[k, m]`).
    pub fn matmul_t(&mut self, a: Var, b: Var, ta: bool, tb: bool) -> Var {
        let (sa, sb) = (self.shape(a), self.shape(b));
        assert!(
            sa.rank() == 2 && sb.rank() == 2,
            "matmul: need 2-D operands, got {sa:?} and {sb:?}"
        );
        self.batched(a, b, ta, tb, 1, sa.dims(), sb.dims())
    }

    /// Matrix product `a b`.
    ///
    /// # Shapes
    /// `a [m, k]`, `b [k, n]` → `[m, n]`.
    pub fn matmul(&mut self, a: Var, b: Var) -> Var {
        self.matmul_t(a, b, false, false)
    }

    /// Batched matrix product with optional transposes of the last two axes.
    ///
    /// # Shapes
    /// `a [B, m, k]` (or `[B, k, m]` if `ta`), `b [B, k, n]` (or `[B, n, k]` if `tb`) → `[B, m, n]`.
    pub fn bmm_t(&mut self, a: Var, b: Var, ta: bool, tb: bool) -> Var {
        let (sa, sb) = (self.shape(a), self.shape(b));
        assert!(sa.rank() == 3 && sb.rank() == 3, "bmm: need 3-D operands, got {sa:?} and {sb:?}");
        assert_eq!(sa.dims()[0], sb.dims()[0], "bmm: batch sizes differ: {sa:?} vs {sb:?}");
        self.batched(a, b, ta, tb, sa.dims()[0], &sa.dims()[1..], &sb.dims()[1..])
    }

    /// Batched matrix product `a b`.
    ///
    /// # Shapes
    /// `a [B, m, k]`, `b [B, k, n]` → `[B, m, n]`.
    pub fn bmm(&mut self, a: Var, b: Var) -> Var {
        self.bmm_t(a, b, false, false)
    }

    #[allow(clippy::too_many_arguments)]
    fn batched(
        &mut self,
        a: Var,
        b: Var,
        ta: bool,
        tb: bool,
        batch: usize,
        da: &[usize],
        db: &[usize],
    ) -> Var {
        let (m, k) = if ta { (da[1], da[0]) } else { (da[0], da[1]) };
        let (k2, n) = if tb { (db[1], db[0]) } else { (db[0], db[1]) };
        assert_eq!(
            k, k2,
            "matmul: inner sizes differ: op(a) is [{m}, {k}], op(b) is [{k2}, {n}] (ta={ta}, tb={tb})"
        );
        let shape = if batch == 1 && self.shape(a).rank() == 2 {
            Shape::new(&[m, n])
        } else {
            Shape::new(&[batch, m, n])
        };
        let mut c = self.alloc(shape);
        {
            let (ad, bd) = (self.data(a), self.data(b));
            let cd = c.data_mut();
            for i in 0..batch {
                gemm(
                    m,
                    k,
                    n,
                    1.0,
                    &ad[i * m * k..(i + 1) * m * k],
                    ta,
                    &bd[i * k * n..(i + 1) * k * n],
                    tb,
                    0.0,
                    &mut cd[i * m * n..(i + 1) * m * n],
                );
            }
        }
        self.record(c, &[a, b], |_| MatmulBackward { a, b, batch, m, k, n, ta, tb })
    }
}
