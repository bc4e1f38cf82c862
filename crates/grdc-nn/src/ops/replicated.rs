//! The first layer of an agent-specific centralised critic without its replicated input.
//!
//! MAPPO's agent-specific critic (on-policy's `use_mustalive` / agent-id state) feeds row
//! `r = e·N + i` the env's state `s_e [S]`, zeroed when agent `i` is dead (`a_r = 0`),
//! followed by agent `i`'s one-hot id: `x_r = [a_r s_e; e_i]` of width `D = S (+ N)`. The
//! network starts with a LayerNorm over `x_r` and a linear layer,
//!
//! ```text
//! z_r = W (γ ⊙ x̂_r + β) + b,   x̂_r = (x_r − μ_r) ρ_r,   ρ_r = 1/√(σ²_r + ε)        (1)
//! ```
//!
//! Built literally, the `[E·N, D]` input repeats every state `N` times and the product costs
//! `E·N·D·H`. Because `x_r` has only two parts, (1) factors into one product per env:
//!
//! ```text
//! P_e = W_s (γ_s ⊙ s_e)          [H]  (one [E, S] × [S, H] product)                   (2)
//! c   = W γ,  d = W β + b        [H]                                                 (3)
//! z_r = ρ_r (a_r P_e + γ_{S+i} W_{:, S+i} − μ_r c) + d                                (4)
//! ```
//!
//! with `μ_r` and `σ²_r` of `x_r` from the state alone (two-pass, biased, as LayerNorm).
//! Without the LayerNorm `ρ_r = 1`, `μ_r = 0`, `γ = 1`, `β = 0`. The backward pass needs
//! `T = X̂ᵀ dz [D, H]`, which factors the same way:
//!
//! ```text
//! u_r = ρ_r dz_r,  A_e = Σ_i a_r u_r,  C = Σ_r μ_r u_r                                (5)
//! T_k = Σ_e s_ek A_e − C  (k < S),    T_{S+i} = Σ_e u_{e·N+i} − C                      (6)
//! dW = (γ ⊙ T)ᵀ + G βᵀ,  dγ_k = W_{:,k} · T_k,  dβ_k = W_{:,k} · G,  db = G = Σ_r dz_r  (7)
//! ```
//!
//! The state and the alive flags are constants (no gradient flows to them).

use crate::kernels::{self, gemm};
use crate::ops::linalg::Activation;
use crate::tape::{Backward, GradSink, Tape, Values, Var};
use crate::tensor::Shape;

/// Options of [`Tape::agent_state_linear`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentRows {
    /// Agents per env `N`.
    pub agents: usize,
    /// Append the one-hot agent id (`D = S + N`), else `D = S`.
    pub agent_id: bool,
    /// Zero the state of rows whose alive flag is `≤ 0.5`.
    pub death_mask: bool,
    /// LayerNorm `ε`, when the input is normalised.
    pub eps: f32,
}

/// Per-row statistics of `x_r` (eq. 1) into `alive` (`a_r`), `mean` (`μ_r`) and `rstd`
/// (`ρ_r`); `norm = false` gives `μ = 0`, `ρ = 1`.
#[allow(clippy::too_many_arguments)]
fn row_stats(
    state: &[f32],
    alive_in: Option<&[f32]>,
    s: usize,
    o: &AgentRows,
    norm: bool,
    alive: &mut [f32],
    mean: &mut [f32],
    rstd: &mut [f32],
) {
    let n = o.agents;
    let envs = state.len() / s.max(1);
    let d = s + if o.agent_id { n } else { 0 };
    let id = if o.agent_id { 1.0f32 } else { 0.0 };
    for e in 0..envs {
        let se = &state[e * s..(e + 1) * s];
        let sum = kernels::sum(se);
        for i in 0..n {
            let r = e * n + i;
            let a = match alive_in {
                Some(al) if o.death_mask && al[r] <= 0.5 => 0.0,
                _ => 1.0,
            };
            alive[r] = a;
            if !norm {
                (mean[r], rstd[r]) = (0.0, 1.0);
                continue;
            }
            let mu = (a * sum + id) / d as f32;
            // Σ_k (x_rk − μ)²: the state part (or S zeros), then the one-hot part.
            let mut ss = if a > 0.0 { kernels::sum_sq_dev(se, mu) } else { s as f32 * mu * mu };
            if o.agent_id {
                ss += (1.0 - mu) * (1.0 - mu) + (n - 1) as f32 * mu * mu;
            }
            mean[r] = mu;
            rstd[r] = 1.0 / (ss / d as f32 + o.eps).sqrt();
        }
    }
}

struct AgentRowsBackward {
    state: Var,
    norm: Option<(Var, Var)>,
    w: Var,
    b: Option<Var>,
    y: Var,
    act: Activation,
    stats_alive: Var,
    stats_mean: Var,
    stats_rstd: Var,
    s: usize,
    d: usize,
    h: usize,
    o: AgentRows,
}

impl Backward for AgentRowsBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (s, d, h, n) = (self.s, self.d, self.h, self.o.agents);
        let rows = g.len() / h;
        let envs = rows / n;
        // dz = g ⊙ act'(y)
        let mut dz = sink.scratch(g.len());
        let y = vals.data(self.y);
        match self.act {
            Activation::Identity => dz.copy_from_slice(g),
            Activation::Relu => {
                for i in 0..g.len() {
                    dz[i] = if y[i] > 0.0 { g[i] } else { 0.0 };
                }
            }
            Activation::Tanh => {
                for i in 0..g.len() {
                    dz[i] = g[i] * (1.0 - y[i] * y[i]);
                }
            }
        }
        let (alive, mean, rstd) =
            (vals.data(self.stats_alive), vals.data(self.stats_mean), vals.data(self.stats_rstd));
        // G = Σ_r dz_r; u_r = ρ_r dz_r; A_e = Σ_i a_r u_r; C = Σ_r μ_r u_r; the id sums (5).
        let zeroed = |sink: &mut GradSink<'_>, len: usize| {
            let mut v = sink.scratch(len);
            v.fill(0.0);
            v
        };
        let mut gsum = zeroed(sink, h);
        let mut c = zeroed(sink, h);
        let mut a_env = zeroed(sink, envs * h);
        let mut id_sum = zeroed(sink, if self.o.agent_id { n * h } else { 0 });
        for r in 0..rows {
            let (e, i) = (r / n, r % n);
            let dzr = &dz[r * h..(r + 1) * h];
            let (rho, mu, a) = (rstd[r], mean[r], alive[r]);
            let ae = &mut a_env[e * h..(e + 1) * h];
            for j in 0..h {
                let u = rho * dzr[j];
                gsum[j] += dzr[j];
                c[j] += mu * u;
                ae[j] += a * u;
            }
            if self.o.agent_id {
                let q = &mut id_sum[i * h..(i + 1) * h];
                for j in 0..h {
                    q[j] += rho * dzr[j];
                }
            }
        }
        // T [D, H] (6): the state rows from one [S, E] × [E, H] product.
        let mut t = sink.scratch(d * h);
        gemm(s, envs, h, 1.0, vals.data(self.state), true, &a_env, false, 0.0, &mut t[..s * h]);
        if self.o.agent_id {
            t[s * h..].copy_from_slice(&id_sum);
        }
        for row in t.chunks_exact_mut(h) {
            for j in 0..h {
                row[j] -= c[j];
            }
        }
        let wd = vals.data(self.w);
        let (gamma, beta_v) = match self.norm {
            Some((gv, bv)) => (Some(vals.data(gv)), Some(vals.data(bv))),
            None => (None, None),
        };
        // dW [H, D] = (γ ⊙ T)ᵀ + G βᵀ (7).
        if let Some((dw, first)) = sink.slot(self.w) {
            for hh in 0..h {
                for k in 0..d {
                    let gk = gamma.map_or(1.0, |g| g[k]);
                    let bk = beta_v.map_or(0.0, |b| b[k]);
                    let v = gk * t[k * h + hh] + bk * gsum[hh];
                    if first {
                        dw[hh * d + k] = v;
                    } else {
                        dw[hh * d + k] += v;
                    }
                }
            }
        }
        if let Some((gv, bv)) = self.norm {
            // dγ_k = W_{:,k} · T_k, dβ_k = W_{:,k} · G (7).
            let col = |k: usize, v: &[f32]| (0..h).map(|hh| wd[hh * d + k] * v[hh]).sum::<f32>();
            if let Some((dg, first)) = sink.slot(gv) {
                for k in 0..d {
                    let v = col(k, &t[k * h..(k + 1) * h]);
                    dg[k] = if first { v } else { dg[k] + v };
                }
            }
            if let Some((db, first)) = sink.slot(bv) {
                for k in 0..d {
                    let v = col(k, &gsum);
                    db[k] = if first { v } else { db[k] + v };
                }
            }
        }
        if let Some(b) = self.b
            && let Some((db, first)) = sink.slot(b)
        {
            for j in 0..h {
                db[j] = if first { gsum[j] } else { db[j] + gsum[j] };
            }
        }
        for v in [t, a_env, dz, gsum, c, id_sum] {
            sink.give(v);
        }
    }
}

impl Tape<'_> {
    /// `act(z)` of eqs. (1)–(4): the LayerNorm (`norm = Some((γ, β))`) and linear layer
    /// `(w, b)` of an agent-specific critic applied to the rows `x_r = [a_r s_e; e_i]`
    /// without building them. Equal, up to rounding, to `layer_norm` then `linear_act` over
    /// the built rows.
    ///
    /// # Shapes
    /// `state [E, S]`, `alive [E, N]` (read with `death_mask`), `γ, β [D]`, `w [H, D]`,
    /// `b [H]` → `[E·N, H]`, `D = S (+ N with agent_id)`.
    #[allow(clippy::too_many_arguments)]
    pub fn agent_state_linear(
        &mut self,
        state: Var,
        alive: Option<Var>,
        opts: AgentRows,
        norm: Option<(Var, Var)>,
        w: Var,
        b: Option<Var>,
        act: Activation,
    ) -> Var {
        let ss = self.shape(state);
        assert_eq!(ss.rank(), 2, "agent_state_linear: state must be [E, S], got {ss:?}");
        let (envs, s) = (ss.dims()[0], ss.dims()[1]);
        let n = opts.agents;
        let d = s + if opts.agent_id { n } else { 0 };
        let ws = self.shape(w);
        assert!(
            ws.rank() == 2 && ws.dims()[1] == d,
            "agent_state_linear: weight {ws:?} must be [H, {d}]"
        );
        let h = ws.dims()[0];
        if let Some(a) = alive {
            assert_eq!(self.shape(a).numel(), envs * n, "agent_state_linear: alive must be [E, N]");
        }
        let rows = envs * n;
        let mut stats = [self.alloc(Shape::new(&[rows])), self.alloc(Shape::new(&[rows]))];
        let mut rstd = self.alloc(Shape::new(&[rows]));
        {
            let al = alive.map(|a| self.data(a));
            let [a_r, mu] = &mut stats;
            let (a_r, mu) = (a_r.data_mut(), mu.data_mut());
            row_stats(self.data(state), al, s, &opts, norm.is_some(), a_r, mu, rstd.data_mut());
        }
        let [stats_alive, stats_mean] = stats;
        // P = (s ⊙ γ_s) W_sᵀ (2) through the state columns of W: [E, S] × [S, H].
        let mut scaled = self.arena.take(envs * s);
        {
            let sd = self.data(state);
            match norm {
                Some((gv, _)) => {
                    let gd = self.data(gv);
                    for e in 0..envs {
                        for k in 0..s {
                            scaled[e * s + k] = sd[e * s + k] * gd[k];
                        }
                    }
                }
                None => scaled.copy_from_slice(&sd[..envs * s]),
            }
        }
        let mut w_state = self.arena.take(h * s);
        {
            let wd = self.data(w);
            for hh in 0..h {
                w_state[hh * s..(hh + 1) * s].copy_from_slice(&wd[hh * d..hh * d + s]);
            }
        }
        let mut p = self.arena.take(envs * h);
        gemm(envs, s, h, 1.0, &scaled, false, &w_state, true, 0.0, &mut p);
        self.arena.give(scaled);
        self.arena.give(w_state);
        // c = W γ, d = W β + b (3); the id columns q_i = γ_{S+i} W_{:, S+i}.
        let mut c = self.arena.take_zeroed(h);
        let mut dvec = self.arena.take_zeroed(h);
        let mut q = self.arena.take_zeroed(if opts.agent_id { n * h } else { 0 });
        {
            let wd = self.data(w);
            let gd = norm.map(|(g, _)| self.data(g));
            let bd = norm.map(|(_, b)| self.data(b));
            for hh in 0..h {
                let row = &wd[hh * d..(hh + 1) * d];
                if let (Some(gd), Some(bd)) = (gd, bd) {
                    c[hh] = kernels::dot(row, gd);
                    dvec[hh] = kernels::dot(row, bd);
                }
                if opts.agent_id {
                    for i in 0..n {
                        q[i * h + hh] = gd.map_or(1.0, |g| g[s + i]) * row[s + i];
                    }
                }
            }
            if let Some(bv) = b {
                let bd = self.data(bv);
                assert_eq!(bd.len(), h, "agent_state_linear: bias must be [{h}]");
                for hh in 0..h {
                    dvec[hh] += bd[hh];
                }
            }
        }
        // z_r (4), then the activation.
        let mut y = self.alloc(Shape::new(&[rows, h]));
        {
            let yd = y.data_mut();
            let (a_r, mu_r, rho_r) = (stats_alive.data(), stats_mean.data(), rstd.data());
            for r in 0..rows {
                let (e, i) = (r / n, r % n);
                let (rho, mu, a) = (rho_r[r], mu_r[r], a_r[r]);
                let pe = &p[e * h..(e + 1) * h];
                let yr = &mut yd[r * h..(r + 1) * h];
                for j in 0..h {
                    let qi = if opts.agent_id { q[i * h + j] } else { 0.0 };
                    let z = rho * (a * pe[j] + qi - mu * c[j]) + dvec[j];
                    yr[j] = match act {
                        Activation::Identity => z,
                        Activation::Relu => z.max(0.0),
                        Activation::Tanh => z.tanh(),
                    };
                }
            }
        }
        for v in [p, c, dvec, q] {
            self.arena.give(v);
        }
        let (gamma, beta) = norm.map_or((w, w), |(g, bb)| (g, bb));
        let inputs = [w, b.unwrap_or(w), gamma, beta];
        if !self.any_needs_grad(&inputs) {
            for t in [stats_alive, stats_mean, rstd] {
                self.arena.give(t.into_vec());
            }
            return self.save(y);
        }
        let stats_alive = self.save(stats_alive);
        let stats_mean = self.save(stats_mean);
        let stats_rstd = self.save(rstd);
        self.record(y, &inputs, |yv| AgentRowsBackward {
            state,
            norm,
            w,
            b,
            y: yv,
            act,
            stats_alive,
            stats_mean,
            stats_rstd,
            s,
            d,
            h,
            o: opts,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Grads, ParamStore, Tensor};

    fn values(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                lo + (hi - lo) * ((x >> 40) as f32 / (1u64 << 24) as f32)
            })
            .collect()
    }

    /// The rows `x_r = [a_r s_e; e_i]` built literally.
    fn built_rows(state: &[f32], alive: &[f32], s: usize, o: &AgentRows) -> Vec<f32> {
        let n = o.agents;
        let d = s + if o.agent_id { n } else { 0 };
        let envs = state.len() / s;
        let mut x = vec![0.0; envs * n * d];
        for e in 0..envs {
            for i in 0..n {
                let r = e * n + i;
                if !(o.death_mask && alive[r] <= 0.5) {
                    x[r * d..r * d + s].copy_from_slice(&state[e * s..(e + 1) * s]);
                }
                if o.agent_id {
                    x[r * d + s + i] = 1.0;
                }
            }
        }
        x
    }

    /// Output and gradients (w, b, γ, β) of `Σ out ⊙ probe` by the factored op or by
    /// LayerNorm + linear over the built rows.
    fn run(factored: bool, o: AgentRows, norm: bool, act: Activation) -> (Vec<f32>, Vec<Vec<f32>>) {
        let (envs, s, h) = (3, 7, 5);
        let n = o.agents;
        let d = s + if o.agent_id { n } else { 0 };
        let state = values(envs * s, 1, -1.5, 2.0);
        let alive: Vec<f32> = (0..envs * n).map(|r| if r % 3 == 1 { 0.0 } else { 1.0 }).collect();
        let w = Tensor::from_vec([h, d], values(h * d, 2, -0.5, 0.5));
        let b = Tensor::from_vec([h], values(h, 3, -0.2, 0.2));
        let gamma = Tensor::from_vec([d], values(d, 4, 0.5, 1.5));
        let beta_t = Tensor::from_vec([d], values(d, 5, -0.3, 0.3));
        let store = ParamStore::new();
        let mut tape = Tape::new(&store);
        let (wv, bv) = (tape.input_with_grad(&w), tape.input_with_grad(&b));
        let (gv, betav) = (tape.input_with_grad(&gamma), tape.input_with_grad(&beta_t));
        let nv = norm.then_some((gv, betav));
        let out = if factored {
            let sv = tape.constant_slice([envs, s], &state);
            let av = tape.constant_slice([envs, n], &alive);
            tape.agent_state_linear(sv, Some(av), o, nv, wv, Some(bv), act)
        } else {
            let x = built_rows(&state, &alive, s, &o);
            let mut xv = tape.constant_slice([envs * n, d], &x);
            if let Some((g, be)) = nv {
                xv = tape.layer_norm(xv, Some(g), Some(be), o.eps);
            }
            tape.linear_act(xv, wv, Some(bv), act)
        };
        let y = tape.data(out).to_vec();
        let probe = tape.constant_slice([envs * n, h], &values(envs * n * h, 6, -1.0, 1.0));
        let prod = tape.mul(out, probe);
        let loss = tape.sum(prod);
        let mut grads = Grads::new();
        tape.backward(loss, 1.0, &mut grads);
        let mut gs: Vec<Vec<f32>> =
            [wv, bv].iter().map(|&v| tape.grad(v).unwrap().data().to_vec()).collect();
        if norm {
            gs.extend([gv, betav].iter().map(|&v| tape.grad(v).unwrap().data().to_vec()));
        }
        (y, gs)
    }

    #[test]
    fn factored_rows_equal_layer_norm_and_linear_over_the_built_rows() {
        for agent_id in [false, true] {
            for death_mask in [false, true] {
                for norm in [false, true] {
                    for act in [Activation::Identity, Activation::Relu, Activation::Tanh] {
                        let o = AgentRows { agents: 4, agent_id, death_mask, eps: 1e-5 };
                        let (y1, g1) = run(true, o, norm, act);
                        let (y0, g0) = run(false, o, norm, act);
                        let what =
                            format!("id {agent_id}, mask {death_mask}, norm {norm}, {act:?}");
                        for (a, b) in y1.iter().zip(&y0) {
                            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{what}: {a} vs {b}");
                        }
                        for (k, (ga, gb)) in g1.iter().zip(&g0).enumerate() {
                            for (a, b) in ga.iter().zip(gb) {
                                assert!(
                                    (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                                    "{what}: grad {k}: {a} vs {b}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}
