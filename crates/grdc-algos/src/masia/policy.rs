//! [`MasiaPolicy`]: MASIA on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss, plus the representation loss of [`super::latent`]
//! as the actor's auxiliary term (the original adds it to the TD loss; porting rule C4 of
//! spec `baselines.md`).

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{ParamStore, Tape};
use rand_chacha::ChaCha8Rng;

use super::config::MasiaConfig;
use super::latent::{LatentModel, LossInput};
use super::model::MasiaActor;
use crate::comm::model::CommInput;
use crate::comm::policy::attention_entropy;
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput, UpdateInfo,
    act_on_tape, actor_inputs,
};

/// MASIA.
pub struct MasiaPolicy {
    dims: PolicyDims,
    model: ModelConfig,
    cfg: MasiaConfig,
    actor_store: ParamStore,
    /// The momentum copy of the actor's parameters: those of the previous update.
    target: ParamStore,
    actor: MasiaActor,
    latent: LatentModel,
    /// MAPPO's critic (its actor half is unused).
    critic: MappoPolicy,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    edges: Option<Arc<EdgeList>>,
    arena: Option<grdc_nn::Arena>,
}

impl MasiaPolicy {
    /// Build MASIA with parameters initialised from `rng`.
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: MasiaConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        cfg.validate()?;
        model.validate()?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor =
            MasiaActor::new(&mut actor_store, n_agents, input, n_actions, &model, &cfg, rng);
        let latent = LatentModel::new(&mut actor_store, n_agents, n_actions, state_dim, &cfg, rng);
        let critic = MappoPolicy::new(n_agents, obs_dim, state_dim, n_actions, model.clone(), rng);
        let dims = PolicyDims {
            n_agents,
            obs_dim,
            state_dim,
            n_actions,
            actor_hidden: actor.state_size(),
            critic_hidden: critic.dims().critic_hidden,
        };
        let target = actor_store.clone();
        Ok(Self {
            dims,
            model,
            cfg,
            actor_store,
            target,
            actor,
            latent,
            critic,
            scratch: Scratch::default(),
        })
    }

    /// The actor network.
    pub fn actor(&self) -> &MasiaActor {
        &self.actor
    }

    /// The representation model.
    pub fn latent_model(&self) -> &LatentModel {
        &self.latent
    }

    /// The momentum copy of the actor's parameters.
    pub fn target_params(&self) -> &ParamStore {
        &self.target
    }

    fn fill_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, out);
    }

    /// `ρ'(z')` of every team-step of a chunk batch: the momentum aggregator and projection
    /// over the same inputs and senders, as plain values `[L·C, d_spr]`.
    fn target_projections(&self, inp: &CommInput<'_>, edges: &Arc<EdgeList>) -> Vec<f32> {
        let mut tape = Tape::inference(&self.target);
        let (enc_in, _) = self.actor.tape_inputs(&mut tape, inp);
        let enc = self.actor.aggregator.forward(&mut tape, &enc_in, edges);
        let p = self.latent.project(&mut tape, enc.z);
        tape.data(p).to_vec()
    }
}

impl Policy for MasiaPolicy {
    fn name(&self) -> &str {
        "masia"
    }

    crate::policy::chassis_accessors!();

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let n = self.dims.n_agents;
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_input(input.obs, &mut s.x);
        let inp = CommInput::of_step(input, n, &s.x);
        act_on_tape(&self.actor_store, &mut s.arena, input.avail, mode, out, |tape| {
            let fwd = self.actor.forward(tape, &inp, s.edges.take().unwrap_or_default());
            s.edges = Some(fwd.edges);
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
        let (l, c) = (batch.len, batch.chunks);
        let rows = l * c * n;
        let mut x = Vec::new();
        self.fill_input(&batch.obs, &mut x);
        let inp = CommInput::of_batch(batch, n, &x);
        let fwd = self.actor.forward(tape, &inp, Arc::default());
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let dist = tape.masked_categorical(fwd.logits, Some(avail), &batch.actions);
        let entropy = attention_entropy(&fwd.edges, tape.data(fwd.enc.weights), &batch.active);
        let mut stats = vec![("masia/attention_entropy", entropy)];
        let mut aux_loss = None;
        if self.cfg.repr_coef > 0.0 {
            let target = if self.cfg.latent_model() {
                self.target_projections(&inp, &fwd.edges)
            } else {
                Vec::new()
            };
            let d = LossInput {
                len: l,
                chunks: c,
                state: &batch.state,
                valid: &batch.valid,
                masks: &batch.masks,
                rewards: &batch.rewards,
                actions: &batch.actions,
                target: &target,
            };
            let loss = self.latent.loss(tape, fwd.enc.z, &d);
            stats.push(("masia/reconstruction", loss.reconstruction));
            if self.cfg.latent_model() {
                stats.push(("masia/latent_prediction", loss.latent_prediction));
                stats.push(("masia/reward_prediction", loss.reward_prediction));
            }
            aux_loss = Some(loss.total);
        }
        ActorEval::of(dist, aux_loss, stats)
    }

    fn after_update(
        &mut self,
        info: &UpdateInfo,
        actor_optim: &mut grdc_nn::Adam,
    ) -> Vec<(String, f64)> {
        let _ = (info, actor_optim);
        // The momentum copy (`momentum_tau = 1`): the next update compares with this one's
        // parameters.
        self.target.copy_values_from(&self.actor_store);
        Vec::new()
    }

    fn after_load(&mut self) {
        self.target.copy_values_from(&self.actor_store);
    }

    fn metric_keys(&self) -> Vec<String> {
        let mut keys = vec!["masia/attention_entropy"];
        if self.cfg.repr_coef > 0.0 {
            keys.push("masia/reconstruction");
            if self.cfg.latent_model() {
                keys.extend(["masia/latent_prediction", "masia/reward_prediction"]);
            }
        }
        keys.into_iter().map(String::from).collect()
    }
}
