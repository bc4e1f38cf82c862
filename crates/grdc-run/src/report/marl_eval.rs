//! Export in the raw-data JSON format of marl-eval (Gorsane et al. 2022 tooling):
//!
//! ```text
//! { env_name: { task_name: { algorithm: { "seed_<s>": {
//!     "step_<i>": { "step_count": <env steps>, "<metric>": [values] }, …,
//!     "absolute_metrics": { "<metric>": [values] } } } } } }
//! ```
//!
//! `env_name` is the env family (`mpe`, `smac`), `task_name` the env, `step_<i>` the i-th
//! evaluation of the run (from the `eval/*` rows of `metrics.jsonl`, one aggregate value
//! each; the final evaluation replaces or extends the last step with its per-episode
//! values). Metrics: `mean_step_reward` and `episode_return` for every task, plus
//! `win_rate` (per episode 0 or 1, aggregates in `[0, 1]`) for combat tasks.
//! `absolute_metrics` holds the per-episode values of `eval/absolute.json` (10× episodes of
//! the best checkpoint); runs without it have no `absolute_metrics` entry and are listed
//! among the report's problems.

use std::collections::BTreeMap;

use serde_json::{Map, Value, json};

use super::{MetricKind, Report, TaskId};
use crate::evalfile::EvalFile;
use crate::metrics::keys;

fn per_episode(e: &EvalFile, kind: MetricKind) -> Map<String, Value> {
    let mut m = Map::new();
    m.insert(
        "mean_step_reward".into(),
        json!(e.per_episode.iter().map(|x| x.mean_step_reward()).collect::<Vec<_>>()),
    );
    m.insert(
        "episode_return".into(),
        json!(e.per_episode.iter().map(|x| x.episode_return).collect::<Vec<_>>()),
    );
    if kind == MetricKind::WinRate {
        let w: Vec<f64> =
            e.per_episode.iter().map(|x| if x.won == Some(true) { 1.0 } else { 0.0 }).collect();
        m.insert("win_rate".into(), json!(w));
    }
    m
}

/// The marl-eval JSON of all runs of `report`.
pub fn export(report: &Report) -> Value {
    json!(merge_runs(report))
}

fn finite(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

type Tree = BTreeMap<String, BTreeMap<String, BTreeMap<String, BTreeMap<String, Value>>>>;

fn merge_runs(report: &Report) -> Tree {
    let mut tree: Tree = BTreeMap::new();
    for r in &report.runs {
        let m = &r.manifest;
        let one = run_value(r);
        tree.entry(m.env_family.clone())
            .or_default()
            .entry(m.env.clone())
            .or_default()
            .entry(m.algo.replace(',', "_"))
            .or_default()
            .insert(format!("seed_{}", m.seed), one);
    }
    tree
}

fn run_value(r: &super::RunRecord) -> Value {
    let m = &r.manifest;
    let kind = TaskId { family: m.env_family.clone(), env: m.env.clone() }.kind();
    let mut steps: Vec<(u64, Map<String, Value>)> = Vec::new();
    for row in &r.rows {
        let Some(msr) = row.get(keys::EVAL_MEAN_STEP_REWARD) else { continue };
        let mut e = Map::new();
        e.insert("mean_step_reward".into(), json!([finite(msr)]));
        if let Some(v) = row.get(keys::EVAL_EPISODE_RETURN) {
            e.insert("episode_return".into(), json!([finite(v)]));
        }
        if kind == MetricKind::WinRate {
            e.insert(
                "win_rate".into(),
                json!([finite(row.get(keys::EVAL_WIN_RATE).unwrap_or(f64::NAN))]),
            );
        }
        steps.push((row.env_step, e));
    }
    if let Some(f) = &r.final_eval {
        let e = per_episode(f, kind);
        match steps.last_mut() {
            Some((s, last)) if *s == f.env_step => *last = e,
            _ => steps.push((f.env_step, e)),
        }
    }
    let mut run = Map::new();
    for (i, (step, mut e)) in steps.into_iter().enumerate() {
        e.insert("step_count".into(), json!(step));
        run.insert(format!("step_{i}"), Value::Object(e));
    }
    if let Some(a) = &r.absolute_eval {
        run.insert("absolute_metrics".into(), Value::Object(per_episode(a, kind)));
    }
    Value::Object(run)
}
