//! Sweeps: an experiment file naming several methods × tasks × seeds, expanded into
//! independent `grdc train` jobs for an existing scheduler (Slurm job array, Ray jobs, or a
//! plain shell list). There is no scheduler here.
//!
//! The `[sweep]` table of an experiment file (the rest of the file is the shared
//! configuration layer of every job, and `grdc train` ignores `[sweep]`):
//!
//! ```toml
//! [sweep]
//! name = "table1"              # optional; default: the file stem
//! algos = ["grdc", "mappo"]
//! envs = ["cn", "pp"]
//! seeds = "0..4"               # inclusive range, list "0,2,5", or an array [0, 1]
//! runs_root = "runs"           # optional; runs go to <runs_root>/<name>/<env>_<algo>/<seed>
//! set = { "ppo.lr" = 5e-4 }    # optional: `--set` overrides for every job
//!
//! [sweep.grid]                 # optional: hyper-parameter axes, one list of values per key
//! "ppo.lr" = [1e-3, 7e-4]
//! "grdc.kappa" = [0.01, 0.02]
//!
//! [sweep.slurm]                # optional, all keys optional
//! time = "24:00:00"
//! cpus_per_task = 2
//! mem = "4G"
//! partition = "cpu"
//! max_parallel = 16
//! stop_before = 300            # SIGUSR1 this many seconds before the time limit (0: none)
//! extra = ["--account=marl"]
//!
//! [sweep.ray]                  # optional
//! num_cpus = 2
//! ```
//!
//! Every job is the command (1)
//!
//! ```text
//! grdc train -c FILE --algo A --env E --seed S --out RUNS/NAME --resume-if-exists [--set K=V]…   (1)
//! ```
//!
//! `--out` is the output root: `grdc train` puts the run into `RUNS/NAME/<env>_<algo>/<seed>/`
//! (its default experiment name), so a sweep file must not set the top-level `experiment`
//! or `method` keys, in itself or in `sweep.set` (every cell would share one directory).
//!
//! With a `[sweep.grid]`, every algorithm runs once per point of the grid (the Cartesian
//! product of its lists, keys in sorted order): the point's values are `--set` overrides,
//! and the method is named after it, `<algo>_<key>-<value>_…` (`grdc_grdc.kappa-0.01_ppo.lr-0.001`),
//! which the job passes as `--set method=…`, so each point is a run directory
//! `<env>_<method>` and a row of `grdc report` of its own.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::{SWEEP_TABLE, flatten, format_set};

/// Errors of seed-range parsing and sweep expansion.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A seed specification is malformed.
    #[error(
        "invalid seeds {spec:?}: {reason} (use e.g. \"0..4\" for seeds 0 to 4 inclusive, or \"0,2,5\")"
    )]
    BadSeeds {
        /// The specification.
        spec: String,
        /// What is wrong.
        reason: String,
    },
    /// The file cannot be read.
    #[error("cannot read sweep file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML or its `[sweep]` table is invalid.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong (with the key path).
        message: String,
    },
}

/// Parse a seed specification: `"S"`, an **inclusive** range `"A..B"` (seeds A, A+1, …, B;
/// `"0..4"` is five seeds), or a comma-separated list of those (`"0..2,10"`). Duplicates
/// and empty ranges are errors. The order of the specification is kept.
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>, SweepError> {
    let bad = |reason: String| SweepError::BadSeeds { spec: spec.to_string(), reason };
    let mut out = Vec::new();
    for part in spec.split(',') {
        let part = part.trim();
        if part.is_empty() {
            return Err(bad("empty element".into()));
        }
        let num = |s: &str| {
            let s = s.trim();
            let digits = !s.is_empty() && s.chars().all(|c| c.is_ascii_digit());
            let n = if digits { s.parse::<u64>().ok() } else { None };
            let n = n.ok_or_else(|| bad(format!("`{s}` is not a non-negative integer")))?;
            // A run configuration holds its seed as a TOML integer (i64).
            if n > i64::MAX as u64 {
                return Err(bad(format!("seed {n} is above the largest, {}", i64::MAX)));
            }
            Ok(n)
        };
        if let Some((a, b)) = part.split_once("..") {
            let b = b.strip_prefix('=').unwrap_or(b);
            let (a, b) = (num(a)?, num(b)?);
            if b < a {
                return Err(bad(format!(
                    "range {a}..{b} is empty (ranges are inclusive: A..B with A ≤ B)"
                )));
            }
            if b - a >= 1_000_000 {
                return Err(bad("range too long".into()));
            }
            out.extend(a..=b);
        } else {
            out.push(num(part)?);
        }
    }
    if let Some(s) = first_repeated(&out) {
        return Err(bad(format!("seed {s} appears twice")));
    }
    Ok(out)
}

/// The runs of consecutive seeds of `seeds`, in their order: `(first, last)` of each
/// maximal stretch where every seed is one more than the one before (`[0, 1, 2, 7]` →
/// `(0, 2), (7, 7)`).
pub fn consecutive_runs(seeds: &[u64]) -> Vec<(u64, u64)> {
    let mut runs: Vec<(u64, u64)> = Vec::new();
    for &s in seeds {
        match runs.last_mut() {
            Some((_, last)) if last.checked_add(1) == Some(s) => *last = s,
            _ => runs.push((s, s)),
        }
    }
    runs
}

/// Format seeds compactly (`0..4`, `0..2,7`), the inverse of [`parse_seeds`].
pub fn format_seeds(seeds: &[u64]) -> String {
    let parts: Vec<String> = consecutive_runs(seeds)
        .into_iter()
        .map(|(a, b)| if b > a { format!("{a}..{b}") } else { a.to_string() })
        .collect();
    parts.join(",")
}

#[derive(Debug, Deserialize)]
#[serde(untagged, expecting = "a seed range as text (\"0..4\", \"0..2,7\") or a list of seeds")]
enum SeedSpec {
    Text(String),
    /// Signed, so that a negative entry is named by the check rather than lost in a generic
    /// type error.
    List(Vec<i64>),
}

/// Slurm options of `[sweep.slurm]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlurmOptions {
    /// `--time`.
    pub time: Option<String>,
    /// `--cpus-per-task` (default 2).
    pub cpus_per_task: Option<u32>,
    /// `--mem`.
    pub mem: Option<String>,
    /// `--partition`.
    pub partition: Option<String>,
    /// Array throttle (`--array=0-N%K`).
    pub max_parallel: Option<u32>,
    /// Seconds before the time limit at which Slurm sends the job `SIGUSR1`, on which `grdc
    /// train` stops after its iteration with a checkpoint (`--signal=B:USR1@S`; default
    /// [`DEFAULT_STOP_BEFORE`], 0: no such signal).
    pub stop_before: Option<u32>,
    /// Further `#SBATCH` arguments, verbatim.
    #[serde(default)]
    pub extra: Vec<String>,
}

impl SlurmOptions {
    /// Check what goes into the `#SBATCH` lines: counts at least 1, `time` in one of
    /// Slurm's forms (digits, `:` and `-`), `mem` a number with an optional unit, no
    /// whitespace in `partition`, and `extra` entries that are one `--option` each (a line
    /// break would start another directive). The error names the key and the value.
    fn validate(&self) -> Result<(), String> {
        let bad = |key: &str, v: &dyn std::fmt::Debug, why: &str| {
            Err(format!("sweep.slurm.{key} = {v:?}: {why}"))
        };
        for (key, v) in [("cpus_per_task", self.cpus_per_task), ("max_parallel", self.max_parallel)]
        {
            if v == Some(0) {
                return bad(key, &0, "must be at least 1");
            }
        }
        let unlimited =
            |t: &str| ["infinite", "unlimited"].iter().any(|w| t.eq_ignore_ascii_case(w));
        if let Some(t) = &self.time
            && !unlimited(t)
            && !slurm_time(t)
        {
            return bad("time", t, "Slurm's MM, MM:SS, HH:MM:SS, D-HH:MM:SS or UNLIMITED");
        }
        if let Some(m) = &self.mem {
            let digits = m.trim_end_matches(['K', 'M', 'G', 'T']);
            if digits.is_empty() || !digits.chars().all(|c| c.is_ascii_digit()) {
                return bad("mem", m, "a number of megabytes, or with a unit K, M, G or T");
            }
        }
        if let Some(p) = &self.partition
            && (p.is_empty() || p.chars().any(char::is_whitespace))
        {
            return bad("partition", p, "a partition name without spaces");
        }
        for e in &self.extra {
            if !e.starts_with("--") || e.contains(['\n', '\r']) {
                return bad("extra", e, "one `--option[=value]` per entry, on one line");
            }
        }
        Ok(())
    }
}

impl RayOptions {
    /// `num_cpus` finite and at least 1 (the jobs run `RAYON_NUM_THREADS` = its whole part).
    fn validate(&self) -> Result<(), String> {
        match self.num_cpus {
            Some(c) if !(c.is_finite() && c >= 1.0) => Err(format!(
                "sweep.ray.num_cpus = {c}: must be a finite number of CPUs, at least 1"
            )),
            _ => Ok(()),
        }
    }
}

/// `t` is one of Slurm's time formats: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM` or
/// `D-HH:MM:SS`, every field a number.
fn slurm_time(t: &str) -> bool {
    let number = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_digit());
    let (days, clock) = match t.split_once('-') {
        Some((d, rest)) => (Some(d), rest),
        None => (None, t),
    };
    let fields: Vec<&str> = clock.split(':').collect();
    days.is_none_or(number) && (1..=3).contains(&fields.len()) && fields.iter().all(|f| number(f))
}

/// Default of [`SlurmOptions::stop_before`]: five minutes, time for the iteration in
/// progress (and a periodic evaluation it may end with) and the checkpoint.
pub const DEFAULT_STOP_BEFORE: u32 = 300;

/// Ray options of `[sweep.ray]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RayOptions {
    /// CPUs reserved per job (default 2).
    pub num_cpus: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepTable {
    name: Option<String>,
    algos: Vec<String>,
    envs: Vec<String>,
    seeds: SeedSpec,
    runs_root: Option<String>,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    grid: toml::Table,
    #[serde(default)]
    slurm: SlurmOptions,
    #[serde(default)]
    ray: RayOptions,
}

/// Command-line values that replace those of a `[sweep]` table.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SweepOverrides {
    /// Seeds instead of `sweep.seeds`.
    pub seeds: Option<Vec<u64>>,
    /// Root instead of `sweep.runs_root` (runs go to `<root>/<name>/<env>_<algo>/<seed>`).
    pub runs_root: Option<PathBuf>,
}

/// Whether the TOML `text` has a `[sweep]` table (an unparsable text has none: the
/// configuration loader reports its error).
pub fn has_sweep_table(text: &str) -> bool {
    text.parse::<toml::Table>().is_ok_and(|t| t.contains_key(SWEEP_TABLE))
}

/// One independent training job.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// Index in the sweep (the Slurm array index).
    pub index: usize,
    /// Algorithm.
    pub algo: String,
    /// The method the run is filed and reported under: `algo`, or with a grid
    /// `<algo>_<key>-<value>_…`.
    pub method: String,
    /// Env.
    pub env: String,
    /// Seed.
    pub seed: u64,
    /// The run directory the job creates (or resumes).
    pub out: PathBuf,
    /// The command, program first.
    pub argv: Vec<String>,
}

/// An expanded sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPlan {
    /// Sweep name.
    pub name: String,
    /// The experiment file.
    pub file: PathBuf,
    /// Jobs in (algo, grid point, env, seed) order.
    pub jobs: Vec<Job>,
    /// Slurm options.
    pub slurm: SlurmOptions,
    /// Ray options.
    pub ray: RayOptions,
}

/// The experiment name of one (algo, env) cell, as `grdc train` names it by default:
/// `<env>_<algo>`.
pub fn cell_name(algo: &str, env: &str) -> String {
    format!("{env}_{algo}")
}

/// The points of `grid` (dotted key → non-empty list of values), as (name, `--set`
/// arguments): the Cartesian product in sorted key order, the last key varying fastest. An
/// empty grid is one unnamed point. Every key is checked; only those the jobs' algorithm
/// `reads` are axes.
fn grid_points(
    grid: &toml::Table,
    set: &[(Vec<String>, toml::Value)],
    reads: impl Fn(&str) -> bool,
) -> Result<Vec<(String, Vec<String>)>, String> {
    let mut axes: Vec<(String, Vec<toml::Value>)> = Vec::new();
    for (key, value) in flatten(grid) {
        let dotted = key.join(".");
        let at = format!("sweep.grid.{dotted}");
        let toml::Value::Array(values) = value else {
            return Err(format!("{at}: a list of values, e.g. [1e-3, 7e-4]"));
        };
        if values.is_empty() {
            return Err(format!("{at} = []: names no value"));
        }
        if key.len() == 1
            && ["algo", "env", "seed", "experiment", "method"].contains(&dotted.as_str())
        {
            return Err(format!(
                "{at}: not a grid axis (algos, envs and seeds are the sweep's own axes, and the \
                 sweep names each run)"
            ));
        }
        if set.iter().any(|(k, _)| k.join(".") == dotted) {
            return Err(format!("{at}: also set in sweep.set; a key is fixed or varied, not both"));
        }
        for v in &values {
            let text = value_name(v);
            if text.is_empty()
                || !text.chars().all(|c| c.is_ascii_alphanumeric() || "_-.+".contains(c))
            {
                return Err(format!(
                    "{at}: value {} cannot name a run directory (letters, digits, `_-.+`)",
                    format_value_text(v)
                ));
            }
        }
        if let Some(twice) = first_repeated(values.iter().map(value_name)) {
            return Err(format!(
                "{at}: two values name the run directory `{dotted}-{twice}` (a value twice, or \
                 two spellings of one number)"
            ));
        }
        if reads(&dotted) {
            axes.push((dotted, values));
        }
    }
    let mut points = vec![(String::new(), Vec::new())];
    for (key, values) in &axes {
        let mut next = Vec::with_capacity(points.len() * values.len());
        for (name, sets) in &points {
            for v in values {
                let part = format!("{key}-{}", value_name(v));
                let name = if name.is_empty() { part } else { format!("{name}_{part}") };
                let mut sets = sets.clone();
                sets.push(format!("{key}={}", format_value_text(v)));
                next.push((name, sets));
            }
        }
        points = next;
    }
    Ok(points)
}

/// The algorithm that preset `name` trains (its `algo`; the name itself for a preset that
/// sets none or is not found, which loading the job's configuration then names).
fn preset_algo(name: &str) -> String {
    let presets = crate::config::Presets::with_dir("configs");
    presets
        .find(crate::config::PresetKind::Algo, name)
        .ok()
        .and_then(|(_, text)| text.parse::<toml::Table>().ok())
        .and_then(|t| t.get("algo")?.as_str().map(String::from))
        .unwrap_or_else(|| name.to_string())
}

/// The first item that `items` holds a second time.
fn first_repeated<T: Ord>(items: impl IntoIterator<Item = T>) -> Option<T> {
    let mut seen = std::collections::BTreeSet::new();
    items.into_iter().find_map(|x| {
        if seen.contains(&x) {
            Some(x)
        } else {
            seen.insert(x);
            None
        }
    })
}

/// A grid value as a name part: strings without their quotes, others as TOML writes them.
fn value_name(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn format_value_text(v: &toml::Value) -> String {
    crate::config::format_value(v)
}

/// The keys that choose where a run is filed: a sweep sets them itself (per cell), so its
/// file, `sweep.set` and its command line's `--set` must not.
pub const RUN_NAME_KEYS: [&str; 2] = ["experiment", "method"];

fn validate_name(what: &str, s: &str, path: &Path) -> Result<(), SweepError> {
    // Only the sweep name may have `/` (sub-directories); algos and envs name one directory.
    let allowed = if what == "name" { "_-./" } else { "_-." };
    if s.is_empty()
        || !s.chars().all(|c| c.is_ascii_alphanumeric() || allowed.contains(c))
        || s.contains("..")
    {
        return Err(SweepError::Invalid {
            path: path.to_path_buf(),
            message: format!("sweep.{what}: invalid name {s:?} (letters, digits, {allowed})"),
        });
    }
    Ok(())
}

impl SweepPlan {
    /// Read an experiment file and expand its `[sweep]` table; `program` is the `grdc`
    /// executable named in the commands.
    pub fn from_file(path: &Path, program: &str) -> Result<Self, SweepError> {
        let text = crate::config::read_config_text(path)
            .map_err(|source| SweepError::Io { path: path.to_path_buf(), source })?;
        Self::from_str(path, &text, program)
    }

    /// Like [`SweepPlan::from_file`] with the text given.
    pub fn from_str(path: &Path, text: &str, program: &str) -> Result<Self, SweepError> {
        Self::from_str_with(path, text, program, &SweepOverrides::default())
    }

    /// Like [`SweepPlan::from_file`], with the seeds and the runs root of the command line
    /// taking the place of the file's.
    pub fn from_file_with(
        path: &Path,
        program: &str,
        overrides: &SweepOverrides,
    ) -> Result<Self, SweepError> {
        let text = crate::config::read_config_text(path)
            .map_err(|source| SweepError::Io { path: path.to_path_buf(), source })?;
        Self::from_str_with(path, &text, program, overrides)
    }

    /// Like [`SweepPlan::from_str`] with overrides.
    pub fn from_str_with(
        path: &Path,
        text: &str,
        program: &str,
        overrides: &SweepOverrides,
    ) -> Result<Self, SweepError> {
        let invalid = |message: String| SweepError::Invalid { path: path.to_path_buf(), message };
        let mut table: toml::Table =
            text.parse().map_err(|e: toml::de::Error| invalid(e.to_string()))?;
        if let Some(key) = RUN_NAME_KEYS.iter().find(|k| table.contains_key(**k)) {
            return Err(invalid(format!(
                "a sweep file must not set `{key}`: each (algo, env) cell is its own \
                 experiment `<env>_<algo>` under the sweep's directory"
            )));
        }
        if program.trim().is_empty() {
            return Err(invalid(format!(
                "the grdc executable the jobs call is {program:?} (an empty command)"
            )));
        }
        let sweep = table
            .remove(SWEEP_TABLE)
            .ok_or_else(|| invalid("no [sweep] table (it names algos, envs and seeds)".into()))?;
        // serde would read `ray = [3]` positionally as `ray.num_cpus = 3`.
        for section in ["slurm", "ray"] {
            if let Some(v) = sweep.get(section).filter(|v| !v.is_table()) {
                return Err(invalid(format!(
                    "sweep.{section}: expected a table ([sweep.{section}]), found {} {v}",
                    v.type_str()
                )));
            }
        }
        let spec: SweepTable = serde_path_to_error::deserialize(sweep).map_err(|e| {
            // An error of the table itself (a missing key) has the path `.`.
            let at = e.path().to_string();
            let at = if at == "." { "sweep".to_string() } else { format!("sweep.{at}") };
            invalid(format!("{at}: {}", e.inner()))
        })?;
        spec.slurm.validate().map_err(invalid)?;
        spec.ray.validate().map_err(invalid)?;
        let seeds = match (&overrides.seeds, spec.seeds) {
            (Some(seeds), _) => seeds.clone(),
            (None, SeedSpec::Text(s)) => {
                parse_seeds(&s).map_err(|e| invalid(format!("sweep.seeds = {s:?}: {e}")))?
            }
            (None, SeedSpec::List(v)) if v.is_empty() => {
                return Err(invalid("sweep.seeds = []: names no seed".into()));
            }
            (None, SeedSpec::List(v)) => {
                if let Some(neg) = v.iter().find(|&&s| s < 0) {
                    return Err(invalid(format!("sweep.seeds = {v:?}: seed {neg} is negative")));
                }
                let v: Vec<u64> = v.iter().map(|&s| s.unsigned_abs()).collect();
                parse_seeds(&format_seeds(&v)).map(|_| v.clone()).map_err(|e| {
                    let why = match e {
                        SweepError::BadSeeds { reason, .. } => reason,
                        other => other.to_string(),
                    };
                    invalid(format!("sweep.seeds = {v:?}: {why}"))
                })?
            }
        };
        if spec.algos.is_empty() || spec.envs.is_empty() || seeds.is_empty() {
            return Err(invalid("sweep: algos, envs and seeds must each name at least one".into()));
        }
        let name = spec.name.unwrap_or_else(|| {
            path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
        });
        validate_name("name", &name, path)?;
        for a in &spec.algos {
            validate_name("algos", a, path)?;
        }
        for e in &spec.envs {
            validate_name("envs", e, path)?;
        }
        // A name twice would be two jobs of one run directory, racing for its lock.
        for (what, names) in [("algos", &spec.algos), ("envs", &spec.envs)] {
            if let Some(twice) = first_repeated(names.iter()) {
                return Err(invalid(format!("sweep.{what}: {twice:?} appears twice")));
            }
        }
        let runs_root = match &overrides.runs_root {
            Some(r) => r.clone(),
            None => PathBuf::from(spec.runs_root.unwrap_or_else(|| "runs".into())),
        };
        let root = runs_root.join(&name);
        let flat = flatten(&spec.set);
        let names_the_run = |k: &[String]| k.len() == 1 && RUN_NAME_KEYS.contains(&k[0].as_str());
        if let Some((key, _)) = flat.iter().find(|(k, _)| names_the_run(k)) {
            return Err(invalid(format!(
                "sweep.set.{}: a sweep must not set it (each cell is filed as \
                 `<env>_<algo>` under the sweep's directory)",
                key.join(".")
            )));
        }
        // A key no algorithm of the sweep reads (a typo, or a section of none of them)
        // would vary or set nothing.
        let trained: Vec<String> = spec.algos.iter().map(|a| preset_algo(a)).collect();
        let read_by_none =
            |key: &str| !trained.iter().any(|a| crate::train::config::algo_reads(a, key));
        let grid_keys = flatten(&spec.grid).into_iter().map(|(k, _)| ("grid", k.join(".")));
        let set_keys = flat.iter().map(|(k, _)| ("set", k.join(".")));
        if let Some((table, key)) = set_keys.chain(grid_keys).find(|(_, k)| read_by_none(k)) {
            return Err(invalid(format!(
                "sweep.{table}.{key}: no algorithm of the sweep reads it (algos: {})",
                spec.algos.join(", ")
            )));
        }
        let mut jobs = Vec::new();
        for algo in &spec.algos {
            // A key of another algorithm's section (`grdc.kappa` for `mappo`) is neither set
            // on this algorithm's jobs nor an axis of its grid: it would change nothing but
            // the run's name, and train the same run once per value.
            let trains = preset_algo(algo);
            let reads = |key: &str| crate::train::config::algo_reads(&trains, key);
            let sets: Vec<String> = flat
                .iter()
                .filter(|(k, _)| reads(&k.join(".")))
                .map(|(k, v)| format_set(k, v))
                .collect();
            let points = grid_points(&spec.grid, &flat, reads).map_err(invalid)?;
            for (point, grid_sets) in &points {
                let method =
                    if point.is_empty() { algo.clone() } else { format!("{algo}_{point}") };
                for env in &spec.envs {
                    for &seed in &seeds {
                        let out = crate::rundir::run_path(&root, &cell_name(&method, env), seed);
                        let mut argv: Vec<String> = vec![
                            program.into(),
                            "train".into(),
                            "-c".into(),
                            path.display().to_string(),
                            "--algo".into(),
                            algo.clone(),
                            "--env".into(),
                            env.clone(),
                            "--seed".into(),
                            seed.to_string(),
                            "--out".into(),
                            root.display().to_string(),
                            "--resume-if-exists".into(),
                        ];
                        for s in &sets {
                            argv.push("--set".into());
                            argv.push(s.clone());
                        }
                        if !point.is_empty() {
                            argv.push("--set".into());
                            argv.push(format!("method={}", toml::Value::String(method.clone())));
                            for s in grid_sets {
                                argv.push("--set".into());
                                argv.push(s.clone());
                            }
                        }
                        jobs.push(Job {
                            index: jobs.len(),
                            algo: algo.clone(),
                            method: method.clone(),
                            env: env.clone(),
                            seed,
                            out,
                            argv,
                        });
                    }
                }
            }
        }
        // Every job has its own run directory (a grid point's method may spell another's).
        if let Some(twice) = first_repeated(jobs.iter().map(|j| &j.out)) {
            return Err(invalid(format!(
                "two jobs of the grid would train one run directory, {}",
                twice.display()
            )));
        }
        Ok(Self { name, file: path.to_path_buf(), jobs, slurm: spec.slurm, ray: spec.ray })
    }
}

/// Quote `s` for a POSIX shell (unchanged when it has only safe characters).
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "_-./:=,+@%".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// A job as one shell command line.
pub fn command_line(job: &Job) -> String {
    job.argv.iter().map(|a| shell_quote(a)).collect::<Vec<_>>().join(" ")
}

/// Output format of `grdc sweep`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Emit {
    /// A bash script with one command per line.
    Shell,
    /// A Slurm job-array script.
    Slurm,
    /// A Python script submitting Ray jobs.
    Ray,
}

impl std::str::FromStr for Emit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "shell" => Ok(Emit::Shell),
            "slurm" => Ok(Emit::Slurm),
            "ray" => Ok(Emit::Ray),
            _ => Err(format!("unknown --emit {s:?} (slurm, ray, shell)")),
        }
    }
}

/// Render `plan` in format `emit`.
pub fn emit(plan: &SweepPlan, emit: Emit) -> String {
    match emit {
        Emit::Shell => emit_shell(plan),
        Emit::Slurm => emit_slurm(plan),
        Emit::Ray => emit_ray(plan),
    }
}

fn header(plan: &SweepPlan, prefix: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{prefix} grdc sweep `{}` from {}: {} jobs",
        plan.name,
        plan.file.display(),
        plan.jobs.len()
    );
    let _ = writeln!(
        s,
        "{prefix} Run from the directory `grdc sweep` was run in; jobs resume if their run exists."
    );
    s
}

/// A bash script: one independent command per line (feed the lines to `xargs -P`, GNU
/// parallel, or run the script as is for sequential execution).
pub fn emit_shell(plan: &SweepPlan) -> String {
    let mut s = String::from("#!/usr/bin/env bash\n");
    s.push_str(&header(plan, "#"));
    s.push_str(
        "# In parallel: grep -v -e '^#' -e '^set ' THIS_FILE | xargs -d '\\n' -P 4 -n 1 bash -c\n",
    );
    s.push_str("set -euo pipefail\n");
    for job in &plan.jobs {
        s.push_str(&command_line(job));
        s.push('\n');
    }
    s
}

/// A Slurm job-array script: array task `i` runs job `i` (`sbatch FILE`).
pub fn emit_slurm(plan: &SweepPlan) -> String {
    let o = &plan.slurm;
    let mut s = String::from("#!/bin/bash\n");
    let _ = writeln!(s, "#SBATCH --job-name={}", shell_quote(&plan.name.replace('/', "-")));
    let throttle = o.max_parallel.map(|k| format!("%{k}")).unwrap_or_default();
    let _ = writeln!(s, "#SBATCH --array=0-{}{throttle}", plan.jobs.len().saturating_sub(1));
    let _ = writeln!(s, "#SBATCH --cpus-per-task={}", o.cpus_per_task.unwrap_or(2));
    if let Some(t) = &o.time {
        let _ = writeln!(s, "#SBATCH --time={t}");
    }
    if let Some(m) = &o.mem {
        let _ = writeln!(s, "#SBATCH --mem={m}");
    }
    if let Some(p) = &o.partition {
        let _ = writeln!(s, "#SBATCH --partition={p}");
    }
    match o.stop_before.unwrap_or(DEFAULT_STOP_BEFORE) {
        0 => {}
        // `B:` signals the batch shell, which `exec`s the job.
        secs => {
            let _ = writeln!(s, "#SBATCH --signal=B:USR1@{secs}");
        }
    }
    for e in &o.extra {
        let _ = writeln!(s, "#SBATCH {e}");
    }
    let _ = writeln!(s, "#SBATCH --output=slurm-%x-%A_%a.out");
    s.push_str(&header(plan, "#"));
    s.push_str("set -euo pipefail\n");
    s.push_str("export RAYON_NUM_THREADS=\"${SLURM_CPUS_PER_TASK:-2}\"\n");
    s.push_str(
        "case \"${SLURM_ARRAY_TASK_ID:?run this script with sbatch (it is a job array)}\" in\n",
    );
    for job in &plan.jobs {
        let _ = writeln!(s, "  {}) exec {} ;;", job.index, command_line(job));
    }
    s.push_str("  *) echo \"no job with index $SLURM_ARRAY_TASK_ID\" >&2; exit 2 ;;\nesac\n");
    s
}

fn py_str(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

/// A Python script submitting one Ray job per run (`python FILE`, with `RAY_ADDRESS` set
/// to the cluster as usual for the Ray job SDK).
pub fn emit_ray(plan: &SweepPlan) -> String {
    let mut s = String::from("#!/usr/bin/env python3\n");
    s.push_str(&header(plan, "#"));
    s.push_str(
        "# Submits every job to a running Ray cluster with the job-submission SDK; the working\n",
    );
    s.push_str(
        "# directory (with the grdc binary and the experiment file) is shipped to the cluster.\n",
    );
    s.push_str(
        "# Each job runs in its own unpacked copy of it: runs under a relative runs_root stay in\n\
         # that copy, so give the sweep an absolute runs_root on a file system every node mounts.\n",
    );
    s.push_str("from ray.job_submission import JobSubmissionClient\n\n");
    let _ = writeln!(s, "NUM_CPUS = {}", plan.ray.num_cpus.unwrap_or(2.0));
    s.push_str("JOBS = [\n");
    for job in &plan.jobs {
        let id = format!(
            "{}-{}-{}-{}",
            plan.name.replace('/', "-"),
            job.method,
            job.env.replace('/', "-"),
            job.seed
        );
        let _ = writeln!(s, "    ({}, {}),", py_str(&id), py_str(&command_line(job)));
    }
    s.push_str("]\n\n");
    s.push_str(
        "def main():\n    client = JobSubmissionClient()\n    for job_id, entrypoint in JOBS:\n        \
         submitted = client.submit_job(\n            entrypoint=entrypoint,\n            \
         runtime_env={\"working_dir\": \".\", \"env_vars\": {\"RAYON_NUM_THREADS\": str(int(NUM_CPUS))}},\n            \
         entrypoint_num_cpus=NUM_CPUS,\n            metadata={\"grdc_job\": job_id},\n        )\n        \
         print(submitted, entrypoint)\n\n\nif __name__ == \"__main__\":\n    main()\n",
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_inclusive_ranges_and_lists() {
        assert_eq!(parse_seeds("0..4").unwrap(), vec![0, 1, 2, 3, 4]);
        assert_eq!(parse_seeds("0..=2").unwrap(), vec![0, 1, 2]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        assert_eq!(parse_seeds("0..1, 5").unwrap(), vec![0, 1, 5]);
        for bad in ["", "4..0", "a", "1,1", "0..2,2", "-1", "1,,2"] {
            assert!(parse_seeds(bad).is_err(), "{bad}");
        }
        assert_eq!(format_seeds(&[0, 1, 2, 7, 9, 10]), "0..2,7,9..10");
        assert_eq!(consecutive_runs(&[0, 1, 2, 7, 9, 10]), [(0, 2), (7, 7), (9, 10)]);
        assert_eq!(consecutive_runs(&[u64::MAX, 0]), [(u64::MAX, u64::MAX), (0, 0)]);
        assert!(consecutive_runs(&[]).is_empty());
    }

    #[test]
    fn quoting() {
        assert_eq!(shell_quote("runs/a_b/0"), "runs/a_b/0");
        assert_eq!(shell_quote("ppo.name=\"x y\""), "'ppo.name=\"x y\"'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        assert_eq!(shell_quote(""), "''");
    }

    const FILE: &str = r#"
[ppo]
lr = 5e-4
[sweep]
algos = ["grdc", "mappo"]
envs = ["pp"]
seeds = "0..1"
set = { ppo = { epochs = 5 }, "note" = "a b" }
[sweep.slurm]
max_parallel = 3
"#;

    /// A key of one algorithm's section varies (or is set on) that algorithm's runs only:
    /// MAPPO does not train once per GRDC `kappa`.
    #[test]
    fn a_key_of_another_algorithms_section_is_no_axis_of_its_runs() {
        let file = "[sweep]\nalgos = [\"grdc\", \"mappo\", \"grdc_no_comm\"]\nenvs = [\"cn\"]\n\
                    seeds = \"0\"\nset = { \"grdc.prototypes\" = 6 }\n[sweep.grid]\n\
                    \"ppo.lr\" = [1e-3, 7e-4]\n\"grdc.kappa\" = [0.01, 0.02]\n";
        let plan = SweepPlan::from_str(Path::new("g.toml"), file, "grdc").unwrap();
        let methods: Vec<&str> = plan.jobs.iter().map(|j| j.method.as_str()).collect();
        assert_eq!(
            methods,
            [
                "grdc_grdc.kappa-0.01_ppo.lr-0.001",
                "grdc_grdc.kappa-0.01_ppo.lr-0.0007",
                "grdc_grdc.kappa-0.02_ppo.lr-0.001",
                "grdc_grdc.kappa-0.02_ppo.lr-0.0007",
                "mappo_ppo.lr-0.001",
                "mappo_ppo.lr-0.0007",
                "grdc_no_comm_grdc.kappa-0.01_ppo.lr-0.001",
                "grdc_no_comm_grdc.kappa-0.01_ppo.lr-0.0007",
                "grdc_no_comm_grdc.kappa-0.02_ppo.lr-0.001",
                "grdc_no_comm_grdc.kappa-0.02_ppo.lr-0.0007",
            ]
        );
        let mappo = command_line(&plan.jobs[4]);
        assert!(!mappo.contains("grdc."), "{mappo}");
        assert!(command_line(&plan.jobs[0]).contains("--set grdc.prototypes=6"));
        // A key none of the algorithms reads is refused.
        let file = "[sweep]\nalgos = [\"mappo\", \"tarmac\"]\nenvs = [\"cn\"]\nseeds = \"0\"\n\
                    [sweep.grid]\n\"comm.heads\" = [1, 4]\n";
        let e = SweepPlan::from_str(Path::new("g.toml"), file, "grdc").unwrap_err().to_string();
        assert!(
            e.contains(
                "sweep.grid.comm.heads: no algorithm of the sweep reads it (algos: mappo, tarmac)"
            ),
            "{e}"
        );
    }

    #[test]
    fn a_grid_runs_every_point_as_a_method_of_its_own() {
        let file = "[sweep]\nalgos = [\"grdc\", \"mappo\"]\nenvs = [\"cn\"]\nseeds = \"0\"\n\
                    [sweep.grid]\n\"ppo.lr\" = [1e-3, 7e-4]\nmodel = { activation = [\"relu\", \"tanh\"] }\n";
        let plan = SweepPlan::from_str(Path::new("g.toml"), file, "grdc").unwrap();
        let methods: Vec<&str> = plan.jobs.iter().map(|j| j.method.as_str()).collect();
        assert_eq!(
            methods,
            [
                "grdc_model.activation-relu_ppo.lr-0.001",
                "grdc_model.activation-relu_ppo.lr-0.0007",
                "grdc_model.activation-tanh_ppo.lr-0.001",
                "grdc_model.activation-tanh_ppo.lr-0.0007",
                "mappo_model.activation-relu_ppo.lr-0.001",
                "mappo_model.activation-relu_ppo.lr-0.0007",
                "mappo_model.activation-tanh_ppo.lr-0.001",
                "mappo_model.activation-tanh_ppo.lr-0.0007",
            ]
        );
        let j = &plan.jobs[1];
        assert_eq!(j.out, Path::new("runs/g/cn_grdc_model.activation-relu_ppo.lr-0.0007/0"));
        assert!(
            command_line(j).ends_with(
                "--resume-if-exists --set 'method=\"grdc_model.activation-relu_ppo.lr-0.0007\"' \
                 --set 'model.activation=\"relu\"' --set ppo.lr=0.0007"
            ),
            "{}",
            command_line(j)
        );
        // Distinct Ray job ids.
        let ray = emit_ray(&plan);
        assert!(ray.contains("\"g-grdc_model.activation-relu_ppo.lr-0.0007-cn-0\""), "{ray}");
        // Bad grids are refused, naming the key.
        for (grid, says) in [
            ("\"ppo.lr\" = 1e-3", "sweep.grid.ppo.lr: a list of values"),
            ("\"ppo.lr\" = []", "sweep.grid.ppo.lr = []: names no value"),
            ("seed = [1, 2]", "sweep.grid.seed: not a grid axis"),
            ("method = [\"a\"]", "sweep.grid.method: not a grid axis"),
            ("\"model.activation\" = [\"a b\"]", "value \"a b\" cannot name a run directory"),
        ] {
            let text = format!(
                "[sweep]\nalgos = [\"grdc\"]\nenvs = [\"cn\"]\nseeds = \"0\"\n[sweep.grid]\n{grid}\n"
            );
            let e =
                SweepPlan::from_str(Path::new("g.toml"), &text, "grdc").unwrap_err().to_string();
            assert!(e.contains(says), "{grid}: {e}");
        }
        let both = "[sweep]\nalgos = [\"grdc\"]\nenvs = [\"cn\"]\nseeds = \"0\"\nset = { ppo = { lr = 1e-3 } }\n\
                    [sweep.grid]\n\"ppo.lr\" = [1e-3]\n";
        let e = SweepPlan::from_str(Path::new("g.toml"), both, "grdc").unwrap_err().to_string();
        assert!(e.contains("also set in sweep.set"), "{e}");
    }

    #[test]
    fn expansion_and_emitters() {
        let plan =
            SweepPlan::from_str(Path::new("configs/experiment/t1.toml"), FILE, "grdc").unwrap();
        assert_eq!(plan.name, "t1");
        assert_eq!(plan.jobs.len(), 4);
        let j = &plan.jobs[3];
        assert_eq!((j.algo.as_str(), j.seed), ("mappo", 1));
        assert_eq!(j.out, Path::new("runs/t1/pp_mappo/1"));
        assert_eq!(
            command_line(j),
            "grdc train -c configs/experiment/t1.toml --algo mappo --env pp --seed 1 \
             --out runs/t1 --resume-if-exists --set 'note=\"a b\"' --set ppo.epochs=5"
        );
        let slurm = emit_slurm(&plan);
        assert!(slurm.contains("#SBATCH --array=0-3%3"));
        assert!(slurm.contains("#SBATCH --signal=B:USR1@300\n"), "{slurm}");
        assert!(slurm.contains("  3) exec grdc train"));
        let sh = emit_shell(&plan);
        assert_eq!(sh.lines().filter(|l| l.starts_with("grdc ")).count(), 4);
        let ray = emit_ray(&plan);
        assert!(ray.contains("\"t1-mappo-pp-1\""));
        assert!(ray.contains("submit_job"));
    }

    #[test]
    fn stop_before_sets_or_drops_the_warning_signal() {
        let p = Path::new("configs/experiment/t1.toml");
        let with = |v: &str| FILE.replace("max_parallel = 3", &format!("stop_before = {v}"));
        let slurm = emit_slurm(&SweepPlan::from_str(p, &with("45"), "grdc").unwrap());
        assert!(slurm.contains("#SBATCH --signal=B:USR1@45\n"), "{slurm}");
        let slurm = emit_slurm(&SweepPlan::from_str(p, &with("0"), "grdc").unwrap());
        assert!(!slurm.contains("--signal"), "{slurm}");
        let e = SweepPlan::from_str(p, &with("-5"), "grdc").unwrap_err().to_string();
        assert!(e.contains("stop_before"), "{e}");
    }

    #[test]
    fn invalid_sweeps_name_the_key() {
        let p = Path::new("e.toml");
        let e = SweepPlan::from_str(
            p,
            "[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"0\"\nsede=1\n",
            "grdc",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("sede") && e.contains("e.toml"), "{e}");
        // A section given as an array would be read positionally (`ray = [3]`: 3 CPUs).
        let cell = "[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"0\"\nray=[3]\n";
        let e = SweepPlan::from_str(p, cell, "grdc").unwrap_err().to_string();
        assert!(e.contains("sweep.ray: expected a table ([sweep.ray]), found array [3]"), "{e}");
        let cell = "[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"0\"\n";
        let e = SweepPlan::from_str(p, cell, " ").unwrap_err().to_string();
        assert!(e.contains("the grdc executable the jobs call is \" \""), "{e}");
        let e = SweepPlan::from_str(p, "x = 1\n", "grdc").unwrap_err().to_string();
        assert!(e.contains("no [sweep]"), "{e}");
        // A key the table lacks is named at the table, not at an empty path (`sweep..`).
        let e = SweepPlan::from_str(p, "[sweep]\nenvs=[\"b\"]\nseeds=\"0\"\n", "grdc")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sweep: missing field `algos`") && !e.contains(".."), "{e}");
        let e = SweepPlan::from_str(
            p,
            "[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"3..1\"\n",
            "grdc",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("3..1"), "{e}");
        let text = "experiment = \"x\"\n[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"0\"\n";
        let e = SweepPlan::from_str(p, text, "grdc").unwrap_err().to_string();
        assert!(e.contains("must not set `experiment`"), "{e}");
        let text = "method = \"x\"\n[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"0\"\n";
        let e = SweepPlan::from_str(p, text, "grdc").unwrap_err().to_string();
        assert!(e.contains("must not set `method`"), "{e}");
        let text =
            "[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds=\"0\"\nset = { experiment = \"s\" }\n";
        let e = SweepPlan::from_str(p, text, "grdc").unwrap_err().to_string();
        assert!(e.contains("sweep.set.experiment"), "{e}");
        let text = "[sweep]\nalgos=[\"a/b\"]\nenvs=[\"b\"]\nseeds=\"0\"\n";
        let e = SweepPlan::from_str(p, text, "grdc").unwrap_err().to_string();
        assert!(e.contains("sweep.algos"), "{e}");
        // A name or a grid value twice would be two jobs of one run directory.
        for (text, says) in [
            ("algos=[\"a\", \"a\"]\nenvs=[\"b\"]", "sweep.algos: \"a\" appears twice"),
            ("algos=[\"a\"]\nenvs=[\"b\", \"c\", \"b\"]", "sweep.envs: \"b\" appears twice"),
            (
                "algos=[\"a\"]\nenvs=[\"b\"]\ngrid = { \"ppo.lr\" = [1e-3, 0.001] }",
                "sweep.grid.ppo.lr: two values name the run directory `ppo.lr-0.001`",
            ),
            (
                "algos=[\"a\", \"a_x-1\"]\nenvs=[\"b\"]\ngrid = { x = [\"1\", \"1_x-1\"] }",
                "two jobs of the grid would train one run directory",
            ),
        ] {
            let text = format!("[sweep]\n{text}\nseeds=\"0\"\n");
            let e = SweepPlan::from_str(p, &text, "grdc").unwrap_err().to_string();
            assert!(e.contains(says), "{text}: {e}");
        }
        // Each case: (the [sweep] seeds, further tables, what the error says).
        let grid = |seeds: &str, rest: &str| {
            format!("[sweep]\nalgos=[\"a\"]\nenvs=[\"b\"]\nseeds={seeds}\n{rest}")
        };
        for (seeds, rest, says) in [
            ("\"0\"", "[sweep.slurm]\nmax_parallel = 0\n", "sweep.slurm.max_parallel = 0"),
            ("\"0\"", "[sweep.slurm]\ncpus_per_task = 0\n", "sweep.slurm.cpus_per_task = 0"),
            ("\"0\"", "[sweep.slurm]\ntime = \"1 day\"\n", "sweep.slurm.time = \"1 day\""),
            ("\"0\"", "[sweep.slurm]\ntime = \":::-\"\n", "sweep.slurm.time = \":::-\""),
            ("\"0\"", "[sweep.slurm]\ntime = \"1:2:3:4\"\n", "sweep.slurm.time"),
            ("\"0\"", "[sweep.slurm]\ntime = \"1-2-3\"\n", "sweep.slurm.time"),
            ("[-1]", "", "sweep.seeds = [-1]: seed -1 is negative"),
            ("\"0\"", "[sweep.slurm]\nmem = \"lots\"\n", "sweep.slurm.mem"),
            (
                "\"0\"",
                "[sweep.slurm]\nextra = [\"--qos=a\\n#SBATCH --qos=b\"]\n",
                "sweep.slurm.extra",
            ),
            ("\"0\"", "[sweep.ray]\nnum_cpus = 0.5\n", "sweep.ray.num_cpus = 0.5"),
            ("[1, 1]", "", "sweep.seeds = [1, 1]: seed 1 appears twice"),
            ("[]", "", "sweep.seeds = []: names no seed"),
            ("5", "", "a seed range as text"),
            ("\"+3\"", "", "`+3` is not a non-negative integer"),
            ("\"9223372036854775808\"", "", "seed 9223372036854775808 is above the largest"),
        ] {
            let e = SweepPlan::from_str(p, &grid(seeds, rest), "grdc").unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("e.toml"), "{seeds} {rest}: {e}");
        }
        let fine = "[sweep.slurm]\ntime = \"1-12:00:00\"\nmem = \"8G\"\nextra = [\"--qos=low\"]\n";
        SweepPlan::from_str(p, &grid("\"0\"", fine), "grdc").unwrap();
        for t in ["90", "90:30", "24:00:00", "2-12", "2-12:30", "2-12:30:00", "UNLIMITED"] {
            let fine = format!("[sweep.slurm]\ntime = \"{t}\"\n");
            SweepPlan::from_str(p, &grid("\"0\"", &fine), "grdc").unwrap();
        }
    }
}
