"""grdc's environments from Python: the particle tasks and the SMACv2 combat simulator.

`VecEnv(name, num_envs=1, seed=0, params=None)` steps `num_envs` copies of a registered env
together (numpy arrays `[B, N, ...]`, auto-reset, the step runs without the GIL);
`MultiAgentEnv(name, seed=0, params=None)` is one env with the method set of SMAC's
`MultiAgentEnv`, which PyMARL, EPyMARL and their descendants drive. `envs()` lists the
registered envs. `grdc.pettingzoo` (with PettingZoo installed) has PettingZoo's Parallel and
AEC APIs. See docs/python.md.
"""
import numpy as np

from ._grdc import VecEnv, __version__, envs

__all__ = ["VecEnv", "MultiAgentEnv", "envs", "__version__"]


def _episode_info(episode, continuing_episode=True):
    """SMAC's end-of-episode `info` from one `VecEnv.finished()` summary: the env's episode
    statistics with `battle_won`, and `episode_limit` (the time limit ended it) when
    `continuing_episode`; SMAC writes `episode_limit = True` only then, and only when the
    time limit ended the episode."""
    info = dict(episode["stats"])
    info["battle_won"] = bool(episode["won"])
    if continuing_episode:
        info["episode_limit"] = bool(episode["truncated"])
    return info


def _integer_action(a):
    """One agent's action from an element of a sequence numpy cannot convert whole (a CUDA
    tensor's): its value if that is an integer, else a `ValueError` (never a truncation)."""
    v = a.item() if hasattr(a, "item") else a
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"actions: integers expected, got {v!r}")
    return int(v)


class MultiAgentEnv:
    """One grdc env with SMAC's interface (`reset`, `step`, `get_obs`, `get_state`,
    `get_avail_actions`, `get_env_info`, `get_stats`, ...).

    `MultiAgentEnv(name, seed=0, params=None, continuing_episode=False)`: the registered env
    `name` (`envs()` lists them) with `params` overriding its preset parameters, as
    `VecEnv(name, 1, seed, params)` builds it (the same checks and errors).

    `step(actions)` returns `(reward, terminated, info)`; `info` holds `battle_won` (false
    until a won episode ends); `terminated` is true when the episode ended, by the task or
    by the time limit, and then `info` also holds the env's episode statistics. As SMAC's
    option of that name, `continuing_episode=True` adds `info["episode_limit"] = True` when
    the time limit ended the episode (PyMARL then bootstraps that step); with SMACv2's
    default `False` the key is absent and a timeout is a terminal step. Until the next `reset()`,
    `get_obs()` and `get_state()` return the last observation of that episode, as SMAC does,
    and `get_avail_actions()` allows each agent only the no-op (action 0). The observation
    methods return fresh arrays (copies), as SMAC's do. After `close()` every method but
    `close` raises `RuntimeError`.
    """

    def __init__(self, name, seed=0, params=None, continuing_episode=False):
        self._env = VecEnv(name, 1, seed, params)
        self._continuing_episode = bool(continuing_episode)
        self._out = None
        self._ended = False
        self._closed = False
        # SMAC's counters of `get_stats`.
        self._battles_won = 0
        self._battles_game = 0
        self._timeouts = 0

    def _vec(self):
        """The underlying `VecEnv`, or a `RuntimeError` once closed."""
        if self._closed:
            raise RuntimeError("this MultiAgentEnv is closed")
        return self._env

    # -- episode -----------------------------------------------------------------------------
    def reset(self):
        """Start an episode; returns `(obs, state)`. After an episode that ended, this is the
        episode the auto-reset started (the next one `VecEnv(name, 1, seed)` and `grdc train`
        play); in the middle of one, a new draw."""
        env = self._vec()
        if self._out is None or not self._ended:
            self._out = env.reset()
        self._ended = False
        return self.get_obs(), self.get_state()

    def step(self, actions):
        """Apply one action per agent (a list, numpy array or tensor of `n_agents` integers,
        every one available); returns `(reward, terminated, info)`. Another shape than
        `(n_agents,)`, a value that is no integer (`1.7`, `True`) or an unavailable action
        raises `ValueError`; a step before `reset()` or after the episode ended raises
        `RuntimeError`."""
        env = self._vec()
        if self._out is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended: call reset()")
        n = env.n_agents
        shape = getattr(actions, "shape", None)  # a tensor's, before it is read
        if shape is not None and tuple(shape) != (n,):
            raise ValueError(f"actions: shape {tuple(shape)}, expected ({n},): one per agent")
        try:
            acts = np.asarray(actions)
        except (TypeError, RuntimeError):
            # A sequence numpy cannot take whole, e.g. a CUDA tensor (PyMARL's runner passes
            # `actions[0]` on the learner's device): one element per agent, each an integer.
            acts = np.asarray([_integer_action(a) for a in actions], dtype=np.int64)
        if acts.shape != (n,):
            raise ValueError(f"actions: shape {acts.shape}, expected ({n},): one per agent")
        if acts.dtype.kind not in "iu":
            raise ValueError(f"actions: integers expected, got an array of {acts.dtype}")
        # `VecEnv.step` takes every integer dtype, byte order and alignment, and names a value
        # out of range (a cast to int64 would wrap a large uint64).
        self._out = env.step(acts.reshape(1, -1))
        terminated = bool(self._out["terminated"][0] or self._out["truncated"][0])
        info = {"battle_won": False}
        if terminated:
            (episode,) = env.finished()
            info = _episode_info(episode, self._continuing_episode)
            self._ended = True
            self._count(episode)
        return float(self._out["reward"][0]), terminated, info

    def _count(self, episode):
        """SMAC's counters after an episode that ended (`episode`, a `VecEnv.finished()`
        summary): every ended episode is a game, a won one a won battle, one cut by the time
        limit a timeout."""
        self._battles_game += 1
        self._battles_won += int(bool(episode["won"]))
        self._timeouts += int(bool(episode["truncated"]))

    # -- observations ------------------------------------------------------------------------
    def _outputs(self):
        self._vec()
        if self._out is None:
            raise RuntimeError("call reset() first")
        return self._out

    def _agent(self, agent_id):
        """`agent_id` checked against the agents (no negative indices from the end)."""
        n = self._vec().n_agents
        if isinstance(agent_id, bool) or not isinstance(agent_id, (int, np.integer)):
            raise TypeError(f"agent_id: an integer expected, got {type(agent_id).__name__}")
        if not 0 <= agent_id < n:
            raise IndexError(f"agent_id {agent_id} is out of range for {n} agents")
        return int(agent_id)

    def _obs(self):
        return self._outputs()["final_obs" if self._ended else "obs"][0]

    def get_obs(self):
        """One observation vector per agent (a list of float32 arrays `[O]`, copies)."""
        return list(self._obs().copy())

    def get_obs_agent(self, agent_id):
        """The observation `[O]` (float32, a copy) of agent `agent_id`, an integer from 0 to
        `n_agents - 1` (`IndexError` otherwise; negative indices do not count from the
        end)."""
        agent_id = self._agent(agent_id)
        return self._obs()[agent_id].copy()

    def get_obs_size(self):
        """The length `O` of one agent's observation."""
        return self._vec().obs_dim

    def get_state(self):
        """The global state `[S]` (float32, a copy)."""
        return self._outputs()["final_state" if self._ended else "state"][0].copy()

    def get_state_size(self):
        """The length `S` of the global state."""
        return self._vec().state_dim

    def get_avail_actions(self):
        """One 0/1 list of length `n_actions` per agent."""
        return [self.get_avail_agent_actions(i) for i in range(self._vec().n_agents)]

    def get_avail_agent_actions(self, agent_id):
        """The available actions of agent `agent_id` (an integer from 0 to `n_agents - 1`):
        a 0/1 list of length `n_actions`. After the episode ended, only the no-op (action
        0), as SMAC has it for dead agents."""
        agent_id = self._agent(agent_id)
        out = self._outputs()
        if self._ended:
            # As SMAC does for dead agents: only the no-op (action 0) until reset().
            return [1] + [0] * (self._vec().n_actions - 1)
        return [int(a) for a in out["avail"][0, agent_id]]

    def get_total_actions(self):
        """The number of actions `n_actions` of every agent."""
        return self._vec().n_actions

    def get_env_info(self):
        """The env info of SMAC's base `MultiAgentEnv`: `state_shape`, `obs_shape`,
        `n_actions`, `n_agents` and `episode_limit` (SMAC's StarCraft env adds the feature
        names `agent_features` and `enemy_features`, which this one does not give)."""
        env = self._vec()
        return {
            "state_shape": env.state_dim,
            "obs_shape": env.obs_dim,
            "n_actions": env.n_actions,
            "n_agents": env.n_agents,
            "episode_limit": env.episode_limit,
        }

    @property
    def n_agents(self):
        """The number of agents `N`."""
        return self._vec().n_agents

    @property
    def episode_limit(self):
        """The env's time limit in steps."""
        return self._vec().episode_limit

    def get_stats(self):
        """SMAC's statistics of the episodes that ended since construction: `battles_won`,
        `battles_game` (episodes ended), `battles_draw` (as SMAC defines it: the episodes cut
        by the time limit, equal to `timeouts`), `win_rate` (`battles_won / battles_game`,
        0.0 before the first episode ends, where SMAC divides by zero), `timeouts` and
        `restarts` (SMAC's restarts of a crashed StarCraft II; always 0 here)."""
        self._vec()
        games = self._battles_game
        return {
            "battles_won": self._battles_won,
            "battles_game": games,
            "battles_draw": self._timeouts,
            "win_rate": self._battles_won / games if games else 0.0,
            "timeouts": self._timeouts,
            "restarts": 0,
        }

    def render(self):
        """Not drawn here: raises `NotImplementedError` (`grdc replay` draws episodes, as
        HTML or GIF)."""
        raise NotImplementedError("grdc draws episodes with `grdc replay` (HTML or GIF)")

    def save_replay(self):
        """Not saved here: raises `NotImplementedError` (`grdc replay` draws episodes, as
        HTML or GIF)."""
        raise NotImplementedError("grdc draws episodes with `grdc replay` (HTML or GIF)")

    def close(self):
        """Free the env; every later call but `close` (which then does nothing) raises
        `RuntimeError`."""
        if not self._closed:
            self._env.close()
            self._closed = True

    def seed(self):
        """The env's seed (as SMAC's `seed()` returns it)."""
        return self._vec().seed
