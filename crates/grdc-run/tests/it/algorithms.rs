//! Every algorithm `grdc list` names can be built, has its preset and its documentation page.

use std::path::Path;

use grdc_run::config::{PresetKind, Presets};
use grdc_run::train::{TrainConfig, algorithms, build_policy};

#[test]
fn every_listed_algorithm_builds_from_its_preset_and_is_documented() {
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/algorithms");
    let presets = Presets::embedded();
    for env in ["pp3", "protoss_5_vs_5"] {
        let spec = grdc_envs::make(env, &toml::Table::new(), 1, 0, grdc_envs::rng::domain::ENV)
            .unwrap()
            .spec()
            .clone();
        for (name, _) in algorithms() {
            let (_, text) = presets.find(PresetKind::Algo, name).expect("an algorithm preset");
            let mut cfg: TrainConfig =
                toml::from_str(&text).expect("the preset is a configuration");
            assert_eq!(cfg.algo, name, "configs/algo/{name}.toml sets algo");
            cfg.env = env.into();
            let policy = build_policy(&cfg, &spec).unwrap();
            assert_eq!(policy.name(), name);
            assert_eq!(policy.dims().n_agents, spec.n_agents);
            assert!(docs.join(format!("{name}.md")).is_file(), "docs/algorithms/{name}.md");
        }
    }
    let bad = TrainConfig { algo: "tarmac_x".into(), ..TrainConfig::default() };
    let spec = grdc_envs::make("pp3", &toml::Table::new(), 1, 0, grdc_envs::rng::domain::ENV)
        .unwrap()
        .spec()
        .clone();
    let err = build_policy(&bad, &spec).err().expect("unknown").to_string();
    assert!(err.contains("`tarmac_x`") && err.contains("commnet, ic3net, tarmac"), "{err}");
}

/// A sampled evaluation records the roles of every counted step, as a greedy one does, and
/// the policy records nothing once the evaluation is over.
#[test]
fn role_telemetry_covers_every_step_of_a_sampled_evaluation_and_stops_after() {
    use grdc_run::train::eval::{Actor, run_episodes, run_episodes_observed};
    let presets = Presets::embedded();
    for algo in ["grdc", "rode"] {
        let (_, text) = presets.find(PresetKind::Algo, algo).unwrap();
        let mut cfg: TrainConfig = toml::from_str(&text).unwrap();
        cfg.env = "pp3".into();
        let make = || {
            grdc_envs::make("pp3", &toml::Table::new(), 2, 0, grdc_envs::rng::domain::EVAL_ENV)
                .unwrap()
        };
        let n = make().spec().n_agents;
        let mut policy = build_policy(&cfg, make().spec()).unwrap();
        for greedy in [true, false] {
            let mut steps = 0u32;
            let eps = run_episodes_observed(
                make().as_mut(),
                Actor::Learned { policy: policy.as_mut(), greedy },
                3,
                5,
                &mut |t| {
                    assert_eq!(t.data["roles"].as_array().map(Vec::len), Some(n), "{algo}");
                    steps += 1;
                },
            )
            .unwrap();
            let total: u32 = eps.iter().map(|e| e.length).sum();
            assert_eq!(steps, total, "{algo}, greedy = {greedy}: one record per counted step");
            assert!(policy.step_telemetry(0).is_none(), "{algo}: telemetry is off afterwards");
        }
        let actor = Actor::Learned { policy: policy.as_mut(), greedy: true };
        run_episodes(make().as_mut(), actor, 2, 5).unwrap();
        assert!(
            policy.step_telemetry(0).is_none(),
            "{algo}: an unobserved evaluation records none"
        );
    }
}
