//! Cooperative Navigation (`simple_spread`): `N` agents cover `L` landmarks without colliding.
//!
//! Layouts, rewards and presets are documented index by index in `docs/envs/particle.md`.

use std::cell::RefCell;

use rand::Rng;
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::assign::Hungarian;
use super::world::{
    ActionMapping, Contacts, DEFAULT_SENSITIVITY, Integration, N_ACTIONS, World, WorldState, dist2,
};
use super::{
    Cursor, MAX_ENTITIES, MAX_EPISODE_LIMIT, Rules, check, check_count, check_extent,
    check_fraction, check_inert, check_radius, check_weight,
};
use crate::env::{Env, EnvSpec, EnvViews, StepResult, write_timestep};
use crate::error::EnvError;
use crate::rng::EnvRng;

/// How `mpe2` rules turn distances and collisions into rewards (`D = Σ_l min_k d(k, l)`,
/// `C_i` = the agents colliding with agent `i`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpreadReward {
    /// PettingZoo / MPE2: every agent its own `r_i = (1−ρ)·(−D) + ρ·(−C_i)`.
    #[default]
    LocalRatio,
    /// OpenAI MPE / on-policy (a `collaborative` world): `r_i = −D − C_i`, and every agent
    /// receives the team sum `R = Σ_i r_i`.
    SharedSum,
}

/// Parameters of Cooperative Navigation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpreadParams {
    /// Observation, state and reward rules: `"grdc"` (vision radius, team reward) or `"mpe2"`
    /// (full observability, MPE2 rewards and layouts). Default `"grdc"`.
    pub rules: Rules,
    /// Number of agents `N`. Default 5 (`cn`); 3 in `cn3` and `simple_spread`.
    pub n_agents: usize,
    /// Number of landmarks `L`. Default 5 (`cn`); 3 in `cn3` and `simple_spread`.
    pub n_landmarks: usize,
    /// Agent radius; two agents collide when closer than twice this. Default 0.15.
    pub agent_size: f64,
    /// Landmark radius (landmarks do not collide; drawn only). Default 0.05.
    pub landmark_size: f64,
    /// Agents start uniformly in `[−r, r]²`. Default 1.0.
    pub agent_range: f64,
    /// Landmarks start uniformly in `[−r, r]²`. Default 1.0.
    pub landmark_range: f64,
    /// `grdc` rules: an entity is observed when its centre is within this distance (`≤`).
    /// Default 0.3.
    pub vision_radius: f64,
    /// Steps per episode; reaching it truncates the episode. Default 25.
    pub episode_limit: usize,
    /// `grdc` rules: penalty per colliding pair of agents per step. Default 1.0.
    pub collision_penalty: f64,
    /// `mpe2` rules: weight `ρ` of the local collision term, `r_i = (1−ρ)·global + ρ·local_i`.
    /// Default 0.5.
    pub local_ratio: f64,
    /// A landmark is occupied when an agent's centre is closer than this (statistics).
    /// Default 0.1.
    pub occupied_radius: f64,
    /// Append `t / episode_limit` to the state (one more feature, the last; SMACv2's
    /// `state_timestep_number`), so that a critic sees the time left. Default false.
    #[serde(default)]
    pub state_timestep_number: bool,
    /// Order of the velocity and position updates: `"explicit"` (MPE2, PettingZoo v3,
    /// JaxMARL) or `"semi_implicit"` (OpenAI MPE, on-policy). Default `"explicit"`.
    #[serde(default)]
    pub integration: Integration,
    /// Action indices: `"mpe2"` (1 −x, 2 +x, 3 −y, 4 +y) or `"openai"` (on-policy's one-hot
    /// path: 1 +x, 2 −x, 3 +y, 4 −y). Default `"mpe2"`.
    #[serde(default)]
    pub action_mapping: ActionMapping,
    /// `mpe2` rules: `"local_ratio"` (MPE2) or `"shared_sum"` (OpenAI MPE, on-policy).
    /// Default `"local_ratio"`.
    #[serde(default)]
    pub reward: SpreadReward,
    /// `mpe2` rules: an agent also counts as colliding with itself (OpenAI MPE, on-policy and
    /// PettingZoo before v3: a constant −1 in every `C_i`). Default false.
    #[serde(default)]
    pub self_collision: bool,
    /// `"cutoff"` (skip pairs whose contact force is below `4·10⁻¹⁹`) or `"exact"` (every
    /// pair, as MPE2: bit-identical trajectories and observations). Default `"cutoff"`.
    #[serde(default)]
    pub contacts: Contacts,
}

impl Default for SpreadParams {
    fn default() -> Self {
        Self::cn()
    }
}

impl SpreadParams {
    /// `cn`: 5 agents, 5 landmarks, `grdc` rules.
    pub fn cn() -> Self {
        Self {
            rules: Rules::Grdc,
            n_agents: 5,
            n_landmarks: 5,
            agent_size: 0.15,
            landmark_size: 0.05,
            agent_range: 1.0,
            landmark_range: 1.0,
            vision_radius: 0.3,
            episode_limit: 25,
            collision_penalty: 1.0,
            local_ratio: 0.5,
            occupied_radius: 0.1,
            state_timestep_number: false,
            integration: Integration::Explicit,
            action_mapping: ActionMapping::Mpe2,
            reward: SpreadReward::LocalRatio,
            self_collision: false,
            contacts: Contacts::Cutoff,
        }
    }

    /// `cn3`: the classic 3 agents and 3 landmarks under `grdc` rules.
    pub fn cn3() -> Self {
        Self { n_agents: 3, n_landmarks: 3, ..Self::cn() }
    }

    /// `simple_spread`: MPE2 `simple_spread_v3` defaults (`N = 3`, `local_ratio = 0.5`).
    pub fn mpe2() -> Self {
        Self { rules: Rules::Mpe2, ..Self::cn3() }
    }

    /// `onpolicy_spread`: marlbenchmark/on-policy's `simple_spread` (the environment of
    /// MAPPO's published MPE results): semi-implicit integration, landmarks in `[−0.8, 0.8]²`,
    /// the one-hot action mapping, and the shared team sum with the self-collision constant.
    pub fn onpolicy() -> Self {
        Self {
            landmark_range: 0.8,
            integration: Integration::SemiImplicit,
            action_mapping: ActionMapping::Openai,
            reward: SpreadReward::SharedSum,
            self_collision: true,
            ..Self::mpe2()
        }
    }

    fn validate(&self, env: &str) -> Result<(), EnvError> {
        check_count(env, "n_agents", self.n_agents, MAX_ENTITIES)?;
        check_count(env, "n_landmarks", self.n_landmarks, MAX_ENTITIES)?;
        check(env, self.n_agents + self.n_landmarks < 1 << 20, "n_agents", "is too large")?;
        check_extent(env, "agent_size", self.agent_size, true)?;
        check_extent(env, "landmark_size", self.landmark_size, true)?;
        check_extent(env, "agent_range", self.agent_range, true)?;
        check_extent(env, "landmark_range", self.landmark_range, true)?;
        check_radius(env, "vision_radius", self.vision_radius)?;
        check_count(env, "episode_limit", self.episode_limit, MAX_EPISODE_LIMIT)?;
        check_weight(env, "collision_penalty", self.collision_penalty)?;
        check_fraction(env, "local_ratio", self.local_ratio)?;
        let mpe2 = self.rules == Rules::Mpe2;
        let mpe2_only = "applies to `rules = \"mpe2\"` only";
        check(env, mpe2 || self.reward == SpreadReward::LocalRatio, "reward", mpe2_only)?;
        check(env, mpe2 || !self.self_collision, "self_collision", mpe2_only)?;
        let d = Self::cn();
        let grdc = "`rules = \"grdc\"`";
        check_inert(env, "vision_radius", (self.vision_radius, d.vision_radius), !mpe2, grdc)?;
        let penalty = (self.collision_penalty, d.collision_penalty);
        check_inert(env, "collision_penalty", penalty, !mpe2, grdc)?;
        let ratio = (self.local_ratio, d.local_ratio);
        let mixes = mpe2 && self.reward == SpreadReward::LocalRatio;
        let with = "`rules = \"mpe2\"` with `reward = \"local_ratio\"`";
        check_inert(env, "local_ratio", ratio, mixes, with)?;
        check_extent(env, "occupied_radius", self.occupied_radius, false)
    }
}

/// Mutable state of one Cooperative Navigation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpreadState {
    /// Agents `0..N` (movable) then landmarks `N..N+L`.
    pub world: WorldState,
    /// Steps taken in this episode.
    pub t: u32,
    /// Colliding pairs summed over the steps of this episode.
    pub collisions: u64,
    /// `Σ_t mean_l min_i d(i, l)` over the steps of this episode.
    pub sum_mean_min_dist: f64,
    /// `D = Σ_l min_i d(i, l)` of the last step, the distance term of (7) that
    /// [`Env::agent_rewards`] gives every agent (0 in a snapshot of an older build).
    #[serde(default)]
    pub last_sum_min: f64,
}

/// Cooperative Navigation.
#[derive(Debug, Clone)]
pub struct Spread {
    params: SpreadParams,
    spec: EnvSpec,
    world: World,
    vision2: f64,
    collide2: f64,
    occupied2: f64,
}

/// Scratch of `greedy_assignment`: the solver, its cost matrix, each agent's landmark and
/// (more agents than landmarks) each landmark's agent.
type AssignScratch = (Hungarian, Vec<f64>, Vec<usize>, Vec<usize>);

thread_local! {
    static ASSIGN: RefCell<AssignScratch> =
        RefCell::new((Hungarian::default(), Vec::new(), Vec::new(), Vec::new()));
}

impl Spread {
    /// Build the task registered as `name` from validated `params`.
    pub fn new(name: &str, params: SpreadParams) -> Result<Self, EnvError> {
        params.validate(name)?;
        let (n, l) = (params.n_agents, params.n_landmarks);
        let obs_dim = match params.rules {
            Rules::Mpe2 => 4 + 2 * l + 4 * (n - 1),
            Rules::Grdc => 4 + 3 * l + 3 * (n - 1),
        };
        let state_dim = match params.rules {
            Rules::Mpe2 => n * obs_dim,
            Rules::Grdc => 4 * n + 2 * l,
        };
        let state_dim = state_dim + usize::from(params.state_timestep_number);
        let sizes = [("n_agents", n), ("n_landmarks", l)];
        super::check_observation(name, &sizes, n, obs_dim, state_dim)?;
        let spec = EnvSpec {
            name: name.to_string(),
            n_agents: n,
            obs_dim,
            state_dim,
            n_actions: N_ACTIONS,
            episode_limit: params.episode_limit,
            stat_names: vec!["collisions", "mean_min_dist", "final_min_dist", "final_occupied"],
            has_win: false,
        };
        let mut size = vec![params.agent_size; n];
        size.extend(std::iter::repeat_n(params.landmark_size, l));
        let mut collide = vec![true; n];
        collide.extend(std::iter::repeat_n(false, l));
        let world =
            World::new(size, &collide, vec![f64::INFINITY; n], params.integration, params.contacts);
        let d = 2.0 * params.agent_size;
        Ok(Self {
            vision2: params.vision_radius * params.vision_radius,
            collide2: d * d,
            occupied2: params.occupied_radius * params.occupied_radius,
            params,
            spec,
            world,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &SpreadParams {
        &self.params
    }

    /// The physics of this task.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// `min_i ‖p_i − p_l‖` for landmark `l`.
    #[inline]
    fn min_dist(&self, st: &SpreadState, l: usize) -> f64 {
        let n = self.params.n_agents;
        let lp = st.world.pos[n + l];
        let mut best = f64::INFINITY;
        for p in &st.world.pos[..n] {
            best = best.min(dist2(*p, lp));
        }
        best.sqrt()
    }

    /// Whether agents `i` and `j` overlap (`d < 2·size`).
    #[inline]
    fn colliding(&self, st: &SpreadState, i: usize, j: usize) -> bool {
        dist2(st.world.pos[i], st.world.pos[j]) < self.collide2
    }

    /// Number of colliding unordered pairs.
    fn collision_pairs(&self, st: &SpreadState) -> u64 {
        let n = self.params.n_agents;
        let mut c = 0;
        for i in 0..n {
            for j in i + 1..n {
                c += u64::from(self.colliding(st, i, j));
            }
        }
        c
    }

    /// `mpe2` rules: the reward of every agent `[N]` in the current (post-step) state,
    ///
    /// (7) `r_i = (1−ρ)·(−D) + ρ·(−C_i)` (`local_ratio`), or
    /// (7′) `R = Σ_i (−D − C_i)` for every agent (`shared_sum`),
    ///
    /// with `D = Σ_l min_k d(k, l)` and `C_i = #{k ≠ i : d(k, i) < 2·size}` (+1 with
    /// `self_collision`).
    pub fn agent_rewards(&self, st: &SpreadState, out: &mut [f64]) {
        let n = self.params.n_agents;
        let global = self.global_reward(st);
        for (i, r) in out.iter_mut().enumerate().take(n) {
            let local = self.local_reward(st, i);
            *r = match self.params.reward {
                SpreadReward::LocalRatio => {
                    let rho = self.params.local_ratio;
                    global * (1.0 - rho) + local * rho
                }
                SpreadReward::SharedSum => global + local,
            };
        }
        if self.params.reward == SpreadReward::SharedSum {
            let team: f64 = out[..n].iter().sum();
            out[..n].fill(team);
        }
    }

    /// The global part of (7): `−Σ_l min_i ‖p_i − p_l‖`.
    fn global_reward(&self, st: &SpreadState) -> f64 {
        (0..self.params.n_landmarks).fold(0.0, |g, l| g - self.min_dist(st, l))
    }

    /// The local part of (7) for agent `i`: −1 per other agent it touches (and −1 for
    /// itself with `self_collision`).
    fn local_reward(&self, st: &SpreadState, i: usize) -> f64 {
        let n = self.params.n_agents;
        let own = if self.params.self_collision { -1.0 } else { 0.0 };
        own - (0..n).filter(|&k| k != i && self.colliding(st, i, k)).count() as f64
    }

    fn observe_mpe2(&self, st: &SpreadState, out: &mut EnvViews<'_>) {
        let (n, l, o) = (self.params.n_agents, self.params.n_landmarks, self.spec.obs_dim);
        let pos = &st.world.pos;
        for i in 0..n {
            let mut c = Cursor::new(&mut out.obs[i * o..(i + 1) * o]);
            let p = pos[i];
            c.pair(st.world.vel[i]);
            c.pair(p);
            for lp in &pos[n..n + l] {
                c.rel(*lp, p);
            }
            for (k, q) in pos[..n].iter().enumerate() {
                if k != i {
                    c.rel(*q, p);
                }
            }
            c.zeros(2 * (n - 1));
        }
        let s = n * o;
        out.state[..s].copy_from_slice(&out.obs[..s]);
        for i in 0..n {
            for j in 0..n {
                out.visible[i * n + j] = if i == j { 0.0 } else { 1.0 };
            }
        }
    }

    fn observe_grdc(&self, st: &SpreadState, out: &mut EnvViews<'_>) {
        let (n, l, o) = (self.params.n_agents, self.params.n_landmarks, self.spec.obs_dim);
        let pos = &st.world.pos;
        for i in 0..n {
            let mut c = Cursor::new(&mut out.obs[i * o..(i + 1) * o]);
            let p = pos[i];
            c.pair(st.world.vel[i]);
            c.pair(p);
            for lp in &pos[n..n + l] {
                c.seen_rel(*lp, p, self.vision2);
            }
            for (k, q) in pos[..n].iter().enumerate() {
                if k != i {
                    let seen = c.seen_rel(*q, p, self.vision2);
                    out.visible[i * n + k] = if seen { 1.0 } else { 0.0 };
                } else {
                    out.visible[i * n + k] = 0.0;
                }
            }
        }
        let mut c = Cursor::new(out.state);
        for i in 0..n {
            c.pair(pos[i]);
            c.pair(st.world.vel[i]);
        }
        for lp in &pos[n..n + l] {
            c.pair(*lp);
        }
    }
}

impl Env for Spread {
    /// MPE2's own reward of each agent under `local_ratio` ((7)); every other reward
    /// (`grdc` rules, on-policy's shared sum) is the team's for every agent.
    fn agent_rewards(&self, st: &SpreadState, team: f32, out: &mut [f32]) {
        if self.params.rules != Rules::Mpe2 || self.params.reward != SpreadReward::LocalRatio {
            out.fill(team);
            return;
        }
        // The distance term the step computed (the same value as `global_reward`).
        let (global, rho) = (-st.last_sum_min, self.params.local_ratio);
        for (i, r) in out.iter_mut().enumerate() {
            *r = (global * (1.0 - rho) + self.local_reward(st, i) * rho) as f32;
        }
    }

    type State = SpreadState;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn blank_state(&self) -> SpreadState {
        SpreadState {
            world: self.world.blank_state(),
            t: 0,
            collisions: 0,
            sum_mean_min_dist: 0.0,
            last_sum_min: 0.0,
        }
    }

    fn reset(&self, st: &mut SpreadState, rng: &mut EnvRng) {
        let (n, ra, rl) =
            (self.params.n_agents, self.params.agent_range, self.params.landmark_range);
        for (e, p) in st.world.pos.iter_mut().enumerate() {
            let r = if e < n { ra } else { rl };
            *p = [rng.random_range(-r..r), rng.random_range(-r..r)];
        }
        st.world.vel.fill([0.0; 2]);
        st.t = 0;
        st.collisions = 0;
        st.sum_mean_min_dist = 0.0;
        // No step of this episode yet: no distance term for `agent_rewards` to read.
        st.last_sum_min = 0.0;
    }

    fn step(&self, st: &mut SpreadState, actions: &[u32], _rng: &mut EnvRng) -> StepResult {
        let n = self.params.n_agents;
        self.world.prepare(&mut st.world);
        let mapping = self.params.action_mapping;
        for (f, &a) in st.world.force.iter_mut().zip(&actions[..n]) {
            let d = mapping.direction(a);
            *f = [d[0] * DEFAULT_SENSITIVITY, d[1] * DEFAULT_SENSITIVITY];
        }
        self.world.integrate(&mut st.world);
        st.t += 1;
        let l = self.params.n_landmarks;
        let mut sum_min = 0.0;
        for k in 0..l {
            sum_min += self.min_dist(st, k);
        }
        st.last_sum_min = sum_min;
        let pairs = self.collision_pairs(st);
        st.collisions += pairs;
        st.sum_mean_min_dist += sum_min / l as f64;
        let reward = match self.params.rules {
            Rules::Grdc => -sum_min - self.params.collision_penalty * pairs as f64,
            Rules::Mpe2 => {
                // Σ_i of (7), or (7′): every agent shares the distance term, each colliding
                // pair costs 2 (times ρ), the self-collision constant 1 per agent.
                let own = if self.params.self_collision { n as f64 } else { 0.0 };
                let (wd, wc) = match self.params.reward {
                    SpreadReward::LocalRatio => {
                        (1.0 - self.params.local_ratio, self.params.local_ratio)
                    }
                    SpreadReward::SharedSum => (1.0, 1.0),
                };
                n as f64 * (-sum_min) * wd - wc * (2.0 * pairs as f64 + own)
            }
        };
        StepResult {
            reward: reward as f32,
            terminated: false,
            truncated: st.t as usize >= self.params.episode_limit,
            won: false,
        }
    }

    fn observe(&self, st: &SpreadState, mut out: EnvViews<'_>) {
        match self.params.rules {
            Rules::Mpe2 => self.observe_mpe2(st, &mut out),
            Rules::Grdc => self.observe_grdc(st, &mut out),
        }
        out.avail.fill(1.0);
        out.alive.fill(1.0);
        if self.params.state_timestep_number {
            write_timestep(out.state, st.t, self.params.episode_limit);
        }
    }

    fn episode_stats(&self, st: &SpreadState, out: &mut [f64]) {
        let l = self.params.n_landmarks;
        let mut sum = 0.0;
        let mut occupied = 0.0;
        for k in 0..l {
            let d = self.min_dist(st, k);
            sum += d;
            if d * d < self.occupied2 {
                occupied += 1.0;
            }
        }
        out[0] = st.collisions as f64;
        out[1] = st.sum_mean_min_dist / f64::from(st.t.max(1));
        out[2] = sum / l as f64;
        out[3] = occupied;
    }

    fn scripted_policies(&self) -> &'static [&'static str] {
        &["greedy_assignment"]
    }

    fn scripted_actions(
        &self,
        _policy: usize,
        st: &SpreadState,
        _rng: &mut EnvRng,
        actions: &mut [u32],
    ) {
        let (n, l) = (self.params.n_agents, self.params.n_landmarks);
        let pos = &st.world.pos;
        ASSIGN.with(|cell| {
            let (hungarian, cost, target, agent_of) = &mut *cell.borrow_mut();
            target.clear();
            target.resize(n, usize::MAX);
            cost.clear();
            if n <= l {
                for i in 0..n {
                    cost.extend((0..l).map(|k| dist2(pos[i], pos[n + k]).sqrt()));
                }
                hungarian.solve(cost, n, l, target);
            } else {
                // More agents than landmarks: every landmark gets one agent, the rest go to
                // their nearest landmark.
                for k in 0..l {
                    cost.extend((0..n).map(|i| dist2(pos[i], pos[n + k]).sqrt()));
                }
                agent_of.clear();
                agent_of.resize(l, 0);
                hungarian.solve(cost, l, n, agent_of);
                for (k, &i) in agent_of.iter().enumerate() {
                    target[i] = k;
                }
                for (i, t) in target.iter_mut().enumerate() {
                    if *t == usize::MAX {
                        *t = (0..l)
                            .min_by(|&a, &b| {
                                dist2(pos[i], pos[n + a]).total_cmp(&dist2(pos[i], pos[n + b]))
                            })
                            .unwrap_or(0);
                    }
                }
            }
            let mapping = self.params.action_mapping;
            for i in 0..n {
                let goal = pos[n + target[i]];
                let v = st.world.vel[i];
                let a = self.world.steer(pos[i], v, DEFAULT_SENSITIVITY, f64::INFINITY, goal, true);
                actions[i] = mapping.to_mpe2(a);
            }
        });
    }

    fn parallel_grain(&self) -> usize {
        let n = self.params.n_agents;
        super::grain_for_work(n * self.spec.obs_dim + n * (n + self.params.n_landmarks))
    }

    fn validate_state(&self, st: &SpreadState) -> Result<(), String> {
        self.world.validate_state(&st.world)
    }

    fn replay_frame(&self, st: &SpreadState) -> serde_json::Value {
        let n = self.params.n_agents;
        let entities: Vec<_> = st
            .world
            .pos
            .iter()
            .enumerate()
            .map(|(e, p)| {
                if e < n {
                    let v = st.world.vel[e];
                    json!({"kind": "agent", "id": e, "x": p[0], "y": p[1], "vx": v[0], "vy": v[1],
                           "size": self.params.agent_size})
                } else {
                    json!({"kind": "landmark", "id": e - n, "x": p[0], "y": p[1],
                           "size": self.params.landmark_size})
                }
            })
            .collect();
        json!({
            "task": "cooperative_navigation",
            "t": st.t,
            "vision_radius": match self.params.rules {
                Rules::Grdc => Some(self.params.vision_radius),
                Rules::Mpe2 => None,
            },
            "entities": entities,
        })
    }
}
