//! Particle tasks: MPE2 golden parity, layouts, rewards, prey control, reference policies,
//! thread-count independence and scale.

use std::path::PathBuf;

use grdc_envs::env::{Env, EnvViews};
use grdc_envs::mpe::world::{Contacts, WorldState};
use grdc_envs::mpe::{
    PreyControl, Rules, Spread, SpreadParams, SpreadState, Tag, TagParams, TagState,
};
use grdc_envs::rng::{self, EnvRng};
use grdc_envs::{VecEnv, VecEnvApi, registry};
use serde_json::Value;

/// Positions, velocities and rewards agree with MPE2 to the last bits of `f64` (the largest
/// deviation observed is 4.4·10⁻¹⁶); observations are compared bit for bit as `f32`.
const TOL: f64 = 1e-12;

fn reference_dir() -> PathBuf {
    std::env::var("GRDC_REFERENCE_DIR").map(PathBuf::from).unwrap_or_else(|_| {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/reference"))
    })
}

fn load(name: &str) -> Value {
    let path = reference_dir().join("mpe").join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read golden file {}: {e}", path.display()));
    serde_json::from_str(&text).expect("golden file is JSON")
}

fn pairs(v: &Value) -> Vec<[f64; 2]> {
    v.as_array()
        .expect("array of pairs")
        .iter()
        .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
        .collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().unwrap()).collect()
}

thread_local! {
    /// Largest absolute deviation seen by `assert_close` on this thread.
    static MAX_ERR: std::cell::Cell<f64> = const { std::cell::Cell::new(0.0) };
}

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs();
        assert!(err <= TOL, "{what}[{k}]: got {g}, want {w}");
        MAX_ERR.with(|m| m.set(m.get().max(err)));
    }
}

fn flat(p: &[[f64; 2]]) -> Vec<f64> {
    p.iter().flatten().copied().collect()
}

/// Buffers for one env's outputs.
struct Out {
    obs: Vec<f32>,
    state: Vec<f32>,
    avail: Vec<f32>,
    visible: Vec<f32>,
    alive: Vec<f32>,
}

impl Out {
    fn new<E: Env>(env: &E) -> Self {
        let s = env.spec();
        let n = s.n_agents;
        Self {
            obs: vec![0.0; n * s.obs_dim],
            state: vec![0.0; s.state_dim],
            avail: vec![0.0; n * s.n_actions],
            visible: vec![0.0; n * n],
            alive: vec![0.0; n],
        }
    }

    fn observe<E: Env>(&mut self, env: &E, st: &E::State) {
        env.observe(
            st,
            EnvViews {
                obs: &mut self.obs,
                state: &mut self.state,
                avail: &mut self.avail,
                visible: &mut self.visible,
                alive: &mut self.alive,
            },
        );
    }

    /// Observation row `i`, first `len` entries, as f64.
    fn row(&self, i: usize, o: usize, len: usize) -> Vec<f64> {
        self.obs[i * o..i * o + len].iter().map(|&x| f64::from(x)).collect()
    }
}

/// Observation rows equal MPE2's `float32` observations, zero-padded to `o`: bit for bit
/// with exact contacts, else to 1e-12 (the cutoff leaves velocities of MPE2's `1e-33` at 0).
fn compare_obs(what: &str, obs: &[f32], o: usize, want: &Value, contacts: Contacts) {
    for (i, w) in want.as_array().unwrap().iter().enumerate() {
        let w = floats(w);
        for (k, x) in w.iter().enumerate() {
            let (g, x) = (obs[i * o + k], *x as f32);
            let same = match contacts {
                Contacts::Exact => g.to_bits() == x.to_bits(),
                Contacts::Cutoff => (f64::from(g) - f64::from(x)).abs() <= TOL,
            };
            assert!(same, "{what} obs agent {i}[{k}]: got {g:e}, want {x:e} ({contacts:?})");
        }
        assert!(obs[i * o + w.len()..(i + 1) * o].iter().all(|&x| x == 0.0), "{what}: padding");
    }
}

/// Start `w` from a golden episode's initial positions and velocities.
fn set_initial(w: &mut WorldState, ep: &Value) {
    let mut pos = pairs(&ep["initial"]["agent_pos"]);
    pos.extend(pairs(&ep["initial"]["landmark_pos"]));
    w.pos = pos;
    w.vel = pairs(&ep["initial"]["agent_vel"]);
}

/// The recorded actions of one golden step.
fn actions_of(s: &Value) -> Vec<u32> {
    s["actions"].as_array().unwrap().iter().map(|a| a.as_u64().unwrap() as u32).collect()
}

/// Positions (the `n` agents, then the landmarks) and velocities after one golden step.
fn compare_world(what: &str, w: &WorldState, n: usize, s: &Value) {
    assert_close(&format!("{what} agent_pos"), &flat(&w.pos[..n]), &flat(&pairs(&s["agent_pos"])));
    assert_close(
        &format!("{what} landmark_pos"),
        &flat(&w.pos[n..]),
        &flat(&pairs(&s["landmark_pos"])),
    );
    assert_close(&format!("{what} agent_vel"), &flat(&w.vel), &flat(&pairs(&s["agent_vel"])));
}

/// The golden file's description of the task it was recorded on.
fn check_source(data: &Value, env: &str, agents: &[&str], want: &[(&str, f64)]) {
    assert_eq!(data["env"], env);
    assert_eq!(data["source"]["package"], "mpe2 1.1.1");
    assert_eq!(data["source"]["max_cycles"], 25);
    let names: Vec<&str> =
        data["agents"].as_array().unwrap().iter().map(|a| a.as_str().unwrap()).collect();
    assert_eq!(names, agents);
    for (pointer, value) in want {
        let got = data["source"].pointer(pointer).and_then(Value::as_f64);
        assert_eq!(got, Some(*value), "source{pointer}");
    }
    for ep in data["episodes"].as_array().unwrap() {
        assert_eq!(ep["steps"].as_array().unwrap().len(), 25, "every episode runs max_cycles");
    }
}

#[test]
fn golden_simple_spread() {
    golden_spread(Contacts::Exact);
    golden_spread(Contacts::Cutoff);
}

fn golden_spread(contacts: Contacts) {
    let data = load("simple_spread.json");
    let params = SpreadParams { contacts, ..SpreadParams::mpe2() };
    check_source(
        &data,
        "simple_spread",
        &["agent_0", "agent_1", "agent_2"],
        &[("/N", 3.0), ("/local_ratio", params.local_ratio), ("/sizes/agent", params.agent_size)],
    );
    assert_eq!(data["source"]["sizes"]["landmark"], params.landmark_size);
    let env = Spread::new("simple_spread", params).unwrap();
    let spec = env.spec().clone();
    assert_eq!((spec.n_agents, spec.obs_dim, spec.state_dim), (3, 18, 54));
    let n = spec.n_agents;
    let mut rng: EnvRng = rng::stream(0, 0, 0);
    let mut out = Out::new(&env);
    let mut rewards = vec![0.0; n];
    let episodes = data["episodes"].as_array().unwrap();
    assert!(!episodes.is_empty());
    for (e, ep) in episodes.iter().enumerate() {
        let mut st: SpreadState = env.blank_state();
        set_initial(&mut st.world, ep);
        out.observe(&env, &st);
        compare_obs(
            &format!("ep {e} initial"),
            &out.obs,
            spec.obs_dim,
            &ep["initial_obs"],
            contacts,
        );
        let steps = ep["steps"].as_array().unwrap();
        for (t, s) in steps.iter().enumerate() {
            let what = format!("ep {e} step {t}");
            let actions = actions_of(s);
            let r = env.step(&mut st, &actions, &mut rng);
            compare_world(&what, &st.world, n, s);
            env.agent_rewards(&st, &mut rewards);
            assert_close(&format!("{what} rewards"), &rewards, &floats(&s["rewards"]));
            let team: f64 = rewards.iter().sum();
            assert!((f64::from(r.reward) - team).abs() < 1e-4, "{what}: team reward");
            out.observe(&env, &st);
            compare_obs(&what, &out.obs, spec.obs_dim, &s["obs"], contacts);
            assert_eq!(out.state, out.obs, "{what}: state = concatenated observations");
            assert_eq!(r.truncated, t + 1 == steps.len(), "{what}: truncation");
        }
    }
    eprintln!("simple_spread golden: max abs error {:e}", MAX_ERR.with(|m| m.get()));
}

#[test]
fn golden_simple_tag() {
    golden_tag(Contacts::Exact);
    golden_tag(Contacts::Cutoff);
}

fn golden_tag(contacts: Contacts) {
    let data = load("simple_tag.json");
    let p = TagParams { contacts, ..TagParams::mpe2() };
    check_source(
        &data,
        "simple_tag",
        &["adversary_0", "adversary_1", "adversary_2", "agent_0"],
        &[
            ("/num_adversaries", p.n_predators as f64),
            ("/num_good", p.n_prey as f64),
            ("/num_obstacles", p.n_obstacles as f64),
            ("/kinematics/adversary/size", p.predator_size),
            ("/kinematics/adversary/accel", p.predator_accel),
            ("/kinematics/adversary/max_speed", p.predator_max_speed),
            ("/kinematics/prey/size", p.prey_size),
            ("/kinematics/prey/accel", p.prey_accel),
            ("/kinematics/prey/max_speed", p.prey_max_speed),
            ("/kinematics/obstacle/size", p.obstacle_size),
        ],
    );
    let env = Tag::new("simple_tag", p).unwrap();
    let spec = env.spec().clone();
    assert_eq!((spec.n_agents, spec.obs_dim, spec.state_dim), (4, 16, 64));
    let n = spec.n_agents;
    let mut rng: EnvRng = rng::stream(0, 0, 0);
    let mut out = Out::new(&env);
    let mut rewards = vec![0.0; n];
    let mut touched_steps = 0;
    for (e, ep) in data["episodes"].as_array().unwrap().iter().enumerate() {
        let mut st: TagState = env.blank_state();
        set_initial(&mut st.world, ep);
        out.observe(&env, &st);
        compare_obs(
            &format!("ep {e} initial"),
            &out.obs,
            spec.obs_dim,
            &ep["initial_obs"],
            contacts,
        );
        let steps = ep["steps"].as_array().unwrap();
        for (t, s) in steps.iter().enumerate() {
            let what = format!("ep {e} step {t}");
            let actions = actions_of(s);
            let r = env.step(&mut st, &actions, &mut rng);
            compare_world(&what, &st.world, n, s);
            env.agent_rewards(&st, &mut rewards);
            let want = floats(&s["rewards"]);
            assert_close(&format!("{what} rewards"), &rewards, &want);
            // The team reward is the adversaries' shared reward.
            assert_eq!(f64::from(r.reward), want[0], "{what}: team reward");
            touched_steps += usize::from(want[0] > 0.0);
            out.observe(&env, &st);
            compare_obs(&what, &out.obs, spec.obs_dim, &s["obs"], contacts);
            // The state is the concatenation of the (prey's zero-padded) observations.
            assert_eq!(out.state, out.obs, "{what}: state = concatenated observations");
            assert_eq!(r.truncated, t + 1 == steps.len(), "{what}: truncation");
            assert!(!r.terminated, "{what}: only the time limit ends an episode");
        }
    }
    assert!(touched_steps > 0, "the golden episodes exercise the contact reward");
    eprintln!("simple_tag golden: max abs error {:e}", MAX_ERR.with(|m| m.get()));
}

/// Golden replay through the vector API: episode 0 with its recorded actions, started by
/// `set_env_state`, then the auto-reset that keeps the last observation (and state) in
/// `final_obs` (`final_state`).
fn golden_through_vec_env<E>(
    file: &str,
    env: E,
    world: fn(&mut E::State) -> (&mut WorldState, &mut u32),
    team: fn(&[f64]) -> f64,
) where
    E: Env + Send + Sync + 'static,
    E::State: Clone + Send,
{
    let data = load(file);
    let (n, o) = (env.spec().n_agents, env.spec().obs_dim);
    let mut v = VecEnv::new(env, 1, 3, rng::domain::ENV);
    let episodes = data["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 20, "{file}");
    // Every episode, each started from the state the auto-reset of the one before left
    // with the reference's initial positions put in.
    for (k, ep) in episodes.iter().enumerate() {
        let mut st = v.env_state(0).clone();
        {
            let (w, t) = world(&mut st);
            assert_eq!(*t, 0, "{file} episode {k}: a new episode");
            set_initial(w, ep);
        }
        v.set_env_state(0, st);
        let steps = ep["steps"].as_array().unwrap();
        let mut episode_return = 0.0;
        for (t, s) in steps.iter().enumerate() {
            let what = format!("{file} episode {k} step {t}");
            v.step(&actions_of(s)).unwrap();
            let outp = v.outputs();
            let last = t + 1 == steps.len();
            let (obs, state) =
                if last { (outp.final_obs, outp.final_state) } else { (outp.obs, outp.state) };
            compare_obs(&what, obs, o, &s["obs"], Contacts::Exact);
            assert_eq!(state, &obs[..n * o], "{what}: state = concatenated observations");
            let own = floats(&s["rewards"]);
            let want = team(&own);
            assert!((f64::from(outp.reward[0]) - want).abs() < 1e-5, "{what}: team reward");
            for (i, r) in own.iter().enumerate() {
                let got = f64::from(outp.agent_reward[i]);
                assert!((got - r).abs() < 1e-5 * (1.0 + r.abs()), "{what}: agent {i}'s reward");
            }
            episode_return += want;
            assert_eq!(outp.truncated[0], last, "{what}");
            assert!(!outp.terminated[0], "{what}");
            assert_eq!(v.finished().len(), usize::from(last), "{what}");
        }
        let done = v.finished()[0];
        assert_eq!(done.length, 25, "{file} episode {k}");
        let tol = 1e-4 * (1.0 + episode_return.abs());
        assert!((done.episode_return - episode_return).abs() < tol, "{file} episode {k}");
        let outp = v.outputs();
        assert_ne!(outp.obs, outp.final_obs, "the reset observation replaced the final one");
    }
}

#[test]
fn golden_simple_spread_through_vec_env() {
    let params = SpreadParams { contacts: Contacts::Exact, ..SpreadParams::mpe2() };
    let env = Spread::new("simple_spread", params).unwrap();
    fn world(st: &mut SpreadState) -> (&mut WorldState, &mut u32) {
        (&mut st.world, &mut st.t)
    }
    // The team reward is the sum of the agents' rewards.
    golden_through_vec_env("simple_spread.json", env, world, |r| r.iter().sum());
}

#[test]
fn golden_simple_tag_through_vec_env() {
    let params = TagParams { contacts: Contacts::Exact, ..TagParams::mpe2() };
    let env = Tag::new("simple_tag", params).unwrap();
    fn world(st: &mut TagState) -> (&mut WorldState, &mut u32) {
        (&mut st.world, &mut st.t)
    }
    // The team reward is the adversaries' shared reward.
    golden_through_vec_env("simple_tag.json", env, world, |r| r[0]);
}

fn make(name: &str, set: &[(&str, toml::Value)], b: usize, seed: u64) -> Box<dyn VecEnvApi> {
    let over: toml::Table = set.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    registry::make(name, &over, b, seed, rng::domain::ENV).unwrap()
}

#[test]
fn preset_sizes() {
    // (name, N, O, S)
    for (name, n, o, s) in [
        ("cn", 5, 4 + 3 * 5 + 3 * 4, 4 * 5 + 2 * 5),
        ("cn3", 3, 19, 18),
        ("simple_spread", 3, 18, 54),
        ("onpolicy_spread", 3, 18, 54),
        ("pp", 6, 4 + 3 * 2 + 3 * 5 + 5 * 2, 4 * 8 + 2 * 2),
        ("pp3", 3, 4 + 6 + 6 + 5, 4 * 4 + 4),
        ("simple_tag", 4, 16, 64),
    ] {
        let v = make(name, &[], 1, 0);
        let sp = v.spec();
        assert_eq!((sp.n_agents, sp.obs_dim, sp.state_dim, sp.n_actions), (n, o, s, 5), "{name}");
        assert_eq!(sp.episode_limit, 25, "{name}");
    }
    // The mpe2 rules on cn3 are simple_spread.
    let v = make("cn3", &[("rules", "mpe2".into())], 1, 0);
    assert_eq!(v.spec().obs_dim, 18);
    // Heuristic prey under mpe2 rules: only the 3 adversaries learn.
    let v = make("simple_tag", &[("prey", "heuristic".into())], 1, 0);
    assert_eq!((v.spec().n_agents, v.spec().obs_dim), (3, 16));
}

#[test]
fn invalid_parameters_name_the_key() {
    let over: toml::Table =
        [("n_agnets".to_string(), toml::Value::Integer(4))].into_iter().collect();
    let e = registry::make("cn", &over, 1, 0, 0).err().unwrap().to_string();
    assert!(e.contains("n_agnets") && e.contains("cn"), "{e}");
    let over: toml::Table =
        [("vision_radius".to_string(), toml::Value::Float(-1.0))].into_iter().collect();
    let e = registry::make("pp", &over, 1, 0, 0).err().unwrap().to_string();
    assert!(e.contains("vision_radius"), "{e}");
    let over: toml::Table = [("prey".to_string(), "smart".into())].into_iter().collect();
    let e = registry::make("pp", &over, 1, 0, 0).err().unwrap().to_string();
    assert!(e.contains("smart") || e.contains("prey"), "{e}");
    let over: toml::Table =
        [("n_agents".to_string(), toml::Value::Integer(0))].into_iter().collect();
    assert!(registry::make("cn3", &over, 1, 0, 0).err().unwrap().to_string().contains("n_agents"));
    // Infinite or huge extents, weights and counts are refused with their value, where they
    // overflowed the spawn ranges (a panic), the f32 observations and rewards, or never let
    // an episode end.
    for (env, key, value, says) in [
        ("cn", "agent_range", toml::Value::Float(f64::INFINITY), "= inf must be positive"),
        ("cn", "landmark_range", toml::Value::Float(1e308), "= 1e308 must be positive"),
        ("cn", "agent_size", toml::Value::Float(f64::INFINITY), "= inf must be positive"),
        ("pp", "agent_range", toml::Value::Float(1e308), "at most 1e6"),
        ("pp", "obstacle_range", toml::Value::Float(1e308), "at most 1e6"),
        ("pp", "distance_weight", toml::Value::Float(1e308), "= 1e308 must be finite"),
        ("cn", "collision_penalty", toml::Value::Float(f64::NAN), "= NaN must be finite"),
        ("pp", "episode_limit", toml::Value::Integer(100_000_000_000), "must be in 1..="),
        ("pp", "heuristic_samples", toml::Value::Integer(100_000_000_000), "must be in 1..="),
        ("pp", "n_prey", toml::Value::Integer(0), "`n_prey` = 0 must be in 1..="),
        ("pp", "vision_radius", toml::Value::Float(-1.0), "`vision_radius` = -1 must be"),
        ("cn", "vision_radius", toml::Value::Float(f64::NAN), "`vision_radius` = NaN must be"),
        ("cn", "local_ratio", toml::Value::Float(2.0), "`local_ratio` = 2 must lie in [0, 1]"),
        // Obstacles may be 0, and are bounded as every other entity count.
        ("pp", "n_obstacles", toml::Value::Integer(100_000), "= 100000 must be in 0..=65536"),
        ("pp", "n_obstacles", toml::Value::Integer(2_000_000), "= 2000000 must be in 0..=65536"),
        // The heuristic prey flee; a negative force would send them to the predators.
        ("pp", "heuristic_force", toml::Value::Float(-1.0), "= -1 must be ≥ 0"),
        // Learning prey under the grdc rules would share the predators' team reward.
        ("pp", "prey", "external".into(), "needs `rules = \"mpe2\"`"),
    ] {
        let over: toml::Table = [(key.to_string(), value)].into_iter().collect();
        let e = registry::make(env, &over, 1, 0, 0).err().unwrap().to_string();
        assert!(e.contains(key) && e.contains(says), "{env} {key}: {e}");
    }
}

/// A parameter the chosen rules or prey control never read is refused when it is not its
/// default, naming where it applies, rather than ignored; where it applies it is taken.
#[test]
fn parameters_the_rules_never_read_are_refused_unless_at_their_default() {
    let f = toml::Value::Float;
    let s = |v: &str| toml::Value::String(v.into());
    // (env, the parameters set, what the error says).
    type Case<'a> = (&'a str, &'a [(&'a str, toml::Value)], &'a str);
    let cases: &[Case] = &[
        ("simple_spread", &[("vision_radius", f(0.01))], "applies to `rules = \"grdc\"` only"),
        ("simple_spread", &[("collision_penalty", f(50.0))], "`rules = \"grdc\"`"),
        ("cn", &[("local_ratio", f(0.9))], "`rules = \"mpe2\"` with `reward = \"local_ratio\"`"),
        ("onpolicy_spread", &[("local_ratio", f(0.9))], "`reward = \"local_ratio\"`"),
        ("simple_tag", &[("vision_radius", f(0.5))], "`rules = \"grdc\"`"),
        ("simple_tag", &[("catch_bonus", f(1.0))], "`rules = \"grdc\"`"),
        ("simple_tag", &[("distance_weight", f(2.0))], "`rules = \"grdc\"`"),
        ("pp", &[("prey_accel", f(2.0))], "`prey = \"random\"` or `\"external\"`"),
        ("pp", &[("prey", s("random")), ("heuristic_force", f(2.0))], "`prey = \"heuristic\"`"),
        (
            "pp",
            &[("prey", s("noop")), ("heuristic_samples", toml::Value::Integer(5))],
            "`prey = \"heuristic\"`",
        ),
    ];
    for (env, pairs, says) in cases {
        let over: toml::Table = pairs.iter().cloned().map(|(k, v)| (k.to_string(), v)).collect();
        let key = pairs.last().unwrap().0;
        let e = registry::make(env, &over, 1, 0, 0).err().map(|e| e.to_string());
        let e = e.unwrap_or_else(|| panic!("{env} {over:?} accepted"));
        assert!(e.contains(&format!("`{key}`")) && e.contains(says), "{env} {key}: {e}");
        assert!(e.contains("has no effect here"), "{e}");
    }
    // Where they apply they are taken, and a default given explicitly is no error.
    for (env, key, value) in [
        ("cn", "vision_radius", f(0.01)),
        ("cn", "collision_penalty", f(50.0)),
        ("simple_spread", "local_ratio", f(0.9)),
        ("simple_spread", "vision_radius", f(0.3)),
        ("pp", "catch_bonus", f(1.0)),
        ("pp", "heuristic_force", f(2.0)),
        ("simple_tag", "prey_accel", f(2.0)),
    ] {
        let over: toml::Table = [(key.to_string(), value)].into_iter().collect();
        assert!(registry::make(env, &over, 1, 0, 0).is_ok(), "{env} {key}");
    }
}

/// Entity counts inside their range whose observations would not fit a machine (65 536
/// agents see 196 612 features each: 51 GB per env) are refused naming the count, before any
/// allocation; the largest sizes that fit still build.
#[test]
fn counts_whose_observations_cannot_be_held_are_refused() {
    let table = |pairs: &[(&str, i64)]| -> toml::Table {
        pairs.iter().map(|(k, v)| (k.to_string(), toml::Value::Integer(*v))).collect()
    };
    for (env, over, key) in [
        ("cn", table(&[("n_agents", 65_536)]), "n_agents"),
        ("simple_spread", table(&[("n_agents", 5000)]), "n_agents"),
        ("pp", table(&[("n_predators", 65_536)]), "n_predators"),
        ("simple_tag", table(&[("n_predators", 10_000)]), "n_predators"),
    ] {
        let e = registry::make(env, &over, 1, 0, 0).err().unwrap_or_else(|| panic!("{env}: built"));
        let e = e.to_string();
        assert!(e.contains(&format!("`{key}` =")) && e.contains("at most 67108864"), "{env}: {e}");
    }
    // Every size that sets the observation is named: here the landmarks make it too large.
    let e = registry::make("cn", &table(&[("n_agents", 400), ("n_landmarks", 65_536)]), 1, 0, 0);
    let e = e.err().unwrap().to_string();
    assert!(e.contains("`n_agents` = 400, `n_landmarks` = 65536 give"), "{e}");
    let fits = table(&[("n_agents", 1000), ("n_landmarks", 1)]);
    assert!(registry::make("cn", &fits, 1, 0, 0).is_ok());
}

fn spread_at(env: &Spread, agents: &[[f64; 2]], landmarks: &[[f64; 2]]) -> SpreadState {
    let mut st = env.blank_state();
    st.world.pos = agents.iter().chain(landmarks).copied().collect();
    st
}

#[test]
fn cn_vision_masks_unseen_slots_and_sets_visibility_bits() {
    let env = Spread::new("cn3", SpreadParams::cn3()).unwrap();
    let o = env.spec().obs_dim;
    // Agent 1 is 0.25 from agent 0 (seen), agent 2 is far; landmark 0 within 0.3 of agent 0.
    let st = spread_at(
        &env,
        &[[0.0, 0.0], [0.25, 0.0], [0.9, 0.9]],
        &[[0.0, 0.2], [-0.8, 0.0], [0.5, -0.5]],
    );
    let mut out = Out::new(&env);
    out.observe(&env, &st);
    let row = out.row(0, o, o);
    assert_eq!(&row[4..7], &[0.0, f64::from(0.2f32), 1.0], "landmark 0 seen");
    assert_eq!(&row[7..13], &[0.0; 6], "landmarks 1 and 2 unseen");
    assert_eq!(&row[13..16], &[0.25, 0.0, 1.0], "agent 1 seen");
    assert_eq!(&row[16..19], &[0.0; 3], "agent 2 unseen");
    assert_eq!(&out.visible, &[0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    // The critic's state is the unmasked world: positions and velocities of all agents, then
    // landmark positions.
    assert_eq!(out.state[8], 0.9f32);
    assert_eq!(out.state[16], 0.5f32);
}

#[test]
fn cn_team_reward_counts_pairs_once() {
    let env = Spread::new("cn3", SpreadParams::cn3()).unwrap();
    // Agents 0 and 1 overlap (0.1 < 0.3); each landmark sits on an agent.
    let agents = [[0.0, 0.0], [0.1, 0.0], [0.8, 0.8]];
    let mut st = spread_at(&env, &agents, &agents);
    let mut rng = rng::stream(0, 0, 0);
    let r = env.step(&mut st, &[0, 0, 0], &mut rng);
    let d: f64 = (0..3)
        .map(|l| {
            (0..3)
                .map(|i| {
                    let (a, b) = (st.world.pos[i], st.world.pos[3 + l]);
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    assert!((f64::from(r.reward) - (-d - 1.0)).abs() < 1e-6, "{} vs {}", r.reward, -d - 1.0);
    // Explicit integration: positions move with the old (zero) velocity, the contact force
    // only changed the velocities.
    assert_eq!(d, 0.0);
    assert!(st.world.vel[0][0] < 0.0 && st.world.vel[1][0] > 0.0, "pushed apart");
    // MPE2 rules on the same state: Σ_i r_i = 3·(1−ρ)·(−D) − 2ρ·pairs.
    let mpe2 =
        Spread::new("cn3", SpreadParams { rules: Rules::Mpe2, ..SpreadParams::cn3() }).unwrap();
    let mut st2 = spread_at(&mpe2, &agents, &agents);
    let r2 = mpe2.step(&mut st2, &[0, 0, 0], &mut rng);
    assert!((f64::from(r2.reward) - (-1.5 * d - 1.0)).abs() < 1e-6);
}

#[test]
fn pp_reward_distance_and_catch_bonus() {
    let params = TagParams { catch_bonus: 2.0, prey: PreyControl::Noop, ..TagParams::pp3() };
    let env = Tag::new("pp3", params).unwrap();
    let mut st = env.blank_state();
    // Predator 0 touches the prey (0.1 < 0.125); obstacles far away.
    st.world.pos = vec![[0.0, 0.0], [0.9, 0.9], [-0.9, 0.9], [0.1, 0.0], [5.0, 5.0], [-5.0, 5.0]];
    let mut rng = rng::stream(0, 0, 0);
    let r = env.step(&mut st, &[0, 0, 0], &mut rng);
    let d = {
        let (a, b) = (st.world.pos[0], st.world.pos[3]);
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
    };
    assert!(d < 0.125);
    assert!((f64::from(r.reward) - (2.0 - d)).abs() < 1e-6, "{}", r.reward);
    let mut stats = [0.0; 4];
    env.episode_stats(&st, &mut stats);
    assert_eq!(&stats[..2], &[1.0, 1.0]);
}

#[test]
fn heuristic_prey_escapes_from_the_nearest_predator() {
    let env = Tag::new("pp3", TagParams::pp3()).unwrap();
    let mut rng = rng::stream(0, 0, 0);
    let mut total_gain = 0.0;
    for trial in 0..20 {
        let mut st = env.blank_state();
        let off = trial as f64 * 0.01;
        st.world.pos =
            vec![[0.3 + off, 0.0], [-0.9, 0.9], [0.9, -0.9], [0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]];
        let before = 0.3 + off;
        env.step(&mut st, &[0, 0, 0], &mut rng);
        // The heuristic's force has norm < 1: speed ≤ 0.1 after one step from rest.
        let v = st.world.vel[3];
        assert!((v[0] * v[0] + v[1] * v[1]).sqrt() < 0.1 + 1e-12);
        assert!(v[0] < 0.0, "flees away from the predator at +x: {v:?}");
        for _ in 0..5 {
            env.step(&mut st, &[0, 0, 0], &mut rng);
        }
        let (a, b) = (st.world.pos[0], st.world.pos[3]);
        total_gain += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() - before;
    }
    assert!(total_gain > 20.0 * 0.05, "prey gains distance: {total_gain}");
}

#[test]
fn noop_and_random_prey() {
    let noop = Tag::new("pp3", TagParams { prey: PreyControl::Noop, ..TagParams::pp3() }).unwrap();
    let mut rng = rng::stream(0, 0, 0);
    let mut st = noop.blank_state();
    st.world.pos = vec![[0.5, 0.5], [0.9, 0.9], [-0.9, 0.9], [-0.5, -0.5], [5.0, 5.0], [-5.0, 5.0]];
    for _ in 0..10 {
        noop.step(&mut st, &[0, 0, 0], &mut rng);
    }
    assert_eq!(st.world.pos[3], [-0.5, -0.5], "a no-op prey out of contact stays put");
    let random =
        Tag::new("pp3", TagParams { prey: PreyControl::Random, ..TagParams::pp3() }).unwrap();
    let mut st2 = random.blank_state();
    st2.world.pos = st.world.pos.clone();
    st2.world.pos[3] = [-0.5, -0.5];
    for _ in 0..10 {
        random.step(&mut st2, &[0, 0, 0], &mut rng);
    }
    assert_ne!(st2.world.pos[3], [-0.5, -0.5], "a random prey moves");
}

#[test]
fn onpolicy_spread_shares_the_team_sum_with_the_self_collision_constant() {
    let env = Spread::new("onpolicy_spread", SpreadParams::onpolicy()).unwrap();
    let mut rng = rng::stream(0, 0, 0);
    let mut rewards = [0.0; 3];
    // No two agents overlap: the collision part is exactly −N = −3 per step (design note
    // 17(c)); R = −3·D − 3, received by every agent.
    let agents = [[-0.6, 0.0], [0.0, 0.0], [0.6, 0.0]];
    let landmarks = [[-0.6, 0.5], [0.0, 0.0], [0.6, -0.25]];
    let mut st = spread_at(&env, &agents, &landmarks);
    let r = env.step(&mut st, &[0, 0, 0], &mut rng);
    let d = 0.5 + 0.0 + 0.25;
    assert_eq!(f64::from(r.reward), -3.0 * d - 3.0);
    env.agent_rewards(&st, &mut rewards);
    assert_eq!(rewards, [-3.0 * d - 3.0; 3]);
    // Agents 0 and 1 overlap by 0.05 and push into each other (1 is +x, 2 is −x here): the
    // contact force (≈ 5) cancels the actions, the pair stays overlapping after the step and
    // counts for both, R = −3·D − 3 − 2.
    let agents = [[0.0, 0.0], [0.25, 0.0], [0.8, 0.8]];
    let mut st = spread_at(&env, &agents, &agents);
    let r = env.step(&mut st, &[1, 2, 0], &mut rng);
    env.agent_rewards(&st, &mut rewards);
    let mut d = 0.0;
    for l in 0..3 {
        d += (0..3)
            .map(|i| {
                let (a, b) = (st.world.pos[i], st.world.pos[3 + l]);
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
    }
    assert!((rewards[0] - (-3.0 * d - 5.0)).abs() < 1e-12, "{rewards:?} vs D = {d}");
    assert_eq!(rewards[0], rewards[2]);
    assert!((f64::from(r.reward) - rewards[0]).abs() < 1e-5);
    // Semi-implicit integration: a contact moves the pair apart within its step (the
    // explicit order of `cn_team_reward_counts_pairs_once` leaves the positions unchanged).
    let agents = [[0.0, 0.0], [0.1, 0.0], [0.8, 0.8]];
    let mut st = spread_at(&env, &agents, &agents);
    env.step(&mut st, &[0, 0, 0], &mut rng);
    assert!(st.world.pos[0][0] < 0.0 && st.world.pos[1][0] > 0.1, "{:?}", st.world.pos);
    // The one-hot mapping: action 1 is +x, 3 is +y; one step from rest moves by 0.5·dt.
    let agents = [[-0.6, 0.0], [0.0, 0.0], [0.6, 0.0]];
    let mut st = spread_at(&env, &agents, &agents);
    env.step(&mut st, &[1, 3, 0], &mut rng);
    assert_eq!(st.world.pos[0], [-0.6 + 0.05, 0.0]);
    assert_eq!(st.world.pos[1], [0.0, 0.05]);
    assert_eq!(st.world.pos[2], [0.6, 0.0]);
    // The greedy policy answers in the same mapping: an agent left of its landmark goes +x.
    let mut v = VecEnv::new(env, 1, 0, rng::domain::ENV);
    let mut st = v.env_state(0).clone();
    st.world.pos = vec![[-0.5, 0.0], [0.0, 0.7], [0.0, -0.7], [0.5, 0.0], [0.0, 0.9], [0.0, -0.9]];
    st.world.vel = vec![[0.0; 2]; 3];
    v.set_env_state(0, st);
    let mut actions = [9; 3];
    v.scripted_actions("greedy_assignment", &mut rng, &mut actions).unwrap();
    assert_eq!(actions, [1, 3, 4], "+x, +y, −y in the one-hot mapping");
}

#[test]
fn onpolicy_spread_reproduces_the_random_calibration() {
    // The spec's calibration (an independent re-implementation of on-policy's env):
    // uniform random ≈ −218 per episode, ≈ −143 without the −75 self-collision constant.
    for (set, want) in [(None, -218.0), (Some(("self_collision", false.into())), -143.0)] {
        let set: Vec<(&str, toml::Value)> = set.into_iter().collect();
        let mut v = make("onpolicy_spread", &set, 50, 7);
        let mut rng = rng::stream(1, rng::domain::ACTION, 0);
        let mut actions = vec![0; 50 * 3];
        let mut returns = Vec::new();
        while returns.len() < 2000 {
            v.scripted_actions("random", &mut rng, &mut actions).unwrap();
            v.step(&actions).unwrap();
            returns.extend(v.finished().iter().map(|e| e.episode_return));
        }
        let mean = returns.iter().sum::<f64>() / returns.len() as f64;
        // 2000 episodes: the standard error is ≈ 1.
        assert!((mean - want).abs() < 4.0, "{set:?}: mean return {mean}, spec ≈ {want}");
    }
}

#[test]
fn older_switches_are_refused_under_grdc_rules() {
    for (key, value) in
        [("reward", toml::Value::from("shared_sum")), ("self_collision", true.into())]
    {
        let over: toml::Table = [(key.to_string(), value)].into_iter().collect();
        let e = registry::make("cn", &over, 1, 0, 0).err().unwrap().to_string();
        assert!(e.contains(key) && e.contains("mpe2"), "{key}: {e}");
    }
    // The physics switches apply under either rules.
    make(
        "cn",
        &[("integration", "semi_implicit".into()), ("action_mapping", "openai".into())],
        1,
        0,
    );
    make("pp", &[("integration", "semi_implicit".into())], 1, 0);
    make("simple_tag", &[("contacts", "exact".into())], 1, 0);
    let over: toml::Table = [("contacts".to_string(), "all".into())].into_iter().collect();
    let e = registry::make("cn", &over, 1, 0, 0).err().unwrap().to_string();
    assert!(e.contains("contacts") || e.contains("all"), "{e}");
}

fn mean_step_reward(name: &str, policy: &str, episodes: usize) -> f64 {
    let mut v = make(name, &[], 16, 123);
    let n = v.spec().n_agents;
    let mut rng = rng::stream(1, rng::domain::ACTION, 0);
    let mut actions = vec![0; 16 * n];
    let (mut sum, mut count) = (0.0, 0);
    while count < episodes {
        v.scripted_actions(policy, &mut rng, &mut actions).unwrap();
        v.step(&actions).unwrap();
        for info in v.finished() {
            sum += info.episode_return / f64::from(info.length);
            count += 1;
        }
    }
    sum / count as f64
}

#[test]
fn reference_policies_beat_random() {
    for (name, policy) in
        [("cn3", "greedy_assignment"), ("cn", "greedy_assignment"), ("pp", "chase_nearest")]
    {
        let random = mean_step_reward(name, "random", 64);
        let scripted = mean_step_reward(name, policy, 64);
        assert!(scripted > random + 0.3, "{name}: {policy} {scripted} vs random {random}");
    }
}

#[test]
fn greedy_assignment_covers_landmarks() {
    let mut v = make("cn3", &[], 32, 5);
    let mut rng = rng::stream(1, rng::domain::ACTION, 0);
    let mut actions = vec![0; 32 * 3];
    for _ in 0..25 {
        v.scripted_actions("greedy_assignment", &mut rng, &mut actions).unwrap();
        v.step(&actions).unwrap();
    }
    let stats = v.finished_stats();
    assert_eq!(v.finished().len(), 32);
    // stat order: collisions, mean_min_dist, final_min_dist, final_occupied
    let occupied: f64 = stats.chunks(4).map(|s| s[3]).sum::<f64>() / 32.0;
    let final_d: f64 = stats.chunks(4).map(|s| s[2]).sum::<f64>() / 32.0;
    assert!(occupied > 1.5, "mean occupied landmarks {occupied}");
    assert!(final_d < 0.15, "mean final distance {final_d}");
}

#[test]
fn one_and_two_threads_give_identical_particle_trajectories() {
    for name in ["cn", "pp", "simple_tag"] {
        let trace = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut v = make(name, &[], 48, 77);
                v.set_parallel_grain(2);
                let n = v.spec().n_agents;
                let mut rng = rng::stream(3, rng::domain::ACTION, 0);
                let mut actions = vec![0; 48 * n];
                let mut out = Vec::new();
                for _ in 0..30 {
                    v.scripted_actions("random", &mut rng, &mut actions).unwrap();
                    v.step(&actions).unwrap();
                    let o = v.outputs();
                    out.extend(o.obs.iter().chain(o.state).chain(o.reward).map(|x| x.to_bits()));
                    out.extend(v.finished_stats().iter().map(|x| x.to_bits() as u32));
                }
                out
            })
        };
        assert_eq!(trace(1), trace(2), "{name}");
    }
}

#[test]
fn scale_256_agents() {
    for (name, key) in [("cn", "n_agents"), ("pp", "n_predators")] {
        let mut set = vec![(key, toml::Value::Integer(256))];
        if name == "cn" {
            set.push(("n_landmarks", toml::Value::Integer(256)));
        }
        let mut v = make(name, &set, 2, 0);
        assert_eq!(v.spec().n_agents, 256);
        let mut rng = rng::stream(0, rng::domain::ACTION, 0);
        let mut actions = vec![0; 2 * 256];
        for _ in 0..3 {
            v.scripted_actions("random", &mut rng, &mut actions).unwrap();
            v.step(&actions).unwrap();
        }
        let o = v.outputs();
        assert!(o.obs.iter().all(|x| x.is_finite()) && o.reward.iter().all(|x| x.is_finite()));
        // With 256 agents in [−1, 1]², some agent sees another.
        assert!(o.visible.contains(&1.0), "{name}");
    }
}

#[test]
fn replay_frames_describe_entities() {
    let v = make("pp", &[], 1, 0);
    let f = v.replay_frame(0);
    assert_eq!(f["vision_radius"], 0.3);
    let ents = f["entities"].as_array().unwrap();
    assert_eq!(ents.len(), 6 + 2 + 2);
    let kinds: Vec<&str> = ents.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds.iter().filter(|k| **k == "predator").count(), 6);
    assert_eq!(kinds.iter().filter(|k| **k == "prey").count(), 2);
    assert_eq!(kinds.iter().filter(|k| **k == "obstacle").count(), 2);
    assert_eq!(ents[7]["size"], 0.05);
    assert!(ents[0]["x"].is_f64() && ents[0]["vx"].is_f64());
    let f = make("simple_spread", &[], 1, 0).replay_frame(0);
    assert!(f["vision_radius"].is_null());
    assert_eq!(f["entities"].as_array().unwrap().len(), 6);
}

#[test]
fn cn_episode_statistics() {
    let mut v = make("cn", &[], 4, 1);
    let mut rng = rng::stream(0, rng::domain::ACTION, 0);
    let mut actions = vec![0; 4 * 5];
    let mut collisions_seen = 0.0;
    for _ in 0..25 {
        v.scripted_actions("random", &mut rng, &mut actions).unwrap();
        v.step(&actions).unwrap();
    }
    assert_eq!(
        v.spec().stat_names,
        vec!["collisions", "mean_min_dist", "final_min_dist", "final_occupied"]
    );
    for (info, s) in v.finished().iter().zip(v.finished_stats().chunks(4)) {
        collisions_seen += s[0];
        assert!(s[1] > 0.0 && s[2] > 0.0 && (0.0..=5.0).contains(&s[3]));
        // return = −Σ_t (Σ_l min d) − collisions ⇒ return ≈ −25·5·mean_min_dist − collisions.
        let predicted = -25.0 * 5.0 * s[1] - s[0];
        assert!(
            (info.episode_return - predicted).abs() < 1e-3,
            "{} vs {predicted}",
            info.episode_return
        );
    }
    assert!(collisions_seen >= 0.0);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// Under `grdc` rules every agent slot's visibility bit equals `visible[i, k]`, unseen
        /// slots are all zero, and the team reward is eq. (1) recomputed from the state.
        #[test]
        fn cn_visibility_and_reward_invariants(
            n in 1usize..7, l in 1usize..6, radius in 0.0f64..1.5, seed in 0u64..1000,
            steps in 1usize..6,
        ) {
            let params = SpreadParams { n_agents: n, n_landmarks: l, vision_radius: radius, ..SpreadParams::cn() };
            let env = Spread::new("cn", params).unwrap();
            let o = env.spec().obs_dim;
            let mut rng = rng::stream(seed, 0, 0);
            let mut st = env.blank_state();
            env.reset(&mut st, &mut rng);
            let mut out = Out::new(&env);
            let mut r = 0.0f32;
            for t in 0..steps {
                let actions: Vec<u32> = (0..n).map(|i| ((seed as usize + i + t) % 5) as u32).collect();
                r = env.step(&mut st, &actions, &mut rng).reward;
            }
            out.observe(&env, &st);
            let pos = &st.world.pos;
            for i in 0..n {
                let row = &out.obs[i * o..(i + 1) * o];
                let mut m = 0;
                for k in 0..n {
                    if k == i {
                        continue;
                    }
                    let slot = &row[4 + 3 * l + 3 * m..4 + 3 * l + 3 * m + 3];
                    prop_assert_eq!(slot[2], out.visible[i * n + k]);
                    if slot[2] == 0.0 {
                        prop_assert_eq!(slot, &[0.0, 0.0, 0.0][..]);
                    }
                    m += 1;
                }
            }
            let d = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            let cover: f64 = (0..l).map(|k| (0..n).map(|i| d(pos[i], pos[n + k])).fold(f64::INFINITY, f64::min)).sum();
            let pairs = (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))).filter(|&(i, j)| d(pos[i], pos[j]) < 0.3).count();
            prop_assert!((f64::from(r) - (-cover - pairs as f64)).abs() < 1e-4);
        }

        /// Contact forces are internal: with no action force, no obstacles and no speed caps the
        /// total momentum of the predators and prey stays zero.
        #[test]
        fn contact_forces_conserve_momentum(seed in 0u64..1000, p in 1usize..6) {
            let params = TagParams {
                n_predators: p,
                n_obstacles: 0,
                prey: PreyControl::Noop,
                agent_range: 0.3,
                // Speed caps would break the symmetry; lift them.
                predator_max_speed: 1e6,
                prey_max_speed: 1e6,
                ..TagParams::pp()
            };
            let env = Tag::new("pp", params).unwrap();
            let mut rng = rng::stream(seed, 0, 0);
            let mut st = env.blank_state();
            env.reset(&mut st, &mut rng);
            for _ in 0..5 {
                env.step(&mut st, &vec![0; p], &mut rng);
            }
            let (sx, sy) = st.world.vel.iter().fold((0.0, 0.0), |(x, y), v| (x + v[0], y + v[1]));
            prop_assert!(sx.abs() < 1e-9 && sy.abs() < 1e-9, "{} {}", sx, sy);
        }
    }
}

/// A reset leaves no distance term of the previous episode behind: per-agent rewards read
/// before the first step of an episode hold only the local (collision) part.
#[test]
fn a_reset_clears_the_distance_term_of_agent_rewards() {
    let env = Spread::new("simple_spread", SpreadParams::mpe2()).unwrap();
    let (mut st, mut rng) = (env.blank_state(), rng::stream(5, rng::domain::ENV, 0));
    env.reset(&mut st, &mut rng);
    env.step(&mut st, &[1, 2, 3], &mut rng);
    let mut stepped = [0.0f32; 3];
    Env::agent_rewards(&env, &st, 0.0, &mut stepped);
    assert!(stepped.iter().all(|&r| r < -0.1), "a distance term after a step: {stepped:?}");
    env.reset(&mut st, &mut rng);
    let mut fresh = [1.0f32; 3];
    Env::agent_rewards(&env, &st, 0.0, &mut fresh);
    assert!(fresh.iter().all(|&r| r > -0.1), "none after the reset: {fresh:?}");
}
