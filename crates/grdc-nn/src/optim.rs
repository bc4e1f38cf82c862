//! Adam with PyTorch semantics, parameter groups and per-row state reset.
//!
//! For each parameter with a gradient `g` at its step `t` (eqs. (O1)–(O4), `torch.optim.Adam`):
//!
//! ```text
//! (O1) m ← β1 m + (1 − β1) g,      v ← β2 v + (1 − β2) g²
//! (O2) c1 = 1 − β1^t,              c2 = 1 − β2^t
//! (O3) denom = √v / √c2 + eps
//! (O4) p ← p − (lr / c1) · m / denom
//! ```
//! Parameters without a gradient are skipped (their step does not advance), as in PyTorch.

use crate::params::{Grads, ParamId, ParamStore};
use crate::tensor::Tensor;

/// Hyper-parameters of [`Adam`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate (default 5e-4, MAPPO's).
    pub lr: f32,
    /// `β1` (default 0.9).
    pub beta1: f32,
    /// `β2` (default 0.999).
    pub beta2: f32,
    /// `eps` added to the denominator (default 1e-5, MAPPO's `opti_eps`).
    pub eps: f32,
    /// L2 weight decay added to the gradient (default 0).
    pub weight_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 5e-4, beta1: 0.9, beta2: 0.999, eps: 1e-5, weight_decay: 0.0 }
    }
}

/// A set of parameters sharing a learning rate.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamGroup {
    /// Parameters of the group.
    pub ids: Vec<ParamId>,
    /// Learning rate of the group.
    pub lr: f32,
}

/// The per-parameter state of Adam: first and second moments and the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    /// `m` (PyTorch `exp_avg`).
    pub exp_avg: Tensor,
    /// `v` (PyTorch `exp_avg_sq`).
    pub exp_avg_sq: Tensor,
    /// Number of steps taken for this parameter.
    pub step: u64,
}

/// The Adam optimiser over one or more [`ParamGroup`]s of a [`ParamStore`].
#[derive(Clone, Debug)]
pub struct Adam {
    /// Hyper-parameters (`lr` is the default of new groups).
    pub config: AdamConfig,
    groups: Vec<ParamGroup>,
    state: Vec<Option<AdamState>>,
}

impl Adam {
    /// One group with all parameters of `store`.
    pub fn new(config: AdamConfig, store: &ParamStore) -> Self {
        Self::with_groups(config, vec![ParamGroup { ids: store.ids().collect(), lr: config.lr }])
    }

    /// Explicit groups; a parameter must appear in at most one group.
    pub fn with_groups(config: AdamConfig, groups: Vec<ParamGroup>) -> Self {
        let mut seen = std::collections::HashSet::new();
        for g in &groups {
            for id in &g.ids {
                assert!(seen.insert(*id), "Adam: parameter {id:?} is in two groups");
            }
        }
        Self { config, groups, state: Vec::new() }
    }

    /// The groups.
    pub fn groups(&self) -> &[ParamGroup] {
        &self.groups
    }

    /// Set the learning rate of every group (LR annealing).
    pub fn set_lr(&mut self, lr: f32) {
        self.groups.iter_mut().for_each(|g| g.lr = lr);
    }

    /// Set the learning rate of group `i`.
    pub fn set_group_lr(&mut self, i: usize, lr: f32) {
        self.groups[i].lr = lr;
    }

    /// The state of a parameter (None before its first step).
    pub fn state(&self, id: ParamId) -> Option<&AdamState> {
        self.state.get(id.index()).and_then(Option::as_ref)
    }

    /// Replace the state of a parameter (checkpoint restore).
    pub fn set_state(&mut self, id: ParamId, st: AdamState) {
        if self.state.len() <= id.index() {
            self.state.resize(id.index() + 1, None);
        }
        self.state[id.index()] = Some(st);
    }

    /// All parameters of all groups, in group order.
    pub fn param_ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        self.groups.iter().flat_map(|g| g.ids.iter().copied())
    }

    /// One update (O1)–(O4) of every grouped parameter that has a gradient in `grads`.
    pub fn step(&mut self, store: &mut ParamStore, grads: &Grads) {
        let cfg = self.config;
        for gi in 0..self.groups.len() {
            let lr = self.groups[gi].lr;
            for k in 0..self.groups[gi].ids.len() {
                let id = self.groups[gi].ids[k];
                let Some(g) = grads.get(id) else { continue };
                let p = store.get_mut(id);
                assert_eq!(
                    p.shape(),
                    g.shape(),
                    "Adam: gradient shape {:?} vs parameter {:?}",
                    g.shape(),
                    p.shape()
                );
                if self.state.len() <= id.index() {
                    self.state.resize(id.index() + 1, None);
                }
                let st = self.state[id.index()].get_or_insert_with(|| AdamState {
                    exp_avg: Tensor::zeros(p.shape()),
                    exp_avg_sq: Tensor::zeros(p.shape()),
                    step: 0,
                });
                st.step += 1;
                let t = st.step as i32;
                let c1 = 1.0 - cfg.beta1.powi(t);
                let c2 = 1.0 - cfg.beta2.powi(t);
                let step_size = lr / c1;
                let c2_sqrt = c2.sqrt();
                adam_update(
                    p.data_mut(),
                    g.data(),
                    st.exp_avg.data_mut(),
                    st.exp_avg_sq.data_mut(),
                    [cfg.beta1, cfg.beta2, cfg.eps, cfg.weight_decay, step_size, c2_sqrt],
                );
            }
        }
    }

    /// Zero the moments of rows `rows` of parameter `id` (seen as `[rows, last]`), e.g. after
    /// pruning prototypes. The step count is kept.
    pub fn reset_rows(&mut self, id: ParamId, rows: &[usize]) {
        if let Some(Some(st)) = self.state.get_mut(id.index()) {
            let c = st.exp_avg.shape().last();
            let nrows = st.exp_avg.numel() / c.max(1);
            for &r in rows {
                assert!(r < nrows, "reset_rows: row {r} out of range {nrows}");
                st.exp_avg.data_mut()[r * c..(r + 1) * c].fill(0.0);
                st.exp_avg_sq.data_mut()[r * c..(r + 1) * c].fill(0.0);
            }
        }
    }

    /// Forget the whole state of a parameter.
    pub fn reset(&mut self, id: ParamId) {
        if let Some(s) = self.state.get_mut(id.index()) {
            *s = None;
        }
    }
}

/// (O1)–(O4) element-wise; `h = [β1, β2, eps, wd, lr/c1, √c2]`.
fn adam_update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: [f32; 6]) {
    let [b1, b2, eps, wd, step_size, c2s] = h;
    for i in 0..p.len() {
        let gi = if wd != 0.0 { g[i] + wd * p[i] } else { g[i] };
        m[i] = b1 * m[i] + (1.0 - b1) * gi;
        v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
        let denom = v[i].sqrt() / c2s + eps;
        p[i] -= step_size * m[i] / denom;
    }
}
