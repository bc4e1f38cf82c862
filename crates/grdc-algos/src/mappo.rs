//! MAPPO's recurrent actor and centralised recurrent critic (marlbenchmark/on-policy
//! `R_Actor` / `R_Critic`, shared parameters across agents).
//!
//! Body of both networks (`use_feature_normalization`, `layer_N = 1`, rmappo):
//!
//! (1) `x ← LN(x)`
//! (2) `x ← LN(act(W₁ x + b₁))`, `x ← LN(act(W₂ x + b₂))`
//! (3) `h_t = GRU(x, h_{t−1} · m_t)`, `y = LN(h_t)`
//!
//! Actor head: `logits = W_π y` (orthogonal gain 0.01), unavailable actions masked, categorical.
//! Critic head: `V = W_v y` (gain 1). Hidden layers use orthogonal gain √2 (ReLU) or 5/3
//! (Tanh), GRU weights orthogonal gain 1, every bias 0.
//!
//! Actor input: the agent's observation (optionally with a one-hot agent id). Critic input:
//! the global state (optionally with a one-hot agent id; with `death_mask` a dead agent's
//! state is zeroed except its id, on-policy's `use_mustalive`). This is not on-policy's
//! SMAC `use_state_agent` state, which re-expresses every unit relative to the agent. When neither option is on,
//! every agent of an env has the same critic input, so the critic runs once per env and its
//! value and state are shared by the agents. Otherwise the per-agent rows are not built: (1)
//! and the first layer of (2) run factored per env ([`RecurrentBody::forward_agent_rows`]).

use grdc_nn::{
    Activation, AgentRows, Gru, LayerNorm, Linear, Mode, ParamStore, Shape, Tape, Tensor, Var,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::options::{OptionError, Section};
use crate::policy::{ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput};

/// Hidden activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActivationKind {
    /// ReLU, hidden gain √2.
    Relu,
    /// Tanh, hidden gain 5/3.
    Tanh,
}

impl ActivationKind {
    /// The engine's activation.
    pub fn activation(self) -> Activation {
        match self {
            ActivationKind::Relu => Activation::Relu,
            ActivationKind::Tanh => Activation::Tanh,
        }
    }

    /// PyTorch's `calculate_gain` of the activation.
    pub fn gain(self) -> f32 {
        match self {
            ActivationKind::Relu => std::f32::consts::SQRT_2,
            ActivationKind::Tanh => 5.0 / 3.0,
        }
    }
}

/// Network options (`[model]` in a run configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Width `H` of every hidden layer and of the GRU, in `1..=16384` (default 64).
    pub hidden: usize,
    /// Hidden activation (default `relu`; on-policy's MPE spread script selects `tanh`).
    pub activation: ActivationKind,
    /// LayerNorm over the raw input (default true).
    pub feature_norm: bool,
    /// Orthogonal gain of the policy head (default 0.01).
    pub policy_gain: f32,
    /// Append a one-hot agent id to the actor's observation (default false).
    pub actor_agent_id: bool,
    /// Append a one-hot agent id to the critic's state (default false).
    pub critic_agent_id: bool,
    /// Zero a dead agent's critic state, keeping its id (default false).
    pub death_mask: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            activation: ActivationKind::Relu,
            feature_norm: true,
            policy_gain: 0.01,
            actor_agent_id: false,
            critic_agent_id: false,
            death_mask: false,
        }
    }
}

impl ModelConfig {
    /// Check the ranges (`hidden` in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), `policy_gain` finite and `≥ 0`); the error names the
    /// option and its value.
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("model");
        s.size("hidden", self.hidden)?;
        s.non_negative("policy_gain", self.policy_gain)
    }
}

/// The policy MLP of the communicating actors, registered as `actor.policy.{fc,ln,head}`:
///
/// ```text
/// logits = W_2 LN(act(W_1 x + b_1)) + b_2          (W_2 orthogonal with gain `policy_gain`)
/// ```
#[derive(Debug, Clone)]
pub struct PolicyMlp {
    /// `W_1, b_1`.
    pub fc: Linear,
    /// The LayerNorm.
    pub ln: LayerNorm,
    /// `W_2, b_2`.
    pub head: Linear,
    act: Activation,
}

impl PolicyMlp {
    /// Register the MLP from `input` features to `n_actions` logits through `H` units.
    pub fn new(
        store: &mut ParamStore,
        input: usize,
        n_actions: usize,
        cfg: &ModelConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let h = cfg.hidden;
        let fc = Linear::new(store, "actor.policy.fc", input, h, cfg.activation.gain(), rng);
        let ln = LayerNorm::new(store, "actor.policy.ln", h);
        let head = Linear::new(store, "actor.policy.head", h, n_actions, cfg.policy_gain, rng);
        Self { fc, ln, head, act: cfg.activation.activation() }
    }

    /// The logits.
    ///
    /// # Shapes
    /// `x [R, input]` → `[R, A]`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        let f = self.fc.forward_act(tape, x, self.act);
        let f = self.ln.forward(tape, f);
        self.head.forward(tape, f)
    }
}

/// MLP + GRU + LayerNorm body, eqs. (1)–(3).
#[derive(Debug, Clone)]
pub struct RecurrentBody {
    norm_in: Option<LayerNorm>,
    fc1: Linear,
    ln1: LayerNorm,
    fc2: Linear,
    ln2: LayerNorm,
    gru: Gru,
    ln_out: LayerNorm,
    act: Activation,
    /// Width `H`.
    pub hidden: usize,
}

impl RecurrentBody {
    /// Register the body's parameters under `name` in `store`.
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        input: usize,
        cfg: &ModelConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let h = cfg.hidden;
        let g = cfg.activation.gain();
        let norm_in =
            cfg.feature_norm.then(|| LayerNorm::new(store, &format!("{name}.feature_norm"), input));
        let fc1 = Linear::new(store, &format!("{name}.fc1"), input, h, g, rng);
        let ln1 = LayerNorm::new(store, &format!("{name}.ln1"), h);
        let fc2 = Linear::new(store, &format!("{name}.fc2"), h, h, g, rng);
        let ln2 = LayerNorm::new(store, &format!("{name}.ln2"), h);
        let gru = Gru::new(store, &format!("{name}.gru"), h, h, rng);
        let ln_out = LayerNorm::new(store, &format!("{name}.gru_norm"), h);
        Self {
            norm_in,
            fc1,
            ln1,
            fc2,
            ln2,
            gru,
            ln_out,
            act: cfg.activation.activation(),
            hidden: h,
        }
    }

    /// Run the body over a sequence.
    ///
    /// # Shapes
    /// `x [T, R, in]`, `h0 [R, H]`, `masks [T, R]` → `(y [T, R, H] after the output LayerNorm,
    /// h [T, R, H] raw GRU states)`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var, h0: Var, masks: Var) -> (Var, Var) {
        let mut x = x;
        if let Some(n) = &self.norm_in {
            x = n.forward(tape, x);
        }
        let x = self.fc1.forward_act(tape, x, self.act);
        self.after_fc1(tape, x, h0, masks)
    }

    /// [`RecurrentBody::forward`] over `L` steps of `G` teams of `N` agents from plain slices:
    /// the team masks are spread over the agents, and `y` comes back as agent rows
    /// `r = (l·G + g)·N + i` (the trajectory embeddings of the communicating actors).
    ///
    /// # Shapes
    /// `x [L, G, N, in]`, `h0 [G, N, H]`, `masks [L, G]` → `(y [L·G·N, H], h [L, G·N, H] raw GRU
    /// states)`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_teams(
        &self,
        tape: &mut Tape<'_>,
        (l, g, n): (usize, usize, usize),
        input: usize,
        x: &[f32],
        h0: &[f32],
        masks: &[f32],
    ) -> (Var, Var) {
        assert_eq!(
            x.len(),
            l * g * n * input,
            "forward_teams: x has {} values for [{l}, {g}, {n}, {input}]",
            x.len()
        );
        let x = tape.constant_slice([l, g * n, input], x);
        let h0 = tape.constant_slice([g * n, self.hidden], h0);
        let mut spread = tape.alloc(Shape::new(&[l, g * n]));
        for (dst, &m) in spread.data_mut().chunks_exact_mut(n).zip(masks) {
            dst.fill(m);
        }
        let m = tape.constant_owned(spread);
        let (y, hs) = self.forward(tape, x, h0, m);
        (tape.reshape(y, [l * g * n, self.hidden]), hs)
    }

    /// [`RecurrentBody::forward`] of the agent-specific critic rows `x_r = [a_r s_e; e_i]`
    /// (row `r = e·N + i` of each step), with eq. (1) and the first layer of (2) factored
    /// per env ([`Tape::agent_state_linear`]) instead of over `N` copies of every state.
    ///
    /// # Shapes
    /// `state [T·E, S]`, `alive [T·E, N]`, `h0 [E·N, H]`, `masks [T, E·N]` → `(y, h)
    /// [T, E·N, H]`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_agent_rows(
        &self,
        tape: &mut Tape<'_>,
        state: Var,
        alive: Option<Var>,
        rows: AgentRows,
        t_len: usize,
        h0: Var,
        masks: Var,
    ) -> (Var, Var) {
        let norm = self.norm_in.as_ref().map(|n| (tape.param(n.weight), tape.param(n.bias)));
        let rows = AgentRows { eps: self.norm_in.as_ref().map_or(rows.eps, |n| n.eps), ..rows };
        let w = tape.param(self.fc1.weight);
        let b = self.fc1.bias.map(|b| tape.param(b));
        let x = tape.agent_state_linear(state, alive, rows, norm, w, b, self.act);
        let r = tape.shape(x).dims()[0] / t_len;
        let x = tape.reshape(x, [t_len, r, self.hidden]);
        self.after_fc1(tape, x, h0, masks)
    }

    /// Eqs. (2)–(3) after the first linear layer and its activation.
    fn after_fc1(&self, tape: &mut Tape<'_>, x: Var, h0: Var, masks: Var) -> (Var, Var) {
        let x = self.ln1.forward(tape, x);
        let x = self.fc2.forward_act(tape, x, self.act);
        let x = self.ln2.forward(tape, x);
        let (hs, _) = self.gru.forward_seq(tape, x, h0, Some(masks));
        let y = self.ln_out.forward(tape, hs);
        (y, hs)
    }
}

/// The MAPPO policy: shared recurrent actor, centralised recurrent critic.
pub struct MappoPolicy {
    dims: PolicyDims,
    cfg: ModelConfig,
    actor_store: ParamStore,
    critic_store: ParamStore,
    actor: RecurrentBody,
    head: Linear,
    critic: RecurrentBody,
    value_head: Linear,
    arena: Option<grdc_nn::Arena>,
    scratch: Scratch,
}

/// Reused per-step input buffers of [`MappoPolicy::act`].
#[derive(Default)]
struct Scratch {
    actor_in: Vec<f32>,
    masks: Vec<f32>,
    h_critic: Vec<f32>,
    probs: Vec<f32>,
}

impl MappoPolicy {
    /// Build with parameters initialised from `rng`. `n_agents`, `obs_dim`, `state_dim` and
    /// `n_actions` come from the env.
    ///
    /// # Panics
    /// If `cfg` fails [`ModelConfig::validate`] (callers check user configurations first).
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        cfg: ModelConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("invalid model configuration: {e}");
        }
        let h = cfg.hidden;
        let actor_in = obs_dim + if cfg.actor_agent_id { n_agents } else { 0 };
        let critic_in = state_dim + if cfg.critic_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = RecurrentBody::new(&mut actor_store, "actor", actor_in, &cfg, rng);
        let head = Linear::new(&mut actor_store, "actor.head", h, n_actions, cfg.policy_gain, rng);
        let mut critic_store = ParamStore::new();
        let critic = RecurrentBody::new(&mut critic_store, "critic", critic_in, &cfg, rng);
        let value_head = Linear::new(&mut critic_store, "critic.value_head", h, 1, 1.0, rng);
        let dims = PolicyDims {
            n_agents,
            obs_dim,
            state_dim,
            n_actions,
            actor_hidden: h,
            critic_hidden: h,
        };
        Self {
            dims,
            cfg,
            actor_store,
            critic_store,
            actor,
            head,
            critic,
            value_head,
            arena: Some(grdc_nn::Arena::new()),
            scratch: Scratch::default(),
        }
    }

    /// The network options.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Whether the critic runs once per env (its input is identical for all agents).
    fn shared_critic(&self) -> bool {
        !self.cfg.critic_agent_id && !self.cfg.death_mask
    }

    fn actor_in_dim(&self) -> usize {
        self.dims.obs_dim + if self.cfg.actor_agent_id { self.dims.n_agents } else { 0 }
    }

    /// Actor inputs `[R = G·N, in]` from `obs [G, N, O]`.
    fn fill_actor_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        if !self.cfg.actor_agent_id {
            out.clear();
            out.extend_from_slice(obs);
            return;
        }
        let d = self.actor_in_dim();
        let rows = obs.len() / o;
        out.clear();
        out.resize(rows * d, 0.0);
        for r in 0..rows {
            out[r * d..r * d + o].copy_from_slice(&obs[r * o..(r + 1) * o]);
            out[r * d + o + r % n] = 1.0;
        }
    }

    /// The critic over `t_len` steps of `envs` envs: the state rows once per env when the
    /// critic is shared, else the agent rows of [`RecurrentBody::forward_agent_rows`].
    /// `state` is the critic's input, the env's global state or what a method puts in its
    /// place (TGCNet's coarsened observations).
    ///
    /// # Shapes
    /// `state [T·E, S]`, `alive [T, E, N]`, `h0 [E·k, H]`, `masks [T, E·k]` → `(y, h)
    /// [T, E·k, H]` with `k` = [`Self::critic_rows_per_env`].
    #[allow(clippy::too_many_arguments)]
    fn critic_forward(
        &self,
        tape: &mut Tape<'_>,
        sv: Var,
        alive: &[f32],
        t_len: usize,
        envs: usize,
        h0: Var,
        masks: Var,
    ) -> (Var, Var) {
        let (n, sd) = (self.dims.n_agents, self.dims.state_dim);
        if self.shared_critic() {
            let x = tape.reshape(sv, [t_len, envs, sd]);
            return self.critic.forward(tape, x, h0, masks);
        }
        let av = self.cfg.death_mask.then(|| tape.constant_slice([t_len * envs, n], alive));
        let rows = AgentRows {
            agents: n,
            agent_id: self.cfg.critic_agent_id,
            death_mask: self.cfg.death_mask,
            eps: 1e-5,
        };
        self.critic.forward_agent_rows(tape, sv, av, rows, t_len, h0, masks)
    }

    /// Critic rows per env (1 when shared, else `N`).
    fn critic_rows_per_env(&self) -> usize {
        if self.shared_critic() { 1 } else { self.dims.n_agents }
    }

    /// Gather critic states `[G, N, H]` into the critic's row layout.
    fn critic_rows_hidden(&self, h: &[f32], out: &mut Vec<f32>) {
        let (n, hd) = (self.dims.n_agents, self.dims.critic_hidden);
        out.clear();
        if self.shared_critic() {
            for env in h.chunks_exact(n * hd) {
                out.extend_from_slice(&env[..hd]);
            }
        } else {
            out.extend_from_slice(h);
        }
    }

    /// One critic step; returns values `[G, N]` and states `[G, N, H]` into the slices.
    #[allow(clippy::too_many_arguments)]
    fn critic_step(
        &self,
        store: &ParamStore,
        arena: grdc_nn::Arena,
        input: &StepInput<'_>,
        h_rows: &[f32],
        masks_rows: &[f32],
        values: &mut [f32],
        h_out: &mut [f32],
    ) -> grdc_nn::Arena {
        let (n, hd) = (self.dims.n_agents, self.dims.critic_hidden);
        let rows = masks_rows.len();
        let k = self.critic_rows_per_env();
        let mut tape = Tape::with_arena(store, arena, Mode::Inference);
        let h0 = tape.constant_slice([rows, hd], h_rows);
        let m = tape.constant_slice([1, rows], masks_rows);
        let sv = tape.constant_slice([rows / k, self.dims.state_dim], input.state);
        let (y, hs) = self.critic_forward(&mut tape, sv, input.alive, 1, rows / k, h0, m);
        let v = self.value_head.forward(&mut tape, y);
        let (vd, hsd) = (tape.data(v), tape.data(hs));
        let envs = rows / k;
        for e in 0..envs {
            for i in 0..n {
                let r = if k == 1 { e } else { e * n + i };
                values[e * n + i] = vd[r];
                h_out[(e * n + i) * hd..(e * n + i + 1) * hd]
                    .copy_from_slice(&hsd[r * hd..(r + 1) * hd]);
            }
        }
        tape.into_arena()
    }
}

/// Sample an index from `probs` with one uniform draw (inverse CDF).
fn sample_index(probs: &[f32], rng: &mut ChaCha8Rng) -> usize {
    let u: f32 = rng.random();
    let total: f32 = probs.iter().sum();
    let mut acc = 0.0f32;
    let mut last = 0;
    for (i, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            acc += p / total;
            last = i;
            if u < acc {
                return i;
            }
        }
    }
    last
}

impl Policy for MappoPolicy {
    fn name(&self) -> &str {
        "mappo"
    }

    fn dims(&self) -> PolicyDims {
        self.dims
    }

    fn actor_params(&self) -> &ParamStore {
        &self.actor_store
    }

    fn actor_params_mut(&mut self) -> &mut ParamStore {
        &mut self.actor_store
    }

    fn critic_params(&self) -> &ParamStore {
        &self.critic_store
    }

    fn critic_params_mut(&mut self) -> &mut ParamStore {
        &mut self.critic_store
    }

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let PolicyDims { n_agents: n, n_actions: a, actor_hidden: ha, .. } = self.dims;
        let b = input.num_envs;
        let rows = b * n;
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_actor_input(input.obs, &mut s.actor_in);
        s.masks.clear();
        s.masks.extend(input.masks.iter().flat_map(|&m| std::iter::repeat_n(m, n)));
        let arena = self.arena.take().unwrap_or_default();
        let mut tape = Tape::with_arena(&self.actor_store, arena, Mode::Inference);
        let x = tape.constant_slice([1, rows, self.actor_in_dim()], &s.actor_in);
        let h0 = tape.constant_slice([rows, ha], input.h_actor);
        let m = tape.constant_slice([1, rows], &s.masks);
        let (y, hs) = self.actor.forward(&mut tape, x, h0, m);
        let logits = self.head.forward(&mut tape, y);
        let avail = tape.constant_slice([1, rows, a], input.avail);
        let logp = tape.log_softmax(logits, Some(avail));
        out.h_actor.copy_from_slice(tape.data(hs));
        let lp = tape.data(logp);
        let mut rng = match mode {
            ActMode::Sample(r) => Some(r),
            ActMode::Greedy => None,
        };
        s.probs.resize(a, 0.0);
        for r in 0..rows {
            let row = &lp[r * a..(r + 1) * a];
            let av = &input.avail[r * a..(r + 1) * a];
            let act = match rng.as_deref_mut() {
                Some(rng) => {
                    for j in 0..a {
                        s.probs[j] = if av[j] > 0.5 { row[j].exp() } else { 0.0 };
                    }
                    sample_index(&s.probs, rng)
                }
                None => {
                    let mut best = usize::MAX;
                    for j in 0..a {
                        if av[j] > 0.5 && (best == usize::MAX || row[j] > row[best]) {
                            best = j;
                        }
                    }
                    best.min(a - 1)
                }
            };
            out.actions[r] = act as u32;
            out.log_probs[r] = row[act];
        }
        let arena = tape.into_arena();
        // Critic.
        let k = self.critic_rows_per_env();
        let mut h_rows = std::mem::take(&mut s.h_critic);
        self.critic_rows_hidden(input.h_critic, &mut h_rows);
        s.masks.clear();
        s.masks.extend(input.masks.iter().flat_map(|&m| std::iter::repeat_n(m, k)));
        let arena = self.critic_step(
            &self.critic_store,
            arena,
            input,
            &h_rows,
            &s.masks,
            out.values,
            out.h_critic,
        );
        s.h_critic = h_rows;
        self.arena = Some(arena);
        self.scratch = s;
    }

    fn critic_values(
        &mut self,
        critic: Option<&ParamStore>,
        input: &StepInput<'_>,
        values: &mut [f32],
        h_critic: &mut [f32],
    ) {
        let k = self.critic_rows_per_env();
        let mut s = std::mem::take(&mut self.scratch);
        let mut h_rows = std::mem::take(&mut s.h_critic);
        self.critic_rows_hidden(input.h_critic, &mut h_rows);
        s.masks.clear();
        s.masks.extend(input.masks.iter().flat_map(|&m| std::iter::repeat_n(m, k)));
        let arena = self.arena.take().unwrap_or_default();
        let arena = self.critic_step(
            critic.unwrap_or(&self.critic_store),
            arena,
            input,
            &h_rows,
            &s.masks,
            values,
            h_critic,
        );
        s.h_critic = h_rows;
        self.arena = Some(arena);
        self.scratch = s;
    }

    fn evaluate_actor(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
        _rng: &mut ChaCha8Rng,
    ) -> ActorEval {
        let PolicyDims { n_agents: n, n_actions: a, actor_hidden: ha, .. } = self.dims;
        let (l, c) = (batch.len, batch.chunks);
        let rows = c * n;
        let mut xin = Vec::new();
        self.fill_actor_input(&batch.obs, &mut xin);
        let masks: Vec<f32> = batch.masks.iter().flat_map(|&m| std::iter::repeat_n(m, n)).collect();
        let x = tape.constant_owned(Tensor::from_vec([l, rows, self.actor_in_dim()], xin));
        let h0 = tape.constant_slice([rows, ha], &batch.h_actor0);
        let m = tape.constant_owned(Tensor::from_vec([l, rows], masks));
        let (y, _) = self.actor.forward(tape, x, h0, m);
        let logits = self.head.forward(tape, y);
        let logits = tape.reshape(logits, [l * rows, a]);
        let avail = tape.constant_slice([l * rows, a], &batch.avail);
        let dist = tape.masked_categorical(logits, Some(avail), &batch.actions);
        ActorEval::of(dist, None, Vec::new())
    }

    fn evaluate_critic(&self, tape: &mut Tape<'_>, batch: &ChunkBatch) -> Var {
        let sv = tape.constant_slice([batch.len * batch.chunks, self.dims.state_dim], &batch.state);
        self.evaluate_critic_on(tape, batch, sv)
    }
}

impl MappoPolicy {
    /// [`Policy::evaluate_critic`] with the critic's input `state` given as a variable (a
    /// method's own stand-in for the global state, trained by the critic loss).
    ///
    /// # Shapes
    /// `state [L·C, S]` (`S` = this critic's input size) → `[L·C·N]`.
    pub(crate) fn evaluate_critic_on(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
        sv: Var,
    ) -> Var {
        let PolicyDims { n_agents: n, critic_hidden: hc, .. } = self.dims;
        let (l, c) = (batch.len, batch.chunks);
        let k = self.critic_rows_per_env();
        let rows = c * k;
        let mut h_rows = Vec::new();
        self.critic_rows_hidden(&batch.h_critic0, &mut h_rows);
        let masks: Vec<f32> = batch.masks.iter().flat_map(|&m| std::iter::repeat_n(m, k)).collect();
        let h0 = tape.constant_owned(Tensor::from_vec([rows, hc], h_rows));
        let m = tape.constant_owned(Tensor::from_vec([l, rows], masks));
        let (y, _) = self.critic_forward(tape, sv, &batch.alive, l, c, h0, m);
        let v = self.value_head.forward(tape, y);
        let v = tape.reshape(v, [l * rows, 1]);
        let v = if k == 1 {
            let idx: Vec<u32> = (0..l * c * n).map(|r| (r / n) as u32).collect();
            tape.index_select(v, &idx)
        } else {
            v
        };
        tape.reshape(v, [l * c * n])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn policy(cfg: ModelConfig) -> MappoPolicy {
        MappoPolicy::new(3, 5, 7, 4, cfg, &mut ChaCha8Rng::seed_from_u64(1))
    }

    #[test]
    fn model_options_out_of_range_are_named() {
        assert_eq!(ModelConfig::default().validate(), Ok(()));
        let e = ModelConfig { hidden: 0, ..ModelConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "model.hidden: 0 must be at least 1");
        let e = ModelConfig { policy_gain: f32::NAN, ..ModelConfig::default() }.validate();
        assert_eq!(e.unwrap_err().path(), "model.policy_gain");
        assert_eq!(ModelConfig { policy_gain: 0.0, ..ModelConfig::default() }.validate(), Ok(()));
    }

    #[test]
    #[should_panic(expected = "model.hidden")]
    fn a_policy_with_no_hidden_units_is_refused() {
        let cfg = ModelConfig { hidden: 0, ..ModelConfig::default() };
        MappoPolicy::new(3, 5, 7, 4, cfg, &mut ChaCha8Rng::seed_from_u64(1));
    }

    #[test]
    fn greedy_respects_availability_and_values_are_shared() {
        let mut p = policy(ModelConfig::default());
        let b = 2;
        let obs: Vec<f32> = (0..b * 3 * 5).map(|i| (i as f32 * 0.37).sin()).collect();
        let state: Vec<f32> = (0..b * 7).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut avail = vec![1.0; b * 3 * 4];
        // Only action 2 available for agent 0 of env 1.
        for j in 0..4 {
            avail[(3) * 4 + j] = if j == 2 { 1.0 } else { 0.0 };
        }
        let alive = vec![1.0; b * 3];
        let visible = vec![0.0; b * 9];
        let masks = vec![0.0; b];
        let h = vec![0.0; b * 3 * 64];
        let input = StepInput {
            num_envs: b,
            obs: &obs,
            state: &state,
            avail: &avail,
            visible: &visible,
            alive: &alive,
            masks: &masks,
            h_actor: &h,
            h_critic: &h,
        };
        let (mut act, mut lp, mut v) = (vec![0u32; 6], vec![0.0; 6], vec![0.0; 6]);
        let mut aux = vec![0u32; 6];
        let (mut ha, mut hc) = (vec![0.0; 6 * 64], vec![0.0; 6 * 64]);
        let mut out = StepOutput {
            actions: &mut act,
            aux_actions: &mut aux,
            log_probs: &mut lp,
            values: &mut v,
            h_actor: &mut ha,
            h_critic: &mut hc,
            macro_step: None,
        };
        p.act(&input, ActMode::Greedy, &mut out);
        assert_eq!(act[3], 2);
        assert!(lp[3].abs() < 1e-6, "only one action available: log-prob 0, got {}", lp[3]);
        // Near-uniform policy at init (gain 0.01): log-probs close to −ln 4.
        assert!((lp[0] + 4f32.ln()).abs() < 0.05);
        assert_eq!(v[0], v[1]);
        assert_eq!(v[3], v[5]);
        assert!(ha.iter().any(|&x| x != 0.0));
    }

    #[test]
    fn evaluate_matches_act_log_probs_and_values() {
        for cfg in [
            ModelConfig::default(),
            ModelConfig {
                critic_agent_id: true,
                death_mask: true,
                actor_agent_id: true,
                ..Default::default()
            },
        ] {
            let mut p = policy(cfg);
            let b = 2;
            let obs: Vec<f32> = (0..b * 3 * 5).map(|i| (i as f32 * 0.37).sin()).collect();
            let state: Vec<f32> = (0..b * 7).map(|i| (i as f32 * 0.11).cos()).collect();
            let avail = vec![1.0; b * 3 * 4];
            let alive = vec![1.0, 0.0, 1.0, 1.0, 1.0, 1.0];
            let visible = vec![0.0; b * 9];
            let masks = vec![1.0; b];
            let h: Vec<f32> = (0..b * 3 * 64).map(|i| (i as f32 * 0.05).sin() * 0.5).collect();
            let input = StepInput {
                num_envs: b,
                obs: &obs,
                state: &state,
                avail: &avail,
                visible: &visible,
                alive: &alive,
                masks: &masks,
                h_actor: &h,
                h_critic: &h,
            };
            let (mut act, mut lp, mut v) = (vec![0u32; 6], vec![0.0; 6], vec![0.0; 6]);
            let mut aux = vec![0u32; 6];
            let (mut ha, mut hc) = (vec![0.0; 6 * 64], vec![0.0; 6 * 64]);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let mut out = StepOutput {
                actions: &mut act,
                aux_actions: &mut aux,
                log_probs: &mut lp,
                values: &mut v,
                h_actor: &mut ha,
                h_critic: &mut hc,
                macro_step: None,
            };
            p.act(&input, ActMode::Sample(&mut rng), &mut out);
            let h_critic0 = if p.shared_critic() {
                // The shared critic reads agent 0's state of each env.
                h.clone()
            } else {
                h.clone()
            };
            let batch = ChunkBatch {
                len: 1,
                chunks: b,
                obs: obs.clone(),
                state: state.clone(),
                avail: avail.clone(),
                visible: visible.clone(),
                alive: alive.clone(),
                masks: masks.clone(),
                valid: vec![1.0; b],
                rewards: vec![0.0; b],
                active: alive.clone(),
                actions: act.clone(),
                aux_actions: aux.clone(),
                old_log_probs: lp.clone(),
                advantages: vec![0.0; 6],
                old_values: v.clone(),
                returns: vec![0.0; 6],
                h_actor0: h.clone(),
                h_critic0,
                ..ChunkBatch::default()
            };
            let mut tape = Tape::new(p.actor_params());
            let ev = p.evaluate_actor(&mut tape, &batch, &mut rng);
            let lp2 = tape.data(ev.log_probs).to_vec();
            drop(tape);
            for (x, y) in lp.iter().zip(&lp2) {
                assert!((x - y).abs() < 1e-5, "{x} vs {y}");
            }
            let mut tape = Tape::new(p.critic_params());
            let vv = p.evaluate_critic(&mut tape, &batch);
            let v2 = tape.data(vv).to_vec();
            if p.shared_critic() {
                for e in 0..b {
                    for i in 0..3 {
                        assert!((v[e * 3 + i] - v2[e * 3 + i]).abs() < 1e-5);
                    }
                }
            } else {
                for (x, y) in v.iter().zip(&v2) {
                    assert!((x - y).abs() < 1e-5, "{x} vs {y}");
                }
            }
        }
    }

    /// The rows `x_r = [a_r s_e; e_i]` (with the options of `cfg`) built literally.
    fn built_critic_rows(cfg: &ModelConfig, state: &[f32], alive: &[f32], n: usize) -> Vec<f32> {
        let s = state.len() / (alive.len() / n);
        let d = s + if cfg.critic_agent_id { n } else { 0 };
        let mut x = vec![0.0; alive.len() * d];
        for r in 0..alive.len() {
            if !(cfg.death_mask && alive[r] <= 0.5) {
                x[r * d..r * d + s].copy_from_slice(&state[(r / n) * s..(r / n + 1) * s]);
            }
            if cfg.critic_agent_id {
                x[r * d + s + r % n] = 1.0;
            }
        }
        x
    }

    #[test]
    fn the_agent_row_critic_equals_the_critic_over_built_rows() {
        for (critic_agent_id, death_mask) in [(true, true), (true, false), (false, true)] {
            let cfg = ModelConfig { critic_agent_id, death_mask, ..Default::default() };
            let p = policy(cfg.clone());
            // 2 steps of 2 envs × 3 agents, state width 7, a death and an episode start.
            let (l, c, n) = (2, 2, 3);
            let state: Vec<f32> = (0..l * c * 7).map(|i| (i as f32 * 0.13).cos()).collect();
            let alive = vec![1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0];
            let masks = vec![1.0, 1.0, 0.0, 1.0];
            let h0: Vec<f32> = (0..c * n * 64).map(|i| (i as f32 * 0.05).sin() * 0.5).collect();
            let batch = ChunkBatch {
                len: l,
                chunks: c,
                state: state.clone(),
                alive: alive.clone(),
                masks: masks.clone(),
                h_critic0: h0.clone(),
                ..ChunkBatch::default()
            };
            let mut tape = Tape::new(p.critic_params());
            let v = p.evaluate_critic(&mut tape, &batch);
            let factored = tape.data(v).to_vec();
            drop(tape);
            let mut tape = Tape::new(p.critic_params());
            let x = built_critic_rows(&cfg, &state, &alive, n);
            let x = tape.constant_slice([l, c * n, x.len() / (l * c * n)], &x);
            let h = tape.constant_slice([c * n, 64], &h0);
            let m: Vec<f32> = masks.iter().flat_map(|&m| std::iter::repeat_n(m, n)).collect();
            let m = tape.constant_slice([l, c * n], &m);
            let (y, _) = p.critic.forward(&mut tape, x, h, m);
            let v = p.value_head.forward(&mut tape, y);
            let literal = tape.data(v).to_vec();
            assert_eq!(factored.len(), literal.len());
            for (a, b) in factored.iter().zip(&literal) {
                assert!(
                    (a - b).abs() < 1e-5,
                    "id {critic_agent_id}, mask {death_mask}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn parameter_counts_match_on_policy_spread() {
        // on-policy rmappo, spread (obs 18, share_obs 54, 5 actions, hidden 64):
        // 31 081 actor and 33 197 critic parameters (mpe_mappo.md B2).
        let cfg = ModelConfig { activation: ActivationKind::Tanh, ..Default::default() };
        let p = MappoPolicy::new(3, 18, 54, 5, cfg, &mut ChaCha8Rng::seed_from_u64(0));
        assert_eq!(p.actor_params().num_elements(), 31_081);
        assert_eq!(p.critic_params().num_elements(), 33_197);
    }
}
