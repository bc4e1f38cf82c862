//! Options of ROMA (`[roma]` in a run configuration, read when `algo` is `roma`). The
//! defaults are the original's `src/config/algs/qmix_smac_latent.yaml` (spec `baselines.md`
//! §4.6); docs/algorithms/roma.md gives each one's role.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// The `[roma]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RomaConfig {
    /// Size `D` of a role `ρ`, in `1..=16384` (default 3, `latent_dim`).
    pub latent_dim: usize,
    /// Width of the role encoder, the inference net, the role's embedding and the
    /// dissimilarity net, in `1..=16384` (default 16, `NN_HIDDEN_SIZE`).
    pub role_hidden: usize,
    /// Floor `σ²_min` of the roles' variances, finite and `> 0` (default 0.002, `var_floor`).
    pub var_floor: f32,
    /// Weight `c_KL` of the KL from the role encoder to the trajectory posterior, finite and
    /// `> 0` (default 1e-4, `kl_loss_weight`); `1 / c_KL` also caps each step's term.
    pub kl_coef: f32,
    /// Weight `c_H` of the role encoder's entropy, finite and `≥ 0` (default 0.01,
    /// `h_loss_weight`).
    pub entropy_coef: f32,
    /// Weight `c_dis` of the specialisation loss (mutual information and learned
    /// dissimilarity of every pair of roles), finite and `≥ 0` (default 1e-4,
    /// `dis_loss_weight`; 0 switches the term off).
    pub dis_coef: f32,
}

impl Default for RomaConfig {
    fn default() -> Self {
        Self {
            latent_dim: 3,
            role_hidden: 16,
            var_floor: 0.002,
            kl_coef: 1e-4,
            entropy_coef: 0.01,
            dis_coef: 1e-4,
        }
    }
}

impl RomaConfig {
    /// Check the ranges (sizes in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), `var_floor` and `kl_coef` finite and `> 0`, the
    /// other weights finite and `≥ 0`).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("roma");
        s.size("latent_dim", self.latent_dim)?;
        s.size("role_hidden", self.role_hidden)?;
        s.positive("var_floor", self.var_floor)?;
        s.positive("kl_coef", self.kl_coef)?;
        s.non_negative("entropy_coef", self.entropy_coef)?;
        s.non_negative("dis_coef", self.dis_coef)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_refused_by_name() {
        assert!(RomaConfig::default().validate().is_ok());
        let e = RomaConfig { latent_dim: 0, ..RomaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "roma.latent_dim: 0 must be at least 1");
        let e = RomaConfig { var_floor: 0.0, ..RomaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "roma.var_floor");
        let e = RomaConfig { kl_coef: 0.0, ..RomaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "roma.kl_coef");
        let e = RomaConfig { dis_coef: -1.0, ..RomaConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "roma.dis_coef");
        let e = RomaConfig { entropy_coef: f32::NAN, ..RomaConfig::default() }.validate();
        assert_eq!(e.unwrap_err().path(), "roma.entropy_coef");
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: RomaConfig = toml::from_str("latent_dim = 4\ndis_coef = 0.0").unwrap();
        assert_eq!((c.latent_dim, c.dis_coef, c.role_hidden), (4, 0.0, 16));
        assert!(toml::from_str::<RomaConfig>("dis_time = 0").is_err());
    }
}
