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
//! (D6) L_R = (1/M) Σ_m Σ_r w_r KL(α_i^{1m}(t) ‖ ᾱ_i^{1m}(t+1)) / Σ_r w_r      (DGN+R, `relation_kl` > 0)
//!      ᾱ_i^{1m}(t+1) = softmax_{j ∈ B_i(t)}(q_i^{1m}(t+1) · k_j^{1m}(t+1) / √d_k), held constant,
//!      w_r = active_i(t) · active_i(t+1) · [t+1 continues the episode]
//! ```
//! (D3) is the relation kernel of `Starcraft/DGN/model.py` (ReLU projections, masked softmax
//! over the neighbours and the agent itself); the heads, the output layer of (D4) and the
//! concatenation of every layer's features in (D5) are the paper's. A dead agent's rows get
//! `x = ReLU(b_o)` (no neighbours) and carry no loss weight. (D6) is the temporal relation
//! regularisation of DGN+R on the first relation layer: the attention a receiver gives its
//! neighbourhood of step `t` should change little at `t+1`; the original takes the `t+1`
//! attention from its target network, the port from the current one without a gradient
//! (the PPO chassis keeps no target actor).

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{Activation, Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::{CommConfig, CommGraph};
use super::model::{CommInput, CommOutput, rebuilt};
use crate::grdc::graph::reserve_dense;
use crate::mappo::{ActivationKind, ModelConfig, PolicyMlp, RecurrentBody};

/// One relation layer `p`, (D3)–(D4).
#[derive(Debug, Clone)]
pub struct RelationLayer {
    /// `W_q^{pm}, W_k^{pm}, W_v^{pm}` of every head `m`.
    pub heads: Vec<[Linear; 3]>,
    /// `W_o^p, b_o^p`.
    pub out: Linear,
}

/// Buffers of [`DgnActor::forward`] kept between forwards: the features of every layer, the
/// heads' outputs of one layer, and the first layer's queries and keys per head (what
/// [`DgnActor::temporal_kl`] reads).
#[derive(Debug, Default)]
pub struct DgnBuffers {
    features: Vec<Var>,
    heads: Vec<Var>,
    first: Vec<[Var; 2]>,
}

impl DgnBuffers {
    /// `(q, k)` of every head of the first relation layer of the last forward, (D3).
    pub fn first_layer(&self) -> &[[Var; 2]] {
        &self.first
    }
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
    reserve_dense(out, teams, n, n);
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
    /// first) and, with `keep`, each head's `(q, k)` appended to it. Returns `x^p` and the
    /// first head's weights.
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
        mut keep: Option<&mut Vec<[Var; 2]>>,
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
            if let Some(keep) = keep.as_deref_mut() {
                keep.push([q, k]);
            }
        }
        let cat = if vars.len() == 1 { vars[0] } else { tape.concat(vars, 1) };
        let y = layer.out.forward_act(tape, cat, Activation::Relu);
        (y, first.expect("at least one head"))
    }

    /// DGN+R's temporal relation term `L_R` of (D6) over the rows `r = (l·G + g)·N + i` of
    /// `L` steps of `G` teams (`None` when no row has a next step in its episode), averaged
    /// over the first layer's heads. `first` are those heads' `(q, k)` and `edges` the
    /// neighbourhoods of the forward ([`DgnBuffers::first_layer`], [`CommOutput::edges`]).
    ///
    /// # Shapes
    /// `q, k [L·G·N, d_k]` per head, `masks [L, G]`, `active [L, G, N]` → `[]`.
    #[allow(clippy::too_many_arguments)]
    pub fn temporal_kl(
        &self,
        tape: &mut Tape<'_>,
        first_layer: &[[Var; 2]],
        edges: &EdgeList,
        (l, g, n): (usize, usize, usize),
        masks: &[f32],
        active: &[f32],
    ) -> Option<Var> {
        let gn = g * n;
        let first = l.checked_sub(1)? * gn;
        if first_layer.is_empty() {
            return None;
        }
        let d = self.cfg.key_dim;
        // The neighbourhoods of step t as a dense [rows, N] mask, and the row weights w_r.
        let mut mask = vec![0.0f32; first * n];
        let mut weights = vec![0.0f32; first * n];
        let mut total = 0.0f64;
        for r in 0..first {
            for e in edges.range(r) {
                mask[r * n + edges.targets[e] as usize % n] = 1.0;
            }
            let w = active[r] * active[r + gn] * masks[r / n + g];
            if w > 0.0 {
                weights[r * n..(r + 1) * n].fill(w);
                total += f64::from(w);
            }
        }
        if total == 0.0 {
            return None;
        }
        let norm = (1.0 / (total * first_layer.len() as f64)) as f32;
        weights.iter_mut().for_each(|w| *w *= norm);
        let m = tape.constant_slice([first, n], &mask);
        let wv = tape.constant_slice([first, n], &weights);
        let scale = 1.0 / (d as f32).sqrt();
        let mut sum: Option<Var> = None;
        for &[q, k] in first_layer {
            let q = tape.reshape(q, [l * g, n, d]);
            let k = tape.reshape(k, [l * g, n, d]);
            let scores = tape.bmm_t(q, k, false, true);
            let scores = tape.reshape(scores, [l * gn, n]);
            let scores = tape.scale(scores, scale);
            let now = tape.narrow(scores, 0, 0, first);
            let next = tape.narrow(scores, 0, gn, first);
            let lp_next = tape.log_softmax(next, Some(m));
            let lp_next = tape.data(lp_next).to_vec();
            let lp_next = tape.constant_slice([first, n], &lp_next);
            let lp_now = tape.log_softmax(now, Some(m));
            let p_now = tape.softmax(now, Some(m));
            let diff = tape.sub(lp_now, lp_next);
            let kl = tape.mul(p_now, diff);
            let kl = tape.mul(kl, wv);
            let kl = tape.sum(kl);
            sum = Some(match sum {
                Some(s) => tape.add(s, kl),
                None => kl,
            });
        }
        sum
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
        let DgnBuffers { features, heads, first } = bufs;
        first.clear();
        features.clear();
        features.push(h);
        let mut xp = h;
        let mut weights = None;
        for (p, layer) in self.layers.iter().enumerate() {
            let keep = (p == 0).then_some(&mut *first);
            let (y, w) = self.relation(tape, layer, xp, &edges, heads, keep);
            features.push(y);
            weights = Some(w);
            xp = y;
        }
        // (D5)
        let pin = tape.concat(features, 1);
        let logits = self.policy.forward(tape, pin);
        CommOutput { h, hs, u: xp, weights, logits, gate_logits: None, edges }
    }
}
