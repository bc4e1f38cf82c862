//! GRDC — graph-driven role discovery and intra-role communication on the MAPPO chassis
//! (spec `grdc.md`; user guide `docs/algorithms/grdc.md`).
//!
//! - [`model`]: the per-step actor forward (trajectory encoder, visibility-constrained
//!   interaction attention eq. (1), prototype matching with straight-through Gumbel-softmax
//!   eq. (2), intra-role attention communication eq. (3), policy head).
//! - [`graph`]: the interaction graph and communication edges as CSR edge lists (linear in
//!   the number of edges), keyed Gumbel noise.
//! - [`regularisers`]: role entropy (eq. 4) and prototype decorrelation (eq. 5).
//! - [`pruning`]: dynamic prototype pruning (eq. 6) with warm-up, interval and floor.
//! - [`policy`]: [`GrdcPolicy`], the [`crate::Policy`] implementation (MAPPO's critic,
//!   regularisers as the auxiliary loss, pruning and Adam-row reset in the update hook).
//! - [`telemetry`]: the `roles.jsonl` evaluation telemetry format and its writer.
//! - [`config`]: [`GrdcConfig`] (`[grdc]` in a run configuration) and the ablations.

pub mod config;
pub mod graph;
pub mod model;
pub mod policy;
pub mod pruning;
pub mod regularisers;
pub mod telemetry;

#[cfg(test)]
mod tests;

pub use config::{CommKind, CommPath, EntropyDirection, GrdcConfig, NoiseKind, RoleDistribution};
pub use model::{ActorInput, ActorOutput, ActorScratch, GrdcActor};
pub use policy::GrdcPolicy;
pub use pruning::{PruneEvent, PruneState};
pub use telemetry::{
    RoleGroup, RoleRecord, RoleStep, RoleTelemetryWriter, read_role_records, role_groups,
};
