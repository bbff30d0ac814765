"""RoboIMI as a suite of the harness (``reactvla_bench.suites``): its task ids, its episode
plan (seed ``seed + i``, default 0, under a 1000-step horizon; the dynamic tasks have their
own, shorter ones), its hold action (keep the current joint-position targets), its
leaderboard tables (mean cumulative reward per task, the layout of the ReactVLA paper's
Table II, one table per version; success rate on the dynamic tasks), the disturbances of
the dynamic tasks (``disturbances.py``) and its scripted experts.

Nothing here imports MuJoCo: the suite is loaded at ``import reactvla_bench``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from ...suites import DisturbanceKind, Layout, Suite
from .disturbances import KINDS

ENTRY_POINT = "reactvla_bench.envs.roboimi.env:RoboIMIEnv"
HORIZON = 1000  # 20 s at 50 Hz, our choice (the paper states no horizon); max_steps changes it

# id -> keyword arguments of RoboIMIEnv
ENVS = {
    "RoboIMI-PegSocket-v0": {"task": "peg_socket"},
    "RoboIMI-Transfer-v0": {"task": "transfer"},
    "RoboIMI-PegSocket-v1": {"task": "peg_socket", "version": 1},
    "RoboIMI-Transfer-v1": {"task": "transfer", "version": 1},
    # the dynamic tasks (issue 31): v1 rules, a seeded disturbance each
    "RoboIMI-PickJump-v1": {"task": "pick_jump", "version": 1},
    "RoboIMI-Catch-v1": {"task": "catch", "version": 1},
    "RoboIMI-TransferJump-v1": {"task": "transfer_jump", "version": 1},
    "RoboIMI-PegMoving-v1": {"task": "peg_moving", "version": 1},
}
# The dynamic tasks' horizons (control steps): about 1.6x the replanning expert's time to
# success at zero delay (docs/plans/reactivity.md, risk 3: a generous horizon lets a slow
# executor succeed late), so that the paired sweeps fit a CPU.
HORIZONS = {
    "RoboIMI-PickJump-v1": 250,
    "RoboIMI-Catch-v1": 250,
    "RoboIMI-TransferJump-v1": 400,
    "RoboIMI-PegMoving-v1": 350,
}
DYNAMIC = tuple(HORIZONS)  # the dynamic ids, in the order of their table
# Reaction (``reaction_steps``): the commanded tool-centre point has turned to a jump once
# it has covered this fraction of the jump along its direction (docs/plans/reactivity.md,
# step F), to a roll once it has moved this far along it (half the jaws' slack); our choices.
REACTION_FRACTION = 0.2
REACTION_ROLL = 0.01  # metres


class RoboIMISuite(Suite):
    name = "roboimi"
    order = 0
    schema = True

    def env_ids(self) -> list[str]:
        return list(ENVS)

    def register(self) -> None:
        for env_id, kwargs in ENVS.items():
            if env_id not in gym.registry:
                gym.register(id=env_id, entry_point=ENTRY_POINT, kwargs=kwargs,
                             max_episode_steps=HORIZONS.get(env_id, HORIZON))

    def describe(self, env_id: str) -> str:
        """The default line; a dynamic task's adds its disturbances with their ranges."""
        line = super().describe(env_id)
        kinds = self.disturbances(env_id)
        if kinds:
            line += "; disturbance " + " | ".join(kind.describe() for kind in kinds.values())
        return line

    def disturbances(self, env_id: str) -> dict[str, DisturbanceKind]:
        """The dynamic tasks' disturbances (``disturbances.KINDS``), by their task."""
        if env_id not in ENVS:
            return super().disturbances(env_id)
        return KINDS.get(ENVS[env_id]["task"], {})

    def hold_action(self, env: gym.Env, last_action: np.ndarray | None) -> np.ndarray:
        """The joint-position targets the actuators hold now: the arms stay where they were
        commanded to be."""
        return env.unwrapped.hold_action()

    def reacts_to(self, disturbance: dict) -> bool:
        """A ``jump`` or a ``roll``: one event, one direction to turn to (a ``track`` moves
        from the start)."""
        return disturbance.get("kind") in ("jump", "roll")

    def reaction_steps(self, env: gym.Env, disturbance: dict, commands: Any,
                       step: int) -> int | None:
        """Control steps from the disturbance (applied before step ``step``) until the right
        arm's commands turn to it: the first t >= step at which the commanded tool-centre
        point (forward kinematics of the joint commands) has moved, since the command of
        ``step``, by at least ``REACTION_FRACTION`` of the jump along the jump's horizontal
        direction (``jump``), or ``REACTION_ROLL`` m along the roll (``roll``); None if it
        never does, or for a ``track`` (which moves from the start: no one event)."""
        kind = disturbance.get("kind")
        if kind == "jump":
            dx, dy = float(disturbance["dx"]), float(disturbance["dy"])
            length = math.hypot(dx, dy)
            threshold = REACTION_FRACTION * length
        elif kind == "roll":
            dx, dy = 0.0, float(np.sign(disturbance["vy"]))
            length, threshold = abs(dy), REACTION_ROLL
        else:
            return None
        if not 0 <= step < len(commands) or length == 0.0:
            return None
        arm = np.asarray(commands[step:])[:, 8:15]  # the right arm's joints (a view of an array)
        tool = env.unwrapped.tool_positions("right", arm)
        # the tool's displacement since step ``step`` along the unit direction: a threshold
        # on its position along it, offset by where it was at ``step``
        along = tool[:, :2] @ np.array([dx / length, dy / length])
        hit = np.flatnonzero(along >= along[0] + threshold)
        return int(hit[0]) if hit.size else None

    def layouts(self) -> list[Layout]:
        """A table per version: v0 and v1 scores are not comparable with each other. Nor
        are they with the paper's Table II, whose horizon, control rate and reward reading
        the paper does not state: compare rankings and ratios, not absolute rewards."""
        caveat = (f"Control at 50 Hz, episodes of {HORIZON} steps unless the runs set "
                  "--max-steps; absolute rewards are not comparable with the ReactVLA "
                  "paper's Table II (its horizon and rate are not stated), only rankings "
                  "and ratios are.")
        return [
            Layout(name="roboimi", title="RoboIMI v0",
                   caption="Mean cumulative reward on the RoboIMI v0 tasks and policy "
                           "inference latency. " + caveat,
                   columns=(("Peg-in-Socket Reward", ("RoboIMI-PegSocket-v0",)),
                            ("Object Transfer Reward", ("RoboIMI-Transfer-v0",))),
                   metric="reward", digits=2),
            Layout(name="roboimi-v1", title="RoboIMI v1",
                   caption="Mean cumulative reward on the RoboIMI v1 tasks and policy "
                           "inference latency. " + caveat,
                   columns=(("Peg-in-Socket Reward", ("RoboIMI-PegSocket-v1",)),
                            ("Object Transfer Reward", ("RoboIMI-Transfer-v1",))),
                   metric="reward", digits=2, normalised=True),
            Layout(name="roboimi-dynamic", title="RoboIMI dynamic",
                   caption="Success rate (%) on the dynamic RoboIMI tasks, each with a seeded "
                           "disturbance that pairs across executors and latencies (Pick-Jump "
                           "and Transfer-Jump: the box jumps 4-7 cm before the grasp; Catch: "
                           "the cylinder rolls at 0.05-0.12 m/s; Peg-Moving: the socket moves "
                           "on seeded sinusoids of 1.5-3 cm), at their own horizons "
                           f"({', '.join(str(HORIZONS[i]) for i in DYNAMIC)} steps), and "
                           "policy inference latency.",
                   columns=(("Pick-Jump Success", ("RoboIMI-PickJump-v1",)),
                            ("Catch Success", ("RoboIMI-Catch-v1",)),
                            ("Transfer-Jump Success", ("RoboIMI-TransferJump-v1",)),
                            ("Peg-Moving Success", ("RoboIMI-PegMoving-v1",))),
                   metric="success", digits=1),
        ]

    def max_step_reward(self, env_id: str) -> float | None:
        if env_id not in ENVS:
            return super().max_step_reward(env_id)
        from .env import TASKS  # MuJoCo is loaded by now: the env is being played

        return TASKS[ENVS[env_id]["task"]].max_reward

    def command_joints(self, env_id: str) -> tuple[int, ...] | None:
        """The 14 arm joints of the action layout (RoboIMIEnv): the grippers' open/close
        steps are no jerk."""
        if env_id not in ENVS:
            return super().command_joints(env_id)
        return tuple(range(0, 7)) + tuple(range(8, 15))

    def expert(self, env_id: str) -> Any:
        if env_id not in ENVS:
            return super().expert(env_id)
        from .experts import make_expert

        return make_expert(ENVS[env_id]["task"], ENVS[env_id].get("version", 0))
