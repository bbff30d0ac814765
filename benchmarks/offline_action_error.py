"""Open-loop action error of trained checkpoints on held-out demonstrations.

    python benchmarks/offline_action_error.py --data demos/heldout/Transfer.hdf5 \\
        --train-data demos/Transfer.hdf5 \\
        --model reactvla=ck/Transfer/reactvla-small --model act=ck/Transfer/act-small \\
        --model "diffusion=ck/Transfer/diffusion-small" \\
        --model "diffusion=ck/Transfer/diffusion-small:sampler=ddim,inference_steps=10"

Each policy is driven along the expert's states and frames (``observe`` every step, as the
harness calls it) and asked for a chunk wherever the harness would ask; every action it
would execute is compared with the expert's action at the same step. Errors are in the
action's own units, averaged over the joint dimensions (radians for RoboIMI's joint targets)
and over the gripper dimensions (RoboIMI's openings in [0, 1]; ``--gripper-dims``, default
7 and 15, the layout of ``envs/roboimi/env.py``: per arm 7 joints, then the gripper).

Three trivial baselines come first, the bars a model must clear:

- ``hold``: every action of a chunk of ``--hold-chunk`` steps is the state at its start
  (the joints stay where they are; RoboIMI's state has the action's layout);
- ``placement-blind average``: at step t the mean over the training demos (``--train-data``)
  of their action at step t: the expert's average motion, blind to where the objects lie;
- ``mean action``: always the held-out file's mean action.

The joint error is also reported over the reach-and-grasp steps alone (from the start to the
end of the expert's first ``grasp`` phase, ``envs/roboimi/experts.py``), where the objects'
placement decides the motion. This separates a model that predicts the expert's actions
poorly (high error here) from one that predicts them well but drifts once its own actions
move the robot off the expert's states (low error here, low success in closed loop).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import h5py
import numpy as np
import torch

import reactvla_bench  # noqa: F401
from reactvla_bench.cli import parse_key_values
from reactvla_bench.envs.roboimi.env import CONTROL_HZ
from reactvla_bench.envs.roboimi.experts import EXPERTS
from reactvla_bench.policies.base import TaskSpec, traits_of
from reactvla_bench.registry import make_policy


def read_demos(path: str) -> tuple[str, str, list[dict]]:
    with h5py.File(path, "r") as file:
        data = file["data"]
        names = sorted((n for n in data if n.startswith("demo_")),
                       key=lambda n: int(n.split("_")[1]))
        demos = []
        for name in names:
            group = data[name]
            demos.append({
                "seed": int(group.attrs.get("seed", -1)),
                "actions": group["actions"][()].astype(np.float32),
                "obs": {key: group["obs"][key][()] for key in group["obs"]},
            })
        return str(data.attrs.get("env_id", "")), str(data.attrs.get("instruction", "")), demos


def observation(demo: dict, t: int) -> dict:
    obs = demo["obs"]
    cameras = [k for k in obs if obs[k].ndim == 4]
    out = {"state": obs["state"][t], "images": {c: obs[c][t] for c in cameras}}
    if "env_state" in obs:
        out["env_state"] = obs["env_state"][t]
    return out


def begin_episode(policy, env_id: str, instruction: str, seed: int):
    """Reset ``policy`` for the episode of ``seed``; its ``observe`` where the harness would
    call it every step (``traits_of``), else None."""
    policy.reset(TaskSpec(env_id=env_id, instruction=instruction, observation_space=None,
                          action_space=None, control_hz=0.0, seed=seed))
    return traits_of(policy).observe


def chunk_errors(policy, demo: dict, env_id: str,
                 instruction: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(absolute errors of every executed action, of each chunk's first action), each
    (A,) arrays in the action's units."""
    actions = demo["actions"]
    length = len(actions)
    observe = begin_episode(policy, env_id, instruction, demo["seed"])
    if observe is not None:
        observe(observation(demo, 0))
    every, first = [], []
    t = 0
    while t < length:
        chunk = np.asarray(policy.infer(observation(demo, t)), np.float32).reshape(
            -1, actions.shape[1])
        n = min(len(chunk), length - t)
        error = np.abs(chunk[:n] - actions[t: t + n])
        every.extend(error)
        first.append(error[0])
        for k in range(1, n + 1):
            if observe is not None and t + k < length:
                observe(observation(demo, t + k))
        t += n
    return every, first


def parse_model(text: str) -> tuple[str, str, dict]:
    name, sep, rest = text.partition("=")
    if not sep:
        raise SystemExit(f"--model expects POLICY=DIR[:key=value,...], got {text!r}")
    folder, _, kwargs = rest.partition(":")
    return name, folder, parse_key_values(kwargs.split(",") if kwargs else [], "--model")


def grasp_steps(env_id: str) -> int | None:
    """Steps from the start to the end of the expert's first grasp phase (None: not RoboIMI)."""
    task = gym.spec(env_id).kwargs.get("task")
    if task not in EXPERTS:
        return None
    seconds = 0.0
    for phase in EXPERTS[task].phases:
        seconds += phase.duration
        if phase.name == "grasp":
            return round(seconds * CONTROL_HZ)
    return None


def hold_predictions(demo: dict, chunk: int) -> np.ndarray:
    """Each step's action under ``hold``: the state at the start of its chunk."""
    states = demo["obs"]["state"].astype(np.float32)
    starts = (np.arange(len(demo["actions"])) // chunk) * chunk
    return states[starts]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="held-out demonstrations (HDF5)")
    parser.add_argument("--train-data", default=None,
                        help="the training demonstrations, for the placement-blind average")
    parser.add_argument("--model", action="append", default=[],
                        help="POLICY=CHECKPOINT_DIR[:key=value,...], repeatable")
    parser.add_argument("--demos", type=int, default=None, help="use only the first N demos")
    parser.add_argument("--hold-chunk", type=int, default=8,
                        help="the chunk the hold baseline holds for (default 8)")
    parser.add_argument("--gripper-dims", default="7,15",
                        help="comma-separated action indices reported as grippers")
    args = parser.parse_args()
    torch.manual_seed(0)
    env_id, instruction, demos = read_demos(args.data)
    demos = demos[: args.demos] if args.demos else demos
    every_action = np.concatenate([d["actions"] for d in demos])
    grippers = [int(i) for i in args.gripper_dims.split(",") if i.strip()]
    joints = [i for i in range(every_action.shape[1]) if i not in grippers]
    reach = grasp_steps(env_id)
    in_reach = np.concatenate([np.arange(len(d["actions"])) < (reach or 0) for d in demos])

    def cells(errors: np.ndarray, grasp: np.ndarray | None = None) -> str:
        """(N, A) -> "joint | reach-and-grasp joint | gripper" """
        part = f"{errors[grasp][:, joints].mean():.4f}" if grasp is not None and grasp.any() \
            else "-"
        return f"{errors[:, joints].mean():.4f} | {part} | {errors[:, grippers].mean():.3f}"

    print(f"# {len(demos)} held-out demos of {env_id} ({len(every_action)} steps; reach and "
          f"grasp: the first {reach} steps of each), torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print("| model | executed: joint rad | executed, reach and grasp: joint rad | executed: "
          "gripper | first action: joint rad | first action: gripper | chunks | s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    hold = np.concatenate([hold_predictions(d, args.hold_chunk) for d in demos])
    print(f"| hold (chunks of {args.hold_chunk}) | {cells(np.abs(hold - every_action), in_reach)}"
          " | - | - | - | - |")
    if args.train_data:
        _, _, train = read_demos(args.train_data)
        length = min(len(d["actions"]) for d in train)
        average = np.mean([d["actions"][:length] for d in train], axis=0)
        blind = np.concatenate([average[np.minimum(np.arange(len(d["actions"])), length - 1)]
                                for d in demos])
        print(f"| placement-blind average ({len(train)} training demos) | "
              f"{cells(np.abs(blind - every_action), in_reach)} | - | - | - | - |")
    mean_errors = np.abs(every_action - every_action.mean(0))
    print(f"| mean action | {cells(mean_errors, in_reach)} | - | - | - | - |")
    for text in args.model:
        name, folder, kwargs = parse_model(text)
        policy = make_policy(name, checkpoint=folder, **kwargs)
        began = time.perf_counter()
        every, first = [], []
        for demo in demos:
            e, f = chunk_errors(policy, demo, env_id, instruction)
            every += e
            first += f
        options = "".join(f"; {k}={v}" for k, v in kwargs.items())
        label = f"{name} ({folder}{options})"
        first_cells = cells(np.array(first)).split(" | ")
        print(f"| {label} | {cells(np.array(every), in_reach)} | {first_cells[0]} | "
              f"{first_cells[2]} | {len(first)} | {time.perf_counter() - began:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
