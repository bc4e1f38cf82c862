//! [`CommPolicy`]: CommNet, TarMAC, DGN or IC3Net on the MAPPO chassis — the actors of
//! [`super::model`] and [`super::dgn`] with MAPPO's centralised recurrent critic and MAPPO's
//! loss (no auxiliary term, porting rule C4 of spec `baselines.md`: the originals' learners
//! are replaced by the chassis).
//!
//! IC3Net's gate is a second action: sampled with the env action, stored beside it
//! (`aux_actions`), its log-probability added to the action's, so PPO trains both; the last
//! gate is kept in the recurrent state `[h ‖ γ]`, because the gate of `t − 1` decides who
//! talks at `t`.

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
    actor_inputs, choose_actions, choose_first, weighted_mean,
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
    gates: GateScratch,
    arena: Option<grdc_nn::Arena>,
}

/// IC3Net's per-step buffers.
#[derive(Default)]
struct GateScratch {
    /// `[R, H]` the body's states.
    h: Vec<f32>,
    /// `[R]` the gates stored in the state.
    stored: Vec<f32>,
    /// `[R]` the senders' gates of the previous step (0 at an episode start).
    last: Vec<f32>,
    /// `[R]` the gates chosen now and their log-probabilities.
    chosen: Vec<u32>,
    logp: Vec<f32>,
    ones: Vec<f32>,
}

/// Split IC3Net's states `[R, H + 1]` into the body's `[R, H]` and the last gates `[R]`.
fn split_gated(state: &[f32], hidden: usize, h: &mut Vec<f32>, last: &mut Vec<f32>) {
    h.clear();
    last.clear();
    for row in state.chunks_exact(hidden + 1) {
        h.extend_from_slice(&row[..hidden]);
        last.push(row[hidden]);
    }
}

/// The senders' gates of (C7) for `L` steps of `G` teams of `N` agents: at step 0 the
/// stored last gates `last [G·N]`, later the gates chosen the step before (`chosen
/// [L·G·N]`), 0 at an episode start (`masks [L, G]`).
pub(crate) fn sender_gates(
    last: &[f32],
    chosen: &[u32],
    masks: &[f32],
    (l, g, n): (usize, usize, usize),
    out: &mut Vec<f32>,
) {
    out.clear();
    for li in 0..l {
        for gi in 0..g {
            let cont = masks[li * g + gi] > 0.5;
            for i in 0..n {
                let r = gi * n + i;
                let v = match (cont, li) {
                    (false, _) => 0.0,
                    (true, 0) => last[r],
                    (true, _) => chosen[((li - 1) * g + gi) * n + i] as f32,
                };
                out.push(v);
            }
        }
    }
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
        if cfg.gate && matches!(method, CommMethod::CommNet | CommMethod::Dgn) {
            let what = if method == CommMethod::CommNet {
                "CommNet with the gate is IC3Net: use `--algo ic3net`"
            } else {
                "DGN has no talk/silent gate"
            };
            return Err(crate::options::Section("comm").error("gate", format!("true: {what}")));
        }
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
        // The chassis' sizes: the actor's recurrent state has MAPPO's width (IC3Net's one
        // more value, the last gate).
        let mut dims = critic.dims();
        if matches!(&actor, TeamActor::Channel(a) if a.gate.is_some()) {
            dims.actor_hidden += 1;
        }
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
        if let TeamActor::Channel(actor) = &self.actor
            && actor.gate.is_some()
        {
            self.act_gated(input, mode, out);
            return;
        }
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
        let mut talk = None;
        let fwd = match &self.actor {
            TeamActor::Channel(actor) if actor.gate.is_some() => {
                let (mut h, mut last, mut gates) = (Vec::new(), Vec::new(), Vec::new());
                split_gated(&batch.h_actor0, actor.hidden, &mut h, &mut last);
                sender_gates(&last, &batch.aux_actions, &batch.masks, (l, c, n), &mut gates);
                let chosen: Vec<f32> = batch.aux_actions.iter().map(|&g| g as f32).collect();
                talk = Some(weighted_mean(&chosen, &batch.active));
                actor.forward_with(tape, &inp, &h, Some(&gates), Arc::default())
            }
            _ => self.actor.forward(tape, &inp, Arc::default(), &mut bufs),
        };
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let mut dist = tape.masked_categorical(fwd.logits, Some(avail), &batch.actions);
        if let Some(gate_logits) = fwd.gate_logits {
            // The gate is part of the joint action: log-probabilities and entropies add.
            let gate = tape.masked_categorical(gate_logits, None, &batch.aux_actions);
            dist.logp = tape.add(dist.logp, gate.logp);
            dist.entropy = tape.add(dist.entropy, gate.entropy);
        }
        let self_loops = self.actor.method() == CommMethod::Dgn;
        let senders = mean_senders(&fwd.edges, &batch.active, self_loops);
        let mut stats = vec![("comm/senders", senders)];
        if let Some(t) = talk {
            stats.push(("comm/talk_rate", t));
        }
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
        ActorEval::of(dist, aux_loss, stats)
    }

    fn metric_keys(&self) -> Vec<String> {
        let mut keys = vec!["comm/senders".to_string()];
        if matches!(&self.actor, TeamActor::Channel(a) if a.gate.is_some()) {
            keys.push("comm/talk_rate".to_string());
        }
        if matches!(self.actor.method(), CommMethod::TarMac | CommMethod::Dgn) {
            keys.push("comm/attention_entropy".to_string());
        }
        if self.actor.method() == CommMethod::Dgn && self.relation_kl > 0.0 {
            keys.push("comm/relation_kl".to_string());
        }
        keys
    }
}

impl CommPolicy {
    /// IC3Net's rollout step: the senders' last gates, the forward, a gate and an action
    /// per agent (gates drawn first), their joint log-probability, the new state `[h ‖ γ]`.
    fn act_gated(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let TeamActor::Channel(actor) = &self.actor else { unreachable!("a gated channel") };
        let n = self.dims.n_agents;
        let (b, hid) = (input.num_envs, actor.hidden);
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_input(input.obs, &mut s.x);
        let gs = &mut s.gates;
        split_gated(input.h_actor, hid, &mut gs.h, &mut gs.stored);
        sender_gates(&gs.stored, &[], input.masks, (1, b, n), &mut gs.last);
        let inp = CommInput::of_step(input, n, &s.x);
        let arena = s.arena.take().unwrap_or_default();
        let mut tape = Tape::with_arena(&self.actor_store, arena, grdc_nn::Mode::Inference);
        let edges = s.edges.take().unwrap_or_default();
        let fwd = actor.forward_with(&mut tape, &inp, &gs.h, Some(&gs.last), edges);
        let gate_logits = fwd.gate_logits.expect("IC3Net's gate");
        let (ones, chosen, logp) = (&mut gs.ones, &mut gs.chosen, &mut gs.logp);
        let mode = choose_first(&mut tape, gate_logits, 2, mode, ones, chosen, logp);
        choose_actions(&mut tape, fwd.logits, input.avail, mode, out.actions, out.log_probs);
        for (lp, g) in out.log_probs.iter_mut().zip(&gs.logp) {
            *lp += g;
        }
        out.aux_actions.copy_from_slice(&gs.chosen);
        let hs = tape.data(fwd.hs);
        for (r, row) in out.h_actor.chunks_exact_mut(hid + 1).enumerate() {
            row[..hid].copy_from_slice(&hs[r * hid..(r + 1) * hid]);
            row[hid] = gs.chosen[r] as f32;
        }
        s.edges = Some(fwd.edges);
        s.arena = Some(tape.into_arena());
        self.scratch = s;
        self.critic.critic_values(None, input, out.values, out.h_critic);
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
