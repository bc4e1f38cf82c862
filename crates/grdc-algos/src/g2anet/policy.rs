//! [`G2aPolicy`]: G2ANet on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss ([`crate::keyed::KeyedPolicy`]). The reference
//! code trains G2ANet with a central value (or REINFORCE); the chassis' PPO replaces that
//! learner (porting rule C4 of spec `baselines.md`), with no auxiliary loss, as the original.
//!
//! The gates' Gumbel noise is keyed by the observation rows (GRDC's keyed noise, with its
//! own salt): the update's re-evaluation of a stored step draws the rollout's gates again,
//! so the PPO ratio compares the same stochastic network.

use super::model::G2aActor;
use crate::keyed::KeyedPolicy;

/// G2ANet.
pub type G2aPolicy = KeyedPolicy<G2aActor>;
