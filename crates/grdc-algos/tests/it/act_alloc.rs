//! A rollout step of every policy allocates nothing once its buffers are warm (the hot
//! path of training), on the dense and on the sparse communication path of GRDC (and with
//! its stream noise) and in its `no_graph` and `no_comm` ablations, for the communication
//! baselines on both channels (TarMAC with its gate too), MASIA, TGCNet, G2ANet, T2MAC,
//! ROMA and RODE (before and after its roles form), and the engine's axis reductions on a
//! warm arena.

use grdc_algos::comm::{CommConfig, CommGraph, CommMethod, CommPolicy};
use grdc_algos::g2anet::{G2aConfig, G2aPolicy};
use grdc_algos::grdc::{CommKind, CommPath, GrdcConfig, GrdcPolicy, NoiseKind};
use grdc_algos::masia::{MasiaConfig, MasiaPolicy};
use grdc_algos::rode::{RodeConfig, RodePolicy};
use grdc_algos::roma::{RomaConfig, RomaPolicy};
use grdc_algos::t2mac::{SelectorKind, T2macConfig, T2macPolicy};
use grdc_algos::tgcnet::{GraphMode, TgcConfig, TgcCritic, TgcPolicy};
use grdc_algos::{ActMode, MacroStep, MappoPolicy, ModelConfig, Policy, StepInput, StepOutput};
use grdc_envs::rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static GLOBAL: grdc_envs::alloc_count::Counting = grdc_envs::alloc_count::Counting;

/// Allocations inside `steps` sampled `act` calls of `policy` on `env` (on this thread),
/// after `warm` calls that size every buffer; with a macro critic, the macro outputs and the
/// macro critic's values as the trainer asks for them.
fn act_allocations(policy: &mut dyn Policy, env: &str, warm: usize, steps: usize) -> u64 {
    let b = 3;
    let mut v = grdc_envs::make(env, &toml::Table::new(), b, 5, rng::domain::ENV).unwrap();
    v.set_parallel_grain(1 << 20);
    v.reset_all();
    let d = policy.dims();
    let (n, a) = (d.n_agents, d.n_actions);
    let mut actions = vec![0u32; b * n];
    let mut aux = vec![0u32; b * n];
    let mut log_probs = vec![0.0f32; b * n];
    let mut values = vec![0.0f32; b * n];
    let mut h_actor = vec![0.0f32; b * n * d.actor_hidden];
    let mut h_critic = vec![0.0f32; b * n * d.critic_hidden];
    let (mut ha_next, mut hc_next) = (h_actor.clone(), h_critic.clone());
    let masks = vec![1.0f32; b];
    let mut avail = vec![0.0f32; b * n * a];
    let macro_critic = policy.macro_critic();
    let (mut flags, mut macro_lp, mut macro_v) = (vec![0.0; b], vec![0.0; b * n], vec![0.0; b]);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut allocations = 0;
    for t in 0..warm + steps {
        let o = v.outputs();
        avail.copy_from_slice(o.avail);
        let input = StepInput {
            num_envs: b,
            obs: o.obs,
            state: o.state,
            avail: &avail,
            visible: o.visible,
            alive: o.alive,
            masks: &masks,
            h_actor: &h_actor,
            h_critic: &h_critic,
        };
        let mut out = StepOutput {
            actions: &mut actions,
            aux_actions: &mut aux,
            log_probs: &mut log_probs,
            values: &mut values,
            h_actor: &mut ha_next,
            h_critic: &mut hc_next,
            macro_step: macro_critic
                .then_some(MacroStep { flags: &mut flags, log_probs: &mut macro_lp }),
        };
        let before = grdc_envs::alloc_count::count();
        policy.act(&input, ActMode::Sample(&mut rng), &mut out);
        if macro_critic {
            policy.macro_values(None, input.state, &mut macro_v);
        }
        if t >= warm {
            allocations += grdc_envs::alloc_count::count() - before;
        }
        std::mem::swap(&mut h_actor, &mut ha_next);
        std::mem::swap(&mut h_critic, &mut hc_next);
        v.step(&actions).unwrap();
    }
    allocations
}

fn dims(env: &str) -> grdc_envs::EnvSpec {
    grdc_envs::make(env, &toml::Table::new(), 1, 0, rng::domain::ENV).unwrap().spec().clone()
}

#[test]
fn mappo_rollout_steps_allocate_nothing() {
    for env in ["pp", "protoss_5_vs_5"] {
        let s = dims(env);
        let mut p = MappoPolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        assert_eq!(act_allocations(&mut p, env, 4, 40), 0, "{env}");
    }
}

/// A GRDC policy of `cfg` for the teams of `env`.
fn grdc_policy(env: &str, cfg: GrdcConfig) -> GrdcPolicy {
    let s = dims(env);
    GrdcPolicy::new(
        s.n_agents,
        s.obs_dim,
        s.state_dim,
        s.n_actions,
        ModelConfig::default(),
        cfg,
        3,
        &mut ChaCha8Rng::seed_from_u64(1),
    )
    .unwrap()
}

#[test]
fn grdc_rollout_steps_allocate_nothing_on_both_communication_paths() {
    let cases = [
        ("pp", CommPath::Dense, NoiseKind::Keyed),
        ("pp", CommPath::Sparse, NoiseKind::Keyed),
        ("cn", CommPath::Auto, NoiseKind::Keyed),
        ("pp", CommPath::Auto, NoiseKind::Stream),
    ];
    for (env, path, noise) in cases {
        let cfg = GrdcConfig { comm_path: path, noise, ..GrdcConfig::default() };
        let mut p = grdc_policy(env, cfg);
        // Edge lists change size with the visibility graph; their buffers keep one size class
        // (across the episode boundary at step 25 too).
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env} {path:?} {noise:?}");
    }
}

#[test]
fn grdc_ablation_rollout_steps_allocate_nothing() {
    // `grdc_no_graph` (every pair communicates) and `grdc_no_comm` (prototype messages).
    let no_graph = GrdcConfig { graph: false, ..GrdcConfig::default() };
    let no_comm = GrdcConfig { comm: CommKind::Prototype, ..GrdcConfig::default() };
    for (env, cfg) in [("pp", no_graph.clone()), ("protoss_5_vs_5", no_graph), ("pp", no_comm)] {
        let what = format!("{env} graph {} comm {:?}", cfg.graph, cfg.comm);
        let mut p = grdc_policy(env, cfg);
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{what}");
    }
}

#[test]
fn communication_baselines_rollout_steps_allocate_nothing() {
    for (method, env, graph) in [
        (CommMethod::CommNet, "pp", CommGraph::All),
        (CommMethod::Ic3Net, "protoss_5_vs_5", CommGraph::All),
        (CommMethod::TarMac, "pp", CommGraph::Visible),
        (CommMethod::TarMac, "protoss_5_vs_5", CommGraph::All),
        // `tarmac_gate`: IC3Net's gate on TarMAC's senders.
        (CommMethod::TarMac, "pp3", CommGraph::All),
        (CommMethod::Dgn, "pp", CommGraph::Visible),
        (CommMethod::Dgn, "protoss_5_vs_5", CommGraph::Visible),
    ] {
        let s = dims(env);
        let gate = method == CommMethod::TarMac && env == "pp3";
        let cfg = CommConfig { passes: 2, graph, heads: 2, gate, ..CommConfig::default() };
        let mut p = CommPolicy::new(
            method,
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            cfg,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{method:?} {env} {graph:?}");
    }
}

#[test]
fn masia_rollout_steps_allocate_nothing() {
    // The combat task has deaths: the senders' lists shrink during an episode.
    for env in ["pp", "protoss_5_vs_5"] {
        let s = dims(env);
        let mut p = MasiaPolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            MasiaConfig::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env}");
    }
}

#[test]
fn tgcnet_rollout_steps_allocate_nothing() {
    for (env, graph, critic) in [
        ("pp", GraphMode::Paper, TgcCritic::State),
        ("protoss_5_vs_5", GraphMode::Paper, TgcCritic::State),
        ("cn", GraphMode::Code, TgcCritic::State),
        ("pp", GraphMode::Paper, TgcCritic::Coarsened),
        ("protoss_5_vs_5", GraphMode::Paper, TgcCritic::CoarsenedState),
    ] {
        let s = dims(env);
        let mut p = TgcPolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            TgcConfig { graph, critic, ..TgcConfig::default() },
            0,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env} {graph:?} {critic:?}");
    }
}

#[test]
fn g2anet_rollout_steps_allocate_nothing() {
    for (env, hard) in [("pp", true), ("protoss_5_vs_5", true), ("cn", false)] {
        let s = dims(env);
        let mut p = G2aPolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            G2aConfig { hard, ..G2aConfig::default() },
            0,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env} hard {hard}");
    }
}

#[test]
fn roma_rollout_steps_allocate_nothing() {
    for env in ["pp", "protoss_5_vs_5"] {
        let s = dims(env);
        let mut p = RomaPolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            RomaConfig::default(),
            0,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env}");
    }
}

#[test]
fn t2mac_rollout_steps_allocate_nothing() {
    // θ = 0 sends along every living pair, so the fold runs on every step.
    let (softmax, pairwise) = (SelectorKind::Softmax, SelectorKind::Pairwise);
    for (env, send_threshold, selector) in
        [("pp", 0.75, softmax), ("protoss_5_vs_5", 0.0, softmax), ("cn", 0.0, pairwise)]
    {
        let s = dims(env);
        let mut p = T2macPolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            T2macConfig { send_threshold, selector, ..T2macConfig::default() },
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env} θ = {send_threshold}");
    }
}

#[test]
fn rode_rollout_steps_allocate_nothing() {
    // Before and after the roles are formed; decisions every 5 steps of the 40.
    for (env, smac, formed) in
        [("pp", false, false), ("protoss_5_vs_5", true, true), ("cn", false, true)]
    {
        let s = dims(env);
        let mut p = RodePolicy::new(
            s.n_agents,
            s.obs_dim,
            s.state_dim,
            s.n_actions,
            ModelConfig::default(),
            RodeConfig::default(),
            smac,
            0,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        if formed {
            p.form_roles();
        }
        assert!(p.macro_critic(), "the role-level critic is the default");
        assert_eq!(act_allocations(&mut p, env, 10, 40), 0, "{env} formed {formed}");
    }
}

#[test]
fn the_allocation_counter_counts() {
    let before = grdc_envs::alloc_count::count();
    let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
    assert!(grdc_envs::alloc_count::count() > before, "an allocation was counted");
    drop(v);
}

#[test]
fn axis_reductions_on_a_warm_arena_allocate_nothing() {
    // Dropping an axis from a shape is done inline (the shape's own storage).
    let store = grdc_nn::ParamStore::new();
    let x: Vec<f32> = (0..4 * 3 * 5).map(|i| (i as f32 * 0.1).sin()).collect();
    let idx = [0u32, 2, 1, 4];
    let mut arena = None;
    let mut counted = 0;
    for step in 0..4 {
        let before = grdc_envs::alloc_count::count();
        let mut tape = grdc_nn::Tape::with_arena(
            &store,
            arena.take().unwrap_or_default(),
            grdc_nn::Mode::Inference,
        );
        let v = tape.constant_slice([4, 3, 5], &x);
        let s = tape.sum_axis(v, 1, false);
        let m = tape.reshape(s, [4, 5]);
        let g = tape.gather_last(m, &idx);
        std::hint::black_box(tape.data(g)[0]);
        arena = Some(tape.into_arena());
        if step > 0 {
            counted += grdc_envs::alloc_count::count() - before;
        }
    }
    assert_eq!(counted, 0);
}
