//! Additive-attention features of every ordered pair of agents in a group, in one pass.
//!
//! ```text
//! (P1) p_(g,i,j) = tanh(q_(g,i) + k_(g,j))                    forward, row (g·N + i)·N + j
//! (P2) ∂L/∂q_(g,i) = Σ_j δ_(g,i,j),  ∂L/∂k_(g,j) = Σ_i δ_(g,i,j),
//!      δ = ∂L/∂p ⊙ (1 − p²)
//! ```
//! The same values as gathering `q` by receiver and `k` by sender
//! ([`Tape::index_select`]), adding and applying [`Tape::tanh`], bit for bit (the sums of
//! (P2) run over the pairs in the same row-major order), without the two gathered
//! `[G·N·N, D]` copies, the sum and their backward passes.

use crate::kernels::{self, simd_fn, tanh_approx};
use crate::tape::{Backward, GradSink, Tape, Values, Var};
use crate::tensor::Shape;

simd_fn! {
    /// (P1) for one receiver: `y_j = tanh(q + k_j)` for the `n` rows of `k [n, d]`.
    fn pair_tanh_row(q: &[f32], k: &[f32], d: usize, y: &mut [f32]) {
        for (yj, kj) in y.chunks_exact_mut(d).zip(k.chunks_exact(d)) {
            for ((y, &a), &b) in yj.iter_mut().zip(q).zip(kj) { *y = tanh_approx(a + b); }
        }
    }
}

simd_fn! {
    /// `δ = g ⊙ (1 − y²)`, the derivative of (P1)'s `tanh`.
    fn tanh_delta(g: &[f32], y: &[f32], out: &mut [f32]) {
        for ((o, &g), &y) in out.iter_mut().zip(g).zip(y) { *o = g * (1.0 - y * y); }
    }
}

struct PairTanhBackward {
    q: Var,
    k: Var,
    y: Var,
    n: usize,
    d: usize,
}

impl Backward for PairTanhBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (n, d) = (self.n, self.d);
        let y = vals.data(self.y);
        let mut delta = sink.scratch(g.len());
        tanh_delta(g, y, &mut delta);
        // (P2): pair row p = (g·N + i)·N + j adds into receiver row p / N and sender row
        // (p / N² )·N + p mod N, in the order of p.
        if let Some(dq) = sink.slot_zeroed(self.q) {
            for (p, row) in delta.chunks_exact(d).enumerate() {
                let i = p / n;
                kernels::add_assign(&mut dq[i * d..(i + 1) * d], row);
            }
        }
        if let Some(dk) = sink.slot_zeroed(self.k) {
            for (p, row) in delta.chunks_exact(d).enumerate() {
                let j = (p / (n * n)) * n + p % n;
                kernels::add_assign(&mut dk[j * d..(j + 1) * d], row);
            }
        }
        sink.give(delta);
    }
}

impl Tape<'_> {
    /// (P1): `tanh(q_i + k_j)` for every ordered pair `(i, j)` of the `n` agents of each
    /// group (`i = j` included); gradients (P2) to both inputs.
    ///
    /// # Shapes
    /// `q [G·N, D]`, `k [G·N, D]` → `[G·N·N, D]`, row `(g·N + i)·N + j`.
    pub fn pair_tanh(&mut self, q: Var, k: Var, n: usize) -> Var {
        let (sq, sk) = (self.shape(q), self.shape(k));
        assert_eq!(sq, sk, "pair_tanh: q {sq:?} vs k {sk:?}");
        assert_eq!(sq.rank(), 2, "pair_tanh: q must be [G·N, D], got {sq:?}");
        let (rows, d) = (sq.dim(0), sq.dim(1));
        assert!(n > 0 && rows % n == 0, "pair_tanh: {rows} rows are not groups of {n}");
        let mut y = self.alloc(Shape::new(&[rows * n, d]));
        {
            let (qd, kd) = (self.data(q), self.data(k));
            let yd = y.data_mut();
            for r in 0..rows {
                let team = r / n;
                pair_tanh_row(
                    &qd[r * d..(r + 1) * d],
                    &kd[team * n * d..(team + 1) * n * d],
                    d,
                    &mut yd[r * n * d..(r + 1) * n * d],
                );
            }
        }
        self.record(y, &[q, k], |y| PairTanhBackward { q, k, y, n, d })
    }
}

#[cfg(test)]
mod tests {
    use crate::{Grads, ParamStore, Tape, Tensor};

    /// Values and gradients of (P1) through `pair` and through gathers, a sum and `tanh`.
    fn both_ways(q: &Tensor, k: &Tensor, n: usize) -> [(Vec<f32>, Vec<f32>, Vec<f32>); 2] {
        let store = ParamStore::new();
        let rows = q.shape().dim(0);
        let receivers: Vec<u32> = (0..rows * n).map(|p| (p / n) as u32).collect();
        let senders: Vec<u32> = (0..rows * n).map(|p| ((p / (n * n)) * n + p % n) as u32).collect();
        [true, false].map(|fused| {
            let mut tape = Tape::new(&store);
            let (qv, kv) = (tape.input_with_grad(q), tape.input_with_grad(k));
            let y = if fused {
                tape.pair_tanh(qv, kv, n)
            } else {
                let a = tape.index_select(qv, &receivers);
                let b = tape.index_select(kv, &senders);
                let s = tape.add(a, b);
                tape.tanh(s)
            };
            let probe: Vec<f32> =
                (0..tape.shape(y).numel()).map(|i| ((i * 37 % 11) as f32 - 5.0) / 3.0).collect();
            let p = tape.constant_slice(tape.shape(y), &probe);
            let prod = tape.mul(y, p);
            let loss = tape.sum(prod);
            let values = tape.data(y).to_vec();
            tape.backward(loss, 1.0, &mut Grads::new());
            let dq = tape.grad(qv).expect("q has a gradient").data().to_vec();
            let dk = tape.grad(kv).expect("k has a gradient").data().to_vec();
            (values, dq, dk)
        })
    }

    fn ramp(dims: &[usize], a: f32, b: f32) -> Tensor {
        let n: usize = dims.iter().product();
        Tensor::from_vec(dims, (0..n).map(|i| (a * i as f32 + b).sin() * 1.5).collect())
    }

    #[test]
    fn pair_tanh_equals_gathers_sum_and_tanh_bit_for_bit() {
        for (groups, n, d) in [(1, 1, 3), (2, 3, 5), (3, 4, 17)] {
            let q = ramp(&[groups * n, d], 0.7, 0.1);
            let k = ramp(&[groups * n, d], 1.3, -0.4);
            let [fused, gathered] = both_ways(&q, &k, n);
            assert_eq!(fused, gathered, "G {groups}, N {n}, D {d}");
        }
    }

    #[test]
    fn pair_tanh_rows_are_receiver_major() {
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let q = tape.constant_slice([4, 1], &[0.1, 0.2, 0.3, 0.4]);
        let k = tape.constant_slice([4, 1], &[1.0, 2.0, 3.0, 4.0]);
        let y = tape.pair_tanh(q, k, 2);
        let expect = [1.1f32, 2.1, 1.2, 2.2, 3.3, 4.3, 3.4, 4.4].map(|v| v.tanh());
        for (got, want) in tape.data(y).iter().zip(expect) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
    }
}
