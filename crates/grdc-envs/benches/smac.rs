//! Env-steps per second of the SMACv2 simulator, one env and batched, with uniformly random
//! available actions drawn every step (as the SMAX peer benchmark does).
//!
//! `cargo bench -p grdc-envs --bench smac`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grdc_envs::rng::{self, domain};
use grdc_envs::{VecEnvApi, make};

fn bench_scenario(c: &mut Criterion, name: &str, batches: &[usize]) {
    let mut g = c.benchmark_group(format!("smac_step/{name}"));
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    for &b in batches {
        let mut env: Box<dyn VecEnvApi> =
            make(name, &toml::Table::new(), b, 7, domain::ENV).expect("registered");
        let n = env.spec().n_agents;
        let mut acts = vec![0u32; b * n];
        let mut r = rng::stream(7, domain::ACTION, 0);
        g.throughput(Throughput::Elements(b as u64));
        g.bench_function(format!("B={b}"), |bench| {
            bench.iter(|| {
                env.scripted_actions("random", &mut r, &mut acts).unwrap();
                env.step(black_box(&acts)).unwrap();
            })
        });
    }
    g.finish();
}

fn smac(c: &mut Criterion) {
    bench_scenario(c, "protoss_5_vs_5", &[1, 512]);
    bench_scenario(c, "protoss_10_vs_10", &[1, 256]);
    bench_scenario(c, "protoss_20_vs_20", &[1, 256]);
    bench_scenario(c, "terran_10_vs_10", &[1]);
    bench_scenario(c, "zerg_10_vs_10", &[1]);
    bench_scenario(c, "terran_20_vs_23", &[1]);
}

criterion_group!(benches, smac);
criterion_main!(benches);
