"""A scripted pick-and-place that reaches LIBERO's success through privileged state.

    python benchmarks/libero_scripted_check.py [--env LIBERO-Spatial-v0] [--task-ids 0,1]

LIBERO's demonstrations cannot be downloaded on machines without a model hub, so this
stands in for replaying one: it shows that our wrapper's actions, success signal and
termination work end to end. For tasks whose goal is ``(On A B)`` (every LIBERO-Spatial
task: a black bowl onto the plate) it reads the objects' positions from the simulator and
drives the end effector with delta commands through ``env.step``: above A, down, close,
lift, over B, down, open. The grasp takes the rim 4 cm from A's centre along y, across
which the fingers close. One line per (task, initial state).

Its policy form, for the harness (``--policy scripted`` on the LIBERO ids), is
``reactvla_bench/envs/libero_wrappers/experts.py``'s ``PickPlaceExpert``: the same phases,
but A and B re-read from the observation at every call (so it re-aims after the
``displace`` disturbance), a descent cut at 40 steps, and an arm model for chunks.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from stamp import stamp

import reactvla_bench  # noqa: F401 - registers the envs
from reactvla_bench.envs.libero_wrappers.protocols import SUITE_TASKS, SUITES

OPEN, CLOSE = -1.0, 1.0
POSITION_SCALE = 0.05  # m per unit action: robosuite OSC_POSE output_max for position
GRASP_OFFSET = np.array([0.0, 0.04, 0.01])  # from A's origin to the rim between the fingers


class PickAndPlace:
    def __init__(self, env: gym.Env):
        self.env = env
        self.sim_env = env.unwrapped._env.env  # LIBERO's problem (a robosuite env)
        goal = self.sim_env.parsed_problem["goal_state"]
        if len(goal) != 1 or goal[0][0] != "on":
            raise ValueError(f"not an (On A B) goal: {goal}")
        self.source, self.target = goal[0][1], goal[0][2]
        self.success = False
        self.steps = 0

    def position(self, name: str) -> np.ndarray:
        return self.sim_env._get_observations()[f"{name}_pos"].copy()

    def eef(self) -> np.ndarray:
        return self.sim_env._get_observations()["robot0_eef_pos"]

    def move(self, target: np.ndarray, gripper: float, limit: int = 60) -> None:
        for _ in range(limit):
            delta = target - self.eef()
            if np.linalg.norm(delta) < 0.005 or self.success:
                return
            action = np.zeros(7, np.float32)
            action[:3] = np.clip(delta / POSITION_SCALE, -1.0, 1.0)
            action[6] = gripper
            self.act(action)

    def hold(self, gripper: float, steps: int) -> None:
        for _ in range(steps):
            if self.success:
                return
            action = np.zeros(7, np.float32)
            action[6] = gripper
            self.act(action)

    def act(self, action: np.ndarray) -> None:
        _, _, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        self.success |= bool(info["is_success"])
        if truncated and not self.success:
            raise TimeoutError("step limit reached")

    def run(self) -> bool:
        source = self.position(self.source) + GRASP_OFFSET
        self.move(source + [0, 0, 0.12], OPEN)
        self.move(source, OPEN)
        self.hold(CLOSE, 15)
        self.move(source + [0, 0, 0.15], CLOSE)
        target = self.position(self.target) + GRASP_OFFSET
        self.move(target + [0, 0, 0.15], CLOSE)
        self.move(target + [0, 0, 0.06], CLOSE)
        self.hold(OPEN, 15)
        self.move(target + [0, 0, 0.15], OPEN)
        self.hold(OPEN, 20)
        return self.success


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="LIBERO-Spatial-v0")
    parser.add_argument("--task-ids", default=None, help="default: every task of the suite")
    parser.add_argument("--init-states", type=int, default=2, help="initial states per task")
    args = parser.parse_args()
    count = SUITE_TASKS[SUITES[args.env]]
    tasks = [int(t) for t in args.task_ids.split(",")] if args.task_ids else range(count)
    print(stamp(f"scripted pick-and-place on {args.env}"))
    print("| task | init state | success | steps | wall s | instruction |")
    print("|---:|---:|---|---:|---:|---|")
    successes = episodes = 0
    for task_id in tasks:
        env = gym.make(args.env, task_id=task_id, obs_mode="state")
        try:
            for state in range(args.init_states):
                began = time.perf_counter()
                env.reset(seed=1000 + state, options={"init_state_id": state})
                script = PickAndPlace(env)
                try:
                    ok = script.run()
                except TimeoutError:
                    ok = False
                episodes += 1
                successes += ok
                print(f"| {task_id} | {state} | {ok} | {script.steps} | "
                      f"{time.perf_counter() - began:.1f} | {env.unwrapped.instruction} |",
                      flush=True)
        finally:
            env.close()
    print(f"{successes}/{episodes} episodes reach LIBERO's success")
    return 0 if successes else 1


if __name__ == "__main__":
    raise SystemExit(main())
