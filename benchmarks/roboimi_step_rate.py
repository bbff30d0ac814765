"""Control steps per second of RoboIMI, side by side with gym-aloha's AlohaInsertion-v0.

    python benchmarks/roboimi_step_rate.py --aloha-python /path/to/aloha-venv/bin/python

Measures, in one run on one machine, with uniformly random actions:

* RoboIMI in ``obs_mode="state"`` (no rendering at all);
* RoboIMI with three 256x256 cameras, ``render_quality="fast"`` (no shadows) and "high";
* gym-aloha's ``AlohaInsertion-v0`` (``obs_type="pixels_agent_pos"``), which renders its
  cameras at 480x640 every step. gym-aloha pins MuJoCo below 3.9, so it lives in its own
  virtual environment and is timed in a subprocess of that interpreter.

Each measurement runs warm-up steps first (GL contexts, caches), then the timed phase.
Goals (the RoboIMI issue): >= 1500 steps/s in state mode and >= 10x gym-aloha with cameras.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import datetime, timezone

os.environ.setdefault("MUJOCO_GL", "egl")

def step_rate(env, steps: int, warmup: int) -> float:
    """Steps per second of ``env`` under uniformly random actions, after ``warmup`` steps."""
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(warmup):
        env.step(env.action_space.sample())
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def roboimi_rate(env_id: str, steps: int, warmup: int, **kwargs) -> float:
    import gymnasium as gym

    import reactvla_bench  # noqa: F401

    return step_rate(gym.make(env_id, max_episode_steps=10**9, **kwargs), steps, warmup)


def aloha_child(steps: int, warmup: int) -> None:
    """Runs in gym-aloha's own interpreter (this file imports nothing of ours at the top)."""
    import gym_aloha  # noqa: F401  (registers gym_aloha/*)
    import gymnasium as gym
    import mujoco

    env = gym.make("gym_aloha/AlohaInsertion-v0", obs_type="pixels_agent_pos")
    rate = step_rate(env, steps, warmup)
    print(json.dumps({"steps_per_s": rate, "mujoco": mujoco.__version__}))


def aloha_rate(python: str, steps: int, warmup: int) -> dict:
    out = subprocess.run([python, __file__, "--aloha-child", str(steps), str(warmup)],
                         capture_output=True, text=True, check=True,
                         env={**os.environ, "MUJOCO_GL": "egl"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--aloha-child":
        aloha_child(int(sys.argv[2]), int(sys.argv[3]))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="RoboIMI-PegSocket-v0")
    parser.add_argument("--aloha-python", help="python of a venv with gym-aloha installed")
    parser.add_argument("--state-steps", type=int, default=5000)
    parser.add_argument("--pixel-steps", type=int, default=300)
    parser.add_argument("--high-steps", type=int, default=20)
    parser.add_argument("--aloha-steps", type=int, default=40)
    args = parser.parse_args()

    import mujoco

    print(f"# step rate, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.node()}, "
          f"{os.cpu_count()} CPUs, MUJOCO_GL={os.environ['MUJOCO_GL']}, "
          f"python {platform.python_version()}")
    rows = []
    state = roboimi_rate(args.env, args.state_steps, 100, obs_mode="state")
    rows.append((f"{args.env} state", state, f"mujoco {mujoco.__version__}"))
    fast = roboimi_rate(args.env, args.pixel_steps, 10, obs_mode="pixels", image_size=256)
    rows.append((f"{args.env} 3 cams 256x256 fast", fast, "no shadows"))
    high = roboimi_rate(args.env, args.high_steps, 3, obs_mode="pixels", image_size=256,
                        render_quality="high")
    rows.append((f"{args.env} 3 cams 256x256 high", high, "shadow-casting key light"))
    aloha = None
    if args.aloha_python:
        result = aloha_rate(args.aloha_python, args.aloha_steps, 3)
        aloha = result["steps_per_s"]
        rows.append(("gym_aloha/AlohaInsertion-v0 pixels", aloha,
                     f"mujoco {result['mujoco']}, separate venv"))
    print("| configuration | steps/s | ms/step | note |")
    print("|---|---|---|---|")
    for name, rate, note in rows:
        print(f"| {name} | {rate:.1f} | {1000 / rate:.2f} | {note} |")
    print(f"\nshadows cost: {fast / high:.1f}x (fast vs high quality)")
    if aloha:
        print(f"RoboIMI 3 cams (fast) vs gym-aloha: {fast / aloha:.1f}x  (goal >= 10x)")
        print(f"RoboIMI 3 cams (high) vs gym-aloha: {high / aloha:.1f}x")
    print(f"RoboIMI state mode: {state:.0f} steps/s  (goal >= 1500)")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
