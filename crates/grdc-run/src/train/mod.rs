//! `grdc train`: the training runner on the MAPPO chassis.
//!
//! [`train`] builds the env vector, the policy and the [`Trainer`] from a [`TrainConfig`],
//! opens the run directory (`runs/<experiment>/<seed>/`), and loops rollout + update until
//! the budget is spent, logging one metrics row per iteration, evaluating greedily every
//! `eval.interval` env steps on separate evaluation envs, and writing complete checkpoints
//! every `checkpoint.interval` env steps (and at the end). [`TrainOptions::resume`]
//! continues a run from its newest checkpoint; the continued run equals an uninterrupted
//! one bit for bit (metrics rows except the timing columns, parameters, checkpoints).
//! [`TrainOptions::stop_at`] and [`TrainOptions::interrupt`] (the CLI's Ctrl-C) end a run
//! early at an iteration boundary, with a checkpoint to continue from.
//!
//! Checkpoint files (`checkpoints/<env_step>/`): `actor.safetensors`, `critic.safetensors`,
//! `actor_optim.safetensors`, `critic_optim.safetensors` (Adam moments and steps),
//! `target_critic.safetensors` (with `critic_target = "td_target"`), `trainer.json`
//! (counters, ValueNorm, random streams, method state), `buffer.safetensors` (the last
//! observations, masks and recurrent states), `env.bin` (the env vector's snapshot) and
//! `checksums.json` (the size and CRC32C of every other file, checked by every load:
//! [`crate::atomic::CheckpointReader`]).

pub mod config;
pub mod eval;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use grdc_algos::comm::{CommMethod, CommPolicy};
use grdc_algos::g2anet::G2aActor;
use grdc_algos::grdc::{GrdcPolicy, RoleTelemetryWriter};
use grdc_algos::keyed::{KeyedActor, KeyedPolicy};
use grdc_algos::masia::MasiaPolicy;
use grdc_algos::rode::RodePolicy;
use grdc_algos::roma::RomaActor;
use grdc_algos::t2mac::T2macPolicy;
use grdc_algos::tgcnet::TgcActor;
use grdc_algos::{IterationStats, MappoPolicy, Policy, TrainError, Trainer, TrainerState};
use grdc_envs::{EnvError, EnvSpec, VecEnvApi, registry, rng};
use grdc_nn::TensorFile;
use serde::{Deserialize, Serialize};

use crate::atomic::{AtomicError, BestMarker, CheckpointReader, Retention};
use crate::config::ConfigError;
use crate::evalfile::{EvalFile, EvalFileError, EvalKind};
use crate::metrics::{MetricsError, MetricsLogger, Row, keys};
use crate::progress::{Progress, ProgressMode, ProgressStats};
use crate::rundir::{OpenMode, RunDir, RunDirError, RunManifest, run_path};
use crate::stats::mean;

pub use config::{ConfigSources, TrainConfig};

/// The algorithms `grdc train --algo` accepts (by their `algo` key), with a description.
pub fn algorithms() -> Vec<(&'static str, &'static str)> {
    vec![
        (
            "mappo",
            "MAPPO: shared recurrent actor, centralised recurrent critic, PPO (marlbenchmark/on-policy)",
        ),
        (
            "grdc",
            "GRDC: graph-driven role discovery and intra-role communication on the MAPPO chassis",
        ),
        (
            "commnet",
            "CommNet: mean messages among living teammates on the MAPPO chassis (Sukhbaatar et al. 2016)",
        ),
        (
            "ic3net",
            "IC3Net: CommNet with a learned talk/silent gate on the MAPPO chassis (Singh et al. 2019)",
        ),
        (
            "tarmac",
            "TarMAC: signature-query attention messages on the MAPPO chassis (Das et al. 2019)",
        ),
        (
            "dgn",
            "DGN: relation layers over the visibility graph on the MAPPO chassis (Jiang et al. 2020)",
        ),
        (
            "g2anet",
            "G2ANet: a hard (bidirectional GRU over pairs, Gumbel gate) and a soft attention on the MAPPO chassis (Liu et al. 2020)",
        ),
        (
            "masia",
            "MASIA: an aggregated team latent with self-supervised prediction on the MAPPO chassis (Guan et al. 2022)",
        ),
        (
            "tgcnet",
            "TGCNet: a trainable hard-attention graph and transformer blocks on the MAPPO chassis (Zhang et al. 2025)",
        ),
        (
            "t2mac",
            "T2MAC: targeted messages fused as Dirichlet evidence by subjective logic on the MAPPO chassis (Sun et al. 2024)",
        ),
        (
            "rode",
            "RODE: roles from clustered action effects, chosen every 5 steps, on the MAPPO chassis (Wang et al. 2021); `--algo srmarl` is SR-MARL, its structural-entropy roles (Zeng et al. 2023)",
        ),
        (
            "roma",
            "ROMA: Gaussian roles from observations that generate the policy head, with identifiability and specialisation losses, on the MAPPO chassis (Wang et al. 2020)",
        ),
    ]
}

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Run directory.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    /// Metrics files.
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    /// Environment.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Trainer.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// An update diverged ([`TrainError::Diverged`]): nothing of that iteration was logged
    /// or checkpointed.
    #[error("{source}; {}", newest_checkpoint_note(*.newest))]
    Diverged {
        /// The trainer's error, naming the iteration, the env step and the value.
        source: TrainError,
        /// The env step of the run's newest checkpoint when it diverged (`None`: none yet).
        newest: Option<u64>,
    },
    /// A tensor file could not be read or does not fit (the error names the file).
    #[error(transparent)]
    Nn(#[from] grdc_nn::NnError),
    /// Atomic file operations.
    #[error(transparent)]
    Atomic(#[from] AtomicError),
    /// Evaluation file.
    #[error(transparent)]
    EvalFile(#[from] EvalFileError),
    /// Unknown algorithm.
    #[error("unknown algorithm `{name}` (key `algo`){hint}; known: {known}")]
    UnknownAlgo {
        /// Requested name.
        name: String,
        /// ` (did you mean `x`?)` for a near miss, else empty.
        hint: String,
        /// Known names.
        known: String,
    },
    /// A checkpoint is missing or unreadable.
    #[error("{path}: {message}")]
    Checkpoint {
        /// File or directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A configuration value is unusable.
    #[error("{key}: {message}")]
    Invalid {
        /// Dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
}

impl From<grdc_algos::OptionError> for RunError {
    fn from(e: grdc_algos::OptionError) -> Self {
        Self::Invalid { key: e.path(), message: e.message }
    }
}

/// Build the policy named by `cfg.algo` for `spec`, initialised from stream
/// `(seed, INIT, 0)`.
pub fn build_policy(cfg: &TrainConfig, spec: &EnvSpec) -> Result<Box<dyn Policy>, RunError> {
    cfg.model.validate()?;
    let mut init = rng::stream(cfg.seed, rng::domain::INIT, 0);
    match cfg.algo.as_str() {
        "mappo" => Ok(Box::new(MappoPolicy::new(
            spec.n_agents,
            spec.obs_dim,
            spec.state_dim,
            spec.n_actions,
            cfg.model.clone(),
            &mut init,
        ))),
        "grdc" => {
            let policy = GrdcPolicy::new(
                spec.n_agents,
                spec.obs_dim,
                spec.state_dim,
                spec.n_actions,
                cfg.model.clone(),
                cfg.grdc.clone(),
                cfg.seed,
                &mut init,
            )?;
            Ok(Box::new(policy))
        }
        name @ ("commnet" | "tarmac" | "dgn" | "ic3net") => {
            let method = CommMethod::from_name(name).expect("a communication baseline");
            let policy = CommPolicy::new(
                method,
                spec.n_agents,
                spec.obs_dim,
                spec.state_dim,
                spec.n_actions,
                cfg.model.clone(),
                cfg.comm.clone(),
                &mut init,
            )?;
            Ok(Box::new(policy))
        }
        "g2anet" => keyed::<G2aActor>(cfg, spec, cfg.g2anet.clone(), &mut init),
        "masia" => {
            let policy = MasiaPolicy::new(
                spec.n_agents,
                spec.obs_dim,
                spec.state_dim,
                spec.n_actions,
                cfg.model.clone(),
                cfg.masia.clone(),
                &mut init,
            )?;
            Ok(Box::new(policy))
        }
        "tgcnet" => keyed::<TgcActor>(cfg, spec, cfg.tgcnet.clone(), &mut init),
        "t2mac" => {
            let policy = T2macPolicy::new(
                spec.n_agents,
                spec.obs_dim,
                spec.state_dim,
                spec.n_actions,
                cfg.model.clone(),
                cfg.t2mac.clone(),
                &mut init,
            )?;
            Ok(Box::new(policy))
        }
        "rode" => {
            // SMAC's action layout (no-op, stop, moves, attacks) for the `auto` rules.
            let smac_actions =
                grdc_envs::registry::entry(&spec.name).is_ok_and(|e| e.family == "smac");
            let policy = RodePolicy::new(
                spec.n_agents,
                spec.obs_dim,
                spec.state_dim,
                spec.n_actions,
                cfg.model.clone(),
                cfg.rode.clone(),
                smac_actions,
                cfg.seed,
                &mut init,
            )?;
            Ok(Box::new(policy))
        }
        "roma" => keyed::<RomaActor>(cfg, spec, cfg.roma.clone(), &mut init),
        other => Err(unknown_algo(other)),
    }
}

/// The error for an `algo` that [`algorithms`] does not list.
fn unknown_algo(name: &str) -> RunError {
    RunError::UnknownAlgo {
        name: name.to_string(),
        hint: grdc_envs::suggest::hint(name, algorithms().iter().map(|a| a.0)),
        known: algorithms().iter().map(|a| a.0).collect::<Vec<_>>().join(", "),
    }
}

/// The checks of a configuration that need the registries: `env` is a registered env that
/// accepts `env_params` (names and ranges, as building it would check them) and `algo` is
/// one of [`algorithms`]. [`train`] makes them before it touches a run directory; a command
/// calls this to refuse a configuration before it announces the run.
pub fn check_registered(cfg: &TrainConfig) -> Result<(), RunError> {
    let entry = registry::entry(&cfg.env)?;
    (entry.params)(&cfg.env_params)?;
    if algorithms().iter().all(|a| a.0 != cfg.algo) {
        return Err(unknown_algo(&cfg.algo));
    }
    Ok(())
}

/// The checks of a new run's configuration that need its env (a run's saved configuration
/// from a build before them still loads, as it trained): [`check_registered`], RODE's
/// k-means clusters at most the env's actions ([`grdc_algos::rode::RodeConfig::check_clusters`]),
/// and the policy builds for the env (what an algorithm checks against the env's sizes),
/// so that a sweep refuses a cell before any job starts.
pub fn check_new_run(cfg: &TrainConfig) -> Result<(), RunError> {
    check_registered(cfg)?;
    let env = registry::make(&cfg.env, &cfg.env_params, 1, cfg.seed, rng::domain::ENV)?;
    if cfg.algo == "rode" {
        cfg.rode.check_clusters(env.spec().n_actions)?;
    }
    build_policy(cfg, env.spec())?;
    Ok(())
}

/// A [`KeyedPolicy`] of actor `A` with its options `options`.
fn keyed<A: KeyedActor + 'static>(
    cfg: &TrainConfig,
    spec: &EnvSpec,
    options: A::Config,
    init: &mut rand_chacha::ChaCha8Rng,
) -> Result<Box<dyn Policy>, RunError> {
    let (n, o, st, a) = (spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions);
    let policy = KeyedPolicy::<A>::new(n, o, st, a, cfg.model.clone(), options, cfg.seed, init)?;
    Ok(Box::new(policy))
}

/// Options of [`train`] that are not part of the configuration.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Output root (`runs`); the run goes to `<root>/<experiment>/<seed>/`.
    pub out_root: PathBuf,
    /// Continue the run in this directory from its newest checkpoint.
    pub resume: Option<PathBuf>,
    /// Stop (with a checkpoint, without completing the run) once this many env steps are
    /// reached.
    pub stop_at: Option<u64>,
    /// Set from another thread or a signal handler (Ctrl-C): the run stops after the current
    /// iteration with a checkpoint, as at `stop_at`, and can be resumed from it.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Progress display.
    pub progress: ProgressMode,
    /// Told what a resume dropped from the metric files besides the rows after its
    /// checkpoint (a torn last line; [`MetricsLogger::notes`]), one sentence a call.
    pub notice: Option<fn(&str)>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            out_root: PathBuf::from("runs"),
            resume: None,
            stop_at: None,
            interrupt: None,
            progress: ProgressMode::Auto,
            notice: None,
        }
    }
}

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Env steps reached.
    pub env_step: u64,
    /// Whether the budget was reached.
    pub completed: bool,
    /// The final evaluation, when the run completed.
    pub final_eval: Option<EvalFile>,
    /// Env steps per second over this invocation.
    pub sps: f64,
    /// Env steps this invocation trained (0: nothing to do, e.g. a `--stop-at` the run had
    /// reached already).
    pub trained: u64,
}

/// `trainer.json` of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointMeta {
    schema: String,
    algo: String,
    env: String,
    trainer: TrainerState,
    /// Wall-clock seconds of training before this checkpoint.
    wall_s: f64,
    /// The best checkpoint as of this one (this one included). A resume takes it from here,
    /// not from `best.json`, which a crash between publishing the checkpoint and rewriting
    /// the marker leaves one evaluation behind. Always written; absent in checkpoints of
    /// older builds.
    #[serde(default)]
    best: Option<BestAsOf>,
    /// The checkpoint has a `checksums.json`. Always written (`true`); absent in checkpoints
    /// of older builds, which have none and are read unchecked.
    #[serde(default)]
    checksums: bool,
    /// The run's seed. Always written; absent in checkpoints of older builds.
    #[serde(default)]
    seed: Option<u64>,
    /// The resolved configuration the checkpoint was trained under (the run's `config.toml`
    /// then). A resume refuses a run whose `config.toml` differs from it in anything but the
    /// budget and `threads` (an edit, or a checkpoint of another run copied in). Always
    /// written; absent in checkpoints of older builds.
    #[serde(default)]
    config: Option<String>,
}

/// The keys a resume may change: the budget (`--steps`) and the thread count (results do
/// not depend on it).
pub const RESUMABLE_KEYS: [&str; 2] = ["total_steps", "threads"];

/// The `config` of a checkpoint of `cfg`: its resolved configuration without
/// [`RESUMABLE_KEYS`], so that one seed writes the same checkpoint for any thread count and
/// across a resume to a larger budget.
fn trained_config(cfg: &TrainConfig) -> Result<String, RunError> {
    let mut table = crate::config::resolved_table(cfg)?;
    for key in RESUMABLE_KEYS {
        table.remove(key);
    }
    toml::to_string(&table)
        .map_err(|e| RunError::Config(crate::config::ConfigError::Serialize(e.to_string())))
}

/// A checkpoint of `meta` continues the run configured by `cfg`: the same seed, and the
/// same configuration but for [`RESUMABLE_KEYS`]; the error names each differing key.
fn check_same_run(meta: &CheckpointMeta, cfg: &TrainConfig, path: &Path) -> Result<(), RunError> {
    let bad = |message: String| RunError::Checkpoint { path: path.to_path_buf(), message };
    if let Some(seed) = meta.seed.filter(|s| *s != cfg.seed) {
        return Err(bad(format!(
            "seed {seed}, but the run's configuration trains seed {}: a checkpoint of another \
             run",
            cfg.seed
        )));
    }
    let Some(text) = &meta.config else { return Ok(()) };
    let trained: toml::Table = text.parse().map_err(|e| bad(format!("`config`: {e}")))?;
    let now = crate::config::resolved_table(cfg)?;
    let changed = crate::config::changed_keys(&trained, &now, &RESUMABLE_KEYS);
    if changed.is_empty() {
        return Ok(());
    }
    Err(bad(format!(
        "trained under another configuration than the run's config.toml ({}): an edited \
         config.toml, or a checkpoint of another run; only the budget and `threads` may change \
         on a resume",
        changed.join(", ")
    )))
}

/// The best checkpoint as of a checkpoint, in its `trainer.json`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BestAsOf {
    /// `None` before the first periodic evaluation.
    marker: Option<BestMarker>,
}

const CKPT_SCHEMA: &str = "grdc.checkpoint.v1";
const TRAINER_JSON: &str = "trainer.json";
const ENV_BIN: &str = "env.bin";
const BUFFER_FILE: &str = "buffer.safetensors";

/// Move the `f32` arrays of `s` (last observations, masks, recurrent states) into a tensor
/// file, so they are stored bit for bit.
fn split_state(mut s: TrainerState) -> (TrainerState, TensorFile) {
    let mut f = TensorFile::default();
    for (name, v) in state_arrays(&mut s) {
        let data = std::mem::take(v);
        f.tensors.push((name.to_string(), grdc_nn::Tensor::from_vec([data.len()], data)));
    }
    (s, f)
}

/// Inverse of [`split_state`].
fn join_state(s: &mut TrainerState, f: &TensorFile, path: &Path) -> Result<(), RunError> {
    for (name, v) in state_arrays(s) {
        let t = f.get(name).ok_or_else(|| RunError::Checkpoint {
            path: path.to_path_buf(),
            message: format!("missing tensor `{name}`"),
        })?;
        *v = t.data().to_vec();
    }
    Ok(())
}

fn state_arrays(s: &mut TrainerState) -> [(&'static str, &mut Vec<f32>); 8] {
    [
        ("obs", &mut s.obs),
        ("state", &mut s.state),
        ("avail", &mut s.avail),
        ("visible", &mut s.visible),
        ("alive", &mut s.alive),
        ("masks", &mut s.masks),
        ("h_actor", &mut s.h_actor),
        ("h_critic", &mut s.h_critic),
    ]
}

/// Resolve a run directory for `grdc train --resume DIR` and read its configuration.
pub fn resume_config(dir: &Path) -> Result<(TrainConfig, String), RunError> {
    let path = dir.join(crate::rundir::CONFIG_TOML);
    let cfg = config::parse_resolved(&path)?;
    let text = crate::config::resolved_toml(&cfg)?;
    Ok((cfg, text))
}

/// Train (or resume) a run. Runs inside a pool of `cfg.threads` threads when set (at most
/// the cores, or [`MIN_THREAD_CAP`] on a smaller machine: [`worker_threads`]).
/// `config_text` is the resolved TOML of `cfg`: a new run's `config.toml`, and a resumed
/// run's when `cfg.total_steps` changes its budget (which its manifest then records too).
/// A resume refuses a budget below the newest checkpoint and a completed run at its budget;
/// with `stop_at` at or below the newest checkpoint it does nothing.
pub fn train(
    cfg: &TrainConfig,
    config_text: &str,
    opts: &TrainOptions,
) -> Result<TrainOutcome, RunError> {
    cfg.validate()?;
    check_registered(cfg)?;
    match worker_pool(cfg.threads)? {
        Some(pool) => pool.install(|| train_inner(cfg, config_text, opts)),
        None => train_inner(cfg, config_text, opts),
    }
}

/// The fewest threads a `threads` option is capped to, whatever the cores: a machine with
/// fewer cores still runs 2–4 real threads when asked, so its results can be checked against
/// one thread's.
pub const MIN_THREAD_CAP: usize = 4;

/// The worker threads started for the option `threads` (0 = all cores): at most the cores
/// this process may use, or [`MIN_THREAD_CAP`] where that is more. More threads than cores
/// only slow a run down (results never depend on the count), and a pool of 10⁵ threads
/// takes minutes to start.
pub fn worker_threads(threads: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    if threads == 0 { cores } else { threads.min(cores.max(MIN_THREAD_CAP)) }
}

/// The absolute metric re-evaluates the best checkpoint on this many times
/// `eval.episodes` episodes.
pub const ABSOLUTE_EPISODES_FACTOR: usize = 10;

/// What a run of `cfg` does otherwise than its options read, each said when it starts: a
/// budget that ends at the next whole iteration, a `threads` above [`worker_threads`], and
/// an `eval.num_envs` above `eval.episodes` (an evaluation steps at most one env per
/// episode; the absolute metric plays [`ABSOLUTE_EPISODES_FACTOR`] times as many).
pub fn start_notes(cfg: &TrainConfig) -> Vec<String> {
    let mut notes = Vec::new();
    let per_iteration = (cfg.ppo.num_envs * cfg.ppo.rollout_len) as u64;
    let end = budget_end(cfg);
    if end != cfg.total_steps {
        notes.push(format!(
            "{} is not a multiple of the {per_iteration} env steps of an iteration; the run \
             trains whole iterations and ends at {end} env steps",
            cfg.total_steps
        ));
    }
    let started = worker_threads(cfg.threads);
    if cfg.threads > started {
        notes.push(format!(
            "threads = {} starts {started} worker threads, the most this process uses here \
             (results do not depend on the count)",
            cfg.threads
        ));
    }
    let (ne, episodes) = (cfg.eval.num_envs, cfg.eval.episodes);
    if ne > episodes {
        let absolute = episodes * ABSOLUTE_EPISODES_FACTOR;
        notes.push(format!(
            "eval.num_envs = {ne} is more than the eval.episodes = {episodes}: each periodic \
             and final evaluation steps {episodes} envs, one per episode (the absolute metric, \
             {absolute} episodes, steps {})",
            ne.min(absolute)
        ));
    }
    notes
}

/// The pool of [`worker_threads`]`(threads)` threads that a run with the option `threads`
/// runs in; `None` for 0 (rayon's global pool).
pub fn worker_pool(threads: usize) -> Result<Option<rayon::ThreadPool>, RunError> {
    if threads == 0 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(worker_threads(threads))
        .build()
        .map(Some)
        .map_err(|e| RunError::Invalid { key: "threads".into(), message: e.to_string() })
}

/// The newest checkpoint step of the run in `dir` that is being resumed (`None`: it has
/// none, so it starts over from step 0) and whether the run is complete at it, after
/// refusing a resume that cannot do what it is asked: a budget below the steps already
/// done, or a completed run without a larger budget.
fn check_resume(
    dir: &Path,
    cfg: &TrainConfig,
    stop_at: Option<u64>,
) -> Result<Option<(u64, bool)>, RunError> {
    let existing = RunDir::load(dir)?;
    let Some(done) = existing.checkpoints()?.latest()? else { return Ok(None) };
    // A run trains whole iterations: a budget of 7 900 at 400 steps an iteration ends at
    // 8 000, and its last checkpoint is at 8 000.
    let end = budget_end(cfg);
    if end < done {
        let whole = if end == cfg.total_steps {
            String::new()
        } else {
            format!(" (whole iterations: {end})")
        };
        return Err(RunError::Invalid {
            key: "total_steps".into(),
            message: format!(
                "{}{whole} is below the {done} env steps of the newest checkpoint of {}",
                cfg.total_steps,
                dir.display()
            ),
        });
    }
    let complete = existing.manifest().status == crate::rundir::RunStatus::Completed;
    if complete && end == done && stop_at.is_none_or(|s| s > done) {
        return Err(RunError::Invalid {
            key: "total_steps".into(),
            message: format!(
                "{} is already complete at {done} env steps; give a larger budget (--steps) \
                 to train further",
                dir.display()
            ),
        });
    }
    Ok(Some((done, complete && end == done)))
}

/// The env step a run of `cfg` ends at: its budget rounded up to whole iterations.
pub fn budget_end(cfg: &TrainConfig) -> u64 {
    let per_iteration = (cfg.ppo.num_envs * cfg.ppo.rollout_len) as u64;
    cfg.total_steps.div_ceil(per_iteration) * per_iteration
}

/// Crossed a multiple of `interval` going from `prev` to `now`.
fn crossed(prev: u64, now: u64, interval: u64) -> bool {
    interval > 0 && now / interval > prev / interval
}

fn train_inner(
    cfg: &TrainConfig,
    config_text: &str,
    opts: &TrainOptions,
) -> Result<TrainOutcome, RunError> {
    let entry = registry::entry(&cfg.env)?;
    let env =
        registry::make(&cfg.env, &cfg.env_params, cfg.ppo.num_envs, cfg.seed, rng::domain::ENV)?;
    let spec = env.spec().clone();
    let policy = build_policy(cfg, &spec)?;
    let trainer = Trainer::new(cfg.ppo.clone(), policy, env.as_ref(), cfg.seed, cfg.total_steps)?;
    let dir = match &opts.resume {
        Some(d) => d.clone(),
        None => run_path(&opts.out_root, &cfg.experiment_name(), cfg.seed),
    };
    let mut manifest = RunManifest::new(
        &cfg.experiment_name(),
        cfg.method_name(),
        &cfg.env,
        entry.family,
        cfg.seed,
        cfg.total_steps,
    );
    manifest.env_version = entry.version;
    let done = match opts.resume {
        Some(_) => check_resume(&dir, cfg, opts.stop_at)?,
        None => None,
    };
    // A new run, or one that starts over (stopped before its first checkpoint), is a new
    // configuration: RODE's clusters must fit the actions.
    if done.is_none() && cfg.algo == "rode" {
        cfg.rode.check_clusters(spec.n_actions)?;
    }
    // A resume with nothing to do touches nothing (a re-run of a grid with `--stop-at`).
    if let Some((done, completed)) = done.filter(|&(d, _)| opts.stop_at.is_some_and(|s| s <= d)) {
        return Ok(TrainOutcome {
            run_dir: dir,
            env_step: done,
            completed,
            final_eval: None,
            sps: 0.0,
            trained: 0,
        });
    }
    let mode = if opts.resume.is_some() { OpenMode::Resume } else { OpenMode::New };
    let mut run = RunDir::open(&dir, manifest, mode)?;
    let outcome = train_opened(cfg, config_text, opts, &mut run, trainer, env, &spec);
    if let Err(e) = &outcome
        && run.begun()
    {
        // The caller reports the error itself; failing to record it must not hide it. A
        // resume that failed before it began leaves the run as it was.
        let _ = run.mark_failed(&e.to_string());
    }
    outcome
}

/// What a diverged run has left to evaluate or resume from: its newest checkpoint, or none.
fn newest_checkpoint_note(newest: Option<u64>) -> String {
    match newest {
        Some(step) => format!("the newest checkpoint, from env step {step}, is from before it"),
        None => "the run has no checkpoint yet (`grdc train --resume` starts it over)".into(),
    }
}

/// The training loop of [`train_inner`] on the opened run directory `run`.
fn train_opened(
    cfg: &TrainConfig,
    config_text: &str,
    opts: &TrainOptions,
    run: &mut RunDir,
    mut trainer: Trainer,
    mut env: Box<dyn VecEnvApi>,
    spec: &EnvSpec,
) -> Result<TrainOutcome, RunError> {
    let dir = run.path().to_path_buf();
    let store = run.checkpoints()?;
    // A policy may report standard keys too (`roles/active`); only the others are extra.
    let extra_keys: Vec<String> = trainer
        .policy
        .metric_keys()
        .into_iter()
        .filter(|k| !keys::STANDARD.contains(&k.as_str()))
        .collect();
    let extra_refs: Vec<&str> = extra_keys.iter().map(String::as_str).collect();
    let mut wall_before = 0.0f64;
    let latest = match opts.resume {
        Some(_) => {
            store.clean_stale()?;
            store.latest()?
        }
        None => None,
    };
    // Everything a resume reads is loaded before the run directory changes (`begin`).
    let mut logger = if let Some(step) = latest {
        let restored = load_checkpoint(&store.path(step), step, cfg, &mut trainer, env.as_mut())?;
        wall_before = restored.wall_s;
        let best = best_to_restore(&store, restored.best)?;
        if let Some(b) = best
            && b.env_step != step
        {
            // The absolute metric at the end re-loads the best checkpoint: a damaged one is
            // refused now, before the run directory changes, not after the training.
            restore_for_eval(cfg, &store.path(b.env_step), b.env_step)?;
        }
        // Checks every metric file before it rewrites the first.
        let logger =
            MetricsLogger::resume(&run.logger_paths(), &extra_refs, step, run.opened_at())?;
        restore_best(&store, best)?;
        if let Some(notice) = opts.notice {
            logger.notes().iter().for_each(|n| notice(n));
        }
        logger
    } else {
        // A new run, or one stopped before its first checkpoint (killed, pre-empted), which
        // has nothing to continue: it starts over from step 0, as the same run uninterrupted
        // would, and drops the rows its first attempt logged.
        MetricsLogger::restart(&run.logger_paths(), &extra_refs, run.opened_at())?
    };
    run.begin()?;
    // A new run or a restart writes its configuration; a resume or a restart with a new
    // budget records it in `run.json` too.
    let new_budget = run.manifest().total_steps != cfg.total_steps;
    if latest.is_none() || new_budget {
        run.write_config(config_text)?;
    }
    if new_budget {
        run.set_total_steps(cfg.total_steps)?;
    }
    let start = Instant::now();
    let start_step = trainer.env_step;
    // The run trains whole iterations: the display counts to the step it will end at.
    let end = budget_end(cfg);
    let mut progress = Progress::new(end, start_step, opts.progress, Duration::from_secs(2));
    let mut pstats = ProgressStats { env_step: start_step, ..Default::default() };
    let mut final_eval = None;
    let mut best = store.best()?;
    let retention = Retention { keep_last: cfg.checkpoint.keep_last, keep_best: true };
    // A checkpoint a run of this budget writes: at a `checkpoint.interval` crossing, at a
    // new best, at the end. Any other (`--stop-at`, a signal, the end of a smaller budget)
    // is a stop checkpoint: it stays beside the `keep_last` newest until the next one is
    // written, and then goes, so a resumed run keeps the checkpoints of an uninterrupted one.
    let per_iteration = trainer.steps_per_iteration();
    let written_anyway = |step: u64, new_best: bool| {
        new_best
            || step >= cfg.total_steps
            || crossed(step.saturating_sub(per_iteration), step, cfg.checkpoint.interval)
    };
    let mut stop_checkpoint =
        latest.filter(|&s| !written_anyway(s, best.is_some_and(|b| b.env_step == s)));
    if latest.is_some() {
        // A kill between publishing a checkpoint and the retention after it.
        store.retain_besides(retention, stop_checkpoint)?;
    }
    let stop_at = opts.stop_at.unwrap_or(u64::MAX);
    while trainer.env_step < cfg.total_steps && trainer.env_step < stop_at {
        let prev = trainer.env_step;
        let t0 = Instant::now();
        let stats = trainer.iterate(env.as_mut()).map_err(|e| match e {
            TrainError::Diverged { .. } => {
                RunError::Diverged { source: e, newest: store.latest().ok().flatten() }
            }
            e => e.into(),
        })?;
        stats.update.notes.iter().for_each(|n| progress.note(n));
        let secs = t0.elapsed().as_secs_f64();
        let now = trainer.env_step;
        let last = now >= cfg.total_steps;
        let interrupted = opts.interrupt.as_ref().is_some_and(|f| f.load(Ordering::SeqCst));
        let stopping = last || now >= stop_at || interrupted;
        let wall = wall_before + start.elapsed().as_secs_f64();
        let mut row = iteration_row(
            &trainer,
            &stats,
            wall,
            (now - prev) as f64 / secs.max(1e-9),
            &extra_keys,
            spec,
        );
        let mut new_best = false;
        if crossed(prev, now, cfg.eval.interval) || last {
            let roles = last.then(|| run.eval_dir().join(crate::evalfile::ROLES_JSONL));
            let ev = evaluate_recording(cfg, trainer.policy.as_mut(), now, roles.as_deref())?;
            for (k, v) in ev.metric_row().values {
                row.set(&k, v);
            }
            let score = selection_score(&ev);
            if best.is_none_or(|b| score > b.score) {
                best = Some(BestMarker { env_step: now, score });
                new_best = true;
            }
            if last {
                final_eval = Some(ev);
            }
        }
        logger.log(&row, crate::rundir::unix_now())?;
        pstats = ProgressStats {
            env_step: now,
            sps: row.get(keys::SPS).unwrap_or(0.0),
            episode_return: row.get(keys::TRAIN_EPISODE_RETURN).or(pstats.episode_return),
            win_rate: row.get(keys::TRAIN_WIN_RATE).or(pstats.win_rate),
        };
        progress.update(&pstats);
        if crossed(prev, now, cfg.checkpoint.interval) || stopping || new_best {
            logger.sync()?;
            write_checkpoint(&store, &trainer, env.as_ref(), cfg, wall, best)?;
            if let (true, Some(b)) = (new_best, best) {
                store.set_best(b)?;
            }
            if let Some(old) = stop_checkpoint.take() {
                store.retire(old)?;
            }
            stop_checkpoint = (!written_anyway(now, new_best)).then_some(now);
            store.retain_besides(retention, stop_checkpoint)?;
            run.set_env_step(now)?;
        }
        if interrupted {
            break;
        }
    }
    progress.finish(&pstats);
    logger.sync()?;
    let completed = trainer.env_step >= cfg.total_steps;
    if completed {
        if final_eval.is_none() {
            // Resumed from a checkpoint at the budget (the end was reached but not yet
            // recorded): the final evaluation, with its role telemetry, as the loop's would be.
            let roles = run.eval_dir().join(crate::evalfile::ROLES_JSONL);
            let policy = trainer.policy.as_mut();
            final_eval = Some(evaluate_recording(cfg, policy, trainer.env_step, Some(&roles))?);
        }
        if let Some(ev) = &final_eval {
            ev.write(&run.eval_dir())?;
        }
        if let Some(b) = best {
            absolute_metric(cfg, &store.path(b.env_step), b.env_step, trainer.env_step)?
                .write(&run.eval_dir())?;
        }
        run.mark_completed(trainer.env_step)?;
    }
    let done = trainer.env_step - start_step;
    Ok(TrainOutcome {
        run_dir: dir,
        env_step: trainer.env_step,
        completed,
        final_eval,
        sps: done as f64 / start.elapsed().as_secs_f64().max(1e-9),
        trained: done,
    })
}

/// The best checkpoint as of the checkpoint a resume continues from (`as_of`; `None` for a
/// checkpoint of an older build, which keeps `best.json` as it is). A resume whose best
/// checkpoint is missing is refused now rather than when the absolute metric at the end
/// needs it. Reads only: [`restore_best`] writes the marker once every check has passed.
fn best_to_restore(
    store: &crate::atomic::CheckpointStore,
    as_of: Option<BestAsOf>,
) -> Result<Option<BestMarker>, RunError> {
    let best = match as_of {
        Some(BestAsOf { marker }) => marker,
        None => store.best()?,
    };
    match best {
        Some(b) if !store.path(b.env_step).is_dir() => Err(RunError::Checkpoint {
            path: store.path(b.env_step),
            message: format!(
                "the best checkpoint so far (env step {}, score {}) is missing; the absolute \
                 metric at the end of the run re-evaluates it",
                b.env_step, b.score
            ),
        }),
        _ => Ok(best),
    }
}

/// Make `best.json` say `best` (from [`best_to_restore`]) where it says otherwise.
fn restore_best(
    store: &crate::atomic::CheckpointStore,
    best: Option<BestMarker>,
) -> Result<(), RunError> {
    if store.best()? != best {
        match best {
            Some(m) => store.set_best(m)?,
            None => store.clear_best()?,
        }
    }
    Ok(())
}

/// The metrics row of one iteration.
fn iteration_row(
    trainer: &Trainer,
    stats: &IterationStats,
    wall: f64,
    sps: f64,
    extra_keys: &[String],
    spec: &EnvSpec,
) -> Row {
    let u = &stats.update;
    let mut row = Row::new(trainer.env_step)
        .with(keys::ITERATION, trainer.iteration as f64)
        .with(keys::WALL_S, wall)
        .with(keys::SPS, sps)
        .with(keys::LOSS_POLICY, u.policy_loss)
        .with(keys::LOSS_VALUE, u.value_loss)
        .with(keys::LOSS_ENTROPY, u.entropy)
        .with(keys::LOSS_APPROX_KL, u.approx_kl)
        .with(keys::LOSS_CLIP_FRAC, u.clip_frac)
        .with(keys::GRAD_ACTOR_NORM, u.actor_grad_norm)
        .with(keys::GRAD_CRITIC_NORM, u.critic_grad_norm);
    let r = &stats.rollout;
    if !r.returns.is_empty() {
        let msr: Vec<f64> =
            r.returns.iter().zip(&r.lengths).map(|(&g, &l)| g / f64::from(l.max(1))).collect();
        let lens: Vec<f64> = r.lengths.iter().map(|&l| f64::from(l)).collect();
        row.set(keys::TRAIN_EPISODE_RETURN, mean(&r.returns));
        row.set(keys::TRAIN_MEAN_STEP_REWARD, mean(&msr));
        row.set(keys::TRAIN_EPISODE_LENGTH, mean(&lens));
        if spec.has_win {
            let w: Vec<f64> = r.wins.iter().map(|&w| f64::from(u8::from(w))).collect();
            row.set(keys::TRAIN_WIN_RATE, mean(&w));
        }
    }
    for (k, v) in &u.extra {
        if extra_keys.iter().any(|e| e == k) || keys::STANDARD.contains(&k.as_str()) {
            row.set(k, *v);
        }
    }
    row
}

/// The score that selects the best checkpoint (higher is better): the win rate where the
/// task has one, else the mean step reward.
fn selection_score(ev: &EvalFile) -> f64 {
    ev.win_rate.as_ref().map_or(ev.mean_step_reward.mean, |w| w.mean)
}

/// The "absolute metric" (Gorsane et al. 2022): the best checkpoint (by periodic
/// evaluation) re-evaluated on 10× the evaluation episodes (greedy unless `eval.greedy` is
/// off), on envs of the stream domain `ABSOLUTE_EVAL_ENV`: had they been the periodic
/// evaluation's, the episodes that selected the checkpoint would be replayed among them and
/// bias the score upwards.
pub fn absolute_metric(
    cfg: &TrainConfig,
    checkpoint: &Path,
    best_step: u64,
    env_step: u64,
) -> Result<EvalFile, RunError> {
    let mut trainer = restore_for_eval(cfg, checkpoint, best_step)?;
    let episodes = cfg.eval.episodes * ABSOLUTE_EPISODES_FACTOR;
    let eps = absolute_episodes(cfg, trainer.policy.as_mut(), episodes)?;
    let greedy = cfg.eval.greedy;
    Ok(EvalFile::from_episodes(EvalKind::Absolute, env_step, best_step, greedy, cfg.seed, &eps)?)
}

/// A trainer restored from checkpoint `checkpoint` of env step `step` (every file of it
/// loaded and checked), on envs of its own.
fn restore_for_eval(cfg: &TrainConfig, checkpoint: &Path, step: u64) -> Result<Trainer, RunError> {
    let mut env =
        registry::make(&cfg.env, &cfg.env_params, cfg.ppo.num_envs, cfg.seed, rng::domain::ENV)?;
    let policy = build_policy(cfg, env.spec())?;
    let mut trainer =
        Trainer::new(cfg.ppo.clone(), policy, env.as_ref(), cfg.seed, cfg.total_steps)?;
    load_checkpoint(checkpoint, step, cfg, &mut trainer, env.as_mut())?;
    Ok(trainer)
}

/// Evaluation of `policy` per `cfg.eval` (greedy by default) on fresh evaluation envs.
pub fn evaluate(
    cfg: &TrainConfig,
    policy: &mut dyn Policy,
    env_step: u64,
) -> Result<EvalFile, RunError> {
    evaluate_recording(cfg, policy, env_step, None)
}

/// [`evaluate`], also writing the policy's per-step telemetry (GRDC's roles, interaction
/// graph and same-role groups) to `roles` as JSON lines when the policy records any.
fn evaluate_recording(
    cfg: &TrainConfig,
    policy: &mut dyn Policy,
    env_step: u64,
    roles: Option<&Path>,
) -> Result<EvalFile, RunError> {
    let episodes = cfg.eval.episodes;
    let ne = cfg.eval.num_envs.min(episodes);
    let mut env = registry::make(&cfg.env, &cfg.env_params, ne, cfg.seed, rng::domain::EVAL_ENV)?;
    let greedy = cfg.eval.greedy;
    let file = |eps: &[crate::evalfile::Episode]| {
        EvalFile::from_episodes(EvalKind::Final, env_step, env_step, greedy, cfg.seed, eps)
    };
    let actor = eval::Actor::Learned { policy, greedy };
    let Some(path) = roles else {
        // No telemetry to write: the policy records none (a periodic evaluation).
        return Ok(file(&eval::run_episodes(env.as_mut(), actor, episodes, cfg.seed)?)?);
    };
    let mut writer = None;
    let mut failure = None;
    let eps = eval::run_episodes_observed(env.as_mut(), actor, episodes, cfg.seed, &mut |t| {
        if failure.is_some() {
            return;
        }
        if writer.is_none() {
            match RoleTelemetryWriter::create(path) {
                Ok(w) => writer = Some(w),
                Err(e) => {
                    failure = Some((path.to_path_buf(), e));
                    return;
                }
            }
        }
        if let Some(w) = writer.as_mut()
            && let Err(e) = w.write(t.episode, t.step, t.env, &t.data)
        {
            failure = Some((path.to_path_buf(), e));
        }
    })?;
    if let Some((path, e)) = failure {
        return Err(RunError::Checkpoint { path, message: e.to_string() });
    }
    if let Some(w) = writer {
        let path = path.to_path_buf();
        w.finish().map_err(|e| RunError::Checkpoint { path, message: e.to_string() })?;
    }
    Ok(file(&eps)?)
}

/// `episodes` episodes of `policy` (greedy per `cfg.eval.greedy`) on the absolute metric's
/// envs (stream domain `ABSOLUTE_EVAL_ENV`).
fn absolute_episodes(
    cfg: &TrainConfig,
    policy: &mut dyn Policy,
    episodes: usize,
) -> Result<Vec<crate::evalfile::Episode>, RunError> {
    let ne = cfg.eval.num_envs.min(episodes);
    let domain = rng::domain::ABSOLUTE_EVAL_ENV;
    let mut env = registry::make(&cfg.env, &cfg.env_params, ne, cfg.seed, domain)?;
    Ok(eval::run_episodes(
        env.as_mut(),
        eval::Actor::Learned { policy, greedy: cfg.eval.greedy },
        episodes,
        cfg.seed,
    )?)
}

fn write_checkpoint(
    store: &crate::atomic::CheckpointStore,
    trainer: &Trainer,
    env: &dyn VecEnvApi,
    cfg: &TrainConfig,
    wall_s: f64,
    best: Option<BestMarker>,
) -> Result<(), RunError> {
    let step = trainer.env_step;
    if store.path(step).exists() {
        return Ok(());
    }
    let mut w = store.begin(step)?;
    for (name, file) in trainer.tensor_files() {
        w.write_file(&format!("{name}.safetensors"), &file.to_bytes())?;
    }
    let (state, buffers) = split_state(trainer.state());
    w.write_file(BUFFER_FILE, &buffers.to_bytes())?;
    let meta = CheckpointMeta {
        schema: CKPT_SCHEMA.into(),
        algo: cfg.algo.clone(),
        env: cfg.env.clone(),
        trainer: state,
        wall_s,
        best: Some(BestAsOf { marker: best }),
        checksums: true,
        seed: Some(cfg.seed),
        config: Some(trained_config(cfg)?),
    };
    let json = serde_json::to_vec(&meta).map_err(|e| RunError::Checkpoint {
        path: w.tmp_dir().join(TRAINER_JSON),
        message: e.to_string(),
    })?;
    w.write_file(TRAINER_JSON, &json)?;
    w.write_file(ENV_BIN, &env.snapshot()?)?;
    w.commit()?;
    Ok(())
}

/// Tensor file `name` of the checkpoint `reader` reads, its checksum checked.
fn read_tensor_file(reader: &CheckpointReader, name: &str) -> Result<TensorFile, RunError> {
    let bytes = reader.read(name)?;
    Ok(TensorFile::from_bytes(&bytes, &reader.dir().join(name))?)
}

const ACTOR_FILE: &str = "actor.safetensors";
const CRITIC_FILE: &str = "critic.safetensors";

/// What an evaluation needs of a checkpoint (`trainer.json`, the actor's and the critic's
/// parameters), read into memory and checked against its checksums, so that retention
/// deleting the checkpoint afterwards cannot fail the evaluation.
#[derive(Debug, Clone)]
pub struct PolicyCheckpoint {
    /// The checkpoint directory.
    pub dir: PathBuf,
    /// The `config.toml` of its run.
    pub config: PathBuf,
    reader: CheckpointReader,
    trainer_json: Vec<u8>,
    actor: TensorFile,
    critic: TensorFile,
}

impl PolicyCheckpoint {
    /// Read the policy files of checkpoint directory `dir` of the run configured by `config`.
    pub fn read(dir: &Path, config: &Path) -> Result<Self, RunError> {
        let reader = CheckpointReader::open(dir)?;
        let trainer_json = reader.read(TRAINER_JSON)?;
        let actor = read_tensor_file(&reader, ACTOR_FILE)?;
        let critic = read_tensor_file(&reader, CRITIC_FILE)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            config: config.to_path_buf(),
            reader,
            trainer_json,
            actor,
            critic,
        })
    }
}

/// How often [`read_policy_checkpoint`] resolves a run's newest checkpoint again when the
/// one it resolved vanished before it was read.
pub const RESOLVE_ATTEMPTS: usize = 3;

/// [`locate_checkpoint`] and [`PolicyCheckpoint::read`]: `path` is a checkpoint directory,
/// or a run directory whose newest checkpoint is read. A run that is still training with a
/// small `checkpoint.keep_last` may retire that checkpoint between resolving and reading
/// it; the newest one is then resolved again, up to [`RESOLVE_ATTEMPTS`] times in all. A
/// checkpoint directory named by `path` itself is read once.
pub fn read_policy_checkpoint(path: &Path) -> Result<PolicyCheckpoint, RunError> {
    read_resolved(path, PolicyCheckpoint::read)
}

/// Resolve `path` with [`locate_checkpoint`] and `read` the checkpoint; when `path` is a
/// run directory and the resolved checkpoint directory no longer exists after a failed
/// read (retention retired it), resolve and read again, [`RESOLVE_ATTEMPTS`] times in all.
pub fn read_resolved<T>(
    path: &Path,
    mut read: impl FnMut(&Path, &Path) -> Result<T, RunError>,
) -> Result<T, RunError> {
    let named = path.join(TRAINER_JSON).is_file();
    let mut attempt = 1;
    loop {
        let (dir, config) = locate_checkpoint(path)?;
        match read(&dir, &config) {
            Err(_) if !named && !dir.is_dir() && attempt < RESOLVE_ATTEMPTS => attempt += 1,
            other => return other,
        }
    }
}

/// Load parameters only (for evaluation) from checkpoint `ckpt` of a run configured by
/// `cfg` into `policy`; returns the checkpoint's env step (from its `trainer.json`,
/// whatever the directory is called).
pub fn apply_policy_params(
    ckpt: &PolicyCheckpoint,
    cfg: &TrainConfig,
    policy: &mut dyn Policy,
) -> Result<u64, RunError> {
    let meta = parse_meta(&ckpt.reader, &ckpt.trainer_json, cfg)?;
    let p = ckpt.dir.join(ACTOR_FILE);
    policy.actor_params_mut().load_tensor_file(&ckpt.actor, &p)?;
    all_finite(policy.actor_params(), &p)?;
    let p = ckpt.dir.join(CRITIC_FILE);
    policy.critic_params_mut().load_tensor_file(&ckpt.critic, &p)?;
    all_finite(policy.critic_params(), &p)?;
    policy
        .load_extra_state(&meta.trainer.policy)
        .map_err(|message| RunError::Checkpoint { path: ckpt.dir.join(TRAINER_JSON), message })?;
    Ok(meta.trainer.env_step)
}

/// Every parameter of `store` (loaded from `path`) is finite: a policy with NaN or infinite
/// weights would be evaluated into meaningless numbers.
fn all_finite(store: &grdc_nn::ParamStore, path: &Path) -> Result<(), RunError> {
    for id in store.ids() {
        if store.get(id).data().iter().any(|v| !v.is_finite()) {
            return Err(RunError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("`{}` holds non-finite values", store.name(id)),
            });
        }
    }
    Ok(())
}

/// Every tensor of `file` (read from `path`) is finite: optimiser moments, the rollout
/// buffer or a target network with a NaN would resume into an update that diverges, far
/// from the file that caused it.
fn file_finite(file: &TensorFile, path: &Path) -> Result<(), RunError> {
    for (name, t) in &file.tensors {
        if t.data().iter().any(|v| !v.is_finite()) {
            return Err(RunError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("`{name}` holds non-finite values"),
            });
        }
    }
    Ok(())
}

/// The `trainer.json` of the checkpoint `reader` reads, checked: its checksum, its schema,
/// and the algorithm and env of the run configuration `cfg` it is loaded for.
fn read_meta(reader: &CheckpointReader, cfg: &TrainConfig) -> Result<CheckpointMeta, RunError> {
    parse_meta(reader, &reader.read(TRAINER_JSON)?, cfg)
}

/// [`read_meta`] of the content `text` read already. A `trainer.json` that says its
/// checkpoint has checksums is refused when the reader found none (`checksums.json`
/// deleted).
fn parse_meta(
    reader: &CheckpointReader,
    text: &[u8],
    cfg: &TrainConfig,
) -> Result<CheckpointMeta, RunError> {
    let p = reader.dir().join(TRAINER_JSON);
    let bad = |message: String| RunError::Checkpoint { path: p.clone(), message };
    let meta: CheckpointMeta = serde_json::from_slice(text).map_err(|e| bad(e.to_string()))?;
    reader.require_checksums(meta.checksums)?;
    if meta.schema != CKPT_SCHEMA {
        return Err(bad(format!("schema `{}`, expected `{CKPT_SCHEMA}`", meta.schema)));
    }
    for (what, got, want) in [("algo", &meta.algo, &cfg.algo), ("env", &meta.env, &cfg.env)] {
        if got != want {
            return Err(bad(format!(
                "{what} `{got}`, but the run's configuration trains `{want}`"
            )));
        }
    }
    Ok(meta)
}

/// What [`load_checkpoint`] returns besides the restored trainer and envs.
struct Restored {
    /// Wall-clock seconds of training before the checkpoint.
    wall_s: f64,
    /// The best checkpoint as of it (`None` in checkpoints of older builds).
    best: Option<BestAsOf>,
}

/// Restore everything from checkpoint `dir` of a run configured by `cfg`; the checkpoint
/// must be of env step `step` (the directory's name in a run).
fn load_checkpoint(
    dir: &Path,
    step: u64,
    cfg: &TrainConfig,
    trainer: &mut Trainer,
    env: &mut dyn VecEnvApi,
) -> Result<Restored, RunError> {
    let reader = CheckpointReader::open(dir)?;
    let mut meta = read_meta(&reader, cfg)?;
    if meta.trainer.env_step != step {
        return Err(RunError::Checkpoint {
            path: dir.join(TRAINER_JSON),
            message: format!("env step {} in the checkpoint of step {step}", meta.trainer.env_step),
        });
    }
    check_same_run(&meta, cfg, &dir.join(TRAINER_JSON))?;
    let mut get = |name: &str| -> Result<(TensorFile, PathBuf), TrainError> {
        let file = format!("{name}.safetensors");
        let p = dir.join(&file);
        // The errors name the file.
        let f =
            read_tensor_file(&reader, &file).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        file_finite(&f, &p).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        Ok((f, p))
    };
    trainer.load_tensor_files(&mut get)?;
    all_finite(trainer.policy.actor_params(), &dir.join("actor.safetensors"))?;
    all_finite(trainer.policy.critic_params(), &dir.join("critic.safetensors"))?;
    let p = dir.join(BUFFER_FILE);
    let buffers = read_tensor_file(&reader, BUFFER_FILE)?;
    file_finite(&buffers, &p)?;
    join_state(&mut meta.trainer, &buffers, &p)?;
    trainer.load_state(&meta.trainer).map_err(|e| match e {
        TrainError::Checkpoint(message) => RunError::Checkpoint {
            path: p.clone(),
            message: format!(
                "{message}: the configuration (the run's config.toml) is not the one that \
                 wrote this checkpoint"
            ),
        },
        e => e.into(),
    })?;
    let p = dir.join(ENV_BIN);
    let bytes = reader.read(ENV_BIN)?;
    env.restore(&bytes)
        .map_err(|e| RunError::Checkpoint { path: p.clone(), message: e.to_string() })?;
    Ok(Restored { wall_s: meta.wall_s, best: meta.best })
}

/// Find the checkpoint directory and run configuration for `grdc eval PATH`: `PATH` is a
/// checkpoint directory (`…/checkpoints/<step>`) or a run directory (its newest checkpoint).
pub fn locate_checkpoint(path: &Path) -> Result<(PathBuf, PathBuf), RunError> {
    let not = |m: &str| RunError::Checkpoint { path: path.to_path_buf(), message: m.to_string() };
    if path.join(TRAINER_JSON).is_file() {
        let run = path
            .parent()
            .and_then(Path::parent)
            .ok_or_else(|| not("checkpoint has no run directory"))?;
        return Ok((path.to_path_buf(), run.join(crate::rundir::CONFIG_TOML)));
    }
    if path.join(crate::rundir::CONFIG_TOML).is_file() {
        let store =
            crate::atomic::CheckpointStore::open(path.join(crate::rundir::CHECKPOINTS_DIR))?;
        let step = store.latest()?.ok_or_else(|| not("the run has no checkpoint"))?;
        return Ok((store.path(step), path.join(crate::rundir::CONFIG_TOML)));
    }
    if !path.exists() {
        return Err(not("does not exist"));
    }
    // An experiment's directory: its seeds are the run directories.
    let seeds = seed_dirs(path);
    if let Some(first) = seeds.first() {
        let listed: Vec<String> = seeds.iter().map(u64::to_string).collect();
        return Err(not(&format!(
            "an experiment directory holding the runs of seeds {}: give one of them, e.g. {}",
            listed.join(", "),
            path.join(first.to_string()).display()
        )));
    }
    Err(not("neither a checkpoint directory (trainer.json) nor a run directory (config.toml)"))
}

/// The seeds (ascending) whose run directories `dir/<seed>/` (with a `config.toml`) `dir`
/// holds: empty unless `dir` is an experiment's directory.
pub fn seed_dirs(dir: &Path) -> Vec<u64> {
    let mut seeds: Vec<u64> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(|e| {
            let e = e.ok()?;
            let seed = e.file_name().to_str()?.parse::<u64>().ok()?;
            e.path().join(crate::rundir::CONFIG_TOML).is_file().then_some(seed)
        })
        .collect();
    seeds.sort_unstable();
    seeds
}

/// Result of [`bench()`].
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Preset name.
    pub preset: String,
    /// Env name.
    pub env: String,
    /// Env steps timed (after one warm-up iteration).
    pub env_steps: u64,
    /// Seconds.
    pub seconds: f64,
    /// Steady-state training env-steps per second (rollout + update).
    pub env_steps_per_s: f64,
    /// Iterations timed.
    pub iterations: u64,
    /// Envs × rollout length.
    pub batch: String,
    /// Worker threads.
    pub threads: usize,
}

/// End-to-end training throughput of `cfg` for about `steps` env steps (one warm-up
/// iteration excluded), no run directory.
pub fn bench(cfg: &TrainConfig, preset: &str, steps: u64) -> Result<BenchReport, RunError> {
    let mut env =
        registry::make(&cfg.env, &cfg.env_params, cfg.ppo.num_envs, cfg.seed, rng::domain::ENV)?;
    let spec = env.spec().clone();
    let policy = build_policy(cfg, &spec)?;
    let mut trainer = Trainer::new(cfg.ppo.clone(), policy, env.as_ref(), cfg.seed, steps.max(1))?;
    trainer.iterate(env.as_mut())?;
    let t0 = Instant::now();
    let s0 = trainer.env_step;
    let mut iterations = 0;
    while trainer.env_step - s0 < steps || iterations == 0 {
        trainer.iterate(env.as_mut())?;
        iterations += 1;
    }
    let secs = t0.elapsed().as_secs_f64();
    let done = trainer.env_step - s0;
    Ok(BenchReport {
        preset: preset.to_string(),
        env: cfg.env.clone(),
        env_steps: done,
        seconds: secs,
        env_steps_per_s: done as f64 / secs.max(1e-9),
        iterations,
        batch: format!("{} x {}", cfg.ppo.num_envs, cfg.ppo.rollout_len),
        threads: rayon::current_num_threads(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `threads` above the cores starts a pool of the cores (or of [`MIN_THREAD_CAP`] on a
    /// smaller machine), not of the threads asked for (10⁵ of them took minutes to start);
    /// up to the cap, the count asked for is started, so 2 threads are 2 even on one core.
    #[test]
    fn a_thread_count_above_the_cores_starts_the_cores() {
        let cores = std::thread::available_parallelism().unwrap().get();
        let cap = cores.max(MIN_THREAD_CAP);
        let started = |threads: usize| {
            worker_pool(threads).unwrap().map(|pool| pool.install(rayon::current_num_threads))
        };
        assert_eq!(started(usize::MAX), Some(cap));
        assert_eq!(started(100_000), Some(cap));
        assert_eq!(started(1), Some(1));
        assert_eq!(started(2), Some(2));
        assert_eq!(started(0), None);
        assert_eq!(
            (worker_threads(0), worker_threads(1), worker_threads(2), worker_threads(1 << 40)),
            (cores, 1, 2, cap)
        );
    }

    #[test]
    fn a_run_says_when_it_starts_what_it_does_otherwise_than_its_options_read() {
        let mut cfg = TrainConfig::default();
        (cfg.ppo.num_envs, cfg.ppo.rollout_len, cfg.total_steps) = (4, 10, 400);
        (cfg.threads, cfg.eval.num_envs, cfg.eval.episodes) = (1, 8, 8);
        assert!(start_notes(&cfg).is_empty(), "{:?}", start_notes(&cfg));
        cfg.total_steps = 401;
        cfg.threads = 1 << 40;
        cfg.eval.num_envs = 32;
        let notes = start_notes(&cfg);
        assert_eq!(notes.len(), 3, "{notes:?}");
        assert!(notes[0].ends_with("ends at 440 env steps"), "{}", notes[0]);
        let started = worker_threads(cfg.threads);
        assert!(notes[1].starts_with(&format!("threads = {} starts {started} ", 1u64 << 40)));
        assert!(
            notes[2].ends_with(
                "each periodic and final evaluation steps 8 envs, one per episode (the absolute \
                 metric, 80 episodes, steps 32)"
            ),
            "{}",
            notes[2]
        );
    }

    /// A run directory with `config.toml` and published checkpoints of `steps` (each with
    /// a `trainer.json` holding its step).
    fn run_with_checkpoints(steps: &[u64]) -> (tempfile::TempDir, CheckpointStoreOf) {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join(crate::rundir::CONFIG_TOML), "").unwrap();
        let store =
            crate::atomic::CheckpointStore::open(tmp.path().join(crate::rundir::CHECKPOINTS_DIR))
                .unwrap();
        for &s in steps {
            publish(&store, s);
        }
        (tmp, store)
    }

    type CheckpointStoreOf = crate::atomic::CheckpointStore;

    fn publish(store: &CheckpointStoreOf, step: u64) {
        let mut w = store.begin(step).unwrap();
        w.write_file(TRAINER_JSON, step.to_string().as_bytes()).unwrap();
        w.commit().unwrap();
    }

    /// What the reader sees: the step in `trainer.json`.
    fn read_step(dir: &Path) -> Result<u64, RunError> {
        let text = CheckpointReader::open(dir)?.read(TRAINER_JSON)?;
        Ok(String::from_utf8(text).unwrap().parse().unwrap())
    }

    /// A run still training with `keep_last = 1` publishes a newer checkpoint and retires
    /// the one a reader resolved as the newest before the reader reads it: the reader
    /// resolves the newest again and reads that one.
    #[test]
    fn a_newest_checkpoint_retired_before_it_is_read_is_resolved_again() {
        let (tmp, store) = run_with_checkpoints(&[40, 80]);
        let mut calls = Vec::new();
        let got = read_resolved(tmp.path(), |dir, _| {
            calls.push(dir.to_path_buf());
            if calls.len() == 1 {
                publish(&store, 120);
                store.retain(Retention { keep_last: 1, keep_best: false }).unwrap();
            }
            read_step(dir)
        })
        .unwrap();
        assert_eq!(got, 120);
        assert_eq!(calls, [store.path(80), store.path(120)]);
    }

    /// A checkpoint that vanishes at every attempt fails after [`RESOLVE_ATTEMPTS`], naming
    /// the last one resolved; a checkpoint directory named by the user is never swapped for another.
    #[test]
    fn resolving_again_is_bounded_and_never_replaces_a_named_checkpoint() {
        let (tmp, store) = run_with_checkpoints(&[40]);
        let mut next = 40;
        let mut attempts = 0;
        let err = read_resolved(tmp.path(), |dir, _| {
            attempts += 1;
            next += 40;
            publish(&store, next);
            store.retain(Retention { keep_last: 1, keep_best: false }).unwrap();
            read_step(dir)
        })
        .unwrap_err();
        assert_eq!(attempts, RESOLVE_ATTEMPTS);
        assert!(err.to_string().contains(&store.path(next - 40).display().to_string()), "{err}");
        let named = store.path(next);
        let mut attempts = 0;
        let err = read_resolved(&named, |dir, _| {
            attempts += 1;
            publish(&store, next + 40);
            store.retain(Retention { keep_last: 1, keep_best: false }).unwrap();
            read_step(dir)
        })
        .unwrap_err();
        assert_eq!(attempts, 1);
        assert!(err.to_string().contains(&named.display().to_string()), "{err}");
    }

    /// An evaluation (checkpoint) is due when an iteration's steps pass a multiple of the
    /// interval, whether or not they land on it: with B·T = 3200 steps per iteration and
    /// interval 5000, the iteration 3200 → 6400 passes 5000 though 6400 % 5000 ≠ 0.
    #[test]
    fn crossed_detects_passing_a_multiple_without_landing_on_it() {
        assert!(crossed(3200, 6400, 5000)); // 3200/5000 = 0 < 6400/5000 = 1
        assert!(!crossed(0, 3200, 5000)); // 0 = 0
        assert!(crossed(0, 5000, 5000)); // landing exactly on the multiple counts
        assert!(!crossed(5000, 6400, 5000)); // 1 = 1: 5000 was counted by the step before
        assert!(crossed(6400, 12_800, 5000)); // 1 < 2 (passes 10,000)
        assert!(!crossed(0, 1_000_000, 0)); // interval 0 disables the schedule
    }
}
