//! Synthetic run trees written through the public API.

use std::path::{Path, PathBuf};

use grdc_run::evalfile::{Episode, EvalFile, EvalKind};
use grdc_run::metrics::{MetricsLogger, Row, keys};
use grdc_run::rundir::{OpenMode, RunDir, RunManifest, run_path};

/// One synthetic run of `algo` on `env` with `seed`; its curve rises towards `level`.
pub struct Spec<'a> {
    pub algo: &'a str,
    pub env: &'a str,
    pub family: &'a str,
    pub seed: u64,
    pub level: f64,
    pub evals: u64,
    pub write_final: bool,
    pub write_absolute: bool,
    pub complete: bool,
}

impl<'a> Spec<'a> {
    /// A completed run with its final and absolute evaluations.
    pub fn completed(
        algo: &'a str,
        env: &'a str,
        family: &'a str,
        seed: u64,
        level: f64,
        evals: u64,
    ) -> Self {
        Self {
            algo,
            env,
            family,
            seed,
            level,
            evals,
            write_final: true,
            write_absolute: true,
            complete: true,
        }
    }
}

fn episodes(family: &str, level: f64, n: usize, seed: u64) -> Vec<Episode> {
    (0..n)
        .map(|i| {
            let jitter = ((i as u64 * 7 + seed * 13) % 10) as f64 / 10.0 - 0.45;
            if family == "smac" {
                Episode {
                    episode_return: 10.0 + jitter,
                    length: 60,
                    won: Some((i as f64) < level * n as f64),
                }
            } else {
                Episode { episode_return: 25.0 * (level + 0.1 * jitter), length: 25, won: None }
            }
        })
        .collect()
}

/// Write the run; returns its directory.
pub fn write_run(root: &Path, s: &Spec) -> PathBuf {
    let exp = format!("{}_{}", s.algo, s.env);
    let dir = run_path(root, &exp, s.seed);
    let total = s.evals * 1000;
    let manifest = RunManifest::new(&exp, s.algo, s.env, s.family, s.seed, total);
    let mut rd = RunDir::open(&dir, manifest, OpenMode::New).unwrap();
    rd.write_config("seed = 0\n").unwrap();
    let mut log = MetricsLogger::create(&rd.logger_paths(), &[], 0.0).unwrap();
    for k in 1..=s.evals {
        let step = k * 1000;
        let frac = k as f64 / s.evals as f64;
        let eps = episodes(s.family, s.level * frac, 8, s.seed + k);
        let e = EvalFile::from_episodes(EvalKind::Final, step, step, true, 0, &eps).unwrap();
        let mut row = e.metric_row();
        row.set(keys::ITERATION, k as f64);
        row.set(keys::SPS, 1000.0);
        log.log(&row, k as f64).unwrap();
        log.log(&Row::new(step).with(keys::LOSS_POLICY, -0.1), k as f64).unwrap();
    }
    log.sync().unwrap();
    let eps = episodes(s.family, s.level, 32, s.seed);
    if s.write_final {
        EvalFile::from_episodes(EvalKind::Final, total, total, true, 1, &eps)
            .unwrap()
            .write(&rd.eval_dir())
            .unwrap();
    }
    if s.write_absolute {
        let eps = episodes(s.family, s.level, 320, s.seed);
        EvalFile::from_episodes(EvalKind::Absolute, total, total / 2, true, 2, &eps)
            .unwrap()
            .write(&rd.eval_dir())
            .unwrap();
    }
    if s.complete {
        rd.mark_completed(total).unwrap();
    }
    dir
}

/// GRDC and MAPPO on `pp` and `protoss_5_vs_5`, seeds 0–2, with these defects: MAPPO seed 2
/// on pp has no final evaluation and is still `running`; GRDC seed 1 on protoss has a corrupt
/// metrics line.
pub fn table_tree(root: &Path) {
    for (algo, base) in [("grdc", 0.8), ("mappo", 0.5)] {
        for (env, family) in [("pp", "mpe"), ("protoss_5_vs_5", "smac")] {
            for seed in 0..3 {
                let broken = algo == "mappo" && env == "pp" && seed == 2;
                let level = if family == "smac" {
                    base - 0.05 * seed as f64
                } else {
                    -2.0 + base - 0.05 * seed as f64
                };
                let dir = write_run(
                    root,
                    &Spec {
                        algo,
                        env,
                        family,
                        seed,
                        level,
                        evals: 4,
                        write_final: !broken,
                        write_absolute: true,
                        complete: !broken,
                    },
                );
                if algo == "grdc" && family == "smac" && seed == 1 {
                    let p = dir.join("metrics.jsonl");
                    let mut text = std::fs::read_to_string(&p).unwrap();
                    text.insert_str(0, "{\"env_step\": oops}\n");
                    std::fs::write(&p, text).unwrap();
                }
            }
        }
    }
}
