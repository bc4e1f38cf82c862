//! Behavioural tests of TGCNet with hand-computed expectations.

use grdc_nn::{Grads, ParamStore, Tape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::{GraphMode, TgcConfig, TgcCritic};
use super::model::{TgcActor, TgcBuffers};
use super::policy::TgcPolicy;
use crate::keyed::KeyedActor;
use crate::keyed::edge_density;
use crate::policy::{ActMode, ChunkBatch, Policy, StepInput, UpdateInfo};
use crate::test_support::{
    A, B, H, N, O, S, Steps, act_on, apply, first_step_input, greedy, model, obs, perturb, rollout,
    steps, with_team_step,
};

fn cfg(graph: GraphMode) -> TgcConfig {
    TgcConfig {
        graph_heads: 2,
        graph_dim: 3,
        tau: 1.0,
        blocks: 1,
        block_heads: 2,
        head_dim: 3,
        graph,
        critic: TgcCritic::State,
        coarsen_dim: 4,
    }
}

fn with_critic(critic: TgcCritic) -> TgcConfig {
    TgcConfig { critic, ..cfg(GraphMode::Paper) }
}

fn policy(cfg: TgcConfig) -> TgcPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    TgcPolicy::new(N, O, S, A, model(), cfg, 5, &mut rng).unwrap()
}

fn actor(cfg: &TgcConfig) -> (ParamStore, TgcActor) {
    let mut store = ParamStore::new();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = TgcActor::new(&mut store, N, O, A, &model(), cfg, &mut rng);
    (store, a)
}

/// What one team-step forward gives.
struct Step {
    /// `[N, H]`.
    h: Vec<f32>,
    /// `[N, N]`.
    adjacency: Vec<f32>,
    /// `[N, H]`.
    message: Vec<f32>,
    /// `[N, A]`.
    logits: Vec<f32>,
}

fn one_step(
    store: &ParamStore,
    a: &TgcActor,
    x: &[f32],
    alive: &[f32],
    noise: Option<&[f32]>,
) -> Step {
    let mut tape = Tape::inference(store);
    let out = with_team_step(x, alive, H, |inp| {
        a.forward(&mut tape, inp, noise, &mut TgcBuffers::default())
    });
    Step {
        h: tape.data(out.h).to_vec(),
        adjacency: tape.data(out.adjacency).to_vec(),
        message: tape.data(out.message).to_vec(),
        logits: tape.data(out.logits).to_vec(),
    }
}

/// Noise `[N, K_e·N·2]` with a clear structure: large enough to flip some edges.
fn noise(a: &TgcActor) -> Vec<f32> {
    (0..N * a.noise_per_row()).map(|i| 3.0 * ((i as f32) * 1.37).sin()).collect()
}

#[test]
fn the_graph_is_the_or_of_the_hard_heads_over_living_pairs() {
    // (T2)–(T4) by hand from h and the stored parameters, with and without noise.
    let c = cfg(GraphMode::Paper);
    let (store, a) = actor(&c);
    let mut alive = vec![1.0; N];
    alive[2] = 0.0;
    let x = obs(1, 0.4);
    let z = noise(&a);
    for noise in [Some(&z[..]), None] {
        let s = one_step(&store, &a, &x, &alive, noise);
        let (mut on, mut off) = (0, 0);
        for i in 0..N {
            for j in 0..N {
                let want = if i == j {
                    1.0
                } else if alive[i] < 0.5 || alive[j] < 0.5 {
                    0.0
                } else {
                    let any = a.graph.iter().enumerate().any(|(k, head)| {
                        let q = apply(&store, &head.query, &s.h[i * H..(i + 1) * H]);
                        let kk = apply(&store, &head.key, &s.h[j * H..(j + 1) * H]);
                        let t: Vec<f32> = q.iter().zip(&kk).map(|(p, q)| (p + q).tanh()).collect();
                        let l = apply(&store, &head.score, &t);
                        let g = |c: usize| {
                            noise.map_or(0.0, |z| z[i * a.noise_per_row() + (k * N + j) * 2 + c])
                        };
                        l[1] + g(1) > l[0] + g(0)
                    });
                    if any {
                        on += 1;
                    } else {
                        off += 1;
                    }
                    f32::from(u8::from(any))
                };
                assert_eq!(
                    s.adjacency[i * N + j],
                    want,
                    "edge {i} → {j}, noise {}",
                    noise.is_some()
                );
            }
        }
        if noise.is_some() {
            assert!(
                on > 0 && off > 0,
                "the noise leaves a graph with both kinds: {on} on, {off} off"
            );
        }
    }
}

#[test]
fn the_message_is_the_encoder_on_the_masked_concatenation() {
    // (T5) literally: `ReLU(W_e [a_i1 h_1 ‖ … ‖ a_iN h_N] + b_e)` with the forward's own h
    // and adjacency, one agent dead.
    let (store, a) = actor(&cfg(GraphMode::Paper));
    let mut alive = vec![1.0; N];
    alive[3] = 0.0;
    let z = noise(&a);
    let s = one_step(&store, &a, &obs(1, 0.2), &alive, Some(&z));
    assert!(s.message.iter().filter(|&&v| v > 0.0).count() > N, "the messages are not all zero");
    for i in 0..N {
        let cat: Vec<f32> = (0..N * H).map(|c| s.adjacency[i * N + c / H] * s.h[c]).collect();
        let want: Vec<f32> = apply(&store, &a.encoder, &cat).iter().map(|v| v.max(0.0)).collect();
        for (c, (w, got)) in want.iter().zip(&s.message[i * H..(i + 1) * H]).enumerate() {
            assert!((w - got).abs() < 1e-5, "agent {i} value {c}: {w} vs {got}");
        }
    }
}

#[test]
fn dead_agents_neither_send_nor_receive() {
    for mode in [GraphMode::Paper, GraphMode::Code] {
        let c = cfg(mode);
        let (store, a) = actor(&c);
        let mut alive = vec![1.0; N];
        alive[2] = 0.0;
        let x = obs(1, 0.4);
        let z = noise(&a);
        let s = one_step(&store, &a, &x, &alive, Some(&z));
        let mut x2 = x.clone();
        perturb(&mut x2[2 * O..3 * O]);
        let s2 = one_step(&store, &a, &x2, &alive, Some(&z));
        for i in (0..N).filter(|&i| i != 2) {
            assert_eq!(
                s.logits[i * A..(i + 1) * A],
                s2.logits[i * A..(i + 1) * A],
                "agent {i}, {mode:?}"
            );
        }
        // A living agent's input reaches the others (through the graph or the blocks).
        let mut x3 = x.clone();
        perturb(&mut x3[O..2 * O]);
        let s3 = one_step(&store, &a, &x3, &alive, Some(&z));
        assert_ne!(s3.logits[4 * A..5 * A], s.logits[4 * A..5 * A], "{mode:?}");
    }
}

#[test]
fn the_code_graph_scores_every_pair_of_a_team_alike() {
    // Query and key are the team's concatenated hidden states: without noise every living
    // pair gets the same edge, and the noise alone tells pairs apart.
    let c = cfg(GraphMode::Code);
    let (store, a) = actor(&c);
    let alive = vec![1.0; N];
    let x = obs(1, 0.7);
    let s = one_step(&store, &a, &x, &alive, None);
    let first = s.adjacency[1];
    for i in 0..N {
        for j in (0..N).filter(|&j| j != i) {
            assert_eq!(s.adjacency[i * N + j], first, "edge {i} → {j}");
        }
    }
    let z = noise(&a);
    let s = one_step(&store, &a, &x, &alive, Some(&z));
    let off_diag: Vec<f32> =
        (0..N * N).filter(|r| r / N != r % N).map(|r| s.adjacency[r]).collect();
    assert!(off_diag.contains(&0.0) && off_diag.contains(&1.0), "{off_diag:?}");
}

#[test]
fn chunk_evaluation_reproduces_the_rollout_with_its_graph() {
    for mode in [GraphMode::Paper, GraphMode::Code] {
        let mut p = policy(cfg(mode));
        assert_eq!(p.name(), "tgcnet");
        let d = steps(4);
        let batch = rollout(&mut p, &d, 4);
        let eval = |p: &TgcPolicy| {
            let mut tape = Tape::new(p.actor_params());
            let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
            let names: Vec<&str> = ev.stats.iter().map(|s| s.0).collect();
            assert_eq!(p.metric_keys(), names);
            assert!(ev.aux_loss.is_none());
            tape.data(ev.log_probs).to_vec()
        };
        let lp = eval(&p);
        for (i, (x, y)) in batch.old_log_probs.iter().zip(&lp).enumerate() {
            assert!((x - y).abs() < 1e-5, "{mode:?} row {i}: rollout {x} vs chunk {y}");
        }
        // The next update draws other graphs for the same observations.
        let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
        p.after_update(&UpdateInfo { iteration: 1, env_step: 1 }, &mut adam);
        let moved = lp.iter().zip(eval(&p)).filter(|(x, y)| (*x - y).abs() > 1e-6).count();
        assert!(moved > 0, "{mode:?}: the noise is keyed by the update");
    }
}

#[test]
fn the_graph_trains_only_in_the_paper_mode() {
    let grads = |mode: GraphMode| {
        let mut p = policy(cfg(mode));
        let batch = rollout(&mut p, &steps(3), 2);
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
        let loss = tape.sum(ev.log_probs);
        let mut g = Grads::new();
        tape.backward(loss, 1.0, &mut g);
        (p, g)
    };
    let nonzero = |g: &Grads, id| g.get(id).is_some_and(|t| t.data().iter().any(|&x| x != 0.0));
    for mode in [GraphMode::Paper, GraphMode::Code] {
        let (p, g) = grads(mode);
        let a = p.actor();
        // The policy loss always reaches the encoder of (T5) and the blocks of (T6).
        for id in [a.encoder.weight, a.blocks[0].qkv[1].weight, a.blocks[0].ffn_in.weight] {
            assert!(nonzero(&g, id), "{mode:?}");
        }
        for head in &a.graph {
            for id in [head.query.weight, head.key.weight, head.score.weight] {
                assert_eq!(nonzero(&g, id), mode == GraphMode::Paper, "{mode:?}");
            }
        }
    }
}

#[test]
fn greedy_acting_is_deterministic_and_the_update_count_is_saved() {
    let mut p = policy(cfg(GraphMode::Paper));
    let d = steps(2);
    assert_eq!(greedy(&mut p, &d), greedy(&mut p, &d));
    let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
    p.after_update(&UpdateInfo { iteration: 7, env_step: 70 }, &mut adam);
    let saved = p.extra_state();
    let mut q = policy(cfg(GraphMode::Paper));
    q.load_extra_state(&saved).unwrap();
    assert_eq!(q.extra_state(), saved);
    let e = q.load_extra_state(&serde_json::json!({"steps": 1})).unwrap_err();
    assert!(e.starts_with("tgcnet state:"), "{e}");
}

#[test]
fn edge_density_counts_living_pairs_of_weighted_rows() {
    // One team of 3: agent 2 dead; edges 0 → 1 on, 1 → 0 off.
    let n = 3;
    let adjacency = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let alive = [1.0, 1.0, 0.0];
    assert_eq!(edge_density(&adjacency, &alive, &[1.0, 1.0, 0.0], n), 0.5);
    assert_eq!(edge_density(&adjacency, &alive, &[1.0, 0.0, 0.0], n), 1.0);
    assert_eq!(edge_density(&adjacency, &alive, &[0.0; 3], n), 0.0);
}

#[test]
fn the_coarsened_critics_re_evaluate_the_rollout_values() {
    for critic in [TgcCritic::Coarsened, TgcCritic::CoarsenedState] {
        let mut p = policy(with_critic(critic));
        assert!(p.coarsening().is_some());
        let batch = rollout(&mut p, &steps(4), 3);
        let mut tape = Tape::new(p.critic_params());
        let v = p.evaluate_critic(&mut tape, &batch);
        let v = tape.data(v).to_vec();
        assert_eq!(v.len(), batch.old_values.len());
        for (i, (x, y)) in batch.old_values.iter().zip(&v).enumerate() {
            assert!((x - y).abs() < 1e-5, "{critic:?} row {i}: rollout {x} vs chunk {y}");
        }
    }
}

/// The critic's values `[L·C·N]` of `batch` on a fresh tape.
fn critic_values_of(p: &TgcPolicy, batch: &ChunkBatch) -> Vec<f32> {
    let mut tape = Tape::new(p.critic_params());
    let v = p.evaluate_critic(&mut tape, batch);
    tape.data(v).to_vec()
}

#[test]
fn the_update_critic_reads_the_graphs_of_the_actor_evaluation_before_its_step() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for critic in [TgcCritic::State, TgcCritic::Coarsened, TgcCritic::CoarsenedState] {
        let mut p = policy(with_critic(critic));
        let mut batch = rollout(&mut p, &steps(4), 3);
        let drawn = critic_values_of(&p, &batch);
        let mut tape = Tape::new(p.actor_params());
        let cache = p.evaluate_actor(&mut tape, &batch, &mut rng).critic_cache;
        drop(tape);
        let Some(cache) = cache else {
            assert_eq!(critic, TgcCritic::State, "{critic:?} leaves its graphs");
            continue;
        };
        assert_eq!(cache.len(), batch.len * batch.chunks * N * N);
        assert!(cache.iter().all(|&a| a == 0.0 || a == 1.0), "hard graphs");
        batch.critic_cache = cache;
        assert_eq!(critic_values_of(&p, &batch), drawn, "{critic:?}: the same graphs");
        // The actor steps: it would draw other graphs, the cached ones stay.
        let ids: Vec<_> = p.actor_params().ids().collect();
        for id in ids {
            perturb(p.actor_params_mut().get_mut(id).data_mut());
        }
        assert_eq!(critic_values_of(&p, &batch), drawn, "{critic:?}: the cached graphs");
        batch.critic_cache.clear();
        assert_ne!(critic_values_of(&p, &batch), drawn, "{critic:?}: the stepped actor's");
    }
}

/// One team-step input of `B` envs from `d` (step 0) with zero recurrent states.
fn first_step<R>(d: &Steps, f: impl FnOnce(&StepInput<'_>) -> R) -> R {
    let (ha, hc) = (vec![0.0; B * N * H], vec![0.0; B * N * H]);
    f(&first_step_input(d, &ha, &hc))
}

#[test]
fn bootstrap_values_draw_the_graph_of_a_sampled_step() {
    // critic_values (bootstrap, target critic) rebuilds the graph a sampling act used.
    let d = steps(1);
    for critic in [TgcCritic::State, TgcCritic::Coarsened, TgcCritic::CoarsenedState] {
        let mut p = policy(with_critic(critic));
        let acted = first_step(&d, |inp| {
            act_on(&mut p, inp, ActMode::Sample(&mut ChaCha8Rng::seed_from_u64(4)))
        });
        let (mut v, mut h) = (vec![0.0; B * N], vec![0.0; B * N * H]);
        first_step(&d, |inp| p.critic_values(None, inp, &mut v, &mut h));
        assert_eq!(v, acted.2, "{critic:?} values");
        assert_eq!(h, acted.4, "{critic:?} critic states");
    }
}

#[test]
fn only_the_state_variants_read_the_state_and_only_the_coarsened_ones_the_graph() {
    let d = steps(1);
    let mut d2 = steps(1);
    d2.state.iter_mut().for_each(|v| *v = -2.0 * *v + 0.5);
    let values = |p: &mut TgcPolicy, d| {
        let (mut v, mut h) = (vec![0.0; B * N], vec![0.0; B * N * H]);
        first_step(d, |inp| p.critic_values(None, inp, &mut v, &mut h));
        v
    };
    for (critic, reads_state) in
        [(TgcCritic::State, true), (TgcCritic::Coarsened, false), (TgcCritic::CoarsenedState, true)]
    {
        let mut p = policy(with_critic(critic));
        assert_eq!(values(&mut p, &d) != values(&mut p, &d2), reads_state, "{critic:?}");
        // Another update's noise draws other graphs: the coarsened critics see them.
        let before = values(&mut p, &d);
        let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
        p.after_update(&UpdateInfo { iteration: 3, env_step: 3 }, &mut adam);
        assert_eq!(values(&mut p, &d) != before, critic != TgcCritic::State, "{critic:?}");
    }
}

#[test]
fn the_critic_loss_trains_the_coarsening_and_the_state_critic_has_none() {
    let p = policy(with_critic(TgcCritic::State));
    assert!(p.coarsening().is_none());
    assert_eq!(p.critic_params().ids_with_prefix("critic.coarsen").count(), 0);
    let mut p = policy(with_critic(TgcCritic::Coarsened));
    // Three convolutions, the score and the output layer, each with a bias.
    assert_eq!(p.critic_params().ids_with_prefix("critic.coarsen.").count(), 10);
    let batch = rollout(&mut p, &steps(3), 2);
    let mut tape = Tape::new(p.critic_params());
    let v = p.evaluate_critic(&mut tape, &batch);
    let sq = tape.square(v);
    let loss = tape.sum(sq);
    let mut g = Grads::new();
    tape.backward(loss, 1.0, &mut g);
    let c = p.coarsening().unwrap();
    for l in c.gcn.iter().chain([&c.score, &c.out]) {
        let grad = g.get(l.weight).expect("a gradient");
        assert!(grad.data().iter().any(|&x| x != 0.0));
    }
}

#[test]
fn a_critic_checkpoint_of_another_critic_option_is_refused() {
    let path = std::path::Path::new("critic.safetensors");
    let state = policy(with_critic(TgcCritic::State));
    let coarsened = policy(with_critic(TgcCritic::Coarsened));
    let mut p = policy(with_critic(TgcCritic::Coarsened));
    let e = p.critic_params_mut().load_tensor_file(&state.critic_params().to_tensor_file(), path);
    let e = e.unwrap_err().to_string();
    assert!(e.contains("critic."), "the error names a parameter: {e}");
    let mut q = policy(with_critic(TgcCritic::CoarsenedState));
    let e =
        q.critic_params_mut().load_tensor_file(&coarsened.critic_params().to_tensor_file(), path);
    assert!(e.is_err(), "the critic's input sizes differ");
    p.critic_params_mut()
        .load_tensor_file(&coarsened.critic_params().to_tensor_file(), path)
        .unwrap();
}
