//! T2MAC (Sun et al., AAAI 2024), trusted and targeted communication, on the MAPPO chassis
//! (spec `baselines.md` §3.4; user guide `docs/algorithms/t2mac.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body, the original's attention over every
//!   agent's key, the local output read as Dirichlet evidence, the target selector, and
//!   the final evidence with the detached evidence received.
//! - [`fusion`]: subjective-logic opinions, the sends, the reduced Dempster–Shafer fold
//!   and the selector's labels (plain `f64` code outside the tape).
//! - [`policy`]: [`T2macPolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss, the selector's cross-entropy as the auxiliary loss).
//! - [`config`]: [`T2macConfig`] (`[t2mac]` in a run configuration).

pub mod config;
pub mod fusion;
pub mod model;
pub mod policy;

#[cfg(test)]
mod tests;

pub use config::{PolicyHead, SelectorKind, T2macConfig};
pub use model::{T2macActor, T2macBuffers, T2macOutput};
pub use policy::T2macPolicy;
