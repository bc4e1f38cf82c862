//! `grdc bench nn`: median times of the engine workloads W1–W3 (`grdc_nn::workloads`).
//!
//! Each measurement builds a rayon pool with `--threads` threads, warms up, then times
//! `--iters` calls and reports the median and the 10th/90th percentiles in milliseconds.

use anyhow::bail;
use grdc_nn::workloads::{self, Workload};

/// Arguments of `grdc bench nn`.
#[derive(clap::Args)]
pub struct BenchNnArgs {
    /// Workloads: `w1`, `w2`, `w3` (comma-separated) or `all`.
    #[arg(long, value_delimiter = ',', default_value = "all")]
    workload: Vec<String>,
    /// Rayon threads, e.g. `1,2` (1 to 1024).
    #[arg(long, value_delimiter = ',', default_value = "2", value_parser = crate::count_at_most::<{ crate::MAX_BENCH_THREADS }>)]
    threads: Vec<usize>,
    /// Timed calls per measurement (default: 2000 for W1, 200 for W2, 1000 for W3).
    #[arg(long, value_parser = crate::count::<usize>)]
    iters: Option<usize>,
    /// Repetitions of every measurement (the medians of all are printed).
    #[arg(long, default_value_t = 1, value_parser = crate::count::<usize>)]
    repeat: usize,
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    json: bool,
}

fn parse_workloads(names: &[String]) -> anyhow::Result<Vec<Workload>> {
    let mut out = Vec::new();
    for n in names {
        if n.eq_ignore_ascii_case("all") {
            out.extend(Workload::ALL);
        } else if let Some(w) = Workload::parse(n) {
            out.push(w);
        } else {
            bail!("--workload: unknown workload {n:?} (expected w1, w2, w3 or all)");
        }
    }
    Ok(out)
}

/// Run the benchmark and print its figures.
pub fn run(args: &BenchNnArgs) -> anyhow::Result<()> {
    let ws = parse_workloads(&args.workload)?;
    if !args.json {
        outln!(
            "{:<8} {:>7} {:>11} {:>9} {:>9} {:>9} {:>7}",
            "workload",
            "threads",
            "median_ms",
            "p10_ms",
            "p90_ms",
            "cpu_ms",
            "iters"
        );
    }
    for _ in 0..args.repeat {
        for &w in &ws {
            for &threads in &args.threads {
                let iters = args.iters.unwrap_or(w.default_iters());
                let t = workloads::measure(w, threads, iters, (iters / 10).max(2));
                if args.json {
                    let v = serde_json::json!({
                        "workload": w.name(),
                        "threads": threads,
                        "median_ms": t.median_ms,
                        "p10_ms": t.p10_ms,
                        "p90_ms": t.p90_ms,
                        "iters": t.iters,
                        "cpu_ms": t.cpu_ms,
                    });
                    outln!("{v}");
                } else {
                    outln!(
                        "{:<8} {:>7} {:>11.4} {:>9.4} {:>9.4} {:>9.4} {:>7}",
                        w.name(),
                        threads,
                        t.median_ms,
                        t.p10_ms,
                        t.p90_ms,
                        t.cpu_ms.unwrap_or(f64::NAN),
                        t.iters
                    );
                }
            }
        }
    }
    Ok(())
}
