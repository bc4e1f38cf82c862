//! MASIA's actor on the MAPPO chassis, for all agents of `G` teams over `L` steps (rows
//! `r = (l·G + g)·N + i`, team-steps `l·G + g`).
//!
//! ```text
//! (M1) q_i = W_q x_i,  k_i = W_k x_i,  v_i = W_v x_i            x_i = o_i (‖ id_i)
//! (M2) a_i = Σ_{j ∈ A_i} softmax_j(q_i · k_j / √d_a) v_j          A_i = {i} ∪ living teammates
//! (M3) e_i^t = GRU_e(a_i^t, e_i^{t−1})                            (reset at an episode start)
//! (M4) z_i = alive_i · W_z e_i,   z = [z_1 ‖ … ‖ z_N]             the team's latent, N·D values
//! (M5) m_i = σ(W_g x_i) ⊙ z                                       the focusing gate
//! (M6) h_i = LN(GRU(MLP(LN([ReLU(W_o x_i) ‖ m_i])), h_i^{t−1}))   MAPPO's recurrent body
//! (M7) logits_i = W_π h_i
//! ```
//! (M1)–(M4) are the aggregator of the original's `ob_attn_ae.py` (`encoder_use_rnn`, no
//! hidden layers before `W_z`): every agent's raw input enters one self-attention across the
//! team, so acting needs the whole team's observations (centralised communication of raw
//! inputs), and `z` is the same for every agent of a team-step. (M5) is `masia_agent.py`'s
//! gate. Porting decisions (docs/algorithms/masia.md): dead agents neither send nor receive
//! and their part of `z` is zero (rule C3 of spec `baselines.md`), and the policy is MAPPO's
//! body and head on `[ReLU(W_o x_i) ‖ m_i]` where the original has a Q-network with
//! `fc1 → GRUCell → fc2` on `[ob_embed, g ⊙ z, id]`. The recurrent state of an agent is
//! `[h_i ‖ e_i]` (`H + E` values).

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{Activation, Gru, Linear, ParamStore, Shape, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::MasiaConfig;
use crate::comm::CommGraph;
use crate::comm::dgn::neighbourhoods;
use crate::comm::model::{CommInput, rebuilt};
use crate::mappo::{ModelConfig, RecurrentBody};

/// The aggregator (M1)–(M4), registered under `actor.masia.enc.*`.
#[derive(Debug, Clone)]
pub struct Aggregator {
    /// `W_q, W_k, W_v` of (M1).
    pub qkv: [Linear; 3],
    /// `GRU_e` of (M3).
    pub gru: Gru,
    /// `W_z` of (M4).
    pub out: Linear,
    /// `d_a`.
    pub attn_dim: usize,
    /// `E`.
    pub hidden: usize,
    /// `D`.
    pub latent: usize,
}

/// What the aggregator gives (vars on the caller's tape).
#[derive(Debug, Clone, Copy)]
pub struct Encoded {
    /// The team latents `z [L·G, N·D]`, (M4).
    pub z: Var,
    /// The raw aggregator states `[L, G·N, E]`, (M3).
    pub es: Var,
    /// The attention weights per edge, (M2).
    pub weights: Var,
}

/// The inputs of the aggregator already on a tape.
///
/// # Shapes
/// `x [R, In]`, `e0 [G·N, E]`, `masks [L, G·N]`, `alive [R, 1]`.
#[derive(Debug, Clone, Copy)]
pub struct EncoderInput {
    /// `(L, G, N)`.
    pub dims: (usize, usize, usize),
    /// Actor inputs.
    pub x: Var,
    /// Initial aggregator states.
    pub e0: Var,
    /// Episode-continuation masks spread over the agents.
    pub masks: Var,
    /// Alive flags as a column.
    pub alive: Var,
}

impl Aggregator {
    fn new(store: &mut ParamStore, input: usize, cfg: &MasiaConfig, rng: &mut ChaCha8Rng) -> Self {
        let name = |what: &str| format!("actor.masia.enc.{what}");
        let (d, e) = (cfg.attn_dim, cfg.encoder_hidden);
        Self {
            qkv: [
                Linear::new(store, &name("q"), input, d, 1.0, rng),
                Linear::new(store, &name("k"), input, d, 1.0, rng),
                Linear::new(store, &name("v"), input, e, 1.0, rng),
            ],
            gru: Gru::new(store, &name("gru"), e, e, rng),
            out: Linear::new(store, &name("out"), e, cfg.latent_dim, 1.0, rng),
            attn_dim: d,
            hidden: e,
            latent: cfg.latent_dim,
        }
    }

    /// (M1)–(M4) over the receivers and senders of `edges`.
    ///
    /// # Shapes
    /// See [`EncoderInput`] and [`Encoded`].
    pub fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &EncoderInput,
        edges: &Arc<EdgeList>,
    ) -> Encoded {
        let (l, g, n) = inp.dims;
        let [wq, wk, wv] = &self.qkv;
        // (M1)–(M2)
        let q = wq.forward(tape, inp.x);
        let k = wk.forward(tape, inp.x);
        let v = wv.forward(tape, inp.x);
        let scale = 1.0 / (self.attn_dim as f32).sqrt();
        let (a, weights) = tape.edge_attention(q, k, v, edges, None, scale);
        // (M3)
        let a = tape.reshape(a, [l, g * n, self.hidden]);
        let (es, _) = self.gru.forward_seq(tape, a, inp.e0, Some(inp.masks));
        // (M4)
        let e = tape.reshape(es, [l * g * n, self.hidden]);
        let z = self.out.forward(tape, e);
        let z = tape.mul(z, inp.alive);
        let z = tape.reshape(z, [l * g, n * self.latent]);
        Encoded { z, es, weights }
    }
}

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct MasiaActor {
    /// (M1)–(M4).
    pub aggregator: Aggregator,
    /// `W_g` of (M5).
    pub gate: Linear,
    /// `W_o` of (M6).
    pub ob: Linear,
    /// MAPPO's body of (M6).
    pub body: RecurrentBody,
    /// `W_π` of (M7).
    pub head: Linear,
    /// Policy hidden size `H`.
    pub hidden: usize,
    /// Actor input size `In` (observation plus optional agent id).
    pub input: usize,
    /// Agents per team `N`.
    pub n_agents: usize,
}

/// Values of one forward (vars on the caller's tape; `R = L·G·N`).
#[derive(Debug, Clone)]
pub struct MasiaOutput {
    /// Action logits `[R, A]`, (M7).
    pub logits: Var,
    /// The recurrent states to store, `[L, G·N, H + E]` (`[h ‖ e]`).
    pub hs: Var,
    /// The team latents and attention weights, (M1)–(M4).
    pub enc: Encoded,
    /// The senders `A_i` of every row (the agent itself first), (M2).
    pub edges: Arc<EdgeList>,
}

impl MasiaActor {
    /// Register the actor for teams of `n_agents` under `actor.*` in `store`.
    pub fn new(
        store: &mut ParamStore,
        n_agents: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &MasiaConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let nd = n_agents * cfg.latent_dim;
        let aggregator = Aggregator::new(store, input, cfg, rng);
        let gate = Linear::new(store, "actor.masia.gate", input, nd, 1.0, rng);
        let relu = std::f32::consts::SQRT_2;
        let ob = Linear::new(store, "actor.masia.ob", input, cfg.ob_embed, relu, rng);
        let body = RecurrentBody::new(store, "actor", cfg.ob_embed + nd, model, rng);
        let head =
            Linear::new(store, "actor.head", model.hidden, n_actions, model.policy_gain, rng);
        Self { aggregator, gate, ob, body, head, hidden: model.hidden, input, n_agents }
    }

    /// Per-agent recurrent state `H + E`.
    pub fn state_size(&self) -> usize {
        self.hidden + self.aggregator.hidden
    }

    /// The senders `A_i` of (M2) into `edges` (a list nothing else holds, or a new one).
    ///
    /// # Shapes
    /// `visible [T, N, N]`, `alive [T, N]` for `T = L·G` team-steps.
    pub fn senders(
        &self,
        teams: usize,
        visible: &[f32],
        alive: &[f32],
        edges: Arc<EdgeList>,
    ) -> Arc<EdgeList> {
        let n = self.n_agents;
        rebuilt(edges, |list| neighbourhoods(CommGraph::All, teams, n, visible, alive, list))
    }

    /// The aggregator's inputs on `tape` from plain slices: `x`, the initial states
    /// `(h0 [G·N, H], e0)` split from `inp.h0`, the spread masks and the alive column.
    ///
    /// # Shapes
    /// `inp.x [R, input]`, `inp.h0 [G·N, H + E]`, `inp.masks [L·G]`, `inp.alive [R]` with
    /// `R = L·G·N` → `x [R, input]`, `e0 [G·N, E]`, `masks [L, G·N]`, `alive [R, 1]`,
    /// `h0 [G·N, H]`.
    pub fn tape_inputs(&self, tape: &mut Tape<'_>, inp: &CommInput<'_>) -> (EncoderInput, Var) {
        let (l, g, n) = (inp.steps, inp.groups, inp.n);
        let rows = l * g * n;
        let x = tape.constant_slice([rows, self.input], inp.x);
        let h0 = tape.constant_slice([g * n, self.state_size()], inp.h0);
        let hp = tape.narrow(h0, 1, 0, self.hidden);
        let e0 = tape.narrow(h0, 1, self.hidden, self.aggregator.hidden);
        let mut spread = tape.alloc(Shape::new(&[l, g * n]));
        for (dst, &m) in spread.data_mut().chunks_exact_mut(n).zip(inp.masks) {
            dst.fill(m);
        }
        let masks = tape.constant_owned(spread);
        let alive = tape.constant_slice([rows, 1], inp.alive);
        (EncoderInput { dims: (l, g, n), x, e0, masks, alive }, hp)
    }

    /// The full forward, (M1)–(M7).
    ///
    /// # Shapes
    /// See [`CommInput`] (`h0 [G, N, H + E]`) and [`MasiaOutput`].
    pub fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        edges: Arc<EdgeList>,
    ) -> MasiaOutput {
        let (l, g, n) = (inp.steps, inp.groups, inp.n);
        let nd = n * self.aggregator.latent;
        let edges = self.senders(l * g, inp.visible, inp.alive, edges);
        let (enc_in, h0) = self.tape_inputs(tape, inp);
        // (M1)–(M4)
        let enc = self.aggregator.forward(tape, &enc_in, &edges);
        // (M5): the gate of every agent row times its team's latent.
        let gate = self.gate.forward(tape, enc_in.x);
        let gate = tape.sigmoid(gate);
        let gate = tape.reshape(gate, [l * g, n, nd]);
        let z = tape.reshape(enc.z, [l * g, 1, nd]);
        let m = tape.mul(gate, z);
        let m = tape.reshape(m, [l * g * n, nd]);
        // (M6)
        let ob = self.ob.forward_act(tape, enc_in.x, Activation::Relu);
        let u = tape.concat(&[ob, m], 1);
        let width = tape.shape(u).dims()[1];
        let u = tape.reshape(u, [l, g * n, width]);
        let (y, hp) = self.body.forward(tape, u, h0, enc_in.masks);
        let y = tape.reshape(y, [l * g * n, self.hidden]);
        // (M7)
        let logits = self.head.forward(tape, y);
        let hs = tape.concat(&[hp, enc.es], 2);
        MasiaOutput { logits, hs, enc, edges }
    }
}
