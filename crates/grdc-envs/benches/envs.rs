//! Env-step throughput of the particle tasks (and any other registered env named in
//! `GRDC_BENCH_ENVS`, comma-separated): one iteration = one vector step of `B` envs under
//! random actions (pre-drawn for the particle tasks, whose actions are always available).

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use grdc_envs::{registry, rng};

fn bench_envs(c: &mut Criterion) {
    let names = std::env::var("GRDC_BENCH_ENVS").unwrap_or_else(|_| "cn3,cn,pp".to_string());
    let mut group = c.benchmark_group("env_step");
    group.warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    for name in names.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        for b in [1usize, 64, 1024] {
            let mut v = registry::make(name, &toml::Table::new(), b, 0, rng::domain::ENV)
                .unwrap_or_else(|e| panic!("{e}"));
            let n = v.spec().n_agents;
            // 64 pre-drawn joint actions, cycled, so the timing is the env alone.
            let mut arng = rng::stream(0, rng::domain::ACTION, 0);
            let pool: Vec<Vec<u32>> = (0..64)
                .map(|_| {
                    let mut a = vec![0; b * n];
                    v.scripted_actions("random", &mut arng, &mut a).unwrap();
                    a
                })
                .collect();
            // Particle agents always have every action available; other envs draw per step.
            let predrawn = registry::entry(name).unwrap().family == "mpe";
            let mut k = 0;
            let mut fresh = vec![0; b * n];
            group.throughput(Throughput::Elements(b as u64));
            group.bench_with_input(BenchmarkId::new(name, b), &b, |bench, _| {
                bench.iter(|| {
                    if predrawn {
                        k = (k + 1) % pool.len();
                        v.step(black_box(&pool[k])).unwrap();
                    } else {
                        v.scripted_actions("random", &mut arng, &mut fresh).unwrap();
                        v.step(black_box(&fresh)).unwrap();
                    }
                    black_box(v.outputs().reward[0])
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_envs);
criterion_main!(benches);
