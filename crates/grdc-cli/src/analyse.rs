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
    /// Greedy episodes of the newest checkpoint recorded for the per-role action
    /// distributions when `RUN/replays/` holds no episode with roles (GRDC runs; at most 2¹⁶).
    #[arg(long, value_name = "K", default_value_t = 8, value_parser = crate::count_at_most::<{ crate::MAX_ANALYSE_EPISODES }>)]
    pub episodes: usize,
    /// Record no episodes: the per-role action distributions come from `replays/` only.
    #[arg(long)]
    pub no_record: bool,
}

/// Run `grdc analyse`.
pub fn run(args: &AnalyseArgs) -> Result<()> {
    // A run directory gets `analysis/` inside; a telemetry file gets it beside itself.
    let default_out = || match args.run.is_file() {
        true => args.run.parent().unwrap_or(std::path::Path::new(".")).join("analysis"),
        false => args.run.join("analysis"),
    };
    let out = args.out.clone().unwrap_or_else(default_out);
    let record = if args.no_record { 0 } else { args.episodes };
    let analysis = analyse::analyse_run(&args.run, &out, record)?;
    for f in &analysis.written {
        outln!("{}", f.display());
    }
    if let Some(note) = analysis.pca.and_then(analyse::PcaFit::note) {
        outln!("prototype PCA: {note}: fewer than two prototypes are active");
    }
    match &analysis.actions {
        analyse::ActionSource::Replays(n) => {
            outln!("per-role actions: {n} episodes of {}", args.run.join("replays").display());
        }
        analyse::ActionSource::Recorded(n, dir) => outln!(
            "per-role actions: {n} greedy episodes of {} (recorded, not saved)",
            dir.display()
        ),
        analyse::ActionSource::None => outln!(
            "per-role actions: none (no episode with roles: a GRDC run's checkpoint or \
             replays recorded with `grdc replay RUN --policy checkpoint --json RUN/replays/ep0.json`)"
        ),
    }
    Ok(())
}
