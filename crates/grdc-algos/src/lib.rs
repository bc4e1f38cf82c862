//! Cooperative MARL algorithms on a shared MAPPO chassis.
//!
//! - [`gae`]: generalised advantage estimation with episode masks and truncation bootstrap.
//! - [`value_norm`]: MAPPO's debiased running value normaliser.
//! - [`sampler`]: recurrent chunks `(env, t0..t0+L)` for all agents of an env together.
#![warn(missing_docs)]

pub mod gae;
pub mod sampler;
pub mod value_norm;
