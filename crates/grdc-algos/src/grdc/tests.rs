//! Behavioural tests of the GRDC actor and policy with hand-computed expectations.

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{Adam, AdamConfig, Grads, ParamStore, Tape, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::{CommKind, CommPath, GrdcConfig};
use super::graph::{living_pair_edges, neighbour_edges, same_role_edges};
use super::model::{ActorInput, GrdcActor};
use super::policy::GrdcPolicy;
use super::regularisers::role_entropy;
use crate::policy::{ActMode, Policy, UpdateInfo};
use crate::test_support::{A, B, H, N, O, S, StepData, act, batch, model, obs, visibility};

fn actor(cfg: &GrdcConfig) -> (ParamStore, GrdcActor) {
    let mut store = ParamStore::new();
    let a = GrdcActor::new(&mut store, O, A, &model(), cfg, &mut ChaCha8Rng::seed_from_u64(3));
    (store, a)
}

/// Noise that forces agent `i` into role `roles[i]`.
fn forcing_noise(roles: &[usize], k: usize) -> Vec<f32> {
    let mut v = vec![0.0; roles.len() * k];
    for (i, &r) in roles.iter().enumerate() {
        v[i * k + r] = 1e4;
    }
    v
}

struct Run {
    z: Vec<f32>,
    beta: Vec<f32>,
    h: Vec<f32>,
    logits: Vec<f32>,
    roles: Vec<u32>,
    graph: Arc<EdgeList>,
}

fn run(
    cfg: &GrdcConfig,
    x: &[f32],
    vis: &[f32],
    alive: &[f32],
    roles: &[usize],
    sparse: bool,
) -> Run {
    let (store, a) = actor(cfg);
    let mut tape = Tape::inference(&store);
    let noise = forcing_noise(roles, cfg.prototypes);
    let h0 = vec![0.0; N * H];
    let inp = ActorInput {
        steps: 1,
        groups: 1,
        n: N,
        x,
        visible: vis,
        alive,
        masks: &[0.0],
        h0: &h0,
        noise: Some(&noise),
        active: &vec![1.0; cfg.prototypes],
        sparse,
    };
    let out = a.forward(&mut tape, &inp);
    Run {
        z: tape.data(out.z).to_vec(),
        beta: tape.data(out.beta).to_vec(),
        h: tape.data(out.h).to_vec(),
        logits: tape.data(out.logits).to_vec(),
        roles: out.role_index.clone(),
        graph: out.graph_edges.clone(),
    }
}

#[test]
fn attention_excludes_self_and_unseen_and_isolated_agents_get_zero_context() {
    let cfg = GrdcConfig::default();
    let r = run(&cfg, &obs(1, 0.0), &visibility(), &[1.0; N], &[0, 1, 2, 3, 4], false);
    assert_eq!(r.graph.row(0), &[1]);
    assert_eq!(r.graph.row(1), &[0]);
    assert_eq!(r.graph.row(2), &[3]);
    assert_eq!(r.graph.row(3), &[2], "j sees i ⇒ j ∈ G_i");
    assert!(r.graph.row(4).is_empty());
    let d = 2 * H;
    assert!(r.z[4 * d + H..5 * d].iter().all(|&v| v == 0.0), "isolated agent: x = 0");
    // Agent 0 has one neighbour: its weight is 1, so x_0 = W_V h_1 ≠ 0.
    assert!(r.z[H..d].iter().any(|&v| v != 0.0));
}

#[test]
fn messages_flow_only_inside_a_role_and_a_lone_agent_gets_zero() {
    for sparse in [false, true] {
        let cfg = GrdcConfig::default();
        // Agents 0 and 2 share role 1; agents 1, 3, 4 are alone in roles 0, 5, 6.
        let r = run(&cfg, &obs(1, 1.0), &visibility(), &[1.0; N], &[1, 0, 1, 5, 6], sparse);
        assert_eq!(r.roles, vec![1, 0, 1, 5, 6]);
        // With exactly one same-role peer the weight is 1: β_0 = h_2, β_2 = h_0.
        for (i, j) in [(0, 2), (2, 0)] {
            for c in 0..H {
                assert!(
                    (r.beta[i * H + c] - r.h[j * H + c]).abs() < 1e-5,
                    "sparse={sparse}: β_{i} = h_{j}"
                );
            }
        }
        for i in [1, 3, 4] {
            assert!(
                r.beta[i * H..(i + 1) * H].iter().all(|&v| v == 0.0),
                "sparse={sparse}: agent {i} is alone"
            );
        }
    }
}

#[test]
fn dead_agents_neither_send_nor_receive() {
    let cfg = GrdcConfig::default();
    let alive = [1.0, 1.0, 0.0, 1.0, 1.0];
    let r = run(&cfg, &obs(1, 2.0), &visibility(), &alive, &[1, 1, 1, 2, 3], false);
    // Agent 0 and 1 share role 1 with the dead agent 2: β_0 = h_1 only.
    for c in 0..H {
        assert!((r.beta[c] - r.h[H + c]).abs() < 1e-5);
    }
    assert!(r.beta[2 * H..3 * H].iter().all(|&v| v == 0.0));
    assert!(r.graph.row(3).is_empty(), "its only neighbour is dead");
}

/// Gradient of `Σ β_0` with respect to `h` on a tape, from `h` as an input.
fn message_grad(roles_of: [usize; N]) -> Tensor {
    let cfg = GrdcConfig::default();
    let (store, a) = actor(&cfg);
    let mut tape = Tape::new(&store);
    let h = tape.input_with_grad(&Tensor::from_vec(
        [N, H],
        (0..N * H).map(|i| (i as f32 * 0.37).sin()).collect(),
    ));
    let k = cfg.prototypes;
    let mut onehot = vec![0.0; N * k];
    for (i, &r) in roles_of.iter().enumerate() {
        onehot[i * k + r] = 1.0;
    }
    let roles = tape.constant_slice([N, k], &onehot);
    let mut edges = EdgeList::new();
    living_pair_edges(1, N, &[1.0; N], &mut edges);
    let (beta, _) = a.intra_role_message(&mut tape, h, roles, &Arc::new(edges));
    let b0 = tape.narrow(beta, 0, 0, 1);
    let loss = tape.sum(b0);
    let mut g = Grads::new();
    tape.backward(loss, 1.0, &mut g);
    tape.grad(h).unwrap()
}

#[test]
fn gradients_reach_same_role_encoders_only() {
    let g = message_grad([0, 1, 0, 1, 2]);
    let norm = |i: usize| g.data()[i * H..(i + 1) * H].iter().map(|v| v.abs()).sum::<f32>();
    assert!(norm(2) > 1e-4, "same role: agent 0's message depends on h_2");
    for j in [1, 3, 4] {
        assert_eq!(norm(j), 0.0, "different role: no gradient to agent {j}");
    }
    // End to end: agent 0's logits change with agent 2's observation only when they share a
    // role (agent 2 is not in G_0).
    let cfg = GrdcConfig::default();
    let vis = visibility();
    let base = obs(1, 0.0);
    let mut moved = base.clone();
    // Not a constant shift: the input LayerNorm would remove it.
    moved[2 * O..3 * O].iter_mut().enumerate().for_each(|(c, v)| *v += 0.3 * c as f32);
    for (roles, coupled) in [([1, 0, 1, 2, 3], true), ([1, 0, 4, 2, 3], false)] {
        let a = run(&cfg, &base, &vis, &[1.0; N], &roles, false);
        let b = run(&cfg, &moved, &vis, &[1.0; N], &roles, false);
        let diff: f32 = a.logits[..A].iter().zip(&b.logits[..A]).map(|(x, y)| (x - y).abs()).sum();
        assert_eq!(diff > 0.0, coupled, "roles {roles:?}: logit change {diff}");
    }
}

#[test]
fn permuting_agents_permutes_outputs() {
    let cfg = GrdcConfig::default();
    let perm = [3usize, 0, 4, 1, 2]; // new agent p takes old agent perm[p]
    let x = obs(1, 0.3);
    let vis = visibility();
    let roles = [1usize, 0, 1, 2, 2];
    let a = run(&cfg, &x, &vis, &[1.0; N], &roles, false);
    let mut xp = vec![0.0; N * O];
    let mut vp = vec![0.0; N * N];
    let mut rp = [0usize; N];
    for p in 0..N {
        xp[p * O..(p + 1) * O].copy_from_slice(&x[perm[p] * O..(perm[p] + 1) * O]);
        rp[p] = roles[perm[p]];
        for q in 0..N {
            vp[p * N + q] = vis[perm[p] * N + perm[q]];
        }
    }
    let b = run(&cfg, &xp, &vp, &[1.0; N], &rp, false);
    for (p, &src) in perm.iter().enumerate() {
        for c in 0..A {
            let (u, v) = (b.logits[p * A + c], a.logits[src * A + c]);
            assert!((u - v).abs() < 1e-5, "agent {p} action {c}: {u} vs {v}");
        }
    }
}

#[test]
fn sparse_and_dense_paths_agree() {
    let cfg = GrdcConfig::default();
    let x = obs(1, 0.9);
    let roles = [2, 2, 3, 2, 3];
    let d = run(&cfg, &x, &visibility(), &[1.0; N], &roles, false);
    let s = run(&cfg, &x, &visibility(), &[1.0; N], &roles, true);
    for (u, v) in d.logits.iter().zip(&s.logits) {
        assert!((u - v).abs() < 1e-6);
    }
    let mut e1 = EdgeList::new();
    same_role_edges(1, N, 10, &[2, 2, 3, 2, 3], &[1.0; N], &mut Default::default(), &mut e1);
    assert_eq!(e1.row(0), &[1, 3]);
    let mut e2 = EdgeList::new();
    neighbour_edges(1, N, &visibility(), &[1.0; N], &mut e2);
    assert_eq!(e2.len(), 4);
}

#[test]
fn ablation_switches_remove_their_component() {
    let names = |cfg: &GrdcConfig| {
        let (store, _) = actor(cfg);
        store.ids().map(|id| store.name(id).to_string()).collect::<Vec<_>>()
    };
    let full = names(&GrdcConfig::default());
    assert!(full.iter().any(|n| n.starts_with("actor.graph.")));
    let ng = GrdcConfig::ablation("no_graph").unwrap();
    assert!(!names(&ng).iter().any(|n| n.starts_with("actor.graph.")));
    let r = run(&ng, &obs(1, 0.0), &visibility(), &[1.0; N], &[0, 1, 2, 3, 4], false);
    assert_eq!(r.z.len(), N * H, "no_graph: z = h");
    for c in 0..N * H {
        assert_eq!(r.z[c], r.h[c]);
    }
    // no_comm: β is the matched prototype row, even for an agent alone in its role.
    let nc = GrdcConfig::ablation("no_comm").unwrap();
    assert_eq!(nc.comm, CommKind::Prototype);
    let (store, a) = actor(&nc);
    let p = store.get(a.prototypes).clone();
    let r = run(&nc, &obs(1, 0.0), &visibility(), &[1.0; N], &[0, 1, 2, 3, 4], false);
    let dd = 2 * H;
    for i in 0..N {
        assert_eq!(&r.beta[i * dd..(i + 1) * dd], &p.data()[i * dd..(i + 1) * dd]);
    }
    let nr = GrdcConfig::ablation("no_regularisers").unwrap();
    assert!(nr.lambda_re == 0.0 && nr.lambda_pd == 0.0 && !nr.pruning);
    assert_eq!(GrdcConfig::ablation("no_entropy").unwrap().lambda_re, 0.0);
    assert_eq!(GrdcConfig::ablation("no_decorrelation").unwrap().lambda_pd, 0.0);
    assert!(!GrdcConfig::ablation("no_pruning").unwrap().pruning);
    assert!(GrdcConfig::ablation("nope").is_none());
    assert!(GrdcConfig { min_roles: 11, ..Default::default() }.validate().is_err());
    assert_eq!(CommPath::Auto, GrdcConfig::default().comm_path);
}

// ----- policy -----------------------------------------------------------------------------

fn policy(cfg: GrdcConfig) -> GrdcPolicy {
    GrdcPolicy::new(N, O, S, A, model(), cfg, 11, &mut ChaCha8Rng::seed_from_u64(1)).unwrap()
}

fn step_data() -> StepData {
    let mut visible = visibility();
    visible.extend(visibility());
    StepData {
        obs: obs(B, 0.2),
        state: (0..B * S).map(|i| (i as f32 * 0.3).cos()).collect(),
        avail: vec![1.0; B * N * A],
        visible,
        alive: vec![1.0; B * N],
        masks: vec![0.0; B],
        h: vec![0.0; B * N * H],
    }
}

#[test]
fn evaluation_reproduces_rollout_log_probs_and_regularisers_enter_the_loss() {
    let mut p = policy(GrdcConfig::default());
    let d = step_data();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (a, lp, v) = act(&mut p, &d, ActMode::Sample(&mut rng));
    let b = batch(&d, a, lp.clone(), v);
    let mut tape = Tape::new(p.actor_params());
    let ev = p.evaluate_actor(&mut tape, &b, &mut ChaCha8Rng::seed_from_u64(9));
    for (x, y) in lp.iter().zip(tape.data(ev.log_probs)) {
        assert!((x - y).abs() < 1e-5, "keyed noise: same roles, same log-probs ({x} vs {y})");
    }
    let pd = ev.stats.iter().find(|(n, _)| *n == "roles/decorrelation").unwrap().1;
    let aux = tape.item(ev.aux_loss.unwrap());
    assert!((aux - 0.01 * pd).abs() < 1e-6, "aux = λ_pd L_pd");
    assert!(pd.abs() < 1e-4, "orthogonal prototypes at init");
    // One shard: the pooled statistics are the shard's own.
    let term = ev.pooled.clone().expect("pooled role entropy");
    let (re, st) = p.pooled_actor_loss(&mut tape, &term, &term.partial);
    let h = st.iter().find(|(n, _)| *n == "roles/entropy").unwrap().1;
    assert!(h > 0.0 && h <= 10f32.ln() + 1e-5);
    let direct = role_entropy(&mut tape, term.input, &term.weights, &p.prune_state().mask());
    assert!((tape.item(direct) - h).abs() < 1e-5, "pooled H = H(q̄) of the shard");
    // The pooled term has the gradient of −λ_re·H(q̄), and the regularisers reach the
    // prototypes.
    let loss = tape.add(ev.aux_loss.unwrap(), re);
    let mut g = Grads::new();
    tape.backward(loss, 1.0, &mut g);
    drop(tape);
    let mut tape = Tape::new(p.actor_params());
    let ev2 = p.evaluate_actor(&mut tape, &b, &mut ChaCha8Rng::seed_from_u64(9));
    let q = ev2.pooled.as_ref().unwrap().input;
    let h2 = role_entropy(&mut tape, q, &b.active, &p.prune_state().mask());
    let h2 = tape.scale(h2, -0.01);
    let loss2 = tape.add(ev2.aux_loss.unwrap(), h2);
    let mut g2 = Grads::new();
    tape.backward(loss2, 1.0, &mut g2);
    let (gp, gp2) = (g.get(p.actor().prototypes).unwrap(), g2.get(p.actor().prototypes).unwrap());
    assert!(gp.data().iter().any(|&x| x != 0.0));
    let scale = gp2.data().iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (x, y) in gp.data().iter().zip(gp2.data()) {
        assert!((x - y).abs() <= 1e-4 * scale + 1e-9, "pooled vs direct gradient: {x} vs {y}");
    }
    drop(tape);
    let none = policy(GrdcConfig::ablation("no_regularisers").unwrap());
    let mut tape = Tape::new(none.actor_params());
    assert!(none.evaluate_actor(&mut tape, &b, &mut rng).aux_loss.is_none());
}

#[test]
fn telemetry_records_greedy_and_sampled_steps_only_while_on() {
    let mut p = policy(GrdcConfig::default());
    let d = step_data();
    act(&mut p, &d, ActMode::Greedy);
    assert!(p.step_telemetry(0).is_none(), "off by default: training rollouts record nothing");
    p.set_telemetry(true);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    act(&mut p, &d, ActMode::Sample(&mut rng));
    let t = p.step_telemetry(1).expect("a sampled step records its roles");
    let step: super::RoleStep = serde_json::from_value(t).unwrap();
    assert_eq!(step.roles.len(), N);
    assert!(step.roles.iter().all(|r| r.is_some_and(|r| step.active.contains(&r))), "{step:?}");
    p.set_telemetry(false);
    assert!(p.step_telemetry(1).is_none(), "turning it off drops what was recorded");
    assert!(p.last_roles().is_empty());
    act(&mut p, &d, ActMode::Greedy);
    assert!(p.step_telemetry(1).is_none(), "nor does a greedy step record while it is off");
}

#[test]
fn greedy_step_records_telemetry_and_is_deterministic() {
    let mut p = policy(GrdcConfig::default());
    p.set_telemetry(true);
    let d = step_data();
    let (a1, _, v1) = act(&mut p, &d, ActMode::Greedy);
    let t = p.step_telemetry(1).expect("telemetry");
    let (a2, _, v2) = act(&mut p, &d, ActMode::Greedy);
    assert_eq!((a1, v1), (a2, v2));
    let step: super::RoleStep = serde_json::from_value(t).unwrap();
    assert_eq!(step.roles.len(), N);
    assert_eq!(step.active.len(), 10);
    assert!(step.graph.contains(&[3, 2]) && !step.graph.iter().any(|e| e[0] == 4));
    let members: usize = step.groups.iter().map(|g| g.members.len()).sum();
    assert_eq!(members, N);
}

#[test]
fn update_hook_prunes_resets_adam_rows_and_checkpoints_the_state() {
    let cfg = GrdcConfig { prune_start: 1, kappa: 0.05, log_prunes: false, ..Default::default() };
    let mut p = policy(cfg);
    let d = step_data();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (a, lp, v) = act(&mut p, &d, ActMode::Sample(&mut rng));
    let b = batch(&d, a, lp, v);
    let mut adam = Adam::new(AdamConfig::default(), p.actor_params());
    let mut grads = Grads::new();
    {
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &b, &mut rng);
        let term = ev.pooled.expect("pooled role entropy");
        let (re, _) = p.pooled_actor_loss(&mut tape, &term, &term.partial);
        let loss = tape.add(ev.aux_loss.unwrap(), re);
        tape.backward(loss, 1.0, &mut grads);
    }
    adam.step(p.actor_params_mut(), &grads);
    let pid = p.actor().prototypes;
    assert!(adam.state(pid).unwrap().exp_avg.data().iter().all(|&x| x != 0.0));
    // 10 agent-steps over 10 roles with forced-free noise: at most 10 roles are used, so
    // some prototypes have usage below κ·|D| = 0.5 only if the soft samples are peaked; use
    // the reported usages to predict the pruned set exactly.
    let out = p.after_update(&UpdateInfo { iteration: 1, env_step: 10 }, &mut adam);
    let state = p.prune_state().clone();
    let ev = state.events.last().cloned();
    let active = out.iter().find(|(k, _)| k == "roles/active").unwrap().1 as usize;
    assert_eq!(active, state.num_active());
    assert!(active >= 2);
    if let Some(ev) = ev {
        let expect: Vec<usize> = (0..10).filter(|&k| ev.usage[k] < 0.05).collect();
        assert!(ev.pruned.iter().all(|k| expect.contains(k)));
        let m = adam.state(pid).unwrap().exp_avg.data();
        let dd = 2 * H;
        for k in 0..10 {
            let zero = m[k * dd..(k + 1) * dd].iter().all(|&x| x == 0.0);
            assert_eq!(zero, ev.pruned.contains(&k), "Adam rows of prototype {k}");
        }
    }
    // Checkpoint round trip.
    let saved = p.extra_state();
    let mut q = policy(GrdcConfig::default());
    q.load_extra_state(&saved).unwrap();
    assert_eq!(q.prune_state(), p.prune_state());
    let mut bad = policy(GrdcConfig { prototypes: 4, min_roles: 2, ..Default::default() });
    assert!(bad.load_extra_state(&saved).is_err());
}

#[test]
fn forced_low_usage_prunes_exactly_and_never_below_the_floor() {
    let cfg = GrdcConfig {
        prune_start: 1,
        prune_every: 1,
        kappa: 0.3,
        min_roles: 3,
        log_prunes: false,
        ..Default::default()
    };
    let mut p = policy(cfg);
    let mut adam = Adam::new(AdamConfig::default(), p.actor_params());
    // Feed usages directly through the accumulator the evaluation fills.
    p_usage(&p, &[0.5, 0.2, 0.1, 0.1, 0.05, 0.05, 0.0, 0.0, 0.0, 0.0]);
    p.after_update(&UpdateInfo { iteration: 1, env_step: 1 }, &mut adam);
    let active: Vec<usize> = (0..10).filter(|&k| p.prune_state().active[k]).collect();
    // Candidates 1..9 (< 0.3); 7 may go (floor 3), least used first, ties by index:
    // 6, 7, 8, 9 (0.0), 4, 5 (0.05), then 2 (0.1, before 3).
    assert_eq!(active, vec![0, 1, 3]);
}

fn p_usage(p: &GrdcPolicy, frac: &[f64]) {
    p.usage_for_tests().add(frac, 1.0);
}

#[test]
fn algo_presets_match_the_ablation_switches() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/algo");
    for name in [
        "grdc",
        "no_graph",
        "no_comm",
        "no_entropy",
        "no_decorrelation",
        "no_pruning",
        "no_regularisers",
    ] {
        let file =
            if name == "grdc" { "grdc.toml".to_string() } else { format!("grdc_{name}.toml") };
        let path = format!("{dir}/{file}");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let table: toml::Table = toml::from_str(&text).unwrap();
        assert_eq!(table["algo"].as_str(), Some("grdc"), "{path}");
        assert_eq!(table["ppo"]["critic_target"].as_str(), Some("td_target"), "{path}");
        let cfg: GrdcConfig =
            table["grdc"].clone().try_into().unwrap_or_else(|e| panic!("{path}: {e}"));
        assert_eq!(Some(cfg), GrdcConfig::ablation(name), "{path}");
    }
    // grdc_gae: MAPPO's critic and λ_re = 0.001; every other [grdc] key as grdc.toml.
    let read = |f: &str| -> toml::Table {
        toml::from_str(&std::fs::read_to_string(format!("{dir}/{f}")).unwrap()).unwrap()
    };
    let (base, gae) = (read("grdc.toml"), read("grdc_gae.toml"));
    assert_eq!(gae["ppo"]["critic_target"].as_str(), Some("gae"));
    let cfg: GrdcConfig = gae["grdc"].clone().try_into().unwrap();
    let want = GrdcConfig { lambda_re: 0.001, ..base["grdc"].clone().try_into().unwrap() };
    assert_eq!(cfg, want);
}

/// Two training iterations of GRDC on `pp` (pruning from the first update) under a given
/// number of worker threads; returns the actor parameters and the prune state.
fn train_pp(threads: usize) -> (Vec<Vec<f32>>, super::PruneState) {
    use crate::trainer::{CriticTarget, PpoConfig, Trainer};
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut env =
            grdc_envs::make("pp", &toml::Table::new(), 4, 5, grdc_envs::rng::domain::ENV).unwrap();
        let spec = env.spec().clone();
        let cfg = GrdcConfig {
            prune_start: 1,
            prune_every: 1,
            kappa: 0.12,
            log_prunes: false,
            ..Default::default()
        };
        let policy = GrdcPolicy::new(
            spec.n_agents,
            spec.obs_dim,
            spec.state_dim,
            spec.n_actions,
            model(),
            cfg,
            5,
            &mut ChaCha8Rng::seed_from_u64(5),
        )
        .unwrap();
        let ppo = PpoConfig {
            num_envs: 4,
            rollout_len: 10,
            epochs: 2,
            chunk_len: 5,
            shards: 2,
            critic_target: CriticTarget::TdTarget,
            ..Default::default()
        };
        let mut trainer = Trainer::new(ppo, Box::new(policy), &*env, 5, 80).unwrap();
        for _ in 0..2 {
            let st = trainer.iterate(&mut *env).unwrap();
            assert!(st.update.policy_loss.is_finite() && st.update.value_loss.is_finite());
            // Regression: an unbounded ∂w/∂c of excluded edges once gave norms of 1e7.
            assert!(
                st.update.actor_grad_norm < 100.0,
                "actor grad norm {}",
                st.update.actor_grad_norm
            );
            assert!(st.update.extra.iter().any(|(k, _)| k == "roles/active"));
        }
        let store = trainer.policy.actor_params();
        let params = store.ids().map(|id| store.get(id).data().to_vec()).collect();
        let prune: super::PruneState =
            serde_json::from_value(trainer.policy.extra_state()["prune"].clone()).unwrap();
        (params, prune)
    })
}

#[test]
fn training_is_finite_and_identical_for_any_thread_count() {
    let (p1, s1) = train_pp(1);
    let (p2, s2) = train_pp(2);
    assert!(p1.iter().flatten().all(|x| x.is_finite()));
    assert_eq!(p1, p2, "parameters depend on the thread count");
    assert_eq!(s1, s2);
    assert!(s1.num_active() >= 2);
}

#[test]
fn greedy_agreement_counts_weighted_matches_over_active_prototypes() {
    use super::policy::greedy_agreement;
    // Rows: argmax 1; argmax 0 among active (2 is inactive); weight 0 (ignored); argmax 2.
    let logits = [0.0, 3.0, 1.0, 2.0, 1.0, 9.0, 5.0, 0.0, 0.0, 0.0, 0.0, 4.0];
    let active = [1.0, 1.0, 1.0];
    let sampled = [1, 0, 0, 2];
    let w = [1.0, 1.0, 0.0, 2.0];
    // Row 1 has greedy role 2 (9.0) while sampled 0: a miss. Hits: rows 0 and 3 (weights 1 + 2).
    assert!((greedy_agreement(&logits, &sampled, &w, &active) - 0.75).abs() < 1e-6);
    // With prototype 2 pruned, row 1's greedy role is 0 (2.0 > 1.0) and row 3's is 0 too.
    let active = [1.0, 1.0, 0.0];
    assert!((greedy_agreement(&logits, &sampled, &w, &active) - 0.5).abs() < 1e-6);
}

#[test]
fn the_policy_prunes_again_only_prune_every_updates_after_its_last_pass() {
    let cfg = GrdcConfig {
        prune_start: 1,
        prune_every: 3,
        kappa: 0.2,
        min_roles: 2,
        log_prunes: false,
        ..Default::default()
    };
    let mut p = policy(cfg);
    let mut adam = Adam::new(AdamConfig::default(), p.actor_params());
    let active =
        |p: &GrdcPolicy| -> Vec<usize> { (0..10).filter(|&k| p.prune_state().active[k]).collect() };
    let later = [0.9, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    // Update 1, the first pass: prototypes 3..9 (usage 0 < κ = 0.2) go.
    p_usage(&p, &[0.4, 0.3, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    p.after_update(&UpdateInfo { iteration: 1, env_step: 1 }, &mut adam);
    assert_eq!(active(&p), [0, 1, 2]);
    // Updates 2 and 3 lie within `prune_every = 3` of it: no pass, whatever the usage.
    for it in 2..4 {
        p_usage(&p, &later);
        p.after_update(&UpdateInfo { iteration: it, env_step: it }, &mut adam);
        assert_eq!(active(&p), [0, 1, 2], "update {it}");
    }
    // Update 4 = 1 + 3: the next pass prunes prototype 2 (0.0); the floor of 2 keeps 1 (0.1).
    p_usage(&p, &later);
    p.after_update(&UpdateInfo { iteration: 4, env_step: 4 }, &mut adam);
    assert_eq!(active(&p), [0, 1]);
}

#[test]
fn minimising_the_role_entropy_flips_the_sign_of_its_gradient() {
    // The loss carries −λ_re·H(q̄) to maximise and +λ_re·H(q̄) to minimise: on the same
    // batch the two prototype gradients of the term are opposite.
    let d = step_data();
    let gradient = |dir: super::EntropyDirection| -> Vec<f32> {
        let mut p = policy(GrdcConfig { role_entropy: dir, ..Default::default() });
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (a, lp, v) = act(&mut p, &d, ActMode::Sample(&mut rng));
        let b = batch(&d, a, lp, v);
        let mut grads = Grads::new();
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, &b, &mut rng);
        let term = ev.pooled.expect("pooled role entropy");
        let (re, _) = p.pooled_actor_loss(&mut tape, &term, &term.partial);
        tape.backward(re, 1.0, &mut grads);
        grads.get(p.actor().prototypes).expect("a prototype gradient").data().to_vec()
    };
    let up = gradient(super::EntropyDirection::Maximise);
    let down = gradient(super::EntropyDirection::Minimise);
    assert!(up.iter().any(|v| v.abs() > 1e-7), "{up:?}");
    for (u, m) in up.iter().zip(&down) {
        assert!((u + m).abs() <= 1e-6 * u.abs().max(1e-3), "{up:?} vs {down:?}");
    }
}

/// The straight-through roles pass the gradient of the soft sample `softmax((l + g)/τ)`
/// (τ = 0.5): a loss on the hard roles and the same loss on the soft sample give the same
/// prototype gradient.
#[test]
fn hard_roles_pass_the_gradient_of_the_soft_sample_at_tau() {
    let cfg = GrdcConfig { tau: 0.5, ..GrdcConfig::default() };
    let k = cfg.prototypes;
    let mut store = ParamStore::new();
    let actor = GrdcActor::new(&mut store, O, A, &model(), &cfg, &mut ChaCha8Rng::seed_from_u64(3));
    let noise: Vec<f32> = (0..N * k).map(|i| (i as f32 * 1.37).sin() * 1.5).collect();
    let weights: Vec<f32> = (0..N * k).map(|i| (i * 7 % 5) as f32 - 2.0).collect();
    let (x, vis, h0) = (obs(1, 0.5), visibility(), vec![0.0; N * H]);
    let active = vec![1.0; k];
    let gradient = |hard: bool| -> Vec<f32> {
        let mut tape = Tape::new(&store);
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
        let y = if hard { out.roles } else { out.soft.expect("a soft sample") };
        let w = tape.constant_slice([N, k], &weights);
        let loss = tape.mul(y, w);
        let loss = tape.sum(loss);
        let mut grads = grdc_nn::Grads::new();
        tape.backward(loss, 1.0, &mut grads);
        grads.get(actor.prototypes).expect("a prototype gradient").data().to_vec()
    };
    let (hard, soft) = (gradient(true), gradient(false));
    assert!(soft.iter().any(|v| v.abs() > 1e-4), "{soft:?}");
    for (h, s) in hard.iter().zip(&soft) {
        assert!((h - s).abs() < 1e-5, "{hard:?} vs {soft:?}");
    }
}
