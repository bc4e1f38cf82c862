//! The plain-data state of one episode: structure-of-arrays over all units.
//!
//! Units are indexed allies first (`0..N`, agent ids), then enemies (`N..N+M`, creation
//! order). Every vector has its final length from `Smac::blank_state` on, so steps
//! and resets never allocate. The vectors that the branch-free per-unit phases of a game
//! loop work on (positions, health, shields, energy, timers, alive flags, orders, per-unit
//! constants and the movement plan) are padded with dead units to a whole number of 8-lane chunks.

use serde::{Deserialize, Serialize};

use super::units::UnitKind;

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
        self.check_values(u)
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

    /// Record an event if there is room (never reallocates).
    pub fn push_event(&mut self, e: Event) {
        if self.events.len() < self.events.capacity() {
            self.events.push(e);
        } else {
            self.events_dropped += 1;
        }
    }
}

/// Event capacity for `u` units: every unit fires at most once per loop; splash and bursts
/// can add more, which are counted in `events_dropped` when they overflow.
pub fn event_capacity(u: usize) -> usize {
    16 * u + 64
}
