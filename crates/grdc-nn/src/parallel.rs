//! Deterministic data parallelism: split a minibatch into a fixed number of shards, run
//! forward + backward of each shard on its own tape (in parallel on the rayon pool), and sum
//! the shard gradients in shard order.
//!
//! The result depends on the number of shards, never on the number of threads or on
//! scheduling: with `n` shards the gradients are bit-identical for 1, 2 or 16 threads.

use std::ops::Range;

use rayon::prelude::*;

use crate::params::{Grads, ParamStore};
use crate::tape::{Arena, Mode, Tape, Var};

/// One shard of a minibatch of `total` items.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Shard {
    /// Index of the shard.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
    /// The items of this shard.
    pub range: Range<usize>,
    /// Items in the whole minibatch.
    pub total: usize,
}

impl Shard {
    /// `len(range) / total`: the weight of a per-shard mean in the minibatch mean.
    pub fn weight(&self) -> f32 {
        self.range.len() as f32 / self.total as f32
    }

    /// Number of items in the shard.
    pub fn len(&self) -> usize {
        self.range.len()
    }

    /// True for an empty shard.
    pub fn is_empty(&self) -> bool {
        self.range.is_empty()
    }
}

/// Split `0..total` into `count` contiguous shards whose sizes differ by at most one.
pub fn shards(total: usize, count: usize) -> Vec<Shard> {
    assert!(count > 0, "shards: count must be positive");
    let base = total / count;
    let extra = total % count;
    let mut start = 0;
    (0..count)
        .map(|index| {
            let len = base + usize::from(index < extra);
            let s = Shard { index, count, range: start..start + len, total };
            start += len;
            s
        })
        .collect()
}

/// Reusable per-shard buffers (arenas and gradients) for [`DataParallel::run`].
#[derive(Debug, Default)]
pub struct DataParallel {
    slots: Vec<(Arena, Grads)>,
}

impl DataParallel {
    /// No buffers yet; they grow on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Run `f` on every shard of `0..total` split `count` ways and sum the gradients into
    /// `grads` (which is zeroed first).
    ///
    /// `f(tape, shard)` builds the forward pass of the shard and returns `(loss, stats)`,
    /// where `loss` is the **mean** over the shard's items; it is back-propagated with seed
    /// `shard.weight()`, so the summed gradient is that of the minibatch mean. Returns the
    /// weighted total loss and the stats in shard order.
    pub fn run<S, F>(
        &mut self,
        store: &ParamStore,
        total: usize,
        count: usize,
        grads: &mut Grads,
        f: F,
    ) -> (f32, Vec<S>)
    where
        S: Send,
        F: Fn(&mut Tape<'_>, &Shard) -> (Var, S) + Sync,
    {
        self.run_pooled(store, total, count, grads, f, |_: &[(Var, S)]| (), |_, _, part, _| part)
    }

    /// [`Self::run`] for a loss that needs statistics of the whole minibatch (e.g. a function
    /// of a mean over all shards' items), in two phases with every shard's tape kept alive:
    ///
    /// 1. `forward(tape, shard)` builds the shard's forward pass and returns its part `P`
    ///    (its variables and partial statistics);
    /// 2. `pool(parts)` combines the parts, in shard order, into `G`;
    /// 3. `finish(tape, shard, part, pooled)` adds what depends on `G` and returns
    ///    `(loss, stats)` as for [`Self::run`]; the loss is back-propagated with seed
    ///    `shard.weight()`.
    ///
    /// The result depends on the number of shards, never on the number of threads.
    #[allow(clippy::too_many_arguments)]
    pub fn run_pooled<P, G, S, F, C, H>(
        &mut self,
        store: &ParamStore,
        total: usize,
        count: usize,
        grads: &mut Grads,
        forward: F,
        pool: C,
        finish: H,
    ) -> (f32, Vec<S>)
    where
        P: Send,
        G: Sync,
        S: Send,
        F: Fn(&mut Tape<'_>, &Shard) -> P + Sync,
        C: FnOnce(&[P]) -> G,
        H: Fn(&mut Tape<'_>, &Shard, P, &G) -> (Var, S) + Sync,
    {
        let shards = shards(total, count);
        if self.slots.len() < count {
            self.slots.resize_with(count, Default::default);
        }
        let (tapes, parts): (Vec<Tape<'_>>, Vec<P>) = self.slots[..count]
            .par_iter_mut()
            .zip(shards.par_iter())
            .map(|((arena, _), shard)| {
                let mut tape = Tape::with_arena(store, std::mem::take(arena), Mode::Train);
                let part = forward(&mut tape, shard);
                (tape, part)
            })
            .unzip();
        let pooled = pool(&parts);
        let results: Vec<(f32, S)> = self.slots[..count]
            .par_iter_mut()
            .zip(shards.par_iter())
            .zip(tapes.into_par_iter().zip(parts.into_par_iter()))
            .map(|(((arena, g), shard), (mut tape, part))| {
                g.zero();
                let (loss, stats) = finish(&mut tape, shard, part, &pooled);
                let w = shard.weight();
                let l = tape.item(loss) * w;
                tape.backward(loss, w, g);
                *arena = tape.into_arena();
                (l, stats)
            })
            .collect();
        grads.zero();
        let mut total_loss = 0.0f32;
        for (arena_grads, _) in self.slots[..count].iter().map(|(_, g)| g).zip(0..) {
            grads.add_assign(arena_grads);
        }
        let mut stats = Vec::with_capacity(count);
        for (l, s) in results {
            total_loss += l;
            stats.push(s);
        }
        (total_loss, stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// Gradient of `(mean_i d_i · θ)²` over 10 items with `count` shards and `threads`
    /// threads: the square of a minibatch mean is not a mean of per-shard losses, so the
    /// shards pool their sums first (the detached `2·M` times each shard's sum).
    fn pooled_square(count: usize, threads: usize) -> Vec<u32> {
        let mut store = ParamStore::new();
        let theta = store.add("theta", Tensor::from_vec([3, 1], vec![0.3, -0.7, 1.1]));
        let data: Vec<f32> = (0..30).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.1).collect();
        let total = 10;
        let mut grads = Grads::new();
        let mut dp = DataParallel::new();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            dp.run_pooled(
                &store,
                total,
                count,
                &mut grads,
                |tape, shard| {
                    let d = &data[shard.range.start * 3..shard.range.end * 3];
                    let d = tape.constant_slice([shard.len(), 3], d);
                    let t = tape.param(theta);
                    let y = tape.matmul(d, t);
                    let s = tape.sum(y);
                    (s, f64::from(tape.item(s)))
                },
                |parts| parts.iter().map(|p| p.1).sum::<f64>() / total as f64,
                |tape, shard, (s, _), mean| {
                    let k = 2.0 * *mean as f32 / total as f32 / shard.weight();
                    (tape.scale(s, k), ())
                },
            )
        });
        grads.get(theta).unwrap().data().iter().map(|g| g.to_bits()).collect()
    }

    #[test]
    fn pooled_statistics_give_the_whole_minibatch_gradient_for_any_thread_count() {
        let one: Vec<f32> = pooled_square(1, 1).into_iter().map(f32::from_bits).collect();
        // By hand: M = Σ_i d_i·θ / 10, ∂M²/∂θ = 2M·Σ_i d_i / 10.
        let data: Vec<f32> = (0..30).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.1).collect();
        let theta = [0.3f32, -0.7, 1.1];
        let m: f32 = data
            .chunks(3)
            .map(|d| d[0] * theta[0] + d[1] * theta[1] + d[2] * theta[2])
            .sum::<f32>()
            / 10.0;
        for c in 0..3 {
            let col: f32 = data.chunks(3).map(|d| d[c]).sum();
            let expect = 2.0 * m * col / 10.0;
            assert!((one[c] - expect).abs() < 1e-5, "θ_{c}: {} vs {expect}", one[c]);
        }
        let four: Vec<f32> = pooled_square(4, 1).into_iter().map(f32::from_bits).collect();
        for (a, b) in one.iter().zip(&four) {
            assert!((a - b).abs() < 1e-5, "4 shards: {b} vs {a}");
        }
        assert_eq!(pooled_square(4, 1), pooled_square(4, 2), "thread count changed the bits");
    }
}
