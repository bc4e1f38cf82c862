//! The engine benchmark workloads W1–W3 of `specs/framework_bench.md`, shared by the
//! criterion benches and `grdc bench nn`.
//!
//! - **W1** rollout inference, batch 256: obs 30 → Linear 64 + ReLU → GRU cell 64 →
//!   Linear 64 + ReLU → Linear 5 → masked sample (no tape records).
//! - **W2** training minibatch: 256 sequences × 10 steps (2560 samples) of the W1 actor with
//!   episode-start masks, PPO clip + entropy, an MLP critic 60 → 64 → 64 → 1 with a Huber
//!   value loss, backward, grad-norm clip, Adam. Split into `shards` data-parallel shards.
//! - **W3** attention: 256 groups × 8 agents × 64 dims, fused Q/K/V projection, masked
//!   softmax attention with self excluded, `mean(out²)`, backward.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::layers::{Gru, Linear, MaskedAttention, Mlp};
use crate::ops::nn::sample_categorical;
use crate::ops::{Activation, ValueLossConfig};
use crate::optim::{Adam, AdamConfig};
use crate::parallel::DataParallel;
use crate::params::{Grads, ParamStore};
use crate::tape::{Arena, Mode, Tape, Var};
use crate::tensor::{Shape, Tensor};

/// Observation size.
pub const OBS: usize = 30;
/// Hidden size.
pub const HIDDEN: usize = 64;
/// Number of actions.
pub const ACTIONS: usize = 5;
/// Critic state size.
pub const STATE: usize = 60;
/// W1 batch.
pub const W1_BATCH: usize = 256;
/// W2 chunk length.
pub const W2_T: usize = 10;
/// W2 sequences (32 envs × 8 agents).
pub const W2_SEQS: usize = 256;
/// W3 groups, agents, dims.
pub const W3_DIMS: (usize, usize, usize) = (256, 8, 64);

/// The recurrent actor of W1/W2.
#[derive(Clone, Debug)]
pub struct Actor {
    /// `obs → 64`.
    pub fc1: Linear,
    /// GRU 64 → 64.
    pub gru: Gru,
    /// `64 → 64`.
    pub fc2: Linear,
    /// `64 → actions`.
    pub head: Linear,
}

impl Actor {
    /// Register `actor.*` in `store`.
    pub fn new(store: &mut ParamStore, rng: &mut ChaCha8Rng) -> Self {
        let g = 2f32.sqrt();
        Self {
            fc1: Linear::new(store, "actor.fc1", OBS, HIDDEN, g, rng),
            gru: Gru::new(store, "actor.gru", HIDDEN, HIDDEN, rng),
            fc2: Linear::new(store, "actor.fc2", HIDDEN, HIDDEN, g, rng),
            head: Linear::new(store, "actor.head", HIDDEN, ACTIONS, 0.01, rng),
        }
    }

    /// One step.
    ///
    /// # Shapes
    /// `obs [B, OBS]`, `h [B, H]` → `(logits [B, A], h' [B, H])`.
    pub fn step(&self, tape: &mut Tape<'_>, obs: Var, h: Var) -> (Var, Var) {
        let x = self.fc1.forward_act(tape, obs, Activation::Relu);
        let h = self.gru.step(tape, x, h);
        let y = self.fc2.forward_act(tape, h, Activation::Relu);
        (self.head.forward(tape, y), h)
    }

    /// A chunk of `T` steps with episode-start masks.
    ///
    /// # Shapes
    /// `obs [T, B, OBS]`, `h0 [B, H]`, `masks [T, B]` → `logits [T, B, A]`.
    pub fn sequence(&self, tape: &mut Tape<'_>, obs: Var, h0: Var, masks: Var) -> Var {
        let x = self.fc1.forward_act(tape, obs, Activation::Relu);
        let (hs, _) = self.gru.forward_seq(tape, x, h0, Some(masks));
        let y = self.fc2.forward_act(tape, hs, Activation::Relu);
        self.head.forward(tape, y)
    }
}

fn uniform_tensor(shape: impl Into<Shape>, lo: f32, hi: f32, rng: &mut ChaCha8Rng) -> Tensor {
    let shape = shape.into();
    Tensor::from_vec(shape, (0..shape.numel()).map(|_| rng.random_range(lo..hi)).collect())
}

/// W1: batched rollout inference.
pub struct W1 {
    store: ParamStore,
    actor: Actor,
    obs: Tensor,
    avail: Tensor,
    h: Tensor,
    rng: ChaCha8Rng,
    arena: Arena,
    /// Sampled actions of the last step.
    pub actions: Vec<u32>,
    /// Their log-probabilities.
    pub logp: Vec<f32>,
}

impl W1 {
    /// Deterministic parameters and inputs from `seed`.
    pub fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let actor = Actor::new(&mut store, &mut rng);
        let obs = uniform_tensor([W1_BATCH, OBS], -1.0, 1.0, &mut rng);
        let avail = Tensor::from_vec(
            [W1_BATCH, ACTIONS],
            (0..W1_BATCH * ACTIONS).map(|i| if i % 7 == 3 { 0.0 } else { 1.0 }).collect(),
        );
        Self {
            store,
            actor,
            obs,
            avail,
            h: Tensor::zeros([W1_BATCH, HIDDEN]),
            rng,
            arena: Arena::new(),
            actions: vec![0; W1_BATCH],
            logp: vec![0.0; W1_BATCH],
        }
    }

    /// One rollout step; returns the sum of the sampled log-probabilities.
    pub fn step(&mut self) -> f32 {
        let mut tape =
            Tape::with_arena(&self.store, std::mem::take(&mut self.arena), Mode::Inference);
        let obs = tape.constant(&self.obs);
        let h = tape.constant(&self.h);
        let (logits, h2) = self.actor.step(&mut tape, obs, h);
        sample_categorical(
            tape.data(logits),
            Some(self.avail.data()),
            ACTIONS,
            &mut self.rng,
            &mut self.actions,
            &mut self.logp,
        );
        self.h.data_mut().copy_from_slice(tape.data(h2));
        self.arena = tape.into_arena();
        self.logp.iter().sum()
    }
}

/// The W2 minibatch (constant across iterations).
struct W2Data {
    obs: Tensor,     // [T, NB, OBS]
    masks: Tensor,   // [T, NB]
    actions: Tensor, // [T, NB] (as f32)
    logp_old: Tensor,
    adv: Tensor,
    state: Tensor, // [T, NB, S]
    returns: Tensor,
    h0: Tensor, // [NB, H]
}

/// W2: one MAPPO training minibatch.
pub struct W2 {
    store: ParamStore,
    actor: Actor,
    critic: Mlp,
    adam: Adam,
    grads: Grads,
    dp: DataParallel,
    data: W2Data,
    /// Number of data-parallel shards (the result depends on it, not on threads).
    pub shards: usize,
}

/// Per-shard loss terms of W2.
#[derive(Clone, Copy, Debug, Default)]
pub struct W2Stats {
    /// PPO surrogate.
    pub policy: f32,
    /// Value loss.
    pub value: f32,
    /// Mean entropy.
    pub entropy: f32,
}

impl W2 {
    /// Deterministic parameters and data from `seed`, split into `shards`.
    pub fn new(seed: u64, shards: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let actor = Actor::new(&mut store, &mut rng);
        let critic = Mlp::new(
            &mut store,
            "critic",
            &[STATE, HIDDEN, HIDDEN, 1],
            Activation::Relu,
            false,
            2f32.sqrt(),
            &mut rng,
        );
        let adam = Adam::new(AdamConfig::default(), &store);
        let (t, nb) = (W2_T, W2_SEQS);
        let data = W2Data {
            obs: uniform_tensor([t, nb, OBS], -1.0, 1.0, &mut rng),
            masks: Tensor::from_vec(
                [t, nb],
                (0..t * nb).map(|_| f32::from(rng.random::<f32>() > 0.05)).collect(),
            ),
            actions: Tensor::from_vec(
                [t, nb],
                (0..t * nb).map(|_| rng.random_range(0..ACTIONS) as f32).collect(),
            ),
            logp_old: uniform_tensor([t, nb], -1.8, -1.4, &mut rng),
            adv: uniform_tensor([t, nb], -1.5, 1.5, &mut rng),
            state: uniform_tensor([t, nb, STATE], -1.0, 1.0, &mut rng),
            returns: uniform_tensor([t, nb], -1.0, 1.0, &mut rng),
            h0: Tensor::zeros([nb, HIDDEN]),
        };
        Self {
            store,
            actor,
            critic,
            adam,
            grads: Grads::new(),
            dp: DataParallel::new(),
            data,
            shards,
        }
    }

    /// The parameters.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// The gradients of the last step.
    pub fn grads(&self) -> &Grads {
        &self.grads
    }

    /// Forward + backward of the minibatch into the gradients, without the optimiser step.
    /// Returns the loss.
    pub fn loss_and_grads(&mut self) -> f32 {
        let (actor, critic, d) = (&self.actor, &self.critic, &self.data);
        let (loss, _stats) =
            self.dp.run(&self.store, W2_SEQS, self.shards, &mut self.grads, |tape, shard| {
                let (s, n) = (shard.range.start, shard.len());
                let obs = tape.constant_narrow(&d.obs, 1, s, n);
                let masks = tape.constant_narrow(&d.masks, 1, s, n);
                let h0 = tape.constant_narrow(&d.h0, 0, s, n);
                let logits = actor.sequence(tape, obs, h0, masks);
                let act_v = tape.constant_narrow(&d.actions, 1, s, n);
                let actions: Vec<u32> = tape.data(act_v).iter().map(|&a| a as u32).collect();
                let dist = tape.masked_categorical(logits, None, &actions);
                let old = tape.constant_narrow(&d.logp_old, 1, s, n);
                let adv = tape.constant_narrow(&d.adv, 1, s, n);
                let (pg, _) = tape.ppo_clip_loss(dist.logp, old, adv, 0.2, None);
                let ent = tape.mean(dist.entropy);
                let st = tape.constant_narrow(&d.state, 1, s, n);
                let v = critic.forward(tape, st);
                let ret = tape.constant_narrow(&d.returns, 1, s, n);
                let vl = tape.value_loss(
                    v,
                    None,
                    ret,
                    ValueLossConfig { clip: None, huber_delta: Some(10.0) },
                    None,
                );
                let stats = W2Stats {
                    policy: tape.item(pg),
                    value: tape.item(vl),
                    entropy: tape.item(ent),
                };
                let vl2 = tape.scale(vl, 0.5);
                let ent2 = tape.scale(ent, -0.01);
                let a = tape.add(pg, vl2);
                (tape.add(a, ent2), stats)
            });
        loss
    }

    /// One full training step (loss, backward, clip 10, Adam); returns the loss.
    pub fn step(&mut self) -> f32 {
        let loss = self.loss_and_grads();
        self.grads.clip_global_norm(10.0);
        self.adam.step(&mut self.store, &self.grads);
        loss
    }
}

/// W3: masked attention forward + backward, split over groups into `shards`.
pub struct W3 {
    store: ParamStore,
    attn: MaskedAttention,
    x: Tensor,
    mask: Tensor,
    grads: Grads,
    dp: DataParallel,
    /// Number of data-parallel shards.
    pub shards: usize,
}

impl W3 {
    /// Deterministic parameters and inputs from `seed`.
    pub fn new(seed: u64, shards: usize) -> Self {
        let (g, n, d) = W3_DIMS;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let attn = MaskedAttention::with_bias(&mut store, "attn", d, d, &mut rng);
        let x = uniform_tensor([g, n, d], -1.0, 1.0, &mut rng);
        let mut mask = Tensor::zeros([g, n, n]);
        for gi in 0..g {
            for i in 0..n {
                for j in 0..n {
                    let vis = (i != j && rng.random::<f32>() > 0.5) || j == (i + 1) % n;
                    mask.data_mut()[(gi * n + i) * n + j] = f32::from(vis);
                }
            }
        }
        Self { store, attn, x, mask, grads: Grads::new(), dp: DataParallel::new(), shards }
    }

    /// The gradients of the last step.
    pub fn grads(&self) -> &Grads {
        &self.grads
    }

    /// One forward + backward of `mean(out²)`; returns the loss.
    pub fn step(&mut self) -> f32 {
        let (attn, x, mask) = (&self.attn, &self.x, &self.mask);
        let (loss, _) =
            self.dp.run(&self.store, W3_DIMS.0, self.shards, &mut self.grads, |tape, shard| {
                let xv = tape.constant_narrow(x, 0, shard.range.start, shard.len());
                let m = tape.constant_narrow(mask, 0, shard.range.start, shard.len());
                let (out, _) = attn.forward(tape, xv, Some(m));
                let sq = tape.square(out);
                (tape.mean(sq), ())
            });
        loss
    }
}

/// Which workload.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Workload {
    /// Rollout inference.
    W1,
    /// Training minibatch.
    W2,
    /// Attention forward + backward.
    W3,
}

impl Workload {
    /// All three.
    pub const ALL: [Workload; 3] = [Workload::W1, Workload::W2, Workload::W3];

    /// `"w1"`, `"w2"`, `"w3"`.
    pub fn name(self) -> &'static str {
        match self {
            Workload::W1 => "w1",
            Workload::W2 => "w2",
            Workload::W3 => "w3",
        }
    }

    /// Parse `"w1"`/`"w2"`/`"w3"` (case-insensitive).
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "w1" => Some(Workload::W1),
            "w2" => Some(Workload::W2),
            "w3" => Some(Workload::W3),
            _ => None,
        }
    }

    /// Default number of timed calls (as the peer scripts).
    pub fn default_iters(self) -> usize {
        match self {
            Workload::W1 => 2000,
            Workload::W2 => 200,
            Workload::W3 => 1000,
        }
    }
}

/// Timing of one workload: per-call wall times in milliseconds.
#[derive(Clone, Debug, PartialEq)]
pub struct Timing {
    /// The workload.
    pub workload: Workload,
    /// Rayon threads used.
    pub threads: usize,
    /// Median per call.
    pub median_ms: f64,
    /// 10th percentile.
    pub p10_ms: f64,
    /// 90th percentile.
    pub p90_ms: f64,
    /// Number of timed calls.
    pub iters: usize,
    /// CPU time of the whole process per timed call (all threads; `None` where the platform
    /// does not report it): on a loaded machine this stays close to the uncontended cost while
    /// wall times grow.
    pub cpu_ms: Option<f64>,
}

/// User + system CPU seconds of this process so far, all threads (`clock_gettime` with
/// `CLOCK_PROCESS_CPUTIME_ID` on Unix, `GetProcessTimes` on Windows: nanosecond resolution,
/// where `/proc/self/stat` counts 10 ms ticks).
fn process_cpu_seconds() -> Option<f64> {
    cpu_time::ProcessTime::try_now().ok().map(|t| t.as_duration().as_secs_f64())
}

/// Run `w` `iters` times after `warmup` calls on a rayon pool of `threads` threads and
/// report per-call percentiles. W2 and W3 use 2 shards.
pub fn measure(w: Workload, threads: usize, iters: usize, warmup: usize) -> Timing {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool");
    pool.install(|| {
        let mut f: Box<dyn FnMut() -> f32> = match w {
            Workload::W1 => {
                let mut s = W1::new(0);
                Box::new(move || s.step())
            }
            Workload::W2 => {
                let mut s = W2::new(1, 2);
                Box::new(move || s.step())
            }
            Workload::W3 => {
                let mut s = W3::new(2, 2);
                Box::new(move || s.step())
            }
        };
        let mut sink = 0.0f32;
        for _ in 0..warmup {
            sink += f();
        }
        let cpu0 = process_cpu_seconds();
        let mut ts: Vec<f64> = (0..iters.max(1))
            .map(|_| {
                let t0 = Instant::now();
                sink += f();
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let cpu_ms = match (cpu0, process_cpu_seconds()) {
            (Some(a), Some(b)) => Some((b - a) * 1e3 / ts.len() as f64),
            _ => None,
        };
        std::hint::black_box(sink);
        ts.sort_by(f64::total_cmp);
        let q = |p: usize| ts[(p * ts.len() / 100).min(ts.len() - 1)];
        Timing {
            workload: w,
            threads,
            median_ms: ts[ts.len() / 2],
            p10_ms: q(10),
            p90_ms: q(90),
            iters: ts.len(),
            cpu_ms,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The process clock reads on Unix and grows over about 20 ms of busy work (a serial
    /// chain of multiplies), less than one tick of the old `/proc/self/stat` reading.
    #[cfg(unix)]
    #[test]
    fn process_cpu_clock_reads_and_grows() {
        let a = process_cpu_seconds().expect("a process CPU clock");
        let mut x = 1u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(i);
        }
        std::hint::black_box(x);
        let b = process_cpu_seconds().unwrap();
        assert!(b > a, "{a} → {b}");
    }
}
