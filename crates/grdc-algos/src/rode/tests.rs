//! Behavioural tests of RODE with hand-computed expectations.

use grdc_nn::{Adam, AdamConfig, Grads, ParamId, Tape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::{ActionRules, Clustering, RodeConfig};
use super::model::{Transitions, episode_steps, role_avail};
use super::policy::RodePolicy;
use super::roles::RoleSet;
use crate::policy::{ChunkBatch, Policy, UpdateInfo};
use crate::test_support::{A, B, N, O, S, aux_loss_descent, greedy, model, rollout, steps};

/// Small sizes; the plain rules (the test env has 4 actions).
fn cfg() -> RodeConfig {
    RodeConfig {
        action_latent_dim: 3,
        state_latent_dim: 4,
        n_role_clusters: 3,
        role_interval: 2,
        ..RodeConfig::default()
    }
}

fn policy(cfg: RodeConfig) -> RodePolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    RodePolicy::new(N, O, S, A, model(), cfg, false, 7, &mut rng).unwrap()
}

/// Three formed roles over `A = 4` actions: {0, 1}, {2, 3}, {3}.
fn formed_roles() -> RoleSet {
    let z: Vec<f32> = (0..A * 3).map(|i| ((i as f32) * 0.9).sin()).collect();
    let spaces = vec![
        vec![true, true, false, false],
        vec![false, false, true, true],
        vec![false, false, false, true],
    ];
    let role_latent = super::roles::role_latents(&spaces, &z, 3);
    RoleSet { formed: true, spaces, action_latent: z, role_latent }
}

fn with_roles(roles: &RoleSet) -> RodePolicy {
    let mut p = policy(cfg());
    p.load_extra_state(&serde_json::to_value(roles).unwrap()).unwrap();
    p
}

fn nonzero(g: &Grads, id: ParamId) -> bool {
    max_abs(g, id) > 0.0
}

fn max_abs(g: &Grads, id: ParamId) -> f32 {
    g.get(id).map_or(0.0, |t| t.data().iter().fold(0.0, |m, x| m.max(x.abs())))
}

fn evaluate(p: &RodePolicy, batch: &ChunkBatch) -> (Vec<f32>, Vec<(&'static str, f32)>) {
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, batch, &mut ChaCha8Rng::seed_from_u64(0));
    (tape.data(ev.log_probs).to_vec(), ev.stats)
}

#[test]
fn episode_steps_count_from_the_stored_tags_and_restart_with_episodes() {
    // Two teams of one agent, three steps. Team 0 continues an episode whose last action
    // was at step 4 (tag 5); team 1 starts fresh, then a new episode starts at step 2.
    let tags = [5.0, 0.0];
    let masks = [1.0, 0.0, 1.0, 1.0, 1.0, 0.0];
    let (mut steps, mut flags) = (Vec::new(), Vec::new());
    episode_steps(&tags, &masks, (3, 2, 1), 3, &mut steps, &mut flags);
    assert_eq!(steps, vec![5, 0, 6, 1, 7, 0]);
    assert_eq!(flags, vec![0.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
}

#[test]
fn before_formation_agents_act_uniformly_over_roles_and_actions() {
    let mut p = policy(cfg());
    assert_eq!(p.roles().n_roles(), 3);
    let d = steps(4);
    let batch = rollout(&mut p, &d, 3);
    let rows = B * N;
    for (i, &lp) in batch.old_log_probs.iter().enumerate() {
        // Every action is available; the roles are drawn at steps 0 and 2, and at the
        // episode start of env 0 at step 2.
        let t = i / rows;
        let decision = t.is_multiple_of(2);
        let want = -(A as f32).ln() - if decision { 3f32.ln() } else { 0.0 };
        assert!((lp - want).abs() < 1e-5, "row {i}: {lp} vs {want}");
    }
    assert!(batch.aux_actions.iter().all(|&r| r < 3));
}

#[test]
fn roles_are_chosen_every_c_steps_and_kept_in_between() {
    let mut p = with_roles(&formed_roles());
    let batch = rollout(&mut p, &steps(4), 5);
    let rows = B * N;
    let role = |t: usize, r: usize| batch.aux_actions[t * rows + r];
    for r in 0..rows {
        assert_eq!(role(1, r), role(0, r), "row {r} keeps its role at step 1");
        assert_eq!(role(3, r), role(2, r), "row {r} keeps its role at step 3");
    }
    // Over 10 agents and two decisions some agent changes its role.
    assert!((0..rows).any(|r| role(2, r) != role(0, r)));
}

#[test]
fn actions_stay_in_the_role_space_and_fall_back_to_the_available_ones() {
    let roles = formed_roles();
    let mut p = with_roles(&roles);
    let mut d = steps(4);
    // Agent 0 of every env can only stop (action 0): roles 1 and 2 leave it nothing.
    for t in 0..4 {
        for e in 0..B {
            let row = (t * B + e) * N;
            d.avail[row * A..(row + 1) * A].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        }
    }
    let batch = rollout(&mut p, &d, 6);
    for (k, (&a, &r)) in batch.actions.iter().zip(&batch.aux_actions).enumerate() {
        if k % N == 0 {
            assert_eq!(a, 0, "row {k}: the only available action");
        } else {
            assert!(roles.spaces[r as usize][a as usize], "row {k}: action {a} not in role {r}");
        }
    }
    let mut out = Vec::new();
    role_avail(&[1.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], &[2, 1], &roles, &mut out);
    assert_eq!(out, vec![0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
}

#[test]
fn chunk_evaluation_reproduces_the_rollout_before_and_after_formation() {
    for formed in [false, true] {
        let mut p = if formed { with_roles(&formed_roles()) } else { policy(cfg()) };
        let batch = rollout(&mut p, &steps(5), 4);
        let (lp, stats) = evaluate(&p, &batch);
        for (i, (x, y)) in batch.old_log_probs.iter().zip(&lp).enumerate() {
            assert!((x - y).abs() < 1e-5, "formed {formed}, row {i}: rollout {x} vs chunk {y}");
        }
        let names: Vec<&str> = stats.iter().map(|s| s.0).collect();
        assert_eq!(p.metric_keys(), names);
        let stat = |k: &str| stats.iter().find(|s| s.0 == k).unwrap().1;
        assert_eq!(stat("rode/roles"), 3.0);
        assert_eq!(stat("rode/encoder_loss") > 0.0, !formed, "the model trains until formation");
        let h = stat("rode/role_entropy");
        if formed {
            assert!(h > 0.0 && h <= 3f32.ln() + 1e-5, "{h}");
        } else {
            assert!((h - 3f32.ln()).abs() < 1e-5, "uniform over three roles: {h}");
        }
    }
}

#[test]
fn the_representation_loss_trains_the_model_and_ppo_the_policy() {
    let mut p = policy(cfg());
    let batch = rollout(&mut p, &steps(4), 2);
    let a = p.actor();
    let encoder = [a.encoder.action.0[0].weight, a.encoder.obs.0[0].weight];
    let policy_params = [a.role_heads.weight, a.selector.0[1].weight];
    for use_aux in [false, true] {
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
        let loss = if use_aux { ev.aux_loss.unwrap() } else { tape.sum(ev.log_probs) };
        let mut g = Grads::new();
        tape.backward(loss, 1.0, &mut g);
        for id in encoder {
            assert_eq!(nonzero(&g, id), use_aux, "encoder, aux {use_aux}");
        }
        // Before formation every logit is equal: PPO's term moves no policy parameter.
        for id in policy_params {
            // (Rounding leaves about 1e-6.)
            assert!(max_abs(&g, id) < 1e-4, "policy, aux {use_aux}: {}", max_abs(&g, id));
        }
    }
    // After formation PPO's term trains the role heads and the selector; no auxiliary loss.
    let mut p = with_roles(&formed_roles());
    let batch = rollout(&mut p, &steps(4), 2);
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, &batch, &mut ChaCha8Rng::seed_from_u64(0));
    assert!(ev.aux_loss.is_none());
    let loss = tape.sum(ev.log_probs);
    let mut g = Grads::new();
    tape.backward(loss, 1.0, &mut g);
    let a = p.actor();
    let role_gru = p.actor_params().id("actor.rode.role_body.gru.weight_hh").unwrap();
    for id in [a.role_heads.weight, a.selector.0[1].weight, role_gru] {
        assert!(max_abs(&g, id) > 1e-3, "a policy parameter without gradient: {}", max_abs(&g, id));
    }
    assert!(!nonzero(&g, a.encoder.action.0[0].weight));
}

#[test]
fn the_representation_loss_falls() {
    let mut p = policy(cfg());
    let batch = rollout(&mut p, &steps(5), 3);
    let (first, last) = aux_loss_descent(&mut p, &batch, 0.01, 60);
    assert!(last < 0.5 * first, "loss {first} → {last}");
}

#[test]
fn transitions_skip_episode_ends_the_last_step_and_the_dead() {
    let d = steps(4);
    let mut p = policy(cfg());
    let batch = rollout(&mut p, &d, 1);
    let tr = Transitions::collect(
        &batch.obs,
        &batch.actions,
        &batch.rewards,
        &batch.masks,
        &batch.valid,
        &batch.active,
        (4, B, N),
        (O, A),
    );
    // Steps 0→1, 1→2, 2→3 of both envs, minus env 0's 1→2 (an episode starts at 2), minus the
    // dead agent of env 1 at steps 1 and 2: 5 + 5 + 0 + 4 + 5 + 4 = 23.
    assert_eq!(tr.len(), 23);
    assert_eq!(tr.input_dim(), O + A * (N - 1));
    // The first transition: env 0, agent 0, step 0; its teammates' actions one-hot.
    assert_eq!(&tr.inputs[..O], &batch.obs[..O]);
    let others = &tr.inputs[O..O + A * (N - 1)];
    for (j, chunk) in others.chunks(A).enumerate() {
        let mut hot = [0.0; A];
        hot[batch.actions[j + 1] as usize] = 1.0;
        assert_eq!(chunk, &hot[..], "teammate {}", j + 1);
    }
    assert_eq!(&tr.next_obs[..O], &batch.obs[B * N * O..B * N * O + O]);
    assert_eq!(tr.rewards[0], batch.rewards[0]);
}

#[test]
fn the_roles_form_once_after_the_start_and_survive_a_checkpoint() {
    let mut p = policy(RodeConfig { role_update_start: 100, ..cfg() });
    let mut adam = Adam::new(AdamConfig::default(), p.actor_params());
    p.after_update(&UpdateInfo { iteration: 1, env_step: 100 }, &mut adam);
    assert!(!p.roles().formed, "formation waits until the start is passed");
    p.after_update(&UpdateInfo { iteration: 2, env_step: 101 }, &mut adam);
    let roles = p.roles().clone();
    assert!(roles.formed && roles.n_roles() >= 3);
    assert_eq!(roles.action_latent, p.actor().action_representations(p.actor_params()));
    // Every action belongs to some role (the plain rules keep every cluster).
    for a in 0..A {
        assert!(roles.spaces.iter().any(|s| s[a]), "action {a} in no role");
    }
    p.after_update(&UpdateInfo { iteration: 3, env_step: 200 }, &mut adam);
    assert_eq!(p.roles(), &roles, "formed once");
    let saved = p.extra_state();
    let mut q = policy(cfg());
    q.load_extra_state(&saved).unwrap();
    assert_eq!(q.roles(), &roles);
    let mut bad = saved.clone();
    bad["action_latent"] = serde_json::json!([1.0]);
    assert!(q.load_extra_state(&bad).unwrap_err().contains("rode state"));
    assert!(q.load_extra_state(&serde_json::json!({"roles": 1})).is_err());
}

#[test]
fn greedy_acting_is_deterministic_and_smac_rules_need_smac_actions() {
    let mut p = with_roles(&formed_roles());
    let d = steps(2);
    assert!(p.step_telemetry(0).is_none(), "nothing before a greedy step");
    assert_eq!(greedy(&mut p, &d), greedy(&mut p, &d));
    // The roles of env 1's agents in GRDC's telemetry format; agent 2 is alive at step 0.
    let t = p.step_telemetry(1).expect("telemetry after a greedy step");
    let roles = t["roles"].as_array().unwrap();
    assert_eq!(roles.len(), N);
    assert!(roles.iter().all(|r| r.as_u64().is_some_and(|r| r < 3)), "{t}");
    assert_eq!(t["active"], serde_json::json!([0, 1, 2]));
    assert_eq!(t["graph"], serde_json::json!([]));
    assert_eq!(p.rules(), ActionRules::None);
    let forced = RodeConfig { action_rules: ActionRules::Smac, ..cfg() };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let e = RodePolicy::new(N, O, S, A, model(), forced, false, 7, &mut rng).err().unwrap();
    assert_eq!(e.path(), "rode.action_rules");
}

#[test]
fn sird_roles_carry_their_communities_representations() {
    let mut p = policy(RodeConfig { clustering: Clustering::Sird, ..cfg() });
    assert_eq!(p.actor().max_roles, 4, "one head per action, at least four");
    p.form_roles();
    let roles = p.roles().clone();
    let z = p.actor().action_representations(p.actor_params());
    let c = super::sird::sird(&z, A);
    assert!(roles.formed && roles.n_roles() >= 3 && roles.n_roles() <= 4);
    // Every role's representation is the representation of the community its space is.
    for (space, latent) in roles.spaces.iter().zip(roles.role_latent.chunks(3)) {
        let members: Vec<usize> = (0..A).filter(|&a| space[a]).collect();
        let community = c.labels[members[0]] as usize;
        assert!(members.iter().all(|&m| c.labels[m] as usize == community), "{roles:?}");
        assert_eq!(latent, &c.reprs[community * 3..(community + 1) * 3]);
    }
    let batch = rollout(&mut p, &steps(4), 8);
    let (lp, _) = evaluate(&p, &batch);
    for (x, y) in batch.old_log_probs.iter().zip(&lp) {
        assert!((x - y).abs() < 1e-5, "rollout {x} vs chunk {y}");
    }
}
