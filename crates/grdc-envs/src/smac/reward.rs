//! Shaped reward and termination (SMACv2 `reward_battle`, `update_units`, `step`).

use super::Smac;
use super::state::{Outcome, SmacState};
use super::units::{Race, WeaponKind};
use crate::env::StepResult;

/// Living units of one side: (all, non-medivac).
fn count_alive(env: &Smac, st: &SmacState, range: std::ops::Range<usize>) -> (usize, usize) {
    let mut all = 0;
    let mut fighters = 0;
    for u in range {
        if st.alive[u] {
            all += 1;
            if env.unit(st, u).weapon != WeaponKind::Heal {
                fighters += 1;
            }
        }
    }
    (all, fighters)
}

impl Smac {
    /// Remember health + shield and alive flags at the start of a step.
    pub(crate) fn snapshot_health(&self, st: &mut SmacState) {
        for u in 0..self.n + self.m {
            st.prev_hs[u] = st.health[u] + st.shield[u];
            st.prev_alive[u] = st.alive[u];
        }
    }

    /// The unscaled shaped reward of the step (12):
    /// `Δ_e = Σ_alive (hs_prev − hs) + Σ_dying hs_prev`, `Δ_d = death_value · #dying`;
    /// `r = max(Δ_e + Δ_d, 0)` with `reward_only_positive`, else
    /// `r = Δ_e + Δ_d − neg·(Δ_a + death_value · #allies dying)`.
    pub(crate) fn battle_reward(&self, st: &SmacState) -> f32 {
        let p = &self.params;
        let mut delta_enemy = 0.0f32;
        let mut delta_deaths = 0.0f32;
        for e in self.n..self.n + self.m {
            if !st.prev_alive[e] {
                continue;
            }
            if st.alive[e] {
                delta_enemy += st.prev_hs[e] - st.health[e] - st.shield[e];
            } else {
                delta_enemy += st.prev_hs[e];
                delta_deaths += p.reward_death_value;
            }
        }
        if p.reward_only_positive {
            return (delta_enemy + delta_deaths).max(0.0);
        }
        let neg = p.reward_negative_scale;
        let mut delta_ally = 0.0f32;
        for a in 0..self.n {
            if !st.prev_alive[a] {
                continue;
            }
            if st.alive[a] {
                delta_ally += neg * (st.prev_hs[a] - st.health[a] - st.shield[a]);
            } else {
                delta_ally += neg * st.prev_hs[a];
                delta_deaths -= p.reward_death_value * neg;
            }
        }
        delta_enemy + delta_deaths - delta_ally
    }

    /// Battle outcome after a step (13): loss if no ally lives while an enemy does (Terran:
    /// or no non-medivac ally lives); else win if allies live and no enemy does (Terran: or no
    /// non-medivac enemy lives); else draw if both sides are empty; else running.
    pub(crate) fn battle_outcome(&self, st: &SmacState) -> Outcome {
        let terran = self.params.race == Race::Terran;
        let (allies, ally_fighters) = count_alive(self, st, 0..self.n);
        let (enemies, enemy_fighters) = count_alive(self, st, self.n..self.n + self.m);
        if (allies == 0 && enemies > 0) || (terran && ally_fighters == 0) {
            Outcome::Lost
        } else if (allies > 0 && enemies == 0) || (terran && enemy_fighters == 0) {
            Outcome::Won
        } else if allies == 0 && enemies == 0 {
            Outcome::Draw
        } else {
            Outcome::Running
        }
    }

    /// Reward, outcome and flags of the step that just ended.
    pub(crate) fn finish_step(&self, st: &mut SmacState) -> StepResult {
        let p = &self.params;
        let mut reward = self.battle_reward(st);
        let outcome = self.battle_outcome(st);
        match outcome {
            Outcome::Won => reward += p.reward_win,
            Outcome::Lost => reward += p.reward_defeat,
            _ => {}
        }
        if p.reward_scale {
            reward /= st.max_reward / p.reward_scale_rate;
        }
        let terminated = outcome != Outcome::Running;
        let truncated = !terminated && st.step >= p.episode_limit;
        st.outcome = if truncated { Outcome::Timeout } else { outcome };
        StepResult { reward, terminated, truncated, won: outcome == Outcome::Won }
    }
}
