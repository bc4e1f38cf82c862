//! `grdc train`: layered configuration → training run with progress, metrics, evaluation
//! and checkpoints.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use grdc_run::progress::ProgressMode;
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
    #[arg(long)]
    pub seed: Option<u64>,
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
    let (mut cfg, text) = match &args.resume {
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
    let opts = TrainOptions {
        out_root: args.out.clone(),
        resume: args.resume.clone(),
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
