//! Layers: parameter ids registered under PyTorch-style names, plus a `forward` on a tape.

use rand_chacha::ChaCha8Rng;

use crate::ops::Activation;
use crate::params::{ParamId, ParamStore, orthogonal};
use crate::tape::{Tape, Var};
use crate::tensor::{Shape, Tensor};

/// `y = x Wᵀ + b` (PyTorch `nn.Linear`), MAPPO's init: orthogonal weight with `gain`, zero bias.
///
/// Parameters: `{name}.weight [out, in]`, `{name}.bias [out]`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `[out, in]`.
    pub weight: ParamId,
    /// `[out]`, if any.
    pub bias: Option<ParamId>,
    /// Input features.
    pub in_features: usize,
    /// Output features.
    pub out_features: usize,
}

impl Linear {
    /// Register `{name}.weight` (orthogonal × `gain`) and `{name}.bias` (zeros).
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        inp: usize,
        out: usize,
        gain: f32,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        Self::with_bias(store, name, inp, out, gain, true, rng)
    }

    /// As [`Linear::new`], with or without a bias.
    pub fn with_bias(
        store: &mut ParamStore,
        name: &str,
        inp: usize,
        out: usize,
        gain: f32,
        bias: bool,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let weight = store.add(format!("{name}.weight"), orthogonal(out, inp, gain, rng));
        let bias = bias.then(|| store.add(format!("{name}.bias"), Tensor::zeros([out])));
        Self { weight, bias, in_features: inp, out_features: out }
    }

    /// `x Wᵀ + b`.
    ///
    /// # Shapes
    /// `x [*, in]` → `[*, out]`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        self.forward_act(tape, x, Activation::Identity)
    }

    /// `act(x Wᵀ + b)` with the activation fused into the op.
    ///
    /// # Shapes
    /// `x [*, in]` → `[*, out]`.
    pub fn forward_act(&self, tape: &mut Tape<'_>, x: Var, act: Activation) -> Var {
        let w = tape.param(self.weight);
        let b = self.bias.map(|b| tape.param(b));
        tape.linear_act(x, w, b, act)
    }
}

/// Layer normalisation over the last axis (eps 1e-5, affine: `{name}.weight` = 1, `{name}.bias` = 0).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    /// `γ [C]`.
    pub weight: ParamId,
    /// `β [C]`.
    pub bias: ParamId,
    /// Added to the variance.
    pub eps: f32,
}

impl LayerNorm {
    /// Register `{name}.weight` (ones) and `{name}.bias` (zeros) of size `c`.
    pub fn new(store: &mut ParamStore, name: &str, c: usize) -> Self {
        let weight = store.add(format!("{name}.weight"), Tensor::full([c], 1.0));
        let bias = store.add(format!("{name}.bias"), Tensor::zeros([c]));
        Self { weight, bias, eps: 1e-5 }
    }

    /// LayerNorm over the last axis with the learned gain and bias, eq. (1) of
    /// [`Tape::layer_norm`].
    ///
    /// # Shapes
    /// `x [*, C]` → `[*, C]`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        let g = tape.param(self.weight);
        let b = tape.param(self.bias);
        tape.layer_norm(x, Some(g), Some(b), self.eps)
    }
}

/// A GRU layer with PyTorch's gate equations (see [`crate::ops::recurrent`]).
///
/// Parameters: `{name}.weight_ih [3H, in]`, `{name}.weight_hh [3H, H]`, `{name}.bias_ih [3H]`,
/// `{name}.bias_hh [3H]` (rows ordered `[r; z; n]`). Init as MAPPO: orthogonal weights, zero biases.
#[derive(Clone, Debug)]
pub struct Gru {
    /// `W_ih [3H, in]`.
    pub weight_ih: ParamId,
    /// `W_hh [3H, H]`.
    pub weight_hh: ParamId,
    /// `b_ih [3H]`.
    pub bias_ih: ParamId,
    /// `b_hh [3H]`.
    pub bias_hh: ParamId,
    /// Input size.
    pub input: usize,
    /// Hidden size `H`.
    pub hidden: usize,
}

impl Gru {
    /// Register the four parameters under `name`.
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        input: usize,
        hidden: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let weight_ih =
            store.add(format!("{name}.weight_ih"), orthogonal(3 * hidden, input, 1.0, rng));
        let weight_hh =
            store.add(format!("{name}.weight_hh"), orthogonal(3 * hidden, hidden, 1.0, rng));
        let bias_ih = store.add(format!("{name}.bias_ih"), Tensor::zeros([3 * hidden]));
        let bias_hh = store.add(format!("{name}.bias_hh"), Tensor::zeros([3 * hidden]));
        Self { weight_ih, weight_hh, bias_ih, bias_hh, input, hidden }
    }

    /// Unroll over `T` steps with `h ← h · mask_t` before every step.
    /// Returns all hidden states and the last one.
    ///
    /// # Shapes
    /// `x [T, B, in]`, `h0 [B, H]`, `masks [T, B]` → `(out [T, B, H], h_T [B, H])`.
    pub fn forward_seq(
        &self,
        tape: &mut Tape<'_>,
        x: Var,
        h0: Var,
        masks: Option<Var>,
    ) -> (Var, Var) {
        let xs = tape.shape(x);
        assert_eq!(xs.rank(), 3, "Gru::forward_seq: x must be [T, B, in], got {xs:?}");
        let (t, b) = (xs.dims()[0], xs.dims()[1]);
        let w_ih = tape.param(self.weight_ih);
        let b_ih = tape.param(self.bias_ih);
        let w_hh = tape.param(self.weight_hh);
        let b_hh = tape.param(self.bias_hh);
        let gi = tape.linear(x, w_ih, Some(b_ih));
        let out = tape.gru_sequence(gi, h0, masks, w_hh, Some(b_hh));
        let last = tape.narrow(out, 0, t - 1, 1);
        let last = tape.reshape(last, Shape::new(&[b, self.hidden]));
        (out, last)
    }

    /// One step (a GRU cell) without a mask.
    ///
    /// # Shapes
    /// `x [B, in]`, `h [B, H]` → `[B, H]`.
    pub fn step(&self, tape: &mut Tape<'_>, x: Var, h: Var) -> Var {
        let xs = tape.shape(x);
        let b = xs.rows();
        let x3 = tape.reshape(x, Shape::new(&[1, b, xs.last()]));
        let (_, last) = self.forward_seq(tape, x3, h, None);
        last
    }
}

/// A multi-layer perceptron: `Linear → act` for every layer (the last one too when
/// `activate_last`), optionally with a LayerNorm after every activation (MAPPO's `MLPBase`).
#[derive(Clone, Debug)]
pub struct Mlp {
    /// The linear layers.
    pub layers: Vec<Linear>,
    /// LayerNorms after the activations, if enabled.
    pub norms: Vec<LayerNorm>,
    /// Hidden activation.
    pub activation: Activation,
    /// Whether the last layer is activated too.
    pub activate_last: bool,
}

impl Mlp {
    /// Layers `{name}.{i}` for consecutive `sizes` (`[in, h1, …, out]`), orthogonal × `gain`.
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        sizes: &[usize],
        activation: Activation,
        activate_last: bool,
        gain: f32,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        assert!(sizes.len() >= 2, "Mlp needs at least [in, out] sizes, got {sizes:?}");
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::new(store, &format!("{name}.{i}"), w[0], w[1], gain, rng))
            .collect();
        Self { layers, norms: Vec::new(), activation, activate_last }
    }

    /// Add a LayerNorm `{name}.ln{i}` after every activated layer.
    pub fn with_layer_norm(mut self, store: &mut ParamStore, name: &str) -> Self {
        let n = self.layers.len();
        self.norms = (0..n)
            .filter(|&i| i + 1 < n || self.activate_last)
            .map(|i| LayerNorm::new(store, &format!("{name}.ln{i}"), self.layers[i].out_features))
            .collect();
        self
    }

    /// The layers in order, each activated (the last one only with `activate_last`) and
    /// followed by its LayerNorm where [`Mlp::with_layer_norm`] added one.
    ///
    /// # Shapes
    /// `x [*, in]` → `[*, out]`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        let n = self.layers.len();
        let mut h = x;
        for (i, l) in self.layers.iter().enumerate() {
            let activated = i + 1 < n || self.activate_last;
            let act = if activated { self.activation } else { Activation::Identity };
            h = l.forward_act(tape, h, act);
            if activated && let Some(ln) = self.norms.get(i) {
                h = ln.forward(tape, h);
            }
        }
        h
    }
}

/// Masked dot-product attention over the agents of an env with a fused `Q/K/V` projection.
///
/// Parameters: `{name}.qkv.weight [3E, D]` (rows `[q; k; v]`), no bias.
#[derive(Clone, Debug)]
pub struct MaskedAttention {
    /// The fused projection.
    pub qkv: Linear,
    /// Embedding size `E` of `q`, `k`, `v`.
    pub embed: usize,
    /// Score scale, `1/√E` by default.
    pub scale: f32,
}

impl MaskedAttention {
    /// Register the fused projection `D → 3E` (no bias).
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        d: usize,
        embed: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let qkv = Linear::with_bias(store, &format!("{name}.qkv"), d, 3 * embed, 1.0, false, rng);
        Self { qkv, embed, scale: 1.0 / (embed as f32).sqrt() }
    }

    /// As [`MaskedAttention::new`] with a zero-initialised bias `{name}.qkv.bias [3E]`.
    pub fn with_bias(
        store: &mut ParamStore,
        name: &str,
        d: usize,
        embed: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let qkv = Linear::with_bias(store, &format!("{name}.qkv"), d, 3 * embed, 1.0, true, rng);
        Self { qkv, embed, scale: 1.0 / (embed as f32).sqrt() }
    }

    /// `softmax_mask(q kᵀ · scale) v` with the fused [`Tape::attention_qkv`]; returns
    /// `(out, weights)` (the weights carry no gradient).
    ///
    /// # Shapes
    /// `h [B, N, D]`, `mask [B, N, N]` (nonzero = visible; put 0 on the diagonal to exclude
    /// self) → `out [B, N, E]`, `weights [B, N, N]`.
    pub fn forward(&self, tape: &mut Tape<'_>, h: Var, mask: Option<Var>) -> (Var, Var) {
        let hs = tape.shape(h);
        assert_eq!(hs.rank(), 3, "MaskedAttention: h must be [B, N, D], got {hs:?}");
        let (b, n) = (hs.dims()[0], hs.dims()[1]);
        let qkv = self.qkv.forward(tape, h);
        debug_assert_eq!(tape.shape(qkv), Shape::new(&[b, n, 3 * self.embed]));
        tape.attention_qkv(qkv, mask, self.scale)
    }
}
