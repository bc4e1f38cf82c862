//! The run configuration of `grdc train` and its layered loading.

use std::path::PathBuf;

use grdc_algos::grdc::GrdcConfig;
use grdc_algos::{ModelConfig, PpoConfig};
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, Layers, PresetKind, Presets, Source};

/// Default env of `grdc train` without arguments.
pub const DEFAULT_ENV: &str = "pp";
/// Default algorithm preset.
pub const DEFAULT_ALGO: &str = "mappo";

/// Periodic greedy evaluation (`[eval]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Evaluate every this many env steps (at the first iteration boundary past each
    /// multiple); 0 = only at the end (default 100 000).
    pub interval: u64,
    /// Episodes per evaluation (default 32).
    pub episodes: usize,
    /// Parallel evaluation envs (default 32; at most `episodes` are used).
    pub num_envs: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { interval: 100_000, episodes: 32, num_envs: 32 }
    }
}

/// Checkpointing (`[checkpoint]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Write a checkpoint every this many env steps (at iteration boundaries); 0 = only at
    /// the end (default 100 000).
    pub interval: u64,
    /// Keep the newest this many checkpoints (default 3).
    pub keep_last: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self { interval: 100_000, keep_last: 3 }
    }
}

/// Everything a training run is built from (`config.toml` of a run directory).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Algorithm (`mappo`, `grdc`).
    pub algo: String,
    /// Registered env name (`pp`, `cn`, `cn3`, `simple_spread`, `protoss_5_vs_5`, …).
    pub env: String,
    /// The name the run is filed and reported under (default: the `--algo` preset, e.g.
    /// `grdc_no_comm` or `onpolicy_mpe`; else `algo`).
    pub method: String,
    /// Experiment name: the directory under the output root (default `<env>_<method>`).
    pub experiment: String,
    /// Master seed.
    pub seed: u64,
    /// Training budget in env steps (one step of one env counts once).
    pub total_steps: u64,
    /// Worker threads (0 = all cores). Results do not depend on it.
    pub threads: usize,
    /// Env parameter overrides passed to the env's constructor.
    pub env_params: toml::Table,
    /// Chassis options.
    pub ppo: PpoConfig,
    /// Network options.
    pub model: ModelConfig,
    /// GRDC options (read when `algo = "grdc"`; see docs/algorithms/grdc.md).
    pub grdc: GrdcConfig,
    /// Evaluation.
    pub eval: EvalConfig,
    /// Checkpoints.
    pub checkpoint: CheckpointConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            algo: DEFAULT_ALGO.into(),
            env: DEFAULT_ENV.into(),
            method: String::new(),
            experiment: String::new(),
            seed: 0,
            total_steps: 200_000,
            threads: 0,
            env_params: toml::Table::new(),
            ppo: PpoConfig::default(),
            model: ModelConfig::default(),
            grdc: GrdcConfig::default(),
            eval: EvalConfig::default(),
            checkpoint: CheckpointConfig::default(),
        }
    }
}

impl TrainConfig {
    /// The experiment directory name.
    pub fn experiment_name(&self) -> String {
        if self.experiment.is_empty() {
            format!("{}_{}", self.env, self.method_name())
        } else {
            self.experiment.clone()
        }
    }

    /// [`TrainConfig::method`], or `algo` when it is empty.
    pub fn method_name(&self) -> &str {
        if self.method.is_empty() { &self.algo } else { &self.method }
    }
}

/// Where the layers of a configuration come from (the `grdc train` flags).
#[derive(Debug, Clone, Default)]
pub struct ConfigSources {
    /// `--env NAME`: env preset `configs/env/NAME.toml` if it exists, else just `env = NAME`.
    pub env: Option<String>,
    /// `--algo NAME`: algorithm preset `configs/algo/NAME.toml`.
    pub algo: Option<String>,
    /// `-c FILE`: experiment file.
    pub file: Option<PathBuf>,
    /// `--set key=value`, in order.
    pub sets: Vec<String>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--steps`.
    pub steps: Option<u64>,
    /// Directory searched for presets before the embedded ones (`configs/` of the cwd).
    pub presets_dir: Option<PathBuf>,
}

/// Build the layered configuration: defaults → env preset → algo preset → experiment file
/// → `--set` (with `--seed`/`--steps` last). Returns the config and the resolved TOML.
pub fn load(src: &ConfigSources) -> Result<(TrainConfig, String), ConfigError> {
    let presets = match &src.presets_dir {
        Some(d) => Presets::with_dir(d),
        None => Presets::embedded(),
    };
    let mut layers = Layers::new();
    layers.push_serialized(&Source::Defaults, &TrainConfig::default())?;
    let env = src.env.clone().unwrap_or_else(|| DEFAULT_ENV.to_string());
    if presets.names(PresetKind::Env).contains(&env) {
        layers.push_preset(&presets, PresetKind::Env, &env)?;
    }
    if src.env.is_some() {
        let mut t = toml::Table::new();
        t.insert("env".into(), toml::Value::String(env.clone()));
        layers.push_table(&Source::Set(format!("env={env}")), &t);
    }
    let algo = src.algo.clone().unwrap_or_else(|| DEFAULT_ALGO.to_string());
    layers.push_preset(&presets, PresetKind::Algo, &algo)?;
    if let Some(f) = &src.file {
        layers.push_experiment_file(f)?;
    }
    for s in &src.sets {
        layers.push_set(s)?;
    }
    if let Some(seed) = src.seed {
        layers.push_set(&format!("seed={seed}"))?;
    }
    if let Some(steps) = src.steps {
        layers.push_set(&format!("total_steps={steps}"))?;
    }
    let mut cfg: TrainConfig = layers.build()?;
    if cfg.method.is_empty() {
        cfg.method = src.algo.clone().unwrap_or_else(|| cfg.algo.clone());
    }
    let text = crate::config::resolved_toml(&cfg)?;
    Ok((cfg, text))
}

/// Parse the resolved `config.toml` of a run directory strictly.
pub fn parse_resolved(path: &std::path::Path) -> Result<TrainConfig, ConfigError> {
    let mut layers = Layers::new();
    layers.push_serialized(&Source::Defaults, &TrainConfig::default())?;
    layers.push_file(path)?;
    layers.build()
}
