//! [`G2aPolicy`]: G2ANet on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss ([`crate::keyed::KeyedPolicy`]). The reference
//! code trains G2ANet with a central value (or REINFORCE); the chassis' PPO replaces that
//! learner (porting rule C4 of spec `baselines.md`), with no auxiliary loss, as the original.
//!
//! The gates' Gumbel noise is keyed by the observation rows (GRDC's keyed noise, with its
//! own salt): the update's re-evaluation of a stored step draws the rollout's gates again,
//! so the PPO ratio compares the same stochastic network.

use grdc_nn::{ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::G2aConfig;
use super::model::{G2aActor, G2aBuffers, G2aOutput};
use crate::comm::model::CommInput;
use crate::keyed::{KeyedActor, KeyedNoise, KeyedPolicy, edge_density};
use crate::mappo::ModelConfig;
use crate::options::OptionError;
use crate::policy::ChunkBatch;

/// G2ANet.
pub type G2aPolicy = KeyedPolicy<G2aActor>;

impl KeyedActor for G2aActor {
    type Config = G2aConfig;
    type Output = G2aOutput;
    type Buffers = G2aBuffers;
    const NAME: &'static str = "g2anet";
    const NOISE_DOMAIN: u64 = 0x4732_414e_6574;
    const NOISE: KeyedNoise = KeyedNoise::Gumbel;

    fn validate(cfg: &G2aConfig) -> Result<(), OptionError> {
        cfg.validate()
    }

    fn build(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &G2aConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        G2aActor::new(store, n, input, n_actions, model, cfg, rng)
    }

    fn noise_per_row(&self) -> usize {
        G2aActor::noise_per_row(self)
    }

    fn forward_keyed(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        bufs: &mut G2aBuffers,
    ) -> G2aOutput {
        self.forward(tape, inp, noise, bufs)
    }

    fn step_outputs(out: &G2aOutput) -> (Var, Var) {
        (out.hs, out.logits)
    }

    fn metric_keys(&self) -> Vec<String> {
        vec!["g2anet/gate_rate".to_string()]
    }

    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &G2aOutput,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>) {
        let rate = edge_density(tape.data(out.gates), &batch.alive, &batch.active, inp.n);
        (None, vec![("g2anet/gate_rate", rate)])
    }
}
