//! The run directory: `runs/<experiment>/<seed>/`.
//!
//! ```text
//! runs/<experiment>/<seed>/
//!   run.json                      manifest: status, algo, env, seed, budget, times, version
//!   config.toml                   the resolved configuration
//!   metrics.jsonl  metrics.csv    scalar rows (see `metrics`)
//!   events.out.tfevents.<unix>.<host>[.<k>]  TensorBoard scalars (one file per start/resume)
//!   checkpoints/<env_step>/       complete checkpoints, published atomically
//!   checkpoints/best.json         the best checkpoint so far
//!   eval/final.json               final greedy evaluation      (see `evalfile`)
//!   eval/absolute.json            best checkpoint on 10× episodes
//!   replays/                      episode replays
//!   .lock                         held by the process that writes the run
//! ```
//!
//! Every whole-file write goes through [`crate::atomic::atomic_write`]. Creating a run
//! where a `run.json` already exists is refused unless the caller resumes. An open
//! [`RunDir`] holds an exclusive lock on `.lock` (the OS drops it when the process ends, so
//! a killed run leaves no stale lock): a second process that opens the same run to write it
//! is refused.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::atomic::{AtomicError, CheckpointStore, atomic_write};
use crate::metrics::LoggerPaths;

/// Manifest file name.
pub const RUN_JSON: &str = "run.json";
/// Resolved configuration file name.
pub const CONFIG_TOML: &str = "config.toml";
/// Checkpoints directory name.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// Evaluation results directory name.
pub const EVAL_DIR: &str = "eval";
/// Replays directory name.
pub const REPLAYS_DIR: &str = "replays";
/// The schema tag of `run.json`.
pub const RUN_SCHEMA: &str = "grdc.run.v1";
/// The lock file of a run being written.
pub const LOCK_FILE: &str = ".lock";

/// Errors of run-directory handling.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// The run exists and the caller did not ask to resume.
    #[error(
        "run directory {path} already exists (continue it with --resume {path}, or the whole command \
         with --resume-if-exists, which also suits --seeds and grids; or choose another --out)"
    )]
    AlreadyExists {
        /// The run directory.
        path: PathBuf,
    },
    /// Another process holds the run's lock (it is training or resuming it).
    #[error(
        "run directory {path} is in use by another grdc process (its {LOCK_FILE} is locked); \
         wait for it to finish"
    )]
    Busy {
        /// The run directory.
        path: PathBuf,
    },
    /// Resume was asked for a run that does not exist.
    #[error("no run to resume at {path} (missing run.json)")]
    NotFound {
        /// The run directory.
        path: PathBuf,
    },
    /// The manifest is not valid.
    #[error("{path}: invalid run.json: {message}")]
    BadManifest {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The run directory (or a folder above it) could not be created.
    #[error("cannot create the run directory {path}: {source}")]
    Create {
        /// The run directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// I/O failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An atomic write failed.
    #[error(transparent)]
    Atomic(#[from] AtomicError),
}

/// State of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    /// Started and not finished: running, stopped early (`stop_at`, an interrupt) with a
    /// checkpoint to resume from, or killed.
    Running,
    /// Reached its budget and wrote its final evaluation.
    Completed,
    /// Stopped by an error (see `error`).
    Failed,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunManifest {
    /// Always [`RUN_SCHEMA`].
    pub schema: String,
    /// Status.
    pub status: RunStatus,
    /// Experiment name (the directory above the seed).
    pub experiment: String,
    /// Method name, as reports group runs: the run's `method` (the algorithm preset it was
    /// started with: `grdc`, `grdc_no_comm`, `mappo`, `onpolicy_mpe`, …).
    pub algo: String,
    /// Registered env name (`cn`, `pp`, `protoss_5_vs_5`, …).
    pub env: String,
    /// Env family (`mpe`, `smac`), as registered.
    pub env_family: String,
    /// Master seed.
    pub seed: u64,
    /// Training budget in env steps.
    pub total_steps: u64,
    /// Env steps reached (updated at each checkpoint and at the end).
    #[serde(default)]
    pub env_step: u64,
    /// Start time (RFC 3339, UTC) of the first start.
    pub started: String,
    /// End time (RFC 3339, UTC) when completed or failed.
    #[serde(default)]
    pub finished: Option<String>,
    /// Times the run was resumed.
    #[serde(default)]
    pub resumes: u32,
    /// `grdc` version that wrote the run.
    pub grdc_version: String,
    /// Host name.
    #[serde(default)]
    pub host: String,
    /// The command line that started the run.
    #[serde(default)]
    pub command: Vec<String>,
    /// The error message of a failed run.
    #[serde(default)]
    pub error: Option<String>,
    /// Version of the env's dynamics (`grdc_envs::EnvEntry::version`) the run was trained
    /// on; 0 in runs of builds that did not record it. A resume on another version is
    /// refused.
    #[serde(default)]
    pub env_version: u32,
    /// Every start and resume of the run, in order: when, which build, which machine.
    #[serde(default)]
    pub sessions: Vec<Session>,
}

/// One start or resume of a run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Session {
    /// RFC 3339 UTC time it started.
    pub started: String,
    /// The grdc build ([`BUILD_ID`]).
    pub build: String,
    /// Host name.
    pub host: String,
    /// CPU model (`model name` of `/proc/cpuinfo`; empty where unknown).
    pub cpu: String,
    /// Logical CPUs available to the process.
    pub cpus: usize,
}

impl Session {
    /// This process, now.
    pub fn now() -> Self {
        Self {
            started: now_rfc3339(),
            build: BUILD_ID.to_string(),
            host: hostname(),
            cpu: cpu_model(),
            cpus: std::thread::available_parallelism().map_or(1, usize::from),
        }
    }
}

/// The grdc build: the crate version and the git commit it was built from,
/// `0.1.0+1a2b3c4d5e6f` (the version alone when built outside a git checkout). Uncommitted
/// changes are not part of it.
pub const BUILD_ID: &str = env!("GRDC_BUILD_ID");

/// The CPU model from `/proc/cpuinfo` (empty where there is none).
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_default()
}

impl RunManifest {
    /// A manifest for a new run, status `running`, started now.
    pub fn new(
        experiment: &str,
        algo: &str,
        env: &str,
        env_family: &str,
        seed: u64,
        total_steps: u64,
    ) -> Self {
        Self {
            schema: RUN_SCHEMA.into(),
            status: RunStatus::Running,
            experiment: experiment.into(),
            algo: algo.into(),
            env: env.into(),
            env_family: env_family.into(),
            seed,
            total_steps,
            env_step: 0,
            started: now_rfc3339(),
            finished: None,
            resumes: 0,
            grdc_version: env!("CARGO_PKG_VERSION").into(),
            host: hostname(),
            // `args_os`: an argument that is not UTF-8 (a path) is recorded lossily rather
            // than panicking.
            command: std::env::args_os().map(|a| a.to_string_lossy().into_owned()).collect(),
            error: None,
            env_version: 0,
            sessions: vec![Session::now()],
        }
    }

    /// Read a manifest file.
    pub fn read(path: &Path) -> Result<Self, RunDirError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| RunDirError::Io { path: path.to_path_buf(), source })?;
        let bad = |message: String| RunDirError::BadManifest { path: path.to_path_buf(), message };
        let m: Self = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if m.schema != RUN_SCHEMA {
            return Err(bad(format!("schema `{}`, expected `{RUN_SCHEMA}`", m.schema)));
        }
        Ok(m)
    }
}

/// How to open a run directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenMode {
    /// Create a new run; an existing `run.json` is an error.
    New,
    /// Resume an existing run; a missing `run.json` is an error.
    Resume,
    /// Resume if `run.json` exists, else create (what sweep jobs use).
    ResumeIfExists,
}

/// An open run directory.
#[derive(Debug)]
pub struct RunDir {
    root: PathBuf,
    manifest: RunManifest,
    resumed: bool,
    /// The manifest on disk says what `manifest` says (a new run, or [`RunDir::begin`]).
    begun: bool,
    /// Unix time the directory was opened (names the new event file).
    opened_at: f64,
    /// The locked `.lock` of a run opened for writing (`None` for [`RunDir::load`]).
    _lock: Option<std::fs::File>,
}

/// Create and exclusively lock `dir/.lock` without waiting. `None` where the file system
/// cannot lock (some cluster file systems mounted without lock support): the run is then
/// opened without the guard rather than not at all.
fn lock_run(dir: &Path) -> Result<Option<std::fs::File>, RunDirError> {
    let path = dir.join(LOCK_FILE);
    let io = |source| RunDirError::Io { path: path.clone(), source };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(io)?;
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(std::fs::TryLockError::WouldBlock) => {
            Err(RunDirError::Busy { path: dir.to_path_buf() })
        }
        Err(std::fs::TryLockError::Error(_)) => Ok(None),
    }
}

/// `<root>/<experiment>/<seed>`.
pub fn run_path(root: &Path, experiment: &str, seed: u64) -> PathBuf {
    root.join(experiment).join(seed.to_string())
}

impl RunDir {
    /// Open `dir` in `mode`. For a new run, `manifest` is written; for a resumed run the
    /// stored manifest is kept (its `resumes` count incremented, status back to `running`)
    /// and `manifest` only checked for the same algo, env and seed. A resumed run's
    /// directory is not changed until [`RunDir::begin`]: a resume that fails to load its
    /// checkpoint or metrics before it leaves a completed run as it was.
    pub fn open(dir: &Path, manifest: RunManifest, mode: OpenMode) -> Result<Self, RunDirError> {
        let manifest_path = dir.join(RUN_JSON);
        if mode == OpenMode::Resume && !manifest_path.exists() {
            // Refused before anything is created.
            return Err(RunDirError::NotFound { path: dir.to_path_buf() });
        }
        std::fs::create_dir_all(dir)
            .map_err(|source| RunDirError::Create { path: dir.to_path_buf(), source })?;
        let lock = lock_run(dir)?;
        // Decided under the lock, so two processes cannot both create the run.
        let exists = manifest_path.exists();
        let resume = match (mode, exists) {
            (OpenMode::New, true) => {
                return Err(RunDirError::AlreadyExists { path: dir.to_path_buf() });
            }
            (OpenMode::Resume, false) => {
                return Err(RunDirError::NotFound { path: dir.to_path_buf() });
            }
            (OpenMode::New, false) | (OpenMode::ResumeIfExists, false) => false,
            (_, true) => true,
        };
        let manifest = if resume {
            let mut stored = RunManifest::read(&manifest_path)?;
            for (what, a, b) in [
                ("algo", &stored.algo, &manifest.algo),
                ("env", &stored.env, &manifest.env),
                ("seed", &stored.seed.to_string(), &manifest.seed.to_string()),
            ] {
                if a != b {
                    return Err(RunDirError::BadManifest {
                        path: manifest_path.clone(),
                        message: format!("resuming with {what} `{b}` but the run has `{a}`"),
                    });
                }
            }
            let (had, has) = (stored.env_version, manifest.env_version);
            // A run that records no version is of a build before versions were recorded,
            // when every env stepped version 1 (or an older, unnumbered one).
            let trained_on = if had == 0 {
                String::from("a version before 2 (the run records none)")
            } else {
                format!("version {had}")
            };
            if has != 0 && had.max(1) != has {
                return Err(RunDirError::BadManifest {
                    path: manifest_path.clone(),
                    message: format!(
                        "the run was trained on {trained_on} of env `{}`'s dynamics and this \
                         build has version {has}: a resume would continue on other dynamics \
                         (start a new run)",
                        stored.env
                    ),
                });
            }
            if stored.env_version == 0 {
                stored.env_version = has;
            }
            stored.sessions.extend(manifest.sessions.iter().cloned());
            stored.resumes += 1;
            stored.status = RunStatus::Running;
            stored.finished = None;
            stored.error = None;
            stored
        } else {
            manifest
        };
        for sub in [CHECKPOINTS_DIR, EVAL_DIR, REPLAYS_DIR] {
            let p = dir.join(sub);
            std::fs::create_dir_all(&p)
                .map_err(|source| RunDirError::Io { path: p.clone(), source })?;
        }
        // The half-written files of a process that died inside an atomic write (the lock is
        // ours, so no other writer is at work).
        for d in [dir.to_path_buf(), dir.join(EVAL_DIR), dir.join(CHECKPOINTS_DIR)] {
            crate::atomic::remove_stale_temp_files(&d)?;
        }
        let mut rd = Self {
            root: dir.to_path_buf(),
            manifest,
            resumed: resume,
            begun: false,
            opened_at: unix_now(),
            _lock: lock,
        };
        if !resume {
            rd.begin()?;
        }
        Ok(rd)
    }

    /// Start writing the run: the manifest says `running` and its end-of-run evaluations are
    /// removed. A completed run's score its old budget; a running run's are those of an end
    /// that a crash cut short (a kill during the final evaluations), perhaps at a budget the
    /// resume now extends. Either way the run writes them again when it ends. A resume calls
    /// it once its checkpoint and metric files have loaded; a new run is begun by
    /// [`RunDir::open`]. Idempotent.
    pub fn begin(&mut self) -> Result<(), RunDirError> {
        if self.begun {
            return Ok(());
        }
        self.write_manifest()?;
        self.begun = true;
        // After the manifest says `running`, so that no crash leaves a completed run
        // without its evaluations.
        remove_end_of_run_files(&self.eval_dir())?;
        Ok(())
    }

    /// Whether [`RunDir::begin`] has written the manifest of this open.
    pub fn begun(&self) -> bool {
        self.begun
    }

    /// Open an existing run read-only (e.g. for `grdc eval`); nothing is written.
    pub fn load(dir: &Path) -> Result<Self, RunDirError> {
        let path = dir.join(RUN_JSON);
        if !path.exists() {
            return Err(RunDirError::NotFound { path: dir.to_path_buf() });
        }
        Ok(Self {
            root: dir.to_path_buf(),
            manifest: RunManifest::read(&path)?,
            resumed: false,
            begun: false,
            opened_at: unix_now(),
            _lock: None,
        })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// Whether this open resumed an existing run.
    pub fn resumed(&self) -> bool {
        self.resumed
    }

    /// The manifest.
    pub fn manifest(&self) -> &RunManifest {
        &self.manifest
    }

    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join(CONFIG_TOML)
    }

    /// `eval/`.
    pub fn eval_dir(&self) -> PathBuf {
        self.root.join(EVAL_DIR)
    }

    /// `replays/`.
    pub fn replays_dir(&self) -> PathBuf {
        self.root.join(REPLAYS_DIR)
    }

    /// The checkpoint store `checkpoints/`.
    pub fn checkpoints(&self) -> Result<CheckpointStore, RunDirError> {
        Ok(CheckpointStore::open(self.root.join(CHECKPOINTS_DIR))?)
    }

    /// Paths for [`crate::metrics::MetricsLogger`], with a new event file
    /// `events.out.tfevents.<unix seconds>.<host>` named after the time this was opened, or
    /// `….<host>.<k>` (`k = 1, 2, …`) when a start of the same second already has that name.
    pub fn logger_paths(&self) -> LoggerPaths {
        let base =
            format!("events.out.tfevents.{}.{}", self.opened_at as u64, sanitize(&hostname()));
        let mut path = self.root.join(&base);
        let mut k = 1;
        while path.exists() {
            path = self.root.join(format!("{base}.{k}"));
            k += 1;
        }
        LoggerPaths { dir: self.root.clone(), tfevents: Some(path) }
    }

    /// Unix time (seconds) at which the directory was opened.
    pub fn opened_at(&self) -> f64 {
        self.opened_at
    }

    /// Write the resolved configuration (atomically).
    pub fn write_config(&self, toml_text: &str) -> Result<(), RunDirError> {
        Ok(atomic_write(&self.config_path(), toml_text.as_bytes())?)
    }

    /// Record a new training budget (a resume with a larger `--steps`) in the manifest.
    pub fn set_total_steps(&mut self, total_steps: u64) -> Result<(), RunDirError> {
        self.manifest.total_steps = total_steps;
        self.write_manifest()
    }

    /// Record progress (`env_step`) in the manifest.
    pub fn set_env_step(&mut self, env_step: u64) -> Result<(), RunDirError> {
        self.manifest.env_step = env_step;
        self.write_manifest()
    }

    /// Mark the run completed at `env_step`.
    pub fn mark_completed(&mut self, env_step: u64) -> Result<(), RunDirError> {
        self.manifest.env_step = env_step;
        self.manifest.status = RunStatus::Completed;
        self.manifest.finished = Some(now_rfc3339());
        self.write_manifest()
    }

    /// Mark the run failed with `error`.
    pub fn mark_failed(&mut self, error: &str) -> Result<(), RunDirError> {
        self.manifest.status = RunStatus::Failed;
        self.manifest.finished = Some(now_rfc3339());
        self.manifest.error = Some(error.to_string());
        self.write_manifest()
    }

    fn write_manifest(&self) -> Result<(), RunDirError> {
        let text = serde_json::to_string_pretty(&self.manifest).map_err(|e| {
            RunDirError::BadManifest { path: self.root.join(RUN_JSON), message: e.to_string() }
        })?;
        Ok(atomic_write(&self.root.join(RUN_JSON), format!("{text}\n").as_bytes())?)
    }
}

/// Remove the end-of-training evaluations of a completed run about to train on
/// ([`crate::evalfile::END_OF_RUN_FILES`]): until the run ends again they would score its
/// old budget (in `grdc report`'s Table 1, for one). A file that is not there is fine.
fn remove_end_of_run_files(eval_dir: &Path) -> Result<(), RunDirError> {
    for name in crate::evalfile::END_OF_RUN_FILES {
        let path = eval_dir.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => return Err(RunDirError::Io { path, source }),
        }
    }
    Ok(())
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// The current time as RFC 3339 UTC (`2026-12-14T00:23:55Z`).
pub fn now_rfc3339() -> String {
    rfc3339(SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0))
}

/// Unix seconds as RFC 3339 UTC (civil-from-days, proleptic Gregorian).
pub fn rfc3339(unix_secs: u64) -> String {
    let days = (unix_secs / 86_400) as i64;
    let secs = unix_secs % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", secs / 3600, secs / 60 % 60, secs % 60)
}

/// The host name (`/proc/sys/kernel/hostname`, `/etc/hostname`, `$HOSTNAME`, else
/// `localhost`).
pub fn hostname() -> String {
    for p in ["/proc/sys/kernel/hostname", "/etc/hostname"] {
        if let Ok(s) = std::fs::read_to_string(p) {
            let s = s.trim();
            if !s.is_empty() {
                return s.to_string();
            }
        }
    }
    std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()).unwrap_or_else(|| "localhost".into())
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_dates() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_797_207_835), "2026-12-14T00:23:55Z");
    }

    #[test]
    fn refuses_to_overwrite_and_resumes() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = run_path(tmp.path(), "grdc_pp", 3);
        let m = RunManifest::new("grdc_pp", "grdc", "pp", "mpe", 3, 1000);
        assert!(matches!(
            RunDir::open(&dir, m.clone(), OpenMode::Resume),
            Err(RunDirError::NotFound { .. })
        ));
        assert!(!dir.exists(), "a refused resume creates nothing");
        let mut rd = RunDir::open(&dir, m.clone(), OpenMode::New).unwrap();
        rd.mark_completed(1000).unwrap();
        // While it is open for writing, nobody else may open it to write.
        for mode in [OpenMode::New, OpenMode::Resume, OpenMode::ResumeIfExists] {
            let err = RunDir::open(&dir, m.clone(), mode).unwrap_err();
            assert!(matches!(err, RunDirError::Busy { .. }), "{mode:?}: {err}");
            assert!(err.to_string().contains(&dir.display().to_string()));
        }
        assert_eq!(RunDir::load(&dir).unwrap().manifest().status, RunStatus::Completed);
        drop(rd);
        let err = RunDir::open(&dir, m.clone(), OpenMode::New).unwrap_err();
        assert!(matches!(err, RunDirError::AlreadyExists { .. }), "{err}");
        let mut rd = RunDir::open(&dir, m.clone(), OpenMode::ResumeIfExists).unwrap();
        assert!(rd.resumed());
        assert_eq!(rd.manifest().resumes, 1);
        assert_eq!(rd.manifest().status, RunStatus::Running);
        // On disk the run is as it was until the resume begins.
        let on_disk = || RunDir::load(&dir).unwrap().manifest().clone();
        assert_eq!((on_disk().status, on_disk().resumes), (RunStatus::Completed, 0));
        assert!(!rd.begun());
        rd.begin().unwrap();
        assert_eq!((on_disk().status, on_disk().resumes), (RunStatus::Running, 1));
        drop(rd);
        let mut other = m;
        other.seed = 4;
        assert!(RunDir::open(&dir, other, OpenMode::Resume).is_err());
        assert_eq!(RunDir::load(&dir).unwrap().manifest().env, "pp");
        // A manifest of another schema is refused, naming it.
        let path = dir.join(RUN_JSON);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, text.replace(RUN_SCHEMA, "grdc.run.v9")).unwrap();
        let err = RunDir::load(&dir).unwrap_err().to_string();
        assert!(err.contains("schema `grdc.run.v9`") && err.contains("run.json"), "{err}");
    }

    #[test]
    fn a_resume_records_its_session_and_refuses_other_dynamics() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = run_path(tmp.path(), "mappo_pp", 0);
        let mut m = RunManifest::new("mappo_pp", "mappo", "pp", "mpe", 0, 1000);
        m.env_version = 1;
        let first = m.sessions.clone();
        assert_eq!(first.len(), 1);
        assert_eq!(first[0].build, BUILD_ID);
        assert!(first[0].build.starts_with(env!("CARGO_PKG_VERSION")) && first[0].cpus >= 1);
        drop(RunDir::open(&dir, m.clone(), OpenMode::New).unwrap());
        let rd = RunDir::open(&dir, m.clone(), OpenMode::Resume).unwrap();
        assert_eq!(rd.manifest().sessions.len(), 2, "the resume is a session of its own");
        drop(rd);
        let mut other = m.clone();
        other.env_version = 2;
        let err = RunDir::open(&dir, other.clone(), OpenMode::Resume).unwrap_err().to_string();
        assert!(
            err.contains("version 1 of env `pp`'s dynamics and this build has version 2"),
            "{err}"
        );
        // A run of a build that did not record the version takes this build's.
        let path = dir.join(RUN_JSON);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("env_version");
        v.as_object_mut().unwrap().remove("sessions");
        std::fs::write(&path, v.to_string()).unwrap();
        let rd = RunDir::open(&dir, m, OpenMode::Resume).unwrap();
        assert_eq!((rd.manifest().env_version, rd.manifest().sessions.len()), (1, 1));
        drop(rd);
        // Such a run stepped version 1 at the latest: a build of version 2 refuses it.
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        v["env_version"] = 0.into();
        std::fs::write(&path, v.to_string()).unwrap();
        let err = RunDir::open(&dir, other, OpenMode::Resume).unwrap_err().to_string();
        assert!(
            err.contains(
                "trained on a version before 2 (the run records none) of env `pp`'s dynamics \
                 and this build has version 2"
            ),
            "{err}"
        );
    }

    #[test]
    fn starts_in_one_second_get_their_own_event_files() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = run_path(tmp.path(), "grdc_pp", 0);
        let m = RunManifest::new("grdc_pp", "grdc", "pp", "mpe", 0, 1000);
        let rd = RunDir::open(&dir, m, OpenMode::New).unwrap();
        let mut seen = Vec::new();
        for k in 0..3 {
            let path = rd.logger_paths().tfevents.unwrap();
            assert!(!seen.contains(&path), "start {k} reuses {}", path.display());
            crate::tfevents::EventWriter::create(&path, rd.opened_at()).unwrap();
            seen.push(path);
        }
        let names: Vec<String> =
            seen.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert!(names[1] == format!("{}.1", names[0]) && names[2] == format!("{}.2", names[0]));
        // The writer never empties an existing file.
        let err = crate::tfevents::EventWriter::create(&seen[0], 0.0).unwrap_err();
        assert!(err.to_string().contains(&names[0]), "{err}");
        assert!(std::fs::metadata(&seen[0]).unwrap().len() > 0);
    }

    #[test]
    fn an_output_root_that_is_a_file_is_named_as_the_run_directory_it_blocks() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("runs");
        std::fs::write(&file, "not a folder").unwrap();
        let dir = run_path(&file, "grdc_pp", 0);
        let m = RunManifest::new("grdc_pp", "grdc", "pp", "mpe", 0, 1000);
        let err = RunDir::open(&dir, m, OpenMode::New).unwrap_err();
        assert!(matches!(err, RunDirError::Create { .. }), "{err}");
        let text = err.to_string();
        assert!(text.starts_with("cannot create the run directory"), "{text}");
        assert!(text.contains(&dir.display().to_string()), "{text}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "not a folder");
    }
}
