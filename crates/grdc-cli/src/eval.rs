//! `grdc eval`: evaluate a checkpoint (greedy) or a reference policy, with 95% CIs.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use grdc_envs::{registry, rng};
use grdc_run::evalfile::{EvalFile, EvalKind};
use grdc_run::train::{self, ConfigSources, eval::Actor};

/// Which policy acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PolicyKind {
    /// The checkpoint's policy, greedy.
    Learned,
    /// The checkpoint's policy, sampled.
    Sampled,
    /// Uniform over available actions.
    Random,
    /// The env's scripted heuristic (greedy assignment, focus fire, …).
    Heuristic,
}

/// Options of `grdc eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// A checkpoint directory (`runs/<exp>/<seed>/checkpoints/<step>`) or a run directory
    /// (its newest checkpoint). Optional with `--env` for random/heuristic policies.
    pub checkpoint: Option<PathBuf>,
    /// Number of episodes.
    #[arg(long, default_value_t = 32, value_parser = crate::count::<usize>)]
    pub episodes: usize,
    /// Who acts.
    #[arg(long, value_enum, default_value_t = PolicyKind::Learned)]
    pub policy: PolicyKind,
    /// Environment (without a checkpoint), with its preset. With a checkpoint it may only
    /// repeat the run's env.
    #[arg(long, value_name = "NAME")]
    pub env: Option<String>,
    /// Override a configuration key (e.g. `--set env_params.rules="mpe2"`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seed of the evaluation envs (default: the run's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Parallel evaluation envs. Env `b` draws its own stream and runs an even share of the
    /// episodes, so the episodes depend on this number (not on the thread count).
    #[arg(long, default_value_t = 32, value_parser = crate::count::<usize>)]
    pub envs: usize,
    /// Print the evaluation as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Run `grdc eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let (ckpt, mut cfg) = match &args.checkpoint {
        Some(path) => {
            let (dir, config) = train::locate_checkpoint(path)?;
            let cfg = train::config::parse_resolved(&config)?;
            (Some(dir), cfg)
        }
        None => {
            if args.env.is_none() {
                bail!(
                    "give a checkpoint (or a run directory), or --env NAME with --policy random|heuristic"
                );
            }
            let (cfg, _) = train::config::load(&ConfigSources {
                env: args.env.clone(),
                sets: args.set.clone(),
                presets_dir: crate::train::presets_dir(),
                ..Default::default()
            })?;
            (None, cfg)
        }
    };
    if args.checkpoint.is_some() && !args.set.is_empty() {
        bail!("--set applies to --env evaluations only");
    }
    if let (Some(_), Some(env)) = (&args.checkpoint, &args.env)
        && *env != cfg.env
    {
        bail!(
            "--env {env}: the checkpoint was trained on `{}` and is evaluated there; \
             --env names the env of an evaluation without a checkpoint",
            cfg.env
        );
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    let ne = args.envs.min(args.episodes);
    let mut env = registry::make(&cfg.env, &cfg.env_params, ne, cfg.seed, rng::domain::EVAL_ENV)?;
    let spec = env.spec().clone();
    let heuristic = env.scripted_policies().first().copied();
    let mut step = 0;
    let (label, episodes) = match args.policy {
        PolicyKind::Learned | PolicyKind::Sampled => {
            let Some(dir) = &ckpt else { bail!("--policy learned needs a checkpoint") };
            let mut policy = train::build_policy(&cfg, &spec)?;
            train::load_policy_params(dir, policy.as_mut())?;
            step =
                dir.file_name().and_then(|s| s.to_str()).and_then(|s| s.parse().ok()).unwrap_or(0);
            let greedy = args.policy == PolicyKind::Learned;
            let eps = train::eval::run_episodes(
                env.as_mut(),
                Actor::Learned { policy: policy.as_mut(), greedy },
                args.episodes,
                cfg.seed,
            )?;
            (
                if greedy {
                    format!("{} (greedy)", cfg.algo)
                } else {
                    format!("{} (sampled)", cfg.algo)
                },
                eps,
            )
        }
        PolicyKind::Random => (
            "random".to_string(),
            train::eval::run_episodes(
                env.as_mut(),
                Actor::Scripted("random"),
                args.episodes,
                cfg.seed,
            )?,
        ),
        PolicyKind::Heuristic => {
            let Some(h) = heuristic else { bail!("env `{}` has no scripted heuristic", cfg.env) };
            (
                h.to_string(),
                train::eval::run_episodes(
                    env.as_mut(),
                    Actor::Scripted(h),
                    args.episodes,
                    cfg.seed,
                )?,
            )
        }
    };
    let greedy = args.policy == PolicyKind::Learned;
    let ev = EvalFile::from_episodes(EvalKind::Final, step, step, greedy, cfg.seed, &episodes)
        .context("evaluation")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&ev)?);
        return Ok(());
    }
    println!("env {} · policy {} · {} episodes · seed {}", cfg.env, label, ev.episodes, cfg.seed);
    println!(
        "  mean step reward  {:>10.4} ± {:.4} (95% CI)",
        ev.mean_step_reward.mean, ev.mean_step_reward.ci95
    );
    println!(
        "  episode return    {:>10.4} ± {:.4}",
        ev.episode_return.mean, ev.episode_return.ci95
    );
    println!("  episode length    {:>10.2}", ev.episode_length.mean);
    if let Some(w) = &ev.win_interval {
        println!("  win rate          {:>10.4} [{:.4}, {:.4}] (95% Wilson)", w.point, w.lo, w.hi);
    }
    Ok(())
}
