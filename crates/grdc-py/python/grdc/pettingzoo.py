"""PettingZoo's Parallel API over one grdc env: `parallel_env(name, seed=0, params=None,
render_mode=None)` (there is no render mode: `render_mode` can only be None).

Needs `pettingzoo` (≥ 1.24) and `gymnasium`, which `import grdc` alone does not: install them
with the package from a checkout, `pip install "./crates/grdc-py[pettingzoo]"`, or on their
own. `env(...)` is the same env behind
PettingZoo's AEC API (`parallel_to_aec`).

Each agent `agent_i` observes `{"observation": float32 [O], "action_mask": int8 [A]}` (the
classic-env convention that PettingZoo's tests and wrappers read); its action space is
`Discrete(A)`. Every live agent gets its own reward (`VecEnv`'s `agent_reward`: MPE2's
per-agent rewards on `simple_spread` and `simple_tag`, the team reward on every cooperative
task). A SMACv2 agent whose unit dies is
terminated at that step and leaves `agents`; when the episode ends, every remaining agent is
terminated (the task ended: a win, a loss, a draw) or truncated (the time limit), and its
`infos` hold `battle_won`, `episode_limit` and the env's episode statistics. `state()` is the
global state `[S]` (`state_space`). See docs/python.md.
"""
import warnings
from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from . import VecEnv, _episode_info

__all__ = ["GrdcParallelEnv", "parallel_env", "env"]


def parallel_env(name, seed=0, params=None, render_mode=None):
    """The registered env `name` (see `grdc.envs()`) behind PettingZoo's Parallel API."""
    return GrdcParallelEnv(name, seed=seed, params=params, render_mode=render_mode)


def env(name, seed=0, params=None, render_mode=None):
    """The registered env `name` behind PettingZoo's AEC API (agents act in turn; the env
    steps once all live agents have acted)."""
    return parallel_to_aec(parallel_env(name, seed=seed, params=params, render_mode=render_mode))


def _action_value(agent, a):
    """The integer value of `agent`'s action `a`: a Python or numpy integer, or a 0-d integer
    array (what `Discrete.contains` takes), never a bool or a float; else a `ValueError`."""
    if isinstance(a, np.ndarray) and a.shape == () and a.dtype.kind in "iu":
        a = a[()]
    if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)):
        raise ValueError(f"{agent}: action {a!r} is not an integer")
    return int(a)


class GrdcParallelEnv(ParallelEnv):
    """One grdc env as a PettingZoo `ParallelEnv` (see the module's documentation).

    `GrdcParallelEnv(name, seed=0, params=None, render_mode=None)`: there is no render mode
    (`metadata["render_modes"]` is empty), so `render_mode` can only be None; another value
    raises `ValueError`. After `close()` (which may be called again), `reset`, `step` and
    `state` raise `RuntimeError`."""

    metadata = {"name": "grdc_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, name, seed=0, params=None, render_mode=None):
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r}: grdc envs have no render modes "
                f"(metadata['render_modes'] is []), so only None is supported; draw episodes "
                f"with `grdc replay` (HTML or GIF)"
            )
        self._name = name
        # PettingZoo prints an env by `metadata["name"]`: the task's own name.
        self.metadata = {**type(self).metadata, "name": f"grdc_{name}_v0"}
        # `VecEnv` keeps its own copy of `params`: a later change to the caller's dict or its
        # lists reaches neither it nor the envs `reset(seed=…)` rebuilds.
        self._env = VecEnv(name, 1, seed, params)
        env = self._env
        self._closed = False
        self.render_mode = None
        self.possible_agents = [f"agent_{i}" for i in range(env.n_agents)]
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents = []
        # One space object per agent, created once: PettingZoo requires `observation_space(a)
        # is observation_space(a)`, and per-agent objects seed independently. `ParallelEnv`
        # declares the dicts as attributes.
        self.observation_spaces = {
            agent: spaces.Dict(
                {
                    "observation": spaces.Box(-np.inf, np.inf, (env.obs_dim,), np.float32),
                    "action_mask": spaces.Box(0, 1, (env.n_actions,), np.int8),
                }
            )
            for agent in self.possible_agents
        }
        self.action_spaces = {agent: spaces.Discrete(env.n_actions) for agent in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (env.state_dim,), np.float32)
        self._out = None  # the outputs of the latest reset or step
        self._next = None  # the first outputs of the episode the env began after the last one ended
        self._actions = np.zeros((1, env.n_agents), dtype=np.int64)
        # What a finished episode leaves every agent: only the no-op (action 0).
        self._no_op_masks = np.zeros((env.n_agents, env.n_actions), dtype=np.int8)
        self._no_op_masks[:, 0] = 1

    # -- spaces ------------------------------------------------------------------------------
    def observation_space(self, agent):
        """The observation space of `agent`: a `Dict` of `observation` and `action_mask`."""
        return self.observation_spaces[agent]

    def action_space(self, agent):
        """The action space of `agent`: `Discrete(A)`."""
        return self.action_spaces[agent]

    def _vec(self):
        """The underlying `VecEnv`, or a `RuntimeError` once closed."""
        if self._closed:
            raise RuntimeError(f"this env ({self}) is closed")
        return self._env

    @property
    def name(self):
        """The registered env name."""
        return self._name

    @property
    def episode_limit(self):
        """Steps after which an episode is truncated."""
        return self._vec().episode_limit

    # -- episode -----------------------------------------------------------------------------
    def reset(self, seed=None, options=None):
        """Start an episode; returns `(observations, infos)`.

        `seed` restarts the env's random stream from that seed; without it the episode is the
        next one of the current stream, so a run of episodes is the same as `VecEnv(name, 1,
        seed)` gives. `options` is accepted and ignored (grdc envs take their parameters at
        construction)."""
        env = self._vec()
        if seed is not None:
            # As a new `VecEnv(name, 1, seed)`; a seed that is no integer from 0 to 2**64 - 1
            # (a bool, a float, a string) is a `ValueError` naming it, never converted.
            self._out, self._next = env.reset(seed=seed), None
        elif self._next is not None:
            self._out, self._next = self._next, None
        else:
            self._out = env.reset()
        self.agents = self.possible_agents[:]
        obs = self._observations(self._out["obs"][0], self._out["avail"][0], self.agents)
        return obs, {agent: {} for agent in self.agents}

    def step(self, actions):
        """Apply one action per live agent; returns `(observations, rewards, terminations,
        truncations, infos)` for the agents that were live before the step.

        `actions` is a dict agent → action (an integer, or a 0-d integer array). Every agent
        in `agents` needs an action. An action of an agent that has left (terminated earlier)
        is ignored, as PettingZoo's own parallel envs ignore it (TorchRL sends one for every
        agent); an action of a name that is no agent of this env, a masked-out action or one
        out of range is a `ValueError` naming it."""
        env = self._vec()
        if not isinstance(actions, Mapping):
            raise ValueError(
                f"actions: a dict agent → action expected (e.g. {{'{self.possible_agents[0]}': "
                f"0, ...}}), got {type(actions).__name__}"
            )
        if self._out is None:
            ended = self._next is not None
            raise RuntimeError(
                "the episode has ended: call reset()" if ended else "call reset() before step()"
            )
        live = self.agents
        missing = [a for a in live if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(
                f"action(s) for {unknown}, no agent of this env (its agents: "
                f"{self.possible_agents[0]} … {self.possible_agents[-1]})"
            )
        self._actions[0, :] = 0  # the dead take the no-op, as SMAC has them do
        avail = self._out["avail"][0]
        for agent in live:  # the actions of agents that have left are not read
            a, i = _action_value(agent, actions[agent]), self._index[agent]
            if not 0 <= a < avail.shape[1]:
                raise ValueError(f"{agent}: action {a} is out of range 0..{avail.shape[1] - 1}")
            if avail[i, a] == 0:
                raise ValueError(f"{agent}: action {a} is not available (action_mask is 0)")
            self._actions[0, i] = a
        out = env.step(self._actions)
        ended = bool(out["terminated"][0] or out["truncated"][0])
        own = out["agent_reward"][0]
        rewards = {agent: float(own[self._index[agent]]) for agent in live}
        if ended:
            (episode,) = env.finished()
            summary = _episode_info(episode)
            infos = {agent: dict(summary) for agent in live}
            truncated = summary["episode_limit"]
            # A unit that died in the last step of a cut episode terminated, whatever the
            # time limit did.
            final_alive = out["final_alive"][0]
            died = {agent: bool(final_alive[self._index[agent]] == 0) for agent in live}
            terminations = {agent: not truncated or died[agent] for agent in live}
            truncations = {agent: truncated and not died[agent] for agent in live}
            obs = self._observations(out["final_obs"][0], self._no_op_masks, live)
            self._next, self._out = out, None
            self.agents = []
        else:
            alive = out["alive"][0]
            terminations = {agent: bool(alive[self._index[agent]] == 0) for agent in live}
            truncations = {agent: False for agent in live}
            infos = {agent: {} for agent in live}
            obs = self._observations(out["obs"][0], out["avail"][0], live)
            self._out = out
            self.agents = [agent for agent in live if not terminations[agent]]
        return obs, rewards, terminations, truncations, infos

    def state(self):
        """The global state `[S]` (float32); after the last step of an episode, its final
        state."""
        self._vec()
        if self._out is not None:
            return self._out["state"][0].copy()
        if self._next is not None:
            return self._next["final_state"][0].copy()
        raise RuntimeError("call reset() before state()")

    def render(self):
        """Nothing to render (`render_mode` is None): warns and returns None, as Gymnasium
        envs without a render mode do. Episodes are drawn by `grdc replay` (HTML or GIF) or
        from `VecEnv.replay_frame`."""
        warnings.warn(
            "grdc envs have no render mode: draw episodes with `grdc replay` (HTML or GIF) "
            "or VecEnv.replay_frame",
            stacklevel=2,
        )
        return None

    def close(self):
        """Free the env; `reset`, `step` and `state` raise `RuntimeError` from then on. A
        second `close()` does nothing (PettingZoo's wrappers may close twice)."""
        if not self._closed:
            self._env.close()
            self._closed = True

    # -- helpers -----------------------------------------------------------------------------
    def _observations(self, obs, avail, agents):
        """`{agent: {"observation", "action_mask"}}` for `agents` from `obs [N, O]` and
        `avail [N, A]`."""
        return {
            agent: {
                "observation": obs[self._index[agent]].copy(),
                "action_mask": avail[self._index[agent]].astype(np.int8),
            }
            for agent in agents
        }
