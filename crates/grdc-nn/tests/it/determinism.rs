//! Same inputs ⇒ bit-identical outputs and gradients for 1 or 2 threads.

use grdc_nn::workloads::{W1, W2, W3};

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool")
}

fn grads_bits(store: &grdc_nn::ParamStore, grads: &grdc_nn::Grads) -> Vec<u32> {
    store
        .ids()
        .flat_map(|id| grads.get(id).expect("every parameter has a gradient").data().to_vec())
        .map(f32::to_bits)
        .collect()
}

#[test]
fn training_step_is_bitwise_identical_for_1_and_2_threads() {
    let run = |threads: usize| {
        pool(threads).install(|| {
            let mut w = W2::new(7, 2);
            let l1 = w.step();
            let l2 = w.loss_and_grads();
            let params: Vec<u32> = w
                .store()
                .ids()
                .flat_map(|id| w.store().get(id).data().to_vec())
                .map(f32::to_bits)
                .collect();
            (l1.to_bits(), l2.to_bits(), grads_bits(w.store(), w.grads()), params)
        })
    };
    let a = run(1);
    let b = run(2);
    assert_eq!(a.0, b.0, "first loss");
    assert_eq!(a.1, b.1, "second loss");
    assert!(a.2 == b.2, "gradients differ between 1 and 2 threads");
    assert!(a.3 == b.3, "parameters differ between 1 and 2 threads");
    assert_eq!(a, run(2), "a second 2-thread run differs");
}

#[test]
fn attention_step_is_bitwise_identical_for_1_and_2_threads() {
    let run = |threads: usize| {
        pool(threads).install(|| {
            let mut w = W3::new(3, 4);
            let l = w.step();
            let g: Vec<u32> = w
                .grads()
                .touched_ids()
                .flat_map(|id| w.grads().get(id).expect("g").data().to_vec())
                .map(f32::to_bits)
                .collect();
            (l.to_bits(), g)
        })
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn rollout_is_deterministic() {
    let run = || {
        let mut w = W1::new(5);
        let sums: Vec<u32> = (0..3).map(|_| w.step().to_bits()).collect();
        (sums, w.actions.clone())
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    assert!(a.1.iter().all(|&x| (x as usize) < grdc_nn::workloads::ACTIONS));
}
