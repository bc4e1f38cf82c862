//! The run configuration of `grdc train` and its layered loading.

use std::path::PathBuf;

use grdc_algos::comm::CommConfig;
use grdc_algos::g2anet::G2aConfig;
use grdc_algos::grdc::GrdcConfig;
use grdc_algos::masia::MasiaConfig;
use grdc_algos::options::{OptionError, Section};
use grdc_algos::rode::RodeConfig;
use grdc_algos::roma::RomaConfig;
use grdc_algos::t2mac::T2macConfig;
use grdc_algos::tgcnet::TgcConfig;
use grdc_algos::{ModelConfig, PpoConfig};
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, Layers, PresetKind, Presets, Source};

/// Default env of `grdc train` without arguments.
pub const DEFAULT_ENV: &str = "pp";
/// Default algorithm preset.
pub const DEFAULT_ALGO: &str = "mappo";
/// The most episodes one evaluation plays (`eval.episodes`, `grdc eval --episodes`).
pub const MAX_EVAL_EPISODES: u64 = 1 << 24;

/// Periodic evaluation (`[eval]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Evaluate every this many env steps (at the first iteration boundary past each
    /// multiple); 0 = only at the end (default 100 000).
    pub interval: u64,
    /// Episodes per evaluation, at least 1 (default 32).
    pub episodes: usize,
    /// Parallel evaluation envs, at least 1 (default 32; at most `episodes` are used).
    pub num_envs: usize,
    /// Arg-max actions (default true, the protocol of on-policy's MAPPO; the GRDC paper does
    /// not say how it selects evaluation actions);
    /// false samples from the policy with the evaluation's own stream, for the periodic,
    /// final and absolute evaluations alike (EPyMARL's `test_greedy`). GRDC's roles follow
    /// the same choice (arg-max role or a Gumbel draw).
    pub greedy: bool,
}

impl EvalConfig {
    /// Check the ranges (`episodes`, `num_envs` at least 1).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("eval");
        s.count("episodes", self.episodes as u64, MAX_EVAL_EPISODES)?;
        s.count("num_envs", self.num_envs as u64, 1 << 20)
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { interval: 100_000, episodes: 32, num_envs: 32, greedy: true }
    }
}

/// Checkpointing (`[checkpoint]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Write a checkpoint every this many env steps (at iteration boundaries); 0 = only at
    /// the end (default 100 000).
    pub interval: u64,
    /// Keep the newest this many checkpoints, at least 1 (default 3; the best one is kept
    /// besides).
    pub keep_last: usize,
}

impl CheckpointConfig {
    /// Check the ranges (`keep_last` at least 1).
    pub fn validate(&self) -> Result<(), OptionError> {
        Section("checkpoint").at_least_one("keep_last", self.keep_last as u64)
    }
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
    /// Algorithm (`mappo`, `grdc`, `commnet`, `ic3net`, `tarmac`, `dgn`, `g2anet`, `masia`,
    /// `tgcnet`, `t2mac`, `rode`, `roma`).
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
    /// Worker threads (0 = all cores; at most the cores, or 4 on a smaller machine, are
    /// started). Results do not depend on it.
    pub threads: usize,
    /// Env parameter overrides passed to the env's constructor.
    pub env_params: toml::Table,
    /// Chassis options.
    pub ppo: PpoConfig,
    /// Network options.
    pub model: ModelConfig,
    /// GRDC options (read when `algo = "grdc"`; see docs/algorithms/grdc.md).
    pub grdc: GrdcConfig,
    /// Communication-baseline options (read when `algo` is `commnet`, `ic3net`, `tarmac` or
    /// `dgn`; see docs/algorithms/commnet.md).
    pub comm: CommConfig,
    /// G2ANet's options (read when `algo = "g2anet"`; see docs/algorithms/g2anet.md).
    pub g2anet: G2aConfig,
    /// MASIA's options (read when `algo = "masia"`; see docs/algorithms/masia.md).
    pub masia: MasiaConfig,
    /// TGCNet's options (read when `algo = "tgcnet"`; see docs/algorithms/tgcnet.md).
    pub tgcnet: TgcConfig,
    /// T2MAC's options (read when `algo = "t2mac"`; see docs/algorithms/t2mac.md).
    pub t2mac: T2macConfig,
    /// RODE's options (read when `algo = "rode"`; see docs/algorithms/rode.md).
    pub rode: RodeConfig,
    /// ROMA's options (read when `algo = "roma"`; see docs/algorithms/roma.md).
    pub roma: RomaConfig,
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
            comm: CommConfig::default(),
            g2anet: G2aConfig::default(),
            masia: MasiaConfig::default(),
            tgcnet: TgcConfig::default(),
            t2mac: T2macConfig::default(),
            rode: RodeConfig::default(),
            roma: RomaConfig::default(),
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

    /// Check the range of every option of every section (`total_steps ≥ 1`, then `[ppo]`,
    /// `[model]`, `[grdc]`, `[comm]`, `[g2anet]`, `[masia]`, `[tgcnet]`, `[t2mac]`, `[rode]`, `[roma]`,
    /// `[eval]`,
    /// `[checkpoint]`); the error
    /// names the first option outside its range and its value. The env's own parameters are checked by the env.
    pub fn validate(&self) -> Result<(), OptionError> {
        Section("").at_least_one("total_steps", self.total_steps)?;
        one_directory("experiment", &self.experiment)?;
        one_directory("method", &self.method)?;
        self.ppo.validate()?;
        self.model.validate()?;
        self.grdc.validate()?;
        self.comm.validate()?;
        self.g2anet.validate()?;
        self.masia.validate()?;
        self.tgcnet.validate()?;
        self.t2mac.validate()?;
        self.rode.validate()?;
        self.roma.validate()?;
        self.eval.validate()?;
        self.checkpoint.validate()
    }
}

impl TrainConfig {
    /// The checks between options that a new configuration gets besides
    /// [`TrainConfig::validate`] ([`load`] makes them; a run's saved configuration from a
    /// build before them still loads, as it trained): [`grdc_algos::PpoConfig::check_lengths`],
    /// and MASIA's `pred_len` below `ppo.chunk_len` (a prediction of `K` steps ahead needs
    /// `K + 1` steps of a chunk).
    pub fn check_new(&self) -> Result<(), OptionError> {
        plain_name("experiment", &self.experiment)?;
        plain_name("method", &self.method)?;
        self.ppo.check_lengths()?;
        if self.algo == "masia" && self.masia.pred_len >= self.ppo.chunk_len {
            let message = format!(
                "{} is not below ppo.chunk_len = {}: a prediction of K steps ahead needs K + 1 \
                 steps of a chunk",
                self.masia.pred_len, self.ppo.chunk_len
            );
            return Err(Section("masia").error("pred_len", message));
        }
        Ok(())
    }
}

/// The communication baselines, which read `[comm]`.
const COMM_BASELINES: [&str; 4] = ["commnet", "ic3net", "tarmac", "dgn"];

/// The sections of algorithm options and the algorithms that read each.
const ALGO_SECTIONS: [(&str, &[&str]); 8] = [
    ("grdc", &["grdc"]),
    ("comm", &COMM_BASELINES),
    ("g2anet", &["g2anet"]),
    ("masia", &["masia"]),
    ("tgcnet", &["tgcnet"]),
    ("t2mac", &["t2mac"]),
    ("rode", &["rode"]),
    ("roma", &["roma"]),
];

/// The `[comm]` keys that only some communication baselines read.
const COMM_KEYS: [(&str, &[&str], &str); 3] = [
    ("comm.key_dim", &["tarmac", "dgn"], "TarMAC and DGN"),
    ("comm.heads", &["dgn"], "DGN"),
    ("comm.relation_kl", &["dgn"], "DGN"),
];

/// Whether a run of `algo` reads dotted `key`: a key of another algorithm's option section
/// (`grdc.kappa` for `mappo`) or a `[comm]` key of another baseline (`comm.heads` for
/// `commnet`) is not read; every other key is, as far as the algorithm goes.
pub fn algo_reads(algo: &str, key: &str) -> bool {
    let section = key.split('.').next().unwrap_or_default();
    let in_section =
        ALGO_SECTIONS.iter().all(|(s, readers)| *s != section || readers.contains(&algo));
    in_section && COMM_KEYS.iter().all(|(k, readers, _)| key != *k || readers.contains(&algo))
}

/// A key a run of `cfg` does not read: the key, the key whose value makes it so (`algo`
/// for another algorithm's options), and why.
struct Unread {
    key: String,
    switch: String,
    why: String,
}

/// Every key a run of `cfg` does not read.
fn unread(cfg: &TrainConfig, defaults: &toml::Table) -> Vec<Unread> {
    let algo = cfg.algo.as_str();
    let mut out = Vec::new();
    for (section, readers) in ALGO_SECTIONS {
        let Some(toml::Value::Table(d)) = defaults.get(section) else { continue };
        if readers.contains(&algo) {
            continue;
        }
        let by: Vec<String> = readers.iter().map(|a| format!("`{a}`")).collect();
        for (key, _) in crate::config::flatten(d) {
            out.push(Unread {
                key: format!("{section}.{}", key.join(".")),
                switch: "algo".into(),
                why: format!(
                    "[{section}] is read by {} only, and this run trains `{algo}`",
                    by.join(", ")
                ),
            });
        }
    }
    if COMM_BASELINES.contains(&algo) {
        for (key, readers, by) in COMM_KEYS {
            if !readers.contains(&algo) {
                out.push(Unread {
                    key: key.into(),
                    switch: "algo".into(),
                    why: format!("it is read by {by} only, and this run trains `{algo}`"),
                });
            }
        }
    }
    for (key, switch, when) in cfg.ppo.unread() {
        out.push(Unread {
            key: format!("ppo.{key}"),
            switch: format!("ppo.{switch}"),
            why: format!("it applies to {when} only"),
        });
    }
    out
}

/// Set dotted `key` of `table` (its tables exist) to `value`.
fn set_at(table: &mut toml::Table, key: &str, value: toml::Value) {
    let (path, last) = key.rsplit_once('.').map_or(("", key), |(p, l)| (p, l));
    let mut t = table;
    for part in path.split('.').filter(|p| !p.is_empty()) {
        t = t.get_mut(part).and_then(toml::Value::as_table_mut).expect("a table of the config");
    }
    t.insert(last.to_string(), value);
}

/// A new configuration holds no value of its own for a key the run does not read: a
/// `--set grdc.prototypes=5` under `--algo mappo`, or `ppo.huber_delta` set with
/// `value_loss = "mse"`, would be ignored without a word. Such a key is refused, naming it,
/// the layer that set it and the default to leave it at, unless the value is moot: a
/// preset's, made inert by a later layer (the `jaxmarl_mpe` preset's
/// `advantage_norm_scope` where a `--set ppo.advantage_norm=false` follows), or the grid
/// file `grid`'s (an experiment file with a `[sweep]`, which configures every method of its
/// grid) where another layer made it inert. A moot value is left at its default.
fn settle_unread(
    cfg: &mut TrainConfig,
    layers: &Layers,
    grid: Option<&std::path::Path>,
) -> Result<(), ConfigError> {
    use crate::config::{resolved_table, value_at};
    let (mut given, defaults) = (resolved_table(cfg)?, resolved_table(&TrainConfig::default())?);
    let grid = grid.map(|f| Source::File(f.to_path_buf()).to_string());
    let mut moot = false;
    for u in unread(cfg, &defaults) {
        let (Some(v), Some(d)) = (value_at(&given, &u.key), value_at(&defaults, &u.key)) else {
            continue;
        };
        if v == d {
            continue;
        }
        let source_name = layers.source_of(&u.key).unwrap_or("defaults").to_string();
        let switched = layers.source_of(&u.switch).unwrap_or("defaults");
        let of_grid = grid.as_deref() == Some(source_name.as_str()) && switched != source_name;
        let of_preset = layers.is_preset(&source_name) && layers.before(&source_name, switched);
        if of_grid || of_preset {
            let d = d.clone();
            set_at(&mut given, &u.key, d);
            moot = true;
            continue;
        }
        let message = format!(
            "{} has no effect: {} (leave it at {})",
            crate::config::format_value(v),
            u.why,
            crate::config::format_value(d)
        );
        return Err(ConfigError::Invalid { key: u.key, source_name, message });
    }
    if moot {
        *cfg = toml::Value::Table(given)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Serialize(e.to_string()))?;
    }
    Ok(())
}

/// A new `experiment` or `method` (empty: the default) is a name a shell and a table show as
/// it is: no whitespace at its ends (`" "` would file the run in a directory named by a
/// blank) and no control characters.
fn plain_name(key: &'static str, name: &str) -> Result<(), OptionError> {
    let padded = name.trim() != name;
    if padded || name.chars().any(char::is_control) {
        let message = format!(
            "{name:?} must be a plain name: no whitespace at its start or end and no control \
             characters"
        );
        return Err(Section("").error(key, message));
    }
    Ok(())
}

/// `experiment` and `method` name one directory of the output root (`<env>_<method>`): a
/// name with a path separator or `..` would file the run elsewhere, outside `--out`.
fn one_directory(key: &'static str, name: &str) -> Result<(), OptionError> {
    let bad = name.contains(['/', '\\']) || name == "." || name == ".." || name.contains(':');
    if bad {
        let message =
            format!("{name:?} must name one directory (no `/`, `\\` or `:`, and not `.` or `..`)");
        return Err(Section("").error(key, message));
    }
    Ok(())
}

/// [`TrainConfig::validate`] of a configuration built from `layers`, the error naming the
/// layer that set the option.
fn validated(cfg: TrainConfig, layers: &Layers) -> Result<TrainConfig, ConfigError> {
    cfg.validate().map_err(|e| in_layer(e, layers))?;
    Ok(cfg)
}

/// Option error `e` of a configuration built from `layers`, naming the layer that set it.
fn in_layer(e: OptionError, layers: &Layers) -> ConfigError {
    let key = e.path();
    let source_name = layers.source_of(&key).unwrap_or("defaults").to_string();
    ConfigError::Invalid { key, source_name, message: e.message }
}

/// Where the layers of a configuration come from (the `grdc train` flags).
#[derive(Debug, Clone, Default)]
pub struct ConfigSources {
    /// `--env NAME`: the preset of its family `configs/family/FAMILY.toml` and its own
    /// preset `configs/env/NAME.toml` where they exist, then `env = NAME`.
    pub env: Option<String>,
    /// `--algo NAME`: algorithm preset `configs/algo/NAME.toml` (without the flag: the preset
    /// named like the `algo` of the file or a `--set`, else `mappo`).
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

/// Build the layered configuration: defaults → env family preset → env preset → algo preset
/// → experiment file → `--set` (with `--seed`/`--steps` last). The presets are those of
/// `--env`/`--algo`, else of the env and algorithm the file or a `--set` names, else of the
/// defaults; a later layer that contradicts `--env` or `--algo` is an error. Returns the
/// config and the resolved TOML.
pub fn load(src: &ConfigSources) -> Result<(TrainConfig, String), ConfigError> {
    let layers = layers_of(src)?;
    let built = layers.build().map_err(|e| env_param_hint(e, &layers))?;
    let mut cfg: TrainConfig = validated(built, &layers)?;
    check_flags_hold(&cfg, src, &layers)?;
    cfg.check_new().map_err(|e| in_layer(e, &layers))?;
    let grid = src.file.as_deref().filter(|f| {
        crate::config::read_config_text(f).is_ok_and(|t| crate::sweep::has_sweep_table(&t))
    });
    settle_unread(&mut cfg, &layers, grid)?;
    if cfg.method.is_empty() {
        cfg.method = src.algo.clone().unwrap_or_else(|| cfg.algo.clone());
    }
    let text = crate::config::resolved_toml(&cfg)?;
    Ok((cfg, text))
}

/// The presets: `src.presets_dir` first, then the embedded ones.
fn presets_of(src: &ConfigSources) -> Presets {
    match &src.presets_dir {
        Some(d) => Presets::with_dir(d),
        None => Presets::embedded(),
    }
}

/// The layers of [`load`], in order.
fn layers_of(src: &ConfigSources) -> Result<Layers, ConfigError> {
    let presets = presets_of(src);
    let mut layers = Layers::new();
    layers.push_serialized(&Source::Defaults, &TrainConfig::default())?;
    let named = named_by_file_or_sets(src)?;
    let env = match &src.env {
        Some(env) => env.clone(),
        None => named("env").unwrap_or_else(|| DEFAULT_ENV.to_string()),
    };
    // An unknown env gets no family preset; building it names the error later.
    if let Ok(entry) = grdc_envs::registry::entry(&env)
        && presets.names(PresetKind::Family).iter().any(|f| f == entry.family)
    {
        layers.push_preset(&presets, PresetKind::Family, entry.family)?;
    }
    if presets.names(PresetKind::Env).contains(&env) {
        layers.push_preset(&presets, PresetKind::Env, &env)?;
    }
    push_env_flag(&mut layers, src);
    let algo = match &src.algo {
        Some(preset) => preset.clone(),
        // An algorithm named by the file or a `--set` brings its preset (`algo = "grdc"`
        // trains as `--algo grdc` does); an unknown one is named by the algorithm lookup.
        None => named("algo")
            .filter(|a| presets.names(PresetKind::Algo).contains(a))
            .unwrap_or_else(|| DEFAULT_ALGO.to_string()),
    };
    layers.push_preset(&presets, PresetKind::Algo, &algo)?;
    push_file_and_sets(&mut layers, src)?;
    if let Some(seed) = src.seed {
        push_flag(&mut layers, "--seed", "seed", seed);
    }
    if let Some(steps) = src.steps {
        push_flag(&mut layers, "--steps", "total_steps", steps);
    }
    Ok(layers)
}

/// The string value of a top-level key after the experiment file and the `--set` layers,
/// if they set one: what chooses the presets when no flag names them. Not a string: `None`,
/// and the typed build names the layer that set it.
fn named_by_file_or_sets(
    src: &ConfigSources,
) -> Result<impl Fn(&str) -> Option<String>, ConfigError> {
    let mut probe = Layers::new();
    push_file_and_sets(&mut probe, src)?;
    let merged = probe.merged().clone();
    Ok(move |key: &str| merged.get(key).and_then(toml::Value::as_str).map(str::to_string))
}

/// `--env` and `--algo` choose the presets, so a later layer (the experiment file or a
/// `--set`) may not train another env or another algorithm than they name: the run would be
/// filed and reported under the flags' names.
fn check_flags_hold(
    cfg: &TrainConfig,
    src: &ConfigSources,
    layers: &Layers,
) -> Result<(), ConfigError> {
    let conflict = |key: &str, message: String| ConfigError::Invalid {
        key: key.into(),
        source_name: layers.source_of(key).unwrap_or("defaults").to_string(),
        message,
    };
    if let Some(env) = &src.env
        && cfg.env != *env
    {
        return Err(conflict("env", format!("`{}` conflicts with --env {env}", cfg.env)));
    }
    if let Some(preset) = &src.algo {
        let mut probe = Layers::new();
        probe.push_preset(&presets_of(src), PresetKind::Algo, preset)?;
        let named = probe.merged().get("algo").and_then(toml::Value::as_str).map(str::to_string);
        if named.is_some_and(|a| a != cfg.algo) {
            let message = format!("`{}` conflicts with --algo {preset}", cfg.algo);
            return Err(conflict("algo", message));
        }
    }
    Ok(())
}

/// The `--env NAME` layer, when the flag was given.
fn push_env_flag(layers: &mut Layers, src: &ConfigSources) {
    if let Some(env) = &src.env {
        let mut t = toml::Table::new();
        t.insert("env".into(), toml::Value::String(env.clone()));
        layers.push_table(&Source::Flag(format!("--env {env}")), &t);
    }
}

/// The experiment file's layer and the `--set` layers, in order.
fn push_file_and_sets(layers: &mut Layers, src: &ConfigSources) -> Result<(), ConfigError> {
    if let Some(f) = &src.file {
        layers.push_experiment_file(f)?;
    }
    for s in &src.sets {
        layers.push_set(s)?;
    }
    Ok(())
}

/// An unknown top-level key that is a parameter of the configured env: the error gets a hint
/// naming `env_params.KEY`, where env parameters go.
fn env_param_hint(e: ConfigError, layers: &Layers) -> ConfigError {
    let ConfigError::Invalid { key, source_name, message } = e else { return e };
    let env = layers.merged().get("env").and_then(toml::Value::as_str).unwrap_or_default();
    let is_param = !key.contains('.')
        && message.starts_with("unknown field")
        && grdc_envs::registry::entry(env)
            .ok()
            .and_then(|entry| (entry.params)(&toml::Table::new()).ok())
            .is_some_and(|params| params.contains_key(&key));
    let message = if is_param {
        format!("`{key}` is a parameter of env `{env}`: set it as `env_params.{key}` ({message})")
    } else {
        message
    };
    ConfigError::Invalid { key, source_name, message }
}

/// The layer of a flag that sets the integer `key` (`--steps 2000`).
fn push_flag(layers: &mut Layers, flag: &str, key: &str, value: u64) {
    let mut t = toml::Table::new();
    // TOML integers are i64: a larger value goes in as text, which the typed build rejects
    // naming this flag.
    let v = i64::try_from(value)
        .map_or_else(|_| toml::Value::String(value.to_string()), toml::Value::Integer);
    t.insert(key.into(), v);
    layers.push_table(&Source::Flag(format!("{flag} {value}")), &t);
}

/// Parse the resolved `config.toml` of a run directory strictly: unknown keys, wrong types
/// and out-of-range values are refused as everywhere, and so is a missing key (the file
/// names every key; a default in its place would change the run silently).
pub fn parse_resolved(path: &std::path::Path) -> Result<TrainConfig, ConfigError> {
    let file = crate::config::read_file(path)?;
    let mut layers = Layers::new();
    layers.push_serialized(&Source::Defaults, &TrainConfig::default())?;
    layers.push_table(&Source::File(path.to_path_buf()), &file);
    let cfg = validated(layers.build()?, &layers)?;
    let missing = crate::config::missing_keys(&file, &cfg)?;
    if let Some(first) = missing.first() {
        let named: Vec<&str> = missing.iter().take(6).map(String::as_str).collect();
        let more = missing.len().saturating_sub(named.len());
        let more = if more > 0 { format!(" and {more} more") } else { String::new() };
        return Err(ConfigError::Invalid {
            key: first.clone(),
            source_name: path.display().to_string(),
            message: format!(
                "missing: a run's resolved configuration names every key, and this one lacks \
                 {} ({}{more}); the file is damaged or was edited (restore it, or start a new \
                 run)",
                missing.len(),
                named.join(", ")
            ),
        });
    }
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sources(sets: &[&str]) -> ConfigSources {
        ConfigSources { sets: sets.iter().map(|s| s.to_string()).collect(), ..Default::default() }
    }

    /// `--env env` and the `--set` overrides `sets`.
    fn with_env(env: &str, sets: &[&str]) -> ConfigSources {
        ConfigSources { env: Some(env.into()), ..sources(sets) }
    }

    fn invalid(err: ConfigError) -> (String, String, String) {
        match err {
            ConfigError::Invalid { key, source_name, message } => (key, source_name, message),
            other => panic!("not a range error: {other}"),
        }
    }

    #[test]
    fn the_defaults_and_every_embedded_preset_are_in_range() {
        assert_eq!(TrainConfig::default().validate(), Ok(()));
        let presets = Presets::embedded();
        for algo in presets.names(PresetKind::Algo) {
            for env in grdc_envs::registered().iter().map(|e| e.name.to_string()) {
                let src = ConfigSources {
                    env: Some(env.clone()),
                    algo: Some(algo.clone()),
                    ..Default::default()
                };
                load(&src).unwrap_or_else(|e| panic!("--env {env} --algo {algo}: {e}"));
            }
        }
    }

    /// MASIA's horizon must fit a chunk; other methods do not read it.
    #[test]
    fn masias_horizon_must_fit_a_chunk() {
        let mut cfg = TrainConfig { algo: "masia".into(), ..TrainConfig::default() };
        cfg.ppo.chunk_len = 2;
        cfg.masia.pred_len = 2;
        assert_eq!(cfg.validate(), Ok(()), "a saved configuration still loads");
        let e = cfg.check_new().unwrap_err();
        assert_eq!(e.path(), "masia.pred_len");
        assert!(e.message.contains("2 is not below ppo.chunk_len = 2"), "{}", e.message);
        cfg.masia.pred_len = 1;
        assert_eq!(cfg.check_new(), Ok(()));
        let mappo = TrainConfig { algo: "mappo".into(), masia: cfg.masia.clone(), ..cfg.clone() };
        let mappo = TrainConfig {
            masia: grdc_algos::masia::MasiaConfig { pred_len: 99, ..mappo.masia.clone() },
            ..mappo
        };
        assert_eq!(mappo.check_new(), Ok(()));
    }

    /// The resolved configuration of `src` and the layer that set `key`.
    fn resolved(src: &ConfigSources, key: &str) -> (TrainConfig, String) {
        let (cfg, _) = load(src).unwrap();
        let layers = layers_of(src).unwrap();
        (cfg, layers.source_of(key).unwrap_or("none").to_string())
    }

    #[test]
    fn every_combat_env_gets_the_smac_family_preset() {
        for e in grdc_envs::registered().iter().filter(|e| e.family == "smac") {
            let src = ConfigSources { env: Some(e.name.into()), ..Default::default() };
            let (cfg, source) = resolved(&src, "ppo.rollout_len");
            assert_eq!((cfg.ppo.num_envs, cfg.ppo.rollout_len), (8, 100), "{}", e.name);
            assert!(cfg.model.death_mask && cfg.model.critic_agent_id, "{}", e.name);
            assert!(source.contains("family preset `smac`"), "{}: {source}", e.name);
        }
        // The particle tasks keep their own presets and have no family preset.
        let (cfg, source) =
            resolved(&ConfigSources { env: Some("cn".into()), ..Default::default() }, "env");
        assert_eq!((cfg.ppo.num_envs, cfg.ppo.rollout_len, cfg.model.death_mask), (32, 25, false));
        assert_eq!(source, "--env cn");
    }

    #[test]
    fn the_env_named_by_a_file_or_a_set_chooses_the_presets() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("exp.toml");
        std::fs::write(&file, "env = \"zerg_5_vs_5\"\n").unwrap();
        let from_file = ConfigSources { file: Some(file.clone()), ..Default::default() };
        let (cfg, _) = load(&from_file).unwrap();
        assert_eq!(
            (cfg.env.as_str(), cfg.ppo.num_envs, cfg.model.death_mask),
            ("zerg_5_vs_5", 8, true)
        );
        let (cfg, _) = load(&sources(&["env=\"cn3\""])).unwrap();
        assert_eq!((cfg.env.as_str(), cfg.ppo.num_envs, cfg.ppo.rollout_len), ("cn3", 32, 25));
        // Layers keep their order: a later `--set env=…` wins over the file, and so do its presets.
        let both = ConfigSources { sets: vec!["env=\"pp3\"".into()], ..from_file };
        let (cfg, _) = load(&both).unwrap();
        assert_eq!((cfg.env.as_str(), cfg.ppo.num_envs, cfg.model.death_mask), ("pp3", 32, false));
    }

    #[test]
    fn an_algorithm_named_by_a_file_brings_its_preset() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("exp.toml");
        std::fs::write(&file, "algo = \"grdc\"\n").unwrap();
        let (from_file, _) =
            load(&ConfigSources { file: Some(file), ..Default::default() }).unwrap();
        let (from_flag, _) =
            load(&ConfigSources { algo: Some("grdc".into()), ..Default::default() }).unwrap();
        assert_eq!(from_file, from_flag);
        assert_eq!(from_file.ppo.critic_target, from_flag.ppo.critic_target);
        let (set, _) = load(&sources(&["algo=\"grdc\""])).unwrap();
        assert_eq!(set, from_flag);
    }

    #[test]
    fn a_layer_that_contradicts_env_or_algo_is_refused() {
        let src = with_env("cn", &["env=\"pp\""]);
        let (key, source, message) = invalid(load(&src).unwrap_err());
        assert_eq!((key.as_str(), source.as_str()), ("env", "--set env=\"pp\""));
        assert_eq!(message, "`pp` conflicts with --env cn");
        let src = ConfigSources {
            algo: Some("grdc_no_comm".into()),
            sets: vec!["algo=\"mappo\"".into()],
            ..Default::default()
        };
        let (key, _, message) = invalid(load(&src).unwrap_err());
        assert_eq!(
            (key.as_str(), message.as_str()),
            ("algo", "`mappo` conflicts with --algo grdc_no_comm")
        );
        // Repeating the flags' values is fine.
        let src = ConfigSources {
            env: Some("cn".into()),
            algo: Some("grdc_no_comm".into()),
            sets: vec!["env=\"cn\"".into(), "algo=\"grdc\"".into()],
            ..Default::default()
        };
        assert!(load(&src).is_ok());
    }

    /// A key the run does not read is refused, naming the layer that set it: another
    /// algorithm's section, a `[comm]` option of another baseline, a `[ppo]` option the
    /// others make inert.
    #[test]
    fn an_option_the_run_does_not_read_is_refused() {
        let refused = |algo: &str, sets: &str| {
            let src = ConfigSources {
                algo: Some(algo.into()),
                sets: sets.split(' ').map(String::from).collect(),
                ..Default::default()
            };
            invalid(load(&src).unwrap_err())
        };
        let (key, source, message) = refused("mappo", "grdc.prototypes=5");
        assert_eq!((key.as_str(), source.as_str()), ("grdc.prototypes", "--set grdc.prototypes=5"));
        assert_eq!(
            message,
            "5 has no effect: [grdc] is read by `grdc` only, and this run trains `mappo` (leave \
             it at 10)"
        );
        let (key, _, message) = refused("grdc", "comm.passes=3");
        assert_eq!(key, "comm.passes");
        assert!(message.contains("read by `commnet`, `ic3net`, `tarmac`, `dgn` only"), "{message}");
        let (key, _, message) = refused("commnet", "comm.heads=8");
        assert_eq!(key, "comm.heads");
        assert_eq!(
            message,
            "8 has no effect: it is read by DGN only, and this run trains `commnet` (leave it at 1)"
        );
        // Floats read as they were given, not widened from f32.
        let (_, _, message) = refused("mappo", "grdc.kappa=0.01");
        assert!(
            message.starts_with("0.01 has no effect") && message.ends_with("(leave it at 0.02)")
        );
        // A preset's value that a later --set makes inert is moot: left at its default.
        let src = ConfigSources {
            algo: Some("jaxmarl_mpe".into()),
            sets: vec!["ppo.advantage_norm=false".into()],
            ..Default::default()
        };
        let (cfg, _) = load(&src).unwrap();
        assert_eq!(cfg.ppo.advantage_norm_scope, PpoConfig::default().advantage_norm_scope);
        // Given with (or after) the switch, it is refused.
        let (key, _, message) =
            refused("mappo", "ppo.advantage_norm=false ppo.advantage_norm_scope=\"minibatch\"");
        assert_eq!(key, "ppo.advantage_norm_scope");
        assert!(message.contains("it applies to advantage_norm = true only"), "{message}");
        let (key, _, _) = refused("tarmac", "comm.relation_kl=0.5");
        assert_eq!(key, "comm.relation_kl");
        let (key, _, _) = refused("ic3net", "comm.key_dim=32");
        assert_eq!(key, "comm.key_dim");
        let (key, source, _) = refused("mappo", "ppo.value_loss=\"mse\" ppo.huber_delta=99");
        assert_eq!(
            (key.as_str(), source.as_str()),
            ("ppo.huber_delta", "--set ppo.huber_delta=99")
        );
        let (key, _, _) = refused("grdc", "ppo.critic_target=\"gae\" ppo.td_n=3");
        assert_eq!(key, "ppo.td_n");
        // Where they are read, and every preset as it stands, load.
        for (algo, set) in [
            ("grdc", "grdc.prototypes=5"),
            ("dgn", "comm.heads=8"),
            ("tarmac", "comm.key_dim=32"),
            ("rode", "rode.role_interval=3"),
            ("grdc", "ppo.critic_target=\"gae\""),
            ("mappo", "ppo.value_loss=\"mse\""),
        ] {
            let src = ConfigSources {
                algo: Some(algo.into()),
                sets: vec![set.into()],
                ..Default::default()
            };
            assert!(load(&src).is_ok(), "{algo} {set}");
        }
        for algo in Presets::embedded().names(PresetKind::Algo) {
            let src = ConfigSources { algo: Some(algo.clone()), ..Default::default() };
            assert!(load(&src).is_ok(), "{algo}: {:?}", load(&src).err());
        }
    }

    /// An experiment file configures every method of its grid: its section of another
    /// algorithm applies to that algorithm's runs, and is left out of the others'.
    #[test]
    fn an_experiment_files_section_of_another_algorithm_is_left_to_that_algorithm() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("exp.toml");
        let sweep = "[sweep]\nalgos = [\"grdc\", \"mappo\"]\nenvs = [\"pp\"]\nseeds = \"0\"\n";
        std::fs::write(&file, format!("[grdc]\nprototypes = 6\n{sweep}")).unwrap();
        let with = |algo: &str, sets: &[&str]| ConfigSources {
            algo: Some(algo.into()),
            file: Some(file.clone()),
            sets: sets.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        let (grdc, _) = load(&with("grdc", &[])).unwrap();
        assert_eq!(grdc.grdc.prototypes, 6);
        let (mappo, text) = load(&with("mappo", &[])).unwrap();
        assert_eq!(mappo.grdc, GrdcConfig::default());
        assert!(text.contains("\nprototypes = 10\n"), "{text}");
        // A --set of it is still refused.
        let (key, source, _) = invalid(load(&with("mappo", &["grdc.kappa=0.5"])).unwrap_err());
        assert_eq!((key.as_str(), source.as_str()), ("grdc.kappa", "--set grdc.kappa=0.5"));
        // A file of one run (no [sweep]) configures that run: a forgotten --algo is refused.
        std::fs::write(&file, "[grdc]\nprototypes = 6\n").unwrap();
        let one = ConfigSources { file: Some(file.clone()), ..Default::default() };
        let (key, _, message) = invalid(load(&one).unwrap_err());
        assert_eq!(key, "grdc.prototypes");
        assert!(message.contains("this run trains `mappo`"), "{message}");
        // So is a grid file that makes its own key inert.
        std::fs::write(&file, format!("[ppo]\ncritic_target = \"gae\"\ntd_n = 3\n{sweep}"))
            .unwrap();
        let (key, _, _) = invalid(load(&with("grdc", &[])).unwrap_err());
        assert_eq!(key, "ppo.td_n");
        // A grid file's [ppo] key that a preset makes inert (grdc_gae's critic) is moot.
        std::fs::write(&file, format!("[ppo]\ntd_n = 3\n{sweep}")).unwrap();
        assert_eq!(load(&with("grdc", &[])).unwrap().0.ppo.td_n, 3);
        assert_eq!(load(&with("grdc_gae", &[])).unwrap().0.ppo.td_n, 5);
    }

    /// Two keys given on the command line are both the user's: the key a later `--set`
    /// makes inert is refused in either order, and a repeated `--set` counts where it last
    /// stands.
    #[test]
    fn a_key_the_command_line_makes_inert_is_refused_in_either_order() {
        for sets in [
            &["ppo.td_n=3", "ppo.critic_target=\"gae\""][..],
            &["ppo.critic_target=\"gae\"", "ppo.td_n=3"],
            &["ppo.td_n=3", "ppo.advantage_norm=true", "ppo.td_n=3"],
        ] {
            let (key, _, _) = invalid(load(&sources(sets)).unwrap_err());
            assert_eq!(key, "ppo.td_n", "{sets:?}");
        }
        let scope = "ppo.advantage_norm_scope=\"minibatch\"";
        let (key, _, _) =
            invalid(load(&sources(&[scope, "ppo.advantage_norm=false", scope])).unwrap_err());
        assert_eq!(key, "ppo.advantage_norm_scope");
    }

    #[test]
    fn an_out_of_range_option_names_the_layer_that_set_it() {
        let (key, source, message) = invalid(load(&sources(&["ppo.lr=-1"])).unwrap_err());
        assert_eq!(
            (key.as_str(), source.as_str(), message.as_str()),
            ("ppo.lr", "--set ppo.lr=-1", "-1 must be a finite number ≥ 0")
        );
        let (key, source, _) =
            invalid(load(&sources(&["eval.num_envs=0", "eval.episodes=4"])).unwrap_err());
        assert_eq!((key.as_str(), source.as_str()), ("eval.num_envs", "--set eval.num_envs=0"));
        let src = ConfigSources { steps: Some(0), ..Default::default() };
        let (key, source, _) = invalid(load(&src).unwrap_err());
        assert_eq!((key.as_str(), source.as_str()), ("total_steps", "--steps 0"));
    }

    #[test]
    fn an_env_parameter_at_the_top_level_is_pointed_to_env_params() {
        let src = with_env("protoss_5_vs_5", &["faithful_quirks=true"]);
        let (key, _, message) = invalid(load(&src).unwrap_err());
        assert_eq!(key, "faithful_quirks");
        assert!(message.starts_with("`faithful_quirks` is a parameter of env `protoss_5_vs_5`: set it as `env_params.faithful_quirks`"), "{message}");
        // A key that is no env parameter keeps the plain message.
        let (_, _, message) = invalid(load(&sources(&["nmae=1"])).unwrap_err());
        assert!(message.starts_with("unknown field `nmae`"), "{message}");
    }

    #[test]
    fn a_run_directory_config_out_of_range_names_its_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[checkpoint]\nkeep_last = 0\n").unwrap();
        let (key, source, _) = invalid(parse_resolved(&path).unwrap_err());
        assert_eq!(key, "checkpoint.keep_last");
        assert_eq!(source, path.display().to_string());
        // A complete resolved file parses; one line less is refused, naming the key.
        let full = crate::config::resolved_toml(&TrainConfig::default()).unwrap();
        std::fs::write(&path, full.replace("gamma = 0.99", "gamma = 0.9")).unwrap();
        assert_eq!(parse_resolved(&path).unwrap().ppo.gamma, 0.9);
        let lines: Vec<&str> = full.lines().collect();
        let cut = lines.iter().position(|l| l.starts_with("activation")).unwrap();
        let edited: Vec<&str> =
            lines.iter().enumerate().filter(|(i, _)| *i != cut).map(|(_, l)| *l).collect();
        std::fs::write(&path, edited.join("\n")).unwrap();
        let (key, source, message) = invalid(parse_resolved(&path).unwrap_err());
        assert_eq!((key.as_str(), source), ("model.activation", path.display().to_string()));
        assert!(message.contains("lacks 1 (model.activation)"), "{message}");
        // A truncated file names how much is gone.
        std::fs::write(&path, lines[..14].join("\n")).unwrap();
        let (_, _, message) = invalid(parse_resolved(&path).unwrap_err());
        assert!(message.contains(" more); the file is damaged or was edited"), "{message}");
    }
}
