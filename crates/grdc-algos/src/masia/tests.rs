//! Behavioural tests of MASIA with hand-computed expectations.

use std::sync::Arc;

use grdc_nn::{Grads, ParamStore, Tape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::MasiaConfig;
use super::latent::{LatentModel, LossInput};
use super::model::MasiaActor;
use super::policy::MasiaPolicy;
use crate::comm::model::CommInput;
use crate::policy::{Policy, UpdateInfo};
use crate::test_support::{
    A, H, N, O, S, apply, greedy, model, obs, perturb, rollout, steps, visibility, with_team_step,
};

fn cfg() -> MasiaConfig {
    MasiaConfig {
        encoder_hidden: 6,
        latent_dim: 3,
        ob_embed: 5,
        model_hidden: 7,
        spr_dim: 4,
        ..MasiaConfig::default()
    }
}

fn policy(cfg: MasiaConfig) -> MasiaPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    MasiaPolicy::new(N, O, S, A, model(), cfg, &mut rng).unwrap()
}

#[test]
fn chunk_evaluation_reproduces_the_rollout_through_both_recurrences() {
    let mut p = policy(cfg());
    assert_eq!(p.name(), "masia");
    assert_eq!(p.dims().actor_hidden, H + 6, "the state holds [h ‖ e]");
    let d = steps(4);
    let batch = rollout(&mut p, &d, 4);
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
    for (i, (x, y)) in batch.old_log_probs.iter().zip(tape.data(ev.log_probs)).enumerate() {
        assert!((x - y).abs() < 1e-5, "row {i}: rollout {x} vs chunk {y}");
    }
    let names: Vec<&str> = ev.stats.iter().map(|s| s.0).collect();
    assert_eq!(p.metric_keys(), names);
    let aux = ev.aux_loss.expect("the representation loss");
    assert!(tape.item(aux).is_finite() && tape.item(aux) > 0.0);
}

fn actor(cfg: &MasiaConfig) -> (ParamStore, MasiaActor) {
    let mut store = ParamStore::new();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = MasiaActor::new(&mut store, N, O, A, &model(), cfg, &mut rng);
    (store, a)
}

/// `(z [N·D], logits [N, A])` of one team-step.
fn one_step(store: &ParamStore, a: &MasiaActor, x: &[f32], alive: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let mut tape = Tape::inference(store);
    let out =
        with_team_step(x, alive, a.state_size(), |inp| a.forward(&mut tape, inp, Arc::default()));
    (tape.data(out.enc.z).to_vec(), tape.data(out.logits).to_vec())
}

#[test]
fn dead_agents_neither_send_nor_receive_and_leave_zeros_in_the_latent() {
    let c = cfg();
    let (store, a) = actor(&c);
    let d = c.latent_dim;
    let mut alive = vec![1.0; N];
    alive[2] = 0.0;
    let x = obs(1, 0.4);
    let (z, logits) = one_step(&store, &a, &x, &alive);
    assert_eq!(z.len(), N * d);
    assert!(z[2 * d..3 * d].iter().all(|&v| v == 0.0), "the dead agent's part of z is zero");
    assert!(z[..2 * d].iter().any(|&v| v != 0.0));
    // The dead agent's input changes nothing for the living ones.
    let mut x2 = x.clone();
    perturb(&mut x2[2 * O..3 * O]);
    let (z2, logits2) = one_step(&store, &a, &x2, &alive);
    assert_eq!(z, z2);
    for i in (0..N).filter(|&i| i != 2) {
        assert_eq!(logits[i * A..(i + 1) * A], logits2[i * A..(i + 1) * A], "agent {i}");
    }
    // A living agent's input reaches every teammate (the aggregator spans the team, the
    // visibility graph does not limit it: agent 4 sees nobody).
    let mut x3 = x.clone();
    perturb(&mut x3[O..2 * O]);
    let (z3, logits3) = one_step(&store, &a, &x3, &alive);
    assert_ne!(z3[4 * d..5 * d], z[4 * d..5 * d]);
    assert_ne!(logits3[4 * A..5 * A], logits[4 * A..5 * A]);
}

#[test]
fn the_gate_scales_the_team_latent_per_agent() {
    // (M5): with W_g = 0 and a gate bias of −40 every gate is σ(−40) ≈ 0, so the policy
    // sees no latent at all, and the logits equal those of a team whose aggregator outputs
    // zeros.
    let c = cfg();
    let (mut store, a) = actor(&c);
    let x = obs(1, 0.9);
    let alive = vec![1.0; N];
    let w = store.get(a.gate.weight).shape();
    store.set(a.gate.weight, grdc_nn::Tensor::zeros(w));
    let b = store.get(a.gate.bias.unwrap()).shape();
    store.set(a.gate.bias.unwrap(), grdc_nn::Tensor::full(b, -40.0));
    let (_, closed) = one_step(&store, &a, &x, &alive);
    let zw = store.get(a.aggregator.out.weight).shape();
    store.set(a.aggregator.out.weight, grdc_nn::Tensor::zeros(zw));
    let (z0, no_latent) = one_step(&store, &a, &x, &alive);
    assert!(z0.iter().all(|&v| v == 0.0));
    for (p, q) in closed.iter().zip(&no_latent) {
        assert!((p - q).abs() < 1e-6, "{p} vs {q}");
    }
}

#[test]
fn prediction_weights_stop_at_chunk_ends_padding_and_episode_starts() {
    // L = 4, C = 2: chunk 0 starts an episode at l = 2; chunk 1 is padded at l = 3.
    let (l, c) = (4, 2);
    let valid = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0];
    let masks = [0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0];
    let d = LossInput {
        len: l,
        chunks: c,
        state: &[],
        valid: &valid,
        masks: &masks,
        rewards: &[],
        actions: &[],
        target: &[],
    };
    let mut w = valid.to_vec();
    super::latent::shift_weights(&mut w, &d, 1);
    // Row l·C + c: (0,0)→(1,0) ok; (1,0)→(2,0) crosses the episode start; (2,0)→(3,0) ok;
    // (0,1)→(1,1), (1,1)→(2,1) ok; (2,1)→(3,1) is padding; l = 3 leaves the chunk.
    assert_eq!(w, [1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    super::latent::shift_weights(&mut w, &d, 2);
    // k = 2: (0,0)→(2,0) crosses the start; (0,1)→(2,1) ok; (1,1)→(3,1) is padding.
    assert_eq!(w, [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

/// (M8)–(M12) one team-step and one horizon at a time, in `f64`.
fn literal_loss(
    m: &LatentModel,
    store: &ParamStore,
    z: &[f32],
    d: &LossInput<'_>,
    c: &MasiaConfig,
) -> f64 {
    let (l, ch) = (d.len, d.chunks);
    let t = l * ch;
    let nd = z.len() / t;
    let s = d.state.len() / t;
    let denom: f64 = d.valid.iter().map(|&v| f64::from(v)).sum();
    let mut tape = Tape::inference(store);
    let (mut rec, mut spr, mut rew) = (0.0f64, 0.0f64, 0.0f64);
    for row in 0..t {
        let (li, ci) = (row / ch, row % ch);
        if d.valid[row] == 0.0 {
            continue;
        }
        let zt = tape.constant_slice([1, nd], &z[row * nd..(row + 1) * nd]);
        let dec = m.decoder.forward(&mut tape, zt);
        for (j, &v) in tape.data(dec).iter().enumerate() {
            rec += f64::from(v - d.state[row * s + j]).powi(2);
        }
        let mut zk = zt;
        for k in 0..=c.pred_len {
            let at = (li + k) * ch + ci;
            if k > 0 {
                let ok = li + k < l
                    && d.valid[at] > 0.0
                    && (1..=k).all(|j| d.masks[(li + j) * ch + ci] > 0.0);
                if !ok {
                    break;
                }
                let prev = (li + k - 1) * ch + ci;
                let a = m.action_embed.out_features;
                let n = nd / c.latent_dim;
                let mut onehot = vec![0.0; n * m.action_embed.in_features];
                for i in 0..n {
                    onehot[i * m.action_embed.in_features + d.actions[prev * n + i] as usize] = 1.0;
                }
                let x = tape.constant_slice([n, m.action_embed.in_features], &onehot);
                let e = m.action_embed.forward(&mut tape, x);
                let e = tape.reshape(e, [1, n * a]);
                let psi = m.joint_action.forward(&mut tape, e);
                let phi = m.latent.forward(&mut tape, zk);
                let f = tape.concat(&[phi, psi], 1);
                let dz = m.fusion.forward(&mut tape, f);
                zk = tape.add(zk, dz);
            }
            let p = m.projection.forward(&mut tape, zk);
            let p = m.predictor.forward(&mut tape, p);
            let sd = c.spr_dim;
            for (j, &v) in tape.data(p).iter().enumerate() {
                spr += f64::from(v - d.target[at * sd + j]).powi(2) / sd as f64;
            }
            let r = m.reward.forward(&mut tape, zk);
            rew += f64::from(tape.item(r) - d.rewards[at]).powi(2);
        }
    }
    let (rec, spr, rew) = (rec / (s as f64 * denom), spr / denom, rew / denom);
    f64::from(c.repr_coef) * (rec + f64::from(c.spr_coef) * spr + f64::from(c.rew_coef) * rew)
}

#[test]
fn the_batched_representation_loss_equals_a_step_by_step_evaluation() {
    let c = MasiaConfig { pred_len: 2, spr_coef: 0.7, rew_coef: 1.3, repr_coef: 0.5, ..cfg() };
    let mut store = ParamStore::new();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let m = LatentModel::new(&mut store, N, A, S, &c, &mut rng);
    let (l, ch) = (4, 2);
    let t = l * ch;
    let nd = N * c.latent_dim;
    let z: Vec<f32> = (0..t * nd).map(|i| (i as f32 * 0.37).sin()).collect();
    let state: Vec<f32> = (0..t * S).map(|i| (i as f32 * 0.21).cos()).collect();
    let target: Vec<f32> = (0..t * c.spr_dim).map(|i| (i as f32 * 0.11).sin() * 0.5).collect();
    let rewards: Vec<f32> = (0..t).map(|i| i as f32 * 0.25 - 1.0).collect();
    let actions: Vec<u32> = (0..t * N).map(|i| (i * 7 % A) as u32).collect();
    let valid = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0];
    let masks = [0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0];
    let d = LossInput {
        len: l,
        chunks: ch,
        state: &state,
        valid: &valid,
        masks: &masks,
        rewards: &rewards,
        actions: &actions,
        target: &target,
    };
    let mut tape = Tape::new(&store);
    let zv = tape.constant_slice([t, nd], &z);
    let loss = m.loss(&mut tape, zv, &d);
    let want = literal_loss(&m, &store, &z, &d, &c);
    let got = f64::from(tape.item(loss.total));
    assert!((got - want).abs() < 1e-4 * want.abs().max(1.0), "{got} vs {want}");
    let parts = 0.5
        * (f64::from(loss.reconstruction)
            + 0.7 * f64::from(loss.latent_prediction)
            + 1.3 * f64::from(loss.reward_prediction));
    assert!((parts - got).abs() < 1e-5 * got.abs().max(1.0));
}

#[test]
fn gradients_reach_the_aggregator_from_the_policy_and_the_representation_loss() {
    let mut p = policy(cfg());
    let d = steps(3);
    let batch = rollout(&mut p, &d, 2);
    let grads = |use_aux: bool| {
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
        let loss = if use_aux { ev.aux_loss.unwrap() } else { tape.sum(ev.log_probs) };
        let mut g = Grads::new();
        tape.backward(loss, 1.0, &mut g);
        g
    };
    let nonzero = |g: &Grads, id| g.get(id).is_some_and(|t| t.data().iter().any(|&x| x != 0.0));
    let (a, m) = (p.actor(), p.latent_model());
    let policy_grads = grads(false);
    // Rule C2: the receivers' policy loss reaches the aggregator through the gate.
    for id in [
        a.aggregator.qkv[0].weight,
        a.aggregator.gru.weight_ih,
        a.aggregator.out.weight,
        a.gate.weight,
    ] {
        assert!(nonzero(&policy_grads, id));
    }
    assert!(
        !nonzero(&policy_grads, m.decoder.weight),
        "the decoder serves the auxiliary loss only"
    );
    let aux_grads = grads(true);
    for id in [
        a.aggregator.qkv[1].weight,
        a.aggregator.out.weight,
        m.decoder.weight,
        m.predictor.fc2.weight,
        m.fusion.fc1.weight,
        m.joint_action.fc1.weight,
        m.action_embed.weight,
        m.reward.fc2.weight,
    ] {
        assert!(nonzero(&aux_grads, id));
    }
    assert!(
        !nonzero(&aux_grads, a.head.weight),
        "the representation loss leaves the policy head alone"
    );
}

#[test]
fn the_momentum_copy_is_the_previous_updates_parameters() {
    let mut p = policy(cfg());
    let snapshot = |s: &ParamStore| s.ids().map(|id| s.get(id).data().to_vec()).collect::<Vec<_>>();
    assert_eq!(snapshot(p.target_params()), snapshot(p.actor_params()));
    let bump = |p: &mut MasiaPolicy| {
        let s = p.actor_params_mut();
        let id = s.ids().next().unwrap();
        s.get_mut(id).data_mut()[0] += 1.0;
    };
    bump(&mut p);
    assert_ne!(snapshot(p.target_params()), snapshot(p.actor_params()));
    let mut adam = grdc_nn::Adam::new(grdc_nn::AdamConfig::default(), p.actor_params());
    p.after_update(&UpdateInfo { iteration: 1, env_step: 1 }, &mut adam);
    assert_eq!(snapshot(p.target_params()), snapshot(p.actor_params()));
    bump(&mut p);
    p.after_load();
    assert_eq!(snapshot(p.target_params()), snapshot(p.actor_params()));
}

#[test]
fn without_the_representation_loss_there_is_no_auxiliary_term() {
    let mut p = policy(MasiaConfig { repr_coef: 0.0, ..cfg() });
    let d = steps(2);
    let batch = rollout(&mut p, &d, 1);
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
    assert!(ev.aux_loss.is_none());
    assert_eq!(p.metric_keys(), ["masia/attention_entropy"]);
    // Only the reconstruction: the transition model is not run.
    let mut p = policy(MasiaConfig { spr_coef: 0.0, rew_coef: 0.0, ..cfg() });
    let batch = rollout(&mut p, &d, 1);
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
    assert!(ev.aux_loss.is_some());
    assert_eq!(p.metric_keys(), ["masia/attention_entropy", "masia/reconstruction"]);
    // Greedy acting is deterministic.
    let (g1, g2) = (greedy(&mut p, &d), greedy(&mut p, &d));
    assert_eq!(g1, g2);
}

#[test]
fn a_dead_agents_part_of_the_latent_is_zero_whatever_its_aggregator_outputs() {
    // (M4): z_i = alive_i · W_z e_i. With a bias of 0.5 on W_z a dead agent's aggregator
    // (which receives nothing) still outputs W_z e_i + b_z ≠ 0; only the alive factor zeros it.
    let c = cfg();
    let (mut store, a) = actor(&c);
    let d = c.latent_dim;
    let bias = a.aggregator.out.bias.expect("W_z has a bias");
    let shape = store.get(bias).shape();
    store.set(bias, grdc_nn::Tensor::full(shape, 0.5));
    let mut alive = vec![1.0; N];
    alive[2] = 0.0;
    let (z, _) = one_step(&store, &a, &obs(1, 0.4), &alive);
    assert!(z[2 * d..3 * d].iter().all(|&v| v == 0.0), "{z:?}");
    assert!(z[..2 * d].iter().any(|&v| v != 0.0));
}

#[test]
fn attention_weights_are_the_scaled_softmax_over_the_agent_and_its_living_teammates() {
    // (M2): w_ij = softmax_j(q_i · k_j / √d_a) over A_i = {i} ∪ living teammates, the agent
    // itself first; d_a = 4, so the scores are halved.
    let c = MasiaConfig { attn_dim: 4, ..cfg() };
    let (mut store, a) = actor(&c);
    for lin in &a.aggregator.qkv[..2] {
        for v in store.get_mut(lin.weight).data_mut() {
            *v *= 3.0;
        }
    }
    let mut alive = vec![1.0; N];
    alive[3] = 0.0;
    let x = obs(1, 0.7);
    let mut tape = Tape::inference(&store);
    let out =
        with_team_step(&x, &alive, a.state_size(), |inp| a.forward(&mut tape, inp, Arc::default()));
    let got = tape.data(out.enc.weights).to_vec();
    let [wq, wk, _] = &a.aggregator.qkv;
    let q: Vec<Vec<f32>> = x.chunks(O).map(|r| apply(&store, wq, r)).collect();
    let k: Vec<Vec<f32>> = x.chunks(O).map(|r| apply(&store, wk, r)).collect();
    let dot = |i: usize, j: usize| -> f64 {
        q[i].iter().zip(&k[j]).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
    };
    let softmax = |s: &[f64]| -> Vec<f64> {
        let top = s.iter().copied().fold(f64::MIN, f64::max);
        let e: Vec<f64> = s.iter().map(|v| (v - top).exp()).collect();
        let sum: f64 = e.iter().sum();
        e.into_iter().map(|v| v / sum).collect()
    };
    let (mut at, mut unscaled_gap) = (0, 0.0f64);
    for i in 0..N {
        let senders: Vec<u32> = if alive[i] > 0.5 {
            std::iter::once(i)
                .chain((0..N).filter(|&j| j != i && alive[j] > 0.5))
                .map(|j| j as u32)
                .collect()
        } else {
            Vec::new()
        };
        assert_eq!(out.edges.row(i), &senders[..], "A_{i}");
        let scores: Vec<f64> = senders.iter().map(|&j| dot(i, j as usize)).collect();
        let halved: Vec<f64> = scores.iter().map(|s| s / 2.0).collect();
        for (want, plain) in softmax(&halved).into_iter().zip(softmax(&scores)) {
            assert!((f64::from(got[at]) - want).abs() < 1e-5, "edge {at}: {} vs {want}", got[at]);
            unscaled_gap = unscaled_gap.max((want - plain).abs());
            at += 1;
        }
    }
    assert_eq!(at, got.len());
    assert!(unscaled_gap > 1e-3, "the scale would not show: {unscaled_gap}");
}

#[test]
fn an_episode_start_inside_a_chunk_resets_the_aggregator_state() {
    // (M3): the second of two steps starts an episode (mask 0), so its latent is that of a
    // first step from zero states, whatever the first step left in `e`.
    let c = cfg();
    let (store, a) = actor(&c);
    let nd = N * c.latent_dim;
    let x = obs(2, 0.3);
    let alive = vec![1.0; 2 * N];
    let vis: Vec<f32> = visibility().repeat(2);
    let h0 = vec![0.0; N * a.state_size()];
    let mut tape = Tape::inference(&store);
    let inp = CommInput {
        steps: 2,
        groups: 1,
        n: N,
        x: &x,
        visible: &vis,
        alive: &alive,
        masks: &[1.0, 0.0],
        h0: &h0,
    };
    let out = a.forward(&mut tape, &inp, Arc::default());
    let second = tape.data(out.enc.z)[nd..].to_vec();
    let (fresh, _) = one_step(&store, &a, &x[N * O..], &alive[..N]);
    for (g, w) in second.iter().zip(&fresh) {
        assert!((g - w).abs() < 1e-6, "{second:?} vs {fresh:?}");
    }
}
