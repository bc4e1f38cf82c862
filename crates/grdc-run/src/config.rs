//! Layered TOML configuration.
//!
//! A run's configuration is built from layers, later ones overriding earlier ones:
//!
//! 1. defaults (usually `T::default()` serialised, [`Layers::push_serialized`]),
//! 2. the env family preset `configs/family/<family>.toml` (every env of the family),
//! 3. the env preset `configs/env/<name>.toml`,
//! 4. the algorithm preset `configs/algo/<name>.toml`,
//! 5. the experiment file (`-c FILE`; its `[sweep]` table is removed, see
//!    [`Layers::push_experiment_file`]),
//! 6. `--set key.path=value` overrides, in command-line order.
//!
//! Layers merge recursively ([`merge_tables`]): tables merge key by key; any other value
//! (including arrays) is replaced whole. The merged table is then deserialised strictly into
//! the caller's type (which uses `#[serde(deny_unknown_fields)]`); an error names the full
//! dotted key and the layer that last set it (file path, preset or `--set` argument).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// The top-level table of an experiment file that describes a sweep rather than a run.
pub const SWEEP_TABLE: &str = "sweep";

/// Where a layer came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// Built-in defaults.
    Defaults,
    /// A file on disk.
    File(PathBuf),
    /// A named preset (embedded or from a configs directory).
    Preset {
        /// `family`, `env`, `algo` or `experiment`.
        kind: PresetKind,
        /// Preset name (file stem).
        name: String,
    },
    /// A `--set key=value` argument (the whole argument).
    Set(String),
    /// A command-line flag that sets one key (`--steps 2000`), as typed.
    Flag(String),
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Source::Defaults => write!(f, "defaults"),
            Source::File(p) => write!(f, "{}", p.display()),
            Source::Preset { kind, name } => {
                write!(f, "{kind} preset `{name}` (configs/{kind}/{name}.toml)")
            }
            Source::Set(arg) => write!(f, "--set {arg}"),
            Source::Flag(flag) => write!(f, "{flag}"),
        }
    }
}

/// Errors of configuration loading.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A config file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A layer is not valid TOML.
    #[error("{source_name}: invalid TOML: {message}")]
    Parse {
        /// The layer.
        source_name: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A `--set` argument is malformed.
    #[error("--set {arg}: {reason}")]
    BadSet {
        /// The argument.
        arg: String,
        /// What is wrong.
        reason: String,
    },
    /// The merged configuration does not match the expected structure.
    #[error("{source_name}: key `{key}`: {message}")]
    Invalid {
        /// Full dotted key path (`ppo.lr`).
        key: String,
        /// The layer that provided the offending key (or `defaults`).
        source_name: String,
        /// What is wrong (unknown field, wrong type, …).
        message: String,
    },
    /// A preset name is unknown.
    #[error("no {kind} preset named `{name}`{hint} (known: {known})")]
    PresetNotFound {
        /// Preset kind.
        kind: PresetKind,
        /// The requested name.
        name: String,
        /// ` (did you mean `x`?)` for a near miss, else empty.
        hint: String,
        /// Comma-separated known names.
        known: String,
    },
    /// Serialising a value to TOML failed.
    #[error("cannot serialise config: {0}")]
    Serialize(String),
}

/// The four preset directories.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum PresetKind {
    /// `configs/family/`: applied to every env of a family (`smac`), before the env's own
    /// preset.
    Family,
    /// `configs/env/`.
    Env,
    /// `configs/algo/`.
    Algo,
    /// `configs/experiment/`.
    Experiment,
}

impl PresetKind {
    /// Directory name under `configs/`.
    pub fn dir_name(self) -> &'static str {
        match self {
            PresetKind::Family => "family",
            PresetKind::Env => "env",
            PresetKind::Algo => "algo",
            PresetKind::Experiment => "experiment",
        }
    }

    fn from_dir_name(s: &str) -> Option<Self> {
        match s {
            "family" => Some(PresetKind::Family),
            "env" => Some(PresetKind::Env),
            "algo" => Some(PresetKind::Algo),
            "experiment" => Some(PresetKind::Experiment),
            _ => None,
        }
    }
}

impl fmt::Display for PresetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.dir_name())
    }
}

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/presets.rs"));
}

/// Finds presets by name: first in an optional configs directory on disk (so users can add
/// their own), then among the presets embedded into the binary at build time from the
/// workspace's `configs/` directory.
#[derive(Debug, Clone, Default)]
pub struct Presets {
    dir: Option<PathBuf>,
}

impl Presets {
    /// Only the embedded presets.
    pub fn embedded() -> Self {
        Self { dir: None }
    }

    /// Presets from `dir` (`dir/<kind>/<name>.toml`), falling back to the embedded ones.
    pub fn with_dir(dir: impl Into<PathBuf>) -> Self {
        Self { dir: Some(dir.into()) }
    }

    /// The TOML text of preset `name` of `kind`, with its source.
    pub fn find(&self, kind: PresetKind, name: &str) -> Result<(Source, String), ConfigError> {
        if let Some(dir) = &self.dir {
            let path = dir.join(kind.dir_name()).join(format!("{name}.toml"));
            if path.is_file() {
                let text = std::fs::read_to_string(&path)
                    .map_err(|source| ConfigError::Io { path: path.clone(), source })?;
                return Ok((Source::File(path), text));
            }
        }
        embedded::EMBEDDED
            .iter()
            .find(|(k, n, _)| PresetKind::from_dir_name(k) == Some(kind) && *n == name)
            .map(|(_, n, text)| {
                (Source::Preset { kind, name: (*n).to_string() }, (*text).to_string())
            })
            .ok_or_else(|| {
                let known = self.names(kind);
                ConfigError::PresetNotFound {
                    kind,
                    name: name.to_string(),
                    hint: grdc_envs::suggest::hint(name, known.iter().map(String::as_str)),
                    known: known.join(", "),
                }
            })
    }

    /// Names of all presets of `kind` (disk and embedded), sorted, without duplicates.
    pub fn names(&self, kind: PresetKind) -> Vec<String> {
        let mut names: Vec<String> = embedded::EMBEDDED
            .iter()
            .filter(|(k, _, _)| PresetKind::from_dir_name(k) == Some(kind))
            .map(|(_, n, _)| (*n).to_string())
            .collect();
        if let Some(dir) = &self.dir
            && let Ok(entries) = std::fs::read_dir(dir.join(kind.dir_name()))
        {
            for e in entries.filter_map(Result::ok) {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "toml")
                    && let Some(stem) = p.file_stem().and_then(|s| s.to_str())
                {
                    names.push(stem.to_string());
                }
            }
        }
        names.sort();
        names.dedup();
        names
    }
}

/// An ordered stack of configuration layers.
#[derive(Debug, Clone, Default)]
pub struct Layers {
    merged: toml::Table,
    /// Dotted key → the layer that last set it.
    provenance: BTreeMap<String, String>,
    /// The layers' names, in the order they were added (a name added twice, twice).
    order: Vec<String>,
    /// The names of the layers that are presets ([`Layers::push_preset`]).
    presets: Vec<String>,
}

impl Layers {
    /// An empty stack.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a layer given as a table.
    pub fn push_table(&mut self, source: &Source, table: &toml::Table) -> &mut Self {
        self.order.push(source.to_string());
        record_provenance(&mut self.provenance, "", table, &source.to_string());
        merge_tables(&mut self.merged, table);
        self
    }

    /// Add a layer given as TOML text.
    pub fn push_str(&mut self, source: &Source, text: &str) -> Result<&mut Self, ConfigError> {
        let table = parse_table(source, text)?;
        Ok(self.push_table(source, &table))
    }

    /// Add a serialisable value (e.g. `T::default()`) as a layer.
    pub fn push_serialized<S: Serialize>(
        &mut self,
        source: &Source,
        value: &S,
    ) -> Result<&mut Self, ConfigError> {
        let table =
            toml::Table::try_from(value).map_err(|e| ConfigError::Serialize(e.to_string()))?;
        Ok(self.push_table(source, &table))
    }

    /// Add a file as a layer; a missing file is an error naming its path.
    pub fn push_file(&mut self, path: &Path) -> Result<&mut Self, ConfigError> {
        let table = read_file(path)?;
        Ok(self.push_table(&Source::File(path.to_path_buf()), &table))
    }

    /// Add an experiment file as a layer, without its `[sweep]` table.
    pub fn push_experiment_file(&mut self, path: &Path) -> Result<&mut Self, ConfigError> {
        let mut table = read_file(path)?;
        table.remove(SWEEP_TABLE);
        Ok(self.push_table(&Source::File(path.to_path_buf()), &table))
    }

    /// Add a preset found by name.
    pub fn push_preset(
        &mut self,
        presets: &Presets,
        kind: PresetKind,
        name: &str,
    ) -> Result<&mut Self, ConfigError> {
        let (source, text) = presets.find(kind, name)?;
        self.presets.push(source.to_string());
        let mut table = parse_table(&source, &text)?;
        if kind == PresetKind::Experiment {
            table.remove(SWEEP_TABLE);
        }
        Ok(self.push_table(&source, &table))
    }

    /// Add one `--set key.path=value` override (see [`parse_set`]).
    pub fn push_set(&mut self, arg: &str) -> Result<&mut Self, ConfigError> {
        let (key, value) = parse_set(arg)?;
        let table = nest(&key, value);
        // An override below a scalar would silently replace the scalar by a table.
        check_path_is_table(self, &key, arg)?;
        Ok(self.push_table(&Source::Set(arg.to_string()), &table))
    }

    /// The merged table so far.
    pub fn merged(&self) -> &toml::Table {
        &self.merged
    }

    /// The layer that last set dotted `key` (or an enclosing table), if any.
    pub fn source_of(&self, key: &str) -> Option<&str> {
        let mut k = key;
        loop {
            if let Some(s) = self.provenance.get(k) {
                return Some(s);
            }
            // `eval[0]` (an element of an array) was set by whoever set `eval`.
            match k.rfind(['.', '[']) {
                Some(i) => k = &k[..i],
                None => return None,
            }
        }
    }

    /// Whether layer `a` was last added before layer `b` was (a layer not added comes
    /// first: the defaults).
    pub fn before(&self, a: &str, b: &str) -> bool {
        let at = |name: &str| self.order.iter().rposition(|n| n == name);
        match (at(a), at(b)) {
            (_, None) => false,
            (None, Some(_)) => true,
            (Some(i), Some(j)) => i < j,
        }
    }

    /// Whether layer `name` is a preset (of an env family, an env, an algorithm or an
    /// experiment, [`Layers::push_preset`]), not a layer the user gave.
    pub fn is_preset(&self, name: &str) -> bool {
        self.presets.iter().any(|p| p == name)
    }

    /// Deserialise the merged configuration strictly into `T`. A float the type cannot hold
    /// (`1e300` or `1e-50` for an `f32` option) is an error naming it, not silently `inf`
    /// or 0.
    pub fn build<T: DeserializeOwned + Serialize>(&self) -> Result<T, ConfigError> {
        let value = toml::Value::Table(self.merged.clone());
        let typed = serde_path_to_error::deserialize::<_, T>(value).map_err(|err| {
            let mut key = err.path().to_string();
            // The deserialiser's message may name the enclosing table on further lines.
            let full = err.inner().to_string();
            let message = full.lines().next().unwrap_or_default().trim().to_string();
            if let Some(field) = unknown_field(&message)
                && key.rsplit('.').next() != Some(field.as_str())
            {
                key = if key == "." || key.is_empty() { field } else { format!("{key}.{field}") };
            }
            if key == "." {
                key = String::from("<root>");
            }
            let source_name = self.source_of(&key).unwrap_or("defaults").to_string();
            let message = message + &array_of_tables_hint(&self.merged, &key);
            ConfigError::Invalid { key, source_name, message }
        })?;
        let kept = toml::Table::try_from(&typed).map_err(|e| ConfigError::Invalid {
            key: String::from("<root>"),
            source_name: String::from("defaults"),
            message: e.to_string(),
        })?;
        if let Some(key) = array_for_table(&self.merged, &kept, "") {
            let source_name = self.source_of(&key).unwrap_or("defaults").to_string();
            let message = String::from(
                "expected a table, found an array (a section is written `[section]` or \
                 `section = { key = value }`; its fields are never positional)",
            );
            return Err(ConfigError::Invalid { key, source_name, message });
        }
        if let Some((key, given, to)) = grdc_envs::registry::narrowed_float(&self.merged, &kept) {
            let source_name = self.source_of(&key).unwrap_or("defaults").to_string();
            let message = format!("{given:e} does not fit the option's type (it becomes {to})");
            return Err(ConfigError::Invalid { key, source_name, message });
        }
        Ok(typed)
    }
}

/// The first dotted key under `prefix` that `given` holds as an array where the typed
/// configuration `kept` holds a table. serde's derived structs also read a sequence,
/// field by field in declaration order, so `ppo = [16]` would deserialise into a whole
/// `[ppo]` of defaults with `num_envs = 16`, dropping every earlier layer's `[ppo]` keys.
fn array_for_table(given: &toml::Table, kept: &toml::Table, prefix: &str) -> Option<String> {
    for (k, v) in given {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match (v, kept.get(k)) {
            (toml::Value::Array(_), Some(toml::Value::Table(_))) => return Some(key),
            (toml::Value::Table(g), Some(toml::Value::Table(t))) => {
                if let Some(found) = array_for_table(g, t, &key) {
                    return Some(found);
                }
            }
            _ => {}
        }
    }
    None
}

/// For an error at an array element (`eval[0]`) of an array of tables: the hint that a
/// `[[eval]]` header was probably meant as `[eval]`; empty otherwise.
fn array_of_tables_hint(merged: &toml::Table, key: &str) -> String {
    let Some(i) = key.find('[') else { return String::new() };
    let mut t = merged;
    let parts: Vec<&str> = key[..i].split('.').collect();
    for (n, part) in parts.iter().enumerate() {
        match t.get(*part) {
            Some(toml::Value::Table(sub)) if n + 1 < parts.len() => t = sub,
            Some(toml::Value::Array(a))
                if n + 1 == parts.len() && a.iter().all(toml::Value::is_table) =>
            {
                let name = &key[..i];
                return format!(
                    " (`{name}` is an array of tables: `[[{name}]]` was written where \
                     `[{name}]` is meant)"
                );
            }
            _ => return String::new(),
        }
    }
    String::new()
}

/// The name inside "unknown field `x`, expected …".
fn unknown_field(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    let end = rest.find('`')?;
    Some(rest[..end].to_string())
}

pub(crate) fn read_file(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = read_config_text(path)
        .map_err(|source| ConfigError::Io { path: path.to_path_buf(), source })?;
    parse_table(&Source::File(path.to_path_buf()), &text)
}

/// The text of the configuration file `path`; where no such file exists and `path` is
/// `configs/<kind>/<name>.toml` (relative, as `grdc list` prints them), the preset of that
/// name built into the binary, so that `-c configs/experiment/table1_mpe.toml` works from
/// any directory. A file on disk always wins.
pub fn read_config_text(path: &Path) -> std::io::Result<String> {
    match std::fs::read_to_string(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => built_in(path).ok_or(e),
        other => other,
    }
}

/// The built-in preset a relative `configs/<kind>/<name>.toml` names.
fn built_in(path: &Path) -> Option<String> {
    let parts: Vec<&str> = path
        .components()
        .map(|c| match c {
            std::path::Component::Normal(s) => s.to_str(),
            _ => None,
        })
        .collect::<Option<_>>()?;
    let [root, kind, file] = parts[..] else { return None };
    let name = file.strip_suffix(".toml")?;
    (root == "configs")
        .then(|| embedded::EMBEDDED.iter().find(|(k, n, _)| *k == kind && *n == name))
        .flatten()
        .map(|(_, _, text)| (*text).to_string())
}

fn parse_table(source: &Source, text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>()
        .map_err(|e| ConfigError::Parse { source_name: source.to_string(), message: e.to_string() })
}

fn record_provenance(
    map: &mut BTreeMap<String, String>,
    prefix: &str,
    table: &toml::Table,
    source: &str,
) {
    for (k, v) in table {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        if let toml::Value::Table(t) = v {
            record_provenance(map, &key, t, source);
        }
        map.insert(key, source.to_string());
    }
}

/// `--set a.b.c=…` needs `a` and `a.b` to be tables (or absent); the error names the layer
/// that made one of them something else.
fn check_path_is_table(layers: &Layers, key: &[String], arg: &str) -> Result<(), ConfigError> {
    let mut t = &layers.merged;
    for (i, part) in key[..key.len() - 1].iter().enumerate() {
        match t.get(part) {
            None => return Ok(()),
            Some(toml::Value::Table(sub)) => t = sub,
            Some(_) => {
                let path = key[..=i].join(".");
                let mut reason = format!("`{path}` is not a table");
                if let Some(source) = layers.source_of(&path) {
                    reason += &format!(" (set by {source})");
                }
                if i == 0 && part == "env" {
                    let rest = key[1..].join(".");
                    reason += &format!(" (env parameters are set as `env_params.{rest}`)");
                }
                return Err(ConfigError::BadSet { arg: arg.to_string(), reason });
            }
        }
    }
    Ok(())
}

/// Recursive merge of `over` into `base`: tables merge key by key; every other value
/// (scalars, arrays, a table replacing a scalar or vice versa) is replaced whole.
pub fn merge_tables(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// Parse `key.path=value`.
///
/// The key is dotted; each segment is a TOML bare key (`A–Z a–z 0–9 _ -`). The value is
/// parsed as a TOML literal (`3`, `1e-4`, `true`, `"text"`, `[1, 2]`, `{ a = 1 }`); if it is
/// not one, it is taken as a string (`--set env=pp` means `env = "pp"`).
pub fn parse_set(arg: &str) -> Result<(Vec<String>, toml::Value), ConfigError> {
    let bad =
        |reason: &str| ConfigError::BadSet { arg: arg.to_string(), reason: reason.to_string() };
    let (key, value) = arg.split_once('=').ok_or_else(|| bad("expected key=value"))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(bad("empty key"));
    }
    let parts: Vec<String> = key.split('.').map(str::to_string).collect();
    for p in &parts {
        if p.is_empty() || !p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return Err(bad(&format!(
                "invalid key segment {p:?} (allowed: letters, digits, _ and -)"
            )));
        }
    }
    let parsed = parse_value(value);
    if matches!(parsed, toml::Value::String(_)) && looks_numeric(value) {
        return Err(bad(&format!(
            "{:?} is not a TOML number (write `0.5` for `.5` and `5.0` for `5.`; integers lie in \
             −2⁶³ … 2⁶³ − 1); quote it to mean the text (`key=\"{}\"`)",
            value.trim(),
            value.trim()
        )));
    }
    Ok((parts, parsed))
}

/// Whether a `--set` value that is no TOML literal was meant as a number: digits with a
/// sign, a point or an exponent (`.5`, `5.`, `1e`, `18446744073709551616`), which would
/// otherwise become a string and fail as a type error far from the typo.
fn looks_numeric(text: &str) -> bool {
    let t = text.trim();
    // A seed range (`0..4`) is text, no number.
    t.chars().any(|c| c.is_ascii_digit())
        && !t.contains("..")
        && t.chars().all(|c| c.is_ascii_digit() || "+-._eE".contains(c))
}

/// A `--set` value: a TOML literal, or else the raw text as a string.
pub fn parse_value(text: &str) -> toml::Value {
    let trimmed = text.trim();
    if !trimmed.is_empty()
        && let Ok(mut t) = format!("v = {trimmed}").parse::<toml::Table>()
        && t.len() == 1
        && let Some(v) = t.remove("v")
    {
        return v;
    }
    toml::Value::String(text.to_string())
}

/// Format a `--set` argument that [`parse_set`] reads back as exactly `(key, value)`.
pub fn format_set(key: &[String], value: &toml::Value) -> String {
    format!("{}={}", key.join("."), format_value(value))
}

/// A value as a TOML literal (strings quoted), as written on a `--set` line.
pub fn format_value(value: &toml::Value) -> String {
    value.to_string()
}

fn nest(key: &[String], value: toml::Value) -> toml::Table {
    let mut v = value;
    for part in key.iter().skip(1).rev() {
        let mut t = toml::Table::new();
        t.insert(part.clone(), v);
        v = toml::Value::Table(t);
    }
    let mut root = toml::Table::new();
    root.insert(key[0].clone(), v);
    root
}

/// Flatten a table into `(dotted key, leaf value)` pairs (tables recurse, everything else
/// is a leaf), in key order.
pub fn flatten(table: &toml::Table) -> Vec<(Vec<String>, toml::Value)> {
    fn walk(prefix: &mut Vec<String>, t: &toml::Table, out: &mut Vec<(Vec<String>, toml::Value)>) {
        for (k, v) in t {
            prefix.push(k.clone());
            match v {
                toml::Value::Table(sub) if !sub.is_empty() => walk(prefix, sub, out),
                _ => out.push((prefix.clone(), v.clone())),
            }
            prefix.pop();
        }
    }
    let mut out = Vec::new();
    walk(&mut Vec::new(), table, &mut out);
    out
}

/// The leaves in which `old` and `new` differ, in key order, as `key: OLD → NEW` (`unset`
/// for a leaf only one of them has), leaving out the top-level keys in `ignore`.
pub fn changed_keys(old: &toml::Table, new: &toml::Table, ignore: &[&str]) -> Vec<String> {
    let leaves = |t: &toml::Table| -> BTreeMap<String, String> {
        flatten(t)
            .into_iter()
            .filter(|(k, _)| !(k.len() == 1 && ignore.contains(&k[0].as_str())))
            .map(|(k, v)| (k.join("."), format_value(&v)))
            .collect()
    };
    let (a, b) = (leaves(old), leaves(new));
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    let shown = |v: Option<&String>| v.cloned().unwrap_or_else(|| "unset".into());
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| format!("{k}: {} → {}", shown(a.get(k)), shown(b.get(k))))
        .collect()
}

/// The dotted keys that `resolved` serialises to but `file` does not hold: a run's resolved
/// `config.toml` names every key, so any is a damaged or edited file (a default would
/// silently replace the value the run was trained with).
pub fn missing_keys<T: Serialize>(
    file: &toml::Table,
    resolved: &T,
) -> Result<Vec<String>, ConfigError> {
    let full =
        toml::Table::try_from(resolved).map_err(|e| ConfigError::Serialize(e.to_string()))?;
    let have: std::collections::BTreeSet<String> =
        flatten(file).into_iter().map(|(k, _)| k.join(".")).collect();
    Ok(flatten(&full).into_iter().map(|(k, _)| k.join(".")).filter(|k| !have.contains(k)).collect())
}

/// The resolved configuration as TOML text, as written to `config.toml` of a run.
pub fn resolved_toml<T: Serialize>(config: &T) -> Result<String, ConfigError> {
    toml::to_string_pretty(config).map_err(|e| ConfigError::Serialize(e.to_string()))
}

/// [`resolved_toml`] read back as a table: the values as `config.toml` holds them (floats
/// as they were given, `0.01`, not an `f32` widened to `0.0099…`).
pub fn resolved_table<T: Serialize>(config: &T) -> Result<toml::Table, ConfigError> {
    resolved_toml(config)?
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Serialize(e.to_string()))
}

/// The value of dotted `key` in `table`.
pub fn value_at<'t>(table: &'t toml::Table, key: &str) -> Option<&'t toml::Value> {
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for part in parts {
        v = v.as_table()?.get(part)?;
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, Serialize, PartialEq, Default)]
    #[serde(deny_unknown_fields)]
    struct Ppo {
        lr: f64,
        epochs: u32,
    }

    #[derive(Debug, Deserialize, Serialize, PartialEq, Default)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        env: String,
        ppo: Ppo,
    }

    fn defaults() -> Layers {
        let mut l = Layers::new();
        l.push_serialized(
            &Source::Defaults,
            &Cfg { env: "pp".into(), ppo: Ppo { lr: 5e-4, epochs: 5 } },
        )
        .unwrap();
        l
    }

    #[test]
    fn layers_override_in_order() {
        let mut l = defaults();
        let f = Source::File("exp.toml".into());
        l.push_str(&f, "[ppo]\nepochs = 10\n").unwrap();
        l.push_set("ppo.lr=1e-3").unwrap();
        l.push_set("env=cn").unwrap();
        let c: Cfg = l.build().unwrap();
        assert_eq!(c, Cfg { env: "cn".into(), ppo: Ppo { lr: 1e-3, epochs: 10 } });
        assert_eq!(l.source_of("ppo.epochs"), Some("exp.toml"));
        assert_eq!(l.source_of("ppo.lr"), Some("--set ppo.lr=1e-3"));
    }

    #[test]
    fn misspelt_key_names_file_and_path() {
        let mut l = defaults();
        l.push_str(&Source::File("cells/a.toml".into()), "[ppo]\nlrr = 1.0\n").unwrap();
        let err = l.build::<Cfg>().unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with("cells/a.toml: key `ppo.lrr`: unknown field `lrr`"), "{msg}");
        let mut top = defaults();
        top.push_set("nmae=1").unwrap();
        let msg = top.build::<Cfg>().unwrap_err().to_string();
        assert!(msg.starts_with("--set nmae=1: key `nmae`: unknown field"), "{msg}");
    }

    #[test]
    fn wrong_type_names_set_argument() {
        let mut l = defaults();
        l.push_set("ppo.epochs=many").unwrap();
        let msg = l.build::<Cfg>().unwrap_err().to_string();
        assert!(msg.starts_with("--set ppo.epochs=many: key `ppo.epochs`: invalid type"), "{msg}");
    }

    #[test]
    fn missing_file_names_path() {
        let msg =
            Layers::new().push_file(Path::new("/nonexistent/x.toml")).unwrap_err().to_string();
        assert!(msg.contains("/nonexistent/x.toml"), "{msg}");
    }

    #[test]
    fn set_below_scalar_is_rejected() {
        let mut l = defaults();
        let msg = l.push_set("env.name=x").unwrap_err().to_string();
        assert!(msg.contains("`env` is not a table (set by defaults)"), "{msg}");
        assert!(msg.contains("`env_params.name`"), "{msg}");
        // A scalar a file put where a table belongs: the error names the file.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("cell.toml");
        std::fs::write(&file, "ppo = 3\n").unwrap();
        let mut l = defaults();
        l.push_file(&file).unwrap();
        let msg = l.push_set("ppo.lr=0.1").unwrap_err().to_string();
        assert!(msg.contains("`ppo` is not a table (set by") && msg.contains("cell.toml"), "{msg}");
    }

    #[test]
    fn an_array_where_a_section_belongs_is_refused() {
        // serde reads a sequence into a struct positionally: `ppo = [3]` would be a `[ppo]`
        // of defaults with `lr = 3`, dropping the file's `epochs`.
        let mut l = defaults();
        l.push_str(&Source::File("cell.toml".into()), "[ppo]\nepochs = 10\n").unwrap();
        l.push_set("ppo=[3, 7]").unwrap();
        let msg = l.build::<Cfg>().unwrap_err().to_string();
        assert!(msg.starts_with("--set ppo=[3, 7]: key `ppo`: expected a table"), "{msg}");
        // An array of tables (`[[ppo]]`) names the file and says what was meant.
        let mut l = defaults();
        l.push_str(&Source::File("cell.toml".into()), "[[ppo]]\nepochs = 10\n").unwrap();
        let msg = l.build::<Cfg>().unwrap_err().to_string();
        assert!(msg.starts_with("cell.toml: key `ppo[0]`"), "{msg}");
        assert!(msg.contains("`[[ppo]]` was written where `[ppo]` is meant"), "{msg}");
    }

    #[test]
    fn set_values_parse_as_toml_or_string() {
        assert_eq!(parse_value("3"), toml::Value::Integer(3));
        assert_eq!(parse_value("true"), toml::Value::Boolean(true));
        assert_eq!(parse_value("pp"), toml::Value::String("pp".into()));
        assert_eq!(parse_value("\"3\""), toml::Value::String("3".into()));
        assert!(matches!(parse_value("[1, 2]"), toml::Value::Array(a) if a.len() == 2));
        assert!(parse_set("noequals").is_err());
        assert!(parse_set("a..b=1").is_err());
        assert!(parse_set("=1").is_err());
        // A number TOML does not read is an error naming it, not a string that fails later
        // as a type error; quoted, or as a range, it is text.
        for typo in [".5", "5.", "1e", "18446744073709551616", "-.5"] {
            let e = parse_set(&format!("ppo.lr={typo}")).unwrap_err().to_string();
            assert!(e.contains(&format!("{typo:?} is not a TOML number")), "{e}");
        }
        assert_eq!(parse_set("x=\".5\"").unwrap().1, toml::Value::String(".5".into()));
        assert_eq!(parse_set("x=0..4").unwrap().1, toml::Value::String("0..4".into()));
        assert_eq!(parse_set("x=1e-3").unwrap().1, toml::Value::Float(1e-3));
        assert_eq!(parse_set("x=-5").unwrap().1, toml::Value::Integer(-5));
    }

    #[test]
    fn sweep_table_is_dropped_from_experiment_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("e.toml");
        std::fs::write(&p, "env = \"cn\"\n[sweep]\nseeds = \"0..4\"\n").unwrap();
        let mut l = defaults();
        l.push_experiment_file(&p).unwrap();
        let c: Cfg = l.build().unwrap();
        assert_eq!(c.env, "cn");
    }

    #[test]
    fn presets_from_dir_then_embedded() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("algo")).unwrap();
        std::fs::write(dir.path().join("algo/fast.toml"), "[ppo]\nepochs = 1\n").unwrap();
        let presets = Presets::with_dir(dir.path());
        let mut l = defaults();
        l.push_preset(&presets, PresetKind::Algo, "fast").unwrap();
        assert_eq!(l.build::<Cfg>().unwrap().ppo.epochs, 1);
        let err = presets.find(PresetKind::Algo, "nope").unwrap_err().to_string();
        assert!(err.contains("fast"), "{err}");
    }

    #[test]
    fn every_embedded_preset_is_valid_toml() {
        for (kind, name, text) in embedded::EMBEDDED {
            assert!(PresetKind::from_dir_name(kind).is_some(), "{kind}");
            if let Err(e) = text.parse::<toml::Table>() {
                panic!("configs/{kind}/{name}.toml: {e}");
            }
        }
    }

    /// The ablation presets are copies of `grdc.toml` (each says so in its first line): only
    /// the ablation's own switches may differ, so a change to GRDC's preset reaches all seven.
    #[test]
    fn the_ablation_presets_differ_from_grdc_only_in_their_switches() {
        let presets = Presets::embedded();
        let table = |name: &str| -> toml::Table {
            presets.find(PresetKind::Algo, name).unwrap().1.parse().unwrap()
        };
        let grdc = table("grdc");
        for (name, switches) in [
            ("grdc_no_graph", &["grdc.graph: true → false"][..]),
            ("grdc_no_comm", &["grdc.comm: \"message\" → \"prototype\""]),
            ("grdc_no_entropy", &["grdc.lambda_re: 0.01 → 0.0"]),
            ("grdc_no_decorrelation", &["grdc.lambda_pd: 0.01 → 0.0"]),
            ("grdc_no_pruning", &["grdc.pruning: true → false"]),
            (
                "grdc_no_regularisers",
                &[
                    "grdc.lambda_pd: 0.01 → 0.0",
                    "grdc.lambda_re: 0.01 → 0.0",
                    "grdc.pruning: true → false",
                ],
            ),
        ] {
            assert_eq!(changed_keys(&grdc, &table(name), &[]), switches, "{name}");
        }
    }

    #[test]
    fn changed_keys_name_each_differing_leaf() {
        let old: toml::Table =
            "seed = 1\nenv = \"cn\"\n[ppo]\nlr = 0.1\nepochs = 2\n".parse().unwrap();
        let new: toml::Table =
            "seed = 2\nenv = \"cn\"\n[ppo]\nlr = 0.2\n[grdc]\nk = 3\n".parse().unwrap();
        assert_eq!(
            changed_keys(&old, &new, &["seed"]),
            vec!["grdc.k: unset → 3", "ppo.epochs: 2 → unset", "ppo.lr: 0.1 → 0.2"]
        );
        assert!(changed_keys(&old, &old, &[]).is_empty());
    }

    #[test]
    fn resolved_round_trips() {
        let c = Cfg { env: "cn".into(), ppo: Ppo { lr: 0.1, epochs: 2 } };
        let text = resolved_toml(&c).unwrap();
        let mut l = Layers::new();
        l.push_str(&Source::File("config.toml".into()), &text).unwrap();
        assert_eq!(l.build::<Cfg>().unwrap(), c);
    }
}
