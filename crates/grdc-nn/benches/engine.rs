//! Criterion benches of the engine workloads W1–W3 (`grdc_nn::workloads`) with 1 and 2
//! rayon threads. Run: `cargo bench -p grdc-nn --bench engine`.

use criterion::{Criterion, criterion_group, criterion_main};
use grdc_nn::workloads::{W1, W2, W3};

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool")
}

fn workloads(c: &mut Criterion) {
    for threads in [1, 2] {
        let p = pool(threads);
        let mut w1 = W1::new(0);
        c.bench_function(&format!("w1_rollout/threads={threads}"), |b| {
            b.iter(|| p.install(|| w1.step()))
        });
        let mut w2 = W2::new(1, 2);
        c.bench_function(&format!("w2_train_minibatch/threads={threads}"), |b| {
            b.iter(|| p.install(|| w2.step()))
        });
        let mut w3 = W3::new(2, 2);
        c.bench_function(&format!("w3_attention/threads={threads}"), |b| {
            b.iter(|| p.install(|| w3.step()))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = workloads
}
criterion_main!(benches);
