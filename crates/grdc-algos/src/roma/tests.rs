//! Behavioural tests of ROMA with hand-computed expectations.

use grdc_nn::{Grads, LayerNorm, ParamStore, Tape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::RomaConfig;
use super::model::{RoleNet, RomaActor, RomaBuffers, shift_pairs};
use super::policy::RomaPolicy;
use crate::comm::model::CommInput;
use crate::keyed::KeyedActor;
use crate::policy::{ChunkBatch, Policy, UpdateInfo};
use crate::test_support::{
    A, H, N, O, S, apply, aux_loss_descent, greedy, model, obs, perturb, rollout, steps,
    with_team_step,
};

fn cfg() -> RomaConfig {
    RomaConfig { latent_dim: 2, role_hidden: 4, dis_coef: 0.5, ..RomaConfig::default() }
}

fn policy(cfg: RomaConfig) -> RomaPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    RomaPolicy::new(N, O, S, A, model(), cfg, 5, &mut rng).unwrap()
}

fn actor(cfg: &RomaConfig) -> (ParamStore, RomaActor) {
    let mut store = ParamStore::new();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = RomaActor::new(&mut store, N, O, A, &model(), cfg, &mut rng);
    (store, a)
}

fn layer_norm(store: &ParamStore, ln: &LayerNorm, x: &[f64]) -> Vec<f64> {
    let c = x.len() as f64;
    let m = x.iter().sum::<f64>() / c;
    let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / c;
    let (w, b) = (store.get(ln.weight).data(), store.get(ln.bias).data());
    let inv = 1.0 / (v + f64::from(ln.eps)).sqrt();
    x.iter().enumerate().map(|(i, v)| (v - m) * inv * f64::from(w[i]) + f64::from(b[i])).collect()
}

fn leaky(x: f64) -> f64 {
    if x > 0.0 { x } else { 0.01 * x }
}

fn to32(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn to64(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| f64::from(v)).collect()
}

/// `Linear → LN → LReLU → Linear` by hand.
fn role_net(store: &ParamStore, net: &RoleNet, x: &[f32]) -> Vec<f64> {
    let z = to64(&apply(store, &net.fc, x));
    let z: Vec<f64> = layer_norm(store, &net.ln, &z).into_iter().map(leaky).collect();
    to64(&apply(store, &net.out, &to32(&z)))
}

/// `(μ, σ²)` of a Gaussian head by hand.
fn gaussian(y: &[f64], d: usize, floor: f32) -> (Vec<f64>, Vec<f64>) {
    let var = y[d..].iter().map(|l| l.exp().max(f64::from(floor))).collect();
    (y[..d].to_vec(), var)
}

#[test]
fn the_role_is_a_floored_gaussian_sample_and_generates_the_policy_head() {
    // (M2)–(M5) by hand for one team step, with noise and greedy.
    let c = RomaConfig { var_floor: 0.5, ..cfg() };
    let (store, a) = actor(&c);
    let d = c.latent_dim;
    let x = obs(1, 0.3);
    let alive = vec![1.0; N];
    let eps: Vec<f32> = (0..N * d).map(|i| ((i as f32) * 0.77).sin() * 1.5).collect();
    let mut floored = 0;
    for noise in [Some(&eps[..]), None] {
        let mut tape = Tape::inference(&store);
        let out = with_team_step(&x, &alive, H, |inp| {
            a.forward(&mut tape, inp, noise, &mut RomaBuffers::default())
        });
        let (h, logits) = (tape.data(out.h).to_vec(), tape.data(out.logits).to_vec());
        let (var, role) = (tape.data(out.var).to_vec(), tape.data(out.role).to_vec());
        for i in 0..N {
            let y = role_net(&store, &a.encoder, &x[i * O..(i + 1) * O]);
            let (mu, v) = gaussian(&y, d, c.var_floor);
            floored += v.iter().filter(|&&v| v == f64::from(c.var_floor)).count();
            let rho: Vec<f64> = (0..d)
                .map(|k| mu[k] + noise.map_or(0.0, |z| v[k].sqrt() * f64::from(z[i * d + k])))
                .collect();
            for k in 0..d {
                assert!((f64::from(var[i * d + k]) - v[k]).abs() < 1e-5, "σ² {i} {k}");
                assert!((f64::from(role[i * d + k]) - rho[k]).abs() < 1e-4, "ρ {i} {k}");
            }
            let (embed, embed_ln) = &a.embed;
            let phi = to64(&apply(&store, embed, &to32(&rho)));
            let phi: Vec<f32> = to32(
                &layer_norm(&store, embed_ln, &phi).into_iter().map(leaky).collect::<Vec<_>>(),
            );
            let w = apply(&store, &a.hyper_w, &phi);
            let b = apply(&store, &a.hyper_b, &phi);
            for act in 0..A {
                let want: f32 = (0..H).map(|u| h[i * H + u] * w[u * A + act]).sum::<f32>() + b[act];
                let got = logits[i * A + act];
                assert!((want - got).abs() < 1e-5, "agent {i} action {act}: {want} vs {got}");
            }
        }
    }
    assert!(floored > 0, "a floor of 0.5 binds on some variances");
}

#[test]
fn agents_do_not_communicate() {
    let (store, a) = actor(&cfg());
    let x = obs(1, 0.4);
    let alive = vec![1.0; N];
    let logits = |x: &[f32]| {
        let mut tape = Tape::inference(&store);
        let out = with_team_step(x, &alive, H, |inp| {
            a.forward(&mut tape, inp, None, &mut RomaBuffers::default())
        });
        tape.data(out.logits).to_vec()
    };
    let mut x2 = x.clone();
    perturb(&mut x2[2 * O..3 * O]);
    let (l1, l2) = (logits(&x), logits(&x2));
    for i in 0..N {
        assert_eq!(l1[i * A..(i + 1) * A] == l2[i * A..(i + 1) * A], i != 2, "agent {i}");
    }
}

#[test]
fn the_cyclic_shifts_pair_every_agent_with_every_teammate_and_itself() {
    let (mut own, mut partner) = (Vec::new(), Vec::new());
    shift_pairs(2 * N, N, &mut own, &mut partner);
    assert_eq!(own.len(), N * 2 * N);
    for r in 0..2 * N {
        let mut seen: Vec<u32> = (0..N).map(|k| partner[k * 2 * N + r]).collect();
        assert_eq!(own[r], r as u32);
        assert_eq!(partner[r], ((r / N) * N + (r % N + N - 1) % N) as u32, "k = 1: i − 1");
        assert_eq!(partner[(N - 1) * 2 * N + r], r as u32, "k = N: the agent itself");
        seen.sort();
        let team = (r / N * N) as u32;
        assert_eq!(seen, (team..team + N as u32).collect::<Vec<_>>(), "row {r}");
    }
}

/// (M6)–(M8) in `f64` from the forward's `μ, σ², ρ`, the GRU states and the stored
/// parameters: `(L_CE, L_dis, [S_l])`.
fn losses_by_hand(
    store: &ParamStore,
    a: &RomaActor,
    c: &RomaConfig,
    batch: &ChunkBatch,
    vals: (&[f32], &[f32], &[f32], &[f32]),
) -> (f64, f64, Vec<f64>) {
    let (mean, var, role, hs) = vals;
    let (l, g, d) = (batch.len, batch.chunks, c.latent_dim);
    let slice = g * N;
    let (mut ce, mut dis, mut sums, mut on) = (0.0, 0.0, Vec::new(), 0.0);
    for li in 0..l {
        let (mut s, mut n_l, mut pair) = (0.0, 0.0, 0.0);
        for r in li * slice..(li + 1) * slice {
            let w = f64::from(batch.active[r]);
            if w == 0.0 {
                continue;
            }
            n_l += w;
            let gi = (r / N) % g;
            let keep = batch.masks[li * g + gi];
            let start: Vec<f32> = (0..H)
                .map(|u| {
                    let v = if li == 0 {
                        batch.h_actor0[(gi * N + r % N) * H + u]
                    } else {
                        hs[(r - slice) * H + u]
                    };
                    v * keep
                })
                .collect();
            let mut qin = start;
            qin.extend_from_slice(&batch.obs[r * O..(r + 1) * O]);
            let (mq, vq) = gaussian(&role_net(store, &a.inference, &qin), d, c.var_floor);
            let mut e = 0.0;
            for k in 0..d {
                let (m, v) = (f64::from(mean[r * d + k]), f64::from(var[r * d + k]));
                let ent = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * v).ln();
                let kl = 0.5 * (vq[k] / v).ln() + (v + (m - mq[k]).powi(2)) / (2.0 * vq[k]) - 0.5;
                e += f64::from(c.entropy_coef) * ent + f64::from(c.kl_coef) * kl;
            }
            s += w * e;
            let (team, i) = (r / N, r % N);
            for k in 1..=N {
                let j = team * N + (i + N - k % N) % N;
                let mut mi = 0.0;
                for q in 0..d {
                    let (m, v) = (f64::from(mean[r * d + q]), f64::from(var[r * d + q]));
                    let x = f64::from(role[j * d + q]);
                    let lp = -(x - m).powi(2) / (2.0 * v)
                        - 0.5 * v.ln()
                        - 0.5 * (2.0 * std::f64::consts::PI).ln();
                    mi += 13.9 + lp.max(-13.9);
                }
                mi /= d as f64;
                let mut cat = role[r * d..(r + 1) * d].to_vec();
                cat.extend_from_slice(&role[j * d..(j + 1) * d]);
                let dij = role_net(store, &a.dis, &cat)[0].abs();
                pair += w * (dij - (mi / 100.0 + dij).min(0.18));
            }
        }
        sums.push(s);
        if n_l > 0.0 {
            on += 1.0;
            let capped = s.min(1.0 / f64::from(c.kl_coef));
            ce += (1.0 + (capped / n_l).exp()).ln();
            dis += f64::from(c.dis_coef) * pair / (n_l * N as f64);
        }
    }
    assert_eq!(sums.len(), l);
    (ce / on, dis / on, sums)
}

#[test]
fn the_role_losses_match_the_originals_formulas() {
    // Two settings: the defaults' weights (no cap), and weights large enough that the
    // identifiability term is capped at 1 / c_KL on some step.
    for (c, capped) in [
        (cfg(), false),
        (RomaConfig { kl_coef: 0.5, entropy_coef: 4.0, var_floor: 0.9, ..cfg() }, true),
    ] {
        let mut p = policy(c.clone());
        let batch = rollout(&mut p, &steps(4), 3);
        let (losses, total, (ce, dis, sums)) = losses_against_the_hand_computed(&p, &c, &batch);
        assert!((total - ce - dis).abs() < 1e-4, "{total} vs {}", ce + dis);
        assert!(dis != 0.0 && losses.dissimilarity > 0.0);
        let cap = 1.0 / f64::from(c.kl_coef);
        assert_eq!(sums.iter().any(|&s| s > cap), capped, "{sums:?} against the cap {cap}");
    }
}

#[test]
fn chunk_evaluation_reproduces_the_rollout_with_its_roles() {
    let mut p = policy(cfg());
    assert_eq!(p.name(), "roma");
    let batch = rollout(&mut p, &steps(4), 4);
    let eval = |p: &RomaPolicy| {
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
        let names: Vec<&str> = ev.stats.iter().map(|s| s.0).collect();
        assert_eq!(p.metric_keys(), names);
        assert!(ev.aux_loss.is_some());
        let std = ev.stats[2].1;
        assert!(std > 0.0 && std.is_finite(), "role std {std}");
        tape.data(ev.log_probs).to_vec()
    };
    let lp = eval(&p);
    for (i, (x, y)) in batch.old_log_probs.iter().zip(&lp).enumerate() {
        assert!((x - y).abs() < 1e-5, "row {i}: rollout {x} vs chunk {y}");
    }
    let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
    p.after_update(&UpdateInfo { iteration: 1, env_step: 1 }, &mut adam);
    let moved = lp.iter().zip(eval(&p)).filter(|(x, y)| (*x - y).abs() > 1e-6).count();
    assert!(moved > 0, "the noise is keyed by the update");
}

#[test]
fn the_losses_train_their_nets_and_the_policy_loss_reaches_the_role_encoder() {
    let grads = |c: RomaConfig, aux: bool| {
        let mut p = policy(c);
        let batch = rollout(&mut p, &steps(3), 2);
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
        let loss = if aux { ev.aux_loss.unwrap() } else { tape.sum(ev.log_probs) };
        let mut g = Grads::new();
        tape.backward(loss, 1.0, &mut g);
        (p, g)
    };
    let nonzero = |g: &Grads, id| g.get(id).is_some_and(|t| t.data().iter().any(|&x| x != 0.0));
    // The policy loss: the hypernetwork and, through the reparameterised role, the encoder;
    // not the posterior nor the dissimilarity net.
    let (p, g) = grads(cfg(), false);
    let a = p.actor();
    for id in [a.hyper_w.weight, a.hyper_b.weight, a.embed.0.weight, a.encoder.out.weight] {
        assert!(nonzero(&g, id));
    }
    for id in [a.inference.out.weight, a.dis.out.weight] {
        assert!(!nonzero(&g, id));
    }
    // The role losses: encoder, posterior, dissimilarity net; not the policy head.
    let (p, g) = grads(cfg(), true);
    let a = p.actor();
    for id in [a.encoder.fc.weight, a.inference.fc.weight, a.dis.fc.weight] {
        assert!(nonzero(&g, id));
    }
    assert!(!nonzero(&g, a.hyper_b.weight));
    // Without the specialisation term the dissimilarity net is idle and its value 0.
    let c = RomaConfig { dis_coef: 0.0, ..cfg() };
    let (p, g) = grads(c.clone(), true);
    assert!(!nonzero(&g, p.actor().dis.fc.weight));
    let mut q = policy(c);
    let batch = rollout(&mut q, &steps(2), 1);
    let mut tape = Tape::new(q.actor_params());
    let ev = q.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
    assert_eq!((ev.stats[1].1, ev.stats[3].1), (0.0, 0.0));
}

#[test]
fn the_role_losses_fall_under_their_own_gradient() {
    let mut p = policy(RomaConfig { kl_coef: 0.01, entropy_coef: 0.1, dis_coef: 1.0, ..cfg() });
    let batch = rollout(&mut p, &steps(4), 5);
    let (first, last) = aux_loss_descent(&mut p, &batch, 0.01, 40);
    assert!(last < first, "{first} → {last}");
}

#[test]
fn greedy_acting_is_deterministic_and_the_update_count_is_saved() {
    let mut p = policy(cfg());
    let d = steps(2);
    assert_eq!(greedy(&mut p, &d), greedy(&mut p, &d));
    assert_eq!(p.dims().actor_hidden, H);
    let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
    p.after_update(&UpdateInfo { iteration: 3, env_step: 30 }, &mut adam);
    let saved = p.extra_state();
    let mut q = policy(cfg());
    q.load_extra_state(&saved).unwrap();
    assert_eq!(q.extra_state(), saved);
    let e = q.load_extra_state(&serde_json::json!([])).unwrap_err();
    assert!(e.starts_with("roma state:"), "{e}");
}

#[test]
fn a_step_without_active_rows_does_not_count_in_the_mean_over_steps() {
    // The last of 4 steps has no active row (padding): both losses average over the 3
    // steps that have some, as `losses_by_hand` does.
    let c = cfg();
    let mut p = policy(c.clone());
    let mut batch = rollout(&mut p, &steps(4), 3);
    let slice = batch.chunks * N;
    let last = (batch.len - 1) * slice;
    batch.active[last..].fill(0.0);
    losses_against_the_hand_computed(&p, &c, &batch);
}

/// ROMA's losses of `batch` (keyed noise of domain 11) checked against [`losses_by_hand`]:
/// the losses, the tape's total and the hand-computed `(L_CE, L_dis, per-step KL sums)`.
fn losses_against_the_hand_computed(
    p: &RomaPolicy,
    c: &RomaConfig,
    batch: &ChunkBatch,
) -> (super::model::RomaLosses, f64, (f64, f64, Vec<f64>)) {
    let a = p.actor();
    let inp = CommInput::of_batch(batch, N, &batch.obs);
    let mut tape = Tape::new(p.actor_params());
    let mut noise = Vec::new();
    crate::grdc::graph::keyed_normal(11, &batch.obs, O, N, c.latent_dim, &mut noise);
    let out = a.forward(&mut tape, &inp, Some(&noise), &mut RomaBuffers::default());
    let losses = a.losses(&mut tape, &out, &inp, &batch.active, &mut RomaBuffers::default());
    let vals = (
        tape.data(out.mean).to_vec(),
        tape.data(out.var).to_vec(),
        tape.data(out.role).to_vec(),
        tape.data(out.hs).to_vec(),
    );
    let (ce, dis, sums) =
        losses_by_hand(p.actor_params(), a, c, batch, (&vals.0, &vals.1, &vals.2, &vals.3));
    assert!(
        (f64::from(losses.ce) - ce).abs() < 1e-4 * ce.abs().max(1.0),
        "ce {} vs {ce}",
        losses.ce
    );
    assert!((f64::from(losses.dis) - dis).abs() < 1e-5, "dis {} vs {dis}", losses.dis);
    let total = f64::from(tape.item(losses.total));
    (losses, total, (ce, dis, sums))
}
