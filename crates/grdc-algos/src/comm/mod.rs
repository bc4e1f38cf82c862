//! Communication baselines on the MAPPO chassis (spec `baselines.md` §4; user guides
//! `docs/algorithms/commnet.md`, `docs/algorithms/ic3net.md`, `docs/algorithms/tarmac.md` and
//! `docs/algorithms/dgn.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body, `P` rounds of messages among living
//!   teammates (CommNet's mean, IC3Net's gated mean or TarMAC's signature–query attention)
//!   with CommNet's update, and the policy head (and IC3Net's gate head).
//! - [`dgn`]: DGN's actor — relation layers of multi-head attention over each agent's
//!   neighbourhood with a self loop.
//! - [`policy`]: [`CommPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss).
//! - [`config`]: [`CommConfig`] (`[comm]` in a run configuration).

pub mod config;
pub mod dgn;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use config::{CommConfig, CommGraph};
pub use dgn::{DgnActor, DgnBuffers};
pub use model::{CommActor, CommInput, CommMethod, CommOutput};
pub use policy::{CommPolicy, TeamActor};
