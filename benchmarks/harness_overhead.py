"""Share of wall time the harness itself costs, outside ``env.step`` and ``infer``.

    python benchmarks/harness_overhead.py --episodes 10

Runs the ``hold`` policy (the cheapest possible policy) in ``obs_mode="state"`` through the
real harness loop (``reactvla_bench.harness.run_episode``) and splits each episode's wall time
into env steps, inference calls and everything else (reset, queueing, bookkeeping).
Goal (the harness issue): under 2% outside env.step and infer.
"""

from __future__ import annotations

import argparse
import platform
from datetime import datetime, timezone

import gymnasium as gym

import reactvla_bench
from reactvla_bench.harness import Timing, run_episode
from reactvla_bench.registry import make_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="RoboIMI-Transfer-v0")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    env = gym.make(args.env, obs_mode="state")
    policy = make_policy("hold")
    run_episode(env, policy, args.env, 0, Timing())  # warm-up
    wall = step = infer = 0.0
    steps = 0
    for episode in range(args.episodes):
        outcome = run_episode(env, policy, args.env, episode, Timing())
        wall += outcome.wall_s
        step += outcome.env_step_s
        infer += sum(outcome.latencies_s)
        steps += outcome.steps
    env.close()
    other = wall - step - infer
    print(f"# harness overhead, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, reactvla-bench {reactvla_bench.__version__}")
    print(f"{args.env}, hold policy, obs_mode=state, {args.episodes} episodes, {steps} steps")
    print(f"wall {wall:.2f} s = env.step {step:.2f} s ({step / wall:.1%}) + infer "
          f"{infer:.2f} s ({infer / wall:.1%}) + harness {other:.3f} s ({other / wall:.2%})")
    print(f"harness overhead: {other / wall:.2%} of wall time (goal < 2%), "
          f"{1e6 * other / steps:.1f} us per control step")


if __name__ == "__main__":
    main()
