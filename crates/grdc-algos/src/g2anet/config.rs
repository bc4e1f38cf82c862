//! Options of G2ANet (`[g2anet]` in a run configuration, read when `algo` is `g2anet`). The
//! defaults are the reference code's (`common/arguments.py`, `get_g2anet_args`, and the
//! temperature hard-coded in `network/g2anet.py`; spec `baselines.md` §4.5);
//! docs/algorithms/g2anet.md gives each one's role.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// The `[g2anet]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct G2aConfig {
    /// Size `d` of the soft attention's queries, keys and values, in `1..=16384` (default 32,
    /// `attention_dim`).
    pub attention_dim: usize,
    /// Temperature `τ` of the hard attention's Gumbel-softmax, finite and `≥ 1e-6` (default
    /// 0.01, the reference code's).
    pub tau: f32,
    /// The hard attention (default true, the reference code's `hard`); false leaves the soft
    /// attention over every living teammate (G2ANet's "soft only" ablation).
    pub hard: bool,
}

impl Default for G2aConfig {
    fn default() -> Self {
        Self { attention_dim: 32, tau: 0.01, hard: true }
    }
}

impl G2aConfig {
    /// Check the ranges (`attention_dim` in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), `tau` at least [`MIN_TEMPERATURE`](crate::options::MIN_TEMPERATURE)).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("g2anet");
        s.size("attention_dim", self.attention_dim)?;
        s.temperature("tau", self.tau)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_refused_by_name() {
        assert!(G2aConfig::default().validate().is_ok());
        let e = G2aConfig { attention_dim: 0, ..G2aConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "g2anet.attention_dim: 0 must be at least 1");
        let e = G2aConfig { tau: 0.0, ..G2aConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "g2anet.tau");
        let e = G2aConfig { tau: f32::NAN, ..G2aConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "g2anet.tau");
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: G2aConfig = toml::from_str("hard = false\ntau = 0.5").unwrap();
        assert_eq!((c.hard, c.tau, c.attention_dim), (false, 0.5, 32));
        assert!(toml::from_str::<G2aConfig>("heads = 2").is_err());
    }
}
