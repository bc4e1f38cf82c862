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
/// Hidden directories and `checkpoints/` are not descended into.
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
        walk(r, &mut out, problems, 0);
    }
    out.sort();
    out.dedup();
    out
}

/// Load one run, recording every missing or corrupt part as a problem.
pub fn load_run(dir: &Path, problems: &mut Vec<Problem>) -> Option<RunRecord> {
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
    let final_eval = load_eval(FINAL_JSON, true, problems);
    let absolute_eval = load_eval(ABSOLUTE_JSON, false, problems);
    let jsonl = dir.join(JSONL_FILE);
    let rows = if jsonl.exists() {
        match read_jsonl(&jsonl) {
            Ok((rows, bad)) => {
                for b in bad {
                    problems.push(Problem {
                        path: b.path.clone(),
                        message: format!("line {}: {} (line skipped)", b.line, b.message),
                    });
                }
                rows
            }
            Err(e) => {
                problems.push(Problem { path: jsonl, message: format!("unreadable: {e}") });
                Vec::new()
            }
        }
    } else {
        problems.push(Problem {
            path: jsonl,
            message: "missing (no learning curve for this run)".into(),
        });
        Vec::new()
    };
    Some(RunRecord { dir: dir.to_path_buf(), manifest, config, final_eval, absolute_eval, rows })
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
