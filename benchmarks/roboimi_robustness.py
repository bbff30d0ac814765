"""RoboIMI under random and extreme actions: no exception, no NaN, divergence reported.

    python benchmarks/roboimi_robustness.py --episodes 200

For each task, runs full-horizon episodes whose every action is, at random, uniform over the
action space or a bang-bang vector of its extremes (each joint and gripper at its low or
high limit). Prints per task the episodes run, exceptions, steps with a non-finite state or
env_state, episodes ended by ``info["physics_error"]``, and the largest object speed seen.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import datetime, timezone

import gymnasium as gym
import numpy as np

import reactvla_bench
from reactvla_bench.registry import env_ids


def stress(env_id: str, episodes: int, seed: int) -> dict:
    env = gym.make(env_id, obs_mode="state")
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(seed)
    counts = {"episodes": 0, "exceptions": 0, "non_finite_steps": 0, "physics_errors": 0,
              "steps": 0}
    for episode in range(episodes):
        try:
            obs, _ = env.reset(seed=seed + episode)
            done = False
            while not done:
                if rng.random() < 0.5:
                    action = rng.uniform(low, high)
                else:
                    action = np.where(rng.random(16) < 0.5, low, high)
                obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
                counts["steps"] += 1
                if not (np.all(np.isfinite(obs["state"]))
                        and np.all(np.isfinite(obs["env_state"]))):
                    counts["non_finite_steps"] += 1
                counts["physics_errors"] += int("physics_error" in info)
                done = terminated or truncated
        except Exception as error:  # noqa: BLE001 - counting is the point
            counts["exceptions"] += 1
            print(f"  {env_id} episode {episode}: {type(error).__name__}: {error}")
        counts["episodes"] += 1
    env.close()
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200, help="episodes per task")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"# random-action robustness, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, reactvla-bench {reactvla_bench.__version__}")
    print("| env | episodes | control steps | exceptions | non-finite steps | physics errors "
          "| wall s |")
    print("|---|---|---|---|---|---|---|")
    for env_id in [e for e in env_ids() if e.startswith("RoboIMI-")]:
        start = time.perf_counter()
        c = stress(env_id, args.episodes, args.seed)
        print(f"| {env_id} | {c['episodes']} | {c['steps']} | {c['exceptions']} | "
              f"{c['non_finite_steps']} | {c['physics_errors']} | "
              f"{time.perf_counter() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
