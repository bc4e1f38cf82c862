//! The plain-data state of one episode: structure-of-arrays over all units.
//!
//! Units are indexed allies first (`0..N`, agent ids), then enemies (`N..N+M`, creation
//! order). Every vector has its final length from `Smac::blank_state` on, so steps
//! and resets never allocate. The vectors that the branch-free per-unit phases of a game
//! loop work on (positions, health, shields, energy, timers, alive flags, orders, per-unit
//! constants and the movement plan) are padded with dead units to a whole number of 8-lane chunks.

use serde::{Deserialize, Serialize};

use super::Smac;
use super::engine::MAP_MAX;
use super::units::{
    self, ENERGY_REGEN_PER_LOOP, LOOPS_PER_SECOND, MEDIVAC_MAX_ENERGY, Race,
    SHIELD_REGEN_DELAY_LOOPS, UnitKind, UnitStats, WeaponKind,
};
use crate::env::Env;

/// Sentinel for "no unit".
pub const NO_UNIT: u16 = u16::MAX;

/// The current order of a unit (SC2 orders replace each other; they are never queued).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Order {
    /// No order: allies stand still; enemies acquire targets by themselves.
    Idle,
    /// Walk to a point; the order ends when it is reached.
    Move {
        /// Target x.
        x: f32,
        /// Target y.
        y: f32,
    },
    /// Chase and hit a unit until it dies.
    Attack {
        /// Unit index.
        target: u16,
    },
    /// Heal a unit until its health is full (medivac).
    Heal {
        /// Unit index.
        target: u16,
    },
}

/// What happened in an [`Event`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A weapon hit its target.
    Shot,
    /// A colossus lance hit a unit next to its target.
    Splash,
    /// A baneling burst hit a unit.
    Burst,
    /// A medivac healed a unit.
    Heal,
}

/// One combat event of the last step (for replays).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Game loop of the event.
    pub game_loop: u32,
    /// Kind.
    pub kind: EventKind,
    /// Acting unit.
    pub src: u16,
    /// Affected unit.
    pub dst: u16,
    /// Health + shield removed (or health restored).
    pub amount: f32,
}

/// [`SmacState::ord_kind`] of [`Order::Idle`].
pub const ORDER_IDLE: u8 = 0;
/// [`SmacState::ord_kind`] of [`Order::Move`].
pub const ORDER_MOVE: u8 = 1;
/// [`SmacState::ord_kind`] of [`Order::Attack`].
pub const ORDER_ATTACK: u8 = 2;
/// [`SmacState::ord_kind`] of [`Order::Heal`].
pub const ORDER_HEAL: u8 = 3;

/// How the episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Still running.
    Running,
    /// All enemies dead (Terran: only enemy medivacs left) while allies live.
    Won,
    /// All allies dead (Terran: only ally medivacs left).
    Lost,
    /// Both sides wiped out in the same step.
    Draw,
    /// The step limit was reached.
    Timeout,
}

/// Mutable state of one episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SmacState {
    /// Agent steps taken in this episode.
    pub step: u32,
    /// Game loops simulated in this episode.
    pub game_loop: u32,
    /// Result so far.
    pub outcome: Outcome,
    /// Unit type `[U]`.
    pub kind: Vec<UnitKind>,
    /// Centre x `[U]`, cells.
    pub x: Vec<f32>,
    /// Centre y `[U]`, cells.
    pub y: Vec<f32>,
    /// Health `[U]`.
    pub health: Vec<f32>,
    /// Shield `[U]`.
    pub shield: Vec<f32>,
    /// Medivac energy `[U]`.
    pub energy: Vec<f32>,
    /// Remaining weapon cooldown `[U]`, game loops.
    pub cooldown: Vec<f32>,
    /// Remaining shield-regeneration delay `[U]`, game loops.
    pub shield_delay: Vec<f32>,
    /// Alive flags `[U]`.
    pub alive: Vec<bool>,
    /// Radius `[U]` (copied from the unit data at spawn).
    pub radius: Vec<f32>,
    /// Collision class `[U]` (ground 0, walker 1, air 2); −1 exactly for the dead (and the
    /// padding), so the per-unit phases read `class ≥ 0` as the alive flag.
    pub class: Vec<f32>,
    /// Maximum health `[U]` (copied from the unit data at spawn).
    pub hp_max: Vec<f32>,
    /// Maximum shield `[U]` (0 for non-Protoss).
    pub sh_max: Vec<f32>,
    /// Life regenerated per tick `[U]` (zerg; 0 for the others).
    pub hp_regen: Vec<f32>,
    /// Energy regenerated per tick `[U]` (medivac; 0 for the others).
    pub en_regen: Vec<f32>,
    /// Some unit moved in the current loop (collisions must be resolved).
    pub moved: bool,
    /// The last collision pass pushed some unit (another pass is needed).
    pub pushed: bool,
    /// Kind of every unit's current order `[U]` ([`ORDER_IDLE`], [`ORDER_MOVE`],
    /// [`ORDER_ATTACK`], [`ORDER_HEAL`]); read and write whole orders with
    /// [`SmacState::order`] and [`SmacState::set_order`].
    pub ord_kind: Vec<u8>,
    /// Target unit of every attack or heal order `[U]` (the unit itself for other orders).
    pub ord_target: Vec<u16>,
    /// Point x of every move order `[U]`.
    pub ord_x: Vec<f32>,
    /// Point y of every move order `[U]`.
    pub ord_y: Vec<f32>,
    /// Walking distance per tick `[U]` (from the unit data at spawn).
    pub speed: Vec<f32>,
    /// Weapon (heal) range, edge to edge `[U]` (from the unit data at spawn).
    pub range: Vec<f32>,
    /// Health + shield at the start of the step `[U]` (reward).
    pub prev_hs: Vec<f32>,
    /// Alive flags at the start of the step `[U]` (reward).
    pub prev_alive: Vec<bool>,
    /// Last action of every agent `[N]` (`u32::MAX` = none yet).
    pub last_action: Vec<u32>,
    /// Scratch: the units that fire or heal in the current tick, then shuffled into their
    /// random resolution order; also the random agent order of the spotting pass `[U]`.
    pub update_order: Vec<u16>,
    /// Scratch: destination x of each unit's movement in the current tick `[U]`.
    pub mv_x: Vec<f32>,
    /// Scratch: destination y of each unit's movement in the current tick `[U]`.
    pub mv_y: Vec<f32>,
    /// Scratch: longest step of each unit in the current tick (0: it stands) `[U]`.
    pub mv_step: Vec<f32>,
    /// Scratch: 1.0 where the movement follows a move order, which ends on arrival `[U]`.
    pub mv_end: Vec<f32>,
    /// A unit died in the current tick (movement plans toward it are dropped).
    pub killed: bool,
    /// Collision scratch: push x `[U]`, lane-padded.
    pub sc_px: Vec<f32>,
    /// Collision scratch: push y `[U]`, lane-padded.
    pub sc_py: Vec<f32>,
    /// Combat events of the last step (capacity fixed at creation).
    pub events: Vec<Event>,
    /// Events of the last step that did not fit into `events`.
    pub events_dropped: u32,
    /// Spotting flags `[M, N]`: enemy `e` is marked as observed for agent `a`.
    pub spot_flags: Vec<u8>,
    /// Spotter of every enemy `[M]` ([`NO_UNIT`] = none).
    pub spot_tag: Vec<u16>,
    /// Per agent `[N]`: enemy rows below this index are blanked (SMACv2's zeroing bug).
    pub blank_upto: Vec<u16>,
    /// Scratch for sorting allies at spawn `[N]`: (rank, x, y, type).
    pub spawn_scratch: Vec<(u8, f32, f32, UnitKind)>,
    /// Reward normaliser `max_reward` of this episode.
    pub max_reward: f32,
    /// Whether `max_reward` has been fixed by a first episode (faithful quirk).
    pub max_reward_frozen: bool,
    /// Health + shield removed from enemies by allies in this episode.
    pub damage_dealt: f32,
    /// Health + shield removed from allies by enemies in this episode.
    pub damage_taken: f32,
}

impl SmacState {
    /// A state for `n` allies and `m` enemies with every buffer allocated.
    pub fn blank(n: usize, m: usize) -> Self {
        let u = n + m;
        // The arrays of the branch-free per-unit phases hold whole chunks of lanes; the
        // padding units are dead and stand still.
        let up = u.next_multiple_of(super::engine::LANES);
        Self {
            step: 0,
            game_loop: 0,
            outcome: Outcome::Running,
            kind: vec![UnitKind::Marine; u],
            x: vec![0.0; up],
            y: vec![0.0; up],
            health: vec![0.0; up],
            shield: vec![0.0; up],
            energy: vec![0.0; up],
            cooldown: vec![0.0; up],
            shield_delay: vec![0.0; up],
            alive: vec![false; up],
            radius: vec![0.0; up],
            class: vec![-1.0; up],
            hp_max: vec![0.0; up],
            sh_max: vec![0.0; up],
            hp_regen: vec![0.0; up],
            en_regen: vec![0.0; up],
            moved: true,
            pushed: true,
            ord_kind: vec![ORDER_IDLE; up],
            ord_target: (0..up as u16).collect(),
            ord_x: vec![0.0; up],
            ord_y: vec![0.0; up],
            speed: vec![0.0; up],
            range: vec![0.0; up],
            prev_hs: vec![0.0; u],
            prev_alive: vec![false; u],
            last_action: vec![u32::MAX; n],
            update_order: (0..u as u16).collect(),
            mv_x: vec![0.0; up],
            mv_y: vec![0.0; up],
            mv_step: vec![0.0; up],
            mv_end: vec![0.0; up],
            killed: false,
            sc_px: vec![0.0; up],
            sc_py: vec![0.0; up],
            events: Vec::with_capacity(event_capacity(u)),
            events_dropped: 0,
            spot_flags: vec![0; m * n],
            spot_tag: vec![NO_UNIT; m],
            blank_upto: vec![0; n],
            spawn_scratch: Vec::with_capacity(n),
            max_reward: 1.0,
            max_reward_frozen: false,
            damage_dealt: 0.0,
            damage_taken: 0.0,
        }
    }

    /// Number of units.
    pub fn n_units_total(&self) -> usize {
        self.kind.len()
    }

    /// The current order of unit `u`.
    pub fn order(&self, u: usize) -> Order {
        let target = self.ord_target[u];
        match self.ord_kind[u] {
            ORDER_MOVE => Order::Move { x: self.ord_x[u], y: self.ord_y[u] },
            ORDER_ATTACK => Order::Attack { target },
            ORDER_HEAL => Order::Heal { target },
            _ => Order::Idle,
        }
    }

    /// Give unit `u` the order `o` (it replaces the current one).
    pub fn set_order(&mut self, u: usize, o: Order) {
        let (kind, target, x, y) = match o {
            Order::Idle => (ORDER_IDLE, u as u16, 0.0, 0.0),
            Order::Move { x, y } => (ORDER_MOVE, u as u16, x, y),
            Order::Attack { target } => (ORDER_ATTACK, target, 0.0, 0.0),
            Order::Heal { target } => (ORDER_HEAL, target, 0.0, 0.0),
        };
        (self.ord_kind[u], self.ord_target[u], self.ord_x[u], self.ord_y[u]) = (kind, target, x, y);
    }

    /// Check that this state (read back from a snapshot) fits the scenario whose blank state
    /// is `blank` with `n_actions` actions: every buffer has `blank`'s length, every unit
    /// index, order and last action is in range, every value is finite, the padding units
    /// are dead and a unit is alive exactly where its collision class says so. A state that
    /// passes steps without indexing out of bounds.
    ///
    /// It also holds every value to the range the engine keeps it in, as far as the sizes
    /// tell without the parameters ([`Smac::check_state`] adds the checks that need them):
    /// the units are of one race; each unit's spawn constants (radius, maximum health and
    /// shield, range, collision class) are those of its kind and side; its per-tick constants
    /// (walking distance, life and energy regeneration) are those of one engine tick of 1 to
    /// [`MAX_STEP_MUL`] game loops, the same for every unit; a living unit has health in
    /// `(0, max]` and a dead one none (the engine kills a unit exactly when its health
    /// reaches 0); shields, energy, cooldowns and the shield delay lie within their kind's
    /// ranges; the units stand on the map (`[0, MAP_MAX]`); orders are ones the engine gives
    /// (the dead idle, an attack on a foe the weapon can hit, a heal of a friend);
    /// `game_loop` is `step` times a whole number of ticks; events lie in the past, the
    /// spotting flags are 0 or 1 and the spotters live.
    pub fn check_fits(&self, blank: &SmacState, n_actions: usize) -> Result<(), String> {
        self.check_lengths(blank)?;
        let (u, n, m) = (self.kind.len(), self.last_action.len(), self.spot_tag.len());
        let up = self.x.len();
        let index = |what: &str, i: usize, v: usize, limit: usize| -> Result<(), String> {
            if v < limit { Ok(()) } else { Err(format!("{what}[{i}] = {v} is not below {limit}")) }
        };
        for (i, (&k, &t)) in self.ord_kind.iter().zip(&self.ord_target).enumerate() {
            index("ord_kind", i, usize::from(k), usize::from(ORDER_HEAL) + 1)?;
            let targets_unit = k == ORDER_ATTACK || k == ORDER_HEAL;
            index("ord_target", i, usize::from(t), if targets_unit { u } else { up })?;
        }
        for (i, &v) in self.update_order.iter().enumerate() {
            index("update_order", i, usize::from(v), u)?;
        }
        for (i, &v) in self.spot_tag.iter().enumerate().filter(|&(_, &v)| v != NO_UNIT) {
            index("spot_tag", i, usize::from(v), n)?;
        }
        for (i, &v) in self.blank_upto.iter().enumerate() {
            index("blank_upto", i, usize::from(v), m + 1)?;
        }
        for (i, &a) in self.last_action.iter().enumerate().filter(|&(_, &a)| a != u32::MAX) {
            index("last_action", i, a as usize, n_actions)?;
        }
        for (i, e) in self.events.iter().enumerate() {
            index("events.src", i, usize::from(e.src), u)?;
            index("events.dst", i, usize::from(e.dst), u)?;
        }
        if self.events.len() > event_capacity(u) {
            return Err(format!(
                "{} events, more than the {} a step records",
                self.events.len(),
                event_capacity(u)
            ));
        }
        self.check_values(u)?;
        self.check_units()?;
        let tick = self.tick_loops()?;
        self.check_orders()?;
        self.check_episode(tick)
    }

    /// The length part of [`SmacState::check_fits`].
    fn check_lengths(&self, blank: &SmacState) -> Result<(), String> {
        macro_rules! lengths {
            ($($field:ident),* $(,)?) => {
                [$((stringify!($field), self.$field.len(), blank.$field.len())),*]
            };
        }
        let lengths = lengths!(
            kind,
            x,
            y,
            health,
            shield,
            energy,
            cooldown,
            shield_delay,
            alive,
            radius,
            class,
            hp_max,
            sh_max,
            hp_regen,
            en_regen,
            ord_kind,
            ord_target,
            ord_x,
            ord_y,
            speed,
            range,
            prev_hs,
            prev_alive,
            last_action,
            update_order,
            mv_x,
            mv_y,
            mv_step,
            mv_end,
            sc_px,
            sc_py,
            spot_flags,
            spot_tag,
            blank_upto,
        );
        match lengths.iter().find(|(_, got, want)| got != want) {
            Some((name, got, want)) => Err(format!("`{name}` holds {got} values, expected {want}")),
            None => Ok(()),
        }
    }

    /// The value part of [`SmacState::check_fits`] for `u` units.
    fn check_values(&self, u: usize) -> Result<(), String> {
        let floats: [(&str, &[f32]); 25] = [
            ("x", &self.x),
            ("y", &self.y),
            ("health", &self.health),
            ("shield", &self.shield),
            ("energy", &self.energy),
            ("cooldown", &self.cooldown),
            ("shield_delay", &self.shield_delay),
            ("radius", &self.radius),
            ("class", &self.class),
            ("hp_max", &self.hp_max),
            ("sh_max", &self.sh_max),
            ("hp_regen", &self.hp_regen),
            ("en_regen", &self.en_regen),
            ("ord_x", &self.ord_x),
            ("ord_y", &self.ord_y),
            ("speed", &self.speed),
            ("range", &self.range),
            ("prev_hs", &self.prev_hs),
            ("mv_x", &self.mv_x),
            ("mv_y", &self.mv_y),
            ("mv_step", &self.mv_step),
            ("mv_end", &self.mv_end),
            ("sc_px", &self.sc_px),
            ("sc_py", &self.sc_py),
            (
                "max_reward, damage_dealt, damage_taken",
                &[self.max_reward, self.damage_dealt, self.damage_taken],
            ),
        ];
        for (name, values) in floats {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(format!("`{name}` holds a non-finite value at index {i}"));
            }
        }
        if self.max_reward <= 0.0 {
            return Err(format!("max_reward = {} is not positive", self.max_reward));
        }
        for (i, (&alive, &class)) in self.alive.iter().zip(&self.class).enumerate() {
            if alive && i >= u {
                return Err(format!("padding unit {i} is alive"));
            }
            if alive != (class >= 0.0) {
                return Err(format!("unit {i}: alive = {alive} but collision class {class}"));
            }
        }
        Ok(())
    }

    /// Number of allies `N` (agents).
    fn n_allies(&self) -> usize {
        self.last_action.len()
    }

    /// The static data of unit `u`: its kind's, as an ally or an enemy.
    fn stats_of(&self, u: usize) -> UnitStats {
        units::stats(self.kind[u], u >= self.n_allies())
    }

    /// The race of most units (the scenario's, when only some were edited).
    fn race(&self) -> Race {
        let count = |r: Race| self.kind.iter().filter(|k| k.race() == r).count();
        let races = [Race::Protoss, Race::Terran, Race::Zerg];
        races.into_iter().max_by_key(|&r| count(r)).expect("three races")
    }

    /// Unit `u` as messages name it, e.g. `unit 7 (enemy hydralisk)`.
    fn who(&self, u: usize) -> String {
        let side = if u < self.n_allies() { "ally" } else { "enemy" };
        format!("unit {u} ({side} {})", self.kind[u].name())
    }

    /// The per-unit part of [`SmacState::check_fits`]: one race, the spawn constants of each
    /// unit's kind, and its health, shield, energy, timers, position and step-start record
    /// ([`SmacState::check_vitals`]).
    fn check_units(&self) -> Result<(), String> {
        let race = self.race();
        for u in 0..self.n_units_total() {
            let k = self.kind[u];
            if k.race() != race {
                return Err(format!(
                    "kind[{u}] = {}, a {} unit among {} ones: the units of a scenario are of \
                     one race",
                    k.name(),
                    k.race().name(),
                    race.name()
                ));
            }
            let s = self.stats_of(u);
            let class = if self.alive[u] { f32::from(s.mover as u8) } else { -1.0 };
            let spawn = [
                ("radius", self.radius[u], s.radius),
                ("hp_max", self.hp_max[u], s.health),
                ("sh_max", self.sh_max[u], s.shield),
                ("range", self.range[u], s.range),
                ("class", self.class[u], class),
            ];
            if let Some((field, got, want)) = spawn.iter().find(|(_, got, want)| got != want) {
                return Err(format!("{}: {field} = {got}, expected {want}", self.who(u)));
            }
            self.check_vitals(u, &s)?;
        }
        Ok(())
    }

    /// Health, shield, energy, cooldown, shield delay, position and the step-start record of
    /// unit `u` (of static data `s`), each within the range the engine keeps it in.
    fn check_vitals(&self, u: usize, s: &UnitStats) -> Result<(), String> {
        let who = || self.who(u);
        let (health, shield) = (self.health[u], self.shield[u]);
        if self.alive[u] && !(health > 0.0 && health <= s.health) {
            return Err(format!(
                "{} is alive with health {health}, outside (0, {}]",
                who(),
                s.health
            ));
        }
        if !self.alive[u] && (health != 0.0 || shield != 0.0) {
            return Err(format!(
                "{} is dead with health {health} and shield {shield}: a dead unit has neither",
                who()
            ));
        }
        let heals = s.weapon == WeaponKind::Heal;
        let cooldown_max =
            if s.cooldown > 0.0 { s.cooldown_loops() + COOLDOWN_JITTER_MAX } else { 0.0 };
        let delay_max = if s.shield > 0.0 { SHIELD_REGEN_DELAY_LOOPS } else { 0.0 };
        let ranges = [
            ("shield", shield, 0.0, s.shield),
            ("energy", self.energy[u], if heals { -ENERGY_SLACK } else { 0.0 }, energy_max(s)),
            ("cooldown", self.cooldown[u], 0.0, cooldown_max),
            ("shield_delay", self.shield_delay[u], 0.0, delay_max),
            ("x", self.x[u], 0.0, MAP_MAX),
            ("y", self.y[u], 0.0, MAP_MAX),
            (
                "prev_hs",
                self.prev_hs[u],
                0.0,
                if self.prev_alive[u] { s.health + s.shield } else { 0.0 },
            ),
        ];
        if let Some((field, v, lo, hi)) = ranges.iter().find(|(_, v, lo, hi)| !(lo <= v && v <= hi))
        {
            return Err(format!("{}: {field} = {v} is outside [{lo}, {hi}]", who()));
        }
        if self.alive[u] && !self.prev_alive[u] {
            return Err(format!("{} is alive but was dead at the start of the step", who()));
        }
        Ok(())
    }

    /// The engine tick (`tick_loops`, 1 to [`MAX_STEP_MUL`] game loops) that the units'
    /// per-tick constants were computed for at spawn: every unit's walking distance, life
    /// and energy regeneration per tick are its kind's rates per game loop times that tick,
    /// as `Smac::init_units` computes them, bit for bit.
    pub fn tick_loops(&self) -> Result<u32, String> {
        let s = self.stats_of(0);
        let tick = (1..=MAX_STEP_MUL)
            .find(|&t| self.speed[0] == s.speed_per_loop() * t as f32)
            .ok_or_else(|| {
                format!(
                    "{}: speed = {} is not the walk of one tick ({} per game loop times 1 to \
                     {MAX_STEP_MUL} loops)",
                    self.who(0),
                    self.speed[0],
                    s.speed_per_loop()
                )
            })?;
        let dt = tick as f32;
        for u in 0..self.n_units_total() {
            let s = self.stats_of(u);
            let en_regen =
                if s.weapon == WeaponKind::Heal { ENERGY_REGEN_PER_LOOP * dt } else { 0.0 };
            let per_tick = [
                ("speed", self.speed[u], s.speed_per_loop() * dt),
                ("hp_regen", self.hp_regen[u], s.regen / LOOPS_PER_SECOND * dt),
                ("en_regen", self.en_regen[u], en_regen),
            ];
            if let Some((field, got, want)) = per_tick.iter().find(|(_, got, want)| got != want) {
                return Err(format!(
                    "{}: {field} = {got}, expected {want} (a tick of {tick} game loops, as unit \
                     0's speed says)",
                    self.who(u)
                ));
            }
        }
        Ok(tick)
    }

    /// The order part of [`SmacState::check_fits`]: the dead idle; an idle or moving unit
    /// targets itself; a move leads to a point on the map; an attack is on a foe the weapon
    /// can hit; a heal (only a medivac's) is of a friend that is no medivac.
    fn check_orders(&self) -> Result<(), String> {
        let n = self.n_allies();
        let u_total = self.n_units_total();
        for u in 0..u_total {
            let (kind, t) = (self.ord_kind[u], usize::from(self.ord_target[u]));
            let bad = |what: String| Err(format!("{}: {what}", self.who(u)));
            if !self.alive[u] && kind != ORDER_IDLE {
                return bad(format!("dead, but with order {:?}", self.order(u)));
            }
            let foe = (u < n) != (t < n);
            let s = self.stats_of(u);
            match kind {
                ORDER_IDLE | ORDER_MOVE if t != u => {
                    return bad(format!(
                        "ord_target = {t}, but an idle or moving unit targets itself"
                    ));
                }
                ORDER_MOVE => {
                    let (x, y) = (self.ord_x[u], self.ord_y[u]);
                    if !(0.0..=MAP_MAX).contains(&x) || !(0.0..=MAP_MAX).contains(&y) {
                        return bad(format!("moves to ({x}, {y}), off the map [0, {MAP_MAX}]"));
                    }
                }
                ORDER_ATTACK if !foe || !s.can_target(&self.stats_of(t)) => {
                    return bad(format!("attacks {}, which it cannot", self.who(t)));
                }
                ORDER_HEAL
                    if s.weapon != WeaponKind::Heal
                        || foe
                        || t == u
                        || self.stats_of(t).weapon == WeaponKind::Heal =>
                {
                    return bad(format!("heals {}, which it cannot", self.who(t)));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// The episode part of [`SmacState::check_fits`]: `game_loop` is `step` times a step of
    /// 1 to [`MAX_STEP_MUL`] game loops that is a whole number of ticks of `tick` loops;
    /// events happened before `game_loop` and removed (restored) a finite amount ≥ 0; the
    /// spotting flags are 0 or 1, every spotter is alive and a dead agent blanks no enemy
    /// row; the damage counters are ≥ 0.
    fn check_episode(&self, tick: u32) -> Result<(), String> {
        let (step, game_loop) = (self.step, self.game_loop);
        let step_mul = if step == 0 {
            (game_loop == 0).then_some(tick)
        } else {
            (game_loop % step == 0).then_some(game_loop / step)
        };
        if !step_mul.is_some_and(|k| (1..=MAX_STEP_MUL).contains(&k) && k % tick == 0) {
            return Err(format!(
                "game_loop = {game_loop} after step = {step}: not the step times a step_mul of 1 \
                 to {MAX_STEP_MUL} game loops that is a multiple of the tick ({tick} loops)"
            ));
        }
        for (i, e) in self.events.iter().enumerate() {
            if e.game_loop >= game_loop || !(e.amount >= 0.0 && e.amount.is_finite()) {
                return Err(format!(
                    "events[{i}]: amount {} at game loop {}, not a finite amount ≥ 0 before \
                     game_loop = {game_loop}",
                    e.amount, e.game_loop
                ));
            }
        }
        let n = self.n_allies();
        if let Some(i) = self.spot_flags.iter().position(|&f| f > 1) {
            return Err(format!("spot_flags[{i}] = {} is not 0 or 1", self.spot_flags[i]));
        }
        // A dead enemy may keep a tag: the spotting pass clears it, then lets an agent that
        // sees the body tag it again.
        for (j, &a) in self.spot_tag.iter().enumerate().filter(|&(_, &a)| a != NO_UNIT) {
            if !self.alive[usize::from(a)] {
                return Err(format!(
                    "spot_tag[{j}] = {a}, but that spotter, {}, is dead",
                    self.who(usize::from(a))
                ));
            }
        }
        if let Some(a) = (0..n).find(|&a| !self.alive[a] && self.blank_upto[a] != 0) {
            return Err(format!("blank_upto[{a}] = {}, but agent {a} is dead", self.blank_upto[a]));
        }
        let counters = [("damage_dealt", self.damage_dealt), ("damage_taken", self.damage_taken)];
        if let Some((name, v)) = counters.iter().find(|(_, v)| *v < 0.0) {
            return Err(format!("{name} = {v} is negative"));
        }
        Ok(())
    }

    /// Record an event if there is room (never reallocates).
    pub fn push_event(&mut self, e: Event) {
        if self.events.len() < self.events.capacity() {
            self.events.push(e);
        } else {
            self.events_dropped += 1;
        }
    }
}

/// The most game loops an agent step spans, and so an engine tick (`step_mul` is 1 to 64,
/// [`super::SmacParams::validate`]).
pub const MAX_STEP_MUL: u32 = 64;

/// The most a weapon's cooldown exceeds its period when it fires: SC2's jitter `U[−1, 2)`
/// loops ([`Smac`]'s `fire`).
const COOLDOWN_JITTER_MAX: f32 = 2.0;

/// How far below 0 a medivac's energy may round: a heal limited by the energy left takes
/// `(3 · energy) / 3` of it, which can exceed `energy` by an ulp (`energy < 12`, so by less
/// than 10⁻⁶).
const ENERGY_SLACK: f32 = 1e-5;

/// The most energy a unit of static data `s` holds: a medivac's maximum, 0 for the others.
fn energy_max(s: &UnitStats) -> f32 {
    if s.weapon == WeaponKind::Heal { MEDIVAC_MAX_ENERGY } else { 0.0 }
}

impl Smac {
    /// Check that `st` (read back from a snapshot) is a state of this scenario with these
    /// parameters: [`SmacState::check_fits`] with the scenario's sizes, then what needs the
    /// parameters: every unit is of a unit type the scenario draws (a positive weight); the
    /// per-tick constants are those of `tick_loops`; `game_loop` is `step · step_mul`; `step`
    /// is within `episode_limit` (below it while the episode runs, at it after a timeout);
    /// an ended episode's outcome is the one the alive flags give (as it is while a started
    /// episode runs); and without `faithful_quirks` the reward normaliser `max_reward` is the
    /// one of this enemy team.
    pub fn check_state(&self, st: &SmacState) -> Result<(), String> {
        st.check_fits(&self.blank_state(), self.spec.n_actions)?;
        let p = &self.params;
        let drawn = || p.unit_types.iter().zip(&p.weights).filter(|(_, w)| **w > 0.0);
        if let Some(u) = (0..self.n + self.m).find(|&u| !drawn().any(|(k, _)| *k == st.kind[u])) {
            let names: Vec<&str> = drawn().map(|(k, _)| k.name()).collect();
            return Err(format!(
                "{}: not one of the unit types this scenario draws ({})",
                st.who(u),
                names.join(", ")
            ));
        }
        let tick = st.tick_loops()?;
        if tick != p.tick_loops {
            return Err(format!(
                "the units' per-tick constants are those of tick_loops = {tick}, this scenario \
                 has tick_loops = {}",
                p.tick_loops
            ));
        }
        let expected = u64::from(st.step) * u64::from(p.step_mul);
        if u64::from(st.game_loop) != expected {
            return Err(format!(
                "game_loop = {} after step = {}, expected {expected} (step_mul = {})",
                st.game_loop, st.step, p.step_mul
            ));
        }
        self.check_outcome(st)?;
        if !p.faithful_quirks && st.max_reward != self.max_reward(st) {
            return Err(format!(
                "max_reward = {}, but this enemy team's is {} (reward_death_value · n_enemies + \
                 reward_win + the enemies' health and shields)",
                st.max_reward,
                self.max_reward(st)
            ));
        }
        Ok(())
    }

    /// The step and outcome part of [`Smac::check_state`]: `step` within the episode limit
    /// (below it while the episode runs, at it after a timeout), and the outcome the one
    /// the alive flags give: the one recorded for an ended episode, none for a timeout or a
    /// running episode past its first step (at step 0 the first step has yet to judge the
    /// teams).
    fn check_outcome(&self, st: &SmacState) -> Result<(), String> {
        let limit = self.params.episode_limit;
        let step_fits = match st.outcome {
            Outcome::Running => st.step < limit,
            Outcome::Timeout => st.step == limit,
            Outcome::Won | Outcome::Lost | Outcome::Draw => st.step <= limit,
        };
        if !step_fits {
            return Err(format!(
                "step = {} does not fit an episode {:?} with episode_limit = {limit}",
                st.step, st.outcome
            ));
        }
        let judged = self.battle_outcome(st);
        let fits = match st.outcome {
            Outcome::Running => st.step == 0 || judged == Outcome::Running,
            Outcome::Timeout => judged == Outcome::Running,
            ended => judged == ended,
        };
        if !fits {
            return Err(format!(
                "outcome {:?}, but the units alive make it {judged:?}",
                st.outcome
            ));
        }
        Ok(())
    }
}

/// Event capacity for `u` units: every unit fires at most once per loop; splash and bursts
/// can add more, which are counted in `events_dropped` when they overflow.
pub fn event_capacity(u: usize) -> usize {
    16 * u + 64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{EnvRng, stream};
    use crate::smac::{engine, make_env};

    /// Scenario `name` with the overrides of TOML `text`.
    fn scenario(name: &str, text: &str) -> Smac {
        make_env(name, &toml::from_str(text).unwrap()).unwrap()
    }

    /// Uniformly random available actions of every agent.
    fn random_actions(env: &Smac, st: &SmacState, pick: &mut EnvRng, acts: &mut [u32]) {
        let mut row = vec![0.0; env.spec().n_actions];
        for (a, act) in acts.iter_mut().enumerate() {
            env.write_avail(st, a, &mut row);
            let ok: Vec<u32> = (0..row.len() as u32).filter(|&j| row[j as usize] > 0.0).collect();
            *act = ok[engine::below(pick, ok.len())];
        }
    }

    /// `steps` steps of random play of `env`; every state, the last one of an episode
    /// before its reset included, passes [`Smac::check_state`]. Returns how many episodes
    /// ended.
    fn random_play(env: &Smac, steps: usize, seed: u64) -> usize {
        let (mut st, mut r, mut pick) = (env.blank_state(), stream(seed, 0, 0), stream(seed, 1, 0));
        env.reset(&mut st, &mut r);
        let mut acts = vec![0u32; env.spec().n_agents];
        let mut ended = 0;
        for t in 0..steps {
            env.check_state(&st).unwrap_or_else(|e| panic!("{}, step {t}: {e}", env.spec().name));
            random_actions(env, &st, &mut pick, &mut acts);
            if env.step(&mut st, &acts, &mut r).done() {
                env.check_state(&st).unwrap_or_else(|e| panic!("{} ended: {e}", env.spec().name));
                env.reset(&mut st, &mut r);
                ended += 1;
            }
        }
        ended
    }

    #[test]
    fn every_state_of_random_play_passes_the_checks_with_its_parameters() {
        let mut ended = 0;
        for name in crate::smac::NAMES {
            ended += random_play(&scenario(name, ""), 400, 3);
        }
        // Variants of the per-tick constants, step lengths, spotting and reward settings.
        let variants = [
            ("protoss_5_vs_5", "tick_loops = 2"),
            ("terran_10_vs_10", "tick_loops = 4\nepisode_limit = 40"),
            ("zerg_10_vs_11", "step_mul = 4\ntick_loops = 4"),
            ("terran_5_vs_5", "step_mul = 16\ntick_loops = 8\nprob_obs_enemy = 0.5"),
            ("zerg_5_vs_5", "faithful_quirks = true\nreward_only_positive = false"),
            ("protoss_10_vs_11", "action_mask = false\nprob_obs_enemy = 0.0"),
            ("terran_5_vs_5", "opponent = \"passive\"\nepisode_limit = 30"),
            (
                "protoss_5_vs_5",
                "state_timestep_number = true\nunit_types = [\"stalker\"]\nweights = [1.0]",
            ),
            ("terran_5_vs_5", "n_units = 3\nn_enemies = 1\nepisode_limit = 20"),
        ];
        for (name, text) in variants {
            ended += random_play(&scenario(name, text), 300, 4);
        }
        assert!(ended > 40, "only {ended} episodes ended");
    }

    #[test]
    fn a_heal_that_empties_the_energy_leaves_it_within_the_slack() {
        // The heal limited by the energy left takes (3·e)/3 of e, which may round above e.
        let heal_limit = super::units::HEAL_PER_LOOP * MAX_STEP_MUL as f32;
        let top = (heal_limit / super::units::HEAL_PER_ENERGY).to_bits();
        let mut below_zero = 0;
        for bits in (1..=top).step_by(101) {
            let e = f32::from_bits(bits);
            let left = e - e * super::units::HEAL_PER_ENERGY / super::units::HEAL_PER_ENERGY;
            assert!(left >= -ENERGY_SLACK, "{e}: {left}");
            below_zero += usize::from(left < 0.0);
        }
        assert!(below_zero > 0, "the slack is needed");
    }

    /// A state of `env` whose allies are `team` and whose enemies mirror them, after `steps`
    /// steps in which every agent stops (with a passive opponent, nobody fights).
    fn with_team(env: &Smac, team: &[UnitKind], steps: usize) -> SmacState {
        let (n, m) = (env.n, env.m);
        let (mut st, mut r) = (env.blank_state(), stream(8, 0, 0));
        env.reset(&mut st, &mut r);
        for (i, &k) in team.iter().enumerate() {
            (st.kind[i], st.kind[n + i]) = (k, k);
        }
        env.init_units(&mut st);
        st.max_reward = env.max_reward(&st);
        for u in 0..n + m {
            (st.prev_hs[u], st.prev_alive[u]) = (st.health[u] + st.shield[u], true);
        }
        for _ in 0..steps {
            assert!(!env.step(&mut st, &vec![1; n], &mut r).done());
        }
        env.check_state(&st).unwrap();
        st
    }

    type Edit = fn(&mut SmacState);

    /// Every edit of `cases` makes `st` fail [`Smac::check_state`] of `env` with its message,
    /// and `fits` says whether [`SmacState::check_fits`] (what `validate_state` runs, without
    /// the parameters) catches it too.
    fn refused(env: &Smac, st: &SmacState, cases: &[(Edit, &str, bool)]) {
        for (k, (edit, says, fits)) in cases.iter().enumerate() {
            let mut bad = st.clone();
            edit(&mut bad);
            assert_eq!(env.check_state(&bad).unwrap_err(), *says, "case {k}");
            let sizes = bad.check_fits(&env.blank_state(), env.spec().n_actions);
            assert_eq!(sizes.is_err(), *fits, "case {k}: {sizes:?}");
        }
    }

    #[test]
    fn values_out_of_the_engines_ranges_are_refused() {
        use UnitKind::{Colossus, Stalker, Zealot};
        let env = scenario("protoss_5_vs_5", "opponent = \"passive\"");
        let st = with_team(&env, &[Stalker, Stalker, Zealot, Zealot, Colossus], 3);
        let cases: [(Edit, &str, bool); 17] = [
            (
                |s| s.health[1] = -50.0,
                "unit 1 (ally stalker) is alive with health -50, outside (0, 80]",
                true,
            ),
            (
                |s| s.health[1] = 1e30,
                "unit 1 (ally stalker) is alive with health 1000000000000000000000000000000, outside (0, 80]",
                true,
            ),
            (
                |s| s.health[1] = 0.0,
                "unit 1 (ally stalker) is alive with health 0, outside (0, 80]",
                true,
            ),
            (
                |s| s.x[1] = 1e6,
                "unit 1 (ally stalker): x = 1000000 is outside [0, 31.999998]",
                true,
            ),
            (|s| s.y[7] = -0.5, "unit 7 (enemy zealot): y = -0.5 is outside [0, 31.999998]", true),
            (|s| s.shield[1] = 81.0, "unit 1 (ally stalker): shield = 81 is outside [0, 80]", true),
            (|s| s.energy[1] = 1.0, "unit 1 (ally stalker): energy = 1 is outside [0, 0]", true),
            (
                |s| s.cooldown[1] = 40.0,
                "unit 1 (ally stalker): cooldown = 40 is outside [0, 31.92]",
                true,
            ),
            (
                |s| s.shield_delay[1] = 161.0,
                "unit 1 (ally stalker): shield_delay = 161 is outside [0, 160]",
                true,
            ),
            (
                |s| s.kind[1] = UnitKind::Marine,
                "kind[1] = marine, a terran unit among protoss ones: the units of a scenario are of one race",
                true,
            ),
            (|s| s.kind[1] = Zealot, "unit 1 (ally zealot): radius = 0.625, expected 0.5", true),
            (|s| s.class[1] = 2.0, "unit 1 (ally stalker): class = 2, expected 0", true),
            (
                |s| s.speed[1] *= 2.0,
                "unit 1 (ally stalker): speed = 0.3691375, expected 0.18456875 (a tick of 1 game loops, as unit 0's speed says)",
                true,
            ),
            (
                |s| s.prev_alive[1] = false,
                "unit 1 (ally stalker): prev_hs = 160 is outside [0, 0]",
                true,
            ),
            (
                |s| (s.prev_alive[1], s.prev_hs[1]) = (false, 0.0),
                "unit 1 (ally stalker) is alive but was dead at the start of the step",
                true,
            ),
            (
                |s| s.step = 1_000_000,
                "game_loop = 24 after step = 1000000: not the step times a step_mul of 1 to 64 game loops that is a multiple of the tick (1 loops)",
                true,
            ),
            (
                |s| (s.step, s.game_loop) = (1_000_000, 8_000_000),
                "step = 1000000 does not fit an episode Running with episode_limit = 200",
                false,
            ),
        ];
        refused(&env, &st, &cases);
    }

    #[test]
    fn orders_and_episode_records_the_engine_never_writes_are_refused() {
        use UnitKind::{Marauder, Marine, Medivac};
        let env = scenario("terran_5_vs_5", "opponent = \"passive\"\nprob_obs_enemy = 0.5");
        let mut st = with_team(&env, &[Marauder, Marine, Medivac, Marine, Marine], 2);
        // Ally 4 and its mirror, enemy 9, die; the spotting pass has not run since.
        env.kill(&mut st, 4);
        env.kill(&mut st, 9);
        st.spot_tag.iter_mut().filter(|t| **t == 4).for_each(|t| *t = NO_UNIT);
        st.blank_upto[4] = 0;
        env.check_state(&st).unwrap();
        // The orders the engine gives pass: a medivac heals a marine, a marine shoots the
        // enemy medivac.
        let mut ok = st.clone();
        ok.set_order(2, Order::Heal { target: 1 });
        ok.set_order(1, Order::Attack { target: 7 });
        env.check_state(&ok).unwrap();
        let cases: [(Edit, &str, bool); 13] = [
            (
                |s| s.health[9] = 10.0,
                "unit 9 (enemy marine) is dead with health 10 and shield 0: a dead unit has neither",
                true,
            ),
            (
                |s| s.set_order(9, Order::Attack { target: 0 }),
                "unit 9 (enemy marine): dead, but with order Attack { target: 0 }",
                true,
            ),
            (
                |s| s.set_order(0, Order::Attack { target: 1 }),
                "unit 0 (ally marauder): attacks unit 1 (ally marine), which it cannot",
                true,
            ),
            (
                |s| s.set_order(0, Order::Attack { target: 7 }),
                "unit 0 (ally marauder): attacks unit 7 (enemy medivac), which it cannot",
                true,
            ),
            (
                |s| s.set_order(0, Order::Heal { target: 1 }),
                "unit 0 (ally marauder): heals unit 1 (ally marine), which it cannot",
                true,
            ),
            (
                |s| s.set_order(2, Order::Heal { target: 6 }),
                "unit 2 (ally medivac): heals unit 6 (enemy marine), which it cannot",
                true,
            ),
            (
                |s| s.ord_target[0] = 3,
                "unit 0 (ally marauder): ord_target = 3, but an idle or moving unit targets itself",
                true,
            ),
            (
                |s| s.set_order(0, Order::Move { x: 40.0, y: 1.0 }),
                "unit 0 (ally marauder): moves to (40, 1), off the map [0, 31.999998]",
                true,
            ),
            (
                |s| s.game_loop += 2,
                "game_loop = 18 after step = 2, expected 16 (step_mul = 8)",
                false,
            ),
            (
                |s| s.outcome = Outcome::Won,
                "outcome Won, but the units alive make it Running",
                false,
            ),
            (
                |s| s.max_reward = 5.0,
                "max_reward = 5, but this enemy team's is 660 (reward_death_value · n_enemies + reward_win + the enemies' health and shields)",
                false,
            ),
            (|s| s.spot_flags[3] = 2, "spot_flags[3] = 2 is not 0 or 1", true),
            (
                |s| s.spot_tag[0] = 4,
                "spot_tag[0] = 4, but that spotter, unit 4 (ally marine), is dead",
                true,
            ),
        ];
        refused(&env, &st, &cases);
        let mut bad = st.clone();
        bad.damage_dealt = -1.0;
        assert_eq!(env.check_state(&bad).unwrap_err(), "damage_dealt = -1 is negative");
    }

    #[test]
    fn a_state_of_other_parameters_is_refused() {
        let env = scenario("protoss_5_vs_5", "");
        let (mut st, mut r, mut pick) = (env.blank_state(), stream(8, 0, 0), stream(8, 1, 0));
        env.reset(&mut st, &mut r);
        let mut acts = vec![0u32; 5];
        for _ in 0..2 {
            random_actions(&env, &st, &mut pick, &mut acts);
            env.step(&mut st, &acts, &mut r);
        }
        env.check_state(&st).unwrap();
        let twice = scenario("protoss_5_vs_5", "tick_loops = 2");
        assert_eq!(
            twice.check_state(&st).unwrap_err(),
            "the units' per-tick constants are those of tick_loops = 1, this scenario has \
             tick_loops = 2"
        );
        let short = scenario("protoss_5_vs_5", "episode_limit = 2");
        assert_eq!(
            short.check_state(&st).unwrap_err(),
            "step = 2 does not fit an episode Running with episode_limit = 2"
        );
        let stalkers = scenario("protoss_5_vs_5", "unit_types = [\"stalker\"]\nweights = [1.0]");
        let first_other = (0..10).find(|&u| st.kind[u] != UnitKind::Stalker).unwrap();
        let e = stalkers.check_state(&st).unwrap_err();
        assert!(
            e.starts_with(&format!("unit {first_other} ("))
                && e.ends_with("not one of the unit types this scenario draws (stalker)"),
            "{e}"
        );
    }
}
