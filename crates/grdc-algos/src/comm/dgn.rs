//! DGN's actor (Jiang et al., *Graph Convolutional Reinforcement Learning*, ICLR 2020) on the
//! MAPPO chassis: relation layers of multi-head attention over each agent's neighbourhood
//! with a self loop, for all agents of `G` teams over `L` steps (rows `r = (l·G + g)·N + i`).
//!
//! ```text
//! (D1) h_i = LN(GRU(MLP(LN(o_i)), h_i^{t−1}))                  MAPPO's recurrent body
//! (D2) B_i = {i} ∪ E_i for a living i (E_i of (C2)), B_i = ∅ for a dead i
//! (D3) q^{pm} = ReLU(W_q^{pm} x^{p−1}),  k^{pm} = ReLU(W_k^{pm} x^{p−1}),  v^{pm} = ReLU(W_v^{pm} x^{p−1})
//!      α_ij^{pm} = softmax_{j ∈ B_i}(q_i^{pm} · k_j^{pm} / √d_k)      heads m = 1..M
//! (D4) x_i^p = ReLU(W_o^p [‖_m Σ_{j ∈ B_i} α_ij^{pm} v_j^{pm}] + b_o^p),  x^0 = h,  p = 1..P
//! (D5) logits_i = W_2 LN(act(W_1 [h_i ‖ x_i^1 ‖ … ‖ x_i^P]))
//! ```
//! (D3) is the relation kernel of `Starcraft/DGN/model.py` (ReLU projections, masked softmax
//! over the neighbours and the agent itself); the heads, the output layer of (D4) and the
//! concatenation of every layer's features in (D5) are the paper's. A dead agent's rows get
//! `x = ReLU(b_o)` (no neighbours) and carry no loss weight.

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{Activation, Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::{CommConfig, CommGraph};
use super::model::{CommInput, CommOutput, rebuilt};
use crate::mappo::{ActivationKind, ModelConfig, PolicyMlp, RecurrentBody};

/// One relation layer `p`, (D3)–(D4).
#[derive(Debug, Clone)]
pub struct RelationLayer {
    /// `W_q^{pm}, W_k^{pm}, W_v^{pm}` of every head `m`.
    pub heads: Vec<[Linear; 3]>,
    /// `W_o^p, b_o^p`.
    pub out: Linear,
}

/// Buffers of [`DgnActor::forward`] kept between forwards: the features of every layer and
/// the heads' outputs of one layer.
#[derive(Debug, Default)]
pub struct DgnBuffers {
    features: Vec<Var>,
    heads: Vec<Var>,
}

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct DgnActor {
    /// The trajectory encoder, (D1).
    pub body: RecurrentBody,
    /// The relation layers.
    pub layers: Vec<RelationLayer>,
    /// Policy MLP, (D5).
    pub policy: PolicyMlp,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    cfg: CommConfig,
}

/// The neighbourhoods `B_i` of (D2) from `visible [T, N, N]` and `alive [T, N]` into `out`:
/// the agent itself first, then its senders in agent order.
pub fn neighbourhoods(
    graph: CommGraph,
    teams: usize,
    n: usize,
    visible: &[f32],
    alive: &[f32],
    out: &mut EdgeList,
) {
    assert_eq!(alive.len(), teams * n, "neighbourhoods: alive has {} values", alive.len());
    assert_eq!(
        visible.len(),
        teams * n * n,
        "neighbourhoods: visible has {} values",
        visible.len()
    );
    out.clear();
    if n <= 64 {
        out.reserve_total(teams * n * n);
    }
    for g in 0..teams {
        let al = &alive[g * n..(g + 1) * n];
        let vis = &visible[g * n * n..(g + 1) * n * n];
        for i in 0..n {
            if al[i] > 0.5 {
                out.push((g * n + i) as u32);
                for j in (0..n).filter(|&j| j != i && al[j] > 0.5) {
                    let seen = vis[i * n + j] > 0.5 || vis[j * n + i] > 0.5;
                    if graph == CommGraph::All || seen {
                        out.push((g * n + j) as u32);
                    }
                }
            }
            out.end_row();
        }
    }
}

impl DgnActor {
    /// Register the actor under `actor.*` in `store`.
    pub fn new(
        store: &mut ParamStore,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &CommConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let h = model.hidden;
        let d = cfg.key_dim;
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let gain = ActivationKind::Relu.gain();
        let layers = (0..cfg.passes)
            .map(|p| {
                let heads = (0..cfg.heads)
                    .map(|m| {
                        let name = |w: &str| format!("actor.relation.{p}.head.{m}.{w}");
                        [
                            Linear::new(store, &name("q"), h, d, gain, rng),
                            Linear::new(store, &name("k"), h, d, gain, rng),
                            Linear::new(store, &name("v"), h, d, gain, rng),
                        ]
                    })
                    .collect();
                let out_name = format!("actor.relation.{p}.out");
                RelationLayer {
                    heads,
                    out: Linear::new(store, &out_name, cfg.heads * d, h, gain, rng),
                }
            })
            .collect();
        let pi_in = h * (1 + cfg.passes);
        let policy = PolicyMlp::new(store, pi_in, n_actions, model, rng);
        Self { body, layers, policy, hidden: h, input, cfg: cfg.clone() }
    }

    /// One relation layer, (D3)–(D4), with the heads' outputs collected in `vars` (emptied
    /// first). Returns `x^p` and the first head's weights.
    ///
    /// # Shapes
    /// `x [R, H]` → `[R, H]`, weights `[E]`.
    pub fn relation(
        &self,
        tape: &mut Tape<'_>,
        layer: &RelationLayer,
        x: Var,
        edges: &Arc<EdgeList>,
        vars: &mut Vec<Var>,
    ) -> (Var, Var) {
        let scale = 1.0 / (self.cfg.key_dim as f32).sqrt();
        vars.clear();
        let mut first = None;
        for [wq, wk, wv] in &layer.heads {
            let q = wq.forward_act(tape, x, Activation::Relu);
            let k = wk.forward_act(tape, x, Activation::Relu);
            let v = wv.forward_act(tape, x, Activation::Relu);
            let (o, w) = tape.edge_attention(q, k, v, edges, None, scale);
            first.get_or_insert(w);
            vars.push(o);
        }
        let cat = if vars.len() == 1 { vars[0] } else { tape.concat(vars, 1) };
        let y = layer.out.forward_act(tape, cat, Activation::Relu);
        (y, first.expect("at least one head"))
    }

    /// The full forward, (D1)–(D5), with the neighbourhoods built into `edges` (a list nothing
    /// else holds, or a new one is made) and the concatenations collected in `bufs`, so a
    /// rollout step allocates nothing once both have grown.
    ///
    /// # Shapes
    /// See [`CommInput`] and [`CommOutput`] (`u` is the last layer's `x^P`, `weights` the
    /// first head's of the last layer); `R = L·G·N`.
    pub fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        edges: Arc<EdgeList>,
        bufs: &mut DgnBuffers,
    ) -> CommOutput {
        let (l, g, n) = (inp.steps, inp.groups, inp.n);
        // (D1)
        let (h, hs) =
            self.body.forward_teams(tape, (l, g, n), self.input, inp.x, inp.h0, inp.masks);
        // (D2)
        let graph = self.cfg.graph;
        let edges =
            rebuilt(edges, |list| neighbourhoods(graph, l * g, n, inp.visible, inp.alive, list));
        // (D3)–(D4)
        let DgnBuffers { features, heads } = bufs;
        features.clear();
        features.push(h);
        let mut xp = h;
        let mut weights = None;
        for layer in &self.layers {
            let (y, w) = self.relation(tape, layer, xp, &edges, heads);
            features.push(y);
            weights = Some(w);
            xp = y;
        }
        // (D5)
        let pin = tape.concat(features, 1);
        let logits = self.policy.forward(tape, pin);
        CommOutput { h, hs, u: xp, weights, logits, edges }
    }
}
