//! Episode generation: weighted teams, `surrounded_and_reflect` start positions, spawn
//! de-overlap and SMACv2's agent ordering (SMACv2 `distributions.py`, `init_units`).

use rand::Rng;

use super::Smac;
use super::engine::{MAP_SIZE, below};
use super::state::{NO_UNIT, Order, Outcome, SmacState};
use super::units::{
    ENERGY_REGEN_PER_LOOP, LOOPS_PER_SECOND, MEDIVAC_START_ENERGY, UnitKind, WeaponKind,
};
use crate::rng::EnvRng;

/// Corners `C_k` of the four diagonals of the surrounded layout.
const CORNERS: [(f32, f32); 4] = [(0.0, 0.0), (0.0, 32.0), (32.0, 32.0), (32.0, 0.0)];
/// Inner points `D_k` of the four diagonals (offset 2 from the centre).
const INNER: [(f32, f32); 4] = [(14.0, 14.0), (14.0, 18.0), (18.0, 18.0), (18.0, 14.0)];
/// Half side of the uniform jitter that separates units requested at one point.
const SPAWN_JITTER: f32 = 0.25;
/// Push iterations of the spawn de-overlap pass.
const SPAWN_PUSH_ITERS: usize = 1000;

impl Smac {
    /// One unit type drawn with the configured weights.
    fn draw_kind(&self, rng: &mut EnvRng) -> UnitKind {
        let p = &self.params;
        let mut u = rng.random::<f64>() * self.weight_sum;
        for (k, w) in p.unit_types.iter().zip(&p.weights) {
            if u < *w {
                return *k;
            }
            u -= w;
        }
        // Rounding at the top end: the last type with a positive weight.
        let last = p.weights.iter().rposition(|w| *w > 0.0).unwrap_or(0);
        p.unit_types[last]
    }

    /// Draw `kinds.len()` types i.i.d.; redraw the whole group while it consists of
    /// exception types only (SMACv2 `WeightedTeamsDistribution`).
    pub(crate) fn draw_group(&self, kinds: &mut [UnitKind], rng: &mut EnvRng) {
        loop {
            for k in kinds.iter_mut() {
                *k = self.draw_kind(rng);
            }
            let ex = &self.params.exception_unit_types;
            if ex.is_empty() || !kinds.iter().all(|k| ex.contains(k)) {
                return;
            }
        }
    }

    /// Start a new episode in place (allocation-free).
    pub(crate) fn reset_state(&self, st: &mut SmacState, rng: &mut EnvRng) {
        let (n, m) = (self.n, self.m);
        // Teams: allies, enemy = copy (+ extra group, or truncated).
        self.draw_group(&mut st.kind[..n], rng);
        let common = n.min(m);
        for i in 0..common {
            st.kind[n + i] = st.kind[i];
        }
        if m > n {
            self.draw_group(&mut st.kind[n + n..n + m], rng);
        }
        self.place(st, rng);
        self.init_units(st);
        self.deoverlap_spawn(st, rng);
        self.sort_allies(st);
        self.init_units(st);
        self.init_episode(st, rng);
    }

    /// `surrounded_and_reflect`: `u ~ U[0,1)`, surrounded if `u > p`, else reflect.
    fn place(&self, st: &mut SmacState, rng: &mut EnvRng) {
        let u: f64 = rng.random();
        if u > self.params.start_positions_p {
            self.place_surrounded(st, rng);
        } else {
            self.place_reflect(st, rng);
        }
    }

    /// Reflect: ally `(x, y)`, `x ~ U[0,15)`, `y ~ U[0,32)`; enemy `i` at `(32 − x_i, y_i)`;
    /// extra enemies uniform on `[16,32) × [0,32)`.
    fn place_reflect(&self, st: &mut SmacState, rng: &mut EnvRng) {
        let (n, m) = (self.n, self.m);
        for i in 0..n {
            st.x[i] = rng.random::<f32>() * (MAP_SIZE / 2.0 - 1.0);
            st.y[i] = rng.random::<f32>() * MAP_SIZE;
        }
        for i in 0..m {
            if i < n {
                st.x[n + i] = MAP_SIZE - st.x[i];
                st.y[n + i] = st.y[i];
            } else {
                st.x[n + i] = MAP_SIZE / 2.0 + rng.random::<f32>() * (MAP_SIZE / 2.0);
                st.y[n + i] = rng.random::<f32>() * MAP_SIZE;
            }
        }
    }

    /// Surrounded: allies at the centre; `G ~ U{1..4}` enemy groups on `G` distinct
    /// diagonals, sizes multinomial; each group at `t·D_k + (1−t)·C_k`, `t ~ U[0,1)`.
    fn place_surrounded(&self, st: &mut SmacState, rng: &mut EnvRng) {
        let (n, m) = (self.n, self.m);
        for i in 0..n {
            st.x[i] = MAP_SIZE / 2.0;
            st.y[i] = MAP_SIZE / 2.0;
        }
        let groups = 1 + below(rng, 4);
        let mut diag = [0usize, 1, 2, 3];
        for i in 0..groups {
            let j = i + below(rng, 4 - i);
            diag.swap(i, j);
        }
        let mut sizes = [0usize; 4];
        for _ in 0..m {
            sizes[below(rng, groups)] += 1;
        }
        let mut e = n;
        for g in 0..groups {
            let t: f32 = rng.random();
            let (c, d) = (CORNERS[diag[g]], INNER[diag[g]]);
            let (px, py) = (t * d.0 + (1.0 - t) * c.0, t * d.1 + (1.0 - t) * c.1);
            for _ in 0..sizes[g] {
                st.x[e] = px;
                st.y[e] = py;
                e += 1;
            }
        }
    }

    /// Full health, shields and energy; no orders.
    pub(crate) fn init_units(&self, st: &mut SmacState) {
        for u in 0..self.n + self.m {
            let s = self.unit(st, u);
            st.radius[u] = s.radius;
            st.class[u] = f32::from(s.mover as u8);
            st.health[u] = s.health;
            st.shield[u] = s.shield;
            st.hp_max[u] = s.health;
            st.sh_max[u] = s.shield;
            st.hp_regen[u] = s.regen / LOOPS_PER_SECOND * self.dt;
            st.en_regen[u] =
                if s.weapon == WeaponKind::Heal { ENERGY_REGEN_PER_LOOP * self.dt } else { 0.0 };
            st.energy[u] = if s.weapon == WeaponKind::Heal { MEDIVAC_START_ENERGY } else { 0.0 };
            st.cooldown[u] = 0.0;
            st.shield_delay[u] = 0.0;
            st.alive[u] = true;
            st.set_order(u, Order::Idle);
            st.speed[u] = s.speed_per_loop() * self.dt;
            st.range[u] = s.range;
        }
    }

    /// Stand-in for SC2's placement of co-located units: a small uniform jitter for every
    /// unit asked for at the point of an earlier one (a surrounded group; a unit asked for
    /// at a point of its own stays there, so a reflected enemy mirrors its ally exactly),
    /// then push iterations until no units of one collision class overlap.
    fn deoverlap_spawn(&self, st: &mut SmacState, rng: &mut EnvRng) {
        // From the last unit down, so that the units before `u` still hold their requests.
        for u in (0..self.n + self.m).rev() {
            let (x, y) = (st.x[u], st.y[u]);
            if (0..u).any(|v| st.x[v] == x && st.y[v] == y) {
                st.x[u] += (rng.random::<f32>() * 2.0 - 1.0) * SPAWN_JITTER;
                st.y[u] += (rng.random::<f32>() * 2.0 - 1.0) * SPAWN_JITTER;
            }
        }
        for _ in 0..SPAWN_PUSH_ITERS {
            self.separate(st);
            if !self.any_overlap(st) {
                break;
            }
        }
        st.moved = true;
    }

    /// Whether two units of the same collision class overlap by more than 1 mm:
    /// `|p_i − p_j|² < (r_i + r_j − 10⁻³)²` for some pair `i < j`. Runs on the unit arrays
    /// after [`Self::init_units`] (every unit alive, its class its mover kind), branch-free
    /// over the partners of each unit so that the compiler vectorises it.
    fn any_overlap(&self, st: &SmacState) -> bool {
        let u = self.n + self.m;
        let (x, y, r, class) = (&st.x[..u], &st.y[..u], &st.radius[..u], &st.class[..u]);
        (0..u).any(|i| {
            let (xi, yi, ri, ci) = (x[i], y[i], r[i], class[i]);
            let partners = x[i + 1..].iter().zip(&y[i + 1..]).zip(&r[i + 1..]).zip(&class[i + 1..]);
            partners.fold(false, |hit, (((&xj, &yj), &rj), &cj)| {
                let rs = ri + rj - 1e-3;
                let (dx, dy) = (xj - xi, yj - yi);
                hit | ((cj == ci) & (dx * dx + dy * dy < rs * rs))
            })
        })
    }

    /// Agent ids: allies sorted by (alphabetical `_RL` type id, x, y).
    fn sort_allies(&self, st: &mut SmacState) {
        st.spawn_scratch.clear();
        for a in 0..self.n {
            st.spawn_scratch.push((st.kind[a].sort_rank(), st.x[a], st.y[a], st.kind[a]));
        }
        st.spawn_scratch.sort_unstable_by(|p, q| {
            p.0.cmp(&q.0).then(p.1.total_cmp(&q.1)).then(p.2.total_cmp(&q.2))
        });
        for a in 0..self.n {
            let (_, x, y, k) = st.spawn_scratch[a];
            st.kind[a] = k;
            st.x[a] = x;
            st.y[a] = y;
        }
    }

    /// Counters, reward normaliser, spotting.
    fn init_episode(&self, st: &mut SmacState, rng: &mut EnvRng) {
        st.step = 0;
        st.game_loop = 0;
        st.outcome = Outcome::Running;
        st.damage_dealt = 0.0;
        st.damage_taken = 0.0;
        st.events.clear();
        st.events_dropped = 0;
        st.last_action.fill(u32::MAX);
        for u in 0..self.n + self.m {
            st.prev_hs[u] = st.health[u] + st.shield[u];
            st.prev_alive[u] = true;
        }
        if !(self.params.faithful_quirks && st.max_reward_frozen) {
            st.max_reward = self.max_reward(st);
            st.max_reward_frozen = true;
        }
        st.spot_flags.fill(0);
        st.spot_tag.fill(NO_UNIT);
        self.spot_pass(st, rng);
    }

    /// `max_reward = death_value·M + win + Σ_enemies (h_max + s_max)` (10).
    pub(crate) fn max_reward(&self, st: &SmacState) -> f32 {
        let p = &self.params;
        let hp: f32 = (self.n..self.n + self.m)
            .map(|e| {
                let s = self.unit(st, e);
                s.health + s.shield
            })
            .sum();
        p.reward_death_value * self.m as f32 + p.reward_win + hp
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use crate::rng::{domain, stream};
    use crate::smac::{Race, SmacParams};

    /// The overlap test in plain pair-by-pair form, on the unit table (not the arrays).
    fn overlap_by_pairs(env: &Smac, st: &SmacState) -> bool {
        let u = env.n + env.m;
        (0..u).any(|i| {
            (i + 1..u).any(|j| {
                let (a, b) = (env.unit(st, i), env.unit(st, j));
                let rs = a.radius + b.radius - 1e-3;
                let (dx, dy) = (st.x[j] - st.x[i], st.y[j] - st.y[i]);
                a.mover == b.mover && dx * dx + dy * dy < rs * rs
            })
        })
    }

    #[test]
    fn any_overlap_agrees_with_the_pair_by_pair_test() {
        // Terran 20 v 23 mixes ground units with air medivacs (two collision classes).
        let env = Smac::new("t", SmacParams::preset(Race::Terran, 20, 23)).unwrap();
        let mut st = env.blank_state();
        let mut rng = stream(11, domain::ENV, 0);
        let (mut with, mut without) = (0, 0);
        for case in 0..400 {
            env.reset(&mut st, &mut rng);
            // Squeeze the spawn towards its centre by a varying factor: from heavy overlap to
            // the de-overlapped spawn itself.
            let f = 1.0 - (case % 8) as f32 / 8.0;
            for u in 0..env.n + env.m {
                st.x[u] = 16.0 + (st.x[u] - 16.0) * f;
                st.y[u] = 16.0 + (st.y[u] - 16.0) * f;
            }
            let want = overlap_by_pairs(&env, &st);
            assert_eq!(env.any_overlap(&st), want, "case {case}");
            if want { with += 1 } else { without += 1 }
        }
        assert!(with > 50 && without > 50, "both outcomes exercised: {with} / {without}");
    }

    #[test]
    fn reflect_keeps_allies_left_of_15_mirrors_them_and_puts_extras_on_the_right() {
        let env = Smac::new("p", SmacParams::preset(Race::Protoss, 20, 23)).unwrap();
        let mut st = env.blank_state();
        let mut rng = stream(5, domain::ENV, 0);
        let (mut ally_max, mut extra_min) = (0.0f32, 32.0f32);
        for _ in 0..200 {
            env.place_reflect(&mut st, &mut rng);
            for i in 0..20 {
                let (x, y) = (st.x[i], st.y[i]);
                assert!((0.0..=15.0).contains(&x) && (0.0..32.0).contains(&y), "({x}, {y})");
                assert_eq!(
                    (st.x[20 + i], st.y[20 + i]),
                    (32.0 - x, y),
                    "enemy {i} mirrors ally {i}"
                );
                ally_max = ally_max.max(x);
            }
            for e in 40..43 {
                let (x, y) = (st.x[e], st.y[e]);
                assert!((16.0..32.0).contains(&x) && (0.0..32.0).contains(&y), "({x}, {y})");
                extra_min = extra_min.min(x);
            }
        }
        // The draws fill their ranges: x ~ U[0, 15) and U[16, 32).
        assert!(ally_max > 14.8 && extra_min < 16.5, "{ally_max} {extra_min}");
    }

    #[test]
    fn surrounded_groups_sit_on_distinct_diagonals_between_corner_and_inner_point() {
        use std::f32::consts::SQRT_2;
        let env = Smac::new("p", SmacParams::preset(Race::Protoss, 10, 10)).unwrap();
        let mut st = env.blank_state();
        let mut rng = stream(6, domain::ENV, 0);
        let (mut occupied, mut nearest) = ([0usize; 5], f32::MAX);
        // Episodes by the set of diagonals used (bit k: corner C_k).
        let mut by_set = [0usize; 16];
        for _ in 0..4000 {
            env.place_surrounded(&mut st, &mut rng);
            assert!((0..10).all(|a| st.x[a] == 16.0 && st.y[a] == 16.0), "allies at the centre");
            let mut points: Vec<(f32, f32)> = Vec::new();
            for e in 10..20 {
                if !points.contains(&(st.x[e], st.y[e])) {
                    points.push((st.x[e], st.y[e]));
                }
            }
            let mut diagonals = Vec::new();
            for &(x, y) in &points {
                let (dx, dy) = (x - 16.0, y - 16.0);
                assert!((dx.abs() - dy.abs()).abs() < 1e-4, "({x}, {y}) off the diagonals");
                // t·D + (1 − t)·C lies 2√2 (t → 1) to 16√2 (t = 0) from the centre.
                let r = dx.hypot(dy);
                assert!((2.0 * SQRT_2 - 1e-4..=16.0 * SQRT_2 + 1e-4).contains(&r), "{r}");
                nearest = nearest.min(r);
                let diagonal = match (dx > 0.0, dy > 0.0) {
                    (false, false) => 0,
                    (false, true) => 1,
                    (true, true) => 2,
                    (true, false) => 3,
                };
                assert!(!diagonals.contains(&diagonal), "two groups on one diagonal");
                diagonals.push(diagonal);
            }
            occupied[points.len()] += 1;
            by_set[diagonals.iter().map(|&k| 1 << k).sum::<usize>()] += 1;
        }
        // The diagonals are drawn without replacement, uniformly: each set of 2 (3) of them
        // carries 1/6 (1/4) of the episodes with 2 (3) groups.
        for (size, share) in [(2u32, 1.0 / 6.0), (3, 0.25)] {
            let sets = (0..16usize).filter(|s| s.count_ones() == size);
            let total: usize = sets.clone().map(|s| by_set[s]).sum();
            for s in sets {
                let f = by_set[s] as f64 / total as f64;
                assert!((f - share).abs() < 0.05, "diagonals {s:#06b}: {f} of {total}");
            }
        }
        // G ~ U{1..4} groups with multinomial sizes: 1 to 4 occupied points all occur, about a
        // quarter of the episodes with a single group.
        assert!(occupied[1..].iter().all(|&c| c > 0), "{occupied:?}");
        assert!((800..1200).contains(&occupied[1]), "{occupied:?}");
        assert!(nearest < 2.0 * SQRT_2 + 0.05, "t → 1 reaches the inner point: {nearest}");
    }

    #[test]
    fn unit_types_follow_the_weights() {
        // Zerg: zergling 0.45, baneling 0.10, hydralisk 0.45.
        let env = Smac::new("z", SmacParams::preset(Race::Zerg, 5, 5)).unwrap();
        let mut rng = stream(7, domain::ENV, 0);
        let draws = 20_000;
        let mut counts = [0usize; 3];
        for _ in 0..draws {
            let k = env.draw_kind(&mut rng);
            counts[env.params.unit_types.iter().position(|&t| t == k).unwrap()] += 1;
        }
        // Standard error at most 0.0036: 4 of them.
        for (c, w) in counts.iter().zip(&env.params.weights) {
            assert!((*c as f64 / draws as f64 - w).abs() < 0.015, "{counts:?}");
        }
    }

    #[test]
    fn only_teams_made_entirely_of_exception_types_are_redrawn() {
        // Marine 0.5, medivac 0.5 (the exception type), two units: {marine, medivac} is kept
        // (2/3 of the accepted teams), {medivac, medivac} never.
        let mut p = SmacParams::preset(Race::Terran, 2, 2);
        p.weights = vec![0.5, 0.0, 0.5];
        let env = Smac::new("t", p).unwrap();
        let mut rng = stream(8, domain::ENV, 0);
        let mut kinds = [UnitKind::Marine; 2];
        let mut mixed = 0;
        for _ in 0..300 {
            env.draw_group(&mut kinds, &mut rng);
            let medivacs = kinds.iter().filter(|&&k| k == UnitKind::Medivac).count();
            assert!(medivacs < 2, "an all-medivac team");
            mixed += usize::from(medivacs == 1);
        }
        assert!((150..250).contains(&mixed), "{mixed} of 300");
    }

    #[test]
    fn the_extra_enemies_of_20_vs_23_are_drawn_as_a_group_of_their_own() {
        // Marauder 0.5, medivac 0.5: the 3 extra enemies are never all medivacs (1/8 of the raw
        // draws), they are redrawn every episode, and no marine (weight 0) appears.
        let mut p = SmacParams::preset(Race::Terran, 20, 23);
        p.weights = vec![0.0, 0.5, 0.5];
        let env = Smac::new("t", p).unwrap();
        let mut st = env.blank_state();
        let mut rng = stream(9, domain::ENV, 0);
        let mut medivacs_seen = 0;
        for _ in 0..100 {
            env.reset(&mut st, &mut rng);
            let extra = &st.kind[40..43];
            assert!(!extra.contains(&UnitKind::Marine), "{extra:?}");
            let medivacs = extra.iter().filter(|&&k| k == UnitKind::Medivac).count();
            assert!(medivacs < 3, "an all-medivac extra group");
            medivacs_seen += medivacs;
        }
        assert!(medivacs_seen > 50, "{medivacs_seen}");
    }
}
