//! `grdc report`: tables, aggregate statistics, marl-eval JSON and learning curves over
//! many runs.
//!
//! Runs are found by their `run.json` anywhere below the given directories and grouped by
//! (algorithm, task). The per-seed score of a run is its final evaluation
//! (`eval/final.json`) or, with [`ScoreSource::Absolute`], its absolute metric
//! (`eval/absolute.json`). The task metric is the mean step reward for particle tasks and
//! the win rate (shown in %) for combat tasks.
//!
//! Nothing missing is silently averaged away: every run that is unfinished, failed, lacks
//! its evaluation file or has corrupt metric lines is listed in [`Report::problems`], and a
//! table cell with fewer seeds than its task's seed set shows `(n/N)` with the missing
//! seeds listed. Nor is anything trained differently averaged silently: a cell whose seeds'
//! `config.toml`s differ beyond the seed is listed with the differing keys
//! ([`consistency`]).
//!
//! What is worth saying but missing nothing goes to [`Report::notes`] instead: runs of a
//! seed outside `--seeds`, which enter nothing (not even the consistency checks), and the
//! torn last metrics line of a run still running. `--strict` fails on problems only
//! ([`Report::is_complete`]).

pub mod consistency;
pub mod marl_eval;
pub mod paper;
pub mod plot;
pub mod protocol;
pub mod scan;
mod text;

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::atomic::{AtomicError, atomic_write};
use crate::metrics::keys;
use crate::rundir::RunStatus;
use crate::stats::{self, Bootstrap, Interval};

pub use paper::PaperTable;
pub use scan::{Problem, RunRecord};

/// Errors of report writing.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Writing an output failed.
    #[error(transparent)]
    Atomic(#[from] AtomicError),
    /// Creating a directory failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Plotting failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

/// The metric of a task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum MetricKind {
    /// Team return / episode length (particle tasks).
    MeanStepReward,
    /// Fraction of episodes won (combat tasks), displayed in %.
    WinRate,
}

impl MetricKind {
    /// The metric of env `env` of family `family`: win rate for `smac`/`smacv2` and for
    /// the SMACv2 map names, else mean step reward.
    pub fn of(family: &str, env: &str) -> Self {
        let f = family.to_lowercase();
        let e = env.to_lowercase();
        if f.starts_with("smac") || ["protoss", "terran", "zerg"].iter().any(|r| e.starts_with(r)) {
            MetricKind::WinRate
        } else {
            MetricKind::MeanStepReward
        }
    }

    /// The `eval/*` metric key of learning curves.
    pub fn eval_key(self) -> &'static str {
        match self {
            MetricKind::MeanStepReward => keys::EVAL_MEAN_STEP_REWARD,
            MetricKind::WinRate => keys::EVAL_WIN_RATE,
        }
    }

    /// Name in marl-eval JSON.
    pub fn name(self) -> &'static str {
        match self {
            MetricKind::MeanStepReward => "mean_step_reward",
            MetricKind::WinRate => "win_rate",
        }
    }

    /// Scale from stored to displayed values (win rate in %).
    pub fn display_scale(self) -> f64 {
        match self {
            MetricKind::MeanStepReward => 1.0,
            MetricKind::WinRate => 100.0,
        }
    }

    /// The range a value can take on the display scale, when bounded: a win rate lies in
    /// `[0, 100]` %, so a CI band is cut there.
    pub fn display_bounds(self) -> Option<(f64, f64)> {
        match self {
            MetricKind::MeanStepReward => None,
            MetricKind::WinRate => Some((0.0, 100.0)),
        }
    }

    /// Axis / column label.
    pub fn label(self) -> &'static str {
        match self {
            MetricKind::MeanStepReward => "mean step reward",
            MetricKind::WinRate => "win rate (%)",
        }
    }

    fn of_eval(self, e: &crate::evalfile::EvalFile) -> Option<f64> {
        match self {
            MetricKind::MeanStepReward => Some(e.mean_step_reward.mean),
            MetricKind::WinRate => e.win_rate.map(|w| w.mean),
        }
    }
}

/// A task: env family and env name.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TaskId {
    /// Family (`mpe`, `smac`).
    pub family: String,
    /// Env name as registered.
    pub env: String,
}

impl TaskId {
    /// Whether run `r` is of this task (its env and family).
    pub fn holds(&self, r: &RunRecord) -> bool {
        r.manifest.env == self.env && r.manifest.env_family == self.family
    }

    /// Its metric.
    pub fn kind(&self) -> MetricKind {
        MetricKind::of(&self.family, &self.env)
    }
}

/// Which per-seed score the tables use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoreSource {
    /// `eval/final.json`.
    Final,
    /// `eval/absolute.json`.
    Absolute,
}

/// Report settings.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// Per-seed score.
    pub score: ScoreSource,
    /// Bootstrap of the aggregate CIs.
    pub bootstrap: Bootstrap,
    /// Replicates for the probability of improvement (marl-eval: 2,000).
    pub poi_reps: usize,
    /// Show the paper's Table 1 beside ours.
    pub paper: bool,
    /// The seeds every cell should have; default: the union of the seeds found per task.
    pub expected_seeds: Option<Vec<u64>>,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            score: ScoreSource::Final,
            bootstrap: Bootstrap::default(),
            poi_reps: 2000,
            paper: false,
            expected_seeds: None,
        }
    }
}

/// One (algorithm, task) cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Seeds that have a score, ascending.
    pub seeds: Vec<u64>,
    /// Their scores (stored scale: win rate in `[0, 1]`).
    pub scores: Vec<f64>,
    /// Seeds of the task's seed set without a score.
    pub missing: Vec<u64>,
}

impl Cell {
    /// Mean ± std summary of the scores.
    pub fn summary(&self) -> stats::Summary {
        stats::Summary::of(&self.scores)
    }
}

/// Aggregate scores of one algorithm across tasks (normalised, see [`Report::normalised`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    /// Algorithm.
    pub algo: String,
    /// Tasks with at least one score.
    pub tasks: usize,
    /// Runs (scores) used.
    pub runs: usize,
    /// Interquartile mean.
    pub iqm: Interval,
    /// Median.
    pub median: Interval,
    /// Mean.
    pub mean: Interval,
    /// Optimality gap (target 1).
    pub optimality_gap: Interval,
}

/// A learning curve of one algorithm on one task.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Algorithm.
    pub algo: String,
    /// Env steps (x).
    pub steps: Vec<u64>,
    /// Mean over seeds (display scale).
    pub mean: Vec<f64>,
    /// Lower end of the 95% CI band.
    pub lo: Vec<f64>,
    /// Upper end.
    pub hi: Vec<f64>,
    /// Seeds contributing: those of the method's table cell.
    pub seeds: usize,
    /// The method's style index ([`plot::method_style`]): fixed for the methods of the
    /// toolkit, derived from the name for others ([`plot::assign_styles`]), the same in
    /// every figure.
    pub style: usize,
}

/// Everything `grdc report` shows.
#[derive(Debug, Clone)]
pub struct Report {
    /// Tasks, in display order.
    pub tasks: Vec<TaskId>,
    /// Algorithms, in display order.
    pub algos: Vec<String>,
    /// Cells by (algorithm, task).
    pub cells: BTreeMap<(String, TaskId), Cell>,
    /// Seed set per task.
    pub expected_seeds: BTreeMap<TaskId, Vec<u64>>,
    /// Aggregates per algorithm.
    pub aggregates: Vec<Aggregate>,
    /// `(x, y, P(x > y))` for every ordered pair of algorithms sharing tasks.
    pub improvement: Vec<(String, String, Interval)>,
    /// Everything missing or wrong.
    pub problems: Vec<Problem>,
    /// What is left out on purpose or expected, missing nothing: runs of a seed outside
    /// `--seeds`, the torn last metrics line of a run still running.
    pub notes: Vec<Problem>,
    /// The runs used (one per algorithm, task and seed).
    pub runs: Vec<RunRecord>,
    /// The paper's table, when asked for.
    pub paper: Option<PaperTable>,
    /// The score source used.
    pub score: ScoreSource,
}

const ALGO_ORDER: [&str; 15] = [
    "grdc",
    "tgcnet",
    "t2mac",
    "masia",
    "srmarl",
    "rode",
    "roma",
    "g2anet",
    "dgnr",
    "dgn",
    "tarmacgate",
    "tarmac",
    "ic3net",
    "commnet",
    "mappo",
];

/// How a method is printed in tables, figures and the report's text (`sr_marl` →
/// `SR-MARL`, the GRDC ablation `grdc_no_pruning` → `GRDC w/o pruning`, the MAPPO preset
/// `onpolicy_mpe` → `MAPPO (on-policy MPE)`); unknown names as they are. Machine-readable
/// outputs (`table.csv`, `aggregates.csv`, `marl_eval.json`) keep the raw name.
pub fn display_algo(algo: &str) -> String {
    match paper::normalise_method(algo).as_str() {
        "grdcnograph" => "GRDC w/o graph".into(),
        "grdcnocomm" => "GRDC w/o comm".into(),
        "grdcnoentropy" => "GRDC w/o entropy".into(),
        "grdcnodecorrelation" => "GRDC w/o decorrelation".into(),
        "grdcnopruning" => "GRDC w/o pruning".into(),
        "grdcnoregularisers" => "GRDC w/o regularisers".into(),
        "grdcgae" => "GRDC (GAE critic)".into(),
        "onpolicympe" => "MAPPO (on-policy MPE)".into(),
        "onpolicysmac" => "MAPPO (on-policy SMAC)".into(),
        "jaxmarlmpe" => "MAPPO (JaxMARL MPE)".into(),
        "grdc" => "GRDC".into(),
        "tgcnet" => "TGCNet".into(),
        "t2mac" => "T2MAC".into(),
        "masia" => "MASIA".into(),
        "srmarl" => "SR-MARL".into(),
        "rode" => "RODE".into(),
        "roma" => "ROMA".into(),
        "g2anet" => "G2ANet".into(),
        "dgnr" => "DGN+R".into(),
        "dgn" => "DGN".into(),
        "tarmacgate" => "TarMAC+gate".into(),
        "tarmac" => "TarMAC".into(),
        "ic3net" => "IC3Net".into(),
        "commnet" => "CommNet".into(),
        "mappo" => "MAPPO".into(),
        _ => algo.to_string(),
    }
}

fn rank(order: &[&str], key: &str) -> usize {
    order.iter().position(|o| *o == key).unwrap_or(order.len())
}

/// Scan `dirs` and compute the report.
pub fn build_report(dirs: &[PathBuf], opts: &ReportOptions) -> Report {
    let mut problems = Vec::new();
    let mut notes = Vec::new();
    let found = scan::find_runs(dirs, &mut problems);
    let mut by_key: BTreeMap<(String, TaskId, u64), RunRecord> = BTreeMap::new();
    for dir in &found {
        let (mut own_problems, mut own_notes) = (Vec::new(), Vec::new());
        let Some(run) = scan::load_run(dir, &mut own_problems, &mut own_notes) else {
            problems.append(&mut own_problems);
            continue;
        };
        // A run of a seed outside `--seeds` enters nothing: not even its own problems.
        if let Some(note) = outside_seeds(&run, opts) {
            notes.push(note);
            continue;
        }
        problems.append(&mut own_problems);
        notes.append(&mut own_notes);
        let m = &run.manifest;
        let key =
            (m.algo.clone(), TaskId { family: m.env_family.clone(), env: m.env.clone() }, m.seed);
        if let Some(first) = by_key.get(&key) {
            problems.push(Problem {
                path: dir.clone(),
                message: format!(
                    "duplicate run of {} on {} seed {} (also {}); this one is ignored",
                    key.0,
                    key.1.env,
                    key.2,
                    first.dir.display()
                ),
            });
            continue;
        }
        by_key.insert(key, run);
    }
    check_cells_alike(&by_key, &mut problems);
    check_tasks_alike(&by_key, &mut problems);
    let runs: Vec<RunRecord> = by_key.into_values().collect();
    Report::from_parts(runs, problems, notes, opts)
}

/// The note of a run whose seed is not among `--seeds` (`None` without `--seeds` or for a
/// seed of the set).
fn outside_seeds(run: &RunRecord, opts: &ReportOptions) -> Option<Problem> {
    let set = opts.expected_seeds.as_ref()?;
    (!set.contains(&run.manifest.seed)).then(|| Problem {
        path: run.dir.clone(),
        message: format!("seed {} is not among --seeds: left out of the report", run.manifest.seed),
    })
}

/// The order of tasks in tables and figures: particle tasks (mean step reward) before combat
/// tasks (win rate), then by family, then by name in natural order, numbers compared as
/// numbers (`cn`, `cn3`, `pp`, `pp3`; `protoss_5_vs_5`, `protoss_10_vs_10`, …,
/// `terran_5_vs_5`: race, then unit counts).
fn task_order(a: &TaskId, b: &TaskId) -> std::cmp::Ordering {
    (a.kind(), &a.family)
        .cmp(&(b.kind(), &b.family))
        .then_with(|| text::natural_cmp(&a.env, &b.env))
}

/// Where a problem of several runs lies: the deepest directory that holds the `levels`-th
/// ancestor of every run directory in `dirs` (1: `runs/cn_mappo` of `runs/cn_mappo/0`; 2:
/// `runs`), or `.` where they share none (runs given one by one, from several roots).
fn common_location<'a>(dirs: impl IntoIterator<Item = &'a Path>, levels: usize) -> PathBuf {
    let mut common: Option<Vec<std::path::Component<'a>>> = None;
    for dir in dirs {
        let up: Vec<_> =
            dir.ancestors().nth(levels).unwrap_or(Path::new("")).components().collect();
        common = Some(match common {
            None => up,
            Some(c) => c.iter().zip(&up).take_while(|(a, b)| a == b).map(|(a, _)| *a).collect(),
        });
    }
    let path: PathBuf = common.unwrap_or_default().iter().collect();
    if path.as_os_str().is_empty() { PathBuf::from(".") } else { path }
}

/// A problem for every (method, task) whose seeds were trained with different
/// configurations ([`consistency::differences`]).
fn check_cells_alike(
    by_key: &BTreeMap<(String, TaskId, u64), RunRecord>,
    problems: &mut Vec<Problem>,
) {
    let mut cells: BTreeMap<(&str, &TaskId), Vec<&RunRecord>> = BTreeMap::new();
    for ((algo, task, _), run) in by_key {
        cells.entry((algo.as_str(), task)).or_default().push(run);
    }
    for ((algo, task), runs) in cells {
        let diffs = consistency::differences(&runs);
        if !diffs.is_empty() {
            problems.push(Problem {
                path: common_location(runs.iter().map(|r| r.dir.as_path()), 1),
                message: consistency::message(&display_algo(algo), &task.env, &diffs),
            });
        }
    }
}

/// A problem for every task whose methods ran under different protocols (budget,
/// evaluation, task parameters: [`protocol::differences`]).
fn check_tasks_alike(
    by_key: &BTreeMap<(String, TaskId, u64), RunRecord>,
    problems: &mut Vec<Problem>,
) {
    let mut tasks: BTreeMap<&TaskId, BTreeMap<String, Vec<&RunRecord>>> = BTreeMap::new();
    for ((algo, task, _), run) in by_key {
        tasks.entry(task).or_default().entry(algo.clone()).or_default().push(run);
    }
    for (task, methods) in tasks {
        let mut diffs = protocol::differences(&methods);
        diffs.extend(protocol::env_versions(&methods));
        if !diffs.is_empty() {
            let dirs = methods.values().flatten().map(|r| r.dir.as_path());
            problems.push(Problem {
                path: common_location(dirs, 2),
                message: protocol::message(&task.env, &diffs),
            });
        }
    }
}

impl Report {
    /// Compute the report from loaded runs (`problems` found while loading are kept). With
    /// `--seeds` (`opts.expected_seeds`), a run of another seed enters nothing and is noted.
    pub fn from_runs(
        mut runs: Vec<RunRecord>,
        problems: Vec<Problem>,
        opts: &ReportOptions,
    ) -> Self {
        // With `--seeds`, a run of another seed enters nothing (table, aggregates, curves,
        // marl_eval.json) and is named. `build_report` leaves such runs out as it loads them.
        let mut notes = Vec::new();
        runs.retain(|r| match outside_seeds(r, opts) {
            Some(note) => {
                notes.push(note);
                false
            }
            None => true,
        });
        Self::from_parts(runs, problems, notes, opts)
    }

    /// [`Report::from_runs`] of runs inside `--seeds`, with the notes found while loading.
    fn from_parts(
        runs: Vec<RunRecord>,
        mut problems: Vec<Problem>,
        mut notes: Vec<Problem>,
        opts: &ReportOptions,
    ) -> Self {
        let task_of = |r: &RunRecord| TaskId {
            family: r.manifest.env_family.clone(),
            env: r.manifest.env.clone(),
        };
        let mut tasks: Vec<TaskId> =
            runs.iter().map(task_of).collect::<BTreeSet<_>>().into_iter().collect();
        tasks.sort_by(task_order);
        let mut algos: Vec<String> = runs
            .iter()
            .map(|r| r.manifest.algo.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        algos.sort_by_key(|a| (rank(&ALGO_ORDER, &paper::normalise_method(a)), a.clone()));

        let mut expected_seeds = BTreeMap::new();
        for t in &tasks {
            let seeds: Vec<u64> = match &opts.expected_seeds {
                Some(s) => s.clone(),
                None => runs
                    .iter()
                    .filter(|r| task_of(r) == *t)
                    .map(|r| r.manifest.seed)
                    .collect::<BTreeSet<_>>()
                    .into_iter()
                    .collect(),
            };
            expected_seeds.insert(t.clone(), seeds);
        }

        let mut cells = BTreeMap::new();
        for a in &algos {
            for t in &tasks {
                let mut seeds = Vec::new();
                let mut scores = Vec::new();
                for r in runs.iter().filter(|r| r.manifest.algo == *a && task_of(r) == *t) {
                    let eval = match opts.score {
                        ScoreSource::Final => r.final_eval.as_ref(),
                        ScoreSource::Absolute => r.absolute_eval.as_ref(),
                    };
                    let Some(e) = eval else {
                        if opts.score == ScoreSource::Absolute {
                            problems.push(Problem {
                                path: r.dir.join("eval/absolute.json"),
                                message: "missing (needed for --score absolute)".into(),
                            });
                        }
                        continue;
                    };
                    if !e.greedy {
                        // Kept in the table, but named: a sampled score is not comparable
                        // with the protocol's greedy ones.
                        problems.push(Problem {
                            path: r.dir.join("eval"),
                            message: "scored by a sampled evaluation (eval.greedy = false), \
                                      not the protocol's greedy one"
                                .into(),
                        });
                    }
                    match t.kind().of_eval(e) {
                        Some(v) if v.is_finite() => {
                            seeds.push(r.manifest.seed);
                            scores.push(v);
                        }
                        _ => problems.push(Problem {
                            path: r.dir.join("eval"),
                            message: format!("evaluation has no finite {}", t.kind().name()),
                        }),
                    }
                }
                let have: BTreeSet<u64> = seeds.iter().copied().collect();
                let missing: Vec<u64> =
                    expected_seeds[t].iter().copied().filter(|s| !have.contains(s)).collect();
                cells.insert((a.clone(), t.clone()), Cell { seeds, scores, missing });
            }
        }
        // Unfinished and failed runs are problems already; a completed one that marl-eval
        // cannot take lacks its absolute metric.
        for r in runs.iter().filter(|r| r.manifest.status == RunStatus::Completed) {
            let path = r.dir.join("eval/absolute.json");
            // An unreadable file is named as such already; the line says what it costs.
            let unreadable = problems.iter().position(|p| p.path == path);
            match (marl_eval::exported(r), unreadable) {
                (true, _) => {}
                (false, Some(i)) => {
                    problems[i].message.push_str("; the run is left out of marl_eval.json");
                }
                (false, None) => problems.push(Problem {
                    path,
                    message: "missing: the run is left out of marl_eval.json".into(),
                }),
            }
        }
        for (family, why) in marl_eval::incompatible(&runs) {
            let dirs = runs.iter().filter(|r| r.manifest.env_family == family);
            problems.push(Problem {
                path: common_location(dirs.map(|r| r.dir.as_path()), 2),
                message: format!("family `{family}` is left out of marl_eval.json: {why}"),
            });
        }
        problems.sort();
        problems.dedup();
        notes.sort();
        notes.dedup();
        let mut report = Self {
            tasks,
            algos,
            cells,
            expected_seeds,
            aggregates: Vec::new(),
            improvement: Vec::new(),
            problems,
            notes,
            runs,
            paper: opts.paper.then(PaperTable::load),
            score: opts.score,
        };
        report.compute_aggregates(opts);
        report
    }

    /// Per-task normalised scores `[algo][task] → runs`: win rates as they are (already in
    /// `[0, 1]`); other metrics min–max normalised per task over every run of every
    /// algorithm in the report, `(x − min) / (max − min)` (0.5 when all are equal).
    pub fn normalised(&self) -> BTreeMap<String, Vec<Vec<f64>>> {
        let mut out: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
        for t in &self.tasks {
            let all: Vec<f64> = self
                .algos
                .iter()
                .flat_map(|a| self.cells[&(a.clone(), t.clone())].scores.clone())
                .collect();
            let (lo, hi) = all
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
            for a in &self.algos {
                let s = &self.cells[&(a.clone(), t.clone())].scores;
                let norm: Vec<f64> = match t.kind() {
                    MetricKind::WinRate => s.clone(),
                    MetricKind::MeanStepReward if hi > lo => {
                        s.iter().map(|v| (v - lo) / (hi - lo)).collect()
                    }
                    MetricKind::MeanStepReward => s.iter().map(|_| 0.5).collect(),
                };
                out.entry(a.clone()).or_default().push(norm);
            }
        }
        out
    }

    fn compute_aggregates(&mut self, opts: &ReportOptions) {
        let norm = self.normalised();
        for a in &self.algos {
            let scores = &norm[a];
            let tasks = scores.iter().filter(|s| !s.is_empty()).count();
            let runs = scores.iter().map(Vec::len).sum();
            if runs == 0 {
                continue;
            }
            use stats::Aggregate::{Iqm, Mean, Median, OptimalityGap};
            let iv = stats::stratified_bootstrap_all(
                scores,
                &[Iqm, Median, Mean, OptimalityGap(1.0)],
                opts.bootstrap,
            );
            self.aggregates.push(Aggregate {
                algo: a.clone(),
                tasks,
                runs,
                iqm: iv[0],
                median: iv[1],
                mean: iv[2],
                optimality_gap: iv[3],
            });
            if tasks < self.tasks.len() {
                let lacking: Vec<&str> = self
                    .tasks
                    .iter()
                    .zip(scores)
                    .filter(|(_, s)| s.is_empty())
                    .map(|(t, _)| t.env.as_str())
                    .collect();
                self.problems.push(Problem {
                    path: PathBuf::from(a),
                    message: format!(
                        "no scores on {}: its aggregates cover {tasks} of {} tasks and are not comparable",
                        lacking.join(", "),
                        self.tasks.len()
                    ),
                });
            }
        }
        let poi_cfg = Bootstrap { reps: opts.poi_reps, seed: opts.bootstrap.seed };
        for x in &self.algos {
            for y in &self.algos {
                if x == y {
                    continue;
                }
                let iv = stats::probability_of_improvement(&norm[x], &norm[y], poi_cfg);
                if !iv.point.is_nan() {
                    self.improvement.push((x.clone(), y.clone(), iv));
                }
            }
        }
    }

    /// The cell of (`algo`, `task`).
    pub fn cell(&self, algo: &str, task: &TaskId) -> &Cell {
        &self.cells[&(algo.to_string(), task.clone())]
    }

    /// Per task, every method whose mean is the highest (several on a tie).
    fn best_per_task(&self) -> BTreeMap<TaskId, BTreeSet<String>> {
        let mut best = BTreeMap::new();
        for t in &self.tasks {
            let means: Vec<(f64, &String)> = self
                .algos
                .iter()
                .filter_map(|a| {
                    let c = self.cell(a, t);
                    (!c.scores.is_empty()).then(|| (stats::mean(&c.scores), a))
                })
                .collect();
            // A method alone in its column is not "best" of anything.
            if means.len() < 2 {
                continue;
            }
            let top = means.iter().map(|&(m, _)| m).fold(f64::NEG_INFINITY, f64::max);
            let tied: BTreeSet<String> =
                means.into_iter().filter(|&(m, _)| m == top).map(|(_, a)| a.clone()).collect();
            if !tied.is_empty() {
                best.insert(t.clone(), tied);
            }
        }
        best
    }

    fn task_header(t: &TaskId) -> String {
        match t.kind() {
            MetricKind::WinRate => format!("{} (%)", t.env),
            MetricKind::MeanStepReward => t.env.clone(),
        }
    }

    /// The decimals of task `t`'s column: two, or more where its largest |mean| (display
    /// scale) is below 0.1, so that the column's values show their leading digits
    /// ([`text::column_decimals`]).
    fn decimals(&self, t: &TaskId) -> usize {
        let k = t.kind().display_scale();
        text::column_decimals(self.algos.iter().filter_map(|a| {
            let c = self.cell(a, t);
            (!c.scores.is_empty()).then(|| c.summary().mean * k)
        }))
    }

    fn cell_text(&self, a: &str, t: &TaskId) -> (String, bool) {
        let c = self.cell(a, t);
        if c.scores.is_empty() {
            return ("—".into(), false);
        }
        let s = c.summary();
        let k = t.kind().display_scale();
        let d = self.decimals(t);
        // One seed has no spread: its score stands alone rather than as `± 0.00`.
        let mut text = if s.n == 1 {
            text::fixed(s.mean * k, d)
        } else {
            format!("{} ± {}", text::fixed(s.mean * k, d), text::fixed(s.std * k, d))
        };
        let expected = self.expected_seeds[t].len();
        if !c.missing.is_empty() {
            text.push_str(&format!(" ({}/{})", expected - c.missing.len(), expected));
        }
        (text, !c.missing.is_empty())
    }

    /// How many seeds the table's cells are over: `4 seeds` when every task has the same
    /// seed set size, else per task (`seeds (cn: 4, pp: 3)`).
    fn seeds_phrase(&self) -> String {
        let counts: Vec<(&str, usize)> =
            self.tasks.iter().map(|t| (t.env.as_str(), self.expected_seeds[t].len())).collect();
        let plural = |n: usize| if n == 1 { "seed" } else { "seeds" };
        match counts.first() {
            None => "seeds".into(),
            Some(&(_, n)) if counts.iter().all(|&(_, m)| m == n) => format!("{n} {}", plural(n)),
            Some(_) => {
                let each: Vec<String> = counts.iter().map(|(t, n)| format!("{t}: {n}")).collect();
                format!("seeds ({})", each.join(", "))
            }
        }
    }

    fn paper_tasks(&self) -> Vec<String> {
        match &self.paper {
            None => Vec::new(),
            Some(_) if !self.tasks.is_empty() => self.tasks.iter().map(|t| t.env.clone()).collect(),
            Some(p) => p.tasks.clone(),
        }
    }

    /// Table 1 as Markdown: methods × tasks, mean ± std over seeds, best in bold.
    pub fn table_markdown(&self) -> String {
        let mut s = String::new();
        let best = self.best_per_task();
        let task_names: Vec<String> = if self.tasks.is_empty() {
            self.paper_tasks()
        } else {
            self.tasks.iter().map(Self::task_header).collect()
        };
        let _ = writeln!(s, "| Method | {} |", task_names.join(" | "));
        let _ = writeln!(s, "|---|{}", "---|".repeat(task_names.len()));
        for a in &self.algos {
            let cells: Vec<String> = self
                .tasks
                .iter()
                .map(|t| {
                    let (text, _) = self.cell_text(a, t);
                    let bold = best.get(t).is_some_and(|b| b.contains(a));
                    if bold { format!("**{text}**") } else { text }
                })
                .collect();
            let _ = writeln!(s, "| {} | {} |", display_algo(a), cells.join(" | "));
        }
        if let Some(p) = &self.paper {
            let tasks = self.paper_tasks();
            for (m, _) in &p.rows {
                let cells: Vec<String> = tasks
                    .iter()
                    .map(|t| {
                        p.value(m, t)
                            .map_or_else(|| "—".into(), |v| format!("{:.2} ({:.2})", v.mean, v.std))
                    })
                    .collect();
                let _ = writeln!(s, "| {m} (paper) | {} |", cells.join(" | "));
            }
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "Mean ± standard deviation over {} of the {} evaluation; particle tasks: mean step reward, \
             combat tasks: win rate in %. Bold: best mean of our methods per task (of two or more with a score). A score without `±` comes from a \
             single seed. `(n/N)`: only n of the task's N seeds have a score (see Missing data).",
            self.seeds_phrase(),
            match self.score {
                ScoreSource::Final => "final (`eval/final.json`)",
                ScoreSource::Absolute => "absolute-metric (`eval/absolute.json`)",
            }
        );
        if let Some(p) = &self.paper {
            let _ = writeln!(
                s,
                "Rows marked (paper) are the published values of {}: mean (std) over {} seeds after the paper's own \
                 training budget, not our runs; compare them with ours only at a like budget (ours: the Protocol table).",
                p.source, p.seeds
            );
            for t in &self.tasks {
                let runs: Vec<&RunRecord> = self.runs.iter().filter(|r| t.holds(r)).collect();
                let set = protocol::task_changes(&runs);
                let published = p.rows.iter().any(|(m, _)| p.value(m, &t.env).is_some());
                if !set.is_empty() && published {
                    let _ = writeln!(
                        s,
                        "Our {} runs set `{}`, which the task of the (paper) rows does not: \
                         those rows are of another task.",
                        t.env,
                        set.join("`, `")
                    );
                }
            }
        }
        s
    }

    /// Table 1 as CSV, one line per (method, task): `method,task,family,metric,n,expected,
    /// mean,std,ci95,missing_seeds,source` (win rates in %; `source` is `ours` or `paper`;
    /// `std` and `ci95` are empty for a single seed, which has neither).
    pub fn table_csv(&self) -> String {
        let mut s = String::from(
            "method,task,family,metric,n,expected,mean,std,ci95,missing_seeds,source\n",
        );
        for a in &self.algos {
            for t in &self.tasks {
                let c = self.cell(a, t);
                let sm = c.summary();
                let k = t.kind().display_scale();
                let f = |v: f64| if v.is_finite() { format!("{}", v * k) } else { String::new() };
                let spread = |v: f64| if c.scores.len() > 1 { f(v) } else { String::new() };
                let missing: Vec<String> = c.missing.iter().map(u64::to_string).collect();
                let _ = writeln!(
                    s,
                    "{},{},{},{},{},{},{},{},{},{},ours",
                    csv_field(a),
                    csv_field(&t.env),
                    csv_field(&t.family),
                    t.kind().name(),
                    c.scores.len(),
                    self.expected_seeds[t].len(),
                    f(sm.mean),
                    spread(sm.std),
                    spread(sm.ci95),
                    missing.join(" ")
                );
            }
        }
        if let Some(p) = &self.paper {
            for (m, _) in &p.rows {
                for t in self.paper_tasks() {
                    if let Some(v) = p.value(m, &t) {
                        let kind = MetricKind::of("", &t);
                        let _ = writeln!(
                            s,
                            "{},{},,{},{},,{},{},,,paper",
                            // The method as the runs name it (`SR-MARL` → `srmarl`).
                            csv_field(&paper::normalise_method(m)),
                            csv_field(&t),
                            kind.name(),
                            p.seeds,
                            v.mean,
                            v.std
                        );
                    }
                }
            }
        }
        s
    }

    /// Table 1 as a LaTeX `tabular` (booktabs), best in bold.
    pub fn table_latex(&self) -> String {
        let best = self.best_per_task();
        let mut s = String::new();
        let _ = writeln!(
            s,
            "\\begin{{tabular}}{{l{}}}",
            "r".repeat(self.tasks.len().max(self.paper_tasks().len()))
        );
        s.push_str("\\toprule\n");
        let heads: Vec<String> = if self.tasks.is_empty() {
            self.paper_tasks().iter().map(|t| latex_escape(t)).collect()
        } else {
            self.tasks.iter().map(|t| latex_escape(&Self::task_header(t))).collect()
        };
        let _ = writeln!(s, "Method & {} \\\\", heads.join(" & "));
        s.push_str("\\midrule\n");
        for a in &self.algos {
            let cells: Vec<String> = self
                .tasks
                .iter()
                .map(|t| {
                    let (text, _) = self.cell_text(a, t);
                    let text = latex_escape(&text).replace('±', "$\\pm$").replace('—', "--");
                    let text = latex_minus(&text);
                    let bold = best.get(t).is_some_and(|b| b.contains(a));
                    if bold { format!("\\textbf{{{text}}}") } else { text }
                })
                .collect();
            let _ = writeln!(s, "{} & {} \\\\", latex_escape(&display_algo(a)), cells.join(" & "));
        }
        if let Some(p) = &self.paper {
            s.push_str("\\midrule\n");
            for (m, _) in &p.rows {
                let cells: Vec<String> = self
                    .paper_tasks()
                    .iter()
                    .map(|t| {
                        p.value(m, t).map_or_else(
                            || "--".into(),
                            |v| latex_minus(&format!("{:.2} ({:.2})", v.mean, v.std)),
                        )
                    })
                    .collect();
                let _ = writeln!(s, "{} (paper) & {} \\\\", latex_escape(m), cells.join(" & "));
            }
        }
        s.push_str("\\bottomrule\n\\end{tabular}\n");
        s
    }

    /// Aggregates as Markdown.
    pub fn aggregates_markdown(&self) -> String {
        let mut s = String::new();
        let f = |iv: &Interval| format!("{:.3} [{:.3}, {:.3}]", iv.point, iv.lo, iv.hi);
        s.push_str("| Method | tasks | runs | IQM | median | mean | optimality gap |\n|---|---|---|---|---|---|---|\n");
        for g in &self.aggregates {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} |",
                display_algo(&g.algo),
                g.tasks,
                g.runs,
                f(&g.iqm),
                f(&g.median),
                f(&g.mean),
                f(&g.optimality_gap)
            );
        }
        s.push_str(
            "\nScores normalised per task (win rates as they are, in [0, 1]; mean step rewards min–max over all \
             runs of all methods in this report). Point estimate [95% stratified-bootstrap CI].\n",
        );
        if !self.improvement.is_empty() {
            s.push_str("\nProbability of improvement P(X > Y) [95% CI]:\n\n| X | Y | P(X > Y) |\n|---|---|---|\n");
            for (x, y, iv) in &self.improvement {
                let _ = writeln!(s, "| {} | {} | {} |", display_algo(x), display_algo(y), f(iv));
            }
        }
        s
    }

    /// Aggregates as CSV: `method,statistic,point,lo,hi,tasks,runs`.
    pub fn aggregates_csv(&self) -> String {
        let mut s = String::from("method,statistic,point,lo,hi,tasks,runs\n");
        for g in &self.aggregates {
            for (name, iv) in [
                ("iqm", g.iqm),
                ("median", g.median),
                ("mean", g.mean),
                ("optimality_gap", g.optimality_gap),
            ] {
                let _ = writeln!(
                    s,
                    "{},{name},{},{},{},{},{}",
                    csv_field(&g.algo),
                    iv.point,
                    iv.lo,
                    iv.hi,
                    g.tasks,
                    g.runs
                );
            }
        }
        for (x, y, iv) in &self.improvement {
            let statistic = csv_field(&format!("p_improvement_over_{y}")).into_owned();
            let (x, (lo, hi)) = (csv_field(x), (iv.lo, iv.hi));
            let _ = writeln!(s, "{x},{statistic},{},{lo},{hi},,", iv.point);
        }
        s
    }

    /// Missing data as Markdown (or a line saying nothing is missing).
    pub fn problems_markdown(&self) -> String {
        let mut s = String::new();
        let mut any = false;
        for a in &self.algos {
            for t in &self.tasks {
                let c = self.cell(a, t);
                let ran = self.runs.iter().any(|r| r.manifest.algo == *a && t.holds(r));
                if !c.missing.is_empty() && !ran {
                    any = true;
                    let _ = writeln!(
                        s,
                        "- {} on {}: no runs (0 of {} seeds)",
                        display_algo(a),
                        t.env,
                        self.expected_seeds[t].len()
                    );
                } else if !c.missing.is_empty() {
                    any = true;
                    let seeds: Vec<String> = c.missing.iter().map(u64::to_string).collect();
                    let _ = writeln!(
                        s,
                        "- {} on {}: no score for seed(s) {} ({} of {} seeds present)",
                        display_algo(a),
                        t.env,
                        seeds.join(", "),
                        c.scores.len(),
                        self.expected_seeds[t].len()
                    );
                }
            }
        }
        for p in &self.problems {
            any = true;
            let _ = writeln!(s, "- {}: {}", p.path.display(), p.message);
        }
        if !any {
            s.push_str("Nothing missing: every cell has every seed and every run completed.\n");
        }
        if !self.notes.is_empty() {
            s.push_str("\nNotes (they miss nothing, and `--strict` does not fail on them):\n\n");
            for n in &self.notes {
                let _ = writeln!(s, "- {}: {}", n.path.display(), n.message);
            }
        }
        s
    }

    /// Whether nothing is missing or wrong: no problem and no cell without a seed of its
    /// task's seed set (notes do not count). `grdc report --strict` fails otherwise.
    pub fn is_complete(&self) -> bool {
        self.problems.is_empty() && self.cells.values().all(|c| c.missing.is_empty())
    }

    /// Learning curves of `task`: per algorithm, mean and 95% Student-t CI over seeds of the
    /// task's `eval/*` metric, at the env steps every contributing seed evaluated (an
    /// algorithm whose seeds share no such step has no curve); the band is cut to the range
    /// the metric can take ([`MetricKind::display_bounds`]). The contributing seeds are
    /// exactly those of the method's table cell ([`Cell::seeds`]), so figure and table
    /// agree: an unfinished run without a score is in neither.
    pub fn curves(&self, task: &TaskId) -> Vec<Curve> {
        self.curves_and_gaps(task).0
    }

    /// The evaluation metric of each run of `algo` on `task` whose seed is in the table's
    /// cell: seed → env step → value (display scale; only finite values).
    fn curve_points(&self, algo: &str, task: &TaskId) -> Vec<(u64, BTreeMap<u64, f64>)> {
        let key = task.kind().eval_key();
        let k = task.kind().display_scale();
        let cell = self.cell(algo, task);
        self.runs
            .iter()
            .filter(|r| {
                r.manifest.algo == algo
                    && r.manifest.env == task.env
                    && r.manifest.env_family == task.family
                    && cell.seeds.contains(&r.manifest.seed)
            })
            .map(|r| {
                let points = r
                    .rows
                    .iter()
                    .filter_map(|row| {
                        row.get(key).filter(|v| v.is_finite()).map(|v| (row.env_step, v * k))
                    })
                    .collect();
                (r.manifest.seed, points)
            })
            .collect()
    }

    /// The curves of `task` ([`Report::curves`]) and, per method, what its curve leaves
    /// out, as sentences: the steps some of its seeds lack (with those seeds), or why it
    /// has no curve at all.
    fn curves_and_gaps(&self, task: &TaskId) -> (Vec<Curve>, Vec<String>) {
        let (floor, ceiling) = task.kind().display_bounds().unwrap_or((f64::MIN, f64::MAX));
        let styles = plot::assign_styles(&self.algos);
        let (mut out, mut gaps) = (Vec::new(), Vec::new());
        for (a, &style) in self.algos.iter().zip(&styles) {
            let per_seed = self.curve_points(a, task);
            if per_seed.is_empty() {
                continue;
            }
            let name = display_algo(a);
            let all_steps: BTreeSet<u64> =
                per_seed.iter().flat_map(|(_, m)| m.keys().copied()).collect();
            let (common, partial): (Vec<u64>, Vec<u64>) = all_steps
                .into_iter()
                .partition(|s| per_seed.iter().all(|(_, m)| m.contains_key(s)));
            if common.is_empty() {
                let none: Vec<u64> =
                    per_seed.iter().filter(|(_, m)| m.is_empty()).map(|(s, _)| *s).collect();
                gaps.push(if none.is_empty() {
                    format!("{name}: no curve: its seeds share no evaluation step")
                } else {
                    format!("{name}: no curve: {} has no evaluation", text::seed_list(&none))
                });
                continue;
            }
            gaps.extend(partial_steps(&name, &per_seed, &partial));
            let mut c = Curve {
                algo: a.clone(),
                steps: vec![],
                mean: vec![],
                lo: vec![],
                hi: vec![],
                seeds: per_seed.len(),
                style,
            };
            for s in common {
                let v: Vec<f64> = per_seed.iter().map(|(_, m)| m[&s]).collect();
                let (m, h) = (stats::mean(&v), stats::ci95_half_width(&v));
                c.steps.push(s);
                c.mean.push(m);
                c.lo.push((m - h).max(floor));
                c.hi.push((m + h).min(ceiling));
            }
            out.push(c);
        }
        (out, gaps)
    }

    /// The *Learning curves* section: each task's figure and what its lines and bands are;
    /// with `plots` false (`--no-plots`) it says that none were drawn. A task without an
    /// evaluation to plot gets no figure and is named as such.
    fn curves_markdown(&self, plots: bool) -> String {
        let mut s = String::from("\n## Learning curves\n\n");
        if !plots {
            s.push_str("Not drawn (`--no-plots`).\n");
            return s;
        }
        for t in &self.tasks {
            let stem = t.env.replace('/', "-");
            let (curves, gaps) = self.curves_and_gaps(t);
            if curves.is_empty() {
                let _ = writeln!(s, "- {}: no figure (no evaluation to plot)", t.env);
            } else {
                let _ = writeln!(s, "- {}: `curves/{stem}.svg`, `curves/{stem}.png`", t.env);
                if curves.iter().all(|c| c.steps.len() == 1) {
                    let _ = writeln!(
                        s,
                        "  - one evaluation step only (e.g. an `eval.interval` not shorter than the \
                         budget): points, not curves"
                    );
                }
            }
            for gap in gaps {
                let _ = writeln!(s, "  - {gap}");
            }
        }
        s.push_str(
            "\nx: env steps; y: the task's evaluation metric (`eval/*` of `metrics.jsonl`). Line: mean over \
             the seeds of the method's table cell (the runs with a score) at every env step that all of them \
             evaluated, a mark at each; band: 95% Student-t CI of that mean (none for one seed or one step; win \
             rates cut to [0, 100] %). \
             A method has the same colour and line pattern in every figure and every report.\n",
        );
        s
    }

    /// The whole report as one Markdown document, naming the figures of every task.
    pub fn to_markdown(&self) -> String {
        self.markdown(true)
    }

    /// The whole report as one Markdown document; `plots` says whether the figures were
    /// drawn (the *Learning curves* section names them only then).
    pub fn markdown(&self, plots: bool) -> String {
        let mut s = String::from("# grdc report\n\n## Table 1\n\n");
        s.push_str(&self.table_markdown());
        s.push_str("\n## Aggregate scores\n\n");
        if self.aggregates.is_empty() {
            s.push_str("No scores to aggregate.\n");
        } else {
            s.push_str(&self.aggregates_markdown());
        }
        s.push_str(&self.curves_markdown(plots));
        s.push_str("\n## Protocol\n\n");
        s.push_str(&protocol::markdown(self));
        s.push_str("\n## Missing data\n\n");
        s.push_str(&self.problems_markdown());
        s
    }

    /// Write every output into `out`: `report.md`, `table.md`, `table.csv`, `table.tex`,
    /// `aggregates.csv`, `marl_eval.json` and, if `plots`, `curves/<task>.svg|png`.
    /// Returns the files written.
    pub fn write_all(&self, out: &Path, plots: bool) -> Result<Vec<PathBuf>, ReportError> {
        std::fs::create_dir_all(out)
            .map_err(|source| ReportError::Io { path: out.to_path_buf(), source })?;
        for dir in [out.to_path_buf(), out.join("curves")] {
            crate::atomic::remove_dead_temp_files(&dir)?;
        }
        let mut written = Vec::new();
        let mut put = |name: &str, text: String| -> Result<(), ReportError> {
            let p = out.join(name);
            atomic_write(&p, text.as_bytes())?;
            written.push(p);
            Ok(())
        };
        put("report.md", self.markdown(plots))?;
        put("table.md", self.table_markdown())?;
        put("table.csv", self.table_csv())?;
        put("table.tex", self.table_latex())?;
        put("aggregates.csv", self.aggregates_csv())?;
        let json =
            serde_json::to_string_pretty(&marl_eval::export(self)).unwrap_or_else(|_| "{}".into());
        put("marl_eval.json", json + "\n")?;
        if plots {
            let dir = out.join("curves");
            std::fs::create_dir_all(&dir)
                .map_err(|source| ReportError::Io { path: dir.clone(), source })?;
            for t in &self.tasks {
                let curves = self.curves(t);
                if curves.is_empty() {
                    continue;
                }
                let stem = t.env.replace('/', "-");
                let title = format!("{} ({})", t.env, t.family);
                let svg = dir.join(format!("{stem}.svg"));
                let y = plot::YAxis { label: t.kind().label(), bounds: t.kind().display_bounds() };
                plot::write_svg(&svg, &title, y, &curves)?;
                written.push(svg);
                let png = dir.join(format!("{stem}.png"));
                plot::write_png(&png, &title, y, &curves)?;
                written.push(png);
            }
        }
        Ok(written)
    }
}

/// The sentences of the steps of one method's curve that only some of its seeds evaluated
/// (left out of the curve): one per set of seeds lacking them, `MAPPO: step 2000 left out
/// (no usable evaluation of seed 1 there)`.
fn partial_steps(name: &str, per_seed: &[(u64, BTreeMap<u64, f64>)], steps: &[u64]) -> Vec<String> {
    // Seeds lacking a step → those steps.
    let mut by_lacking: BTreeMap<Vec<u64>, Vec<u64>> = BTreeMap::new();
    for &step in steps {
        let lacking: Vec<u64> =
            per_seed.iter().filter(|(_, m)| !m.contains_key(&step)).map(|(s, _)| *s).collect();
        by_lacking.entry(lacking).or_default().push(step);
    }
    by_lacking
        .into_iter()
        .map(|(lacking, steps)| {
            let word = if steps.len() == 1 { "step" } else { "steps" };
            let list: Vec<String> = steps.iter().map(u64::to_string).collect();
            format!(
                "{name}: {word} {} left out (no usable evaluation of {} there)",
                list.join(", "),
                text::seed_list(&lacking)
            )
        })
        .collect()
}

/// Typeset the sign of every negative number of `s` as a math minus: a `-` before a digit
/// becomes `$-$` (`-2.29` → `$-$2.29`; the digits stay in the text font of the other
/// cells); other hyphens stay.
pub fn latex_minus(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '-' && chars.peek().is_some_and(char::is_ascii_digit) {
            out.push_str("$-$");
        } else {
            out.push(c);
        }
    }
    out
}

/// Escape LaTeX special characters (text mode): `_ % & # $ { }` get a backslash, and `\`,
/// `~` and `^` become `\textbackslash{}`, `\textasciitilde{}` and `\textasciicircum{}`.
pub fn latex_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\textbackslash{}"),
            '~' => out.push_str("\\textasciitilde{}"),
            '^' => out.push_str("\\textasciicircum{}"),
            '_' | '%' | '&' | '#' | '$' | '{' | '}' => {
                out.push('\\');
                out.push(c);
            }
            _ => out.push(c),
        }
    }
    out
}

/// A CSV field (RFC 4180): as it is, or in double quotes with its quotes doubled when it
/// holds a comma, a quote or a line break (a method may be named `m,x`).
fn csv_field(s: &str) -> std::borrow::Cow<'_, str> {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\"")).into()
    } else {
        s.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A problem of several runs names the directory they share, never an empty path.
    #[test]
    fn a_problem_of_several_runs_names_the_directory_they_share() {
        let at = |dirs: &[&str], levels| common_location(dirs.iter().map(Path::new), levels);
        assert_eq!(at(&["runs/cn_mappo/0", "runs/cn_mappo/1"], 1), Path::new("runs/cn_mappo"));
        assert_eq!(at(&["runs/cn_mappo/0"], 1), Path::new("runs/cn_mappo"));
        assert_eq!(at(&["runs/cn_mappo/0", "runs/cn_grdc/3"], 2), Path::new("runs"));
        assert_eq!(at(&["a/x/cn_mappo/0", "a/y/cn_mappo/0"], 1), Path::new("a"));
        assert_eq!(at(&["/r/cn_mappo/0", "/s/cn_mappo/1"], 1), Path::new("/"));
        // A run given by itself (`grdc report runs dup0`) and runs of several roots.
        assert_eq!(at(&["dup0"], 1), Path::new("."));
        assert_eq!(at(&["runs/cn_mappo/0", "dup0"], 1), Path::new("."));
        assert_eq!(at(&["a/cn/0", "b/cn/0"], 2), Path::new("."));
    }

    #[test]
    fn latex_escapes_every_special_character() {
        assert_eq!(latex_escape("grdc_no_comm"), "grdc\\_no\\_comm");
        assert_eq!(latex_escape("100% & #1 {$}"), "100\\% \\& \\#1 \\{\\$\\}");
        assert_eq!(
            latex_escape("a~b^c\\d"),
            "a\\textasciitilde{}b\\textasciicircum{}c\\textbackslash{}d"
        );
    }

    #[test]
    fn methods_print_and_sort_in_the_tables_order() {
        assert_eq!(display_algo("sr_marl"), "SR-MARL");
        assert_eq!(display_algo("tarmac"), "TarMAC");
        assert_eq!(display_algo("tarmac_gate"), "TarMAC+gate");
        assert_eq!(display_algo("commnet"), "CommNet");
        assert_eq!(display_algo("dgn"), "DGN");
        assert_eq!(display_algo("dgn_r"), "DGN+R");
        assert_eq!(display_algo("grdc_no_comm"), "GRDC w/o comm");
        assert_eq!(display_algo("grdc_no_pruning"), "GRDC w/o pruning");
        assert_eq!(display_algo("grdc_no_regularisers"), "GRDC w/o regularisers");
        assert_eq!(display_algo("onpolicy_mpe"), "MAPPO (on-policy MPE)");
        assert_eq!(display_algo("grdc_no_such_thing"), "grdc_no_such_thing");
        assert_eq!(display_algo("srmarl"), "SR-MARL");
        assert_eq!(display_algo("rode"), "RODE");
        assert_eq!(display_algo("ic3net"), "IC3Net");
        assert_eq!(display_algo("g2anet"), "G2ANet");
        assert_eq!(display_algo("roma"), "ROMA");
        let mut algos = [
            "mappo",
            "commnet",
            "ic3net",
            "dgn",
            "g2anet",
            "roma",
            "grdc",
            "srmarl",
            "tarmac",
            "tarmac_gate",
            "other",
        ];
        algos.sort_by_key(|a| rank(&ALGO_ORDER, &paper::normalise_method(a)));
        assert_eq!(
            algos,
            [
                "grdc",
                "srmarl",
                "roma",
                "g2anet",
                "dgn",
                "tarmac_gate",
                "tarmac",
                "ic3net",
                "commnet",
                "mappo",
                "other"
            ]
        );
    }
}
