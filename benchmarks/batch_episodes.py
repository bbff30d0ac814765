"""What ``--batch-episodes N`` buys: one sweep cell played one episode at a time and N at
once, side by side on this machine, and the forward passes behind it.

    python benchmarks/batch_episodes.py --policy reactvla --checkpoint CK \
        --policy-kwargs n_action_steps=16 inference_steps=5 --env RoboIMI-PickJump-v1 \
        --executor rtc:s=d --latency steps:2 --episodes 16 --batch 16

Prints (1) the time of one guided (``infer_guided_batch``) and one plain (``infer_batch``)
pass at 1 and N rows, per row; (2) the wall time of the same episodes (seeds 3000...)
played by ``evaluate`` with one worker, alone and with ``batch_episodes`` N, their ratio,
and whether their outcomes agree (they need not: alone the passes are of one row, and BLAS
rounds them otherwise; run alone with ``batch_rows`` N for the rows that agree bit for bit,
tests/test_batch_episodes.py). Run it on an idle machine: the ratio is the claim.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import gymnasium as gym
import numpy as np

import reactvla_bench
from reactvla_bench.build import policy_from
from reactvla_bench.cli import parse_key_values
from reactvla_bench.config import RunConfig
from reactvla_bench.evaluate import evaluate
from reactvla_bench.harness import Timing
from reactvla_bench.policies.base import Guide


def pass_ms(policy, obs, rows: int, guided: bool, repeats: int = 5) -> float:
    """The mean time of one pass of ``rows`` sessions' requests, ms."""
    sessions = [policy.fork() for _ in range(rows)]
    horizon = policy.config.horizon
    guide = Guide(np.zeros((horizon // 4, policy.config.action_dim), np.float32),
                  np.linspace(1.0, 0.0, horizon // 4), 5.0)
    if guided:
        requests = [(s, obs, guide) for s in sessions]
        call = lambda: policy.infer_guided_batch(requests)  # noqa: E731
    else:
        requests = [(s, obs) for s in sessions]
        call = lambda: policy.infer_batch(requests)  # noqa: E731
    call()
    began = time.perf_counter()
    for _ in range(repeats):
        call()
    return 1e3 * (time.perf_counter() - began) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="reactvla")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--policy-kwargs", nargs="*", default=[])
    parser.add_argument("--env", default="RoboIMI-PickJump-v1")
    parser.add_argument("--env-kwargs", nargs="*", default=["obs_mode=state"])
    parser.add_argument("--executor", default="rtc:s=d")
    parser.add_argument("--latency", default="steps:2")
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--batch", type=int, default=16)
    args = parser.parse_args()
    kwargs = parse_key_values(args.policy_kwargs, "--policy-kwargs")
    env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    print(f"# --batch-episodes, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, reactvla-bench {reactvla_bench.__version__}")
    policy = policy_from(args.policy, args.checkpoint, kwargs, "cpu")
    env = gym.make(args.env, **{**policy.env_kwargs, **env_kwargs})
    obs, _ = env.reset(seed=0)
    env.close()
    print("| pass | rows | ms | ms per row |")
    print("|---|---:|---:|---:|")
    for guided in (True, False):
        for rows in (1, args.batch):
            policy.batch_rows = 0 if rows == 1 else rows
            ms = pass_ms(policy, obs, rows, guided)
            print(f"| {'guided' if guided else 'plain'} | {rows} | {ms:.1f} | {ms / rows:.1f} |")
    timing = Timing(executor=args.executor, latency=args.latency)
    walls, outcomes = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for n in (1, args.batch):
            out = Path(folder) / f"n{n}.csv"
            began = time.perf_counter()
            report = evaluate(RunConfig(policy=args.policy, env_id=args.env, out=str(out),
                                        checkpoint=args.checkpoint, episodes=args.episodes,
                                        seed=3000, timing=timing, env_kwargs=env_kwargs,
                                        policy_kwargs=kwargs, batch_episodes=n))
            walls[n] = time.perf_counter() - began
            outcomes[n] = [(r["seed"], r["success"], r["steps"]) for r in report.rows]
            errors = sum(bool(r["error"]) for r in report.rows)
            print(f"{args.episodes} episodes, {args.executor} at {args.latency}, "
                  f"--batch-episodes {n}: {walls[n]:.1f} s, {errors} errors, success "
                  f"{sum(r['success'] == '1' for r in report.rows)}/{args.episodes}")
    same = sum(a == b for a, b in zip(outcomes[1], outcomes[args.batch], strict=True))
    print(f"speed-up {walls[1] / walls[args.batch]:.2f}x; outcomes (success, steps) agree on "
          f"{same} of {args.episodes} episodes")


if __name__ == "__main__":
    main()
