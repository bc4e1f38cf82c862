//! [`TgcPolicy`]: TGCNet on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss ([`crate::keyed::KeyedPolicy`]). The original's
//! graph-coarsening mixer (a GCN over the observations pooled into a stand-in for the state,
//! conditioning QMIX) becomes the chassis' critic (porting rule C4 of spec `baselines.md`):
//! on the state by default, or on the original's coarsening ([`super::coarsen`],
//! `tgcnet.critic`); the original has no auxiliary loss, so neither does the port.
//!
//! The graph's Gumbel noise is keyed by the observation rows (GRDC's keyed noise, with its
//! own salt): the update's re-evaluation of a stored step draws the rollout's graph again,
//! so the PPO ratio compares the same stochastic network.

use super::model::TgcActor;
use crate::keyed::KeyedPolicy;

/// TGCNet.
pub type TgcPolicy = KeyedPolicy<TgcActor>;
