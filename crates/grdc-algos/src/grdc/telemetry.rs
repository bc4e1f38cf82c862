//! Role telemetry (spec §5): per evaluation episode, step and env, each agent's role, the
//! active prototype set, the interaction graph and the same-role groups.
//!
//! # Format: JSON lines (`roles.jsonl`)
//!
//! One object per line and env step, keys in this order:
//!
//! ```text
//! {"episode": 3, "step": 0, "env": 1,
//!  "roles": [4, 4, 1, null, 9],          // role per agent, null when dead
//!  "active": [1, 4, 6, 9],               // active prototypes at this step
//!  "graph": [[0, 1], [1, 0], [2, 4], [4, 2]],  // interaction edges i → j (j ∈ G_i)
//!  "groups": [{"role": 1, "members": [2]}, {"role": 4, "members": [0, 1]},
//!             {"role": 9, "members": [4]}]}
//! ```
//! `episode` is the evaluation's episode id (`k · B + env` for the `k`-th episode of an env,
//! the order of the evaluation's episode list), `step` is the step within the episode
//! (0 = the first action), `env` the evaluation env. While telemetry is on
//! ([`crate::policy::Policy::set_telemetry`]), a policy exposes the data of its last step,
//! greedy or sampled, through
//! [`crate::policy::Policy::step_telemetry`]; [`RoleTelemetryWriter`] adds the three
//! indices and writes the file atomically (a temporary sibling renamed on
//! [`RoleTelemetryWriter::finish`]).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Agents sharing a role.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoleGroup {
    /// Prototype index.
    pub role: u32,
    /// Living agents with that role, ascending.
    pub members: Vec<u32>,
}

/// The role data of one env at one step.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct RoleStep {
    /// Role per agent (`None` when dead).
    pub roles: Vec<Option<u32>>,
    /// Active prototypes.
    pub active: Vec<u32>,
    /// Interaction edges `[i, j]`, `j ∈ G_i`.
    pub graph: Vec<[u32; 2]>,
    /// Same-role groups, by ascending role.
    pub groups: Vec<RoleGroup>,
}

impl RoleStep {
    /// Build from hard `roles [N]`, `alive [N]`, the active flags and the edges of this env
    /// (`targets` of agent `i`, local indices).
    pub fn new(
        roles: &[u32],
        alive: &[f32],
        active: &[bool],
        neighbours: impl Fn(usize) -> Vec<u32>,
    ) -> Self {
        let n = roles.len();
        let roles_opt: Vec<Option<u32>> =
            (0..n).map(|i| (alive[i] > 0.5).then_some(roles[i])).collect();
        let groups = role_groups(&roles_opt);
        let graph =
            (0..n).flat_map(|i| neighbours(i).into_iter().map(move |j| [i as u32, j])).collect();
        let active = (0..active.len()).filter(|&k| active[k]).map(|k| k as u32).collect();
        Self { roles: roles_opt, active, graph, groups }
    }
}

/// The same-role groups of `roles` (`None`: a dead agent, in no group): by ascending role,
/// the agents of each, ascending.
pub fn role_groups(roles: &[Option<u32>]) -> Vec<RoleGroup> {
    let mut order: Vec<(u32, u32)> =
        roles.iter().enumerate().filter_map(|(i, r)| r.map(|r| (r, i as u32))).collect();
    order.sort_unstable();
    let mut groups: Vec<RoleGroup> = Vec::new();
    for (role, i) in order {
        match groups.last_mut() {
            Some(g) if g.role == role => g.members.push(i),
            _ => groups.push(RoleGroup { role, members: vec![i] }),
        }
    }
    groups
}

/// One line of `roles.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoleRecord {
    /// Evaluation episode.
    pub episode: u64,
    /// Step within the episode.
    pub step: u32,
    /// Evaluation env.
    pub env: u32,
    /// The data.
    #[serde(flatten)]
    pub data: RoleStep,
}

/// Writes `roles.jsonl` atomically.
#[derive(Debug)]
pub struct RoleTelemetryWriter {
    tmp: PathBuf,
    path: PathBuf,
    out: BufWriter<File>,
}

impl RoleTelemetryWriter {
    /// Start writing to a temporary sibling of `path`, `.<name>.tmp-<pid>`: the name the
    /// run directory's atomic writes use, whose leftovers of a process that died are removed
    /// when the run is opened again.
    pub fn create(path: impl AsRef<Path>) -> std::io::Result<Self> {
        let path = path.as_ref().to_path_buf();
        let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        let out = BufWriter::new(File::create(&tmp)?);
        Ok(Self { tmp, path, out })
    }

    /// Write one step of one env (`data` as returned by `Policy::step_telemetry`).
    pub fn write(
        &mut self,
        episode: u64,
        step: u32,
        env: u32,
        data: &serde_json::Value,
    ) -> std::io::Result<()> {
        let data: RoleStep = serde_json::from_value(data.clone()).map_err(std::io::Error::other)?;
        serde_json::to_writer(&mut self.out, &RoleRecord { episode, step, env, data })?;
        self.out.write_all(b"\n")
    }

    /// Flush, sync and rename into place, then sync the directory (the rename survives a
    /// power loss).
    pub fn finish(mut self) -> std::io::Result<PathBuf> {
        self.out.flush()?;
        self.out.get_ref().sync_all()?;
        std::fs::rename(&self.tmp, &self.path)?;
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // Where a directory cannot be opened or synced, durability rests on the system.
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(self.path)
    }
}

/// Read a `roles.jsonl` file back.
pub fn read_role_records(path: impl AsRef<Path>) -> std::io::Result<Vec<RoleRecord>> {
    let text = std::fs::read_to_string(path)?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).map_err(std::io::Error::other))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The record shown in docs/algorithms/grdc.md is the one a step writes: agent 3 dead,
    /// role 9 alone, the graph symmetric.
    #[test]
    fn the_documented_record_is_what_a_step_writes() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/algorithms/grdc.md");
        let doc = std::fs::read_to_string(path).unwrap();
        let start = doc.find("```json\n{\"episode\":3").expect("the example") + "```json\n".len();
        let block = &doc[start..start + doc[start..].find("```").unwrap()];
        let shown: String = block.lines().map(str::trim).collect();
        let mut active = [false; 10];
        [1, 4, 6, 9].iter().for_each(|&k| active[k] = true);
        let edges = |i: usize| match i {
            0 => vec![1],
            1 => vec![0],
            2 => vec![4],
            4 => vec![2],
            _ => vec![],
        };
        let step = RoleStep::new(&[4, 4, 1, 3, 9], &[1.0, 1.0, 1.0, 0.0, 1.0], &active, edges);
        let mut record = serde_json::json!({"episode": 3, "step": 0, "env": 1});
        let fields = serde_json::to_value(&step).unwrap();
        record.as_object_mut().unwrap().extend(fields.as_object().unwrap().clone());
        let parsed: serde_json::Value = serde_json::from_str(&shown).expect("valid JSON");
        assert_eq!(parsed, record);
    }

    #[test]
    fn groups_and_round_trip() {
        let step = RoleStep::new(
            &[4, 4, 1, 9, 1],
            &[1.0, 1.0, 1.0, 0.0, 1.0],
            &[false, true, false, false, true],
            |i| {
                if i == 0 { vec![1] } else { vec![] }
            },
        );
        assert_eq!(step.roles, vec![Some(4), Some(4), Some(1), None, Some(1)]);
        assert_eq!(
            step.groups,
            vec![
                RoleGroup { role: 1, members: vec![2, 4] },
                RoleGroup { role: 4, members: vec![0, 1] }
            ]
        );
        assert_eq!(step.active, vec![1, 4]);
        let dir = std::env::temp_dir().join(format!("grdc-telemetry-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("roles.jsonl");
        let mut w = RoleTelemetryWriter::create(&path).unwrap();
        w.write(3, 7, 1, &serde_json::to_value(&step).unwrap()).unwrap();
        assert!(!path.exists(), "written atomically");
        w.finish().unwrap();
        let recs = read_role_records(&path).unwrap();
        assert_eq!(recs, vec![RoleRecord { episode: 3, step: 7, env: 1, data: step }]);
        let line = std::fs::read_to_string(&path).unwrap();
        assert!(
            line.starts_with("{\"episode\":3,\"step\":7,\"env\":1,\"roles\":[4,4,1,null,1]"),
            "{line}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
