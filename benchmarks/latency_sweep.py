"""Reward of the scripted experts under simulated, fixed inference latency.

    python benchmarks/latency_sweep.py --episodes 10 --latencies 0 20 100 400

In ``--timing simulated`` the simulation does not wait for the policy: every call lets
ceil(latency / 20 ms) control steps pass with the robot holding its last command. Runs each
task at each latency, per-step (chunk 1) and chunked (chunk 10), and prints the mean
cumulative reward and success rate. With a fixed latency the results are deterministic.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
from datetime import datetime, timezone
from pathlib import Path

from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.harness import Timing

ENVS = ("RoboIMI-PegSocket-v0", "RoboIMI-Transfer-v0")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--latencies", type=float, nargs="+", default=[0, 20, 100, 400])
    parser.add_argument("--chunks", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    print(f"# simulated-latency sweep, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, scripted expert, {args.episodes} episodes (seeds 0..."
          f"{args.episodes - 1}), 1000 steps")
    print("| env | chunk | " + " | ".join(f"{lat:g} ms" for lat in args.latencies) + " |")
    print("|---|---|" + "---|" * len(args.latencies))
    with tempfile.TemporaryDirectory() as folder:
        for env_id in ENVS:
            for chunk in args.chunks:
                cells = []
                for latency in args.latencies:
                    config = RunConfig(
                        policy="scripted", env_id=env_id, episodes=args.episodes,
                        workers=args.workers, policy_kwargs={"chunk": chunk},
                        timing=Timing("simulated", latency_ms=latency),
                        out=str(Path(folder) / f"{env_id}_{chunk}_{latency}.csv"))
                    rows = evaluate(config).rows
                    reward = statistics.mean(float(r["cumulative_reward"]) for r in rows)
                    success = sum(int(r["success"]) for r in rows) / len(rows)
                    cells.append(f"{reward:.0f} ({success:.0%})")
                print(f"| {env_id} | {chunk} | " + " | ".join(cells) + " |", flush=True)
    print("cells: mean cumulative reward (success rate)")


if __name__ == "__main__":
    main()
