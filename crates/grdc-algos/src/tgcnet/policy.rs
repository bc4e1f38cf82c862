//! [`TgcPolicy`]: TGCNet on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss ([`crate::keyed::KeyedPolicy`]). The original's
//! graph-coarsening mixer (a GCN over the observations pooled into a stand-in for the state,
//! conditioning QMIX) is replaced by the chassis' critic on the state (porting rule C4 of
//! spec `baselines.md`); the original has no auxiliary loss, so neither does the port.
//!
//! The graph's Gumbel noise is keyed by the observation rows (GRDC's keyed noise, with its
//! own salt): the update's re-evaluation of a stored step draws the rollout's graph again,
//! so the PPO ratio compares the same stochastic network.

use grdc_nn::{ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::TgcConfig;
use super::model::{TgcActor, TgcBuffers, TgcOutput};
use crate::comm::model::CommInput;
use crate::keyed::{KeyedActor, KeyedNoise, KeyedPolicy, edge_density};
use crate::mappo::ModelConfig;
use crate::options::OptionError;
use crate::policy::ChunkBatch;

/// TGCNet.
pub type TgcPolicy = KeyedPolicy<TgcActor>;

impl KeyedActor for TgcActor {
    type Config = TgcConfig;
    type Output = TgcOutput;
    type Buffers = TgcBuffers;
    const NAME: &'static str = "tgcnet";
    const NOISE_DOMAIN: u64 = 0x5447_434e_6574;
    const NOISE: KeyedNoise = KeyedNoise::Gumbel;

    fn validate(cfg: &TgcConfig) -> Result<(), OptionError> {
        cfg.validate()
    }

    fn build(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &TgcConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        TgcActor::new(store, n, input, n_actions, model, cfg, rng)
    }

    fn noise_per_row(&self) -> usize {
        TgcActor::noise_per_row(self)
    }

    fn forward_keyed(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        bufs: &mut TgcBuffers,
    ) -> TgcOutput {
        self.forward(tape, inp, noise, bufs)
    }

    fn step_outputs(out: &TgcOutput) -> (Var, Var) {
        (out.hs, out.logits)
    }

    fn metric_keys(&self) -> Vec<String> {
        vec!["tgcnet/edge_density".to_string()]
    }

    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &TgcOutput,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>) {
        let density = edge_density(tape.data(out.adjacency), &batch.alive, &batch.active, inp.n);
        (None, vec![("tgcnet/edge_density", density)])
    }
}
