//! Evaluation result files: `eval/final.json` and `eval/absolute.json`.
//!
//! `final.json` holds the greedy evaluation of the policy at the end of training (the
//! per-seed score of Table 1). `absolute.json` holds the "absolute metric" of Gorsane et
//! al. (2022): the best checkpoint seen during training (by the periodic evaluation score)
//! re-evaluated on 10× the evaluation episodes. Both share the schema [`EvalFile`],
//! documented in `docs/run-directory.md`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic::{AtomicError, atomic_write};
use crate::metrics::{Row, keys};
use crate::stats::{Interval, Summary, wilson95};

/// Schema tag of evaluation files.
pub const EVAL_SCHEMA: &str = "grdc.eval.v1";
/// File name of the final evaluation.
pub const FINAL_JSON: &str = "final.json";
/// File name of the absolute-metric evaluation.
pub const ABSOLUTE_JSON: &str = "absolute.json";
/// File name of the role telemetry of the final evaluation (GRDC).
pub const ROLES_JSONL: &str = "roles.jsonl";
/// The files of the run's `eval/` folder written when training ends: they describe the
/// budget the run ended at, so a completed run that resumes removes them.
pub const END_OF_RUN_FILES: [&str; 3] = [FINAL_JSON, ABSOLUTE_JSON, ROLES_JSONL];

/// Which evaluation a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalKind {
    /// The final policy (`final.json`).
    Final,
    /// The best checkpoint on 10× episodes (`absolute.json`).
    Absolute,
}

impl EvalKind {
    /// The file name inside `eval/`.
    pub fn file_name(self) -> &'static str {
        match self {
            EvalKind::Final => FINAL_JSON,
            EvalKind::Absolute => ABSOLUTE_JSON,
        }
    }
}

/// The outcome of one evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Team return (sum of team rewards).
    pub episode_return: f64,
    /// Length in steps (≥ 1).
    pub length: u32,
    /// Whether the episode was won (combat tasks); `None` where winning is undefined.
    pub won: Option<bool>,
}

impl Episode {
    /// Return / length, the per-episode "mean step reward".
    pub fn mean_step_reward(&self) -> f64 {
        self.episode_return / f64::from(self.length.max(1))
    }
}

/// Errors of evaluation files.
#[derive(Debug, thiserror::Error)]
pub enum EvalFileError {
    /// No episodes were given.
    #[error("an evaluation needs at least one episode")]
    NoEpisodes,
    /// A paired comparison got lists of different lengths.
    #[error("a paired comparison needs as many episodes on both sides ({a} vs {b})")]
    Unpaired {
        /// Episodes of the first policy.
        a: usize,
        /// Episodes of the second.
        b: usize,
    },
    /// Some episodes carry a win flag and others do not.
    #[error("episodes disagree on whether winning is defined")]
    MixedWinFlags,
    /// Reading failed.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Writing failed.
    #[error(transparent)]
    Atomic(#[from] AtomicError),
}

/// `eval/final.json` or `eval/absolute.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalFile {
    /// Always [`EVAL_SCHEMA`].
    pub schema: String,
    /// Which evaluation.
    pub kind: EvalKind,
    /// Env steps of training when the evaluation ran.
    pub env_step: u64,
    /// Env step of the checkpoint evaluated (the best one for `absolute`).
    pub checkpoint_step: u64,
    /// Whether actions were greedy (arg-max); the protocol evaluates greedily.
    pub greedy: bool,
    /// Seed of the evaluation environments.
    pub eval_seed: u64,
    /// Number of episodes.
    pub episodes: usize,
    /// Team return over episodes.
    pub episode_return: Summary,
    /// Mean step reward over episodes (particle-task metric).
    pub mean_step_reward: Summary,
    /// Episode length over episodes.
    pub episode_length: Summary,
    /// Win rate in `[0, 1]` with its Student-t CI over episodes (combat tasks), else `None`.
    pub win_rate: Option<Summary>,
    /// The win rate's 95% Wilson score interval (`stats::wilson95`), which stays inside
    /// `[0, 1]`; `None` where winning is undefined. Files written before it existed lack it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub win_interval: Option<Interval>,
    /// The per-episode values by episode id (`k · B + e`: the `k`-th episode of each of
    /// the `B` envs in env order, then the next), not in the order they ended.
    pub per_episode: Vec<Episode>,
}

impl EvalFile {
    /// Summarise `episodes`.
    pub fn from_episodes(
        kind: EvalKind,
        env_step: u64,
        checkpoint_step: u64,
        greedy: bool,
        eval_seed: u64,
        episodes: &[Episode],
    ) -> Result<Self, EvalFileError> {
        if episodes.is_empty() {
            return Err(EvalFileError::NoEpisodes);
        }
        let has_win = win_defined(episodes.iter())?;
        let col = |f: fn(&Episode) -> f64| Summary::of(&episodes.iter().map(f).collect::<Vec<_>>());
        let win_rate = has_win.then(|| col(|e| if e.won == Some(true) { 1.0 } else { 0.0 }));
        let wins = episodes.iter().filter(|e| e.won == Some(true)).count();
        let win_interval = has_win.then(|| wilson95(wins, episodes.len()));
        Ok(Self {
            schema: EVAL_SCHEMA.into(),
            kind,
            env_step,
            checkpoint_step,
            greedy,
            eval_seed,
            episodes: episodes.len(),
            episode_return: col(|e| e.episode_return),
            mean_step_reward: col(Episode::mean_step_reward),
            episode_length: col(|e| f64::from(e.length)),
            win_rate,
            win_interval,
            per_episode: episodes.to_vec(),
        })
    }

    /// Write to `<run>/eval/<kind>.json` atomically; returns the path.
    pub fn write(&self, eval_dir: &Path) -> Result<PathBuf, EvalFileError> {
        let path = eval_dir.join(self.kind.file_name());
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| EvalFileError::Read { path: path.clone(), message: e.to_string() })?;
        atomic_write(&path, format!("{text}\n").as_bytes())?;
        Ok(path)
    }

    /// Read an evaluation file.
    pub fn read(path: &Path) -> Result<Self, EvalFileError> {
        let bad = |message: String| EvalFileError::Read { path: path.to_path_buf(), message };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let f: Self = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if f.schema != EVAL_SCHEMA {
            return Err(bad(format!("schema `{}`, expected `{EVAL_SCHEMA}`", f.schema)));
        }
        if f.episodes == 0 {
            return Err(bad("no episodes".into()));
        }
        // `final.json` holds the final evaluation, `absolute.json` the absolute metric.
        let name = path.file_name().and_then(|n| n.to_str());
        for kind in [EvalKind::Final, EvalKind::Absolute] {
            if name == Some(kind.file_name()) && f.kind != kind {
                let label = |k: EvalKind| if k == EvalKind::Final { "final" } else { "absolute" };
                return Err(bad(format!(
                    "kind `{}` in the file of the {} evaluation",
                    label(f.kind),
                    label(kind)
                )));
            }
        }
        f.check_summaries().map_err(bad)?;
        Ok(f)
    }

    /// The recorded count and summaries are those of `per_episode`: a file edited by hand or
    /// merged from two would otherwise report one set of values and pair or export another.
    fn check_summaries(&self) -> Result<(), String> {
        if self.per_episode.len() != self.episodes {
            return Err(format!(
                "`episodes` is {} but `per_episode` lists {}",
                self.episodes,
                self.per_episode.len()
            ));
        }
        let again = Self::from_episodes(
            self.kind,
            self.env_step,
            self.checkpoint_step,
            self.greedy,
            self.eval_seed,
            &self.per_episode,
        )
        .map_err(|e| format!("per_episode: {e}"))?;
        let close = |a: f64, b: f64| {
            a == b
                || (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
                || (a.is_nan() && b.is_nan())
        };
        let same = |x: &Summary, y: &Summary| {
            x.n == y.n && close(x.mean, y.mean) && close(x.std, y.std) && close(x.ci95, y.ci95)
        };
        let summaries = [
            ("episode_return", Some(&self.episode_return), Some(&again.episode_return)),
            ("mean_step_reward", Some(&self.mean_step_reward), Some(&again.mean_step_reward)),
            ("episode_length", Some(&self.episode_length), Some(&again.episode_length)),
            ("win_rate", self.win_rate.as_ref(), again.win_rate.as_ref()),
        ];
        for (name, got, want) in summaries {
            let agree = match (got, want) {
                (Some(g), Some(w)) => same(g, w),
                (None, None) => true,
                _ => false,
            };
            if !agree {
                let show = |s: Option<&Summary>| {
                    s.map_or_else(
                        || "none".to_string(),
                        |s| format!("mean {} over {}", s.mean, s.n),
                    )
                };
                return Err(format!(
                    "`{name}` ({}) is not the summary of `per_episode` ({})",
                    show(got),
                    show(want)
                ));
            }
        }
        // A file written before `win_interval` existed has none to check.
        if let (Some(w), Some(v)) = (self.win_interval, again.win_interval)
            && !(close(w.point, v.point) && close(w.lo, v.lo) && close(w.hi, v.hi))
        {
            return Err("`win_interval` is not that of `per_episode`'s wins".into());
        }
        Ok(())
    }

    /// The `eval/*` metric values of this evaluation, for a [`Row`] of the metrics log.
    pub fn metric_row(&self) -> Row {
        let mut row = Row::new(self.env_step)
            .with(keys::EVAL_EPISODE_RETURN, self.episode_return.mean)
            .with(keys::EVAL_MEAN_STEP_REWARD, self.mean_step_reward.mean)
            .with(keys::EVAL_MEAN_STEP_REWARD_CI95, self.mean_step_reward.ci95)
            .with(keys::EVAL_EPISODE_LENGTH, self.episode_length.mean);
        if let Some(w) = &self.win_rate {
            row.set(keys::EVAL_WIN_RATE, w.mean);
            row.set(keys::EVAL_WIN_RATE_CI95, w.ci95);
        }
        row
    }
}

/// Whether the episodes carry win flags: all of them (`true`) or none (`false`).
fn win_defined<'a>(episodes: impl Iterator<Item = &'a Episode>) -> Result<bool, EvalFileError> {
    let (mut with, mut without) = (0usize, 0usize);
    for e in episodes {
        if e.won.is_some() { with += 1 } else { without += 1 }
    }
    if with != 0 && without != 0 {
        return Err(EvalFileError::MixedWinFlags);
    }
    Ok(with != 0)
}

/// A paired comparison of two policies evaluated on the same starting states: episode `i`
/// of both lists began in the same state (`grdc eval --against`).
///
/// ```text
/// d_i = m(a_i) − m(b_i),  m = win (0/1) on combat tasks, else return / length      (P1)
/// mean ± t_{0.975, n−1} · s_d / sqrt(n)  over the n differences                    (P2)
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    /// `win_rate` or `mean_step_reward`: what each episode is scored by.
    pub metric: String,
    /// The per-episode differences `d_i` of (P1), summarised as in (P2).
    pub difference: Summary,
    /// Fraction of episodes where `a` scored higher.
    pub a_better: f64,
    /// Fraction of episodes with equal scores.
    pub equal: f64,
    /// Fraction of episodes where `b` scored higher.
    pub b_better: f64,
}

impl Paired {
    /// Compare `a` and `b` episode by episode (combat tasks by the win, others by the mean
    /// step reward).
    pub fn of(a: &[Episode], b: &[Episode]) -> Result<Self, EvalFileError> {
        if a.is_empty() {
            return Err(EvalFileError::NoEpisodes);
        }
        if a.len() != b.len() {
            return Err(EvalFileError::Unpaired { a: a.len(), b: b.len() });
        }
        let win = win_defined(a.iter().chain(b))?;
        let score = |e: &Episode| {
            if win { f64::from(u8::from(e.won == Some(true))) } else { e.mean_step_reward() }
        };
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| score(x) - score(y)).collect();
        let frac = |f: fn(f64) -> bool| d.iter().filter(|&&v| f(v)).count() as f64 / d.len() as f64;
        Ok(Self {
            metric: if win { "win_rate" } else { "mean_step_reward" }.into(),
            difference: Summary::of(&d),
            a_better: frac(|v| v > 0.0),
            equal: frac(|v| v == 0.0),
            b_better: frac(|v| v < 0.0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_differences_by_hand() {
        let ep = |r: f64, won| Episode { episode_return: r, length: 10, won };
        // Particle task: scores −1, −2, −3 against −2, −2, −1 → d = 1, 0, −2.
        let a = [ep(-10.0, None), ep(-20.0, None), ep(-30.0, None)];
        let b = [ep(-20.0, None), ep(-20.0, None), ep(-10.0, None)];
        let p = Paired::of(&a, &b).unwrap();
        assert_eq!(p.metric, "mean_step_reward");
        assert!((p.difference.mean - (-1.0 / 3.0)).abs() < 1e-12);
        assert_eq!((p.a_better, p.equal, p.b_better), (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0));
        // Combat: a wins 3 of 4, b 1 of 4, b's win is also a's → d = 1, 1, 0, 0.
        let w = |x: bool| ep(0.0, Some(x));
        let a = [w(true), w(true), w(true), w(false)];
        let b = [w(false), w(false), w(true), w(false)];
        let p = Paired::of(&a, &b).unwrap();
        assert_eq!(p.metric, "win_rate");
        assert_eq!(p.difference.mean, 0.5);
        assert_eq!((p.a_better, p.equal, p.b_better), (0.5, 0.5, 0.0));
        assert!(matches!(Paired::of(&a, &b[..3]), Err(EvalFileError::Unpaired { a: 4, b: 3 })));
        assert!(matches!(Paired::of(&a[..1], &[ep(0.0, None)]), Err(EvalFileError::MixedWinFlags)));
        assert!(Paired::of(&[], &[]).is_err());
    }

    #[test]
    fn summaries_and_round_trip() {
        let eps = [
            Episode { episode_return: -50.0, length: 25, won: Some(true) },
            Episode { episode_return: -25.0, length: 25, won: Some(false) },
        ];
        let f = EvalFile::from_episodes(EvalKind::Final, 1000, 1000, true, 9, &eps).unwrap();
        assert_eq!(f.mean_step_reward.mean, -1.5);
        assert_eq!(f.win_rate.unwrap().mean, 0.5);
        // 1 of 2: Wilson [0.0945, 0.9055] where the t interval is 0.5 ± 6.35.
        let w = f.win_interval.unwrap();
        assert!((w.lo - 0.094_53).abs() < 1e-4 && (w.hi - 0.905_47).abs() < 1e-4, "{w:?}");
        assert!(f.win_rate.unwrap().ci95 > 1.0);
        let dir = tempfile::tempdir().unwrap();
        let p = f.write(dir.path()).unwrap();
        assert!(p.ends_with("final.json"));
        assert_eq!(EvalFile::read(&p).unwrap(), f);
        // A file written before `win_interval` existed still reads, without one.
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("win_interval").unwrap();
        std::fs::write(&p, v.to_string()).unwrap();
        let old = EvalFile::read(&p).unwrap();
        assert_eq!(old.win_interval, None);
        assert_eq!(old.win_rate, f.win_rate);
        // A foreign schema, an empty evaluation, the other kind's file, or summaries that are
        // not those of the episodes listed is refused.
        let mut edited = v["per_episode"].clone();
        edited[0]["episode_return"] = serde_json::json!(-40.0);
        let one = serde_json::json!([v["per_episode"][0].clone()]);
        let mut lost_win = v["per_episode"].clone();
        lost_win[0]["won"] = serde_json::json!(false);
        for (key, value, says) in [
            ("schema", serde_json::json!("grdc.eval.v9"), "schema `grdc.eval.v9`"),
            ("episodes", serde_json::json!(0), "no episodes"),
            ("kind", serde_json::json!("absolute"), "kind `absolute` in the file of the final"),
            ("episodes", serde_json::json!(3), "`episodes` is 3 but `per_episode` lists 2"),
            ("per_episode", edited, "`episode_return` (mean -37.5 over 2) is not the summary"),
            ("per_episode", one, "`episodes` is 2 but `per_episode` lists 1"),
            ("per_episode", lost_win, "`win_rate` (mean 0.5 over 2) is not the summary"),
        ] {
            let mut w = v.clone();
            w[key] = value;
            std::fs::write(&p, w.to_string()).unwrap();
            let e = EvalFile::read(&p).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("final.json"), "{e}");
        }
        let row = f.metric_row();
        assert_eq!(row.get(keys::EVAL_WIN_RATE), Some(0.5));
        assert!(EvalFile::from_episodes(EvalKind::Final, 0, 0, true, 0, &[]).is_err());
        let mixed = [eps[0], Episode { won: None, ..eps[1] }];
        assert!(matches!(
            EvalFile::from_episodes(EvalKind::Final, 0, 0, true, 0, &mixed),
            Err(EvalFileError::MixedWinFlags)
        ));
    }
}
