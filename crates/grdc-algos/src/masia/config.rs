//! Options of MASIA (`[masia]` in a run configuration, read when `algo` is `masia`). The
//! defaults are those of the original's `src/config/algs/masia.yaml` (spec `baselines.md`
//! §3.2); docs/algorithms/masia.md gives each one's role.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// The `[masia]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MasiaConfig {
    /// Query and key size of the aggregator's self-attention `d_a`, in `1..=16384` (default 16,
    /// `attn_embed_dim`).
    pub attn_dim: usize,
    /// Value size and recurrent state of the aggregator `E`, in `1..=16384` (default 32,
    /// `encoder_hidden_dim`).
    pub encoder_hidden: usize,
    /// Latent size per agent `D`, in `1..=16384` (default 8, `state_repre_dim`): the joint latent
    /// `z` has `N·D` values.
    pub latent_dim: usize,
    /// Size of the observation embedding of the policy, in `1..=16384` (default 32,
    /// `ob_embed_dim`).
    pub ob_embed: usize,
    /// Size of the per-agent action embedding of the transition model, in `1..=16384` (default 8,
    /// `action_embed_dim`).
    pub action_embed: usize,
    /// Width of the latent model's MLPs, in `1..=16384` (default 64, `model_hidden_dim`).
    pub model_hidden: usize,
    /// Size of the projection in which latents are compared, in `1..=16384` (default 32,
    /// `spr_dim`).
    pub spr_dim: usize,
    /// Prediction horizon `K` of the transition model (default 2, `pred_len`; 0 compares
    /// the latents of the same step only).
    pub pred_len: usize,
    /// Weight of the whole representation loss `λ_repr`, finite and `≥ 0` (default 1,
    /// `repr_coef`; 0 trains the aggregator by the policy loss alone).
    pub repr_coef: f32,
    /// Weight of the multi-step latent prediction `λ_spr`, finite and `≥ 0` (default 1,
    /// `spr_coef`).
    pub spr_coef: f32,
    /// Weight of the reward prediction `λ_rew`, finite and `≥ 0` (default 1,
    /// `rew_pred_coef`).
    pub rew_coef: f32,
}

impl Default for MasiaConfig {
    fn default() -> Self {
        Self {
            attn_dim: 16,
            encoder_hidden: 32,
            latent_dim: 8,
            ob_embed: 32,
            action_embed: 8,
            model_hidden: 64,
            spr_dim: 32,
            pred_len: 2,
            repr_coef: 1.0,
            spr_coef: 1.0,
            rew_coef: 1.0,
        }
    }
}

impl MasiaConfig {
    /// Check the ranges (every size in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), every weight finite and `≥ 0`).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("masia");
        s.size("attn_dim", self.attn_dim)?;
        s.size("encoder_hidden", self.encoder_hidden)?;
        s.size("latent_dim", self.latent_dim)?;
        s.size("ob_embed", self.ob_embed)?;
        s.size("action_embed", self.action_embed)?;
        s.size("model_hidden", self.model_hidden)?;
        s.size("spr_dim", self.spr_dim)?;
        s.non_negative("repr_coef", self.repr_coef)?;
        s.non_negative("spr_coef", self.spr_coef)?;
        s.non_negative("rew_coef", self.rew_coef)
    }

    /// Whether the transition model is trained (a positive weight on one of its terms).
    pub fn latent_model(&self) -> bool {
        self.repr_coef > 0.0 && (self.spr_coef > 0.0 || self.rew_coef > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_refused_by_name() {
        assert!(MasiaConfig::default().validate().is_ok());
        let e = MasiaConfig { latent_dim: 0, ..MasiaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "masia.latent_dim: 0 must be at least 1");
        let e = MasiaConfig { spr_coef: -1.0, ..MasiaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "masia.spr_coef");
        let e =
            MasiaConfig { repr_coef: f32::NAN, ..MasiaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "masia.repr_coef");
        let off = MasiaConfig { spr_coef: 0.0, rew_coef: 0.0, ..MasiaConfig::default() };
        assert!(!off.latent_model() && MasiaConfig::default().latent_model());
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: MasiaConfig = toml::from_str("pred_len = 3\nlatent_dim = 4").unwrap();
        assert_eq!((c.pred_len, c.latent_dim, c.attn_dim), (3, 4, 16));
        assert!(toml::from_str::<MasiaConfig>("horizon = 2").is_err());
    }
}
