//! Communication baselines on the MAPPO chassis (spec `baselines.md` §4; user guides
//! `docs/algorithms/commnet.md` and `docs/algorithms/tarmac.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body, `P` rounds of messages among living
//!   teammates (CommNet's mean or TarMAC's signature–query attention) with CommNet's
//!   update, and the policy head.
//! - [`policy`]: [`CommPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss).
//! - [`config`]: [`CommConfig`] (`[comm]` in a run configuration).

pub mod config;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use config::{CommConfig, CommGraph};
pub use model::{CommActor, CommInput, CommMethod, CommOutput};
pub use policy::CommPolicy;
