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
