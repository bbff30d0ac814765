"""When a policy closes its grippers in closed loop, against when the expert closes them.

    python benchmarks/gripper_timing.py --data demos/v1/PegSocket-heldout.hdf5 \\
        --model diffusion=ck/v1/PegSocket/diffusion-state-s0/snapshots/step_008000 \\
        --model reactvla=ck/v1/PegSocket/reactvla-state-s0/snapshots/step_005000 \\
        --env-kwargs obs_mode=state [--mask-gripper-until 80]

For each held-out demo the env is reset to the demo's seed (the same placement) and the
policy acts on its own for ``--steps`` steps (``observe`` every step, a chunk wherever the
last one ran out, as ``offline_action_error.py`` drives it, but on the states its own actions
reach). Reported per model: the step at which each gripper's reading (``--gripper-dims``)
first falls below ``--closed-below``, in the demo and in closed loop, and the reward earned.

``--mask-gripper-until N`` hands the policy the demo's first gripper readings (open) in place
of the real ones for the first N steps; the physics is untouched. If a policy's early closing
goes away under the mask, its closing was fed by its own gripper readings: a partial close
read back as "the grasp has begun". The ``offline_action_error.py`` error, taken along the
expert's states, cannot show such a loop.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from offline_action_error import begin_episode, parse_model, read_demos  # a sibling

import reactvla_bench  # noqa: F401
from reactvla_bench.build import with_policy_needs
from reactvla_bench.cli import parse_key_values
from reactvla_bench.policies.base import traits_of
from reactvla_bench.registry import make_policy


def first_below(readings: np.ndarray, threshold: float) -> int | None:
    below = np.nonzero(readings < threshold)[0]
    return int(below[0]) if len(below) else None


def env_kwargs_of(policy, user: dict) -> dict:
    """gym.make arguments as the harness builds them: the user's, completed with the
    policy's needs (an image policy's frame size and obs_mode), so that an image policy sees
    the frames it was trained on."""
    return with_policy_needs(user, traits_of(policy))


def rollout(policy, env, demo: dict, env_id: str, instruction: str, steps: int,
            dims: list[int], mask_until: int) -> tuple[np.ndarray, float]:
    """(gripper readings of every step, (steps + 1, len(dims)), reward) of one closed loop."""
    obs, _ = env.reset(seed=demo["seed"])
    open_readings = np.asarray(demo["obs"]["state"][0], np.float32)[dims]

    def seen(observation: dict, t: int) -> dict:
        if t >= mask_until:
            return observation
        state = np.array(observation["state"], np.float32)
        state[dims] = open_readings
        return {**observation, "state": state}

    observe = begin_episode(policy, env_id, instruction, demo["seed"])
    if observe is not None:
        observe(seen(obs, 0))
    readings = [np.asarray(obs["state"], np.float32)[dims]]
    total, t = 0.0, 0
    while t < steps:
        chunk = np.asarray(policy.infer(seen(obs, t)), np.float32).reshape(
            -1, env.action_space.shape[0])
        for action in chunk[: steps - t]:
            obs, reward, terminated, truncated, _ = env.step(action)
            t += 1
            total += float(reward)
            readings.append(np.asarray(obs["state"], np.float32)[dims])
            if terminated or truncated:
                return np.array(readings), total
            if observe is not None:
                observe(seen(obs, t))
    return np.array(readings), total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="held-out demos (HDF5)")
    parser.add_argument("--model", action="append", required=True,
                        help="POLICY=DIR[:key=value,...] (policy kwargs), repeatable")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--demos", type=int, default=10, help="the first N demos of --data")
    # RoboIMI's layout (envs/roboimi/env.py): per arm 7 joints, then its gripper opening
    parser.add_argument("--gripper-dims", type=int, nargs="+", default=[7, 15])
    parser.add_argument("--closed-below", type=float, default=0.5)
    parser.add_argument("--mask-gripper-until", type=int, default=0, metavar="N")
    args = parser.parse_args()
    env_id, instruction, demos = read_demos(args.data)
    demos = demos[: args.demos]
    user_env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    dims = args.gripper_dims
    print(f"# {len(demos)} held-out demos of {env_id}, {args.steps} steps in closed loop; a "
          f"gripper is closed below {args.closed_below}; readings masked as open for the "
          f"first {args.mask_gripper_until} steps")
    header = " | ".join(f"gripper {d}: demo / closed loop (median step)" for d in dims)
    print(f"| model | {header} | reward [min, max] |")
    print("|---|" + "---|" * len(dims) + "---|")
    expert = {d: [first_below(np.asarray(demo["obs"]["state"])[:, d], args.closed_below)
                  for demo in demos] for d in dims}
    for text in args.model:
        name, folder, kwargs = parse_model(text)
        policy = make_policy(name, checkpoint=folder, **kwargs)
        env = gym.make(env_id, **env_kwargs_of(policy, user_env_kwargs))
        closed = {d: [] for d in dims}
        rewards = []
        for demo in demos:
            readings, reward = rollout(policy, env, demo, env_id, instruction, args.steps, dims,
                                       args.mask_gripper_until)
            rewards.append(reward)
            for k, d in enumerate(dims):
                closed[d].append(first_below(readings[:, k], args.closed_below))
        env.close()
        cells = " | ".join(f"{median(expert[d])} / {median(closed[d])}" for d in dims)
        label = f"{name} ({folder}{'; ' + str(kwargs) if kwargs else ''})"
        print(f"| {label} | {cells} | "
              f"{np.mean(rewards):.1f} [{min(rewards):.0f}, {max(rewards):.0f}] |")
    return 0


def median(steps: list[int | None]) -> str:
    """The median first-closing step over demos; "never" where half or more never closed."""
    closed = [s for s in steps if s is not None]
    if 2 * len(closed) <= len(steps):
        return f"never ({len(closed)} of {len(steps)} closed)"
    return str(int(np.median([s if s is not None else np.inf for s in steps])))


if __name__ == "__main__":
    raise SystemExit(main())
