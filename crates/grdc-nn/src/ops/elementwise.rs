//! Element-wise ops: activations, `exp`/`log`, scalar ops and broadcast arithmetic.

use crate::kernels;
use crate::tape::{Backward, GradSink, Tape, Values, Var, put};
use crate::tensor::{MAX_RANK, Shape};

/// A unary element-wise function.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Unary {
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
    /// `1 / (1 + e^{-x})`.
    Sigmoid,
    /// `e^x`.
    Exp,
    /// `ln x`.
    Log,
    /// `√x`.
    Sqrt,
    /// `x²`.
    Square,
    /// `s·x`.
    Scale(f32),
    /// `x + s`.
    AddScalar(f32),
    /// `|x|`.
    Abs,
    /// `ln(1 + e^x)`, evaluated as `max(x, 0) + ln(1 + e^{−|x|})` (no overflow); its
    /// derivative is the logistic sigmoid.
    Softplus,
}

fn apply_unary(kind: Unary, x: &[f32], y: &mut [f32]) {
    match kind {
        Unary::Relu => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.max(0.0)),
        Unary::Tanh => kernels::tanh_slice(x, y),
        Unary::Sigmoid => kernels::sigmoid_slice(x, y),
        Unary::Exp => kernels::exp_slice(x, y),
        Unary::Log => kernels::ln_slice(x, y),
        Unary::Sqrt => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.sqrt()),
        Unary::Square => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x * x),
        Unary::Scale(s) => y.iter_mut().zip(x).for_each(|(y, &x)| *y = s * x),
        Unary::AddScalar(s) => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x + s),
        Unary::Abs => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.abs()),
        Unary::Softplus => y.iter_mut().zip(x).for_each(|(y, &x)| *y = softplus(x)),
    }
}

/// `ln(1 + e^x)` without overflow.
#[inline]
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

struct UnaryBackward {
    x: Var,
    y: Var,
    kind: Unary,
}

impl Backward for UnaryBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let x = vals.data(self.x);
        let y = vals.data(self.y);
        let Some((dx, first)) = sink.slot(self.x) else { return };
        match self.kind {
            Unary::Relu => put(dx, first, |i| if y[i] > 0.0 { g[i] } else { 0.0 }),
            Unary::Tanh => put(dx, first, |i| g[i] * (1.0 - y[i] * y[i])),
            Unary::Sigmoid => put(dx, first, |i| g[i] * y[i] * (1.0 - y[i])),
            Unary::Exp => put(dx, first, |i| g[i] * y[i]),
            Unary::Log => put(dx, first, |i| g[i] / x[i]),
            Unary::Sqrt => put(dx, first, |i| g[i] * 0.5 / y[i]),
            Unary::Square => put(dx, first, |i| g[i] * 2.0 * x[i]),
            Unary::Scale(s) => put(dx, first, |i| g[i] * s),
            Unary::AddScalar(_) => put(dx, first, |i| g[i]),
            Unary::Abs => put(dx, first, |i| {
                if x[i] > 0.0 {
                    g[i]
                } else if x[i] < 0.0 {
                    -g[i]
                } else {
                    0.0
                }
            }),
            Unary::Softplus => put(dx, first, |i| g[i] / (1.0 + (-x[i]).exp())),
        }
    }
}

/// A binary element-wise function with NumPy broadcasting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binary {
    /// `a + b`.
    Add,
    /// `a − b`.
    Sub,
    /// `a · b`.
    Mul,
    /// `a / b`.
    Div,
    /// `max(a, b)` (gradient to `a` on ties).
    Max,
    /// `min(a, b)` (gradient to `a` on ties).
    Min,
}

#[inline(always)]
fn bin(kind: Binary, a: f32, b: f32) -> f32 {
    match kind {
        Binary::Add => a + b,
        Binary::Sub => a - b,
        Binary::Mul => a * b,
        Binary::Div => a / b,
        Binary::Max => a.max(b),
        Binary::Min => a.min(b),
    }
}

/// `(∂/∂a, ∂/∂b)` of `bin(kind, a, b)`.
#[inline(always)]
fn bin_grad(kind: Binary, a: f32, b: f32) -> (f32, f32) {
    match kind {
        Binary::Add => (1.0, 1.0),
        Binary::Sub => (1.0, -1.0),
        Binary::Mul => (b, a),
        Binary::Div => (1.0 / b, -a / (b * b)),
        Binary::Max => {
            if a >= b {
                (1.0, 0.0)
            } else {
                (0.0, 1.0)
            }
        }
        Binary::Min => {
            if a <= b {
                (1.0, 0.0)
            } else {
                (0.0, 1.0)
            }
        }
    }
}

/// How two shapes broadcast to an output shape.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bcast {
    pub(crate) out: Shape,
    a_strides: [usize; MAX_RANK],
    b_strides: [usize; MAX_RANK],
    same: bool,
}

impl Bcast {
    pub(crate) fn new(a: Shape, b: Shape, what: &str) -> Self {
        let rank = a.rank().max(b.rank());
        let mut out = [1usize; MAX_RANK];
        let pad = |s: Shape| {
            let mut d = [1usize; MAX_RANK];
            let off = rank - s.rank();
            d[off..rank].copy_from_slice(s.dims());
            d
        };
        let (da, db) = (pad(a), pad(b));
        for i in 0..rank {
            out[i] = if da[i] == db[i] || db[i] == 1 {
                da[i]
            } else if da[i] == 1 {
                db[i]
            } else {
                panic!("{what}: shapes {a:?} and {b:?} do not broadcast (axis {i})");
            };
        }
        let strides = |d: [usize; MAX_RANK]| {
            let mut s = [0usize; MAX_RANK];
            let mut acc = 1;
            for i in (0..rank).rev() {
                s[i] = if d[i] == 1 { 0 } else { acc };
                acc *= d[i];
            }
            s
        };
        Self {
            out: Shape::new(&out[..rank]),
            a_strides: strides(da),
            b_strides: strides(db),
            same: a == b,
        }
    }

    /// Calls `f(i_out, i_a, i_b)` for every output element in order.
    #[inline(always)]
    pub(crate) fn for_each(&self, mut f: impl FnMut(usize, usize, usize)) {
        let n = self.out.numel();
        if self.same {
            for i in 0..n {
                f(i, i, i);
            }
            return;
        }
        let rank = self.out.rank();
        if rank == 0 {
            f(0, 0, 0);
            return;
        }
        let dims = self.out.dims();
        let last = rank - 1;
        let (sa, sb) = (self.a_strides[last], self.b_strides[last]);
        let mut idx = [0usize; MAX_RANK];
        let (mut ia, mut ib) = (0usize, 0usize);
        let mut o = 0;
        while o < n {
            for j in 0..dims[last] {
                f(o + j, ia + j * sa, ib + j * sb);
            }
            o += dims[last];
            // Advance the odometer over the leading axes.
            let mut ax = last;
            loop {
                if ax == 0 {
                    break;
                }
                ax -= 1;
                idx[ax] += 1;
                ia += self.a_strides[ax];
                ib += self.b_strides[ax];
                if idx[ax] < dims[ax] {
                    break;
                }
                ia -= self.a_strides[ax] * dims[ax];
                ib -= self.b_strides[ax] * dims[ax];
                idx[ax] = 0;
            }
        }
    }
}

struct BinaryBackward {
    a: Var,
    b: Var,
    kind: Binary,
    bc: Bcast,
}

/// `y = a ∘ b` element by element, one loop per kind (so that each loop vectorises).
fn same_shape_forward(kind: Binary, a: &[f32], b: &[f32], y: &mut [f32]) {
    let each = |y: &mut [f32], f: fn(f32, f32) -> f32| {
        for ((y, &a), &b) in y.iter_mut().zip(a).zip(b) {
            *y = f(a, b);
        }
    };
    match kind {
        Binary::Add => each(y, |a, b| a + b),
        Binary::Sub => each(y, |a, b| a - b),
        Binary::Mul => each(y, |a, b| a * b),
        Binary::Div => each(y, |a, b| a / b),
        Binary::Max => each(y, f32::max),
        Binary::Min => each(y, f32::min),
    }
}

/// The gradients of a same-shape binary op: the upstream gradient itself for `+` (and `a`
/// of `−`), its negation for `b` of `−`, one loop per kind otherwise.
fn same_shape_backward(
    kind: Binary,
    g: &[f32],
    a: &[f32],
    b: &[f32],
    (va, vb): (Var, Var),
    sink: &mut GradSink<'_>,
) {
    match kind {
        Binary::Add => {
            sink.accumulate(va, g);
            sink.accumulate(vb, g);
        }
        Binary::Sub => {
            sink.accumulate(va, g);
            if let Some((db, first)) = sink.slot(vb) {
                put(db, first, |i| -g[i]);
            }
        }
        Binary::Mul => {
            if let Some((da, first)) = sink.slot(va) {
                put(da, first, |i| g[i] * b[i]);
            }
            if let Some((db, first)) = sink.slot(vb) {
                put(db, first, |i| g[i] * a[i]);
            }
        }
        _ => {
            if let Some((da, first)) = sink.slot(va) {
                put(da, first, |i| g[i] * bin_grad(kind, a[i], b[i]).0);
            }
            if let Some((db, first)) = sink.slot(vb) {
                put(db, first, |i| g[i] * bin_grad(kind, a[i], b[i]).1);
            }
        }
    }
}

impl Backward for BinaryBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (a, b) = (vals.data(self.a), vals.data(self.b));
        let kind = self.kind;
        if self.bc.same {
            same_shape_backward(kind, g, a, b, (self.a, self.b), sink);
            return;
        }
        if let Some(da) = sink.slot_zeroed(self.a) {
            self.bc.for_each(|o, ia, ib| da[ia] += g[o] * bin_grad(kind, a[ia], b[ib]).0);
        }
        if let Some(db) = sink.slot_zeroed(self.b) {
            self.bc.for_each(|o, ia, ib| db[ib] += g[o] * bin_grad(kind, a[ia], b[ib]).1);
        }
    }
}

impl Tape<'_> {
    /// Apply a unary function element-wise.
    ///
    /// # Shapes
    /// `x [*]` → `[*]`.
    pub fn unary(&mut self, x: Var, kind: Unary) -> Var {
        let shape = self.shape(x);
        let mut y = self.alloc(shape);
        apply_unary(kind, self.data(x), y.data_mut());
        self.record(y, &[x], |y| UnaryBackward { x, y, kind })
    }

    /// `max(x, 0)`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn relu(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Relu)
    }

    /// `tanh x`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn tanh(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Tanh)
    }

    /// The logistic sigmoid.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn sigmoid(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Sigmoid)
    }

    /// `e^x`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn exp(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Exp)
    }

    /// `ln x`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn log(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Log)
    }

    /// `√x`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn sqrt(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Sqrt)
    }

    /// `x²`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn square(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Square)
    }

    /// `|x|`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn abs(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Abs)
    }

    /// `ln(1 + e^x)`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn softplus(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Softplus)
    }

    /// `s·x`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn scale(&mut self, x: Var, s: f32) -> Var {
        self.unary(x, Unary::Scale(s))
    }

    /// `−x`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn neg(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Scale(-1.0))
    }

    /// `x + s`.
    ///
    /// # Shapes
    /// `[*]` → `[*]`.
    pub fn add_scalar(&mut self, x: Var, s: f32) -> Var {
        self.unary(x, Unary::AddScalar(s))
    }

    /// A binary op with NumPy broadcasting.
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn binary(&mut self, a: Var, b: Var, kind: Binary) -> Var {
        let bc = Bcast::new(self.shape(a), self.shape(b), "binary op");
        let mut y = self.alloc(bc.out);
        {
            let (da, db) = (self.data(a), self.data(b));
            let yd = y.data_mut();
            if bc.same {
                same_shape_forward(kind, da, db, yd);
            } else {
                bc.for_each(|o, ia, ib| yd[o] = bin(kind, da[ia], db[ib]));
            }
        }
        self.record(y, &[a, b], |_| BinaryBackward { a, b, kind, bc })
    }

    /// `a + b` (broadcasting).
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn add(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Binary::Add)
    }

    /// `a − b` (broadcasting).
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn sub(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Binary::Sub)
    }

    /// `a · b` (broadcasting).
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn mul(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Binary::Mul)
    }

    /// `a / b` (broadcasting).
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn div(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Binary::Div)
    }

    /// `max(a, b)` (broadcasting).
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn maximum(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Binary::Max)
    }

    /// `min(a, b)` (broadcasting).
    ///
    /// # Shapes
    /// `a [*A]`, `b [*B]` broadcastable → `[broadcast(A, B)]`.
    pub fn minimum(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Binary::Min)
    }
}

#[cfg(test)]
mod tests {
    use super::softplus;

    #[test]
    fn softplus_is_exact_in_the_middle_and_finite_at_the_tails() {
        for x in [-3.0f32, -0.5, 0.0, 0.25, 2.0] {
            let want = (1.0 + f64::from(x).exp()).ln() as f32;
            assert!((softplus(x) - want).abs() < 1e-6, "{x}: {} vs {want}", softplus(x));
        }
        assert_eq!(softplus(200.0), 200.0, "no overflow of e^x");
        assert!(softplus(-200.0) >= 0.0 && softplus(-200.0) < 1e-30);
    }
}
