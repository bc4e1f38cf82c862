//! G2ANet (Liu et al., AAAI 2020) on the MAPPO chassis (spec `baselines.md` §4.5; user guide
//! `docs/algorithms/g2anet.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body, the two-stage attention: a hard
//!   attention (a bidirectional GRU over each receiver's pairs `[h_i ‖ h_j]`, a Gumbel-softmax
//!   gate per pair) times a soft attention (scaled dot products over the living teammates),
//!   the policy head on `[h_i ‖ x_i]`.
//! - [`policy`]: [`G2aPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss, keyed gate noise).
//! - [`config`]: [`G2aConfig`] (`[g2anet]` in a run configuration).

pub mod config;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use config::G2aConfig;
pub use model::{G2aActor, G2aBuffers, G2aOutput};
pub use policy::G2aPolicy;
