//! Cooperative MARL algorithms on a shared MAPPO chassis.
//!
//! - [`policy`]: the [`Policy`] trait every method implements (act on a step of all agents
//!   of `B` envs; evaluate `[L, C, N, ·]` chunk minibatches on a tape; update hook).
//! - [`mappo`]: MAPPO's recurrent actor and centralised recurrent critic.
//! - [`grdc`]: GRDC (graph-driven role discovery and intra-role communication).
//! - [`comm`]: the communication baselines CommNet, IC3Net, TarMAC and DGN.
//! - [`g2anet`]: G2ANet (a hard attention by a bidirectional GRU over pairs, times a soft one).
//! - [`keyed`]: the policy of team actors whose graph is sampled with keyed noise (TGCNet,
//!   G2ANet).
//! - [`masia`]: MASIA (state information aggregation with a self-supervised latent).
//! - [`tgcnet`]: TGCNet (a trainable hard-attention graph with transformer blocks).
//! - [`t2mac`]: T2MAC (targeted messages fused as evidence by subjective logic).
//! - [`rode`]: RODE (roles from clustered action effects, a role selector every `c` steps).
//! - [`roma`]: ROMA (Gaussian roles from observations that generate the policy head).
//! - [`trainer`]: the chassis — rollout, GAE / n-step TD targets, PPO update, checkpoint state.
//! - [`gae`]: generalised advantage estimation with episode masks and truncation bootstrap.
//! - [`value_norm`]: MAPPO's debiased running value normaliser.
//! - [`sampler`]: recurrent chunks `(env, t0..t0+L)` for all agents of an env together.
//! - [`options`]: range checks of configuration options ([`OptionError`]).
#![warn(missing_docs)]
// The standard streams only through `write!`, whose failure can be ignored: `print!` and
// `eprint!` panic on a closed pipe or a full disk.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod comm;
pub mod g2anet;
pub mod gae;
pub mod grdc;
pub mod keyed;
pub mod mappo;
pub mod masia;
pub mod options;
pub mod policy;
pub mod rode;
pub mod roma;
pub mod sampler;
pub mod t2mac;
pub mod tgcnet;
pub mod trainer;
pub mod value_norm;

#[cfg(test)]
mod test_support;

/// The unit tests count allocations (`grdc_envs::alloc_count`, per thread).
#[cfg(test)]
#[global_allocator]
static GLOBAL: grdc_envs::alloc_count::Counting = grdc_envs::alloc_count::Counting;

pub use mappo::{ActivationKind, MappoPolicy, ModelConfig};
pub use options::OptionError;
pub use policy::{
    ActMode, ActorEval, ChunkBatch, MacroStep, Policy, PolicyDims, PooledTerm, StepInput,
    StepOutput, UpdateInfo,
};
pub use trainer::{
    AdvantageNormScope, CriticTarget, IterationStats, MACRO_KEYS, PpoConfig, RolloutStats,
    TrainError, Trainer, TrainerState, UpdateStats, ValueLossKind,
};
