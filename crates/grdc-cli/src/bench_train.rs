//! `grdc bench train`: end-to-end training throughput (rollout + update) of a preset.

use anyhow::Result;
use clap::Args;
use grdc_run::train::{self, ConfigSources};

/// Options of `grdc bench train`.
#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    /// Algorithm preset (`configs/algo/NAME.toml`), e.g. jaxmarl_mpe.
    #[arg(long, value_name = "NAME", default_value = "mappo")]
    pub preset: String,
    /// Environment (default: simple_spread for MPE presets, protoss_5_vs_5 for SMAC ones).
    #[arg(long, value_name = "NAME")]
    pub env: Option<String>,
    /// Env steps to time (after one warm-up iteration).
    #[arg(long, default_value_t = 50_000, value_parser = crate::count::<u64>)]
    pub steps: u64,
    /// Override a configuration key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Run `grdc bench train`.
pub fn run(args: &BenchTrainArgs) -> Result<()> {
    let env = args.env.clone().unwrap_or_else(|| {
        if args.preset.contains("smac") { "protoss_5_vs_5".into() } else { "simple_spread".into() }
    });
    let (cfg, _) = train::config::load(&ConfigSources {
        env: Some(env),
        algo: Some(args.preset.clone()),
        sets: args.set.clone(),
        presets_dir: crate::train::presets_dir(),
        ..Default::default()
    })?;
    let report = match train::worker_pool(cfg.threads)? {
        Some(pool) => pool.install(|| train::bench(&cfg, &args.preset, args.steps))?,
        None => train::bench(&cfg, &args.preset, args.steps)?,
    };
    if args.json {
        outln!("{}", serde_json::to_string(&report)?);
    } else {
        outln!(
            "bench train: preset {} on {} ({}, {} threads): {} env steps in {:.2}s = {:.0} env-steps/s",
            report.preset,
            report.env,
            report.batch,
            report.threads,
            report.env_steps,
            report.seconds,
            report.env_steps_per_s
        );
    }
    Ok(())
}
