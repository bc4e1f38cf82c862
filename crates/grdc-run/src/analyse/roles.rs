//! Reading `roles.jsonl` (the role telemetry of `grdc_algos::grdc::telemetry`) and checking
//! every record against what `RoleTelemetryWriter` writes: the keys of its records and no
//! other, one agent count throughout, roles among the active prototypes (and below `K`),
//! edges between agents, the same-role groups of the roles, one active set for the file,
//! each episode on one env with its steps `0, 1, 2, …` in file order, and, when the run's
//! `config.toml` is at hand ([`TelemetryShape`]), the env's agents, the prototypes `K`, the
//! evaluation's envs and episodes and the env's time limit. The errors name the file, the
//! line (counted from 1, blank lines included), the key and the value.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use grdc_algos::grdc::{RoleGroup, RoleRecord, RoleStep, role_groups};
use serde::Deserialize;

use super::AnalyseError;

/// One line as the writer writes it: every key required, no other ([`RoleRecord`] flattens
/// [`RoleStep`], which serde's `deny_unknown_fields` cannot check).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    episode: u64,
    step: u32,
    env: u32,
    roles: Vec<Option<u32>>,
    active: Vec<u32>,
    graph: Vec<[u32; 2]>,
    groups: Vec<RoleGroup>,
}

/// What a run's resolved configuration says the role telemetry of its final evaluation
/// holds ([`telemetry_shape`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TelemetryShape {
    /// The configuration file (errors name it).
    pub config: PathBuf,
    /// Registered env name.
    pub env: String,
    /// Agents of the env (`N`, with the run's `env_params`).
    pub n_agents: usize,
    /// Roles a record may hold, `K`, and the option that sets it (GRDC:
    /// `grdc.prototypes`; RODE: its role heads, from `rode` and the env's actions); `None`
    /// for an algorithm that records no roles.
    pub roles: Option<(usize, &'static str)>,
    /// Evaluation envs `B = min(eval.num_envs, eval.episodes)`.
    pub eval_envs: usize,
    /// Evaluation episodes (`eval.episodes`): the ids `0 … episodes − 1`.
    pub episodes: usize,
    /// The env's time limit: steps `0 … episode_limit − 1`.
    pub episode_limit: usize,
}

/// The [`TelemetryShape`] of run directory `run` from its `config.toml`; `Ok(None)` when
/// `run` is not a directory or has no `config.toml` (a telemetry file given by itself is
/// checked for consistency only). A configuration that does not parse, or names an env
/// that cannot be built, is an error naming it.
pub fn telemetry_shape(run: &Path) -> Result<Option<TelemetryShape>, AnalyseError> {
    let config = run.join(crate::rundir::CONFIG_TOML);
    if !run.is_dir() || !config.is_file() {
        return Ok(None);
    }
    let cfg = crate::train::config::parse_resolved(&config).map_err(AnalyseError::Config)?;
    let env = grdc_envs::registry::make(
        &cfg.env,
        &cfg.env_params,
        1,
        cfg.seed,
        grdc_envs::rng::domain::EVAL_ENV,
    )
    .map_err(|e| AnalyseError::Read {
        path: config.clone(),
        message: format!("env `{}`: {e}", cfg.env),
    })?;
    let spec = env.spec();
    let roles = match cfg.algo.as_str() {
        "grdc" => Some((cfg.grdc.prototypes, "grdc.prototypes")),
        "rode" => Some((cfg.rode.max_roles(spec.n_actions), "the role heads of [rode]")),
        _ => None,
    };
    Ok(Some(TelemetryShape {
        config,
        env: cfg.env.clone(),
        n_agents: spec.n_agents,
        roles,
        eval_envs: cfg.eval.num_envs.min(cfg.eval.episodes),
        episodes: cfg.eval.episodes,
        episode_limit: spec.episode_limit,
    }))
}

/// `groups` as compact JSON-like text for an error.
fn show_groups(groups: &[RoleGroup]) -> String {
    let parts: Vec<String> =
        groups.iter().map(|g| format!("{{role {}: {:?}}}", g.role, g.members)).collect();
    format!("[{}]", parts.join(", "))
}

/// A serde_json error without its position (one line is parsed at a time: its own "line 1"
/// would be wrong), with the column.
fn parse_message(e: &serde_json::Error) -> String {
    let text = e.to_string();
    let position = format!(" at line {} column {}", e.line(), e.column());
    let message = text.strip_suffix(&position).unwrap_or(&text);
    if e.column() > 0 { format!("column {}: {message}", e.column()) } else { message.to_string() }
}

/// What the records seen so far fix for the next ones.
#[derive(Default)]
struct Seen {
    /// `(agents, line)` of the first record.
    agents: Option<(usize, usize)>,
    /// `(active set, line)` of the first record.
    active: Option<(Vec<u32>, usize)>,
    /// Per episode: its env, its last step and that step's line.
    episodes: BTreeMap<u64, (u32, u32, usize)>,
}

/// Check the record of line `ln` against `shape` and the records before it.
fn check_line(
    ln: usize,
    r: &Line,
    shape: Option<&TelemetryShape>,
    seen: &mut Seen,
) -> Result<(), String> {
    let cfg = |s: &TelemetryShape| s.config.display().to_string();
    let n = r.roles.len();
    if n == 0 {
        return Err("`roles` is empty: a record holds the role of every agent".into());
    }
    match (shape, seen.agents) {
        (Some(s), _) if n != s.n_agents => {
            return Err(format!(
                "`roles` has {n} agents, env `{}` of {} has {}",
                s.env,
                cfg(s),
                s.n_agents
            ));
        }
        (_, Some((first, at))) if n != first => {
            return Err(format!("`roles` has {n} agents, line {at} has {first}"));
        }
        (_, None) => seen.agents = Some((n, ln)),
        _ => {}
    }
    let k = shape.and_then(|s| s.roles.map(|(k, key)| (k, key, cfg(s))));
    if let Some(w) = r.active.windows(2).find(|w| w[0] >= w[1]) {
        return Err(format!(
            "`active` {:?} is not strictly ascending ({} before {})",
            r.active, w[0], w[1]
        ));
    }
    if let Some((k, key, file)) = &k
        && let Some(&p) = r.active.iter().find(|&&p| p as usize >= *k)
    {
        return Err(format!("`active` holds prototype {p}, of K = {k} ({key} of {file})"));
    }
    match &seen.active {
        Some((first, at)) if *first != r.active => {
            return Err(format!(
                "`active` is {:?}, line {at} has {first:?}: one evaluation has one active set",
                r.active
            ));
        }
        None => seen.active = Some((r.active.clone(), ln)),
        _ => {}
    }
    for (i, role) in r.roles.iter().enumerate() {
        let Some(role) = *role else { continue };
        if let Some((k, key, file)) = &k
            && role as usize >= *k
        {
            return Err(format!(
                "`roles`: agent {i} has role {role}, of K = {k} ({key} of {file})"
            ));
        }
        if r.active.binary_search(&role).is_err() {
            return Err(format!(
                "`roles`: agent {i} has role {role}, not one of the active prototypes {:?}",
                r.active
            ));
        }
    }
    if let Some([i, j]) = r.graph.iter().find(|e| e.iter().any(|&x| x as usize >= n)) {
        return Err(format!("`graph`: edge [{i}, {j}] of {n} agents"));
    }
    let expected = role_groups(&r.roles);
    if r.groups != expected {
        return Err(format!(
            "`groups` {} are not the same-role groups of `roles` ({})",
            show_groups(&r.groups),
            show_groups(&expected)
        ));
    }
    if let Some(s) = shape {
        let b = s.eval_envs as u64;
        if u64::from(r.env) >= b {
            return Err(format!(
                "`env` {}, of {b} evaluation envs (min(eval.num_envs, eval.episodes) of {})",
                r.env,
                cfg(s)
            ));
        }
        if r.episode >= s.episodes as u64 {
            return Err(format!(
                "`episode` {}, of eval.episodes = {} ({})",
                r.episode,
                s.episodes,
                cfg(s)
            ));
        }
        if r.episode % b != u64::from(r.env) {
            return Err(format!(
                "`episode` {} is not an episode of env {} (episode ids are k · {b} + env)",
                r.episode, r.env
            ));
        }
        if r.step as usize >= s.episode_limit {
            return Err(format!(
                "`step` {}, past the time limit of env `{}` ({} steps: 0 to {})",
                r.step,
                s.env,
                s.episode_limit,
                s.episode_limit - 1
            ));
        }
    }
    match seen.episodes.get(&r.episode).copied() {
        None if r.step != 0 => Err(format!(
            "episode {} starts at step {}: an episode's steps run 0, 1, 2, … in file order",
            r.episode, r.step
        )),
        None => {
            seen.episodes.insert(r.episode, (r.env, 0, ln));
            Ok(())
        }
        Some((env, _, at)) if env != r.env => {
            Err(format!("episode {} is on env {}, line {at} has it on env {env}", r.episode, r.env))
        }
        Some((_, last, at)) if Some(r.step) != last.checked_add(1) => Err(format!(
            "episode {}: step {} follows step {last} (line {at}): an episode's steps run 0, 1, \
             2, … in file order",
            r.episode, r.step
        )),
        Some((env, _, _)) => {
            seen.episodes.insert(r.episode, (env, r.step, ln));
            Ok(())
        }
    }
}

/// Read `roles.jsonl` at `path` and check every record (module documentation), against
/// `shape` when given. A file without records is an error: the trainer writes the file
/// only with a first record.
pub fn read_roles_checked(
    path: &Path,
    shape: Option<&TelemetryShape>,
) -> Result<Vec<RoleRecord>, AnalyseError> {
    let err = |message: String| AnalyseError::Read { path: path.to_path_buf(), message };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let mut seen = Seen::default();
    let mut records = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let ln = k + 1;
        if line.trim().is_empty() {
            continue;
        }
        let r: Line = serde_json::from_str(line)
            .map_err(|e| err(format!("line {ln}: {}", parse_message(&e))))?;
        check_line(ln, &r, shape, &mut seen).map_err(|m| err(format!("line {ln}: {m}")))?;
        records.push(RoleRecord {
            episode: r.episode,
            step: r.step,
            env: r.env,
            data: RoleStep { roles: r.roles, active: r.active, graph: r.graph, groups: r.groups },
        });
    }
    if records.is_empty() {
        return Err(err(
            "no records: the trainer writes role telemetry with at least one (the file is \
             damaged; remove it to analyse the run without the heat map)"
                .into(),
        ));
    }
    if let Some(s) = shape {
        let missing: Vec<u64> =
            (0..s.episodes as u64).filter(|e| !seen.episodes.contains_key(e)).collect();
        if !missing.is_empty() {
            let shown: Vec<String> = missing.iter().take(8).map(u64::to_string).collect();
            let more = if missing.len() > 8 { ", …" } else { "" };
            return Err(err(format!(
                "no records for episodes {}{more} of the {} of the final evaluation \
                 (eval.episodes of {}), which records every step of each",
                shown.join(", "),
                s.episodes,
                s.config.display(),
            )));
        }
    }
    Ok(records)
}
