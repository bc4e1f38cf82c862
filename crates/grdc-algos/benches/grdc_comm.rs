//! GRDC's per-step communication cost against dense all-to-all attention, spec §6.
//!
//! For `n` agents of one env (`H = 64`): GRDC = interaction attention over sparse neighbour
//! lists (`b_g = 6` random neighbours per agent, eq. 1) + same-role edge construction +
//! intra-role attention (groups of `b_ρ = 8` agents, eq. 3); the baseline is one dense
//! masked attention over all `n × n` pairs with its Q/K/V projections (TarMAC-style
//! all-to-all). Inference tapes, one thread.
//!
//! `cargo bench -p grdc-algos --bench grdc_comm`

use std::sync::Arc;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use grdc_algos::ModelConfig;
use grdc_algos::grdc::graph::{RoleBuckets, same_role_edges};
use grdc_algos::grdc::{GrdcActor, GrdcConfig};
use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{MaskedAttention, ParamStore, Tape, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const H: usize = 64;
const NEIGHBOURS: usize = 6;
const GROUP: usize = 8;

fn neighbour_lists(n: usize, rng: &mut ChaCha8Rng) -> EdgeList {
    let mut el = EdgeList::new();
    for i in 0..n {
        let mut picked = Vec::with_capacity(NEIGHBOURS);
        while picked.len() < NEIGHBOURS.min(n - 1) {
            let j = rng.random_range(0..n);
            if j != i && !picked.contains(&j) {
                picked.push(j);
            }
        }
        picked.iter().for_each(|&j| el.push(j as u32));
        el.end_row();
    }
    el
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("grdc_comm");
    group.sample_size(20);
    group.warm_up_time(std::time::Duration::from_millis(300));
    group.measurement_time(std::time::Duration::from_secs(2));
    for n in [8usize, 32, 128, 512] {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let k = (n / GROUP).max(10);
        let cfg = GrdcConfig { prototypes: k, ..Default::default() };
        let model = ModelConfig { hidden: H, ..Default::default() };
        let mut store = ParamStore::new();
        let actor = GrdcActor::new(&mut store, 8, 5, &model, &cfg, &mut rng);
        let dense = MaskedAttention::new(&mut store, "dense", H, H, &mut rng);
        let h: Vec<f32> = (0..n * H).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect();
        let graph = Arc::new(neighbour_lists(n, &mut rng));
        let labels: Vec<u32> = (0..n).map(|i| (i / GROUP) as u32).collect();
        let mut onehot = vec![0.0f32; n * k];
        for (i, &r) in labels.iter().enumerate() {
            onehot[i * k + r as usize] = 1.0;
        }
        let alive = vec![1.0f32; n];
        let mut full = Tensor::full([1, n, n], 1.0);
        for i in 0..n {
            full.data_mut()[i * n + i] = 0.0;
        }
        let mut buckets = RoleBuckets::default();
        let mut comm = EdgeList::new();
        group.bench_with_input(BenchmarkId::new("grdc_sparse", n), &n, |b, _| {
            b.iter(|| {
                let mut tape = Tape::inference(&store);
                let hv = tape.constant_slice([n, H], &h);
                let (x, _) = actor.interaction_context(&mut tape, hv, &graph).expect("graph");
                let roles = tape.constant_slice([n, k], &onehot);
                same_role_edges(1, n, k, &labels, &alive, &mut buckets, &mut comm);
                let edges = Arc::new(std::mem::take(&mut comm));
                let (beta, _) = actor.intra_role_message(&mut tape, hv, roles, &edges);
                let out = (tape.data(x)[0], tape.data(beta)[0]);
                comm = Arc::try_unwrap(edges).unwrap_or_default();
                out
            })
        });
        group.bench_with_input(BenchmarkId::new("dense_all_to_all", n), &n, |b, _| {
            b.iter(|| {
                let mut tape = Tape::inference(&store);
                let hv = tape.constant_slice([1, n, H], &h);
                let m = tape.constant(&full);
                // The generic masked attention (the fused layer op is limited to 64 agents).
                let qkv = dense.qkv.forward(&mut tape, hv);
                let p = tape.split(qkv, &[H, H, H], 2);
                let (out, _) = tape.masked_attention(p[0], p[1], p[2], Some(m), dense.scale);
                tape.data(out)[0]
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
