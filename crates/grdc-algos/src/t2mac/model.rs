//! T2MAC's actor on the MAPPO chassis, for all agents of `T = L·G` teams (rows
//! `r = (l·G + g)·N + i`; spec `baselines.md` §3.4, the original's
//! `tmac_p2p_comm_rnn_msg_agent.py` and `tmac_p2p_comm_controller.py`).
//!
//! ```text
//! (E1) h_i = LN(GRU(MLP(LN(x_i)), h_i^{t−1}))                       MAPPO's recurrent body
//! (E2) q_i = W_q h_i + b_q,   k_i = W_k h_i + b_k,   v_i = W_v h_i + b_v    ∈ ℝ^D
//! (E3) ℓ_i = W_a [q_i ‖ α_1 k_1 ‖ … ‖ α_N k_N] + b_a ∈ ℝ^N   (α_j = 1 for the living),   w_i = softmax_{j living or i}(ℓ_i),
//!      a_i = Σ_j w_ij v_j
//! (E4) y_i = W_2 LN(act(W_1 [h_i ‖ a_i]))                           local output, ∈ ℝ^A
//! (E5) e_i = softplus(y_i),   S_i = Σ_k e_ik + A,   b_i = e_i / S_i,   u_i = A / S_i
//! (E6) σ_i = MLP_s([o_i ‖ 1_i]) ∈ ℝ^N,   p_ij = sigmoid(σ_ij)     ("pairwise")
//!      or p_i = softmax_{j living or i}(σ_i)                        ("softmax", the original's);
//!      s_ij = [p_ij > θ] for living i ≠ j
//! (E7) receiver j folds the opinions (b_i, u_i) of its senders (s_ij = 1, ascending i)
//!      into the vacuous opinion by the reduced Dempster–Shafer rule
//! (E8) ê_j = b A / u of the fold (0 without senders),   E_j = e_j + β·sg(ê_j),
//!      π_j ∝ exp(E_j) over the available actions                (policy = "logits")
//!      or π_j(k) = (E_jk + 1) / Σ_{k' available} (E_jk' + 1)   ("dirichlet_mean": logits ln(E_j + 1))
//! (E9) Δu_ij = u_j − u(ω_j ⊕ ω_i)                         the drop a message would bring
//!      pairwise: y_ij = [Δu_ij > m],  L_sel = Σ w_i [y_ij ln p_ij + (1 − y_ij) ln(1 − p_ij)]·(−1/Σ w)
//!      softmax:  τ_i = argmax_{living j ≠ i} Δu_ij if it exceeds m, else i,
//!                L_sel = −Σ_i w_i ln p_iτ_i / Σ_i w_i
//! ```
//! (E3) is the original's attention: one linear layer on the receiver's query and every
//! agent's key gives the `N` logits, so the layer grows with `N`; dead agents' keys are
//! zeroed and their logits masked (porting rule C3). (E4) is the original's shortcut `c_i = ReLU(W [a_i ‖ h_i])`
//! and output head, written as the chassis' policy MLP. (E5) reads the output as evidence
//! of a Dirichlet opinion (softplus, so every output has a gradient); (E8)'s policy takes
//! the final evidence as logits, or the mean of the fused Dirichlet over the available
//! actions. (E6)'s selector always sees the
//! agent's one-hot id `1_i`: without it an agent could not tell itself from its targets,
//! and staying silent (mass on itself) would be out of its reach. `sg` stops the gradient: the
//! original adds the fused evidence detached. (E7)–(E9)'s targets are in [`super::fusion`].
//! The selector (E6) trains on (E9) only, towards the rule the method describes — send
//! where the receiver's own opinion, fused with the sender's by (E7), would lose more than
//! `m` of its uncertainty (the stored code's label is always 0). Messages are those of the same step and do not
//! enter the recurrence (porting rule C5).

use grdc_nn::ops::Activation;
use grdc_nn::{Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::{PolicyHead, SelectorKind, T2macConfig};
use super::fusion::{
    FusionScratch, fuse_received, pair_labels, selector_targets, send_mask, uncertainty_drops,
};
use crate::comm::model::CommInput;
use crate::mappo::{ModelConfig, PolicyMlp, RecurrentBody};

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct T2macActor {
    /// The trajectory encoder, (E1).
    pub body: RecurrentBody,
    /// `W_q, W_k, W_v` of (E2).
    pub qkv: [Linear; 3],
    /// `W_a, b_a` of (E3) (`D·(N + 1) → N`).
    pub attention: Linear,
    /// The local output of (E4).
    pub policy: PolicyMlp,
    /// The target selector of (E6): two layers, `[o_i ‖ 1_i] → hidden → N`.
    pub selector: [Linear; 2],
    /// The selector's input size (observation plus agent id).
    pub selector_input: usize,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    /// Agents per team `N`.
    pub n: usize,
    /// Actions `A`.
    pub n_actions: usize,
    cfg: T2macConfig,
}

/// Buffers of a forward, kept between rollout steps so that a step allocates nothing.
#[derive(Debug, Default)]
pub struct T2macBuffers {
    /// `[T, N, N]`: 1 where `j` is alive or `j = i` (the masks of (E3) and (E6)).
    attend: Vec<f32>,
    /// `[T, N, N]`: the sends `s_ij` of (E6), row `i` the sender.
    pub send: Vec<f32>,
    /// `[T·N, A]`: the received evidence `ê` of (E8).
    pub fused: Vec<f32>,
    /// `[T·N, A]`: the final evidence `E` of (E8).
    total: Vec<f32>,
    /// `[T, N, N]`: the drops `Δu` of (E9) (update only).
    drops: Vec<f64>,
    fusion: FusionScratch,
}

/// Values of one forward (vars on the caller's tape; `R = T·N`).
#[derive(Debug, Clone, Copy)]
pub struct T2macOutput {
    /// `h [R, H]`, (E1).
    pub h: Var,
    /// Raw GRU states `[L, G·N, H]` (the recurrent state to store).
    pub hs: Var,
    /// The attention weights `w [T, N, N]` of (E3).
    pub attention: Var,
    /// The local evidence `e [R, A]` of (E5).
    pub evidence: Var,
    /// The selector's scores `σ [T, N, N]` of (E6) (row `i` the sender).
    pub select_scores: Var,
    /// The selector's probabilities `p [T, N, N]` of (E6).
    pub select: Var,
    /// `ln p [T, N, N]` of the softmax selector (`None` for the pairwise one).
    pub select_logp: Option<Var>,
    /// Action logits `E` or `ln(E + 1)` `[R, A]`, (E8).
    pub logits: Var,
}

impl T2macActor {
    /// Register the actor under `actor.*` in `store` for teams of `n` agents with
    /// observations of `obs_dim` values and actor inputs of `input`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        store: &mut ParamStore,
        n: usize,
        obs_dim: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &T2macConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let (h, d) = (model.hidden, cfg.key_dim);
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let head = |store: &mut ParamStore, what: &str, rng: &mut ChaCha8Rng| {
            Linear::new(store, &format!("actor.t2mac.{what}"), h, d, 1.0, rng)
        };
        let qkv = [head(store, "query", rng), head(store, "key", rng), head(store, "value", rng)];
        let attention = Linear::new(store, "actor.t2mac.attention", d * (n + 1), n, 1.0, rng);
        let policy = PolicyMlp::new(store, h + d, n_actions, model, rng);
        let relu = 2f32.sqrt();
        let sh = cfg.selector_hidden;
        let selector = [
            Linear::new(store, "actor.t2mac.selector.0", obs_dim + n, sh, relu, rng),
            Linear::new(store, "actor.t2mac.selector.1", sh, n, 1.0, rng),
        ];
        Self {
            body,
            qkv,
            attention,
            policy,
            selector,
            selector_input: obs_dim + n,
            hidden: h,
            input,
            n,
            n_actions,
            cfg: cfg.clone(),
        }
    }

    /// The full forward, (E1)–(E8), with the selector's inputs `selector_x [R, O + N]`
    /// (each observation row and its agent's one-hot id); the sends and the received
    /// evidence are left in `bufs.send` and `bufs.fused`.
    ///
    /// # Shapes
    /// See [`CommInput`] (`visible` is not read) and [`T2macOutput`]; `R = L·G·N`.
    pub fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        selector_x: &[f32],
        bufs: &mut T2macBuffers,
    ) -> T2macOutput {
        let (l, g, n, a) = (inp.steps, inp.groups, inp.n, self.n_actions);
        assert_eq!(n, self.n, "T2macActor: built for {} agents, input has {n}", self.n);
        let t = l * g;
        // (E1)
        let (h, hs) =
            self.body.forward_teams(tape, (l, g, n), self.input, inp.x, inp.h0, inp.masks);
        fill_attend(inp.alive, t, n, &mut bufs.attend);
        let attend = tape.constant_slice([t, n, n], &bufs.attend);
        // (E2)–(E3)
        let [wq, wk, wv] = &self.qkv;
        let (q, k, v) = (wq.forward(tape, h), wk.forward(tape, h), wv.forward(tape, h));
        let living = tape.constant_slice([t * n, 1], inp.alive);
        let k = tape.mul(k, living);
        let attention = self.attention_weights(tape, q, k, attend, t);
        let v = tape.reshape(v, [t, n, self.cfg.key_dim]);
        let msg = tape.bmm(attention, v);
        let msg = tape.reshape(msg, [t * n, self.cfg.key_dim]);
        // (E4)–(E5)
        let pin = tape.concat(&[h, msg], 1);
        let y = self.policy.forward(tape, pin);
        let evidence = tape.softplus(y);
        // (E6)
        let x = tape.constant_slice([t * n, self.selector_input], selector_x);
        let [s0, s1] = &self.selector;
        let s = s0.forward_act(tape, x, Activation::Relu);
        let s = s1.forward(tape, s);
        let select_scores = tape.reshape(s, [t, n, n]);
        let (select, select_logp) = match self.cfg.selector {
            SelectorKind::Pairwise => (tape.sigmoid(select_scores), None),
            SelectorKind::Softmax => {
                let logp = tape.log_softmax(select_scores, Some(attend));
                (tape.exp(logp), Some(logp))
            }
        };
        send_mask(tape.data(select), inp.alive, n, self.cfg.send_threshold, &mut bufs.send);
        // (E7)–(E8)
        let e = tape.data(evidence);
        fuse_received(e, &bufs.send, n, a, &mut bufs.fusion, &mut bufs.fused);
        bufs.total.clear();
        let beta = self.cfg.fused_scale;
        bufs.total.extend(bufs.fused.iter().map(|&f| beta * f));
        let received = tape.constant_slice([t * n, a], &bufs.total);
        let total = tape.add(evidence, received);
        let logits = match self.cfg.policy {
            PolicyHead::Logits => total,
            PolicyHead::DirichletMean => {
                let alpha = tape.add_scalar(total, 1.0);
                tape.log(alpha)
            }
        };
        T2macOutput { h, hs, attention, evidence, select_scores, select, select_logp, logits }
    }

    /// (E9): the selector's loss for the forward `out` (a scalar var, the weighted mean of
    /// its cross-entropy) and the weighted share of living ordered pairs whose label asks for
    /// a message; `weights [T, N]` are the senders' loss weights.
    ///
    /// # Shapes
    /// `out` of `T` team-steps of `N` agents, `alive [T, N]`, `weights [T, N]` → `([], share)`.
    pub fn selector_loss(
        &self,
        tape: &mut Tape<'_>,
        out: &T2macOutput,
        alive: &[f32],
        weights: &[f32],
        bufs: &mut T2macBuffers,
    ) -> (Var, f32) {
        let (n, a) = (self.n, self.n_actions);
        let e = tape.data(out.evidence);
        uncertainty_drops(e, alive, n, a, &mut bufs.fusion, &mut bufs.drops);
        let m = self.cfg.min_uncer;
        let rows = weights.len();
        // The pair weights (living i ≠ j: the sender's weight) and the labels.
        let mut pair_w = vec![0.0f32; rows * n];
        let (mut labels, mut targets) = (Vec::new(), Vec::new());
        match out.select_logp {
            None => pair_labels(&bufs.drops, m, &mut labels),
            Some(_) => {
                selector_targets(&bufs.drops, n, m, &mut targets);
                labels.resize(rows * n, 0.0);
                for (r, &t) in targets.iter().enumerate().filter(|(r, t)| **t as usize != r % n) {
                    labels[r * n + t as usize] = 1.0;
                }
            }
        }
        for (k, w) in pair_w.iter_mut().enumerate() {
            if !bufs.drops[k].is_nan() {
                *w = weights[k / n];
            }
        }
        let w_sum: f64 = pair_w.iter().map(|&w| f64::from(w)).sum();
        let marked: f64 = pair_w.iter().zip(&labels).map(|(&w, &y)| f64::from(w * y)).sum();
        let rate = if w_sum > 0.0 { (marked / w_sum) as f32 } else { 0.0 };
        let loss = match out.select_logp {
            None => {
                // −[y ln σ(s) + (1 − y) ln(1 − σ(s))] = y softplus(−s) + (1 − y) softplus(s).
                let on: Vec<f32> = labels.iter().zip(&pair_w).map(|(y, w)| y * w).collect();
                let off: Vec<f32> =
                    labels.iter().zip(&pair_w).map(|(y, w)| (1.0 - y) * w).collect();
                let shape = tape.shape(out.select_scores);
                let neg = tape.neg(out.select_scores);
                let miss_on = tape.softplus(neg);
                let miss_off = tape.softplus(out.select_scores);
                let on = tape.constant_slice(shape, &on);
                let off = tape.constant_slice(shape, &off);
                let a = tape.mul(miss_on, on);
                let b = tape.mul(miss_off, off);
                let sum = tape.add(a, b);
                let scale = if w_sum > 0.0 { 1.0 / w_sum as f32 } else { 0.0 };
                tape.sum_scaled(sum, scale)
            }
            Some(logp) => {
                // The target's log-probability of every sender; silence is the own slot.
                let logp = tape.reshape(logp, [rows, n]);
                let picked = tape.gather_last(logp, &targets);
                let w = tape.constant_slice([rows], weights);
                let weighted = tape.mul(picked, w);
                let total: f64 = weights.iter().map(|&w| f64::from(w)).sum();
                let scale = if total > 0.0 { -1.0 / total as f32 } else { 0.0 };
                tape.sum_scaled(weighted, scale)
            }
        };
        (loss, rate)
    }

    /// (E3)'s weights `[T, N, N]`: the linear layer on `[q_i ‖ k_1 ‖ … ‖ k_N]`, evaluated as
    /// `W_a^q q_i + W_a^k [k_1 ‖ … ‖ k_N] + b_a` (the key part is shared by a team), then the
    /// softmax over the living agents and `i` itself.
    fn attention_weights(&self, tape: &mut Tape<'_>, q: Var, k: Var, attend: Var, t: usize) -> Var {
        let (n, d) = (self.n, self.cfg.key_dim);
        let w = tape.param(self.attention.weight);
        let b = tape.param(self.attention.bias.expect("the attention layer has a bias"));
        let w_q = tape.narrow(w, 1, 0, d);
        let w_k = tape.narrow(w, 1, d, n * d);
        let from_q = tape.linear(q, w_q, Some(b));
        let from_q = tape.reshape(from_q, [t, n, n]);
        let keys = tape.reshape(k, [t, n * d]);
        let from_k = tape.linear(keys, w_k, None);
        let from_k = tape.reshape(from_k, [t, 1, n]);
        let logits = tape.add(from_q, from_k);
        tape.softmax(logits, Some(attend))
    }
}

/// The mask of (E3) and (E6) from `alive [T, N]`: `[T, N, N]`, 1 where `j` is alive or
/// `j = i`.
fn fill_attend(alive: &[f32], t: usize, n: usize, out: &mut Vec<f32>) {
    assert_eq!(alive.len(), t * n, "T2macActor: alive has {} values for [{t}, {n}]", alive.len());
    out.clear();
    out.resize(t * n * n, 0.0);
    for team in 0..t {
        for i in 0..n {
            for j in 0..n {
                if i == j || alive[team * n + j] > 0.5 {
                    out[(team * n + i) * n + j] = 1.0;
                }
            }
        }
    }
}
