//! Options of TGCNet (`[tgcnet]` in a run configuration, read when `algo` is `tgcnet`). The
//! defaults are those of the original's `src/config/algs/tgcnet.yaml` and its hard-coded
//! Gumbel temperature (spec `baselines.md` §3.3); docs/algorithms/tgcnet.md gives each one's
//! role.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// How the hard-attention graph is scored and whether it trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraphMode {
    /// The paper's intent: receiver `i`'s query from `h_i`, sender `j`'s key from `h_j`,
    /// and the straight-through gradient of the hard Gumbel sample, so the graph trains.
    Paper,
    /// The original code: query and key are both the concatenation of all hidden states
    /// (one score for every pair of a team, edges differ only through the Gumbel noise) and
    /// the rounding passes no gradient, so the scoring layers never change.
    Code,
}

/// What the centralised critic reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TgcCritic {
    /// The global state, as for every other method on the chassis.
    State,
    /// The original's graph coarsening of all observations over the actor's hard graph
    /// (its mixer's stand-in for the state): `V(u)`, docs/algorithms/tgcnet.md (G1)–(G5).
    Coarsened,
    /// The coarsening followed by the global state: `V([u ‖ s])`.
    CoarsenedState,
}

/// The `[tgcnet]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TgcConfig {
    /// Heads of the hard-attention graph `K_e`, in `1..=16384` (default 2, `enc_att_heads`):
    /// an edge is on when any head switches it on.
    pub graph_heads: usize,
    /// Size of the additive attention of each graph head `D_e`, in `1..=16384` (default 128,
    /// `att_enc_dim`).
    pub graph_dim: usize,
    /// Temperature `τ` of the graph's Gumbel-softmax, finite and `≥ 1e-6` (default 0.01, the
    /// original's hard-coded value). It sets the straight-through gradient only; the sample
    /// itself is the arg-max.
    pub tau: f32,
    /// Transformer blocks across agents `L_d`, in `1..=16384` (default 2, `num_layers`).
    pub blocks: usize,
    /// Attention heads of each block, in `1..=16384` (default 4, `dec_att_heads`).
    pub block_heads: usize,
    /// Size of each block head, in `1..=16384` (default 32, `att_dec_dim`).
    pub head_dim: usize,
    /// Scoring and training of the graph (default `paper`).
    pub graph: GraphMode,
    /// The critic's input (default `state`).
    pub critic: TgcCritic,
    /// Width of the coarsening's graph convolutions `E`, in `1..=16384` (default 32,
    /// `coarsening_embed_dim`); read when `critic` is not `state`.
    pub coarsen_dim: usize,
}

impl Default for TgcConfig {
    fn default() -> Self {
        Self {
            graph_heads: 2,
            graph_dim: 128,
            tau: 0.01,
            blocks: 2,
            block_heads: 4,
            head_dim: 32,
            graph: GraphMode::Paper,
            critic: TgcCritic::State,
            coarsen_dim: 32,
        }
    }
}

impl TgcConfig {
    /// Check the ranges (every size in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), `tau` at least [`MIN_TEMPERATURE`](crate::options::MIN_TEMPERATURE)).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("tgcnet");
        s.size("graph_heads", self.graph_heads)?;
        s.size("graph_dim", self.graph_dim)?;
        s.temperature("tau", self.tau)?;
        s.size("blocks", self.blocks)?;
        s.size("block_heads", self.block_heads)?;
        s.size("head_dim", self.head_dim)?;
        s.size("coarsen_dim", self.coarsen_dim)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_refused_by_name() {
        assert!(TgcConfig::default().validate().is_ok());
        let e = TgcConfig { graph_heads: 0, ..TgcConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "tgcnet.graph_heads: 0 must be at least 1");
        let e = TgcConfig { tau: 0.0, ..TgcConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "tgcnet.tau");
        let e = TgcConfig { tau: f32::INFINITY, ..TgcConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "tgcnet.tau");
        let e = TgcConfig { head_dim: 0, ..TgcConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "tgcnet.head_dim");
        let e = TgcConfig { coarsen_dim: 0, ..TgcConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "tgcnet.coarsen_dim: 0 must be at least 1");
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: TgcConfig = toml::from_str("blocks = 1\ngraph = \"code\"").unwrap();
        assert_eq!((c.blocks, c.graph, c.graph_heads), (1, GraphMode::Code, 2));
        assert!(toml::from_str::<TgcConfig>("layers = 2").is_err());
        assert!(toml::from_str::<TgcConfig>("graph = \"soft\"").is_err());
        let c: TgcConfig = toml::from_str("critic = \"coarsened_state\"").unwrap();
        assert_eq!((c.critic, c.coarsen_dim), (TgcCritic::CoarsenedState, 32));
        assert!(toml::from_str::<TgcConfig>("critic = \"mixer\"").is_err());
    }
}
