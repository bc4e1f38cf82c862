//! The plain-data state of one episode: structure-of-arrays over all units.
//!
//! Units are indexed allies first (`0..N`, agent ids), then enemies (`N..N+M`, creation
//! order). Every vector has its final length from [`super::Smac::blank_state`] on, so steps
//! and resets never allocate.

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
    /// Collision class `[U]` (ground 0, walker 1, air 2; −1 once dead).
    pub class: Vec<f32>,
    /// Largest radius of the episode's units.
    pub r_max: f32,
    /// Some unit moved in the current loop (collisions must be resolved).
    pub moved: bool,
    /// The last collision pass pushed some unit (another pass is needed).
    pub pushed: bool,
    /// Current orders `[U]`.
    pub order: Vec<Order>,
    /// Health + shield at the start of the step `[U]` (reward).
    pub prev_hs: Vec<f32>,
    /// Alive flags at the start of the step `[U]` (reward).
    pub prev_alive: Vec<bool>,
    /// Last action of every agent `[N]` (`u32::MAX` = none yet).
    pub last_action: Vec<u32>,
    /// Scratch: the random per-loop update order `[U]`.
    pub update_order: Vec<u16>,
    /// Unit indices sorted by x for collision sweeps `[U]`.
    pub sweep: Vec<u16>,
    /// Collision scratch x `[U]`.
    pub sc_x: Vec<f32>,
    /// Collision scratch y `[U]`.
    pub sc_y: Vec<f32>,
    /// Collision scratch radius `[U]`.
    pub sc_r: Vec<f32>,
    /// Collision scratch class `[U]`.
    pub sc_m: Vec<f32>,
    /// Collision scratch: push x `[U]`.
    pub sc_px: Vec<f32>,
    /// Collision scratch: push y `[U]`.
    pub sc_py: Vec<f32>,
    /// Collision scratch: pair terms x `[U + 8]`.
    pub sc_fx: Vec<f32>,
    /// Collision scratch: pair terms y `[U + 8]`.
    pub sc_fy: Vec<f32>,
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
        Self {
            step: 0,
            game_loop: 0,
            outcome: Outcome::Running,
            kind: vec![UnitKind::Marine; u],
            x: vec![0.0; u],
            y: vec![0.0; u],
            health: vec![0.0; u],
            shield: vec![0.0; u],
            energy: vec![0.0; u],
            cooldown: vec![0.0; u],
            shield_delay: vec![0.0; u],
            alive: vec![false; u],
            radius: vec![0.0; u],
            class: vec![-1.0; u],
            r_max: 0.0,
            moved: true,
            pushed: true,
            order: vec![Order::Idle; u],
            prev_hs: vec![0.0; u],
            prev_alive: vec![false; u],
            last_action: vec![u32::MAX; n],
            update_order: (0..u as u16).collect(),
            sweep: (0..u as u16).collect(),
            sc_x: vec![0.0; u + super::engine::LANES],
            sc_y: vec![0.0; u + super::engine::LANES],
            sc_r: vec![0.0; u + super::engine::LANES],
            sc_m: vec![0.0; u + super::engine::LANES],
            sc_px: vec![0.0; u + super::engine::LANES],
            sc_py: vec![0.0; u + super::engine::LANES],
            sc_fx: vec![0.0; u + super::engine::LANES],
            sc_fy: vec![0.0; u + super::engine::LANES],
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
        self.x.len()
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
