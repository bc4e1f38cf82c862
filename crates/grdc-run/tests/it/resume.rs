//! A resumed run's metric files equal an uninterrupted run's.

use std::path::Path;

use grdc_run::atomic::CheckpointStore;
use grdc_run::metrics::{CSV_FILE, JSONL_FILE, LoggerPaths, MetricsLogger, Row, event_files, keys};
use grdc_run::tfevents::read_event_file;

fn row(k: u64) -> Row {
    Row::new(k * 100).with(keys::ITERATION, k as f64).with(keys::LOSS_VALUE, 1.0 / k as f64)
}

fn paths(dir: &Path, name: &str) -> LoggerPaths {
    LoggerPaths {
        dir: dir.to_path_buf(),
        tfevents: Some(dir.join(format!("events.out.tfevents.{name}.host"))),
    }
}

/// `(step, tags and values)` of every scalar event of every event file in `dir`.
fn scalar_events(dir: &Path) -> Vec<(i64, Vec<(String, f32)>)> {
    let mut out = Vec::new();
    for f in event_files(dir).unwrap() {
        for e in read_event_file(&f).unwrap() {
            if e.file_version.is_none() {
                out.push((e.step, e.scalars));
            }
        }
    }
    out.sort_by_key(|e| e.0);
    out
}

#[test]
fn resume_truncates_rows_past_the_checkpoint() {
    let straight = tempfile::tempdir().unwrap();
    let mut log = MetricsLogger::create(&paths(straight.path(), "1"), &["extra/x"], 0.0).unwrap();
    for k in 1..=10 {
        log.log(&row(k), k as f64).unwrap();
    }
    drop(log);

    let crashed = tempfile::tempdir().unwrap();
    let store = CheckpointStore::open(crashed.path().join("checkpoints")).unwrap();
    let mut log = MetricsLogger::create(&paths(crashed.path(), "1"), &["extra/x"], 0.0).unwrap();
    for k in 1..=7 {
        log.log(&row(k), k as f64).unwrap();
        if k == 5 {
            log.sync().unwrap();
            store.begin(500).unwrap().commit().unwrap();
        }
    }
    drop(log);
    // A crash in the middle of writing row 8.
    let mut f =
        std::fs::OpenOptions::new().append(true).open(crashed.path().join(JSONL_FILE)).unwrap();
    std::io::Write::write_all(&mut f, b"{\"env_step\":800,\"iter").unwrap();
    drop(f);

    let step = store.latest().unwrap().unwrap();
    let mut log =
        MetricsLogger::resume(&paths(crashed.path(), "2"), &["extra/x"], step, 100.0).unwrap();
    for k in 6..=10 {
        log.log(&row(k), k as f64).unwrap();
    }
    drop(log);

    for f in [JSONL_FILE, CSV_FILE] {
        assert_eq!(
            std::fs::read_to_string(straight.path().join(f)).unwrap(),
            std::fs::read_to_string(crashed.path().join(f)).unwrap(),
            "{f}"
        );
    }
    assert_eq!(scalar_events(straight.path()), scalar_events(crashed.path()));
    assert_eq!(event_files(crashed.path()).unwrap().len(), 2);
}

#[test]
fn resume_with_other_columns_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    MetricsLogger::create(&paths(dir.path(), "1"), &[], 0.0).unwrap();
    let err = MetricsLogger::resume(&paths(dir.path(), "2"), &["extra/y"], 0, 0.0).unwrap_err();
    assert!(err.to_string().contains("header does not match"), "{err}");
}

#[test]
fn a_completed_run_that_resumes_drops_its_end_of_run_evaluations() {
    use grdc_run::evalfile::{END_OF_RUN_FILES, Episode, EvalFile, EvalKind};
    use grdc_run::rundir::{OpenMode, RunDir, RunManifest, RunStatus};
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let manifest = || RunManifest::new("x", "mappo", "pp", "mpe", 0, 1000);
    let rd = RunDir::open(&dir, manifest(), OpenMode::New).unwrap();
    let eps = [Episode { episode_return: -30.0, length: 25, won: None }; 2];
    for kind in [EvalKind::Final, EvalKind::Absolute] {
        EvalFile::from_episodes(kind, 1000, 1000, true, 0, &eps)
            .unwrap()
            .write(&rd.eval_dir())
            .unwrap();
    }
    std::fs::write(rd.eval_dir().join("roles.jsonl"), "{}\n").unwrap();
    let keep = rd.eval_dir().join("notes.txt");
    std::fs::write(&keep, "mine").unwrap();
    // A running run keeps its files on resume (it has none of its own yet, nothing to drop).
    drop(rd);
    let mut rd = RunDir::open(&dir, manifest(), OpenMode::Resume).unwrap();
    assert!(END_OF_RUN_FILES.iter().all(|f| rd.eval_dir().join(f).is_file()));
    rd.mark_completed(1000).unwrap();
    drop(rd);
    let mut rd = RunDir::open(&dir, manifest(), OpenMode::Resume).unwrap();
    assert_eq!(rd.manifest().status, RunStatus::Running);
    // Opening changes nothing yet (a resume that fails to load leaves the run as it was);
    // beginning drops the old end.
    assert!(END_OF_RUN_FILES.iter().all(|f| rd.eval_dir().join(f).is_file()));
    rd.begin().unwrap();
    for f in END_OF_RUN_FILES {
        assert!(!rd.eval_dir().join(f).exists(), "{f} describes the old budget");
    }
    assert!(keep.is_file(), "other files stay");
}
