"""JaxMARL SMAX env-steps/s with the work of a step kept or dropped.

The shared peer script (`peer_env_bench.py jax-smax`) draws every agent's action uniformly
from all actions and returns only the key and the env state from its jitted scan, so XLA may
remove whatever the state does not need: the ally observations, the world state and the
rewards (the batched figures in docs/benchmarks.md show that it does). A grdc env-step always
writes all of them, and its bench draws among the available actions. This script measures
SMAX with that work dropped and kept:

    JAX_PLATFORMS=cpu ~/.cache/grdc-peers/bin/python scripts/smax_workload.py MODE B SCENARIO

MODE is `script` (exactly the peer script's loop), `avail` (actions drawn uniformly among
the available actions, from `get_avail_actions`) or `full` (`avail`, and the step's
observations of all agents, world state, rewards and done flags summed into the scan's
carry, so XLA must compute them). SCENARIO is `smacv2_5_units`, `smacv2_10_units` or
`smacv2_20_units`. Like the peer script: `HeuristicEnemySMAX`, scans of 100 steps,
compilation excluded, at least 5 s timed.
"""
import sys
import time

import jax
import jax.numpy as jnp
from jaxmarl import make
from jaxmarl.environments.smax import map_name_to_scenario

MODES = ("script", "avail", "full")
SCENARIOS = ("smacv2_5_units", "smacv2_10_units", "smacv2_20_units")
USAGE = f"usage: smax_workload.py MODE B SCENARIO (MODE: {', '.join(MODES)}; SCENARIO: {', '.join(SCENARIOS)})"
if len(sys.argv) != 4:
    sys.exit(USAGE)
mode, num_envs, scenario = sys.argv[1], sys.argv[2], sys.argv[3]
if mode not in MODES:
    sys.exit(f"unknown MODE `{mode}`\n{USAGE}")
if not num_envs.isdigit() or int(num_envs) < 1:
    sys.exit(f"B must be a positive integer, got `{num_envs}`\n{USAGE}")
if scenario not in SCENARIOS:
    sys.exit(f"unknown SCENARIO `{scenario}`\n{USAGE}")
num_envs = int(num_envs)
env = make("HeuristicEnemySMAX", scenario=map_name_to_scenario(scenario))
key = jax.random.PRNGKey(0)
_, state = jax.vmap(env.reset)(jax.random.split(key, num_envs))


def actions(key, state):
    out = {}
    if mode == "script":
        for i, a in enumerate(env.agents):
            n = env.action_space(a).n
            out[a] = jax.random.randint(jax.random.fold_in(key, i), (num_envs,), 0, n)
        return out
    avail = jax.vmap(env.get_avail_actions)(state)
    for i, a in enumerate(env.agents):
        logits = jnp.where(avail[a] > 0, 0.0, -jnp.inf)
        out[a] = jax.random.categorical(jax.random.fold_in(key, i), logits, axis=-1)
    return out


def one(carry, _):
    key, state, total = carry
    key, _, k2 = jax.random.split(key, 3)
    acts = actions(k2, state)
    obs, state, rew, done, _ = jax.vmap(env.step)(jax.random.split(k2, num_envs), state, acts)
    if mode == "full":
        total = total + sum(jnp.sum(v) for v in obs.values())
        total = total + sum(jnp.sum(v) for v in rew.values())
        total = total + sum(jnp.sum(v.astype(jnp.float32)) for v in done.values())
    return (key, state, total), None


T = 100
run = jax.jit(lambda c: jax.lax.scan(one, c, None, length=T))
carry = (key, state, jnp.float32(0.0))
for _ in range(3):  # compile, and recompile if the carry's dtypes settle after one call
    carry, _ = run(carry)
    jax.block_until_ready(carry)
reps = 0
t0 = time.perf_counter()
while reps < 3 or time.perf_counter() - t0 < 5.0:
    carry, _ = run(carry)
    jax.block_until_ready(carry)
    reps += 1
rate = reps * T * num_envs / (time.perf_counter() - t0)
print(f"smax {mode} {scenario} num_envs={num_envs}: {rate:,.0f} env-steps/s")
