//! Finding runs under directories and loading what each one has.

use std::path::{Path, PathBuf};

use crate::evalfile::{ABSOLUTE_JSON, EvalFile, FINAL_JSON};
use crate::metrics::{JSONL_FILE, Row, read_jsonl};
use crate::rundir::{CONFIG_TOML, EVAL_DIR, RUN_JSON, RunManifest, RunStatus};

/// Something missing or wrong in the scanned runs; reports list all of them.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Problem {
    /// The file or directory concerned.
    pub path: PathBuf,
    /// What is missing or wrong.
    pub message: String,
}

/// The problem of a directory given to the report that holds no run.
pub const HOLDS_NO_RUN: &str = "holds no run (no run directories with a run.json below it)";

/// One scanned run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// The run directory.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: RunManifest,
    /// Its resolved `config.toml`, if present and readable.
    pub config: Option<toml::Table>,
    /// `eval/final.json`, if present and valid.
    pub final_eval: Option<EvalFile>,
    /// `eval/absolute.json`, if present and valid.
    pub absolute_eval: Option<EvalFile>,
    /// The valid rows of `metrics.jsonl` (empty if missing).
    pub rows: Vec<Row>,
}

/// Every directory holding a `run.json` below (or at) `roots`, sorted, without duplicates.
/// Hidden directories and `checkpoints/` are not descended into. A root that does not
/// exist, and one that exists but holds no run, is a problem.
pub fn find_runs(roots: &[PathBuf], problems: &mut Vec<Problem>) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>, problems: &mut Vec<Problem>, depth: usize) {
        if dir.join(RUN_JSON).is_file() {
            out.push(dir.to_path_buf());
            return;
        }
        if depth > 16 {
            return;
        }
        let rd = match std::fs::read_dir(dir) {
            Ok(rd) => rd,
            Err(e) => {
                problems.push(Problem {
                    path: dir.to_path_buf(),
                    message: format!("cannot read directory: {e}"),
                });
                return;
            }
        };
        let mut subs: Vec<PathBuf> = rd
            .filter_map(Result::ok)
            .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
            .filter(|e| {
                let n = e.file_name();
                let n = n.to_string_lossy();
                !n.starts_with('.') && n != "checkpoints"
            })
            .map(|e| e.path())
            .collect();
        subs.sort();
        for s in subs {
            walk(&s, out, problems, depth + 1);
        }
    }
    let mut out = Vec::new();
    for r in roots {
        if !r.exists() {
            problems.push(Problem { path: r.clone(), message: "does not exist".into() });
            continue;
        }
        let (runs_before, problems_before) = (out.len(), problems.len());
        walk(r, &mut out, problems, 0);
        let unreadable = problems[problems_before..].iter().any(|p| p.path == *r);
        if out.len() == runs_before && !unreadable {
            problems.push(Problem { path: r.clone(), message: HOLDS_NO_RUN.into() });
        }
    }
    out.sort();
    out.dedup();
    out
}

/// Load one run, recording every missing or corrupt part as a problem. `notes` gets what
/// is worth saying but missing nothing: the torn last line of `metrics.jsonl` of a run
/// that is still running (a partial write).
pub fn load_run(
    dir: &Path,
    problems: &mut Vec<Problem>,
    notes: &mut Vec<Problem>,
) -> Option<RunRecord> {
    let manifest = match RunManifest::read(&dir.join(RUN_JSON)) {
        Ok(m) => m,
        Err(e) => {
            problems.push(Problem {
                path: dir.join(RUN_JSON),
                message: format!("unreadable manifest, run skipped: {e}"),
            });
            return None;
        }
    };
    match manifest.status {
        RunStatus::Completed => {}
        RunStatus::Running => problems.push(Problem {
            path: dir.to_path_buf(),
            message: format!(
                "run not finished (status running, env_step {} of {}): still training, or \
                 stopped (interrupted, --stop-at, killed); `grdc train --resume {}` continues it",
                manifest.env_step,
                manifest.total_steps,
                dir.display()
            ),
        }),
        RunStatus::Failed => problems.push(Problem {
            path: dir.to_path_buf(),
            message: format!(
                "run failed: {}",
                manifest.error.as_deref().unwrap_or("no error recorded")
            ),
        }),
    }
    let load_eval = |name: &str, required: bool, problems: &mut Vec<Problem>| {
        let p = dir.join(EVAL_DIR).join(name);
        if !p.exists() {
            if required {
                problems.push(Problem { path: p, message: "missing".into() });
            }
            return None;
        }
        match EvalFile::read(&p) {
            Ok(f) => Some(f),
            Err(e) => {
                problems.push(Problem { path: p, message: format!("unreadable: {e}") });
                None
            }
        }
    };
    let config = load_config(dir, problems);
    let finished = manifest.status == RunStatus::Completed;
    // An unfinished run's end-of-run files are those of an end a crash cut short (a kill
    // during the final evaluations), perhaps at a budget a resume has since extended: they
    // do not score the run. Its status is a problem already; a missing file is not another.
    let load_end = |name: &str, problems: &mut Vec<Problem>| {
        let file = load_eval(name, finished && name == FINAL_JSON, problems)?;
        if finished {
            return Some(file);
        }
        problems.push(Problem {
            path: dir.join(EVAL_DIR).join(name),
            message: format!(
                "of env step {}, written by an end the run has not completed: not scored",
                file.env_step
            ),
        });
        None
    };
    let final_eval = load_end(FINAL_JSON, problems);
    let absolute_eval = load_end(ABSOLUTE_JSON, problems);
    let running = manifest.status == RunStatus::Running;
    let rows = metrics_lines(&dir.join(JSONL_FILE), running, problems, notes);
    Some(RunRecord { dir: dir.to_path_buf(), manifest, config, final_eval, absolute_eval, rows })
}

/// The valid rows of a run's `metrics.jsonl`; every corrupt line is a problem, except the
/// torn (unterminated) last line of a run that is `running`, which is a note: a run still
/// training, or stopped mid-write, leaves one as a matter of course.
fn metrics_lines(
    jsonl: &Path,
    running: bool,
    problems: &mut Vec<Problem>,
    notes: &mut Vec<Problem>,
) -> Vec<Row> {
    if !jsonl.exists() {
        problems.push(Problem {
            path: jsonl.to_path_buf(),
            message: "missing (no learning curve for this run)".into(),
        });
        return Vec::new();
    }
    match read_jsonl(jsonl) {
        Ok((rows, bad)) => {
            for b in bad {
                if running && b.torn {
                    notes.push(Problem {
                        path: b.path.clone(),
                        message: format!(
                            "line {}: the last line is cut off, a partial write of a run still \
                             running (not used)",
                            b.line
                        ),
                    });
                } else {
                    problems.push(Problem {
                        path: b.path.clone(),
                        message: format!("line {}: {} (line skipped)", b.line, b.message),
                    });
                }
            }
            rows
        }
        Err(e) => {
            problems
                .push(Problem { path: jsonl.to_path_buf(), message: format!("unreadable: {e}") });
            Vec::new()
        }
    }
}

/// The run's `config.toml` as a table; missing or unreadable is a problem (its seeds'
/// configurations are then not compared).
fn load_config(dir: &Path, problems: &mut Vec<Problem>) -> Option<toml::Table> {
    let path = dir.join(CONFIG_TOML);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) => {
            problems.push(Problem { path, message: format!("unreadable ({e}): not compared") });
            return None;
        }
    };
    match text.parse::<toml::Table>() {
        Ok(t) => Some(t),
        Err(e) => {
            problems.push(Problem { path, message: format!("not TOML ({e}): not compared") });
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_root_without_runs_is_named_once() {
        let tmp = tempfile::tempdir().unwrap();
        let (runs, empty, gone) =
            (tmp.path().join("runs"), tmp.path().join("empty"), tmp.path().join("gone"));
        std::fs::create_dir_all(runs.join("a/0")).unwrap();
        std::fs::write(runs.join("a/0").join(RUN_JSON), "{}").unwrap();
        std::fs::create_dir_all(empty.join("sub")).unwrap();
        let mut problems = Vec::new();
        let found = find_runs(&[runs.clone(), empty.clone(), gone.clone()], &mut problems);
        assert_eq!(found, vec![runs.join("a/0")]);
        assert_eq!(
            problems,
            vec![
                Problem { path: empty, message: HOLDS_NO_RUN.into() },
                Problem { path: gone, message: "does not exist".into() },
            ]
        );
    }

    #[test]
    fn a_torn_last_line_is_told_apart_from_a_corrupt_one() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join(JSONL_FILE);
        std::fs::write(&p, "{\"env_step\":1}\n{\"env_step\":2,\"x\":1}\n{\"env_st").unwrap();
        let (mut problems, mut notes) = (Vec::new(), Vec::new());
        assert_eq!(metrics_lines(&p, true, &mut problems, &mut notes).len(), 2);
        assert!(problems.is_empty(), "{problems:?}");
        assert!(notes[0].message.starts_with("line 3: the last line is cut off"), "{notes:?}");
        let (mut problems, mut notes) = (Vec::new(), Vec::new());
        metrics_lines(&p, false, &mut problems, &mut notes);
        assert!(notes.is_empty() && problems[0].message.contains("invalid JSON"), "{problems:?}");
        // A corrupt line inside the file of a running run stays a problem.
        std::fs::write(&p, "{\"env_step\":1,\"x\":\"oops\"}\n{\"env_step\":2}\n").unwrap();
        let (mut problems, mut notes) = (Vec::new(), Vec::new());
        metrics_lines(&p, true, &mut problems, &mut notes);
        assert!(notes.is_empty() && problems[0].message.starts_with("line 1:"), "{problems:?}");
    }
}
