//! RODE's role-level critic on the MAPPO chassis (`role_critic = "macro"`, spec
//! `baselines.md` §3.5 option (c)): a centralised team value of the global state at the
//! decision steps, trained on the `c`-step macro transitions of the role choice.
//!
//! ```text
//! (O10) V^m(s) = w_3 · LN(act(W_2 LN(act(W_1 LN(s) + b_1)) + b_2)) + b_3
//! ```
//! The original's role mixer (QMIX over the agents' role Q-values, its hypernetworks fed the
//! state at the decision steps) becomes this value of the same state (porting rule C4); its
//! target, the interval's summed rewards plus `γ` times the next decision's value, is the
//! chassis' macro GAE (`crate::gae`, eqs. (6)–(9)). The critic has no recurrence: the mixer
//! reads the state alone. Its parameters are `critic.role.*` in the critic store.

use grdc_nn::ops::Activation;
use grdc_nn::{LayerNorm, Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use crate::mappo::ModelConfig;

/// The parameters of (O10).
#[derive(Debug, Clone)]
pub struct RoleCritic {
    norm_in: Option<LayerNorm>,
    fc1: Linear,
    ln1: LayerNorm,
    fc2: Linear,
    ln2: LayerNorm,
    head: Linear,
    act: Activation,
    state_dim: usize,
}

impl RoleCritic {
    /// Register (O10) for `state_dim` state features in the critic store `store` with the
    /// chassis' width, activation and input LayerNorm (`feature_norm`) of `cfg`.
    pub fn new(
        store: &mut ParamStore,
        state_dim: usize,
        cfg: &ModelConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let (h, g) = (cfg.hidden, cfg.activation.gain());
        let norm_in =
            cfg.feature_norm.then(|| LayerNorm::new(store, "critic.role.norm", state_dim));
        Self {
            norm_in,
            fc1: Linear::new(store, "critic.role.fc1", state_dim, h, g, rng),
            ln1: LayerNorm::new(store, "critic.role.ln1", h),
            fc2: Linear::new(store, "critic.role.fc2", h, h, g, rng),
            ln2: LayerNorm::new(store, "critic.role.ln2", h),
            head: Linear::new(store, "critic.role.value_head", h, 1, 1.0, rng),
            act: cfg.activation.activation(),
            state_dim,
        }
    }

    /// (O10) for every row of `state`.
    ///
    /// # Shapes
    /// `state [R, S]` → `[R]`.
    pub fn forward(&self, tape: &mut Tape<'_>, state: Var) -> Var {
        let rows = tape.shape(state).dims()[0];
        let mut x = state;
        if let Some(n) = &self.norm_in {
            x = n.forward(tape, x);
        }
        let x = self.fc1.forward_act(tape, x, self.act);
        let x = self.ln1.forward(tape, x);
        let x = self.fc2.forward_act(tape, x, self.act);
        let x = self.ln2.forward(tape, x);
        let v = self.head.forward(tape, x);
        tape.reshape(v, [rows])
    }

    /// (O10) of the states `state [R·S]` as a slice.
    ///
    /// # Shapes
    /// `state [R·S]` → `[R]`.
    pub fn forward_slice(&self, tape: &mut Tape<'_>, state: &[f32]) -> Var {
        let rows = state.len() / self.state_dim;
        let s = tape.constant_slice([rows, self.state_dim], state);
        self.forward(tape, s)
    }
}
