//! `grdc analyse`: role figures (heat map, prototype PCA, per-role actions) of a run.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use grdc_run::analyse;

/// Options of `grdc analyse`.
#[derive(Args, Debug)]
pub struct AnalyseArgs {
    /// A run directory (`eval/roles.jsonl`, `checkpoints/`, `replays/*.json`).
    pub run: PathBuf,
    /// Output directory (default: `RUN/analysis`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Run `grdc analyse`.
pub fn run(args: &AnalyseArgs) -> Result<()> {
    let out = args.out.clone().unwrap_or_else(|| args.run.join("analysis"));
    for f in analyse::analyse_run(&args.run, &out)? {
        println!("{}", f.display());
    }
    Ok(())
}
