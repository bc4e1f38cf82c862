"""Send grdc run directories to Weights & Biases, one W&B run per grdc run.

grdc writes its metrics itself (metrics.jsonl, metrics.csv, TensorBoard event files; see
docs/run-directory.md) and needs no W&B account. For those who keep their results in W&B,
this script logs what a run directory holds through W&B's public API:

- every row of `metrics.jsonl` (`wandb.log`, with `env_step` as the x-axis of every key);
- the resolved `config.toml` as the run's config, and `run.json` (status, algo, env, seed,
  budget, provenance) under `config["grdc"]`;
- `eval/final.json` and `eval/absolute.json` as summary values (`final/mean_step_reward`,
  `final/win_rate`, `absolute/...`: mean and 95% CI half-width).

The W&B run is named `<experiment>/<seed>`, grouped by experiment, with the job type set to
the env; its id is derived from the run directory's experiment, seed and start time, so
uploading a directory again (online) resumes the same W&B run and logs only the rows past the
last `env_step` it has, with the summary and config brought up to date.

    pip install wandb
    python3 scripts/wandb_upload.py [--project P] [--entity E] [--offline] RUN_OR_ROOT...

Every directory below a RUN_OR_ROOT that holds a `run.json` is uploaded. `--offline` (or
`WANDB_MODE=offline`) writes W&B's local files under `./wandb/` only; `wandb sync
wandb/offline-run-*` uploads them later, e.g. from a login node of a cluster without network
on the compute nodes.
"""
import argparse
import hashlib
import json
import os
import pathlib
import sys
import tomllib


def run_dirs(roots):
    """Every directory with a run.json below (or at) the given paths, sorted."""
    found = set()
    for root in roots:
        root = pathlib.Path(root)
        if (root / "run.json").is_file():
            found.add(root)
        found.update(p.parent for p in root.rglob("run.json"))
    return sorted(found)


def metric_rows(path):
    """The rows of metrics.jsonl; a partial last line (a crash mid-write) is skipped."""
    rows = []
    if not path.is_file():
        return rows
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            print(f"{path}: line {n} is not JSON; skipped", file=sys.stderr)
            continue
        rows.append({k: v for k, v in row.items() if v is not None})
    return rows


def eval_summary(run):
    """`final/...` and `absolute/...` summary values of eval/final.json, eval/absolute.json."""
    out = {}
    for kind in ("final", "absolute"):
        path = run / "eval" / f"{kind}.json"
        if not path.is_file():
            continue
        ev = json.loads(path.read_text())
        out[f"{kind}/episodes"] = ev["episodes"]
        out[f"{kind}/checkpoint_step"] = ev["checkpoint_step"]
        for key in ("mean_step_reward", "episode_return", "episode_length", "win_rate"):
            s = ev.get(key)
            if s:
                out[f"{kind}/{key}"] = s["mean"]
                out[f"{kind}/{key}_ci95"] = s["ci95"]
    return out


def run_id(manifest):
    """A W&B run id that stays the same for the same grdc run."""
    key = f"{manifest['experiment']}/{manifest['seed']}/{manifest['started']}"
    return hashlib.sha1(key.encode()).hexdigest()[:16]


def upload(wandb, run, project, entity, mode):
    manifest = json.loads((run / "run.json").read_text())
    config = {}
    if (run / "config.toml").is_file():
        config = tomllib.loads((run / "config.toml").read_text())
    config["grdc"] = manifest
    rows = metric_rows(run / "metrics.jsonl")
    w = wandb.init(
        project=project,
        entity=entity,
        id=run_id(manifest),
        resume="allow",
        name=f"{manifest['experiment']}/{manifest['seed']}",
        group=manifest["experiment"],
        job_type=manifest["env"],
        tags=[manifest["algo"], manifest["env"], manifest["status"]],
        config=config,
        mode=mode,
        reinit="finish_previous",
    )
    w.define_metric("env_step")
    w.define_metric("*", step_metric="env_step")
    # A W&B run uploaded before (a run that has trained on since) gets only the new rows.
    last = w.summary.get("env_step") if w.resumed else None
    new = [r for r in rows if last is None or r.get("env_step", 0) > last]
    for row in new:
        w.log(row)
    for key, value in eval_summary(run).items():
        w.summary[key] = value
    w.summary["status"] = manifest["status"]
    w.finish()
    return len(new)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", metavar="RUN_OR_ROOT")
    ap.add_argument("--project", default="grdc")
    ap.add_argument("--entity", default=None)
    ap.add_argument("--offline", action="store_true", help="write ./wandb/ files only")
    args = ap.parse_args()
    try:
        import wandb
    except ImportError:
        sys.exit("this script needs the wandb package: pip install wandb")
    runs = run_dirs(args.paths)
    if not runs:
        sys.exit(f"no run directory (run.json) under {' '.join(args.paths)}")
    mode = "offline" if args.offline or os.environ.get("WANDB_MODE") == "offline" else "online"
    for run in runs:
        n = upload(wandb, run, args.project, args.entity, mode)
        print(f"{run}: {n} metric rows")


if __name__ == "__main__":
    main()
