//! G2ANet's actor on the MAPPO chassis, for all agents of `T = L·G` teams (rows
//! `r = (l·G + g)·N + i`; spec `baselines.md` §4.5, the reference code's `g2anet.py`).
//!
//! ```text
//! (G1) h_i = LN(GRU(MLP(LN(x_i)), h_i^{t−1}))                       MAPPO's recurrent body
//! (G2) senders of i in index order: j_s = s if s < i, s + 1 else   (s = 0..N−2)
//!      p_is = [h_i ‖ α_j h_j] (α_j = 1 for a living sender, else 0)
//!      →b_is = GRU_→(p_is, →b_i,s−1),  ←b_is = GRU_←(p_is, ←b_i,s+1),  b = 0 at the ends
//! (G3) ℓ_ij = W_h [→b_is ‖ ←b_is] + b_h ∈ ℝ²  (off, on)
//!      w_ij = softmax((ℓ_ij + g_ij)/τ)_on                             hard attention
//! (G4) q_i = W_q h_i,  k_j = W_k h_j,  v_j = ReLU(W_v h_j + b_v)
//!      β_ij = softmax_{j ∈ E_i}(q_i · k_j / √d),  E_i = {j ≠ i : i, j alive}   soft attention
//! (G5) x_i = Σ_{j ∈ E_i} β_ij w_ij v_j
//! (G6) logits_i = W_2 LN(act(W_1 [h_i ‖ x_i]))
//! ```
//! (G3) is the reference code's `gumbel_softmax(·, tau = 0.01)` without `hard`: the value is
//! the soft sample, at τ = 0.01 almost always 0 or 1, and its gradient trains the gates;
//! `g` is standard Gumbel noise (zero when acting greedily: the arg-max gate). The
//! bidirectional GRU reads a receiver's pairs as a sequence, so each gate sees the other
//! teammates too. The pair input splits as `W_ih p_is = W_ih,i h_i + W_ih,j α_j h_j`, so the
//! input projections run once per agent, not once per pair. Dead teammates keep their place
//! in the sequence (the reference code's fixed `N − 1` pairs) but send zeros (porting rule
//! C3) and get no attention. Messages are those of the same step and do not enter the
//! recurrence (porting rule C5).

use grdc_nn::ops::Activation;
use grdc_nn::{Gru, Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::G2aConfig;
use crate::comm::model::CommInput;
use crate::keyed::{KeyedActor, KeyedNoise, edge_density};
use crate::mappo::{ModelConfig, PolicyMlp, RecurrentBody};
use crate::options::OptionError;
use crate::policy::ChunkBatch;

/// The hard attention's parameters, (G2)–(G3).
#[derive(Debug, Clone)]
pub struct HardAttention {
    /// `GRU_→` over the pairs (input `2H`, hidden `H`).
    pub forward: Gru,
    /// `GRU_←` over the pairs in reverse.
    pub backward: Gru,
    /// `W_h, b_h`: the two logits (off, on) from `2H`.
    pub head: Linear,
}

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct G2aActor {
    /// The trajectory encoder, (G1).
    pub body: RecurrentBody,
    /// The hard attention, (G2)–(G3) (absent when `hard = false`).
    pub hard: Option<HardAttention>,
    /// `W_q, W_k, W_v` of (G4).
    pub soft: [Linear; 3],
    /// Policy MLP, (G6).
    pub policy: PolicyMlp,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    /// Agents per team `N`.
    pub n: usize,
    cfg: G2aConfig,
}

/// Buffers of a forward, kept between rollout steps so that a step allocates nothing.
#[derive(Debug, Default)]
pub struct G2aBuffers {
    /// `[T, N, N]`: 1 for living pairs `i ≠ j`.
    pairs: Vec<f32>,
    /// `[R, 1]`: 1 for the living agents.
    alive: Vec<f32>,
    /// `[(N−1)·R]`: the receiver row of pair `(s, r)`.
    receivers: Vec<u32>,
    /// `[(N−1)·R]`: the sender row of pair `(s, r)`, and in reverse order of `s`.
    senders: Vec<u32>,
    senders_rev: Vec<u32>,
    /// `[N−1]`: `N − 2, …, 0`.
    steps_rev: Vec<u32>,
    /// `[T·N·N]`: where entry `(t, i, j)` of the dense gates sits in `[w ‖ 0]`.
    scatter: Vec<u32>,
    /// `[(N−1)·R, 2]`: the noise of every pair.
    noise: Vec<f32>,
    /// Zeros: the GRUs' initial states `[R, H]` and the pad of the scatter.
    zeros: Vec<f32>,
}

/// Values of one forward (vars on the caller's tape; `R = T·N`).
#[derive(Debug, Clone, Copy)]
pub struct G2aOutput {
    /// `h [R, H]`, (G1).
    pub h: Var,
    /// Raw GRU states `[L, G·N, H]` (the recurrent state to store).
    pub hs: Var,
    /// The hard gates `w [T, N, N]` of (G3) on the living pairs (0 elsewhere; the living-pair
    /// mask when `hard = false`).
    pub gates: Var,
    /// The soft weights `β [T, N, N]` of (G4).
    pub soft: Var,
    /// Action logits `[R, A]`, (G6).
    pub logits: Var,
}

impl KeyedActor for G2aActor {
    type Config = G2aConfig;
    type Output = G2aOutput;
    type Buffers = G2aBuffers;
    const NAME: &'static str = "g2anet";
    const NOISE_DOMAIN: u64 = 0x4732_414e_6574;
    const NOISE: KeyedNoise = KeyedNoise::Gumbel;

    fn validate(cfg: &G2aConfig) -> Result<(), OptionError> {
        cfg.validate()
    }

    /// Register the actor under `actor.*` in `store` for teams of `n` agents.
    fn new(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &G2aConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let h = model.hidden;
        let d = cfg.attention_dim;
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let hard = cfg.hard.then(|| HardAttention {
            forward: Gru::new(store, "actor.g2a.hard.forward", 2 * h, h, rng),
            backward: Gru::new(store, "actor.g2a.hard.backward", 2 * h, h, rng),
            head: Linear::new(store, "actor.g2a.hard.head", 2 * h, 2, 1.0, rng),
        });
        let soft = [
            Linear::with_bias(store, "actor.g2a.soft.query", h, d, 1.0, false, rng),
            Linear::with_bias(store, "actor.g2a.soft.key", h, d, 1.0, false, rng),
            Linear::new(store, "actor.g2a.soft.value", h, d, 2f32.sqrt(), rng),
        ];
        let policy = PolicyMlp::new(store, h + d, n_actions, model, rng);
        Self { body, hard, soft, policy, hidden: h, input, n, cfg: cfg.clone() }
    }

    /// Values of keyed noise per observation row that a forward reads: `N · 2`, in the
    /// order (sender `j`, off/on); 0 without the hard attention.
    fn noise_per_row(&self) -> usize {
        if self.hard.is_some() { self.n * 2 } else { 0 }
    }

    /// The full forward, (G1)–(G6). `noise [R, N·2]` (see [`Self::noise_per_row`]) is the
    /// gates' Gumbel noise; `None` (greedy acting) takes no noise.
    ///
    /// # Shapes
    /// See [`CommInput`] (`visible` is not read) and [`G2aOutput`]; `R = L·G·N`.
    fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        bufs: &mut G2aBuffers,
    ) -> G2aOutput {
        let (l, g, n, hid) = (inp.steps, inp.groups, inp.n, self.hidden);
        assert_eq!(n, self.n, "G2aActor: built for {} agents, input has {n}", self.n);
        let t = l * g;
        if let Some(z) = noise {
            assert_eq!(z.len(), t * n * self.noise_per_row(), "G2aActor: noise size");
        }
        // (G1)
        let (h, hs) =
            self.body.forward_teams(tape, (l, g, n), self.input, inp.x, inp.h0, inp.masks);
        fill_buffers(inp.alive, t, n, hid, bufs);
        let pairs = tape.constant_slice([t, n, n], &bufs.pairs);
        // (G2)–(G3)
        let gates = match &self.hard {
            Some(hard) if n >= 2 => {
                let w = self.hard_gates(tape, hard, h, t, noise, bufs);
                tape.mul(w, pairs)
            }
            _ => pairs,
        };
        // (G4)
        let [wq, wk, wv] = &self.soft;
        let d = self.cfg.attention_dim;
        let q = wq.forward(tape, h);
        let k = wk.forward(tape, h);
        let v = wv.forward_act(tape, h, Activation::Relu);
        let (q, k, v) =
            (tape.reshape(q, [t, n, d]), tape.reshape(k, [t, n, d]), tape.reshape(v, [t, n, d]));
        let soft = tape.attention_weights(q, k, Some(pairs), 1.0 / (d as f32).sqrt());
        // (G5)
        let weights = tape.mul(soft, gates);
        let x = tape.bmm(weights, v);
        let x = tape.reshape(x, [t * n, d]);
        // (G6)
        let pin = tape.concat(&[h, x], 1);
        let logits = self.policy.forward(tape, pin);
        G2aOutput { h, hs, gates, soft, logits }
    }

    fn step_outputs(out: &G2aOutput) -> (Var, Var) {
        (out.hs, out.logits)
    }

    fn metric_keys(&self) -> Vec<String> {
        vec!["g2anet/gate_rate".to_string()]
    }

    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &G2aOutput,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>) {
        let rate = edge_density(tape.data(out.gates), &batch.alive, &batch.active, inp.n);
        (None, vec![("g2anet/gate_rate", rate)])
    }
}

impl G2aActor {
    /// The gates `w [T, N, N]` of (G2)–(G3) before the living-pair mask (0 on the
    /// diagonal).
    fn hard_gates(
        &self,
        tape: &mut Tape<'_>,
        hard: &HardAttention,
        h: Var,
        t: usize,
        noise: Option<&[f32]>,
        bufs: &mut G2aBuffers,
    ) -> Var {
        let (n, hid) = (self.n, self.hidden);
        let (rows, seq) = (t * n, n - 1);
        let alive = tape.constant_slice([rows, 1], &bufs.alive);
        let sent = tape.mul(h, alive);
        let zeros = tape.constant_slice([rows, hid], &bufs.zeros[..rows * hid]);
        let run = |tape: &mut Tape<'_>, gru: &Gru, senders: &[u32]| {
            let w_ih = tape.param(gru.weight_ih);
            let b_ih = tape.param(gru.bias_ih);
            let w_own = tape.narrow(w_ih, 1, 0, hid);
            let w_other = tape.narrow(w_ih, 1, hid, hid);
            let own = tape.linear(h, w_own, Some(b_ih));
            let other = tape.linear(sent, w_other, None);
            let own = tape.index_select(own, &bufs.receivers);
            let other = tape.index_select(other, senders);
            let gi = tape.add(own, other);
            let gi = tape.reshape(gi, [seq, rows, 3 * hid]);
            let w_hh = tape.param(gru.weight_hh);
            let b_hh = tape.param(gru.bias_hh);
            tape.gru_sequence(gi, zeros, None, w_hh, Some(b_hh))
        };
        let fwd = run(tape, &hard.forward, &bufs.senders);
        let bwd = run(tape, &hard.backward, &bufs.senders_rev);
        let bwd = tape.index_select(bwd, &bufs.steps_rev);
        let both = tape.concat(&[fwd, bwd], 2);
        let both = tape.reshape(both, [seq * rows, 2 * hid]);
        let logits = hard.head.forward(tape, both);
        pair_noise(noise, t, n, &mut bufs.noise);
        let z = tape.constant_slice([seq * rows, 2], &bufs.noise);
        let y = tape.gumbel_softmax(logits, z, self.cfg.tau, false, None);
        let on = tape.narrow(y, 1, 1, 1);
        let pad = tape.constant_slice([1, 1], &bufs.zeros[..1]);
        let padded = tape.concat(&[on, pad], 0);
        let dense = tape.index_select(padded, &bufs.scatter);
        tape.reshape(dense, [t, n, n])
    }
}

/// The sender `j_s` of receiver `i` at sequence position `s`, (G2).
pub(crate) fn sender_at(i: usize, s: usize) -> usize {
    if s < i { s } else { s + 1 }
}

/// The sequence position of sender `j ≠ i` in receiver `i`'s pairs (inverse of
/// [`sender_at`]).
pub(crate) fn position_of(i: usize, j: usize) -> usize {
    if j < i { j } else { j - 1 }
}

/// The masks and index lists of a forward from `alive [T, N]`.
fn fill_buffers(alive: &[f32], t: usize, n: usize, hid: usize, bufs: &mut G2aBuffers) {
    assert_eq!(alive.len(), t * n, "G2aActor: alive has {} values for [{t}, {n}]", alive.len());
    let rows = t * n;
    let seq = n.saturating_sub(1);
    bufs.pairs.clear();
    bufs.pairs.resize(t * n * n, 0.0);
    bufs.alive.clear();
    bufs.alive.extend(alive.iter().map(|&a| f32::from(u8::from(a > 0.5))));
    for team in 0..t {
        let al = &alive[team * n..(team + 1) * n];
        for i in 0..n {
            for j in (0..n).filter(|&j| j != i && al[i] > 0.5 && al[j] > 0.5) {
                bufs.pairs[(team * n + i) * n + j] = 1.0;
            }
        }
    }
    for v in [&mut bufs.receivers, &mut bufs.senders, &mut bufs.senders_rev, &mut bufs.scatter] {
        v.clear();
    }
    for s in 0..seq {
        for r in 0..rows {
            let (team, i) = (r / n, r % n);
            bufs.receivers.push(r as u32);
            bufs.senders.push((team * n + sender_at(i, s)) as u32);
            bufs.senders_rev.push((team * n + sender_at(i, seq - 1 - s)) as u32);
        }
    }
    bufs.steps_rev.clear();
    bufs.steps_rev.extend((0..seq as u32).rev());
    let pad = (seq * rows) as u32;
    for r in 0..rows {
        let i = r % n;
        for j in 0..n {
            let at = if j == i { pad } else { (position_of(i, j) * rows + r) as u32 };
            bufs.scatter.push(at);
        }
    }
    let zeros = (rows * hid).max(1);
    if bufs.zeros.len() < zeros {
        bufs.zeros.resize(zeros, 0.0);
    }
}

/// The noise `[(N−1)·R, 2]` of the pairs `(s, r)` out of the per-row noise (row `r` holds,
/// for every sender `j`, the values of (off, on)); zeros when there is none (greedy).
fn pair_noise(noise: Option<&[f32]>, t: usize, n: usize, out: &mut Vec<f32>) {
    let rows = t * n;
    out.clear();
    out.resize((n - 1) * rows * 2, 0.0);
    let Some(z) = noise else { return };
    for s in 0..n - 1 {
        for r in 0..rows {
            let j = sender_at(r % n, s);
            let src = &z[r * n * 2 + j * 2..r * n * 2 + j * 2 + 2];
            out[(s * rows + r) * 2..(s * rows + r) * 2 + 2].copy_from_slice(src);
        }
    }
}
