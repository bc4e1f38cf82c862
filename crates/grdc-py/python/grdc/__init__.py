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


def _episode_info(episode):
    """SMAC's end-of-episode `info` from one `VecEnv.finished()` summary: the env's episode
    statistics with `battle_won` and `episode_limit` (the time limit ended it)."""
    info = dict(episode["stats"])
    info["battle_won"] = bool(episode["won"])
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
    `get_avail_actions`, `get_env_info`, ...).

    `step(actions)` returns `(reward, terminated, info)`; `terminated` is true when the
    episode ended, by the task or by the time limit (`info["episode_limit"]`), and then
    `info` holds `battle_won` and the env's episode statistics. Until the next `reset()`,
    `get_obs()` and `get_state()` return the last observation of that episode, as SMAC does,
    and `get_avail_actions()` allows each agent only the no-op (action 0).
    """

    def __init__(self, name, seed=0, params=None):
        self._env = VecEnv(name, 1, seed, params)
        self._out = None
        self._ended = False

    # -- episode -----------------------------------------------------------------------------
    def reset(self):
        """Start an episode; returns `(obs, state)`. After an episode that ended, this is the
        episode the auto-reset started (the next one `VecEnv(name, 1, seed)` and `grdc train`
        play); in the middle of one, a new draw."""
        if self._out is None or not self._ended:
            self._out = self._env.reset()
        self._ended = False
        return self.get_obs(), self.get_state()

    def step(self, actions):
        """Apply one action per agent; returns `(reward, terminated, info)`."""
        if self._out is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended: call reset()")
        try:
            acts = np.asarray(actions)
        except (TypeError, RuntimeError):
            # A sequence numpy cannot take whole, e.g. a CUDA tensor (PyMARL's runner passes
            # `actions[0]` on the learner's device): one element per agent, each an integer.
            acts = np.asarray([_integer_action(a) for a in actions], dtype=np.int64)
        if acts.dtype.kind not in "iu":
            raise ValueError(f"actions: integers expected, got an array of {acts.dtype}")
        # `VecEnv.step` takes every integer dtype and names a value out of range (a cast to
        # int64 would wrap a large uint64).
        # In native byte order (an array read from a buffer may be big-endian).
        acts = acts.astype(acts.dtype.newbyteorder("="), copy=False)
        self._out = self._env.step(np.ascontiguousarray(acts).reshape(1, -1))
        terminated = bool(self._out["terminated"][0] or self._out["truncated"][0])
        info = {}
        if terminated:
            (episode,) = self._env.finished()
            info = _episode_info(episode)
            self._ended = True
        return float(self._out["reward"][0]), terminated, info

    # -- observations ------------------------------------------------------------------------
    def _outputs(self):
        if self._out is None:
            raise RuntimeError("call reset() first")
        return self._out

    def _agent(self, agent_id):
        """`agent_id` checked against the agents (no negative indices from the end)."""
        n = self._env.n_agents
        if isinstance(agent_id, bool) or not isinstance(agent_id, (int, np.integer)):
            raise TypeError(f"agent_id: an integer expected, got {type(agent_id).__name__}")
        if not 0 <= agent_id < n:
            raise IndexError(f"agent_id {agent_id} is out of range for {n} agents")
        return int(agent_id)

    def _obs(self):
        return self._outputs()["final_obs" if self._ended else "obs"][0]

    def get_obs(self):
        """One observation vector per agent (list of float32 arrays `[O]`)."""
        return list(self._obs())

    def get_obs_agent(self, agent_id):
        return self._obs()[self._agent(agent_id)]

    def get_obs_size(self):
        return self._env.obs_dim

    def get_state(self):
        """The global state `[S]` (float32)."""
        return self._outputs()["final_state" if self._ended else "state"][0]

    def get_state_size(self):
        return self._env.state_dim

    def get_avail_actions(self):
        """One 0/1 list of length `n_actions` per agent."""
        return [self.get_avail_agent_actions(i) for i in range(self._env.n_agents)]

    def get_avail_agent_actions(self, agent_id):
        agent_id = self._agent(agent_id)
        out = self._outputs()
        if self._ended:
            # As SMAC does for dead agents: only the no-op (action 0) until reset().
            return [1] + [0] * (self._env.n_actions - 1)
        return [int(a) for a in out["avail"][0, agent_id]]

    def get_total_actions(self):
        return self._env.n_actions

    def get_env_info(self):
        return {
            "state_shape": self._env.state_dim,
            "obs_shape": self._env.obs_dim,
            "n_actions": self._env.n_actions,
            "n_agents": self._env.n_agents,
            "episode_limit": self._env.episode_limit,
        }

    @property
    def n_agents(self):
        return self._env.n_agents

    @property
    def episode_limit(self):
        return self._env.episode_limit

    def get_stats(self):
        return {}

    def render(self):
        raise NotImplementedError("grdc draws episodes with `grdc replay` (HTML or GIF)")

    def save_replay(self):
        raise NotImplementedError("grdc draws episodes with `grdc replay` (HTML or GIF)")

    def close(self):
        pass

    def seed(self):
        return self._env.seed
