//! TGCNet (Zhang et al., AAAI 2025) on the MAPPO chassis (spec `baselines.md` §3.3; user
//! guide `docs/algorithms/tgcnet.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body, a directed hard-attention graph over
//!   the teammates (multi-head additive attention, hard Gumbel-softmax with a
//!   straight-through gradient, OR over the heads), the original's encoder on the masked
//!   concatenation of hidden states, transformer blocks across agents, the policy head.
//! - [`policy`]: [`TgcPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss, keyed graph noise).
//! - [`coarsen`]: the original's graph coarsening of the observations, the critic's input
//!   with `tgcnet.critic = "coarsened"` or `"coarsened_state"`.
//! - [`config`]: [`TgcConfig`] (`[tgcnet]` in a run configuration).

pub mod coarsen;
pub mod config;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use coarsen::Coarsening;
pub use config::{GraphMode, TgcConfig, TgcCritic};
pub use model::{TgcActor, TgcBuffers, TgcOutput};
pub use policy::TgcPolicy;
