//! Named parameters, their gradients, and initialisers.

use std::collections::HashMap;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::tensor::{Shape, Tensor};

/// Handle of a parameter in a [`ParamStore`] (its registration index).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParamId(pub(crate) u32);

impl ParamId {
    /// The registration index.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// A registry of named parameter tensors (`actor.gru.weight_ih`, ...).
///
/// Names are unique; ids are registration indices, so two stores built by the same code
/// have the same ids. The store is plain data: `Clone` it for a target network, save it
/// with [`crate::checkpoint`].
#[derive(Clone, Debug, Default)]
pub struct ParamStore {
    names: Vec<String>,
    values: Vec<Tensor>,
    trainable: Vec<bool>,
    index: HashMap<String, ParamId>,
}

impl ParamStore {
    /// An empty store.
    pub fn new() -> Self {
        Self::default()
    }

    /// Register a trainable parameter; panics if the name is taken.
    pub fn add(&mut self, name: impl Into<String>, value: Tensor) -> ParamId {
        let name = name.into();
        assert!(!self.index.contains_key(&name), "parameter name {name:?} is already registered");
        let id = ParamId(self.values.len() as u32);
        self.index.insert(name.clone(), id);
        self.names.push(name);
        self.values.push(value);
        self.trainable.push(true);
        id
    }

    /// Number of parameters (tensors).
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True if no parameter is registered.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Total number of scalar elements.
    pub fn num_elements(&self) -> usize {
        self.values.iter().map(Tensor::numel).sum()
    }

    /// The value of a parameter.
    pub fn get(&self, id: ParamId) -> &Tensor {
        &self.values[id.index()]
    }

    /// The value of a parameter, mutable.
    pub fn get_mut(&mut self, id: ParamId) -> &mut Tensor {
        &mut self.values[id.index()]
    }

    /// Replace a parameter's value; panics if the shape changes.
    pub fn set(&mut self, id: ParamId, value: Tensor) {
        let old = &mut self.values[id.index()];
        assert_eq!(
            old.shape(),
            value.shape(),
            "set {:?}: expected shape {:?}, got {:?}",
            self.names[id.index()],
            old.shape(),
            value.shape()
        );
        *old = value;
    }

    /// The name of a parameter.
    pub fn name(&self, id: ParamId) -> &str {
        &self.names[id.index()]
    }

    /// The id registered under `name`.
    pub fn id(&self, name: &str) -> Option<ParamId> {
        self.index.get(name).copied()
    }

    /// All ids in registration order.
    pub fn ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        (0..self.values.len() as u32).map(ParamId)
    }

    /// All ids whose name starts with `prefix` (e.g. `"actor."`), in registration order.
    pub fn ids_with_prefix<'s>(&'s self, prefix: &'s str) -> impl Iterator<Item = ParamId> + 's {
        self.ids().filter(move |&id| self.names[id.index()].starts_with(prefix))
    }

    /// Freeze (`false`) or unfreeze a parameter: frozen ones get no gradient.
    pub fn set_trainable(&mut self, id: ParamId, trainable: bool) {
        self.trainable[id.index()] = trainable;
    }

    /// Whether a parameter receives gradients.
    pub fn is_trainable(&self, id: ParamId) -> bool {
        self.trainable[id.index()]
    }

    /// Copy every value from `other`, which must have the same names and shapes (target networks).
    pub fn copy_values_from(&mut self, other: &ParamStore) {
        assert_eq!(self.names, other.names, "copy_values_from: parameter names differ");
        for (a, b) in self.values.iter_mut().zip(&other.values) {
            assert_eq!(a.shape(), b.shape(), "copy_values_from: shapes differ");
            a.data_mut().copy_from_slice(b.data());
        }
    }

    /// Polyak update `self ← (1 − tau)·self + tau·other`.
    pub fn soft_update_from(&mut self, other: &ParamStore, tau: f32) {
        assert_eq!(self.names, other.names, "soft_update_from: parameter names differ");
        for (a, b) in self.values.iter_mut().zip(&other.values) {
            for (x, &y) in a.data_mut().iter_mut().zip(b.data()) {
                *x += tau * (y - *x);
            }
        }
    }
}

/// Gradients of the parameters of one [`ParamStore`], indexed by [`ParamId`].
///
/// A slot is either untouched (no gradient reached it since the last [`Grads::zero`]) or
/// holds a tensor of the parameter's shape. Buffers are kept across `zero()` calls.
#[derive(Clone, Debug, Default)]
pub struct Grads {
    slots: Vec<Option<Tensor>>,
    touched: Vec<bool>,
}

impl Grads {
    /// Empty gradients (all untouched).
    pub fn new() -> Self {
        Self::default()
    }

    /// Mark every slot untouched, keeping its buffer.
    pub fn zero(&mut self) {
        self.touched.iter_mut().for_each(|t| *t = false);
    }

    /// The gradient of a parameter, if any reached it.
    pub fn get(&self, id: ParamId) -> Option<&Tensor> {
        let i = id.index();
        if i < self.slots.len() && self.touched[i] { self.slots[i].as_ref() } else { None }
    }

    /// The gradient of a parameter, mutable, if any reached it.
    pub fn get_mut(&mut self, id: ParamId) -> Option<&mut Tensor> {
        let i = id.index();
        if i < self.slots.len() && self.touched[i] { self.slots[i].as_mut() } else { None }
    }

    /// Ids of the touched slots, in id order.
    pub fn touched_ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        self.touched.iter().enumerate().filter(|(_, t)| **t).map(|(i, _)| ParamId(i as u32))
    }

    /// The slot for `id` with shape `shape`, and whether it was untouched (its contents are
    /// then unspecified and the caller must overwrite them).
    pub(crate) fn slot(&mut self, id: ParamId, shape: Shape) -> (&mut [f32], bool) {
        let i = id.index();
        if self.slots.len() <= i {
            self.slots.resize(i + 1, None);
            self.touched.resize(i + 1, false);
        }
        let first = !self.touched[i];
        let slot = &mut self.slots[i];
        match slot {
            Some(t) if t.shape() == shape => {}
            _ => *slot = Some(Tensor::zeros(shape)),
        }
        self.touched[i] = true;
        (slot.as_mut().expect("slot was just filled").data_mut(), first)
    }

    /// `self += other`, slot by slot (untouched slots of `other` are skipped).
    pub fn add_assign(&mut self, other: &Grads) {
        for id in other.touched_ids() {
            let g = other.get(id).expect("touched slot holds a tensor");
            let (dst, first) = self.slot(id, g.shape());
            if first {
                dst.copy_from_slice(g.data());
            } else {
                crate::kernels::add_assign(dst, g.data());
            }
        }
    }

    /// Multiply every touched gradient by `s`.
    pub fn scale(&mut self, s: f32) {
        for i in 0..self.slots.len() {
            if self.touched[i]
                && let Some(t) = self.slots[i].as_mut()
            {
                t.data_mut().iter_mut().for_each(|x| *x *= s);
            }
        }
    }

    /// The global L2 norm over the touched gradients (accumulated in `f64`, fixed order).
    pub fn global_norm(&self) -> f32 {
        let mut s = 0.0f64;
        for id in self.touched_ids() {
            for &x in self.get(id).expect("touched").data() {
                s += (x as f64) * (x as f64);
            }
        }
        s.sqrt() as f32
    }

    /// Global grad-norm clipping as `torch.nn.utils.clip_grad_norm_`: if the norm exceeds
    /// `max_norm`, scale all gradients by `max_norm / (norm + 1e-6)`. Returns the norm before
    /// clipping.
    pub fn clip_global_norm(&mut self, max_norm: f32) -> f32 {
        let norm = self.global_norm();
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            self.scale(coef);
        }
        norm
    }
}

// ---------------------------------------------------------------------------------------
// Initialisers
// ---------------------------------------------------------------------------------------

/// A standard normal sample (Box–Muller, deterministic given the RNG).
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// An orthogonal `[rows, cols]` matrix times `gain`, as `torch.nn.init.orthogonal_`: QR of a
/// Gaussian matrix (of the transpose when `rows < cols`), columns signed by `diag(R)`.
pub fn orthogonal(rows: usize, cols: usize, gain: f32, rng: &mut ChaCha8Rng) -> Tensor {
    let (r, c) = if rows < cols { (cols, rows) } else { (rows, cols) };
    // a: [r, c] Gaussian, column-major for Gram–Schmidt on columns.
    let mut q: Vec<Vec<f64>> =
        (0..c).map(|_| (0..r).map(|_| standard_normal(rng)).collect()).collect();
    let mut sign = vec![1.0f64; c];
    for j in 0..c {
        for p in 0..j {
            let d: f64 = (0..r).map(|i| q[p][i] * q[j][i]).sum();
            for i in 0..r {
                q[j][i] -= d * q[p][i];
            }
        }
        // Second pass for numerical orthogonality.
        for p in 0..j {
            let d: f64 = (0..r).map(|i| q[p][i] * q[j][i]).sum();
            for i in 0..r {
                q[j][i] -= d * q[p][i];
            }
        }
        let norm: f64 = q[j].iter().map(|v| v * v).sum::<f64>().sqrt();
        sign[j] = 1.0; // R's diagonal is the positive norm in Gram–Schmidt.
        for v in q[j].iter_mut() {
            *v /= norm.max(1e-300);
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for i in 0..r {
        for j in 0..c {
            let v = (q[j][i] * sign[j]) as f32 * gain;
            if rows < cols {
                out[j * cols + i] = v;
            } else {
                out[i * cols + j] = v;
            }
        }
    }
    Tensor::from_vec([rows, cols], out)
}

/// Uniform in `[-bound, bound)`.
pub fn uniform(shape: impl Into<Shape>, bound: f32, rng: &mut ChaCha8Rng) -> Tensor {
    let shape = shape.into();
    let data = (0..shape.numel()).map(|_| rng.random_range(-bound..bound)).collect();
    Tensor::from_vec(shape, data)
}

/// Standard Gumbel noise `-ln(-ln u)`, `u ∈ (0, 1)`.
pub fn gumbel(shape: impl Into<Shape>, rng: &mut ChaCha8Rng) -> Tensor {
    let shape = shape.into();
    let mut data = Vec::new();
    gumbel_into(shape.numel(), rng, &mut data);
    Tensor::from_vec(shape, data)
}

/// [`gumbel`]'s `n` draws written into `out` (resized to `n`; its capacity is reused, so a
/// warm buffer allocates nothing).
pub fn gumbel_into(n: usize, rng: &mut ChaCha8Rng, out: &mut Vec<f32>) {
    out.clear();
    out.extend((0..n).map(|_| {
        let u: f32 = rng.random::<f32>().clamp(1e-10, 1.0 - 1e-7);
        -(-u.ln()).ln()
    }));
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn orthogonal_rows_or_columns_are_orthonormal() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (r, c) in [(6, 4), (4, 6), (5, 5)] {
            let w = orthogonal(r, c, 2.0, &mut rng);
            // W W^T = 4 I when r <= c, W^T W = 4 I otherwise.
            let (n, m, by_rows) = if r <= c { (r, c, true) } else { (c, r, false) };
            for a in 0..n {
                for b in 0..n {
                    let d: f32 = (0..m)
                        .map(|k| {
                            if by_rows {
                                w.data()[a * c + k] * w.data()[b * c + k]
                            } else {
                                w.data()[k * c + a] * w.data()[k * c + b]
                            }
                        })
                        .sum();
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((d - want).abs() < 1e-4, "{r}x{c}: ({a},{b}) = {d}");
                }
            }
        }
    }

    #[test]
    fn grads_accumulate_and_clip() {
        let mut g = Grads::new();
        let id = ParamId(1);
        let (s, first) = g.slot(id, Shape::new(&[2]));
        assert!(first);
        s.copy_from_slice(&[3.0, 4.0]);
        assert!(g.get(ParamId(0)).is_none());
        assert!((g.global_norm() - 5.0).abs() < 1e-6);
        let n = g.clip_global_norm(1.0);
        assert!((n - 5.0).abs() < 1e-6);
        assert!((g.global_norm() - 1.0).abs() < 1e-5);
        g.zero();
        assert!(g.get(id).is_none());
        // Over several parameters the norm is global and the scale common; below the limit
        // nothing changes (torch's clip_grad_norm_ with `max / (norm + 1e-6)`, clamped to 1).
        let mut g = Grads::new();
        g.slot(ParamId(0), Shape::new(&[2])).0.copy_from_slice(&[1.0, 2.0]);
        g.slot(ParamId(3), Shape::new(&[1])).0.copy_from_slice(&[2.0]);
        assert_eq!(g.clip_global_norm(10.0), 3.0);
        assert_eq!(g.get(ParamId(0)).unwrap().data(), &[1.0, 2.0]);
        assert_eq!(g.clip_global_norm(1.5), 3.0);
        let coef = 1.5 / (3.0 + 1e-6);
        assert_eq!(g.get(ParamId(0)).unwrap().data(), &[coef, 2.0 * coef]);
        assert_eq!(g.get(ParamId(3)).unwrap().data(), &[2.0 * coef]);
    }

    #[test]
    #[should_panic(expected = "already registered")]
    fn duplicate_names_panic() {
        let mut s = ParamStore::new();
        s.add("a", Tensor::zeros([1]));
        s.add("a", Tensor::zeros([1]));
    }

    #[test]
    fn soft_update_moves_tau_of_the_way_towards_the_other_store() {
        let mut a = ParamStore::new();
        let w = a.add("w", Tensor::from_vec([2], vec![0.0, 4.0]));
        let mut b = ParamStore::new();
        let wb = b.add("w", Tensor::from_vec([2], vec![1.0, 0.0]));
        a.soft_update_from(&b, 0.25);
        // (1 − 0.25)·0 + 0.25·1 = 0.25 and (1 − 0.25)·4 + 0.25·0 = 3 (exact in f32).
        assert_eq!(a.get(w).data(), &[0.25, 3.0]);
        assert_eq!(b.get(wb).data(), &[1.0, 0.0], "the source is left as it was");
    }
}
