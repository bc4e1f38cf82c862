//! [`TgcPolicy`]: TGCNet on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss. The original's graph-coarsening mixer (a GCN over
//! the observations pooled into a stand-in for the state, conditioning QMIX) is replaced by
//! the chassis' critic on the state (porting rule C4 of spec `baselines.md`); the original
//! has no auxiliary loss, so neither does the port.
//!
//! The graph's Gumbel noise is keyed by the observation rows (GRDC's keyed noise, with its
//! own salt): the update's re-evaluation of a stored step draws the rollout's graph again,
//! so the PPO ratio compares the same stochastic network.

use grdc_nn::{ParamStore, Tape};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::TgcConfig;
use super::model::{TgcActor, TgcBuffers};
use crate::comm::model::CommInput;
use crate::grdc::graph::{keyed_gumbel, noise_salt};
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput, UpdateInfo,
    act_on_tape, actor_inputs,
};

/// Mixed into the seed so that TGCNet's keyed noise is not GRDC's.
const NOISE_DOMAIN: u64 = 0x5447_434e_6574;

/// TGCNet.
pub struct TgcPolicy {
    dims: PolicyDims,
    model: ModelConfig,
    seed: u64,
    /// Updates completed (the salt of the keyed noise).
    updates: u64,
    actor_store: ParamStore,
    actor: TgcActor,
    /// MAPPO's critic (its actor half is unused).
    critic: MappoPolicy,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    noise: Vec<f32>,
    bufs: TgcBuffers,
    arena: Option<grdc_nn::Arena>,
}

#[derive(Serialize, Deserialize)]
struct Extra {
    updates: u64,
}

impl TgcPolicy {
    /// Build TGCNet with parameters initialised from `rng`; `seed` keys the graph's noise.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: TgcConfig,
        seed: u64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        cfg.validate()?;
        model.validate()?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = TgcActor::new(&mut actor_store, n_agents, input, n_actions, &model, &cfg, rng);
        let critic = MappoPolicy::new(n_agents, obs_dim, state_dim, n_actions, model.clone(), rng);
        // The chassis' sizes: the actor's recurrent state has MAPPO's width.
        let dims = critic.dims();
        Ok(Self {
            dims,
            model,
            seed,
            updates: 0,
            actor_store,
            actor,
            critic,
            scratch: Scratch::default(),
        })
    }

    /// The actor network.
    pub fn actor(&self) -> &TgcActor {
        &self.actor
    }

    fn fill_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, out);
    }

    /// The graph noise `[rows, K_e·N·2]` keyed by the stored `obs` rows.
    fn noise(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        let salt = noise_salt(self.seed ^ NOISE_DOMAIN, self.updates);
        keyed_gumbel(salt, obs, o, n, self.actor.noise_per_row(), out);
    }
}

impl Policy for TgcPolicy {
    fn name(&self) -> &str {
        "tgcnet"
    }

    crate::policy::chassis_accessors!();

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let n = self.dims.n_agents;
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_input(input.obs, &mut s.x);
        let greedy = matches!(mode, ActMode::Greedy);
        if !greedy {
            self.noise(input.obs, &mut s.noise);
        }
        let noise = (!greedy).then_some(&s.noise[..]);
        let inp = CommInput::of_step(input, n, &s.x);
        act_on_tape(&self.actor_store, &mut s.arena, input.avail, mode, out, |tape| {
            let fwd = self.actor.forward(tape, &inp, noise, &mut s.bufs);
            (fwd.hs, fwd.logits)
        });
        self.scratch = s;
        self.critic.critic_values(None, input, out.values, out.h_critic);
    }

    fn evaluate_actor(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
        _rng: &mut ChaCha8Rng,
    ) -> ActorEval {
        let PolicyDims { n_agents: n, n_actions: a, .. } = self.dims;
        let rows = batch.len * batch.chunks * n;
        let (mut x, mut noise) = (Vec::new(), Vec::new());
        self.fill_input(&batch.obs, &mut x);
        self.noise(&batch.obs, &mut noise);
        let inp = CommInput::of_batch(batch, n, &x);
        let mut bufs = TgcBuffers::default();
        let fwd = self.actor.forward(tape, &inp, Some(&noise), &mut bufs);
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let dist = tape.masked_categorical(fwd.logits, Some(avail), &batch.actions);
        let density = edge_density(tape.data(fwd.adjacency), &batch.alive, &batch.active, n);
        let stats = vec![("tgcnet/edge_density", density)];
        ActorEval {
            log_probs: dist.logp,
            entropy: dist.entropy,
            aux_loss: None,
            stats,
            pooled: None,
        }
    }

    fn after_update(
        &mut self,
        info: &UpdateInfo,
        _actor_optim: &mut grdc_nn::Adam,
    ) -> Vec<(String, f64)> {
        self.updates = info.iteration;
        Vec::new()
    }

    fn metric_keys(&self) -> Vec<String> {
        vec!["tgcnet/edge_density".to_string()]
    }

    fn extra_state(&self) -> serde_json::Value {
        serde_json::to_value(Extra { updates: self.updates }).expect("serialisable")
    }

    fn load_extra_state(&mut self, value: &serde_json::Value) -> Result<(), String> {
        let e: Extra =
            serde_json::from_value(value.clone()).map_err(|e| format!("tgcnet state: {e}"))?;
        self.updates = e.updates;
        Ok(())
    }
}

/// The share of possible edges that are on: `Σ a_ij / Σ 1` over the living pairs `i ≠ j`,
/// each receiver row weighted by its `weights` entry (the loss weight `active`).
///
/// # Shapes
/// `adjacency [T, N, N]`, `alive [T, N]`, `weights [T, N]`.
pub(crate) fn edge_density(adjacency: &[f32], alive: &[f32], weights: &[f32], n: usize) -> f32 {
    let (mut on, mut total) = (0.0f64, 0.0f64);
    for (r, &w) in weights.iter().enumerate() {
        if w <= 0.0 {
            continue;
        }
        let team = r / n;
        let i = r % n;
        for j in (0..n).filter(|&j| j != i && alive[team * n + j] > 0.5) {
            on += f64::from(w) * f64::from(adjacency[r * n + j]);
            total += f64::from(w);
        }
    }
    if total == 0.0 { 0.0 } else { (on / total) as f32 }
}
