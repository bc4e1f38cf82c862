//! Shared helpers of the policies' unit tests: the sizes of a small team, its observations
//! and visibility, one joint step of `B` envs, acting on it, and the one-step chunk batch of
//! what was acted.

use crate::mappo::ModelConfig;
use crate::policy::{ActMode, ChunkBatch, Policy, StepInput, StepOutput};

/// Agents per team.
pub(crate) const N: usize = 5;
/// Observation size.
pub(crate) const O: usize = 6;
/// Actions.
pub(crate) const A: usize = 4;
/// Hidden size.
pub(crate) const H: usize = 8;
/// State size.
pub(crate) const S: usize = 7;
/// Envs of a joint step.
pub(crate) const B: usize = 2;

/// MAPPO's network options at hidden size `H`.
pub(crate) fn model() -> ModelConfig {
    ModelConfig { hidden: H, ..Default::default() }
}

/// Deterministic observations `[groups, N, O]`.
pub(crate) fn obs(groups: usize, salt: f32) -> Vec<f32> {
    (0..groups * N * O).map(|i| ((i as f32 + salt) * 0.731).sin()).collect()
}

/// Visibility of one team: 0 ↔ 1 and 2 → 3 (one-sided); 4 isolated.
pub(crate) fn visibility() -> Vec<f32> {
    let mut v = vec![0.0; N * N];
    v[1] = 1.0;
    v[N] = 1.0;
    v[2 * N + 3] = 1.0;
    v
}

/// The inputs of one joint step of `B` envs of `N` agents (shapes of [`StepInput`];
/// `h [B, N, H]` serves as both recurrent states).
pub(crate) struct StepData {
    pub obs: Vec<f32>,
    pub state: Vec<f32>,
    pub avail: Vec<f32>,
    pub visible: Vec<f32>,
    pub alive: Vec<f32>,
    pub masks: Vec<f32>,
    pub h: Vec<f32>,
}

impl StepData {
    fn envs(&self) -> usize {
        self.masks.len()
    }
}

/// `policy.act` on `d`; returns `(actions, log_probs, values)`.
pub(crate) fn act(
    policy: &mut dyn Policy,
    d: &StepData,
    mode: ActMode<'_>,
) -> (Vec<u32>, Vec<f32>, Vec<f32>) {
    let b = d.envs();
    let dims = policy.dims();
    let rows = b * dims.n_agents;
    let input = StepInput {
        num_envs: b,
        obs: &d.obs,
        state: &d.state,
        avail: &d.avail,
        visible: &d.visible,
        alive: &d.alive,
        masks: &d.masks,
        h_actor: &d.h,
        h_critic: &d.h,
    };
    let (mut a, mut lp, mut v) = (vec![0u32; rows], vec![0.0; rows], vec![0.0; rows]);
    let mut ha = vec![0.0; rows * dims.actor_hidden];
    let mut hc = vec![0.0; rows * dims.critic_hidden];
    let mut out = StepOutput {
        actions: &mut a,
        log_probs: &mut lp,
        values: &mut v,
        h_actor: &mut ha,
        h_critic: &mut hc,
    };
    policy.act(&input, mode, &mut out);
    (a, lp, v)
}

/// The chunk batch of one step (`L = 1`, `C = B`) holding `d` and what was acted on it.
pub(crate) fn batch(d: &StepData, actions: Vec<u32>, lp: Vec<f32>, v: Vec<f32>) -> ChunkBatch {
    let rows = actions.len();
    ChunkBatch {
        len: 1,
        chunks: d.envs(),
        obs: d.obs.clone(),
        state: d.state.clone(),
        avail: d.avail.clone(),
        visible: d.visible.clone(),
        alive: d.alive.clone(),
        masks: d.masks.clone(),
        valid: vec![1.0; d.envs()],
        rewards: vec![0.0; d.envs()],
        active: d.alive.clone(),
        actions,
        old_log_probs: lp,
        advantages: vec![0.0; rows],
        old_values: v.clone(),
        returns: v,
        h_actor0: d.h.clone(),
        h_critic0: d.h.clone(),
    }
}
