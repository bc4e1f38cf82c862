//! `grdc bench env`: env-steps per second of registered environments.
//!
//! One env-step is one joint step of all agents of one env. The timed loop draws the actions
//! of a reference policy (`random` over the available actions by default) and steps the
//! vector; `step_only_env_steps_per_s` excludes the action draws.

use std::time::{Duration, Instant};

use anyhow::Context;
use grdc_envs::registry;
use grdc_envs::rng;

/// Arguments of `grdc bench env`.
#[derive(clap::Args)]
pub struct BenchEnvArgs {
    /// Registered env names (comma-separated or repeated), or `all`.
    #[arg(long = "env", value_delimiter = ',', num_args = 1.., required = true)]
    env: Vec<String>,
    /// Numbers of parallel envs B, e.g. `1,64,1024`.
    #[arg(long = "envs", value_delimiter = ',', num_args = 1.., default_value = "1", value_parser = crate::count::<usize>)]
    envs: Vec<usize>,
    /// Vector steps per measurement (default: as many as fit in `--seconds`).
    #[arg(long, value_parser = crate::count::<usize>)]
    steps: Option<usize>,
    /// Seconds per measurement when `--steps` is not given (at most a day).
    #[arg(long, default_value_t = 1.0, value_parser = crate::seconds, allow_negative_numbers = true)]
    seconds: f64,
    /// Rayon threads, e.g. `1,2` (0 = rayon's default; at most 1024).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "0", value_parser = crate::at_most::<{ crate::MAX_BENCH_THREADS }>)]
    threads: Vec<usize>,
    /// Smallest number of envs one parallel task steps.
    #[arg(long, value_parser = crate::count::<usize>)]
    grain: Option<usize>,
    /// Policy that picks the actions: `random` or a scripted policy of the env.
    #[arg(long, default_value = "random")]
    policy: String,
    /// Parameter overrides `key=value` (TOML values), applied to every env.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    json: bool,
}

/// One measurement.
struct Row {
    env: String,
    num_envs: usize,
    threads: usize,
    steps: usize,
    seconds: f64,
    step_seconds: f64,
    episodes: usize,
    mean_step_reward: Option<f64>,
}

fn overrides(set: &[String]) -> anyhow::Result<toml::Table> {
    let mut table = toml::Table::new();
    for kv in set {
        let (k, v) =
            kv.split_once('=').with_context(|| format!("--set `{kv}`: expected KEY=VALUE"))?;
        let (k, v) = (k.trim(), v.trim());
        let value = match toml::from_str::<toml::Table>(&format!("x = {v}")) {
            Ok(mut t) => t.remove("x").unwrap_or(toml::Value::String(v.to_string())),
            Err(_) => toml::Value::String(v.to_string()),
        };
        table.insert(k.to_string(), value);
    }
    Ok(table)
}

fn measure(
    name: &str,
    over: &toml::Table,
    num_envs: usize,
    args: &BenchEnvArgs,
) -> anyhow::Result<Row> {
    let mut v = registry::make(name, over, num_envs, args.seed, rng::domain::ENV)
        .with_context(|| format!("building `{name}` with {num_envs} envs"))?;
    if let Some(g) = args.grain {
        v.set_parallel_grain(g);
    }
    let n = v.spec().n_agents;
    let mut actions = vec![0u32; num_envs * n];
    let mut arng = rng::stream(args.seed, rng::domain::ACTION, 0);
    let mut step = |v: &mut dyn grdc_envs::VecEnvApi, step_time: &mut Duration| {
        v.scripted_actions(&args.policy, &mut arng, &mut actions)?;
        let t = Instant::now();
        v.step(&actions)?;
        *step_time += t.elapsed();
        anyhow::Ok(())
    };
    let mut scratch = Duration::ZERO;
    for _ in 0..10 {
        step(v.as_mut(), &mut scratch)?;
    }
    let mut step_time = Duration::ZERO;
    let (mut steps, mut episodes, mut sum_msr) = (0usize, 0usize, 0.0f64);
    let budget = Duration::from_secs_f64(args.seconds.max(0.01));
    let start = Instant::now();
    loop {
        step(v.as_mut(), &mut step_time)?;
        steps += 1;
        for info in v.finished() {
            episodes += 1;
            sum_msr += info.episode_return / f64::from(info.length.max(1));
        }
        let done = match args.steps {
            Some(s) => steps >= s,
            None => steps % 16 == 0 && start.elapsed() >= budget,
        };
        if done {
            break;
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(Row {
        env: name.to_string(),
        num_envs,
        threads: rayon::current_num_threads(),
        steps,
        seconds,
        step_seconds: step_time.as_secs_f64(),
        episodes,
        mean_step_reward: (episodes > 0).then(|| sum_msr / episodes as f64),
    })
}

fn print(row: &Row, args: &BenchEnvArgs) -> anyhow::Result<()> {
    let total = (row.steps * row.num_envs) as f64;
    let sps = total / row.seconds;
    let step_sps = total / row.step_seconds.max(1e-12);
    if args.json {
        let j = serde_json::json!({
            "env": row.env,
            "num_envs": row.num_envs,
            "threads": row.threads,
            "policy": args.policy,
            "steps": row.steps,
            "seconds": row.seconds,
            "env_steps_per_s": sps,
            "step_only_env_steps_per_s": step_sps,
            "episodes": row.episodes,
            "mean_step_reward": row.mean_step_reward,
        });
        outln!("{j}");
    } else {
        let msr = row.mean_step_reward.map_or("-".to_string(), |m| format!("{m:.3}"));
        outln!(
            "{:<18} {:>6} {:>7} {:>16.0} {:>16.0} {:>9} {:>12}",
            row.env,
            row.num_envs,
            row.threads,
            sps,
            step_sps,
            row.episodes,
            msr
        );
    }
    Ok(())
}

/// Run the benchmark and print its figures.
pub fn run(args: &BenchEnvArgs) -> anyhow::Result<()> {
    let all: Vec<&str> = registry::registered().iter().map(|e| e.name).collect();
    let mut names = Vec::new();
    for n in &args.env {
        if n == "all" {
            names.extend(all.iter().map(|s| s.to_string()));
        } else {
            registry::entry(n)?;
            names.push(n.clone());
        }
    }
    let over = overrides(&args.set)?;
    // The parameters and the policy are checked on one env of each before the table starts.
    for name in &names {
        let v = registry::make(name, &over, 1, args.seed, rng::domain::ENV)?;
        let mut actions = vec![0u32; v.spec().n_agents];
        let mut arng = rng::stream(args.seed, rng::domain::ACTION, 0);
        v.scripted_actions(&args.policy, &mut arng, &mut actions)?;
    }
    if !args.json {
        outln!(
            "{:<18} {:>6} {:>7} {:>16} {:>16} {:>9} {:>12}",
            "env",
            "B",
            "threads",
            "env-steps/s",
            "step-only/s",
            "episodes",
            "step-reward"
        );
    }
    for &threads in &args.threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .context("building the thread pool")?;
        for name in &names {
            for &b in &args.envs {
                let row = pool.install(|| measure(name, &over, b, args))?;
                print(&row, args)?;
            }
        }
    }
    Ok(())
}
