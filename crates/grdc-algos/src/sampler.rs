//! Recurrent minibatches: chunks `(env, t0 .. t0 + L)` for all agents of an env together.
//!
//! Communication methods couple the agents of an env, so a training sample is a whole env's
//! team over `L` consecutive steps. A rollout of `T` steps × `B` envs yields `B·⌈T/L⌉` chunks;
//! the last chunk of each env is shorter when `L ∤ T` and is padded (its `valid` mask is 0 on
//! the padded steps). Each epoch shuffles the chunks with the sampler's own stream and splits
//! them into `M` equal minibatches.

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

/// An impossible minibatch split.
#[derive(Debug, Error, PartialEq)]
pub enum SplitError {
    /// The chunk count is not a multiple of the minibatch count.
    #[error(
        "cannot split {chunks} chunks ({num_envs} envs × ⌈{t_len} steps / chunk length {chunk_len}⌉) into {minibatches} equal minibatches"
    )]
    Uneven {
        /// Number of chunks.
        chunks: usize,
        /// Envs per rollout.
        num_envs: usize,
        /// Rollout length.
        t_len: usize,
        /// Chunk length.
        chunk_len: usize,
        /// Requested minibatches.
        minibatches: usize,
    },
    /// A size is zero.
    #[error("rollout length, env count, chunk length and minibatch count must all be positive")]
    Zero,
}

/// One chunk: env `env`, steps `t0 .. t0 + len` (`len ≤ L`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chunk {
    /// Env index in the rollout.
    pub env: usize,
    /// First step.
    pub t0: usize,
    /// Number of real (unpadded) steps.
    pub len: usize,
}

/// Shuffles chunks into minibatches; owns no randomness (the caller passes its stream).
#[derive(Debug, Clone)]
pub struct ChunkSampler {
    canonical: Vec<Chunk>,
    chunks: Vec<Chunk>,
    chunk_len: usize,
    minibatches: usize,
}

impl ChunkSampler {
    /// Chunks of length `chunk_len` over a `[T = t_len, B = num_envs]` rollout, split into
    /// `minibatches` minibatches per epoch.
    pub fn new(
        t_len: usize,
        num_envs: usize,
        chunk_len: usize,
        minibatches: usize,
    ) -> Result<Self, SplitError> {
        if t_len == 0 || num_envs == 0 || chunk_len == 0 || minibatches == 0 {
            return Err(SplitError::Zero);
        }
        let per_env = t_len.div_ceil(chunk_len);
        let total = per_env * num_envs;
        if !total.is_multiple_of(minibatches) {
            return Err(SplitError::Uneven {
                chunks: total,
                num_envs,
                t_len,
                chunk_len,
                minibatches,
            });
        }
        let mut chunks = Vec::with_capacity(total);
        for env in 0..num_envs {
            for k in 0..per_env {
                let t0 = k * chunk_len;
                chunks.push(Chunk { env, t0, len: chunk_len.min(t_len - t0) });
            }
        }
        Ok(Self { canonical: chunks.clone(), chunks, chunk_len, minibatches })
    }

    /// Chunk length `L`.
    pub fn chunk_len(&self) -> usize {
        self.chunk_len
    }

    /// Chunks per minibatch.
    pub fn chunks_per_minibatch(&self) -> usize {
        self.chunks.len() / self.minibatches
    }

    /// Number of minibatches per epoch.
    pub fn minibatches(&self) -> usize {
        self.minibatches
    }

    /// Shuffle for a new epoch (Fisher–Yates on the caller's stream), always starting from
    /// the canonical `(env, t0)` order so the permutation depends on the stream only (a
    /// resumed run reproduces it from the saved stream).
    pub fn shuffle(&mut self, rng: &mut ChaCha8Rng) {
        self.chunks.copy_from_slice(&self.canonical);
        self.chunks.shuffle(rng);
    }

    /// Minibatch `m` of the current epoch.
    pub fn minibatch(&self, m: usize) -> &[Chunk] {
        let k = self.chunks_per_minibatch();
        &self.chunks[m * k..(m + 1) * k]
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop, clippy::useless_vec)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn covers_every_step_exactly_once() {
        let mut s = ChunkSampler::new(25, 4, 10, 3).unwrap();
        s.shuffle(&mut ChaCha8Rng::seed_from_u64(3));
        let mut seen = vec![0u8; 25 * 4];
        for m in 0..s.minibatches() {
            for c in s.minibatch(m) {
                for t in c.t0..c.t0 + c.len {
                    seen[t * 4 + c.env] += 1;
                }
            }
        }
        assert!(seen.iter().all(|&c| c == 1));
    }

    #[test]
    fn last_chunk_is_short() {
        let s = ChunkSampler::new(25, 1, 10, 1).unwrap();
        let lens: Vec<_> = s.minibatch(0).iter().map(|c| c.len).collect();
        assert_eq!(lens, vec![10, 10, 5]);
    }

    #[test]
    fn uneven_split_is_an_error() {
        let e = ChunkSampler::new(25, 2, 10, 4).unwrap_err();
        assert!(matches!(e, SplitError::Uneven { chunks: 6, minibatches: 4, .. }));
        assert!(e.to_string().contains("6 chunks"));
    }

    #[test]
    fn shuffle_is_deterministic() {
        let mut a = ChunkSampler::new(20, 8, 10, 2).unwrap();
        let mut b = a.clone();
        a.shuffle(&mut ChaCha8Rng::seed_from_u64(9));
        b.shuffle(&mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(a.minibatch(0), b.minibatch(0));
    }

    fn order(s: &ChunkSampler) -> Vec<Chunk> {
        (0..s.minibatches()).flat_map(|m| s.minibatch(m).to_vec()).collect()
    }

    #[test]
    fn shuffle_permutes_the_chunks_and_each_epoch_differs() {
        // 8 envs × 2 chunks = 16 chunks: a random permutation is the identity (or repeats
        // another) with probability 1/16! ≈ 5e-14, and the seeds are fixed anyway.
        let fresh = ChunkSampler::new(20, 8, 10, 2).unwrap();
        let canonical = order(&fresh);
        let mut s = fresh.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        s.shuffle(&mut rng);
        let first = order(&s);
        assert_ne!(first, canonical, "the shuffle changes the canonical order");
        let mut sorted = first.clone();
        sorted.sort_by_key(|c| (c.env, c.t0));
        assert_eq!(sorted, canonical, "a permutation of the canonical chunks");
        s.shuffle(&mut rng);
        let second = order(&s);
        assert_ne!(second, first, "successive epochs on one stream differ");
        // Same seed, same order, whatever the sampler shuffled before (it restarts from the
        // canonical order).
        let mut again = fresh.clone();
        again.shuffle(&mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(order(&again), first);
        s.shuffle(&mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(order(&s), first);
    }
}
