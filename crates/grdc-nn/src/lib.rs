//! `grdc-nn`: a small CPU training engine — `f32` tensors, a define-by-run tape with
//! reverse-mode autodiff over coarse, hand-optimised ops, layers with MAPPO's init, Adam,
//! grad-norm clipping, deterministic data parallelism and `safetensors` checkpoints.
//!
//! # Model
//!
//! - [`Tensor`]: row-major contiguous `f32` data with a [`Shape`] (rank ≤ 6).
//! - [`ParamStore`]: named parameters (`actor.gru.weight_ih`), addressed by [`ParamId`].
//! - [`Tape`]: borrows a store; every op is a method returning a [`Var`]. In
//!   [`Mode::Train`] ops record their backward; [`Tape::inference`] records nothing.
//!   [`Tape::backward`] adds parameter gradients into a [`Grads`].
//! - Layers ([`Linear`], [`LayerNorm`], [`Gru`], [`Mlp`], [`MaskedAttention`]) hold
//!   [`ParamId`]s and have a `forward(&self, &mut Tape, Var) -> Var`.
//! - [`Adam`] updates a store from [`Grads`]; [`Grads::clip_global_norm`] clips.
//! - [`DataParallel::run`] splits a minibatch into shards, runs each on its own tape (rayon)
//!   and sums gradients in shard order: results depend on the shard count only.
//! - [`ParamStore::save_safetensors`], [`Adam::to_tensor_file`]: bit-exact checkpoints.
//!
//! Programmer errors (shape mismatches, bad indices) panic with a message naming the
//! expected and actual shapes; I/O returns [`NnError`].
//!
//! # A full training step
//!
//! ```
//! use grdc_nn::{Activation, Adam, AdamConfig, Arena, Grads, Linear, Mode, ParamStore, Tape, Tensor};
//! use rand::SeedableRng;
//! use rand_chacha::ChaCha8Rng;
//!
//! let mut rng = ChaCha8Rng::seed_from_u64(0);
//! let mut store = ParamStore::new();
//! let fc1 = Linear::new(&mut store, "net.fc1", 4, 16, 2f32.sqrt(), &mut rng);
//! let head = Linear::new(&mut store, "net.head", 16, 3, 0.01, &mut rng);
//! let mut adam = Adam::new(AdamConfig { lr: 1e-3, ..Default::default() }, &store);
//! let mut grads = Grads::new();
//!
//! let obs = Tensor::from_vec([2, 4], vec![0.1, 0.2, 0.3, 0.4, -0.1, 0.0, 0.5, 1.0]);
//! let avail = Tensor::from_vec([2, 3], vec![1.0, 1.0, 0.0, 1.0, 1.0, 1.0]);
//! let (actions, logp_old, adv) = ([0u32, 2], Tensor::full([2], -1.1), Tensor::from_vec([2], vec![1.0, -0.5]));
//!
//! // A loop keeps the tape's buffers in an arena: no allocation after the first step.
//! let mut arena = Arena::new();
//! for _ in 0..3 {
//!     grads.zero();
//!     let mut tape = Tape::with_arena(&store, arena, Mode::Train);
//!     let x = tape.constant(&obs);
//!     let h = fc1.forward_act(&mut tape, x, Activation::Relu);  // [2, 16]
//!     let logits = head.forward(&mut tape, h);                  // [2, 3]
//!     let mask = tape.constant(&avail);
//!     let dist = tape.masked_categorical(logits, Some(mask), &actions);
//!     let old = tape.constant(&logp_old);
//!     let adv = tape.constant(&adv);
//!     let (pg, stats) = tape.ppo_clip_loss(dist.logp, old, adv, 0.2, None);
//!     let ent = tape.mean(dist.entropy);
//!     let ent = tape.scale(ent, -0.01);
//!     let loss = tape.add(pg, ent);
//!     tape.backward(loss, 1.0, &mut grads);
//!     arena = tape.into_arena();               // ends the borrow of `store`
//!     let norm = grads.clip_global_norm(10.0);
//!     adam.step(&mut store, &grads);
//!     assert!(norm.is_finite() && (0.0..=1.0).contains(&stats.clipfrac));
//! }
//! ```
//!
//! `Tape::new(&store)` is a tape with buffers of its own. See `docs/engine.md` for the op
//! list and how to add an op.

#![warn(missing_docs)]
// The standard streams only through `write!`, whose failure can be ignored: `print!` and
// `eprint!` panic on a closed pipe or a full disk.
#![deny(clippy::print_stdout, clippy::print_stderr)]
// Kernels index several slices in lock-step on purpose: it is the form that vectorises.
#![allow(clippy::needless_range_loop)]

pub mod checkpoint;
pub mod error;
pub mod kernels;
pub mod layers;
pub mod ops;
pub mod optim;
pub mod parallel;
pub mod params;
pub mod tape;
pub mod tensor;
pub mod workloads;

pub use checkpoint::TensorFile;
pub use error::NnError;
pub use layers::{Gru, LayerNorm, Linear, MaskedAttention, Mlp};
pub use ops::{Activation, AgentRows, Categorical, MASKED_LOGP, PpoStats, ValueLossConfig};
pub use optim::{Adam, AdamConfig, AdamState, ParamGroup};
pub use parallel::{DataParallel, Shard, shards};
pub use params::{Grads, ParamId, ParamStore};
pub use tape::{Arena, Backward, GradSink, Mode, Tape, Values, Var};
pub use tensor::{Shape, Tensor};
