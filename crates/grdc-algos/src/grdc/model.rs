//! GRDC's decentralised actor: the per-step forward of spec §1 for all agents of `G` teams
//! over `L` steps (rows `r = (l·G + g)·N + i`).
//!
//! ```text
//! (A1) h_i = LN(GRU(MLP(LN(o_i)), h_i^{t−1}))                        trajectory encoder f_en
//! (A2) ω_ij = softmax_{j ∈ G_i}(q_i·k_j · s),  x_i = Σ_j ω_ij v_j    paper eq. (1); x_i = 0 if G_i = ∅
//! (A3) z_i = [h_i ‖ x_i]                                              (z_i = h_i without the graph)
//! (A4) l_ik = z_i · P_k (active k),  r_i = GumbelSoftmax_hard(l_i, τ)  paper eq. (2); argmax l_i greedy
//! (A5) m_ij = r_i · r_j (j ≠ i, both alive)                           same-role indicator
//! (A6) ω^ρ_ij = m_ij e^{q^ρ_i·k^ρ_j s} / Σ_l m_il e^{q^ρ_i·k^ρ_l s},  β_i = Σ_j ω^ρ_ij h_j   paper eq. (3)
//! (A7) logits_i = W_2 LN(act(W_1 [h_i ‖ β_i]))                        (β_i = r_i P without comm)
//! ```
//! `s = 1` (unscaled, as the paper) or `1/√H` with `scaled_attention`; `act` is
//! `model.activation`. (A1)–(A7) number the steps of this forward; "paper eq." cites the
//! equations of the GRDC paper.

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{Linear, ParamId, ParamStore, Shape, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::{CommKind, GrdcConfig};
use super::graph::{RoleBuckets, living_pair_edges, neighbour_edges, same_role_edges};
use crate::mappo::{ModelConfig, PolicyMlp, RecurrentBody};

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct GrdcActor {
    /// Trajectory encoder `f_en`, (A1).
    pub body: RecurrentBody,
    /// `W_Q, W_K, W_V` of the interaction attention, (A2) = paper eq. (1) (absent without the
    /// graph).
    pub graph: Option<[Linear; 3]>,
    /// Prototype matrix `P [K, D]`, `D = 2H` (or `H` without the graph).
    pub prototypes: ParamId,
    /// `W_Q^ρ, W_K^ρ` of the intra-role attention, (A6) = paper eq. (3).
    pub comm: [Linear; 2],
    /// Policy MLP, (A7).
    pub policy: PolicyMlp,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Prototype dimension `D`.
    pub proto_dim: usize,
    /// Number of prototypes `K`.
    pub k: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    /// Actions `A`.
    pub n_actions: usize,
    cfg: GrdcConfig,
}

/// Per-step inputs of [`GrdcActor::forward`] for `L` steps of `G` teams of `N` agents.
///
/// # Shapes
/// `x [L, G, N, In]` (actor inputs), `visible [L, G, N, N]`, `alive [L, G, N]`, `masks [L, G]`
/// (0 where a step starts an episode), `h0 [G, N, H]`, `noise [L·G·N, K]` (standard Gumbel;
/// `None` = greedy roles).
#[derive(Debug, Clone, Copy)]
pub struct ActorInput<'a> {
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
    /// Initial GRU states.
    pub h0: &'a [f32],
    /// Gumbel noise, or `None` for greedy roles.
    pub noise: Option<&'a [f32]>,
    /// Active prototypes `[K]` (1 = active).
    pub active: &'a [f32],
    /// Use the sparse (same-role) communication edges.
    pub sparse: bool,
}

/// Buffers of [`GrdcActor::forward_with`] kept between forwards (role indices, edge lists,
/// role buckets), so a rollout step allocates nothing once they have grown. Hand the output
/// back with [`ActorScratch::reclaim`] when done with it.
#[derive(Debug, Default)]
pub struct ActorScratch {
    role_index: Vec<u32>,
    graph_edges: Option<Arc<EdgeList>>,
    comm_edges: Option<Arc<EdgeList>>,
    buckets: RoleBuckets,
}

impl ActorScratch {
    /// Take back the buffers of a forward's output.
    pub fn reclaim(&mut self, out: ActorOutput) {
        self.role_index = out.role_index;
        self.graph_edges = Some(out.graph_edges);
        self.comm_edges = Some(out.comm_edges);
    }

    /// An emptied edge list: the kept one when nothing else holds it (a tape that recorded
    /// a backward still may), else a new one.
    fn edges(slot: &mut Option<Arc<EdgeList>>) -> Arc<EdgeList> {
        if let Some(mut e) = slot.take()
            && let Some(list) = Arc::get_mut(&mut e)
        {
            list.clear();
            return e;
        }
        Arc::new(EdgeList::new())
    }
}

/// Values of one forward (vars on the caller's tape; `R = L·G·N`).
#[derive(Debug, Clone)]
pub struct ActorOutput {
    /// `h [R, H]`, (A1).
    pub h: Var,
    /// Raw GRU states `[L, G·N, H]` (the recurrent state to store).
    pub hs: Var,
    /// Interaction-attention weights per edge of `graph_edges` (absent without the graph).
    pub graph_weights: Option<Var>,
    /// `z [R, D]`, (A3).
    pub z: Var,
    /// Role logits `[R, K]` (inactive entries are ignored by the masked ops).
    pub role_logits: Var,
    /// The soft Gumbel sample `[R, K]` (absent when greedy).
    pub soft: Option<Var>,
    /// Straight-through one-hot roles `[R, K]`, (A4) = paper eq. (2).
    pub roles: Var,
    /// Hard role index per row.
    pub role_index: Vec<u32>,
    /// `β [R, H]` (or `[R, D]` without comm), (A6) = paper eq. (3).
    pub beta: Var,
    /// Intra-role weights per edge of `comm_edges` (absent without comm).
    pub comm_weights: Option<Var>,
    /// Action logits `[R, A]`, (A7).
    pub logits: Var,
    /// The interaction graph.
    pub graph_edges: Arc<EdgeList>,
    /// The communication edges.
    pub comm_edges: Arc<EdgeList>,
}

impl GrdcActor {
    /// Register the actor under `actor.*` in `store`.
    pub fn new(
        store: &mut ParamStore,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &GrdcConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let h = model.hidden;
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let lin = |store: &mut ParamStore, name: &str, rng: &mut ChaCha8Rng| {
            Linear::with_bias(store, name, h, h, 1.0, false, rng)
        };
        let graph = cfg.graph.then(|| {
            [
                lin(store, "actor.graph.q", rng),
                lin(store, "actor.graph.k", rng),
                lin(store, "actor.graph.v", rng),
            ]
        });
        let proto_dim = if cfg.graph { 2 * h } else { h };
        let k = cfg.prototypes;
        let prototypes = store.add(
            "actor.prototypes",
            grdc_nn::params::orthogonal(k, proto_dim, cfg.prototype_gain, rng),
        );
        let comm = [lin(store, "actor.comm.q", rng), lin(store, "actor.comm.k", rng)];
        let beta_dim = match cfg.comm {
            CommKind::Message => h,
            CommKind::Prototype => proto_dim,
        };
        let policy = PolicyMlp::new(store, h + beta_dim, n_actions, model, rng);
        Self {
            body,
            graph,
            prototypes,
            comm,
            policy,
            hidden: h,
            proto_dim,
            k,
            input,
            n_actions,
            cfg: cfg.clone(),
        }
    }

    fn scale(&self) -> f32 {
        if self.cfg.scaled_attention { 1.0 / (self.hidden as f32).sqrt() } else { 1.0 }
    }

    /// Neighbourhood context `x_i` of (A2) (paper eq. (1)) over the interaction graph
    /// (`None` without the graph). Returns `(x, weights per edge)`.
    ///
    /// # Shapes
    /// `h [R, H]` → `x [R, H]`, `weights [E]`.
    pub fn interaction_context(
        &self,
        tape: &mut Tape<'_>,
        h: Var,
        edges: &Arc<EdgeList>,
    ) -> Option<(Var, Var)> {
        let [wq, wk, wv] = self.graph.as_ref()?;
        let q = wq.forward(tape, h);
        let kk = wk.forward(tape, h);
        let v = wv.forward(tape, h);
        Some(tape.edge_attention(q, kk, v, edges, None, self.scale()))
    }

    /// Intra-role message `β_i` of (A5)–(A6) (paper eq. (3)) over communication `edges`,
    /// with coefficients `m_ij = r_i · r_j`. Returns `(β, weights per edge)`.
    ///
    /// # Shapes
    /// `h [R, H]`, `roles [R, K]` → `β [R, H]`, `weights [E]`.
    pub fn intra_role_message(
        &self,
        tape: &mut Tape<'_>,
        h: Var,
        roles: Var,
        edges: &Arc<EdgeList>,
    ) -> (Var, Var) {
        let c = tape.edge_dot(roles, roles, edges);
        let q = self.comm[0].forward(tape, h);
        let kk = self.comm[1].forward(tape, h);
        tape.edge_attention(q, kk, h, edges, Some(c), self.scale())
    }

    /// The full forward, (A1)–(A7).
    ///
    /// # Shapes
    /// See [`ActorInput`] and [`ActorOutput`]; `R = L·G·N`.
    pub fn forward(&self, tape: &mut Tape<'_>, inp: &ActorInput<'_>) -> ActorOutput {
        self.forward_with(tape, inp, &mut ActorScratch::default())
    }

    /// [`GrdcActor::forward`] reusing the buffers of `scratch`.
    ///
    /// # Shapes
    /// As [`GrdcActor::forward`].
    pub fn forward_with(
        &self,
        tape: &mut Tape<'_>,
        inp: &ActorInput<'_>,
        scratch: &mut ActorScratch,
    ) -> ActorOutput {
        let (l, g, n) = (inp.steps, inp.groups, inp.n);
        let k = self.k;
        let rows = l * g * n;
        let teams = l * g;
        assert_eq!(
            inp.active.len(),
            k,
            "GrdcActor: {} active flags for {k} prototypes",
            inp.active.len()
        );
        // (A1) trajectory encoder.
        let (h, hs) =
            self.body.forward_teams(tape, (l, g, n), self.input, inp.x, inp.h0, inp.masks);
        // (A2)–(A3) interaction attention over G_i.
        let mut graph_edges = ActorScratch::edges(&mut scratch.graph_edges);
        let ge = Arc::get_mut(&mut graph_edges).expect("a fresh edge list");
        neighbour_edges(teams, n, inp.visible, inp.alive, ge);
        let (z, graph_weights) = match self.interaction_context(tape, h, &graph_edges) {
            Some((xi, w)) => (tape.concat(&[h, xi], 1), Some(w)),
            None => (h, None),
        };
        // (A4) prototype matching.
        let p = tape.param(self.prototypes);
        let role_logits = tape.linear(z, p, None);
        let mut mask_rows = tape.alloc(Shape::new(&[rows, k]));
        for dst in mask_rows.data_mut().chunks_exact_mut(k) {
            dst.copy_from_slice(inp.active);
        }
        let mask = tape.constant_owned(mask_rows);
        let (roles, soft) = match inp.noise {
            Some(noise) => {
                assert_eq!(
                    noise.len(),
                    rows * k,
                    "GrdcActor: noise has {} values for [{rows}, {k}]",
                    noise.len()
                );
                let nv = tape.constant_slice([rows, k], noise);
                let roles = tape.gumbel_softmax(role_logits, nv, self.cfg.tau, true, Some(mask));
                let noisy = tape.add(role_logits, nv);
                let noisy = tape.scale(noisy, 1.0 / self.cfg.tau);
                let soft = tape.softmax(noisy, Some(mask));
                (roles, Some(soft))
            }
            None => (greedy_roles(tape, role_logits, inp.active), None),
        };
        let mut role_index = std::mem::take(&mut scratch.role_index);
        role_index.clear();
        role_index.extend(tape.data(roles).chunks_exact(k).map(|r| grdc_nn::ops::argmax(r) as u32));
        // (A5)–(A6) intra-role communication.
        let mut comm_edges = ActorScratch::edges(&mut scratch.comm_edges);
        let ce = Arc::get_mut(&mut comm_edges).expect("a fresh edge list");
        if inp.sparse {
            same_role_edges(teams, n, k, &role_index, inp.alive, &mut scratch.buckets, ce);
        } else {
            living_pair_edges(teams, n, inp.alive, ce);
        }
        let (beta, comm_weights) = match self.cfg.comm {
            CommKind::Message => {
                let (b, w) = self.intra_role_message(tape, h, roles, &comm_edges);
                (b, Some(w))
            }
            CommKind::Prototype => (tape.matmul(roles, p), None),
        };
        // (A7) policy.
        let pin = tape.concat(&[h, beta], 1);
        let logits = self.policy.forward(tape, pin);
        ActorOutput {
            h,
            hs,
            graph_weights,
            z,
            role_logits,
            soft,
            roles,
            role_index,
            beta,
            comm_weights,
            logits,
            graph_edges,
            comm_edges,
        }
    }
}

/// One-hot of the argmax of the active logits (no gradient): greedy roles.
fn greedy_roles(tape: &mut Tape<'_>, logits: Var, active: &[f32]) -> Var {
    let k = active.len();
    let shape = Shape::new(&[tape.shape(logits).numel() / k, k]);
    let mut out = tape.alloc(shape);
    let data = tape.data(logits);
    for (row, o) in data.chunks_exact(k).zip(out.data_mut().chunks_exact_mut(k)) {
        o.fill(0.0);
        let mut best = usize::MAX;
        for j in 0..k {
            if active[j] > 0.5 && (best == usize::MAX || row[j] > row[best]) {
                best = j;
            }
        }
        if best != usize::MAX {
            o[best] = 1.0;
        }
    }
    tape.constant_owned(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{A, H, N, O, model, obs, visibility};
    use rand::SeedableRng;

    /// The soft sample at `τ = 0.5` is `softmax((l + g)/τ)` over the active prototypes for
    /// the noise `g` passed in, 0 on the inactive one; the hard role is its argmax.
    #[test]
    fn soft_roles_are_the_softmax_of_noisy_logits_divided_by_tau() {
        let cfg = GrdcConfig { tau: 0.5, ..GrdcConfig::default() };
        let k = cfg.prototypes;
        let mut store = ParamStore::new();
        let actor =
            GrdcActor::new(&mut store, O, A, &model(), &cfg, &mut ChaCha8Rng::seed_from_u64(3));
        let mut tape = Tape::inference(&store);
        let noise: Vec<f32> = (0..N * k).map(|i| (i as f32 * 1.37).sin() * 1.5).collect();
        let mut active = vec![1.0; k];
        active[3] = 0.0;
        let (x, vis, h0) = (obs(1, 0.5), visibility(), vec![0.0; N * H]);
        let inp = ActorInput {
            steps: 1,
            groups: 1,
            n: N,
            x: &x,
            visible: &vis,
            alive: &[1.0; N],
            masks: &[0.0],
            h0: &h0,
            noise: Some(&noise),
            active: &active,
            sparse: false,
        };
        let out = actor.forward(&mut tape, &inp);
        let logits = tape.data(out.role_logits);
        let soft = tape.data(out.soft.expect("a soft sample with noise"));
        let (mut max_gap, mut max_at_tau_one) = (0.0f64, 0.0f64);
        for r in 0..N {
            let row = r * k..(r + 1) * k;
            let noisy: Vec<f64> =
                row.clone().map(|i| f64::from(logits[i]) + f64::from(noise[i])).collect();
            let expect = |tau: f64| -> Vec<f64> {
                let m = (0..k).filter(|&j| active[j] > 0.5).map(|j| noisy[j] / tau);
                let top = m.fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = (0..k)
                    .map(|j| if active[j] > 0.5 { (noisy[j] / tau - top).exp() } else { 0.0 })
                    .collect();
                let z: f64 = e.iter().sum();
                e.iter().map(|v| v / z).collect()
            };
            let (want, at_one) = (expect(0.5), expect(1.0));
            assert_eq!(soft[r * k + 3], 0.0, "inactive prototype");
            for j in 0..k {
                let got = f64::from(soft[r * k + j]);
                max_gap = max_gap.max((got - want[j]).abs());
                max_at_tau_one = max_at_tau_one.max((got - at_one[j]).abs());
            }
            let best =
                (0..k).filter(|&j| active[j] > 0.5).max_by(|&a, &b| noisy[a].total_cmp(&noisy[b]));
            assert_eq!(out.role_index[r] as usize, best.unwrap(), "row {r}: hard role = argmax");
        }
        assert!(max_gap < 1e-5, "soft vs softmax((l + g)/0.5): {max_gap}");
        // The check can tell temperatures apart: τ = 1 is far from the sample.
        assert!(max_at_tau_one > 1e-2, "τ = 1 would give nearly the same: {max_at_tau_one}");
    }

    #[test]
    fn greedy_roles_take_the_best_active_prototype() {
        // Prototype 0 has the largest logit in row 0 but is inactive.
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let logits = tape.constant_slice([2, 3], &[5.0, 1.0, 2.0, 0.0, 3.0, 1.0]);
        let roles = greedy_roles(&mut tape, logits, &[0.0, 1.0, 1.0]);
        assert_eq!(tape.data(roles), &[0.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    }
}
