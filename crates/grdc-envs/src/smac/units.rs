//! Unit data of the three races on the SC2 clock (`docs/envs/smac.md`, unit table).
//!
//! All rates and durations are per *game second* (SC2 "Normal" speed, 16 game loops) as in
//! the SC2 4.10 data files; the engine converts them to per-loop values with
//! [`LOOPS_PER_SECOND`]. Allies are SMACv2's custom `_RL` units, enemies the standard units;
//! the two differ only in hydralisk health (80 vs 90) and medivac speed (2.75 vs 2.5).

use serde::{Deserialize, Serialize};

/// Game loops per game second.
pub const LOOPS_PER_SECOND: f32 = 16.0;
/// Shield regeneration delay after the last damage, in game loops (10 game s).
pub const SHIELD_REGEN_DELAY_LOOPS: f32 = 10.0 * LOOPS_PER_SECOND;
/// Shield regeneration per game loop (2 per game s).
pub const SHIELD_REGEN_PER_LOOP: f32 = 2.0 / LOOPS_PER_SECOND;
/// Zerg life regeneration per game loop (0.2734 per game s).
pub const ZERG_REGEN_PER_LOOP: f32 = 0.2734 / LOOPS_PER_SECOND;
/// Medivac heal per game loop (9 HP per game s).
pub const HEAL_PER_LOOP: f32 = 9.0 / LOOPS_PER_SECOND;
/// Health restored per point of medivac energy.
pub const HEAL_PER_ENERGY: f32 = 3.0;
/// Medivac heal range (edge to edge for healing, centre to centre for the mask).
pub const HEAL_RANGE: f32 = 4.0;
/// Medivac energy at spawn.
pub const MEDIVAC_START_ENERGY: f32 = 50.0;
/// Medivac maximum energy.
pub const MEDIVAC_MAX_ENERGY: f32 = 200.0;
/// Medivac energy regeneration per game loop (0.5625 per game s).
pub const ENERGY_REGEN_PER_LOOP: f32 = 0.5625 / LOOPS_PER_SECOND;
/// Smallest damage a hit does to life after armour.
pub const MIN_HIT_DAMAGE: f32 = 0.5;
/// Baneling burst radius around the baneling's centre (to the target's edge).
pub const BANELING_BURST_RADIUS: f32 = 2.2;
/// Colossus Thermal Lances: half length of the splash segment through the target,
/// perpendicular to the firing direction.
pub const LANCE_HALF_LENGTH: f32 = 1.4;
/// Colossus Thermal Lances: half width of the splash segment.
pub const LANCE_HALF_WIDTH: f32 = 0.15;
/// Smallest edge-to-edge distance within which an idle enemy acquires a target by itself.
pub const ACQUIRE_RANGE: f32 = 5.0;

/// A race; each has three unit types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Race {
    /// Stalker, zealot, colossus (units have shields).
    Protoss,
    /// Marine, marauder, medivac.
    Terran,
    /// Zergling, hydralisk, baneling (units regenerate).
    Zerg,
}

impl Race {
    /// The race's unit types in SMACv2's type-index order (one-hot bit 0, 1, 2).
    pub fn kinds(self) -> [UnitKind; 3] {
        match self {
            Race::Protoss => [UnitKind::Stalker, UnitKind::Zealot, UnitKind::Colossus],
            Race::Terran => [UnitKind::Marine, UnitKind::Marauder, UnitKind::Medivac],
            Race::Zerg => [UnitKind::Zergling, UnitKind::Hydralisk, UnitKind::Baneling],
        }
    }

    /// Whether units of this race carry shields (adds one feature per unit).
    pub fn has_shields(self) -> bool {
        self == Race::Protoss
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Race::Protoss => "protoss",
            Race::Terran => "terran",
            Race::Zerg => "zerg",
        }
    }
}

/// The nine unit types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum UnitKind {
    /// Protoss ranged unit.
    Stalker = 0,
    /// Protoss melee unit (two hits).
    Zealot = 1,
    /// Protoss siege walker with line splash.
    Colossus = 2,
    /// Terran infantry.
    Marine = 3,
    /// Terran armoured infantry (ground-only weapon).
    Marauder = 4,
    /// Terran flying healer.
    Medivac = 5,
    /// Zerg melee unit.
    Zergling = 6,
    /// Zerg ranged unit.
    Hydralisk = 7,
    /// Zerg suicide unit.
    Baneling = 8,
}

/// Number of unit kinds.
pub const N_KINDS: usize = 9;

impl UnitKind {
    /// All kinds by discriminant.
    pub const ALL: [UnitKind; N_KINDS] = [
        UnitKind::Stalker,
        UnitKind::Zealot,
        UnitKind::Colossus,
        UnitKind::Marine,
        UnitKind::Marauder,
        UnitKind::Medivac,
        UnitKind::Zergling,
        UnitKind::Hydralisk,
        UnitKind::Baneling,
    ];

    /// Kind from its discriminant.
    pub fn from_index(i: u8) -> UnitKind {
        Self::ALL[i as usize]
    }

    /// Lower-case name (as in the SMACv2 configs).
    pub fn name(self) -> &'static str {
        match self {
            UnitKind::Stalker => "stalker",
            UnitKind::Zealot => "zealot",
            UnitKind::Colossus => "colossus",
            UnitKind::Marine => "marine",
            UnitKind::Marauder => "marauder",
            UnitKind::Medivac => "medivac",
            UnitKind::Zergling => "zergling",
            UnitKind::Hydralisk => "hydralisk",
            UnitKind::Baneling => "baneling",
        }
    }

    /// The race of the kind.
    pub fn race(self) -> Race {
        match self {
            UnitKind::Stalker | UnitKind::Zealot | UnitKind::Colossus => Race::Protoss,
            UnitKind::Marine | UnitKind::Marauder | UnitKind::Medivac => Race::Terran,
            _ => Race::Zerg,
        }
    }

    /// Rank of SMACv2's custom `_RL` unit-type id, which is alphabetical; allies are sorted
    /// by (rank, x, y) to give agent ids.
    pub fn sort_rank(self) -> u8 {
        match self {
            UnitKind::Baneling => 0,
            UnitKind::Colossus => 1,
            UnitKind::Hydralisk => 2,
            UnitKind::Marauder => 3,
            UnitKind::Marine => 4,
            UnitKind::Medivac => 5,
            UnitKind::Stalker => 6,
            UnitKind::Zealot => 7,
            UnitKind::Zergling => 8,
        }
    }

    /// Type index inside the race (one-hot bit).
    pub fn type_index(self) -> usize {
        match self {
            UnitKind::Stalker | UnitKind::Marine | UnitKind::Zergling => 0,
            UnitKind::Zealot | UnitKind::Marauder | UnitKind::Hydralisk => 1,
            UnitKind::Colossus | UnitKind::Medivac | UnitKind::Baneling => 2,
        }
    }
}

/// Attribute bit: Light.
pub const LIGHT: u8 = 1;
/// Attribute bit: Armored.
pub const ARMORED: u8 = 2;
/// Attribute bit: Biological.
pub const BIOLOGICAL: u8 = 4;
/// Attribute bit: Mechanical.
pub const MECHANICAL: u8 = 8;
/// Attribute bit: Massive.
pub const MASSIVE: u8 = 16;

/// What a unit's weapon does when it fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeaponKind {
    /// Hits the target only.
    Single,
    /// Hits the target and ground units along a segment through it (colossus).
    Lance,
    /// Damages every enemy ground unit around the attacker, which dies (baneling).
    Burst,
    /// No weapon: heals biological allies (medivac).
    Heal,
}

/// Collision class: units collide only with units of the same class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mover {
    /// Ordinary ground units.
    Ground = 0,
    /// Colossi (walk over ground units, collide with each other).
    Walker = 1,
    /// Flyers (medivacs).
    Air = 2,
}

/// Static data of one unit type for one side (game-second units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UnitStats {
    /// The type.
    pub kind: UnitKind,
    /// Maximum health.
    pub health: f32,
    /// Maximum shield (0 for non-Protoss).
    pub shield: f32,
    /// Life armour subtracted from each hit that reaches health.
    pub armor: f32,
    /// Attribute bits ([`LIGHT`], [`ARMORED`], …).
    pub attributes: u8,
    /// Flying unit (only anti-air weapons hit it).
    pub air: bool,
    /// Collision class.
    pub mover: Mover,
    /// Movement speed, cells per game second.
    pub speed: f32,
    /// Radius, cells.
    pub radius: f32,
    /// Sight range (observation range), cells.
    pub sight: f32,
    /// What the weapon does.
    pub weapon: WeaponKind,
    /// Damage per hit.
    pub damage: f32,
    /// Attribute that earns bonus damage (0 for none).
    pub bonus_attribute: u8,
    /// Bonus damage per hit against that attribute.
    pub bonus: f32,
    /// Hits per attack.
    pub hits: u32,
    /// Weapon period, game seconds.
    pub cooldown: f32,
    /// Weapon range edge to edge, cells (heal range for the medivac).
    pub range: f32,
    /// The weapon hits ground units.
    pub hits_ground: bool,
    /// The weapon hits air units.
    pub hits_air: bool,
    /// SMACv2's cooldown normaliser in game loops (energy maximum for the medivac).
    pub cooldown_norm: f32,
    /// Life regeneration per game second (zerg).
    pub regen: f32,
}

impl UnitStats {
    /// Weapon period in game loops.
    pub fn cooldown_loops(&self) -> f32 {
        self.cooldown * LOOPS_PER_SECOND
    }

    /// Movement per game loop.
    pub fn speed_per_loop(&self) -> f32 {
        self.speed / LOOPS_PER_SECOND
    }

    /// Whether this unit's weapon can target a unit of `other`.
    pub fn can_target(&self, other: &UnitStats) -> bool {
        match self.weapon {
            WeaponKind::Heal => false,
            _ => {
                if other.air {
                    self.hits_air
                } else {
                    self.hits_ground
                }
            }
        }
    }

    /// Damage of one hit against `target` (1): `d = base + bonus·[target has attribute]`.
    pub fn hit_damage(&self, target: &UnitStats) -> f32 {
        if self.bonus_attribute != 0 && target.attributes & self.bonus_attribute != 0 {
            self.damage + self.bonus
        } else {
            self.damage
        }
    }
}

/// The data of `kind` as an ally (`enemy = false`, SMACv2 `_RL` units) or an enemy
/// (standard SC2.4.10 units).
pub fn stats(kind: UnitKind, enemy: bool) -> UnitStats {
    let base = UnitStats {
        kind,
        health: 0.0,
        shield: 0.0,
        armor: 0.0,
        attributes: 0,
        air: false,
        mover: Mover::Ground,
        speed: 2.25,
        radius: 0.5,
        sight: 9.0,
        weapon: WeaponKind::Single,
        damage: 0.0,
        bonus_attribute: 0,
        bonus: 0.0,
        hits: 1,
        cooldown: 1.0,
        range: 0.1,
        hits_ground: true,
        hits_air: false,
        cooldown_norm: 1.0,
        regen: 0.0,
    };
    match kind {
        UnitKind::Stalker => UnitStats {
            health: 80.0,
            shield: 80.0,
            armor: 1.0,
            attributes: ARMORED | MECHANICAL,
            speed: 2.9531,
            radius: 0.625,
            sight: 10.0,
            damage: 13.0,
            bonus_attribute: ARMORED,
            bonus: 5.0,
            cooldown: 1.87,
            range: 6.0,
            hits_air: true,
            cooldown_norm: 35.0,
            ..base
        },
        UnitKind::Zealot => UnitStats {
            health: 100.0,
            shield: 50.0,
            armor: 1.0,
            attributes: LIGHT | BIOLOGICAL,
            radius: 0.5,
            sight: 9.0,
            damage: 8.0,
            hits: 2,
            cooldown: 1.2,
            range: 0.1,
            cooldown_norm: 22.0,
            ..base
        },
        UnitKind::Colossus => UnitStats {
            health: 200.0,
            shield: 150.0,
            armor: 1.0,
            attributes: ARMORED | MECHANICAL | MASSIVE,
            mover: Mover::Walker,
            radius: 1.0,
            sight: 10.0,
            weapon: WeaponKind::Lance,
            damage: 10.0,
            bonus_attribute: LIGHT,
            bonus: 5.0,
            hits: 2,
            cooldown: 1.5,
            range: 7.0,
            cooldown_norm: 24.0,
            ..base
        },
        UnitKind::Marine => UnitStats {
            health: 45.0,
            attributes: LIGHT | BIOLOGICAL,
            radius: 0.375,
            sight: 9.0,
            damage: 6.0,
            cooldown: 0.8608,
            range: 5.0,
            hits_air: true,
            cooldown_norm: 15.0,
            ..base
        },
        UnitKind::Marauder => UnitStats {
            health: 125.0,
            armor: 1.0,
            attributes: ARMORED | BIOLOGICAL,
            radius: 0.5625,
            sight: 10.0,
            damage: 10.0,
            bonus_attribute: ARMORED,
            bonus: 10.0,
            cooldown: 1.5,
            range: 6.0,
            cooldown_norm: 25.0,
            ..base
        },
        UnitKind::Medivac => UnitStats {
            health: 150.0,
            armor: 1.0,
            attributes: ARMORED | MECHANICAL,
            air: true,
            mover: Mover::Air,
            speed: if enemy { 2.5 } else { 2.75 },
            radius: 0.75,
            sight: 11.0,
            weapon: WeaponKind::Heal,
            cooldown: 0.0,
            range: HEAL_RANGE,
            hits_ground: false,
            cooldown_norm: MEDIVAC_MAX_ENERGY,
            ..base
        },
        UnitKind::Zergling => UnitStats {
            health: 35.0,
            attributes: LIGHT | BIOLOGICAL,
            speed: 2.9531,
            radius: 0.375,
            sight: 8.0,
            damage: 5.0,
            cooldown: 0.696,
            range: 0.1,
            cooldown_norm: 11.0,
            regen: 0.2734,
            ..base
        },
        UnitKind::Hydralisk => UnitStats {
            health: if enemy { 90.0 } else { 80.0 },
            attributes: LIGHT | BIOLOGICAL,
            radius: 0.625,
            sight: 9.0,
            damage: 12.0,
            cooldown: 0.825,
            range: 5.0,
            hits_air: true,
            cooldown_norm: 10.0,
            regen: 0.2734,
            ..base
        },
        UnitKind::Baneling => UnitStats {
            health: 30.0,
            attributes: BIOLOGICAL,
            speed: 2.5,
            radius: 0.375,
            sight: 8.0,
            weapon: WeaponKind::Burst,
            damage: 16.0,
            bonus_attribute: LIGHT,
            bonus: 19.0,
            cooldown: 0.0,
            range: 0.25,
            cooldown_norm: 1.0,
            regen: 0.2734,
            ..base
        },
    }
}

/// SMACv2's shoot range for masks and the attackable feature: `max(range, min_attack_range)`.
pub fn shoot_range(s: &UnitStats, min_attack_range: f32) -> f32 {
    s.range.max(min_attack_range)
}

/// Shield normaliser of the race (per-type maxima: stalker 80, zealot 50, colossus 150).
pub fn shield_norm(s: &UnitStats) -> f32 {
    if s.shield > 0.0 { s.shield } else { 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cooldowns_in_loops_match_the_sc2_periods() {
        let l = |k| stats(k, false).cooldown_loops();
        assert!((l(UnitKind::Marine) - 13.7728).abs() < 1e-3);
        assert!((l(UnitKind::Stalker) - 29.92).abs() < 1e-3);
        assert!((l(UnitKind::Zealot) - 19.2).abs() < 1e-3);
        assert!((l(UnitKind::Hydralisk) - 13.2).abs() < 1e-3);
        assert!((l(UnitKind::Zergling) - 11.136).abs() < 1e-3);
        // 2.25 cells per game second = 1.125 cells per 8-loop step.
        assert!((stats(UnitKind::Marine, false).speed_per_loop() * 8.0 - 1.125).abs() < 1e-6);
    }

    #[test]
    fn bonus_damage_and_targeting() {
        let marauder = stats(UnitKind::Marauder, false);
        let stalker = stats(UnitKind::Stalker, true);
        let marine = stats(UnitKind::Marine, true);
        let medivac = stats(UnitKind::Medivac, true);
        assert_eq!(marauder.hit_damage(&stalker), 20.0);
        assert_eq!(marauder.hit_damage(&marine), 10.0);
        assert!(!marauder.can_target(&medivac));
        assert!(stats(UnitKind::Marine, false).can_target(&medivac));
        assert!(!medivac.can_target(&marine));
        let colossus = stats(UnitKind::Colossus, false);
        assert_eq!(colossus.hit_damage(&stats(UnitKind::Zealot, true)), 15.0);
        assert_eq!(colossus.hit_damage(&stalker), 10.0);
    }

    #[test]
    fn ally_enemy_asymmetries() {
        assert_eq!(stats(UnitKind::Hydralisk, false).health, 80.0);
        assert_eq!(stats(UnitKind::Hydralisk, true).health, 90.0);
        assert_eq!(stats(UnitKind::Medivac, false).speed, 2.75);
        assert_eq!(stats(UnitKind::Medivac, true).speed, 2.5);
    }

    #[test]
    fn alphabetical_ranks_and_type_indices() {
        let mut v: Vec<UnitKind> = UnitKind::ALL.to_vec();
        v.sort_by_key(|k| k.sort_rank());
        let names: Vec<&str> = v.iter().map(|k| k.name()).collect();
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(names, sorted);
        for race in [Race::Protoss, Race::Terran, Race::Zerg] {
            for (i, k) in race.kinds().iter().enumerate() {
                assert_eq!(k.type_index(), i);
                assert_eq!(k.race(), race);
            }
        }
    }
}
