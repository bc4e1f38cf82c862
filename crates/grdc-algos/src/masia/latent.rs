//! MASIA's representation learning: the decoder, the transition model and the
//! self-supervised heads (`src/modules/latent_models/mlp.py`, the learner's losses; spec
//! `baselines.md` §3.2), registered under `actor.masia.*`, for `T = L·C` team-steps of a
//! chunk batch (rows `l·C + c`).
//!
//! ```text
//! (M8)  L_rec  = Σ_t v_t ‖W_d z_t + b_d − s_t‖² / (S Σ_t v_t)
//! (M9)  ẑ_t^0 = z_t,   ẑ_t^k = ẑ_t^{k−1} + F([φ(ẑ_t^{k−1}) ‖ ψ(a_{t+k−1})]),   k = 1..K
//! (M10) L_spr  = Σ_k Σ_t w_t^k ‖P(ρ(ẑ_t^k)) − ρ'(z'_{t+k})‖² / (d_spr Σ_t v_t)
//! (M11) L_rew  = Σ_k Σ_t w_t^k (R(ẑ_t^k) − r_{t+k})² / Σ_t v_t
//! (M12) L_aux  = λ_repr (L_rec + λ_spr L_spr + λ_rew L_rew)
//! ```
//! `v_t` marks real steps; `w_t^k = v_t v_{t+k} Π_{j=1..k} m_{t+j}` keeps the pairs whose
//! step `t + k` lies in the same chunk and episode (`m` the episode-continuation masks).
//! `ψ(a) = MLP([W_a onehot(a_1) ‖ … ‖ W_a onehot(a_N)])` embeds the joint action, `φ` the
//! latent and `F` fuses both (the original's `use_residual`); `ρ` is the projection, `P` the
//! predictor, `R` the reward head, each `Linear → ReLU → Linear`. `z'` and `ρ'` are the
//! momentum copies (`momentum_tau = 1`: a hard copy), here the actor's parameters of the
//! previous update (docs/algorithms/masia.md); their values enter as constants. `r_t` is
//! the team reward received after the actions of step `t`, unscaled.

use grdc_nn::{Activation, Linear, ParamStore, Shape, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::MasiaConfig;

/// `Linear → ReLU → Linear`.
#[derive(Debug, Clone)]
pub struct Mlp2 {
    /// The hidden layer.
    pub fc1: Linear,
    /// The output layer.
    pub fc2: Linear,
}

impl Mlp2 {
    fn new(store: &mut ParamStore, name: &str, dims: [usize; 3], rng: &mut ChaCha8Rng) -> Self {
        let relu = std::f32::consts::SQRT_2;
        Self {
            fc1: Linear::new(store, &format!("{name}.fc1"), dims[0], dims[1], relu, rng),
            fc2: Linear::new(store, &format!("{name}.fc2"), dims[1], dims[2], 1.0, rng),
        }
    }

    /// # Shapes
    /// `x [*, in]` → `[*, out]`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        let h = self.fc1.forward_act(tape, x, Activation::Relu);
        self.fc2.forward(tape, h)
    }
}

/// The decoder, the transition model and the heads of (M8)–(M11).
#[derive(Debug, Clone)]
pub struct LatentModel {
    /// `W_d, b_d` of (M8).
    pub decoder: Linear,
    /// `ρ`.
    pub projection: Mlp2,
    /// `P`.
    pub predictor: Mlp2,
    /// `W_a`.
    pub action_embed: Linear,
    /// The MLP of `ψ`.
    pub joint_action: Mlp2,
    /// `φ`.
    pub latent: Mlp2,
    /// `F`.
    pub fusion: Mlp2,
    /// `R`.
    pub reward: Mlp2,
    n_agents: usize,
    n_actions: usize,
    cfg: MasiaConfig,
}

/// The chunk data the losses read (`T = L·C` team-steps).
///
/// # Shapes
/// `state [T, S]`, `valid [T]`, `masks [T]`, `rewards [T]`, `actions [T·N]`,
/// `target [T, d_spr]` (`ρ'(z')`, plain values).
#[derive(Debug, Clone, Copy)]
pub struct LossInput<'a> {
    /// Chunk length `L`.
    pub len: usize,
    /// Chunks `C`.
    pub chunks: usize,
    /// Global states.
    pub state: &'a [f32],
    /// Real-step masks.
    pub valid: &'a [f32],
    /// Episode-continuation masks.
    pub masks: &'a [f32],
    /// Team rewards.
    pub rewards: &'a [f32],
    /// Actions taken.
    pub actions: &'a [u32],
    /// The momentum projections of every step.
    pub target: &'a [f32],
}

/// The three terms of (M12) and the weighted total (a scalar var).
#[derive(Debug, Clone, Copy)]
pub struct ReprLoss {
    /// `L_aux` of (M12).
    pub total: Var,
    /// `L_rec`.
    pub reconstruction: f32,
    /// `L_spr` (0 without the transition model).
    pub latent_prediction: f32,
    /// `L_rew` (0 without the transition model).
    pub reward_prediction: f32,
}

impl LatentModel {
    /// Register the latent model for teams of `n_agents`, state size `state_dim`.
    pub fn new(
        store: &mut ParamStore,
        n_agents: usize,
        n_actions: usize,
        state_dim: usize,
        cfg: &MasiaConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let nd = n_agents * cfg.latent_dim;
        let (mh, spr) = (cfg.model_hidden, cfg.spr_dim);
        let name = |what: &str| format!("actor.masia.{what}");
        Self {
            decoder: Linear::new(store, &name("decoder"), nd, state_dim, 1.0, rng),
            projection: Mlp2::new(store, &name("projection"), [nd, mh, spr], rng),
            predictor: Mlp2::new(store, &name("predictor"), [spr, mh, spr], rng),
            action_embed: Linear::new(
                store,
                &name("action_embed"),
                n_actions,
                cfg.action_embed,
                1.0,
                rng,
            ),
            joint_action: Mlp2::new(
                store,
                &name("joint_action"),
                [n_agents * cfg.action_embed, mh, mh],
                rng,
            ),
            latent: Mlp2::new(store, &name("latent"), [nd, mh, mh], rng),
            fusion: Mlp2::new(store, &name("fusion"), [2 * mh, mh, nd], rng),
            reward: Mlp2::new(store, &name("reward"), [nd, mh, 1], rng),
            n_agents,
            n_actions,
            cfg: cfg.clone(),
        }
    }

    /// `ρ(z)`, the projection the momentum copy provides as targets.
    ///
    /// # Shapes
    /// `z [T, N·D]` → `[T, d_spr]`.
    pub fn project(&self, tape: &mut Tape<'_>, z: Var) -> Var {
        self.projection.forward(tape, z)
    }

    /// (M8)–(M12) for the team latents `z [T, N·D]` of a chunk batch.
    pub fn loss(&self, tape: &mut Tape<'_>, z: Var, d: &LossInput<'_>) -> ReprLoss {
        let (l, c) = (d.len, d.chunks);
        let t = l * c;
        let denom = d.valid.iter().map(|&v| f64::from(v)).sum::<f64>().max(1.0) as f32;
        // (M8)
        let dec = self.decoder.forward(tape, z);
        let shape = tape.shape(dec);
        let s = tape.constant_slice(shape, d.state);
        let state_dim = d.state.len() / t.max(1);
        let rec = weighted_sq(tape, dec, s, d.valid, 1.0 / (state_dim as f32 * denom));
        let reconstruction = tape.item(rec);
        let mut repr = rec;
        let (mut latent_prediction, mut reward_prediction) = (0.0, 0.0);
        if self.cfg.latent_model() {
            let (spr, rew) = self.predictions(tape, z, d, denom);
            latent_prediction = tape.item(spr);
            reward_prediction = tape.item(rew);
            let spr = tape.scale(spr, self.cfg.spr_coef);
            let rew = tape.scale(rew, self.cfg.rew_coef);
            repr = tape.add(repr, spr);
            repr = tape.add(repr, rew);
        }
        // (M12)
        let total = tape.scale(repr, self.cfg.repr_coef);
        ReprLoss { total, reconstruction, latent_prediction, reward_prediction }
    }

    /// (M9)–(M11): `(L_spr, L_rew)`.
    fn predictions(
        &self,
        tape: &mut Tape<'_>,
        z: Var,
        d: &LossInput<'_>,
        denom: f32,
    ) -> (Var, Var) {
        let (l, c) = (d.len, d.chunks);
        let t = l * c;
        let spr_dim = self.cfg.spr_dim;
        let joint = self.joint_actions(tape, d.actions, t);
        let mut zk = z;
        let (mut spr, mut rew) = (None::<Var>, None::<Var>);
        let mut weight = d.valid.to_vec();
        let mut rows = vec![0u32; t];
        let mut target = vec![0.0f32; t * spr_dim];
        let mut reward = vec![0.0f32; t];
        for k in 0..=self.cfg.pred_len {
            if k > 0 {
                // (M9) with the joint action of step t + k − 1.
                for (lc, r) in rows.iter_mut().enumerate() {
                    let (li, ci) = (lc / c, lc % c);
                    *r = ((li + k - 1).min(l - 1) * c + ci) as u32;
                }
                let act = tape.index_select(joint, &rows);
                let phi = self.latent.forward(tape, zk);
                let x = tape.concat(&[phi, act], 1);
                let dz = self.fusion.forward(tape, x);
                zk = tape.add(zk, dz);
                shift_weights(&mut weight, d, k);
            }
            if weight.iter().all(|&w| w == 0.0) {
                break;
            }
            for (lc, w) in weight.iter().enumerate() {
                let at = if *w > 0.0 { lc + k * c } else { lc };
                target[lc * spr_dim..(lc + 1) * spr_dim]
                    .copy_from_slice(&d.target[at * spr_dim..(at + 1) * spr_dim]);
                reward[lc] = d.rewards[at];
            }
            // (M10)
            let p = self.projection.forward(tape, zk);
            let p = self.predictor.forward(tape, p);
            let y = tape.constant_slice([t, spr_dim], &target);
            let term = weighted_sq(tape, p, y, &weight, 1.0 / (spr_dim as f32 * denom));
            spr = Some(spr.map_or(term, |s| tape.add(s, term)));
            // (M11)
            let r = self.reward.forward(tape, zk);
            let y = tape.constant_slice([t, 1], &reward);
            let term = weighted_sq(tape, r, y, &weight, 1.0 / denom);
            rew = Some(rew.map_or(term, |s| tape.add(s, term)));
        }
        let spr = spr.unwrap_or_else(|| tape.constant_slice(Shape::scalar(), &[0.0]));
        let rew = rew.unwrap_or_else(|| tape.constant_slice(Shape::scalar(), &[0.0]));
        (spr, rew)
    }

    /// `ψ(a)` of every team-step: `[T, model_hidden]`.
    fn joint_actions(&self, tape: &mut Tape<'_>, actions: &[u32], t: usize) -> Var {
        let (n, a) = (self.n_agents, self.n_actions);
        let mut onehot = vec![0.0f32; t * n * a];
        for (r, &act) in actions.iter().enumerate() {
            onehot[r * a + act as usize] = 1.0;
        }
        let x = tape.constant_slice([t * n, a], &onehot);
        let e = self.action_embed.forward(tape, x);
        let e = tape.reshape(e, [t, n * self.cfg.action_embed]);
        self.joint_action.forward(tape, e)
    }
}

/// `w_t^k` from `w_t^{k−1}`: zero where `t + k` leaves the chunk, is padding or starts an
/// episode.
pub(crate) fn shift_weights(weight: &mut [f32], d: &LossInput<'_>, k: usize) {
    let (l, c) = (d.len, d.chunks);
    for (lc, w) in weight.iter_mut().enumerate() {
        let li = lc / c;
        if li + k >= l {
            *w = 0.0;
            continue;
        }
        let at = lc + k * c;
        *w *= d.valid[at] * d.masks[at];
    }
}

/// `scale · Σ_t w_t ‖a_t − b_t‖²` over the rows of `a`, `b` (`[T, F]`).
fn weighted_sq(tape: &mut Tape<'_>, a: Var, b: Var, w: &[f32], scale: f32) -> Var {
    let diff = tape.sub(a, b);
    let sq = tape.square(diff);
    let w = tape.constant_slice([w.len(), 1], w);
    let sq = tape.mul(sq, w);
    tape.sum_scaled(sq, scale)
}
