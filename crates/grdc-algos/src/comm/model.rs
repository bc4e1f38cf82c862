//! The actor of the communication baselines on the MAPPO chassis, for all agents of `G`
//! teams over `L` steps (rows `r = (l·G + g)·N + i`).
//!
//! ```text
//! (C1) h_i = LN(GRU(MLP(LN(o_i)), h_i^{t−1}))                     MAPPO's recurrent body
//! (C2) E_i = {j ≠ i : i, j alive}  (graph = "all"),  or i's interaction graph ("visible")
//! (C3) CommNet: c_i^p = mean_{j ∈ E_i} u_j^{p−1}                   (c_i^p = 0 if E_i = ∅)
//! (C4) TarMAC:  α_ij^p = softmax_{j ∈ E_i}(q_i^p · k_j^p / √d_k),  c_i^p = Σ_j α_ij^p v_j^p,
//!               q^p = W_q^p u^{p−1}, k^p = W_k^p u^{p−1}, v^p = W_v^p u^{p−1}
//! (C5) u_i^p = tanh(h_i + W_u^p u_i^{p−1} + W_c^p c_i^p),  u^0 = h,  p = 1..P
//! (C6) logits_i = W_2 LN(act(W_1 [h_i ‖ u_i^P]))
//! (C7) IC3Net: γ_i^t ~ softmax(W_γ [h_i ‖ u_i^P] + b_γ) ∈ {0 silent, 1 talk}, and (C3) reads
//!      c_i^p = γ_i^{t−1} Σ_{j ∈ E_i} γ_j^{t−1} u_j^{p−1} / |E_i|   (γ^{−1} = 0 at an episode start)
//! (C8) TarMAC with the gate (`gate = true`): (C4) on γ^{t−1} ⊙ u^{p−1}, i.e. q_i, k_j, v_j
//!      from the gated states
//! ```
//! (C8) is XuanCe's `use_gate` (its TarMAC inherits IC3Net's module and multiplies the
//! messages by the gates before the query, key and value layers, which have no bias here):
//! a silent sender keeps its share of the softmax with a zero key and sends a zero value,
//! and a silent receiver's zero query attends uniformly.
//! (C5) is CommNet's update with its skip connection (Sukhbaatar et al. 2016, the
//! `tanh(x + f(h) + c)` of IC3Net's `comm.py`); TarMAC uses the same update, so the two
//! methods differ only in how the messages are aggregated: CommNet broadcasts the mean,
//! TarMAC's receivers weight the senders by signature–query attention. IC3Net is CommNet
//! with a talk/silent gate (C7), an action of its own sampled with the env action; the gate
//! chosen at `t − 1` takes the agent off the channel at `t`: it neither sends nor receives
//! (IC3Net's `comm_action_mask` folded into the alive mask, "act as dead for comm
//! purposes", which `comm.py` applies to senders and to receivers; the mean still divides
//! by every living teammate, as `comm_mode = avg` does). Messages are those of
//! the same step (porting rule C5 of spec `baselines.md`): they read the GRU output of this
//! step and do not enter the recurrence, as GRDC's messages.

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::{CommConfig, CommGraph};
use crate::grdc::graph::{living_pair_edges, neighbour_edges};
use crate::mappo::{ModelConfig, PolicyMlp, RecurrentBody};
use crate::policy::{ChunkBatch, StepInput};

/// `edges` emptied and filled by `build`: in place when nothing else holds the list (a
/// rollout step then allocates nothing), else in a new list.
pub(crate) fn rebuilt(
    mut edges: Arc<EdgeList>,
    build: impl FnOnce(&mut EdgeList),
) -> Arc<EdgeList> {
    match Arc::get_mut(&mut edges) {
        Some(list) => build(list),
        None => {
            let mut list = EdgeList::new();
            build(&mut list);
            edges = Arc::new(list);
        }
    }
    edges
}

/// How the messages of a round are aggregated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommMethod {
    /// The mean over the senders, (C3).
    CommNet,
    /// Signature–query attention over the senders, (C4).
    TarMac,
    /// DGN's relation layers (module `dgn`).
    Dgn,
    /// CommNet's mean with IC3Net's talk/silent gate, (C7).
    Ic3Net,
}

impl CommMethod {
    /// The algorithm name (`commnet`, `tarmac`).
    pub fn name(self) -> &'static str {
        match self {
            Self::CommNet => "commnet",
            Self::TarMac => "tarmac",
            Self::Dgn => "dgn",
            Self::Ic3Net => "ic3net",
        }
    }

    /// The method of an algorithm name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "commnet" => Some(Self::CommNet),
            "tarmac" => Some(Self::TarMac),
            "dgn" => Some(Self::Dgn),
            "ic3net" => Some(Self::Ic3Net),
            _ => None,
        }
    }
}

/// The parameters of one communication round `p`.
#[derive(Debug, Clone)]
pub struct Round {
    /// `W_q^p, W_k^p, W_v^p` of (C4) (TarMAC only).
    pub attention: Option<[Linear; 3]>,
    /// `W_u^p` of (C5) (with the round's bias).
    pub update: Linear,
    /// `W_c^p` of (C5).
    pub message: Linear,
}

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct CommActor {
    /// The trajectory encoder, (C1).
    pub body: RecurrentBody,
    /// The rounds, (C3)–(C5).
    pub rounds: Vec<Round>,
    /// Policy MLP, (C6).
    pub policy: PolicyMlp,
    /// `W_γ, b_γ` of IC3Net's gate, (C7) (`2H → 2`; TarMAC's with `gate = true`).
    pub gate: Option<Linear>,
    /// The aggregation.
    pub method: CommMethod,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    cfg: CommConfig,
}

/// Per-step inputs of the team actors ([`CommActor::forward`], DGN's and MASIA's) for `L`
/// steps of `G` teams of `N` agents.
///
/// # Shapes
/// `x [L, G, N, In]`, `visible [L, G, N, N]`, `alive [L, G, N]`, `masks [L, G]` (0 where a
/// step starts an episode), `h0 [G, N, Ha]` (the actor's recurrent states: `H` values for
/// CommNet, TarMAC and DGN, `[h ‖ e]` for MASIA).
#[derive(Debug, Clone, Copy)]
pub struct CommInput<'a> {
    /// Steps `L`.
    pub steps: usize,
    /// Teams `G`.
    pub groups: usize,
    /// Agents per team `N`.
    pub n: usize,
    /// Actor inputs.
    pub x: &'a [f32],
    /// Visibility (`i` observes `j`).
    pub visible: &'a [f32],
    /// Alive flags.
    pub alive: &'a [f32],
    /// Episode-continuation masks.
    pub masks: &'a [f32],
    /// Initial recurrent states.
    pub h0: &'a [f32],
}

impl<'a> CommInput<'a> {
    /// The inputs of a rollout step of `input.num_envs` teams of `n` agents (`L = 1`), with
    /// the actor inputs `x`.
    pub fn of_step(input: &StepInput<'a>, n: usize, x: &'a [f32]) -> Self {
        Self {
            steps: 1,
            groups: input.num_envs,
            n,
            x,
            visible: input.visible,
            alive: input.alive,
            masks: input.masks,
            h0: input.h_actor,
        }
    }

    /// The inputs of the chunks of `batch` (teams of `n` agents), with the actor inputs `x`.
    pub fn of_batch(batch: &'a ChunkBatch, n: usize, x: &'a [f32]) -> Self {
        Self {
            steps: batch.len,
            groups: batch.chunks,
            n,
            x,
            visible: &batch.visible,
            alive: &batch.alive,
            masks: &batch.masks,
            h0: &batch.h_actor0,
        }
    }
}

/// Values of one forward (vars on the caller's tape; `R = L·G·N`).
#[derive(Debug, Clone)]
pub struct CommOutput {
    /// `h [R, H]`, (C1).
    pub h: Var,
    /// Raw GRU states `[L, G·N, H]` (the recurrent state to store).
    pub hs: Var,
    /// `u^P [R, H]`, (C5).
    pub u: Var,
    /// The attention weights of the last round per edge of `edges` (TarMAC; DGN: its first
    /// head).
    pub weights: Option<Var>,
    /// Action logits `[R, A]`, (C6).
    pub logits: Var,
    /// IC3Net's gate logits `[R, 2]`, (C7).
    pub gate_logits: Option<Var>,
    /// The senders `E_i` of every row, (C2).
    pub edges: Arc<EdgeList>,
}

impl CommActor {
    /// Register the actor of `method` (CommNet or TarMAC; DGN is `super::dgn::DgnActor`)
    /// under `actor.*` in `store`.
    pub fn new(
        store: &mut ParamStore,
        method: CommMethod,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &CommConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        assert!(method != CommMethod::Dgn, "CommActor: DGN is DgnActor");
        let h = model.hidden;
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let rounds = (0..cfg.passes)
            .map(|p| {
                let name = |what: &str| format!("actor.comm.{p}.{what}");
                let attention = (method == CommMethod::TarMac).then(|| {
                    let d = cfg.key_dim;
                    [
                        Linear::with_bias(store, &name("q"), h, d, 1.0, false, rng),
                        Linear::with_bias(store, &name("k"), h, d, 1.0, false, rng),
                        Linear::with_bias(store, &name("v"), h, h, 1.0, false, rng),
                    ]
                });
                Round {
                    attention,
                    update: Linear::new(store, &name("update"), h, h, 1.0, rng),
                    message: Linear::with_bias(store, &name("message"), h, h, 1.0, false, rng),
                }
            })
            .collect();
        let policy = PolicyMlp::new(store, 2 * h, n_actions, model, rng);
        let gated = method == CommMethod::Ic3Net || (method == CommMethod::TarMac && cfg.gate);
        let gate =
            gated.then(|| Linear::new(store, "actor.comm.gate", 2 * h, 2, model.policy_gain, rng));
        Self { body, rounds, policy, gate, method, hidden: h, input, cfg: cfg.clone() }
    }

    /// The senders `E_i` of (C2) into `out`.
    ///
    /// # Shapes
    /// `visible [T, N, N]`, `alive [T, N]` for `T = L·G` teams.
    pub fn senders(
        &self,
        teams: usize,
        n: usize,
        visible: &[f32],
        alive: &[f32],
        out: &mut EdgeList,
    ) {
        match self.cfg.graph {
            CommGraph::All => living_pair_edges(teams, n, alive, out),
            CommGraph::Visible => neighbour_edges(teams, n, visible, alive, out),
        }
    }

    /// The aggregated messages `c^p` of round `round`, (C3)–(C4), and TarMAC's weights.
    ///
    /// # Shapes
    /// `u [R, H]` → `c [R, H]`, `weights [E]`.
    pub fn aggregate(
        &self,
        tape: &mut Tape<'_>,
        round: &Round,
        u: Var,
        edges: &Arc<EdgeList>,
    ) -> (Var, Option<Var>) {
        match &round.attention {
            None => (tape.edge_mean(u, edges), None),
            Some([wq, wk, wv]) => {
                let q = wq.forward(tape, u);
                let k = wk.forward(tape, u);
                let v = wv.forward(tape, u);
                let scale = 1.0 / (self.cfg.key_dim as f32).sqrt();
                let (c, w) = tape.edge_attention(q, k, v, edges, None, scale);
                (c, Some(w))
            }
        }
    }

    /// The full forward, (C1)–(C6), with the sender lists built into `edges` (a list nothing
    /// else holds, or a new one is made).
    ///
    /// # Shapes
    /// See [`CommInput`] and [`CommOutput`]; `R = L·G·N`.
    pub fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        edges: Arc<EdgeList>,
    ) -> CommOutput {
        self.forward_with(tape, inp, inp.h0, None, edges)
    }

    /// [`CommActor::forward`] from the body's states `h0 [G, N, H]` (IC3Net's recurrent
    /// state also holds the last gate), with the senders' gates `gates [R]` of (C7) where
    /// given.
    ///
    /// # Shapes
    /// See [`CommInput`] and [`CommOutput`]; `h0 [G, N, H]`, `gates [R]`, `R = L·G·N`.
    pub fn forward_with(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        h0: &[f32],
        gates: Option<&[f32]>,
        edges: Arc<EdgeList>,
    ) -> CommOutput {
        let (l, g, n) = (inp.steps, inp.groups, inp.n);
        // (C1)
        let (h, hs) = self.body.forward_teams(tape, (l, g, n), self.input, inp.x, h0, inp.masks);
        // (C2)
        let edges = rebuilt(edges, |list| self.senders(l * g, n, inp.visible, inp.alive, list));
        let gates = gates.map(|v| tape.constant_slice([l * g * n, 1], v));
        // (C3)–(C5)
        let mut u = h;
        let mut weights = None;
        for round in &self.rounds {
            let sent = match gates {
                Some(gv) => tape.mul(u, gv),
                None => u,
            };
            let (c, w) = self.aggregate(tape, round, sent, &edges);
            // (C7): a silent receiver hears nothing. (C8) leaves receivers as they are.
            let c = match gates {
                Some(gv) if round.attention.is_none() => tape.mul(c, gv),
                _ => c,
            };
            weights = w;
            let self_term = round.update.forward(tape, u);
            let message = round.message.forward(tape, c);
            let s = tape.add(h, self_term);
            let s = tape.add(s, message);
            u = tape.tanh(s);
        }
        // (C6)
        let pin = tape.concat(&[h, u], 1);
        let logits = self.policy.forward(tape, pin);
        // (C7)
        let gate_logits = self.gate.as_ref().map(|gate| gate.forward(tape, pin));
        CommOutput { h, hs, u, weights, logits, gate_logits, edges }
    }
}
