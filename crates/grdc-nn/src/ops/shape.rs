//! Shape ops: reshape, narrow, concat/split, transpose, gather/index-select, masked fill,
//! and reductions (sum/mean over everything or one axis).

use crate::kernels;
use crate::tape::{Backward, GradSink, Tape, Values, Var, put};
use crate::tensor::Shape;

struct CopyBackward {
    src: Var,
}

impl Backward for CopyBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        sink.accumulate(self.src, g);
    }
}

/// Parts `(var, start, len)` of a concatenation along an axis of size `total`.
struct ConcatBackward {
    parts: Vec<(Var, usize, usize)>,
    outer: usize,
    inner: usize,
    total: usize,
}

impl Backward for ConcatBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let i = self.inner;
        for &(src, start, len) in &self.parts {
            let Some((dst, first)) = sink.slot(src) else { continue };
            let l = len * i;
            for o in 0..self.outer {
                let s = &g[(o * self.total + start) * i..(o * self.total + start) * i + l];
                put(&mut dst[o * l..(o + 1) * l], first, |j| s[j]);
            }
        }
    }
}

/// The output of `narrow` back into its source.
struct NarrowBackward {
    src: Var,
    outer: usize,
    inner: usize,
    len: usize,
    start: usize,
    total: usize,
}

impl Backward for NarrowBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let Some(dst) = sink.slot_zeroed(self.src) else { return };
        let (l, i) = (self.len * self.inner, self.inner);
        for o in 0..self.outer {
            let d =
                &mut dst[(o * self.total + self.start) * i..(o * self.total + self.start) * i + l];
            kernels::add_assign(d, &g[o * l..(o + 1) * l]);
        }
    }
}

struct TransposeBackward {
    src: Var,
    dims: [usize; 5],
}

impl Backward for TransposeBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let [p, a, m, b, q] = self.dims;
        let Some((dst, first)) = sink.slot(self.src) else { return };
        // g is [p, b, m, a, q]; dst is [p, a, m, b, q].
        for ip in 0..p {
            for ia in 0..a {
                for im in 0..m {
                    for ib in 0..b {
                        let s = (((ip * b + ib) * m + im) * a + ia) * q;
                        let d = (((ip * a + ia) * m + im) * b + ib) * q;
                        put(&mut dst[d..d + q], first, |j| g[s + j]);
                    }
                }
            }
        }
    }
}

struct GatherBackward {
    src: Var,
    idx: Vec<u32>,
    cols: usize,
}

impl Backward for GatherBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let Some(dst) = sink.slot_zeroed(self.src) else { return };
        for (r, &c) in self.idx.iter().enumerate() {
            dst[r * self.cols + c as usize] += g[r];
        }
    }
}

struct IndexSelectBackward {
    src: Var,
    idx: Vec<u32>,
    row: usize,
}

impl Backward for IndexSelectBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let Some(dst) = sink.slot_zeroed(self.src) else { return };
        let r = self.row;
        for (o, &i) in self.idx.iter().enumerate() {
            kernels::add_assign(
                &mut dst[i as usize * r..(i as usize + 1) * r],
                &g[o * r..(o + 1) * r],
            );
        }
    }
}

struct MaskedFillBackward {
    src: Var,
    mask: Var,
}

impl Backward for MaskedFillBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let m = vals.data(self.mask);
        let Some((dst, first)) = sink.slot(self.src) else { return };
        put(dst, first, |i| if m[i] != 0.0 { g[i] } else { 0.0 });
    }
}

struct SumBackward {
    src: Var,
    scale: f32,
}

impl Backward for SumBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let s = g[0] * self.scale;
        if let Some((dst, first)) = sink.slot(self.src) {
            put(dst, first, |_| s);
        }
    }
}

struct SumAxisBackward {
    src: Var,
    outer: usize,
    size: usize,
    inner: usize,
    scale: f32,
}

impl Backward for SumAxisBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let Some((dst, first)) = sink.slot(self.src) else { return };
        let (size, inner) = (self.size, self.inner);
        for o in 0..self.outer {
            let go = &g[o * inner..(o + 1) * inner];
            for k in 0..size {
                let d = &mut dst[(o * size + k) * inner..(o * size + k + 1) * inner];
                put(d, first, |j| go[j] * self.scale);
            }
        }
    }
}

impl Tape<'_> {
    /// The same elements under another shape (no copy).
    ///
    /// # Shapes
    /// `x [*]` → `shape` with the same number of elements.
    pub fn reshape(&mut self, x: Var, shape: impl Into<Shape>) -> Var {
        let shape = shape.into();
        let s = self.shape(x);
        assert_eq!(s.numel(), shape.numel(), "reshape: cannot view {s:?} as {shape:?}");
        self.view(x, 0, shape)
    }

    /// Elements `start..start+len` of axis `axis` (a view when `axis` is the first
    /// non-unit axis, a copy otherwise).
    ///
    /// # Shapes
    /// `x [.., n, ..]` → `[.., len, ..]`.
    pub fn narrow(&mut self, x: Var, axis: usize, start: usize, len: usize) -> Var {
        let s = self.shape(x);
        let (outer, total, inner) = s.split_at_axis(axis);
        assert!(start + len <= total, "narrow: {start}+{len} exceeds axis {axis} of {s:?}");
        let out_shape = s.with_dim(axis, len);
        if outer == 1 {
            return self.view(x, start * inner, out_shape);
        }
        let mut y = self.alloc(out_shape);
        {
            let xd = self.data(x);
            let yd = y.data_mut();
            let l = len * inner;
            for o in 0..outer {
                yd[o * l..(o + 1) * l].copy_from_slice(
                    &xd[(o * total + start) * inner..(o * total + start) * inner + l],
                );
            }
        }
        self.record(y, &[x], |_| NarrowBackward { src: x, outer, inner, len, start, total })
    }

    /// Concatenate along `axis`; all other axes must agree.
    ///
    /// # Shapes
    /// `xs[i] [.., n_i, ..]` → `[.., Σ n_i, ..]`.
    pub fn concat(&mut self, xs: &[Var], axis: usize) -> Var {
        assert!(!xs.is_empty(), "concat of nothing");
        let s0 = self.shape(xs[0]);
        let mut total = 0;
        for &x in xs {
            let s = self.shape(x);
            assert_eq!(s.rank(), s0.rank(), "concat: ranks differ: {s0:?} vs {s:?}");
            for a in 0..s.rank() {
                assert!(a == axis || s.dim(a) == s0.dim(a), "concat along {axis}: {s0:?} vs {s:?}");
            }
            total += s.dim(axis);
        }
        let out_shape = s0.with_dim(axis, total);
        let (outer, _, inner) = out_shape.split_at_axis(axis);
        let mut y = self.alloc(out_shape);
        let mut start = 0;
        // The part list is kept only for a backward (inference allocates nothing).
        let rec = self.any_needs_grad(xs);
        let mut parts = if rec { Vec::with_capacity(xs.len()) } else { Vec::new() };
        for &x in xs {
            let len = self.shape(x).dim(axis);
            let xd = self.data(x);
            let yd = y.data_mut();
            let l = len * inner;
            for o in 0..outer {
                yd[(o * total + start) * inner..(o * total + start) * inner + l]
                    .copy_from_slice(&xd[o * l..(o + 1) * l]);
            }
            if rec {
                parts.push((x, start, len));
            }
            start += len;
        }
        self.record(y, xs, |_| ConcatBackward { parts, outer, inner, total })
    }

    /// Split along `axis` into parts of the given sizes.
    ///
    /// # Shapes
    /// `x [.., Σ sizes, ..]` → `[.., sizes[i], ..]` each.
    pub fn split(&mut self, x: Var, sizes: &[usize], axis: usize) -> Vec<Var> {
        let s = self.shape(x);
        let total: usize = sizes.iter().sum();
        assert_eq!(
            total,
            s.dim(axis),
            "split: sizes {sizes:?} do not add up to axis {axis} of {s:?}"
        );
        let mut start = 0;
        sizes
            .iter()
            .map(|&len| {
                let v = self.narrow(x, axis, start, len);
                start += len;
                v
            })
            .collect()
    }

    /// Swap axes `a0 < a1` (a copy).
    ///
    /// # Shapes
    /// `[.., A, .., B, ..]` → `[.., B, .., A, ..]`.
    pub fn transpose(&mut self, x: Var, a0: usize, a1: usize) -> Var {
        let s = self.shape(x);
        let (a0, a1) = if a0 < a1 { (a0, a1) } else { (a1, a0) };
        assert!(a1 < s.rank(), "transpose: axis {a1} out of range for {s:?}");
        if a0 == a1 {
            return self.reshape(x, s);
        }
        let d = s.dims();
        let p: usize = d[..a0].iter().product();
        let a = d[a0];
        let m: usize = d[a0 + 1..a1].iter().product();
        let b = d[a1];
        let q: usize = d[a1 + 1..].iter().product();
        let out_shape = s.with_dim(a0, b).with_dim(a1, a);
        let mut y = self.alloc(out_shape);
        {
            let xd = self.data(x);
            let yd = y.data_mut();
            for ip in 0..p {
                for ia in 0..a {
                    for im in 0..m {
                        for ib in 0..b {
                            let src = (((ip * a + ia) * m + im) * b + ib) * q;
                            let dst = (((ip * b + ib) * m + im) * a + ia) * q;
                            yd[dst..dst + q].copy_from_slice(&xd[src..src + q]);
                        }
                    }
                }
            }
        }
        self.record(y, &[x], |_| TransposeBackward { src: x, dims: [p, a, m, b, q] })
    }

    /// Pick one element per row along the last axis: `y[r] = x[r, idx[r]]`.
    ///
    /// # Shapes
    /// `x [*, C]`, `idx [rows(*)]` → `[*]`.
    pub fn gather_last(&mut self, x: Var, idx: &[u32]) -> Var {
        let s = self.shape(x);
        let (rows, cols) = (s.rows(), s.last());
        assert_eq!(idx.len(), rows, "gather_last: {} indices for {rows} rows of {s:?}", idx.len());
        let out_shape = if s.rank() <= 1 { Shape::new(&[1]) } else { s.without(s.rank() - 1) };
        let mut y = self.alloc(out_shape);
        {
            let xd = self.data(x);
            for (r, (&c, yv)) in idx.iter().zip(y.data_mut()).enumerate() {
                assert!(
                    (c as usize) < cols,
                    "gather_last: index {c} out of range {cols} (row {r})"
                );
                *yv = xd[r * cols + c as usize];
            }
        }
        self.record(y, &[x], |_| GatherBackward { src: x, idx: idx.to_vec(), cols })
    }

    /// Select slices along axis 0: `y[i] = x[idx[i]]`.
    ///
    /// # Shapes
    /// `x [n, *]`, `idx [m]` → `[m, *]`.
    pub fn index_select(&mut self, x: Var, idx: &[u32]) -> Var {
        let s = self.shape(x);
        let n = s.dim(0);
        let row = s.numel() / n.max(1);
        let mut y = self.alloc(s.with_dim(0, idx.len()));
        {
            let xd = self.data(x);
            let yd = y.data_mut();
            for (o, &i) in idx.iter().enumerate() {
                assert!((i as usize) < n, "index_select: index {i} out of range {n}");
                yd[o * row..(o + 1) * row]
                    .copy_from_slice(&xd[i as usize * row..(i as usize + 1) * row]);
            }
        }
        self.record(y, &[x], |_| IndexSelectBackward { src: x, idx: idx.to_vec(), row })
    }

    /// `y = x` where `mask ≠ 0`, `value` elsewhere.
    ///
    /// # Shapes
    /// `x [*]`, `mask [*]` (same shape, no gradient) → `[*]`.
    pub fn masked_fill(&mut self, x: Var, mask: Var, value: f32) -> Var {
        let (s, ms) = (self.shape(x), self.shape(mask));
        assert_eq!(s, ms, "masked_fill: x {s:?} vs mask {ms:?}");
        let mut y = self.alloc(s);
        {
            let (xd, md) = (self.data(x), self.data(mask));
            for ((y, &x), &m) in y.data_mut().iter_mut().zip(xd).zip(md) {
                *y = if m != 0.0 { x } else { value };
            }
        }
        self.record(y, &[x], |_| MaskedFillBackward { src: x, mask })
    }

    /// Sum of all elements.
    ///
    /// # Shapes
    /// `[*]` → `[]`.
    pub fn sum(&mut self, x: Var) -> Var {
        self.sum_scaled(x, 1.0)
    }

    /// Mean of all elements.
    ///
    /// # Shapes
    /// `[*]` → `[]`.
    pub fn mean(&mut self, x: Var) -> Var {
        let n = self.shape(x).numel();
        self.sum_scaled(x, 1.0 / n as f32)
    }

    /// `scale · Σ x`.
    ///
    /// # Shapes
    /// `[*]` → `[]`.
    pub fn sum_scaled(&mut self, x: Var, scale: f32) -> Var {
        let s = kernels::sum(self.data(x));
        let mut y = self.alloc(Shape::scalar());
        y.data_mut()[0] = s * scale;
        self.record(y, &[x], |_| SumBackward { src: x, scale })
    }

    /// Sum along `axis` (`keep_dim` keeps it with size 1).
    ///
    /// # Shapes
    /// `[.., n, ..]` → `[.., ..]` (or `[.., 1, ..]`).
    pub fn sum_axis(&mut self, x: Var, axis: usize, keep_dim: bool) -> Var {
        self.reduce_axis(x, axis, keep_dim, 1.0)
    }

    /// Mean along `axis`.
    ///
    /// # Shapes
    /// `[.., n, ..]` → `[.., ..]` (or `[.., 1, ..]`).
    pub fn mean_axis(&mut self, x: Var, axis: usize, keep_dim: bool) -> Var {
        let n = self.shape(x).dim(axis);
        self.reduce_axis(x, axis, keep_dim, 1.0 / n as f32)
    }

    fn reduce_axis(&mut self, x: Var, axis: usize, keep_dim: bool, scale: f32) -> Var {
        let s = self.shape(x);
        let (outer, size, inner) = s.split_at_axis(axis);
        let out_shape = if keep_dim { s.with_dim(axis, 1) } else { s.without(axis) };
        let mut y = self.alloc(out_shape);
        {
            let xd = self.data(x);
            let yd = y.data_mut();
            for o in 0..outer {
                let yo = &mut yd[o * inner..(o + 1) * inner];
                yo.fill(0.0);
                for k in 0..size {
                    kernels::add_assign(
                        yo,
                        &xd[(o * size + k) * inner..(o * size + k + 1) * inner],
                    );
                }
                yo.iter_mut().for_each(|v| *v *= scale);
            }
        }
        self.record(y, &[x], |_| SumAxisBackward { src: x, outer, size, inner, scale })
    }

    /// A copy of `x` (a new node; gradients pass through).
    ///
    /// # Shapes
    /// `x [*]` → `[*]`.
    pub fn copy(&mut self, x: Var) -> Var {
        let s = self.shape(x);
        let mut y = self.alloc(s);
        y.data_mut().copy_from_slice(self.data(x));
        self.record(y, &[x], |_| CopyBackward { src: x })
    }

    /// Stack equal-shaped values along a new first axis.
    ///
    /// # Shapes
    /// `xs[i] [*]` → `[len(xs), *]`.
    pub fn stack(&mut self, xs: &[Var]) -> Var {
        let s = self.shape(xs[0]);
        let mut d = vec![1usize];
        d.extend_from_slice(s.dims());
        let parts: Vec<Var> = xs.iter().map(|&x| self.reshape(x, Shape::new(&d))).collect();
        self.concat(&parts, 0)
    }
}
