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
