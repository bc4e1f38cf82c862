//! The single-environment trait.
//!
//! An [`Env`] value holds the *immutable parameters* of a task (agent counts, sizes, reward
//! weights). The mutable part of an episode is a plain-data [`Env::State`] that the caller owns,
//! and all randomness comes from an explicit [`EnvRng`]. This keeps an env trivially
//! clonable, serialisable (checkpoints) and safe to step from many threads.

use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::rng::EnvRng;

/// Static sizes and names of an environment, fixed at construction.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Registered name, e.g. `cn3` or `protoss_5_vs_5`.
    pub name: String,
    /// Number of learning agents `N`.
    pub n_agents: usize,
    /// Per-agent observation size `O`.
    pub obs_dim: usize,
    /// Global (critic) state size `S`.
    pub state_dim: usize,
    /// Number of discrete actions `A` per agent.
    pub n_actions: usize,
    /// Maximum episode length; reaching it truncates the episode.
    pub episode_limit: usize,
    /// Names of the env-specific per-episode statistics, in the order of
    /// [`Env::episode_stats`].
    pub stat_names: Vec<&'static str>,
    /// Whether the task has a win condition (SMAC) whose rate should be reported.
    pub has_win: bool,
}

/// Result of one joint step of all agents of one env.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepResult {
    /// Team reward of this step.
    pub reward: f32,
    /// The episode ended by the task's own rule (all enemies dead, …); no bootstrap.
    pub terminated: bool,
    /// The episode was cut by the time limit; the value of the final observation should be
    /// bootstrapped.
    pub truncated: bool,
    /// The episode was won (only meaningful when it ended and the spec has a win condition).
    pub won: bool,
}

impl StepResult {
    /// The episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Mutable output views of one env, all row-major `f32`.
///
/// # Shapes
/// - `obs`: `[N, O]`
/// - `state`: `[S]`
/// - `avail`: `[N, A]`, 1 = available
/// - `visible`: `[N, N]`, `visible[i, j]` = 1 when agent `i` observes agent `j` (`i ≠ j`, both alive)
/// - `alive`: `[N]`, 1 while the agent is alive
pub struct EnvViews<'a> {
    /// Per-agent observations `[N, O]`.
    pub obs: &'a mut [f32],
    /// Global state `[S]`.
    pub state: &'a mut [f32],
    /// Available-action mask `[N, A]`.
    pub avail: &'a mut [f32],
    /// Visibility graph `[N, N]`.
    pub visible: &'a mut [f32],
    /// Alive mask `[N]`.
    pub alive: &'a mut [f32],
}

/// Write the state's timestep feature (SMACv2's `state_timestep_number`) into the last
/// element of `state`: steps taken over the episode limit, 0 after a reset and 1 at the limit.
pub(crate) fn write_timestep(state: &mut [f32], t: u32, limit: usize) {
    if let Some(last) = state.last_mut() {
        *last = (f64::from(t) / limit as f64) as f32;
    }
}

/// One cooperative multi-agent task.
///
/// Implementations must be deterministic functions of `(params, state, actions, rng)` and must
/// not allocate in [`Env::step`] or [`Env::observe`].
pub trait Env: Send + Sync + 'static {
    /// Plain-data state of one episode in progress.
    type State: Clone + Send + Sync + Serialize + DeserializeOwned + 'static;

    /// Sizes and names.
    fn spec(&self) -> &EnvSpec;

    /// A state with all buffers allocated; its contents are overwritten by [`Env::reset`].
    fn blank_state(&self) -> Self::State;

    /// Start a new episode in place.
    fn reset(&self, state: &mut Self::State, rng: &mut EnvRng);

    /// Apply the joint action (`actions.len() == N`, each already validated against the
    /// availability mask) and advance one step.
    fn step(&self, state: &mut Self::State, actions: &[u32], rng: &mut EnvRng) -> StepResult;

    /// Write observations, state, masks and visibility of the current state.
    fn observe(&self, state: &Self::State, out: EnvViews<'_>);

    /// Each agent's own reward `out [N]` for the step that led to `state` (called right
    /// after [`Env::step`], before an auto-reset), where the task defines one per agent:
    /// MPE2's `simple_spread` (its local and global parts) and `simple_tag` (the two sides).
    /// `team` is that step's team reward ([`StepResult::reward`]), which the default, a
    /// cooperative task, gives every agent.
    fn agent_rewards(&self, state: &Self::State, team: f32, out: &mut [f32]) {
        let _ = state;
        out.fill(team);
    }

    /// Env-specific statistics of the episode that just ended, in the order of
    /// [`EnvSpec::stat_names`] (`out.len() == stat_names.len()`).
    fn episode_stats(&self, state: &Self::State, out: &mut [f64]) {
        let _ = state;
        out.fill(0.0);
    }

    /// Names of the scripted reference policies this env offers (besides the generic
    /// `random`), e.g. `greedy_assignment`.
    fn scripted_policies(&self) -> &'static [&'static str] {
        &[]
    }

    /// Actions `[N]` of scripted policy number `policy` (an index into
    /// [`Env::scripted_policies`]) for `state`.
    fn scripted_actions(
        &self,
        policy: usize,
        state: &Self::State,
        rng: &mut EnvRng,
        actions: &mut [u32],
    ) {
        let _ = (policy, state, rng);
        actions.fill(0);
    }

    /// Suggested smallest number of envs one parallel task of a [`crate::VecEnv`] steps
    /// (the initial [`crate::VecEnvApi::set_parallel_grain`]): cheap envs want larger grains
    /// so that a task outweighs the cost of waking a thread.
    fn parallel_grain(&self) -> usize {
        crate::vec_env::DEFAULT_GRAIN
    }

    /// Check that a deserialised `state` fits these parameters (buffer sizes, finite
    /// values); [`crate::VecEnvApi::restore`] rejects a snapshot that fails it. The default
    /// accepts everything.
    fn validate_state(&self, state: &Self::State) -> Result<(), String> {
        let _ = state;
        Ok(())
    }

    /// JSON description of `state` for replays (positions, health, orders, …).
    fn replay_frame(&self, state: &Self::State) -> serde_json::Value {
        let _ = state;
        serde_json::Value::Null
    }
}
