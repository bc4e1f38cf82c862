//! ROMA's actor on the MAPPO chassis, for all agents of `T = L·G` teams (rows
//! `r = (l·G + g)·N + i`; spec `baselines.md` §4.6, the original's
//! `latent_ce_dis_rnn_agent.py`), and its two role losses.
//!
//! ```text
//! (M1) h_i = LN(GRU(MLP(LN(x_i)), h_i^{t−1}))                       MAPPO's recurrent body
//! (M2) [μ_i ‖ λ_i] = E(x_i),  σ_i² = max(exp λ_i, σ²_min)           role encoder p(ρ_i | o_i)
//! (M3) ρ_i = μ_i + σ_i ⊙ ε_i,  ε_i ~ N(0, I)                        (greedy: ρ_i = μ_i)
//! (M4) φ_i = LReLU(LN(W_φ ρ_i + b_φ)),  W(ρ_i) = [W_w φ_i + b_w]_{H×A},  b(ρ_i) = W_b φ_i + b_b
//! (M5) logits_i = h_iᵀ W(ρ_i) + b(ρ_i)
//! (M6) [μ^q_i ‖ λ^q_i] = Q([sg(h̄_i) ‖ x_i]),  σ^q_i² = max(exp λ^q_i, σ²_min)   posterior q(ρ_i | τ_i)
//! (M7) L_CE = mean_l softplus( min( Σ_{i ∈ l} c_H H[p_i] + c_KL KL(p_i ‖ q_i),  1/c_KL ) / n_l )
//! (M8) mi_ij = Σ_d (13.9 + max(ln p_i(ρ_j,d), −13.9)) / D,   d_ij = |D_ψ([ρ_i ‖ ρ_j])|
//!      L_dis = mean_l  c_dis · Σ_{i ∈ l} Σ_{k=1..N} (d_{i,j_k} − min(mi_{i,j_k}/100 + d_{i,j_k}, 0.18)) / (n_l N)
//! ```
//! `E`, `Q` and `D_ψ` are `Linear → LN → LReLU → Linear` with `role_hidden` units (the
//! original's BatchNorm replaced by a LayerNorm); LReLU has slope 0.01. `h̄_i` is the GRU state
//! the step starts from (the original's `h_in`, detached), `l` runs over the steps of a
//! minibatch and `n_l` counts its active agents, and `j_k = (i − k) mod N` are the
//! original's cyclic shifts — `k = N` pairs an agent with itself, as there.

use grdc_nn::{LayerNorm, Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::RomaConfig;
use crate::comm::model::CommInput;
use crate::keyed::{KeyedActor, KeyedNoise};
use crate::mappo::{ModelConfig, RecurrentBody};
use crate::options::OptionError;
use crate::policy::{ChunkBatch, weighted_mean};

/// The clamp of the original's log-densities in (M8).
const LOG_P_FLOOR: f32 = 13.9;
/// The cap of each pair's specialisation term in (M8).
const PAIR_CAP: f32 = 0.18;
/// LReLU's slope (PyTorch's `LeakyReLU` default).
const LEAKY_SLOPE: f32 = 0.01;

/// `Linear → LN → LReLU → Linear`: the role encoder, the inference net and the
/// dissimilarity net.
#[derive(Debug, Clone)]
pub struct RoleNet {
    /// First layer.
    pub fc: Linear,
    /// Its LayerNorm.
    pub ln: LayerNorm,
    /// Output layer.
    pub out: Linear,
}

impl RoleNet {
    fn new(
        store: &mut ParamStore,
        name: &str,
        input: usize,
        hidden: usize,
        output: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        Self {
            fc: Linear::new(store, &format!("{name}.fc"), input, hidden, 2f32.sqrt(), rng),
            ln: LayerNorm::new(store, &format!("{name}.ln"), hidden),
            out: Linear::new(store, &format!("{name}.out"), hidden, output, 1.0, rng),
        }
    }

    /// # Shapes
    /// `x [R, input]` → `[R, output]`.
    pub fn forward(&self, tape: &mut Tape<'_>, x: Var) -> Var {
        let z = self.fc.forward(tape, x);
        let z = self.ln.forward(tape, z);
        let z = leaky_relu(tape, z);
        self.out.forward(tape, z)
    }
}

/// `max(x, 0.01 x)`.
fn leaky_relu(tape: &mut Tape<'_>, x: Var) -> Var {
    let small = tape.scale(x, LEAKY_SLOPE);
    tape.maximum(x, small)
}

/// The diagnostics of an update.
const METRICS: [&str; 4] = ["roma/ce_loss", "roma/dis_loss", "roma/role_std", "roma/dissimilarity"];

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct RomaActor {
    /// The trajectory encoder, (M1).
    pub body: RecurrentBody,
    /// The role encoder `E`, (M2).
    pub encoder: RoleNet,
    /// The trajectory posterior `Q`, (M6).
    pub inference: RoleNet,
    /// `W_φ, b_φ` and the LayerNorm of (M4).
    pub embed: (Linear, LayerNorm),
    /// `W_w, b_w` of (M4): the role's policy weights.
    pub hyper_w: Linear,
    /// `W_b, b_b` of (M4): the role's policy bias.
    pub hyper_b: Linear,
    /// The dissimilarity net `D_ψ`, (M8).
    pub dis: RoleNet,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    /// Agents per team `N`.
    pub n: usize,
    /// Actions `A`.
    pub n_actions: usize,
    cfg: RomaConfig,
}

/// Buffers of the update's forward.
#[derive(Debug, Default)]
pub struct RomaBuffers {
    /// `[R, H]`: the GRU state each step starts from.
    h_start: Vec<f32>,
    /// `[N·R]`: the receiver and partner rows of every shift `k`.
    own: Vec<u32>,
    partner: Vec<u32>,
}

/// Values of one forward (vars on the caller's tape; `R = T·N`).
#[derive(Debug, Clone, Copy)]
pub struct RomaOutput {
    /// `h [R, H]`, (M1).
    pub h: Var,
    /// Raw GRU states `[L, G·N, H]` (the recurrent state to store).
    pub hs: Var,
    /// `μ [R, D]` of (M2).
    pub mean: Var,
    /// `σ² [R, D]` of (M2).
    pub var: Var,
    /// The roles `ρ [R, D]` of (M3).
    pub role: Var,
    /// Action logits `[R, A]`, (M5).
    pub logits: Var,
}

/// ROMA's losses on one minibatch, (M7)–(M8), and their diagnostics.
#[derive(Debug, Clone, Copy)]
pub struct RomaLosses {
    /// `L_CE + L_dis` (weighted), a scalar.
    pub total: Var,
    /// The value of `L_CE`.
    pub ce: f32,
    /// The value of `L_dis` (0 when `c_dis = 0`).
    pub dis: f32,
    /// The mean dissimilarity `d_ij` over the active rows' pairs (0 when `c_dis = 0`).
    pub dissimilarity: f32,
}

impl KeyedActor for RomaActor {
    type Config = RomaConfig;
    type Output = RomaOutput;
    type Buffers = RomaBuffers;
    const NAME: &'static str = "roma";
    const NOISE_DOMAIN: u64 = 0x524f_4d41;
    const NOISE: KeyedNoise = KeyedNoise::Normal;

    fn validate(cfg: &RomaConfig) -> Result<(), OptionError> {
        cfg.validate()
    }

    /// Register the actor under `actor.*` in `store` for teams of `n` agents.
    fn new(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &RomaConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let (h, d, u) = (model.hidden, cfg.latent_dim, cfg.role_hidden);
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let encoder = RoleNet::new(store, "actor.roma.encoder", input, u, 2 * d, rng);
        let inference = RoleNet::new(store, "actor.roma.inference", h + input, u, 2 * d, rng);
        let embed = (
            Linear::new(store, "actor.roma.embed", d, u, 2f32.sqrt(), rng),
            LayerNorm::new(store, "actor.roma.embed_ln", u),
        );
        // MAPPO's small gain on the policy's last layer: the first logits are near zero.
        let gain = model.policy_gain;
        let hyper_w = Linear::new(store, "actor.roma.hyper_w", u, h * n_actions, gain, rng);
        let hyper_b = Linear::new(store, "actor.roma.hyper_b", u, n_actions, gain, rng);
        let dis = RoleNet::new(store, "actor.roma.dissimilarity", 2 * d, u, 1, rng);
        Self {
            body,
            encoder,
            inference,
            embed,
            hyper_w,
            hyper_b,
            dis,
            hidden: h,
            input,
            n,
            n_actions,
            cfg: cfg.clone(),
        }
    }

    /// Values of keyed noise per observation row that a forward reads: `D` (the role's `ε`).
    fn noise_per_row(&self) -> usize {
        self.cfg.latent_dim
    }

    /// The forward, (M1)–(M5). `noise [R, D]` is the roles' `ε`; `None` (greedy acting)
    /// takes `ρ = μ`.
    ///
    /// # Shapes
    /// See [`CommInput`] (`visible` and `alive` are not read) and [`RomaOutput`];
    /// `R = L·G·N`.
    fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        _bufs: &mut RomaBuffers,
    ) -> RomaOutput {
        let (l, g, n, hid) = (inp.steps, inp.groups, inp.n, self.hidden);
        assert_eq!(n, self.n, "RomaActor: built for {} agents, input has {n}", self.n);
        let (rows, d, a) = (l * g * n, self.cfg.latent_dim, self.n_actions);
        // (M1)
        let (h, hs) =
            self.body.forward_teams(tape, (l, g, n), self.input, inp.x, inp.h0, inp.masks);
        // (M2)–(M3)
        let x = tape.constant_slice([rows, self.input], inp.x);
        let y = self.encoder.forward(tape, x);
        let (mean, var) = self.gaussian(tape, y);
        let role = match noise {
            Some(z) => {
                assert_eq!(z.len(), rows * d, "RomaActor: noise size");
                let eps = tape.constant_slice([rows, d], z);
                let std = tape.sqrt(var);
                let shift = tape.mul(std, eps);
                tape.add(mean, shift)
            }
            None => mean,
        };
        // (M4)
        let (embed, embed_ln) = &self.embed;
        let phi = embed.forward(tape, role);
        let phi = embed_ln.forward(tape, phi);
        let phi = leaky_relu(tape, phi);
        let w = self.hyper_w.forward(tape, phi);
        let w = tape.reshape(w, [rows, hid, a]);
        let b = self.hyper_b.forward(tape, phi);
        // (M5)
        let h3 = tape.reshape(h, [rows, 1, hid]);
        let logits = tape.bmm(h3, w);
        let logits = tape.reshape(logits, [rows, a]);
        let logits = tape.add(logits, b);
        RomaOutput { h, hs, mean, var, role, logits }
    }

    fn step_outputs(out: &RomaOutput) -> (Var, Var) {
        (out.hs, out.logits)
    }

    fn metric_keys(&self) -> Vec<String> {
        METRICS.iter().map(|m| m.to_string()).collect()
    }

    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &RomaOutput,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>) {
        let mut bufs = RomaBuffers::default();
        let losses = self.losses(tape, out, inp, &batch.active, &mut bufs);
        // The mean role standard deviation over the active rows.
        let d = self.noise_per_row();
        let std: Vec<f32> = tape
            .data(out.var)
            .chunks(d)
            .map(|v| v.iter().map(|x| x.sqrt()).sum::<f32>() / d as f32)
            .collect();
        let role_std = weighted_mean(&std, &batch.active);
        let values = [losses.ce, losses.dis, role_std, losses.dissimilarity];
        (Some(losses.total), METRICS.into_iter().zip(values).collect())
    }
}

impl RomaActor {
    /// `(μ, σ²)` of a Gaussian head's output `[R, 2D]`, (M2) and (M6).
    fn gaussian(&self, tape: &mut Tape<'_>, y: Var) -> (Var, Var) {
        let d = self.cfg.latent_dim;
        let mean = tape.narrow(y, 1, 0, d);
        let log_var = tape.narrow(y, 1, d, d);
        let var = tape.exp(log_var);
        let floor = tape.constant_slice([1], &[self.cfg.var_floor]);
        (mean, tape.maximum(var, floor))
    }

    /// The role losses (M6)–(M8) of a forward `out` of `inp`, the rows weighted by
    /// `active [R]` (rows of no weight count nowhere, steps without any are skipped).
    ///
    /// # Shapes
    /// See [`CommInput`] and [`RomaOutput`].
    pub fn losses(
        &self,
        tape: &mut Tape<'_>,
        out: &RomaOutput,
        inp: &CommInput<'_>,
        active: &[f32],
        bufs: &mut RomaBuffers,
    ) -> RomaLosses {
        let (l, n) = (inp.steps, inp.n);
        let rows = l * inp.groups * n;
        assert_eq!(active.len(), rows, "RomaActor: active has {} values for {rows}", active.len());
        let slice = rows / l.max(1);
        // Active rows per step and each step's share of the mean over the steps.
        let counts: Vec<f32> = active.chunks(slice).map(|c| c.iter().sum()).collect();
        let steps_on = counts.iter().filter(|&&c| c > 0.0).count().max(1) as f32;
        let per_step: Vec<f32> =
            counts.iter().map(|&c| if c > 0.0 { 1.0 / (c * steps_on) } else { 0.0 }).collect();
        let (ce, ce_value) = self.identifiability(tape, out, inp, active, &counts, &per_step, bufs);
        let mut total = ce;
        let (mut dis_value, mut dissimilarity) = (0.0, 0.0);
        if self.cfg.dis_coef > 0.0 {
            let (dis, mean_d) = self.specialisation(tape, out, inp, active, &per_step, bufs);
            dis_value = tape.item(dis);
            dissimilarity = mean_d;
            total = tape.add(total, dis);
        }
        RomaLosses { total, ce: ce_value, dis: dis_value, dissimilarity }
    }

    /// (M6)–(M7): `L_CE` and its value.
    #[allow(clippy::too_many_arguments)]
    fn identifiability(
        &self,
        tape: &mut Tape<'_>,
        out: &RomaOutput,
        inp: &CommInput<'_>,
        active: &[f32],
        counts: &[f32],
        per_step: &[f32],
        bufs: &mut RomaBuffers,
    ) -> (Var, f32) {
        let (l, rows) = (inp.steps, active.len());
        let c = &self.cfg;
        // (M6) on the detached GRU state each step starts from.
        start_states(tape.data(out.hs), inp, self.hidden, &mut bufs.h_start);
        let h_start = tape.constant_slice([rows, self.hidden], &bufs.h_start);
        let x = tape.constant_slice([rows, self.input], inp.x);
        let qin = tape.concat(&[h_start, x], 1);
        let y = self.inference.forward(tape, qin);
        let (mean_q, var_q) = self.gaussian(tape, y);
        // c_H H[p] + c_KL KL(p ‖ q) per row: Σ_d of
        // c_H (½ ln σ² + ½ ln 2πe) + c_KL (½ ln σ_q² − ½ ln σ² + (σ² + (μ − μ_q)²) / 2σ_q² − ½).
        let log_var = tape.log(out.var);
        let log_var_q = tape.log(var_q);
        let diff = tape.sub(out.mean, mean_q);
        let diff2 = tape.square(diff);
        let spread = tape.add(out.var, diff2);
        let twice_q = tape.scale(var_q, 2.0);
        let ratio = tape.div(spread, twice_q);
        let log_ratio = tape.sub(log_var_q, log_var);
        let log_ratio = tape.scale(log_ratio, 0.5);
        let kl = tape.add(log_ratio, ratio);
        let kl = tape.add_scalar(kl, -0.5);
        let kl = tape.scale(kl, c.kl_coef);
        let half_log_2pie = 0.5 * (2.0 * std::f32::consts::PI * std::f32::consts::E).ln();
        let ent = tape.scale(log_var, 0.5);
        let ent = tape.add_scalar(ent, half_log_2pie);
        let ent = tape.scale(ent, c.entropy_coef);
        let per_dim = tape.add(ent, kl);
        let per_row = tape.sum_axis(per_dim, 1, false);
        // (M7): per step, the capped sum over its active rows over their count, softplus.
        let w = tape.constant_slice([rows], active);
        let weighted = tape.mul(per_row, w);
        let by_step = tape.reshape(weighted, [l, rows / l]);
        let sums = tape.sum_axis(by_step, 1, false);
        let cap = tape.constant_slice([1], &[1.0 / c.kl_coef]);
        let capped = tape.minimum(sums, cap);
        let inv: Vec<f32> = counts.iter().map(|&n| if n > 0.0 { 1.0 / n } else { 0.0 }).collect();
        let inv = tape.constant_slice([l], &inv);
        let mean = tape.mul(capped, inv);
        let soft = tape.softplus(mean);
        // Each counted step weighs 1/steps_on: per_step × count.
        let share: Vec<f32> = per_step.iter().zip(counts).map(|(p, n)| p * n).collect();
        let share = tape.constant_slice([l], &share);
        let ce = tape.mul(soft, share);
        let ce = tape.sum(ce);
        let value = tape.item(ce);
        (ce, value)
    }

    /// (M8): `L_dis` and the mean dissimilarity.
    fn specialisation(
        &self,
        tape: &mut Tape<'_>,
        out: &RomaOutput,
        inp: &CommInput<'_>,
        active: &[f32],
        per_step: &[f32],
        bufs: &mut RomaBuffers,
    ) -> (Var, f32) {
        let (n, rows, d) = (inp.n, active.len(), self.cfg.latent_dim);
        let slice = rows / inp.steps.max(1);
        shift_pairs(rows, n, &mut bufs.own, &mut bufs.partner);
        let own = |tape: &mut Tape<'_>, v: Var| tape.index_select(v, &bufs.own);
        let (mean_i, var_i, role_i) =
            (own(tape, out.mean), own(tape, out.var), own(tape, out.role));
        let role_j = tape.index_select(out.role, &bufs.partner);
        // ln p_i(ρ_j) per dimension: −(ρ_j − μ_i)² / 2σ_i² − ½ ln σ_i² − ½ ln 2π.
        let dev = tape.sub(role_j, mean_i);
        let dev2 = tape.square(dev);
        let twice = tape.scale(var_i, 2.0);
        let quad = tape.div(dev2, twice);
        let log_var = tape.log(var_i);
        let half_log = tape.scale(log_var, 0.5);
        let lp = tape.add(quad, half_log);
        let lp = tape.neg(lp);
        let lp = tape.add_scalar(lp, -0.5 * (2.0 * std::f32::consts::PI).ln());
        let floor = tape.constant_slice([1], &[-LOG_P_FLOOR]);
        let lp = tape.maximum(lp, floor);
        let lp = tape.add_scalar(lp, LOG_P_FLOOR);
        let mi = tape.sum_axis(lp, 1, false);
        let mi = tape.scale(mi, 1.0 / d as f32);
        // d_ij = |D_ψ([ρ_i ‖ ρ_j])|.
        let pair = tape.concat(&[role_i, role_j], 1);
        let dij = self.dis.forward(tape, pair);
        let dij = tape.abs(dij);
        let dij = tape.reshape(dij, [n * rows]);
        let term = tape.scale(mi, 0.01);
        let term = tape.add(term, dij);
        let cap = tape.constant_slice([1], &[PAIR_CAP]);
        let term = tape.minimum(term, cap);
        let u = tape.sub(dij, term);
        // Weights: active_r · c_dis / (n_l N) / steps_on for every shift.
        let scale = self.cfg.dis_coef / n as f32;
        let weights: Vec<f32> = (0..n * rows)
            .map(|kr| {
                let r = kr % rows;
                active[r] * per_step[r / slice] * scale
            })
            .collect();
        let wv = tape.constant_slice([n * rows], &weights);
        let loss = tape.mul(u, wv);
        let loss = tape.sum(loss);
        let (mut sum, mut total) = (0.0f64, 0.0f64);
        for (kr, &v) in tape.data(dij).iter().enumerate() {
            let a = f64::from(active[kr % rows]);
            sum += a * f64::from(v);
            total += a;
        }
        let mean_d = if total > 0.0 { (sum / total) as f32 } else { 0.0 };
        (loss, mean_d)
    }
}

/// The GRU state each row's step starts from (`h̄` of (M6)): the stored state at a chunk's
/// first step, else the state after the step before, zero where the step starts an episode.
///
/// # Shapes
/// `hs [L, G·N, H]` → `out [R, H]`.
pub(crate) fn start_states(hs: &[f32], inp: &CommInput<'_>, hid: usize, out: &mut Vec<f32>) {
    let (l, g, n) = (inp.steps, inp.groups, inp.n);
    let team = n * hid;
    out.clear();
    for li in 0..l {
        for gi in 0..g {
            let keep = inp.masks[li * g + gi];
            let src = if li == 0 {
                &inp.h0[gi * team..(gi + 1) * team]
            } else {
                &hs[((li - 1) * g + gi) * team..((li - 1) * g + gi + 1) * team]
            };
            out.extend(src.iter().map(|v| v * keep));
        }
    }
}

/// The rows of the original's cyclic shifts: for `k = 1..N` (major) and every row
/// `r = (team, i)`, `own = r` and `partner = (team, (i − k) mod N)`.
pub(crate) fn shift_pairs(rows: usize, n: usize, own: &mut Vec<u32>, partner: &mut Vec<u32>) {
    own.clear();
    partner.clear();
    for k in 1..=n {
        for r in 0..rows {
            let (team, i) = (r / n, r % n);
            own.push(r as u32);
            partner.push((team * n + (i + n - k % n) % n) as u32);
        }
    }
}
