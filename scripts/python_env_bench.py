"""Env-steps per second of `grdc.VecEnv` driven from a Python loop (see docs/python.md).

    python3 scripts/python_env_bench.py [--seconds S] [NAME:B ...]

Per configuration (default protoss_5_vs_5:1, protoss_5_vs_5:512, zerg_10_vs_10:256,
zerg_20_vs_23:64, pp:1024) it times `env.step(actions)` over S seconds (default 3) twice: with
a fixed rule computed in numpy (action 1 where available, else 0: the step and its numpy
outputs, almost nothing else), and with `env.scripted_actions()` drawn every step (uniform
over the available actions, as `grdc bench env` does). The outputs are written into the
previous step's arrays (`env.step(actions, out)`), so the loop allocates nothing; pass
`--fresh` to allocate new arrays every step instead. Compare with `grdc bench env --env NAME --envs B` in the same minutes.
"""
import argparse
import time

import numpy as np

import grdc


def rate(env, seconds, draw, fresh):
    out = env.reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        if draw:
            actions = env.scripted_actions()
        else:
            # Action 1 where it is available (SMAC: stop; particle tasks: a move), else 0.
            actions = (out["avail"][..., 1] > 0).astype(np.int64)
        out = env.step(actions) if fresh else env.step(actions, out)
        steps += 1
    return steps * env.num_envs / (time.perf_counter() - start)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--fresh", action="store_true", help="new output arrays every step")
    ap.add_argument("configs", nargs="*", default=["protoss_5_vs_5:1", "protoss_5_vs_5:512", "zerg_10_vs_10:256", "zerg_20_vs_23:64", "pp:1024"])
    args = ap.parse_args()
    print("| env | B | fixed rule (env-steps/s) | scripted_actions (env-steps/s) |")
    print("|---|---:|---:|---:|")
    for c in args.configs:
        name, b = c.split(":")
        env = grdc.VecEnv(name, int(b), seed=0)
        fixed = rate(env, args.seconds, False, args.fresh)
        drawn = rate(env, args.seconds, True, args.fresh)
        print(f"| `{name}` | {b} | {fixed:,.0f} | {drawn:,.0f} |")


if __name__ == "__main__":
    main()
