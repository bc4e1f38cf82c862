//! The evaluation protocol behind a report's numbers: the settings that must agree for two
//! methods' scores on one task to be comparable (budget, evaluation schedule, the task's own
//! parameters), printed with every report and checked across the methods of each task.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use super::scan::RunRecord;
use super::text::seed_list;
use super::{Report, display_algo};
use crate::config::{flatten, format_value};

/// Keys of `config.toml` that define a task's protocol: the budget and the evaluation.
/// Every `env_params.*` key (the task itself) counts as well, except those that only change
/// the critic's global state ([`grdc_envs::registry::STATE_ONLY_PARAMS`], e.g. GRDC's time
/// step in the state): both settings play the same episodes, as `grdc eval --against` also
/// accepts.
pub const PROTOCOL_KEYS: [&str; 5] =
    ["total_steps", "eval.interval", "eval.episodes", "eval.num_envs", "eval.greedy"];

/// Whether dotted `key` belongs to the protocol.
fn is_protocol_key(key: &str) -> bool {
    if PROTOCOL_KEYS.contains(&key) {
        return true;
    }
    key.strip_prefix("env_params.")
        .is_some_and(|param| !grdc_envs::registry::STATE_ONLY_PARAMS.contains(&param))
}

/// The protocol values of one run: dotted key → value text (keys the run does not set are
/// absent).
fn protocol_of(run: &RunRecord) -> BTreeMap<String, String> {
    let Some(config) = &run.config else { return BTreeMap::new() };
    flatten(config)
        .into_iter()
        .map(|(k, v)| (k.join("."), format_value(&v)))
        .filter(|(k, _)| is_protocol_key(k))
        .collect()
}

/// One protocol key's values among the runs of one task: method → value (`None`: not set)
/// → the seeds with that value.
type KeyValues<'a> = BTreeMap<&'a str, BTreeMap<Option<String>, Vec<u64>>>;

/// The protocol keys in which the methods of one task differ, as `key (value: METHOD,
/// METHOD (seeds 0–2); value: METHOD (seed 3))` parts; empty when they agree. `methods`
/// maps each method to its runs of the task; runs without a readable configuration are left
/// out. A key is named when the methods' sets of values differ; a method whose own seeds
/// disagree is named with the seeds of each value. A difference among the seeds of one
/// method alone (every method with the same set of values, e.g. a task of one method) is
/// no difference between methods: the cell's configuration check
/// ([`super::consistency`]) names it, once.
pub fn differences(methods: &BTreeMap<String, Vec<&RunRecord>>) -> Vec<String> {
    let mut values: BTreeMap<String, KeyValues<'_>> = BTreeMap::new();
    let with_config: Vec<(&str, &RunRecord, BTreeMap<String, String>)> = methods
        .iter()
        .flat_map(|(m, runs)| runs.iter().filter(|r| r.config.is_some()).map(move |r| (m, r)))
        .map(|(m, r)| (m.as_str(), *r, protocol_of(r)))
        .collect();
    let keys: BTreeSet<&String> = with_config.iter().flat_map(|(_, _, p)| p.keys()).collect();
    for key in keys {
        let by_method = values.entry(key.clone()).or_default();
        for (method, run, protocol) in &with_config {
            let value = protocol.get(key).cloned();
            by_method.entry(method).or_default().entry(value).or_default().push(run.manifest.seed);
        }
    }
    values
        .into_iter()
        .filter(|(_, by_method)| methods_differ(by_method))
        .map(|(key, by_method)| format!("{key} ({})", value_parts(&by_method).join("; ")))
        .collect()
}

/// Whether the methods of one key's values do not all have the same set of values.
fn methods_differ(by_method: &KeyValues<'_>) -> bool {
    let mut sets = by_method.values().map(|v| v.keys().collect::<Vec<_>>());
    let first = sets.next();
    sets.any(|s| Some(&s) != first.as_ref())
}

/// `value: METHOD, METHOD (seeds 0–2)` per value of one key, set values first (in order),
/// then `not set`; a method is named with its seeds where its seeds have several values.
fn value_parts(by_method: &KeyValues<'_>) -> Vec<String> {
    let mut by_value: BTreeMap<&Option<String>, Vec<String>> = BTreeMap::new();
    for (method, seen) in by_method {
        for (value, seeds) in seen {
            let name = if seen.len() > 1 {
                format!("{} ({})", display_algo(method), seed_list(seeds))
            } else {
                display_algo(method)
            };
            by_value.entry(value).or_default().push(name);
        }
    }
    let (set, unset): (Vec<_>, Vec<_>) = by_value.into_iter().partition(|(v, _)| v.is_some());
    set.into_iter()
        .chain(unset)
        .map(|(value, names)| {
            format!("{}: {}", value.as_deref().unwrap_or("not set"), names.join(", "))
        })
        .collect()
}

/// The env version of `run` as a report shows it: a run that recorded none (0, a build
/// before versions were recorded) stepped version 1 or an older one.
fn version_text(run: &RunRecord) -> String {
    match run.manifest.env_version {
        0 => String::from("unrecorded (1 or older)"),
        v => v.to_string(),
    }
}

/// `env_version (1: MAPPO seeds 0, 1; 2: GRDC seed 0)` when the runs of one task were
/// trained on different versions of the env's dynamics (a run that recorded none counts as
/// a version of its own, 1 or older).
pub fn env_versions(methods: &BTreeMap<String, Vec<&RunRecord>>) -> Option<String> {
    let mut by: BTreeMap<String, BTreeMap<String, Vec<u64>>> = BTreeMap::new();
    for (method, runs) in methods {
        for r in runs.iter() {
            let seeds = by.entry(version_text(r)).or_default();
            seeds.entry(display_algo(method)).or_default().push(r.manifest.seed);
        }
    }
    (by.len() > 1).then(|| {
        let parts: Vec<String> = by
            .iter()
            .map(|(v, ms)| {
                let who: Vec<String> = ms
                    .iter()
                    .map(|(m, seeds)| {
                        let s: Vec<String> = seeds.iter().map(u64::to_string).collect();
                        let word = if seeds.len() == 1 { "seed" } else { "seeds" };
                        format!("{m} {word} {}", s.join(", "))
                    })
                    .collect();
                format!("{v}: {}", who.join(", "))
            })
            .collect();
        format!("env_version ({})", parts.join("; "))
    })
}

/// The message of a task whose methods ran under different protocols.
pub fn message(task: &str, diffs: &[String]) -> String {
    format!(
        "{task}: its methods were trained or evaluated under different protocols, so their \
         scores are not comparable: {}",
        diffs.join(", ")
    )
}

/// Distinct values as one cell: `a / b`, `—` when there is none.
fn joined(set: BTreeSet<String>) -> String {
    if set.is_empty() { "—".into() } else { set.into_iter().collect::<Vec<_>>().join(" / ") }
}

/// The `env_params` the runs set, as `key = value`, each once, in key order.
pub fn env_params_set(runs: &[&RunRecord]) -> Vec<String> {
    let set: BTreeSet<String> = runs
        .iter()
        .filter_map(|r| r.config.as_ref()?.get("env_params")?.as_table())
        .flat_map(flatten)
        .map(|(k, v)| format!("{} = {}", k.join("."), format_value(&v)))
        .collect();
    set.into_iter().collect()
}

/// The `env_params` of `runs` that make their task another than the registered one: each
/// `key = value` (once, in key order) that changes the episodes, the preset's own value
/// given explicitly (`vision_radius = 0.3` on `pp`) and the critic-only
/// [`grdc_envs::registry::STATE_ONLY_PARAMS`] left out.
pub fn task_changes(runs: &[&RunRecord]) -> Vec<String> {
    let mut set = BTreeSet::new();
    for r in runs {
        let Some(t) = r.config.as_ref().and_then(|c| c.get("env_params")?.as_table()) else {
            continue;
        };
        let resolved = grdc_envs::registry::entry(&r.manifest.env)
            .and_then(|e| Ok(((e.params)(t)?, (e.params)(&toml::Table::new())?)));
        for (k, v) in flatten(t) {
            let dotted = k.join(".");
            if !is_protocol_key(&format!("env_params.{dotted}")) {
                continue;
            }
            let preset_value = match &resolved {
                Ok((mine, preset)) => mine.get(&dotted) == preset.get(&dotted),
                Err(_) => false,
            };
            if !preset_value {
                set.insert(format!("{dotted} = {}", format_value(&v)));
            }
        }
    }
    set.into_iter().collect()
}

/// The distinct values of `key` among `runs`.
fn values_of(runs: &[&RunRecord], key: &str) -> String {
    joined(runs.iter().filter_map(|r| config_value(r, key)).collect())
}

/// The value of dotted `key` in `run`'s configuration.
fn config_value(run: &RunRecord, key: &str) -> Option<String> {
    crate::config::value_at(run.config.as_ref()?, key).map(format_value)
}

/// The protocol of every (task, method) of `report` as a Markdown table: seeds, budget,
/// training batch, evaluation interval, episodes and mode, and the episodes behind the scores.
pub fn markdown(report: &Report) -> String {
    let mut s = String::from(
        "| task | method | seeds | env steps | envs × rollout | eval every | eval episodes | \
         greedy | scored evaluation | env params | env version | builds |\n\
         |---|---|---:|---:|---|---:|---:|---|---|---|---|---|\n",
    );
    for t in &report.tasks {
        for a in &report.algos {
            let runs: Vec<&RunRecord> =
                report.runs.iter().filter(|r| r.manifest.algo == *a && t.holds(r)).collect();
            if runs.is_empty() {
                continue;
            }
            let scored: BTreeSet<usize> = runs
                .iter()
                .filter_map(|r| match report.score {
                    super::ScoreSource::Final => r.final_eval.as_ref(),
                    super::ScoreSource::Absolute => r.absolute_eval.as_ref(),
                })
                .map(|e| e.episodes)
                .collect();
            let scored = if scored.is_empty() {
                "—".to_string()
            } else {
                let n: Vec<String> = scored.iter().map(usize::to_string).collect();
                let which = match report.score {
                    super::ScoreSource::Final => "final",
                    super::ScoreSource::Absolute => "absolute",
                };
                format!("{which} ({} episodes)", n.join(" / "))
            };
            let versions = joined(runs.iter().map(|r| version_text(r)).collect());
            let builds = joined(
                runs.iter()
                    .flat_map(|r| r.manifest.sessions.iter().map(|x| x.build.clone()))
                    .collect(),
            );
            let params = env_params_set(&runs);
            let params = if params.is_empty() { "—".to_string() } else { params.join(", ") };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} × {} | {} | {} | {} | {} | {} | {} | {} |",
                t.env,
                display_algo(a),
                runs.len(),
                values_of(&runs, "total_steps"),
                values_of(&runs, "ppo.num_envs"),
                values_of(&runs, "ppo.rollout_len"),
                values_of(&runs, "eval.interval"),
                values_of(&runs, "eval.episodes"),
                values_of(&runs, "eval.greedy"),
                scored,
                params,
                versions,
                builds,
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rundir::RunManifest;

    fn run(algo: &str, seed: u64, config: &str) -> RunRecord {
        RunRecord {
            dir: format!("r/{algo}/{seed}").into(),
            manifest: RunManifest::new("e", algo, "cn3", "mpe", seed, 100),
            config: Some(config.parse().unwrap()),
            final_eval: None,
            absolute_eval: None,
            rows: Vec::new(),
        }
    }

    #[test]
    fn methods_may_differ_in_training_but_not_in_protocol() {
        let a = run("mappo", 0, "total_steps = 400\n[ppo]\nlr = 0.0007\n[eval]\nepisodes = 32\n");
        let b = run("grdc", 0, "total_steps = 400\n[ppo]\nlr = 0.001\n[eval]\nepisodes = 32\n");
        let methods: BTreeMap<String, Vec<&RunRecord>> =
            [("mappo".to_string(), vec![&a]), ("grdc".to_string(), vec![&b])].into();
        assert!(differences(&methods).is_empty(), "a training hyper-parameter may differ");
        let c = run(
            "grdc",
            1,
            "total_steps = 160\n[eval]\nepisodes = 8\n[env_params]\nvision_radius = 0.5\n",
        );
        let methods: BTreeMap<String, Vec<&RunRecord>> =
            [("mappo".to_string(), vec![&a]), ("grdc".to_string(), vec![&b, &c])].into();
        let d = differences(&methods);
        assert_eq!(
            d,
            vec![
                "env_params.vision_radius (0.5: GRDC (seed 1); not set: GRDC (seed 0), MAPPO)"
                    .to_string(),
                "eval.episodes (32: GRDC (seed 0), MAPPO; 8: GRDC (seed 1))".to_string(),
                "total_steps (160: GRDC (seed 1); 400: GRDC (seed 0), MAPPO)".to_string(),
            ]
        );
        let m = message("cn3", &d);
        assert!(m.starts_with("cn3: its methods were trained or evaluated under different"));
    }

    /// Seeds of one method that disagree name their seeds, not the method on both sides;
    /// and a disagreement of one method's seeds alone is left to the cell's check.
    #[test]
    fn seeds_of_one_method_are_named_by_seed() {
        let mappo: Vec<RunRecord> = (0..4)
            .map(|s| {
                run(
                    "mappo",
                    s,
                    if s == 3 { "total_steps = 400000\n" } else { "total_steps = 3000\n" },
                )
            })
            .collect();
        let alone: BTreeMap<String, Vec<&RunRecord>> =
            [("mappo".to_string(), mappo.iter().collect())].into();
        assert!(differences(&alone).is_empty(), "{:?}", differences(&alone));
        let grdc = run("grdc", 0, "total_steps = 3000\n");
        let both: BTreeMap<String, Vec<&RunRecord>> =
            [("mappo".to_string(), mappo.iter().collect()), ("grdc".to_string(), vec![&grdc])]
                .into();
        assert_eq!(
            differences(&both),
            vec!["total_steps (3000: GRDC, MAPPO (seeds 0–2); 400000: MAPPO (seed 3))"]
        );
    }

    #[test]
    fn a_parameter_of_the_critic_state_alone_is_no_protocol_difference() {
        let mappo = run("mappo", 0, "total_steps = 400\n");
        let grdc =
            run("grdc", 0, "total_steps = 400\n[env_params]\nstate_timestep_number = true\n");
        let methods: BTreeMap<String, Vec<&RunRecord>> =
            [("mappo".to_string(), vec![&mappo]), ("grdc".to_string(), vec![&grdc])].into();
        assert!(differences(&methods).is_empty(), "{:?}", differences(&methods));
    }
}
