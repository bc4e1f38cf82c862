//! Options of RODE (`[rode]` in a run configuration, read when `algo` is `rode`). The
//! defaults are those of the original's `src/config/algs/rode.yaml` (spec `baselines.md`
//! §3.5); docs/algorithms/rode.md gives each one's role.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// Which rules turn the clusters of action representations into role action spaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionRules {
    /// `smac` on the combat scenarios, `none` elsewhere.
    Auto,
    /// The original's rules for SMAC's action layout (0 no-op, 1 stop, 2–5 moves, then the
    /// attacks): a cluster with exactly two actions besides no-op and stop keeps its actions,
    /// one with three or more also gets stop and the moves, smaller ones are dropped; every
    /// space gets the no-op; fewer than three spaces are padded by repeating the first two.
    Smac,
    /// Every non-empty cluster is a role's action space as it is (fewer than three are
    /// padded the same way).
    None,
}

/// How the action representations are grouped into roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Clustering {
    /// RODE's k-means into `n_role_clusters` clusters; a role's representation is the mean
    /// of its actions'.
    Kmeans,
    /// SR-MARL's SIRD ([`super::sird`]): communities of a kNN similarity graph by
    /// structural-entropy minimisation, as many as it finds; a role's representation is its
    /// community's entropy-weighted mean.
    Sird,
}

/// Which critic trains the role choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoleCriticKind {
    /// A role-level critic of its own ([`super::critic`]): the role's log-probability at a
    /// decision step gets a PPO term of its own with the advantage of the `c`-step macro
    /// transition, as the original trains its role Q-values on those transitions (spec
    /// option (c), faithful).
    Macro,
    /// No second critic: the role's log-probability joins its step's PPO ratio and gets
    /// that step's advantage (the spec's simple option).
    Step,
}

/// The `[rode]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RodeConfig {
    /// Clusters of the k-means over the action representations, at least 1 (default 5,
    /// `n_role_clusters`); a new run refuses more than the env's `A` actions
    /// ([`RodeConfig::check_clusters`]), and a saved run's larger value forms `A`.
    pub n_role_clusters: usize,
    /// Steps between role choices `c`, at least 1 (default 5, `role_interval`): an agent
    /// picks a role at the episode's steps `0, c, 2c, …` and keeps it in between.
    pub role_interval: usize,
    /// Size `D` of the action and role representations, in `1..=16384` (default 20,
    /// `action_latent_dim`).
    pub action_latent_dim: usize,
    /// Size of the observation code of the action-representation model, in `1..=16384`
    /// (default 32, `state_latent_dim`).
    pub state_latent_dim: usize,
    /// Env steps after which the role action spaces are formed, once (default 50 000,
    /// `role_action_spaces_update_start`). Until then the action-representation model
    /// trains and every agent acts uniformly over its available actions.
    pub role_update_start: u64,
    /// The rules from clusters to action spaces (default `auto`).
    pub action_rules: ActionRules,
    /// The grouping of the action representations (default `kmeans`; `sird` is SR-MARL).
    pub clustering: Clustering,
    /// Weight of the action-representation model's loss in the actor loss, `≥ 0`
    /// (default 1; the original trains it alone with its own optimiser).
    pub encoder_coef: f32,
    /// Weight of the reward term inside that loss, `≥ 0` (default 10, hard-coded in the
    /// original).
    pub reward_coef: f32,
    /// The critic of the role choice (default `macro`).
    pub role_critic: RoleCriticKind,
}

impl Default for RodeConfig {
    fn default() -> Self {
        Self {
            n_role_clusters: 5,
            role_interval: 5,
            action_latent_dim: 20,
            state_latent_dim: 32,
            role_update_start: 50_000,
            action_rules: ActionRules::Auto,
            clustering: Clustering::Kmeans,
            encoder_coef: 1.0,
            reward_coef: 10.0,
            role_critic: RoleCriticKind::Macro,
        }
    }
}

impl RodeConfig {
    /// Check the ranges (counts at least 1, sizes in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), the weights finite and `≥ 0`).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("rode");
        s.at_least_one("n_role_clusters", self.n_role_clusters as u64)?;
        s.at_least_one("role_interval", self.role_interval as u64)?;
        s.size("action_latent_dim", self.action_latent_dim)?;
        s.size("state_latent_dim", self.state_latent_dim)?;
        s.non_negative("encoder_coef", self.encoder_coef)?;
        s.non_negative("reward_coef", self.reward_coef)
    }

    /// The rules in force on an env whose actions follow SMAC's layout (`smac_actions`) or
    /// not, with `n_actions` actions; `smac` needs the six fixed actions.
    pub fn resolve_rules(
        &self,
        smac_actions: bool,
        n_actions: usize,
    ) -> Result<ActionRules, OptionError> {
        let rules = match self.action_rules {
            ActionRules::Auto if smac_actions => ActionRules::Smac,
            ActionRules::Auto => ActionRules::None,
            r => r,
        };
        if rules == ActionRules::Smac && n_actions < 7 {
            let message = format!(
                "\"smac\" needs SMAC's action layout (no-op, stop, 4 moves, attacks); this \
                 env has {n_actions} actions"
            );
            return Err(Section("rode").error("action_rules", message));
        }
        Ok(rules)
    }

    /// k-means forms at most one cluster per action (R1): more clusters than the env's
    /// `n_actions` actions are refused in a new run's configuration, not silently cut to
    /// `n_actions`. SIRD does not read `n_role_clusters`.
    pub fn check_clusters(&self, n_actions: usize) -> Result<(), OptionError> {
        if self.clustering == Clustering::Kmeans && self.n_role_clusters > n_actions {
            let message = format!(
                "{} clusters of {n_actions} actions: k-means forms at most one cluster per \
                 action",
                self.n_role_clusters
            );
            return Err(Section("rode").error("n_role_clusters", message));
        }
        Ok(())
    }

    /// Role heads the actor keeps for `n_actions` actions: every space the rules can
    /// produce (k-means: `n_role_clusters` clusters; SIRD: up to one community per action;
    /// padding to at least four).
    pub fn max_roles(&self, n_actions: usize) -> usize {
        match self.clustering {
            Clustering::Kmeans => self.n_role_clusters.min(n_actions),
            Clustering::Sird => n_actions,
        }
        .max(4)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_refused_by_name() {
        assert!(RodeConfig::default().validate().is_ok());
        let e = RodeConfig { role_interval: 0, ..RodeConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "rode.role_interval: 0 must be at least 1");
        let e = RodeConfig { n_role_clusters: 0, ..RodeConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "rode.n_role_clusters");
        let many = RodeConfig { n_role_clusters: 6, ..RodeConfig::default() };
        assert!(many.check_clusters(6).is_ok());
        let e = many.check_clusters(5).unwrap_err();
        assert_eq!(
            e.to_string(),
            "rode.n_role_clusters: 6 clusters of 5 actions: k-means forms at most one cluster \
             per action"
        );
        let sird = RodeConfig { clustering: Clustering::Sird, ..many };
        assert!(sird.check_clusters(5).is_ok(), "SIRD does not read n_role_clusters");
        let e =
            RodeConfig { encoder_coef: f32::NAN, ..RodeConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "rode.encoder_coef");
        let e = RodeConfig { reward_coef: -1.0, ..RodeConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "rode.reward_coef");
    }

    #[test]
    fn auto_rules_follow_the_action_layout_and_smac_needs_it() {
        let c = RodeConfig::default();
        assert_eq!(c.resolve_rules(true, 11).unwrap(), ActionRules::Smac);
        assert_eq!(c.resolve_rules(false, 5).unwrap(), ActionRules::None);
        let forced = RodeConfig { action_rules: ActionRules::Smac, ..c.clone() };
        let e = forced.resolve_rules(false, 5).unwrap_err();
        assert_eq!(e.path(), "rode.action_rules");
        assert!(e.message.contains("5 actions"), "{e}");
        let none = RodeConfig { action_rules: ActionRules::None, ..c };
        assert_eq!(none.resolve_rules(true, 11).unwrap(), ActionRules::None);
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: RodeConfig = toml::from_str("role_interval = 3\naction_rules = \"none\"").unwrap();
        assert_eq!((c.role_interval, c.action_rules, c.n_role_clusters), (3, ActionRules::None, 5));
        let c: RodeConfig = toml::from_str("role_critic = \"step\"").unwrap();
        assert_eq!(c.role_critic, RoleCriticKind::Step);
        assert_eq!(RodeConfig::default().role_critic, RoleCriticKind::Macro);
        assert!(toml::from_str::<RodeConfig>("role_critic = \"qmix\"").is_err());
        let c: RodeConfig = toml::from_str("clustering = \"sird\"").unwrap();
        assert_eq!((c.clustering, c.max_roles(11), c.max_roles(2)), (Clustering::Sird, 11, 4));
        assert_eq!(RodeConfig::default().max_roles(11), 5);
        assert!(toml::from_str::<RodeConfig>("clustering = \"dbscan\"").is_err());
        assert!(toml::from_str::<RodeConfig>("action_rules = \"starcraft\"").is_err());
        assert!(toml::from_str::<RodeConfig>("n_roles = 3").is_err());
    }
}
