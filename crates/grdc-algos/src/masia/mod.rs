//! MASIA (Guan et al., NeurIPS 2022: multi-agent state information aggregation) on the
//! MAPPO chassis (spec `baselines.md` §3.2; user guide `docs/algorithms/masia.md`).
//!
//! - [`model`]: the actor — a self-attention aggregator of every teammate's raw input with
//!   its own recurrence into a joint latent, a focusing gate per agent and MAPPO's recurrent
//!   body and head.
//! - [`latent`]: the representation loss — state reconstruction, multi-step latent
//!   prediction through a transition model against a momentum copy, reward prediction.
//! - [`policy`]: [`MasiaPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss plus the representation loss).
//! - [`config`]: [`MasiaConfig`] (`[masia]` in a run configuration).

pub mod config;
pub mod latent;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use config::MasiaConfig;
pub use latent::LatentModel;
pub use model::{Aggregator, MasiaActor, MasiaOutput};
pub use policy::MasiaPolicy;
