//! `grdc replay`: a self-contained HTML page (or an animated GIF) of one episode, from a
//! recorded episode file or recorded on the fly with a scripted or learned policy.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use grdc_envs::{registry, rng};
use grdc_run::replay::{self, RecordActor, ReplayEpisode};
use grdc_run::rundir::{CONFIG_TOML, REPLAYS_DIR};
use grdc_run::train;

/// Who acts when an episode is recorded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ReplayPolicy {
    /// Uniform over available actions.
    Random,
    /// The env's scripted heuristic (greedy assignment, focus fire, …).
    Heuristic,
    /// The run's newest checkpoint (or the given checkpoint directory), greedy.
    Checkpoint,
}

/// Options of `grdc replay`.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A run directory (its `replays/` episodes, its env, or its newest checkpoint), a
    /// checkpoint directory, or an episode file (`*.json`, schema grdc.replay.v1). Without
    /// `--policy`, a run without recorded episodes is recorded with its newest checkpoint.
    pub run: Option<PathBuf>,
    /// Which episode: the K-th file of `replays/` (sorted by name), or the K-th recorded
    /// episode (0 = the first, the default; below 2²⁴). An episode file is one episode:
    /// refused there.
    #[arg(long, value_name = "K", value_parser = crate::at_most::<{ crate::MAX_EPISODES - 1 }>)]
    pub episode: Option<usize>,
    /// Output file: an HTML page, or an animated GIF when it ends in `.gif` (default: an
    /// HTML page next to the episode file, in the run's `replays/`, or
    /// `<env>_<policy>_ep<K>.html`).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Environment to record (without a run directory), with its preset parameters.
    #[arg(long, value_name = "NAME")]
    pub env: Option<String>,
    /// Record a new episode with this policy instead of reading `replays/`.
    #[arg(long, value_enum)]
    pub policy: Option<ReplayPolicy>,
    /// Seed of the recorded episode (default: the run's seed, or 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Also write the recorded episode as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

impl ReplayArgs {
    /// `--episode`, 0 when not given.
    fn episode(&self) -> usize {
        self.episode.unwrap_or(0)
    }
}

/// Run `grdc replay`.
pub fn run(args: &ReplayArgs) -> Result<()> {
    let (ep, default_out) = match args.policy {
        None => read_recorded(args)?,
        Some(p) => record(args, p)?,
    };
    if let Some(j) = &args.json {
        ep.save(j).with_context(|| format!("writing {}", j.display()))?;
    }
    let out = args.out.clone().unwrap_or(default_out);
    // What an earlier, killed replay into the same directory left half-written.
    let dir = out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    grdc_run::atomic::remove_dead_temp_files(dir)
        .with_context(|| format!("cleaning {}", dir.display()))?;
    if is_gif(&out) {
        replay::write_replay_gif(&ep, &out)
    } else {
        replay::write_replay_html(&ep, &out)
    }
    .with_context(|| format!("writing {}", out.display()))?;
    outln!(
        "replay of {} ({}, episode {}, {} frames, return {:.3}) → {}",
        ep.env,
        ep.policy,
        ep.episode,
        ep.frames.len(),
        ep.episode_return,
        out.display()
    );
    Ok(())
}

/// An existing episode: `RUN` is an episode file or a run directory with `replays/*.json`;
/// a run or checkpoint directory without recorded episodes is recorded greedily with its
/// (newest) checkpoint, as `--policy checkpoint` would.
fn read_recorded(args: &ReplayArgs) -> Result<(ReplayEpisode, PathBuf)> {
    if args.env.is_some() {
        bail!("--env records a new episode: add --policy random|heuristic");
    }
    let Some(run) = &args.run else {
        bail!("give a run directory or episode file, or --env NAME --policy random|heuristic");
    };
    if !run.exists() {
        bail!("{}: no such episode file or run directory", run.display());
    }
    let file = if run.is_file() {
        if let Some(seed) = args.seed {
            bail!("--seed {seed}: {} is a recorded episode; its seed is fixed", run.display());
        }
        if let Some(k) = args.episode {
            bail!(
                "--episode {k}: {} is one recorded episode file; --episode picks a file of a \
                 run's replays/ or an episode to record",
                run.display()
            );
        }
        run.clone()
    } else {
        let dir = run.join(REPLAYS_DIR);
        let files = if dir.is_dir() { replay::list_episode_files(&dir)? } else { Vec::new() };
        if files.is_empty() {
            return match train::locate_checkpoint(run) {
                Ok(_) => {
                    errln!(
                        "{} has no recorded episodes (*.json): recording episode {} greedily \
                         with the newest checkpoint (--policy checkpoint)",
                        dir.display(),
                        args.episode()
                    );
                    record(args, ReplayPolicy::Checkpoint)
                }
                Err(e) => bail!(
                    "{} has no recorded episodes (*.json), and {e}; give a run directory with \
                     a checkpoint, an episode file, or --policy random|heuristic",
                    dir.display()
                ),
            };
        }
        if let Some(seed) = args.seed {
            bail!(
                "--seed {seed} records a new episode, but {} holds recorded ones: add --policy \
                 checkpoint|random|heuristic to record one with that seed",
                dir.display()
            );
        }
        let Some(f) = files.get(args.episode()) else {
            bail!(
                "--episode {} is out of range: {} has {} episode files",
                args.episode(),
                dir.display(),
                files.len()
            );
        };
        f.clone()
    };
    let ep = ReplayEpisode::load(&file)?;
    Ok((ep, file.with_extension("html")))
}

/// Record episode `--episode` of the env of `RUN` (or `--env`) with `policy`.
fn record(args: &ReplayArgs, policy: ReplayPolicy) -> Result<(ReplayEpisode, PathBuf)> {
    let (env_name, env_params, run_seed, run_dir) = match (&args.run, &args.env) {
        (Some(_), Some(_)) => bail!("give either a run directory or --env, not both"),
        (None, None) => bail!("--policy needs a run directory or --env NAME"),
        (None, Some(name)) => {
            (name.clone(), crate::eval::env_config(name, &[])?.env_params, 1, None)
        }
        (Some(run), None) => {
            let cfg_path = config_of(run)?;
            let cfg = train::config::parse_resolved(&cfg_path)?;
            (
                cfg.env.clone(),
                cfg.env_params.clone(),
                cfg.seed,
                cfg_path.parent().map(Path::to_path_buf),
            )
        }
    };
    let seed = args.seed.unwrap_or(run_seed);
    let mut env = registry::make(&env_name, &env_params, 1, seed, rng::domain::EVAL_ENV)?;
    let ep = match policy {
        ReplayPolicy::Random => replay::record_episode(
            env.as_mut(),
            RecordActor::Scripted("random"),
            args.episode(),
            seed,
        )?,
        ReplayPolicy::Heuristic => {
            let Some(h) = env.scripted_policies().first().copied() else {
                bail!("env `{env_name}` has no scripted heuristic");
            };
            replay::record_episode(env.as_mut(), RecordActor::Scripted(h), args.episode(), seed)?
        }
        ReplayPolicy::Checkpoint => {
            let Some(run) = &args.run else {
                bail!("--policy checkpoint needs a run or checkpoint directory")
            };
            let ckpt = train::read_policy_checkpoint(run)?;
            let cfg = train::config::parse_resolved(&ckpt.config)?;
            let spec = env.spec().clone();
            let mut pol = train::build_policy(&cfg, &spec)?;
            let step = train::apply_policy_params(&ckpt, &cfg, pol.as_mut())?;
            let label = format!("{} (greedy, checkpoint {step})", cfg.algo);
            replay::record_episode(
                env.as_mut(),
                RecordActor::Greedy { policy: pol.as_mut(), label },
                args.episode(),
                seed,
            )?
        }
    };
    let stem = format!("{}_{}_ep{}", env_name, policy_slug(policy), args.episode());
    let out = match run_dir {
        Some(d) => d.join(REPLAYS_DIR).join(format!("{stem}.html")),
        None => PathBuf::from(format!("{stem}.html")),
    };
    Ok((ep, out))
}

/// Whether `path` names an animated GIF (`.gif`, any case) rather than an HTML page.
fn is_gif(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif"))
}

fn policy_slug(p: ReplayPolicy) -> &'static str {
    match p {
        ReplayPolicy::Random => "random",
        ReplayPolicy::Heuristic => "heuristic",
        ReplayPolicy::Checkpoint => "checkpoint",
    }
}

/// The `config.toml` of a run directory or of the run a checkpoint directory belongs to.
fn config_of(path: &Path) -> Result<PathBuf> {
    let direct = path.join(CONFIG_TOML);
    if direct.is_file() {
        return Ok(direct);
    }
    let (_, config) = train::locate_checkpoint(path)?;
    Ok(config)
}
