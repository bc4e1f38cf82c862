//! [`GrdcPolicy`]: GRDC on the MAPPO chassis — the actor of [`super::model`], MAPPO's
//! centralised recurrent critic, the regularisers as the auxiliary actor loss and pruning
//! in the update hook.
//!
//! Actor loss (spec §2; the paper's eqs. (7)–(8) with the sign of the role-entropy term
//! fixed), minimised per shard:
//!
//! ```text
//! (L1) L_actor = L_ppo − c_ent·H(π) − λ_re·H(q̄) + λ_pd·L_pd
//! ```
//! `L_ppo` and `c_ent·H(π)` are the chassis'; `aux = λ_pd·L_pd` comes from
//! [`Policy::evaluate_actor`], and `−λ_re·H(q̄)`, with `q̄` the mean over the whole minibatch
//! (every shard), from [`Policy::pooled_actor_loss`] (`regularisers` (R5)–(R6)). The critic target (`gae` or `td_target`) is the chassis'
//! `ppo.critic_target` (`configs/algo/grdc.toml` selects the target critic).

use grdc_nn::{Adam, Mode, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::{EntropyDirection, GrdcConfig, NoiseKind, RoleDistribution};
use super::graph::{keyed_gumbel, noise_salt};
use super::model::{ActorInput, ActorOutput, ActorScratch, GrdcActor};
use super::pruning::{PruneRule, PruneState, UsageAccumulator};
use super::regularisers::{
    pooled_entropy, pooled_entropy_term, prototype_decorrelation, role_usage_partial,
};
use super::telemetry::RoleStep;
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, PooledTerm, StepInput, StepOutput,
    UpdateInfo, actor_inputs, choose_actions,
};

/// The GRDC policy.
pub struct GrdcPolicy {
    dims: PolicyDims,
    model: ModelConfig,
    cfg: GrdcConfig,
    actor_store: ParamStore,
    actor: GrdcActor,
    /// MAPPO's critic (its actor half is unused).
    critic: MappoPolicy,
    prune: PruneState,
    usage: UsageAccumulator,
    updates: u64,
    seed: u64,
    /// Whether acts record their role data ([`Policy::set_telemetry`]).
    telemetry: bool,
    /// Role data of every env at the last act while `telemetry` is on.
    last: Vec<RoleStep>,
    /// Prune lines of the last update ([`Policy::take_notes`]).
    notes: Vec<String>,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    noise: Vec<f32>,
    active: Vec<f32>,
    actor: ActorScratch,
    arena: Option<grdc_nn::Arena>,
}

/// Checkpointed state besides the parameters.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Extra {
    prune: PruneState,
    updates: u64,
}

impl GrdcPolicy {
    /// Build with parameters initialised from `rng`; `seed` keys the role noise.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: GrdcConfig,
        seed: u64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        cfg.validate()?;
        model.validate()?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = GrdcActor::new(&mut actor_store, input, n_actions, &model, &cfg, rng);
        let critic = MappoPolicy::new(n_agents, obs_dim, state_dim, n_actions, model.clone(), rng);
        // The chassis' sizes: the actor's recurrent state has MAPPO's width.
        let dims = critic.dims();
        let prune = PruneState::new(cfg.prototypes);
        Ok(Self {
            dims,
            model,
            cfg,
            actor_store,
            actor,
            critic,
            prune,
            usage: UsageAccumulator::default(),
            updates: 0,
            seed,
            telemetry: false,
            last: Vec::new(),
            notes: Vec::new(),
            scratch: Scratch::default(),
        })
    }

    /// The GRDC options.
    pub fn config(&self) -> &GrdcConfig {
        &self.cfg
    }

    /// The actor network.
    pub fn actor(&self) -> &GrdcActor {
        &self.actor
    }

    /// The active set and pruning history.
    pub fn prune_state(&self) -> &PruneState {
        &self.prune
    }

    /// Role data of every env at the last act while telemetry is on
    /// ([`Policy::set_telemetry`]); empty while it is off.
    pub fn last_roles(&self) -> &[RoleStep] {
        &self.last
    }

    #[cfg(test)]
    pub(crate) fn usage_for_tests(&self) -> &UsageAccumulator {
        &self.usage
    }

    fn fill_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, out);
    }

    /// Gumbel noise `[rows, K]` for the stored `obs` rows.
    fn noise(&self, obs: &[f32], rng: Option<&mut ChaCha8Rng>, out: &mut Vec<f32>) {
        let (n, o, k) = (self.dims.n_agents, self.dims.obs_dim, self.cfg.prototypes);
        match (self.cfg.noise, rng) {
            (NoiseKind::Stream, Some(rng)) => {
                grdc_nn::params::gumbel_into(obs.len() / o * k, rng, out);
            }
            _ => keyed_gumbel(noise_salt(self.seed, self.updates), obs, o, n, k, out),
        }
    }

    /// Run the actor on `tape` with the buffers of `scratch`.
    fn run_actor(
        &self,
        tape: &mut Tape<'_>,
        inp: ActorInput<'_>,
        scratch: &mut ActorScratch,
    ) -> ActorOutput {
        self.actor.forward_with(tape, &inp, scratch)
    }

    fn record_roles(&mut self, out: &ActorOutput, b: usize, alive: &[f32]) {
        let n = self.dims.n_agents;
        self.last = (0..b)
            .map(|e| {
                let roles = &out.role_index[e * n..(e + 1) * n];
                RoleStep::new(roles, &alive[e * n..(e + 1) * n], &self.prune.active, |i| {
                    out.graph_edges.row(e * n + i).iter().map(|&t| t - (e * n) as u32).collect()
                })
            })
            .collect();
    }
}

impl Policy for GrdcPolicy {
    fn name(&self) -> &str {
        "grdc"
    }

    crate::policy::chassis_accessors!();

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let n = self.dims.n_agents;
        let b = input.num_envs;
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_input(input.obs, &mut s.x);
        let (greedy, mut rng) = match mode {
            ActMode::Sample(r) => (false, Some(r)),
            ActMode::Greedy => (true, None),
        };
        if !greedy {
            let stream =
                if self.cfg.noise == NoiseKind::Stream { rng.as_deref_mut() } else { None };
            self.noise(input.obs, stream, &mut s.noise);
        }
        self.prune.mask_into(&mut s.active);
        let store = &self.actor_store;
        let mut tape = Tape::with_arena(store, s.arena.take().unwrap_or_default(), Mode::Inference);
        let fwd = self.run_actor(
            &mut tape,
            ActorInput {
                steps: 1,
                groups: b,
                n,
                x: &s.x,
                visible: input.visible,
                alive: input.alive,
                masks: input.masks,
                h0: input.h_actor,
                noise: (!greedy).then_some(&s.noise[..]),
                active: &s.active,
                sparse: self.cfg.sparse_for(n),
            },
            &mut s.actor,
        );
        out.h_actor.copy_from_slice(tape.data(fwd.hs));
        let mode = match rng {
            Some(rng) => ActMode::Sample(rng),
            None => ActMode::Greedy,
        };
        choose_actions(&mut tape, fwd.logits, input.avail, mode, out.actions, out.log_probs);
        s.arena = Some(tape.into_arena());
        if self.telemetry {
            self.record_roles(&fwd, b, input.alive);
        }
        s.actor.reclaim(fwd);
        self.scratch = s;
        self.critic.critic_values(None, input, out.values, out.h_critic);
    }

    fn evaluate_actor(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
        rng: &mut ChaCha8Rng,
    ) -> ActorEval {
        let PolicyDims { n_agents: n, n_actions: a, .. } = self.dims;
        let (l, c) = (batch.len, batch.chunks);
        let rows = l * c * n;
        let k = self.cfg.prototypes;
        let mut x = Vec::new();
        self.fill_input(&batch.obs, &mut x);
        let mut noise = Vec::new();
        self.noise(&batch.obs, Some(rng), &mut noise);
        let active = self.prune.mask();
        let inp = ActorInput {
            steps: l,
            groups: c,
            n,
            x: &x,
            visible: &batch.visible,
            alive: &batch.alive,
            masks: &batch.masks,
            h0: &batch.h_actor0,
            noise: Some(&noise),
            active: &active,
            sparse: self.cfg.sparse_for(n),
        };
        let fwd = self.run_actor(tape, inp, &mut ActorScratch::default());
        let logits = tape.reshape(fwd.logits, [rows, a]);
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let dist = tape.masked_categorical(logits, Some(avail), &batch.actions);
        // The role entropy (R1)–(R2) and usage (P1) over this shard's living agent-steps (the
        // decorrelation (R3)–(R4) is over the active prototypes): a dead agent has no role,
        // so they ignore `ppo.policy_active_masks`, which may let the PPO term weigh the
        // rows of the dead.
        let q = match (self.cfg.role_distribution, fwd.soft) {
            (RoleDistribution::GumbelSoft, Some(soft)) => soft,
            _ => {
                let mask_rows: Vec<f32> = (0..rows).flat_map(|_| active.iter().copied()).collect();
                let mask = tape.constant_slice([rows, k], &mask_rows);
                tape.softmax(fwd.role_logits, Some(mask))
            }
        };
        let weights = &batch.active;
        let p = tape.param(self.actor.prototypes);
        let l_pd = prototype_decorrelation(tape, p, &active);
        let pd_val = tape.item(l_pd);
        let aux = (self.cfg.lambda_pd > 0.0).then(|| tape.scale(l_pd, self.cfg.lambda_pd));
        // Usage (P1) for the pruning pass after this update; the same sums pool (R1).
        let partial = role_usage_partial(tape.data(q), weights, k);
        self.usage.add(&partial[..k], partial[k]);
        let distinct = distinct_roles(&fwd.role_index, weights, n, k);
        let agreement =
            greedy_agreement(tape.data(fwd.role_logits), &fwd.role_index, weights, &active);
        ActorEval {
            log_probs: dist.logp,
            entropy: dist.entropy,
            aux_loss: aux,
            stats: vec![
                ("roles/decorrelation", pd_val),
                ("roles/distinct_per_team", distinct),
                ("roles/greedy_agreement", agreement),
            ],
            pooled: Some(PooledTerm { input: q, weights: weights.clone(), partial }),
            macro_log_probs: None,
            critic_cache: None,
        }
    }

    /// `−λ_re·H(q̄)` (maximise; `+` to minimise) with `q̄` over the whole minibatch, (R5)–(R6).
    fn pooled_actor_loss(
        &self,
        tape: &mut Tape<'_>,
        term: &PooledTerm,
        pooled: &[f64],
    ) -> (Var, Vec<(&'static str, f32)>) {
        let active = self.prune.mask();
        let h = pooled_entropy(pooled, &active) as f32;
        let sign = match self.cfg.role_entropy {
            EntropyDirection::Maximise => -1.0,
            EntropyDirection::Minimise => 1.0,
        };
        let coef = sign * self.cfg.lambda_re;
        let loss = pooled_entropy_term(tape, term.input, &term.weights, pooled, &active, coef);
        (loss, vec![("roles/entropy", h)])
    }

    fn take_notes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notes)
    }

    fn after_update(&mut self, info: &UpdateInfo, actor_optim: &mut Adam) -> Vec<(String, f64)> {
        self.updates = info.iteration;
        let k = self.cfg.prototypes;
        let (usage, count) = self.usage.take(k);
        let mut pruned = 0usize;
        if self.cfg.pruning {
            let rule = PruneRule {
                kappa: f64::from(self.cfg.kappa),
                start: self.cfg.prune_start,
                every: self.cfg.prune_every,
                min_roles: self.cfg.min_roles,
            };
            if let Some(ev) = self.prune.pass(info.iteration, &usage, count, rule) {
                pruned = ev.pruned.len();
                if self.cfg.reset_whole_matrix {
                    actor_optim.reset(self.actor.prototypes);
                } else {
                    actor_optim.reset_rows(self.actor.prototypes, &ev.pruned);
                }
                if self.cfg.log_prunes {
                    let usages: Vec<String> =
                        ev.pruned.iter().map(|&j| format!("{j}:{:.4}", ev.usage[j])).collect();
                    self.notes.push(format!(
                        "grdc: update {} env step {}: pruned prototypes [{}] (usage fraction < {}), active {:?}",
                        ev.update,
                        info.env_step,
                        usages.join(", "),
                        self.cfg.kappa,
                        ev.active
                    ));
                }
            }
        }
        let mut out = vec![
            ("roles/active".to_string(), self.prune.num_active() as f64),
            ("roles/pruned".to_string(), pruned as f64),
        ];
        if count > 0.0 {
            let max = usage.iter().cloned().fold(0.0f64, f64::max) / count;
            out.push(("roles/max_usage".to_string(), max));
        }
        out
    }

    fn metric_keys(&self) -> Vec<String> {
        [
            "roles/active",
            "roles/pruned",
            "roles/max_usage",
            "roles/entropy",
            "roles/decorrelation",
            "roles/distinct_per_team",
            "roles/greedy_agreement",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }

    fn extra_state(&self) -> serde_json::Value {
        serde_json::to_value(Extra { prune: self.prune.clone(), updates: self.updates })
            .expect("serialisable")
    }

    fn load_extra_state(&mut self, value: &serde_json::Value) -> Result<(), String> {
        let e: Extra =
            serde_json::from_value(value.clone()).map_err(|e| format!("grdc state: {e}"))?;
        if e.prune.active.len() != self.cfg.prototypes {
            return Err(format!(
                "grdc state: {} prototypes in the checkpoint, {} configured",
                e.prune.active.len(),
                self.cfg.prototypes
            ));
        }
        self.prune = e.prune;
        self.updates = e.updates;
        Ok(())
    }

    fn set_telemetry(&mut self, on: bool) {
        self.telemetry = on;
        if !on {
            self.last.clear();
        }
    }

    fn step_telemetry(&self, env: usize) -> Option<serde_json::Value> {
        self.last.get(env).map(|s| serde_json::to_value(s).expect("serialisable"))
    }
}

/// Weighted fraction of agent-steps whose sampled role equals the greedy (noise-free) one,
/// `argmax_k l_k` over the active prototypes: 1 means the Gumbel noise never changes a role,
/// `1/K` means the roles of the rollout are noise.
pub(crate) fn greedy_agreement(
    logits: &[f32],
    sampled: &[u32],
    weights: &[f32],
    active: &[f32],
) -> f32 {
    let k = active.len();
    let (mut hit, mut total) = (0.0f32, 0.0f32);
    for ((row, &s), &w) in logits.chunks_exact(k).zip(sampled).zip(weights) {
        if w <= 0.0 {
            continue;
        }
        let mut best = (f32::NEG_INFINITY, 0usize);
        for (j, (&l, &a)) in row.iter().zip(active).enumerate() {
            if a > 0.0 && l > best.0 {
                best = (l, j);
            }
        }
        total += w;
        if best.1 == s as usize {
            hit += w;
        }
    }
    if total == 0.0 { 0.0 } else { hit / total }
}

/// Mean number of distinct roles among the weighted agents of a team-step.
fn distinct_roles(roles: &[u32], weights: &[f32], n: usize, k: usize) -> f32 {
    let mut seen = vec![false; k];
    let (mut total, mut teams) = (0usize, 0usize);
    for (team, w) in roles.chunks_exact(n).zip(weights.chunks_exact(n)) {
        seen.fill(false);
        let mut any = false;
        for (&r, &wi) in team.iter().zip(w) {
            if wi > 0.0 {
                seen[r as usize] = true;
                any = true;
            }
        }
        if any {
            total += seen.iter().filter(|&&s| s).count();
            teams += 1;
        }
    }
    if teams == 0 { 0.0 } else { total as f32 / teams as f32 }
}
