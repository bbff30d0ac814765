"""Checkpoint selection and learning curves of training runs made with ``--snapshots``.

    python benchmarks/learning_curves.py --env RoboIMI-PegSocket-v1 \\
        --run ck/v1/PegSocket/reactvla-state-s0 --run ck/v1/PegSocket/reactvla-state-s1 \\
        --val-seed 500 --val-episodes 20 --rule rollouts --out curves/peg_reactvla.csv \\
        --plot curves/peg_reactvla.png [--env-kwargs obs_mode=state] [--max-steps 400]

Every snapshot of every run (``OUT/snapshots/step_N``) plays ``--val-episodes`` episodes on
the validation seeds (``--val-seed`` on; keep them apart from the demos' and the test seeds)
into one results CSV, which resumes like ``reactvla-bench run``. Then per run:

- **selection**: ``--rule rollouts`` (Diffusion Policy's and ReactVLA's references: the
  snapshot with the best mean validation score, the later one on a tie) or ``--rule
  val_loss`` (ACT's reference: the lowest validation loss in ``OUT/training/log.csv``, no
  rollouts needed). The choice goes to ``OUT/selected.json`` (the snapshot, its step, the rule
  and its score), which the reproduction commands evaluate on the test seeds;
- **curves**: the validation score (normalised return in % where recorded, else reward) and
  success against optimiser steps and against training wall-clock (the log's ``wall_s`` at
  that step), the mean over runs with a Student t 95 % interval across runs.

Prints a Markdown table of the curve and of each run's selection.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from reactvla_bench.cli import parse_key_values
from reactvla_bench.compare import score_of
from reactvla_bench.config import RunConfig
from reactvla_bench.evaluate import evaluate
from reactvla_bench.leaderboard import read, score_column
from reactvla_bench.policies.common.training import read_log
from reactvla_bench.stats import mean_interval


def snapshots(run: Path) -> list[tuple[int, Path]]:
    found = sorted((int(p.name.split("_")[1]), p) for p in (run / "snapshots").glob("step_*")
                   if (p / "config.json").is_file())
    if not found:
        raise SystemExit(f"error: {run} has no snapshots (train it with --snapshots)")
    return found


def policy_of(snapshot: Path) -> str:
    return json.loads((snapshot / "config.json").read_text())["policy"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--run", action="append", required=True, help="a training run folder")
    parser.add_argument("--val-seed", type=int, required=True, help="first validation seed")
    parser.add_argument("--val-episodes", type=int, default=20)
    parser.add_argument("--rule", choices=("rollouts", "val_loss"), required=True)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--policy-kwargs", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", required=True, help="results CSV of the validation rollouts")
    parser.add_argument("--plot", default=None, help="PNG of the curves")
    args = parser.parse_args()
    env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    policy_kwargs = parse_key_values(args.policy_kwargs, "--policy-kwargs")
    runs = [Path(r) for r in args.run]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    for run in runs:
        for _, snapshot in snapshots(run):
            report = evaluate(RunConfig(
                policy=policy_of(snapshot), env_id=args.env, out=args.out,
                checkpoint=str(snapshot), episodes=args.val_episodes, seed=args.val_seed,
                max_steps=args.max_steps, env_kwargs=env_kwargs, policy_kwargs=policy_kwargs,
                workers=args.workers))
            if any(row.get("error") for row in report.rows):
                print(f"error: an episode of {snapshot} failed; see {args.out}",
                      file=sys.stderr)
                return 3
    rows = [r for r in read([args.out]) if r["env_id"] == args.env]
    column, _ = score_column(rows)
    by_checkpoint: dict[str, list[dict]] = {}
    for row in rows:
        by_checkpoint.setdefault(row["checkpoint"], []).append(row)
    curves: dict[int, list[tuple[float, float, float]]] = {}  # step -> (score, success, wall)
    print(f"# validation rollouts on {args.env}, seeds {args.val_seed}.."
          f"{args.val_seed + args.val_episodes - 1}, score: {column}")
    print("\n| run | rule | selected step | its validation score | its validation loss |")
    print("|---|---|---:|---:|---:|")
    for run in runs:
        log = {int(r["step"]): r for r in read_log(run)}
        points = []
        for step, snapshot in snapshots(run):
            members = by_checkpoint.get(str(snapshot), [])
            if not members:
                continue
            value = float(np.mean([score_of(r, column) for r in members]))
            success = 100.0 * float(np.mean([int(r["success"]) for r in members]))
            wall = float(log[step]["wall_s"]) if step in log else float("nan")
            points.append((step, snapshot, value))
            curves.setdefault(step, []).append((value, success, wall))
        if args.rule == "rollouts":
            step, snapshot, value = max(points, key=lambda p: (p[2], p[0]))
        else:
            losses = [(float(log[s]["val_loss"]), s, p) for s, p in snapshots(run)
                      if s in log and log[s].get("val_loss")]
            if not losses:
                raise SystemExit(f"error: {run} has no validation losses (--val-data)")
            _, step, snapshot = min(losses)
            value = next(v for s, _, v in points if s == step)
        loss = log.get(step, {}).get("val_loss", "")
        (run / "selected.json").write_text(json.dumps(
            {"snapshot": str(snapshot), "step": step, "rule": args.rule,
             "validation_score": value, "score": column, "val_loss": loss}, indent=1) + "\n")
        print(f"| {run} | {args.rule} | {step} | {value:.1f} | {loss or '--'} |")
    print("\n| step | runs | score [95% CI] | success % [95% CI] | training wall-clock s |")
    print("|---:|---:|---|---|---:|")
    table = []
    for step in sorted(curves):
        values = np.array(curves[step])
        # the rates are in [0, 100] %, so are their intervals; a raw reward is not clipped
        fit = mean_interval(values[:, 0].tolist(),
                            None if column == "cumulative_reward" else (0.0, 100.0))
        hit = mean_interval(values[:, 1].tolist(), (0.0, 100.0))
        wall = float(np.nanmean(values[:, 2])) if np.isfinite(values[:, 2]).any() else np.nan
        table.append((step, len(values), fit, hit, wall))
        print(f"| {step} | {len(values)} | {cell(fit, len(values))} | "
              f"{cell(hit, len(values))} | {wall:.0f} |")
    if args.plot:
        plot(table, column, args.env, args.plot)
        print(f"\nwrote {args.plot}")
    return 0


def cell(estimate, runs: int) -> str:
    if estimate is None:
        return "--"
    mean, low, high = estimate
    return f"{mean:.1f} [{low:.1f}, {high:.1f}]" if runs > 1 else f"{mean:.1f}"


def plot(table, column: str, env_id: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, 2, figsize=(9, 6.2), constrained_layout=True,
                                squeeze=False)
    steps = np.array([t[0] for t in table], float)
    walls = np.array([t[4] for t in table], float)
    score = column.replace("_", " ") + (" (%)" if column != "cumulative_reward" else "")
    for row, (index, name) in enumerate(((2, score), (3, "success (%)"))):
        mean = np.array([t[index][0] for t in table])
        low = np.array([t[index][1] for t in table])
        high = np.array([t[index][2] for t in table])
        for axis, x, label in ((axes[row][0], steps, "optimiser steps"),
                               (axes[row][1], walls / 3600.0, "training wall-clock (h)")):
            axis.plot(x, mean, marker="o")
            axis.fill_between(x, low, high, alpha=0.25)
            axis.set_xlabel(label)
            axis.set_ylabel(name)
            axis.grid(alpha=0.3)
    figure.suptitle(f"{env_id}: validation score and success, mean over runs with 95% "
                    "interval")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
