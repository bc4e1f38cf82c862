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
    /// Override a configuration key (repeatable); `total_steps`, `eval`, `checkpoint`,
    /// `experiment` and `method` are refused (a bench reads none of them).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Keys of a run's configuration that `bench train` does not read: it times training
/// iterations only, for `--steps` env steps, with no evaluation, checkpoint or run directory.
const NOT_READ: [(&str, &str); 5] = [
    ("total_steps", "the steps timed are --steps"),
    ("eval", "a bench runs no evaluation"),
    ("checkpoint", "a bench writes no checkpoint"),
    ("experiment", "a bench writes no run directory"),
    ("method", "a bench writes no run directory"),
];

/// A `--set` of a key that [`NOT_READ`] names is refused: it would be ignored without a word.
fn check_sets(sets: &[String]) -> Result<()> {
    for arg in sets {
        let top = arg.split(['=', '.']).next().unwrap_or_default().trim();
        if let Some((key, why)) = NOT_READ.iter().find(|(k, _)| *k == top) {
            anyhow::bail!("--set {arg}: `bench train` does not read `{key}` ({why})");
        }
    }
    Ok(())
}

/// Run `grdc bench train`.
pub fn run(args: &BenchTrainArgs) -> Result<()> {
    check_sets(&args.set)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_a_bench_does_not_read_are_refused() {
        assert!(check_sets(&["ppo.num_envs=8".into(), "seed=3".into()]).is_ok());
        let e = check_sets(&["total_steps=5".into()]).unwrap_err().to_string();
        assert_eq!(
            e,
            "--set total_steps=5: `bench train` does not read `total_steps` (the steps timed \
             are --steps)"
        );
        let e = check_sets(&["eval.episodes=2".into()]).unwrap_err().to_string();
        assert!(e.contains("does not read `eval`"), "{e}");
    }
}
