//! [`RodePolicy`]: RODE on the MAPPO chassis — the actor of [`super::model`] with MAPPO's
//! centralised recurrent critic and loss, the action-representation loss as the auxiliary
//! actor loss until the roles are formed, and the one-off formation of the roles
//! ([`super::roles`]) in the update hook.
//!
//! The original's two QMIX mixers (one over primitive actions, one over roles trained on
//! `c`-step macro transitions) are replaced by critics of the chassis (porting rule C4 of
//! spec `baselines.md`): MAPPO's critic for the actions and, by default
//! (`role_critic = "macro"`), the role-level critic of [`super::critic`] as the chassis'
//! macro critic, whose macro advantage trains the role chosen at a decision step in a PPO
//! term of its own. With `role_critic = "step"` the role's log-probability joins its step's
//! PPO ratio with the step's advantage instead (O5). The role in force is stored with every
//! step (`aux_actions`) and the episode step in the recurrent state, so the update
//! re-evaluates exactly the rollout's choices.

use grdc_nn::{ParamStore, Tape};
use rand_chacha::ChaCha8Rng;

use super::config::{ActionRules, RodeConfig, RoleCriticKind};
use super::critic::RoleCritic;
use super::model::{RodeActor, StateParts, Transitions, episode_steps, joint, role_avail};
use super::roles::{RoleSet, kmeans_rng};
use crate::comm::model::CommInput;
use crate::grdc::RoleStep;
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput, UpdateInfo,
    actor_inputs, choose_actions, choose_first, weighted_mean,
};
use crate::trainer::MACRO_KEYS;

/// The metric keys of [`RodePolicy`].
const METRICS: [&str; 3] = ["rode/encoder_loss", "rode/role_entropy", "rode/roles"];

/// RODE.
pub struct RodePolicy {
    dims: PolicyDims,
    model: ModelConfig,
    cfg: RodeConfig,
    rules: ActionRules,
    seed: u64,
    actor_store: ParamStore,
    actor: RodeActor,
    roles: RoleSet,
    /// MAPPO's critic (its actor half is unused).
    critic: MappoPolicy,
    /// The role-level critic, in `critic`'s store (`role_critic = "macro"`).
    role_critic: Option<RoleCritic>,
    /// Whether acts record their roles ([`Policy::set_telemetry`]).
    telemetry: bool,
    /// Role data of every env at the last act while `telemetry` is on (GRDC's telemetry
    /// format).
    last: Vec<RoleStep>,
    /// Lines for [`Policy::take_notes`] (a budget that ends before the roles form).
    notes: Vec<String>,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    parts: StateParts,
    steps: Vec<u32>,
    flags: Vec<f32>,
    sampled: Vec<u32>,
    role_logp: Vec<f32>,
    role_of: Vec<u32>,
    pick: Vec<u32>,
    avail: Vec<f32>,
    ones: Vec<f32>,
    arena: Option<grdc_nn::Arena>,
    critic_arena: Option<grdc_nn::Arena>,
}

impl RodePolicy {
    /// Build RODE with parameters initialised from `rng`; `smac_actions` tells whether the
    /// env's actions follow SMAC's layout (for `action_rules = "auto"`), `seed` keys the
    /// k-means.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: RodeConfig,
        smac_actions: bool,
        seed: u64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        cfg.validate()?;
        model.validate()?;
        let rules = cfg.resolve_rules(smac_actions, n_actions)?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = RodeActor::new(
            &mut actor_store,
            n_agents,
            obs_dim,
            input,
            n_actions,
            &model,
            &cfg,
            rng,
        );
        let mut critic =
            MappoPolicy::new(n_agents, obs_dim, state_dim, n_actions, model.clone(), rng);
        let role_critic = (cfg.role_critic == RoleCriticKind::Macro)
            .then(|| RoleCritic::new(critic.critic_params_mut(), state_dim, &model, rng));
        let dims = PolicyDims { actor_hidden: actor.state_size(), ..critic.dims() };
        let roles = RoleSet::initial(n_actions, cfg.action_latent_dim);
        Ok(Self {
            dims,
            model,
            cfg,
            rules,
            seed,
            actor_store,
            actor,
            roles,
            critic,
            role_critic,
            telemetry: false,
            last: Vec::new(),
            notes: Vec::new(),
            scratch: Scratch::default(),
        })
    }

    /// The actor network.
    pub fn actor(&self) -> &RodeActor {
        &self.actor
    }

    /// The roles in force.
    pub fn roles(&self) -> &RoleSet {
        &self.roles
    }

    /// The rules that form the role action spaces.
    pub fn rules(&self) -> ActionRules {
        self.rules
    }

    /// Form the roles now from the current action representations, (R1)–(R3).
    pub fn form_roles(&mut self) {
        let z = self.actor.action_representations(&self.actor_store);
        let mut rng = kmeans_rng(self.seed);
        let (k, how) = (self.cfg.n_role_clusters, (self.cfg.clustering, self.rules));
        self.roles = RoleSet::form(&z, self.dims.n_actions, k, how, &mut rng);
    }

    /// Keep the roles of every env of a step for [`Policy::step_telemetry`] (every
    /// role counts as active; RODE has no interaction graph).
    fn record_roles(&mut self, role_of: &[u32], b: usize, alive: &[f32]) {
        let n = self.dims.n_agents;
        let active = vec![true; self.roles.n_roles()];
        self.last = (0..b)
            .map(|e| {
                let r = e * n..(e + 1) * n;
                RoleStep::new(&role_of[r.clone()], &alive[r], &active, |_| Vec::new())
            })
            .collect();
    }

    fn fill_input(&self, obs: &[f32], out: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, out);
    }
}

impl Policy for RodePolicy {
    fn name(&self) -> &str {
        "rode"
    }

    crate::policy::chassis_accessors!();

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let n = self.dims.n_agents;
        let b = input.num_envs;
        let rows = b * n;
        let n_roles = self.roles.n_roles();
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_input(input.obs, &mut s.x);
        self.actor.split_state(input.h_actor, &mut s.parts);
        episode_steps(
            &s.parts.tags,
            input.masks,
            (1, b, n),
            self.cfg.role_interval,
            &mut s.steps,
            &mut s.flags,
        );
        let inp = CommInput::of_step(input, n, &s.x);
        let arena = s.arena.take().unwrap_or_default();
        let mut tape = Tape::with_arena(&self.actor_store, arena, grdc_nn::Mode::Inference);
        let bodies = self.actor.bodies(&mut tape, &inp, &s.parts);
        // (O3): a role for every row, kept only at decision steps.
        let role_logits = self.actor.role_logits(&mut tape, bodies.g, &self.roles);
        let (ones, sampled, logp) = (&mut s.ones, &mut s.sampled, &mut s.role_logp);
        let mode = choose_first(&mut tape, role_logits, n_roles, mode, ones, sampled, logp);
        s.role_of.clear();
        for r in 0..rows {
            let keep = (s.parts.roles[r] as usize).min(n_roles - 1) as u32;
            s.role_of.push(if s.flags[r] > 0.5 { s.sampled[r] } else { keep });
        }
        // (O4)–(O5).
        let logits =
            self.actor.action_logits(&mut tape, bodies.h, &s.role_of, &self.roles, &mut s.pick);
        role_avail(input.avail, &s.role_of, &self.roles, &mut s.avail);
        choose_actions(&mut tape, logits, &s.avail, mode, out.actions, out.log_probs);
        if let Some(m) = out.macro_step.as_mut() {
            // The role's part goes to the macro critic's PPO term.
            for (e, flag) in m.flags.iter_mut().enumerate() {
                *flag = s.flags[e * n];
            }
            for r in 0..rows {
                m.log_probs[r] = s.flags[r] * s.role_logp[r];
            }
        } else if self.role_critic.is_none() {
            for r in 0..rows {
                out.log_probs[r] += s.flags[r] * s.role_logp[r];
            }
        }
        out.aux_actions.copy_from_slice(&s.role_of);
        let (h, g) = (tape.data(bodies.hs), tape.data(bodies.gs));
        self.actor.join_state(h, g, &s.role_of, &s.steps, out.h_actor);
        s.arena = Some(tape.into_arena());
        if self.telemetry {
            self.record_roles(&s.role_of, b, input.alive);
        }
        self.scratch = s;
        self.critic.critic_values(None, input, out.values, out.h_critic);
    }

    fn evaluate_actor(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
        _rng: &mut ChaCha8Rng,
    ) -> ActorEval {
        let PolicyDims { n_agents: n, n_actions: a, obs_dim: o, .. } = self.dims;
        let (l, c) = (batch.len, batch.chunks);
        let rows = l * c * n;
        let mut x = Vec::new();
        self.fill_input(&batch.obs, &mut x);
        let mut parts = StateParts::default();
        self.actor.split_state(&batch.h_actor0, &mut parts);
        let (mut steps, mut flags) = (Vec::new(), Vec::new());
        let dims = (l, c, n);
        episode_steps(
            &parts.tags,
            &batch.masks,
            dims,
            self.cfg.role_interval,
            &mut steps,
            &mut flags,
        );
        let inp = CommInput::of_batch(batch, n, &x);
        let bodies = self.actor.bodies(tape, &inp, &parts);
        let role_logits = self.actor.role_logits(tape, bodies.g, &self.roles);
        let role = tape.masked_categorical(role_logits, None, &batch.aux_actions);
        let mut pick = Vec::new();
        let logits =
            self.actor.action_logits(tape, bodies.h, &batch.aux_actions, &self.roles, &mut pick);
        let mut avail = Vec::new();
        role_avail(&batch.avail, &batch.aux_actions, &self.roles, &mut avail);
        let avail = tape.constant_slice([rows, a], &avail);
        let action = tape.masked_categorical(logits, Some(avail), &batch.actions);
        let (joint_logp, entropy) = joint(tape, &action, &role, &flags);
        let (log_probs, macro_log_probs) = match self.role_critic {
            Some(_) => (action.logp, Some(role.logp)),
            None => (joint_logp, None),
        };
        // The role policy's entropy at the living agents' decision steps.
        let decisions: Vec<f32> = flags.iter().zip(&batch.active).map(|(k, w)| k * w).collect();
        let role_entropy = weighted_mean(tape.data(role.entropy), &decisions);
        let mut encoder_loss = 0.0;
        let mut aux_loss = None;
        if !self.roles.formed && self.cfg.encoder_coef > 0.0 {
            let tr = Transitions::collect(
                &batch.obs,
                &batch.actions,
                &batch.rewards,
                &batch.masks,
                &batch.valid,
                &batch.active,
                dims,
                (o, a),
            );
            if !tr.is_empty() {
                let loss = self.actor.encoder_loss(tape, &tr, self.cfg.reward_coef);
                encoder_loss = tape.item(loss);
                aux_loss = Some(tape.scale(loss, self.cfg.encoder_coef));
            }
        }
        let stats = vec![
            (METRICS[0], encoder_loss),
            (METRICS[1], role_entropy),
            (METRICS[2], self.roles.n_roles() as f32),
        ];
        ActorEval {
            log_probs,
            entropy,
            aux_loss,
            stats,
            pooled: None,
            macro_log_probs,
            critic_cache: None,
        }
    }

    fn after_update(
        &mut self,
        info: &UpdateInfo,
        _actor_optim: &mut grdc_nn::Adam,
    ) -> Vec<(String, f64)> {
        if !self.roles.formed && info.env_step > self.cfg.role_update_start {
            self.form_roles();
        }
        Vec::new()
    }

    fn set_budget(&mut self, final_step: u64) {
        if final_step <= self.cfg.role_update_start {
            self.notes.push(format!(
                "rode.role_update_start = {}: this run ends at env step {final_step}, so the \
                 roles are never formed and the agents act uniformly over their available \
                 actions throughout (a shorter role_update_start forms them)",
                self.cfg.role_update_start
            ));
        }
    }

    fn take_notes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notes)
    }

    fn macro_critic(&self) -> bool {
        self.role_critic.is_some()
    }

    fn macro_values(&mut self, critic: Option<&ParamStore>, state: &[f32], values: &mut [f32]) {
        let Some(rc) = &self.role_critic else {
            return values.fill(0.0);
        };
        let store = critic.unwrap_or(self.critic.critic_params());
        let arena = self.scratch.critic_arena.take().unwrap_or_default();
        let mut tape = Tape::with_arena(store, arena, grdc_nn::Mode::Inference);
        let v = rc.forward_slice(&mut tape, state);
        values.copy_from_slice(tape.data(v));
        self.scratch.critic_arena = Some(tape.into_arena());
    }

    fn evaluate_macro_critic(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
    ) -> Option<grdc_nn::Var> {
        self.role_critic.as_ref().map(|rc| rc.forward_slice(tape, &batch.state))
    }

    fn metric_keys(&self) -> Vec<String> {
        let macro_keys = self.role_critic.as_ref().map_or(&[][..], |_| &MACRO_KEYS[..]);
        METRICS.iter().chain(macro_keys).map(|k| k.to_string()).collect()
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

    fn extra_state(&self) -> serde_json::Value {
        serde_json::to_value(&self.roles).expect("serialisable")
    }

    fn load_extra_state(&mut self, value: &serde_json::Value) -> Result<(), String> {
        let roles: RoleSet =
            serde_json::from_value(value.clone()).map_err(|e| format!("rode state: {e}"))?;
        roles.check(self.dims.n_actions, self.cfg.action_latent_dim, self.actor.max_roles)?;
        self.roles = roles;
        Ok(())
    }
}
