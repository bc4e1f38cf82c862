//! Options of the communication baselines (`[comm]` in a run configuration, read when
//! `algo` is `commnet`, `ic3net`, `tarmac` or `dgn`). The presets
//! `configs/algo/{commnet,ic3net,tarmac,dgn}.toml` follow the reference configurations named
//! in spec `baselines.md` §4.1–§4.4.

use crate::options::{OptionError, Section};
use serde::{Deserialize, Serialize};

/// Who may send to whom.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommGraph {
    /// Every living teammate `j ≠ i` (the originals: a broadcast channel).
    All,
    /// The living teammates `i` sees or that see `i` (GRDC's interaction graph; with a
    /// vision radius the channel becomes local).
    Visible,
}

/// The `[comm]` options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommConfig {
    /// Communication rounds per env step `P`, at least 1 (CommNet's `comm_passes`, default
    /// 1; the TarMAC preset sets 2).
    pub passes: usize,
    /// Size of TarMAC's signature (key) and query `d_k`, in `1..=16384` (default 16, the TarMAC
    /// paper's).
    pub key_dim: usize,
    /// The channel (default `all`; the DGN preset sets `visible`).
    pub graph: CommGraph,
    /// DGN's attention heads `M` per relation layer, in `1..=16384` (default 1; the DGN preset
    /// sets 4). CommNet and TarMAC ignore it.
    pub heads: usize,
    /// DGN+R's weight `λ` of the temporal relation regularisation, finite and `≥ 0` (default
    /// 0 = plain DGN; the `dgn_r` preset sets 0.1, the original's). CommNet and TarMAC
    /// ignore it.
    pub relation_kl: f32,
    /// IC3Net's talk/silent gate on TarMAC's senders (XuanCe's `use_gate`; default false,
    /// the paper's TarMAC). IC3Net always has it; CommNet (that would be IC3Net) and DGN
    /// refuse it.
    pub gate: bool,
}

impl Default for CommConfig {
    fn default() -> Self {
        Self {
            passes: 1,
            key_dim: 16,
            graph: CommGraph::All,
            heads: 1,
            relation_kl: 0.0,
            gate: false,
        }
    }
}

impl CommConfig {
    /// Check the ranges (`passes`, `key_dim`, `heads` in `1..=`[`MAX_SIZE`](crate::options::MAX_SIZE), `relation_kl` finite and
    /// `≥ 0`).
    pub fn validate(&self) -> Result<(), OptionError> {
        let s = Section("comm");
        s.size("passes", self.passes)?;
        s.size("key_dim", self.key_dim)?;
        s.size("heads", self.heads)?;
        s.non_negative("relation_kl", self.relation_kl)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_counts_are_refused_by_name() {
        assert!(CommConfig::default().validate().is_ok());
        let e = CommConfig { passes: 0, ..CommConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "comm.passes: 0 must be at least 1");
        let e = CommConfig { key_dim: 0, ..CommConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "comm.key_dim");
        let e = CommConfig { heads: 0, ..CommConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "comm.heads");
        let e = CommConfig { relation_kl: -0.1, ..CommConfig::default() }.validate().unwrap_err();
        assert_eq!(e.path(), "comm.relation_kl");
    }

    #[test]
    fn the_section_reads_from_toml_and_rejects_unknown_keys() {
        let c: CommConfig = toml::from_str("passes = 3\ngraph = \"visible\"").unwrap();
        assert_eq!((c.passes, c.key_dim, c.graph, c.gate), (3, 16, CommGraph::Visible, false));
        assert!(toml::from_str::<CommConfig>("gate = true").unwrap().gate);
        assert!(toml::from_str::<CommConfig>("rounds = 2").is_err());
        assert!(toml::from_str::<CommConfig>("graph = \"local\"").is_err());
    }
}
