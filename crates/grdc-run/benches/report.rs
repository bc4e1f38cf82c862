//! Cost of the reporting statistics and of metric logging.
//!
//! `cargo bench -p grdc-run --bench report`

use criterion::{Criterion, criterion_group, criterion_main};
use grdc_run::metrics::{LoggerPaths, MetricsLogger, Row, keys};
use grdc_run::stats::{self, Bootstrap};

/// Table-1-sized data: 11 tasks × 10 seeds of normalised scores.
fn table_scores() -> Vec<Vec<f64>> {
    (0..11).map(|t| (0..10).map(|s| ((t * 37 + s * 11) % 100) as f64 / 100.0).collect()).collect()
}

fn bench_bootstrap(c: &mut Criterion) {
    let scores = table_scores();
    let cfg = Bootstrap { reps: 50_000, seed: 0 };
    c.bench_function("stratified_bootstrap_iqm_11x10_50k", |b| {
        b.iter(|| stats::stratified_bootstrap(&scores, stats::Aggregate::Iqm, cfg))
    });
    use stats::Aggregate::{Iqm, Mean, Median, OptimalityGap};
    let four = [Iqm, Median, Mean, OptimalityGap(1.0)];
    c.bench_function("stratified_bootstrap_4_aggregates_11x10_50k", |b| {
        b.iter(|| stats::stratified_bootstrap_all(&scores, &four, cfg))
    });
    let other: Vec<Vec<f64>> = scores.iter().map(|t| t.iter().map(|v| v * 0.9).collect()).collect();
    let cfg = Bootstrap { reps: 2_000, seed: 0 };
    c.bench_function("probability_of_improvement_11x10_2k", |b| {
        b.iter(|| stats::probability_of_improvement(&scores, &other, cfg))
    });
}

fn bench_logger(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let paths = LoggerPaths {
        dir: dir.path().to_path_buf(),
        tfevents: Some(dir.path().join("events.out.tfevents.0.bench")),
    };
    let mut log = MetricsLogger::create(&paths, &[], 0.0).expect("logger");
    let mut step = 0u64;
    c.bench_function("metrics_log_row_16_keys", |b| {
        b.iter(|| {
            step += 1;
            let mut row = Row::new(step);
            for k in &keys::STANDARD[1..17] {
                row.set(k, step as f64 * 0.5);
            }
            log.log(&row, 0.0).expect("log");
        })
    });
}

criterion_group!(benches, bench_bootstrap, bench_logger);
criterion_main!(benches);
