//! `grdc train`: layered configuration → training run with progress, metrics, evaluation
//! and checkpoints.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use grdc_run::evalfile::{EvalFile, Paired};
use grdc_run::progress::ProgressMode;
use grdc_run::rundir::{RunDir, RunStatus, run_path};
use grdc_run::sweep::{self, parse_seeds};
use grdc_run::train::config::TrainConfig;
use grdc_run::train::{self, ConfigSources, TrainOptions};

use crate::interrupt::{self, Interrupt};

/// Options of `grdc train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Experiment file (TOML) layered over the env and algorithm presets. A file with a
    /// `[sweep]` table (algos × envs × seeds) trains every cell of the grid when neither
    /// `--algo`, `--env` nor `--seed` picks one.
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Algorithm preset (`configs/algo/NAME.toml`), e.g. mappo, grdc, grdc_gae, the ablations
    /// grdc_no_*, the baselines commnet, ic3net, tarmac, tarmac_gate, dgn, dgn_r, g2anet, masia, tgcnet,
    /// t2mac, rode, srmarl, roma, onpolicy_smac; `grdc list` names them all.
    #[arg(long, value_name = "NAME")]
    pub algo: Option<String>,
    /// Environment (with the presets `configs/family/FAMILY.toml` and `configs/env/NAME.toml`
    /// where they exist); default pp.
    #[arg(long, value_name = "NAME")]
    pub env: Option<String>,
    /// Training budget in env steps (`total_steps`; a configuration holds it as a TOML
    /// integer, at most 2⁶³ − 1).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub steps: Option<u64>,
    /// Override one configuration key, e.g. `--set ppo.lr=3e-4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Master seed.
    #[arg(long, conflicts_with = "seeds", value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// Several seeds, e.g. `0..4` (inclusive: five seeds) or `0,2,5`: each runs as its own
    /// process in its own run directory, at most `--jobs` at a time.
    #[arg(long, value_name = "SPEC", conflicts_with = "resume")]
    pub seeds: Option<String>,
    /// Parallel processes for `--seeds` or a `[sweep]` grid (default: the number of cores).
    #[arg(long, value_name = "N", value_parser = crate::count::<usize>)]
    pub jobs: Option<usize>,
    /// Continue the run if its directory already holds one configured the same way (a
    /// completed run is left as it is unless `--steps` is larger than the env steps it
    /// reached), else start it: what scheduler jobs use so that preemption is harmless.
    #[arg(long, conflicts_with = "resume")]
    pub resume_if_exists: bool,
    /// Output root; the run goes to `OUT/<experiment>/<seed>/` (default `runs`; for an
    /// experiment file with a `[sweep]` table it replaces `sweep.runs_root`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Continue the run in DIR from its newest checkpoint (its config.toml is used).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "algo", "env", "set", "seed", "out"])]
    pub resume: Option<PathBuf>,
    /// Stop with a checkpoint once this many env steps are reached (resume later). Resuming
    /// a run that already has a checkpoint at or past N does nothing.
    #[arg(long, value_name = "N", value_parser = crate::count::<u64>)]
    pub stop_at: Option<u64>,
    /// Print plain progress lines instead of a bar.
    #[arg(long)]
    pub plain: bool,
    /// No progress output.
    #[arg(long, short = 'q')]
    pub quiet: bool,
    /// Stop after the iteration, with a checkpoint, when standard input reaches its end (a
    /// launcher's pipe closing: a grid gives each of its runs one).
    #[arg(long)]
    pub stop_on_eof: bool,
}

/// `configs/` of the working directory, if present (user presets shadow embedded ones).
pub fn presets_dir() -> Option<PathBuf> {
    let p = PathBuf::from("configs");
    p.is_dir().then_some(p)
}

/// The configuration layers that `args` name.
fn sources(args: &TrainArgs) -> ConfigSources {
    ConfigSources {
        env: args.env.clone(),
        algo: args.algo.clone(),
        file: args.config.clone(),
        sets: args.set.clone(),
        seed: args.seed,
        steps: args.steps,
        presets_dir: presets_dir(),
    }
}

/// One `grdc train …` command line of a sweep job, as its arguments.
#[derive(clap::Parser)]
#[command(no_binary_name = true)]
struct JobLine {
    #[command(flatten)]
    args: TrainArgs,
}

/// Load the configuration of every (algo, env) cell of a sweep from its first job's command
/// line (`argv` without the program and `train`; the seeds of a cell differ in nothing else)
/// and build its env and policy once ([`train::check_new_run`]), before any job starts, so
/// that one cell with a bad key, value or env stops the whole grid with that cell's error
/// instead of failing inside a scheduler.
pub fn check_jobs<'a>(
    jobs: impl IntoIterator<Item = (&'a sweep::Job, &'a [String])>,
) -> Result<()> {
    let mut seen = std::collections::HashSet::new();
    for (job, argv) in jobs {
        if !seen.insert((job.method.as_str(), job.env.as_str())) {
            continue;
        }
        let what = || {
            format!("sweep job {} ({} on {}, seed {})", job.index, job.method, job.env, job.seed)
        };
        let line = <JobLine as clap::Parser>::try_parse_from(argv).with_context(what)?;
        let (cfg, _) = train::config::load(&sources(&line.args)).with_context(what)?;
        train::check_new_run(&cfg).with_context(what)?;
    }
    Ok(())
}

/// `--resume-if-exists` continues the run in `dir` only if this command configures the
/// same training: everything but the budget and the thread count must agree, else the
/// error names each differing key.
fn check_same_training(
    dir: &std::path::Path,
    run: &train::TrainConfig,
    command: &train::TrainConfig,
) -> Result<()> {
    let table = grdc_run::config::resolved_table::<train::TrainConfig>;
    let changed =
        grdc_run::config::changed_keys(&table(run)?, &table(command)?, &train::RESUMABLE_KEYS);
    if !changed.is_empty() {
        anyhow::bail!(
            "{}: the existing run was configured differently than this command ({}); \
             continue it as it was configured with `grdc train --resume {}`, or train this \
             configuration as a run of its own (`--set method=NAME` or another --out)",
            dir.display(),
            changed.join(", "),
            dir.display()
        );
    }
    Ok(())
}

/// Run `grdc train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let interrupt = Interrupt::install()?;
    if args.stop_on_eof {
        interrupt.stop_at_end_of_input()?;
    }
    if let Some(file) = grid_file(args)? {
        return run_grid(args, &file, &interrupt);
    }
    if args.jobs.is_some() && args.seeds.is_none() {
        anyhow::bail!("--jobs needs --seeds or an experiment file with a [sweep] table");
    }
    if let Some(spec) = &args.seeds {
        return run_seeds(args, spec, &interrupt);
    }
    let (mut cfg, mut text) = match &args.resume {
        Some(dir)
            if dir.join("run.json").is_file()
                && !dir.join(grdc_run::rundir::CONFIG_TOML).exists() =>
        {
            anyhow::bail!(
                "cannot resume {}: it has no {} (the run stopped before writing its \
                 configuration, so nothing was trained); run the command that started it again \
                 with --resume-if-exists, which starts it over",
                dir.display(),
                grdc_run::rundir::CONFIG_TOML
            )
        }
        Some(dir) if !dir.exists() => {
            anyhow::bail!("cannot resume {}: the directory does not exist", dir.display())
        }
        Some(dir) if !dir.join("run.json").is_file() => {
            let seeds = train::seed_dirs(dir);
            let hint = match seeds.first() {
                Some(first) => format!(
                    "; it holds the runs of seeds {}: give one, e.g. {}",
                    seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", "),
                    dir.join(first.to_string()).display()
                ),
                None => String::new(),
            };
            anyhow::bail!(
                "cannot resume {}: it is not a run directory (no run.json){hint}",
                dir.display()
            )
        }
        Some(dir) => {
            train::resume_config(dir).with_context(|| format!("cannot resume {}", dir.display()))?
        }
        None => train::config::load(&sources(args))?,
    };
    if args.resume.is_some()
        && let Some(steps) = args.steps
    {
        cfg.total_steps = steps;
        text = grdc_run::config::resolved_toml(&cfg)?;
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
        let dir = run_path(&out_root(args), &cfg.experiment_name(), cfg.seed);
        if dir.join("run.json").is_file() && !dir.join(grdc_run::rundir::CONFIG_TOML).is_file() {
            // Stopped between writing run.json and config.toml: nothing was trained, so the
            // run starts over with this command's configuration.
            resume = Some(dir);
        } else if dir.join("run.json").is_file() {
            let existing = RunDir::load(&dir)
                .with_context(|| format!("cannot read the existing run {}", dir.display()))?;
            let (mut resumed, _) = train::resume_config(&dir)
                .with_context(|| format!("cannot resume {}", dir.display()))?;
            check_same_training(&dir, &resumed, &cfg)?;
            // A completed run is done for any budget it has reached (its last iteration
            // may have run past its own budget): only a larger one trains it further.
            let reached = existing.manifest().env_step;
            let asks_nothing = resumed.total_steps == cfg.total_steps || cfg.total_steps <= reached;
            if existing.manifest().status == RunStatus::Completed && asks_nothing {
                if !args.quiet {
                    outln!(
                        "{}: already completed at {reached} env steps; nothing to do",
                        dir.display()
                    );
                }
                return Ok(());
            }
            // The command's budget and thread count apply, as for `--resume DIR --steps`.
            (resumed.total_steps, resumed.threads) = (cfg.total_steps, cfg.threads);
            text = grdc_run::config::resolved_toml(&resumed)?;
            cfg = resumed;
            resume = Some(dir);
        }
    }
    if resume.is_some() {
        train::check_registered(&cfg)?;
    } else {
        train::check_new_run(&cfg)?;
    }
    if let Some(dir) = &resume
        && !args.quiet
        && RunDir::load(dir).and_then(|r| Ok(r.checkpoints()?.latest()?)).is_ok_and(|l| l.is_none())
    {
        outln!(
            "{}: no checkpoint to continue from; the run starts over from step 0",
            dir.display()
        );
    }
    let opts = TrainOptions {
        out_root: out_root(args),
        resume: resume.clone(),
        stop_at: args.stop_at,
        interrupt: Some(interrupt.flag()),
        progress,
        notice: Some(note),
    };
    if !args.quiet {
        outln!(
            "grdc train: algo {} on {} for {} env steps (seed {}, {} envs x {} steps per iteration)",
            cfg.algo,
            cfg.env,
            cfg.total_steps,
            cfg.seed,
            cfg.ppo.num_envs,
            cfg.ppo.rollout_len
        );
        for note in train::start_notes(&cfg) {
            outln!("note: {note}");
        }
    }
    let out = train::train(&cfg, &text, &opts)?;
    // A budget given on this command line is not yet in the run's config when the resume
    // had nothing to do, so the hints repeat it.
    let budget = args.steps.map(|s| format!(" --steps {s}")).unwrap_or_default();
    let interrupted = interrupt.error().filter(|_| !out.completed);
    if let Some(e) = interrupted {
        errln!(
            "interrupted at {} env steps, with a checkpoint; continue with: grdc train --resume \
             {}{budget}",
            out.env_step,
            out.run_dir.display()
        );
        return Err(e.into());
    }
    if !args.quiet && out.trained == 0 && !out.completed {
        // A `--stop-at` at or below the steps the run has: nothing was trained.
        outln!(
            "run directory: {}\nnothing to train: the run is at {} env steps, at or past \
             --stop-at; continue with: grdc train --resume {}{budget}",
            out.run_dir.display(),
            out.env_step,
            out.run_dir.display()
        );
        return Ok(());
    }
    if !args.quiet {
        outln!("run directory: {}", out.run_dir.display());
        outln!("env steps: {} ({:.0} env-steps/s)", out.env_step, out.sps);
        if let Some(ev) = &out.final_eval {
            let how = if ev.greedy { "greedy" } else { "sampled" };
            outln!("final {how} evaluation ({} episodes): {}", ev.episodes, scores(ev));
            print_random_reference(&cfg, ev)?;
        }
        if !out.completed {
            outln!(
                "stopped at {} env steps, before the budget of {}; continue with: grdc train \
                 --resume {}{budget}",
                out.env_step,
                cfg.total_steps,
                out.run_dir.display()
            );
        }
    }
    Ok(())
}

/// A note of the run on standard error (`note: …`), also under `--quiet`: it tells what was
/// done to the run directory.
fn note(text: &str) {
    errln!("note: {text}");
}

/// Mean step reward and return with their 95% CIs, and the win rate where it is defined.
fn scores(ev: &EvalFile) -> String {
    format!(
        "mean step reward {:.4} ± {:.4}, return {:.3} ± {:.3}{}",
        ev.mean_step_reward.mean,
        ev.mean_step_reward.ci95,
        ev.episode_return.mean,
        ev.episode_return.ci95,
        ev.win_interval
            .as_ref()
            .map(|w| format!(", win rate {:.3} [{:.3}, {:.3}]", w.point, w.lo, w.hi))
            .unwrap_or_default()
    )
}

/// The random policy on the final evaluation's envs, so that a run shows at a glance whether
/// it learned anything; with one episode per env (the default) both start from the same
/// states and the paired difference is printed too.
fn print_random_reference(cfg: &TrainConfig, trained: &EvalFile) -> Result<()> {
    let random = crate::eval::random_on_eval_envs(cfg).context("the random reference")?;
    if cfg.eval.episodes > cfg.eval.num_envs {
        outln!("random policy on the same evaluation envs: {}", scores(&random));
        return Ok(());
    }
    outln!("random policy on the same {} starting states: {}", random.episodes, scores(&random));
    let paired =
        Paired::of(&trained.per_episode, &random.per_episode).context("paired comparison")?;
    outln!(
        "paired {} difference, trained − random: {:+.4} ± {:.4} (95% CI)",
        paired.metric,
        paired.difference.mean,
        paired.difference.ci95
    );
    Ok(())
}

fn out_root(args: &TrainArgs) -> PathBuf {
    args.out.clone().unwrap_or_else(|| PathBuf::from("runs"))
}

/// The experiment file when this command trains a whole `[sweep]` grid: `-c FILE` with a
/// `[sweep]` table and none of `--algo`, `--env`, `--seed`, `--resume`. All three of
/// `--algo`, `--env` and `--seed` name one run of the grid (a sweep's own job); some of
/// them only would train neither, and are an error.
fn grid_file(args: &TrainArgs) -> Result<Option<PathBuf>> {
    let Some(file) = &args.config else { return Ok(None) };
    if args.resume.is_some() {
        return Ok(None);
    }
    let text = grdc_run::config::read_config_text(file)
        .with_context(|| format!("cannot read the experiment file {}", file.display()))?;
    if !grdc_run::sweep::has_sweep_table(&text) {
        return Ok(None);
    }
    let given = [args.algo.is_some(), args.env.is_some(), args.seed.is_some()];
    let missing: Vec<&str> = ["--algo", "--env", "--seed"]
        .into_iter()
        .zip(given)
        .filter(|&(_, on)| !on)
        .map(|(f, _)| f)
        .collect();
    match missing.len() {
        0 => Ok(None),
        3 => Ok(Some(file.clone())),
        _ => anyhow::bail!(
            "{}: the file has a [sweep] table, so `grdc train -c` trains its whole grid (no \
             --algo, --env or --seed), or one run of it with all three; {} missing",
            file.display(),
            missing.join(", ")
        ),
    }
}

/// Default parallelism of child runs: the number of cores.
fn default_jobs(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// A `[sweep]` grid: every (algo, env, seed) cell of the file (seeds from `--seeds` when
/// given) as its own quiet child `grdc train … --resume-if-exists` with one worker thread —
/// the same command `grdc sweep` emits — at most `--jobs` at a time. Completed cells are
/// skipped and interrupted ones continued, so re-running the command finishes a grid.
fn run_grid(args: &TrainArgs, file: &std::path::Path, interrupt: &Interrupt) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find the grdc executable")?;
    let overrides = grdc_run::sweep::SweepOverrides {
        seeds: args.seeds.as_deref().map(parse_seeds).transpose().context("--seeds")?,
        runs_root: args.out.clone(),
    };
    let plan =
        grdc_run::sweep::SweepPlan::from_file_with(file, &exe.display().to_string(), &overrides)?;
    let mut extra: Vec<String> = Vec::new();
    if let Some(steps) = args.steps {
        extra.extend(["--steps".into(), steps.to_string()]);
    }
    for s in &args.set {
        extra.extend(["--set".into(), s.clone()]);
    }
    if let Some(stop) = args.stop_at {
        extra.extend(["--stop-at".into(), stop.to_string()]);
    }
    if let Some(s) = args.set.iter().find(|s| names_the_run(s)) {
        anyhow::bail!(
            "--set {s}: a sweep files each cell as `<env>_<algo>` under its directory; it \
             must not set {}",
            grdc_run::sweep::RUN_NAME_KEYS.join(" or ")
        );
    }
    extra.push("-q".into());
    extra.extend(one_thread_unless_set(&args.set));
    let jobs = default_jobs(args.jobs);
    outln!(
        "grdc train: sweep {} ({} runs: {} methods x {} envs x {} seeds), {jobs} at a time, under {}",
        plan.name,
        plan.jobs.len(),
        count_distinct(plan.jobs.iter().map(|j| j.method.as_str())),
        count_distinct(plan.jobs.iter().map(|j| j.env.as_str())),
        count_distinct(plan.jobs.iter().map(|j| j.seed)),
        plan.jobs.first().and_then(|j| j.out.parent()?.parent()).unwrap_or(file).display()
    );
    let children: Vec<(String, Vec<String>)> = plan
        .jobs
        .iter()
        .map(|j| {
            let mut argv: Vec<String> = j.argv[1..].to_vec();
            argv.extend(extra.iter().cloned());
            (j.out.display().to_string(), argv)
        })
        .collect();
    check_jobs(plan.jobs.iter().zip(&children).map(|(j, (_, argv))| (j, &argv[1..])))?;
    run_children(&exe, &children, jobs, interrupt, "re-run this command")
}

/// The key of a `--set KEY=VALUE` argument.
fn set_key(s: &str) -> &str {
    s.split('=').next().unwrap_or_default().trim()
}

/// Whether a `--set` argument chooses where a run is filed (`experiment`, `method`).
fn names_the_run(s: &str) -> bool {
    grdc_run::sweep::RUN_NAME_KEYS.contains(&set_key(s))
}

/// `--set threads=1` for a child that runs beside others, unless the command sets
/// `threads` itself.
fn one_thread_unless_set(sets: &[String]) -> Vec<String> {
    if sets.iter().any(|s| set_key(s) == "threads") {
        Vec::new()
    } else {
        vec!["--set".into(), "threads=1".into()]
    }
}

fn count_distinct<T: Ord>(it: impl Iterator<Item = T>) -> usize {
    it.collect::<std::collections::BTreeSet<_>>().len()
}

/// `--seeds`: run this same command once per seed as child processes (`--seed S`, quiet,
/// one worker thread each), at most `jobs` at a time, and report every seed that failed.
fn run_seeds(args: &TrainArgs, spec: &str, interrupt: &Interrupt) -> Result<()> {
    let seeds = parse_seeds(spec).context("--seeds")?;
    // Every child would refuse a bad configuration the same way: refuse it once, here.
    train::check_new_run(&train::config::load(&sources(args))?.0)?;
    let jobs = default_jobs(args.jobs);
    let exe = std::env::current_exe().context("cannot find the grdc executable")?;
    let base = child_args(utf8_args()?.into_iter().skip(1));
    let noun = if seeds.len() == 1 { "seed" } else { "seeds" };
    outln!("grdc train: {} {noun} ({spec}), {jobs} at a time", seeds.len());
    let children: Vec<(String, Vec<String>)> = seeds
        .iter()
        .map(|seed| {
            let mut argv = base.clone();
            argv.extend(["--seed".into(), seed.to_string(), "-q".into()]);
            argv.extend(one_thread_unless_set(&args.set));
            (format!("seed {seed}"), argv)
        })
        .collect();
    let again = if args.resume_if_exists {
        "re-run this command"
    } else {
        "re-run this command with --resume-if-exists"
    };
    run_children(&exe, &children, jobs, interrupt, again)
}

/// Run `(label, argv)` children of `exe`, at most `jobs` at a time (a finished child's slot
/// is refilled at once), print one line per finished child and fail naming every child that
/// failed. After a stopping signal ([`Interrupt`]) no further child starts, the running ones
/// are asked to stop after their iteration ([`interrupt::relay_stop`], harmless to a child
/// the signal reached too) and waited for, and `again` tells how to continue. A child stops
/// the same way when this process dies ([`interrupt::stop_with_parent`]).
fn run_children(
    exe: &std::path::Path,
    children: &[(String, Vec<String>)],
    jobs: usize,
    interrupt: &Interrupt,
    again: &str,
) -> Result<()> {
    let mut pending = children.iter();
    let mut running: Vec<(&str, std::process::Child)> = Vec::new();
    let (mut failed, mut stopped, mut started) = (Vec::new(), Vec::new(), 0usize);
    loop {
        while running.len() < jobs && !interrupt.raised() {
            let Some((label, argv)) = pending.next() else { break };
            let mut cmd = std::process::Command::new(exe);
            cmd.args(argv);
            interrupt::stop_with_parent(&mut cmd);
            let child = cmd.spawn().with_context(|| format!("cannot start {label}"))?;
            running.push((label, child));
            started += 1;
        }
        if running.is_empty() {
            break;
        }
        if interrupt.raised() {
            running.iter_mut().for_each(|(_, child)| interrupt::relay_stop(child));
        }
        let mut finished = None;
        for (i, (label, child)) in running.iter_mut().enumerate() {
            if let Some(status) = child.try_wait().with_context(|| label.to_string())? {
                finished = Some((i, status));
                break;
            }
        }
        match finished {
            Some((i, status)) => {
                let (label, _) = running.remove(i);
                let what = if status.success() {
                    "done"
                } else if interrupt::is_interrupted_status(status) {
                    stopped.push(label);
                    "interrupted"
                } else {
                    failed.push(label);
                    "FAILED"
                };
                outln!("{label}: {what}");
            }
            None => std::thread::sleep(std::time::Duration::from_millis(50)),
        }
    }
    if !failed.is_empty() {
        anyhow::bail!("{} of {} runs failed: {}", failed.len(), children.len(), failed.join(", "));
    }
    match interrupt.error() {
        Some(e) if !stopped.is_empty() || started < children.len() => {
            errln!(
                "interrupted: {} runs stopped with a checkpoint, {} not started; {again} to \
                 continue them",
                stopped.len(),
                children.len() - started
            );
            Err(e.into())
        }
        // A signal that reached a child alone.
        _ if !stopped.is_empty() => anyhow::bail!(
            "{} of {} runs were interrupted: {}; {again} to continue them",
            stopped.len(),
            children.len(),
            stopped.join(", ")
        ),
        _ => Ok(()),
    }
}

/// The arguments after `train` without `--seeds`/`--jobs` (and their values), without
/// `-q` (every child is quiet) and without `--stop-on-eof` (every child has it).
/// The command line as text: the seeds' child processes get it back, so an argument that
/// is not UTF-8 (a path) is refused by name rather than passed on altered.
fn utf8_args() -> Result<Vec<String>> {
    std::env::args_os()
        .map(|a| {
            a.into_string().map_err(|a| {
                anyhow::anyhow!(
                    "argument {a:?} is not valid UTF-8: --seeds passes the command line on to \
                     each seed's run and needs it in UTF-8 (run the seeds one by one with --seed)"
                )
            })
        })
        .collect()
}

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
            || a == "--quiet"
            || a == interrupt::STOP_ON_EOF)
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
        let args = [
            "train",
            "--seeds",
            "0..4",
            "-q",
            "--env",
            "cn",
            "--stop-on-eof",
            "--jobs=2",
            "--steps",
            "80",
        ];
        assert_eq!(
            child_args(args.iter().map(|s| s.to_string())),
            ["train", "--env", "cn", "--steps", "80"]
        );
    }
}
