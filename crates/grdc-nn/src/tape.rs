//! The define-by-run tape: values, recorded ops, and the reverse sweep.

use std::collections::{BTreeMap, HashMap};

use crate::params::{Grads, ParamId, ParamStore};
use crate::tensor::{Shape, Tensor};

/// A handle to a value recorded on a [`Tape`] (cheap to copy; only valid on its tape).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Var(pub(crate) u32);

impl Var {
    pub(crate) fn idx(self) -> usize {
        self.0 as usize
    }
}

/// A pool of `f32` buffers, reused across tapes so that a training loop allocates no tensor
/// data after its first iteration (a recorded op's backward is still one small box, and an
/// update's per-minibatch lists are built anew: docs/engine.md).
///
/// Buffers are pooled by power-of-two capacity class: a request for `n` elements takes any
/// buffer of the class `n.next_power_of_two()` (capacity ≥ that class) or, failing that, of
/// one of the next three classes, so sizes that vary from step to step — edge lists of a
/// changing visibility graph — reuse the same buffers.
///
/// It also keeps the node, op and parameter lists of the last tape (emptied, capacity
/// kept), so a new tape on a warm arena allocates nothing for its bookkeeping either.
#[derive(Default)]
pub struct Arena {
    free: HashMap<usize, Vec<Vec<f32>>>,
    /// Buffers handed out per capacity class since the last [`Arena::end_cycle`].
    served: HashMap<usize, usize>,
    /// The most buffers of a class handed out in one cycle: what the pool keeps.
    keep: HashMap<usize, usize>,
    nodes: Vec<Node>,
    ops: Vec<(u32, Box<dyn Backward>)>,
    param_vars: Vec<Option<Var>>,
}

impl std::fmt::Debug for Arena {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Arena").field("pooled", &self.pooled()).finish()
    }
}

impl Arena {
    /// An empty arena.
    pub fn new() -> Self {
        Self::default()
    }

    /// A buffer of length `n` whose contents are unspecified.
    pub fn take(&mut self, n: usize) -> Vec<f32> {
        self.take_with_capacity(n, 0)
    }

    /// [`Arena::take`] from the class of `max(n, capacity)`: a caller whose sizes vary up to a
    /// known bound asks for the bound's class every time.
    pub fn take_with_capacity(&mut self, n: usize, capacity: usize) -> Vec<f32> {
        if n == 0 && capacity == 0 {
            return Vec::new();
        }
        let class = n.max(capacity).next_power_of_two();
        // The request's class, else a buffer of one of the next three (at most 8× larger).
        let pooled = (0..4).find_map(|i| self.free.get_mut(&(class << i)).and_then(Vec::pop));
        let mut v = pooled.unwrap_or_else(|| Vec::with_capacity(class));
        *self.served.entry(class_of(v.capacity())).or_default() += 1;
        if v.len() >= n {
            v.truncate(n);
        } else {
            v.resize(n, 0.0);
        }
        v
    }

    /// A buffer of length `n` filled with zeros.
    pub fn take_zeroed(&mut self, n: usize) -> Vec<f32> {
        let mut v = self.take(n);
        v.fill(0.0);
        v
    }

    /// Give a buffer back.
    pub fn give(&mut self, v: Vec<f32>) {
        let cap = v.capacity();
        if cap > 0 {
            self.free.entry(class_of(cap)).or_default().push(v);
        }
    }

    /// End of one use of the arena (a tape's life, see [`Tape::into_arena`]): every class keeps
    /// at most as many buffers as were ever handed out from it in one cycle, and the rest are
    /// freed. Buffers that entered from outside (tensors adopted by a tape) would otherwise
    /// pile up cycle after cycle; the steady state still takes every buffer from the pool.
    pub fn end_cycle(&mut self) {
        for (&class, &n) in &self.served {
            let k = self.keep.entry(class).or_default();
            *k = (*k).max(n);
        }
        self.served.clear();
        for (class, pool) in &mut self.free {
            let keep = self.keep.get(class).copied().unwrap_or(0);
            pool.truncate(keep);
        }
    }

    /// Number of pooled buffers.
    pub fn pooled(&self) -> usize {
        self.free.values().map(Vec::len).sum()
    }
}

/// Capacity class of a buffer: the largest power of two not above its capacity.
fn class_of(cap: usize) -> usize {
    1usize << (usize::BITS - 1 - cap.leading_zeros())
}

/// The hand-written backward of a recorded op.
///
/// `g` is the gradient of the loss w.r.t. the op's output (same number of elements);
/// the op adds its inputs' gradients through `sink`.
pub trait Backward: Send + Sync {
    /// Propagate `g` to the inputs.
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>);
}

pub(crate) enum Value {
    Buf(Tensor),
    Param(ParamId),
    View { root: u32, offset: usize, shape: Shape },
}

#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// A value with no gradient (constants, inference, hidden saved buffers).
    Const,
    /// An input whose gradient the caller asked for.
    Input,
    /// A parameter leaf.
    Param(ParamId),
    /// The output of a recorded op.
    Op,
}

pub(crate) struct Node {
    pub(crate) value: Value,
    pub(crate) kind: Kind,
    pub(crate) needs_grad: bool,
}

/// Read access to the values of a tape (what a [`Backward`] sees).
pub struct Values<'t> {
    pub(crate) nodes: &'t [Node],
    pub(crate) store: &'t ParamStore,
}

impl<'t> Values<'t> {
    /// The data of `v`.
    pub fn data(&self, v: Var) -> &'t [f32] {
        match &self.nodes[v.idx()].value {
            Value::Buf(t) => t.data(),
            Value::Param(id) => self.store.get(*id).data(),
            Value::View { root, offset, shape } => {
                &self.data(Var(*root))[*offset..*offset + shape.numel()]
            }
        }
    }

    /// The shape of `v`.
    pub fn shape(&self, v: Var) -> Shape {
        match &self.nodes[v.idx()].value {
            Value::Buf(t) => t.shape(),
            Value::Param(id) => self.store.get(*id).shape(),
            Value::View { shape, .. } => *shape,
        }
    }

    /// Whether `v` wants a gradient.
    pub fn needs_grad(&self, v: Var) -> bool {
        self.nodes[v.idx()].needs_grad
    }
}

/// Write access to gradient slots during the reverse sweep.
pub struct GradSink<'t> {
    pub(crate) node_grads: &'t mut [Option<Vec<f32>>],
    pub(crate) grads: &'t mut Grads,
    pub(crate) arena: &'t mut Arena,
    pub(crate) nodes: &'t [Node],
    pub(crate) store: &'t ParamStore,
}

impl GradSink<'_> {
    /// The gradient slot of `v` and whether it is fresh: when `first` the contents are
    /// unspecified and the caller must overwrite every element; otherwise it must add.
    /// Returns `None` if `v` needs no gradient.
    pub fn slot(&mut self, v: Var) -> Option<(&mut [f32], bool)> {
        let node = &self.nodes[v.idx()];
        if !node.needs_grad {
            return None;
        }
        match (&node.kind, &node.value) {
            (Kind::Param(id), _) => Some(self.grads.slot(*id, self.store.get(*id).shape())),
            _ => {
                let n = Values { nodes: self.nodes, store: self.store }.shape(v).numel();
                let slot = &mut self.node_grads[v.idx()];
                let first = slot.is_none();
                if first {
                    *slot = Some(self.arena.take(n));
                }
                Some((slot.as_mut().expect("filled").as_mut_slice(), first))
            }
        }
    }

    /// A buffer for the whole gradient of `v` if `v` is a non-parameter node that needs a
    /// gradient and has none yet: the caller fills every element and hands it back with
    /// [`GradSink::put_fresh`]. Saves a copy for ops that build a gradient in place.
    pub(crate) fn take_fresh(&mut self, v: Var) -> Option<Vec<f32>> {
        let node = &self.nodes[v.idx()];
        if !node.needs_grad
            || matches!(node.kind, Kind::Param(_))
            || self.node_grads[v.idx()].is_some()
        {
            return None;
        }
        let n = Values { nodes: self.nodes, store: self.store }.shape(v).numel();
        Some(self.arena.take(n))
    }

    /// Install the gradient built in a buffer from [`GradSink::take_fresh`].
    pub(crate) fn put_fresh(&mut self, v: Var, g: Vec<f32>) {
        debug_assert!(self.node_grads[v.idx()].is_none());
        self.node_grads[v.idx()] = Some(g);
    }

    /// The gradient slot of `v`, zero-filled when fresh (for ops that write part of it).
    pub fn slot_zeroed(&mut self, v: Var) -> Option<&mut [f32]> {
        let (s, first) = self.slot(v)?;
        if first {
            s.fill(0.0);
        }
        Some(s)
    }

    /// Write (`first`) or add `src` into the slot of `v`.
    pub fn accumulate(&mut self, v: Var, src: &[f32]) {
        if let Some((dst, first)) = self.slot(v) {
            if first {
                dst.copy_from_slice(src);
            } else {
                crate::kernels::add_assign(dst, src);
            }
        }
    }

    /// A scratch buffer of length `n` (unspecified contents); give it back with [`GradSink::give`].
    pub fn scratch(&mut self, n: usize) -> Vec<f32> {
        self.arena.take(n)
    }

    /// Return a scratch buffer.
    pub fn give(&mut self, v: Vec<f32>) {
        self.arena.give(v)
    }
}

/// Write `f(i)` (when `first`) or add it to `dst[i]` for every `i`.
#[inline(always)]
pub(crate) fn put(dst: &mut [f32], first: bool, f: impl Fn(usize) -> f32) {
    if first {
        for (i, d) in dst.iter_mut().enumerate() {
            *d = f(i);
        }
    } else {
        for (i, d) in dst.iter_mut().enumerate() {
            *d += f(i);
        }
    }
}

/// Whether a tape records ops for a backward pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Record ops; [`Tape::backward`] is available.
    Train,
    /// Record nothing: values only (rollouts, evaluation).
    Inference,
}

/// A define-by-run tape over the parameters of one [`ParamStore`].
///
/// Every op is a method returning a [`Var`]; in [`Mode::Train`] each op whose inputs need
/// a gradient records its [`Backward`]. Buffers come from an [`Arena`] that can be moved
/// from tape to tape ([`Tape::with_arena`], [`Tape::into_arena`]).
pub struct Tape<'s> {
    pub(crate) store: &'s ParamStore,
    pub(crate) nodes: Vec<Node>,
    pub(crate) ops: Vec<(u32, Box<dyn Backward>)>,
    pub(crate) arena: Arena,
    pub(crate) mode: Mode,
    param_vars: Vec<Option<Var>>,
    /// Gradients of inputs (`input_with_grad`), in node order (their buffers go back to the
    /// arena in that order, the same in every process).
    input_grads: BTreeMap<u32, Vec<f32>>,
}

impl<'s> Tape<'s> {
    /// A recording tape with a fresh arena.
    pub fn new(store: &'s ParamStore) -> Self {
        Self::with_arena(store, Arena::new(), Mode::Train)
    }

    /// A tape that records nothing (no gradients, no saved buffers).
    pub fn inference(store: &'s ParamStore) -> Self {
        Self::with_arena(store, Arena::new(), Mode::Inference)
    }

    /// A tape reusing the buffers of `arena`.
    pub fn with_arena(store: &'s ParamStore, mut arena: Arena, mode: Mode) -> Self {
        let mut nodes = std::mem::take(&mut arena.nodes);
        let mut ops = std::mem::take(&mut arena.ops);
        let mut param_vars = std::mem::take(&mut arena.param_vars);
        nodes.clear();
        ops.clear();
        param_vars.clear();
        nodes.reserve(256);
        ops.reserve(128);
        Self { store, nodes, ops, arena, mode, param_vars, input_grads: BTreeMap::new() }
    }

    /// Consume the tape, returning all its buffers to the arena.
    pub fn into_arena(mut self) -> Arena {
        self.release();
        self.arena.end_cycle();
        let mut arena = std::mem::take(&mut self.arena);
        arena.nodes = std::mem::take(&mut self.nodes);
        arena.ops = std::mem::take(&mut self.ops);
        arena.param_vars = std::mem::take(&mut self.param_vars);
        arena
    }

    fn release(&mut self) {
        for node in self.nodes.drain(..) {
            if let Value::Buf(t) = node.value {
                self.arena.give(t.into_vec());
            }
        }
        for g in std::mem::take(&mut self.input_grads).into_values() {
            self.arena.give(g);
        }
        self.ops.clear();
        self.param_vars.clear();
    }

    /// The parameter store this tape reads.
    pub fn store(&self) -> &'s ParamStore {
        self.store
    }

    /// The recording mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether ops are being recorded.
    pub fn is_recording(&self) -> bool {
        self.mode == Mode::Train
    }

    /// Number of nodes (values) on the tape.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// True if nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    // ----- leaves -------------------------------------------------------------------------

    /// A constant input (no gradient), copied into an arena buffer.
    pub fn constant(&mut self, t: &Tensor) -> Var {
        self.constant_slice(t.shape(), t.data())
    }

    /// A constant input from a shape and a slice.
    pub fn constant_slice(&mut self, shape: impl Into<Shape>, data: &[f32]) -> Var {
        let shape = shape.into();
        assert_eq!(
            shape.numel(),
            data.len(),
            "constant: shape {shape:?} needs {} elements, got {}",
            shape.numel(),
            data.len()
        );
        let mut buf = self.arena.take(data.len());
        buf.copy_from_slice(data);
        self.push_node(Value::Buf(Tensor::from_parts(shape, buf)), Kind::Const, false)
    }

    /// A constant input taking ownership of a tensor.
    pub fn constant_owned(&mut self, t: Tensor) -> Var {
        self.push_node(Value::Buf(t), Kind::Const, false)
    }

    /// A constant `[..]` slab of `t` along `axis`: elements `start..start+len` of that axis.
    pub fn constant_narrow(&mut self, t: &Tensor, axis: usize, start: usize, len: usize) -> Var {
        let shape = t.shape();
        let (outer, size, inner) = shape.split_at_axis(axis);
        assert!(start + len <= size, "narrow: {start}+{len} exceeds axis {axis} of {shape:?}");
        let mut buf = self.arena.take(outer * len * inner);
        for o in 0..outer {
            let src = &t.data()[(o * size + start) * inner..(o * size + start + len) * inner];
            buf[o * len * inner..(o + 1) * len * inner].copy_from_slice(src);
        }
        self.push_node(
            Value::Buf(Tensor::from_parts(shape.with_dim(axis, len), buf)),
            Kind::Const,
            false,
        )
    }

    /// An input whose gradient is wanted: read it with [`Tape::grad`] after `backward`.
    pub fn input_with_grad(&mut self, t: &Tensor) -> Var {
        let mut buf = self.arena.take(t.numel());
        buf.copy_from_slice(t.data());
        let rec = self.is_recording();
        self.push_node(
            Value::Buf(Tensor::from_parts(t.shape(), buf)),
            if rec { Kind::Input } else { Kind::Const },
            rec,
        )
    }

    /// The parameter `id` (one node per parameter per tape; not copied).
    pub fn param(&mut self, id: ParamId) -> Var {
        let i = id.index();
        assert!(i < self.store.len(), "parameter id {i} is not in this store");
        if self.param_vars.len() <= i {
            self.param_vars.resize(self.store.len(), None);
        }
        if let Some(v) = self.param_vars[i] {
            return v;
        }
        let needs = self.is_recording() && self.store.is_trainable(id);
        let v = self.push_node(Value::Param(id), Kind::Param(id), needs);
        self.param_vars[i] = Some(v);
        v
    }

    // ----- reading values -----------------------------------------------------------------

    /// Read access to the values.
    pub fn values(&self) -> Values<'_> {
        Values { nodes: &self.nodes, store: self.store }
    }

    /// The data of `v`.
    pub fn data(&self, v: Var) -> &[f32] {
        self.values().data(v)
    }

    /// The shape of `v`.
    pub fn shape(&self, v: Var) -> Shape {
        self.values().shape(v)
    }

    /// A copy of the value of `v`.
    pub fn to_tensor(&self, v: Var) -> Tensor {
        Tensor::from_slice(self.shape(v), self.data(v))
    }

    /// The single element of a one-element value.
    pub fn item(&self, v: Var) -> f32 {
        let d = self.data(v);
        assert_eq!(d.len(), 1, "item() on a value of shape {:?}", self.shape(v));
        d[0]
    }

    /// Whether `v` needs a gradient.
    pub fn needs_grad(&self, v: Var) -> bool {
        self.nodes[v.idx()].needs_grad
    }

    /// The gradient of an [`Tape::input_with_grad`] input after [`Tape::backward`].
    pub fn grad(&self, v: Var) -> Option<Tensor> {
        self.input_grads.get(&v.0).map(|g| Tensor::from_slice(self.shape(v), g))
    }

    // ----- recording (for op implementations) ---------------------------------------------

    pub(crate) fn push_node(&mut self, value: Value, kind: Kind, needs_grad: bool) -> Var {
        let v = Var(self.nodes.len() as u32);
        self.nodes.push(Node { value, kind, needs_grad });
        v
    }

    /// A buffer of `shape.numel()` elements with unspecified contents.
    pub fn alloc(&mut self, shape: Shape) -> Tensor {
        Tensor::from_parts(shape, self.arena.take(shape.numel()))
    }

    /// [`Tape::alloc`] from the pool class of `max(numel, capacity)`
    /// ([`Arena::take_with_capacity`]).
    pub fn alloc_with_capacity(&mut self, shape: Shape, capacity: usize) -> Tensor {
        Tensor::from_parts(shape, self.arena.take_with_capacity(shape.numel(), capacity))
    }

    /// Whether any of `inputs` needs a gradient (and the tape records).
    pub fn any_needs_grad(&self, inputs: &[Var]) -> bool {
        self.is_recording() && inputs.iter().any(|v| self.nodes[v.idx()].needs_grad)
    }

    /// Record `out` as the output of an op over `inputs`; `backward` is built only if some
    /// input needs a gradient.
    /// The closure receives the output's `Var`.
    pub fn record<B: Backward + 'static>(
        &mut self,
        out: Tensor,
        inputs: &[Var],
        backward: impl FnOnce(Var) -> B,
    ) -> Var {
        if self.any_needs_grad(inputs) {
            let v = self.push_node(Value::Buf(out), Kind::Op, true);
            self.ops.push((v.0, Box::new(backward(v))));
            v
        } else {
            self.push_node(Value::Buf(out), Kind::Const, false)
        }
    }

    /// Keep a buffer on the tape for a backward (no gradient flows to it).
    pub fn save(&mut self, t: Tensor) -> Var {
        self.push_node(Value::Buf(t), Kind::Const, false)
    }

    /// A zero-copy view of the contiguous elements `offset..offset+shape.numel()` of `src`.
    pub(crate) fn view(&mut self, src: Var, offset: usize, shape: Shape) -> Var {
        let n = self.shape(src).numel();
        assert!(
            offset + shape.numel() <= n,
            "view of {shape:?} at {offset} exceeds {n} elements of {:?}",
            self.shape(src)
        );
        let (root, base) = match &self.nodes[src.idx()].value {
            Value::View { root, offset, .. } => (*root, *offset),
            _ => (src.0, 0),
        };
        let needs = self.nodes[src.idx()].needs_grad && self.is_recording();
        let v = self.push_node(Value::View { root, offset: base + offset, shape }, Kind::Op, needs);
        if needs {
            self.ops.push((v.0, Box::new(ViewBackward { src, offset })));
        } else {
            self.nodes[v.idx()].kind = Kind::Const;
        }
        v
    }

    // ----- backward -----------------------------------------------------------------------

    /// Reverse sweep from the scalar `loss`, seeding its gradient with `seed` (1.0 for a
    /// plain loss), adding parameter gradients into `grads`.
    pub fn backward(&mut self, loss: Var, seed: f32, grads: &mut Grads) {
        assert!(self.is_recording(), "backward on an inference tape");
        let n = self.shape(loss).numel();
        assert_eq!(n, 1, "backward: the loss must have one element, got {:?}", self.shape(loss));
        let mut seed_buf = self.arena.take(1);
        seed_buf[0] = seed;
        self.backward_from(loss, seed_buf, grads);
    }

    /// Reverse sweep from `out` with an explicit output gradient.
    pub fn backward_with(&mut self, out: Var, grad: &Tensor, grads: &mut Grads) {
        assert!(self.is_recording(), "backward on an inference tape");
        assert_eq!(
            self.shape(out).numel(),
            grad.numel(),
            "backward_with: output {:?} vs gradient {:?}",
            self.shape(out),
            grad.shape()
        );
        let mut g = self.arena.take(grad.numel());
        g.copy_from_slice(grad.data());
        self.backward_from(out, g, grads);
    }

    fn backward_from(&mut self, out: Var, seed: Vec<f32>, grads: &mut Grads) {
        if !self.nodes[out.idx()].needs_grad {
            self.arena.give(seed);
            return;
        }
        let mut node_grads: Vec<Option<Vec<f32>>> = Vec::new();
        node_grads.resize_with(self.nodes.len(), || None);
        // Seed: a parameter output goes straight to `grads`.
        {
            let mut sink = GradSink {
                node_grads: &mut node_grads,
                grads,
                arena: &mut self.arena,
                nodes: &self.nodes,
                store: self.store,
            };
            sink.accumulate(out, &seed);
        }
        self.arena.give(seed);
        let ops = std::mem::take(&mut self.ops);
        for (idx, op) in ops.iter().rev() {
            let i = *idx as usize;
            if i > out.idx() {
                continue;
            }
            let Some(g) = node_grads[i].take() else { continue };
            {
                let vals = Values { nodes: &self.nodes, store: self.store };
                let mut sink = GradSink {
                    node_grads: &mut node_grads,
                    grads,
                    arena: &mut self.arena,
                    nodes: &self.nodes,
                    store: self.store,
                };
                op.backward(&g, &vals, &mut sink);
            }
            self.arena.give(g);
        }
        self.ops = ops;
        for (i, g) in node_grads.into_iter().enumerate() {
            if let Some(g) = g {
                if self.nodes[i].kind == Kind::Input {
                    if let Some(old) = self.input_grads.get_mut(&(i as u32)) {
                        crate::kernels::add_assign(old, &g);
                        self.arena.give(g);
                    } else {
                        self.input_grads.insert(i as u32, g);
                    }
                } else {
                    self.arena.give(g);
                }
            }
        }
    }
}

struct ViewBackward {
    src: Var,
    offset: usize,
}

impl Backward for ViewBackward {
    fn backward(&self, g: &[f32], _vals: &Values<'_>, sink: &mut GradSink<'_>) {
        if let Some(dst) = sink.slot_zeroed(self.src) {
            crate::kernels::add_assign(&mut dst[self.offset..self.offset + g.len()], g);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One cycle: a pooled buffer, an op result, and a tensor adopted from outside.
    fn cycle(store: &ParamStore, arena: Arena) -> Arena {
        let mut tape = Tape::with_arena(store, arena, Mode::Train);
        let a = tape.constant_slice([64], &[1.0; 64]);
        let b = tape.constant_owned(Tensor::from_vec([64], vec![2.0; 64]));
        let c = tape.mul(a, b);
        let s = tape.sum(c);
        assert_eq!(tape.item(s), 128.0);
        tape.into_arena()
    }

    #[test]
    fn adopted_buffers_do_not_pile_up_in_the_arena() {
        let store = ParamStore::new();
        let mut arena = cycle(&store, Arena::new());
        let after_first = arena.pooled();
        for _ in 0..100 {
            arena = cycle(&store, arena);
        }
        // Without the per-cycle trim every cycle adds the adopted tensor's buffer.
        assert!(arena.pooled() <= after_first + 1, "{} vs {after_first}", arena.pooled());
        assert!(after_first > 0, "the pool keeps what a cycle uses");
    }
}
