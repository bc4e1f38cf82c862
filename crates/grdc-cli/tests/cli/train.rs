//! `grdc train` / `eval` / `list` / `bench` end to end: tiny runs of every preset,
//! bit-exact resume, thread-count independence, configuration errors.

use std::path::Path;
use std::process::{Command, Output};

fn grdc_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grdc")).current_dir(dir).args(args).output().expect("run grdc")
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "grdc failed ({:?})\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Tiny-run overrides: 4 envs × 10 steps, 2 epochs, 2 evaluation episodes.
const TINY: &[&str] = &[
    "-q",
    "--set",
    "ppo.num_envs=4",
    "--set",
    "ppo.rollout_len=10",
    "--set",
    "ppo.epochs=2",
    "--set",
    "ppo.minibatches=1",
    "--set",
    "ppo.chunk_len=5",
    "--set",
    "eval.episodes=2",
    "--set",
    "eval.num_envs=2",
    "--set",
    "eval.interval=80",
    "--set",
    "checkpoint.interval=40",
];

fn tiny(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train"];
    args.extend_from_slice(TINY);
    args.extend_from_slice(extra);
    grdc_in(dir, &args)
}

/// Metrics rows without the timing columns.
fn rows(path: &Path) -> Vec<serde_json::Map<String, serde_json::Value>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let mut m: serde_json::Map<String, serde_json::Value> =
                serde_json::from_str(l).unwrap();
            m.remove("wall_s");
            m.remove("sps");
            m
        })
        .collect()
}

/// The presets other than GRDC's, each with the task its tiny run trains on.
const PRESETS_AND_TASKS: &[(&str, &str)] = &[
    ("mappo", "pp"),
    ("mappo", "cn"),
    ("onpolicy_mpe", "cn3"),
    ("jaxmarl_mpe", "simple_spread"),
    ("onpolicy_smac", "protoss_5_vs_5"),
    ("commnet", "pp"),
    ("tarmac", "protoss_5_vs_5"),
    ("tarmac_gate", "pp3"),
    ("dgn", "cn"),
    ("dgn_r", "pp3"),
    ("masia", "protoss_5_vs_5"),
    ("tgcnet", "protoss_5_vs_5"),
    ("t2mac", "protoss_5_vs_5"),
    ("rode", "cn"),
    ("srmarl", "pp3"),
    ("ic3net", "protoss_5_vs_5"),
    ("g2anet", "protoss_5_vs_5"),
    ("roma", "protoss_5_vs_5"),
];

/// GRDC and its ablations, trained on `pp3`.
const GRDC_PRESETS: &[&str] = &[
    "grdc",
    "grdc_no_graph",
    "grdc_no_comm",
    "grdc_no_entropy",
    "grdc_no_decorrelation",
    "grdc_no_pruning",
    "grdc_no_regularisers",
    "grdc_gae",
];

/// The names of the algorithm presets shipped in `configs/algo/`, sorted.
fn shipped_algo_presets() -> Vec<String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/algo");
    let mut shipped: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    shipped.sort();
    shipped
}

/// Every file of `configs/algo/` is a preset that one of the tiny runs above trains.
#[test]
fn every_shipped_algo_preset_has_a_tiny_run() {
    let shipped = shipped_algo_presets();
    assert!(shipped.len() >= GRDC_PRESETS.len(), "{shipped:?}");
    let trained = |name: &str| {
        GRDC_PRESETS.contains(&name) || PRESETS_AND_TASKS.iter().any(|&(a, _)| a == name)
    };
    let missing: Vec<&String> = shipped.iter().filter(|n| !trained(n)).collect();
    assert!(missing.is_empty(), "presets without a tiny training run: {missing:?}");
}

#[test]
fn every_preset_trains_a_few_iterations() {
    let tmp = tempfile::tempdir().unwrap();
    for &(algo, env) in PRESETS_AND_TASKS {
        let out = tmp.path().join(algo);
        let o = tiny(
            tmp.path(),
            &[
                "--algo",
                algo,
                "--env",
                env,
                "--steps",
                "80",
                "--set",
                "ppo.shards=2",
                "--out",
                out.to_str().unwrap(),
            ],
        );
        ok(&o);
        let run = out.join(format!("{env}_{algo}")).join("0");
        let r = rows(&run.join("metrics.jsonl"));
        assert_eq!(r.len(), 2, "{algo}/{env}: 2 iterations of 40 steps");
        assert!(r[1]["loss/value"].as_f64().unwrap().is_finite());
        assert!(run.join("eval/final.json").is_file());
        assert!(run.join("checkpoints/80/actor_optim.safetensors").is_file());
    }
}

#[test]
fn rode_and_srmarl_form_their_roles_on_a_combat_task_and_stop_training_the_model() {
    // RODE's k-means makes at most 5 roles, SR-MARL's communities at most one per action.
    for (algo, most) in [("rode", 5.0), ("srmarl", 11.0)] {
        rode_forms_its_roles(algo, most);
    }
}

fn rode_forms_its_roles(algo: &str, most: f64) {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join(algo);
    let args = ["--algo", algo, "--env", "protoss_5_vs_5", "--steps", "120"];
    let mut all = args.to_vec();
    all.extend(["--set", "rode.role_update_start=39", "--out", out.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &all));
    let run = out.join(format!("protoss_5_vs_5_{algo}/0"));
    let r = rows(&run.join("metrics.jsonl"));
    assert_eq!(r.len(), 3);
    assert!(r[0]["rode/encoder_loss"].as_f64().unwrap() > 0.0, "{algo}: the model trains first");
    assert_eq!(r[1]["rode/encoder_loss"].as_f64(), Some(0.0), "{algo}: then it is frozen");
    let roles = r[2]["rode/roles"].as_f64().unwrap();
    assert!((3.0..=most).contains(&roles), "{algo}: {roles} roles");
    // The role-level critic trains and the role term of the actor loss is logged.
    for row in &r {
        let v = row["macro/value_loss"].as_f64().unwrap();
        assert!(v.is_finite() && v > 0.0, "{algo}: macro/value_loss {v}");
        assert!(row["macro/policy_loss"].as_f64().unwrap().is_finite());
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("checkpoints/120/trainer.json")).unwrap())
            .unwrap();
    let state = &meta["trainer"]["policy"];
    assert_eq!(state["formed"], true);
    for space in state["spaces"].as_array().unwrap() {
        assert_eq!(space[0], true, "{algo}: SMAC's rules give every role the no-op");
    }
    // The final evaluation records the roles in GRDC's telemetry format.
    let telemetry = std::fs::read_to_string(run.join("eval/roles.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(telemetry.lines().next().unwrap()).unwrap();
    assert_eq!(first["roles"].as_array().unwrap().len(), 5);
    // A greedy evaluation of the checkpoint reads the roles back.
    ok(&grdc_in(tmp.path(), &["eval", run.to_str().unwrap(), "--episodes", "2"]));
}

#[test]
fn td_target_critic_trains() {
    let tmp = tempfile::tempdir().unwrap();
    let o = tiny(
        tmp.path(),
        &[
            "--algo",
            "mappo",
            "--env",
            "cn3",
            "--steps",
            "80",
            "--set",
            "ppo.critic_target=\"td_target\"",
            "--set",
            "ppo.target_interval=1",
        ],
    );
    ok(&o);
    assert!(tmp.path().join("runs/cn3_mappo/0/checkpoints/80/target_critic.safetensors").is_file());
}

#[test]
fn resume_equals_an_uninterrupted_run_bit_for_bit() {
    // MASIA's momentum copy is not saved: it is rebuilt from the restored parameters;
    // TGCNet's graph noise is keyed by the update count of the checkpoint.
    // RODE forms its roles after the first update: the checkpoint at 80 carries them.
    for algo in ["mappo", "tarmac", "ic3net", "masia", "tgcnet", "t2mac", "g2anet", "roma"] {
        resume_equals_an_uninterrupted_run(algo, &[]);
    }
    resume_equals_an_uninterrupted_run("rode", &["--set", "rode.role_update_start=39"]);
    let step = ["--set", "rode.role_update_start=39", "--set", "rode.role_critic=\"step\""];
    resume_equals_an_uninterrupted_run("rode", &step);
    resume_equals_an_uninterrupted_run("tarmac", &["--set", "comm.gate=true"]);
    let coarsened = ["--set", "tgcnet.critic=\"coarsened_state\""];
    resume_equals_an_uninterrupted_run("tgcnet", &coarsened);
}

fn resume_equals_an_uninterrupted_run(algo: &str, extra: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let mut common =
        vec!["--env", "cn3", "--algo", algo, "--steps", "160", "--set", "checkpoint.keep_last=10"];
    common.extend_from_slice(extra);
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--out", a.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &args));
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--out", b.to_str().unwrap(), "--stop-at", "80"]);
    ok(&tiny(tmp.path(), &args));
    let run_b = b.join(format!("cn3_{algo}/0"));
    assert_eq!(rows(&run_b.join("metrics.jsonl")).len(), 2);
    assert!(!run_b.join("eval/final.json").exists(), "a stopped run is not complete");
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_b.to_str().unwrap()]));
    let run_a = a.join(format!("cn3_{algo}/0"));
    assert_eq!(rows(&run_a.join("metrics.jsonl")), rows(&run_b.join("metrics.jsonl")));
    for f in ["actor.safetensors", "critic.safetensors", "buffer.safetensors", "env.bin"] {
        let pa = std::fs::read(run_a.join("checkpoints/160").join(f)).unwrap();
        let pb = std::fs::read(run_b.join("checkpoints/160").join(f)).unwrap();
        assert!(pa == pb, "{algo}: {f} differs after resume");
    }
    let ea: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_a.join("eval/final.json")).unwrap()).unwrap();
    let eb: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_b.join("eval/final.json")).unwrap()).unwrap();
    assert_eq!(ea, eb);
    // The absolute metric: the best checkpoint re-evaluated on 10× the episodes.
    let read = |run: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(run.join("eval/absolute.json")).unwrap()).unwrap()
    };
    let (aa, ab) = (read(&run_a), read(&run_b));
    assert_eq!(aa, ab);
    let best: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_a.join("checkpoints/best.json")).unwrap())
            .unwrap();
    let best_step = best["env_step"].as_u64().unwrap();
    assert!(run_a.join(format!("checkpoints/{best_step}/trainer.json")).is_file());
    assert_eq!(aa["episodes"].as_u64(), Some(20), "10 × eval.episodes = 2");
}

#[test]
fn the_absolute_metric_does_not_replay_the_episodes_that_picked_its_checkpoint() {
    // One evaluation, at the end: the best checkpoint is the final one, so on the periodic
    // evaluation's envs the absolute metric would replay the final evaluation's episodes.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let args = ["--env", "cn3", "--steps", "80", "--set", "eval.interval=1000000"];
    let mut args: Vec<&str> = args.to_vec();
    args.extend(["--out", out.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &args));
    let run = out.join("cn3_mappo/0");
    let returns = |name: &str| -> Vec<f64> {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("eval").join(name)).unwrap()).unwrap();
        let eps = v["per_episode"].as_array().unwrap();
        eps.iter().map(|e| e["episode_return"].as_f64().unwrap()).collect()
    };
    let (fin, abs) = (returns("final.json"), returns("absolute.json"));
    assert_eq!((fin.len(), abs.len()), (2, 20));
    assert!(fin.iter().all(|r| !abs.contains(r)), "{fin:?} replayed in {abs:?}");
}

#[test]
fn a_completed_run_resumed_writes_its_end_of_run_evaluations_again() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let mut args = vec!["--env", "cn3", "--algo", "grdc", "--steps", "80"];
    args.extend(["--out", out.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &args));
    let run = out.join("cn3_grdc/0");
    let files = ["final.json", "absolute.json", "roles.jsonl"];
    let read = |f: &str| std::fs::read(run.join("eval").join(f)).unwrap();
    let before: Vec<Vec<u8>> = files.iter().map(|f| read(f)).collect();
    // At its budget the resume is refused, and the evaluations stay.
    let refused = grdc_in(tmp.path(), &["train", "-q", "--resume", run.to_str().unwrap()]);
    assert!(!refused.status.success());
    let again: Vec<Vec<u8>> = files.iter().map(|f| read(f)).collect();
    assert!(before == again, "a refused resume changed the evaluations");
    // With a larger budget: the evaluations of the new end.
    let resume = ["train", "-q", "--resume", run.to_str().unwrap(), "--steps", "120"];
    ok(&grdc_in(tmp.path(), &resume));
    let v: serde_json::Value = serde_json::from_slice(&read("final.json")).unwrap();
    assert_eq!(v["env_step"].as_u64(), Some(120));
    assert!(files.iter().all(|f| run.join("eval").join(f).is_file()));
}

/// `run.json` of `run` rewritten to say `running`, as a kill during the run's final
/// evaluations leaves it (its last checkpoint written, its end-of-run files perhaps too).
fn as_killed_during_its_end(run: &Path) {
    let path = run.join("run.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    m["status"] = "running".into();
    std::fs::write(&path, m.to_string()).unwrap();
}

/// A budget that is not a whole number of iterations (70 at 40 an iteration ends at 80):
/// killed during its final evaluations, the run resumes with its own budget and completes;
/// resumed to a larger budget, it drops the end-of-run files of the end that was cut short.
#[test]
fn a_run_killed_during_its_final_evaluations_resumes_with_its_own_budget() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--env", "cn3", "--steps", "70"]));
    let run = tmp.path().join("runs/cn3_mappo/0");
    let final_json = run.join("eval/final.json");
    let before = std::fs::read(&final_json).unwrap();
    as_killed_during_its_end(&run);
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run.to_str().unwrap()]));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("run.json")).unwrap()).unwrap();
    assert_eq!((m["status"].as_str(), m["total_steps"].as_u64()), (Some("completed"), Some(70)));
    assert_eq!(std::fs::read(&final_json).unwrap(), before, "the same end, evaluated again");
    as_killed_during_its_end(&run);
    let resume = ["train", "-q", "--resume", run.to_str().unwrap(), "--steps", "160"];
    let mut stopped = resume.to_vec();
    stopped.extend(["--stop-at", "120"]);
    ok(&grdc_in(tmp.path(), &stopped));
    assert!(!final_json.exists(), "the final evaluation of step 80 would score a run of 160");
    let o = grdc_in(tmp.path(), &["report", "runs", "--out", "report"]);
    let table = std::fs::read_to_string(tmp.path().join("report/table.csv")).unwrap_or_default();
    assert!(
        table.contains("\nmappo,cn3,mpe,mean_step_reward,0,1,,,,"),
        "an unfinished run is not scored: {table}\n{o:?}"
    );
}

/// The checkpoint a stop writes (`--stop-at`, a signal) goes once the resumed run writes
/// its next one, and it never retires one that the uninterrupted run keeps: both runs end
/// with the same checkpoints.
#[test]
fn a_resumed_run_keeps_the_checkpoints_of_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let steps = |run: &Path| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.bytes().all(|b| b.is_ascii_digit()))
            .collect();
        v.sort_by_key(|n| n.parse::<u64>().unwrap());
        v
    };
    for keep in ["1", "3"] {
        let cell = |seed: &str, more: &[&str]| {
            let keep_last = format!("checkpoint.keep_last={keep}");
            let mut args = vec!["--env", "cn3", "--steps", "200", "--seed", seed];
            args.extend(["--set", "checkpoint.interval=80", "--set", &keep_last]);
            args.extend(["--set", "eval.interval=1000", "--set", "method=keep"]);
            args.extend_from_slice(more);
            ok(&tiny(tmp.path(), &args));
        };
        cell("0", &[]);
        cell("1", &["--stop-at", "120"]);
        let (whole, parts) =
            (tmp.path().join("runs/cn3_keep/0"), tmp.path().join("runs/cn3_keep/1"));
        let stopped = steps(&parts);
        assert!(stopped.contains(&"120".to_string()), "keep_last {keep}: {stopped:?}");
        ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", parts.to_str().unwrap()]));
        assert_eq!(steps(&parts), steps(&whole), "keep_last {keep}");
        std::fs::remove_dir_all(tmp.path().join("runs/cn3_keep")).unwrap();
    }
}

/// A checkpoint resumes only the run that wrote it: another seed's checkpoint copied in, or
/// a `config.toml` edited after the checkpoint, is refused naming what differs.
#[test]
fn a_resume_refuses_a_checkpoint_of_another_seed_or_configuration() {
    let tmp = tempfile::tempdir().unwrap();
    for seed in ["0", "1"] {
        ok(&tiny(
            tmp.path(),
            &["--env", "cn3", "--steps", "80", "--stop-at", "40", "--seed", seed],
        ));
    }
    let (run0, run1) = (tmp.path().join("runs/cn3_mappo/0"), tmp.path().join("runs/cn3_mappo/1"));
    let resume =
        |run: &Path| grdc_in(tmp.path(), &["train", "-q", "--resume", run.to_str().unwrap()]);
    let refused = |o: Output, says: &str| {
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{err}");
    };
    let config = std::fs::read_to_string(run1.join("config.toml")).unwrap();
    std::fs::write(run1.join("config.toml"), config.replacen("lr = 0.0007\n", "lr = 0.001\n", 1))
        .unwrap();
    refused(
        resume(&run1),
        "trained under another configuration than the run's config.toml (ppo.lr: 0.0007 → 0.001)",
    );
    std::fs::write(run1.join("config.toml"), config).unwrap();
    let ck = |run: &Path| run.join("checkpoints/40");
    std::fs::remove_dir_all(ck(&run0)).unwrap();
    let copied = Command::new("cp").arg("-r").arg(ck(&run1)).arg(ck(&run0)).status().unwrap();
    assert!(copied.success());
    refused(resume(&run0), "seed 1, but the run's configuration trains seed 0");
    ok(&resume(&run1));
}

#[test]
fn a_run_stopped_before_its_first_checkpoint_starts_over_when_resumed() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let common = ["--env", "cn3", "--steps", "160"];
    let with_out = |out: &Path, extra: &[&'static str]| {
        let mut args: Vec<&str> = common.to_vec();
        args.extend(extra);
        args.extend(["--out", out.to_str().unwrap()]);
        tiny(tmp.path(), &args)
    };
    ok(&with_out(&a, &[]));
    let run_a = a.join("cn3_mappo/0");
    let run_b = b.join("cn3_mappo/0");
    // A first attempt that logged rows and then lost what a kill before the first checkpoint
    // would not have written: its checkpoints.
    let first_attempt = || {
        let _ = std::fs::remove_dir_all(&b);
        ok(&with_out(&b, &["--stop-at", "80"]));
        for entry in std::fs::read_dir(run_b.join("checkpoints")).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() { std::fs::remove_dir_all(p) } else { std::fs::remove_file(p) }.unwrap();
        }
    };
    for lose_config in [false, true] {
        // Without checkpoints (and, earlier still, without config.toml).
        first_attempt();
        if lose_config {
            std::fs::remove_file(run_b.join("config.toml")).unwrap();
        }
        assert_eq!(rows(&run_b.join("metrics.jsonl")).len(), 2, "the first attempt's rows");
        if lose_config {
            // `--resume DIR` cannot know the configuration; it points to the command that can.
            let o = grdc_in(tmp.path(), &["train", "-q", "--resume", run_b.to_str().unwrap()]);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{err}");
            assert!(err.contains("it has no config.toml") && err.contains("--resume-if-exists"));
        }
        ok(&with_out(&b, &["--resume-if-exists"]));
        let context = format!("config.toml lost: {lose_config}");
        assert_eq!(
            rows(&run_a.join("metrics.jsonl")),
            rows(&run_b.join("metrics.jsonl")),
            "{context}"
        );
        let fin = |run: &Path| std::fs::read(run.join("eval/final.json")).unwrap();
        assert!(fin(&run_a) == fin(&run_b), "{context}");
        assert!(run_b.join("config.toml").is_file(), "{context}");
    }
    // A restart with another budget records it in run.json as in config.toml.
    first_attempt();
    let out = b.to_str().unwrap();
    ok(&tiny(tmp.path(), &["--env", "cn3", "--steps", "120", "--resume-if-exists", "--out", out]));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_b.join("run.json")).unwrap()).unwrap();
    assert_eq!(manifest["total_steps"], 120, "{manifest}");
    assert_eq!(manifest["env_step"], 120, "{manifest}");
    let config = std::fs::read_to_string(run_b.join("config.toml")).unwrap();
    assert!(config.contains("total_steps = 120"), "{config}");
}

#[test]
fn commands_that_would_file_runs_elsewhere_or_train_another_grid_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = tmp.path().join("s.toml");
    std::fs::write(&sweep, "[sweep]\nalgos = [\"mappo\"]\nenvs = [\"pp3\"]\nseeds = \"0..1\"\n")
        .unwrap();
    let fails = |args: &[&str], says: &[&str]| {
        let out = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(says.iter().all(|s| err.contains(s)), "{args:?}: {err}");
    };
    let file = sweep.to_str().unwrap();
    // Part of the flags that name one run of the grid.
    fails(&["train", "-c", file, "--algo", "mappo"], &["[sweep]", "--env, --seed missing"]);
    // A grid's cells are filed by the sweep itself.
    fails(&["train", "-c", file, "--set", "method=\"x\""], &["--set method", "must not set"]);
    // A name that leaves the output root.
    let escape = ["train", "--env", "pp3", "--set", "experiment=\"../up\"", "--steps", "50"];
    fails(&escape, &["experiment", "one directory"]);
    assert!(!tmp.path().join("up").exists());
    // A blank or padded name, which a shell or a table would not show as it is.
    for name in ["\" \"", "\" pp\"", "\"pp\\t\""] {
        let set = format!("experiment={name}");
        let padded = ["train", "--env", "pp3", "--set", &set, "--steps", "50"];
        fails(&padded, &["experiment", "must be a plain name"]);
        let set = format!("method={name}");
        let padded = ["train", "--env", "pp3", "--set", &set, "--steps", "50"];
        fails(&padded, &["method", "must be a plain name"]);
    }
    assert!(!tmp.path().join("runs").exists());
}

#[test]
fn seeds_keep_the_thread_count_the_command_sets() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let mut args = vec!["--env", "cn3", "--steps", "40", "--seeds", "0..1", "--set", "threads=2"];
    args.extend(["--out", out.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &args));
    for seed in 0..2 {
        let config = std::fs::read_to_string(out.join(format!("cn3_mappo/{seed}/config.toml")));
        assert!(config.unwrap().contains("threads = 2"), "seed {seed}");
    }
}

/// `checkpoints/best.json` is rewritten after the checkpoint it names is published, so a
/// crash in between leaves it behind; a resume takes the best checkpoint from the checkpoint
/// it continues from (also when none had been evaluated yet), and its absolute metric stays
/// the uninterrupted run's.
#[test]
fn a_resume_takes_the_best_checkpoint_from_the_checkpoint_not_from_best_json() {
    let tmp = tempfile::tempdir().unwrap();
    let read = |path: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    };
    let train = |out: &str, eval_interval: &str, more: &[&str]| -> std::path::PathBuf {
        let out = tmp.path().join(out);
        let mut args = vec!["--env", "cn3", "--algo", "mappo", "--steps", "160"];
        args.extend(["--set", "checkpoint.keep_last=10", "--set"]);
        let interval = format!("eval.interval={eval_interval}");
        args.extend([interval.as_str(), "--out", out.to_str().unwrap()]);
        args.extend_from_slice(more);
        ok(&tiny(tmp.path(), &args));
        out.join("cn3_mappo/0")
    };
    // Stopped after a new best (evaluations every 40 steps), and before any evaluation.
    for (eval_interval, stop) in [("40", "80"), ("80", "40")] {
        let run_a = train(&format!("a{eval_interval}"), eval_interval, &[]);
        let run_b = train(&format!("b{eval_interval}"), eval_interval, &["--stop-at", stop]);
        let best_a = read(&run_a.join("checkpoints/best.json"));
        // A marker the run never wrote: a checkpoint other than the true best, with a score
        // no evaluation reaches, so a resume that trusted it would end on that checkpoint.
        let other = if best_a["env_step"].as_u64() == Some(40) { 80 } else { 40 };
        let stale = serde_json::json!({ "env_step": other, "score": 1e9 });
        std::fs::write(run_b.join("checkpoints/best.json"), stale.to_string()).unwrap();
        let context = format!("eval.interval={eval_interval}, stopped at {stop}");
        // A resume refused for lost metric rows changes no file, `best.json` included.
        let jsonl = run_b.join("metrics.jsonl");
        let whole = std::fs::read_to_string(&jsonl).unwrap();
        // The checkpoint's row, the last, cut short.
        let last = whole.trim_end().rfind('\n').map_or(0, |i| i + 1);
        std::fs::write(&jsonl, &whole[..last + 10]).unwrap();
        let o = grdc_in(tmp.path(), &["train", "-q", "--resume", run_b.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{context}: {}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(read(&run_b.join("checkpoints/best.json")), stale, "{context}");
        std::fs::write(&jsonl, &whole).unwrap();
        ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_b.to_str().unwrap()]));
        assert_eq!(read(&run_b.join("checkpoints/best.json")), best_a, "{context}");
        let absolute = |run: &Path| read(&run.join("eval/absolute.json"));
        assert_eq!(absolute(&run_a), absolute(&run_b), "{context}");
    }
    // A checkpoint of an older build has no marker: the resume falls back to `best.json`.
    let run_c = train("c", "40", &["--stop-at", "80"]);
    let meta_path = run_c.join("checkpoints/80/trainer.json");
    let mut meta = read(&meta_path);
    assert!(meta.as_object_mut().unwrap().remove("best").is_some());
    assert!(meta.as_object_mut().unwrap().remove("checksums").is_some());
    std::fs::write(&meta_path, meta.to_string()).unwrap();
    std::fs::remove_file(run_c.join("checkpoints/80/checksums.json")).unwrap();
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_c.to_str().unwrap()]));
    let run_a = tmp.path().join("a40/cn3_mappo/0");
    assert_eq!(read(&run_a.join("eval/absolute.json")), read(&run_c.join("eval/absolute.json")));
    // A best checkpoint deleted by hand is named when the resume starts, not after training.
    let run_d = train("d", "40", &["--stop-at", "120"]);
    let best_d = read(&run_d.join("checkpoints/best.json"))["env_step"].as_u64().unwrap();
    assert!(best_d < 120, "the test needs a best checkpoint before the newest");
    let gone = run_d.join(format!("checkpoints/{best_d}"));
    std::fs::remove_dir_all(&gone).unwrap();
    let o = grdc_in(tmp.path(), &["train", "-q", "--resume", run_d.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(gone.to_str().unwrap()) && err.contains("is missing"), "{err}");
    let rows = std::fs::read_to_string(run_d.join("metrics.jsonl")).unwrap();
    assert_eq!(rows.lines().count(), 3, "nothing was trained");
    // So is a best checkpoint with a damaged file: the absolute metric at the end loads it.
    let run_e = train("e", "40", &["--stop-at", "120"]);
    let best_e = read(&run_e.join("checkpoints/best.json"))["env_step"].as_u64().unwrap();
    assert!(best_e < 120, "the test needs a best checkpoint before the newest");
    let damaged = run_e.join(format!("checkpoints/{best_e}/critic.safetensors"));
    std::fs::write(&damaged, b"not a tensor file").unwrap();
    let o = grdc_in(tmp.path(), &["train", "-q", "--resume", run_e.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(damaged.to_str().unwrap()), "{err}");
    let rows = std::fs::read_to_string(run_e.join("metrics.jsonl")).unwrap();
    assert_eq!(rows.lines().count(), 3, "nothing was trained");
}

#[test]
fn a_damaged_checkpoint_file_is_named_once_by_eval_and_resume() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--algo", "mappo", "--env", "cn3", "--steps", "80", "--stop-at", "40"]));
    let run = tmp.path().join("runs/cn3_mappo/0");
    let ckpt = run.join("checkpoints/40");
    let run_s = run.to_str().unwrap();
    // A file cut short, and one byte flipped in the middle of a file (inside a tensor's
    // data, where the safetensors format itself cannot tell), are refused by the checksums.
    type Damage = fn(&[u8]) -> Vec<u8>;
    let cut: Damage = |whole| whole[..whole.len().min(12)].to_vec();
    let flipped: Damage = |whole| {
        let mut b = whole.to_vec();
        b[whole.len() * 3 / 4] ^= 1;
        b
    };
    let damages = [("cut", cut), ("flipped", flipped)];
    for ((damage, damaged), file) in damages.iter().flat_map(|d| {
        ["actor.safetensors", "env.bin", "buffer.safetensors", "trainer.json"].map(|f| (d, f))
    }) {
        let says = "damaged: its content has";
        let path = ckpt.join(file);
        let whole = std::fs::read(&path).unwrap();
        std::fs::write(&path, damaged(&whole)).unwrap();
        let commands: &[&[&str]] = if file == "actor.safetensors" || file == "trainer.json" {
            &[
                &["eval", run_s],
                &["replay", run_s, "--policy", "checkpoint"],
                &["train", "--resume", run_s],
            ]
        } else {
            &[&["train", "--resume", run_s]]
        };
        for args in commands {
            let o = grdc_in(tmp.path(), args);
            let err = String::from_utf8_lossy(&o.stderr);
            let what = format!("{damage} {file} {args:?}: {err}");
            assert_eq!(o.status.code(), Some(2), "{what}");
            assert!(err.contains(path.to_str().unwrap()), "{what}");
            assert_eq!(err.matches(says).count(), 1, "{what}");
        }
        std::fs::write(&path, &whole).unwrap();
    }
    // A `checksums.json` deleted from a checkpoint whose `trainer.json` says it was written
    // with one is refused by every command that loads the checkpoint, analyse included.
    let sums = ckpt.join("checksums.json");
    let whole = std::fs::read(&sums).unwrap();
    std::fs::remove_file(&sums).unwrap();
    let commands: [&[&str]; 4] = [
        &["eval", run_s],
        &["replay", run_s, "--policy", "checkpoint"],
        &["train", "--resume", run_s],
        &["analyse", run_s],
    ];
    for args in commands {
        let o = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(sums.to_str().unwrap()), "{args:?}: {err}");
        assert!(
            err.contains("missing: the checkpoint was written with checksums"),
            "{args:?}: {err}"
        );
    }
    std::fs::write(&sums, &whole).unwrap();
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_s]));
}

/// A resume that cannot load what it continues from leaves the run directory as it was: a
/// completed run keeps its status, budget, configuration and end-of-run evaluations. A
/// checkpoint's `trainer.json` must belong to the run and to its directory's step.
#[test]
fn a_failed_resume_leaves_a_completed_run_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--algo", "mappo", "--env", "cn3", "--steps", "80"]));
    let run = tmp.path().join("runs/cn3_mappo/0");
    let run_s = run.to_str().unwrap();
    let files = ["run.json", "config.toml", "eval/final.json", "eval/absolute.json"];
    let snapshot =
        || -> Vec<Vec<u8>> { files.iter().map(|f| std::fs::read(run.join(f)).unwrap()).collect() };
    let before = snapshot();
    let ckpt = run.join("checkpoints/80");
    let resume = ["train", "-q", "--resume", run_s, "--steps", "160"];
    let fails = |says: &str| {
        let o = grdc_in(tmp.path(), &resume);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{says}: {err}");
        assert!(snapshot() == before, "{says}: the failed resume changed the run");
    };
    let actor = ckpt.join("actor.safetensors");
    let whole = std::fs::read(&actor).unwrap();
    std::fs::write(&actor, &whole[..12]).unwrap();
    fails("actor.safetensors: damaged");
    std::fs::write(&actor, &whole).unwrap();
    // The checks behind the checksums, on the checkpoint as an older build wrote it (no
    // checksums), which the edits below would otherwise fail first.
    let meta_path = ckpt.join("trainer.json");
    let meta = std::fs::read_to_string(&meta_path).unwrap();
    assert!(meta.contains(",\"checksums\":true,"), "{meta}");
    std::fs::write(&meta_path, meta.replace(",\"checksums\":true,", ",")).unwrap();
    std::fs::remove_file(ckpt.join("checksums.json")).unwrap();
    // A parameter with a NaN (a run that diverged, a hand-edited file).
    let mut file = grdc_nn::TensorFile::load(&actor).unwrap();
    file.tensors[0].1.data_mut()[0] = f32::NAN;
    file.save(&actor).unwrap();
    fails("holds non-finite values");
    o_refused_eval(tmp.path(), run_s, "holds non-finite values");
    std::fs::write(&actor, &whole).unwrap();
    // The same in optimiser moments and the rollout buffer: refused at the start, naming
    // the file, not when the resumed update diverges.
    for name in ["actor_optim", "critic_optim", "buffer"] {
        let path = ckpt.join(format!("{name}.safetensors"));
        let whole = std::fs::read(&path).unwrap();
        let mut file = grdc_nn::TensorFile::load(&path).unwrap();
        let t = file.tensors.iter_mut().find(|(_, t)| !t.data().is_empty()).unwrap();
        t.1.data_mut()[0] = f32::NAN;
        file.save(&path).unwrap();
        fails(&format!("{}: `", path.display()));
        fails("holds non-finite values");
        std::fs::write(&path, &whole).unwrap();
    }
    // A config.toml that lost a line would resume with that key's default: refused, naming
    // the file and the key, and the rest of the run stays as it was.
    let config = run.join("config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    let cut: Vec<&str> = text.lines().filter(|l| !l.starts_with("activation")).collect();
    std::fs::write(&config, cut.join("\n")).unwrap();
    for args in [&resume[..], &["eval", run_s, "--episodes", "2"]] {
        let o = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(config.to_str().unwrap()), "{args:?}: {err}");
        assert!(err.contains("model.activation") && err.contains("missing"), "{args:?}: {err}");
    }
    std::fs::write(&config, &text).unwrap();
    assert!(snapshot() == before, "the refused resumes changed the run");
    let meta_path = ckpt.join("trainer.json");
    let meta = std::fs::read_to_string(&meta_path).unwrap();
    let edited = |from: &str, to: &str| {
        assert!(meta.contains(from), "{from}");
        std::fs::write(&meta_path, meta.replacen(from, to, 1)).unwrap();
    };
    edited("\"env_step\":80", "\"env_step\":999999");
    fails("env step 999999 in the checkpoint of step 80");
    edited("\"algo\":\"mappo\"", "\"algo\":\"grdc\"");
    fails("algo `grdc`, but the run's configuration trains `mappo`");
    o_refused_eval(tmp.path(), run_s, "algo `grdc`");
    edited("grdc.checkpoint.v1", "grdc.checkpoint.v9");
    fails("schema `grdc.checkpoint.v9`");
    std::fs::write(&meta_path, &meta).unwrap();
    // A checkpoint directory of any name is evaluated at the step its trainer.json records.
    let copy = run.join("checkpoints/mybest");
    std::fs::create_dir(&copy).unwrap();
    for f in std::fs::read_dir(&ckpt).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, copy.join(f.file_name().unwrap())).unwrap();
    }
    let o = grdc_in(tmp.path(), &["eval", copy.to_str().unwrap(), "--episodes", "2", "--json"]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["checkpoint_step"], 80, "{v}");
    std::fs::remove_dir_all(&copy).unwrap();
    // Repaired, the resume trains on.
    ok(&grdc_in(tmp.path(), &resume));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval/final.json")).unwrap()).unwrap();
    assert_eq!(v["env_step"], 160);
}

/// `grdc eval RUN` fails with a message containing `says`.
fn o_refused_eval(dir: &Path, run: &str, says: &str) {
    let o = grdc_in(dir, &["eval", run, "--episodes", "2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(says), "{err}");
}

#[test]
fn a_resume_extends_the_recorded_budget_and_refuses_what_it_cannot_do() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--algo", "mappo", "--env", "cn3", "--steps", "40"]));
    let run = tmp.path().join("runs/cn3_mappo/0");
    let run_s = run.to_str().unwrap();
    let refused = |args: &[&str], needle: &str| {
        let o = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    refused(&["train", "-q", "--resume", run_s], "already complete at 40 env steps");
    // A budget of 20 ends at the whole iteration of 40: the run is complete at it.
    refused(&["train", "-q", "--resume", run_s, "--steps", "20"], "already complete at 40");
    // A resumed run stays in its directory: another output root is an error, not ignored.
    refused(&["train", "-q", "--resume", run_s, "--steps", "80", "--out", "x"], "--out");
    assert!(!tmp.path().join("x").exists());
    // A stop step the run has already reached changes nothing.
    let manifest = std::fs::read(run.join("run.json")).unwrap();
    let o = grdc_in(tmp.path(), &["train", "--resume", run_s, "--steps", "80", "--stop-at", "40"]);
    ok(&o);
    assert_eq!(std::fs::read(run.join("run.json")).unwrap(), manifest);
    // And says so, rather than reporting a stop as if it had trained.
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("nothing to train: the run is at 40 env steps, at or past --stop-at"),
        "{s}"
    );
    assert!(!s.contains("env-steps/s") && !s.contains("stopped at"), "{s}");
    // A larger budget is trained and recorded in the manifest and the config.
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_s, "--steps", "80"]));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("run.json")).unwrap()).unwrap();
    assert_eq!((m["total_steps"].as_u64(), m["env_step"].as_u64()), (Some(80), Some(80)));
    assert_eq!(m["status"].as_str(), Some("completed"));
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("total_steps = 80\n"), "{config}");
    refused(&["train", "-q", "--resume", run_s], "already complete at 80 env steps");
    refused(
        &["train", "-q", "--resume", run_s, "--steps", "20"],
        "20 (whole iterations: 40) is below the 80 env steps",
    );
    // A run another process is writing (its lock held) is not touched.
    let lock = std::fs::File::open(run.join(".lock")).unwrap();
    lock.try_lock().unwrap();
    refused(
        &["train", "-q", "--resume", run_s, "--steps", "120"],
        "in use by another grdc process",
    );
    drop(lock);
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_s, "--steps", "120"]));
}

#[test]
fn a_diverging_run_stops_marked_failed_with_a_readable_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let huge =
        ["--set", "ppo.lr=1e6", "--set", "ppo.critic_lr=1e6", "--set", "ppo.max_grad_norm=0"];
    let mut args = vec!["--algo", "mappo", "--env", "cn3", "--steps", "400"];
    args.extend(huge);
    let o = tiny(tmp.path(), &args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("the update diverged"), "{err}");
    let run = tmp.path().join("runs/cn3_mappo/0");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("run.json")).unwrap()).unwrap();
    assert_eq!(m["status"].as_str(), Some("failed"));
    assert!(m["error"].as_str().unwrap().contains("the update diverged"), "{m}");
    // It diverges at iteration 4 (env step 160): the error names the newest checkpoint,
    // every checkpoint it left is from before the divergence and loads.
    assert!(err.contains("the newest checkpoint, from env step 120, is from before it"), "{err}");
    ok(&grdc_in(tmp.path(), &["eval", run.to_str().unwrap(), "--episodes", "2"]));
    // Without a checkpoint before it, the error says so rather than pointing to one.
    args.extend(["--set", "checkpoint.interval=400", "--set", "eval.interval=400"]);
    args.extend(["--out", "late"]);
    let err = String::from_utf8_lossy(&tiny(tmp.path(), &args).stderr).into_owned();
    assert!(err.contains("iteration 4 (env step 160)"), "{err}");
    assert!(err.contains("the run has no checkpoint yet"), "{err}");
    assert!(!err.contains("the newest checkpoint"), "{err}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // A particle task (shared critic) and a combat task (agent-specific critic rows, 2 shards).
    for (env, algo) in [("pp3", "mappo"), ("protoss_5_vs_5", "grdc"), ("protoss_5_vs_5", "tarmac")]
        .into_iter()
        .chain([("pp3", "masia"), ("pp3", "tgcnet"), ("pp3", "t2mac"), ("protoss_5_vs_5", "rode")])
        .chain([("cn3", "ic3net"), ("cn3", "g2anet"), ("pp3", "roma")])
    {
        let tmp = tempfile::tempdir().unwrap();
        let mut runs = Vec::new();
        for threads in ["1", "2"] {
            let out = tmp.path().join(format!("t{threads}"));
            let set = format!("threads={threads}");
            let mut args = vec!["--env", env, "--algo", algo, "--steps", "80"];
            args.extend(["--set", "ppo.num_envs=8", "--set", "ppo.shards=2", "--set", &set]);
            args.extend(["--out", out.to_str().unwrap()]);
            ok(&tiny(tmp.path(), &args));
            runs.push(out.join(format!("{env}_{algo}/0")));
        }
        let [a, b] = [&runs[0], &runs[1]];
        assert_eq!(rows(&a.join("metrics.jsonl")), rows(&b.join("metrics.jsonl")), "{env}");
        for f in ["actor.safetensors", "critic.safetensors"] {
            let p0 = std::fs::read(a.join("checkpoints/80").join(f)).unwrap();
            let p1 = std::fs::read(b.join("checkpoints/80").join(f)).unwrap();
            assert!(p0 == p1, "{env}: {f} differs between 1 and 2 threads");
        }
    }
}

/// Presets and tasks that `results_do_not_depend_on_the_thread_count` and
/// `resume_equals_an_uninterrupted_run_bit_for_bit` leave out.
const OTHER_PRESETS: &[(&str, &str)] = &[
    ("commnet", "simple_tag"),
    ("dgn", "zerg_5_vs_5"),
    ("dgn_r", "pp3"),
    ("srmarl", "terran_5_vs_5"),
    ("tarmac_gate", "protoss_5_vs_5"),
    ("grdc", "zerg_5_vs_5"),
    ("grdc_gae", "onpolicy_spread"),
    ("grdc_no_graph", "pp3"),
    ("grdc_no_comm", "terran_5_vs_5"),
    ("grdc_no_entropy", "cn3"),
    ("grdc_no_decorrelation", "simple_spread"),
    ("grdc_no_pruning", "pp3"),
    ("grdc_no_regularisers", "protoss_5_vs_5"),
    ("onpolicy_mpe", "onpolicy_spread"),
    ("onpolicy_smac", "zerg_5_vs_5"),
    ("jaxmarl_mpe", "simple_spread"),
];

/// Presets the thread-count or resume tests name with a task.
const PRESETS_TESTED_ELSEWHERE: &[&str] =
    &["mappo", "tarmac", "ic3net", "masia", "tgcnet", "t2mac", "g2anet", "roma", "rode"];

#[test]
fn every_preset_gives_one_run_for_any_thread_count_and_across_a_resume() {
    // Every shipped algorithm preset is checked here or in the tests named above.
    for name in shipped_algo_presets() {
        let here = OTHER_PRESETS.iter().any(|(algo, _)| *algo == name);
        assert!(here || PRESETS_TESTED_ELSEWHERE.contains(&name.as_str()), "{name} untested");
    }
    for &(algo, env) in OTHER_PRESETS {
        one_thread_equals_two_threads_stopped_and_resumed(algo, env);
    }
}

/// `algo` on `env`: a run with one thread equals, bit for bit, a run with two threads (and
/// two data-parallel shards in both) stopped at 80 env steps and resumed to 160.
fn one_thread_equals_two_threads_stopped_and_resumed(algo: &str, env: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let mut common = vec!["--env", env, "--algo", algo, "--steps", "160", "--set", "ppo.shards=2"];
    // RODE and SR-MARL form their roles after the first update, before the stop.
    common.extend(["--set", "checkpoint.keep_last=10"]);
    if matches!(algo, "rode" | "srmarl") {
        common.extend(["--set", "rode.role_update_start=39"]);
    }
    let mut args = common.clone();
    args.extend(["--set", "threads=1", "--out", a.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &args));
    let mut args = common.clone();
    args.extend(["--set", "threads=2", "--out", b.to_str().unwrap(), "--stop-at", "80"]);
    ok(&tiny(tmp.path(), &args));
    let run_b = b.join(format!("{env}_{algo}/0"));
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_b.to_str().unwrap()]));
    let run_a = a.join(format!("{env}_{algo}/0"));
    let what = format!("{algo} on {env}");
    assert_eq!(rows(&run_a.join("metrics.jsonl")), rows(&run_b.join("metrics.jsonl")), "{what}");
    let last = |run: &Path| run.join("checkpoints/160");
    let mut files: Vec<_> = std::fs::read_dir(last(&run_a))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert!(files.len() >= 7, "{what}: {files:?}");
    for f in &files {
        let (pa, pb) = (last(&run_a).join(f), last(&run_b).join(f));
        if f == "checksums.json" {
            // Those of trainer.json differ with its wall time; the others are the same.
            let read = |p: &Path| -> serde_json::Value {
                let mut v: serde_json::Value =
                    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
                v["files"].as_object_mut().unwrap().remove("trainer.json");
                v
            };
            assert_eq!(read(&pa), read(&pb), "{what}: {f}");
        } else if f == "trainer.json" {
            // Counters, streams and the best checkpoint; the session's wall time differs.
            let read = |p: &Path| -> serde_json::Value {
                let mut v: serde_json::Value =
                    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
                v.as_object_mut().unwrap().remove("wall_s");
                v
            };
            assert_eq!(read(&pa), read(&pb), "{what}: {f}");
        } else {
            let same = std::fs::read(&pa).unwrap() == std::fs::read(&pb).unwrap();
            assert!(same, "{what}: {f} differs");
        }
    }
    for f in ["eval/final.json", "eval/absolute.json"] {
        let read = |run: &Path| -> serde_json::Value {
            serde_json::from_slice(&std::fs::read(run.join(f)).unwrap()).unwrap()
        };
        assert_eq!(read(&run_a), read(&run_b), "{what}: {f}");
    }
}

#[test]
fn configuration_errors_exit_2_and_name_the_key_or_file() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("bad.toml"), "[ppo]\nepochz = 3\n").unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["--set", "ppo.lrr=0.1"], "ppo.lrr"),
        (&["--set", "ppo.lr=\"fast\""], "ppo.lr"),
        (&["--set", "ppo.minibatches=7"], "minibatches"),
        (&["-c", "missing.toml"], "missing.toml"),
        (&["-c", "bad.toml"], "bad.toml"),
        (&["--env", "no_such_env"], "no_such_env"),
        (&["--algo", "no_such_algo"], "no_such_algo"),
        (&["--set", "ppo.lr=-1"], "--set ppo.lr=-1: key `ppo.lr`: -1 must be a finite number ≥ 0"),
        (&["--set", "ppo.gamma=1.5"], "key `ppo.gamma`: 1.5 must be in (0, 1]"),
        (&["--set", "model.hidden=0"], "key `model.hidden`: 0 must be at least 1"),
        (&["--set", "eval.episodes=0"], "key `eval.episodes`"),
        (&["--set", "checkpoint.keep_last=0"], "key `checkpoint.keep_last`"),
        (&["--algo", "grdc", "--set", "grdc.tau=0"], "key `grdc.tau`"),
        (&["--algo", "tarmac", "--set", "comm.passes=0"], "key `comm.passes`"),
        (&["--algo", "dgn", "--set", "comm.heads=0"], "key `comm.heads`"),
        (&["--algo", "commnet", "--set", "comm.graph=\"local\""], "comm.graph"),
        (&["--algo", "commnet", "--set", "comm.gate=true"], "comm.gate: true: CommNet"),
        (&["--algo", "masia", "--set", "masia.latent_dim=0"], "key `masia.latent_dim`"),
        (&["--algo", "masia", "--set", "masia.spr_coef=-1"], "key `masia.spr_coef`"),
        (&["--algo", "tgcnet", "--set", "tgcnet.tau=0"], "key `tgcnet.tau`"),
        (&["--algo", "g2anet", "--set", "g2anet.attention_dim=0"], "key `g2anet.attention_dim`"),
        (&["--algo", "roma", "--set", "roma.kl_coef=0"], "key `roma.kl_coef`"),
        (
            &["--algo", "rode", "--env", "cn3", "--set", "rode.n_role_clusters=8"],
            "rode.n_role_clusters: 8 clusters of 5 actions",
        ),
        (&["--algo", "mappo", "--set", "grdc.kappa=0.01"], "0.01 has no effect: [grdc] is read"),
        (&["--algo", "tgcnet", "--set", "tgcnet.graph=\"soft\""], "tgcnet.graph"),
        (&["--algo", "tgcnet", "--set", "tgcnet.critic=\"mixer\""], "tgcnet.critic"),
        (&["--algo", "tgcnet", "--set", "tgcnet.coarsen_dim=0"], "key `tgcnet.coarsen_dim`"),
        (&["--algo", "t2mac", "--set", "t2mac.send_threshold=2"], "key `t2mac.send_threshold`"),
        (&["--algo", "t2mac", "--set", "t2mac.min_uncer=-0.5"], "key `t2mac.min_uncer`"),
        (&["--algo", "rode", "--set", "rode.role_interval=0"], "key `rode.role_interval`"),
        (&["--algo", "rode", "--set", "rode.action_rules=\"smac\""], "rode.action_rules"),
        (&["--algo", "rode", "--set", "rode.role_critic=\"qmix\""], "rode.role_critic"),
        (&["--steps", "0"], "--steps 0: key `total_steps`: 0 must be at least 1"),
        (&["--set", "env.vision_radius=0.5"], "env_params.vision_radius"),
        // Floats an f32 option cannot hold are errors with the value given, not 0 or inf.
        (&["--set", "ppo.lr=1e-50"], "key `ppo.lr`: 1e-50 does not fit the option's type"),
        // Counts that would abort on an impossible allocation.
        (&["--set", "eval.episodes=100000000000"], "key `eval.episodes`: 100000000000 is above"),
        (&["--set", "model.hidden=100000000000"], "key `model.hidden`: 100000000000 is above"),
        (&["--set", "ppo.num_envs=100000000000"], "key `ppo.num_envs`: 100000000000 is above"),
        (
            &["--set", "ppo.num_envs=65536", "--set", "ppo.rollout_len=65536"],
            "num_envs × rollout_len = 65536 × 65536",
        ),
        (&["--set", "ppo.clip=1e300"], "key `ppo.clip`: 1e300 does not fit"),
        (&["--set", "grdc.tau=1e-60"], "key `grdc.tau`: 1e-60 does not fit"),
    ];
    for (args, needle) in cases {
        let mut all = vec!["train", "-q"];
        if !args.contains(&"--steps") {
            all.extend_from_slice(&["--steps", "40"]);
        }
        all.extend_from_slice(args);
        let o = grdc_in(tmp.path(), &all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: error does not name `{needle}`: {err}");
    }
    assert!(!tmp.path().join("runs").exists());
}

#[test]
fn a_configuration_the_registries_refuse_announces_no_run_and_starts_no_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["--env", "no_such_env"], "unknown environment `no_such_env`; registered"),
        (&["--env", "protoss_5v5"], "`protoss_5v5` (did you mean `protoss_5_vs_5`?)"),
        (&["--set", "algo=\"no_such_algo\""], "unknown algorithm `no_such_algo` (key `algo`);"),
        (&["--set", "algo=\"GRDC\""], "`GRDC` (key `algo`) (did you mean `grdc`?)"),
        (&["--algo", "sr_marl"], "no algo preset named `sr_marl` (did you mean `srmarl`?)"),
        (&["--set", "ppo.rollout_len=5"], "`ppo.chunk_len`: 10 is longer than rollout_len = 5"),
        (
            &["--env", "cn", "--set", "env_params.local_ratio=2"],
            "`local_ratio` = 2 must lie in [0, 1]",
        ),
        (&["--env", "cn", "--set", "env_params.radius=2"], "unknown field `radius`"),
        (
            &["--env", "protoss_5_vs_5", "--set", "env_params.move_amount=1e300"],
            "move_amount: 1e300 does not fit the parameter's type",
        ),
    ];
    for (args, needle) in cases {
        for seeds in [&[][..], &["--seeds", "0..1"]] {
            let mut all = vec!["train", "--steps", "40"];
            all.extend_from_slice(args);
            all.extend_from_slice(seeds);
            let o = grdc_in(tmp.path(), &all);
            let (out, err) =
                (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
            assert_eq!(o.status.code(), Some(2), "{all:?}: {err}");
            assert_eq!(err.matches(needle).count(), 1, "{all:?}: named once? {err}");
            assert!(out.is_empty(), "{all:?}: announced a run or started a seed: {out}");
        }
    }
    assert!(!tmp.path().join("runs").exists());
}

#[test]
fn count_and_duration_flags_refuse_zero_and_the_unreachable_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["eval", "--env", "pp", "--policy", "random", "--episodes", "0"], "--episodes"),
        (&["eval", "--env", "pp", "--policy", "random", "--envs", "0"], "--envs"),
        (&["bench", "env", "--env", "cn", "--envs", "1,0"], "--envs"),
        (&["bench", "env", "--env", "cn", "--steps", "0"], "--steps"),
        (&["bench", "env", "--env", "cn", "--grain", "0"], "--grain"),
        (&["bench", "env", "--env", "cn", "--seconds", "0"], "--seconds"),
        (&["bench", "env", "--env", "cn", "--seconds", "-1"], "--seconds"),
        (&["bench", "nn", "--threads", "0"], "--threads"),
        (&["bench", "nn", "--repeat", "0"], "--repeat"),
        (&["bench", "train", "--steps", "0"], "--steps"),
        (&["report", ".", "--poi-reps", "0"], "--poi-reps"),
        (&["report", ".", "--bootstrap-reps", "0"], "--bootstrap-reps"),
        (&["train", "--seeds", "0..1", "--jobs", "0"], "--jobs"),
        // A seed a configuration cannot hold (TOML integers are i64).
        (&["train", "--seed", "18446744073709551615"], "--seed"),
        // Values whose memory or time no machine has: an error, not an abort or a panic.
        (&["eval", "--env", "pp", "--policy", "random", "--episodes", "16777217"], "--episodes"),
        (&["analyse", ".", "--episodes", "99999999999"], "--episodes"),
        (&["report", ".", "--bootstrap-reps", "99999999999999"], "--bootstrap-reps"),
        (&["report", ".", "--poi-reps", "99999999999999"], "--poi-reps"),
        (&["bench", "env", "--env", "cn", "--seconds", "1e20"], "--seconds"),
        (&["bench", "env", "--env", "cn", "--threads", "100000"], "--threads"),
        (&["bench", "nn", "--threads", "100000"], "--threads"),
        (&["replay", "--env", "pp", "--policy", "random", "--episode", "99999999999"], "--episode"),
    ];
    for (args, flag) in cases {
        let o = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(&format!("for '{flag} ")), "{args:?}: does not name {flag}: {err}");
    }
    // More envs than episodes is refused, not cut down to the episodes.
    let more = ["eval", "--env", "pp", "--policy", "random", "--episodes", "2", "--envs", "4"];
    let o = grdc_in(tmp.path(), &more);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--envs 4") && err.contains("at most --envs 2"),
        "{err}"
    );
    assert!(!tmp.path().join("runs").exists());
}

#[test]
fn train_ends_with_the_random_policy_on_the_same_starting_states() {
    let tmp = tempfile::tempdir().unwrap();
    // TINY without its `-q`.
    assert_eq!(TINY[0], "-q");
    let loud = |extra: &[&str]| grdc_in(tmp.path(), &[&["train"], &TINY[1..], extra].concat());
    let o = loud(&["--algo", "mappo", "--env", "cn3", "--steps", "40", "--plain"]);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    // The reference is the random policy of `grdc eval` on the run's evaluation envs (TINY:
    // 2 envs, one episode each, the run's seed).
    let e = ["eval", "--env", "cn3", "--policy", "random", "--episodes", "2", "--envs", "2"];
    let e = grdc_in(tmp.path(), &[&e[..], &["--json"]].concat());
    ok(&e);
    let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    let m = &v["mean_step_reward"];
    let want = format!(
        "random policy on the same 2 starting states: mean step reward {:.4} ± {:.4}",
        m["mean"].as_f64().unwrap(),
        m["ci95"].as_f64().unwrap()
    );
    assert!(s.contains(&want), "{want}\n{s}");
    assert!(s.contains("paired mean_step_reward difference, trained − random: "), "{s}");
    assert!(s.contains("final greedy evaluation (2 episodes): "), "{s}");
    // A budget of whole iterations counts to itself.
    assert!(s.contains("env_step 40/40 "), "{s}");
    // With more episodes than envs later episodes start elsewhere: no pairing is claimed.
    let out = tmp.path().join("three");
    let o = loud(&[
        "--env",
        "cn3",
        "--steps",
        "50",
        "--set",
        "eval.episodes=3",
        "--set",
        "eval.greedy=false",
        "--plain",
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    // The progress counts to the step the run ends at, its budget rounded up to whole
    // iterations (of 40 env steps).
    assert!(s.contains("ends at 80 env steps") && s.contains("env_step 80/80 "), "{s}");
    assert!(s.contains("random policy on the same evaluation envs: "), "{s}");
    // A sampled evaluation is not called greedy.
    assert!(s.contains("final sampled evaluation (3 episodes): "), "{s}");
    assert!(!s.contains("paired"), "{s}");
    // Quiet runs print nothing.
    let out = tmp.path().join("quiet");
    let o = tiny(tmp.path(), &["--env", "cn3", "--steps", "40", "--out", out.to_str().unwrap()]);
    ok(&o);
    assert!(o.stdout.is_empty(), "{}", String::from_utf8_lossy(&o.stdout));
}

#[test]
fn eval_against_pairs_the_starting_states() {
    let tmp = tempfile::tempdir().unwrap();
    let json = |args: &[&str]| -> serde_json::Value {
        let o = grdc_in(tmp.path(), args);
        ok(&o);
        serde_json::from_slice(&o.stdout).unwrap()
    };
    // A deterministic policy against itself: every episode starts from the same state on both
    // sides, so every difference is 0 (unpaired episodes would differ).
    let base = ["eval", "--env", "protoss_5_vs_5", "--policy", "heuristic", "--episodes", "6"];
    let v = json(&[&base[..], &["--against", "heuristic", "--json"]].concat());
    assert_eq!(v["paired"]["metric"], "win_rate");
    // Each side says what was evaluated where; a scripted policy has no checkpoint.
    assert_eq!(
        (&v["env"], &v["a"]["env"], &v["b"]["policy"]),
        (&"protoss_5_vs_5".into(), &"protoss_5_vs_5".into(), &"heuristic".into())
    );
    assert_eq!(
        (&v["a"]["label"], &v["a"]["checkpoint"], &v["a"]["algo"]),
        (&"focus_fire".into(), &serde_json::Value::Null, &serde_json::Value::Null)
    );
    assert_eq!(v["paired"]["equal"], 1.0, "{}", v["paired"]);
    assert_eq!(v["a"]["per_episode"], v["b"]["per_episode"]);
    // Focus fire against random: b (random) never wins more often than it loses to a here.
    let v = json(&[&base[..], &["--against", "random", "--json"]].concat());
    let p = &v["paired"];
    assert!(p["a_better"].as_f64().unwrap() >= p["b_better"].as_f64().unwrap(), "{p}");
    // Each side is the evaluation with one env per episode, whose first reset depends on the
    // seed and the env index only: the same starting states for both.
    let alone = |policy: &str, n: &str| {
        let args = ["eval", "--env", "protoss_5_vs_5", "--policy", policy, "--episodes", n];
        json(&[&args[..], &["--envs", n, "--json"]].concat())
    };
    assert_eq!(v["a"]["per_episode"], alone("heuristic", "6")["per_episode"]);
    assert_eq!(v["b"]["per_episode"], alone("random", "6")["per_episode"]);
    // Episode `i` is env `i`'s, whenever it ends: envs 0..6 of twelve (focus fire draws no
    // random numbers) list the same six episodes first.
    let twelve = alone("heuristic", "12")["per_episode"].as_array().unwrap().clone();
    assert_eq!(v["a"]["per_episode"].as_array().unwrap()[..], twelve[..6]);
    let mean = p["difference"]["mean"].as_f64().unwrap();
    let rate = |k: &str| v[k]["win_rate"]["mean"].as_f64().unwrap();
    assert!((mean - (rate("a") - rate("b"))).abs() < 1e-12, "{v}");
    // A checkpoint against the heuristic on a particle task: scored by return / length.
    ok(&tiny(tmp.path(), &["--algo", "mappo", "--env", "cn3", "--steps", "40"]));
    let run = tmp.path().join("runs/cn3_mappo/0");
    let run = run.to_str().unwrap();
    let v = json(&["eval", run, "--episodes", "4", "--against", "heuristic", "--json"]);
    assert_eq!(v["paired"]["metric"], "mean_step_reward");
    assert_eq!(v["a"]["episodes"], 4);
    assert_eq!((&v["a"]["policy"], &v["a"]["algo"]), (&"learned".into(), &"mappo".into()));
    let dir = v["a"]["checkpoint"].as_str().unwrap();
    assert!(dir.starts_with(run) && dir.contains("checkpoints"), "{dir}");
    let o = grdc_in(tmp.path(), &["eval", run, "--episodes", "1", "--policy", "sampled"]);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("1 episode ·") && s.contains("(no CI from 1 episode)") && !s.contains("±"),
        "{s}"
    );
    let o = grdc_in(tmp.path(), &["eval", run, "--episodes", "4", "--against", "heuristic"]);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("paired mean_step_reward difference a − b") && s.contains("b: greedy"),
        "{s}"
    );
    // Refusals name what is wrong.
    let refused = |args: &[&str], needle: &str| {
        let o = grdc_in(tmp.path(), args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(needle), "{args:?}: {e}");
    };
    refused(&["eval", "--env", "pp", "--policy", "heuristic", "--against", run], "same episodes");
    // GRDC's presets add the timestep to the critic's state: its runs still pair with MAPPO's,
    // each policy on its own parameters, and the pairing is the same as against the
    // heuristic.
    ok(&tiny(tmp.path(), &["--algo", "grdc", "--env", "cn3", "--steps", "40"]));
    let grdc = tmp.path().join("runs/cn3_grdc/0");
    let grdc = grdc.to_str().unwrap();
    let v = json(&["eval", run, "--episodes", "4", "--against", grdc, "--json"]);
    assert_eq!(v["b"]["episodes"], 4);
    let alone = json(&["eval", grdc, "--episodes", "4", "--envs", "4", "--json"]);
    assert_eq!(v["b"]["per_episode"], alone["per_episode"]);
    let h = json(&["eval", grdc, "--episodes", "4", "--against", "heuristic", "--json"]);
    assert_eq!(v["b"]["per_episode"], h["a"]["per_episode"]);
    // Parameters that change the episodes still refuse the pairing, and say which may differ.
    let args = ["--algo", "mappo", "--env", "cn3", "--steps", "40", "--out", "other"];
    ok(&tiny(tmp.path(), &[&args[..], &["--set", "env_params.episode_limit=7"]].concat()));
    let other = tmp.path().join("other/cn3_mappo/0");
    refused(&["eval", run, "--against", other.to_str().unwrap()], "state_timestep_number");
    refused(&["eval", run, "--against", "heuristic", "--envs", "2"], "--envs");
    refused(&["eval", run, "--against", "nobody"], "--against nobody");
}

/// `grdc eval` and `grdc replay` step their envs on the global thread pool: the same seed
/// gives the same episodes, bit for bit, with one thread or three.
#[test]
fn eval_and_replay_are_the_same_for_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let args = ["--algo", "grdc", "--env", "protoss_5_vs_5", "--steps", "40"];
    ok(&tiny(tmp.path(), &args));
    let run = tmp.path().join("runs/protoss_5_vs_5_grdc/0");
    let run = run.to_str().unwrap();
    let with_threads = |threads: &str, args: &[&str]| -> Vec<u8> {
        let o = Command::new(env!("CARGO_BIN_EXE_grdc"))
            .current_dir(tmp.path())
            .env("RAYON_NUM_THREADS", threads)
            .args(args)
            .output()
            .expect("run grdc");
        ok(&o);
        o.stdout
    };
    let evals: [&[&str]; 3] = [
        &["eval", run, "--episodes", "16", "--json"],
        &["eval", run, "--episodes", "6", "--against", "heuristic", "--json"],
        &["eval", "--env", "protoss_5_vs_5", "--policy", "random", "--episodes", "16", "--json"],
    ];
    for args in evals {
        assert_eq!(with_threads("1", args), with_threads("3", args), "{args:?}");
    }
    let replay = |threads: &str| {
        let json = tmp.path().join(format!("ep_{threads}.json"));
        let html = tmp.path().join(format!("ep_{threads}.html"));
        let (json_s, html_s) = (json.to_str().unwrap(), html.to_str().unwrap());
        let args = ["replay", run, "--policy", "checkpoint", "--json", json_s, "--out", html_s];
        with_threads(threads, &args);
        std::fs::read(&json).unwrap()
    };
    assert_eq!(replay("1"), replay("3"));
}

#[test]
fn eval_list_and_bench() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--algo", "mappo", "--env", "cn3", "--steps", "40"]));
    // A budget between iteration boundaries is announced and ends at the next boundary.
    let mut args =
        vec!["train", "--algo", "mappo", "--env", "cn3", "--steps", "50", "--out", "odd"];
    args.extend_from_slice(&TINY[1..]);
    let o = grdc_in(tmp.path(), &args);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("not a multiple of the 40 env steps") && s.contains("ends at 80"), "{s}");
    assert!(s.contains("env steps: 80 "), "{s}");
    let run = tmp.path().join("runs/cn3_mappo/0");
    let o = grdc_in(tmp.path(), &["eval", run.to_str().unwrap(), "--episodes", "4"]);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("mean step reward") && s.contains("95% CI"), "{s}");
    // A checkpoint is evaluated on its own env; naming it again is fine, another is refused.
    ok(&grdc_in(tmp.path(), &["eval", run.to_str().unwrap(), "--env", "cn3", "--episodes", "2"]));
    let o = grdc_in(tmp.path(), &["eval", run.to_str().unwrap(), "--env", "pp", "--episodes", "2"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--env pp") && e.contains("`cn3`"), "{e}");
    let o = grdc_in(
        tmp.path(),
        &["eval", "--env", "cn3", "--policy", "heuristic", "--episodes", "4", "--json"],
    );
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["episodes"], 4);
    let o = grdc_in(
        tmp.path(),
        &["eval", "--env", "protoss_5_vs_5", "--policy", "random", "--episodes", "2"],
    );
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("win rate") && s.contains("(95% Wilson)"), "{s}");
    // The interval of a rate over episodes stays in [0, 1]: 0 of 2 is [0, 0.658] and 1 of 2
    // is [0.095, 0.905], where the t interval would be 0.5 ± 6.35.
    let o = grdc_in(
        tmp.path(),
        &["eval", "--env", "protoss_5_vs_5", "--policy", "heuristic", "--episodes", "2", "--json"],
    );
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let w = &v["win_interval"];
    let (p, lo, hi) = (w["point"].as_f64(), w["lo"].as_f64(), w["hi"].as_f64());
    let (p, lo, hi) = (p.unwrap(), lo.unwrap(), hi.unwrap());
    assert!(0.0 <= lo && lo <= p && p <= hi && hi <= 1.0, "{w}");
    assert_eq!(p, v["win_rate"]["mean"].as_f64().unwrap());
    assert!(hi - lo > 0.5, "two episodes leave a wide interval: {w}");
    let o = grdc_in(tmp.path(), &["list"]);
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    // Every algorithm, registered env and shipped preset has a line of its own.
    let listed = |name: &str| s.lines().any(|l| l.split_whitespace().next() == Some(name));
    let algos = grdc_run::train::algorithms().into_iter().map(|(name, _)| name.to_string());
    let envs = grdc_envs::registered().into_iter().map(|e| e.name.to_string());
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/algo");
    let presets = std::fs::read_dir(dir)
        .unwrap()
        .map(|f| f.unwrap().path().file_stem().unwrap().to_string_lossy().into_owned());
    let names: Vec<String> = algos.chain(envs).chain(presets).collect();
    assert!(names.len() > 12 + 22, "{names:?}");
    for name in names {
        assert!(listed(&name), "list lacks {name}:\n{s}");
    }
    let o = grdc_in(
        tmp.path(),
        &[
            "bench",
            "train",
            "--preset",
            "mappo",
            "--env",
            "cn3",
            "--steps",
            "40",
            "--json",
            "--set",
            "ppo.num_envs=4",
            "--set",
            "ppo.rollout_len=10",
            "--set",
            "ppo.epochs=1",
        ],
    );
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["preset"], "mappo");
    assert!(v["env_steps"].as_u64().unwrap() >= 40);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
}

/// `bench nn` and `bench env` with their smallest settings print one JSON line per
/// measurement, naming what they measured.
#[test]
fn bench_nn_and_bench_env_print_their_measurements() {
    let tmp = tempfile::tempdir().unwrap();
    let args = ["bench", "nn", "--workload", "w1", "--threads", "1", "--iters", "2", "--json"];
    let o = grdc_in(tmp.path(), &args);
    ok(&o);
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 1, "one workload × one thread count: {lines:?}");
    assert_eq!((lines[0]["threads"].as_u64(), lines[0]["iters"].as_u64()), (Some(1), Some(2)));
    assert!(lines[0]["median_ms"].as_f64().is_some_and(|t| t >= 0.0), "{}", lines[0]);
    let o = grdc_in(tmp.path(), &["bench", "nn", "--workload", "w9"]);
    assert!(!o.status.success(), "unknown workload accepted");
    assert!(String::from_utf8_lossy(&o.stderr).contains("\"w9\""));
    let args = ["bench", "env", "--env", "pp", "--envs", "1,2", "--steps", "5", "--json"];
    let o = grdc_in(tmp.path(), &args);
    ok(&o);
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let envs: Vec<_> = lines.iter().map(|l| (l["env"].as_str(), l["num_envs"].as_u64())).collect();
    assert_eq!(envs, [(Some("pp"), Some(1)), (Some("pp"), Some(2))], "one line per env count");
    assert!(lines.iter().all(|l| l["env_steps_per_s"].as_f64().is_some_and(|s| s > 0.0)));
    // An unknown policy is refused before the table starts.
    let o = grdc_in(tmp.path(), &["bench", "env", "--env", "pp", "--policy", "greedy"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("`greedy`"));
    assert!(o.stdout.is_empty(), "{}", String::from_utf8_lossy(&o.stdout));
}

#[test]
fn every_grdc_preset_trains_a_few_iterations() {
    let tmp = tempfile::tempdir().unwrap();
    for &preset in GRDC_PRESETS {
        let out = tmp.path().join(preset);
        let o = tiny(
            tmp.path(),
            &["--algo", preset, "--env", "pp3", "--steps", "80", "--out", out.to_str().unwrap()],
        );
        ok(&o);
        let run = out.join(format!("pp3_{preset}/0"));
        let r = rows(&run.join("metrics.jsonl"));
        assert_eq!(r.len(), 2, "{preset}: 2 iterations of 40 steps");
        assert!(r[1]["loss/policy"].as_f64().unwrap().is_finite(), "{preset}");
        assert!(r[1]["roles/active"].as_f64().unwrap() >= 2.0, "{preset}");
        assert!(run.join("eval/final.json").is_file());
        let roles = std::fs::read_to_string(run.join("eval/roles.jsonl")).unwrap();
        assert!(roles.lines().count() >= 25, "{preset}: role telemetry of the final evaluation");
        if preset == "grdc" {
            let figs = run.join("analysis");
            let o = grdc_in(
                tmp.path(),
                &["analyse", run.to_str().unwrap(), "--out", figs.to_str().unwrap()],
            );
            ok(&o);
            for f in ["roles_heatmap.svg", "prototypes_pca.svg", "role_actions.svg"] {
                assert!(figs.join(f).is_file(), "{f}");
            }
            // Without replays the action distributions come from recorded checkpoint episodes.
            let s = String::from_utf8_lossy(&o.stdout);
            assert!(s.contains("per-role actions: 8 greedy episodes of"), "{s}");
            let o = grdc_in(tmp.path(), &["analyse", run.to_str().unwrap(), "--no-record"]);
            ok(&o);
            assert!(String::from_utf8_lossy(&o.stdout).contains("per-role actions: none"));
            // Prototypes with a NaN (a diverged run) are refused, naming the tensor, as
            // `grdc eval` refuses them; on a checkpoint without checksums, which would
            // otherwise refuse the edit first.
            let ckpt = std::fs::read_dir(run.join("checkpoints"))
                .unwrap()
                .filter_map(|e| e.unwrap().file_name().to_str()?.parse::<u64>().ok())
                .max()
                .map(|s| run.join(format!("checkpoints/{s}")))
                .unwrap();
            let meta_path = ckpt.join("trainer.json");
            let meta = std::fs::read_to_string(&meta_path).unwrap();
            assert!(meta.contains(",\"checksums\":true,"), "{meta}");
            std::fs::write(&meta_path, meta.replace(",\"checksums\":true,", ",")).unwrap();
            std::fs::remove_file(ckpt.join("checksums.json")).unwrap();
            let actor = ckpt.join("actor.safetensors");
            let mut file = grdc_nn::TensorFile::load(&actor).unwrap();
            let (_, t) = file.tensors.iter_mut().find(|(n, _)| n.ends_with("prototypes")).unwrap();
            t.data_mut()[3] = f32::NAN;
            file.save(&actor).unwrap();
            let o = grdc_in(tmp.path(), &["analyse", run.to_str().unwrap(), "--no-record"]);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{err}");
            assert!(err.contains("`actor.prototypes` holds non-finite values"), "{err}");
            assert!(err.contains(actor.to_str().unwrap()), "{err}");
        }
    }
}

/// GRDC's prune state travels in the checkpoint: with aggressive pruning between the stop
/// and the end, a resumed run still equals the uninterrupted one.
#[test]
fn grdc_resume_with_pruning_equals_an_uninterrupted_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let common = [
        "--algo",
        "grdc",
        "--env",
        "pp3",
        "--steps",
        "160",
        "--set",
        "grdc.prune_start=1",
        "--set",
        "grdc.prune_every=1",
        "--set",
        "grdc.kappa=0.3",
    ];
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--out", a.to_str().unwrap()]);
    let o = tiny(tmp.path(), &args);
    ok(&o);
    // Quiet: no prune line either.
    assert_eq!(String::from_utf8_lossy(&o.stderr), "");
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--out", b.to_str().unwrap(), "--stop-at", "80"]);
    // Not quiet: the prune lines go to standard error, beside the progress lines.
    assert_eq!(TINY[0], "-q");
    let o = grdc_in(tmp.path(), &[&["train", "--plain"], &TINY[1..], &args].concat());
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("grdc: update 1 env step 40: pruned prototypes ["), "{err}");
    let run_b = b.join("pp3_grdc/0");
    ok(&grdc_in(tmp.path(), &["train", "-q", "--resume", run_b.to_str().unwrap()]));
    let run_a = a.join("pp3_grdc/0");
    let (ra, rb) = (rows(&run_a.join("metrics.jsonl")), rows(&run_b.join("metrics.jsonl")));
    assert_eq!(ra, rb);
    assert!(ra.last().unwrap()["roles/active"].as_f64().unwrap() < 10.0, "pruning happened");
    // Every tensor file, optimiser states (moments, step counts, learning rates) included,
    // is byte-identical: headers are written with sorted keys.
    for f in [
        "actor.safetensors",
        "critic.safetensors",
        "target_critic.safetensors",
        "actor_optim.safetensors",
        "critic_optim.safetensors",
        "buffer.safetensors",
    ] {
        let pa = std::fs::read(run_a.join("checkpoints/160").join(f)).unwrap();
        let pb = std::fs::read(run_b.join("checkpoints/160").join(f)).unwrap();
        assert!(pa == pb, "{f} differs after resume");
    }
}

#[test]
fn seeds_run_as_separate_processes_and_resume_if_exists_skips_completed_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let mut args = vec!["train"];
    args.extend_from_slice(TINY);
    args.extend(["--algo", "mappo", "--env", "cn3", "--steps", "40", "--seeds", "0..2"]);
    args.extend(["--jobs", "2", "--out"]);
    args.push(out.to_str().unwrap());
    ok(&grdc_in(tmp.path(), &args));
    for seed in 0..=2 {
        let run = out.join(format!("cn3_mappo/{seed}"));
        assert!(run.join("eval/final.json").is_file(), "seed {seed} completed");
    }
    let r0 = rows(&out.join("cn3_mappo/0/metrics.jsonl"));
    let r1 = rows(&out.join("cn3_mappo/1/metrics.jsonl"));
    assert_ne!(r0, r1, "seeds differ");
    // A second, identical job is a no-op; a stopped run is continued to its budget.
    let common =
        ["--algo", "mappo", "--env", "cn3", "--steps", "80", "--seed", "7", "--resume-if-exists"];
    let mut first: Vec<&str> = common.to_vec();
    first.extend(["--out", out.to_str().unwrap(), "--stop-at", "40"]);
    ok(&tiny(tmp.path(), &first));
    let run = out.join("cn3_mappo/7");
    assert_eq!(rows(&run.join("metrics.jsonl")).len(), 1);
    let mut again: Vec<&str> = common.to_vec();
    again.extend(["--out", out.to_str().unwrap()]);
    ok(&tiny(tmp.path(), &again));
    assert_eq!(rows(&run.join("metrics.jsonl")).len(), 2);
    assert!(run.join("eval/final.json").is_file());
    ok(&tiny(tmp.path(), &again));
    assert_eq!(rows(&run.join("metrics.jsonl")).len(), 2, "completed run left as it is");
    // Another configuration is refused naming the key; a larger budget extends the run.
    let mut other = again.clone();
    other.extend(["--set", "ppo.lr=0.1"]);
    let o = tiny(tmp.path(), &other);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("configured differently") && e.contains("ppo.lr: 0.0007 → 0.1"), "{e}");
    let mut longer: Vec<&str> = again.iter().map(|a| if *a == "80" { "120" } else { a }).collect();
    longer.extend(["--set", "threads=1"]);
    ok(&tiny(tmp.path(), &longer));
    assert_eq!(rows(&run.join("metrics.jsonl")).len(), 3, "extended to the new budget");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("total_steps = 120"), "{config}");
    // A smaller budget, or one the run has reached, leaves the completed run as it is.
    for steps in ["100", "40"] {
        let smaller: Vec<&str> = again.iter().map(|a| if *a == "80" { steps } else { a }).collect();
        ok(&tiny(tmp.path(), &smaller));
        assert_eq!(rows(&run.join("metrics.jsonl")).len(), 3, "--steps {steps}: left as it is");
    }
    assert_eq!(std::fs::read_to_string(run.join("config.toml")).unwrap(), config);
}

#[test]
fn an_experiment_file_with_a_sweep_trains_every_method_and_task_and_reports_them() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("grid.toml");
    std::fs::write(
        &file,
        "[ppo]\nnum_envs = 4\nrollout_len = 10\nepochs = 2\nminibatches = 1\nchunk_len = 5\n\n\
         [eval]\nepisodes = 2\nnum_envs = 2\ninterval = 80\n\n[checkpoint]\ninterval = 40\n\n\
         [sweep]\nname = \"grid\"\nalgos = [\"mappo\", \"grdc\", \"grdc_no_comm\"]\n\
         envs = [\"cn3\", \"pp3\"]\n\
         seeds = \"0..3\"\n",
    )
    .unwrap();
    let out = tmp.path().join("runs");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    // `--seeds` replaces the file's seeds; `--steps` reaches every cell.
    let args = ["train", "-c", f, "--seeds", "0..1", "--steps", "40", "--jobs", "2", "--out", o];
    let first = grdc_in(tmp.path(), &args);
    ok(&first);
    let stdout = String::from_utf8_lossy(&first.stdout).to_string();
    assert!(stdout.contains("12 runs"), "{stdout}");
    // Every (method, task, seed) has its own directory: an ablation preset of GRDC is filed
    // under its preset name, not under `grdc`.
    for algo in ["mappo", "grdc", "grdc_no_comm"] {
        for env in ["cn3", "pp3"] {
            for seed in 0..=1 {
                let run = out.join(format!("grid/{env}_{algo}/{seed}"));
                assert!(run.join("eval/final.json").is_file(), "{} completed", run.display());
                assert_eq!(rows(&run.join("metrics.jsonl")).len(), 1, "{} 40 steps", run.display());
            }
        }
    }
    assert!(!out.join("grid/cn3_mappo/2").exists(), "the file's seeds 2, 3 were replaced");
    // Re-running the grid leaves completed cells alone.
    let before = std::fs::read(out.join("grid/pp3_grdc/1/metrics.jsonl")).unwrap();
    ok(&grdc_in(tmp.path(), &args));
    assert_eq!(std::fs::read(out.join("grid/pp3_grdc/1/metrics.jsonl")).unwrap(), before);
    // The grid is one report: both methods on both tasks.
    let rep = tmp.path().join("rep");
    let r = grdc_in(
        tmp.path(),
        &["report", &format!("{o}/grid"), "--out", rep.to_str().unwrap(), "--no-plots"],
    );
    ok(&r);
    let table = std::fs::read_to_string(rep.join("table.csv")).unwrap();
    for needle in ["grdc,cn3", "grdc,pp3", "mappo,cn3", "mappo,pp3", "grdc_no_comm,pp3"] {
        assert!(table.contains(needle), "{needle} in\n{table}");
    }
    // `--jobs` alone is an error naming what it needs.
    let bad = grdc_in(tmp.path(), &["train", "--jobs", "2", "--steps", "40"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--jobs needs"));
}

#[test]
fn a_sweep_grid_trains_every_point_as_a_method_and_reports_each() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("lr.toml");
    std::fs::write(
        &file,
        "[ppo]\nnum_envs = 4\nrollout_len = 10\nepochs = 2\nminibatches = 1\nchunk_len = 5\n\n\
         [eval]\nepisodes = 2\nnum_envs = 2\ninterval = 40\n\n[checkpoint]\ninterval = 40\n\n\
         [sweep]\nalgos = [\"mappo\"]\nenvs = [\"cn3\"]\nseeds = \"0\"\n\
         [sweep.grid]\n\"ppo.lr\" = [1e-3, 5e-4]\n",
    )
    .unwrap();
    let out = tmp.path().join("runs");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    let first = grdc_in(tmp.path(), &["train", "-c", f, "--steps", "40", "--out", o]);
    ok(&first);
    assert!(String::from_utf8_lossy(&first.stdout).contains("2 runs: 2 methods"));
    for (method, lr) in [("mappo_ppo.lr-0.001", 1e-3), ("mappo_ppo.lr-0.0005", 5e-4)] {
        let run = out.join(format!("lr/cn3_{method}/0"));
        let config: toml::Table =
            std::fs::read_to_string(run.join("config.toml")).unwrap().parse().unwrap();
        assert_eq!(config["method"].as_str(), Some(method));
        assert_eq!(config["ppo"]["lr"].as_float(), Some(lr), "{method}");
        assert!(run.join("eval/final.json").is_file());
    }
    let rep = tmp.path().join("rep");
    ok(&grdc_in(
        tmp.path(),
        &["report", &format!("{o}/lr"), "--out", rep.to_str().unwrap(), "--no-plots"],
    ));
    let table = std::fs::read_to_string(rep.join("table.csv")).unwrap();
    for needle in ["mappo_ppo.lr-0.001,cn3", "mappo_ppo.lr-0.0005,cn3"] {
        assert!(table.contains(needle), "{needle} in\n{table}");
    }
    // The points differ in a training setting only: no protocol problem.
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(!md.contains("different protocols"), "{md}");
}

#[test]
fn a_sampled_evaluation_is_recorded_as_such_and_named_by_the_report() {
    let tmp = tempfile::tempdir().unwrap();
    let evals = |sub: &str, set: &[&str]| {
        let out = tmp.path().join(sub);
        let mut args = vec!["--algo", "mappo", "--env", "cn3", "--steps", "80", "--out"];
        args.push(out.to_str().unwrap());
        args.extend_from_slice(set);
        ok(&tiny(tmp.path(), &args));
        let run = out.join("cn3_mappo/0");
        let read = |f: &str| -> serde_json::Value {
            serde_json::from_slice(&std::fs::read(run.join("eval").join(f)).unwrap()).unwrap()
        };
        (read("final.json"), read("absolute.json"), out)
    };
    let (greedy, _, greedy_root) = evals("g", &[]);
    let (sampled, absolute, sampled_root) = evals("s", &["--set", "eval.greedy=false"]);
    assert_eq!(greedy["greedy"], true);
    assert_eq!(sampled["greedy"], false);
    assert_eq!(absolute["greedy"], false);
    // Same checkpoint, same starting states: only the action choice differs.
    assert_ne!(greedy["episode_return"], sampled["episode_return"]);
    let report = |root: &Path| {
        let o = grdc_in(tmp.path(), &["report", root.to_str().unwrap(), "--no-plots"]);
        ok(&o);
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    assert!(report(&sampled_root).contains("scored by a sampled evaluation"));
    assert!(!report(&greedy_root).contains("sampled"));
}

/// A path that is not UTF-8 is a valid output root of one run (recorded lossily in
/// `run.json`); `--seeds`, which passes the command line on as text, refuses it by name.
#[cfg(unix)]
#[test]
fn an_output_root_that_is_not_utf8_trains_or_is_refused_by_name() {
    use std::ffi::OsStr;
    use std::os::unix::ffi::OsStrExt;
    let tmp = tempfile::tempdir().unwrap();
    let out = OsStr::from_bytes(b"bad\xffroot");
    let run = |extra: &[&str]| {
        let mut args: Vec<&OsStr> = ["train", "--env", "cn3", "--steps", "40"]
            .iter()
            .chain(TINY)
            .chain(extra)
            .map(OsStr::new)
            .collect();
        args.extend([OsStr::new("--out"), out]);
        Command::new(env!("CARGO_BIN_EXE_grdc"))
            .current_dir(tmp.path())
            .args(args)
            .output()
            .unwrap()
    };
    ok(&run(&[]));
    let manifest = tmp.path().join(out).join("cn3_mappo/0/run.json");
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(manifest).unwrap()).unwrap();
    assert!(m["command"].as_array().unwrap().iter().any(|a| a == "bad\u{fffd}root"), "{m}");
    let o = run(&["--seeds", "1..2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("is not valid UTF-8") && err.contains("bad\\xFFroot"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// `grdc` with standard error on `/dev/full`, where every write fails (`ENOSPC`).
#[cfg(target_os = "linux")]
fn grdc_with_full_stderr(dir: &Path, args: &[&str]) -> Output {
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full");
    Command::new(env!("CARGO_BIN_EXE_grdc"))
        .current_dir(dir)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stderr(full)
        .output()
        .expect("run grdc")
}

/// A failed write to standard error is ignored: an error still exits with status 2, and a
/// run stopped by the end of its input (`--stop-on-eof` under `< /dev/null`) still stops
/// after its first iteration with a checkpoint and exit status 138, resumable, as with a
/// working standard error.
#[cfg(target_os = "linux")]
#[test]
fn a_standard_error_that_cannot_be_written_changes_no_exit_status() {
    let tmp = tempfile::tempdir().unwrap();
    let o = grdc_with_full_stderr(tmp.path(), &["train", "-q", "--set", "nope=1"]);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let args: Vec<&str> =
        [&["train"], TINY, &["--steps", "160", "--out", "runs", "--stop-on-eof"]].concat();
    let o = grdc_with_full_stderr(tmp.path(), &args);
    assert_eq!(o.status.code(), Some(138), "{o:?}");
    let run = tmp.path().join("runs/pp_mappo/0");
    assert!(run.join("checkpoints/40/trainer.json").is_file());
    let manifest = std::fs::read_to_string(run.join("run.json")).unwrap();
    assert!(manifest.contains("\"status\": \"running\""), "{manifest}");
    ok(&grdc_in(tmp.path(), &["train", "--resume", "runs/pp_mappo/0", "-q"]));
    // GRDC's line on each prune goes to standard error too: lost, and the run completes.
    let prune = ["grdc.prune_start=1", "grdc.prune_every=1", "grdc.kappa=0.3"];
    let mut args: Vec<&str> = [&["train"], TINY, &["--algo", "grdc", "--env", "pp3"]].concat();
    args.extend(["--steps", "160", "--out", "grdc_runs"]);
    args.extend(prune.iter().flat_map(|kv| ["--set", kv]));
    let o = grdc_with_full_stderr(tmp.path(), &args);
    assert_eq!(o.status.code(), Some(0), "{o:?}");
    let rows = rows(&tmp.path().join("grdc_runs/pp3_grdc/0/metrics.jsonl"));
    assert!(rows.last().unwrap()["roles/active"].as_f64().unwrap() < 10.0, "pruning happened");
}

/// `grdc train --resume` refuses a `metrics.jsonl` cut inside the row of its checkpoint
/// (rows lost, not a crash: that row was flushed before the checkpoint), naming the file and
/// changing nothing; a torn last line after the checkpoint (what a crash leaves) is dropped
/// with a note saying so, and the run continues.
#[test]
fn a_resume_refuses_lost_metric_rows_and_says_what_it_drops() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--steps", "160", "--stop-at", "80"]));
    let run = tmp.path().join("runs/pp_mappo/0");
    let jsonl = run.join("metrics.jsonl");
    let whole = std::fs::read_to_string(&jsonl).unwrap();
    let cut = &whole[..whole.find('\n').unwrap() + 30];
    std::fs::write(&jsonl, cut).unwrap();
    let resume = ["train", "--resume", "runs/pp_mappo/0", "-q"];
    let o = grdc_in(tmp.path(), &resume);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("metrics.jsonl: its last row up to the checkpoint, line 1"), "{err}");
    assert_eq!(std::fs::read_to_string(&jsonl).unwrap(), cut);
    std::fs::write(&jsonl, format!("{whole}{{\"env_step\":120,\"iter")).unwrap();
    let o = grdc_in(tmp.path(), &resume);
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("note: runs/pp_mappo/0/metrics.jsonl: dropped its unterminated last line 3"),
        "{err}"
    );
    let steps: Vec<_> = rows(&jsonl).iter().map(|r| r["env_step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [40, 80, 120, 160]);
}

/// `grdc eval --env` and `grdc replay --env` play the env's preset parameters (here a user
/// preset in `./configs`); an `--env` evaluation refuses `--set` keys it would ignore, and
/// `grdc replay` refuses an `--episode` it would ignore.
#[test]
fn env_evaluations_use_the_preset_and_refuse_what_they_would_ignore() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("configs/env")).unwrap();
    std::fs::write(
        tmp.path().join("configs/env/cn3.toml"),
        "env = \"cn3\"\n[env_params]\nepisode_limit = 5\n",
    )
    .unwrap();
    let eval = ["eval", "--env", "cn3", "--policy", "random", "--episodes", "2", "--json"];
    let o = grdc_in(tmp.path(), &eval);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["episode_length"]["mean"], 5.0, "{v}");
    let json = tmp.path().join("ep.json");
    let (j, page) = (json.to_str().unwrap(), tmp.path().join("ep.html"));
    let replay = ["replay", "--env", "cn3", "--policy", "random", "--json", j, "--out"];
    ok(&grdc_in(tmp.path(), &[&replay[..], &[page.to_str().unwrap()]].concat()));
    let ep: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(ep["frames"].as_array().unwrap().len(), 5, "the preset's episode limit");
    let refused = |args: &[&str], says: &str| {
        let o = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    };
    for set in ["ppo.lr=0.5", "eval.episodes=1000", "seed=3"] {
        refused(&[&eval[..], &["--set", set]].concat(), &format!("--set {set}: "));
    }
    ok(&grdc_in(tmp.path(), &[&eval[..], &["--set", "env_params.episode_limit=7"]].concat()));
    refused(&["replay", j, "--episode", "3"], "--episode 3: ");
}

/// The usual path mistakes get errors that say what is wrong and what to give instead.
#[test]
fn path_mistakes_name_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--env", "cn3", "--steps", "40"]));
    let exp = tmp.path().join("runs/cn3_mappo");
    let (exp_s, seed0) = (exp.to_str().unwrap(), exp.join("0"));
    let refused = |args: &[&str], says: &[&str]| {
        let o = grdc_in(tmp.path(), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        for s in says {
            assert!(err.contains(s), "{args:?}: `{s}` not in {err}");
        }
    };
    let give = format!("give one of them, e.g. {}", seed0.display());
    refused(&["eval", exp_s], &["an experiment directory holding the runs of seeds 0", &give]);
    refused(&["eval", "nothere"], &["nothere: does not exist"]);
    let resume_hint = format!("it holds the runs of seeds 0: give one, e.g. {}", seed0.display());
    refused(&["train", "--resume", exp_s], &["is not a run directory (no run.json)", &resume_hint]);
    refused(
        &["train", "--resume", "nothere"],
        &["cannot resume nothere: the directory does not exist"],
    );
    refused(&["replay", "nothere.json"], &["nothere.json: no such episode file or run directory"]);
    refused(&["eval", "--env", "pp"], &["--policy random or --policy heuristic"]);
    refused(
        &["train", "-q", "--env", "cn3", "--steps", "40", "--seeds", "0..1"],
        &["already exists", "--resume-if-exists, which also suits --seeds"],
    );
}

/// A `config.toml` edited to another env count no longer fits the run's checkpoints: the
/// resume names the count and the key, and the file, instead of a buffer's size.
#[test]
fn a_resume_of_an_edited_env_count_names_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    ok(&tiny(tmp.path(), &["--env", "cn3", "--steps", "80", "--stop-at", "40"]));
    let run = tmp.path().join("runs/cn3_mappo/0");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("\nnum_envs = 4\n"), "{config}");
    std::fs::write(
        run.join("config.toml"),
        config.replacen("\nnum_envs = 4\n", "\nnum_envs = 2\n", 1),
    )
    .unwrap();
    let o = grdc_in(tmp.path(), &["train", "-q", "--resume", run.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("(ppo.num_envs: 4 → 2)"), "{err}");
    assert!(err.contains("checkpoints/40/trainer.json") && err.contains("config.toml"), "{err}");
}
