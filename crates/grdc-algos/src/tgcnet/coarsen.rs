//! TGCNet's graph coarsening (the original's `graph_coarsening.py` with its `SAGPool`,
//! `GraphConvolution` and `SelfAttentionPooling` layers): all observations of a team pooled
//! over the actor's hard graph into one vector of the observation's size, the original's
//! stand-in for the global state in its mixer. On the chassis it is the critic's input
//! (`tgcnet.critic = "coarsened"` or `"coarsened_state"`), trained by the critic loss.
//!
//! ```text
//! (G1) Â = D^{−1/2} Ã D^{−1/2},   Ã = a of (T4) (the hard edges plus self loops),
//!      D = diag(Σ_j Ã_ij)                                   the original's `normalization`
//! (G2) g¹ = ReLU(Â (X W₁ + b₁)),   gᵏ = ReLU(Â (gᵏ⁻¹ W_k + b_k)),  k = 2, 3
//! (G3) z = [g¹ ‖ g² ‖ g³],   σ = tanh(Â (z w_p + b_p)),   p_i = σ_i z_i
//! (G4) u = ReLU(W_f [mean_i p_i ‖ max_i p_i] + b_f) ∈ ℝ^O
//! (G5) V = critic(u)   or   critic([u ‖ s])
//! ```
//! `X [N, O]` holds the team's observations (without agent ids, as the original's
//! `batch["obs"]`). The graph enters as a constant: the original's hard weights come out of
//! `torch.round`, which passes no gradient. Mean and max run over all `N` agents, dead ones
//! included, as in the original (a dead agent's row of `Ã` holds only its self loop).

use grdc_nn::ops::Activation;
use grdc_nn::{Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

/// The coarsening's parameters (registered under `critic.coarsen.*` in the critic store).
#[derive(Debug, Clone)]
pub struct Coarsening {
    /// `W_k, b_k` of (G2): `O → E`, then `E → E` twice.
    pub gcn: [Linear; 3],
    /// `w_p, b_p` of (G3): `3E → 1`.
    pub score: Linear,
    /// `W_f, b_f` of (G4): `6E → O`.
    pub out: Linear,
    /// Agents per team `N`.
    pub n: usize,
    /// Observation size `O`.
    pub obs_dim: usize,
    /// Width `E`.
    pub dim: usize,
}

impl Coarsening {
    /// Register the layers in `store` for teams of `n` agents with observations of size
    /// `obs_dim` and convolutions of width `dim`.
    pub fn new(
        store: &mut ParamStore,
        n: usize,
        obs_dim: usize,
        dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let relu = 2f32.sqrt();
        let name = |what: &str| format!("critic.coarsen.{what}");
        let gcn = [
            Linear::new(store, &name("gcn.0"), obs_dim, dim, relu, rng),
            Linear::new(store, &name("gcn.1"), dim, dim, relu, rng),
            Linear::new(store, &name("gcn.2"), dim, dim, relu, rng),
        ];
        let score = Linear::new(store, &name("score"), 3 * dim, 1, 1.0, rng);
        let out = Linear::new(store, &name("out"), 6 * dim, obs_dim, relu, rng);
        Self { gcn, score, out, n, obs_dim, dim }
    }

    /// The coarsened observations `u` of `t` teams, (G2)–(G4); `adjacency` is `Â` of (G1)
    /// (see [`normalize_adjacency`]).
    ///
    /// # Shapes
    /// `obs [T·N, O]`, `adjacency [T, N, N]` → `[T, O]`.
    pub fn forward(&self, tape: &mut Tape<'_>, obs: Var, adjacency: Var, t: usize) -> Var {
        let (n, e) = (self.n, self.dim);
        // (G2)
        let mut x = obs;
        let mut layers = [x; 3];
        for (k, gcn) in self.gcn.iter().enumerate() {
            let support = gcn.forward(tape, x);
            x = self.propagate(tape, adjacency, support, t, e);
            x = tape.relu(x);
            layers[k] = x;
        }
        // (G3)
        let z = tape.concat(&layers, 1);
        let score = self.score.forward(tape, z);
        let score = self.propagate(tape, adjacency, score, t, 1);
        let score = tape.tanh(score);
        let p = tape.mul(z, score);
        // (G4)
        let p = tape.reshape(p, [t, n, 3 * e]);
        let mean = tape.mean_axis(p, 1, false);
        let mut max = tape.narrow(p, 1, 0, 1);
        for j in 1..n {
            let pj = tape.narrow(p, 1, j, 1);
            max = tape.maximum(max, pj);
        }
        let max = tape.reshape(max, [t, 3 * e]);
        let pooled = tape.concat(&[mean, max], 1);
        self.out.forward_act(tape, pooled, Activation::Relu)
    }

    /// `Â x` per team: `x [T·N, w]` → `[T·N, w]`.
    fn propagate(&self, tape: &mut Tape<'_>, adjacency: Var, x: Var, t: usize, w: usize) -> Var {
        let x = tape.reshape(x, [t, self.n, w]);
        let y = tape.bmm(adjacency, x);
        tape.reshape(y, [t * self.n, w])
    }
}

/// (G1): `Â = D^{−1/2} Ã D^{−1/2}` of every team's graph `Ã` (self loops included, so
/// every degree is at least 1), `D` its row sums; `inv_sqrt` is scratch for `d^{−1/2}`.
///
/// # Shapes
/// `adjacency [T, N, N]` → `out [T, N, N]`.
pub fn normalize_adjacency(
    adjacency: &[f32],
    n: usize,
    out: &mut Vec<f32>,
    inv_sqrt: &mut Vec<f32>,
) {
    out.clear();
    out.extend_from_slice(adjacency);
    inv_sqrt.clear();
    inv_sqrt.resize(n, 0.0);
    for team in out.chunks_exact_mut(n * n) {
        for (i, row) in team.chunks_exact(n).enumerate() {
            let degree: f32 = row.iter().sum();
            debug_assert!(degree > 0.0, "a graph row without its self loop");
            inv_sqrt[i] = degree.powf(-0.5);
        }
        for (i, row) in team.chunks_exact_mut(n).enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v *= inv_sqrt[i] * inv_sqrt[j];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::apply;
    use grdc_nn::Grads;
    use rand::SeedableRng;

    #[test]
    fn normalisation_scales_by_the_row_degrees() {
        // Ã = [[1, 1, 0], [0, 1, 0], [1, 1, 1]]: degrees 2, 1, 3.
        let a = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0];
        let mut out = Vec::new();
        normalize_adjacency(&a, 3, &mut out, &mut Vec::new());
        let d = [2f32, 1.0, 3.0];
        for i in 0..3 {
            for j in 0..3 {
                let want = a[i * 3 + j] / (d[i] * d[j]).sqrt();
                assert!((out[i * 3 + j] - want).abs() < 1e-6, "({i},{j})");
            }
        }
    }

    fn coarsening(store: &mut ParamStore) -> Coarsening {
        Coarsening::new(store, 3, 4, 5, &mut ChaCha8Rng::seed_from_u64(3))
    }

    fn run(c: &Coarsening, store: &ParamStore, obs: &[f32], a: &[f32]) -> Vec<f32> {
        let t = a.len() / 9;
        let mut norm = Vec::new();
        normalize_adjacency(a, 3, &mut norm, &mut Vec::new());
        let mut tape = Tape::inference(store);
        let x = tape.constant_slice([t * 3, 4], obs);
        let adj = tape.constant_slice([t, 3, 3], &norm);
        let u = c.forward(&mut tape, x, adj, t);
        assert_eq!(tape.shape(u).dims(), &[t, 4]);
        tape.data(u).to_vec()
    }

    /// (G2)–(G4) written out with plain loops.
    fn by_hand(c: &Coarsening, store: &ParamStore, obs: &[f32], a: &[f32]) -> Vec<f32> {
        let (n, e) = (3, 5);
        let mut norm = Vec::new();
        normalize_adjacency(a, n, &mut norm, &mut Vec::new());
        let prop = |rows: &[Vec<f32>]| -> Vec<Vec<f32>> {
            (0..n)
                .map(|i| {
                    (0..rows[0].len())
                        .map(|k| (0..n).map(|j| norm[i * n + j] * rows[j][k]).sum())
                        .collect()
                })
                .collect()
        };
        let relu = |r: Vec<f32>| -> Vec<f32> { r.into_iter().map(|v| v.max(0.0)).collect() };
        let mut x: Vec<Vec<f32>> = obs.chunks(4).map(|r| r.to_vec()).collect();
        let mut z = vec![Vec::new(); n];
        for l in &c.gcn {
            let support: Vec<Vec<f32>> = x.iter().map(|r| apply(store, l, r)).collect();
            x = prop(&support).into_iter().map(relu).collect();
            for i in 0..n {
                z[i].extend_from_slice(&x[i]);
            }
        }
        let s: Vec<Vec<f32>> = z.iter().map(|r| apply(store, &c.score, r)).collect();
        let s = prop(&s);
        let p: Vec<Vec<f32>> =
            (0..n).map(|i| z[i].iter().map(|v| v * s[i][0].tanh()).collect()).collect();
        let mut pooled = vec![0.0; 6 * e];
        for k in 0..3 * e {
            pooled[k] = p.iter().map(|r| r[k]).sum::<f32>() / n as f32;
            pooled[3 * e + k] = p.iter().map(|r| r[k]).fold(f32::MIN, f32::max);
        }
        relu(apply(store, &c.out, &pooled))
    }

    /// Every parameter shifted (biases included) so that every term of (G2)–(G4) shows.
    fn perturbed(store: &mut ParamStore) {
        let ids: Vec<_> = store.ids().collect();
        for (k, id) in ids.into_iter().enumerate() {
            for (i, v) in store.get_mut(id).data_mut().iter_mut().enumerate() {
                *v += 0.3 * ((i * 13 + k * 7) as f32 * 0.917).sin();
            }
        }
    }

    #[test]
    fn the_forward_equals_the_equations_by_hand() {
        let mut store = ParamStore::new();
        let c = coarsening(&mut store);
        perturbed(&mut store);
        let obs: Vec<f32> = (0..12).map(|k| ((k * 7 % 11) as f32 - 5.0) / 4.0).collect();
        for a in [
            [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0],
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            [1.0; 9],
        ] {
            let got = run(&c, &store, &obs, &a);
            let want = by_hand(&c, &store, &obs, &a);
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn teams_are_coarsened_independently_and_the_graph_matters() {
        let mut store = ParamStore::new();
        let c = coarsening(&mut store);
        perturbed(&mut store);
        let obs: Vec<f32> = (0..24).map(|k| ((k * 5 % 13) as f32 - 6.0) / 5.0).collect();
        let dense = [1.0; 9];
        let sparse = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let both: Vec<f32> = dense.iter().chain(&sparse).copied().collect();
        let two = run(&c, &store, &obs, &both);
        assert_eq!(&two[..4], &run(&c, &store, &obs[..12], &dense)[..]);
        assert_eq!(&two[4..], &run(&c, &store, &obs[12..], &sparse)[..]);
        assert_ne!(run(&c, &store, &obs[..12], &dense), run(&c, &store, &obs[..12], &sparse));
    }

    #[test]
    fn the_critic_loss_reaches_every_layer() {
        let mut store = ParamStore::new();
        let c = coarsening(&mut store);
        perturbed(&mut store);
        let obs: Vec<f32> = (0..12).map(|k| ((k * 7 % 11) as f32 - 5.0) / 4.0).collect();
        let mut norm = Vec::new();
        normalize_adjacency(
            &[1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0],
            3,
            &mut norm,
            &mut Vec::new(),
        );
        let mut tape = Tape::new(&store);
        let x = tape.constant_slice([3, 4], &obs);
        let adj = tape.constant_slice([1, 3, 3], &norm);
        let u = c.forward(&mut tape, x, adj, 1);
        let sq = tape.square(u);
        let loss = tape.sum(sq);
        let mut grads = Grads::new();
        tape.backward(loss, 1.0, &mut grads);
        for l in c.gcn.iter().chain([&c.score, &c.out]) {
            let g = grads.get(l.weight).expect("a gradient");
            assert!(g.data().iter().any(|v| v.abs() > 0.0));
        }
    }
}
