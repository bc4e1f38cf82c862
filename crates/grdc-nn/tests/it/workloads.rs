//! The benchmark workloads run and learn (a few steps reduce the W2 loss).

use grdc_nn::workloads::{W1, W2, W3, Workload, measure};

#[test]
fn w2_loss_decreases_and_sharding_matches_one_shard() {
    let mut w = W2::new(3, 2);
    let first = w.step();
    let mut last = first;
    for _ in 0..20 {
        last = w.step();
    }
    assert!(last.is_finite() && last < first, "loss {first} -> {last}");
    // 1 shard and 4 shards give the same loss up to rounding.
    let l1 = W2::new(4, 1).loss_and_grads();
    let l4 = W2::new(4, 4).loss_and_grads();
    assert!((l1 - l4).abs() < 1e-5 * l1.abs().max(1.0), "{l1} vs {l4}");
}

#[test]
fn w1_w3_run_and_measure_reports() {
    let mut w1 = W1::new(1);
    assert!(w1.step().is_finite());
    let mut w3 = W3::new(1, 2);
    assert!(w3.step() > 0.0);
    let t = measure(Workload::W1, 1, 3, 1);
    assert_eq!(t.iters, 3);
    assert!(t.p10_ms <= t.median_ms && t.median_ms <= t.p90_ms);
    assert_eq!(Workload::parse("W2"), Some(Workload::W2));
    assert_eq!(Workload::parse("w4"), None);
}
