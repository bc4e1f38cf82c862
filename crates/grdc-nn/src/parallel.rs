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
        let shards = shards(total, count);
        if self.slots.len() < count {
            self.slots.resize_with(count, Default::default);
        }
        let results: Vec<(f32, S)> = self.slots[..count]
            .par_iter_mut()
            .zip(shards.par_iter())
            .map(|((arena, g), shard)| {
                g.zero();
                let mut tape = Tape::with_arena(store, std::mem::take(arena), Mode::Train);
                let (loss, stats) = f(&mut tape, shard);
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
