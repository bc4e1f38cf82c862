//! `grdc analyse`: figures of learned roles from a run's role telemetry, checkpoint and
//! replays.
//!
//! - Role dynamics: an agent × step heat map of the roles of one evaluation episode
//!   (from `roles.jsonl`, the format of `grdc_algos::grdc::telemetry`, every record checked
//!   by [`read_roles_checked`], against the run's `config.toml` when there is one).
//! - Prototype PCA: the first three principal components of the prototype matrix
//!   `prototypes [K, D]` of the newest checkpoint's `actor.safetensors`, active prototypes
//!   (`trainer.policy.prune.active` of `trainer.json`) filled, pruned ones hollow.
//! - Per-role action distributions: the actions each role took, from the replay episodes
//!   (`replays/*.json`) that carry both `roles` and `actions` or, when there are none, from
//!   greedy episodes of the newest checkpoint recorded for the purpose (GRDC runs); for SMAC
//!   tasks actions `6 + j` are attacks on enemy `j` (the attack-target histograms of the
//!   paper's Fig. 8).

mod palette;
mod pca;
mod plot;
mod roles;

use std::path::{Path, PathBuf};

use grdc_algos::grdc::RoleRecord;

pub use palette::{DEAD_RGB, ROLE_PALETTE, hex, role_hex, role_rgb};
pub use pca::{Pca, PcaFit, pca_fit, principal_components, principal_components_of};
pub use plot::{action_labels, write_action_histograms, write_pca, write_role_heatmap};
pub use roles::{TelemetryShape, read_roles_checked, telemetry_shape};

/// Errors of `grdc analyse`.
#[derive(Debug, thiserror::Error)]
pub enum AnalyseError {
    /// A file could not be read.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// A figure could not be drawn.
    #[error("{path}: {message}")]
    Plot {
        /// The figure.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// Nothing to analyse.
    #[error("{0}")]
    NoData(String),
    /// The run's `config.toml`, which the role telemetry is checked against, does not parse
    /// (the error names the file).
    #[error("{0} (the role telemetry is checked against the run's configuration)")]
    Config(crate::config::ConfigError),
    /// A checkpoint's tensor file could not be read (the error names the file).
    #[error(transparent)]
    Tensors(#[from] grdc_nn::NnError),
}

/// Roles of one episode of one env: `roles[i * steps + t]` for agent `i`, step `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct RoleMatrix {
    /// Evaluation episode.
    pub episode: u64,
    /// Evaluation env.
    pub env: u32,
    /// Agents `N`.
    pub n_agents: usize,
    /// Steps `T`.
    pub steps: usize,
    /// `[N, T]`, `None` when the agent is dead (or the step is missing).
    pub roles: Vec<Option<u32>>,
}

/// The `roles.jsonl` of `run`: `run` itself when it is a file, else `run/eval/roles.jsonl`
/// or `run/roles.jsonl`.
pub fn find_role_telemetry(run: &Path) -> Option<PathBuf> {
    if run.is_file() {
        return Some(run.to_path_buf());
    }
    [run.join("eval").join("roles.jsonl"), run.join("roles.jsonl")]
        .into_iter()
        .find(|p| p.is_file())
}

/// Read a `roles.jsonl` file and check its records for consistency
/// ([`read_roles_checked`] without a run configuration).
pub fn read_roles(path: &Path) -> Result<Vec<RoleRecord>, AnalyseError> {
    read_roles_checked(path, None)
}

/// The roles of the first recorded (episode, env) pair, ordered by step (`Ok(None)` without
/// records). Its steps must run from 0 without a gap, one record each: a file that says
/// otherwise is an error, where sizing the matrix by its largest step could ask for any
/// amount of memory.
pub fn first_episode_roles(records: &[RoleRecord]) -> Result<Option<RoleMatrix>, String> {
    let Some(first) = records.iter().min_by_key(|r| (r.episode, r.env)) else { return Ok(None) };
    let (episode, env) = (first.episode, first.env);
    let rows: Vec<&RoleRecord> =
        records.iter().filter(|r| r.episode == episode && r.env == env).collect();
    let n = rows.iter().map(|r| r.data.roles.len()).max().unwrap_or(0);
    let steps = rows.iter().map(|r| r.step as usize + 1).max().unwrap_or(0);
    if steps != rows.len() {
        return Err(format!(
            "episode {episode}, env {env}: {} records for steps 0..={} (one per step expected)",
            rows.len(),
            steps - 1
        ));
    }
    let mut seen = vec![false; steps];
    for r in &rows {
        if std::mem::replace(&mut seen[r.step as usize], true) {
            return Err(format!("episode {episode}, env {env}: step {} is recorded twice", r.step));
        }
    }
    let mut roles = vec![None; n * steps];
    for r in rows {
        for (i, role) in r.data.roles.iter().enumerate() {
            roles[i * steps + r.step as usize] = *role;
        }
    }
    Ok(Some(RoleMatrix { episode, env, n_agents: n, steps, roles }))
}

/// The prototype matrix `[K, D]` of a checkpoint and its active flags `[K]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Prototypes {
    /// Rows `K`.
    pub k: usize,
    /// Columns `D`.
    pub d: usize,
    /// `[K, D]` row-major.
    pub data: Vec<f32>,
    /// Active flags `[K]`.
    pub active: Vec<bool>,
}

/// Read the prototypes of checkpoint directory `dir` (`actor.safetensors`: the tensor
/// whose name ends in `prototypes`; `trainer.json`: `trainer.policy.prune.active`, every
/// prototype active when absent), both checked against the checkpoint's checksums; refused
/// when a prototype value is not finite. `Ok(None)` when the actor has no prototypes (not
/// GRDC).
pub fn read_prototypes(dir: &Path) -> Result<Option<Prototypes>, AnalyseError> {
    read_prototypes_of(dir, None)
}

/// [`read_prototypes`], the checkpoint's `trainer.json` checked to name the algorithm and
/// env of `run` (its `config.toml`) where given, as `grdc eval` and `grdc replay` check it.
fn read_prototypes_of(
    dir: &Path,
    run: Option<&crate::train::TrainConfig>,
) -> Result<Option<Prototypes>, AnalyseError> {
    let p = dir.join("actor.safetensors");
    let read = |path: &Path, e: String| AnalyseError::Read { path: path.to_path_buf(), message: e };
    let checked = |e: crate::atomic::AtomicError| read(dir, e.to_string());
    let reader = crate::atomic::CheckpointReader::open(dir).map_err(checked)?;
    // A checkpoint retired between the two reads fails the second; `newest_prototypes`
    // resolves the newest again.
    let actor = reader.read("actor.safetensors").map_err(checked)?;
    let bytes = reader.read("trainer.json").map_err(checked)?;
    let meta = dir.join("trainer.json");
    let v: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| read(&meta, e.to_string()))?;
    let recorded = v.get("checksums").and_then(serde_json::Value::as_bool).unwrap_or(false);
    reader.require_checksums(recorded).map_err(checked)?;
    if let Some(cfg) = run {
        for (what, want) in [("algo", &cfg.algo), ("env", &cfg.env)] {
            let got = v.get(what).and_then(serde_json::Value::as_str).unwrap_or_default();
            if got != want {
                let message =
                    format!("{what} `{got}`, but the run's configuration trains `{want}`");
                return Err(read(&meta, message));
            }
        }
    }
    let file = grdc_nn::TensorFile::from_bytes(&actor, &p)?;
    let Some((name, t)) = file.tensors.iter().find(|(n, _)| n.ends_with("prototypes")) else {
        return Ok(None);
    };
    if t.data().iter().any(|v| !v.is_finite()) {
        // A diverged run: a projection of NaNs would draw as "no variance".
        return Err(read(&p, format!("`{name}` holds non-finite values")));
    }
    let dims = t.shape().dims().to_vec();
    if dims.len() != 2 {
        return Err(read(&p, format!("prototypes have shape {dims:?}, expected [K, D]")));
    }
    let (k, d) = (dims[0], dims[1]);
    // The active set of the checkpoint's pruning; a policy that records none prunes nothing.
    let active = match v.pointer("/trainer/policy/prune/active") {
        None => vec![true; k],
        Some(a) => {
            let a: Vec<bool> = serde_json::from_value(a.clone())
                .map_err(|e| read(&meta, format!("trainer.policy.prune.active: {e}")))?;
            if a.len() != k {
                let message =
                    format!("trainer.policy.prune.active has {} flags for {k} prototypes", a.len());
                return Err(read(&meta, message));
            }
            a
        }
    };
    Ok(Some(Prototypes { k, d, data: t.data().to_vec(), active }))
}

/// Action counts per role: `counts[r][a]` over every living agent-step with role `r`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RoleActions {
    /// Roles present, ascending.
    pub roles: Vec<u32>,
    /// Actions `A`.
    pub n_actions: usize,
    /// `[roles.len(), A]`.
    pub counts: Vec<Vec<u64>>,
}

/// Count the actions per role over the episodes that carry `roles` and `actions`.
pub fn role_actions(episodes: &[crate::replay::ReplayEpisode]) -> RoleActions {
    let n_actions = episodes.iter().map(|e| e.spec.n_actions).max().unwrap_or(0);
    let mut map: std::collections::BTreeMap<u32, Vec<u64>> = Default::default();
    for ep in episodes {
        let (Some(roles), Some(actions)) = (&ep.roles, &ep.actions) else { continue };
        for (rs, acts) in roles.iter().zip(actions) {
            for (r, &a) in rs.iter().zip(acts) {
                if let Some(r) = r.filter(|_| (a as usize) < n_actions) {
                    map.entry(r).or_insert_with(|| vec![0; n_actions])[a as usize] += 1;
                }
            }
        }
    }
    RoleActions {
        roles: map.keys().copied().collect(),
        n_actions,
        counts: map.into_values().collect(),
    }
}

/// Where the per-role action distributions came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ActionSource {
    /// No episode with roles and actions: no `role_actions` figure.
    None,
    /// `replays/*.json` episodes with roles and actions (how many).
    Replays(usize),
    /// Greedy episodes of a checkpoint recorded by [`analyse_run`] (how many, the
    /// checkpoint directory); they are not saved.
    Recorded(usize, PathBuf),
}

/// What [`analyse_run`] wrote.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The figure files, SVG and PNG of each.
    pub written: Vec<PathBuf>,
    /// The prototypes the `prototypes_pca` figure is fitted on (`None`: no such figure).
    pub pca: Option<PcaFit>,
    /// The episodes of the `role_actions` figure.
    pub actions: ActionSource,
}

/// Write every figure the data of `run` allows into `out` (created), as SVG and PNG:
/// `roles_heatmap` (role telemetry), `prototypes_pca` (newest checkpoint with prototypes),
/// `role_actions` (replays with roles and actions; without them, `record` greedy episodes
/// of the newest checkpoint of a GRDC run: episode 0 of eval envs seeded `seed + k`).
pub fn analyse_run(run: &Path, out: &Path, record: usize) -> Result<Analysis, AnalyseError> {
    if !run.exists() {
        return Err(AnalyseError::Read { path: run.to_path_buf(), message: "not found".into() });
    }
    // Read first, so that a file in `replays/` that is not an episode stops the command
    // before any figure is written.
    let mut episodes = replay_episodes(run)?;
    episodes.retain(|e| e.roles.is_some() && e.actions.is_some());
    // One histogram labels one env's actions.
    let envs: std::collections::BTreeSet<&str> = episodes.iter().map(|e| e.env.as_str()).collect();
    if envs.len() > 1 {
        let listed: Vec<&str> = envs.into_iter().collect();
        return Err(AnalyseError::Read {
            path: run.join(crate::rundir::REPLAYS_DIR),
            message: format!(
                "episodes of several envs ({}): the per-role actions count one env's",
                listed.join(", ")
            ),
        });
    }
    // Every figure's data is gathered before the output directory is made, so that a run
    // with nothing to draw is refused without leaving an empty `analysis/` behind.
    // Every record is checked, against the run's `config.toml` when `run` is a run
    // directory that has one.
    let heatmap = match find_role_telemetry(run) {
        Some(path) => {
            let shape = telemetry_shape(run)?;
            first_episode_roles(&read_roles_checked(&path, shape.as_ref())?)
                .map_err(|message| AnalyseError::Read { path: path.clone(), message })?
        }
        None => None,
    };
    let pca = newest_prototypes(run)?.map(|protos| {
        // Fitted on the active prototypes, pruned ones projected onto their axes; on all of
        // them when fewer than two are active (one point spans no axis).
        let (rows, fit) = pca_fit(&protos.active);
        let pca = principal_components_of(&protos.data, protos.k, protos.d, 3, &rows);
        (pca, protos.active, fit)
    });
    let mut actions = ActionSource::Replays(episodes.len());
    if episodes.is_empty() && record > 0 {
        match record_checkpoint_episodes(run, record)? {
            Some((eps, dir)) => {
                actions = ActionSource::Recorded(eps.len(), dir);
                episodes = eps;
            }
            None => actions = ActionSource::None,
        }
    }
    let ra = role_actions(&episodes);
    if ra.roles.is_empty() {
        actions = ActionSource::None;
    }
    if heatmap.is_none() && pca.is_none() && ra.roles.is_empty() {
        return Err(AnalyseError::NoData(format!(
            "{}: no role telemetry (eval/roles.jsonl), no checkpoint with prototypes and no \
             replays with roles and actions (replays/*.json)",
            run.display()
        )));
    }
    std::fs::create_dir_all(out)
        .map_err(|e| AnalyseError::Read { path: out.to_path_buf(), message: e.to_string() })?;
    crate::atomic::remove_dead_temp_files(out)
        .map_err(|e| AnalyseError::Read { path: out.to_path_buf(), message: e.to_string() })?;
    let mut written = Vec::new();
    let mut both = |stem: &str, f: &dyn Fn(&Path) -> Result<(), AnalyseError>| {
        for ext in ["svg", "png"] {
            let p = out.join(format!("{stem}.{ext}"));
            f(&p)?;
            written.push(p);
        }
        Ok::<(), AnalyseError>(())
    };
    if let Some(m) = &heatmap {
        both("roles_heatmap", &|p| write_role_heatmap(p, m))?;
    }
    if let Some((pca, active, fit)) = &pca {
        both("prototypes_pca", &|p| write_pca(p, pca, active, *fit))?;
    }
    if !ra.roles.is_empty() {
        let env = episodes[0].env.clone();
        let params = run_env_params(run, &env);
        both("role_actions", &|p| write_action_histograms(p, &ra, &env, &params))?;
    }
    let pca_fitted = pca.map(|(_, _, fit)| fit);
    Ok(Analysis { written, pca: pca_fitted, actions })
}

/// The env parameter overrides of run directory `run` (its `config.toml`) when its env is
/// `env`, else none (the preset's): what the action labels of `env` are read from.
fn run_env_params(run: &Path, env: &str) -> toml::Table {
    let config = run.join(crate::rundir::CONFIG_TOML);
    if !run.is_dir() || !config.is_file() {
        return toml::Table::new();
    }
    crate::train::config::parse_resolved(&config)
        .ok()
        .filter(|c| c.env == env)
        .map(|c| c.env_params)
        .unwrap_or_default()
}

/// `count` greedy episodes of the newest checkpoint of GRDC run `run` (episode 0 of an eval
/// env seeded `seed + k` for the `k`-th) with their roles; `None` for a run without a
/// checkpoint or of another algorithm (no roles).
fn record_checkpoint_episodes(
    run: &Path,
    count: usize,
) -> Result<Option<(Vec<crate::replay::ReplayEpisode>, PathBuf)>, AnalyseError> {
    use crate::train;
    if newest_checkpoint(run).is_none() {
        return Ok(None);
    }
    let fail = |e: &dyn std::fmt::Display| AnalyseError::Read {
        path: run.to_path_buf(),
        message: format!("recording checkpoint episodes: {e}"),
    };
    let ckpt = train::read_policy_checkpoint(run).map_err(|e| fail(&e))?;
    let cfg = train::config::parse_resolved(&ckpt.config).map_err(|e| fail(&e))?;
    if cfg.algo != "grdc" {
        return Ok(None);
    }
    let mut episodes = Vec::with_capacity(count);
    let mut policy = None;
    for k in 0..count as u64 {
        let seed = cfg.seed.wrapping_add(k);
        let mut env = grdc_envs::registry::make(
            &cfg.env,
            &cfg.env_params,
            1,
            seed,
            grdc_envs::rng::domain::EVAL_ENV,
        )
        .map_err(|e| fail(&e))?;
        if policy.is_none() {
            let mut p = train::build_policy(&cfg, env.spec()).map_err(|e| fail(&e))?;
            train::apply_policy_params(&ckpt, &cfg, p.as_mut()).map_err(|e| fail(&e))?;
            policy = Some(p);
        }
        let p = policy.as_mut().expect("built above");
        let actor = crate::replay::RecordActor::Greedy {
            policy: p.as_mut(),
            label: format!("{} (greedy)", cfg.algo),
        };
        let ep =
            crate::replay::record_episode(env.as_mut(), actor, 0, seed).map_err(|e| fail(&e))?;
        episodes.push(ep);
    }
    Ok(Some((episodes, ckpt.dir)))
}

/// [`read_prototypes`] of the newest checkpoint of `run` (`None` without one), resolved again
/// when retention retired it before it was read, as [`crate::train::read_resolved`] does.
fn newest_prototypes(run: &Path) -> Result<Option<Prototypes>, AnalyseError> {
    let config = run.join(crate::rundir::CONFIG_TOML);
    let cfg = if config.is_file() {
        Some(crate::train::config::parse_resolved(&config).map_err(AnalyseError::Config)?)
    } else {
        None
    };
    let mut attempt = 1;
    loop {
        let Some(dir) = newest_checkpoint(run) else { return Ok(None) };
        match read_prototypes_of(&dir, cfg.as_ref()) {
            Err(_) if !dir.is_dir() && attempt < crate::train::RESOLVE_ATTEMPTS => attempt += 1,
            other => return other,
        }
    }
}

/// The newest checkpoint directory of run `run`, if any.
fn newest_checkpoint(run: &Path) -> Option<PathBuf> {
    let dir = run.join(crate::rundir::CHECKPOINTS_DIR);
    if !dir.is_dir() {
        return None;
    }
    let store = crate::atomic::CheckpointStore::open(dir).ok()?;
    store.latest().ok().flatten().map(|s| store.path(s))
}

/// The readable episodes of `run/replays/*.json`.
fn replay_episodes(run: &Path) -> Result<Vec<crate::replay::ReplayEpisode>, AnalyseError> {
    let dir = run.join(crate::rundir::REPLAYS_DIR);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let files = crate::replay::list_episode_files(&dir)
        .map_err(|e| AnalyseError::Read { path: dir.clone(), message: e.to_string() })?;
    files
        .iter()
        .map(|f| {
            crate::replay::ReplayEpisode::load(f).map_err(|e| {
                let text = e.to_string();
                let why = text.strip_prefix(&format!("{}: ", f.display())).unwrap_or(&text);
                AnalyseError::Read {
                    path: f.clone(),
                    message: format!(
                        "not an episode of `grdc replay` ({why}); move it out of replays/"
                    ),
                }
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use grdc_algos::grdc::RoleStep;

    fn rec(episode: u64, step: u32, env: u32, roles: Vec<Option<u32>>) -> RoleRecord {
        RoleRecord { episode, step, env, data: RoleStep { roles, ..Default::default() } }
    }

    #[test]
    fn first_episode_matrix_is_agent_major() {
        let recs = vec![
            rec(1, 0, 0, vec![Some(9), Some(9)]),
            rec(0, 1, 0, vec![Some(2), None]),
            rec(0, 0, 0, vec![Some(1), Some(3)]),
        ];
        let m = first_episode_roles(&recs).unwrap().unwrap();
        assert_eq!((m.episode, m.n_agents, m.steps), (0, 2, 2));
        assert_eq!(m.roles, vec![Some(1), Some(2), Some(3), None]);
        assert!(first_episode_roles(&[]).unwrap().is_none());
        // A step far past the records (a damaged file) is an error, not a huge matrix.
        let gap = vec![rec(0, 0, 0, vec![Some(1)]), rec(0, u32::MAX, 0, vec![Some(2)])];
        let e = first_episode_roles(&gap).unwrap_err();
        assert!(e.contains("2 records for steps 0..=4294967295"), "{e}");
        // As many records as steps, but one step twice and another missing.
        let twice = vec![
            rec(0, 0, 0, vec![Some(1)]),
            rec(0, 0, 0, vec![Some(4)]),
            rec(0, 2, 0, vec![Some(2)]),
        ];
        let e = first_episode_roles(&twice).unwrap_err();
        assert!(e.contains("episode 0, env 0: step 0 is recorded twice"), "{e}");
    }
}
