//! [`RomaPolicy`]: ROMA on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss ([`crate::keyed::KeyedPolicy`]), the role losses
//! (M7)–(M8) added to the actor loss with the original's weights. The original's QMIX
//! learner (TD loss, mixer, target networks) is replaced by the chassis (porting rule C4 of
//! spec `baselines.md`).
//!
//! The roles' Gaussian noise is keyed by the observation rows (GRDC's keyed noise, normal
//! draws, ROMA's own salt): the update's re-evaluation of a stored step draws the rollout's
//! roles again, so the PPO ratio compares the same stochastic network.

use super::model::RomaActor;
use crate::keyed::KeyedPolicy;

/// ROMA.
pub type RomaPolicy = KeyedPolicy<RomaActor>;
