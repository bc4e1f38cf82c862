//! RODE's actor on the MAPPO chassis, for all agents of `T = L·G` teams (rows
//! `r = (l·G + g)·N + i`; spec `baselines.md` §3.5, the original's `rode_controller.py`,
//! `dot_selector.py`, `dot_role.py` and `obs_reward_encoder.py`).
//!
//! ```text
//! (O1) h_i = LN(GRU(MLP(LN(x_i)), h_i^{t−1}))                    action-level body (MAPPO's)
//! (O2) g_i = LN(GRU'(MLP'(LN(x_i)), g_i^{t−1}))                  role-level body
//! (O3) at the episode's steps t ≡ 0 (mod c) (k_i = 1): ρ_i ~ π(ρ | g_i) ∝ exp(z_ρ · W_s2 ReLU(W_s1 g_i + b_s1) + …)
//!      over the R roles; otherwise (k_i = 0) ρ_i is kept
//! (O4) π(a | h_i, ρ_i) ∝ exp(z_a · (W_ρ h_i + b_ρ)) over a ∈ S_ρ ∩ avail_i (avail_i where that is empty)
//! (O5) log π_i = log π(a_i | h_i, ρ_i) + k_i log π(ρ_i | g_i),   H_i = H(π(·|h_i, ρ_i)) + k_i H(π(·|g_i))
//! ```
//! The action-representation model, trained until the roles are formed:
//! ```text
//! (O6) z_a = W_e2 ReLU(W_e1 1_a + b_e1) + b_e2                   ∈ ℝ^D
//! (O7) s_i = W_o2 ReLU(W_o1 [o_i ‖ 1_{a_j}, j ≠ i] + b_o1) + b_o2
//! (O8) ô'_i = D_o([s_i ‖ z_{a_i}]),   r̂_i = D_r([s_i ‖ z_{a_i}])    (two layers each)
//! (O9) L_e = mean_i ‖ô'_i − o'_i‖₂ + λ_r mean_i (r̂_i − r)²       over living agents' in-episode transitions
//! ```
//! `z_a` and `z_ρ` are constants of [`RoleSet`]: all ones before formation (every action and
//! every role then has the same logit, so agents act uniformly), then the frozen (O6) and
//! their means per space ((R3) of [`super::roles`]). The original's Q-values `z · W h`
//! become logits (porting rule C4). With `role_critic = "step"` the role chosen at a
//! decision step enters that step's log-probability (O5), so PPO's ratio and advantage train
//! the role selector too; by default the two parts are kept apart and the role's gets the
//! advantage of the role-level critic ([`super::critic`]).

use grdc_nn::ops::Activation;
use grdc_nn::ops::nn::Categorical;
use grdc_nn::{Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::RodeConfig;
use super::roles::RoleSet;
use crate::comm::model::CommInput;
use crate::mappo::{ModelConfig, RecurrentBody};

/// Added under the square root of (O9) so that its gradient stays finite at 0.
const NORM_EPS: f32 = 1e-8;

/// A two-layer ReLU MLP (`in → hidden → out`).
#[derive(Debug, Clone)]
pub struct Mlp2(pub [Linear; 2]);

impl Mlp2 {
    fn new(
        store: &mut ParamStore,
        name: &str,
        (input, hidden, out): (usize, usize, usize),
        gain: f32,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let relu = 2f32.sqrt();
        Self([
            Linear::new(store, &format!("{name}.0"), input, hidden, relu, rng),
            Linear::new(store, &format!("{name}.1"), hidden, out, gain, rng),
        ])
    }

    /// # Shapes
    /// `x [R, in]` → `[R, out]`.
    fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        let y = self.0[0].forward_act(tape, x, Activation::Relu);
        self.0[1].forward(tape, y)
    }
}

/// The action-representation model of (O6)–(O9) (registered under `actor.rode.encoder.*`).
#[derive(Debug, Clone)]
pub struct ActionModel {
    /// (O6): `A → 2·S → D`.
    pub action: Mlp2,
    /// (O7): `O + A(N − 1) → 2·S → S`.
    pub obs: Mlp2,
    /// `D_o` of (O8): `S + D → S → O`.
    pub obs_decoder: Mlp2,
    /// `D_r` of (O8): `S + D → S → 1`.
    pub reward_decoder: Mlp2,
}

/// RODE's actor (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct RodeActor {
    /// The action-level body, (O1).
    pub body: RecurrentBody,
    /// The role-level body, (O2).
    pub role_body: RecurrentBody,
    /// `W_ρ, b_ρ` of every role head of (O4), stacked: `H → R_max·D`.
    pub role_heads: Linear,
    /// The role selector of (O3): `H → 2H → D`.
    pub selector: Mlp2,
    /// The action-representation model.
    pub encoder: ActionModel,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    /// Observation size `O`.
    pub obs_dim: usize,
    /// Agents per team `N`.
    pub n: usize,
    /// Actions `A`.
    pub n_actions: usize,
    /// Representation size `D`.
    pub dim: usize,
    /// Role heads `R_max`.
    pub max_roles: usize,
}

/// The per-agent recurrent state of the actor: `[h ‖ g ‖ ρ ‖ t + 1]`, the two bodies' raw
/// GRU states, the role in force and one more than the episode step of the last action
/// (0: no step yet).
#[derive(Debug, Default)]
pub struct StateParts {
    /// `[R0, H]` action-level states.
    pub h: Vec<f32>,
    /// `[R0, H]` role-level states.
    pub g: Vec<f32>,
    /// `[R0]` roles in force.
    pub roles: Vec<u32>,
    /// `[R0]` the stored step tags.
    pub tags: Vec<f32>,
}

/// Values of the two bodies (vars on the caller's tape; `R = L·G·N`).
#[derive(Debug, Clone, Copy)]
pub struct Bodies {
    /// `h [R, H]`, (O1).
    pub h: Var,
    /// Raw GRU states of (O1) `[L, G·N, H]`.
    pub hs: Var,
    /// `g [R, H]`, (O2).
    pub g: Var,
    /// Raw GRU states of (O2) `[L, G·N, H]`.
    pub gs: Var,
}

impl RodeActor {
    /// Register the actor under `actor.*` in `store` for teams of `n` agents with
    /// observations of `obs_dim` values and actor inputs of `input`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        store: &mut ParamStore,
        n: usize,
        obs_dim: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &RodeConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let (h, d, s) = (model.hidden, cfg.action_latent_dim, cfg.state_latent_dim);
        let max_roles = cfg.max_roles(n_actions);
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let role_body = RecurrentBody::new(store, "actor.rode.role_body", input, model, rng);
        let gain = model.policy_gain;
        let role_heads = Linear::new(store, "actor.rode.role_heads", h, max_roles * d, gain, rng);
        let selector = Mlp2::new(store, "actor.rode.selector", (h, 2 * h, d), gain, rng);
        let others = n_actions * (n - 1);
        let encoder = ActionModel {
            action: Mlp2::new(store, "actor.rode.encoder.action", (n_actions, 2 * s, d), 1.0, rng),
            obs: Mlp2::new(store, "actor.rode.encoder.obs", (obs_dim + others, 2 * s, s), 1.0, rng),
            obs_decoder: Mlp2::new(
                store,
                "actor.rode.encoder.obs_decoder",
                (s + d, s, obs_dim),
                1.0,
                rng,
            ),
            reward_decoder: Mlp2::new(
                store,
                "actor.rode.encoder.reward_decoder",
                (s + d, s, 1),
                1.0,
                rng,
            ),
        };
        Self {
            body,
            role_body,
            role_heads,
            selector,
            encoder,
            hidden: h,
            input,
            obs_dim,
            n,
            n_actions,
            dim: d,
            max_roles,
        }
    }

    /// Values per agent of the recurrent state, `2H + 2`.
    pub fn state_size(&self) -> usize {
        2 * self.hidden + 2
    }

    /// Split the stored states `h0 [R0, 2H + 2]` into `parts`.
    pub fn split_state(&self, h0: &[f32], parts: &mut StateParts) {
        let (h, w) = (self.hidden, self.state_size());
        parts.h.clear();
        parts.g.clear();
        parts.roles.clear();
        parts.tags.clear();
        for row in h0.chunks_exact(w) {
            parts.h.extend_from_slice(&row[..h]);
            parts.g.extend_from_slice(&row[h..2 * h]);
            parts.roles.push(row[2 * h] as u32);
            parts.tags.push(row[2 * h + 1]);
        }
    }

    /// Write the new states `[R, 2H + 2]` of one step from the raw GRU states `h`, `g`
    /// (`[R, H]` each), the roles in force and the episode steps.
    pub fn join_state(&self, h: &[f32], g: &[f32], roles: &[u32], steps: &[u32], out: &mut [f32]) {
        let (hid, w) = (self.hidden, self.state_size());
        for (r, row) in out.chunks_exact_mut(w).enumerate() {
            row[..hid].copy_from_slice(&h[r * hid..(r + 1) * hid]);
            row[hid..2 * hid].copy_from_slice(&g[r * hid..(r + 1) * hid]);
            row[2 * hid] = roles[r] as f32;
            row[2 * hid + 1] = (steps[r] + 1) as f32;
        }
    }

    /// (O1)–(O2) over `inp` (its `h0` is ignored: the split states `parts` are used).
    ///
    /// # Shapes
    /// See [`CommInput`] and [`Bodies`].
    pub fn bodies(&self, tape: &mut Tape<'_>, inp: &CommInput<'_>, parts: &StateParts) -> Bodies {
        let (l, g, n) = (inp.steps, inp.groups, inp.n);
        assert_eq!(n, self.n, "RodeActor: built for {} agents, input has {n}", self.n);
        let dims = (l, g, n);
        let (h, hs) = self.body.forward_teams(tape, dims, self.input, inp.x, &parts.h, inp.masks);
        let (gv, gs) =
            self.role_body.forward_teams(tape, dims, self.input, inp.x, &parts.g, inp.masks);
        Bodies { h, hs, g: gv, gs }
    }

    /// (O3)'s role logits `[R, n_roles]` from `g [R, H]`.
    ///
    /// # Shapes
    /// `g [R, H]` → `[R, n_roles]`.
    pub fn role_logits(&self, tape: &mut Tape<'_>, g: Var, roles: &RoleSet) -> Var {
        let x = self.selector.forward(tape, g);
        let z = tape.constant_slice([roles.n_roles(), self.dim], &roles.role_latent);
        tape.linear(x, z, None)
    }

    /// (O4)'s action logits `[R, A]` from `h [R, H]` under the role `role_of[r]` of every row:
    /// every head's logits `[R·R_max, A]`, then row `r·R_max + ρ_r` of each (`pick [R]` is
    /// scratch space for those indices).
    ///
    /// # Shapes
    /// `h [R, H]`, `role_of [R]` → `[R, A]`.
    pub fn action_logits(
        &self,
        tape: &mut Tape<'_>,
        h: Var,
        role_of: &[u32],
        roles: &RoleSet,
        pick: &mut Vec<u32>,
    ) -> Var {
        let (rows, m, d) = (role_of.len(), self.max_roles, self.dim);
        pick.clear();
        pick.extend(role_of.iter().enumerate().map(|(r, &k)| (r * m) as u32 + k));
        let heads = self.role_heads.forward(tape, h);
        let heads = tape.reshape(heads, [rows * m, d]);
        let z = tape.constant_slice([self.n_actions, d], &roles.action_latent);
        let all = tape.linear(heads, z, None);
        tape.index_select(all, pick)
    }

    /// (O6)–(O9): the action-representation loss (a scalar var) of the transitions `tr`.
    ///
    /// # Shapes
    /// `tr`: `M` transitions (`inputs [M, input_dim]`, `actions [M]`, `next_obs [M, O]`,
    /// `rewards [M]`) → `[]`.
    pub fn encoder_loss(&self, tape: &mut Tape<'_>, tr: &Transitions, reward_coef: f32) -> Var {
        let (m, a, o) = (tr.actions.len(), self.n_actions, self.obs_dim);
        let eye: Vec<f32> = (0..a * a).map(|k| f32::from(u8::from(k / a == k % a))).collect();
        let eye = tape.constant_slice([a, a], &eye);
        let table = self.encoder.action.forward(tape, eye);
        let z = tape.index_select(table, &tr.actions);
        let x = tape.constant_slice([m, tr.input_dim()], &tr.inputs);
        let s = self.encoder.obs.forward(tape, x);
        let code = tape.concat(&[s, z], 1);
        let next = self.encoder.obs_decoder.forward(tape, code);
        let target = tape.constant_slice([m, o], &tr.next_obs);
        let diff = tape.sub(next, target);
        let sq = tape.square(diff);
        let sq = tape.sum_axis(sq, 1, false);
        let sq = tape.add_scalar(sq, NORM_EPS);
        let norm = tape.sqrt(sq);
        let obs_loss = tape.mean(norm);
        let r = self.encoder.reward_decoder.forward(tape, code);
        let r = tape.reshape(r, [m]);
        let target = tape.constant_slice([m], &tr.rewards);
        let r_loss = tape.mse(r, target);
        let r_loss = tape.scale(r_loss, reward_coef);
        tape.add(obs_loss, r_loss)
    }

    /// The action representations `z_a [A, D]` of (O6) as plain values.
    pub fn action_representations(&self, store: &ParamStore) -> Vec<f32> {
        let a = self.n_actions;
        let mut tape = Tape::inference(store);
        let eye: Vec<f32> = (0..a * a).map(|k| f32::from(u8::from(k / a == k % a))).collect();
        let eye = tape.constant_slice([a, a], &eye);
        let z = self.encoder.action.forward(&mut tape, eye);
        tape.data(z).to_vec()
    }
}

/// The joint log-probability and entropy of (O5): `logp = a.logp + k·ρ.logp`,
/// `entropy = a.entropy + k·ρ.entropy` with the decision flags `k [R]`.
///
/// # Shapes
/// `action.logp`, `action.entropy`, `role.logp`, `role.entropy`, `k`: `[R]` → `([R], [R])`.
pub fn joint(
    tape: &mut Tape<'_>,
    action: &Categorical,
    role: &Categorical,
    k: &[f32],
) -> (Var, Var) {
    let k = tape.constant_slice([k.len()], k);
    let rl = tape.mul(role.logp, k);
    let re = tape.mul(role.entropy, k);
    (tape.add(action.logp, rl), tape.add(action.entropy, re))
}

/// The episode step of every row of `L` steps of `G` teams of `N` agents from the stored
/// tags `tags [G·N]` (one more than the step of the previous action, 0 for none) and the
/// continuation masks `masks [L, G]`, and the decision flags of (O3) (`1` where the step is a
/// multiple of `c`).
///
/// # Shapes
/// → `steps [L·G·N]`, `flags [L·G·N]`.
pub fn episode_steps(
    tags: &[f32],
    masks: &[f32],
    (l, g, n): (usize, usize, usize),
    c: usize,
    steps: &mut Vec<u32>,
    flags: &mut Vec<f32>,
) {
    steps.clear();
    flags.clear();
    for li in 0..l {
        for gi in 0..g {
            let cont = masks[li * g + gi] > 0.5;
            for i in 0..n {
                let r = gi * n + i;
                let t = match (cont, li) {
                    (false, _) => 0,
                    (true, 0) => tags[r].max(0.0) as u32,
                    (true, _) => steps[((li - 1) * g + gi) * n + i] + 1,
                };
                steps.push(t);
                flags.push(f32::from(u8::from(t % c as u32 == 0)));
            }
        }
    }
}

/// The availability of (O4): `avail [R·A]` restricted to the space of each row's role, or
/// `avail` itself where the role leaves nothing.
pub fn role_avail(avail: &[f32], role_of: &[u32], roles: &RoleSet, out: &mut Vec<f32>) {
    let a = avail.len() / role_of.len().max(1);
    out.clear();
    out.extend_from_slice(avail);
    for (r, &k) in role_of.iter().enumerate() {
        let space = &roles.spaces[k as usize];
        let row = &mut out[r * a..(r + 1) * a];
        let any = row.iter().zip(space).any(|(&v, &s)| v > 0.5 && s);
        if any {
            for (v, &s) in row.iter_mut().zip(space) {
                if !s {
                    *v = 0.0;
                }
            }
        }
    }
}

/// The transitions of a chunk batch that (O9) learns from: step `l` of a living agent whose
/// step `l + 1` is real and of the same episode.
#[derive(Debug, Default)]
pub struct Transitions {
    /// `[M, O + A(N − 1)]`: the observation and the one-hot actions of the teammates.
    pub inputs: Vec<f32>,
    /// `[M]`: the agent's action.
    pub actions: Vec<u32>,
    /// `[M, O]`: its next observation.
    pub next_obs: Vec<f32>,
    /// `[M]`: the team reward of the step.
    pub rewards: Vec<f32>,
    width: usize,
}

impl Transitions {
    /// Collect from chunks of `L` steps, `C` chunks, `N` agents, observations of `o`
    /// values and `a` actions.
    #[allow(clippy::too_many_arguments)]
    pub fn collect(
        obs: &[f32],
        actions: &[u32],
        rewards: &[f32],
        masks: &[f32],
        valid: &[f32],
        active: &[f32],
        (l, c, n): (usize, usize, usize),
        (o, a): (usize, usize),
    ) -> Self {
        let width = o + a * (n - 1);
        let mut t = Self { width, ..Self::default() };
        for li in 0..l.saturating_sub(1) {
            for ci in 0..c {
                let (now, next) = (li * c + ci, (li + 1) * c + ci);
                if valid[next] < 0.5 || masks[next] < 0.5 {
                    continue;
                }
                for i in (0..n).filter(|&i| active[now * n + i] > 0.0) {
                    let row = now * n + i;
                    t.inputs.extend_from_slice(&obs[row * o..(row + 1) * o]);
                    for j in (0..n).filter(|&j| j != i) {
                        let start = t.inputs.len();
                        t.inputs.resize(start + a, 0.0);
                        t.inputs[start + actions[now * n + j] as usize] = 1.0;
                    }
                    t.actions.push(actions[row]);
                    let nrow = next * n + i;
                    t.next_obs.extend_from_slice(&obs[nrow * o..(nrow + 1) * o]);
                    t.rewards.push(rewards[now]);
                }
            }
        }
        t
    }

    /// Width of a row of `inputs`.
    pub fn input_dim(&self) -> usize {
        self.width
    }

    /// Number of transitions `M`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}
