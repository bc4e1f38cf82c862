//! Conformance of every registered environment to the vector-env contract.
//!
//! Each check iterates `registry::registered()`, so every new env is covered automatically.
//! Per-env work is kept small (2–3 envs, a few dozen steps).

use grdc_envs::error::EnvError;
use grdc_envs::registry::{self, EnvEntry};
use grdc_envs::rng::{self, EnvRng};
use grdc_envs::{VecEnvApi, make};

const B: usize = 3;

fn build(e: &EnvEntry, num_envs: usize, seed: u64) -> Box<dyn VecEnvApi> {
    (e.build)(&toml::Table::new(), num_envs, seed, rng::domain::ENV)
        .unwrap_or_else(|err| panic!("{}: build failed: {err}", e.name))
}

/// Steps that cover one auto-reset for short tasks without making long ones slow.
fn horizon(v: &dyn VecEnvApi) -> usize {
    (v.spec().episode_limit + 2).min(40)
}

fn random_step(v: &mut dyn VecEnvApi, rng: &mut EnvRng, actions: &mut [u32]) {
    v.scripted_actions("random", rng, actions).unwrap();
    v.step(actions).unwrap_or_else(|e| panic!("{}: random step failed: {e}", v.spec().name));
}

fn check_outputs(v: &dyn VecEnvApi, when: &str) {
    let s = v.spec();
    let (b, n, o, st, a) = (v.num_envs(), s.n_agents, s.obs_dim, s.state_dim, s.n_actions);
    let out = v.outputs();
    let name = &s.name;
    assert_eq!(out.obs.len(), b * n * o, "{name} {when}: obs size");
    assert_eq!(out.state.len(), b * st, "{name} {when}: state size");
    assert_eq!(out.avail.len(), b * n * a, "{name} {when}: avail size");
    assert_eq!(out.visible.len(), b * n * n, "{name} {when}: visible size");
    assert_eq!(out.alive.len(), b * n, "{name} {when}: alive size");
    assert_eq!(out.reward.len(), b, "{name} {when}: reward size");
    assert_eq!(out.agent_reward.len(), b * n, "{name} {when}: agent_reward size");
    assert!(out.agent_reward.iter().all(|x| x.is_finite()), "{name} {when}: agent_reward finite");
    assert_eq!(out.final_obs.len(), b * n * o, "{name} {when}: final_obs size");
    assert_eq!(out.final_state.len(), b * st, "{name} {when}: final_state size");
    assert_eq!(out.final_alive.len(), b * n, "{name} {when}: final_alive size");
    assert!(out.obs.iter().all(|x| x.is_finite()), "{name} {when}: obs finite");
    assert!(out.state.iter().all(|x| x.is_finite()), "{name} {when}: state finite");
    assert!(out.reward.iter().all(|x| x.is_finite()), "{name} {when}: reward finite");
    let binary = |x: &f32| *x == 0.0 || *x == 1.0;
    assert!(out.avail.iter().all(binary), "{name} {when}: avail is 0/1");
    assert!(out.visible.iter().all(binary), "{name} {when}: visible is 0/1");
    assert!(out.alive.iter().all(binary), "{name} {when}: alive is 0/1");
    assert!(out.final_alive.iter().all(binary), "{name} {when}: final_alive is 0/1");
    for e in 0..b {
        for i in 0..n {
            let k = e * n + i;
            assert_eq!(out.visible[e * n * n + i * n + i], 0.0, "{name} {when}: self-visibility");
            // Dead agents too: a policy samples an action for every agent.
            let any = out.avail[k * a..(k + 1) * a].contains(&1.0);
            assert!(any, "{name} {when}: agent {i} of env {e} has no available action");
            if out.alive[k] == 0.0 {
                for j in 0..n {
                    assert_eq!(out.visible[e * n * n + i * n + j], 0.0, "{name}: dead observer");
                    assert_eq!(out.visible[e * n * n + j * n + i], 0.0, "{name}: dead observed");
                }
            }
        }
    }
    for info in v.finished() {
        assert!(info.length as usize <= s.episode_limit, "{name} {when}: episode too long");
        assert!(info.length >= 1 && info.episode_return.is_finite());
    }
    assert_eq!(v.finished_stats().len(), v.finished().len() * s.stat_names.len());
    assert!(v.finished_stats().iter().all(|x| x.is_finite()), "{name}: finite stats");
}

/// Flattened outputs and finished episodes of one step, for exact comparisons.
fn fingerprint(v: &dyn VecEnvApi) -> Vec<f64> {
    let o = v.outputs();
    let mut f: Vec<f64> = o
        .obs
        .iter()
        .chain(o.state)
        .chain(o.avail)
        .chain(o.visible)
        .chain(o.alive)
        .chain(o.reward)
        .chain(o.agent_reward)
        .map(|&x| f64::from(x))
        .collect();
    f.extend(o.terminated.iter().chain(o.truncated).map(|&d| f64::from(u8::from(d))));
    for info in v.finished() {
        f.extend([info.env_index as f64, info.episode_return, f64::from(info.length)]);
    }
    f.extend_from_slice(v.finished_stats());
    f
}

fn trajectory(v: &mut dyn VecEnvApi, steps: usize, action_seed: u64) -> Vec<Vec<f64>> {
    let mut rng = rng::stream(action_seed, rng::domain::ACTION, 0);
    let mut actions = vec![0; v.num_envs() * v.spec().n_agents];
    (0..steps)
        .map(|_| {
            random_step(v, &mut rng, &mut actions);
            fingerprint(v)
        })
        .collect()
}

#[test]
fn registry_names_are_unique_and_include_the_particle_tasks() {
    let all = registry::registered();
    let mut names: Vec<_> = all.iter().map(|e| e.name).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), all.len(), "duplicate names");
    for n in ["cn", "cn3", "pp", "pp3", "simple_spread", "simple_tag"] {
        assert!(names.contains(&n), "{n} is registered");
    }
    let e = make("no_such_env", &toml::Table::new(), 1, 0, 0).err().expect("unknown env");
    assert!(matches!(e, EnvError::UnknownEnv { .. }) && e.to_string().contains("cn3"));
    for e in &all {
        let err = make(e.name, &toml::Table::new(), 0, 0, 0).err().expect("0 envs");
        assert!(err.to_string().contains("number of envs is 0"), "{}: {err}", e.name);
    }
}

#[test]
fn outputs_are_well_formed_through_episodes() {
    for e in registry::registered() {
        let mut v = build(&e, B, 1);
        assert_eq!(v.num_envs(), B);
        assert_eq!(v.spec().name, e.name, "spec name equals the registered name");
        check_outputs(v.as_ref(), "after reset");
        let mut rng = rng::stream(7, rng::domain::ACTION, 0);
        let mut actions = vec![0; B * v.spec().n_agents];
        for t in 0..horizon(v.as_ref()) {
            random_step(v.as_mut(), &mut rng, &mut actions);
            check_outputs(v.as_ref(), &format!("step {t}"));
        }
        check_replay_frame(v.as_ref(), e.family);
    }
}

/// A replay frame of every env is an object listing each agent's entity (the particle
/// tasks' `entities`, the SMAC units) with finite positions.
fn check_replay_frame(v: &dyn VecEnvApi, family: &str) {
    let name = &v.spec().name;
    let frame = v.replay_frame(0);
    let key = if family == "mpe" { "entities" } else { "units" };
    let items = frame[key].as_array().unwrap_or_else(|| panic!("{name}: frame has no {key}"));
    assert!(items.len() >= v.spec().n_agents, "{name}: {} {key}", items.len());
    for item in items {
        for axis in ["x", "y"] {
            let x = item[axis].as_f64().unwrap_or(f64::NAN);
            assert!(x.is_finite(), "{name}: {axis} of {item}");
        }
    }
}

/// Runs every env past its episode limit under random play: each env ends an episode by
/// the limit, and each finished episode's info agrees with the step's flags and rewards
/// (env index, length since the reset, undiscounted return, time-limit truncation, no win
/// for a task without one). Dead agents, which the SMAC tasks reach on the way, keep an
/// available action ([`check_outputs`]).
#[test]
fn episodes_end_by_the_limit_with_matching_infos() {
    let mut dead_seen = 0;
    for e in registry::registered() {
        let b = 2;
        let mut v = build(&e, b, 4);
        let s = v.spec().clone();
        let mut rng = rng::stream(11, rng::domain::ACTION, 0);
        let mut actions = vec![0; b * s.n_agents];
        let (mut length, mut ret, mut ended) = (vec![0u32; b], vec![0f64; b], vec![0usize; b]);
        for t in 0..=s.episode_limit {
            random_step(v.as_mut(), &mut rng, &mut actions);
            check_outputs(v.as_ref(), &format!("step {t}"));
            let out = v.outputs();
            dead_seen += out.alive.iter().filter(|&&x| x == 0.0).count();
            let done: Vec<usize> =
                (0..b).filter(|&k| out.terminated[k] || out.truncated[k]).collect();
            let infos = v.finished();
            let indices: Vec<usize> = infos.iter().map(|i| i.env_index).collect();
            assert_eq!(indices, done, "{} step {t}: one info per ended env, in order", e.name);
            for k in 0..b {
                length[k] += 1;
                ret[k] += f64::from(out.reward[k]);
            }
            for info in infos {
                let k = info.env_index;
                assert_eq!(info.length, length[k], "{} env {k}: length", e.name);
                let tol = 1e-4 * (1.0 + ret[k].abs());
                assert!((info.episode_return - ret[k]).abs() <= tol, "{} env {k}: return", e.name);
                assert_eq!(info.truncated, out.truncated[k] && !out.terminated[k], "{}", e.name);
                if info.truncated {
                    assert_eq!(
                        info.length as usize, s.episode_limit,
                        "{}: early truncation",
                        e.name
                    );
                }
                assert!(s.has_win || !info.won, "{}: a win in a task without one", e.name);
                (length[k], ret[k]) = (0, 0.0);
                ended[k] += 1;
            }
        }
        assert!(ended.iter().all(|&n| n >= 1), "{}: an env ran past its limit: {ended:?}", e.name);
        let mut stat_names = s.stat_names.clone();
        stat_names.sort_unstable();
        stat_names.dedup();
        assert_eq!(stat_names.len(), s.stat_names.len(), "{}: duplicate stat names", e.name);
    }
    assert!(dead_seen > 0, "some registered task has agents that die");
}

#[test]
fn scripted_policies_give_valid_actions() {
    for e in registry::registered() {
        let mut v = build(&e, 2, 2);
        let n = v.spec().n_agents;
        let a = v.spec().n_actions;
        let mut rng = rng::stream(3, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * n];
        for policy in v.scripted_policies().to_vec() {
            for _ in 0..3 {
                v.scripted_actions(policy, &mut rng, &mut actions).unwrap();
                let avail = v.outputs().avail;
                for (k, &act) in actions.iter().enumerate() {
                    assert!((act as usize) < a, "{} {policy}: action range", e.name);
                    assert_eq!(avail[k * a + act as usize], 1.0, "{} {policy}: available", e.name);
                }
                v.step(&actions).unwrap();
            }
        }
    }
}

#[test]
fn same_seed_same_trajectory_other_seed_differs() {
    for e in registry::registered() {
        let mut a = build(&e, 2, 42);
        let mut b = build(&e, 2, 42);
        let steps = horizon(a.as_ref()).min(12);
        let ta = trajectory(a.as_mut(), steps, 5);
        assert_eq!(ta, trajectory(b.as_mut(), steps, 5), "{}: same seed", e.name);
        let mut c = build(&e, 2, 43);
        assert_ne!(ta, trajectory(c.as_mut(), steps, 5), "{}: other seed", e.name);
    }
}

#[test]
fn reset_mid_episode_starts_fresh_episodes() {
    for e in registry::registered() {
        let mut v = build(&e, 2, 9);
        trajectory(v.as_mut(), 3, 1);
        v.reset_all();
        assert!(v.finished().is_empty(), "{}", e.name);
        assert!(v.outputs().reward.iter().all(|&r| r == 0.0), "{}", e.name);
        check_outputs(v.as_ref(), "after reset_all");
        // Episode counters restarted: each env's first episode after the reset is as long
        // as the steps taken since it.
        let limit = v.spec().episode_limit;
        let mut rng = rng::stream(2, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * v.spec().n_agents];
        let mut first = [true; 2];
        for t in 1..=limit {
            random_step(v.as_mut(), &mut rng, &mut actions);
            for info in v.finished() {
                let env = info.env_index;
                if std::mem::take(&mut first[env]) {
                    assert_eq!(info.length as usize, t, "{} env {env}", e.name);
                }
            }
        }
        assert_eq!(first, [false; 2], "{}: an episode ended by the limit", e.name);
    }
}

/// Per-agent rewards are the team reward's on every cooperative task; the MPE2 tasks with
/// rewards of their own sum (`simple_spread`) or split by side (`simple_tag`) to it.
#[test]
fn agent_rewards_are_the_team_reward_unless_the_task_has_its_own() {
    for e in registry::registered() {
        let mut v = build(&e, 3, 8);
        let n = v.spec().n_agents;
        let mut rng = rng::stream(8, rng::domain::ACTION, 0);
        let mut actions = vec![0; 3 * n];
        let mut differs = false;
        for _ in 0..60 {
            random_step(v.as_mut(), &mut rng, &mut actions);
            let o = v.outputs();
            for (b, &team) in o.reward.iter().enumerate() {
                let own = &o.agent_reward[b * n..(b + 1) * n];
                match e.name {
                    "simple_spread" => {
                        let sum: f32 = own.iter().sum();
                        assert!((sum - team).abs() <= 1e-4 * (1.0 + team.abs()), "{}", e.name);
                        differs |= own.iter().any(|&r| r != own[0]);
                    }
                    // Three adversaries with the team reward, then the prey's own.
                    "simple_tag" => {
                        assert!(own[..3].iter().all(|&r| r == team), "{}", e.name);
                        differs |= own[3] != team;
                    }
                    _ => assert!(own.iter().all(|&r| r == team), "{}: {own:?} {team}", e.name),
                }
            }
        }
        if matches!(e.name, "simple_spread" | "simple_tag") {
            assert!(differs, "{}: the agents' own rewards never differed", e.name);
        }
    }
}

#[test]
fn snapshot_restore_round_trip() {
    for e in registry::registered() {
        let mut a = build(&e, 2, 17);
        trajectory(a.as_mut(), 5, 1);
        let snap = a.snapshot().unwrap();
        let expected = trajectory(a.as_mut(), 8, 2);
        let mut b = build(&e, 2, 1234);
        b.restore(&snap).unwrap_or_else(|err| panic!("{}: restore: {err}", e.name));
        assert_eq!(trajectory(b.as_mut(), 8, 2), expected, "{}: continuation", e.name);
        let mut c = build(&e, 3, 17);
        assert!(c.restore(&snap).is_err(), "{}: size mismatch accepted", e.name);
        // A snapshot whose states disagree with its own env count is refused, and the
        // vector is left as it was.
        let before = fingerprint(b.as_ref());
        for extra in [true, false] {
            let mut v: serde_json::Value = serde_json::from_slice(&snap).unwrap();
            let slots = v["slots"].as_array_mut().unwrap();
            if extra {
                slots.push(slots[0].clone());
            } else {
                slots.pop();
            }
            let err = b.restore(&serde_json::to_vec(&v).unwrap()).unwrap_err().to_string();
            assert!(err.contains("env states for its 2 envs"), "{}: {err}", e.name);
            assert_eq!(fingerprint(b.as_ref()), before, "{}: a refused restore", e.name);
        }
    }
}

#[test]
fn bad_actions_are_rejected_with_named_errors() {
    for e in registry::registered() {
        let mut v = build(&e, 2, 4);
        let (n, a) = (v.spec().n_agents, v.spec().n_actions);
        let before = fingerprint(v.as_ref());
        let err = v.step(&vec![0; 2 * n + 1]).unwrap_err();
        assert!(matches!(err, EnvError::ActionShape { .. }), "{}: {err}", e.name);
        let mut rng = rng::stream(0, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * n];
        v.scripted_actions("random", &mut rng, &mut actions).unwrap();
        let k = 2 * n - 1;
        actions[k] = a as u32;
        let err = v.step(&actions).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, EnvError::ActionOutOfRange { env_index: 1, .. }),
            "{}: {msg}",
            e.name
        );
        assert!(msg.contains(e.name) && msg.contains(&format!("agent {}", n - 1)), "{msg}");
        assert!(msg.contains(&a.to_string()), "{msg}");
        // An action masked out (if any agent has one) is rejected too.
        let avail = v.outputs().avail.to_vec();
        if let Some(pos) = avail.iter().position(|&m| m == 0.0) {
            v.scripted_actions("random", &mut rng, &mut actions).unwrap();
            actions[pos / a] = (pos % a) as u32;
            let err = v.step(&actions).unwrap_err();
            assert!(matches!(err, EnvError::ActionUnavailable { .. }), "{}: {err}", e.name);
        }
        assert_eq!(fingerprint(v.as_ref()), before, "{}: rejected steps change nothing", e.name);
    }
}

#[test]
fn parameters_resolve_and_reject_unknown_keys() {
    for e in registry::registered() {
        let resolved = (e.params)(&toml::Table::new())
            .unwrap_or_else(|err| panic!("{}: params: {err}", e.name));
        // The resolved table is a complete override set that rebuilds the same env.
        let v = (e.build)(&resolved, 1, 0, 0).unwrap();
        assert_eq!(v.spec(), build(&e, 1, 0).spec(), "{}", e.name);
        let mut bad = toml::Table::new();
        bad.insert("no_such_key".into(), toml::Value::Integer(1));
        let err = (e.params)(&bad).err().unwrap_or_else(|| panic!("{}: accepted", e.name));
        assert!(err.to_string().contains("no_such_key"), "{}: {err}", e.name);
        assert!((e.build)(&bad, 1, 0, 0).is_err(), "{}", e.name);
    }
}

#[global_allocator]
static GLOBAL: grdc_envs::alloc_count::Counting = grdc_envs::alloc_count::Counting;

#[test]
fn steps_allocate_nothing() {
    for e in registry::registered() {
        // Serial stepping keeps everything on this thread, where allocations are counted.
        let mut v = build(&e, 2, 8);
        v.set_parallel_grain(1 << 20);
        let n = v.spec().n_agents;
        let mut rng = rng::stream(1, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * n];
        let mut allocations = 0;
        // Long enough to cross an auto-reset of the particle tasks; capped for long episodes.
        for _ in 0..(2 * v.spec().episode_limit + 3).min(80) {
            v.scripted_actions("random", &mut rng, &mut actions).unwrap();
            let before = grdc_envs::alloc_count::count();
            v.step(&actions).unwrap();
            allocations += grdc_envs::alloc_count::count() - before;
        }
        assert_eq!(allocations, 0, "{}: steps (including auto-resets) allocated", e.name);
    }
}

/// The scripted policies allocate nothing per step once warmed up (their scratch is kept),
/// also `greedy_assignment` with more agents than landmarks.
#[test]
fn scripted_policies_allocate_nothing_per_step() {
    let more_agents: toml::Table = toml::from_str("n_agents = 5\nn_landmarks = 3").unwrap();
    let mut cases: Vec<(&str, toml::Table)> =
        registry::registered().iter().map(|e| (e.name, toml::Table::new())).collect();
    cases.push(("cn", more_agents));
    for (name, params) in cases {
        let mut v = make(name, &params, 2, 8, 0).unwrap();
        v.set_parallel_grain(1 << 20);
        let mut rng = rng::stream(1, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * v.spec().n_agents];
        for policy in v.scripted_policies() {
            let mut allocations = 0;
            for k in 0..30 {
                let before = grdc_envs::alloc_count::count();
                v.scripted_actions(policy, &mut rng, &mut actions).unwrap();
                // The first call may size the scratch.
                if k > 0 {
                    allocations += grdc_envs::alloc_count::count() - before;
                }
                v.step(&actions).unwrap();
            }
            assert_eq!(allocations, 0, "{name} {params}: `{policy}` allocated");
        }
    }
}

/// `state_timestep_number = true`, which every env takes, appends `t / episode_limit` to the
/// state and changes nothing else: the same observations, masks, rewards and ends, the same
/// state in front, 0 after a reset and 1 in the final state of an episode that reached the
/// limit. It is what [`registry::STATE_ONLY_PARAMS`] promises of its one entry.
#[test]
fn the_timestep_feature_appends_the_episode_fraction() {
    assert_eq!(registry::STATE_ONLY_PARAMS, ["state_timestep_number"]);
    let mut timed_params = toml::Table::new();
    timed_params.insert("state_timestep_number".into(), true.into());
    let none = toml::Table::new();
    assert!(registry::same_episodes("cn", &timed_params, &none).unwrap());
    // A limit inside the horizon, so that every env reaches it (the SMAC tasks' is 200).
    let mut plain_params = toml::Table::new();
    plain_params.insert("episode_limit".into(), 20.into());
    timed_params.insert("episode_limit".into(), 20.into());
    for e in registry::registered() {
        let name = e.name;
        let make = |params: &toml::Table| {
            (e.build)(params, 2, 11, rng::domain::ENV)
                .unwrap_or_else(|err| panic!("{name}: build failed: {err}"))
        };
        let (mut plain, mut timed) = (make(&plain_params), make(&timed_params));
        let (s, limit) = (plain.spec().state_dim, plain.spec().episode_limit);
        assert_eq!(timed.spec().state_dim, s + 1, "{name}: state size");
        assert_eq!(timed.spec().obs_dim, plain.spec().obs_dim, "{name}: obs size");
        let fraction = |t: usize| (t as f64 / limit as f64) as f32;
        let mut t = [0usize; 2];
        let mut rng = rng::stream(3, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * plain.spec().n_agents];
        let (mut ends, mut limits) = (0, 0);
        for step in 0..horizon(plain.as_ref()) {
            let (p, q) = (plain.outputs(), timed.outputs());
            assert_eq!(p.obs, q.obs, "{name} step {step}: obs");
            assert_eq!(p.avail, q.avail, "{name} step {step}: avail");
            assert_eq!(p.visible, q.visible, "{name} step {step}: visible");
            assert_eq!(p.alive, q.alive, "{name} step {step}: alive");
            assert_eq!(p.reward, q.reward, "{name} step {step}: reward");
            assert_eq!(p.terminated, q.terminated, "{name} step {step}: terminated");
            assert_eq!(p.truncated, q.truncated, "{name} step {step}: truncated");
            for (b, &tb) in t.iter().enumerate() {
                let row = &q.state[b * (s + 1)..(b + 1) * (s + 1)];
                assert_eq!(&row[..s], &p.state[b * s..(b + 1) * s], "{name} step {step}: state");
                assert_eq!(row[s], fraction(tb), "{name} step {step} env {b}: timestep");
            }
            plain.scripted_actions("random", &mut rng, &mut actions).unwrap();
            plain.step(&actions).unwrap();
            timed.step(&actions).unwrap();
            let q = timed.outputs();
            for (b, tb) in t.iter_mut().enumerate() {
                *tb += 1;
                if q.terminated[b] || q.truncated[b] {
                    let last = q.final_state[b * (s + 1) + s];
                    assert_eq!(last, fraction(*tb), "{name} env {b}: final timestep");
                    if q.truncated[b] {
                        assert_eq!(last, 1.0, "{name} env {b}: truncated before the limit");
                        limits += 1;
                    }
                    *tb = 0;
                    ends += 1;
                }
            }
        }
        assert!(ends > 0 && limits > 0, "{name}: {ends} episodes ended, {limits} by the limit");
    }
}
