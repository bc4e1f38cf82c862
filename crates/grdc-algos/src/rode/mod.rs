//! RODE (Wang et al., ICLR 2021), roles from action effects, on the MAPPO chassis (spec
//! `baselines.md` §3.5; user guide `docs/algorithms/rode.md`).
//!
//! - [`model`]: the actor — MAPPO's recurrent body for actions, a second one for roles, the
//!   role selector every `c` steps, the role policies over the role's action space, and
//!   the action-representation model that predicts the next observation and the reward.
//! - [`roles`]: the one-off formation of the roles — k-means over the action
//!   representations, the clusters' action spaces, the role representations.
//! - [`critic`]: the role-level critic (`role_critic = "macro"`), a team value of the state
//!   at the decision steps trained on the `c`-step macro transitions.
//! - [`sird`]: SR-MARL's alternative to the k-means, communities by structural-entropy
//!   minimisation (`clustering = "sird"`, the `srmarl` preset).
//! - [`policy`]: [`RodePolicy`], the [`crate::Policy`] implementation (MAPPO's critic and
//!   loss, the role-level critic as the chassis' macro critic, the action-representation
//!   loss as the auxiliary loss until formation).
//! - [`config`]: [`RodeConfig`] (`[rode]` in a run configuration).

pub mod config;
pub mod critic;
pub mod model;
pub mod policy;
pub mod roles;
pub mod sird;

#[cfg(test)]
mod tests;

pub use config::{ActionRules, Clustering, RodeConfig, RoleCriticKind};
pub use critic::RoleCritic;
pub use model::RodeActor;
pub use policy::RodePolicy;
pub use roles::RoleSet;
