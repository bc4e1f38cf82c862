//! [`RomaPolicy`]: ROMA on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss ([`crate::keyed::KeyedPolicy`]), the role losses
//! (M7)–(M8) added to the actor loss with the original's weights. The original's QMIX
//! learner (TD loss, mixer, target networks) is replaced by the chassis (porting rule C4 of
//! spec `baselines.md`).
//!
//! The roles' Gaussian noise is keyed by the observation rows (GRDC's keyed noise, normal
//! draws, ROMA's own salt): the update's re-evaluation of a stored step draws the rollout's
//! roles again, so the PPO ratio compares the same stochastic network.

use grdc_nn::{ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::RomaConfig;
use super::model::{RomaActor, RomaBuffers, RomaOutput};
use crate::comm::model::CommInput;
use crate::keyed::{KeyedActor, KeyedNoise, KeyedPolicy};
use crate::mappo::ModelConfig;
use crate::options::OptionError;
use crate::policy::{ChunkBatch, weighted_mean};

/// ROMA.
pub type RomaPolicy = KeyedPolicy<RomaActor>;

/// The diagnostics of an update.
const METRICS: [&str; 4] = ["roma/ce_loss", "roma/dis_loss", "roma/role_std", "roma/dissimilarity"];

impl KeyedActor for RomaActor {
    type Config = RomaConfig;
    type Output = RomaOutput;
    type Buffers = RomaBuffers;
    const NAME: &'static str = "roma";
    const NOISE_DOMAIN: u64 = 0x524f_4d41;
    const NOISE: KeyedNoise = KeyedNoise::Normal;

    fn validate(cfg: &RomaConfig) -> Result<(), OptionError> {
        cfg.validate()
    }

    fn build(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &RomaConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        RomaActor::new(store, n, input, n_actions, model, cfg, rng)
    }

    fn noise_per_row(&self) -> usize {
        RomaActor::noise_per_row(self)
    }

    fn forward_keyed(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        _bufs: &mut RomaBuffers,
    ) -> RomaOutput {
        self.forward(tape, inp, noise)
    }

    fn step_outputs(out: &RomaOutput) -> (Var, Var) {
        (out.hs, out.logits)
    }

    fn metric_keys(&self) -> Vec<String> {
        METRICS.iter().map(|m| m.to_string()).collect()
    }

    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &RomaOutput,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>) {
        let mut bufs = RomaBuffers::default();
        let losses = self.losses(tape, out, inp, &batch.active, &mut bufs);
        // The mean role standard deviation over the active rows.
        let d = self.noise_per_row();
        let std: Vec<f32> = tape
            .data(out.var)
            .chunks(d)
            .map(|v| v.iter().map(|x| x.sqrt()).sum::<f32>() / d as f32)
            .collect();
        let role_std = weighted_mean(&std, &batch.active);
        let values = [losses.ce, losses.dis, role_std, losses.dissimilarity];
        (Some(losses.total), METRICS.into_iter().zip(values).collect())
    }
}
