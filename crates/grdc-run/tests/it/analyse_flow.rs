//! `analyse_run` on a synthetic run directory: role telemetry, a checkpoint with a
//! prototype matrix and a replay with roles and actions give the three figures.

use grdc_algos::grdc::{RoleStep, RoleTelemetryWriter};
use grdc_envs::rng;
use grdc_nn::{Tensor, TensorFile};
use grdc_run::analyse::{ActionSource, AnalyseError, analyse_run, read_prototypes};
use grdc_run::replay::{RecordActor, record_episode};

fn synthetic_run(root: &std::path::Path) {
    std::fs::create_dir_all(root.join("eval")).unwrap();
    let mut w = RoleTelemetryWriter::create(root.join("eval/roles.jsonl")).unwrap();
    for step in 0..20u32 {
        let roles: Vec<u32> = (0..5).map(|i| (i + step / 7) % 3).collect();
        let alive: Vec<f32> = (0..5).map(|i| if i == 4 && step > 12 { 0.0 } else { 1.0 }).collect();
        let s = RoleStep::new(&roles, &alive, &[true, true, true, false], |i| {
            vec![((i + 1) % 5) as u32]
        });
        w.write(0, step, 0, &serde_json::to_value(&s).unwrap()).unwrap();
    }
    w.finish().unwrap();
    let ck = root.join("checkpoints/1000");
    std::fs::create_dir_all(&ck).unwrap();
    let data: Vec<f32> = (0..4 * 6).map(|i| ((i * 37 % 11) as f32) * 0.1).collect();
    let file = TensorFile {
        tensors: vec![("prototypes".into(), Tensor::from_vec(&[4usize, 6][..], data))],
        metadata: Default::default(),
    };
    file.save(&ck.join("actor.safetensors")).unwrap();
    let meta = serde_json::json!({"trainer": {"policy": {"prune": {"active": [true, true, true, false]}}}});
    std::fs::write(ck.join("trainer.json"), meta.to_string()).unwrap();
    std::fs::create_dir_all(root.join("replays")).unwrap();
    let mut env =
        grdc_envs::make("protoss_5_vs_5", &toml::Table::new(), 1, 3, rng::domain::EVAL_ENV)
            .unwrap();
    let h = env.scripted_policies()[0];
    let mut ep = record_episode(env.as_mut(), RecordActor::Scripted(h), 0, 3).unwrap();
    let t = ep.frames.len();
    ep.roles = Some((0..t).map(|_| (0..5).map(|i| Some(i % 2)).collect()).collect());
    ep.save(&root.join("replays/ep0.json")).unwrap();
}

#[test]
fn analyse_writes_the_three_figures() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let p = read_prototypes(&dir.path().join("checkpoints/1000")).unwrap().unwrap();
    assert_eq!((p.k, p.d), (4, 6));
    assert_eq!(p.active, vec![true, true, true, false]);
    let out = dir.path().join("analysis");
    let analysis = analyse_run(dir.path(), &out, 8).unwrap();
    assert_eq!(analysis.actions, ActionSource::Replays(1));
    let files = analysis.written;
    let names: Vec<String> =
        files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    for stem in ["roles_heatmap", "prototypes_pca", "role_actions"] {
        for ext in ["svg", "png"] {
            let name = format!("{stem}.{ext}");
            assert!(names.contains(&name), "{name} missing from {names:?}");
            assert!(std::fs::metadata(out.join(&name)).unwrap().len() > 1000, "{name} is tiny");
        }
    }
    let svg = std::fs::read_to_string(out.join("role_actions.svg")).unwrap();
    assert!(svg.contains("role 0") && svg.contains("role 1"), "per-role panels");
}

/// The active set comes from the checkpoint's `trainer.json`: a damaged file is an error
/// naming it, not a figure that draws pruned prototypes as active.
#[test]
fn a_damaged_active_set_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let ck = dir.path().join("checkpoints/1000");
    let meta = ck.join("trainer.json");
    for (text, says) in [
        ("{\"trainer\": {\"polic", "EOF"),
        ("{\"trainer\": {\"policy\": {\"prune\": {\"active\": [true, true]}}}}", "2 flags for 4"),
        ("{\"trainer\": {\"policy\": {\"prune\": {\"active\": [1, 2, 3, 4]}}}}", "active"),
    ] {
        std::fs::write(&meta, text).unwrap();
        let e = read_prototypes(&ck).unwrap_err().to_string();
        assert!(e.contains("trainer.json") && e.contains(says), "{text}: {e}");
    }
    // A policy that records no pruning has every prototype active.
    std::fs::write(&meta, "{\"trainer\": {\"policy\": {}}}").unwrap();
    assert_eq!(read_prototypes(&ck).unwrap().unwrap().active, vec![true; 4]);
}

/// Replays of two envs cannot share one histogram (their actions differ): an error naming
/// both, not counts of one labelled with the other's actions.
#[test]
fn replays_of_two_envs_are_refused_by_the_action_histograms() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let mut env = grdc_envs::make("cn", &toml::Table::new(), 1, 3, rng::domain::EVAL_ENV).unwrap();
    let mut ep = record_episode(env.as_mut(), RecordActor::Scripted("random"), 0, 3).unwrap();
    ep.roles = Some((0..ep.frames.len()).map(|_| (0..5).map(|i| Some(i % 2)).collect()).collect());
    ep.save(&dir.path().join("replays/ep1.json")).unwrap();
    let e = analyse_run(dir.path(), &dir.path().join("analysis"), 8).unwrap_err().to_string();
    assert!(e.contains("episodes of several envs (cn, protoss_5_vs_5)"), "{e}");
    assert!(!dir.path().join("analysis").exists(), "refused before any figure is written");
}

#[test]
fn analyse_of_an_empty_run_names_what_it_looked_for() {
    let dir = tempfile::tempdir().unwrap();
    let e = analyse_run(dir.path(), &dir.path().join("a"), 8).unwrap_err();
    assert!(matches!(e, AnalyseError::NoData(_)));
    assert!(e.to_string().contains("roles.jsonl"), "{e}");
    assert!(!dir.path().join("a").exists(), "refused before the output directory is made");
}

#[test]
fn a_missing_run_or_a_stray_file_in_replays_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("typo");
    let e = analyse_run(&missing, &missing.join("analysis"), 0).unwrap_err();
    assert!(e.to_string().contains("not found"), "{e}");
    assert!(!missing.exists(), "no directory made for a path that is not there");
    synthetic_run(dir.path());
    std::fs::write(dir.path().join("replays/notes.json"), "{\"note\": 1}").unwrap();
    let out = dir.path().join("analysis");
    let e = analyse_run(dir.path(), &out, 0).unwrap_err().to_string();
    assert!(e.contains("notes.json: not an episode"), "{e}");
    assert_eq!(e.matches("notes.json").count(), 1, "the path once: {e}");
    assert!(!out.exists(), "no figure before the error");
}

#[test]
fn the_pca_figure_names_each_axis_share_of_the_active_prototypes_variance() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let out = dir.path().join("analysis");
    analyse_run(dir.path(), &out, 0).unwrap();
    let svg = std::fs::read_to_string(out.join("prototypes_pca.svg")).unwrap();
    assert!(svg.contains("PC1 (") && svg.contains(" %)"), "explained share on the axes");
}

/// One active prototype spans no axis: the figure is fitted on every prototype and says so,
/// rather than drawing them all at the origin of axes without variance.
#[test]
fn one_active_prototype_fits_the_pca_on_all_of_them_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let meta = serde_json::json!({"trainer": {"policy": {"prune": {"active": [false, true, false, false]}}}});
    std::fs::write(dir.path().join("checkpoints/1000/trainer.json"), meta.to_string()).unwrap();
    let out = dir.path().join("analysis");
    analyse_run(dir.path(), &out, 0).unwrap();
    let svg = std::fs::read_to_string(out.join("prototypes_pca.svg")).unwrap();
    assert!(!svg.contains("PC1 (0.0 %)"), "the first axis has variance");
    assert!(svg.contains("fitted on all 4 prototypes (1 active)"), "the title names the fit");
}

/// Prototypes without variance (all equal) get a note instead of a scatter at the origin.
#[test]
fn prototypes_without_variance_get_a_note_instead_of_panels() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let file = TensorFile {
        tensors: vec![("prototypes".into(), Tensor::from_vec(&[4usize, 6][..], vec![0.5; 24]))],
        metadata: Default::default(),
    };
    file.save(&dir.path().join("checkpoints/1000/actor.safetensors")).unwrap();
    let out = dir.path().join("analysis");
    analyse_run(dir.path(), &out, 0).unwrap();
    let svg = std::fs::read_to_string(out.join("prototypes_pca.svg")).unwrap();
    assert!(svg.contains("no projection: the fitted prototypes have no variance"), "the note");
    assert!(!svg.contains("PC1 ("), "no axes");
}

/// Replace line `line` (from 1) of the text file `path` by `edit` of its JSON object.
fn edit_line(path: &std::path::Path, line: usize, edit: impl Fn(&mut serde_json::Value)) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut v: serde_json::Value = serde_json::from_str(&lines[line - 1]).unwrap();
    edit(&mut v);
    lines[line - 1] = v.to_string();
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

/// `analyse_run` of `run` fails, naming `file` and saying `says`, and writes nothing.
fn refused(run: &std::path::Path, file: &std::path::Path, says: &str) {
    let out = run.join("analysis");
    let e = analyse_run(run, &out, 0).unwrap_err().to_string();
    assert!(e.contains(file.to_str().unwrap()), "{says}: the file is named: {e}");
    assert!(e.contains(says), "{says}: {e}");
    assert!(!out.exists(), "{says}: nothing written");
}

/// Every record of the role telemetry is checked, the error naming the file, the true line
/// and the value: a role outside the active set, a record of another agent count, an edge to
/// an agent that is not there, an unknown or a missing key, groups that are not the roles',
/// another active set, steps out of order, an episode on two envs, and a file without
/// records (which the trainer never writes).
#[test]
fn role_telemetry_is_checked_record_by_record() {
    let dir = tempfile::tempdir().unwrap();
    synthetic_run(dir.path());
    let roles = dir.path().join("eval/roles.jsonl");
    let good = std::fs::read_to_string(&roles).unwrap();
    type Edit = fn(&mut serde_json::Value);
    let cases: [(Edit, &str); 11] = [
        (
            |v| v["roles"][2] = 99.into(),
            "line 7: `roles`: agent 2 has role 99, not one of the active prototypes [0, 1, 2]",
        ),
        (|v| v["roles"] = serde_json::json!([1, 2]), "line 7: `roles` has 2 agents, line 1 has 5"),
        (
            |v| v["graph"].as_array_mut().unwrap().push(serde_json::json!([0, 77])),
            "line 7: `graph`: edge [0, 77] of 5 agents",
        ),
        (|v| v["note"] = "hi".into(), "line 7: column"),
        (|v| v["note"] = "hi".into(), "unknown field `note`"),
        (|v| drop(v.as_object_mut().unwrap().remove("groups")), "missing field `groups`"),
        (
            |v| v["groups"][0]["members"] = serde_json::json!([0]),
            "line 7: `groups` [{role 0: [0]}, {role 1: [1, 4]}, {role 2: [2]}] are not the \
             same-role groups of `roles` ([{role 0: [0, 3]}, ",
        ),
        (
            |v| v["active"] = serde_json::json!([0, 1, 2, 3]),
            "line 7: `active` is [0, 1, 2, 3], line 1 has [0, 1, 2]: one evaluation has one \
             active set",
        ),
        (
            |v| v["step"] = 9.into(),
            "line 7: episode 0: step 9 follows step 5 (line 6): an episode's steps run 0, 1, 2",
        ),
        (|v| v["env"] = 1.into(), "line 7: episode 0 is on env 1, line 6 has it on env 0"),
        (|v| v["episode"] = 4.into(), "line 7: episode 4 starts at step 6"),
    ];
    for (edit, says) in cases {
        std::fs::write(&roles, &good).unwrap();
        edit_line(&roles, 7, edit);
        refused(dir.path(), &roles, says);
    }
    // A line that is not JSON is named by its own number, not "line 1" of the parser.
    let mut lines: Vec<&str> = good.lines().collect();
    lines[6] = "{\"episode\": 0, \"step\": \"six\"}";
    std::fs::write(&roles, lines.join("\n")).unwrap();
    refused(dir.path(), &roles, "line 7: column 28: invalid type: string \"six\", expected u32");
    // Blank lines count.
    std::fs::write(&roles, format!("\n\n{}", lines.join("\n"))).unwrap();
    refused(dir.path(), &roles, "line 9: column 28");
    for empty in ["", "\n\n"] {
        std::fs::write(&roles, empty).unwrap();
        refused(dir.path(), &roles, "no records: the trainer writes role telemetry with at least");
    }
    // The file as written analyses.
    std::fs::write(&roles, &good).unwrap();
    analyse_run(dir.path(), &dir.path().join("analysis"), 0).unwrap();
}

/// A run's `config.toml` fixes what its telemetry can hold: the env's agents, the
/// prototypes `K`, the evaluation's envs and episodes (every one recorded) and the env's time
/// limit.
#[test]
fn role_telemetry_is_checked_against_the_run_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path();
    let mut cfg = grdc_run::train::TrainConfig {
        algo: "grdc".into(),
        env: "pp3".into(),
        ..Default::default()
    };
    (cfg.eval.episodes, cfg.eval.num_envs) = (3, 2);
    let config = run.join("config.toml");
    std::fs::write(&config, grdc_run::config::resolved_toml(&cfg).unwrap()).unwrap();
    std::fs::create_dir_all(run.join("eval")).unwrap();
    let roles = run.join("eval/roles.jsonl");
    // Episodes 0 and 1 on envs 0 and 1, then episode 2 on env 0, as an evaluation of three
    // episodes on two envs records them; pp3 has 3 predators and episodes of 25 steps.
    let mut w = RoleTelemetryWriter::create(&roles).unwrap();
    for episode in 0..3u64 {
        for step in 0..25u32 {
            let roles: Vec<u32> = (0..3).map(|i| (i + step + episode as u32) % 4 * 2).collect();
            let s = RoleStep::new(&roles, &[1.0; 3], &[true; 10], |_| vec![]);
            let data = serde_json::to_value(&s).unwrap();
            w.write(episode, step, (episode % 2) as u32, &data).unwrap();
        }
    }
    w.finish().unwrap();
    let good = std::fs::read_to_string(&roles).unwrap();
    analyse_run(run, &run.join("analysis"), 0).unwrap();
    std::fs::remove_dir_all(run.join("analysis")).unwrap();
    let k = format!("(grdc.prototypes of {})", config.display());
    type Edit = fn(&mut serde_json::Value);
    let cases: Vec<(usize, Edit, String)> = vec![
        (
            1,
            |v| v["roles"] = serde_json::json!([0, 2, 4, 6, 0, 2]),
            format!("line 1: `roles` has 6 agents, env `pp3` of {} has 3", config.display()),
        ),
        (
            1,
            |v| {
                v["active"].as_array_mut().unwrap().push(12.into());
                v["roles"][0] = 12.into();
            },
            format!("line 1: `active` holds prototype 12, of K = 10 {k}"),
        ),
        (26, |v| v["env"] = 2.into(), "line 26: `env` 2, of 2 evaluation envs".into()),
        (26, |v| v["episode"] = 3.into(), "line 26: `episode` 3, of eval.episodes = 3".into()),
        (
            26,
            |v| v["env"] = 0.into(),
            "line 26: `episode` 1 is not an episode of env 0 (episode ids are k · 2 + env)".into(),
        ),
        (
            25,
            |v| v["step"] = 25.into(),
            "line 25: `step` 25, past the time limit of env `pp3` (25 steps: 0 to 24)".into(),
        ),
    ];
    for (line, edit, says) in cases {
        std::fs::write(&roles, &good).unwrap();
        edit_line(&roles, line, edit);
        refused(run, &roles, &says);
    }
    // Every episode of the evaluation is recorded.
    let first_two: Vec<&str> = good.lines().take(50).collect();
    std::fs::write(&roles, first_two.join("\n")).unwrap();
    refused(run, &roles, "no records for episodes 2 of the 3 of the final evaluation");
    // A configuration that does not parse is an error naming it, not a check skipped.
    std::fs::write(&roles, &good).unwrap();
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, text.replace("prototypes = 10", "prototypes = \"ten\"")).unwrap();
    let e = analyse_run(run, &run.join("analysis"), 0).unwrap_err().to_string();
    assert!(e.contains(config.to_str().unwrap()) && e.contains("prototypes"), "{e}");
    assert!(!run.join("analysis").exists());
}

/// The telemetry the trainer writes passes every check against its own configuration (GRDC
/// on a particle task, RODE on a SMAC scenario); a configuration that says fewer prototypes
/// than the telemetry holds is refused.
/// A 40-step run of preset `algo` on `env` under `root`; its run directory.
fn tiny_run(root: &std::path::Path, algo: &str, env: &str) -> std::path::PathBuf {
    use grdc_run::config::{PresetKind, Presets};
    use grdc_run::train::{TrainConfig, TrainOptions, train};
    let (_, text) = Presets::embedded().find(PresetKind::Algo, algo).unwrap();
    let mut cfg: TrainConfig = toml::from_str(&text).unwrap();
    cfg.env = env.into();
    cfg.total_steps = 40;
    cfg.threads = 1;
    (cfg.ppo.num_envs, cfg.ppo.rollout_len, cfg.ppo.chunk_len) = (4, 10, 5);
    (cfg.ppo.epochs, cfg.ppo.minibatches) = (1, 1);
    (cfg.eval.episodes, cfg.eval.num_envs, cfg.eval.interval) = (3, 2, 0);
    let opts = TrainOptions {
        out_root: root.to_path_buf(),
        progress: grdc_run::progress::ProgressMode::Quiet,
        ..Default::default()
    };
    let text = grdc_run::config::resolved_toml(&cfg).unwrap();
    train(&cfg, &text, &opts).unwrap().run_dir
}

/// The prototypes of a checkpoint another run wrote (copied into a MAPPO run) are refused,
/// as `grdc eval` refuses them, not drawn as that run's roles.
#[test]
fn the_prototypes_of_another_runs_checkpoint_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let grdc = tiny_run(dir.path(), "grdc", "pp3");
    let mappo = tiny_run(dir.path(), "mappo", "pp3");
    std::fs::remove_dir_all(mappo.join("checkpoints")).unwrap();
    let copy = std::process::Command::new("cp")
        .arg("-r")
        .arg(grdc.join("checkpoints"))
        .arg(mappo.join("checkpoints"))
        .status()
        .unwrap();
    assert!(copy.success());
    let e = analyse_run(&mappo, &mappo.join("analysis"), 0).unwrap_err().to_string();
    assert!(e.contains("algo `grdc`, but the run's configuration trains `mappo`"), "{e}");
    assert!(!mappo.join("analysis").exists());
}

#[test]
fn the_telemetry_of_trained_runs_analyses_against_their_configuration() {
    let dir = tempfile::tempdir().unwrap();
    for (algo, env) in [("grdc", "pp3"), ("rode", "protoss_5_vs_5")] {
        let run = tiny_run(dir.path(), algo, env);
        assert!(run.join("eval/roles.jsonl").is_file(), "{algo}");
        let analysis = analyse_run(&run, &run.join("analysis"), 0).unwrap();
        let heatmap = run.join("analysis/roles_heatmap.svg");
        assert!(analysis.written.contains(&heatmap), "{algo}");
        if algo == "grdc" {
            std::fs::remove_dir_all(run.join("analysis")).unwrap();
            let config = run.join("config.toml");
            let text = std::fs::read_to_string(&config).unwrap();
            std::fs::write(&config, text.replace("prototypes = 10", "prototypes = 2")).unwrap();
            refused(
                &run,
                &run.join("eval/roles.jsonl"),
                "line 1: `active` holds prototype 2, of K = 2",
            );
        }
    }
}
