//! The particle world: entities, soft contact forces and the two integration orders.
//!
//! Entities are stored movable-first (learned agents, then scripted agents), then the
//! immovable landmarks, which is the entity order of MPE2 (`agents + landmarks`). All physics
//! runs in `f64`; observations are cast to `f32` by the tasks.
//!
//! One step (MPE2 `World.step`):
//!
//! (1) `F_i = u_i` — the action force of every movable entity (set by the task),
//! (2) `F_a += f_ab`, `F_b −= f_ab` for every colliding pair `a < b` in entity order, with
//!     `f_ab = K_c · (Δ / ‖Δ‖) · k · softplus(−(‖Δ‖ − d_min) / k)`, `Δ = p_a − p_b`,
//! (3) [`Integration::Explicit`] (MPE2, PettingZoo v3, JaxMARL): `p ← p + v·dt` (old
//!     velocity), then `v ← (1 − d)·v + F·dt`, then `v ← v / ‖v‖ · v_max` when `‖v‖ > v_max`;
//! (3′) [`Integration::SemiImplicit`] (OpenAI MPE, marlbenchmark/on-policy, PettingZoo ≤ v2):
//!     `v ← (1 − d)·v + F·dt`, the same speed cap, then `p ← p + v·dt` (new velocity).

use serde::{Deserialize, Serialize};

/// Simulation time step `dt`.
pub const DT: f64 = 0.1;
/// The largest coordinate or velocity a restored state may hold: the tasks' `f32`
/// observations of differences of such values stay finite.
pub const MAX_COORD: f64 = 1e18;
/// Velocity damping `d` (velocity is multiplied by `1 − d` every step).
pub const DAMPING: f64 = 0.25;
/// Contact force constant `K_c`.
pub const CONTACT_FORCE: f64 = 100.0;
/// Contact margin `k` of the softplus penetration.
pub const CONTACT_MARGIN: f64 = 1e-3;
/// Action sensitivity of agents whose acceleration is unset (Cooperative Navigation).
pub const DEFAULT_SENSITIVITY: f64 = 5.0;
/// With [`Contacts::Cutoff`], pairs separated by more than `d_min + CONTACT_CUTOFF·k` are
/// skipped: their softplus penetration is below `k·e^−40`, i.e. a force below `4.3·10⁻¹⁹` and a
/// velocity change below `4.3·10⁻²⁰` per step. That is under the `f64` resolution of a velocity
/// above about `2·10⁻⁴`; a velocity that is exactly zero (an agent at rest) stays zero where
/// MPE2 gives it such a tiny value (a deliberate, bounded deviation; MPE2 evaluates every pair).
pub const CONTACT_CUTOFF: f64 = 40.0;

/// The order of the velocity and position updates of one step, (3) or (3′).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integration {
    /// (3): position with the old velocity first (MPE2, PettingZoo v3, JaxMARL).
    #[default]
    Explicit,
    /// (3′): velocity first, position with the new velocity (OpenAI MPE, on-policy's copy,
    /// PettingZoo ≤ v2, FACMAC).
    SemiImplicit,
}

/// Which pairs get a contact force.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Contacts {
    /// Pairs beyond `d_min + CONTACT_CUTOFF·k` are skipped (see [`CONTACT_CUTOFF`]): 1.6–4.8×
    /// faster steps than `exact` on `simple_spread` and `simple_tag`, and the same
    /// trajectories down to velocities of `4·10⁻²⁰`.
    #[default]
    Cutoff,
    /// Every colliding pair, as MPE2 evaluates them: trajectories and `f32` observations
    /// bit-identical to MPE2's.
    Exact,
}

/// One pair of colliding entities, precomputed in MPE2's loop order.
#[derive(Debug, Clone, Copy)]
struct Pair {
    a: u32,
    b: u32,
    /// `size_a + size_b`.
    d_min: f64,
    /// `(d_min + CONTACT_CUTOFF·k)²`, or infinite with [`Contacts::Exact`].
    cutoff_sq: f64,
    a_movable: bool,
    b_movable: bool,
}

/// Static description of one world: sizes, collision flags and speed limits.
#[derive(Debug, Clone)]
pub struct World {
    n_movable: usize,
    size: Vec<f64>,
    max_speed: Vec<f64>,
    pairs: Vec<Pair>,
    integration: Integration,
}

/// Plain-data kinematic state of a world.
///
/// # Shapes
/// - `pos`: `[E][2]`, every entity (movable first, then landmarks)
/// - `vel`: `[M][2]`, movable entities only
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldState {
    /// Positions of all entities.
    pub pos: Vec<[f64; 2]>,
    /// Velocities of the movable entities.
    pub vel: Vec<[f64; 2]>,
    /// Per-step force accumulator `[M][2]` (scratch; rebuilt after deserialisation).
    #[serde(skip)]
    pub force: Vec<[f64; 2]>,
}

/// Softplus as numpy's `logaddexp(0, x)`:
///
/// (4) `ln(1 + eˣ)` evaluated as `log1p(eˣ)` for `x < 0` and `x + log1p(e⁻ˣ)` for `x > 0`.
#[inline]
fn logaddexp0(x: f64) -> f64 {
    if x == 0.0 {
        std::f64::consts::LN_2
    } else if x < 0.0 {
        x.exp().ln_1p()
    } else {
        x + (-x).exp().ln_1p()
    }
}

impl World {
    /// A world of `size.len()` entities of which the first `max_speed.len()` are movable.
    ///
    /// `collide[e]` says whether entity `e` takes part in contacts; `max_speed[m]` is the
    /// speed cap of movable entity `m` (`f64::INFINITY` = none).
    pub fn new(
        size: Vec<f64>,
        collide: &[bool],
        max_speed: Vec<f64>,
        integration: Integration,
        contacts: Contacts,
    ) -> Self {
        let n = size.len();
        let n_movable = max_speed.len();
        assert!(n_movable <= n && collide.len() == n, "inconsistent world description");
        let mut pairs = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                let (am, bm) = (a < n_movable, b < n_movable);
                if !collide[a] || !collide[b] || !(am || bm) {
                    continue;
                }
                let d_min = size[a] + size[b];
                let cutoff_sq = match contacts {
                    Contacts::Exact => f64::INFINITY,
                    Contacts::Cutoff => (d_min + CONTACT_CUTOFF * CONTACT_MARGIN).powi(2),
                };
                pairs.push(Pair {
                    a: a as u32,
                    b: b as u32,
                    d_min,
                    cutoff_sq,
                    a_movable: am,
                    b_movable: bm,
                });
            }
        }
        Self { n_movable, size, max_speed, pairs, integration }
    }

    /// Number of entities `E`.
    pub fn n_entities(&self) -> usize {
        self.size.len()
    }

    /// Number of movable entities `M`.
    pub fn n_movable(&self) -> usize {
        self.n_movable
    }

    /// Radius of entity `e`.
    #[inline]
    pub fn size(&self, e: usize) -> f64 {
        self.size[e]
    }

    /// A zeroed state with all buffers allocated.
    pub fn blank_state(&self) -> WorldState {
        WorldState {
            pos: vec![[0.0; 2]; self.n_entities()],
            vel: vec![[0.0; 2]; self.n_movable],
            force: vec![[0.0; 2]; self.n_movable],
        }
    }

    /// Check buffer sizes and finiteness of a deserialised state.
    pub fn validate_state(&self, st: &WorldState) -> Result<(), String> {
        fn in_bounds(x: f64) -> bool {
            x.abs() <= MAX_COORD
        }
        if st.pos.len() != self.n_entities() || st.vel.len() != self.n_movable {
            return Err(format!(
                "expected {} positions and {} velocities, got {} and {}",
                self.n_entities(),
                self.n_movable,
                st.pos.len(),
                st.vel.len()
            ));
        }
        if let Some(x) = st.pos.iter().chain(&st.vel).flatten().find(|x| !in_bounds(**x)) {
            return Err(format!(
                "position or velocity {x} is not finite or exceeds {MAX_COORD:e} in magnitude \
                 (the f32 observations of differences would overflow)"
            ));
        }
        Ok(())
    }

    /// Make sure the force scratch exists (it is not serialised).
    #[inline]
    pub fn prepare(&self, st: &mut WorldState) {
        if st.force.len() != self.n_movable {
            st.force.resize(self.n_movable, [0.0; 2]);
        }
    }

    /// Add the contact forces (2) to `st.force` and integrate, (3) or (3′). The caller has
    /// written the action forces (1) into `st.force` (after [`World::prepare`]).
    pub fn integrate(&self, st: &mut WorldState) {
        self.add_contact_forces(st);
        let (pos, vel, force) = (&mut st.pos, &mut st.vel, &st.force);
        let explicit = self.integration == Integration::Explicit;
        for m in 0..self.n_movable {
            let (p, v, f) = (&mut pos[m], &mut vel[m], force[m]);
            if explicit {
                p[0] += v[0] * DT;
                p[1] += v[1] * DT;
            }
            v[0] *= 1.0 - DAMPING;
            v[1] *= 1.0 - DAMPING;
            // MPE2 divides by the mass (1.0), which is exact.
            v[0] += f[0] * DT;
            v[1] += f[1] * DT;
            let vmax = self.max_speed[m];
            if vmax.is_finite() {
                let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
                if speed > vmax {
                    v[0] = v[0] / speed * vmax;
                    v[1] = v[1] / speed * vmax;
                }
            }
            if !explicit {
                p[0] += v[0] * DT;
                p[1] += v[1] * DT;
            }
        }
    }

    #[inline]
    fn add_contact_forces(&self, st: &mut WorldState) {
        let (pos, force) = (&st.pos, &mut st.force);
        for pair in &self.pairs {
            let (a, b) = (pair.a as usize, pair.b as usize);
            let dx = pos[a][0] - pos[b][0];
            let dy = pos[a][1] - pos[b][1];
            let d2 = dx * dx + dy * dy;
            if d2 > pair.cutoff_sq {
                continue;
            }
            let dist = d2.sqrt();
            if dist == 0.0 {
                // MPE2 divides by zero here (NaN); coincident centres get no force instead.
                continue;
            }
            let pen = logaddexp0(-(dist - pair.d_min) / CONTACT_MARGIN) * CONTACT_MARGIN;
            let fx = CONTACT_FORCE * dx / dist * pen;
            let fy = CONTACT_FORCE * dy / dist * pen;
            if pair.a_movable {
                force[a][0] += fx;
                force[a][1] += fy;
            }
            if pair.b_movable {
                force[b][0] -= fx;
                force[b][1] -= fy;
            }
        }
    }
}

/// Squared distance between two points.
#[inline]
pub fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    dx * dx + dy * dy
}

/// How discrete action indices map to directions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionMapping {
    /// MPE2 / PettingZoo / JaxMARL integer actions: 0 no-op, 1 −x, 2 +x, 3 −y, 4 +y.
    #[default]
    Mpe2,
    /// OpenAI MPE's one-hot vector path (on-policy, MADDPG): 0 no-op, 1 +x, 2 −x, 3 +y, 4 −y.
    Openai,
}

impl ActionMapping {
    /// The MPE2 index of action `a` of this mapping; the map is its own inverse, so it also
    /// turns an MPE2 index into this mapping's index.
    #[inline]
    pub fn to_mpe2(self, a: u32) -> u32 {
        match (self, a) {
            (Self::Openai, 1) => 2,
            (Self::Openai, 2) => 1,
            (Self::Openai, 3) => 4,
            (Self::Openai, 4) => 3,
            _ => a,
        }
    }

    /// Unit direction of action `a` of this mapping.
    #[inline]
    pub fn direction(self, a: u32) -> [f64; 2] {
        action_direction(self.to_mpe2(a))
    }
}

/// Unit direction of discrete action `a` in the MPE2 / PettingZoo mapping:
/// 0 no-op, 1 −x, 2 +x, 3 −y, 4 +y.
#[inline]
pub fn action_direction(a: u32) -> [f64; 2] {
    match a {
        1 => [-1.0, 0.0],
        2 => [1.0, 0.0],
        3 => [0.0, -1.0],
        4 => [0.0, 1.0],
        _ => [0.0, 0.0],
    }
}

/// Number of discrete actions of every particle agent.
pub const N_ACTIONS: usize = 5;

/// Where an entity comes to rest if it applies `u` for one step and then coasts:
///
/// (5) `v₁ = clamp((1 − d)·v + u·dt)`, `p_rest = p + v·dt + v₁·dt / d` (explicit order (3));
/// (5′) `p_rest = p + v₁·dt / d` (semi-implicit order (3′): the first step already moves
/// with `v₁`).
#[inline]
pub fn coast_point(
    p: [f64; 2],
    v: [f64; 2],
    u: [f64; 2],
    vmax: f64,
    integration: Integration,
) -> [f64; 2] {
    let mut v1 = [v[0] * (1.0 - DAMPING) + u[0] * DT, v[1] * (1.0 - DAMPING) + u[1] * DT];
    let s = (v1[0] * v1[0] + v1[1] * v1[1]).sqrt();
    if s > vmax {
        v1 = [v1[0] / s * vmax, v1[1] / s * vmax];
    }
    let k = DT / DAMPING;
    match integration {
        Integration::Explicit => [p[0] + v[0] * DT + v1[0] * k, p[1] + v[1] * DT + v1[1] * k],
        Integration::SemiImplicit => [p[0] + v1[0] * k, p[1] + v1[1] * k],
    }
}

impl World {
    /// The integration order of this world.
    pub fn integration(&self) -> Integration {
        self.integration
    }

    /// The MPE2 index of the discrete action whose coast point (5)/(5′) is closest to
    /// (`toward = true`) or farthest from (`toward = false`) `target`.
    #[inline]
    pub fn steer(
        &self,
        p: [f64; 2],
        v: [f64; 2],
        sensitivity: f64,
        vmax: f64,
        target: [f64; 2],
        toward: bool,
    ) -> u32 {
        let mut best = 0;
        let mut best_score = f64::NEG_INFINITY;
        for a in 0..N_ACTIONS as u32 {
            let d = action_direction(a);
            let u = [d[0] * sensitivity, d[1] * sensitivity];
            let q = coast_point(p, v, u, vmax, self.integration);
            let d2 = dist2(q, target);
            let score = if toward { -d2 } else { d2 };
            if score > best_score {
                best_score = score;
                best = a;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn single(max_speed: f64) -> World {
        World::new(vec![0.15], &[true], vec![max_speed], Integration::Explicit, Contacts::Exact)
    }

    /// A restored state must keep the tasks' `f32` observations finite: `1e39` is a finite
    /// `f64` but not an `f32`; the bound `1e18` leaves differences and squares finite.
    #[test]
    fn restored_states_keep_observations_finite() {
        let w = single(f64::INFINITY);
        let mut s = w.blank_state();
        assert_eq!(w.validate_state(&s), Ok(()));
        for bad in [f64::NAN, f64::INFINITY, 1e39, -1e19] {
            s.pos[0] = [0.0, bad];
            let err = w.validate_state(&s).unwrap_err();
            assert!(err.contains("exceeds 1e18"), "{bad}: {err}");
        }
        s.pos[0] = [MAX_COORD, -MAX_COORD];
        s.vel[0] = [0.0, MAX_COORD];
        assert_eq!(w.validate_state(&s), Ok(()), "the bound itself is accepted");
    }

    #[test]
    fn zero_action_stays_at_rest() {
        let w = single(f64::INFINITY);
        let mut s = w.blank_state();
        s.pos[0] = [0.3, -0.2];
        for _ in 0..10 {
            w.prepare(&mut s);
            s.force[0] = [0.0, 0.0];
            w.integrate(&mut s);
        }
        assert_eq!(s.pos[0], [0.3, -0.2]);
        assert_eq!(s.vel[0], [0.0, 0.0]);
    }

    #[test]
    fn constant_push_reaches_terminal_speed() {
        // Terminal speed F·dt/d = 5·0.1/0.25 = 2.
        let w = single(f64::INFINITY);
        let mut s = w.blank_state();
        for _ in 0..200 {
            w.prepare(&mut s);
            s.force[0] = [5.0, 0.0];
            w.integrate(&mut s);
        }
        assert!((s.vel[0][0] - 2.0).abs() < 1e-9, "{:?}", s.vel[0]);
    }

    #[test]
    fn speed_is_capped() {
        let w = single(1.0);
        let mut s = w.blank_state();
        for _ in 0..100 {
            w.prepare(&mut s);
            s.force[0] = [3.0, 3.0];
            w.integrate(&mut s);
        }
        let v = s.vel[0];
        assert!(((v[0] * v[0] + v[1] * v[1]).sqrt() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn overlapping_agents_push_apart_symmetrically() {
        let w = World::new(
            vec![0.15, 0.15],
            &[true, true],
            vec![f64::INFINITY; 2],
            Integration::Explicit,
            Contacts::Exact,
        );
        let mut s = w.blank_state();
        s.pos = vec![[0.0, 0.0], [0.2, 0.0]];
        w.prepare(&mut s);
        s.force.iter_mut().for_each(|f| *f = [0.0; 2]);
        w.integrate(&mut s);
        // Overlap 0.1 ⇒ force ≈ 100·0.1 = 10 ⇒ Δv ≈ 1.
        assert!((s.vel[0][0] + 1.0).abs() < 1e-3, "{:?}", s.vel);
        assert_eq!(s.vel[0][0], -s.vel[1][0]);
        assert_eq!(s.vel[0][1], 0.0);
    }

    #[test]
    fn integration_orders_differ_in_the_velocity_the_position_uses() {
        // One step from rest under F = (5, 0): v₁ = 0.75·0 + 5·0.1 = 0.5 in both orders; the
        // explicit order moves with the old velocity (0), the semi-implicit one with v₁:
        // p₁ = 0.5·0.1 = 0.05. A second step: v₂ = 0.75·0.5 + 0.5 = 0.875; explicit
        // p₂ = 0 + 0.5·0.1 = 0.05, semi-implicit p₂ = 0.05 + 0.0875 = 0.1375.
        for (integration, p1, p2) in
            [(Integration::Explicit, 0.0, 0.05), (Integration::SemiImplicit, 0.05, 0.1375)]
        {
            let w =
                World::new(vec![0.15], &[true], vec![f64::INFINITY], integration, Contacts::Exact);
            let mut s = w.blank_state();
            let mut xs = Vec::new();
            for _ in 0..2 {
                w.prepare(&mut s);
                s.force[0] = [5.0, 0.0];
                w.integrate(&mut s);
                xs.push(s.pos[0][0]);
            }
            assert!((xs[0] - p1).abs() < 1e-15 && (xs[1] - p2).abs() < 1e-15, "{integration:?}");
            assert!((s.vel[0][0] - 0.875).abs() < 1e-15);
        }
        // The speed cap applies before the semi-implicit position update: F = 30 gives
        // v₁ = 3 capped to 1, p₁ = 0.1.
        let w =
            World::new(vec![0.15], &[true], vec![1.0], Integration::SemiImplicit, Contacts::Exact);
        let mut s = w.blank_state();
        w.prepare(&mut s);
        s.force[0] = [30.0, 0.0];
        w.integrate(&mut s);
        assert_eq!((s.vel[0][0], s.pos[0][0]), (1.0, 0.1));
    }

    #[test]
    fn the_cutoff_drops_only_forces_beyond_it() {
        // Two agents at rest 0.31 apart (d_min 0.3, cutoff at 0.34): both variants push;
        // at 0.35 only the exact world does, by Δv = K_c·k·softplus(−50)·dt ≈ 1.9·10⁻²⁴.
        for (gap, cut_moves) in [(0.31, true), (0.35, false)] {
            let mut v = Vec::new();
            for contacts in [Contacts::Exact, Contacts::Cutoff] {
                let w = World::new(
                    vec![0.15, 0.15],
                    &[true, true],
                    vec![f64::INFINITY; 2],
                    Integration::Explicit,
                    contacts,
                );
                let mut s = w.blank_state();
                s.pos = vec![[0.0, 0.0], [gap, 0.0]];
                w.prepare(&mut s);
                s.force.iter_mut().for_each(|f| *f = [0.0; 2]);
                w.integrate(&mut s);
                v.push(s.vel[0][0]);
            }
            assert!(v[0] < 0.0, "exact contact at {gap}: {v:?}");
            assert_eq!(v[1] < 0.0, cut_moves, "cutoff contact at {gap}: {v:?}");
            if cut_moves {
                assert_eq!(v[0], v[1]);
            } else {
                let want = -CONTACT_FORCE * CONTACT_MARGIN * (-50.0f64).exp() * DT;
                assert!((v[0] / want - 1.0).abs() < 1e-9, "{v:?} vs {want}");
            }
        }
    }

    #[test]
    fn openai_mapping_mirrors_the_mpe2_directions() {
        let m = ActionMapping::Openai;
        assert_eq!(m.direction(1), [1.0, 0.0]);
        assert_eq!(m.direction(2), [-1.0, 0.0]);
        assert_eq!(m.direction(3), [0.0, 1.0]);
        assert_eq!(m.direction(4), [0.0, -1.0]);
        assert_eq!(m.direction(0), [0.0, 0.0]);
        for a in 0..N_ACTIONS as u32 {
            assert_eq!(m.to_mpe2(m.to_mpe2(a)), a);
            assert_eq!(ActionMapping::Mpe2.direction(a), action_direction(a));
        }
    }

    #[test]
    fn softplus_matches_direct_formula() {
        for x in [-30.0, -1.0, -1e-3, 0.0, 1e-3, 2.0, 30.0] {
            let direct = (1.0f64 + f64::exp(x)).ln();
            assert!((logaddexp0(x) - direct).abs() < 1e-12, "{x}");
        }
    }

    #[test]
    fn steer_toward_target_picks_its_direction() {
        let w = single(f64::INFINITY);
        let a = w.steer([0.0, 0.0], [0.0, 0.0], 5.0, f64::INFINITY, [1.0, 0.0], true);
        assert_eq!(a, 2);
        let a = w.steer([0.0, 0.0], [0.0, 0.0], 5.0, f64::INFINITY, [0.0, -1.0], true);
        assert_eq!(a, 3);
        let a = w.steer([0.0, 0.0], [0.0, 0.0], 5.0, f64::INFINITY, [1.0, 0.0], false);
        assert_eq!(a, 1);
    }
}
