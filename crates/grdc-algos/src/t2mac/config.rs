//! Options of T2MAC (`[t2mac]` in a run configuration, read when `algo` is `t2mac`). The
//! defaults are those of the original's `tmac_p2p_comm` (`src/config/algs/tmac_p2p_comm.yaml`
//! and the values hard-coded in its agent and controller; spec `baselines.md` §3.4);
//! docs/algorithms/t2mac.md gives each one's role.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// How the target selector of (E6) scores and is trained by (E9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectorKind {
    /// A sigmoid per ordered pair, trained by binary cross-entropy towards "this message
    /// would lower the receiver's uncertainty by more than `min_uncer`": a sender may
    /// address several teammates, or none.
    Pairwise,
    /// The original's softmax over all `N` agents, the sender's own slot included, trained
    /// by cross-entropy towards the teammate whose uncertainty would fall most (or the
    /// sender itself, silence, when no fall exceeds `min_uncer`): at most one target at a
    /// threshold above 0.5.
    Softmax,
}

/// How the final evidence of (E8) becomes the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyHead {
    /// The evidence as logits, `π ∝ exp(E)` over the available actions: the policy sharpens
    /// as fast as MAPPO's.
    Logits,
    /// The mean of the Dirichlet `α = E + 1`, `π ∝ E + 1`: a probability of 0.9 among 11
    /// actions needs an evidence of about 90, so the policy sharpens slowly.
    DirichletMean,
}

/// The `[t2mac]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct T2macConfig {
    /// Size of the query, key and value heads `D`, in `1..=16384` (default 64, `n_key`,
    /// `n_query`, `n_value`).
    pub key_dim: usize,
    /// The policy of the final evidence (default `logits`).
    pub policy: PolicyHead,
    /// Scores and training of the target selector (default `softmax`, the original's).
    pub selector: SelectorKind,
    /// Hidden units of the target selector, in `1..=16384` (default 64, the agent's hidden
    /// size; the original's selector is a two-layer net of that width).
    pub selector_hidden: usize,
    /// Agent `i` sends to `j ≠ i` when the selector's probability of `j` exceeds this, in
    /// `[0, 1]` (default 0.75, the original's; with the softmax at most one target).
    pub send_threshold: f32,
    /// Weight `β` of the received, fused evidence in the final evidence, `≥ 0`
    /// (default 0.1, hard-coded in the original).
    pub fused_scale: f32,
    /// Uncertainty reduction above which a message counts as useful, in `[0, 1]`
    /// (default 0.1, `min_uncer`): the selector learns to stay silent where no teammate's
    /// uncertainty would fall by more.
    pub min_uncer: f32,
    /// Weight of the selector's cross-entropy in the actor loss, `≥ 0` (default 1). 0
    /// leaves the selector at its initialisation, which is what the stored code does: its
    /// label is always 0 and its cross-entropy, with the arguments swapped, is a constant.
    pub selector_coef: f32,
}

impl Default for T2macConfig {
    fn default() -> Self {
        Self {
            key_dim: 64,
            policy: PolicyHead::Logits,
            selector: SelectorKind::Softmax,
            selector_hidden: 64,
            send_threshold: 0.75,
            fused_scale: 0.1,
            min_uncer: 0.1,
            selector_coef: 1.0,
        }
    }
}

impl T2macConfig {
    /// Check the ranges (sizes in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), the threshold and `min_uncer` in `[0, 1]`,
    /// the weights finite and `≥ 0`).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("t2mac");
        s.size("key_dim", self.key_dim)?;
        s.size("selector_hidden", self.selector_hidden)?;
        s.within("send_threshold", self.send_threshold, (0.0, 1.0), false)?;
        s.non_negative("fused_scale", self.fused_scale)?;
        s.within("min_uncer", self.min_uncer, (0.0, 1.0), false)?;
        s.non_negative("selector_coef", self.selector_coef)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_refused_by_name() {
        assert!(T2macConfig::default().validate().is_ok());
        let e = T2macConfig { key_dim: 0, ..T2macConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "t2mac.key_dim: 0 must be at least 1");
        let e =
            T2macConfig { send_threshold: 1.5, ..T2macConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "t2mac.send_threshold: 1.5 must be in [0, 1]");
        let e =
            T2macConfig { fused_scale: f32::NAN, ..T2macConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "t2mac.fused_scale");
        let e = T2macConfig { min_uncer: -0.1, ..T2macConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "t2mac.min_uncer");
        let e =
            T2macConfig { selector_coef: -1.0, ..T2macConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "t2mac.selector_coef");
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: T2macConfig = toml::from_str("key_dim = 8\nselector = \"softmax\"").unwrap();
        assert_eq!((c.key_dim, c.selector, c.selector_hidden), (8, SelectorKind::Softmax, 64));
        assert!(toml::from_str::<T2macConfig>("selector = \"gumbel\"").is_err());
        let c: T2macConfig = toml::from_str("policy = \"dirichlet_mean\"").unwrap();
        assert_eq!(c.policy, PolicyHead::DirichletMean);
        assert!(toml::from_str::<T2macConfig>("comm_coef = 0.05").is_err());
        assert!(toml::from_str::<T2macConfig>("key_dim = -1").is_err());
    }
}
