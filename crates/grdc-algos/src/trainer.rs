//! The MAPPO chassis: rollout of `B` envs × `T` steps, GAE or n-step TD targets, and the
//! PPO update of any [`Policy`] (marlbenchmark/on-policy `r_mappo.py`, `shared_buffer.py`).
//!
//! One iteration ([`Trainer::iterate`]):
//! 1. collect `T` steps from every env, storing per-step recurrent states `[T+1, B, N, H]`;
//! 2. bootstrap `V_T`, compute advantages (GAE, eqs. (1)–(3) of [`crate::gae`]) and value
//!    targets (GAE returns or n-step TD targets of a target critic, eq. (5));
//! 3. normalise advantages over active entries, eq. (4);
//! 4. for each of `epochs` epochs, shuffle the chunks `(env, t0..t0+L)` into `minibatches`
//!    minibatches; per minibatch: actor loss (PPO clip − c_ent·H + aux), clip grads, Adam;
//!    then ValueNorm update with the minibatch returns, critic loss (clipped Huber),
//!    clip grads, Adam (design note 12);
//! 5. update the target critic (Polyak or hard copy), call [`Policy::after_update`], copy
//!    the last slot of the buffer to slot 0.
//!
//! A policy with a macro critic ([`Policy::macro_critic`]: RODE's role-level critic) adds,
//! at its decision steps, macro advantages (eqs. (6)–(9) of [`crate::gae`]), normalised like
//! the others with their own statistics, a PPO clip term on the macro log-probabilities to
//! the actor loss (a mean over the decision agent-steps) and a value term for `V^m` with its
//! own ValueNorm to the critic loss.
//!
//! Each minibatch is split into a fixed number of shards (`shards`) run by
//! [`grdc_nn::DataParallel`]; losses are weighted so the sum over shards equals the masked
//! mean over the minibatch. Results depend on the shard count only, not on the thread count.

use grdc_envs::{EnvError, VecEnvApi, rng};
use grdc_nn::{
    Adam, AdamConfig, DataParallel, Grads, ParamGroup, ParamStore, TensorFile, ValueLossConfig,
};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::gae::{
    GaeInputs, MacroGaeInputs, compute_gae, compute_macro_gae, compute_nstep_targets,
    normalize_advantages,
};
use crate::options::{OptionError, Section};
use crate::policy::{
    ActMode, ChunkBatch, MacroStep, Policy, PolicyDims, PooledTerm, StepInput, StepOutput,
    UpdateInfo,
};
use crate::sampler::{Chunk, ChunkSampler, SplitError};
use crate::value_norm::ValueNorm;

/// How the critic's regression targets are built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticTarget {
    /// GAE λ-returns of the rollout-time critic (MAPPO).
    Gae,
    /// n-step TD targets bootstrapped from a target critic (EPyMARL; the GRDC paper's
    /// eq. (9) is the case `td_n = 1`).
    TdTarget,
}

/// Over which samples advantages are normalised, eq. (4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvantageNormScope {
    /// Once over the whole rollout (on-policy).
    Rollout,
    /// Over each minibatch, before its loss (JaxMARL's `mappo_rnn_mpe.py`).
    Minibatch,
}

/// Value loss shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ValueLossKind {
    /// Huber with threshold `huber_delta`.
    Huber,
    /// `e²/2`.
    Mse,
}

/// PPO / chassis options (`[ppo]` in a run configuration). Defaults are on-policy's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Parallel training envs `B` (default 32).
    pub num_envs: usize,
    /// Steps per env per iteration `T` (default 200).
    pub rollout_len: usize,
    /// PPO epochs per iteration (default 15).
    pub epochs: usize,
    /// Minibatches per epoch (default 1).
    pub minibatches: usize,
    /// Recurrent chunk length `L` (default 10).
    pub chunk_len: usize,
    /// PPO clip `ε` (also the value clip) (default 0.2).
    pub clip: f32,
    /// Entropy coefficient (default 0.01).
    pub entropy_coef: f32,
    /// Value loss coefficient (default 1).
    pub value_loss_coef: f32,
    /// Global grad-norm clip of each network; 0 disables (default 10).
    pub max_grad_norm: f32,
    /// Actor learning rate (default 5e-4).
    pub lr: f32,
    /// Critic learning rate (default 5e-4).
    pub critic_lr: f32,
    /// Anneal both learning rates linearly to 0 over the run (default false).
    pub lr_anneal: bool,
    /// Adam `eps` (default 1e-5).
    pub adam_eps: f32,
    /// Discount `γ` (default 0.99).
    pub gamma: f32,
    /// GAE `λ` (default 0.95).
    pub gae_lambda: f32,
    /// Value loss shape (default `huber`).
    pub value_loss: ValueLossKind,
    /// Huber threshold `δ` (default 10).
    pub huber_delta: f32,
    /// Clip value predictions around the old ones (default true).
    pub value_clip: bool,
    /// ValueNorm on the value targets (default true).
    pub value_norm: bool,
    /// Normalise advantages over active entries (default true).
    pub advantage_norm: bool,
    /// Over the whole rollout or per minibatch (default `rollout`).
    pub advantage_norm_scope: AdvantageNormScope,
    /// Bootstrap the value of the final state where an episode was truncated: the target of
    /// the cut step becomes `r + γ V(final_state)` (default false: a cut ends the episode, as
    /// with on-policy's `use_proper_time_limits = False`; its `True` zeroes the advantage at
    /// the cut instead).
    pub bootstrap_truncated: bool,
    /// Exclude dead agents from the policy loss and entropy (default true).
    pub policy_active_masks: bool,
    /// Exclude dead agents from the value loss (default true).
    pub value_active_masks: bool,
    /// Critic targets (default `gae`).
    pub critic_target: CriticTarget,
    /// `n` of the n-step TD target (default 5).
    pub td_n: usize,
    /// Polyak rate of the target critic per iteration (default 0.01); used when
    /// `target_interval = 0`.
    pub target_tau: f32,
    /// Hard copy of the critic into the target every this many iterations; 0 = Polyak.
    pub target_interval: u64,
    /// Fixed number of data-parallel shards per minibatch (default 4). Results depend on it,
    /// not on the thread count.
    pub shards: usize,
}

/// The largest count option of `[ppo]` (envs, rollout length, epochs, …).
pub const MAX_COUNT: u64 = 1 << 20;

/// The most env steps (`num_envs × rollout_len`) in one rollout buffer.
pub const MAX_ROLLOUT: u64 = 1 << 24;

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            num_envs: 32,
            rollout_len: 200,
            epochs: 15,
            minibatches: 1,
            chunk_len: 10,
            clip: 0.2,
            entropy_coef: 0.01,
            value_loss_coef: 1.0,
            max_grad_norm: 10.0,
            lr: 5e-4,
            critic_lr: 5e-4,
            lr_anneal: false,
            adam_eps: 1e-5,
            gamma: 0.99,
            gae_lambda: 0.95,
            value_loss: ValueLossKind::Huber,
            huber_delta: 10.0,
            value_clip: true,
            value_norm: true,
            advantage_norm: true,
            advantage_norm_scope: AdvantageNormScope::Rollout,
            bootstrap_truncated: false,
            policy_active_masks: true,
            value_active_masks: true,
            critic_target: CriticTarget::Gae,
            td_n: 5,
            target_tau: 0.01,
            target_interval: 0,
            shards: 4,
        }
    }
}

impl PpoConfig {
    /// Check every option's range (counts at least 1, rates and coefficients finite and
    /// non-negative, `γ ∈ (0, 1]`, `λ ∈ [0, 1]`, `τ ∈ (0, 1]`); the error names the option
    /// and its value. A learning rate of 0 freezes that network; `max_grad_norm = 0` turns
    /// clipping off.
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("ppo");
        for (key, v) in [
            ("num_envs", self.num_envs),
            ("rollout_len", self.rollout_len),
            ("epochs", self.epochs),
            ("minibatches", self.minibatches),
            ("chunk_len", self.chunk_len),
            ("td_n", self.td_n),
            ("shards", self.shards),
        ] {
            s.count(key, v as u64, MAX_COUNT)?;
        }
        let steps = self.num_envs as u64 * self.rollout_len as u64;
        if steps > MAX_ROLLOUT {
            let message = format!(
                "num_envs × rollout_len = {} × {} = {steps} env steps per rollout, above the \
                 largest, {MAX_ROLLOUT}",
                self.num_envs, self.rollout_len
            );
            return Err(s.error("rollout_len", message));
        }
        s.positive("clip", self.clip)?;
        s.positive("adam_eps", self.adam_eps)?;
        s.positive("huber_delta", self.huber_delta)?;
        for (key, v) in [
            ("entropy_coef", self.entropy_coef),
            ("value_loss_coef", self.value_loss_coef),
            ("max_grad_norm", self.max_grad_norm),
            ("lr", self.lr),
            ("critic_lr", self.critic_lr),
        ] {
            s.non_negative(key, v)?;
        }
        s.within("gamma", self.gamma, (0.0, 1.0), true)?;
        s.within("gae_lambda", self.gae_lambda, (0.0, 1.0), false)?;
        s.within("target_tau", self.target_tau, (0.0, 1.0), true)
    }

    /// The options these settings do not read, each as (option, the option that makes it
    /// inert, where it applies): `huber_delta` with `value_loss = "mse"`,
    /// `advantage_norm_scope` without `advantage_norm`, `td_n`, `target_interval` and
    /// `target_tau` with `critic_target = "gae"` (no target critic), and `target_tau` with a
    /// hard copy (`target_interval > 0`). A configuration refuses a value of its own for
    /// one (it would be ignored without a word).
    pub fn unread(&self) -> Vec<(&'static str, &'static str, &'static str)> {
        let mut out = Vec::new();
        if self.value_loss == ValueLossKind::Mse {
            out.push(("huber_delta", "value_loss", "value_loss = \"huber\""));
        }
        if !self.advantage_norm {
            out.push(("advantage_norm_scope", "advantage_norm", "advantage_norm = true"));
        }
        if self.critic_target == CriticTarget::Gae {
            let td = "critic_target = \"td_target\"";
            out.extend([
                ("td_n", "critic_target", td),
                ("target_interval", "critic_target", td),
                ("target_tau", "critic_target", td),
            ]);
        } else if self.target_interval > 0 {
            let polyak = "target_interval = 0 (Polyak averaging)";
            out.push(("target_tau", "target_interval", polyak));
        }
        out
    }

    /// The lengths measured against the rollout, checked when a configuration is made (a
    /// run's saved configuration from a build before these checks still loads: a longer
    /// chunk is one chunk of the whole rollout, a longer `td_n` looks to the rollout's end):
    /// `chunk_len ≤ rollout_len` (a chunk is a piece of one rollout, and a longer one would
    /// pad every chunk), and with `critic_target = "td_target"` `td_n ≤ rollout_len`.
    pub fn check_lengths(&self) -> Result<(), OptionError> {
        let s = Section("ppo");
        if self.chunk_len > self.rollout_len {
            let message = format!(
                "{} is longer than rollout_len = {}: a chunk is a piece of one rollout",
                self.chunk_len, self.rollout_len
            );
            return Err(s.error("chunk_len", message));
        }
        if self.critic_target == CriticTarget::TdTarget && self.td_n > self.rollout_len {
            let message = format!(
                "{} is longer than rollout_len = {}: an n-step target looks at most one rollout \
                 ahead",
                self.td_n, self.rollout_len
            );
            return Err(s.error("td_n", message));
        }
        Ok(())
    }
}

/// Errors of building or running a trainer.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The batch cannot be split as configured.
    #[error("ppo.minibatches / ppo.chunk_len: {0}")]
    Split(SplitError),
    /// An option is outside its range.
    #[error(transparent)]
    Option(#[from] OptionError),
    /// The options do not fit the env or the policy.
    #[error("ppo.{key}: {message}")]
    Invalid {
        /// The key.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The env failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A checkpoint does not fit this trainer.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// An update produced a non-finite loss, gradient norm or parameter.
    #[error(
        "iteration {iteration} (env step {env_step}): {what}: the update diverged (a learning \
         rate or gradient-norm clip too large?)"
    )]
    Diverged {
        /// The iteration whose update diverged (1-based).
        iteration: u64,
        /// Env steps when it happened.
        env_step: u64,
        /// What is not finite, with its value.
        what: String,
    },
}

impl From<SplitError> for TrainError {
    fn from(e: SplitError) -> Self {
        Self::Split(e)
    }
}

/// Rollout storage `[T(+1), B, N, ·]`, allocated once.
#[derive(Debug, Clone)]
struct Buffer {
    obs: Vec<f32>,
    state: Vec<f32>,
    avail: Vec<f32>,
    visible: Vec<f32>,
    alive: Vec<f32>,
    masks: Vec<f32>,
    h_actor: Vec<f32>,
    h_critic: Vec<f32>,
    actions: Vec<u32>,
    aux_actions: Vec<u32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    done: Vec<f32>,
    truncated: Vec<f32>,
    final_values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    active: Vec<f32>,
    scratch_values: Vec<f32>,
    scratch_h: Vec<f32>,
    /// All ones `[B]`: the team masks of a bootstrap from final states.
    ones: Vec<f32>,
    target_values: Vec<f32>,
    /// What a truncation ended on: the final `[T, B, N, O]` observations, `[T, B, S]`
    /// states and `[T, B, N]` alive flags, and the target critic's values of them
    /// (denormalised); empty unless the target critic bootstraps truncations.
    final_obs: Vec<f32>,
    final_state: Vec<f32>,
    final_alive: Vec<f32>,
    target_final: Vec<f32>,
    /// The macro choice's `[T, B]` flags, `[T, B, N]` log-probabilities, `[T + 1, B]`
    /// values (critic output space), `[T, B]` final-state values (denormalised),
    /// advantages and returns; empty without a macro critic.
    macro_flags: Vec<f32>,
    macro_log_probs: Vec<f32>,
    macro_values: Vec<f32>,
    macro_final: Vec<f32>,
    macro_adv: Vec<f32>,
    macro_ret: Vec<f32>,
}

/// Per-agent-step sizes of the buffer.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    t: usize,
    b: usize,
    d: PolicyDims,
    /// The policy has a macro critic.
    macro_critic: bool,
    /// A target critic bootstraps truncations: the buffer keeps the final inputs.
    final_inputs: bool,
}

impl Sizes {
    fn n(&self) -> usize {
        self.d.n_agents
    }
}

impl Buffer {
    fn new(z: Sizes) -> Self {
        let (t, b, n) = (z.t, z.b, z.n());
        let d = z.d;
        let bn = b * n;
        Self {
            obs: vec![0.0; (t + 1) * bn * d.obs_dim],
            state: vec![0.0; (t + 1) * b * d.state_dim],
            avail: vec![0.0; (t + 1) * bn * d.n_actions],
            visible: vec![0.0; (t + 1) * bn * n],
            alive: vec![0.0; (t + 1) * bn],
            masks: vec![0.0; (t + 1) * b],
            h_actor: vec![0.0; (t + 1) * bn * d.actor_hidden],
            h_critic: vec![0.0; (t + 1) * bn * d.critic_hidden],
            actions: vec![0; t * bn],
            aux_actions: vec![0; t * bn],
            log_probs: vec![0.0; t * bn],
            values: vec![0.0; (t + 1) * bn],
            rewards: vec![0.0; t * b],
            done: vec![0.0; t * b],
            truncated: vec![0.0; t * b],
            final_values: vec![0.0; t * bn],
            advantages: vec![0.0; t * bn],
            returns: vec![0.0; t * bn],
            active: vec![0.0; t * bn],
            scratch_values: vec![0.0; bn],
            scratch_h: vec![0.0; bn * d.critic_hidden],
            ones: vec![1.0; b],
            target_values: vec![0.0; (t + 1) * bn],
            final_obs: vec![0.0; if z.final_inputs { t * bn * d.obs_dim } else { 0 }],
            final_state: vec![0.0; if z.final_inputs { t * b * d.state_dim } else { 0 }],
            final_alive: vec![0.0; if z.final_inputs { t * bn } else { 0 }],
            target_final: vec![0.0; if z.final_inputs { t * bn } else { 0 }],
            macro_flags: vec![0.0; if z.macro_critic { t * b } else { 0 }],
            macro_log_probs: vec![0.0; if z.macro_critic { t * bn } else { 0 }],
            macro_values: vec![0.0; if z.macro_critic { (t + 1) * b } else { 0 }],
            macro_final: vec![0.0; if z.macro_critic { t * b } else { 0 }],
            macro_adv: vec![0.0; if z.macro_critic { t * b } else { 0 }],
            macro_ret: vec![0.0; if z.macro_critic { t * b } else { 0 }],
        }
    }

    /// Write the env's current outputs into slot `t`.
    fn store_obs(&mut self, z: Sizes, t: usize, env: &dyn VecEnvApi) {
        let o = env.outputs();
        let (b, n, d) = (z.b, z.n(), z.d);
        let bn = b * n;
        copy_slot(&mut self.obs, t, bn * d.obs_dim, o.obs);
        copy_slot(&mut self.state, t, b * d.state_dim, o.state);
        copy_slot(&mut self.avail, t, bn * d.n_actions, o.avail);
        copy_slot(&mut self.visible, t, bn * n, o.visible);
        copy_slot(&mut self.alive, t, bn, o.alive);
    }

    /// Step input of slot `t`.
    fn input(&self, z: Sizes, t: usize) -> StepInput<'_> {
        let (b, n, d) = (z.b, z.n(), z.d);
        let bn = b * n;
        StepInput {
            num_envs: b,
            obs: slot(&self.obs, t, bn * d.obs_dim),
            state: slot(&self.state, t, b * d.state_dim),
            avail: slot(&self.avail, t, bn * d.n_actions),
            visible: slot(&self.visible, t, bn * n),
            alive: slot(&self.alive, t, bn),
            masks: slot(&self.masks, t, b),
            h_actor: slot(&self.h_actor, t, bn * d.actor_hidden),
            h_critic: slot(&self.h_critic, t, bn * d.critic_hidden),
        }
    }

    /// Copy slot `T` to slot 0 (`shared_buffer.after_update`).
    fn roll_over(&mut self, z: Sizes) {
        let (t, b, n, d) = (z.t, z.b, z.n(), z.d);
        let bn = b * n;
        roll(&mut self.obs, t, bn * d.obs_dim);
        roll(&mut self.state, t, b * d.state_dim);
        roll(&mut self.avail, t, bn * d.n_actions);
        roll(&mut self.visible, t, bn * n);
        roll(&mut self.alive, t, bn);
        roll(&mut self.masks, t, b);
        roll(&mut self.h_actor, t, bn * d.actor_hidden);
        roll(&mut self.h_critic, t, bn * d.critic_hidden);
    }
}

fn slot<T>(v: &[T], t: usize, len: usize) -> &[T] {
    &v[t * len..(t + 1) * len]
}

fn copy_slot(v: &mut [f32], t: usize, len: usize, src: &[f32]) {
    v[t * len..(t + 1) * len].copy_from_slice(src);
}

fn roll(v: &mut [f32], t: usize, len: usize) {
    v.copy_within(t * len..(t + 1) * len, 0);
}

/// Slot 0 of the buffer and the counters: what a checkpoint needs besides parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// Iterations completed.
    pub iteration: u64,
    /// Env steps collected.
    pub env_step: u64,
    /// Value normaliser.
    pub value_norm: Option<ValueNorm>,
    /// Value normaliser of the macro critic (with value normalisation and a macro critic).
    #[serde(default)]
    pub macro_value_norm: Option<ValueNorm>,
    /// Action-sampling stream.
    pub action_rng: ChaCha8Rng,
    /// Minibatch-shuffling stream.
    pub sampler_rng: ChaCha8Rng,
    /// Model-noise draws so far (index of the next stream of [`rng::domain::MODEL`]).
    pub model_draws: u64,
    /// Observations, state, masks and recurrent states of the next step (slot 0).
    pub obs: Vec<f32>,
    /// Global states of slot 0.
    pub state: Vec<f32>,
    /// Available actions of slot 0.
    pub avail: Vec<f32>,
    /// Visibility of slot 0.
    pub visible: Vec<f32>,
    /// Alive masks of slot 0.
    pub alive: Vec<f32>,
    /// Episode-continuation masks of slot 0.
    pub masks: Vec<f32>,
    /// Actor states of slot 0.
    pub h_actor: Vec<f32>,
    /// Critic states of slot 0.
    pub h_critic: Vec<f32>,
    /// The policy's own state ([`Policy::extra_state`]).
    pub policy: serde_json::Value,
}

/// Training episodes that finished during one rollout.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RolloutStats {
    /// Returns of the finished episodes.
    pub returns: Vec<f64>,
    /// Their lengths.
    pub lengths: Vec<u32>,
    /// Their win flags.
    pub wins: Vec<bool>,
}

/// Means over the minibatch updates of one iteration.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UpdateStats {
    /// PPO surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Masked mean entropy.
    pub entropy: f64,
    /// k1 KL estimate.
    pub approx_kl: f64,
    /// Clipped fraction.
    pub clip_frac: f64,
    /// Actor grad norm before clipping.
    pub actor_grad_norm: f64,
    /// Critic grad norm before clipping.
    pub critic_grad_norm: f64,
    /// Policy-specific values (stats of [`crate::policy::ActorEval`] and of the update hook).
    pub extra: Vec<(String, f64)>,
    /// Lines for the user from the update hook ([`Policy::take_notes`]), e.g. GRDC's prunes.
    pub notes: Vec<String>,
}

/// Everything one [`Trainer::iterate`] produced.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IterationStats {
    /// Training episodes.
    pub rollout: RolloutStats,
    /// Losses.
    pub update: UpdateStats,
}

/// Looks up a named tensor file of a checkpoint: `(file, its path)`.
pub type TensorSource<'a> =
    dyn FnMut(&str) -> Result<(TensorFile, std::path::PathBuf), TrainError> + 'a;

/// Rollout + PPO update of a [`Policy`] on a vector of envs.
pub struct Trainer {
    /// Options.
    pub cfg: PpoConfig,
    /// The policy being trained.
    pub policy: Box<dyn Policy>,
    actor_opt: Adam,
    critic_opt: Adam,
    target_critic: Option<ParamStore>,
    value_norm: Option<ValueNorm>,
    macro_value_norm: Option<ValueNorm>,
    buf: Buffer,
    z: Sizes,
    sampler: ChunkSampler,
    seed: u64,
    action_rng: ChaCha8Rng,
    sampler_rng: ChaCha8Rng,
    model_draws: u64,
    dp: DataParallel,
    grads: Grads,
    batches: Vec<ChunkBatch>,
    total_iterations: u64,
    /// Iterations completed.
    pub iteration: u64,
    /// Env steps collected.
    pub env_step: u64,
}

fn optimiser(store: &ParamStore, lr: f32, eps: f32) -> Adam {
    let cfg = AdamConfig { lr, eps, ..AdamConfig::default() };
    Adam::with_groups(cfg, vec![ParamGroup { ids: store.ids().collect(), lr }])
}

impl Trainer {
    /// A trainer for `policy` on `env` (whose current outputs become the first step), with
    /// streams derived from `seed` and a budget of `total_steps` env steps (for LR annealing).
    pub fn new(
        cfg: PpoConfig,
        mut policy: Box<dyn Policy>,
        env: &dyn VecEnvApi,
        seed: u64,
        total_steps: u64,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        if env.num_envs() != cfg.num_envs {
            return Err(TrainError::Invalid {
                key: "num_envs",
                message: format!(
                    "the env vector has {} envs, the config {}",
                    env.num_envs(),
                    cfg.num_envs
                ),
            });
        }
        let sampler =
            ChunkSampler::new(cfg.rollout_len, cfg.num_envs, cfg.chunk_len, cfg.minibatches)?;
        if sampler.chunks_per_minibatch() < cfg.shards {
            return Err(TrainError::Invalid {
                key: "shards",
                message: format!(
                    "{} shards but only {} chunks per minibatch ({} envs × ⌈{} / {}⌉ / {} minibatches)",
                    cfg.shards,
                    sampler.chunks_per_minibatch(),
                    cfg.num_envs,
                    cfg.rollout_len,
                    cfg.chunk_len,
                    cfg.minibatches
                ),
            });
        }
        let d = policy.dims();
        let spec = env.spec();
        if (d.n_agents, d.obs_dim, d.state_dim, d.n_actions)
            != (spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions)
        {
            return Err(TrainError::Invalid {
                key: "policy",
                message: "policy sizes do not match the env".into(),
            });
        }
        let z = Sizes {
            t: cfg.rollout_len,
            b: cfg.num_envs,
            d,
            macro_critic: policy.macro_critic(),
            final_inputs: cfg.critic_target == CriticTarget::TdTarget && cfg.bootstrap_truncated,
        };
        let mut buf = Buffer::new(z);
        buf.store_obs(z, 0, env);
        let actor_opt = optimiser(policy.actor_params(), cfg.lr, cfg.adam_eps);
        let critic_opt = optimiser(policy.critic_params(), cfg.critic_lr, cfg.adam_eps);
        let target_critic =
            (cfg.critic_target == CriticTarget::TdTarget).then(|| policy.critic_params().clone());
        let value_norm = cfg.value_norm.then(ValueNorm::default);
        let macro_value_norm = (cfg.value_norm && z.macro_critic).then(ValueNorm::default);
        let per_iter = (cfg.num_envs * cfg.rollout_len) as u64;
        let batches = vec![ChunkBatch::default(); cfg.shards];
        let total_iterations = total_steps.div_ceil(per_iter).max(1);
        policy.set_budget(total_iterations.saturating_mul(per_iter));
        Ok(Self {
            total_iterations,
            cfg,
            policy,
            actor_opt,
            critic_opt,
            target_critic,
            value_norm,
            macro_value_norm,
            buf,
            z,
            sampler,
            seed,
            action_rng: rng::stream(seed, rng::domain::ACTION, 0),
            sampler_rng: rng::stream(seed, rng::domain::SAMPLER, 0),
            model_draws: 0,
            dp: DataParallel::new(),
            grads: Grads::new(),
            batches,
            iteration: 0,
            env_step: 0,
        })
    }

    /// Refuse to go on once an update has produced a non-finite loss, gradient norm or
    /// parameter: the parameters are then unusable, and a checkpoint of them could not be
    /// read back. Checked after every update, before anything of it is logged or saved.
    fn check_finite(&self, u: &UpdateStats) -> Result<(), TrainError> {
        let diverged = |what: String| TrainError::Diverged {
            iteration: self.iteration + 1,
            env_step: self.env_step,
            what,
        };
        let stats = [
            ("loss/policy", u.policy_loss),
            ("loss/value", u.value_loss),
            ("grad/actor_norm", u.actor_grad_norm),
            ("grad/critic_norm", u.critic_grad_norm),
        ];
        if let Some((key, v)) = stats.iter().find(|(_, v)| !v.is_finite()) {
            return Err(diverged(format!("{key} = {v}")));
        }
        for (net, store) in
            [("actor", self.policy.actor_params()), ("critic", self.policy.critic_params())]
        {
            let bad = store.ids().find(|&id| store.get(id).data().iter().any(|x| !x.is_finite()));
            if let Some(id) = bad {
                return Err(diverged(format!(
                    "{net} parameter `{}` is not finite",
                    store.name(id)
                )));
            }
        }
        Ok(())
    }

    /// Env steps per iteration (`B·T`).
    pub fn steps_per_iteration(&self) -> u64 {
        (self.cfg.num_envs * self.cfg.rollout_len) as u64
    }

    /// The value normaliser, if enabled.
    pub fn value_norm(&self) -> Option<&ValueNorm> {
        self.value_norm.as_ref()
    }

    /// One rollout + update.
    pub fn iterate(&mut self, env: &mut dyn VecEnvApi) -> Result<IterationStats, TrainError> {
        let rollout = self.collect(env)?;
        self.compute_targets();
        let mut update = self.update();
        self.check_finite(&update)?;
        if let Some(target) = &mut self.target_critic {
            let critic = self.policy.critic_params();
            if self.cfg.target_interval > 0 {
                if (self.iteration + 1).is_multiple_of(self.cfg.target_interval) {
                    target.copy_values_from(critic);
                }
            } else {
                target.soft_update_from(critic, self.cfg.target_tau);
            }
        }
        self.iteration += 1;
        let info = UpdateInfo { iteration: self.iteration, env_step: self.env_step };
        update.extra.extend(self.policy.after_update(&info, &mut self.actor_opt));
        update.notes = self.policy.take_notes();
        self.buf.roll_over(self.z);
        Ok(IterationStats { rollout, update })
    }

    /// Collect `T` steps from every env (sampled actions).
    fn collect(&mut self, env: &mut dyn VecEnvApi) -> Result<RolloutStats, TrainError> {
        let z = self.z;
        let (t_len, b, n, d) = (z.t, z.b, z.n(), z.d);
        let bn = b * n;
        // At most one episode per env and step ends: the stats allocate once per rollout.
        let mut stats = RolloutStats {
            returns: Vec::with_capacity(t_len * b),
            lengths: Vec::with_capacity(t_len * b),
            wins: Vec::with_capacity(t_len * b),
        };
        for t in 0..t_len {
            {
                let buf = &mut self.buf;
                let (h_a_cur, h_a_next) = buf.h_actor.split_at_mut((t + 1) * bn * d.actor_hidden);
                let (h_c_cur, h_c_next) = buf.h_critic.split_at_mut((t + 1) * bn * d.critic_hidden);
                let input = StepInput {
                    num_envs: b,
                    obs: slot(&buf.obs, t, bn * d.obs_dim),
                    state: slot(&buf.state, t, b * d.state_dim),
                    avail: slot(&buf.avail, t, bn * d.n_actions),
                    visible: slot(&buf.visible, t, bn * n),
                    alive: slot(&buf.alive, t, bn),
                    masks: slot(&buf.masks, t, b),
                    h_actor: &h_a_cur[t * bn * d.actor_hidden..],
                    h_critic: &h_c_cur[t * bn * d.critic_hidden..],
                };
                let mut out = StepOutput {
                    actions: &mut buf.actions[t * bn..(t + 1) * bn],
                    aux_actions: &mut buf.aux_actions[t * bn..(t + 1) * bn],
                    log_probs: &mut buf.log_probs[t * bn..(t + 1) * bn],
                    values: &mut buf.values[t * bn..(t + 1) * bn],
                    h_actor: &mut h_a_next[..bn * d.actor_hidden],
                    h_critic: &mut h_c_next[..bn * d.critic_hidden],
                    macro_step: z.macro_critic.then(|| MacroStep {
                        flags: &mut buf.macro_flags[t * b..(t + 1) * b],
                        log_probs: &mut buf.macro_log_probs[t * bn..(t + 1) * bn],
                    }),
                };
                self.policy.act(&input, ActMode::Sample(&mut self.action_rng), &mut out);
                if z.macro_critic {
                    let values = &mut buf.macro_values[t * b..(t + 1) * b];
                    self.policy.macro_values(None, input.state, values);
                }
            }
            env.step(&self.buf.actions[t * bn..(t + 1) * bn])?;
            self.record_step(t, env);
            for e in env.finished() {
                stats.returns.push(e.episode_return);
                stats.lengths.push(e.length);
                stats.wins.push(e.won);
            }
        }
        self.env_step += (t_len * b) as u64;
        Ok(stats)
    }

    /// Store the results of step `t` and the observations of step `t + 1`.
    fn record_step(&mut self, t: usize, env: &dyn VecEnvApi) {
        let z = self.z;
        let (b, n, d) = (z.b, z.n(), z.d);
        let bn = b * n;
        let buf = &mut self.buf;
        {
            let o = env.outputs();
            for e in 0..b {
                let tb = t * b + e;
                buf.rewards[tb] = o.reward[e];
                let done = o.terminated[e] || o.truncated[e];
                buf.done[tb] = f32::from(u8::from(done));
                buf.truncated[tb] = f32::from(u8::from(o.truncated[e] && !o.terminated[e]));
                buf.masks[(t + 1) * b + e] = f32::from(u8::from(!done));
            }
            buf.active[t * bn..(t + 1) * bn].copy_from_slice(slot(&buf.alive, t, bn));
        }
        buf.store_obs(z, t + 1, env);
        buf.final_values[t * bn..(t + 1) * bn].fill(0.0);
        let any_trunc = buf.truncated[t * b..(t + 1) * b].iter().any(|&x| x > 0.5);
        if self.cfg.bootstrap_truncated && any_trunc {
            let o = env.outputs();
            let input = StepInput {
                num_envs: b,
                obs: o.final_obs,
                state: o.final_state,
                avail: slot(&buf.avail, t + 1, bn * d.n_actions),
                visible: slot(&buf.visible, t + 1, bn * n),
                // The ended episode's alive flags (death masking), its recurrent state carried.
                alive: o.final_alive,
                masks: &buf.ones[..b],
                h_actor: slot(&buf.h_actor, t + 1, bn * d.actor_hidden),
                h_critic: slot(&buf.h_critic, t + 1, bn * d.critic_hidden),
            };
            self.policy.critic_values(None, &input, &mut buf.scratch_values, &mut buf.scratch_h);
            if let Some(vn) = &self.value_norm {
                vn.denormalize(&mut buf.scratch_values);
            }
            buf.final_values[t * bn..(t + 1) * bn].copy_from_slice(&buf.scratch_values);
            if z.final_inputs {
                copy_slot(&mut buf.final_obs, t, bn * d.obs_dim, o.final_obs);
                copy_slot(&mut buf.final_state, t, b * d.state_dim, o.final_state);
                copy_slot(&mut buf.final_alive, t, bn, o.final_alive);
            }
            if z.macro_critic {
                let finals = &mut buf.macro_final[t * b..(t + 1) * b];
                self.policy.macro_values(None, o.final_state, finals);
                if let Some(vn) = &self.macro_value_norm {
                    vn.denormalize(finals);
                }
            }
        }
    }

    /// Bootstrap value, advantages and targets of the buffer.
    fn compute_targets(&mut self) {
        let z = self.z;
        let (t_len, b, n) = (z.t, z.b, z.n());
        let bn = b * n;
        // Bootstrap V_T with the current critic.
        {
            let buf = &mut self.buf;
            let mut values = std::mem::take(&mut buf.scratch_values);
            let mut h = std::mem::take(&mut buf.scratch_h);
            let input = buf.input(z, t_len);
            self.policy.critic_values(None, &input, &mut values, &mut h);
            buf.values[t_len * bn..].copy_from_slice(&values);
            buf.scratch_values = values;
            buf.scratch_h = h;
        }
        let mut denorm = self.buf.values.clone();
        if let Some(vn) = &self.value_norm {
            vn.denormalize(&mut denorm);
        }
        let buf = &mut self.buf;
        let x = GaeInputs {
            rewards: &buf.rewards,
            values: &denorm,
            done: &buf.done,
            truncated: &buf.truncated,
            final_values: &buf.final_values,
        };
        compute_gae(
            &x,
            t_len,
            b,
            n,
            self.cfg.gamma,
            self.cfg.gae_lambda,
            self.cfg.bootstrap_truncated,
            &mut buf.advantages,
            &mut buf.returns,
        );
        if let Some(target) = &self.target_critic {
            // Target-critic values along the rollout from the stored initial critic state.
            let d = z.d;
            let mut h = slot(&buf.h_critic, 0, bn * d.critic_hidden).to_vec();
            let mut h_next = vec![0.0; h.len()];
            let mut v = vec![0.0; bn];
            for t in 0..=t_len {
                let mut input = buf.input(z, t);
                input.h_critic = &h;
                self.policy.critic_values(Some(target), &input, &mut v, &mut h_next);
                std::mem::swap(&mut h, &mut h_next);
                buf.target_values[t * bn..(t + 1) * bn].copy_from_slice(&v);
                let truncated = t < t_len && buf.truncated[t * b..(t + 1) * b].contains(&1.0);
                if z.final_inputs && truncated {
                    // The ended episode's final inputs with its carried target state.
                    let input = StepInput {
                        num_envs: b,
                        obs: slot(&buf.final_obs, t, bn * d.obs_dim),
                        state: slot(&buf.final_state, t, b * d.state_dim),
                        avail: slot(&buf.avail, t + 1, bn * d.n_actions),
                        visible: slot(&buf.visible, t + 1, bn * n),
                        alive: slot(&buf.final_alive, t, bn),
                        masks: &buf.ones[..b],
                        h_actor: slot(&buf.h_actor, t + 1, bn * d.actor_hidden),
                        h_critic: &h,
                    };
                    self.policy.critic_values(Some(target), &input, &mut v, &mut h_next);
                    buf.target_final[t * bn..(t + 1) * bn].copy_from_slice(&v);
                } else if z.final_inputs && t < t_len {
                    // Not read; zero, so that no stale row is denormalised twice.
                    buf.target_final[t * bn..(t + 1) * bn].fill(0.0);
                }
            }
            if let Some(vn) = &self.value_norm {
                vn.denormalize(&mut buf.target_values);
                vn.denormalize(&mut buf.target_final);
            }
            // Eq. (9): truncations bootstrap from the target critic too.
            let x =
                if z.final_inputs { GaeInputs { final_values: &buf.target_final, ..x } } else { x };
            compute_nstep_targets(
                &x,
                &buf.target_values,
                t_len,
                b,
                n,
                self.cfg.gamma,
                self.cfg.td_n,
                self.cfg.bootstrap_truncated,
                &mut buf.returns,
            );
        }
        if self.cfg.advantage_norm && self.cfg.advantage_norm_scope == AdvantageNormScope::Rollout {
            normalize_advantages(&mut buf.advantages, &buf.active);
        }
        if z.macro_critic {
            self.compute_macro_targets();
        }
    }

    /// Bootstrap `V^m_T`, macro advantages and returns, eqs. (6)–(9).
    fn compute_macro_targets(&mut self) {
        let (t_len, b) = (self.z.t, self.z.b);
        let buf = &mut self.buf;
        let state_t = slot(&buf.state, t_len, b * self.z.d.state_dim);
        self.policy.macro_values(None, state_t, &mut buf.macro_values[t_len * b..]);
        let mut denorm = buf.macro_values.clone();
        if let Some(vn) = &self.macro_value_norm {
            vn.denormalize(&mut denorm);
        }
        let x = MacroGaeInputs {
            rewards: &buf.rewards,
            done: &buf.done,
            truncated: &buf.truncated,
            flags: &buf.macro_flags,
            values: &denorm,
            final_values: &buf.macro_final,
        };
        let (gamma, lambda) = (self.cfg.gamma, self.cfg.gae_lambda);
        let (adv, ret) = (&mut buf.macro_adv, &mut buf.macro_ret);
        compute_macro_gae(&x, t_len, b, gamma, lambda, self.cfg.bootstrap_truncated, adv, ret);
        if self.cfg.advantage_norm && self.cfg.advantage_norm_scope == AdvantageNormScope::Rollout {
            normalize_advantages(&mut buf.macro_adv, &buf.macro_flags);
        }
    }

    /// `epochs × minibatches` PPO updates.
    fn update(&mut self) -> UpdateStats {
        if self.cfg.lr_anneal {
            let frac = 1.0 - self.iteration as f32 / self.total_iterations as f32;
            self.actor_opt.set_lr(self.cfg.lr * frac.max(0.0));
            self.critic_opt.set_lr(self.cfg.critic_lr * frac.max(0.0));
        }
        let mut acc = UpdateStats::default();
        let mut extra: Vec<(String, f64)> = Vec::new();
        let mut count = 0.0f64;
        for _ in 0..self.cfg.epochs {
            self.sampler.shuffle(&mut self.sampler_rng);
            for m in 0..self.sampler.minibatches() {
                let chunks: Vec<Chunk> = self.sampler.minibatch(m).to_vec();
                self.minibatch_update(&chunks, &mut acc, &mut extra);
                count += 1.0;
            }
        }
        for v in [
            &mut acc.policy_loss,
            &mut acc.value_loss,
            &mut acc.entropy,
            &mut acc.approx_kl,
            &mut acc.clip_frac,
            &mut acc.actor_grad_norm,
            &mut acc.critic_grad_norm,
        ] {
            *v /= count;
        }
        acc.extra = extra.into_iter().map(|(k, v)| (k, v / count)).collect();
        acc
    }

    fn minibatch_update(
        &mut self,
        chunks: &[Chunk],
        acc: &mut UpdateStats,
        extra: &mut Vec<(String, f64)>,
    ) {
        let cfg = self.cfg.clone();
        let shards = grdc_nn::shards(chunks.len(), cfg.shards);
        for (s, batch) in shards.iter().zip(self.batches.iter_mut()) {
            fill_batch(&self.buf, self.z, &chunks[s.range.clone()], cfg.chunk_len, batch);
        }
        if cfg.advantage_norm && cfg.advantage_norm_scope == AdvantageNormScope::Minibatch {
            normalize_minibatch_advantages(&mut self.batches[..shards.len()]);
            if self.z.macro_critic {
                normalize_minibatch_macro_advantages(&mut self.batches[..shards.len()]);
            }
        }
        let n = self.z.n();
        let policy_weight = |b: &ChunkBatch| {
            if cfg.policy_active_masks { b.active.clone() } else { valid_rows(b, n) }
        };
        let pw: Vec<Vec<f32>> = self.batches.iter().map(policy_weight).collect();
        let pw_total: f32 = pw.iter().map(|w| w.iter().sum::<f32>()).sum();
        // The macro term's weights: the decision steps' rows of `pw`.
        let mw: Vec<Vec<f32>> = if self.z.macro_critic {
            self.batches.iter().zip(&pw).map(|(b, w)| macro_rows(b, w, n)).collect()
        } else {
            vec![Vec::new(); self.batches.len()]
        };
        let mw_total: f32 = mw.iter().map(|w| w.iter().sum::<f32>()).sum();
        let n_shards = shards.len() as f32;
        let base = self.model_draws;
        self.model_draws += cfg.shards as u64;
        let seed = self.seed;
        // ----- actor -----
        let policy = &*self.policy;
        let batches = &self.batches;
        // Two phases: every shard's forward pass first, then the terms that need statistics
        // of the whole minibatch (e.g. GRDC's role entropy) from the pooled partials.
        let (_, stats) = self.dp.run_pooled(
            policy.actor_params(),
            chunks.len(),
            cfg.shards,
            &mut self.grads,
            |tape, shard| {
                let b = &batches[shard.index];
                let w = &pw[shard.index];
                let mut rng = rng::stream(seed, rng::domain::MODEL, base + shard.index as u64);
                let ev = policy.evaluate_actor(tape, b, &mut rng);
                let w_s: f32 = w.iter().sum();
                let (share, scale) = shard_share(w_s, pw_total, shard.weight());
                let old = tape.constant_slice([b.old_log_probs.len()], &b.old_log_probs);
                let adv = tape.constant_slice([b.advantages.len()], &b.advantages);
                let mask = tape.constant_slice([w.len()], w);
                let (pg, ppo) = tape.ppo_clip_loss(ev.log_probs, old, adv, cfg.clip, Some(mask));
                let ent_w = tape.mul(ev.entropy, mask);
                let ent_sum = tape.sum(ent_w);
                let ent_mean = if w_s > 0.0 {
                    tape.scale(ent_sum, 1.0 / w_s)
                } else {
                    tape.scale(ent_sum, 0.0)
                };
                let ent_value = tape.item(ent_mean);
                let pg_value = tape.item(pg);
                let obj = tape.scale(ent_mean, -cfg.entropy_coef);
                let loss = tape.add(pg, obj);
                let mut loss = tape.scale(loss, scale);
                if let Some(aux) = ev.aux_loss {
                    loss = tape.add(loss, aux);
                }
                let mut stats = ev.stats;
                if let Some(logp) = ev.macro_log_probs {
                    let w = &mw[shard.index];
                    let (m_share, m_scale) = shard_share(w.iter().sum(), mw_total, shard.weight());
                    let old = tape.constant_slice([w.len()], &b.macro_old_log_probs);
                    let adv = spread_rows(&b.macro_advantages, n);
                    let adv = tape.constant_slice([w.len()], &adv);
                    let mask = tape.constant_slice([w.len()], w);
                    let (mpg, mppo) = tape.ppo_clip_loss(logp, old, adv, cfg.clip, Some(mask));
                    // Diagnostics are averaged over the shards: each carries its share.
                    stats.push((MACRO_KEYS[0], tape.item(mpg) * m_share * n_shards));
                    stats.push((MACRO_KEYS[1], mppo.approx_kl * m_share * n_shards));
                    let mpg = tape.scale(mpg, m_scale);
                    loss = tape.add(loss, mpg);
                }
                (loss, (share, pg_value, ent_value, ppo, stats, ev.critic_cache), ev.pooled)
            },
            pool_partials,
            |tape, shard, (loss, (share, pg, ent, ppo, mut st, cache), pooled), totals| {
                let Some(term) = pooled else {
                    return (loss, (share, pg, ent, ppo, st, cache));
                };
                let (part, more) = policy.pooled_actor_loss(tape, &term, totals);
                st.extend(more);
                // `part` is a sum over the shard; the shard's loss is back-propagated with
                // seed `shard.weight()`.
                let w = shard.weight();
                let part = tape.scale(part, if w > 0.0 { 1.0 / w } else { 0.0 });
                (tape.add(loss, part), (share, pg, ent, ppo, st, cache))
            },
        );
        let mut shard_stats: Vec<(&str, Vec<(f64, f64)>)> = Vec::new();
        for (share, pg, ent, ppo, st, _) in &stats {
            let share = f64::from(*share);
            acc.policy_loss += share * f64::from(*pg);
            acc.entropy += share * f64::from(*ent);
            acc.approx_kl += share * f64::from(ppo.approx_kl);
            acc.clip_frac += share * f64::from(ppo.clipfrac);
            for &(k, v) in st {
                match shard_stats.iter_mut().find(|(name, _)| *name == k) {
                    Some((_, values)) => values.push((share, f64::from(v))),
                    None => shard_stats.push((k, vec![(share, f64::from(v))])),
                }
            }
        }
        for (k, values) in shard_stats {
            add_named(extra, k, shard_mean(k, &values));
        }
        // What the actor's forward of each shard left for the critic's (before the step).
        for (b, (.., cache)) in self.batches.iter_mut().zip(stats) {
            if let Some(cache) = cache {
                b.critic_cache = cache;
            }
        }
        let norm = clip(&mut self.grads, cfg.max_grad_norm);
        acc.actor_grad_norm += f64::from(norm);
        self.actor_opt.step(self.policy.actor_params_mut(), &self.grads);
        // ----- value targets -----
        if let Some(vn) = &mut self.value_norm {
            let mut all = Vec::new();
            let mut valid = Vec::new();
            for b in &self.batches {
                all.extend_from_slice(&b.returns);
                valid.extend(valid_rows(b, n));
            }
            vn.update(&all, Some(&valid));
            for b in &mut self.batches {
                vn.normalize(&mut b.returns);
            }
        }
        if let Some(vn) = &mut self.macro_value_norm {
            let mut all = Vec::new();
            let mut flags = Vec::new();
            for b in &self.batches {
                all.extend_from_slice(&b.macro_returns);
                flags.extend_from_slice(&b.macro_flags);
            }
            vn.update(&all, Some(&flags));
            for b in &mut self.batches {
                vn.normalize(&mut b.macro_returns);
            }
        }
        // ----- critic -----
        let value_weight = |b: &ChunkBatch| {
            if cfg.value_active_masks { b.active.clone() } else { valid_rows(b, n) }
        };
        let vw: Vec<Vec<f32>> = self.batches.iter().map(value_weight).collect();
        let vw_total: f32 = vw.iter().map(|w| w.iter().sum::<f32>()).sum();
        let mv_total: f32 = self.batches.iter().map(|b| b.macro_flags.iter().sum::<f32>()).sum();
        let vcfg = ValueLossConfig {
            clip: cfg.value_clip.then_some(cfg.clip),
            huber_delta: (cfg.value_loss == ValueLossKind::Huber).then_some(cfg.huber_delta),
        };
        let policy = &*self.policy;
        let batches = &self.batches;
        let (_, vstats) = self.dp.run(
            policy.critic_params(),
            chunks.len(),
            cfg.shards,
            &mut self.grads,
            |tape, shard| {
                let b = &batches[shard.index];
                let w = &vw[shard.index];
                let values = policy.evaluate_critic(tape, b);
                let w_s: f32 = w.iter().sum();
                let (share, scale) = shard_share(w_s, vw_total, shard.weight());
                let old = tape.constant_slice([b.old_values.len()], &b.old_values);
                let ret = tape.constant_slice([b.returns.len()], &b.returns);
                let mask = tape.constant_slice([w.len()], w);
                let vl = tape.value_loss(values, Some(old), ret, vcfg, Some(mask));
                let value = tape.item(vl);
                let mut loss = tape.scale(vl, scale * cfg.value_loss_coef);
                let mut macro_value = 0.0;
                if let Some(mv) = policy.evaluate_macro_critic(tape, b) {
                    let flags = &b.macro_flags;
                    let (m_share, m_scale) =
                        shard_share(flags.iter().sum(), mv_total, shard.weight());
                    let old = tape.constant_slice([flags.len()], &b.macro_old_values);
                    let ret = tape.constant_slice([flags.len()], &b.macro_returns);
                    let mask = tape.constant_slice([flags.len()], flags);
                    let ml = tape.value_loss(mv, Some(old), ret, vcfg, Some(mask));
                    macro_value = f64::from(tape.item(ml) * m_share);
                    let ml = tape.scale(ml, m_scale * cfg.value_loss_coef);
                    loss = tape.add(loss, ml);
                }
                (loss, (share, value, macro_value))
            },
        );
        let mut macro_value = 0.0;
        for (share, v, mv) in vstats {
            acc.value_loss += f64::from(share) * f64::from(v);
            macro_value += mv;
        }
        if self.z.macro_critic {
            add_named(extra, MACRO_KEYS[2], macro_value);
        }
        let norm = clip(&mut self.grads, cfg.max_grad_norm);
        acc.critic_grad_norm += f64::from(norm);
        self.critic_opt.step(self.policy.critic_params_mut(), &self.grads);
    }

    /// Counters, streams and slot 0 of the buffer.
    pub fn state(&self) -> TrainerState {
        let z = self.z;
        let (b, n, d) = (z.b, z.n(), z.d);
        let bn = b * n;
        let buf = &self.buf;
        TrainerState {
            iteration: self.iteration,
            env_step: self.env_step,
            value_norm: self.value_norm.clone(),
            macro_value_norm: self.macro_value_norm.clone(),
            action_rng: self.action_rng.clone(),
            sampler_rng: self.sampler_rng.clone(),
            model_draws: self.model_draws,
            obs: slot(&buf.obs, 0, bn * d.obs_dim).to_vec(),
            state: slot(&buf.state, 0, b * d.state_dim).to_vec(),
            avail: slot(&buf.avail, 0, bn * d.n_actions).to_vec(),
            visible: slot(&buf.visible, 0, bn * n).to_vec(),
            alive: slot(&buf.alive, 0, bn).to_vec(),
            masks: slot(&buf.masks, 0, b).to_vec(),
            h_actor: slot(&buf.h_actor, 0, bn * d.actor_hidden).to_vec(),
            h_critic: slot(&buf.h_critic, 0, bn * d.critic_hidden).to_vec(),
            policy: self.policy.extra_state(),
        }
    }

    /// Restore [`Trainer::state`].
    pub fn load_state(&mut self, s: &TrainerState) -> Result<(), TrainError> {
        let z = self.z;
        let (b, n, d) = (z.b, z.n(), z.d);
        let bn = b * n;
        let buf = &mut self.buf;
        let check = |name: &str, got: usize, want: usize| {
            if got == want {
                Ok(())
            } else {
                Err(TrainError::Checkpoint(format!(
                    "{name} has {got} values, this run needs {want}"
                )))
            }
        };
        // One mask per env: another env count is named as such, not by a buffer's size.
        if s.masks.len() != b {
            return Err(TrainError::Checkpoint(format!(
                "it holds the state of {} envs, this run has ppo.num_envs = {b}",
                s.masks.len()
            )));
        }
        check("obs", s.obs.len(), bn * d.obs_dim)?;
        check("state", s.state.len(), b * d.state_dim)?;
        check("avail", s.avail.len(), bn * d.n_actions)?;
        check("visible", s.visible.len(), bn * n)?;
        check("alive", s.alive.len(), bn)?;
        check("masks", s.masks.len(), b)?;
        check("h_actor", s.h_actor.len(), bn * d.actor_hidden)?;
        check("h_critic", s.h_critic.len(), bn * d.critic_hidden)?;
        if s.value_norm.is_some() != self.value_norm.is_some() {
            return Err(TrainError::Checkpoint(
                "value normalisation differs from the run's".into(),
            ));
        }
        if s.macro_value_norm.is_some() != self.macro_value_norm.is_some() {
            return Err(TrainError::Checkpoint(
                "the macro critic's value normalisation differs from the run's (the policy's \
                 macro critic was switched)"
                    .into(),
            ));
        }
        copy_slot(&mut buf.obs, 0, bn * d.obs_dim, &s.obs);
        copy_slot(&mut buf.state, 0, b * d.state_dim, &s.state);
        copy_slot(&mut buf.avail, 0, bn * d.n_actions, &s.avail);
        copy_slot(&mut buf.visible, 0, bn * n, &s.visible);
        copy_slot(&mut buf.alive, 0, bn, &s.alive);
        copy_slot(&mut buf.masks, 0, b, &s.masks);
        copy_slot(&mut buf.h_actor, 0, bn * d.actor_hidden, &s.h_actor);
        copy_slot(&mut buf.h_critic, 0, bn * d.critic_hidden, &s.h_critic);
        self.iteration = s.iteration;
        self.env_step = s.env_step;
        self.value_norm.clone_from(&s.value_norm);
        self.macro_value_norm.clone_from(&s.macro_value_norm);
        self.action_rng = s.action_rng.clone();
        self.sampler_rng = s.sampler_rng.clone();
        self.model_draws = s.model_draws;
        self.policy.load_extra_state(&s.policy).map_err(TrainError::Checkpoint)?;
        Ok(())
    }

    /// Parameters and optimiser states as named tensor files (`actor`, `critic`,
    /// `actor_optim`, `critic_optim`, and `target_critic` when present).
    pub fn tensor_files(&self) -> Vec<(&'static str, TensorFile)> {
        let a = self.policy.actor_params();
        let c = self.policy.critic_params();
        let mut v = vec![
            ("actor", a.to_tensor_file()),
            ("critic", c.to_tensor_file()),
            ("actor_optim", self.actor_opt.to_tensor_file(a)),
            ("critic_optim", self.critic_opt.to_tensor_file(c)),
        ];
        if let Some(t) = &self.target_critic {
            v.push(("target_critic", t.to_tensor_file()));
        }
        v
    }

    /// Restore [`Trainer::tensor_files`] (`get(name)` returns the file and its path).
    pub fn load_tensor_files(&mut self, get: &mut TensorSource<'_>) -> Result<(), TrainError> {
        let nn = |e: grdc_nn::NnError| TrainError::Checkpoint(e.to_string());
        let (f, p) = get("actor")?;
        self.policy.actor_params_mut().load_tensor_file(&f, &p).map_err(nn)?;
        let (f, p) = get("critic")?;
        self.policy.critic_params_mut().load_tensor_file(&f, &p).map_err(nn)?;
        let (f, p) = get("actor_optim")?;
        self.actor_opt.load_tensor_file(self.policy.actor_params(), &f, &p).map_err(nn)?;
        let (f, p) = get("critic_optim")?;
        self.critic_opt.load_tensor_file(self.policy.critic_params(), &f, &p).map_err(nn)?;
        if let Some(t) = &mut self.target_critic {
            let (f, p) = get("target_critic")?;
            t.load_tensor_file(&f, &p).map_err(nn)?;
        }
        self.policy.after_load();
        Ok(())
    }
}

/// One diagnostic of the shards, `(share, value)` each, as the minibatch's value: the value
/// itself where every shard reports the same (a count, a whole-minibatch term); the plain
/// mean for the macro keys, which come weighted by their own shares times the shard count;
/// else the shards' values weighted by their shares of the policy rows (exact for means
/// over those rows, such as GRDC's greedy agreement; close for means over other rows, such
/// as team-steps or decision steps). Empty shards (share 0) count for nothing.
fn shard_mean(key: &str, values: &[(f64, f64)]) -> f64 {
    let first = values.first().map_or(0.0, |&(_, v)| v);
    let total: f64 = values.iter().map(|&(w, _)| w).sum();
    if values.iter().all(|&(_, v)| v == first) {
        first
    } else if MACRO_KEYS.contains(&key) || total <= 0.0 {
        values.iter().map(|&(_, v)| v).sum::<f64>() / values.len() as f64
    } else {
        values.iter().filter(|&&(w, _)| w > 0.0).map(|&(w, v)| w * v).sum::<f64>() / total
    }
}

/// A shard's share `part / total` of a minibatch-wide weight, and the factor that turns the
/// shard's masked mean into its part of the minibatch's masked mean (a shard's loss is
/// back-propagated with seed `shard_weight`); both 0 for empty weights.
fn shard_share(part: f32, total: f32, shard_weight: f32) -> (f32, f32) {
    let share = if total > 0.0 { part / total } else { 0.0 };
    (share, if shard_weight > 0.0 { share / shard_weight } else { 0.0 })
}

/// The update metrics of a macro critic: the macro PPO surrogate, its KL estimate and the
/// macro value loss (means over the minibatches, as the standard losses).
pub const MACRO_KEYS: [&str; 3] = ["macro/policy_loss", "macro/approx_kl", "macro/value_loss"];

/// The policy-loss weights `w [L,C,N]` kept at the decision steps `macro_flags [L,C]`.
fn macro_rows(b: &ChunkBatch, w: &[f32], n: usize) -> Vec<f32> {
    w.iter().enumerate().map(|(r, &x)| x * b.macro_flags[r / n]).collect()
}

/// `[L,C]` values spread over the `N` agents of each row: `[L,C,N]`.
fn spread_rows(v: &[f32], n: usize) -> Vec<f32> {
    v.iter().flat_map(|&x| std::iter::repeat_n(x, n)).collect()
}

/// Eq. (4) for the macro advantages of one minibatch's shards, over their decision steps.
fn normalize_minibatch_macro_advantages(batches: &mut [ChunkBatch]) {
    normalize_over_shards(batches, |b| (&mut b.macro_advantages, &b.macro_flags));
}

/// Eq. (4) over one minibatch split into shard batches: the mean and standard deviation of
/// the entries of `pick`'s values whose weight (`pick`'s second slice) is set, over all the
/// shards (accumulated in shard order, so the result does not depend on the thread count),
/// applied to every entry.
fn normalize_over_shards(
    batches: &mut [ChunkBatch],
    pick: fn(&mut ChunkBatch) -> (&mut Vec<f32>, &Vec<f32>),
) {
    let mut parts: Vec<(&mut Vec<f32>, &Vec<f32>)> = batches.iter_mut().map(pick).collect();
    let views: Vec<(&[f32], &[f32])> = parts.iter().map(|(a, w)| (&a[..], &w[..])).collect();
    let Some((mean, denom)) = crate::gae::advantage_stats(&views) else { return };
    for (adv, _) in &mut parts {
        for a in adv.iter_mut() {
            *a = (*a - mean) / denom;
        }
    }
}

/// `valid [L,C]` broadcast to `[L,C,N]`.
fn valid_rows(b: &ChunkBatch, n: usize) -> Vec<f32> {
    spread_rows(&b.valid, n)
}

fn add_named(v: &mut Vec<(String, f64)>, k: &str, x: f64) {
    match v.iter_mut().find(|(name, _)| name == k) {
        Some((_, y)) => *y += x,
        None => v.push((k.to_string(), x)),
    }
}

fn clip(grads: &mut Grads, max_norm: f32) -> f32 {
    if max_norm > 0.0 { grads.clip_global_norm(max_norm) } else { grads.global_norm() }
}

/// Sum of the shards' [`PooledTerm::partial`]s in shard order (empty without any).
fn pool_partials<T>(parts: &[(grdc_nn::Var, T, Option<PooledTerm>)]) -> Vec<f64> {
    let mut total: Vec<f64> = Vec::new();
    for term in parts.iter().filter_map(|p| p.2.as_ref()) {
        if total.is_empty() {
            total.resize(term.partial.len(), 0.0);
        }
        assert_eq!(total.len(), term.partial.len(), "pooled partials of unequal length");
        for (t, &v) in total.iter_mut().zip(&term.partial) {
            *t += v;
        }
    }
    total
}

/// Eq. (4) for the advantages of one minibatch's shards, over their active entries
/// ([`normalize_over_shards`]).
pub(crate) fn normalize_minibatch_advantages(batches: &mut [ChunkBatch]) {
    normalize_over_shards(batches, |b| (&mut b.advantages, &b.active));
}

/// Copy the chunks `(env, t0..t0+len)` of the buffer into a time-major `[L, C, N, ·]` batch;
/// steps past a chunk's length are padding (`valid = 0`, zero weights).
fn fill_batch(buf: &Buffer, z: Sizes, chunks: &[Chunk], l: usize, out: &mut ChunkBatch) {
    let (b, n, d) = (z.b, z.n(), z.d);
    let c = chunks.len();
    out.len = l;
    out.chunks = c;
    let reset = |v: &mut Vec<f32>, len: usize| {
        v.clear();
        v.resize(len, 0.0);
    };
    let rows = l * c * n;
    reset(&mut out.obs, rows * d.obs_dim);
    reset(&mut out.state, l * c * d.state_dim);
    reset(&mut out.avail, rows * d.n_actions);
    reset(&mut out.visible, rows * n);
    reset(&mut out.alive, rows);
    reset(&mut out.masks, l * c);
    reset(&mut out.valid, l * c);
    reset(&mut out.rewards, l * c);
    reset(&mut out.active, rows);
    out.actions.clear();
    out.actions.resize(rows, 0);
    out.aux_actions.clear();
    out.aux_actions.resize(rows, 0);
    reset(&mut out.old_log_probs, rows);
    reset(&mut out.advantages, rows);
    reset(&mut out.old_values, rows);
    reset(&mut out.returns, rows);
    reset(&mut out.h_actor0, c * n * d.actor_hidden);
    reset(&mut out.h_critic0, c * n * d.critic_hidden);
    let m = usize::from(z.macro_critic);
    reset(&mut out.macro_flags, m * l * c);
    reset(&mut out.macro_old_log_probs, m * rows);
    reset(&mut out.macro_advantages, m * l * c);
    reset(&mut out.macro_old_values, m * l * c);
    reset(&mut out.macro_returns, m * l * c);
    out.critic_cache.clear();
    let copy = |dst: &mut [f32], src: &[f32], di: usize, si: usize, w: usize| {
        dst[di * w..(di + 1) * w].copy_from_slice(&src[si * w..(si + 1) * w]);
    };
    for (ci, ch) in chunks.iter().enumerate() {
        let e = ch.env;
        copy(&mut out.h_actor0, &buf.h_actor, ci, ch.t0 * b + e, n * d.actor_hidden);
        copy(&mut out.h_critic0, &buf.h_critic, ci, ch.t0 * b + e, n * d.critic_hidden);
        for k in 0..l {
            let lc = k * c + ci;
            if k >= ch.len {
                // Padding: avail all ones keeps the log-softmax finite; weights are zero.
                out.avail[lc * n * d.n_actions..(lc + 1) * n * d.n_actions].fill(1.0);
                out.masks[lc] = 1.0;
                continue;
            }
            let t = ch.t0 + k;
            let te = t * b + e;
            copy(&mut out.obs, &buf.obs, lc, te, n * d.obs_dim);
            copy(&mut out.state, &buf.state, lc, te, d.state_dim);
            copy(&mut out.avail, &buf.avail, lc, te, n * d.n_actions);
            copy(&mut out.visible, &buf.visible, lc, te, n * n);
            copy(&mut out.alive, &buf.alive, lc, te, n);
            out.masks[lc] = buf.masks[te];
            out.valid[lc] = 1.0;
            out.rewards[lc] = buf.rewards[te];
            copy(&mut out.active, &buf.active, lc, te, n);
            out.actions[lc * n..(lc + 1) * n].copy_from_slice(&buf.actions[te * n..(te + 1) * n]);
            out.aux_actions[lc * n..(lc + 1) * n]
                .copy_from_slice(&buf.aux_actions[te * n..(te + 1) * n]);
            copy(&mut out.old_log_probs, &buf.log_probs, lc, te, n);
            copy(&mut out.advantages, &buf.advantages, lc, te, n);
            copy(&mut out.old_values, &buf.values, lc, te, n);
            copy(&mut out.returns, &buf.returns, lc, te, n);
            if z.macro_critic {
                out.macro_flags[lc] = buf.macro_flags[te];
                copy(&mut out.macro_old_log_probs, &buf.macro_log_probs, lc, te, n);
                out.macro_advantages[lc] = buf.macro_adv[te];
                out.macro_old_values[lc] = buf.macro_values[te];
                out.macro_returns[lc] = buf.macro_ret[te];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mappo::{MappoPolicy, ModelConfig};
    use rand::SeedableRng;

    /// A MAPPO policy with `model` for envs of `spec`, initialised from seed 3.
    fn mappo_for(spec: &grdc_envs::EnvSpec, model: ModelConfig) -> Box<MappoPolicy> {
        let (n, o, st, a) = (spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions);
        Box::new(MappoPolicy::new(n, o, st, a, model, &mut ChaCha8Rng::seed_from_u64(3)))
    }

    /// Allocations of one `collect` of `rollout_len` steps on `env` (after a warm iteration),
    /// on a one-thread pool so that every allocation is on the counted thread.
    fn rollout_allocations(
        env: &str,
        rollout_len: usize,
        model: ModelConfig,
        bootstrap_truncated: bool,
    ) -> u64 {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        pool.install(|| {
            let mut v = grdc_envs::make(env, &toml::Table::new(), 4, 7, rng::domain::ENV).unwrap();
            let policy = mappo_for(v.spec(), model);
            let cfg = PpoConfig {
                num_envs: 4,
                rollout_len,
                epochs: 1,
                chunk_len: 10,
                bootstrap_truncated,
                ..PpoConfig::default()
            };
            let mut tr = Trainer::new(cfg, policy, v.as_ref(), 7, 1 << 20).unwrap();
            tr.iterate(v.as_mut()).unwrap();
            let before = grdc_envs::alloc_count::count();
            let stats = tr.collect(v.as_mut()).unwrap();
            assert!(!stats.returns.is_empty(), "{env}: no episode ended");
            grdc_envs::alloc_count::count() - before
        })
    }

    /// A rollout allocates its episode statistics once, whatever its length: no step of it
    /// allocates, also where episodes end and truncations are bootstrapped.
    #[test]
    fn rollout_steps_allocate_nothing() {
        let smac = ModelConfig { critic_agent_id: true, death_mask: true, ..Default::default() };
        for (env, model) in [("cn3", ModelConfig::default()), ("protoss_5_vs_5", smac)] {
            for bootstrap in [false, true] {
                let short = rollout_allocations(env, 60, model.clone(), bootstrap);
                let long = rollout_allocations(env, 240, model.clone(), bootstrap);
                assert_eq!(short, long, "{env} (bootstrap {bootstrap}): {short} vs {long}");
                assert!(short <= 3, "{env}: {short} allocations per rollout");
            }
        }
    }

    #[test]
    fn minibatch_advantage_normalisation_pools_the_shards_active_entries() {
        let batch = |adv: &[f32], active: &[f32]| ChunkBatch {
            advantages: adv.to_vec(),
            active: active.to_vec(),
            ..ChunkBatch::default()
        };
        // Active values 1, 3 (shard 0) and 5, 7 (shard 1): mean 4, std √5. The inactive 100
        // does not enter the statistics but is shifted like the rest.
        let mut b = [batch(&[1.0, 100.0, 3.0], &[1.0, 0.0, 1.0]), batch(&[5.0, 7.0], &[1.0, 1.0])];
        normalize_minibatch_advantages(&mut b);
        let d = 5f32.sqrt() + 1e-5;
        let want = [
            [(1.0 - 4.0) / d, (100.0 - 4.0) / d, (3.0 - 4.0) / d].to_vec(),
            vec![1.0 / d, 3.0 / d],
        ];
        for (bb, w) in b.iter().zip(&want) {
            for (g, e) in bb.advantages.iter().zip(w) {
                assert!((g - e).abs() < 1e-5, "{g} vs {e}");
            }
        }
        // The same numbers in one shard give the same result.
        let mut one = [batch(&[1.0, 100.0, 3.0, 5.0, 7.0], &[1.0, 0.0, 1.0, 1.0, 1.0])];
        normalize_minibatch_advantages(&mut one);
        let joined: Vec<f32> = b.iter().flat_map(|x| x.advantages.clone()).collect();
        assert_eq!(one[0].advantages, joined);
    }

    /// Four `cn3` envs and a default MAPPO policy for them, initialised from seed 3.
    fn cn3_setup() -> (Box<dyn VecEnvApi>, Box<MappoPolicy>) {
        let env = grdc_envs::make("cn3", &toml::Table::new(), 4, 7, rng::domain::ENV).unwrap();
        let policy = mappo_for(env.spec(), ModelConfig::default());
        (env, policy)
    }

    /// Four envs, rollouts of 20 steps, two epochs over chunks of 8, truncations bootstrapped.
    fn cn3_cfg(shards: usize) -> PpoConfig {
        PpoConfig {
            num_envs: 4,
            rollout_len: 20,
            epochs: 2,
            chunk_len: 8,
            shards,
            bootstrap_truncated: true,
            ..PpoConfig::default()
        }
    }

    /// A trainer with `cfg` on four `cn3` envs, for the policy `make` builds from their spec.
    fn cn3_trainer(
        cfg: PpoConfig,
        make: impl FnOnce(&grdc_envs::EnvSpec) -> Box<dyn Policy>,
    ) -> (Trainer, Box<dyn VecEnvApi>) {
        let env = grdc_envs::make("cn3", &toml::Table::new(), 4, 7, rng::domain::ENV).unwrap();
        let policy = make(env.spec());
        (Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap(), env)
    }

    fn trainer(shards: usize, critic_target: CriticTarget) -> (Trainer, Box<dyn VecEnvApi>) {
        let (env, policy) = cn3_setup();
        let cfg = PpoConfig { critic_target, ..cn3_cfg(shards) };
        (Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap(), env)
    }

    fn max_diff(a: &ParamStore, b: &ParamStore) -> f32 {
        a.ids().map(|id| a.get(id).max_abs_diff(b.get(id))).fold(0.0, f32::max)
    }

    /// The shard weighting makes the summed gradient the masked minibatch mean, so the shard
    /// count changes results only by rounding.
    #[test]
    fn shard_count_changes_only_rounding() {
        let (mut a, mut ea) = trainer(1, CriticTarget::Gae);
        let (mut b, mut eb) = trainer(4, CriticTarget::Gae);
        let sa = a.iterate(ea.as_mut()).unwrap();
        let sb = b.iterate(eb.as_mut()).unwrap();
        assert_eq!(sa.rollout, sb.rollout);
        assert!((sa.update.policy_loss - sb.update.policy_loss).abs() < 1e-5);
        assert!(
            (sa.update.value_loss - sb.update.value_loss).abs()
                < 1e-4 * (1.0 + sa.update.value_loss.abs())
        );
        assert!(max_diff(a.policy.actor_params(), b.policy.actor_params()) < 1e-5);
        assert!(max_diff(a.policy.critic_params(), b.policy.critic_params()) < 1e-5);
        // And the update did move the parameters.
        let (fresh, _) = trainer(1, CriticTarget::Gae);
        assert!(max_diff(a.policy.actor_params(), fresh.policy.actor_params()) > 1e-6);
    }

    /// A count every shard reports stays exact (three roles, not 2.9999999 after weights
    /// that sum to 1 only up to rounding); per-row means are weighted by the shares; the
    /// pre-weighted macro keys are averaged plainly.
    #[test]
    fn shard_diagnostics_combine_by_kind() {
        let shares = [0.1f32, 0.2, 0.3, 0.4].map(f64::from);
        let same: Vec<_> = shares.iter().map(|&w| (w, 3.0)).collect();
        assert_eq!(shard_mean("rode/roles", &same), 3.0);
        let means = [(0.25, 1.0), (0.75, 0.0)];
        assert_eq!(shard_mean("roles/greedy_agreement", &means), 0.25);
        let empty = [(0.25, 1.0), (0.75, 0.0), (0.0, f64::NAN)];
        assert_eq!(shard_mean("roles/greedy_agreement", &empty), 0.25, "an empty shard's 0/0");
        assert_eq!(shard_mean(MACRO_KEYS[0], &means), 0.5);
    }

    /// A policy's per-row diagnostics are the minibatch's means whatever the shard count:
    /// GRDC's greedy agreement over shards of unequal weight (16 chunks of 6, 6, 6 and 2
    /// steps in 3 shards) equals the one-shard value.
    #[test]
    fn policy_diagnostics_are_minibatch_means_for_any_shard_count() {
        let agreement = |shards: usize| {
            let cfg = PpoConfig { chunk_len: 6, ..cn3_cfg(shards) };
            let (mut t, mut env) = cn3_trainer(cfg, |s| {
                let rng = &mut ChaCha8Rng::seed_from_u64(3);
                let (n, o, st, a) = (s.n_agents, s.obs_dim, s.state_dim, s.n_actions);
                let (m, cfg) = (ModelConfig::default(), crate::grdc::GrdcConfig::default());
                Box::new(crate::grdc::GrdcPolicy::new(n, o, st, a, m, cfg, 5, rng).unwrap())
            });
            let stats = t.iterate(env.as_mut()).unwrap();
            let weights: Vec<f32> =
                t.batches[..shards].iter().map(|b| b.active.iter().sum()).collect();
            let value = stats.update.extra.iter().find(|(k, _)| k == "roles/greedy_agreement");
            (value.expect("logged").1, weights)
        };
        let (one, _) = agreement(1);
        let (three, weights) = agreement(3);
        assert!(weights.iter().any(|&w| w != weights[0]), "unequal shards: {weights:?}");
        assert!((one - three).abs() < 1e-6, "one shard {one}, three {three}");
    }

    /// TGCNet with the coarsened critic on four `cn3` envs, in `shards` shards.
    fn tgcnet_trainer(shards: usize) -> (Trainer, Box<dyn VecEnvApi>) {
        let cfg = crate::tgcnet::TgcConfig {
            critic: crate::tgcnet::TgcCritic::Coarsened,
            ..Default::default()
        };
        cn3_trainer(cn3_cfg(shards), |s| {
            let rng = &mut ChaCha8Rng::seed_from_u64(3);
            let (n, o, st, a) = (s.n_agents, s.obs_dim, s.state_dim, s.n_actions);
            let m = ModelConfig::default();
            Box::new(crate::tgcnet::TgcPolicy::new(n, o, st, a, m, cfg, 5, rng).unwrap())
        })
    }

    /// Every shard's critic reads the graphs its own actor evaluation left: handed to the
    /// wrong shard, they would change the value loss by more than rounding.
    #[test]
    fn the_actor_evaluation_hands_each_shard_its_graphs() {
        let (mut a, mut ea) = tgcnet_trainer(1);
        let (mut b, mut eb) = tgcnet_trainer(4);
        let sa = a.iterate(ea.as_mut()).unwrap();
        let sb = b.iterate(eb.as_mut()).unwrap();
        let n = ea.spec().n_agents;
        for t in [&a, &b] {
            for batch in &t.batches {
                assert_eq!(batch.critic_cache.len(), batch.len * batch.chunks * n * n);
            }
        }
        assert!(
            (sa.update.value_loss - sb.update.value_loss).abs()
                < 1e-4 * (1.0 + sa.update.value_loss.abs())
        );
        assert!(max_diff(a.policy.critic_params(), b.policy.critic_params()) < 1e-5);
    }

    /// RODE (its role-level critic is the default macro critic) on four `cn3` envs, roles
    /// formed after the first update, a role choice every 3 steps.
    fn rode_trainer(
        shards: usize,
        scope: AdvantageNormScope,
        role_critic: crate::rode::RoleCriticKind,
    ) -> (Trainer, Box<dyn VecEnvApi>) {
        rode_trainer_with(shards, scope, rode_cfg(role_critic))
    }

    fn rode_cfg(role_critic: crate::rode::RoleCriticKind) -> crate::rode::RodeConfig {
        crate::rode::RodeConfig {
            role_update_start: 0,
            role_interval: 3,
            role_critic,
            ..Default::default()
        }
    }

    fn rode_trainer_with(
        shards: usize,
        scope: AdvantageNormScope,
        rode: crate::rode::RodeConfig,
    ) -> (Trainer, Box<dyn VecEnvApi>) {
        let cfg = PpoConfig { advantage_norm_scope: scope, ..cn3_cfg(shards) };
        cn3_trainer(cfg, |s| {
            let rng = &mut ChaCha8Rng::seed_from_u64(3);
            let (n, o, st, a) = (s.n_agents, s.obs_dim, s.state_dim, s.n_actions);
            let m = ModelConfig::default();
            Box::new(crate::rode::RodePolicy::new(n, o, st, a, m, rode, false, 5, rng).unwrap())
        })
    }

    /// The trainer tells the policy where its budget ends: RODE's note that the roles never
    /// form arrives with the first update, once.
    #[test]
    fn a_budget_cut_short_of_the_role_formation_is_noted_with_the_first_update() {
        let kind = crate::rode::RoleCriticKind::Macro;
        let rode = crate::rode::RodeConfig { role_update_start: 1 << 20, ..rode_cfg(kind) };
        let (mut t, mut env) = rode_trainer_with(1, AdvantageNormScope::Rollout, rode);
        let first = t.iterate(env.as_mut()).unwrap().update.notes;
        assert!(first.len() == 1 && first[0].contains("never formed"), "{first:?}");
        assert!(t.iterate(env.as_mut()).unwrap().update.notes.is_empty());
        let (mut t, mut env) = rode_trainer(1, AdvantageNormScope::Rollout, kind);
        assert!(t.iterate(env.as_mut()).unwrap().update.notes.is_empty());
    }

    fn extra(u: &UpdateStats, key: &str) -> f64 {
        u.extra.iter().find(|(k, _)| k == key).map(|(_, v)| *v).expect(key)
    }

    /// The decision steps of the rollouts are the episodes' steps `0, 3, 6, …` (`cn3`
    /// episodes last 25 steps), macro advantages sit there only, and both macro terms train:
    /// the role-level critic's parameters move, and its value loss is reported.
    #[test]
    fn a_macro_critic_trains_on_the_decision_steps() {
        let kind = crate::rode::RoleCriticKind::Macro;
        let (mut t, mut env) = rode_trainer(1, AdvantageNormScope::Rollout, kind);
        assert!(t.policy.macro_critic() && t.macro_value_norm.is_some());
        let before = t.policy.critic_params().clone();
        for it in 0..2 {
            let s = t.iterate(env.as_mut()).unwrap();
            for step in 0..20 {
                let want = f32::from(u8::from((20 * it + step) % 25 % 3 == 0));
                for e in 0..4 {
                    let i = step * 4 + e;
                    assert_eq!(t.buf.macro_flags[i], want, "iteration {it}, step {step}");
                    if want == 0.0 {
                        assert_eq!(t.buf.macro_ret[i], 0.0);
                        assert!(
                            t.buf.macro_log_probs[i * 3..(i + 1) * 3].iter().all(|&x| x == 0.0)
                        );
                    }
                }
            }
            let (mv, mp) = (extra(&s.update, MACRO_KEYS[2]), extra(&s.update, MACRO_KEYS[0]));
            assert!(mv.is_finite() && mv > 0.0 && mp.is_finite(), "{mv} {mp}");
        }
        // Rollout-scope normalisation over the decision steps.
        let flagged: Vec<f32> = t
            .buf
            .macro_adv
            .iter()
            .zip(&t.buf.macro_flags)
            .filter(|(_, f)| **f > 0.5)
            .map(|(a, _)| *a)
            .collect();
        let mean = flagged.iter().sum::<f32>() / flagged.len() as f32;
        assert!(mean.abs() < 1e-4, "{mean}");
        let store = t.policy.critic_params();
        let id = store.id("critic.role.fc1.weight").unwrap();
        assert!(store.get(id).max_abs_diff(before.get(id)) > 1e-6, "the role-level critic trains");
        // A checkpoint keeps the macro normaliser; a run without a macro critic refuses it.
        let st = t.state();
        assert!(st.macro_value_norm.is_some());
        let (mut same, _) = rode_trainer(1, AdvantageNormScope::Rollout, kind);
        same.load_state(&st).unwrap();
        assert_eq!(same.state(), st);
        let step = crate::rode::RoleCriticKind::Step;
        let (mut other, _) = rode_trainer(1, AdvantageNormScope::Rollout, step);
        assert!(!other.policy.macro_critic() && other.buf.macro_flags.is_empty());
        let e = other.load_state(&st).unwrap_err().to_string();
        assert!(e.contains("macro critic"), "{e}");
    }

    /// The macro terms are weighted like the others: the shard count changes results only by
    /// rounding, in both normalisation scopes (without the action-representation loss, a
    /// mean per shard, so that the roles formed after the first update are the same).
    #[test]
    fn macro_terms_do_not_depend_on_the_shard_count() {
        let rode = crate::rode::RodeConfig {
            encoder_coef: 0.0,
            ..rode_cfg(crate::rode::RoleCriticKind::Macro)
        };
        for scope in [AdvantageNormScope::Rollout, AdvantageNormScope::Minibatch] {
            let (mut a, mut ea) = rode_trainer_with(1, scope, rode.clone());
            let (mut b, mut eb) = rode_trainer_with(4, scope, rode.clone());
            for _ in 0..2 {
                let sa = a.iterate(ea.as_mut()).unwrap();
                let sb = b.iterate(eb.as_mut()).unwrap();
                for key in MACRO_KEYS {
                    let (x, y) = (extra(&sa.update, key), extra(&sb.update, key));
                    assert!((x - y).abs() < 1e-4 * (1.0 + x.abs()), "{scope:?} {key}: {x} vs {y}");
                }
            }
            assert!(max_diff(a.policy.actor_params(), b.policy.actor_params()) < 1e-4);
            assert!(max_diff(a.policy.critic_params(), b.policy.critic_params()) < 1e-4);
        }
    }

    /// Before the first update the target critic is the critic that ran the rollout, so the
    /// values it recomputes along the rollout (its own recurrent pass from the stored initial
    /// state, masks and all) are the rollout's values.
    #[test]
    fn target_critic_recomputes_the_rollout_values() {
        // 40 steps: the rollout crosses the 25-step episode end, where the hidden state resets.
        let cfg =
            PpoConfig { rollout_len: 40, critic_target: CriticTarget::TdTarget, ..cn3_cfg(1) };
        let (mut env, policy) = cn3_setup();
        let mut a = Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap();
        a.collect(env.as_mut()).unwrap();
        a.compute_targets();
        let mut rollout = a.buf.values.clone();
        if let Some(vn) = &a.value_norm {
            vn.denormalize(&mut rollout);
        }
        assert_eq!(rollout.len(), a.buf.target_values.len());
        assert!(a.buf.done.iter().any(|&d| d > 0.5), "the rollout should cross an episode end");
        for (i, (x, y)) in rollout.iter().zip(&a.buf.target_values).enumerate() {
            assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "value {i}: rollout {x}, target {y}");
        }
        // So are its values of the final states at the time limit, which it evaluates from
        // its own carried state (the rollout's come from the online critic's).
        let (b, n) = (a.z.b, a.z.n());
        let mut truncations = 0;
        for (tb, _) in a.buf.truncated.iter().enumerate().filter(|(_, x)| **x > 0.5) {
            for r in tb * n..(tb + 1) * n {
                let (x, y) = (a.buf.final_values[r], a.buf.target_final[r]);
                assert!(x.abs() > 1e-3, "row {r}: a final value far from 0");
                assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "row {r}: online {x}, target {y}");
                truncations += 1;
            }
        }
        assert_eq!(truncations, b * n, "each env's episode hit the limit once");
    }

    /// The target critic follows the critic by a hard copy at every `target_interval`-th
    /// update, or else by Polyak averaging after each: `θ' ← (1 − τ)·θ' + τ·θ`.
    #[test]
    fn the_target_critic_follows_by_hard_copy_or_polyak_averaging() {
        let td = PpoConfig { critic_target: CriticTarget::TdTarget, ..cn3_cfg(1) };
        let (mut env, policy) = cn3_setup();
        let hard = PpoConfig { target_interval: 2, ..td.clone() };
        let mut a = Trainer::new(hard, policy, env.as_ref(), 7, 1000).unwrap();
        let start = a.target_critic.clone().unwrap();
        assert_eq!(max_diff(&start, a.policy.critic_params()), 0.0, "starts as the critic");
        a.iterate(env.as_mut()).unwrap();
        let target = a.target_critic.as_ref().unwrap();
        assert_eq!(max_diff(target, &start), 0.0, "no copy after the first update");
        assert!(max_diff(target, a.policy.critic_params()) > 0.0, "the critic learned");
        a.iterate(env.as_mut()).unwrap();
        let target = a.target_critic.as_ref().unwrap();
        assert_eq!(max_diff(target, a.policy.critic_params()), 0.0, "copied after the second");

        let (mut env, policy) = cn3_setup();
        let tau = 0.25;
        let polyak = PpoConfig { target_interval: 0, target_tau: tau, ..td };
        let mut a = Trainer::new(polyak, policy, env.as_ref(), 7, 1000).unwrap();
        for _ in 0..2 {
            let before = a.target_critic.clone().unwrap();
            a.iterate(env.as_mut()).unwrap();
            let (target, critic) = (a.target_critic.as_ref().unwrap(), a.policy.critic_params());
            assert!(max_diff(target, critic) > 0.0, "the target lags the critic");
            for id in target.ids() {
                let (t, b, c) =
                    (target.get(id).data(), before.get(id).data(), critic.get(id).data());
                for ((&t, &b), &c) in t.iter().zip(b).zip(c) {
                    let want = (1.0 - tau) * b + tau * c;
                    assert!((t - want).abs() <= 1e-6 * (1.0 + want.abs()), "{t} vs {want}");
                }
            }
        }
    }

    /// Eq. (9) with `bootstrap_truncated`: a window that ends at a truncation bootstraps from
    /// the target critic's value of the final state, as every other window does. A target
    /// critic of zeros makes every target the window's discounted rewards alone, which a
    /// bootstrap from the (non-zero) online critic would not be.
    #[test]
    fn truncations_bootstrap_from_the_target_critic() {
        let cfg = PpoConfig {
            rollout_len: 40,
            critic_target: CriticTarget::TdTarget,
            td_n: 5,
            value_norm: false,
            ..cn3_cfg(1)
        };
        let (gamma, n_step) = (cfg.gamma, cfg.td_n);
        let (mut env, policy) = cn3_setup();
        let mut a = Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap();
        let target = a.target_critic.as_mut().unwrap();
        let ids: Vec<_> = target.ids().collect();
        ids.into_iter().for_each(|id| target.get_mut(id).data_mut().fill(0.0));
        a.collect(env.as_mut()).unwrap();
        a.compute_targets();
        let (t_len, b, n) = (a.z.t, a.z.b, a.z.n());
        let buf = &a.buf;
        assert!(buf.truncated.contains(&1.0), "the rollout crosses a time limit");
        assert!(buf.final_values.iter().any(|&v| v != 0.0), "the online critic is not zero");
        for t in 0..t_len {
            for e in 0..b {
                let (mut want, mut disc) = (0.0f32, 1.0f32);
                for k in t..(t + n_step).min(t_len) {
                    want += disc * buf.rewards[k * b + e];
                    disc *= gamma;
                    if buf.done[k * b + e] > 0.5 {
                        break;
                    }
                }
                for i in 0..n {
                    let got = buf.returns[(t * b + e) * n + i];
                    assert!(
                        (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                        "t {t} env {e}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn state_round_trip_and_td_target() {
        let (mut a, mut env) = trainer(2, CriticTarget::TdTarget);
        a.iterate(env.as_mut()).unwrap();
        let st = a.state();
        let (mut b, _) = trainer(2, CriticTarget::TdTarget);
        b.load_state(&st).unwrap();
        assert_eq!(b.state(), st);
        assert_eq!(b.iteration, 1);
        assert_eq!(b.env_step, 80);
        let files = a.tensor_files();
        assert!(files.iter().any(|(n, _)| *n == "target_critic"));
    }

    /// The default configuration with rollouts and chunks of `t` steps.
    fn gae_len(t: usize) -> PpoConfig {
        PpoConfig { rollout_len: t, chunk_len: t, ..PpoConfig::default() }
    }

    #[test]
    fn every_out_of_range_option_is_named_with_its_value() {
        assert_eq!(PpoConfig::default().validate(), Ok(()));
        type Break = fn(&mut PpoConfig);
        let cases: Vec<(&str, Break)> = vec![
            ("ppo.num_envs", |c| c.num_envs = 0),
            ("ppo.rollout_len", |c| c.rollout_len = 0),
            ("ppo.epochs", |c| c.epochs = 0),
            ("ppo.minibatches", |c| c.minibatches = 0),
            ("ppo.chunk_len", |c| c.chunk_len = 0),
            ("ppo.td_n", |c| c.td_n = 0),
            ("ppo.shards", |c| c.shards = 0),
            ("ppo.clip", |c| c.clip = 0.0),
            ("ppo.adam_eps", |c| c.adam_eps = 0.0),
            ("ppo.huber_delta", |c| c.huber_delta = -1.0),
            ("ppo.entropy_coef", |c| c.entropy_coef = -0.01),
            ("ppo.value_loss_coef", |c| c.value_loss_coef = f32::NAN),
            ("ppo.max_grad_norm", |c| c.max_grad_norm = f32::INFINITY),
            ("ppo.lr", |c| c.lr = -5e-4),
            ("ppo.critic_lr", |c| c.critic_lr = f32::NAN),
            ("ppo.gamma", |c| c.gamma = 0.0),
            ("ppo.gamma", |c| c.gamma = 1.01),
            ("ppo.gae_lambda", |c| c.gae_lambda = -0.1),
            ("ppo.target_tau", |c| c.target_tau = 0.0),
        ];
        for (path, break_it) in cases {
            let mut c = PpoConfig::default();
            break_it(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.path(), path, "{e}");
        }
        // The lengths against the rollout; a long `td_n` is inert under the GAE critic
        // (layered presets keep theirs).
        let long_chunk = PpoConfig { rollout_len: 5, chunk_len: 6, ..PpoConfig::default() };
        assert_eq!(long_chunk.validate(), Ok(()), "a saved configuration still loads");
        assert_eq!(long_chunk.check_lengths().unwrap_err().path(), "ppo.chunk_len");
        let td = PpoConfig { critic_target: CriticTarget::TdTarget, td_n: 11, ..gae_len(10) };
        assert_eq!(td.check_lengths().unwrap_err().path(), "ppo.td_n");
        let gae = PpoConfig { td_n: 50, ..gae_len(10) };
        assert_eq!(gae.check_lengths(), Ok(()));
        // What the other options make inert, and which option makes it so.
        let keys = |c: PpoConfig| c.unread().iter().map(|u| (u.0, u.1)).collect::<Vec<_>>();
        assert_eq!(keys(PpoConfig { critic_target: CriticTarget::TdTarget, ..gae_len(10) }), []);
        let mse = PpoConfig { value_loss: ValueLossKind::Mse, ..PpoConfig::default() };
        assert!(keys(mse).contains(&("huber_delta", "value_loss")));
        let off = PpoConfig { advantage_norm: false, ..PpoConfig::default() };
        assert!(keys(off).contains(&("advantage_norm_scope", "advantage_norm")));
        let gae = keys(PpoConfig::default());
        assert!(
            gae.contains(&("td_n", "critic_target"))
                && gae.contains(&("target_tau", "critic_target"))
        );
        let td = PpoConfig { critic_target: CriticTarget::TdTarget, ..PpoConfig::default() };
        assert_eq!(
            keys(PpoConfig { target_interval: 5, ..td }),
            [("target_tau", "target_interval")]
        );
        // The edges that stay allowed: frozen networks, clipping off, λ = 0, γ = 1.
        let edges = PpoConfig {
            lr: 0.0,
            critic_lr: 0.0,
            max_grad_norm: 0.0,
            gae_lambda: 0.0,
            gamma: 1.0,
            ..PpoConfig::default()
        };
        assert_eq!(edges.validate(), Ok(()));
        let e = PpoConfig { lr: -1.0, ..PpoConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "ppo.lr: -1 must be a finite number ≥ 0");
    }

    #[test]
    fn a_diverging_update_stops_the_trainer_before_its_state_is_used() {
        let (mut env, policy) = cn3_setup();
        let cfg = PpoConfig {
            num_envs: 4,
            rollout_len: 10,
            chunk_len: 5,
            epochs: 2,
            lr: 1e6,
            critic_lr: 1e6,
            max_grad_norm: 0.0,
            ..PpoConfig::default()
        };
        let mut t = Trainer::new(cfg, policy, env.as_ref(), 0, 10_000).unwrap();
        let mut finished = 0;
        let err = loop {
            match t.iterate(env.as_mut()) {
                Ok(_) => finished += 1,
                Err(e) => break e,
            }
            assert!(finished < 50, "a learning rate of 1e6 did not diverge");
        };
        let TrainError::Diverged { iteration, what, .. } = &err else { panic!("{err}") };
        assert_eq!(*iteration, finished + 1);
        assert!(what.contains("NaN") || what.contains("inf") || what.contains("not finite"));
    }

    #[test]
    fn a_trainer_refuses_an_out_of_range_option() {
        let (env, policy) = cn3_setup();
        let cfg = PpoConfig { num_envs: 4, rollout_len: 20, clip: -0.2, ..PpoConfig::default() };
        let e = Trainer::new(cfg, policy, env.as_ref(), 0, 100).err().unwrap();
        assert!(matches!(&e, TrainError::Option(o) if o.path() == "ppo.clip"), "{e}");
    }

    #[test]
    fn impossible_splits_are_errors() {
        let (env, policy) = cn3_setup();
        let cfg = PpoConfig {
            num_envs: 4,
            rollout_len: 20,
            chunk_len: 8,
            minibatches: 5,
            ..PpoConfig::default()
        };
        let e = Trainer::new(cfg, policy, env.as_ref(), 0, 100).err().unwrap();
        assert!(e.to_string().contains("minibatches"), "{e}");
        let (env, policy) = cn3_setup();
        let cfg = PpoConfig {
            num_envs: 4,
            rollout_len: 20,
            chunk_len: 8,
            shards: 13,
            ..PpoConfig::default()
        };
        let e = Trainer::new(cfg, policy, env.as_ref(), 0, 100).err().unwrap();
        assert!(e.to_string().contains("shards"), "{e}");
    }

    /// The value bootstrapped at a cut reads the ended episode's alive flags, so a death-masked
    /// critic scores a unit that died before the cut as dead, as in every other critic call.
    #[test]
    fn truncation_bootstrap_masks_the_units_dead_at_the_cut() {
        let limit = 30;
        let mut p = toml::Table::new();
        p.insert("episode_limit".into(), toml::Value::Integer(limit as i64));
        let mut env = grdc_envs::make("protoss_5_vs_5", &p, 8, 5, rng::domain::ENV).unwrap();
        let s = env.spec().clone();
        let (n, b) = (s.n_agents, 8);
        let model = ModelConfig { critic_agent_id: true, death_mask: true, ..Default::default() };
        let policy = mappo_for(&s, model);
        let cfg = PpoConfig {
            num_envs: b,
            rollout_len: limit,
            chunk_len: 10,
            value_norm: false,
            bootstrap_truncated: true,
            ..PpoConfig::default()
        };
        let mut tr = Trainer::new(cfg, policy, env.as_ref(), 5, 1000).unwrap();
        tr.collect(env.as_mut()).unwrap();
        // Every env that did not end earlier is cut at the rollout's last step, whose final
        // outputs the vector still holds.
        let (t, bn) = (limit - 1, b * n);
        let o = env.outputs();
        let buf = &tr.buf;
        let critic = |policy: &mut Box<dyn Policy>, alive: &[f32]| {
            let input = StepInput {
                num_envs: b,
                obs: o.final_obs,
                state: o.final_state,
                avail: slot(&buf.avail, t + 1, bn * s.n_actions),
                visible: slot(&buf.visible, t + 1, bn * n),
                alive,
                masks: &vec![1.0; b],
                h_actor: slot(&buf.h_actor, t + 1, bn * tr.z.d.actor_hidden),
                h_critic: slot(&buf.h_critic, t + 1, bn * tr.z.d.critic_hidden),
            };
            let (mut v, mut h) = (vec![0.0; bn], vec![0.0; bn * tr.z.d.critic_hidden]);
            policy.critic_values(None, &input, &mut v, &mut h);
            v
        };
        let masked = critic(&mut tr.policy, o.final_alive);
        let unmasked = critic(&mut tr.policy, &vec![1.0; bn]);
        let mut dead_at_cut = 0;
        for e in (0..b).filter(|&e| o.truncated[e] && !o.terminated[e]) {
            for r in e * n..(e + 1) * n {
                assert_eq!(buf.final_values[t * bn + r], masked[r], "env {e} row {r}");
                if o.final_alive[r] < 0.5 {
                    dead_at_cut += 1;
                    assert_ne!(masked[r], unmasked[r], "the mask changes the value");
                }
            }
        }
        assert!(dead_at_cut > 0, "no unit died before a cut: the test checks nothing");
    }

    /// A minibatch update on a fixed rollout and what it started from.
    struct FixedUpdate {
        /// The trainer after the update.
        trainer: Trainer,
        /// The minibatch as the update read it (returns not yet normalised).
        batch: ChunkBatch,
        /// The value normaliser before the update.
        value_norm: ValueNorm,
        /// The logged loss components of the update.
        stats: UpdateStats,
        /// A policy with the trainer's parameters before the update.
        reference: Box<MappoPolicy>,
    }

    /// Env 0's agent 1 and env 2's agent 2 (rows of one step of four `cn3` envs) are dead
    /// from step 3 on in [`fixed_minibatch_update`].
    const DEAD_ROWS: [usize; 2] = [1, 2 * 3 + 2];

    /// One PPO minibatch update (one minibatch in one shard) on a 10-step rollout of four
    /// `cn3` envs, arranged so that every term of both losses shows in the step: two agents
    /// are dead from step 3 on (active 0) with advantages of 50, which must not count; the
    /// old values sit ±1 from the critic's predictions, so the value clip (0.2) binds; the
    /// entropy coefficient is 5. Without a grad-norm clip and with Adam's `eps = 1`, the
    /// first Adam step `lr·g/(|g| + 1)` follows each gradient entry's size, not only its sign.
    fn fixed_minibatch_update() -> FixedUpdate {
        let cfg = PpoConfig {
            num_envs: 4,
            rollout_len: 10,
            chunk_len: 5,
            epochs: 1,
            minibatches: 1,
            shards: 1,
            entropy_coef: 5.0,
            max_grad_norm: 0.0,
            adam_eps: 1.0,
            lr: 0.01,
            critic_lr: 0.01,
            ..PpoConfig::default()
        };
        let (mut env, policy) = cn3_setup();
        let reference = mappo_for(env.spec(), ModelConfig::default());
        let mut tr = Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap();
        tr.collect(env.as_mut()).unwrap();
        tr.compute_targets();
        let bn = 4 * 3;
        let buf = &mut tr.buf;
        for t in 3..10 {
            for r in DEAD_ROWS {
                let i = t * bn + r;
                (buf.alive[i], buf.active[i], buf.advantages[i]) = (0.0, 0.0, 50.0);
            }
        }
        for (i, v) in buf.values[..10 * bn].iter_mut().enumerate() {
            *v += if i % 2 == 0 { 1.0 } else { -1.0 };
        }
        let chunks = tr.sampler.minibatch(0).to_vec();
        let mut batch = ChunkBatch::default();
        fill_batch(&tr.buf, tr.z, &chunks, 5, &mut batch);
        let value_norm = tr.value_norm.clone().unwrap();
        assert_eq!(max_diff(reference.actor_params(), tr.policy.actor_params()), 0.0);
        assert_eq!(max_diff(reference.critic_params(), tr.policy.critic_params()), 0.0);
        let mut stats = UpdateStats::default();
        tr.minibatch_update(&chunks, &mut stats, &mut Vec::new());
        FixedUpdate { trainer: tr, batch, value_norm, stats, reference }
    }

    /// The actor step is Adam's step on `L_π − c_ent·H` computed independently from the same
    /// minibatch: the PPO clip loss and the entropy both as means over the live agent-steps
    /// (the dead agents' huge advantages do not count), the entropy a bonus (its gradient
    /// raises H). The logged policy loss and entropy are those active means.
    #[test]
    fn the_actor_step_descends_the_active_masked_ppo_loss_minus_the_entropy_bonus() {
        let f = fixed_minibatch_update();
        let (cfg, b) = (&f.trainer.cfg, &f.batch);
        let rows = b.active.len();
        assert_eq!(b.active.iter().filter(|&&w| w == 0.0).count(), 2 * 7, "dead agent-steps");
        let mut g = Grads::new();
        let (pg_value, ent_value) = {
            let mut tape = grdc_nn::Tape::new(f.reference.actor_params());
            let mut rng = rng::stream(7, rng::domain::MODEL, 0);
            let ev = f.reference.evaluate_actor(&mut tape, b, &mut rng);
            let old = tape.constant_slice([rows], &b.old_log_probs);
            let adv = tape.constant_slice([rows], &b.advantages);
            let mask = tape.constant_slice([rows], &b.active);
            let (pg, _) = tape.ppo_clip_loss(ev.log_probs, old, adv, 0.2, Some(mask));
            let ent = tape.mul(ev.entropy, mask);
            let ent = tape.sum(ent);
            let ent = tape.scale(ent, 1.0 / b.active.iter().sum::<f32>());
            let bonus = tape.scale(ent, -5.0);
            let loss = tape.add(pg, bonus);
            tape.backward(loss, 1.0, &mut g);
            (tape.item(pg), tape.item(ent))
        };
        let mut want = f.reference.actor_params().clone();
        optimiser(&want, cfg.lr, cfg.adam_eps).step(&mut want, &g);
        let got = f.trainer.policy.actor_params();
        let moved = max_diff(&want, f.reference.actor_params());
        assert!(moved > 1e-4, "the reference step moves the actor by {moved}");
        let off = max_diff(got, &want);
        assert!(off < 1e-3 * moved, "actor step off the reference by {off} (step {moved})");
        let (pg, ent) = (f.stats.policy_loss, f.stats.entropy);
        assert!((pg - f64::from(pg_value)).abs() < 1e-5, "policy loss {pg} vs {pg_value}");
        assert!((ent - f64::from(ent_value)).abs() < 1e-5, "entropy {ent} vs {ent_value}");
    }

    /// The critic step is Adam's step on the clipped Huber value loss computed independently:
    /// ValueNorm updated with the minibatch's returns, targets normalised, predictions clipped
    /// to `V_old ± 0.2`, Huber δ 10, a mean over the live agent-steps. The clip binds here
    /// (the unclipped loss is clearly different), and the logged value loss is the clipped one.
    #[test]
    fn the_critic_step_descends_the_clipped_huber_value_loss() {
        let f = fixed_minibatch_update();
        let (cfg, n) = (&f.trainer.cfg, 3);
        let mut b = f.batch.clone();
        let rows = b.active.len();
        let mut vn = f.value_norm.clone();
        vn.update(&b.returns, Some(&valid_rows(&b, n)));
        vn.normalize(&mut b.returns);
        let mut g = Grads::new();
        let (clipped, unclipped) = {
            let mut tape = grdc_nn::Tape::new(f.reference.critic_params());
            let values = f.reference.evaluate_critic(&mut tape, &b);
            let old = tape.constant_slice([rows], &b.old_values);
            let ret = tape.constant_slice([rows], &b.returns);
            let mask = tape.constant_slice([rows], &b.active);
            let vcfg = ValueLossConfig { clip: Some(0.2), huber_delta: Some(10.0) };
            let vl = tape.value_loss(values, Some(old), ret, vcfg, Some(mask));
            let plain = ValueLossConfig { clip: None, ..vcfg };
            let unclipped = tape.value_loss(values, Some(old), ret, plain, Some(mask));
            tape.backward(vl, 1.0, &mut g);
            (tape.item(vl), tape.item(unclipped))
        };
        assert!((clipped - unclipped).abs() > 0.05, "the clip binds: {clipped} vs {unclipped}");
        let logged = f.stats.value_loss;
        assert!((logged - f64::from(clipped)).abs() < 1e-5, "value loss {logged} vs {clipped}");
        let mut want = f.reference.critic_params().clone();
        optimiser(&want, cfg.critic_lr, cfg.adam_eps).step(&mut want, &g);
        let got = f.trainer.policy.critic_params();
        let moved = max_diff(&want, f.reference.critic_params());
        assert!(moved > 1e-4, "the reference step moves the critic by {moved}");
        let off = max_diff(got, &want);
        assert!(off < 1e-3 * moved, "critic step off the reference by {off} (step {moved})");
        assert_eq!(f.trainer.value_norm.as_ref(), Some(&vn), "ValueNorm after the update");
    }

    /// With ValueNorm on, the value bootstrapped at a cut is the critic's output denormalised
    /// (the GAE runs on denormalised values): with μ̂ = 4 and σ̂ = 2 it is `2·V + 4`.
    #[test]
    fn truncation_bootstrap_values_are_denormalised() {
        let (mut env, policy) = cn3_setup();
        let (n, b, limit) = (3, 4, 25);
        let cfg = PpoConfig {
            num_envs: b,
            rollout_len: limit,
            chunk_len: 5,
            bootstrap_truncated: true,
            ..PpoConfig::default()
        };
        let mut tr = Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap();
        let mut vn = ValueNorm::default();
        // μ̂ = 4, E[x²] = 20, σ̂² = 20 − 16 = 4.
        vn.update(&[2.0, 6.0], None);
        tr.value_norm = Some(vn.clone());
        tr.collect(env.as_mut()).unwrap();
        // `cn3` episodes are cut after 25 steps: every env at the rollout's last step.
        let (t, bn, d) = (limit - 1, b * n, tr.z.d);
        let o = env.outputs();
        assert!((0..b).all(|e| o.truncated[e] && !o.terminated[e]), "every env is cut");
        let buf = &tr.buf;
        let input = StepInput {
            num_envs: b,
            obs: o.final_obs,
            state: o.final_state,
            avail: slot(&buf.avail, t + 1, bn * d.n_actions),
            visible: slot(&buf.visible, t + 1, bn * n),
            alive: o.final_alive,
            masks: &buf.ones,
            h_actor: slot(&buf.h_actor, t + 1, bn * d.actor_hidden),
            h_critic: slot(&buf.h_critic, t + 1, bn * d.critic_hidden),
        };
        let (mut raw, mut h) = (vec![0.0; bn], vec![0.0; bn * d.critic_hidden]);
        tr.policy.critic_values(None, &input, &mut raw, &mut h);
        let mut want = raw.clone();
        vn.denormalize(&mut want);
        for r in 0..bn {
            assert_eq!(buf.final_values[t * bn + r], want[r], "row {r} (critic {})", raw[r]);
            assert!((want[r] - raw[r]).abs() > 1.0, "row {r}: denormalising changes it");
        }
    }

    /// With `lr_anneal`, update `i` (0-based) of a run of `I` iterations uses `lr·(1 − i/I)`
    /// for both networks: the first the full rates, the last a quarter of them for `I = 4`.
    #[test]
    fn lr_anneal_starts_at_the_full_rate_and_falls_linearly() {
        let cfg = PpoConfig {
            num_envs: 4,
            rollout_len: 10,
            chunk_len: 5,
            epochs: 1,
            lr_anneal: true,
            lr: 0.004,
            critic_lr: 0.002,
            ..PpoConfig::default()
        };
        let (mut env, policy) = cn3_setup();
        // 160 env steps: 4 iterations of 4 × 10.
        let mut tr = Trainer::new(cfg, policy, env.as_ref(), 7, 160).unwrap();
        for (i, frac) in [1.0, 0.75, 0.5, 0.25].into_iter().enumerate() {
            tr.iterate(env.as_mut()).unwrap();
            let lr = |opt: &Adam| opt.groups().iter().map(|g| g.lr).collect::<Vec<_>>();
            assert_eq!(lr(&tr.actor_opt), [0.004 * frac], "actor, update {i}");
            assert_eq!(lr(&tr.critic_opt), [0.002 * frac], "critic, update {i}");
        }
    }

    /// Where the chunk length does not divide the rollout (25 steps in chunks of 10: 5 padded
    /// steps per env), ValueNorm learns from the real returns only: after one update its
    /// statistics are those of one update with the rollout's returns, padding left out.
    #[test]
    fn value_norm_statistics_leave_out_the_padded_steps() {
        let cfg = PpoConfig {
            num_envs: 4,
            rollout_len: 25,
            chunk_len: 10,
            epochs: 1,
            minibatches: 1,
            ..PpoConfig::default()
        };
        let (mut env, policy) = cn3_setup();
        let mut tr = Trainer::new(cfg, policy, env.as_ref(), 7, 1000).unwrap();
        tr.iterate(env.as_mut()).unwrap();
        let padded = tr.batches.iter().flat_map(|b| &b.valid).filter(|&&v| v == 0.0).count();
        assert_eq!(padded, 4 * 5, "padded steps");
        let mut want = ValueNorm::default();
        want.update(&tr.buf.returns, None);
        let ((mu, sd), (wmu, wsd)) = (tr.value_norm().unwrap().mean_std(), want.mean_std());
        assert!(wmu.abs() > 0.1, "returns of mean {wmu}: padding zeros would move it");
        assert!((mu - wmu).abs() < 1e-6 * wmu.abs(), "mean {mu} vs {wmu}");
        assert!((sd - wsd).abs() < 1e-6 * wsd, "std {sd} vs {wsd}");
    }
}
