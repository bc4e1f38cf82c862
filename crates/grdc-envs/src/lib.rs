//! Cooperative multi-agent environments for grdc.
//!
//! - [`Env`]: one task instance — immutable parameters, a plain-data state, an explicit RNG.
//! - [`VecEnv`]: `B` instances with contiguous `[B, N, F]` outputs, auto-reset and per-env
//!   random streams; stepped in parallel with results independent of the thread count.
//! - [`registry`]: every env by name (`cn`, `pp`, `cn3`, `pp3`, `simple_spread`,
//!   `simple_tag`, the SMACv2 scenarios), with typed TOML-overridable parameters.
//! - [`mpe`]: the particle world (MPE2-exact physics), Cooperative Navigation and
//!   Predator-Prey.
//! - [`smac`]: a SMACv2-faithful combat simulator.
#![warn(missing_docs)]
// The standard streams only through `write!`, whose failure can be ignored: `print!` and
// `eprint!` panic on a closed pipe or a full disk.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod alloc_count;
pub mod env;
pub mod error;
pub mod mpe;
pub mod registry;
pub mod rng;
pub mod smac;
pub mod suggest;
pub mod vec_env;

pub use env::{Env, EnvSpec, EnvViews, StepResult};
pub use error::EnvError;
pub use registry::{EnvEntry, make, registered};
pub use rng::EnvRng;
pub use vec_env::{EpisodeInfo, Outputs, VecEnv, VecEnvApi};
