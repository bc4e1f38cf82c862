//! `grdc sweep`: expand an experiment file's `[sweep]` (methods × tasks × seeds) into
//! independent `grdc train` jobs for Slurm, Ray or a shell.

use std::path::PathBuf;

use anyhow::Context;
use grdc_run::sweep::{Emit, SweepPlan, emit};

/// Output format.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum EmitKind {
    /// A Slurm job-array script (`sbatch FILE`).
    Slurm,
    /// A Python script submitting Ray jobs (`python FILE`).
    Ray,
    /// A bash script with one command per line.
    Shell,
}

/// Arguments of `grdc sweep`.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Experiment file with a `[sweep]` table.
    pub file: PathBuf,
    /// What to emit.
    #[arg(long, value_enum)]
    pub emit: EmitKind,
    /// Write the script here instead of stdout.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The grdc executable the jobs call.
    #[arg(long, default_value = "grdc")]
    pub grdc: String,
}

/// Expand and emit.
pub fn run(args: &SweepArgs) -> anyhow::Result<()> {
    let plan = SweepPlan::from_file(&args.file, &args.grdc)?;
    crate::train::check_jobs(plan.jobs.iter().map(|j| (j, &j.argv[2..])))?;
    let kind = match args.emit {
        EmitKind::Slurm => Emit::Slurm,
        EmitKind::Ray => Emit::Ray,
        EmitKind::Shell => Emit::Shell,
    };
    let text = emit(&plan, kind);
    match &args.out {
        None => out!("{text}"),
        Some(path) => {
            grdc_run::atomic::atomic_write(path, text.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            make_executable(path).with_context(|| format!("chmod +x {}", path.display()))?;
            errln!("{} jobs written to {}", plan.jobs.len(), path.display());
        }
    }
    Ok(())
}

#[cfg(unix)]
fn make_executable(path: &std::path::Path) -> std::io::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let mut p = std::fs::metadata(path)?.permissions();
    p.set_mode(p.mode() | 0o111);
    std::fs::set_permissions(path, p)
}

#[cfg(not(unix))]
fn make_executable(_path: &std::path::Path) -> std::io::Result<()> {
    Ok(())
}
