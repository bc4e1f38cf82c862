//! Environments by name, with typed parameters overridable from TOML.

use serde::{Serialize, de::DeserializeOwned};

use crate::error::EnvError;
use crate::vec_env::VecEnvApi;

/// Builds a vector of one registered env: `(overrides, num_envs, seed, stream domain)`.
pub type BuildFn = fn(&toml::Table, usize, u64, u64) -> Result<Box<dyn VecEnvApi>, EnvError>;

/// Resolves the parameters of a registered env (preset merged with overrides) as TOML,
/// so a run directory can record exactly what was built.
pub type ParamsFn = fn(&toml::Table) -> Result<toml::Table, EnvError>;

/// One registered environment preset.
#[derive(Clone, Copy)]
pub struct EnvEntry {
    /// Registered name (`cn`, `pp3`, `simple_spread`, `protoss_5_vs_5`, …).
    pub name: &'static str,
    /// Family (`mpe`, `smac`).
    pub family: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// Version of the family's dynamics: raised whenever a change makes one seed and one
    /// sequence of actions play out differently (physics, unit data, rewards, observations,
    /// spawns), so runs on different dynamics are told apart (`run.json`'s `env_version`).
    pub version: u32,
    /// Constructor.
    pub build: BuildFn,
    /// Parameter resolver.
    pub params: ParamsFn,
}

/// Parameters that change only the global state's features: two envs of one name whose
/// parameters differ in nothing else play the same episodes from one seed (the same
/// observations, masks, rewards and ends), so policies trained on either can be compared on
/// paired episodes.
pub const STATE_ONLY_PARAMS: &[&str] = &["state_timestep_number"];

/// The env called `name` with parameter overrides `a` and with `b` resolves to the same
/// parameters once [`STATE_ONLY_PARAMS`] are left out: both play the same episodes. An
/// override equal to the preset's value counts as no override.
pub fn same_episodes(name: &str, a: &toml::Table, b: &toml::Table) -> Result<bool, EnvError> {
    let e = entry(name)?;
    let resolved = |t: &toml::Table| -> Result<toml::Table, EnvError> {
        let mut t = (e.params)(t)?;
        for k in STATE_ONLY_PARAMS {
            t.remove(*k);
        }
        Ok(t)
    };
    Ok(resolved(a)? == resolved(b)?)
}

/// Every registered env, particle tasks first.
pub fn registered() -> Vec<EnvEntry> {
    let mut v = crate::mpe::entries();
    v.extend(crate::smac::entries());
    v
}

/// The entry called `name`.
pub fn entry(name: &str) -> Result<EnvEntry, EnvError> {
    let all = registered();
    all.iter().find(|e| e.name == name).copied().ok_or_else(|| EnvError::UnknownEnv {
        name: name.to_string(),
        hint: crate::suggest::hint(name, all.iter().map(|e| e.name)),
        known: all.iter().map(|e| e.name).collect::<Vec<_>>().join(", "),
    })
}

/// The most envs one vector holds (a million: far beyond what a CPU steps usefully, and a
/// bound that keeps a mistyped count an error instead of an allocation that aborts).
pub const MAX_ENVS: usize = 1 << 20;

/// Build `num_envs` (1 to [`MAX_ENVS`]) copies of the env called `name` with parameter
/// `overrides`; env `b` draws from stream `(seed, domain, b)`.
pub fn make(
    name: &str,
    overrides: &toml::Table,
    num_envs: usize,
    seed: u64,
    domain: u64,
) -> Result<Box<dyn VecEnvApi>, EnvError> {
    let entry = entry(name)?;
    if num_envs == 0 || num_envs > MAX_ENVS {
        return Err(EnvError::InvalidParams {
            env: name.to_string(),
            message: format!("the number of envs is {num_envs} (1 to {MAX_ENVS})"),
        });
    }
    (entry.build)(overrides, num_envs, seed, domain)
}

/// Merge `overrides` into the serialised `preset` and parse the result strictly
/// (`deny_unknown_fields` on `P` makes a misspelt key an error naming it).
pub fn resolve_params<P: Serialize + DeserializeOwned>(
    env: &str,
    preset: &P,
    overrides: &toml::Table,
) -> Result<P, EnvError> {
    let invalid = |message: String| EnvError::InvalidParams { env: env.to_string(), message };
    let mut table = toml::Table::try_from(preset).map_err(|e| invalid(e.to_string()))?;
    merge_tables(&mut table, overrides);
    let text = toml::to_string(&table).map_err(|e| invalid(e.to_string()))?;
    let merged: toml::Table =
        toml::from_str(&text).map_err(|e| invalid(e.message().to_string()))?;
    // The error names the parameter (`vision_radius: invalid type: …`).
    let params: P =
        serde_path_to_error::deserialize(toml::Value::Table(merged.clone())).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner().to_string();
            // toml's own "in `key`" line names only the top-level key; the path says it all.
            let inner = inner.split("\nin `").next().unwrap_or_default().trim_end().to_string();
            invalid(if path == "." { inner } else { format!("{path}: {inner}") })
        })?;
    let kept = toml::Table::try_from(&params).map_err(|e| invalid(e.to_string()))?;
    if let Some((key, given, to)) = narrowed_float(&merged, &kept) {
        return Err(invalid(format!(
            "{key}: {given:e} does not fit the parameter's type (it becomes {to})"
        )));
    }
    Ok(params)
}

/// A float of `given` (user input) that its parsed form `kept` (the typed value serialised
/// back) does not hold: a finite value that became infinite or NaN, or a non-zero value
/// that became 0 (an `f32` option given `1e300` or `1e-50`). Returns `(dotted key, given,
/// kept)` of the first such value; rounding within `f32`'s precision is not reported.
pub fn narrowed_float(given: &toml::Table, kept: &toml::Table) -> Option<(String, f64, f64)> {
    fn walk(path: &str, g: &toml::Value, k: &toml::Value) -> Option<(String, f64, f64)> {
        match (g, k) {
            (toml::Value::Float(a), toml::Value::Float(b)) => {
                let lost = a.is_finite() && (!b.is_finite() || (*a != 0.0 && *b == 0.0));
                lost.then(|| (path.to_string(), *a, *b))
            }
            (toml::Value::Table(a), toml::Value::Table(b)) => a.iter().find_map(|(key, v)| {
                let p = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
                b.get(key).and_then(|w| walk(&p, v, w))
            }),
            (toml::Value::Array(a), toml::Value::Array(b)) => a
                .iter()
                .zip(b)
                .enumerate()
                .find_map(|(i, (v, w))| walk(&format!("{path}[{i}]"), v, w)),
            _ => None,
        }
    }
    given.iter().find_map(|(key, v)| kept.get(key).and_then(|w| walk(key, v, w)))
}

/// Recursive merge: tables merge key by key, every other value is replaced.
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

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn only_state_features_and_preset_values_leave_the_episodes_alone() {
        let none = toml::Table::new();
        for env in ["pp", "protoss_5_vs_5"] {
            let timed = table("state_timestep_number = true");
            assert!(same_episodes(env, &timed, &none).unwrap(), "{env}");
            assert!(same_episodes(env, &none, &timed).unwrap(), "{env}");
        }
        // The preset's own value is no change; another value is.
        let preset = (entry("pp").unwrap().params)(&none).unwrap();
        let n_prey = preset["n_prey"].as_integer().unwrap();
        let same = table(&format!("n_prey = {n_prey}"));
        assert!(same_episodes("pp", &same, &none).unwrap());
        let more = table(&format!("n_prey = {}", n_prey + 1));
        assert!(!same_episodes("pp", &more, &none).unwrap());
        let longer = table("episode_limit = 50");
        assert!(!same_episodes("protoss_5_vs_5", &longer, &none).unwrap());
        assert!(same_episodes("nope", &none, &none).is_err());
        assert!(same_episodes("pp", &table("bogus = 1"), &none).is_err());
    }
}
