"""grdc's SMACv2 simulator against JaxMARL SMAX, in alternating rounds of one run.

The speed of either program on a small shared machine moves by up to 2x from one minute to
the next, so a ratio only means something when both sides ran in the same minutes. Per
configuration (units per side, B envs) and round this runs, back to back:

    grdc  (target/release/examples/smac_speed protoss_N_vs_N B SECONDS)
    SMAX  `script`  (../shared/peers/peer_env_bench.py jax-smax B smacv2_N_units)
    SMAX  `full`    (scripts/smax_workload.py full B smacv2_N_units)
    grdc  again

and prints one Markdown table row per configuration and round: the mean of the two grdc runs,
both SMAX figures and the ratios (see docs/benchmarks.md, "SMAX's workload", for what
`script` leaves out). Each `--variant TOML` (repeatable, e.g. `--variant "tick_loops = 2"`)
adds a grdc run with those scenario overrides next to each default grdc run, so the variant
meets the same SMAX figures; it prints a row of its own. Usage, from the repository root after
`cargo build --release -p grdc-envs --examples`:

    python3 scripts/smax_compare.py [--rounds R] [--seconds S] [--python PY]
                                    [--variant TOML ...] [N:B ...]

N:B defaults to the six configurations of the benchmarks page (5:1 5:512 10:1 10:256 20:1
20:64). PY is the interpreter that has jaxmarl (default: $GRDC_PEER_PYTHON, else
~/.cache/grdc-peers/bin/python); SMAX runs with JAX_PLATFORMS=cpu.
"""
import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GRDC = ROOT / "target" / "release" / "examples" / "smac_speed"
PEER = ROOT.parent / "shared" / "peers" / "peer_env_bench.py"
WORKLOAD = ROOT / "scripts" / "smax_workload.py"
DEFAULT = ["5:1", "5:512", "10:1", "10:256", "20:1", "20:64"]
RATE = re.compile(r"([\d,]+(?:\.\d+)?) env-steps/s")


def rate(cmd, env=None):
    """Run `cmd` and return the last `… env-steps/s` figure it printed."""
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    found = RATE.findall(out.stdout)
    if out.returncode != 0 or not found:
        sys.exit(f"{' '.join(map(str, cmd))} failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    return float(found[-1].replace(",", ""))


def config(text):
    """`N:B` as two positive integers."""
    try:
        n, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"`{text}` is not N:B (e.g. 10:256)") from None
    if n not in (5, 10, 20) or b < 1:
        raise argparse.ArgumentTypeError(f"`{text}`: N must be 5, 10 or 20 and B at least 1")
    return n, b


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="*", type=config, default=[config(c) for c in DEFAULT])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds per grdc run")
    default_py = os.environ.get("GRDC_PEER_PYTHON", str(Path.home() / ".cache/grdc-peers/bin/python"))
    ap.add_argument("--python", default=default_py)
    ap.add_argument("--variant", action="append", default=[], metavar="TOML",
                    help="grdc scenario overrides measured beside the default (repeatable)")
    args = ap.parse_args()
    for path in (GRDC, PEER, WORKLOAD, Path(args.python)):
        if not path.exists():
            sys.exit(f"{path} not found (see the usage at the top of {Path(__file__).name})")
    jax_env = dict(os.environ, JAX_PLATFORMS="cpu")
    variants = [""] + args.variant
    print("| round | units per side, B | grdc overrides | grdc (mean of 2 runs) | SMAX `script` "
          "| SMAX `full` | ratio to `script` | ratio to `full` | UTC |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in range(1, args.rounds + 1):
        for n, b in args.configs:
            grdc = [str(GRDC), f"protoss_{n}_vs_{n}", str(b), str(args.seconds)]
            scenario = f"smacv2_{n}_units"
            first = [rate(grdc + [v]) for v in variants]
            script = rate([args.python, str(PEER), "jax-smax", str(b), scenario], jax_env)
            full = rate([args.python, str(WORKLOAD), "full", str(b), scenario], jax_env)
            second = [rate(grdc + [v]) for v in reversed(variants)][::-1]
            stamp = time.strftime("%H:%M", time.gmtime())
            for v, g1, g2 in zip(variants, first, second):
                g = (g1 + g2) / 2
                print(f"| {r} | {n}, {b} | `{v or 'default'}` | {g:,.0f} | {script:,.0f} | "
                      f"{full:,.0f} | {g / script:.0f}× | {g / full:.0f}× | {stamp} |", flush=True)

if __name__ == "__main__":
    main()
