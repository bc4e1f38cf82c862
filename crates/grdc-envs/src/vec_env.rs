//! `B` environments stepped together, with contiguous outputs and auto-reset.

use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvSpec, EnvViews, StepResult};
use crate::error::EnvError;
use crate::rng::{self, EnvRng};

/// Summary of an episode that ended during the last [`VecEnvApi::step`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// Index of the env inside the vector.
    pub env_index: usize,
    /// Undiscounted team return.
    pub episode_return: f64,
    /// Number of steps.
    pub length: u32,
    /// Whether the episode was won (see [`EnvSpec::has_win`]).
    pub won: bool,
    /// Ended by the time limit rather than by the task.
    pub truncated: bool,
}

/// Read-only views of the outputs of the last step (or reset).
///
/// # Shapes
/// `obs [B,N,O]`, `state [B,S]`, `avail [B,N,A]`, `visible [B,N,N]`, `alive [B,N]`,
/// `reward [B]`, `terminated [B]`, `truncated [B]`, `final_obs [B,N,O]`, `final_state [B,S]`,
/// `final_alive [B,N]`. `final_*` hold the last observation of an episode that ended in this step (before the
/// auto-reset overwrote `obs`/`state`); they are only meaningful where `terminated | truncated`.
#[derive(Debug, Clone, Copy)]
pub struct Outputs<'a> {
    /// Observations `[B, N, O]`.
    pub obs: &'a [f32],
    /// Global state `[B, S]`.
    pub state: &'a [f32],
    /// Available actions `[B, N, A]`.
    pub avail: &'a [f32],
    /// Visibility graphs `[B, N, N]`.
    pub visible: &'a [f32],
    /// Alive masks `[B, N]`.
    pub alive: &'a [f32],
    /// Team reward of the last step `[B]`.
    pub reward: &'a [f32],
    /// Each agent's own reward of the last step `[B, N]` ([`Env::agent_rewards`]: the team
    /// reward for every agent of a cooperative task).
    pub agent_reward: &'a [f32],
    /// Terminated flags of the last step `[B]`.
    pub terminated: &'a [bool],
    /// Truncated flags of the last step `[B]`.
    pub truncated: &'a [bool],
    /// Final observations of episodes that ended in the last step `[B, N, O]`.
    pub final_obs: &'a [f32],
    /// Final states of episodes that ended in the last step `[B, S]`.
    pub final_state: &'a [f32],
    /// Alive masks at the end of episodes that ended in the last step `[B, N]`.
    pub final_alive: &'a [f32],
}

/// Object-safe interface to a vector of environments, used by trainers and tools.
pub trait VecEnvApi: Send {
    /// Sizes and names of one env.
    fn spec(&self) -> &EnvSpec;
    /// Number of envs `B`.
    fn num_envs(&self) -> usize;
    /// Reset every env (new episodes, counters cleared) and write fresh outputs.
    fn reset_all(&mut self);
    /// Validate and apply the joint actions `[B, N]`, auto-resetting finished envs.
    fn step(&mut self, actions: &[u32]) -> Result<(), EnvError>;
    /// Outputs of the last step or reset.
    fn outputs(&self) -> Outputs<'_>;
    /// Episodes that ended in the last step.
    fn finished(&self) -> &[EpisodeInfo];
    /// Env-specific statistics of [`VecEnvApi::finished`], `[finished, stat_names.len()]`.
    fn finished_stats(&self) -> &[f64];
    /// Names of the scripted reference policies besides `random`.
    fn scripted_policies(&self) -> &'static [&'static str];
    /// Actions `[B, N]` of a reference policy (`random` or one of
    /// [`VecEnvApi::scripted_policies`]) for the current states.
    fn scripted_actions(
        &self,
        policy: &str,
        rng: &mut EnvRng,
        actions: &mut [u32],
    ) -> Result<(), EnvError>;
    /// Env-specific JSON description of env `index` for replays (positions, health, …).
    fn replay_frame(&self, index: usize) -> serde_json::Value;
    /// Serialise the complete mutable state (env states, RNG streams, counters).
    fn snapshot(&self) -> Result<Vec<u8>, EnvError>;
    /// Restore a state written by [`VecEnvApi::snapshot`] of an identically configured vector.
    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError>;
    /// Smallest number of envs one parallel task steps (1 = finest split). Below it the
    /// vector is stepped on the calling thread.
    fn set_parallel_grain(&mut self, grain: usize);
}

/// One env's mutable bookkeeping.
#[derive(Clone, Serialize, Deserialize)]
struct Slot<S> {
    state: S,
    rng: EnvRng,
    episode_return: f64,
    length: u32,
    /// Result of the last step.
    last: StepResult,
    /// Each agent's reward of the last step `[N]` (empty in a snapshot of an older build:
    /// the team reward for every agent on restore).
    #[serde(default)]
    agent_reward: Vec<f32>,
    /// Return and length of the episode that ended in the last step.
    done_return: f64,
    done_length: u32,
    /// Env statistics of the episode that ended in the last step.
    done_stats: Vec<f64>,
}

/// Mutable output chunks of one env.
struct Chunk<'a> {
    obs: &'a mut [f32],
    state: &'a mut [f32],
    avail: &'a mut [f32],
    visible: &'a mut [f32],
    alive: &'a mut [f32],
    final_obs: &'a mut [f32],
    final_state: &'a mut [f32],
    final_alive: &'a mut [f32],
}

/// Default of [`Env::parallel_grain`]: the smallest number of envs per parallel task.
pub const DEFAULT_GRAIN: usize = 16;

/// `B` instances of one [`Env`] with per-env RNG streams derived from one seed.
pub struct VecEnv<E: Env> {
    env: E,
    spec: EnvSpec,
    slots: Vec<Slot<E::State>>,
    obs: Vec<f32>,
    state: Vec<f32>,
    avail: Vec<f32>,
    visible: Vec<f32>,
    alive: Vec<f32>,
    reward: Vec<f32>,
    agent_reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_obs: Vec<f32>,
    final_state: Vec<f32>,
    final_alive: Vec<f32>,
    finished: Vec<EpisodeInfo>,
    finished_stats: Vec<f64>,
    grain: usize,
}

/// Serialised form of a [`VecEnv`]'s mutable state.
#[derive(Serialize, Deserialize)]
struct Snapshot<S> {
    env: String,
    num_envs: usize,
    slots: Vec<Slot<S>>,
}

impl<E: Env> VecEnv<E> {
    /// `num_envs` copies of `env`; env `b` draws from stream `(seed, domain, b)`
    /// (see [`crate::rng::stream`]). All envs are reset.
    pub fn new(env: E, num_envs: usize, seed: u64, domain: u64) -> Self {
        assert!(num_envs > 0, "VecEnv needs at least one env");
        let spec = env.spec().clone();
        let (n, o, s, a) = (spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions);
        let k = spec.stat_names.len();
        let slots = (0..num_envs)
            .map(|b| Slot {
                state: env.blank_state(),
                rng: rng::stream(seed, domain, b as u64),
                episode_return: 0.0,
                length: 0,
                last: StepResult::default(),
                agent_reward: vec![0.0; n],
                done_return: 0.0,
                done_length: 0,
                done_stats: vec![0.0; k],
            })
            .collect();
        let mut v = Self {
            slots,
            obs: vec![0.0; num_envs * n * o],
            state: vec![0.0; num_envs * s],
            avail: vec![0.0; num_envs * n * a],
            visible: vec![0.0; num_envs * n * n],
            alive: vec![0.0; num_envs * n],
            reward: vec![0.0; num_envs],
            agent_reward: vec![0.0; num_envs * n],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            final_obs: vec![0.0; num_envs * n * o],
            final_state: vec![0.0; num_envs * s],
            final_alive: vec![0.0; num_envs * n],
            finished: Vec::with_capacity(num_envs),
            finished_stats: Vec::with_capacity(num_envs * k),
            grain: env.parallel_grain().max(1),
            env,
            spec,
        };
        v.reset_all();
        v
    }

    /// The wrapped env (parameters).
    pub fn env(&self) -> &E {
        &self.env
    }

    /// The plain-data state of env `index`.
    pub fn env_state(&self, index: usize) -> &E::State {
        &self.slots[index].state
    }

    /// Overwrite the state of env `index` (tests, golden replays) and refresh its outputs.
    /// The episode counters of that env are kept.
    pub fn set_env_state(&mut self, index: usize, state: E::State) {
        self.slots[index].state = state;
        self.observe_all();
    }

    fn validate(&self, actions: &[u32]) -> Result<(), EnvError> {
        let (n, a) = (self.spec.n_agents, self.spec.n_actions);
        let b = self.slots.len();
        if actions.len() != b * n {
            return Err(EnvError::ActionShape {
                env: self.spec.name.clone(),
                expected: b * n,
                got: actions.len(),
                num_envs: b,
                n_agents: n,
            });
        }
        for (k, &act) in actions.iter().enumerate() {
            let (env_index, agent) = (k / n, k % n);
            if act as usize >= a {
                return Err(EnvError::ActionOutOfRange {
                    env: self.spec.name.clone(),
                    env_index,
                    agent,
                    action: act,
                    n_actions: a,
                });
            }
            if self.avail[k * a + act as usize] <= 0.5 {
                return Err(EnvError::ActionUnavailable {
                    env: self.spec.name.clone(),
                    env_index,
                    agent,
                    action: act,
                });
            }
        }
        Ok(())
    }

    /// Step one env, stash the finished episode's summary and auto-reset.
    fn step_slot(env: &E, slot: &mut Slot<E::State>, c: Chunk<'_>, actions: &[u32]) {
        let r = env.step(&mut slot.state, actions, &mut slot.rng);
        slot.last = r;
        env.agent_rewards(&slot.state, r.reward, &mut slot.agent_reward);
        slot.episode_return += f64::from(r.reward);
        slot.length += 1;
        if r.done() {
            env.observe(
                &slot.state,
                EnvViews {
                    obs: c.final_obs,
                    state: c.final_state,
                    avail: c.avail,
                    visible: c.visible,
                    alive: c.final_alive,
                },
            );
            env.episode_stats(&slot.state, &mut slot.done_stats);
            slot.done_return = slot.episode_return;
            slot.done_length = slot.length;
            slot.episode_return = 0.0;
            slot.length = 0;
            env.reset(&mut slot.state, &mut slot.rng);
        }
        env.observe(
            &slot.state,
            EnvViews {
                obs: c.obs,
                state: c.state,
                avail: c.avail,
                visible: c.visible,
                alive: c.alive,
            },
        );
    }

    /// Copy the per-slot results into the flat output arrays and list finished episodes.
    fn collect(&mut self) {
        self.finished.clear();
        self.finished_stats.clear();
        let n = self.spec.n_agents;
        for (b, slot) in self.slots.iter().enumerate() {
            let r = slot.last;
            self.reward[b] = r.reward;
            self.agent_reward[b * n..(b + 1) * n].copy_from_slice(&slot.agent_reward);
            self.terminated[b] = r.terminated;
            self.truncated[b] = r.truncated;
            if r.done() {
                self.finished.push(EpisodeInfo {
                    env_index: b,
                    episode_return: slot.done_return,
                    length: slot.done_length,
                    won: r.won,
                    truncated: r.truncated && !r.terminated,
                });
                self.finished_stats.extend_from_slice(&slot.done_stats);
            }
        }
    }

    /// Re-observe every env from its state (after a reset or a restore).
    fn observe_all(&mut self) {
        let (n, o, s, a) =
            (self.spec.n_agents, self.spec.obs_dim, self.spec.state_dim, self.spec.n_actions);
        for (b, slot) in self.slots.iter().enumerate() {
            self.env.observe(
                &slot.state,
                EnvViews {
                    obs: &mut self.obs[b * n * o..(b + 1) * n * o],
                    state: &mut self.state[b * s..(b + 1) * s],
                    avail: &mut self.avail[b * n * a..(b + 1) * n * a],
                    visible: &mut self.visible[b * n * n..(b + 1) * n * n],
                    alive: &mut self.alive[b * n..(b + 1) * n],
                },
            );
        }
    }
}

impl<E: Env> VecEnvApi for VecEnv<E> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.slots.len()
    }

    fn reset_all(&mut self) {
        for slot in &mut self.slots {
            self.env.reset(&mut slot.state, &mut slot.rng);
            slot.episode_return = 0.0;
            slot.length = 0;
            slot.last = StepResult::default();
            slot.agent_reward.fill(0.0);
        }
        self.reward.fill(0.0);
        self.agent_reward.fill(0.0);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.finished.clear();
        self.finished_stats.clear();
        self.observe_all();
    }

    fn step(&mut self, actions: &[u32]) -> Result<(), EnvError> {
        self.validate(actions)?;
        let (n, o, s, a) =
            (self.spec.n_agents, self.spec.obs_dim, self.spec.state_dim, self.spec.n_actions);
        let env = &self.env;
        let num_envs = self.slots.len();
        // Chunks of zero width (an env without a global state, say) cannot be split in
        // parallel; such a vector steps serially.
        let widths = [n * o, s, n * a, n * n, n];
        if num_envs >= 2 * self.grain && rayon::current_num_threads() > 1 && !widths.contains(&0) {
            (
                self.slots.par_iter_mut(),
                self.obs.par_chunks_mut(n * o),
                self.state.par_chunks_mut(s),
                self.avail.par_chunks_mut(n * a),
                self.visible.par_chunks_mut(n * n),
                self.alive.par_chunks_mut(n),
                self.final_obs.par_chunks_mut(n * o),
                self.final_state.par_chunks_mut(s),
                self.final_alive.par_chunks_mut(n),
                actions.par_chunks(n),
            )
                .into_par_iter()
                .with_min_len(self.grain)
                .for_each(
                    |(
                        slot,
                        obs,
                        state,
                        avail,
                        visible,
                        alive,
                        final_obs,
                        final_state,
                        final_alive,
                        act,
                    )| {
                        let c = Chunk {
                            obs,
                            state,
                            avail,
                            visible,
                            alive,
                            final_obs,
                            final_state,
                            final_alive,
                        };
                        Self::step_slot(env, slot, c, act);
                    },
                );
        } else {
            for (b, slot) in self.slots.iter_mut().enumerate() {
                let c = Chunk {
                    obs: &mut self.obs[b * n * o..(b + 1) * n * o],
                    state: &mut self.state[b * s..(b + 1) * s],
                    avail: &mut self.avail[b * n * a..(b + 1) * n * a],
                    visible: &mut self.visible[b * n * n..(b + 1) * n * n],
                    alive: &mut self.alive[b * n..(b + 1) * n],
                    final_obs: &mut self.final_obs[b * n * o..(b + 1) * n * o],
                    final_state: &mut self.final_state[b * s..(b + 1) * s],
                    final_alive: &mut self.final_alive[b * n..(b + 1) * n],
                };
                Self::step_slot(env, slot, c, &actions[b * n..(b + 1) * n]);
            }
        }
        self.collect();
        Ok(())
    }

    fn outputs(&self) -> Outputs<'_> {
        Outputs {
            obs: &self.obs,
            state: &self.state,
            avail: &self.avail,
            visible: &self.visible,
            alive: &self.alive,
            reward: &self.reward,
            agent_reward: &self.agent_reward,
            terminated: &self.terminated,
            truncated: &self.truncated,
            final_obs: &self.final_obs,
            final_state: &self.final_state,
            final_alive: &self.final_alive,
        }
    }

    fn finished(&self) -> &[EpisodeInfo] {
        &self.finished
    }

    fn finished_stats(&self) -> &[f64] {
        &self.finished_stats
    }

    fn scripted_policies(&self) -> &'static [&'static str] {
        self.env.scripted_policies()
    }

    fn scripted_actions(
        &self,
        policy: &str,
        rng: &mut EnvRng,
        actions: &mut [u32],
    ) -> Result<(), EnvError> {
        let (n, a) = (self.spec.n_agents, self.spec.n_actions);
        if actions.len() != self.slots.len() * n {
            return Err(EnvError::ActionShape {
                env: self.spec.name.clone(),
                expected: self.slots.len() * n,
                got: actions.len(),
                num_envs: self.slots.len(),
                n_agents: n,
            });
        }
        if policy == "random" {
            for (k, act) in actions.iter_mut().enumerate() {
                *act = random_available(&self.avail[k * a..(k + 1) * a], rng);
            }
            return Ok(());
        }
        let Some(p) = self.env.scripted_policies().iter().position(|&q| q == policy) else {
            let mut known = vec!["random"];
            known.extend_from_slice(self.env.scripted_policies());
            return Err(EnvError::InvalidParams {
                env: self.spec.name.clone(),
                message: format!("unknown policy `{policy}`; known: {}", known.join(", ")),
            });
        };
        for (b, slot) in self.slots.iter().enumerate() {
            self.env.scripted_actions(p, &slot.state, rng, &mut actions[b * n..(b + 1) * n]);
        }
        Ok(())
    }

    fn replay_frame(&self, index: usize) -> serde_json::Value {
        self.env.replay_frame(&self.slots[index].state)
    }

    fn snapshot(&self) -> Result<Vec<u8>, EnvError> {
        #[derive(Serialize)]
        struct SnapshotRef<'a, S> {
            env: &'a str,
            num_envs: usize,
            slots: &'a [Slot<S>],
        }
        let snap =
            SnapshotRef { env: &self.spec.name, num_envs: self.slots.len(), slots: &self.slots };
        serde_json::to_vec(&snap)
            .map_err(|e| EnvError::Snapshot { env: self.spec.name.clone(), message: e.to_string() })
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let snap: Snapshot<E::State> = serde_json::from_slice(bytes).map_err(|e| {
            EnvError::Snapshot { env: self.spec.name.clone(), message: e.to_string() }
        })?;
        if snap.env != self.spec.name || snap.num_envs != self.slots.len() {
            return Err(EnvError::Snapshot {
                env: self.spec.name.clone(),
                message: format!(
                    "snapshot is of `{}` with {} envs, this vector is `{}` with {} envs",
                    snap.env,
                    snap.num_envs,
                    self.spec.name,
                    self.slots.len()
                ),
            });
        }
        if snap.slots.len() != snap.num_envs {
            return Err(EnvError::Snapshot {
                env: self.spec.name.clone(),
                message: format!(
                    "snapshot holds {} env states for its {} envs",
                    snap.slots.len(),
                    snap.num_envs
                ),
            });
        }
        let k = self.spec.stat_names.len();
        if let Some(b) = snap.slots.iter().position(|slot| slot.done_stats.len() != k) {
            return Err(EnvError::Snapshot {
                env: self.spec.name.clone(),
                message: format!("env {b} has the wrong number of episode statistics"),
            });
        }
        if let Some((b, message)) = snap
            .slots
            .iter()
            .enumerate()
            .find_map(|(b, slot)| self.env.validate_state(&slot.state).err().map(|m| (b, m)))
        {
            return Err(EnvError::Snapshot {
                env: self.spec.name.clone(),
                message: format!("state of env {b} does not fit this configuration: {message}"),
            });
        }
        let n = self.spec.n_agents;
        if let Some(b) =
            snap.slots.iter().position(|s| !s.agent_reward.is_empty() && s.agent_reward.len() != n)
        {
            return Err(EnvError::Snapshot {
                env: self.spec.name.clone(),
                message: format!("env {b} has the wrong number of agent rewards"),
            });
        }
        self.slots = snap.slots;
        for (b, slot) in self.slots.iter_mut().enumerate() {
            if slot.agent_reward.is_empty() {
                slot.agent_reward = vec![slot.last.reward; n];
            }
            self.agent_reward[b * n..(b + 1) * n].copy_from_slice(&slot.agent_reward);
            self.reward[b] = slot.last.reward;
            self.terminated[b] = slot.last.terminated;
            self.truncated[b] = slot.last.truncated;
        }
        self.finished.clear();
        self.finished_stats.clear();
        self.observe_all();
        Ok(())
    }

    fn set_parallel_grain(&mut self, grain: usize) {
        self.grain = grain.max(1);
    }
}

/// Uniform draw over the available actions of one agent (`avail` is `[A]`); action 0 when
/// nothing is available.
#[inline]
pub fn random_available(avail: &[f32], rng: &mut EnvRng) -> u32 {
    let count = avail.iter().map(|&m| u32::from(m > 0.5)).sum::<u32>();
    if count == 0 {
        return 0;
    }
    let mut pick = rng.random_range(0..count);
    if count as usize == avail.len() {
        return pick;
    }
    for (i, &m) in avail.iter().enumerate() {
        if m > 0.5 {
            if pick == 0 {
                return i as u32;
            }
            pick -= 1;
        }
    }
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A toy task: a shared counter that agents push; agent 1 may never take the last action.
    struct Counter {
        spec: EnvSpec,
    }

    #[derive(Clone, Serialize, Deserialize)]
    struct CounterState {
        t: u32,
        x: i64,
    }

    const N: usize = 2;
    const A: usize = 3;
    const LIMIT: usize = 4;

    fn counter() -> Counter {
        Counter {
            spec: EnvSpec {
                name: "counter".into(),
                n_agents: N,
                obs_dim: 3,
                state_dim: 2,
                n_actions: A,
                episode_limit: LIMIT,
                stat_names: vec!["final_x"],
                has_win: true,
            },
        }
    }

    impl Env for Counter {
        type State = CounterState;
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn blank_state(&self) -> CounterState {
            CounterState { t: 0, x: 0 }
        }
        fn reset(&self, st: &mut CounterState, rng: &mut EnvRng) {
            st.t = 0;
            st.x = rng.random_range(0..100);
        }
        fn step(&self, st: &mut CounterState, actions: &[u32], rng: &mut EnvRng) -> StepResult {
            st.x += actions.iter().map(|&a| i64::from(a)).sum::<i64>() + rng.random_range(0..3);
            st.t += 1;
            let terminated = st.x > 110;
            StepResult {
                reward: st.x as f32,
                terminated,
                truncated: st.t as usize >= LIMIT,
                won: terminated,
            }
        }
        fn observe(&self, st: &CounterState, out: EnvViews<'_>) {
            for i in 0..N {
                out.obs[i * 3..(i + 1) * 3].copy_from_slice(&[st.x as f32, st.t as f32, i as f32]);
            }
            // A spec without a global state (`state_dim = 0`) gets none.
            let s = out.state.len();
            out.state.copy_from_slice(&[st.x as f32, st.t as f32][..s]);
            out.avail.fill(1.0);
            out.avail[A + A - 1] = 0.0;
            out.visible.copy_from_slice(&[0.0, 1.0, 1.0, 0.0]);
            out.alive.fill(1.0);
            // Agent 1 is gone in the last observation of an episode cut at the limit.
            if st.t as usize >= LIMIT {
                out.alive[1] = 0.0;
            }
        }
        fn episode_stats(&self, st: &CounterState, out: &mut [f64]) {
            out[0] = st.x as f64;
        }
    }

    fn run(v: &mut VecEnv<Counter>, steps: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut rng = crate::rng::stream(seed, 99, 0);
        let mut actions = vec![0; v.num_envs() * N];
        let mut trace = Vec::new();
        for _ in 0..steps {
            v.scripted_actions("random", &mut rng, &mut actions).unwrap();
            v.step(&actions).unwrap();
            let o = v.outputs();
            let mut row = o.obs.to_vec();
            row.extend_from_slice(o.state);
            row.extend_from_slice(o.reward);
            row.extend(o.truncated.iter().chain(o.terminated).map(|&b| f32::from(u8::from(b))));
            for (info, s) in v.finished().iter().zip(v.finished_stats()) {
                row.extend([info.env_index as f32, info.episode_return as f32, info.length as f32]);
                row.push(*s as f32);
            }
            trace.push(row);
        }
        trace
    }

    #[test]
    fn auto_reset_keeps_final_observation_and_reports_the_episode() {
        let mut v = VecEnv::new(counter(), 3, 1, 0);
        let mut returns = [0.0f64; 3];
        let mut xs = [0.0f32; 3];
        for t in 1..=LIMIT {
            v.step(&[0; 3 * N]).unwrap();
            let o = v.outputs();
            for b in 0..3 {
                returns[b] += f64::from(o.reward[b]);
                xs[b] = o.final_obs[b * N * 3];
            }
            if t < LIMIT {
                assert!(v.finished().is_empty());
                assert!(o.truncated.iter().all(|&d| !d));
                assert_eq!(o.obs[1], t as f32);
            }
        }
        let o = v.outputs();
        assert!(o.truncated.iter().all(|&d| d));
        assert_eq!(v.finished().len(), 3);
        for (b, info) in v.finished().iter().enumerate() {
            assert_eq!(info.env_index, b);
            assert_eq!(info.length, LIMIT as u32);
            assert_eq!(info.episode_return, returns[b]);
            assert!(info.truncated);
            // Final observation: the state at the limit; current observation: a fresh episode.
            assert_eq!(o.final_obs[b * N * 3 + 1], LIMIT as f32);
            assert_eq!(o.final_state[b * 2 + 1], LIMIT as f32);
            assert_eq!(o.obs[b * N * 3 + 1], 0.0);
            // Alive masks likewise: at the end of the episode, and of the fresh one.
            assert_eq!(&o.final_alive[b * N..(b + 1) * N], &[1.0, 0.0]);
            assert_eq!(&o.alive[b * N..(b + 1) * N], &[1.0, 1.0]);
            assert_eq!(v.finished_stats()[b], f64::from(xs[b]));
        }
        v.step(&[0; 3 * N]).unwrap();
        assert!(v.finished().is_empty());
    }

    #[test]
    fn termination_reports_a_win_and_no_truncation() {
        let mut v = VecEnv::new(counter(), 1, 2, 0);
        // Push hard: x starts below 100 and rises by ≥ 2 per step, terminating before long.
        let mut ended = None;
        for _ in 0..100 {
            v.step(&[2, 1]).unwrap();
            if let Some(info) = v.finished().first() {
                ended = Some(*info);
                break;
            }
        }
        let info = ended.expect("an episode ends");
        if v.outputs().terminated[0] {
            assert!(info.won && !info.truncated);
        }
    }

    #[test]
    fn bad_actions_are_errors_naming_env_agent_and_value() {
        let mut v = VecEnv::new(counter(), 2, 0, 0);
        let e = v.step(&[0; 3]).unwrap_err();
        assert!(matches!(e, EnvError::ActionShape { expected: 4, got: 3, .. }), "{e}");
        let e = v.step(&[0, 0, 7, 0]).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, EnvError::ActionOutOfRange { env_index: 1, agent: 0, action: 7, .. }));
        assert!(
            msg.contains("counter") && msg.contains("agent 0") && msg.contains("env 1"),
            "{msg}"
        );
        assert!(msg.contains('7'), "{msg}");
        let e = v.step(&[0, 2, 0, 0]).unwrap_err();
        assert!(matches!(e, EnvError::ActionUnavailable { env_index: 0, agent: 1, action: 2, .. }));
        assert!(e.to_string().contains("not available"));
        // A rejected step changes nothing.
        assert_eq!(v.outputs().obs[1], 0.0);
    }

    #[test]
    fn random_policy_respects_the_mask_and_unknown_policies_are_errors() {
        let v = VecEnv::new(counter(), 8, 0, 0);
        let mut rng = crate::rng::stream(0, 1, 0);
        let mut actions = vec![0; 8 * N];
        for _ in 0..50 {
            v.scripted_actions("random", &mut rng, &mut actions).unwrap();
            assert!(actions.chunks(N).all(|a| a[1] != 2 && a[0] < 3));
        }
        let e = v.scripted_actions("oracle", &mut rng, &mut actions).unwrap_err();
        assert!(e.to_string().contains("oracle") && e.to_string().contains("random"));
    }

    #[test]
    fn snapshot_restore_continues_identically() {
        let mut a = VecEnv::new(counter(), 5, 11, 0);
        run(&mut a, 7, 1);
        let snap = a.snapshot().unwrap();
        let after_a = run(&mut a, 9, 2);
        let mut b = VecEnv::new(counter(), 5, 999, 0);
        b.restore(&snap).unwrap();
        assert_eq!(run(&mut b, 9, 2), after_a);
        // A snapshot of a differently sized vector is refused.
        let mut c = VecEnv::new(counter(), 4, 11, 0);
        let e = c.restore(&snap).unwrap_err();
        assert!(e.to_string().contains("5 envs"), "{e}");
        assert!(c.restore(b"not json").is_err());
    }

    #[test]
    fn reset_all_clears_episode_counters() {
        let mut v = VecEnv::new(counter(), 2, 3, 0);
        v.step(&[0; 2 * N]).unwrap();
        v.step(&[0; 2 * N]).unwrap();
        v.reset_all();
        assert!(v.outputs().obs.chunks(3).all(|r| r[1] == 0.0));
        for _ in 0..LIMIT - 1 {
            v.step(&[0; 2 * N]).unwrap();
            assert!(v.finished().is_empty());
        }
        v.step(&[0; 2 * N]).unwrap();
        assert!(v.finished().iter().all(|i| i.length == LIMIT as u32));
    }

    #[test]
    fn one_and_two_threads_are_bit_identical() {
        let trace = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut v = VecEnv::new(counter(), 64, 5, 0);
                v.set_parallel_grain(1);
                run(&mut v, 13, 4)
            })
        };
        assert_eq!(trace(1), trace(2));
    }

    /// A task without a global state steps on several threads as on one (a chunk of zero
    /// width cannot be split in parallel).
    #[test]
    fn a_task_without_a_global_state_steps_on_any_number_of_threads() {
        let trace = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut env = counter();
                env.spec.state_dim = 0;
                let mut v = VecEnv::new(env, 64, 5, 0);
                v.set_parallel_grain(1);
                run(&mut v, 13, 4)
            })
        };
        assert_eq!(trace(1), trace(2));
    }
}
