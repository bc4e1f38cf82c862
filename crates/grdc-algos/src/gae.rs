//! Generalised advantage estimation (Schulman et al. 2016) over `[T, B, N]` buffers.
//!
//! With `d_t` = the episode ended at step `t` (terminated or truncated), `τ_t` = it was
//! truncated by the time limit and `V^f_t` = the value of its final observation:
//!
//! (1) `δ_t = r_t + γ·(1 − d_t)·V_{t+1} + γ·τ_t·V^f_t − V_t`
//! (2) `A_t = δ_t + γλ·(1 − d_t)·A_{t+1}`,  `A_T = 0`
//! (3) `R_t = A_t + V_t`
//!
//! Setting `τ ≡ 0` gives marlbenchmark/on-policy's default (`use_proper_time_limits = False`),
//! where the value after a time-limit cut is treated as zero.
//!
//! A macro choice (RODE's role, made at an env's decision steps `t_k` and held until the
//! next) has its own team critic `V^m` and GAE over its macro transitions
//! ([`compute_macro_gae`]), with the original's role target: the interval's rewards summed,
//! one discount `γ` per macro transition,
//!
//! (6) `R_k = Σ_{t_k ≤ t < e_k} r_t`,  `e_k` = the next decision, the episode's end or `T`
//! (7) `δ_k = R_k + γ·V^m_next − V^m_{t_k}`
//! (8) `A_k = δ_k + γλ·c_k·A_{k+1}`,  `c_k = 1` when decision `k + 1` follows in the same
//!     episode inside the rollout
//! (9) `R^m_k = A_k + V^m_{t_k}`
//!
//! with `V^m_next` = `V^m_{t_{k+1}}` (`c_k = 1`), the bootstrap `V^m_T` where the rollout
//! ends first, `V^{m,f}` of the final state after a truncation (with `bootstrap_truncated`)
//! and 0 after a termination.

/// Inputs of [`compute_gae`].
///
/// # Shapes
/// - `rewards`: `[T, B]` (team reward, shared by all agents)
/// - `values`: `[T + 1, B, N]` (denormalised; row `T` is the bootstrap value)
/// - `done`: `[T, B]`, 1 where the episode ended at step `t`
/// - `truncated`: `[T, B]`, 1 where it ended by the time limit
/// - `final_values`: `[T, B, N]`, value of the final observation (read only where truncated)
pub struct GaeInputs<'a> {
    /// Team rewards `[T, B]`.
    pub rewards: &'a [f32],
    /// Values `[T + 1, B, N]`.
    pub values: &'a [f32],
    /// Episode-end flags `[T, B]`.
    pub done: &'a [f32],
    /// Truncation flags `[T, B]`.
    pub truncated: &'a [f32],
    /// Values of final observations `[T, B, N]`.
    pub final_values: &'a [f32],
}

/// Advantages and returns, both `[T, B, N]`, written into `advantages` and `returns`.
///
/// `bootstrap_truncated = false` ignores `final_values` (on-policy's default).
#[allow(clippy::too_many_arguments)]
pub fn compute_gae(
    x: &GaeInputs<'_>,
    t_len: usize,
    num_envs: usize,
    n_agents: usize,
    gamma: f32,
    lambda: f32,
    bootstrap_truncated: bool,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let (t_max, b_max, n_max) = (t_len, num_envs, n_agents);
    let bn = b_max * n_max;
    assert_eq!(x.rewards.len(), t_max * b_max, "rewards must be [T, B]");
    assert_eq!(x.values.len(), (t_max + 1) * bn, "values must be [T + 1, B, N]");
    assert_eq!(x.done.len(), t_max * b_max, "done must be [T, B]");
    assert_eq!(x.truncated.len(), t_max * b_max, "truncated must be [T, B]");
    assert_eq!(x.final_values.len(), t_max * bn, "final_values must be [T, B, N]");
    assert_eq!(advantages.len(), t_max * bn, "advantages must be [T, B, N]");
    assert_eq!(returns.len(), t_max * bn, "returns must be [T, B, N]");
    for b in 0..b_max {
        for n in 0..n_max {
            let mut next_adv = 0.0f32;
            for t in (0..t_max).rev() {
                let tb = t * b_max + b;
                let i = tb * n_max + n;
                let cont = 1.0 - x.done[tb];
                let trunc = if bootstrap_truncated { x.truncated[tb] } else { 0.0 };
                let v = x.values[i];
                let v_next = x.values[i + bn];
                // (1)
                let delta =
                    x.rewards[tb] + gamma * cont * v_next + gamma * trunc * x.final_values[i] - v;
                // (2)
                next_adv = delta + gamma * lambda * cont * next_adv;
                advantages[i] = next_adv;
                // (3)
                returns[i] = next_adv + v;
            }
        }
    }
}

/// Normalise `adv` in place to zero mean and unit std over the entries where `active > 0.5`:
/// (4) `Â ← (A − mean) / (std + 1e-5)` (population std, as `torch.nanstd`-free on-policy does
/// with `np.nanstd`). Inactive entries are normalised with the same statistics.
pub fn normalize_advantages(adv: &mut [f32], active: &[f32]) {
    assert_eq!(adv.len(), active.len(), "advantages and active masks must match");
    if let Some((mean, denom)) = advantage_stats(&[(adv, active)]) {
        for a in adv.iter_mut() {
            *a = (*a - mean) / denom;
        }
    }
}

/// `(mean, std + 1e-5)` of eq. (4) over the active entries of several `(advantages, active)`
/// parts taken together (accumulated in `f64`, in part order), `None` without active entries.
pub fn advantage_stats(parts: &[(&[f32], &[f32])]) -> Option<(f32, f32)> {
    let active_values =
        || parts.iter().flat_map(|(a, m)| a.iter().zip(m.iter())).filter(|(_, m)| **m > 0.5);
    let (mut sum, mut count) = (0.0f64, 0.0f64);
    for (&a, _) in active_values() {
        sum += f64::from(a);
        count += 1.0;
    }
    if count == 0.0 {
        return None;
    }
    let mean = sum / count;
    let var: f64 = active_values().map(|(&a, _)| (f64::from(a) - mean).powi(2)).sum();
    Some((mean as f32, ((var / count).sqrt() + 1e-5) as f32))
}

/// Inputs of [`compute_macro_gae`].
///
/// # Shapes
/// `rewards`, `done`, `truncated`: `[T, B]` as in [`GaeInputs`]; `flags [T, B]` (1 at the
/// decision steps; every episode's first step must be one); `values [T + 1, B]`
/// (denormalised `V^m`, read at the decision steps and at row `T`); `final_values [T, B]`
/// (`V^{m,f}`, read where truncated).
pub struct MacroGaeInputs<'a> {
    /// Team rewards `[T, B]`.
    pub rewards: &'a [f32],
    /// Episode-end flags `[T, B]`.
    pub done: &'a [f32],
    /// Truncation flags `[T, B]`.
    pub truncated: &'a [f32],
    /// Decision flags `[T, B]`.
    pub flags: &'a [f32],
    /// Macro values `[T + 1, B]`.
    pub values: &'a [f32],
    /// Macro values of final states `[T, B]`.
    pub final_values: &'a [f32],
}

/// Macro advantages and returns `[T, B]`, eqs. (6)–(9), written at the decision steps
/// (0 elsewhere).
#[allow(clippy::too_many_arguments)]
pub fn compute_macro_gae(
    x: &MacroGaeInputs<'_>,
    t_len: usize,
    num_envs: usize,
    gamma: f32,
    lambda: f32,
    bootstrap_truncated: bool,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let tb_len = t_len * num_envs;
    for (name, v) in [("rewards", x.rewards), ("done", x.done), ("truncated", x.truncated)] {
        assert_eq!(v.len(), tb_len, "{name} must be [T, B]");
    }
    assert_eq!(x.flags.len(), tb_len, "flags must be [T, B]");
    assert_eq!(x.final_values.len(), tb_len, "final_values must be [T, B]");
    assert_eq!(x.values.len(), tb_len + num_envs, "values must be [T + 1, B]");
    assert_eq!(advantages.len(), tb_len, "advantages must be [T, B]");
    assert_eq!(returns.len(), tb_len, "returns must be [T, B]");
    for e in 0..num_envs {
        // The open macro transition (scanning backwards): its rewards so far, the value
        // after it and the advantage of the transition that follows it.
        let (mut sum, mut next_v, mut next_a) = (0.0f32, x.values[tb_len + e], 0.0f32);
        for t in (0..t_len).rev() {
            let tb = t * num_envs + e;
            if x.done[tb] > 0.5 {
                let trunc = bootstrap_truncated && x.truncated[tb] > 0.5;
                (sum, next_a) = (0.0, 0.0);
                next_v = if trunc { x.final_values[tb] } else { 0.0 };
            }
            // (6)
            sum += x.rewards[tb];
            if x.flags[tb] > 0.5 {
                let v = x.values[tb];
                // (7)–(8)
                let a = sum + gamma * next_v - v + gamma * lambda * next_a;
                advantages[tb] = a;
                // (9)
                returns[tb] = a + v;
                (sum, next_v, next_a) = (0.0, v, a);
            } else {
                advantages[tb] = 0.0;
                returns[tb] = 0.0;
            }
        }
    }
}

/// n-step TD targets from a target critic (EPyMARL's `nstep_returns`), per agent:
///
/// (5) `y_t = Σ_{k=0}^{K−1} γ^k r_{t+k} + γ^K·V'_{t+K}`, `K = min(n, T − t)`,
///
/// cut at the first episode end `t + k` inside the window: the sum stops after `r_{t+k}` and
/// the bootstrap is `γ^{k+1}·V^f_{t+k}` where that end was a truncation and
/// `bootstrap_truncated` is set, else 0. `target_values` is `[T + 1, B, N]` (row `T` bootstraps
/// the window end); the other inputs are as in [`GaeInputs`] with `values` ignored.
#[allow(clippy::too_many_arguments)]
pub fn compute_nstep_targets(
    x: &GaeInputs<'_>,
    target_values: &[f32],
    t_len: usize,
    num_envs: usize,
    n_agents: usize,
    gamma: f32,
    n_step: usize,
    bootstrap_truncated: bool,
    targets: &mut [f32],
) {
    let bn = num_envs * n_agents;
    assert_eq!(target_values.len(), (t_len + 1) * bn, "target values must be [T + 1, B, N]");
    assert_eq!(targets.len(), t_len * bn, "targets must be [T, B, N]");
    let n_step = n_step.max(1);
    for b in 0..num_envs {
        for n in 0..n_agents {
            for t in 0..t_len {
                let mut y = 0.0f32;
                let mut disc = 1.0f32;
                let mut ended = false;
                let horizon = n_step.min(t_len - t);
                for k in 0..horizon {
                    let tb = (t + k) * num_envs + b;
                    y += disc * x.rewards[tb];
                    disc *= gamma;
                    if x.done[tb] > 0.5 {
                        if bootstrap_truncated && x.truncated[tb] > 0.5 {
                            y += disc * x.final_values[tb * n_agents + n];
                        }
                        ended = true;
                        break;
                    }
                }
                if !ended {
                    y += disc * target_values[((t + horizon) * num_envs + b) * n_agents + n];
                }
                targets[(t * num_envs + b) * n_agents + n] = y;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop, clippy::useless_vec)]
mod tests {
    use super::*;

    /// T = 3, B = 1, N = 1 by hand: γ = 0.5, λ = 0.5, episode ends (terminated) at t = 1.
    #[test]
    fn hand_computed_with_termination() {
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 1.0, 2.0, 4.0];
        let done = [0.0, 1.0, 0.0];
        let zeros = [0.0; 3];
        let x = GaeInputs {
            rewards: &rewards,
            values: &values,
            done: &done,
            truncated: &zeros,
            final_values: &zeros,
        };
        let (mut adv, mut ret) = ([0.0; 3], [0.0; 3]);
        compute_gae(&x, 3, 1, 1, 0.5, 0.5, true, &mut adv, &mut ret);
        // t = 2: δ = 3 + 0.5·4 − 2 = 3; A = 3.
        // t = 1: δ = 2 + 0 − 1 = 1 (done); A = 1.
        // t = 0: δ = 1 + 0.5·1 − 0.5 = 1; A = 1 + 0.25·1 = 1.25.
        assert_eq!(adv, [1.25, 1.0, 3.0]);
        assert_eq!(ret, [1.75, 2.0, 5.0]);
    }

    #[test]
    fn truncation_bootstraps_the_final_value_only_when_asked() {
        let rewards = [1.0];
        let values = [0.0, 100.0];
        let done = [1.0];
        let trunc = [1.0];
        let finals = [2.0];
        let x = GaeInputs {
            rewards: &rewards,
            values: &values,
            done: &done,
            truncated: &trunc,
            final_values: &finals,
        };
        let (mut adv, mut ret) = ([0.0], [0.0]);
        compute_gae(&x, 1, 1, 1, 0.9, 0.95, true, &mut adv, &mut ret);
        assert!((adv[0] - (1.0 + 0.9 * 2.0)).abs() < 1e-6);
        compute_gae(&x, 1, 1, 1, 0.9, 0.95, false, &mut adv, &mut ret);
        assert_eq!(adv[0], 1.0);
    }

    #[test]
    fn lambda_one_gives_discounted_returns_minus_values() {
        // No episode end: A_t = Σ γ^k r_{t+k} + γ^{T−t} V_T − V_t.
        let rewards = [1.0, 1.0, 1.0, 1.0];
        let values = [0.3, -0.2, 0.7, 0.1, 2.0];
        let zeros = [0.0; 4];
        let x = GaeInputs {
            rewards: &rewards,
            values: &values,
            done: &zeros,
            truncated: &zeros,
            final_values: &zeros,
        };
        let (mut adv, mut ret) = ([0.0; 4], [0.0; 4]);
        let g = 0.9f32;
        compute_gae(&x, 4, 1, 1, g, 1.0, false, &mut adv, &mut ret);
        for t in 0..4 {
            let mut r = 0.0;
            for k in t..4 {
                r += g.powi((k - t) as i32);
            }
            r += g.powi((4 - t) as i32) * 2.0;
            assert!((ret[t] - r).abs() < 1e-5, "t={t}: {} vs {r}", ret[t]);
        }
    }

    #[test]
    fn nstep_targets_by_hand() {
        // T = 3, n = 2, γ = 0.5, episode ends (terminated) at t = 1.
        let rewards = [1.0, 2.0, 3.0];
        let done = [0.0, 1.0, 0.0];
        let zeros = [0.0; 3];
        let x = GaeInputs {
            rewards: &rewards,
            values: &[0.0; 4],
            done: &done,
            truncated: &zeros,
            final_values: &zeros,
        };
        let tv = [10.0, 20.0, 30.0, 40.0];
        let mut y = [0.0; 3];
        compute_nstep_targets(&x, &tv, 3, 1, 1, 0.5, 2, false, &mut y);
        // t0: 1 + 0.5·2 (ends) = 2; t1: 2 (ends); t2: 3 + 0.5·40 = 23.
        assert_eq!(y, [2.0, 2.0, 23.0]);
    }

    /// T = 7, B = 1, decisions every 2 steps from t = 0, the episode ends (terminated) after
    /// t = 4 and a new one starts at t = 5; γ = 0.5, λ = 0.5.
    #[test]
    fn macro_gae_by_hand() {
        let rewards = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let done = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
        let flags = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0];
        let values = [10.0, -1.0, 20.0, -1.0, 30.0, 40.0, -1.0, 50.0];
        let zeros = [0.0; 7];
        let x = MacroGaeInputs {
            rewards: &rewards,
            done: &done,
            truncated: &zeros,
            flags: &flags,
            values: &values,
            final_values: &zeros,
        };
        let (mut adv, mut ret) = ([9.0; 7], [9.0; 7]);
        compute_macro_gae(&x, 7, 1, 0.5, 0.5, false, &mut adv, &mut ret);
        // t = 5 (cut by the rollout's end): δ = 6 + 7 + 0.5·50 − 40 = −2, A = −2.
        // t = 4 (terminated inside): δ = 5 + 0 − 30 = −25, A = −25 (a new episode follows).
        // t = 2: δ = 3 + 4 + 0.5·30 − 20 = 2, A = 2 + 0.25·(−25) = −4.25.
        // t = 0: δ = 1 + 2 + 0.5·20 − 10 = 3, A = 3 + 0.25·(−4.25) = 1.9375.
        assert_eq!(adv, [1.9375, 0.0, -4.25, 0.0, -25.0, -2.0, 0.0]);
        assert_eq!(ret, [11.9375, 0.0, 15.75, 0.0, 5.0, 38.0, 0.0]);
    }

    /// Rewards before the rollout's first decision belong to a choice of the previous
    /// rollout and count nowhere; a truncation bootstraps the final state's value only when
    /// asked; B = 2 envs are independent.
    #[test]
    fn macro_gae_truncation_and_envs() {
        // [T = 3, B = 2]: env 0 decides at t = 1 and is truncated after t = 2; env 1 never
        // decides.
        let rewards = [100.0, 7.0, 1.0, 7.0, 2.0, 7.0];
        let done = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let trunc = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let flags = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        let values = [0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 99.0, 99.0];
        let finals = [0.0, 0.0, 0.0, 0.0, 8.0, 0.0];
        let x = MacroGaeInputs {
            rewards: &rewards,
            done: &done,
            truncated: &trunc,
            flags: &flags,
            values: &values,
            final_values: &finals,
        };
        let (mut adv, mut ret) = ([0.0; 6], [0.0; 6]);
        compute_macro_gae(&x, 3, 2, 0.5, 1.0, true, &mut adv, &mut ret);
        // env 0, t = 1: (1 + 2) + 0.5·8 − 4 = 3.
        assert_eq!(adv, [0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);
        assert_eq!(ret[2], 7.0);
        compute_macro_gae(&x, 3, 2, 0.5, 1.0, false, &mut adv, &mut ret);
        assert_eq!(adv[2], -1.0);
    }

    proptest::proptest! {
        /// With a decision at every step a macro transition is one step: eqs. (6)–(9) are
        /// eqs. (1)–(3) of a single agent, whatever the episode ends and truncations.
        #[test]
        fn macro_gae_with_a_decision_every_step_is_gae(
            (t_len, b) in (1usize..12, 1usize..4),
            seed in proptest::prelude::any::<u64>(),
            bootstrap in proptest::prelude::any::<bool>(),
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let tb = t_len * b;
            let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-2.0..2.0)).collect() };
            let (rewards, values, finals) = (draw(tb), draw(tb + b), draw(tb));
            let done: Vec<f32> = rewards.iter().map(|r| f32::from(u8::from(r.abs() > 1.6))).collect();
            let truncated: Vec<f32> =
                done.iter().zip(&values).map(|(d, v)| if *v > 0.0 { *d } else { 0.0 }).collect();
            let flags = vec![1.0; tb];
            let x = GaeInputs { rewards: &rewards, values: &values, done: &done, truncated: &truncated, final_values: &finals };
            let (mut adv, mut ret) = (vec![0.0; tb], vec![0.0; tb]);
            compute_gae(&x, t_len, b, 1, 0.9, 0.8, bootstrap, &mut adv, &mut ret);
            let m = MacroGaeInputs { rewards: &rewards, done: &done, truncated: &truncated, flags: &flags, values: &values, final_values: &finals };
            let (mut madv, mut mret) = (vec![0.0; tb], vec![0.0; tb]);
            compute_macro_gae(&m, t_len, b, 0.9, 0.8, bootstrap, &mut madv, &mut mret);
            for i in 0..tb {
                proptest::prop_assert!((adv[i] - madv[i]).abs() < 1e-4, "{i}: {} vs {}", adv[i], madv[i]);
                proptest::prop_assert!((ret[i] - mret[i]).abs() < 1e-4);
            }
        }
    }

    /// `G_t = Σ_{k=t}^{e} γ^{k−t} r_k + γ^{e−t+1}·(bootstrap at e)` summed forwards, where
    /// `e` is the first episode end at or after `t` (bootstrap: `V^f_e` at a truncation when
    /// asked, else 0) or `T − 1` (bootstrap: `V_T`).
    fn discounted_return(
        x: &GaeInputs<'_>,
        t_len: usize,
        b: usize,
        t: usize,
        gamma: f32,
        bootstrap: bool,
    ) -> f32 {
        let (mut g, mut disc) = (0.0f32, 1.0f32);
        for k in t..t_len {
            let kb = k * b;
            g += disc * x.rewards[kb];
            disc *= gamma;
            if x.done[kb] > 0.5 {
                if bootstrap {
                    g += disc * x.truncated[kb] * x.final_values[kb];
                }
                return g;
            }
        }
        g + disc * x.values[t_len * b]
    }

    proptest::proptest! {
        /// With λ = 1 eqs. (1)–(2) telescope: the advantage is the discounted return up to the
        /// episode end (or the rollout's end) minus the value, whatever the ends, truncations
        /// and bootstrapping; the return (3) is that discounted return.
        #[test]
        fn lambda_one_advantages_are_discounted_returns_minus_values(
            t_len in 1usize..12,
            seed in proptest::prelude::any::<u64>(),
            bootstrap in proptest::prelude::any::<bool>(),
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-2.0..2.0)).collect() };
            let (rewards, values, finals) = (draw(t_len), draw(t_len + 1), draw(t_len));
            let done: Vec<f32> = rewards.iter().map(|r| f32::from(u8::from(r.abs() > 1.4))).collect();
            let truncated: Vec<f32> =
                done.iter().zip(&finals).map(|(d, f)| if *f > 0.0 { *d } else { 0.0 }).collect();
            let x = GaeInputs { rewards: &rewards, values: &values, done: &done, truncated: &truncated, final_values: &finals };
            let (mut adv, mut ret) = (vec![0.0; t_len], vec![0.0; t_len]);
            compute_gae(&x, t_len, 1, 1, 0.9, 1.0, bootstrap, &mut adv, &mut ret);
            for t in 0..t_len {
                let g = discounted_return(&x, t_len, 1, t, 0.9, bootstrap);
                proptest::prop_assert!((adv[t] - (g - values[t])).abs() < 1e-4, "t {t}: {} vs {}", adv[t], g - values[t]);
                proptest::prop_assert!((ret[t] - g).abs() < 1e-4, "t {t}: {} vs {g}", ret[t]);
            }
        }
    }

    #[test]
    fn advantage_normalisation_uses_active_entries_only() {
        let mut adv = [1.0, 3.0, 100.0];
        normalize_advantages(&mut adv, &[1.0, 1.0, 0.0]);
        // mean 2, std 1 over the active pair.
        assert!((adv[0] + 1.0).abs() < 1e-4 && (adv[1] - 1.0).abs() < 1e-4);
        assert!((adv[2] - 98.0).abs() < 1e-2);
    }

    #[test]
    fn nstep_targets_discount_the_final_value_at_a_truncation() {
        // T = 2, n = 3, γ = 0.5; the episode is truncated after t = 1 with V^f_1 = 8.
        let rewards = [1.0, 2.0];
        let done = [0.0, 1.0];
        let trunc = [0.0, 1.0];
        let finals = [0.0, 8.0];
        let x = GaeInputs {
            rewards: &rewards,
            values: &[0.0; 3],
            done: &done,
            truncated: &trunc,
            final_values: &finals,
        };
        // Never read: the window ends at the truncation for both steps.
        let tv = [100.0, 100.0, 100.0];
        let mut y = [0.0; 2];
        compute_nstep_targets(&x, &tv, 2, 1, 1, 0.5, 3, true, &mut y);
        // t0: 1 + 0.5·2 + 0.5²·8 = 4; t1: 2 + 0.5·8 = 6.
        assert_eq!(y, [4.0, 6.0]);
        // Without bootstrapping the truncation counts as a termination: [1 + 0.5·2, 2].
        compute_nstep_targets(&x, &tv, 2, 1, 1, 0.5, 3, false, &mut y);
        assert_eq!(y, [2.0, 2.0]);
    }
}
