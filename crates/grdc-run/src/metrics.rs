//! Scalar metrics: one row per training iteration (and per evaluation), written to
//! `metrics.jsonl`, `metrics.csv` and a TensorBoard event file.
//!
//! The column set is fixed when the logger is created: the standard keys of [`keys`] plus
//! algorithm-specific extras registered at creation. Logging a key outside that set is an
//! error, so the CSV header never changes mid-run. Every row carries `env_step`; absent
//! values are empty CSV cells and absent JSON members. Non-finite values are written as
//! `null` in JSON and `NaN`/`inf`/`-inf` in CSV; they are not sent to TensorBoard.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::tfevents::{EventWriter, TfEventsError};

/// The standard metric keys (documented in `docs/run-directory.md`).
pub mod keys {
    /// Environment steps so far (all envs × steps; one step of one env counts once).
    pub const ENV_STEP: &str = "env_step";
    /// Training iterations (rollout + update) so far.
    pub const ITERATION: &str = "iteration";
    /// Wall-clock seconds since the run started (excluding time before a resume).
    pub const WALL_S: &str = "wall_s";
    /// Env steps per second over the last iteration.
    pub const SPS: &str = "sps";
    /// Mean team return of training episodes finished in the iteration.
    pub const TRAIN_EPISODE_RETURN: &str = "train/episode_return";
    /// Mean of (team return / length) over those episodes.
    pub const TRAIN_MEAN_STEP_REWARD: &str = "train/mean_step_reward";
    /// Fraction of those episodes won (combat tasks).
    pub const TRAIN_WIN_RATE: &str = "train/win_rate";
    /// Mean length of those episodes.
    pub const TRAIN_EPISODE_LENGTH: &str = "train/episode_length";
    /// PPO clipped surrogate loss (mean over minibatches).
    pub const LOSS_POLICY: &str = "loss/policy";
    /// Value loss.
    pub const LOSS_VALUE: &str = "loss/value";
    /// Policy entropy.
    pub const LOSS_ENTROPY: &str = "loss/entropy";
    /// Approximate KL between old and new policy.
    pub const LOSS_APPROX_KL: &str = "loss/approx_kl";
    /// Fraction of samples whose ratio was clipped.
    pub const LOSS_CLIP_FRAC: &str = "loss/clip_frac";
    /// Actor gradient norm before clipping.
    pub const GRAD_ACTOR_NORM: &str = "grad/actor_norm";
    /// Critic gradient norm before clipping.
    pub const GRAD_CRITIC_NORM: &str = "grad/critic_norm";
    /// Mean team return of the greedy evaluation episodes.
    pub const EVAL_EPISODE_RETURN: &str = "eval/episode_return";
    /// Mean step reward of the evaluation episodes (the particle-task metric).
    pub const EVAL_MEAN_STEP_REWARD: &str = "eval/mean_step_reward";
    /// Half-width of the 95% Student-t CI of `eval/mean_step_reward` over episodes.
    pub const EVAL_MEAN_STEP_REWARD_CI95: &str = "eval/mean_step_reward_ci95";
    /// Win rate of the evaluation episodes (the combat-task metric), in `[0, 1]`.
    pub const EVAL_WIN_RATE: &str = "eval/win_rate";
    /// Half-width of the 95% CI of `eval/win_rate` over episodes.
    pub const EVAL_WIN_RATE_CI95: &str = "eval/win_rate_ci95";
    /// Mean length of the evaluation episodes.
    pub const EVAL_EPISODE_LENGTH: &str = "eval/episode_length";
    /// Number of active (unpruned) roles (role-based methods).
    pub const ROLES_ACTIVE: &str = "roles/active";

    /// Every standard key, in CSV column order.
    pub const STANDARD: &[&str] = &[
        ENV_STEP,
        ITERATION,
        WALL_S,
        SPS,
        TRAIN_EPISODE_RETURN,
        TRAIN_MEAN_STEP_REWARD,
        TRAIN_WIN_RATE,
        TRAIN_EPISODE_LENGTH,
        LOSS_POLICY,
        LOSS_VALUE,
        LOSS_ENTROPY,
        LOSS_APPROX_KL,
        LOSS_CLIP_FRAC,
        GRAD_ACTOR_NORM,
        GRAD_CRITIC_NORM,
        EVAL_EPISODE_RETURN,
        EVAL_MEAN_STEP_REWARD,
        EVAL_MEAN_STEP_REWARD_CI95,
        EVAL_WIN_RATE,
        EVAL_WIN_RATE_CI95,
        EVAL_EPISODE_LENGTH,
        ROLES_ACTIVE,
    ];

    /// Keys written as integers in JSON.
    pub const INTEGER: &[&str] = &[ENV_STEP, ITERATION];
}

/// File names inside a run directory.
pub const JSONL_FILE: &str = "metrics.jsonl";
/// CSV file name.
pub const CSV_FILE: &str = "metrics.csv";

/// Errors of metric logging.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// I/O on `path` failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A key was not registered when the logger was created.
    #[error("metric key `{key}` is not registered (standard keys plus extras given at creation)")]
    UnknownKey {
        /// The key.
        key: String,
    },
    /// An extra key clashes with a standard one, or is repeated, or is malformed.
    #[error("invalid extra metric key `{key}`: {reason}")]
    BadExtraKey {
        /// The key.
        key: String,
        /// Why.
        reason: String,
    },
    /// On resume, the existing CSV header differs from the logger's columns.
    #[error(
        "{path}: header does not match the registered metric keys (found `{found}`, expected `{expected}`)"
    )]
    HeaderMismatch {
        /// The CSV file.
        path: PathBuf,
        /// The header found.
        found: String,
        /// The header expected.
        expected: String,
    },
    /// A line of a metrics file cannot be parsed.
    #[error("{path}:{line}: {message}")]
    CorruptLine {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// On resume, a metrics file holds no row at the checkpoint's env step: rows logged
    /// before the checkpoint are missing (the file was cut or edited), and appending to it
    /// would leave a gap in the run's history.
    #[error(
        "{path}: {found}, but the run resumes from its checkpoint at env step {env_step}, whose \
         row was written before the checkpoint: rows are missing (the file was cut or edited); \
         nothing was changed"
    )]
    MissingRows {
        /// The file.
        path: PathBuf,
        /// Where its rows end (`the last row, line 3, is at env step 40`).
        found: String,
        /// The env step of the checkpoint.
        env_step: u64,
    },
    /// The TensorBoard writer failed.
    #[error(transparent)]
    TfEvents(#[from] TfEventsError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> MetricsError + '_ {
    move |source| MetricsError::Io { path: path.to_path_buf(), source }
}

/// One row of metrics at `env_step`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Row {
    /// The env step the row belongs to.
    pub env_step: u64,
    /// Key → value (any registered key except `env_step`).
    pub values: BTreeMap<String, f64>,
}

impl Row {
    /// An empty row at `env_step`.
    pub fn new(env_step: u64) -> Self {
        Self { env_step, values: BTreeMap::new() }
    }

    /// Set `key` to `value` (builder style).
    pub fn with(mut self, key: &str, value: f64) -> Self {
        self.values.insert(key.to_string(), value);
        self
    }

    /// Set `key` to `value`.
    pub fn set(&mut self, key: &str, value: f64) {
        self.values.insert(key.to_string(), value);
    }

    /// Value of `key` (`env_step` included).
    pub fn get(&self, key: &str) -> Option<f64> {
        if key == keys::ENV_STEP {
            Some(self.env_step as f64)
        } else {
            self.values.get(key).copied()
        }
    }
}

/// Where the logger writes.
#[derive(Debug, Clone)]
pub struct LoggerPaths {
    /// Directory holding `metrics.jsonl` and `metrics.csv`.
    pub dir: PathBuf,
    /// The TensorBoard event file to create (or `None` for no TensorBoard output).
    pub tfevents: Option<PathBuf>,
}

/// Writes rows to JSONL, CSV and TensorBoard. Each [`MetricsLogger::log`] flushes, so a
/// crash loses at most the row being written (a partial last line, which
/// [`MetricsLogger::resume`] drops).
#[derive(Debug)]
pub struct MetricsLogger {
    columns: Vec<String>,
    jsonl_path: PathBuf,
    csv_path: PathBuf,
    jsonl: BufWriter<File>,
    csv: BufWriter<File>,
    tb: Option<EventWriter>,
    notes: Vec<String>,
}

/// The column list: standard keys then `extra` (validated).
pub fn columns_with(extra: &[&str]) -> Result<Vec<String>, MetricsError> {
    let mut cols: Vec<String> = keys::STANDARD.iter().map(|s| (*s).to_string()).collect();
    for &k in extra {
        let bad = |reason: &str| MetricsError::BadExtraKey {
            key: k.to_string(),
            reason: reason.to_string(),
        };
        if k.is_empty() || k.contains(',') || k.contains('"') || k.chars().any(char::is_whitespace)
        {
            return Err(bad("keys are non-empty and contain no comma, quote or whitespace"));
        }
        if cols.iter().any(|c| c == k) {
            return Err(bad("already registered"));
        }
        cols.push(k.to_string());
    }
    Ok(cols)
}

impl MetricsLogger {
    /// Create fresh metric files (existing ones are replaced) with the standard columns plus
    /// `extra`, and write the CSV header.
    pub fn create(
        paths: &LoggerPaths,
        extra: &[&str],
        wall_time: f64,
    ) -> Result<Self, MetricsError> {
        let columns = columns_with(extra)?;
        let jsonl_path = paths.dir.join(JSONL_FILE);
        let csv_path = paths.dir.join(CSV_FILE);
        let jsonl = File::create(&jsonl_path).map_err(io(&jsonl_path))?;
        let mut csv = BufWriter::new(File::create(&csv_path).map_err(io(&csv_path))?);
        writeln!(csv, "{}", columns.join(",")).map_err(io(&csv_path))?;
        csv.flush().map_err(io(&csv_path))?;
        let tb =
            paths.tfevents.as_deref().map(|p| EventWriter::create(p, wall_time)).transpose()?;
        Ok(Self {
            columns,
            jsonl_path,
            csv_path,
            jsonl: BufWriter::new(jsonl),
            csv,
            tb,
            notes: Vec::new(),
        })
    }

    /// [`MetricsLogger::create`] in a run directory that may hold the rows of an attempt
    /// that stopped before its first checkpoint: `metrics.jsonl` and `metrics.csv` start
    /// empty, and every existing `events.out.tfevents.*` file loses its rows, so the files
    /// end up as those of a run that started now.
    pub fn restart(
        paths: &LoggerPaths,
        extra: &[&str],
        wall_time: f64,
    ) -> Result<Self, MetricsError> {
        // Every event file is read and checked, and the columns too, before the first file
        // changes. Every row has `env_step ≥ 1`: keeping the rows up to 0 keeps none.
        let mut events = Vec::new();
        for tf in event_files(&paths.dir)? {
            let kept = crate::tfevents::kept_records(&tf, 0)?;
            events.push((tf, kept));
        }
        columns_with(extra)?;
        for (tf, kept) in events {
            crate::tfevents::write_event_file(&tf, &kept)?;
        }
        Self::create(paths, extra, wall_time)
    }

    /// Reopen the metric files of a run resumed from the checkpoint at `env_step`: rows
    /// with a larger `env_step` (logged after that checkpoint) and a partial last line are
    /// removed first, from JSONL, CSV and every `events.out.tfevents.*` file in `dir`, so
    /// the files end up as those of an uninterrupted run. A new event file is then started
    /// at `paths.tfevents`.
    ///
    /// The rows up to the checkpoint were flushed to disk before it was written, so a crash
    /// can tear only a row after it, the last line. Such a line is dropped and said so in
    /// [`MetricsLogger::notes`]. Anything else is damage and refused before any file
    /// changes: a complete line that does not parse ([`MetricsError::CorruptLine`], naming
    /// the file and line), and a file without the row of the checkpoint's step
    /// ([`MetricsError::MissingRows`]; an `env_step` of 0 needs no row).
    pub fn resume(
        paths: &LoggerPaths,
        extra: &[&str],
        env_step: u64,
        wall_time: f64,
    ) -> Result<Self, MetricsError> {
        let columns = columns_with(extra)?;
        let jsonl_path = paths.dir.join(JSONL_FILE);
        let csv_path = paths.dir.join(CSV_FILE);
        // Every file is read and checked before the first one changes.
        let jsonl_kept = kept_jsonl(&jsonl_path, env_step)?;
        let csv_kept = kept_csv(&csv_path, &columns, env_step)?;
        let mut events = Vec::new();
        for tf in event_files(&paths.dir)? {
            let kept = crate::tfevents::kept_events(&tf, env_step as i64)?;
            events.push((tf, kept));
        }
        let mut notes: Vec<String> =
            [&jsonl_kept, &csv_kept].iter().filter_map(|k| k.note.clone()).collect();
        notes.extend(events_notes(paths, &events, env_step));
        rewrite(&jsonl_path, &jsonl_kept.text)?;
        rewrite(&csv_path, &csv_kept.text)?;
        for (tf, kept) in events {
            crate::tfevents::write_event_file(&tf, &kept.bytes)?;
        }
        let open = |p: &Path| OpenOptions::new().append(true).open(p).map_err(io(p));
        let jsonl = BufWriter::new(open(&jsonl_path)?);
        let csv = BufWriter::new(open(&csv_path)?);
        let tb =
            paths.tfevents.as_deref().map(|p| EventWriter::create(p, wall_time)).transpose()?;
        Ok(Self { columns, jsonl_path, csv_path, jsonl, csv, tb, notes })
    }

    /// What [`MetricsLogger::resume`] dropped besides the rows after the checkpoint: one
    /// sentence per torn last line (empty for a new logger).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The CSV columns.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Append `row` (timestamped `wall_time` in TensorBoard) to all outputs and flush.
    pub fn log(&mut self, row: &Row, wall_time: f64) -> Result<(), MetricsError> {
        for k in row.values.keys() {
            if k == keys::ENV_STEP || !self.columns.iter().any(|c| c == k) {
                return Err(MetricsError::UnknownKey { key: k.clone() });
            }
        }
        let json = row_to_json(&self.columns, row);
        writeln!(self.jsonl, "{json}").map_err(io(&self.jsonl_path))?;
        self.jsonl.flush().map_err(io(&self.jsonl_path))?;
        writeln!(self.csv, "{}", row_to_csv(&self.columns, row)).map_err(io(&self.csv_path))?;
        self.csv.flush().map_err(io(&self.csv_path))?;
        if let Some(tb) = &mut self.tb {
            let scalars: Vec<(&str, f32)> = row
                .values
                .iter()
                .filter(|(_, v)| v.is_finite())
                .map(|(k, v)| (k.as_str(), *v as f32))
                .collect();
            tb.add_scalars(row.env_step as i64, wall_time, &scalars)?;
            tb.flush()?;
        }
        Ok(())
    }

    /// Flush and `fsync` all files (call before publishing a checkpoint).
    pub fn sync(&mut self) -> Result<(), MetricsError> {
        self.jsonl.flush().map_err(io(&self.jsonl_path))?;
        self.jsonl.get_ref().sync_all().map_err(io(&self.jsonl_path))?;
        self.csv.flush().map_err(io(&self.csv_path))?;
        self.csv.get_ref().sync_all().map_err(io(&self.csv_path))?;
        if let Some(tb) = &mut self.tb {
            tb.sync()?;
        }
        Ok(())
    }
}

/// What a resume from the checkpoint at `env_step` says of the run's event files: a torn
/// last record dropped (as a torn last line of the JSONL), and, for a run that writes
/// event files, none holding the row of the checkpoint's step (deleted or cut short):
/// TensorBoard then lacks what came before.
fn events_notes(
    paths: &LoggerPaths,
    events: &[(PathBuf, crate::tfevents::KeptEvents)],
    env_step: u64,
) -> Vec<String> {
    let mut notes: Vec<String> = events
        .iter()
        .filter(|(_, k)| k.torn)
        .map(|(tf, _)| {
            format!("{}: a partial last record (a write cut short) was dropped", tf.display())
        })
        .collect();
    let holds = events.iter().any(|(_, k)| k.last_step == Some(env_step as i64));
    if paths.tfevents.is_some() && env_step > 0 && !holds {
        notes.push(format!(
            "no event file in {} holds the scalars up to env step {env_step} (deleted or cut \
             short): TensorBoard shows this run from there on",
            paths.dir.display()
        ));
    }
    notes
}

/// The `events.out.tfevents.*` files directly in `dir`, sorted by name.
pub fn event_files(dir: &Path) -> Result<Vec<PathBuf>, MetricsError> {
    let mut out = Vec::new();
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(source) => return Err(MetricsError::Io { path: dir.to_path_buf(), source }),
    };
    for e in rd {
        let e = e.map_err(io(dir))?;
        if e.file_name().to_string_lossy().starts_with("events.out.tfevents.") {
            out.push(e.path());
        }
    }
    out.sort();
    Ok(out)
}

fn fmt_number(key: &str, v: f64) -> String {
    if keys::INTEGER.contains(&key) && v.is_finite() && v.fract() == 0.0 && v.abs() < 9.0e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

fn row_to_json(columns: &[String], row: &Row) -> String {
    // Members in column order (serde_json's map would sort them).
    let mut out = format!("{{\"{}\":{}", keys::ENV_STEP, row.env_step);
    for c in columns.iter().filter(|c| c.as_str() != keys::ENV_STEP) {
        if let Some(&v) = row.values.get(c) {
            let value = if !v.is_finite() {
                String::from("null")
            } else if keys::INTEGER.contains(&c.as_str()) && v.fract() == 0.0 && v.abs() < 9.0e15 {
                format!("{}", v as i64)
            } else {
                serde_json::Value::from(v).to_string()
            };
            out.push(',');
            out.push_str(&serde_json::Value::from(c.as_str()).to_string());
            out.push(':');
            out.push_str(&value);
        }
    }
    out.push('}');
    out
}

fn row_to_csv(columns: &[String], row: &Row) -> String {
    let cells: Vec<String> = columns
        .iter()
        .map(|c| match row.get(c) {
            Some(v) => fmt_number(c, v),
            None => String::new(),
        })
        .collect();
    cells.join(",")
}

/// Parse one JSONL metrics line into a row (null values become NaN).
pub fn parse_jsonl_line(line: &str) -> Result<Row, String> {
    let v: serde_json::Value =
        serde_json::from_str(line).map_err(|e| format!("invalid JSON: {e}"))?;
    let obj = v.as_object().ok_or("not a JSON object")?;
    let step = obj
        .get(keys::ENV_STEP)
        .and_then(serde_json::Value::as_u64)
        .ok_or("missing or non-integer `env_step`")?;
    let mut row = Row::new(step);
    for (k, v) in obj {
        if k == keys::ENV_STEP {
            continue;
        }
        let x = match v {
            serde_json::Value::Null => f64::NAN,
            serde_json::Value::Number(n) => {
                n.as_f64().ok_or_else(|| format!("`{k}`: not a number"))?
            }
            _ => return Err(format!("`{k}`: expected a number or null")),
        };
        row.values.insert(k.clone(), x);
    }
    Ok(row)
}

/// A problem found while reading a metrics file (the line is skipped).
#[derive(Debug, Clone, PartialEq)]
pub struct LineProblem {
    /// The file.
    pub path: PathBuf,
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub message: String,
    /// Whether this is the file's unterminated last line (a write cut off, or still under
    /// way), whatever it holds.
    pub torn: bool,
}

/// Read `metrics.jsonl`, returning the good rows and a problem per corrupt line. An
/// unterminated last line (a crash mid-write) is reported too.
pub fn read_jsonl(path: &Path) -> Result<(Vec<Row>, Vec<LineProblem>), MetricsError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let mut rows = Vec::new();
    let mut problems = Vec::new();
    let terminated = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let partial = i + 1 == lines.len() && !terminated;
        match parse_jsonl_line(line) {
            Ok(r) if !partial => rows.push(r),
            Ok(_) => problems.push(LineProblem {
                path: path.to_path_buf(),
                line: i + 1,
                message: "unterminated last line".into(),
                torn: true,
            }),
            Err(message) => problems.push(LineProblem {
                path: path.to_path_buf(),
                line: i + 1,
                message,
                torn: partial,
            }),
        }
    }
    Ok((rows, problems))
}

/// What a resume keeps of one metrics file.
struct Kept {
    /// The content kept: every complete row up to the checkpoint (and a CSV's header).
    text: String,
    /// A torn last line that was dropped, said in a sentence.
    note: Option<String>,
}

/// A metrics file's lines for a resume at `env_step`: each complete line is parsed by
/// `step_of` (its env step, or what is wrong with it), rows after `env_step` are dropped,
/// a torn last line is dropped with a note, and the kept rows must end with the row of
/// `env_step`. `first_line` is the 1-based number of the first line given.
fn keep_rows<'a>(
    path: &Path,
    lines: impl Iterator<Item = &'a str>,
    first_line: usize,
    env_step: u64,
    mut step_of: impl FnMut(&str) -> Result<u64, String>,
) -> Result<Kept, MetricsError> {
    let mut kept = Kept { text: String::new(), note: None };
    let mut last: Option<(usize, u64)> = None;
    for (i, line) in lines.enumerate() {
        let number = first_line + i;
        if !line.ends_with('\n') {
            kept.note = Some(format!(
                "{}: dropped its unterminated last line {number} (a row after the checkpoint at \
                 env step {env_step}, cut off when the run stopped)",
                path.display()
            ));
            break;
        }
        let step = step_of(line.trim_end()).map_err(|message| MetricsError::CorruptLine {
            path: path.to_path_buf(),
            line: number,
            message,
        })?;
        if step <= env_step {
            kept.text.push_str(line);
            last = Some((number, step));
        }
    }
    match last {
        Some((_, step)) if step == env_step => Ok(kept),
        None if env_step == 0 => Ok(kept),
        _ => Err(MetricsError::MissingRows {
            path: path.to_path_buf(),
            found: match last {
                Some((line, step)) => {
                    format!("its last row up to the checkpoint, line {line}, is at env step {step}")
                }
                None => "it holds no row up to the checkpoint".into(),
            },
            env_step,
        }),
    }
}

fn kept_jsonl(path: &Path, env_step: u64) -> Result<Kept, MetricsError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    keep_rows(path, text.split_inclusive('\n'), 1, env_step, |line| {
        parse_jsonl_line(line).map(|r| r.env_step)
    })
}

fn kept_csv(path: &Path, columns: &[String], env_step: u64) -> Result<Kept, MetricsError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let expected = columns.join(",");
    let mut lines = text.split_inclusive('\n');
    let header = lines.next().unwrap_or("").trim_end();
    if header != expected {
        return Err(MetricsError::HeaderMismatch {
            path: path.to_path_buf(),
            found: header.into(),
            expected,
        });
    }
    let mut kept = keep_rows(path, lines, 2, env_step, |line| csv_step(line, columns.len()))?;
    kept.text.insert_str(0, &format!("{expected}\n"));
    Ok(kept)
}

/// The env step of CSV row `line` of `width` cells, after checking every cell: the first
/// an integer, the others empty or numbers (`NaN`, `inf` and `-inf` included).
fn csv_step(line: &str, width: usize) -> Result<u64, String> {
    let cells: Vec<&str> = line.split(',').collect();
    if cells.len() != width {
        return Err(format!("{} cells, expected {width}", cells.len()));
    }
    for cell in &cells[1..] {
        if !cell.is_empty() && cell.parse::<f64>().is_err() {
            return Err(format!("bad value {cell:?}"));
        }
    }
    cells[0].parse().map_err(|_| format!("bad env_step {:?}", cells[0]))
}

fn rewrite(path: &Path, text: &str) -> Result<(), MetricsError> {
    crate::atomic::atomic_write(path, text.as_bytes()).map_err(|e| MetricsError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(dir: &Path) -> LoggerPaths {
        LoggerPaths {
            dir: dir.to_path_buf(),
            tfevents: Some(dir.join("events.out.tfevents.1.test")),
        }
    }

    #[test]
    fn unknown_key_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = MetricsLogger::create(&paths(dir.path()), &["grdc/role_entropy"], 0.0).unwrap();
        m.log(&Row::new(1).with("grdc/role_entropy", 0.5), 0.0).unwrap();
        let err = m.log(&Row::new(2).with("train/retrun", 1.0), 0.0).unwrap_err();
        assert!(err.to_string().contains("train/retrun"));
        assert!(columns_with(&["sps"]).is_err());
        assert!(columns_with(&["a,b"]).is_err());
    }

    #[test]
    fn csv_and_json_agree() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = MetricsLogger::create(&paths(dir.path()), &[], 0.0).unwrap();
        m.log(
            &Row::new(100)
                .with(keys::ITERATION, 1.0)
                .with(keys::SPS, 2.5)
                .with(keys::LOSS_VALUE, f64::NAN),
            1.0,
        )
        .unwrap();
        let csv = std::fs::read_to_string(dir.path().join(CSV_FILE)).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], keys::STANDARD.join(","));
        assert!(lines[1].starts_with("100,1,,2.5,"), "{}", lines[1]);
        assert!(lines[1].contains("NaN"));
        let jl = std::fs::read_to_string(dir.path().join(JSONL_FILE)).unwrap();
        assert_eq!(jl.trim(), r#"{"env_step":100,"iteration":1,"sps":2.5,"loss/value":null}"#);
        let (rows, problems) = read_jsonl(&dir.path().join(JSONL_FILE)).unwrap();
        assert!(problems.is_empty());
        assert_eq!(rows[0].values[keys::SPS], 2.5);
    }

    #[test]
    fn only_the_unterminated_last_line_is_torn() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(JSONL_FILE);
        for (last, message) in [("{\"env_step\":3}", "unterminated"), ("{\"env_st", "JSON")] {
            std::fs::write(&p, format!("{{\"env_step\":1}}\n{{bad}}\n{last}")).unwrap();
            let (rows, problems) = read_jsonl(&p).unwrap();
            assert_eq!(rows.len(), 1);
            let got: Vec<(usize, bool)> = problems.iter().map(|b| (b.line, b.torn)).collect();
            assert_eq!(got, [(2, false), (3, true)], "{problems:?}");
            assert!(problems[1].message.contains(message), "{problems:?}");
        }
    }
}
