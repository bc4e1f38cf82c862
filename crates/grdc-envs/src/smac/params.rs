//! Typed, TOML-overridable parameters of the SMACv2 scenarios.

use serde::{Deserialize, Serialize};

use super::units::{Race, UnitKind};
use crate::error::EnvError;

/// Which scripted controller drives the enemy side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OpponentKind {
    /// SMACv2's map trigger: every 8 loops each idle enemy attacks the nearest ally
    /// (plus SC2's auto-acquisition and medivac auto-heal while idle).
    Sc2Trigger,
    /// Enemies never act (mechanics tests, target practice).
    Passive,
}

/// Parameters of one SMACv2 scenario. Every field has the SMACv2 default of the official
/// `sc2_gen_<race>.yaml` configs unless noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmacParams {
    /// Race of both teams (`protoss`, `terran`, `zerg`). Default: from the scenario name.
    pub race: Race,
    /// Number of allied units (agents). Default: from the scenario name.
    pub n_units: usize,
    /// Number of enemy units. Default: from the scenario name.
    pub n_enemies: usize,
    /// Episode step limit; reaching it truncates. Default 200.
    pub episode_limit: u32,
    /// Game loops per agent step. Default 8 (0.5 game s).
    pub step_mul: u32,
    /// Game loops simulated per engine tick (must divide `step_mul`). Default 1 (every SC2
    /// loop, faithful timers); 2 halves the cost and quantises cooldowns to 2 loops.
    pub tick_loops: u32,
    /// Distance of the target point of a move order, cells. Default 2.
    pub move_amount: f32,
    /// Smallest shoot range of the masks and the attackable feature, cells. Default 2.
    pub min_attack_range: f32,
    /// Unit types drawn by the team generator. Default: the race's three types in config
    /// order (protoss: stalker, zealot, colossus; terran: marine, marauder, medivac; zerg:
    /// zergling, baneling, hydralisk).
    pub unit_types: Vec<UnitKind>,
    /// Draw weights of `unit_types`. Default 0.45/0.45/0.10 (zerg 0.45/0.10/0.45).
    pub weights: Vec<f64>,
    /// A team made only of these types is redrawn. Default: none (protoss), medivac
    /// (terran), baneling (zerg).
    pub exception_unit_types: Vec<UnitKind>,
    /// `surrounded_and_reflect`: with `u ~ U[0,1)`, `u > p` gives the surrounded layout,
    /// else reflect. Default 0.5.
    pub start_positions_p: f64,
    /// Reward only damage and kills, clipped at 0 (`reward_only_positive`). Default true.
    pub reward_only_positive: bool,
    /// Scale of ally losses when `reward_only_positive` is false. Default 0.5.
    pub reward_negative_scale: f32,
    /// Reward per kill. Default 10.
    pub reward_death_value: f32,
    /// Reward of a won episode. Default 200.
    pub reward_win: f32,
    /// Reward of a lost episode. Default 0.
    pub reward_defeat: f32,
    /// Divide rewards by `max_reward / reward_scale_rate`. Default true.
    pub reward_scale: bool,
    /// Target maximum return of the scaling. Default 20.
    pub reward_scale_rate: f32,
    /// Probability that a teammate shares a newly spotted enemy (`prob_obs_enemy`; 0 in the
    /// EPO variants). Default 1.
    pub prob_obs_enemy: f64,
    /// Mask attack actions by shoot range (false in the EPO variants). Default true.
    pub action_mask: bool,
    /// Reproduce SMACv2's quirks: the enemy-block zeroing of unspotted enemies (smacv2#50)
    /// and the reward scale frozen by the first episode's enemy team. Default false.
    pub faithful_quirks: bool,
    /// Controller of the enemy side. Default `sc2_trigger`.
    pub opponent: OpponentKind,
    /// Loop (0..step_mul) of each step on which the enemy trigger fires. Default 0.
    pub trigger_phase: u32,
    /// SMACv2's `state_timestep_number`: append `step / episode_limit` to the state (one
    /// more feature, the last), so that a critic sees the time left. Default false.
    #[serde(default)]
    pub state_timestep_number: bool,
}

impl SmacParams {
    /// The SMACv2 preset for `race` with `n_units` allies and `n_enemies` enemies.
    pub fn preset(race: Race, n_units: usize, n_enemies: usize) -> Self {
        let (unit_types, weights, exception_unit_types) = match race {
            Race::Protoss => (
                vec![UnitKind::Stalker, UnitKind::Zealot, UnitKind::Colossus],
                vec![0.45, 0.45, 0.10],
                vec![],
            ),
            Race::Terran => (
                vec![UnitKind::Marine, UnitKind::Marauder, UnitKind::Medivac],
                vec![0.45, 0.45, 0.10],
                vec![UnitKind::Medivac],
            ),
            Race::Zerg => (
                vec![UnitKind::Zergling, UnitKind::Baneling, UnitKind::Hydralisk],
                vec![0.45, 0.10, 0.45],
                vec![UnitKind::Baneling],
            ),
        };
        Self {
            race,
            n_units,
            n_enemies,
            episode_limit: 200,
            step_mul: 8,
            tick_loops: 1,
            move_amount: 2.0,
            min_attack_range: 2.0,
            unit_types,
            weights,
            exception_unit_types,
            start_positions_p: 0.5,
            reward_only_positive: true,
            reward_negative_scale: 0.5,
            reward_death_value: 10.0,
            reward_win: 200.0,
            reward_defeat: 0.0,
            reward_scale: true,
            reward_scale_rate: 20.0,
            prob_obs_enemy: 1.0,
            action_mask: true,
            faithful_quirks: false,
            opponent: OpponentKind::Sc2Trigger,
            trigger_phase: 0,
            state_timestep_number: false,
        }
    }

    /// Check the values; the error names the key and the value. The reward terms are finite,
    /// and all but `reward_defeat` (which may be negative) are `≥ 0`.
    pub fn validate(&self, env: &str) -> Result<(), EnvError> {
        let bad = |message: String| Err(EnvError::InvalidParams { env: env.to_string(), message });
        if self.n_units == 0 || self.n_units > 256 {
            return bad(format!("n_units = {} must be in 1..=256", self.n_units));
        }
        if self.n_enemies == 0 || self.n_enemies > 256 {
            return bad(format!("n_enemies = {} must be in 1..=256", self.n_enemies));
        }
        if self.episode_limit == 0 {
            return bad(format!("episode_limit = {} must be at least 1", self.episode_limit));
        }
        if self.step_mul == 0 || self.step_mul > 64 {
            return bad(format!("step_mul = {} must be in 1..=64", self.step_mul));
        }
        if self.tick_loops == 0 || !self.step_mul.is_multiple_of(self.tick_loops) {
            return bad(format!(
                "tick_loops = {} must be positive and divide step_mul = {}",
                self.tick_loops, self.step_mul
            ));
        }
        if self.trigger_phase >= self.step_mul {
            return bad(format!(
                "trigger_phase = {} must be below step_mul = {}",
                self.trigger_phase, self.step_mul
            ));
        }
        if !(self.move_amount > 0.0 && self.move_amount.is_finite()) {
            return bad(format!("move_amount = {} must be positive", self.move_amount));
        }
        if !(self.min_attack_range >= 0.0 && self.min_attack_range.is_finite()) {
            return bad(format!("min_attack_range = {} must be ≥ 0", self.min_attack_range));
        }
        if self.unit_types.is_empty() || self.unit_types.len() != self.weights.len() {
            return bad(format!(
                "unit_types ({}) and weights ({}) must be non-empty and of equal length",
                self.unit_types.len(),
                self.weights.len()
            ));
        }
        if let Some(k) = self.unit_types.iter().find(|k| k.race() != self.race) {
            return bad(format!(
                "unit_types contains `{}`, which is not a {} unit",
                k.name(),
                self.race.name()
            ));
        }
        let sum = self.weights.iter().sum::<f64>();
        if self.weights.iter().any(|w| !(*w >= 0.0 && w.is_finite()))
            || sum <= 0.0
            || !sum.is_finite()
        {
            return bad(format!(
                "weights = {:?} must be ≥ 0 with a positive, finite sum",
                self.weights
            ));
        }
        let all_exceptions = self
            .unit_types
            .iter()
            .zip(&self.weights)
            .all(|(k, w)| *w == 0.0 || self.exception_unit_types.contains(k));
        if all_exceptions {
            return bad(
                "every unit type with a positive weight is in exception_unit_types, so no team \
                 can be drawn"
                    .into(),
            );
        }
        if !(0.0..=1.0).contains(&self.start_positions_p) {
            return bad(format!(
                "start_positions_p = {} must be in [0, 1]",
                self.start_positions_p
            ));
        }
        if !(0.0..=1.0).contains(&self.prob_obs_enemy) {
            return bad(format!("prob_obs_enemy = {} must be in [0, 1]", self.prob_obs_enemy));
        }
        let rewards = [
            ("reward_negative_scale", self.reward_negative_scale),
            ("reward_death_value", self.reward_death_value),
            ("reward_win", self.reward_win),
        ];
        if let Some((key, v)) = rewards.iter().find(|(_, v)| !(*v >= 0.0 && v.is_finite())) {
            return bad(format!("{key} = {v} must be a finite number ≥ 0"));
        }
        if !self.reward_defeat.is_finite() {
            return bad(format!("reward_defeat = {} must be finite", self.reward_defeat));
        }
        let rate = self.reward_scale_rate;
        if self.reward_scale && !(rate > 0.0 && rate.is_finite()) {
            return bad(format!("reward_scale_rate = {rate} must be a finite number > 0"));
        }
        if let Some(k) = self.exception_unit_types.iter().find(|k| k.race() != self.race) {
            return bad(format!(
                "exception_unit_types contains `{}`, which is not a {} unit",
                k.name(),
                self.race.name()
            ));
        }
        self.check_read(env)
    }

    /// A parameter that the other settings make inert keeps its default: a value of its
    /// own would be ignored without a word (`reward_scale_rate` without `reward_scale`,
    /// `reward_negative_scale` with `reward_only_positive`, `trigger_phase` against the
    /// passive opponent).
    fn check_read(&self, env: &str) -> Result<(), EnvError> {
        let d = Self::preset(self.race, self.n_units, self.n_enemies);
        let inert = [
            (
                "reward_scale_rate",
                self.reward_scale_rate.to_string(),
                d.reward_scale_rate.to_string(),
                !self.reward_scale,
                "reward_scale = true",
            ),
            (
                "reward_negative_scale",
                self.reward_negative_scale.to_string(),
                d.reward_negative_scale.to_string(),
                self.reward_only_positive,
                "reward_only_positive = false",
            ),
            (
                "trigger_phase",
                self.trigger_phase.to_string(),
                d.trigger_phase.to_string(),
                self.opponent == OpponentKind::Passive,
                "opponent = \"sc2_trigger\"",
            ),
        ];
        for (key, value, default, unread, when) in inert {
            if unread && value != default {
                return Err(EnvError::InvalidParams {
                    env: env.to_string(),
                    message: format!(
                        "{key} = {value} has no effect here: it applies to {when} only (leave \
                         it at {default})"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Number of actions: `6 + n_enemies` (Terran: `6 + max(n_enemies, n_units)`, because
    /// medivacs target allies).
    pub fn n_actions(&self) -> usize {
        let targets = if self.race == Race::Terran {
            self.n_enemies.max(self.n_units)
        } else {
            self.n_enemies
        };
        6 + targets
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_errors_name_the_key() {
        for race in [Race::Protoss, Race::Terran, Race::Zerg] {
            SmacParams::preset(race, 5, 5).validate("x").unwrap();
        }
        let mut p = SmacParams::preset(Race::Zerg, 5, 5);
        p.unit_types[0] = UnitKind::Marine;
        let e = p.validate("zerg_5_vs_5").unwrap_err().to_string();
        assert!(e.contains("unit_types") && e.contains("marine"), "{e}");
        let mut p = SmacParams::preset(Race::Terran, 5, 5);
        p.weights = vec![0.0, 0.0, 1.0];
        assert!(p.validate("t").unwrap_err().to_string().contains("exception"));
        let mut p = SmacParams::preset(Race::Terran, 5, 5);
        p.trigger_phase = 8;
        assert!(p.validate("t").unwrap_err().to_string().contains("trigger_phase"));
        // A parameter the other settings make inert keeps its default.
        let base = SmacParams::preset(Race::Protoss, 5, 5);
        let unread = |edit: fn(&mut SmacParams)| {
            let mut p = base.clone();
            edit(&mut p);
            p.validate("t").unwrap_err().to_string()
        };
        let e = unread(|p| (p.reward_scale, p.reward_scale_rate) = (false, 5.0));
        assert!(
            e.contains(
                "reward_scale_rate = 5 has no effect here: it applies to reward_scale = true \
                 only (leave it at 20)"
            ),
            "{e}"
        );
        let e = unread(|p| p.reward_negative_scale = 3.0);
        assert!(e.contains("reward_negative_scale = 3 has no effect"), "{e}");
        let e = unread(|p| (p.opponent, p.trigger_phase) = (OpponentKind::Passive, 3));
        assert!(e.contains("trigger_phase = 3 has no effect"), "{e}");
        let e = unread(|p| p.exception_unit_types = vec![UnitKind::Zergling]);
        assert!(e.contains("exception_unit_types contains `zergling`, which is not a"), "{e}");
        // Where they are read, they are free.
        let mut p = base.clone();
        (p.reward_only_positive, p.reward_negative_scale) = (false, 3.0);
        (p.reward_scale, p.reward_scale_rate) = (false, 20.0);
        (p.opponent, p.trigger_phase) = (OpponentKind::Passive, 0);
        assert!(p.validate("t").is_ok());
        let mut p = SmacParams::preset(Race::Protoss, 5, 5);
        p.episode_limit = 0;
        let e = p.validate("t").unwrap_err().to_string();
        assert!(e.contains("episode_limit = 0 must be at least 1"), "{e}");
    }
}
