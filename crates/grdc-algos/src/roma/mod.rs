//! ROMA (Wang et al., ICML 2020) on the MAPPO chassis (spec `baselines.md` §4.6; user guide
//! `docs/algorithms/roma.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body; a Gaussian role per agent from its
//!   observation, sampled by reparameterisation; a hypernetwork turning the role into the
//!   policy head's weights and bias; and the role losses (identifiability: the role
//!   encoder's entropy and its KL to a trajectory posterior; specialisation: mutual
//!   information and a learned dissimilarity of every pair of roles).
//! - [`policy`]: [`RomaPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss plus the role losses, keyed role noise).
//! - [`config`]: [`RomaConfig`] (`[roma]` in a run configuration).

pub mod config;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use config::RomaConfig;
pub use model::{RomaActor, RomaBuffers, RomaLosses, RomaOutput};
pub use policy::RomaPolicy;
