//! `grdc`: train, evaluate, report, analyse, replay and benchmark cooperative MARL methods.

#![warn(missing_docs)]
// Standard error is written through `errln!`, never `eprintln!`, which panics when the write
// fails (`2>/dev/full`, a closed pipe).
#![deny(clippy::print_stderr)]

/// `print!` that returns a failed write to standard output as a [`StdoutError`] (through `?`)
/// instead of panicking: `grdc list | head -3` closes the pipe after three lines.
macro_rules! out {
    ($($arg:tt)*) => {
        ::std::io::Write::write_fmt(&mut ::std::io::stdout().lock(), format_args!($($arg)*))
            .map_err($crate::StdoutError)?
    };
}

/// `println!` with the error handling of [`out!`].
macro_rules! outln {
    () => { out!("\n") };
    ($($arg:tt)*) => { out!("{}\n", format_args!($($arg)*)) };
}

/// `eprintln!` that never panics: a message to standard error is best effort, and a failed
/// write (a full disk or a closed pipe behind `2>`) is ignored, so the command goes on and
/// ends with the exit status it would have had.
macro_rules! errln {
    ($($arg:tt)*) => {{
        let _ = ::std::io::Write::write_fmt(
            &mut ::std::io::stderr().lock(),
            format_args!("{}\n", format_args!($($arg)*)),
        );
    }};
}

mod analyse;
mod bench_env;
mod bench_nn;
mod bench_train;
mod eval;
mod interrupt;
mod list;
mod replay;
mod report;
mod sweep;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Graph-driven role discovery and communication for cooperative multi-agent RL.
#[derive(Parser)]
#[command(name = "grdc", version = grdc_run::rundir::BUILD_ID, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a method on an environment (default: MAPPO on pp, a few minutes).
    Train(train::TrainArgs),
    /// Evaluate a checkpoint or a reference policy (mean step reward, return, win rate, 95% CI).
    Eval(eval::EvalArgs),
    /// List algorithms, environments and presets.
    List(list::ListArgs),
    /// Measure throughput (environments, engine workloads, end-to-end training).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Table 1, IQM with bootstrap CIs, marl-eval JSON and learning curves over run directories.
    Report(report::ReportArgs),
    /// Expand an experiment file's [sweep] into independent jobs for Slurm, Ray or a shell.
    Sweep(sweep::SweepArgs),
    /// A self-contained HTML page (or an animated GIF) of an episode (recorded, or recorded
    /// on the fly).
    Replay(replay::ReplayArgs),
    /// Role figures of a run: role heat map, prototype PCA, per-role action distributions.
    Analyse(analyse::AnalyseArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Env-steps per second of a registered environment under random actions.
    Env(bench_env::BenchEnvArgs),
    /// Median time of the engine workloads W1–W3.
    Nn(bench_nn::BenchNnArgs),
    /// End-to-end training env-steps per second of a preset.
    Train(bench_train::BenchTrainArgs),
}

/// The value parser of a count flag (`--episodes`, `--jobs`, …): an integer of at least 1,
/// so that 0 is an error naming the flag rather than a value quietly raised to 1.
pub(crate) fn count<T>(text: &str) -> Result<T, String>
where
    T: std::str::FromStr<Err = std::num::ParseIntError> + PartialEq + From<u8>,
{
    match text.parse::<T>() {
        Ok(v) if v == T::from(0) => Err("0 must be at least 1".into()),
        Ok(v) => Ok(v),
        Err(e) => Err(e.to_string()),
    }
}

/// The most episodes `grdc eval --episodes` takes (as `eval.episodes`), and the most a
/// replay records to reach `--episode K`.
pub(crate) const MAX_EPISODES: u64 = grdc_run::train::config::MAX_EVAL_EPISODES;
/// The most episodes `grdc analyse --episodes` records (each is kept whole in memory).
pub(crate) const MAX_ANALYSE_EPISODES: u64 = 1 << 16;
/// The most bootstrap replicates a report draws (each cell keeps one value per replicate).
pub(crate) const MAX_BOOTSTRAP_REPS: u64 = 10_000_000;
/// The most threads a benchmark starts (a pool of 10⁵ takes minutes to start).
pub(crate) const MAX_BENCH_THREADS: u64 = 1024;
/// The longest measurement `--seconds` takes: a day.
pub(crate) const MAX_SECONDS: f64 = 86_400.0;

/// The value parser of a flag that takes 0 up to `MAX` (`bench --threads`, where 0 is
/// rayon's default; `replay --episode`), so that a value whose memory or time no machine
/// has is an error naming the flag rather than an abort or a command that never ends.
pub(crate) fn at_most<const MAX: u64>(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(v) if v as u64 <= MAX => Ok(v),
        Ok(_) => Err(format!("{text} is more than {MAX}, the most this flag takes")),
        Err(e) => Err(e.to_string()),
    }
}

/// The value parser of a count flag with an upper bound: [`count`], then [`at_most`].
pub(crate) fn count_at_most<const MAX: u64>(text: &str) -> Result<usize, String> {
    count::<usize>(text)?;
    at_most::<MAX>(text)
}

/// The value parser of a duration flag in seconds: a finite number `> 0`, at most
/// [`MAX_SECONDS`].
pub(crate) fn seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v > 0.0 && v <= MAX_SECONDS => Ok(v),
        Ok(v) if v > MAX_SECONDS => {
            Err(format!("{v} is more than {MAX_SECONDS} seconds (a day), the most this flag takes"))
        }
        Ok(v) => Err(format!("{v} is not a positive number of seconds")),
        Err(e) => Err(e.to_string()),
    }
}

/// A write to standard output failed. When its reader has gone (a closed pipe), the
/// command stops and exits quietly with success, as Unix filters do; any other failure (a
/// full disk behind a redirection) is reported like every other error.
#[derive(Debug)]
pub(crate) struct StdoutError(pub(crate) std::io::Error);

impl std::fmt::Display for StdoutError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot write to standard output: {}", self.0)
    }
}

impl std::error::Error for StdoutError {}

/// Whether `e` is a write to standard output whose reader has gone.
fn is_closed_stdout(e: &anyhow::Error) -> bool {
    e.chain().any(|cause| {
        cause
            .downcast_ref::<StdoutError>()
            .is_some_and(|s| s.0.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// The exit status of a command a signal stopped early (it has said so already).
fn interrupted_status(e: &anyhow::Error) -> Option<u8> {
    e.downcast_ref::<interrupt::Interrupted>().map(|i| i.status)
}

/// The error and its causes joined by `: `, each cause left out when the text so far
/// already holds it: the library errors' messages are whole sentences that include their
/// source (`{path}: {source}`), so `{:#}` would print an I/O error twice.
fn chain_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bench { what } => match what {
            BenchCommand::Env(args) => bench_env::run(&args),
            BenchCommand::Nn(args) => bench_nn::run(&args),
            BenchCommand::Train(args) => bench_train::run(&args),
        },
        Command::Train(args) => train::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::List(args) => list::run(&args),
        Command::Report(args) => report::run(&args),
        Command::Sweep(args) => sweep::run(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Analyse(args) => analyse::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if is_closed_stdout(&e) => ExitCode::SUCCESS,
        Err(e) => match interrupted_status(&e) {
            Some(status) => ExitCode::from(status),
            None => {
                errln!("error: {}", chain_text(&e));
                ExitCode::from(2)
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cause_already_in_the_message_is_printed_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(io).context("x.toml: no such file").context("cannot load");
        assert_eq!(chain_text(&e), "cannot load: x.toml: no such file");
        let e = anyhow::anyhow!("inner").context("outer");
        assert_eq!(chain_text(&e), "outer: inner");
    }
}
