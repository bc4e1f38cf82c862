//! End-to-end tests of the `grdc` binary.

#[path = "cli/train.rs"]
mod train;

#[path = "cli/interrupt.rs"]
mod interrupt;

use std::path::Path;
use std::process::{Command, Output};

use grdc_run::evalfile::{Episode, EvalFile, EvalKind};
use grdc_run::metrics::{MetricsLogger, keys};
use grdc_run::rundir::{OpenMode, RunDir, RunManifest, run_path};

fn grdc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grdc")).args(args).output().expect("run grdc")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `algo` on `pp`, seed `seed`, final mean step reward ≈ `level`; without `eval/final.json`
/// when `finished` is false.
fn write_run(root: &Path, algo: &str, seed: u64, level: f64, finished: bool) {
    let exp = format!("{algo}_pp");
    let dir = run_path(root, &exp, seed);
    let mut rd =
        RunDir::open(&dir, RunManifest::new(&exp, algo, "pp", "mpe", seed, 3000), OpenMode::New)
            .unwrap();
    let mut log = MetricsLogger::create(&rd.logger_paths(), &[], 0.0).unwrap();
    let episodes = |l: f64| -> Vec<Episode> {
        (0..8)
            .map(|i| Episode {
                episode_return: 25.0 * (l + 0.01 * i as f64),
                length: 25,
                won: None,
            })
            .collect()
    };
    for k in 1..=3u64 {
        let e = EvalFile::from_episodes(
            EvalKind::Final,
            k * 1000,
            k * 1000,
            true,
            0,
            &episodes(level - 1.0 / k as f64),
        )
        .unwrap();
        let mut row = e.metric_row();
        row.set(keys::ITERATION, k as f64);
        log.log(&row, 0.0).unwrap();
    }
    if finished {
        EvalFile::from_episodes(EvalKind::Final, 3000, 3000, true, 1, &episodes(level))
            .unwrap()
            .write(&rd.eval_dir())
            .unwrap();
        // The absolute metric of GRDC's runs: half a point above its final score.
        if algo == "grdc" {
            EvalFile::from_episodes(
                EvalKind::Absolute,
                2000,
                2000,
                true,
                2,
                &episodes(level + 0.5),
            )
            .unwrap()
            .write(&rd.eval_dir())
            .unwrap();
        }
        rd.mark_completed(3000).unwrap();
    }
}

#[test]
fn report_writes_tables_and_names_missing_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    for seed in 0..2 {
        write_run(&runs, "grdc", seed, -1.3 - 0.1 * seed as f64, true);
        write_run(&runs, "mappo", seed, -2.0, seed == 0);
    }
    let out = tmp.path().join("rep");
    let runs_s = runs.to_str().unwrap();
    let out_s = out.to_str().unwrap();
    let common = ["report", runs_s, "--out", out_s, "--bootstrap-reps", "200", "--poi-reps", "50"];
    let mut args = common.to_vec();
    args.push("--paper");
    let o = grdc(&args);
    let stdout = text(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", text(&o.stderr));
    assert!(stdout.contains("| GRDC | **"), "{stdout}");
    assert!(stdout.contains("GRDC (paper)"), "{stdout}");
    assert!(stdout.contains("MAPPO on pp: no score for seed(s) 1"), "{stdout}");
    for f in [
        "report.md",
        "table.csv",
        "table.tex",
        "marl_eval.json",
        "aggregates.csv",
        "curves/pp.png",
        "curves/pp.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }

    // `--score absolute` scores GRDC by its absolute metric and names the runs without one.
    let csv = || std::fs::read_to_string(out.join("table.csv")).unwrap();
    assert!(csv().contains("grdc,pp,mpe,mean_step_reward,2,2,-1.315"), "{}", csv());
    let o = grdc(&[&common[..], &["--score", "absolute", "--no-plots"]].concat());
    let stdout = text(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", text(&o.stderr));
    assert!(stdout.contains("absolute-metric (`eval/absolute.json`)"), "{stdout}");
    assert!(stdout.contains("absolute.json: missing (needed for --score absolute)"), "{stdout}");
    assert!(csv().contains("grdc,pp,mpe,mean_step_reward,2,2,-0.815"), "{}", csv());
    assert!(csv().contains("mappo,pp,mpe,mean_step_reward,0,2,,,,0 1,ours"), "{}", csv());
    // `--seeds 0` leaves seed 1 out as a note: MAPPO's one finished seed is then complete.
    let o = grdc(&[&common[..], &["--seeds", "0", "--no-plots"]].concat());
    let stdout = text(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", text(&o.stderr));
    assert!(stdout.contains("mappo_pp/1: seed 1 is not among --seeds"), "{stdout}");
    assert!(!stdout.contains("no score for seed"), "{stdout}");
    assert!(csv().contains("mappo,pp,mpe,mean_step_reward,1,1,-1.96"), "{}", csv());
    // The bootstrap is a function of its seed.
    let aggregates = || std::fs::read(out.join("aggregates.csv")).unwrap();
    let seeded = [&common[..], &["--bootstrap-seed", "7", "--no-plots"]].concat();
    assert!(grdc(&seeded).status.success());
    let first = aggregates();
    assert!(grdc(&seeded).status.success());
    assert_eq!(aggregates(), first, "same bootstrap seed, same intervals");

    let mut strict = common.to_vec();
    strict.push("--strict");
    let o = grdc(&strict);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("incomplete"), "{}", text(&o.stderr));

    // Nothing to report: the error names the missing directory and the earlier report stays.
    let before = std::fs::read(out.join("report.md")).unwrap();
    let nothing = tmp.path().join("nothing");
    let o = grdc(&["report", nothing.to_str().unwrap(), "--out", out_s, "--no-plots"]);
    assert_eq!(o.status.code(), Some(2));
    let e = text(&o.stderr);
    assert!(e.contains("no runs found") && e.contains("nothing: does not exist"), "{e}");
    assert_eq!(std::fs::read(out.join("report.md")).unwrap(), before);
    let again = tmp.path().join("again");
    let o = grdc(&["report", out_s, "--out", again.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("no run directories"), "{}", text(&o.stderr));
    assert!(!again.exists());
}

#[test]
fn sweep_emits_scheduler_scripts() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("cell.toml");
    std::fs::write(
        &file,
        "[ppo]\nlr = 5e-4\n\n[sweep]\nalgos = [\"grdc\", \"mappo\"]\nenvs = [\"pp\"]\nseeds = \"0..1\"\n",
    )
    .unwrap();
    let f = file.to_str().unwrap();
    let o = grdc(&["sweep", f, "--emit", "slurm"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    assert!(s.contains("#SBATCH --array=0-3\n"), "{s}");
    assert!(s.contains("--algo mappo --env pp --seed 1 --out runs/cell --resume-if-exists"), "{s}");

    let script = tmp.path().join("jobs.sh");
    let o = grdc(&[
        "sweep",
        f,
        "--emit",
        "shell",
        "--out",
        script.to_str().unwrap(),
        "--grdc",
        "./grdc",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let body = std::fs::read_to_string(&script).unwrap();
    assert_eq!(body.lines().filter(|l| l.starts_with("./grdc train")).count(), 4);

    let o = grdc(&["sweep", f, "--emit", "ray"]);
    assert!(text(&o.stdout).contains("JobSubmissionClient"));

    std::fs::write(&file, "[sweep]\nalgos = [\"grdc\"]\nenvs = [\"pp\"]\nseeds = \"4..0\"\n")
        .unwrap();
    let o = grdc(&["sweep", f, "--emit", "shell"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("4..0"), "{}", text(&o.stderr));

    // Every job's configuration and env are checked before anything is emitted.
    let bad: &[(&str, &str)] = &[
        (
            "[ppo]\nlr = -1.0\n\n[sweep]\nalgos = [\"mappo\"]\nenvs = [\"pp\"]\nseeds = \"0..1\"\n",
            "sweep job 0 (mappo on pp, seed 0): ",
        ),
        (
            "[sweep]\nalgos = [\"mappo\"]\nenvs = [\"pp\", \"ppp\"]\nseeds = \"0..1\"\n",
            "sweep job 2 (mappo on ppp, seed 0): unknown environment `ppp`",
        ),
        (
            "[sweep]\nalgos = [\"mappo\"]\nenvs = [\"pp\"]\nseeds = \"0\"\nset = { \"eval.episodes\" = 0 }\n",
            "key `eval.episodes`",
        ),
        // What only the policy checks against the env: SMAC's action rules on a particle
        // task, more k-means clusters than its actions.
        (
            "[rode]\naction_rules = \"smac\"\n[sweep]\nalgos = [\"rode\"]\nenvs = [\"cn\"]\nseeds = \"0\"\n",
            "sweep job 0 (rode on cn, seed 0): rode.action_rules",
        ),
        (
            "[sweep]\nalgos = [\"rode\"]\nenvs = [\"cn\"]\nseeds = \"0\"\nset = { \"rode.n_role_clusters\" = 8 }\n",
            "8 clusters of 5 actions",
        ),
    ];
    for (body, needle) in bad {
        std::fs::write(&file, body).unwrap();
        let o = grdc(&["sweep", f, "--emit", "slurm"]);
        assert_eq!(o.status.code(), Some(2), "{body}");
        assert!(text(&o.stderr).contains(needle), "{body}: {}", text(&o.stderr));
        assert!(o.stdout.is_empty(), "{body}: a script was emitted");
    }
}

#[test]
fn replay_records_an_episode_and_reads_it_back() {
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("cn.html");
    let json = dir.path().join("cn.json");
    let (p, j) = (page.to_str().unwrap(), json.to_str().unwrap());
    let o = grdc(&["replay", "--env", "cn", "--policy", "heuristic", "--out", p, "--json", j]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(
        html.contains("\"schema\":\"grdc.replay.v1\"") && html.contains("data-frames-rendered")
    );
    let again = dir.path().join("again.html");
    let o = grdc(&["replay", j, "--out", again.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(std::fs::read_to_string(&again).unwrap(), html, "same episode, same page");
    let gif = dir.path().join("ep.GIF");
    let o = grdc(&["replay", j, "--out", gif.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF89a"), "`.gif` (any case) is a GIF");
    let o = grdc(&["replay", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("no recorded episodes"), "{}", text(&o.stderr));
    // A recorded episode has its seed: --seed would be ignored, so it is refused.
    let o = grdc(&["replay", j, "--seed", "9", "--out", again.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("--seed 9"), "{}", text(&o.stderr));
}

#[test]
fn a_reader_that_closes_standard_output_ends_the_command_quietly() {
    // `grdc list | head -1`, with the reader gone before the first line.
    for args in [&["list"][..], &["bench", "env", "--env", "pp", "--steps", "5", "--json"]] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = Command::new(env!("CARGO_BIN_EXE_grdc"))
            .args(args)
            .stdout(writer)
            .output()
            .expect("run grdc");
        assert!(out.status.success(), "{args:?}: {:?}, stderr {}", out.status, text(&out.stderr));
        assert_eq!(text(&out.stderr), "", "{args:?}");
    }
}

#[test]
fn analyse_of_a_run_without_role_data_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let o = grdc(&["analyse", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("roles.jsonl"), "{}", text(&o.stderr));
    // Nothing is left behind, not even an empty `analysis/`.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn replay_records_a_greedy_episode_from_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_str().unwrap();
    let o = grdc(&[
        "train", "--algo", "mappo", "--env", "cn", "--steps", "200", "--seed", "0", "--out", root,
        "-q",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let run = dir.path().join("cn_mappo/0");
    let json = run.join("replays/ep0.json");
    let r = run.to_str().unwrap();
    // A trained run has no recorded episodes yet: the newest checkpoint records one.
    let fallback = dir.path().join("fallback.json");
    let o = grdc(&["replay", r, "--json", fallback.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("no recorded episodes"), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("greedy, checkpoint"), "{}", text(&o.stdout));
    assert!(run.join("replays/cn_checkpoint_ep0.html").is_file());
    let o = grdc(&["replay", r, "--policy", "checkpoint", "--json", json.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("greedy, checkpoint"), "{}", text(&o.stdout));
    assert_eq!(
        std::fs::read_to_string(&fallback).unwrap(),
        std::fs::read_to_string(&json).unwrap(),
        "the fallback records what --policy checkpoint records"
    );
    let ep = grdc_run::replay::ReplayEpisode::load(&json).unwrap();
    assert_eq!((ep.env.as_str(), ep.frames.len()), ("cn", ep.spec.episode_limit));
    let o = grdc(&["replay", r]);
    assert!(o.status.success(), "reads replays/ep0.json: {}", text(&o.stderr));
    assert!(run.join("replays/ep0.html").is_file());
}

#[test]
fn shipped_experiment_files_expand_and_their_first_cell_configures() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/experiment");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 2, "experiment files in {}", dir.display());
    for f in files {
        let fs = f.to_str().unwrap();
        let o = grdc(&["sweep", fs, "--emit", "shell"]);
        assert!(o.status.success(), "{fs}: {}", text(&o.stderr));
        let jobs: Vec<String> = text(&o.stdout)
            .lines()
            .filter(|l| l.starts_with("grdc train"))
            .map(String::from)
            .collect();
        assert!(jobs.len() >= 8, "{fs}: {} jobs", jobs.len());
        // Every algorithm of the grid is a preset `grdc list` knows.
        let list = text(&grdc(&["list"]).stdout);
        for job in &jobs {
            let algo = job.split("--algo ").nth(1).unwrap().split(' ').next().unwrap();
            assert!(list.contains(&format!("  {algo}\n")), "{fs}: unknown preset {algo}");
        }
    }
}

/// The experiment files `grdc list` prints open with `-c` from any directory (the copies
/// built into the binary); a file on disk at that path wins, and other paths are files only.
#[test]
fn the_listed_experiment_files_open_from_any_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_grdc"))
            .current_dir(tmp.path())
            .args(args)
            .output()
            .unwrap()
    };
    let o = run(&["sweep", "configs/experiment/table1_mpe.toml", "--emit", "shell"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains(" train -c configs/experiment/table1_mpe.toml "),
        "{}",
        text(&o.stdout)
    );
    let o = run(&[
        "train",
        "-c",
        "configs/experiment/table1_mpe.toml",
        "--algo",
        "mappo",
        "--env",
        "nope",
        "--seed",
        "0",
    ]);
    assert!(
        text(&o.stderr).contains("unknown environment `nope`"),
        "the file was read: {}",
        text(&o.stderr)
    );
    // A file of one's own at that path is the one read.
    std::fs::create_dir_all(tmp.path().join("configs/experiment")).unwrap();
    std::fs::write(
        tmp.path().join("configs/experiment/table1_mpe.toml"),
        "[sweep]\nalgos = [\"mappo\"]\nenvs = [\"pp\"]\nseeds = \"0..1\"\n",
    )
    .unwrap();
    let o = run(&["sweep", "configs/experiment/table1_mpe.toml", "--emit", "shell"]);
    assert_eq!(text(&o.stdout).lines().filter(|l| l.contains(" train ")).count(), 2);
    for missing in ["configs/experiment/nope.toml", "elsewhere/table1_mpe.toml"] {
        let o = run(&["sweep", missing, "--emit", "shell"]);
        assert_eq!(o.status.code(), Some(2));
        assert!(text(&o.stderr).contains("cannot read sweep file"), "{}", text(&o.stderr));
    }
}
