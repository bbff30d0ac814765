"""Inference latency of ReactVLA at 1, 2 and 5 sampling steps, through the policy protocol.

    python benchmarks/reactvla_latency.py --config small --calls 30

Builds a randomly initialised model of the named configuration (latency does not depend on
the weights), saves and loads it as a checkpoint, and times ``policy.infer`` on real RoboIMI
observations after warm-up calls: one observation encoding plus N evaluations of the action
transformer per call. Prints median and p95 per step count, and the ratios to 1 step.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from datetime import datetime, timezone

import gymnasium as gym
import numpy as np
import torch

import reactvla_bench  # noqa: F401
from reactvla_bench.policies.base import TaskSpec
from reactvla_bench.policies.reactvla.checkpoint import save_checkpoint
from reactvla_bench.policies.reactvla.configuration_reactvla import preset
from reactvla_bench.policies.reactvla.modeling_reactvla import ReactVLA
from reactvla_bench.policies.reactvla.policy import ReactVLAPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="small")
    parser.add_argument("--env", default="RoboIMI-Transfer-v0")
    parser.add_argument("--steps", type=int, nargs="+", default=[1, 2, 5])
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    env = gym.make(args.env, obs_mode="all", image_size=preset(args.config).image_size)
    obs, info = env.reset(seed=0)
    config = preset(args.config, state_dim=obs["state"].shape[0],
                    action_dim=env.action_space.shape[0],
                    env_state_dim=obs["env_state"].shape[0],
                    instructions=(info["instruction"],))
    torch.manual_seed(0)
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        save_checkpoint(folder, ReactVLA(config), config)
        for steps in args.steps:
            policy = ReactVLAPolicy(folder, device=args.device, inference_steps=steps)
            policy.reset(TaskSpec(args.env, info["instruction"], env.observation_space,
                                  env.action_space, 50.0, seed=0))
            for _ in range(args.warmup):
                policy.infer(obs)
            times = []
            for _ in range(args.calls):
                start = time.perf_counter()
                chunk = policy.infer(obs)
                times.append((time.perf_counter() - start) * 1000.0)
            assert chunk.shape == (config.n_action_steps, config.action_dim)
            results[steps] = times
        params = ReactVLA(config).parameter_counts()
    env.close()
    print(f"# ReactVLA latency, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, {os.cpu_count()} CPUs, torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), device {args.device}")
    print(f"config {args.config}: {params['total'] / 1e6:.1f} M parameters "
          f"(action head {params['action_head'] / 1e6:.2f} M, vision "
          f"{params['vision_encoder'] / 1e6:.1f} M), images {config.image_size}px, "
          f"{args.calls} timed calls after {args.warmup} warm-up calls")
    print("| inference steps | median ms | p95 ms | vs 1 step |")
    print("|---|---|---|---|")
    base = statistics.median(results[args.steps[0]])
    for steps, times in results.items():
        median = statistics.median(times)
        print(f"| {steps} | {median:.1f} | {np.percentile(times, 95):.1f} | "
              f"{median / base:.2f}x |")


if __name__ == "__main__":
    main()
