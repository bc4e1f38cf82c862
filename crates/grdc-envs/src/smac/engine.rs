//! The per-game-loop combat engine: orders, movement, weapons, regeneration, collisions.
//!
//! One agent step is `step_mul` (8) game loops. In every loop the opponent may issue orders,
//! then every living unit is updated once, in a fresh random order (sequential resolution:
//! a unit killed earlier in the loop does not act), and finally overlapping units of the same
//! collision class are pushed apart and clamped to the map.

use rand::{Rng, RngCore};

use super::Smac;
use super::state::{Event, EventKind, NO_UNIT, Order, SmacState};
use super::units::{
    ACQUIRE_RANGE, BANELING_BURST_RADIUS, BIOLOGICAL, ENERGY_REGEN_PER_LOOP, HEAL_PER_ENERGY,
    HEAL_PER_LOOP, LANCE_HALF_LENGTH, LANCE_HALF_WIDTH, LOOPS_PER_SECOND, MEDIVAC_MAX_ENERGY,
    MIN_HIT_DAMAGE, SHIELD_REGEN_DELAY_LOOPS, SHIELD_REGEN_PER_LOOP, UnitKind, UnitStats,
    WeaponKind,
};
use crate::rng::EnvRng;

/// Side length of the square map, cells.
pub const MAP_SIZE: f32 = 32.0;
/// Tolerance of the in-range test after a unit closed in exactly to its range.
const RANGE_EPS: f32 = 1e-4;

/// Uniform integer in `0..n` (multiply-shift; `n ≥ 1`).
#[inline]
pub(crate) fn below(rng: &mut EnvRng, n: usize) -> usize {
    ((u64::from(rng.next_u32()) * n as u64) >> 32) as usize
}

/// Centre distance of units `a` and `b`.
#[inline]
pub(crate) fn dist(st: &SmacState, a: usize, b: usize) -> f32 {
    let dx = st.x[b] - st.x[a];
    let dy = st.y[b] - st.y[a];
    (dx * dx + dy * dy).sqrt()
}

impl Smac {
    /// Static data of unit `u`.
    #[inline]
    pub(crate) fn unit(&self, st: &SmacState, u: usize) -> &UnitStats {
        &self.table[usize::from(u >= self.n)][st.kind[u] as usize]
    }

    /// Index range of the units opposing `u`.
    #[inline]
    pub(crate) fn foes(&self, u: usize) -> std::ops::Range<usize> {
        if u < self.n { self.n..self.n + self.m } else { 0..self.n }
    }

    /// Index range of `u`'s own side.
    #[inline]
    pub(crate) fn friends(&self, u: usize) -> std::ops::Range<usize> {
        if u < self.n { 0..self.n } else { self.n..self.n + self.m }
    }

    /// Edge-to-edge gap of `a` and `b`: (2) `g = |p_a − p_b| − r_a − r_b`.
    #[inline]
    pub(crate) fn gap(&self, st: &SmacState, a: usize, b: usize) -> f32 {
        dist(st, a, b) - self.unit(st, a).radius - self.unit(st, b).radius
    }

    /// Translate the agents' actions into orders (SMACv2 `get_agent_action`).
    pub(crate) fn apply_actions(&self, st: &mut SmacState, actions: &[u32]) {
        let amount = self.params.move_amount;
        for (a, &act) in actions.iter().enumerate().take(self.n) {
            st.last_action[a] = act;
            if !st.alive[a] {
                continue;
            }
            let (x, y) = (st.x[a], st.y[a]);
            st.order[a] = match act {
                0 => st.order[a],
                1 => Order::Idle,
                2 => Order::Move { x, y: y + amount },
                3 => Order::Move { x, y: y - amount },
                4 => Order::Move { x: x + amount, y },
                5 => Order::Move { x: x - amount, y },
                _ => self.target_order(st, a, act as usize - 6),
            };
        }
    }

    /// The order produced by "attack enemy j" (medivac: "heal ally j").
    fn target_order(&self, st: &SmacState, a: usize, j: usize) -> Order {
        let s = self.unit(st, a);
        if s.weapon == WeaponKind::Heal {
            if j >= self.n || !st.alive[j] || self.unit(st, j).weapon == WeaponKind::Heal {
                return st.order[a];
            }
            if !self.params.action_mask && dist(st, a, j) > s.range {
                return st.order[a];
            }
            return Order::Heal { target: j as u16 };
        }
        let t = self.n + j;
        if j >= self.m || !st.alive[t] {
            return st.order[a];
        }
        if !self.params.action_mask && dist(st, a, t) > self.shoot_range(st, a) {
            // EPO: out of range, nothing is sent; the previous order continues.
            return st.order[a];
        }
        if !s.can_target(self.unit(st, t)) {
            // SC2 rejects the command (e.g. a ground-only weapon on a medivac): the unit idles.
            return Order::Idle;
        }
        Order::Attack { target: t as u16 }
    }

    /// SMACv2 shoot range of unit `u` (mask and attackable feature).
    #[inline]
    pub(crate) fn shoot_range(&self, st: &SmacState, u: usize) -> f32 {
        let s = self.unit(st, u);
        if s.weapon == WeaponKind::Heal {
            s.range
        } else {
            s.range.max(self.params.min_attack_range)
        }
    }

    /// Simulate one engine tick of `tick_loops` game loops (1 by default); `loop_in_step` is
    /// the index of its first loop inside the agent step.
    pub(crate) fn game_loop(&self, st: &mut SmacState, loop_in_step: u32, rng: &mut EnvRng) {
        self.opponent.issue_orders(self, st, loop_in_step, rng);
        let total = st.n_units_total();
        let order = &mut st.update_order[..total];
        let mut count = 0;
        for (u, &alive) in st.alive[..total].iter().enumerate() {
            if alive {
                order[count] = u as u16;
                count += 1;
            }
        }
        let order = &mut order[..count];
        for i in (1..count).rev() {
            let j = below(rng, i + 1);
            order.swap(i, j);
        }
        // The common part of every update runs on equal-length slices; the rare rest (firing,
        // healing, acquiring a target) on the whole state, then the slices are taken again.
        let mut k = 0;
        while k < count {
            let rest = {
                let mut h = Hot::new(st, count);
                let mut rest = None;
                while k < count {
                    let u = usize::from(h.list[k]);
                    k += 1;
                    if h.alive[u] {
                        let r = self.update_common(&mut h, u);
                        if r != Rest::Done {
                            rest = Some((u, r));
                            break;
                        }
                    }
                }
                rest
            };
            if let Some((u, r)) = rest {
                self.update_rest(st, u, r, rng);
            }
        }
        // Exact skip: with nobody moved and no push left over, the pass would change nothing.
        if st.moved || st.pushed {
            self.separate(st);
        }
        st.moved = false;
        st.game_loop += self.params.tick_loops;
    }

    /// Static data of unit `u` of kind `kind`.
    #[inline]
    fn stats_of(&self, kind: UnitKind, u: usize) -> &UnitStats {
        &self.table[usize::from(u >= self.n)][kind as usize]
    }

    /// The common part of one unit's update for one loop: regeneration, cooldown, and the
    /// current order up to the point where it needs more than [`Hot`] (firing, healing, target
    /// acquisition), which is returned for [`Self::update_rest`].
    #[inline]
    fn update_common(&self, h: &mut Hot<'_>, u: usize) -> Rest {
        let s = self.stats_of(h.kind[u], u);
        let (sd, sh, hp, en) =
            (&mut h.shield_delay[u], &mut h.shield[u], &mut h.health[u], &mut h.energy[u]);
        self.regenerate(s, sd, sh, hp, en);
        let cooldown = h.cooldown[u];
        if cooldown > 0.0 {
            h.cooldown[u] = (cooldown - self.dt).max(0.0);
        }
        let order = h.order[u];
        if order == Order::Idle && u >= self.n && self.opponent.auto_acquire() {
            return Rest::Acquire;
        }
        match order {
            Order::Idle => Rest::Done,
            Order::Move { x, y } => {
                let step = (s.speed_per_loop() * self.dt).min(f32::INFINITY);
                if walk(&mut h.x[u], &mut h.y[u], h.moved, x, y, step) {
                    h.order[u] = Order::Idle;
                }
                Rest::Done
            }
            // Attack: fire when the gap is within range and the weapon is ready, else chase.
            Order::Attack { target } => {
                let t = usize::from(target);
                if !h.alive[t] {
                    h.order[u] = Order::Idle;
                    return Rest::Done;
                }
                let reach = s.range + h.radius[u] + h.radius[t];
                let (dx, dy) = (h.x[t] - h.x[u], h.y[t] - h.y[u]);
                let d2 = dx * dx + dy * dy;
                let lim = reach + RANGE_EPS;
                if d2 <= lim * lim {
                    return if h.cooldown[u] <= 0.0 { Rest::Fire(t) } else { Rest::Done };
                }
                let (tx, ty) = (h.x[t], h.y[t]);
                let step = (s.speed_per_loop() * self.dt).min(d2.sqrt() - reach);
                walk(&mut h.x[u], &mut h.y[u], h.moved, tx, ty, step);
                Rest::Done
            }
            Order::Heal { target } => Rest::Heal(usize::from(target)),
        }
    }

    /// The rest of a unit update left by [`Self::update_common`].
    fn update_rest(&self, st: &mut SmacState, u: usize, rest: Rest, rng: &mut EnvRng) {
        match rest {
            Rest::Done => {}
            Rest::Fire(t) => self.fire(st, u, t, rng),
            Rest::Heal(t) => self.heal(st, u, t),
            Rest::Acquire => {
                let order = self.acquire(st, u);
                st.order[u] = order;
                self.follow_order(st, u, order, rng);
            }
        }
    }

    /// Carry out `order` of unit `u` for one loop.
    fn follow_order(&self, st: &mut SmacState, u: usize, order: Order, rng: &mut EnvRng) {
        let s = self.unit(st, u);
        match order {
            Order::Idle => {}
            Order::Move { x, y } => {
                if self.walk_to(st, u, s, x, y, f32::INFINITY) {
                    st.order[u] = Order::Idle;
                }
            }
            Order::Attack { target } => self.attack(st, u, s, usize::from(target), rng),
            Order::Heal { target } => self.heal(st, u, usize::from(target)),
        }
    }

    /// Shield regeneration after the delay (3), zerg regeneration (4), medivac energy (5):
    /// (3) `s ← min(s + 2/16, s_max)` once 160 loops passed without damage;
    /// (4) `h ← min(h + 0.2734/16, h_max)`; (5) `e ← min(e + 0.5625/16, 200)`.
    /// The unit's `shield_delay`, `shield`, `health` and `energy` are passed in.
    #[inline]
    pub(crate) fn regenerate(
        &self,
        s: &UnitStats,
        shield_delay: &mut f32,
        shield: &mut f32,
        health: &mut f32,
        energy: &mut f32,
    ) {
        if s.shield > 0.0 {
            if *shield_delay > 0.0 {
                *shield_delay = (*shield_delay - self.dt).max(0.0);
            } else if *shield < s.shield {
                *shield = (*shield + SHIELD_REGEN_PER_LOOP * self.dt).min(s.shield);
            }
        }
        if s.regen > 0.0 && *health < s.health {
            *health = (*health + s.regen / LOOPS_PER_SECOND * self.dt).min(s.health);
        }
        if s.weapon == WeaponKind::Heal && *energy < MEDIVAC_MAX_ENERGY {
            *energy = (*energy + ENERGY_REGEN_PER_LOOP * self.dt).min(MEDIVAC_MAX_ENERGY);
        }
    }

    /// Move `u` toward `(x, y)` by at most one loop of speed and at most `max_len`;
    /// returns whether the point was reached (`s`: the static data of `u`).
    fn walk_to(
        &self,
        st: &mut SmacState,
        u: usize,
        s: &UnitStats,
        x: f32,
        y: f32,
        max_len: f32,
    ) -> bool {
        let step = (s.speed_per_loop() * self.dt).min(max_len);
        walk(&mut st.x[u], &mut st.y[u], &mut st.moved, x, y, step)
    }

    /// Attack order: fire when the gap is within range and the weapon is ready, else chase.
    fn attack(&self, st: &mut SmacState, u: usize, s: &UnitStats, t: usize, rng: &mut EnvRng) {
        if !st.alive[t] {
            st.order[u] = Order::Idle;
            return;
        }
        let range = s.range;
        let reach = range + st.radius[u] + st.radius[t];
        let (dx, dy) = (st.x[t] - st.x[u], st.y[t] - st.y[u]);
        let d2 = dx * dx + dy * dy;
        let lim = reach + RANGE_EPS;
        if d2 <= lim * lim {
            if st.cooldown[u] <= 0.0 {
                self.fire(st, u, t, rng);
            }
        } else {
            let (tx, ty) = (st.x[t], st.y[t]);
            self.walk_to(st, u, s, tx, ty, d2.sqrt() - reach);
        }
    }

    /// Heal order (6): `Δh = min(9/16, h_max − h, 3·energy)`, energy `−= Δh/3`; ends at full
    /// health.
    fn heal(&self, st: &mut SmacState, u: usize, t: usize) {
        let max = self.unit(st, t).health;
        if !st.alive[t] || st.health[t] >= max {
            st.order[u] = Order::Idle;
            return;
        }
        let range = self.unit(st, u).range;
        let g = self.gap(st, u, t);
        if g <= range + RANGE_EPS {
            let amount = (HEAL_PER_LOOP * self.dt)
                .min(max - st.health[t])
                .min(st.energy[u] * HEAL_PER_ENERGY);
            if amount > 0.0 {
                st.health[t] += amount;
                st.energy[u] -= amount / HEAL_PER_ENERGY;
                let e = Event {
                    game_loop: st.game_loop,
                    kind: EventKind::Heal,
                    src: u as u16,
                    dst: t as u16,
                    amount,
                };
                st.push_event(e);
            }
        } else {
            let (tx, ty) = (st.x[t], st.y[t]);
            self.walk_to(st, u, self.unit(st, u), tx, ty, g - range);
        }
    }

    /// Fire `u`'s weapon at `t` and restart the cooldown with SC2's −1…+2 loop jitter (7):
    /// `c ← T + U[−1, 2)`.
    fn fire(&self, st: &mut SmacState, u: usize, t: usize, rng: &mut EnvRng) {
        let s = *self.unit(st, u);
        match s.weapon {
            WeaponKind::Single => {
                let d = s.hit_damage(self.unit(st, t));
                for _ in 0..s.hits {
                    self.hit(st, u, t, d, EventKind::Shot);
                }
            }
            WeaponKind::Lance => self.fire_lance(st, u, t, &s),
            WeaponKind::Burst => {
                self.burst(st, u, &s);
                return;
            }
            WeaponKind::Heal => return,
        }
        st.cooldown[u] = s.cooldown_loops() + rng.random::<f32>() * 3.0 - 1.0;
    }

    /// Colossus Thermal Lances: every hit lands on the target and on the foes' ground units
    /// whose edge is within the segment of half length 1.4 through the target,
    /// perpendicular to the firing direction (8).
    fn fire_lance(&self, st: &mut SmacState, u: usize, t: usize, s: &UnitStats) {
        let (fx, fy) = {
            let dx = st.x[t] - st.x[u];
            let dy = st.y[t] - st.y[u];
            let d = (dx * dx + dy * dy).sqrt().max(1e-6);
            (dx / d, dy / d)
        };
        let (tx, ty) = (st.x[t], st.y[t]);
        for v in self.foes(u) {
            if !st.alive[v] {
                continue;
            }
            let vs = *self.unit(st, v);
            let kind = if v == t {
                EventKind::Shot
            } else {
                if vs.air {
                    continue;
                }
                let (rx, ry) = (st.x[v] - tx, st.y[v] - ty);
                let along = -rx * fy + ry * fx;
                let across = rx * fx + ry * fy;
                let off = along - along.clamp(-LANCE_HALF_LENGTH, LANCE_HALF_LENGTH);
                if (off * off + across * across).sqrt() > vs.radius + LANCE_HALF_WIDTH {
                    continue;
                }
                EventKind::Splash
            };
            let d = s.hit_damage(&vs);
            for _ in 0..s.hits {
                self.hit(st, u, v, d, kind);
            }
        }
    }

    /// Baneling burst: every foe ground unit whose edge is within 2.2 of the baneling
    /// takes one hit; the baneling dies.
    fn burst(&self, st: &mut SmacState, u: usize, s: &UnitStats) {
        for v in self.foes(u) {
            if !st.alive[v] {
                continue;
            }
            let vs = *self.unit(st, v);
            if vs.air || dist(st, u, v) > BANELING_BURST_RADIUS + vs.radius {
                continue;
            }
            self.hit(st, u, v, s.hit_damage(&vs), EventKind::Burst);
        }
        self.kill(st, u);
    }

    /// One hit of `damage` from `src` on `dst` (9): shields absorb first; the overflow is
    /// reduced by armour and taken from health (a hit that meets no shield does at least
    /// 0.5). Restarts the shield delay.
    pub(crate) fn hit(
        &self,
        st: &mut SmacState,
        src: usize,
        dst: usize,
        damage: f32,
        kind: EventKind,
    ) {
        if !st.alive[dst] {
            return;
        }
        let s = self.unit(st, dst);
        let (armor, max_shield) = (s.armor, s.shield);
        if max_shield > 0.0 {
            st.shield_delay[dst] = SHIELD_REGEN_DELAY_LOOPS;
        }
        let dealt = if st.shield[dst] >= damage {
            st.shield[dst] -= damage;
            damage
        } else {
            let absorbed = st.shield[dst];
            st.shield[dst] = 0.0;
            // The 0.5 floor applies to hits on life; an overflow is only reduced by armour.
            let floor = if absorbed > 0.0 { 0.0 } else { MIN_HIT_DAMAGE };
            let life = (damage - absorbed - armor).max(floor).min(st.health[dst]);
            st.health[dst] -= life;
            absorbed + life
        };
        if src < self.n {
            st.damage_dealt += dealt;
        } else if dst < self.n {
            st.damage_taken += dealt;
        }
        st.push_event(Event {
            game_loop: st.game_loop,
            kind,
            src: src as u16,
            dst: dst as u16,
            amount: dealt,
        });
        if st.health[dst] <= 0.0 {
            self.kill(st, dst);
        }
    }

    /// Remove a unit: health and shield 0, position frozen, order cleared.
    pub(crate) fn kill(&self, st: &mut SmacState, u: usize) {
        st.alive[u] = false;
        st.class[u] = -1.0;
        st.health[u] = 0.0;
        st.shield[u] = 0.0;
        st.order[u] = Order::Idle;
    }

    /// SC2 behaviour of an idle enemy: a weapon unit attacks the nearest targetable ally whose
    /// edge is within `max(range, 5)`; a medivac heals the nearest damaged biological ground
    /// friend within sight.
    pub(crate) fn acquire(&self, st: &SmacState, u: usize) -> Order {
        let s = self.unit(st, u);
        let mut best = NO_UNIT;
        let mut best_d = f32::INFINITY;
        if s.weapon == WeaponKind::Heal {
            for v in self.friends(u) {
                let vs = self.unit(st, v);
                if v == u || !st.alive[v] || vs.air || vs.attributes & BIOLOGICAL == 0 {
                    continue;
                }
                if st.health[v] >= vs.health {
                    continue;
                }
                let d = dist(st, u, v);
                if d < s.sight && d < best_d {
                    best_d = d;
                    best = v as u16;
                }
            }
            return if best == NO_UNIT { Order::Idle } else { Order::Heal { target: best } };
        }
        let reach = s.range.max(ACQUIRE_RANGE);
        for v in self.foes(u) {
            if !st.alive[v] || !s.can_target(self.unit(st, v)) {
                continue;
            }
            let g = self.gap(st, u, v);
            if g <= reach && g < best_d {
                best_d = g;
                best = v as u16;
            }
        }
        if best == NO_UNIT { Order::Idle } else { Order::Attack { target: best } }
    }

    /// Push apart overlapping living units of the same collision class, then clamp everyone
    /// to the map (14): every overlapping pair moves apart by half its overlap each, along
    /// the line of centres, all pairs evaluated on the same positions (as SMAX does):
    /// `Δp_i = −Σ_j ½ (r_i + r_j − d_ij)⁺ (p_j − p_i)/d_ij`.
    ///
    /// The units are copied into contiguous x-sorted arrays (insertion sort, linear when the
    /// order changes little between loops); each unit scans only the x-window that can touch
    /// it (see [`collide`]).
    pub(crate) fn separate(&self, st: &mut SmacState) {
        let u_total = st.n_units_total();
        // Dead units stay in the arrays with class −1, which never collides.
        let count = u_total;
        let padded = count + LANES;
        let sweep = &mut st.sweep[..count];
        let (x, y) = (&mut st.x[..count], &mut st.y[..count]);
        let (radius, class, alive) = (&st.radius[..count], &st.class[..count], &st.alive[..count]);
        let (sc_x, sc_y) = (&mut st.sc_x[..padded], &mut st.sc_y[..padded]);
        let (sc_r, sc_m) = (&mut st.sc_r[..padded], &mut st.sc_m[..padded]);
        let (sc_px, sc_py) = (&mut st.sc_px[..padded], &mut st.sc_py[..padded]);
        // Gathered in the previous x order, then sorted by x together (contiguous keys).
        for (k, &u) in sweep.iter().enumerate() {
            let u = usize::from(u);
            (sc_x[k], sc_y[k], sc_r[k], sc_m[k]) = (x[u], y[u], radius[u], class[u]);
        }
        let (kx, ky) = (&mut sc_x[..count], &mut sc_y[..count]);
        sort_by_x(sweep, kx, ky, &mut sc_r[..count], &mut sc_m[..count]);
        // Sentinels after the units let every window be a whole number of lanes.
        sc_x[count..].fill(1e6);
        sc_y[count..].fill(1e6);
        sc_r[count..].fill(0.0);
        sc_m[count..].fill(-1.0);
        sc_px.fill(0.0);
        sc_py.fill(0.0);
        collide(sc_x, sc_y, sc_r, sc_m, sc_px, sc_py, count, st.r_max);
        let mut pushed = false;
        for (k, &u) in sweep.iter().enumerate() {
            let u = usize::from(u);
            if alive[u] {
                let (px, py) = (sc_px[k], sc_py[k]);
                pushed |= px != 0.0 || py != 0.0;
                x[u] = (sc_x[k] + px).clamp(0.0, MAP_SIZE);
                y[u] = (sc_y[k] + py).clamp(0.0, MAP_SIZE);
            }
        }
        st.pushed = pushed;
    }
}

/// Move the point `(px, py)` toward `(x, y)` by at most `step`; returns whether it was
/// reached; sets `moved` when it moved.
#[inline]
fn walk(px: &mut f32, py: &mut f32, moved: &mut bool, x: f32, y: f32, step: f32) -> bool {
    let dx = x - *px;
    let dy = y - *py;
    let d = (dx * dx + dy * dy).sqrt();
    *moved |= d > 0.0 && step > 0.0;
    if d <= step {
        *px = x;
        *py = y;
        true
    } else {
        *px += dx / d * step;
        *py += dy / d * step;
        false
    }
}

/// The per-unit arrays that the common part of a unit update reads and writes, as slices of
/// one length (the compiler then checks a unit index once, not once per array).
struct Hot<'a> {
    /// The shuffled update order of this loop.
    list: &'a [u16],
    kind: &'a [UnitKind],
    alive: &'a [bool],
    radius: &'a [f32],
    x: &'a mut [f32],
    y: &'a mut [f32],
    health: &'a mut [f32],
    shield: &'a mut [f32],
    energy: &'a mut [f32],
    cooldown: &'a mut [f32],
    shield_delay: &'a mut [f32],
    order: &'a mut [Order],
    moved: &'a mut bool,
}

impl<'a> Hot<'a> {
    /// The slices of `st`, with the first `count` entries of the update order.
    fn new(st: &'a mut SmacState, count: usize) -> Self {
        let u = st.n_units_total();
        Self {
            list: &st.update_order[..count],
            kind: &st.kind[..u],
            alive: &st.alive[..u],
            radius: &st.radius[..u],
            x: &mut st.x[..u],
            y: &mut st.y[..u],
            health: &mut st.health[..u],
            shield: &mut st.shield[..u],
            energy: &mut st.energy[..u],
            cooldown: &mut st.cooldown[..u],
            shield_delay: &mut st.shield_delay[..u],
            order: &mut st.order[..u],
            moved: &mut st.moved,
        }
    }
}

/// What is left of a unit update after [`Smac::update_common`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rest {
    /// Nothing.
    Done,
    /// An idle enemy acquires a target, then follows the new order.
    Acquire,
    /// Fire at this unit.
    Fire(usize),
    /// Follow the heal order on this unit.
    Heal(usize),
}

/// Stable insertion sort of the rows `(order, x, y, r, m)` by `x` (ties keep their previous
/// order; linear when the order changed little since the last call). The permutation is that
/// of sorting `order` by the keys `x`, whatever other columns ride along.
fn sort_by_x(order: &mut [u16], x: &mut [f32], y: &mut [f32], r: &mut [f32], m: &mut [f32]) {
    let n = order.len();
    let (x, y, r, m) = (&mut x[..n], &mut y[..n], &mut r[..n], &mut m[..n]);
    for i in 1..n {
        let kx = x[i];
        // Already in place (the usual case): nothing moves.
        if x[i - 1] > kx {
            let (key, ky, kr, km) = (order[i], y[i], r[i], m[i]);
            let mut k = i;
            while k > 0 && x[k - 1] > kx {
                (order[k], x[k], y[k]) = (order[k - 1], x[k - 1], y[k - 1]);
                (r[k], m[k]) = (r[k - 1], m[k - 1]);
                k -= 1;
            }
            (order[k], x[k], y[k], r[k], m[k]) = (key, kx, ky, kr, km);
        }
    }
}

/// Lanes of the pair-term accumulators (the summation order of (14)).
pub(crate) const LANES: usize = 8;

/// `1 + 2⁻²⁰`: margin of the squared-distance pre-test of [`collide`].
const PRETEST_MARGIN: f32 = 1.0 + 1.0 / 1_048_576.0;

/// Pair pushes of the first `count` entries of x-sorted arrays (sentinel-padded by
/// [`LANES`]) added into `px`/`py` (14). Dispatches to an AVX2 build when the CPU has it;
/// both builds evaluate the same IEEE operations in the same order, so results are identical.
#[allow(clippy::too_many_arguments)]
fn collide(
    xs: &[f32],
    ys: &[f32],
    rr: &[f32],
    ms: &[f32],
    px: &mut [f32],
    py: &mut [f32],
    count: usize,
    r_max: f32,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { collide_avx2(xs, ys, rr, ms, px, py, count, r_max) };
            return;
        }
    }
    collide_body(xs, ys, rr, ms, px, py, count, r_max, screen);
}

/// [`collide_body`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn collide_avx2(
    xs: &[f32],
    ys: &[f32],
    rr: &[f32],
    ms: &[f32],
    px: &mut [f32],
    py: &mut [f32],
    count: usize,
    r_max: f32,
) {
    // The closure inherits this function's AVX2 feature.
    let simd =
        |x: &Chunk, y: &Chunk, r: &Chunk, m: &Chunk, me: [f32; 4]| screen_avx2(x, y, r, m, me);
    collide_body(xs, ys, rr, ms, px, py, count, r_max, simd);
}

/// One chunk of [`LANES`] window slots.
type Chunk = [f32; LANES];

/// Bit `l` set when slot `l` may touch unit `me = [x, y, r, class]`: same class,
/// `d² ≤ (r + r_l)² (1 + 2⁻²⁰)` and `d² > 10⁻¹²`.
#[inline(always)]
fn screen(x: &Chunk, y: &Chunk, r: &Chunk, m: &Chunk, me: [f32; 4]) -> u32 {
    let [xi, yi, ri, mi] = me;
    let mut mask = 0u32;
    for l in 0..LANES {
        let dx = x[l] - xi;
        let dy = y[l] - yi;
        let d2 = dx * dx + dy * dy;
        let s = ri + r[l];
        let near = (m[l] == mi) & (d2 <= s * s * PRETEST_MARGIN) & (d2 > 1e-12);
        mask |= u32::from(near) << l;
    }
    mask
}

/// [`screen`] with AVX2 vectors (the same IEEE operations, lane by lane).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn screen_avx2(x: &Chunk, y: &Chunk, r: &Chunk, m: &Chunk, me: [f32; 4]) -> u32 {
    use std::arch::x86_64::{
        _CMP_EQ_OQ, _CMP_GT_OQ, _CMP_LE_OQ, _mm256_add_ps, _mm256_and_ps, _mm256_cmp_ps,
        _mm256_loadu_ps, _mm256_movemask_ps, _mm256_mul_ps, _mm256_set1_ps, _mm256_sub_ps,
    };
    let [xi, yi, ri, mi] = me;
    // SAFETY: every chunk holds exactly 8 contiguous f32 (unaligned loads).
    let (vx, vy, vr, vm) = unsafe {
        (
            _mm256_loadu_ps(x.as_ptr()),
            _mm256_loadu_ps(y.as_ptr()),
            _mm256_loadu_ps(r.as_ptr()),
            _mm256_loadu_ps(m.as_ptr()),
        )
    };
    let dx = _mm256_sub_ps(vx, _mm256_set1_ps(xi));
    let dy = _mm256_sub_ps(vy, _mm256_set1_ps(yi));
    let d2 = _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy));
    let s = _mm256_add_ps(_mm256_set1_ps(ri), vr);
    let lim = _mm256_mul_ps(_mm256_mul_ps(s, s), _mm256_set1_ps(PRETEST_MARGIN));
    let same = _mm256_cmp_ps::<_CMP_EQ_OQ>(vm, _mm256_set1_ps(mi));
    let close = _mm256_cmp_ps::<_CMP_LE_OQ>(d2, lim);
    let apart = _mm256_cmp_ps::<_CMP_GT_OQ>(d2, _mm256_set1_ps(1e-12));
    _mm256_movemask_ps(_mm256_and_ps(_mm256_and_ps(same, close), apart)) as u32
}

/// Every unit `i` against the forward window `j ∈ (i, i + w)` of units that can touch it
/// (`x_j < x_i + r_i + r_max`, padded to whole [`LANES`]): the pair term
/// `t_ij = ½ (r_i + r_j − d)⁺ (p_j − p_i)/d` (same class, `d > 0`) is subtracted from unit
/// `i` and added to unit `j`. Unit `i`'s own terms are summed in `LANES` accumulators (window
/// slot `k` into lane `k mod LANES`, lanes added by [`tree_sum`]).
///
/// Each chunk of `LANES` slots is first screened branch-free into a bit mask of possible
/// contacts; only those get the exact term. A screened-out pair's term is `±0`, and adding
/// `±0` to a sum that starts at `+0` never changes it, so the result is bitwise that of
/// summing every slot. The screen `d² ≤ (r_i + r_j)² (1 + 2⁻²⁰)` only drops pairs with
/// `d ≥ r_i + r_j` even after rounding (the margin exceeds the two roundings of its right
/// side), which have no overlap. A one-chunk window (the usual case) is screened before any
/// accumulator is set up, and skipped without a possible contact.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn collide_body(
    xs: &[f32],
    ys: &[f32],
    rr: &[f32],
    ms: &[f32],
    px: &mut [f32],
    py: &mut [f32],
    count: usize,
    r_max: f32,
    screen: impl Fn(&Chunk, &Chunk, &Chunk, &Chunk, [f32; 4]) -> u32,
) {
    // Equal, known lengths let the compiler drop the per-access bounds checks.
    let padded = xs.len();
    let (ys, rr, ms) = (&ys[..padded], &rr[..padded], &ms[..padded]);
    let (px, py) = (&mut px[..padded], &mut py[..padded]);
    let count = count.min(padded.saturating_sub(LANES));
    let mut hi = 0;
    for i in 0..count {
        let mi = ms[i];
        if mi < 0.0 {
            continue;
        }
        let (xi, yi, ri) = (xs[i], ys[i], rr[i]);
        let reach = xi + ri + r_max;
        hi = hi.max(i + 1);
        while hi < count && xs[hi] < reach {
            hi += 1;
        }
        let lo = i + 1;
        let len = (hi - lo).div_ceil(LANES) * LANES;
        let me = [xi, yi, ri, mi];
        if len == 0 {
            continue;
        }
        let mut ax = [0.0f32; LANES];
        let mut ay = [0.0f32; LANES];
        let mut touched = false;
        if len == LANES {
            // The common one-chunk window, without the iterator set-up; nothing to do without a
            // possible contact.
            let w = lo..lo + LANES;
            let (x, y) = (as_chunk(&xs[w.clone()]), as_chunk(&ys[w.clone()]));
            let r = as_chunk(&rr[w.clone()]);
            let mask = screen(x, y, r, as_chunk(&ms[w.clone()]), me);
            if mask == 0 {
                continue;
            }
            let (cpx, cpy) = (&mut px[w.clone()], &mut py[w]);
            touched = chunk_terms(x, y, r, mask, me, (&mut ax, &mut ay), (cpx, cpy));
        } else {
            let (px_win, py_win) = (&mut px[lo..lo + len], &mut py[lo..lo + len]);
            let window = xs[lo..lo + len]
                .chunks_exact(LANES)
                .zip(ys[lo..lo + len].chunks_exact(LANES))
                .zip(rr[lo..lo + len].chunks_exact(LANES))
                .zip(ms[lo..lo + len].chunks_exact(LANES))
                .zip(px_win.chunks_exact_mut(LANES).zip(py_win.chunks_exact_mut(LANES)));
            for ((((x, y), r), m), (cpx, cpy)) in window {
                let (x, y, r, m) = (as_chunk(x), as_chunk(y), as_chunk(r), as_chunk(m));
                let mask = screen(x, y, r, m, me);
                if mask != 0 {
                    touched |= chunk_terms(x, y, r, mask, me, (&mut ax, &mut ay), (cpx, cpy));
                }
            }
        }
        // Without a contact every lane is +0 and subtracting +0 changes nothing.
        if touched {
            px[i] -= tree_sum(&ax);
            py[i] -= tree_sum(&ay);
        }
    }
}

/// The exact pair terms (14) of the screened slots `mask` of one chunk against unit
/// `me = [x, y, r, class]`: `t = ½ (r_i + r_j − d)⁺ (p_j − p_i)/d` added to the lane
/// accumulators `acc` of unit `i` and to the chunk's pushes `push`, lanes in ascending order;
/// returns whether any slot touched.
#[inline(always)]
fn chunk_terms(
    x: &Chunk,
    y: &Chunk,
    r: &Chunk,
    mut mask: u32,
    me: [f32; 4],
    (ax, ay): (&mut Chunk, &mut Chunk),
    (px, py): (&mut [f32], &mut [f32]),
) -> bool {
    let [xi, yi, ri, _] = me;
    let (px, py) = (&mut px[..LANES], &mut py[..LANES]);
    let mut touched = false;
    while mask != 0 {
        let l = mask.trailing_zeros() as usize & (LANES - 1);
        mask &= mask - 1;
        let dx = x[l] - xi;
        let dy = y[l] - yi;
        let d2 = dx * dx + dy * dy;
        let d = d2.sqrt() + 1e-12;
        let overlap = ri + r[l] - d;
        if overlap > 0.0 {
            let f = 0.5 * overlap / d;
            let (tx, ty) = (dx * f, dy * f);
            touched = true;
            ax[l] += tx;
            ay[l] += ty;
            px[l] += tx;
            py[l] += ty;
        }
    }
    touched
}

/// A slice of exactly [`LANES`] values as a chunk.
#[inline(always)]
fn as_chunk(v: &[f32]) -> &Chunk {
    v.try_into().expect("whole chunk")
}

/// Pairwise sum of the lanes, `((a0 + a4) + (a2 + a6)) + ((a1 + a5) + (a3 + a7))`: three
/// dependent additions instead of seven, in a fixed order.
#[inline(always)]
fn tree_sum(a: &[f32; LANES]) -> f32 {
    let h = [a[0] + a[4], a[1] + a[5], a[2] + a[6], a[3] + a[7]];
    (h[0] + h[2]) + (h[1] + h[3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{domain, stream};

    /// The kernel's exact contact test of slot `l` (the `overlap > 0` branch of (14)).
    fn contact(x: &Chunk, y: &Chunk, r: &Chunk, m: &Chunk, me: [f32; 4], l: usize) -> bool {
        let [xi, yi, ri, mi] = me;
        let (dx, dy) = (x[l] - xi, y[l] - yi);
        let d2 = dx * dx + dy * dy;
        let d = d2.sqrt() + 1e-12;
        m[l] == mi && d2 > 1e-12 && ri + r[l] - d > 0.0
    }

    #[test]
    fn screen_keeps_every_contact_and_simd_agrees() {
        let mut rng = stream(3, domain::ENV, 0);
        let mut kept = 0;
        for case in 0..4000 {
            let me = [rng.random::<f32>() * 32.0, rng.random::<f32>() * 32.0, 0.375, 0.0];
            let (mut x, mut y, mut r, mut m) =
                ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
            for l in 0..LANES {
                r[l] = 0.375 + rng.random::<f32>() * 0.625;
                m[l] = f32::from(u8::from(rng.random::<f32>() < 0.2));
                let a = rng.random::<f32>() * std::f32::consts::TAU;
                // Mostly near the touching distance, where rounding decides.
                let d =
                    (me[2] + r[l]) * (1.0 + (rng.random::<f32>() - 0.5) * 1e-5 * (case % 7) as f32);
                x[l] = me[0] + d * a.cos();
                y[l] = me[1] + d * a.sin();
            }
            let mask = screen(&x, &y, &r, &m, me);
            for l in 0..LANES {
                if contact(&x, &y, &r, &m, me, l) {
                    assert!(mask & (1 << l) != 0, "case {case} lane {l}: contact screened out");
                    kept += 1;
                }
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                let simd = unsafe { screen_avx2(&x, &y, &r, &m, me) };
                assert_eq!(simd, mask, "case {case}");
            }
        }
        assert!(kept > 1000, "too few contacts exercised: {kept}");
    }
}
