//! [`KeyedPolicy`]: a team actor with a stochastic part drawn from keyed noise — TGCNet's
//! hard-attention graph and G2ANet's hard attention (Gumbel), ROMA's roles (Gaussian) — on
//! the MAPPO chassis: MAPPO's centralised recurrent critic and loss, plus the method's own
//! auxiliary loss where it has one.
//!
//! The noise is keyed by the stored observation rows (GRDC's keyed noise, with a salt of
//! the method's own and the update count): the update's re-evaluation of a stored step draws
//! the rollout's sample again, so the PPO ratio compares the same stochastic network. Greedy
//! acting draws no noise.

use grdc_nn::{Mode, ParamStore, Tape, Tensor, Var};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::comm::model::CommInput;
use crate::grdc::graph::{keyed_gumbel, keyed_normal, noise_salt};
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput, UpdateInfo,
    act_on_tape, actor_inputs,
};
use crate::tgcnet::coarsen::{Coarsening, normalize_adjacency};

/// The distribution of the keyed noise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyedNoise {
    /// Standard Gumbel (a graph's Gumbel-softmax).
    Gumbel,
    /// Standard normal (a reparameterised Gaussian sample).
    Normal,
}

/// A team actor with a stochastic part drawn from keyed noise.
pub trait KeyedActor: Send + Sync + Sized {
    /// The method's options.
    type Config: Clone + Send + Sync;
    /// Buffers kept between rollout steps so that a step allocates nothing.
    type Buffers: Default + Send + Sync;
    /// What a forward returns (vars on the caller's tape).
    type Output;
    /// The algorithm name.
    const NAME: &'static str;
    /// Mixed into the seed so that the method's noise is not another's.
    const NOISE_DOMAIN: u64;
    /// The distribution of the noise.
    const NOISE: KeyedNoise;

    /// Check the options' ranges.
    fn validate(cfg: &Self::Config) -> Result<(), OptionError>;

    /// Register the actor under `actor.*` in `store` for teams of `n` agents.
    fn new(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &Self::Config,
        rng: &mut ChaCha8Rng,
    ) -> Self;

    /// Values of keyed noise per observation row that a forward reads.
    fn noise_per_row(&self) -> usize;

    /// The forward; `noise [R, noise_per_row]`, `None` when acting greedily.
    ///
    /// # Shapes
    /// See [`CommInput`]; `R = L·G·N`.
    fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        bufs: &mut Self::Buffers,
    ) -> Self::Output;

    /// The raw GRU states `[L, G·N, H]` (the recurrent state to store) and the action
    /// logits `[R, A]` of a forward.
    fn step_outputs(out: &Self::Output) -> (Var, Var);

    /// The names of the diagnostics of [`KeyedActor::evaluate_terms`].
    fn metric_keys(&self) -> Vec<String>;

    /// The critic's graph coarsening, where the method's options ask for one (TGCNet's
    /// `critic = "coarsened"`): the critic then reads [`Coarsening`] of the observations over
    /// the graph of [`KeyedActor::adjacency`] in place of the state.
    fn graph_critic(&self) -> Option<GraphCritic> {
        None
    }

    /// The hard graph `[T, N, N]` (self loops included) of a forward, for a graph critic.
    fn adjacency(out: &Self::Output) -> Option<Var> {
        let _ = out;
        None
    }

    /// The auxiliary loss (weighted) and the diagnostics of an update's forward of `batch`.
    ///
    /// # Shapes
    /// `out` and `inp` of `L·G·N` rows → loss `[]` (where the method has one).
    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &Self::Output,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>);
}

/// What a graph critic ([`KeyedActor::graph_critic`]) reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GraphCritic {
    /// Width `E` of the coarsening's convolutions.
    pub dim: usize,
    /// Whether the global state follows the coarsened observations in the critic's input.
    pub with_state: bool,
}

/// The coarsening of a graph critic and where its input goes.
struct CoarsenedCritic {
    net: Coarsening,
    with_state: bool,
}

/// A [`KeyedActor`] with MAPPO's critic.
pub struct KeyedPolicy<A: KeyedActor> {
    dims: PolicyDims,
    model: ModelConfig,
    seed: u64,
    /// Updates completed (the salt of the keyed noise).
    updates: u64,
    actor_store: ParamStore,
    actor: A,
    /// MAPPO's critic (its actor half is unused); its input is the state, or the
    /// coarsening's output with a graph critic.
    critic: MappoPolicy,
    coarsen: Option<CoarsenedCritic>,
    scratch: Scratch<A::Buffers>,
}

#[derive(Default)]
struct Scratch<B> {
    x: Vec<f32>,
    noise: Vec<f32>,
    bufs: B,
    arena: Option<grdc_nn::Arena>,
    /// A graph critic's graph `[B, N, N]`, its normalisation, the degrees' `d^{−1/2}`, the
    /// critic's input rows and the coarsening's arena.
    adjacency: Vec<f32>,
    normalized: Vec<f32>,
    inv_sqrt: Vec<f32>,
    critic_in: Vec<f32>,
    critic_arena: Option<grdc_nn::Arena>,
}

#[derive(Serialize, Deserialize)]
struct Extra {
    updates: u64,
}

impl<A: KeyedActor> KeyedPolicy<A> {
    /// Build the method with parameters initialised from `rng`; `seed` keys the graph's
    /// noise.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: A::Config,
        seed: u64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        A::validate(&cfg)?;
        model.validate()?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = A::new(&mut actor_store, n_agents, input, n_actions, &model, &cfg, rng);
        let graph = actor.graph_critic();
        let critic_in = match graph {
            None => state_dim,
            Some(g) => obs_dim + if g.with_state { state_dim } else { 0 },
        };
        let mut critic =
            MappoPolicy::new(n_agents, obs_dim, critic_in, n_actions, model.clone(), rng);
        let coarsen = graph.map(|g| CoarsenedCritic {
            net: Coarsening::new(critic.critic_params_mut(), n_agents, obs_dim, g.dim, rng),
            with_state: g.with_state,
        });
        // The chassis' sizes: the actor's recurrent state has MAPPO's width; the env's state.
        let dims = PolicyDims { state_dim, ..critic.dims() };
        Ok(Self {
            dims,
            model,
            seed,
            updates: 0,
            actor_store,
            actor,
            critic,
            coarsen,
            scratch: Scratch::default(),
        })
    }

    /// The graph critic's coarsening, if the policy has one.
    pub fn coarsening(&self) -> Option<&Coarsening> {
        self.coarsen.as_ref().map(|c| &c.net)
    }

    /// The actor network.
    pub fn actor(&self) -> &A {
        &self.actor
    }

    fn fill_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, out);
    }

    /// The graph noise `[rows, noise_per_row]` keyed by the stored `obs` rows.
    fn noise(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        let salt = noise_salt(self.seed ^ A::NOISE_DOMAIN, self.updates);
        let k = self.actor.noise_per_row();
        match A::NOISE {
            KeyedNoise::Gumbel => keyed_gumbel(salt, obs, o, n, k, out),
            KeyedNoise::Normal => keyed_normal(salt, obs, o, n, k, out),
        }
    }
}

impl<A: KeyedActor> KeyedPolicy<A> {
    /// The graph of a training rollout's step `input` (the keyed noise of [`Policy::act`]
    /// in the sampling mode) into `s.adjacency`, for a graph critic's bootstrap values.
    fn step_graph(&self, input: &StepInput<'_>, s: &mut Scratch<A::Buffers>) {
        self.fill_input(input.obs, &mut s.x);
        self.noise(input.obs, &mut s.noise);
        let inp = CommInput::of_step(input, self.dims.n_agents, &s.x);
        let arena = s.arena.take().unwrap_or_default();
        let mut tape = Tape::with_arena(&self.actor_store, arena, Mode::Inference);
        let fwd = self.actor.forward(&mut tape, &inp, Some(&s.noise), &mut s.bufs);
        let a = A::adjacency(&fwd).expect("a graph critic's actor has a graph");
        s.adjacency.clear();
        s.adjacency.extend_from_slice(tape.data(a));
        s.arena = Some(tape.into_arena());
    }

    /// A graph critic's input rows `[B, S']` of (G4)–(G5) (docs/algorithms/tgcnet.md) into
    /// `s.critic_in`: the coarsened observations `u` of `obs [B,N,O]` over the graph in
    /// `s.adjacency`, each followed by its row of `state [B,S]` with `with_state`; with
    /// the critic parameters `store`.
    fn coarsened_rows(
        &self,
        store: &ParamStore,
        obs: &[f32],
        state: &[f32],
        s: &mut Scratch<A::Buffers>,
    ) {
        let c = self.coarsen.as_ref().expect("a graph critic");
        let PolicyDims { n_agents: n, obs_dim: o, state_dim: sd, .. } = self.dims;
        let teams = obs.len() / (n * o);
        normalize_adjacency(&s.adjacency, n, &mut s.normalized, &mut s.inv_sqrt);
        let arena = s.critic_arena.take().unwrap_or_default();
        let mut tape = Tape::with_arena(store, arena, Mode::Inference);
        let x = tape.constant_slice([teams * n, o], obs);
        let adjacency = tape.constant_slice([teams, n, n], &s.normalized);
        let u = c.net.forward(&mut tape, x, adjacency, teams);
        let u = tape.data(u);
        s.critic_in.clear();
        if c.with_state {
            for (row, st) in u.chunks_exact(o).zip(state.chunks_exact(sd)) {
                s.critic_in.extend_from_slice(row);
                s.critic_in.extend_from_slice(st);
            }
        } else {
            s.critic_in.extend_from_slice(u);
        }
        s.critic_arena = Some(tape.into_arena());
    }

    /// A graph critic's `values [B,N]` and new states `h_critic [B,N,Hc]` of step `input`
    /// over the graph in `s.adjacency`, with the critic parameters `critic` (the policy's
    /// own for `None`).
    fn coarsened_values(
        &mut self,
        critic: Option<&ParamStore>,
        input: &StepInput<'_>,
        s: &mut Scratch<A::Buffers>,
        values: &mut [f32],
        h_critic: &mut [f32],
    ) {
        let store = critic.unwrap_or(self.critic.critic_params());
        self.coarsened_rows(store, input.obs, input.state, s);
        let input = StepInput { state: &s.critic_in, ..*input };
        self.critic.critic_values(critic, &input, values, h_critic);
    }

    /// The graphs `[L·C, N, N]` of a shard's stored steps from the actor as it is now, with
    /// the rollout's keyed noise (until the actor steps, those of the update's actor
    /// evaluation).
    fn batch_graphs(&self, batch: &ChunkBatch) -> Vec<f32> {
        let n = self.dims.n_agents;
        let (mut x, mut noise) = (Vec::new(), Vec::new());
        self.fill_input(&batch.obs, &mut x);
        self.noise(&batch.obs, &mut noise);
        let inp = CommInput::of_batch(batch, n, &x);
        let mut bufs = A::Buffers::default();
        let mut tape = Tape::inference(&self.actor_store);
        let fwd = self.actor.forward(&mut tape, &inp, Some(&noise), &mut bufs);
        let a = A::adjacency(&fwd).expect("a graph critic's actor has a graph");
        tape.data(a).to_vec()
    }

    /// A graph critic's input variable `[L·C, S']` of a shard on `tape` (a tape over a
    /// critic store), over the graphs the update's actor evaluation of the shard left in
    /// `batch.critic_cache`: the original's learner takes them from the one forward of its
    /// loss, before its step. Without them (a critic evaluated on its own) the actor as it
    /// is now draws them ([`Self::batch_graphs`]). No gradient reaches the actor.
    fn coarsened_batch(&self, tape: &mut Tape<'_>, batch: &ChunkBatch) -> Var {
        let c = self.coarsen.as_ref().expect("a graph critic");
        let PolicyDims { n_agents: n, obs_dim: o, state_dim: sd, .. } = self.dims;
        let teams = batch.len * batch.chunks;
        let drawn = batch.critic_cache.is_empty().then(|| self.batch_graphs(batch));
        let graphs = drawn.as_deref().unwrap_or(&batch.critic_cache);
        let (mut normalized, mut inv_sqrt) = (Vec::new(), Vec::new());
        normalize_adjacency(graphs, n, &mut normalized, &mut inv_sqrt);
        let obs = tape.constant_slice([teams * n, o], &batch.obs);
        let adjacency = tape.constant_owned(Tensor::from_vec([teams, n, n], normalized));
        let u = c.net.forward(tape, obs, adjacency, teams);
        if !c.with_state {
            return u;
        }
        let state = tape.constant_slice([teams, sd], &batch.state);
        tape.concat(&[u, state], 1)
    }
}

impl<A: KeyedActor> Policy for KeyedPolicy<A> {
    fn name(&self) -> &str {
        A::NAME
    }

    crate::policy::chassis_accessors!(stores);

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
        let graph = self.coarsen.is_some();
        act_on_tape(&self.actor_store, &mut s.arena, input.avail, mode, out, |tape| {
            let fwd = self.actor.forward(tape, &inp, noise, &mut s.bufs);
            if let Some(a) = A::adjacency(&fwd).filter(|_| graph) {
                s.adjacency.clear();
                s.adjacency.extend_from_slice(tape.data(a));
            }
            A::step_outputs(&fwd)
        });
        if graph {
            self.coarsened_values(None, input, &mut s, out.values, out.h_critic);
        } else {
            self.critic.critic_values(None, input, out.values, out.h_critic);
        }
        self.scratch = s;
    }

    fn critic_values(
        &mut self,
        critic: Option<&ParamStore>,
        input: &StepInput<'_>,
        values: &mut [f32],
        h_critic: &mut [f32],
    ) {
        if self.coarsen.is_none() {
            self.critic.critic_values(critic, input, values, h_critic);
            return;
        }
        let mut s = std::mem::take(&mut self.scratch);
        self.step_graph(input, &mut s);
        self.coarsened_values(critic, input, &mut s, values, h_critic);
        self.scratch = s;
    }

    fn evaluate_critic(&self, tape: &mut Tape<'_>, batch: &ChunkBatch) -> Var {
        if self.coarsen.is_none() {
            return self.critic.evaluate_critic(tape, batch);
        }
        let input = self.coarsened_batch(tape, batch);
        self.critic.evaluate_critic_on(tape, batch, input)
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
        let mut bufs = A::Buffers::default();
        let fwd = self.actor.forward(tape, &inp, Some(&noise), &mut bufs);
        let (_, logits) = A::step_outputs(&fwd);
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let dist = tape.masked_categorical(logits, Some(avail), &batch.actions);
        let (aux_loss, stats) = self.actor.evaluate_terms(tape, &fwd, &inp, batch);
        let mut ev = ActorEval::of(dist, aux_loss, stats);
        if self.coarsen.is_some() {
            let a = A::adjacency(&fwd).expect("a graph critic's actor has a graph");
            ev.critic_cache = Some(tape.data(a).to_vec());
        }
        ev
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
        self.actor.metric_keys()
    }

    fn extra_state(&self) -> serde_json::Value {
        serde_json::to_value(Extra { updates: self.updates }).expect("serialisable")
    }

    fn load_extra_state(&mut self, value: &serde_json::Value) -> Result<(), String> {
        let e: Extra =
            serde_json::from_value(value.clone()).map_err(|e| format!("{} state: {e}", A::NAME))?;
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
