"""Speed-up of ``--workers 2`` over ``--workers 1``, measured in one run.

    python benchmarks/workers_speedup.py --episodes 20

Evaluates the scripted expert on RoboIMI-Transfer-v0 (state observations) with 1 and then
2 worker processes into fresh result files, checks that the rewards per seed are identical,
and prints both wall times and their ratio.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

from reactvla_bench.evaluate import RunConfig, evaluate


def timed_run(out: Path, workers: int, episodes: int, env_id: str, max_steps: int):
    config = RunConfig(policy="scripted", env_id=env_id, out=str(out), episodes=episodes,
                       workers=workers, max_steps=max_steps)
    start = time.perf_counter()
    report = evaluate(config)
    return time.perf_counter() - start, {row["seed"]: row["cumulative_reward"]
                                         for row in report.rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="RoboIMI-Transfer-v0")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        one, rewards_one = timed_run(Path(folder) / "one.csv", 1, args.episodes, args.env,
                                     args.max_steps)
        many, rewards_many = timed_run(Path(folder) / "many.csv", args.workers, args.episodes,
                                       args.env, args.max_steps)
    print(f"# workers speed-up, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, {os.cpu_count()} CPUs")
    print(f"{args.env}, scripted, {args.episodes} episodes x {args.max_steps} steps")
    print(f"--workers 1: {one:.1f} s; --workers {args.workers}: {many:.1f} s; "
          f"speed-up {one / many:.2f}x")
    print(f"rewards per seed identical: {rewards_one == rewards_many}")


if __name__ == "__main__":
    main()
