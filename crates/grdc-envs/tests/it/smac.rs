//! Integration tests of the SMACv2 simulator: sizes of every scenario, registry parameters,
//! determinism across thread counts, snapshots, replays, invariants under random play, and
//! the reference policies.

use grdc_envs::rng::{self, domain};
use grdc_envs::smac::{self, Smac, SmacState};
use grdc_envs::{Env, VecEnv, VecEnvApi, make};

fn table(text: &str) -> toml::Table {
    toml::from_str(text).unwrap()
}

#[test]
fn sizes_match_smacv2_for_every_scenario() {
    // (name, n_actions, obs, state) from SMACv2's size functions (spec §1.4) for the nine
    // maps; the extra team sizes worked out by hand from the same formulas: actions 6 + m;
    // obs 4 + m·e + (n − 1)·e + own (e = 9, own = 7 with shields, else 8 and 6); state
    // n·(8 | 7) + m·(7 | 6) + n·actions.
    let expected = [
        ("protoss_5_vs_5", 5, 11, 92, 130),
        ("protoss_10_vs_10", 10, 16, 182, 310),
        ("protoss_20_vs_23", 20, 29, 389, 901),
        ("terran_5_vs_5", 5, 11, 82, 120),
        ("terran_10_vs_10", 10, 16, 162, 290),
        ("terran_20_vs_23", 20, 29, 346, 858),
        ("zerg_5_vs_5", 5, 11, 82, 120),
        ("zerg_10_vs_10", 10, 16, 162, 290),
        ("zerg_20_vs_23", 20, 29, 346, 858),
        ("protoss_20_vs_20", 20, 26, 362, 820),
        ("terran_20_vs_20", 20, 26, 322, 780),
        ("zerg_20_vs_20", 20, 26, 322, 780),
        ("protoss_10_vs_11", 10, 17, 191, 327),
        ("terran_10_vs_11", 10, 17, 170, 306),
        ("zerg_10_vs_11", 10, 17, 170, 306),
    ];
    for (name, n, a, o, s) in expected {
        let env = make(name, &toml::Table::new(), 1, 0, domain::ENV).unwrap();
        let spec = env.spec();
        assert_eq!(
            (spec.n_agents, spec.n_actions, spec.obs_dim, spec.state_dim),
            (n, a, o, s),
            "{name}"
        );
        assert!(spec.has_win);
        assert_eq!(spec.episode_limit, 200);
    }
    assert_eq!(expected.len(), smac_names().len(), "every registered scenario is listed");
}

/// The registered SMAC scenarios.
fn smac_names() -> Vec<&'static str> {
    grdc_envs::registered().iter().filter(|e| e.family == "smac").map(|e| e.name).collect()
}

#[test]
fn every_scenario_is_registered() {
    let names: Vec<&str> = grdc_envs::registered().iter().map(|e| e.name).collect();
    for race in ["protoss", "terran", "zerg"] {
        for size in ["5_vs_5", "10_vs_10", "20_vs_23", "20_vs_20", "10_vs_11"] {
            assert!(names.contains(&format!("{race}_{size}").as_str()), "{race}_{size}");
        }
    }
}

#[test]
fn parameters_resolve_strictly() {
    let entry = grdc_envs::registry::entry("zerg_5_vs_5").unwrap();
    let resolved = (entry.params)(&table("episode_limit = 50\nfaithful_quirks = true")).unwrap();
    assert_eq!(resolved["episode_limit"].as_integer(), Some(50));
    assert_eq!(resolved["race"].as_str(), Some("zerg"));
    assert_eq!(resolved["exception_unit_types"].as_array().unwrap().len(), 1);
    let err = (entry.params)(&table("episode_limt = 50")).unwrap_err().to_string();
    assert!(err.contains("episode_limt"), "{err}");
    let err = (entry.params)(&table("prob_obs_enemy = 2.0")).unwrap_err().to_string();
    assert!(err.contains("prob_obs_enemy"), "{err}");
    // A wrong type names the parameter, down to an array element.
    let err = (entry.params)(&table("n_units = -1")).unwrap_err().to_string();
    assert!(err.contains("n_units: invalid value"), "{err}");
    let err = (entry.params)(&table("unit_types = [1]")).unwrap_err().to_string();
    assert!(err.contains("unit_types[0]: invalid type"), "{err}");
    for (bad, named) in [
        ("reward_death_value = nan", "reward_death_value = NaN"),
        ("reward_win = -200.0", "reward_win = -200"),
        ("reward_negative_scale = inf", "reward_negative_scale = inf"),
        ("reward_defeat = -inf", "reward_defeat = -inf"),
        ("reward_scale_rate = nan", "reward_scale_rate = NaN"),
        // Finite weights whose sum overflows.
        ("weights = [1e308, 1e308, 1e308]", "positive, finite sum"),
    ] {
        let err = (entry.params)(&table(bad)).unwrap_err().to_string();
        assert!(err.contains(named), "{bad}: {err}");
    }
    assert!((entry.params)(&table("reward_defeat = -200.0")).is_ok());
    let err = (entry.params)(&table("opponent = \"nobody\"")).unwrap_err().to_string();
    assert!(err.contains("nobody") || err.contains("opponent"), "{err}");
    let env = make("zerg_5_vs_5", &table("episode_limit = 50"), 1, 0, domain::ENV).unwrap();
    assert_eq!(env.spec().episode_limit, 50);
}

/// Run `steps` random steps and return (obs, state, rewards) of every step.
fn rollout(env: &mut dyn VecEnvApi, steps: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let n = env.spec().n_agents * env.num_envs();
    let mut acts = vec![0u32; n];
    let mut r = rng::stream(seed, domain::ACTION, 0);
    let mut obs = Vec::new();
    let mut rewards = Vec::new();
    for _ in 0..steps {
        env.scripted_actions("random", &mut r, &mut acts).unwrap();
        env.step(&acts).unwrap();
        let out = env.outputs();
        obs.extend_from_slice(out.obs);
        obs.extend_from_slice(out.state);
        rewards.extend_from_slice(out.reward);
    }
    (obs, rewards)
}

#[test]
fn identical_results_for_any_thread_count() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut env = make("zerg_10_vs_10", &toml::Table::new(), 12, 5, domain::ENV).unwrap();
            rollout(env.as_mut(), 60, 5)
        })
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
    let mut other = make("zerg_10_vs_10", &toml::Table::new(), 12, 6, domain::ENV).unwrap();
    assert_ne!(one, rollout(other.as_mut(), 60, 5));
}

#[test]
fn snapshot_restore_replays_exactly() {
    let mut env = make("protoss_10_vs_10", &toml::Table::new(), 4, 9, domain::ENV).unwrap();
    rollout(env.as_mut(), 30, 1);
    let snap = env.snapshot().unwrap();
    let a = rollout(env.as_mut(), 40, 2);
    env.restore(&snap).unwrap();
    let b = rollout(env.as_mut(), 40, 2);
    assert_eq!(a, b);
}

#[test]
fn replay_frames_carry_units_orders_and_attacks() {
    let mut env = make("terran_5_vs_5", &toml::Table::new(), 1, 3, domain::ENV).unwrap();
    let mut acts = vec![0u32; 5];
    let mut r = rng::stream(3, domain::ACTION, 0);
    let mut shots = 0;
    for _ in 0..60 {
        env.scripted_actions("focus_fire", &mut r, &mut acts).unwrap();
        env.step(&acts).unwrap();
        let frame = env.replay_frame(0);
        let units = frame["units"].as_array().unwrap();
        assert_eq!(units.len(), 10);
        assert!(units[0]["x"].is_number() && units[0]["health"].is_number());
        assert!(units[0]["order"]["kind"].is_string());
        shots += frame["events"].as_array().unwrap().len();
        // One frame is plain JSON text.
        assert!(serde_json::to_string(&frame).unwrap().contains("\"side\":\"enemy\""));
        if !env.finished().is_empty() {
            break;
        }
    }
    assert!(shots > 0, "events record who attacked whom");
}

#[test]
fn invariants_under_random_play() {
    for name in smac_names() {
        let mut env = make(name, &toml::Table::new(), 8, 21, domain::ENV).unwrap();
        let spec = env.spec().clone();
        let (n, a, o) = (spec.n_agents, spec.n_actions, spec.obs_dim);
        let k = spec.stat_names.len();
        let mut acts = vec![0u32; 8 * n];
        let mut r = rng::stream(21, domain::ACTION, 0);
        let mut episodes = 0;
        for _ in 0..400 {
            env.scripted_actions("random", &mut r, &mut acts).unwrap();
            env.step(&acts).unwrap();
            let out = env.outputs();
            assert!(out.obs.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)), "{name}");
            assert!(out.state.iter().all(|v| v.is_finite()), "{name}");
            assert!(out.reward.iter().all(|v| *v >= 0.0), "only positive rewards");
            for ag in 0..8 * n {
                let av = &out.avail[ag * a..(ag + 1) * a];
                if out.alive[ag] > 0.5 {
                    assert_eq!(av[0], 0.0);
                    assert_eq!(av[1], 1.0);
                } else {
                    assert_eq!(av.iter().sum::<f32>(), 1.0);
                    assert!(out.obs[ag * o..(ag + 1) * o].iter().all(|v| *v == 0.0));
                }
                assert_eq!(out.visible[(ag / n) * n * n + (ag % n) * n + ag % n], 0.0);
            }
            for (i, info) in env.finished().iter().enumerate() {
                episodes += 1;
                let s = &env.finished_stats()[i * k..(i + 1) * k];
                assert_eq!(s[0] + s[1] + s[2] + s[3], 1.0, "one outcome");
                assert_eq!(s[0] > 0.5, info.won);
                assert_eq!(s[3] > 0.5, info.truncated);
                assert!(info.length <= 200);
                // The final alive mask is the ended episode's, not the fresh one's.
                let b = info.env_index;
                let alive_at_end: f32 = out.final_alive[b * n..(b + 1) * n].iter().sum();
                assert_eq!(f64::from(alive_at_end), s[4], "{name}: allies alive at the end");
            }
        }
        assert!(episodes > 0, "{name}");
    }
}

#[test]
fn episode_returns_stay_near_the_scale() {
    // With the per-episode normaliser a return is at most 20, plus damage dealt again to
    // regenerated shields (a few percent).
    let mut env = make("protoss_5_vs_5", &toml::Table::new(), 16, 4, domain::ENV).unwrap();
    let mut acts = vec![0u32; 16 * 5];
    let mut r = rng::stream(4, domain::ACTION, 0);
    let mut seen = 0;
    while seen < 40 {
        env.scripted_actions("focus_fire", &mut r, &mut acts).unwrap();
        env.step(&acts).unwrap();
        for info in env.finished() {
            seen += 1;
            assert!(info.episode_return <= 21.0, "{}", info.episode_return);
            if info.won {
                assert!(info.episode_return > 200.0 * 20.0 / 1310.0 - 1e-3);
            }
        }
    }
}

fn win_rate(name: &str, policy: &str, episodes: usize) -> f64 {
    let mut env = make(name, &toml::Table::new(), 16, 77, domain::EVAL_ENV).unwrap();
    let n = env.spec().n_agents;
    let mut acts = vec![0u32; 16 * n];
    let mut r = rng::stream(77, domain::ACTION, 0);
    let (mut done, mut won) = (0, 0);
    while done < episodes {
        env.scripted_actions(policy, &mut r, &mut acts).unwrap();
        env.step(&acts).unwrap();
        for info in env.finished() {
            done += 1;
            won += usize::from(info.won);
        }
    }
    won as f64 / done as f64
}

#[test]
fn focus_fire_beats_random() {
    for name in ["protoss_5_vs_5", "terran_5_vs_5", "zerg_5_vs_5"] {
        let ff = win_rate(name, "focus_fire", 48);
        let rnd = win_rate(name, "random", 48);
        assert!(ff > rnd + 0.1, "{name}: focus fire {ff} vs random {rnd}");
    }
}

#[test]
fn single_env_api_and_state_round_trip() {
    let env: Smac = smac::make_env("zerg_10_vs_11", &toml::Table::new()).unwrap();
    let mut st = env.blank_state();
    let mut r = rng::stream(1, domain::ENV, 0);
    env.reset(&mut st, &mut r);
    let text = serde_json::to_string(&st).unwrap();
    let back: SmacState = serde_json::from_str(&text).unwrap();
    assert_eq!(serde_json::to_string(&back).unwrap(), text);
    let mut v = VecEnv::new(env, 2, 1, domain::ENV);
    v.set_env_state(0, back);
    assert!(v.outputs().alive[..10].iter().all(|&a| a == 1.0));
}

/// A snapshot of the same scenario with other unit counts is refused by name, and the
/// vector it was offered to steps on as before.
#[test]
fn a_snapshot_of_another_configuration_is_refused_and_the_env_steps_on() {
    let small: toml::Table = toml::from_str("n_units = 3\nn_enemies = 3").unwrap();
    let snap = make("protoss_5_vs_5", &small, 1, 0, domain::ENV).unwrap().snapshot().unwrap();
    let mut env = make("protoss_5_vs_5", &toml::Table::new(), 1, 0, domain::ENV).unwrap();
    let mut twin = make("protoss_5_vs_5", &toml::Table::new(), 1, 0, domain::ENV).unwrap();
    let err = env.restore(&snap).unwrap_err().to_string();
    assert!(err.contains("state of env 0 does not fit this configuration"), "{err}");
    assert!(err.contains("`kind` holds 6 values, expected 10"), "{err}");
    assert_eq!(rollout(env.as_mut(), 30, 3), rollout(twin.as_mut(), 30, 3));
}
