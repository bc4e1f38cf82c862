//! Observations, global state, available actions and visibility (SMACv2 `get_obs_agent`,
//! `get_state`, `get_avail_agent_actions`), plus the enemy-spotting bookkeeping.

use rand::Rng;

use super::Smac;
use super::engine::{MAP_SIZE, below, dist};
use super::state::{NO_UNIT, SmacState};
use super::units::{UnitStats, WeaponKind, shield_norm};
use crate::env::EnvViews;
use crate::rng::EnvRng;

/// Offsets `(dx, dy)` of the move actions 2..=5: north, south, east, west.
const MOVES: [(f32, f32); 4] = [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)];

/// Feature sizes of one scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// 1 for Protoss (shield feature), else 0.
    pub sh: usize,
    /// Features per enemy row of the observation: `4 + 1 + sh + 3`.
    pub obs_enemy: usize,
    /// Features per ally row of the observation: `4 + 1 + sh + 3`.
    pub obs_ally: usize,
    /// Own features: `1 + sh + 2 + 3`.
    pub obs_own: usize,
    /// Observation size `4 + M·E + (N−1)·A + O`.
    pub obs_dim: usize,
    /// Features per ally row of the state: `4 + sh + 3`.
    pub state_ally: usize,
    /// Features per enemy row of the state: `3 + sh + 3`.
    pub state_enemy: usize,
    /// State size `N·SA + M·SE + N·A`.
    pub state_dim: usize,
    /// Actions per agent.
    pub n_actions: usize,
}

impl Layout {
    /// Sizes for `n` allies, `m` enemies, shields or not, `n_actions` actions.
    pub fn new(n: usize, m: usize, shields: bool, n_actions: usize) -> Self {
        let sh = usize::from(shields);
        let obs_enemy = 4 + 1 + sh + 3;
        let obs_ally = 4 + 1 + sh + 3;
        let obs_own = 1 + sh + 2 + 3;
        let state_ally = 4 + sh + 3;
        let state_enemy = 3 + sh + 3;
        Self {
            sh,
            obs_enemy,
            obs_ally,
            obs_own,
            obs_dim: 4 + m * obs_enemy + (n - 1) * obs_ally + obs_own,
            state_ally,
            state_enemy,
            state_dim: n * state_ally + m * state_enemy + n * n_actions,
            n_actions,
        }
    }
}

impl Smac {
    /// Whether move `k` (0 N, 1 S, 2 E, 3 W) of unit `a` is available: the probe point one
    /// cell away, truncated toward zero, lies on the map.
    #[inline]
    pub(crate) fn can_move(&self, st: &SmacState, a: usize, k: usize) -> bool {
        let half = self.params.move_amount / 2.0;
        let px = (st.x[a] + MOVES[k].0 * half) as i32;
        let py = (st.y[a] + MOVES[k].1 * half) as i32;
        let size = MAP_SIZE as i32;
        (0..size).contains(&px) && (0..size).contains(&py)
    }

    /// Whether agent `a` may target slot `j` (attack enemy `j`; medivac: heal ally `j`),
    /// with the range test unless `ignore_range`.
    #[inline]
    pub(crate) fn can_target_slot(
        &self,
        st: &SmacState,
        a: usize,
        j: usize,
        ignore_range: bool,
    ) -> bool {
        if self.unit(st, a).weapon == WeaponKind::Heal {
            if j >= self.n || !st.alive[j] || self.unit(st, j).weapon == WeaponKind::Heal {
                return false;
            }
            ignore_range || dist(st, a, j) <= self.unit(st, a).range
        } else {
            let t = self.n + j;
            if j >= self.m || !st.alive[t] {
                return false;
            }
            ignore_range || dist(st, a, t) <= self.shoot_range(st, a)
        }
    }

    /// Available actions of agent `a` into `out` (`[A]`).
    #[cfg(test)]
    pub(crate) fn write_avail(&self, st: &SmacState, a: usize, out: &mut [f32]) {
        let mut obs = vec![0.0; self.layout.obs_dim];
        let mut vis = vec![0.0; self.n];
        let mut state = vec![0.0; self.layout.state_dim];
        self.write_state(st, &mut state);
        self.write_agent(st, a, &state, &mut obs, out, &mut vis);
    }

    /// Observation of agent `a` into `out` (`[O]`); all zeros for a dead agent.
    #[cfg(test)]
    pub(crate) fn write_obs(&self, st: &SmacState, a: usize, out: &mut [f32]) {
        let mut avail = vec![0.0; self.layout.n_actions];
        let mut vis = vec![0.0; self.n];
        let mut state = vec![0.0; self.layout.state_dim];
        self.write_state(st, &mut state);
        self.write_agent(st, a, &state, out, &mut avail, &mut vis);
    }

    /// Type one-hot into `out[..3]`.
    #[inline]
    fn one_hot(s: &UnitStats, out: &mut [f32]) {
        out[s.kind.type_index()] = 1.0;
    }

    /// Relative features `[flag, d/sight, Δx/sight, Δy/sight, h/h_max, (s/s_max), one-hot]`
    /// of a unit seen at offset `(dx, dy)` (squared distance `d2`) into `row`. The unit's own
    /// features `h/h_max, (s/s_max), one-hot` are copied from its state row `own`
    /// (`[h/h_max, …]` with `(s/s_max), one-hot` contiguous from `own[rest]`): the state holds
    /// exactly these quotients, so the copy is bitwise what the division would give.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn write_row(
        flag: bool,
        d2: f32,
        dx: f32,
        dy: f32,
        inv: f32,
        own: &[f32],
        rest: usize,
        row: &mut [f32],
    ) {
        let (head, tail) = row.split_at_mut(5);
        *<&mut [f32; 5]>::try_from(head).expect("five") =
            [f32::from(u8::from(flag)), d2.sqrt() * inv, dx * inv, dy * inv, own[0]];
        let sh = tail.len() - 3;
        if sh == 1 {
            tail[0] = own[rest];
        }
        let hot: &[f32; 3] = own[rest + sh..rest + sh + 3].try_into().expect("one-hot");
        tail[sh..sh + 3].copy_from_slice(hot);
    }

    /// Observation `[O]`, available actions `[A]` and visibility row `[N]` of agent `a`, in
    /// one pass over the units with squared distances; `state` is the global state of `st`
    /// already written by [`Self::write_state`] (the source of the per-unit features).
    pub(crate) fn write_agent(
        &self,
        st: &SmacState,
        a: usize,
        state: &[f32],
        obs: &mut [f32],
        avail: &mut [f32],
        vis: &mut [f32],
    ) {
        obs.fill(0.0);
        avail.fill(0.0);
        vis.fill(0.0);
        if !st.alive[a] {
            avail[0] = 1.0;
            return;
        }
        let lay = &self.layout;
        let (n, m) = (self.n, self.m);
        let me = self.unit(st, a);
        let sight = me.sight;
        let inv = 1.0 / sight;
        let sight2 = sight * sight;
        let medivac = me.weapon == WeaponKind::Heal;
        let shoot = self.shoot_range(st, a);
        let shoot2 = shoot * shoot;
        let masked = self.params.action_mask;
        avail[1] = 1.0;
        for k in 0..4 {
            if self.can_move(st, a, k) {
                obs[k] = 1.0;
                avail[2 + k] = 1.0;
            }
        }
        let (ax, ay) = (st.x[a], st.y[a]);
        let blank = if self.params.faithful_quirks { usize::from(st.blank_upto[a]) } else { 0 };
        let (obs_enemies, rest) = obs[4..].split_at_mut(m * lay.obs_enemy);
        let (obs_allies, own) = rest.split_at_mut((n - 1) * lay.obs_ally);
        let (state_allies, rest) = state.split_at(n * lay.state_ally);
        let state_enemies = &rest[..m * lay.state_enemy];
        let avail_targets = &mut avail[6..];
        let units = st.x[n..n + m].iter().zip(&st.y[n..n + m]).zip(&st.alive[n..n + m]);
        let rows = obs_enemies.chunks_exact_mut(lay.obs_enemy);
        let feats = state_enemies.chunks_exact(lay.state_enemy);
        for (j, (((&ex, &ey), &alive), (row, feat))) in units.zip(rows.zip(feats)).enumerate() {
            if !alive {
                continue;
            }
            let (dx, dy) = (ex - ax, ey - ay);
            let d2 = dx * dx + dy * dy;
            let in_range = d2 <= shoot2;
            if !medivac && (in_range || !masked) {
                avail_targets[j] = 1.0;
            }
            if j < blank || d2 >= sight2 || st.spot_flags[j * n + a] == 0 {
                continue;
            }
            let flag = if medivac { self.can_target_slot(st, a, j, false) } else { in_range };
            Self::write_row(flag, d2, dx, dy, inv, feat, 3, row);
        }
        let units = st.x[..n].iter().zip(&st.y[..n]).zip(&st.alive[..n]);
        let feats = state_allies.chunks_exact(lay.state_ally);
        for (b, (((&bx, &by), &alive), feat)) in units.zip(feats).enumerate() {
            if b == a || !alive {
                continue;
            }
            let slot = b - usize::from(b > a);
            let (dx, dy) = (bx - ax, by - ay);
            let d2 = dx * dx + dy * dy;
            if medivac && (d2 <= shoot2 || !masked) && self.unit(st, b).weapon != WeaponKind::Heal {
                avail_targets[b] = 1.0;
            }
            if d2 >= sight2 {
                continue;
            }
            vis[b] = 1.0;
            let row = &mut obs_allies[slot * lay.obs_ally..(slot + 1) * lay.obs_ally];
            Self::write_row(true, d2, dx, dy, inv, feat, 4, row);
        }
        let mine = &state_allies[a * lay.state_ally..(a + 1) * lay.state_ally];
        own[0] = mine[0];
        if lay.sh == 1 {
            own[1] = mine[4];
        }
        own[1 + lay.sh] = ax / MAP_SIZE;
        own[2 + lay.sh] = ay / MAP_SIZE;
        Self::one_hot(me, &mut own[3 + lay.sh..]);
    }

    /// Global state into `out` (`[S]`).
    pub(crate) fn write_state(&self, st: &SmacState, out: &mut [f32]) {
        out.fill(0.0);
        let lay = &self.layout;
        let centre = MAP_SIZE / 2.0;
        for a in 0..self.n {
            if !st.alive[a] {
                continue;
            }
            let s = self.unit(st, a);
            let row = &mut out[a * lay.state_ally..(a + 1) * lay.state_ally];
            row[0] = st.health[a] / s.health;
            row[1] = if s.weapon == WeaponKind::Heal {
                st.energy[a] / s.cooldown_norm
            } else {
                st.cooldown[a] / s.cooldown_norm
            };
            row[2] = (st.x[a] - centre) / MAP_SIZE;
            row[3] = (st.y[a] - centre) / MAP_SIZE;
            if lay.sh == 1 {
                row[4] = st.shield[a] / shield_norm(s);
            }
            Self::one_hot(s, &mut row[4 + lay.sh..]);
        }
        let base = self.n * lay.state_ally;
        for j in 0..self.m {
            let e = self.n + j;
            if !st.alive[e] {
                continue;
            }
            let s = self.unit(st, e);
            let row = &mut out[base + j * lay.state_enemy..base + (j + 1) * lay.state_enemy];
            row[0] = st.health[e] / s.health;
            row[1] = (st.x[e] - centre) / MAP_SIZE;
            row[2] = (st.y[e] - centre) / MAP_SIZE;
            if lay.sh == 1 {
                row[3] = st.shield[e] / shield_norm(s);
            }
            Self::one_hot(s, &mut row[3 + lay.sh..]);
        }
        let base = base + self.m * lay.state_enemy;
        for a in 0..self.n {
            let act = st.last_action[a] as usize;
            if act < lay.n_actions {
                out[base + a * lay.n_actions + act] = 1.0;
            }
        }
    }

    /// All outputs of the current state.
    pub(crate) fn write_views(&self, st: &SmacState, out: EnvViews<'_>) {
        let (o, na, n) = (self.layout.obs_dim, self.layout.n_actions, self.n);
        // The state first: the observation rows copy their unit features from it.
        self.write_state(st, out.state);
        for a in 0..n {
            self.write_agent(
                st,
                a,
                out.state,
                &mut out.obs[a * o..(a + 1) * o],
                &mut out.avail[a * na..(a + 1) * na],
                &mut out.visible[a * n..(a + 1) * n],
            );
            out.alive[a] = f32::from(u8::from(st.alive[a]));
        }
    }

    /// Whether the spotting flags can differ from plain visibility (otherwise they are
    /// kept all-ones and the pass is skipped).
    fn spotting_matters(&self) -> bool {
        self.params.faithful_quirks || self.params.prob_obs_enemy < 1.0
    }

    /// SMACv2's enemy spotting, run after every step and reset (11): clear flags of dead
    /// enemies and of enemies spotted by dead agents; then, agents in random order, an agent
    /// that sees an untagged enemy becomes its spotter and shares it with each teammate with
    /// probability `prob_obs_enemy`; `blank_upto[a]` = 1 + the highest enemy index not
    /// flagged for `a` (the zeroing bug).
    pub(crate) fn spot_pass(&self, st: &mut SmacState, rng: &mut EnvRng) {
        let (n, m) = (self.n, self.m);
        if !self.spotting_matters() {
            st.spot_flags.fill(1);
            st.blank_upto.fill(0);
            return;
        }
        for j in 0..m {
            if !st.alive[n + j] {
                st.spot_flags[j * n..(j + 1) * n].fill(0);
                st.spot_tag[j] = NO_UNIT;
            }
        }
        for a in 0..n {
            if st.alive[a] {
                continue;
            }
            let mut spotted_any = false;
            for j in 0..m {
                if usize::from(st.spot_tag[j]) == a {
                    st.spot_tag[j] = NO_UNIT;
                    st.spot_flags[j * n..(j + 1) * n].fill(0);
                    spotted_any = true;
                }
            }
            if spotted_any {
                for j in 0..m {
                    st.spot_flags[j * n + a] = 0;
                }
            }
        }
        let mut count = 0;
        for a in 0..n {
            st.update_order[count] = a as u16;
            count += 1;
        }
        for i in (1..count).rev() {
            let j = below(rng, i + 1);
            st.update_order.swap(i, j);
        }
        let p = self.params.prob_obs_enemy;
        for k in 0..count {
            let a = usize::from(st.update_order[k]);
            st.blank_upto[a] = 0;
            if !st.alive[a] {
                continue;
            }
            let sight = self.unit(st, a).sight;
            for j in 0..m {
                if st.spot_tag[j] == NO_UNIT && dist(st, a, n + j) < sight {
                    st.spot_tag[j] = a as u16;
                    for b in 0..n {
                        let share = b == a || p >= 1.0 || rng.random::<f64>() < p;
                        if share {
                            st.spot_flags[j * n + b] = 1;
                        }
                    }
                }
                if st.spot_flags[j * n + a] == 0 {
                    st.blank_upto[a] = (j + 1) as u16;
                }
            }
        }
    }
}
