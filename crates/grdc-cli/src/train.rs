//! `grdc train`: layered configuration → training run with progress, metrics, evaluation
//! and checkpoints.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use grdc_run::progress::ProgressMode;
use grdc_run::rundir::{RunDir, RunStatus, run_path};
use grdc_run::sweep::parse_seeds;
use grdc_run::train::{self, ConfigSources, TrainOptions};

/// Options of `grdc train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Experiment file (TOML) layered over the env and algorithm presets.
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Algorithm preset (`configs/algo/NAME.toml`): mappo, onpolicy_mpe, onpolicy_smac, jaxmarl_mpe.
    #[arg(long, value_name = "NAME")]
    pub algo: Option<String>,
    /// Environment (and its preset `configs/env/NAME.toml` when there is one); default pp.
    #[arg(long, value_name = "NAME")]
    pub env: Option<String>,
    /// Training budget in env steps (`total_steps`).
    #[arg(long, value_name = "N")]
    pub steps: Option<u64>,
    /// Override one configuration key, e.g. `--set ppo.lr=3e-4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Master seed.
    #[arg(long, conflicts_with = "seeds")]
    pub seed: Option<u64>,
    /// Several seeds, e.g. `0..4` (inclusive: five seeds) or `0,2,5`: each runs as its own
    /// process in its own run directory, at most `--jobs` at a time.
    #[arg(long, value_name = "SPEC", conflicts_with = "resume")]
    pub seeds: Option<String>,
    /// Parallel processes for `--seeds` (default: the number of cores).
    #[arg(long, value_name = "N", requires = "seeds")]
    pub jobs: Option<usize>,
    /// Continue the run if its directory already holds one (a completed run is left as it
    /// is), else start it: what scheduler jobs use so that preemption is harmless.
    #[arg(long, conflicts_with = "resume")]
    pub resume_if_exists: bool,
    /// Output root; the run goes to OUT/<experiment>/<seed>/.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    pub out: PathBuf,
    /// Continue the run in DIR from its newest checkpoint (its config.toml is used).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "algo", "env", "set", "seed"])]
    pub resume: Option<PathBuf>,
    /// Stop with a checkpoint once this many env steps are reached (resume later).
    #[arg(long, value_name = "N")]
    pub stop_at: Option<u64>,
    /// Print plain progress lines instead of a bar.
    #[arg(long)]
    pub plain: bool,
    /// No progress output.
    #[arg(long, short = 'q')]
    pub quiet: bool,
}

/// `configs/` of the working directory, if present (user presets shadow embedded ones).
pub fn presets_dir() -> Option<PathBuf> {
    let p = PathBuf::from("configs");
    p.is_dir().then_some(p)
}

/// Run `grdc train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    if let Some(spec) = &args.seeds {
        return run_seeds(spec, args.jobs);
    }
    let (mut cfg, mut text) = match &args.resume {
        Some(dir) => {
            train::resume_config(dir).with_context(|| format!("cannot resume {}", dir.display()))?
        }
        None => train::config::load(&ConfigSources {
            env: args.env.clone(),
            algo: args.algo.clone(),
            file: args.config.clone(),
            sets: args.set.clone(),
            seed: args.seed,
            steps: args.steps,
            presets_dir: presets_dir(),
        })?,
    };
    if args.resume.is_some()
        && let Some(steps) = args.steps
    {
        cfg.total_steps = steps;
    }
    let progress = if args.quiet {
        ProgressMode::Quiet
    } else if args.plain {
        ProgressMode::Plain
    } else {
        ProgressMode::Auto
    };
    let mut resume = args.resume.clone();
    if args.resume_if_exists {
        let dir = run_path(&args.out, &cfg.experiment_name(), cfg.seed);
        if dir.join("run.json").is_file() {
            let existing = RunDir::load(&dir)
                .with_context(|| format!("cannot read the existing run {}", dir.display()))?;
            if existing.manifest().status == RunStatus::Completed {
                if !args.quiet {
                    println!("{}: already completed; nothing to do", dir.display());
                }
                return Ok(());
            }
            let (resumed, resumed_text) = train::resume_config(&dir)
                .with_context(|| format!("cannot resume {}", dir.display()))?;
            if resumed != cfg {
                anyhow::bail!(
                    "{}: the existing run was configured differently than this command; \
                     resume it with `grdc train --resume {}` or choose another --out",
                    dir.display(),
                    dir.display()
                );
            }
            (cfg, text) = (resumed, resumed_text);
            resume = Some(dir);
        }
    }
    let opts = TrainOptions {
        out_root: args.out.clone(),
        resume: resume.clone(),
        stop_at: args.stop_at,
        progress,
    };
    if !args.quiet {
        println!(
            "grdc train: algo {} on {} for {} env steps (seed {}, {} envs x {} steps per iteration)",
            cfg.algo, cfg.env, cfg.total_steps, cfg.seed, cfg.ppo.num_envs, cfg.ppo.rollout_len
        );
    }
    let out = train::train(&cfg, &text, &opts)?;
    if !args.quiet {
        println!("run directory: {}", out.run_dir.display());
        println!("env steps: {} ({:.0} env-steps/s)", out.env_step, out.sps);
        if let Some(ev) = &out.final_eval {
            println!(
                "final greedy evaluation ({} episodes): mean step reward {:.4} ± {:.4}, return {:.3} ± {:.3}{}",
                ev.episodes,
                ev.mean_step_reward.mean,
                ev.mean_step_reward.ci95,
                ev.episode_return.mean,
                ev.episode_return.ci95,
                ev.win_rate
                    .as_ref()
                    .map(|w| format!(", win rate {:.3} ± {:.3}", w.mean, w.ci95))
                    .unwrap_or_default()
            );
        }
        if !out.completed {
            println!(
                "stopped before the budget; continue with: grdc train --resume {}",
                out.run_dir.display()
            );
        }
    }
    Ok(())
}

/// `--seeds`: run this same command once per seed as child processes (`--seed S`, quiet,
/// one worker thread each), at most `jobs` at a time, and report every seed that failed.
fn run_seeds(spec: &str, jobs: Option<usize>) -> Result<()> {
    let seeds = parse_seeds(spec).context("--seeds")?;
    let jobs =
        jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let exe = std::env::current_exe().context("cannot find the grdc executable")?;
    let base = child_args(std::env::args().skip(1));
    println!("grdc train: {} seeds ({spec}), {jobs} at a time", seeds.len());
    let mut pending = seeds.iter().copied();
    let mut running: Vec<(u64, std::process::Child)> = Vec::new();
    let mut failed = Vec::new();
    loop {
        while running.len() < jobs {
            let Some(seed) = pending.next() else { break };
            let child = std::process::Command::new(&exe)
                .args(&base)
                .args(["--seed", &seed.to_string(), "-q", "--set", "threads=1"])
                .spawn()
                .with_context(|| format!("cannot start the run of seed {seed}"))?;
            running.push((seed, child));
        }
        if running.is_empty() {
            break;
        }
        let (seed, mut child) = running.remove(0);
        let status = child.wait().with_context(|| format!("seed {seed}"))?;
        println!("seed {seed}: {}", if status.success() { "done" } else { "FAILED" });
        if !status.success() {
            failed.push(seed);
        }
    }
    if failed.is_empty() {
        Ok(())
    } else {
        anyhow::bail!("{} of {} seeds failed: {failed:?}", failed.len(), seeds.len())
    }
}

/// The arguments after `train` without `--seeds`/`--jobs` (and their values) and without
/// `-q` (every child is quiet).
fn child_args(args: impl Iterator<Item = String>) -> Vec<String> {
    let mut out = Vec::new();
    let mut skip_value = false;
    for a in args {
        if skip_value {
            skip_value = false;
        } else if a == "--seeds" || a == "--jobs" {
            skip_value = true;
        } else if !(a.starts_with("--seeds=")
            || a.starts_with("--jobs=")
            || a == "-q"
            || a == "--quiet")
        {
            out.push(a);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::child_args;

    #[test]
    fn child_args_drop_the_seed_spec_and_job_count() {
        let args = ["train", "--seeds", "0..4", "-q", "--env", "cn", "--jobs=2", "--steps", "80"];
        assert_eq!(
            child_args(args.iter().map(|s| s.to_string())),
            ["train", "--env", "cn", "--steps", "80"]
        );
    }
}
