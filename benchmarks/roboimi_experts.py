"""Success rate and cumulative reward of the RoboIMI scripted experts over seeds 0..N-1.

    python benchmarks/roboimi_experts.py --episodes 100

Runs each task's expert in ``obs_mode="state"`` for the full 1000-step horizon and prints,
per task, the number of successful episodes, the mean cumulative reward and the seeds that
failed. The target (the RoboIMI issue) is at least 95 successes of 100 on each task.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from datetime import datetime, timezone

import gymnasium as gym
import mujoco

import reactvla_bench
from reactvla_bench.envs.roboimi.suite import ENVS
from reactvla_bench.registry import ensure_registered, make_expert_for

TASKS = sorted(ENVS)  # every version of both tasks


def run_expert(env_id: str, seeds: range) -> tuple[list[bool], list[float], list[float]]:
    ensure_registered(env_id)
    env = gym.make(env_id, obs_mode="state")
    expert = make_expert_for(env_id)
    top = env.unwrapped.task.max_reward
    successes, returns, normalised = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        expert.reset()
        total, done, info = 0.0, False, {}
        while not done:
            obs, reward, terminated, truncated, info = env.step(expert.act(obs))
            total += reward
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
        returns.append(total)
        normalised.append(total / (env.spec.max_episode_steps * top))  # R / (T r_max)
    env.close()
    return successes, returns, normalised


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="seeds 0..episodes-1")
    parser.add_argument("--env", choices=TASKS, action="append",
                        help="environment id (repeatable; default: every RoboIMI id)")
    args = parser.parse_args()
    seeds = range(args.episodes)
    print(f"# RoboIMI scripted experts, seeds 0..{args.episodes - 1}")
    print(f"# {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.node()}, "
          f"{platform.processor() or platform.machine()}, reactvla-bench "
          f"{reactvla_bench.__version__}, mujoco {mujoco.__version__}")
    print("| env | successes | mean cumulative reward | std | mean R/(T r_max) | failed seeds "
          "| wall s |")
    print("|---|---|---|---|---|---|---|")
    for env_id in args.env or TASKS:
        start = time.perf_counter()
        successes, returns, normalised = run_expert(env_id, seeds)
        failed = [seed for seed, ok in zip(seeds, successes, strict=True) if not ok]
        print(f"| {env_id} | {sum(successes)}/{len(seeds)} | {statistics.mean(returns):.1f} | "
              f"{statistics.pstdev(returns):.1f} | {statistics.mean(normalised):.3f} | "
              f"{failed or '-'} | {time.perf_counter() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
