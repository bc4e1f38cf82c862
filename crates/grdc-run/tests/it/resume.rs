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
    // The end-of-run files, as a run's end writes them.
    let write_end = |rd: &RunDir| {
        let eps = [Episode { episode_return: -30.0, length: 25, won: None }; 2];
        for kind in [EvalKind::Final, EvalKind::Absolute] {
            EvalFile::from_episodes(kind, 1000, 1000, true, 0, &eps)
                .unwrap()
                .write(&rd.eval_dir())
                .unwrap();
        }
        std::fs::write(rd.eval_dir().join("roles.jsonl"), "{}\n").unwrap();
    };
    write_end(&rd);
    let keep = rd.eval_dir().join("notes.txt");
    std::fs::write(&keep, "mine").unwrap();
    // A running run with end-of-run files was killed during its final evaluations: a
    // resume (perhaps to a larger budget) drops them too, and writes them again at its end.
    drop(rd);
    let mut rd = RunDir::open(&dir, manifest(), OpenMode::Resume).unwrap();
    assert!(END_OF_RUN_FILES.iter().all(|f| rd.eval_dir().join(f).is_file()));
    rd.begin().unwrap();
    for f in END_OF_RUN_FILES {
        assert!(!rd.eval_dir().join(f).exists(), "{f} of an end cut short");
    }
    write_end(&rd);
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

/// The metric files of a run with rows 1..=7 (env steps 100..=700) and a checkpoint at
/// env step 500, as a run leaves them.
fn logged_to_700(dir: &Path) -> u64 {
    let mut log = MetricsLogger::create(&paths(dir, "1"), &[], 0.0).unwrap();
    for k in 1..=7 {
        log.log(&row(k), k as f64).unwrap();
    }
    500
}

/// The content of the two metric files in `dir`.
fn metric_files(dir: &Path) -> [String; 2] {
    [JSONL_FILE, CSV_FILE].map(|f| std::fs::read_to_string(dir.join(f)).unwrap())
}

/// A crash can tear only the last line, a row after the checkpoint: it is dropped, and
/// said so naming the file and the line.
#[test]
fn a_torn_last_line_after_the_checkpoint_is_dropped_and_said_so() {
    let dir = tempfile::tempdir().unwrap();
    let step = logged_to_700(dir.path());
    for f in [JSONL_FILE, CSV_FILE] {
        let mut file = std::fs::OpenOptions::new().append(true).open(dir.path().join(f)).unwrap();
        std::io::Write::write_all(&mut file, b"800,8").unwrap();
    }
    let log = MetricsLogger::resume(&paths(dir.path(), "2"), &[], step, 1.0).unwrap();
    let notes = log.notes();
    assert_eq!(notes.len(), 2, "{notes:?}");
    assert!(notes[0].contains("metrics.jsonl: dropped its unterminated last line 8"), "{notes:?}");
    assert!(notes[1].contains("metrics.csv: dropped its unterminated last line 9"), "{notes:?}");
    let [jsonl, csv] = metric_files(dir.path());
    assert_eq!((jsonl.lines().count(), csv.lines().count()), (5, 6));
    let clean = tempfile::tempdir().unwrap();
    logged_to_700(clean.path());
    let log = MetricsLogger::resume(&paths(clean.path(), "2"), &[], step, 1.0).unwrap();
    assert!(log.notes().is_empty());
}

/// The event files are said the same of: a torn last record (after the checkpoint) is
/// dropped, and no event file left with the scalars up to the checkpoint is named.
#[test]
fn a_torn_or_missing_event_file_is_said_so() {
    let dir = tempfile::tempdir().unwrap();
    let step = logged_to_700(dir.path());
    let files = event_files(dir.path()).unwrap();
    assert_eq!(files.len(), 1);
    let mut file = std::fs::OpenOptions::new().append(true).open(&files[0]).unwrap();
    std::io::Write::write_all(&mut file, &[7, 0, 0]).unwrap();
    drop(file);
    let log = MetricsLogger::resume(&paths(dir.path(), "2"), &[], step, 1.0).unwrap();
    assert_eq!(log.notes().len(), 1, "{:?}", log.notes());
    assert!(log.notes()[0].contains("a partial last record (a write cut short) was dropped"));
    drop(log);
    let gone = tempfile::tempdir().unwrap();
    let step = logged_to_700(gone.path());
    for f in event_files(gone.path()).unwrap() {
        std::fs::remove_file(f).unwrap();
    }
    let log = MetricsLogger::resume(&paths(gone.path(), "2"), &[], step, 1.0).unwrap();
    assert_eq!(log.notes().len(), 1, "{:?}", log.notes());
    assert!(
        log.notes()[0].contains("holds the scalars up to env step 500 (deleted or cut short)"),
        "{:?}",
        log.notes()
    );
}

/// Damage before the checkpoint is refused naming the file (and the line), and no file
/// changes: a file cut inside or after a row before the checkpoint (the rows up to it were
/// flushed before it was written, so no crash leaves that), and a corrupt line.
#[test]
fn metric_files_damaged_before_the_checkpoint_are_refused_unchanged() {
    type Damage = fn(&str) -> String;
    let cut_in_row_3: Damage = |t| t[..t.match_indices('\n').nth(1).unwrap().0 + 10].to_string();
    let cut_after_row_4: Damage = |t| t[..=t.match_indices('\n').nth(3).unwrap().0].to_string();
    let bad_line_2: Damage = |t| t.replacen("\n200,2,", "\n200,2,x", 1);
    let cases: [(&str, Damage, &str); 5] = [
        (JSONL_FILE, cut_in_row_3, "metrics.jsonl: its last row up to the checkpoint, line 2"),
        (JSONL_FILE, cut_after_row_4, "line 4, is at env step 400"),
        (CSV_FILE, cut_after_row_4, "metrics.csv: its last row up to the checkpoint, line 4"),
        (CSV_FILE, bad_line_2, "metrics.csv:3: bad value \"x\""),
        (JSONL_FILE, |t| t.replacen("\"iteration\":2", "\"iteration\":2x", 1), "metrics.jsonl:2:"),
    ];
    for (file, damage, says) in cases {
        let dir = tempfile::tempdir().unwrap();
        let step = logged_to_700(dir.path());
        let path = dir.path().join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, damage(&text)).unwrap();
        let before = metric_files(dir.path());
        let err = MetricsLogger::resume(&paths(dir.path(), "2"), &[], step, 1.0).unwrap_err();
        assert!(err.to_string().contains(says), "{file}: {err}");
        assert_eq!(metric_files(dir.path()), before, "{file}: {err}");
    }
}

/// An event file with a damaged record is refused before any metric file changes (the
/// JSONL and CSV rows after the checkpoint stay, as does every event file).
#[test]
fn a_damaged_event_file_is_refused_before_any_file_changes() {
    let dir = tempfile::tempdir().unwrap();
    let step = logged_to_700(dir.path());
    let tf = paths(dir.path(), "1").tfevents.unwrap();
    let mut bytes = std::fs::read(&tf).unwrap();
    // A byte inside the data of the second record (the first is `file_version`).
    let first = 12 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize + 4;
    bytes[first + 14] ^= 0x40;
    std::fs::write(&tf, &bytes).unwrap();
    let before = metric_files(dir.path());
    let err = MetricsLogger::resume(&paths(dir.path(), "2"), &[], step, 1.0).unwrap_err();
    assert!(err.to_string().contains(tf.to_str().unwrap()), "{err}");
    assert_eq!(metric_files(dir.path()), before, "{err}");
    assert_eq!(std::fs::read(&tf).unwrap(), bytes);
    assert!(!paths(dir.path(), "2").tfevents.unwrap().exists(), "no new event file");
    let err = MetricsLogger::restart(&paths(dir.path(), "2"), &[], 1.0).err().unwrap();
    assert!(err.to_string().contains(tf.to_str().unwrap()), "{err}");
    assert_eq!(metric_files(dir.path()), before, "restart: {err}");
}
