//! Behavioural tests of G2ANet with hand-computed expectations.

use grdc_nn::{Grads, Gru, ParamStore, Tape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::G2aConfig;
use super::model::{G2aActor, G2aBuffers, position_of, sender_at};
use super::policy::G2aPolicy;
use crate::keyed::KeyedActor;
use crate::policy::{Policy, UpdateInfo};
use crate::test_support::{
    A, H, N, O, S, apply, greedy, model, obs, perturb, rollout, steps, with_team_step,
};

fn cfg(hard: bool) -> G2aConfig {
    G2aConfig { attention_dim: 3, tau: 1.0, hard }
}

fn policy(cfg: G2aConfig) -> G2aPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    G2aPolicy::new(N, O, S, A, model(), cfg, 5, &mut rng).unwrap()
}

fn actor(cfg: &G2aConfig) -> (ParamStore, G2aActor) {
    let mut store = ParamStore::new();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = G2aActor::new(&mut store, N, O, A, &model(), cfg, &mut rng);
    (store, a)
}

/// What one team-step forward gives.
struct Step {
    /// `[N, H]`.
    h: Vec<f32>,
    /// `[N, N]`.
    gates: Vec<f32>,
    /// `[N, N]`.
    soft: Vec<f32>,
    /// `[N, A]`.
    logits: Vec<f32>,
}

fn one_step(
    store: &ParamStore,
    a: &G2aActor,
    x: &[f32],
    alive: &[f32],
    noise: Option<&[f32]>,
) -> Step {
    let mut tape = Tape::inference(store);
    let out = with_team_step(x, alive, H, |inp| {
        a.forward(&mut tape, inp, noise, &mut G2aBuffers::default())
    });
    Step {
        h: tape.data(out.h).to_vec(),
        gates: tape.data(out.gates).to_vec(),
        soft: tape.data(out.soft).to_vec(),
        logits: tape.data(out.logits).to_vec(),
    }
}

/// Noise `[N, N·2]` large enough to flip some gates.
fn noise(a: &G2aActor) -> Vec<f32> {
    (0..N * a.noise_per_row()).map(|i| 3.0 * ((i as f32) * 1.37).sin()).collect()
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// One GRU cell by PyTorch's equations (rows `[r; z; n]`), from the stored parameters.
fn gru_cell(store: &ParamStore, gru: &Gru, x: &[f32], h: &[f32]) -> Vec<f32> {
    let hid = gru.hidden;
    let (wi, wh) = (store.get(gru.weight_ih).data(), store.get(gru.weight_hh).data());
    let (bi, bh) = (store.get(gru.bias_ih).data(), store.get(gru.bias_hh).data());
    let dot = |w: &[f32], row: usize, v: &[f32]| -> f32 {
        (0..v.len()).map(|c| w[row * v.len() + c] * v[c]).sum()
    };
    (0..hid)
        .map(|u| {
            let r = sigmoid(dot(wi, u, x) + bi[u] + dot(wh, u, h) + bh[u]);
            let z = sigmoid(dot(wi, hid + u, x) + bi[hid + u] + dot(wh, hid + u, h) + bh[hid + u]);
            let ni = dot(wi, 2 * hid + u, x) + bi[2 * hid + u];
            let nh = dot(wh, 2 * hid + u, h) + bh[2 * hid + u];
            let n = (ni + r * nh).tanh();
            (1.0 - z) * n + z * h[u]
        })
        .collect()
}

/// The gate of every living pair by (G2)–(G3), literally: each receiver's pairs run through
/// both GRUs one cell at a time.
fn gates_by_hand(
    store: &ParamStore,
    a: &G2aActor,
    h: &[f32],
    alive: &[f32],
    noise: Option<&[f32]>,
    tau: f32,
) -> Vec<f32> {
    let hard = a.hard.as_ref().unwrap();
    let mut out = vec![0.0; N * N];
    for i in (0..N).filter(|&i| alive[i] > 0.5) {
        let pair = |s: usize| -> Vec<f32> {
            let j = sender_at(i, s);
            let mut p = h[i * H..(i + 1) * H].to_vec();
            p.extend(h[j * H..(j + 1) * H].iter().map(|v| v * alive[j]));
            p
        };
        let mut fwd = vec![vec![0.0; H]; N - 1];
        let mut state = vec![0.0; H];
        for (s, slot) in fwd.iter_mut().enumerate() {
            state = gru_cell(store, &hard.forward, &pair(s), &state);
            slot.clone_from(&state);
        }
        let mut bwd = vec![vec![0.0; H]; N - 1];
        let mut state = vec![0.0; H];
        for s in (0..N - 1).rev() {
            state = gru_cell(store, &hard.backward, &pair(s), &state);
            bwd[s].clone_from(&state);
        }
        for j in (0..N).filter(|&j| j != i && alive[j] > 0.5) {
            let s = position_of(i, j);
            let mut both = fwd[s].clone();
            both.extend_from_slice(&bwd[s]);
            let l = apply(store, &hard.head, &both);
            let g = |c: usize| noise.map_or(0.0, |z| z[i * N * 2 + j * 2 + c]);
            let (off, on) = ((l[0] + g(0)) / tau, (l[1] + g(1)) / tau);
            out[i * N + j] = 1.0 / (1.0 + (off - on).exp());
        }
    }
    out
}

#[test]
fn senders_and_positions_are_inverse() {
    for i in 0..N {
        let senders: Vec<usize> = (0..N - 1).map(|s| sender_at(i, s)).collect();
        let want: Vec<usize> = (0..N).filter(|&j| j != i).collect();
        assert_eq!(senders, want, "receiver {i}");
        for (s, &j) in senders.iter().enumerate() {
            assert_eq!(position_of(i, j), s);
        }
    }
}

#[test]
fn the_gates_are_the_bidirectional_gru_over_each_receivers_pairs() {
    // (G2)–(G3) cell by cell from h and the stored parameters, with and without noise, one
    // agent dead (its place in the sequences kept, its message zero).
    let c = cfg(true);
    let (store, a) = actor(&c);
    let mut alive = vec![1.0; N];
    alive[2] = 0.0;
    let x = obs(1, 0.4);
    let z = noise(&a);
    for noise in [Some(&z[..]), None] {
        let s = one_step(&store, &a, &x, &alive, noise);
        let want = gates_by_hand(&store, &a, &s.h, &alive, noise, c.tau);
        for (r, (w, got)) in want.iter().zip(&s.gates).enumerate() {
            assert!((w - got).abs() < 1e-5, "gate {} → {}: {w} vs {got}", r / N, r % N);
        }
        for i in 0..N {
            assert_eq!(s.gates[i * N + i], 0.0, "no gate to oneself");
            assert_eq!(s.gates[i * N + 2], 0.0, "no gate from the dead");
            assert_eq!(s.gates[2 * N + i], 0.0, "no gate to the dead");
        }
    }
}

#[test]
fn the_low_temperature_makes_the_gates_almost_binary() {
    // τ = 0.01 (the reference code's): the soft sample is 0 or 1 to within 1e-3 on nearly
    // every pair, and the noise switches some of them.
    let c = G2aConfig { tau: 0.01, ..cfg(true) };
    let (store, a) = actor(&c);
    let alive = vec![1.0; N];
    let z = noise(&a);
    let s = one_step(&store, &a, &obs(1, 0.9), &alive, Some(&z));
    let off_diag: Vec<f32> = (0..N * N).filter(|r| r / N != r % N).map(|r| s.gates[r]).collect();
    let binary = off_diag.iter().filter(|&&g| !(1e-3..=1.0 - 1e-3).contains(&g)).count();
    assert!(binary >= off_diag.len() - 2, "{off_diag:?}");
    assert!(off_diag.iter().any(|&g| g > 0.5) && off_diag.iter().any(|&g| g < 0.5), "{off_diag:?}");
}

#[test]
fn the_message_is_the_soft_attention_times_the_gates() {
    // (G4)–(G5): β by hand from q, k; x_i = Σ β_ij w_ij v_j; the logits from [h_i ‖ x_i].
    for hard in [true, false] {
        let c = cfg(hard);
        let (store, a) = actor(&c);
        let mut alive = vec![1.0; N];
        alive[3] = 0.0;
        let z = noise(&a);
        let s = one_step(&store, &a, &obs(1, 0.2), &alive, hard.then_some(&z[..]));
        let d = c.attention_dim;
        let [wq, wk, wv] = &a.soft;
        let row = |i: usize| &s.h[i * H..(i + 1) * H];
        for i in (0..N).filter(|&i| alive[i] > 0.5) {
            let q = apply(&store, wq, row(i));
            let living: Vec<usize> = (0..N).filter(|&j| j != i && alive[j] > 0.5).collect();
            let scores: Vec<f32> = living
                .iter()
                .map(|&j| {
                    let k = apply(&store, wk, row(j));
                    q.iter().zip(&k).map(|(a, b)| a * b).sum::<f32>() / (d as f32).sqrt()
                })
                .collect();
            let mx = scores.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let total: f32 = scores.iter().map(|s| (s - mx).exp()).sum();
            let mut x = vec![0.0; d];
            for (&j, sc) in living.iter().zip(&scores) {
                let beta = (sc - mx).exp() / total;
                assert!((s.soft[i * N + j] - beta).abs() < 1e-5, "β {i} {j}");
                let w = s.gates[i * N + j];
                if !hard {
                    assert_eq!(w, 1.0, "soft only: every living pair is on");
                }
                let v: Vec<f32> = apply(&store, wv, row(j)).iter().map(|v| v.max(0.0)).collect();
                x.iter_mut().zip(&v).for_each(|(x, v)| *x += beta * w * v);
            }
            assert_eq!(s.soft[i * N + 3], 0.0, "no attention to the dead");
            let mut pin = row(i).to_vec();
            pin.extend_from_slice(&x);
            let mut tape = Tape::inference(&store);
            let pin = tape.constant_slice([1, H + d], &pin);
            let want = a.policy.forward(&mut tape, pin);
            let want = tape.data(want).to_vec();
            for (w, got) in want.iter().zip(&s.logits[i * A..(i + 1) * A]) {
                assert!((w - got).abs() < 1e-4, "hard {hard} agent {i}: {w} vs {got}");
            }
        }
    }
}

#[test]
fn dead_agents_neither_send_nor_receive() {
    for hard in [true, false] {
        let (store, a) = actor(&cfg(hard));
        let mut alive = vec![1.0; N];
        alive[2] = 0.0;
        let x = obs(1, 0.4);
        let z = noise(&a);
        let s = one_step(&store, &a, &x, &alive, hard.then_some(&z[..]));
        let mut x2 = x.clone();
        perturb(&mut x2[2 * O..3 * O]);
        let s2 = one_step(&store, &a, &x2, &alive, hard.then_some(&z[..]));
        for i in (0..N).filter(|&i| i != 2) {
            assert_eq!(s.logits[i * A..(i + 1) * A], s2.logits[i * A..(i + 1) * A], "{i}");
        }
        // A living agent's input reaches the others.
        let mut x3 = x.clone();
        perturb(&mut x3[O..2 * O]);
        let s3 = one_step(&store, &a, &x3, &alive, hard.then_some(&z[..]));
        assert_ne!(s3.logits[4 * A..5 * A], s.logits[4 * A..5 * A], "hard {hard}");
    }
}

#[test]
fn chunk_evaluation_reproduces_the_rollout_with_its_gates() {
    for hard in [true, false] {
        let mut p = policy(cfg(hard));
        assert_eq!(p.name(), "g2anet");
        let batch = rollout(&mut p, &steps(4), 4);
        let eval = |p: &G2aPolicy| {
            let mut tape = Tape::new(p.actor_params());
            let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
            let names: Vec<&str> = ev.stats.iter().map(|s| s.0).collect();
            assert_eq!(p.metric_keys(), names);
            assert_eq!(names, ["g2anet/gate_rate"]);
            let rate = ev.stats[0].1;
            assert!((0.0..=1.0).contains(&rate), "{rate}");
            if !hard {
                assert_eq!(rate, 1.0, "soft only: every living pair is on");
            }
            assert!(ev.aux_loss.is_none());
            tape.data(ev.log_probs).to_vec()
        };
        let lp = eval(&p);
        for (i, (x, y)) in batch.old_log_probs.iter().zip(&lp).enumerate() {
            assert!((x - y).abs() < 1e-5, "hard {hard} row {i}: rollout {x} vs chunk {y}");
        }
        // The next update draws other gates for the same observations.
        let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
        p.after_update(&UpdateInfo { iteration: 1, env_step: 1 }, &mut adam);
        let moved = lp.iter().zip(eval(&p)).filter(|(x, y)| (*x - y).abs() > 1e-6).count();
        assert_eq!(moved > 0, hard, "hard {hard}: only the gates draw noise");
    }
}

#[test]
fn the_policy_loss_trains_both_attentions() {
    let mut p = policy(cfg(true));
    let batch = rollout(&mut p, &steps(3), 2);
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
    let loss = tape.sum(ev.log_probs);
    let mut g = Grads::new();
    tape.backward(loss, 1.0, &mut g);
    let nonzero = |id| g.get(id).is_some_and(|t| t.data().iter().any(|&x| x != 0.0));
    let a = p.actor();
    let hard = a.hard.as_ref().unwrap();
    for gru in [&hard.forward, &hard.backward] {
        for id in [gru.weight_ih, gru.weight_hh, gru.bias_ih, gru.bias_hh] {
            assert!(nonzero(id), "the gates' GRUs train");
        }
    }
    assert!(nonzero(hard.head.weight));
    for lin in &a.soft {
        assert!(nonzero(lin.weight), "the soft attention trains");
    }
}

#[test]
fn greedy_acting_is_deterministic_and_the_update_count_is_saved() {
    let mut p = policy(cfg(true));
    let d = steps(2);
    assert_eq!(greedy(&mut p, &d), greedy(&mut p, &d));
    let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
    p.after_update(&UpdateInfo { iteration: 7, env_step: 70 }, &mut adam);
    let saved = p.extra_state();
    let mut q = policy(cfg(true));
    q.load_extra_state(&saved).unwrap();
    assert_eq!(q.extra_state(), saved);
    let e = q.load_extra_state(&serde_json::json!({"steps": 1})).unwrap_err();
    assert!(e.starts_with("g2anet state:"), "{e}");
}

#[test]
fn bad_options_are_refused_at_construction() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let bad = G2aConfig { tau: -1.0, ..cfg(true) };
    let e = G2aPolicy::new(N, O, S, A, model(), bad, 5, &mut rng).err().unwrap();
    assert_eq!(e.path(), "g2anet.tau");
}
