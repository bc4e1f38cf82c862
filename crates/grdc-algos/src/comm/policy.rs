//! [`CommPolicy`]: CommNet, TarMAC or DGN on the MAPPO chassis — the actors of
//! [`super::model`] and [`super::dgn`] with MAPPO's centralised recurrent critic and MAPPO's
//! loss (no auxiliary term, porting rule C4 of spec `baselines.md`: the originals' learners
//! are replaced by the chassis).

use std::sync::Arc;

use grdc_nn::ops::grdc_ops::EdgeList;
use grdc_nn::{ParamStore, Tape};
use rand_chacha::ChaCha8Rng;

use super::config::CommConfig;
use super::dgn::{DgnActor, DgnBuffers};
use super::model::{CommActor, CommInput, CommMethod, CommOutput};
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput, act_on_tape,
    actor_inputs,
};

/// The actor of a communication baseline.
#[derive(Debug, Clone)]
pub enum TeamActor {
    /// CommNet or TarMAC: rounds of messages with CommNet's update.
    Channel(CommActor),
    /// DGN: relation layers over neighbourhoods with a self loop.
    Relation(DgnActor),
}

impl TeamActor {
    /// The method.
    pub fn method(&self) -> CommMethod {
        match self {
            Self::Channel(a) => a.method,
            Self::Relation(_) => CommMethod::Dgn,
        }
    }

    /// The forward of the actor (`bufs`: DGN's buffers, see [`DgnActor::forward`]).
    ///
    /// # Shapes
    /// See [`CommInput`] and [`CommOutput`].
    pub fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        edges: Arc<EdgeList>,
        bufs: &mut DgnBuffers,
    ) -> CommOutput {
        match self {
            Self::Channel(a) => a.forward(tape, inp, edges),
            Self::Relation(a) => a.forward(tape, inp, edges, bufs),
        }
    }
}

/// A communication baseline.
pub struct CommPolicy {
    dims: PolicyDims,
    model: ModelConfig,
    relation_kl: f32,
    actor_store: ParamStore,
    actor: TeamActor,
    /// MAPPO's critic (its actor half is unused).
    critic: MappoPolicy,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    edges: Option<Arc<EdgeList>>,
    bufs: DgnBuffers,
    arena: Option<grdc_nn::Arena>,
}

impl CommPolicy {
    /// Build `method` with parameters initialised from `rng`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        method: CommMethod,
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: CommConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        cfg.validate()?;
        model.validate()?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = match method {
            CommMethod::Dgn => TeamActor::Relation(DgnActor::new(
                &mut actor_store,
                input,
                n_actions,
                &model,
                &cfg,
                rng,
            )),
            _ => TeamActor::Channel(CommActor::new(
                &mut actor_store,
                method,
                input,
                n_actions,
                &model,
                &cfg,
                rng,
            )),
        };
        let critic = MappoPolicy::new(n_agents, obs_dim, state_dim, n_actions, model.clone(), rng);
        // The chassis' sizes: the actor's recurrent state has MAPPO's width.
        let dims = critic.dims();
        let relation_kl = cfg.relation_kl;
        Ok(Self {
            dims,
            model,
            relation_kl,
            actor_store,
            actor,
            critic,
            scratch: Scratch::default(),
        })
    }

    /// The actor network.
    pub fn actor(&self) -> &TeamActor {
        &self.actor
    }

    fn fill_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, out);
    }
}

impl Policy for CommPolicy {
    fn name(&self) -> &str {
        self.actor.method().name()
    }

    crate::policy::chassis_accessors!();

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let n = self.dims.n_agents;
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_input(input.obs, &mut s.x);
        let inp = CommInput::of_step(input, n, &s.x);
        act_on_tape(&self.actor_store, &mut s.arena, input.avail, mode, out, |tape| {
            let edges = s.edges.take().unwrap_or_default();
            let fwd = self.actor.forward(tape, &inp, edges, &mut s.bufs);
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
        let mut bufs = DgnBuffers::default();
        let fwd = self.actor.forward(tape, &inp, Arc::default(), &mut bufs);
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let dist = tape.masked_categorical(fwd.logits, Some(avail), &batch.actions);
        let self_loops = self.actor.method() == CommMethod::Dgn;
        let senders = mean_senders(&fwd.edges, &batch.active, self_loops);
        let mut stats = vec![("comm/senders", senders)];
        if let Some(w) = fwd.weights {
            stats.push((
                "comm/attention_entropy",
                attention_entropy(&fwd.edges, tape.data(w), &batch.active),
            ));
        }
        let mut aux_loss = None;
        if let (TeamActor::Relation(dgn), true) = (&self.actor, self.relation_kl > 0.0) {
            let dims = (l, c, n);
            let first = bufs.first_layer();
            let kl = dgn.temporal_kl(tape, first, &fwd.edges, dims, &batch.masks, &batch.active);
            let value = kl.map_or(0.0, |v| tape.item(v));
            stats.push(("comm/relation_kl", value));
            aux_loss = kl.map(|v| tape.scale(v, self.relation_kl));
        }
        ActorEval { log_probs: dist.logp, entropy: dist.entropy, aux_loss, stats, pooled: None }
    }

    fn metric_keys(&self) -> Vec<String> {
        let mut keys = vec!["comm/senders".to_string()];
        if self.actor.method() != CommMethod::CommNet {
            keys.push("comm/attention_entropy".to_string());
        }
        if self.actor.method() == CommMethod::Dgn && self.relation_kl > 0.0 {
            keys.push("comm/relation_kl".to_string());
        }
        keys
    }
}

/// The mean number of senders `|E_i|` over the rows with weight `> 0`, not counting the
/// receiver itself where every row begins with it (`self_loops`, DGN's `B_i`).
pub(crate) fn mean_senders(edges: &EdgeList, weights: &[f32], self_loops: bool) -> f32 {
    let (mut sum, mut total) = (0.0f64, 0.0f64);
    let own = usize::from(self_loops);
    for (i, &w) in weights.iter().enumerate() {
        if w > 0.0 {
            sum += f64::from(w) * edges.range(i).len().saturating_sub(own) as f64;
            total += f64::from(w);
        }
    }
    if total == 0.0 { 0.0 } else { (sum / total) as f32 }
}

/// The attention entropy relative to its maximum, `−Σ_j α_ij ln α_ij / ln |E_i|`, averaged
/// over the weighted rows with at least two senders: 1 when every receiver weights its
/// senders equally (CommNet's mean), towards 0 when each listens to one sender.
pub(crate) fn attention_entropy(edges: &EdgeList, alpha: &[f32], weights: &[f32]) -> f32 {
    let (mut sum, mut total) = (0.0f64, 0.0f64);
    for (i, &w) in weights.iter().enumerate() {
        let range = edges.range(i);
        if w <= 0.0 || range.len() < 2 {
            continue;
        }
        let h: f64 = alpha[range.clone()]
            .iter()
            .filter(|&&x| x > 0.0)
            .map(|&x| -f64::from(x) * f64::from(x).ln())
            .sum();
        sum += f64::from(w) * h / (range.len() as f64).ln();
        total += f64::from(w);
    }
    if total == 0.0 { 0.0 } else { (sum / total) as f32 }
}
