//! `grdc`: train, evaluate, report, analyse, replay and benchmark cooperative MARL methods.

mod bench_env;
mod bench_nn;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Graph-driven role discovery and communication for cooperative multi-agent RL.
#[derive(Parser)]
#[command(name = "grdc", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure throughput (environments, engine workloads, end-to-end training).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Env-steps per second of a registered environment under random actions.
    Env(bench_env::BenchEnvArgs),
    /// Median time of the engine workloads W1–W3.
    Nn(bench_nn::BenchNnArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bench { what } => match what {
            BenchCommand::Env(args) => bench_env::run(&args),
            BenchCommand::Nn(args) => bench_nn::run(&args),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
