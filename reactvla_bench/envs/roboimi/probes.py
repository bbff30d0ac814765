"""Partial behaviours and reward exploits of the RoboIMI tasks, played in real physics.

Each probe is a way of playing an episode that does part of a task, or none of it but
games a reward term: the scripted expert cut after one of its phases (then holding its
last command), or a scene set up once after reset (a peg laid on the socket, a box on an
upturned hand) and then left to the simulator with the arms holding still. ``play``
returns the cumulative reward, so the score of each probe on ``-v0`` and ``-v1`` can be
put side by side (``benchmarks/roboimi_exploits.py``) and tested (``tests/
test_roboimi_exploits.py``): v1 must give the exploits nothing and rise with progress.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from .env import CONTROL_HZ, RoboIMIEnv
from .experts import ARM_SIDES, EXPERTS, down_rotation, make_expert
from .kinematics import ArmKinematics

FINGERTIP_BELOW_TCP = 0.025  # dual_arm.xml: fingers reach 2.5 cm past the tool centre point
PALM_ABOVE_TCP = 0.035  # dual_arm.xml: the palm's face is 3.5 cm behind the tool centre point


@dataclass(frozen=True)
class Probe:
    """A way of playing: ``cut`` ends the expert after that phase (None: the whole script;
    "" : no expert at all), ``setup`` arranges the scene after reset."""

    name: str
    cut: str | None
    setup: Callable[[RoboIMIEnv], None] | None = None
    exploit: bool = False  # games a term rather than doing part of the task


def _free_joint(env: RoboIMIEnv, body: str) -> tuple[int, int]:
    joint = env.model.body(body).jntadr[0]
    return env.model.jnt_qposadr[joint], env.model.jnt_dofadr[joint]


def _place(env: RoboIMIEnv, body: str, position: np.ndarray) -> None:
    """Put ``body`` at ``position``, level and at rest."""
    qpos, dof = _free_joint(env, body)
    env.data.qpos[qpos:qpos + 3] = position
    env.data.qpos[qpos + 3:qpos + 7] = (1.0, 0.0, 0.0, 0.0)
    env.data.qvel[dof:dof + 6] = 0.0


def _pose_arm(env: RoboIMIEnv, arm: str, tcp: np.ndarray, rotation: np.ndarray,
              gripper: float) -> None:
    """Move ``arm`` to the joint angles that put its tool centre point at ``tcp`` with
    ``rotation``, and make those the commands it holds."""
    kinematics = ArmKinematics(env.model, arm)
    home = env.model.key("home").qpos[kinematics.qpos_adr]
    joints = kinematics.solve(home, tcp, rotation, posture=home, iterations=200)
    env.data.qpos[kinematics.qpos_adr] = joints
    env.data.qvel[kinematics.dof_adr] = 0.0
    offset = 0 if arm == "left" else 8
    env.data.ctrl[offset:offset + 7] = joints
    env.data.ctrl[offset + 7] = gripper


def peg_on_socket(env: RoboIMIEnv) -> None:
    """The peg laid across the top of the socket: raised, off the table, held by nothing."""
    socket = env.task.object_pose(env.data, "blue_socket")[:3].copy()
    _place(env, "red_peg", socket + np.array([0.0, 0.0, 0.025 + 0.011 + 0.001]))


def hand_on_socket(env: RoboIMIEnv) -> None:
    """The left hand, closed, resting its fingertips on the socket's top: a push, no grasp."""
    socket = env.task.object_pose(env.data, "blue_socket")[:3]
    tip_on_top = socket + np.array([0.0, 0.0, 0.025 + FINGERTIP_BELOW_TCP - 0.002])
    _pose_arm(env, "left", tip_on_top, down_rotation("left"), gripper=0.0)


def box_on_palm(env: RoboIMIEnv) -> None:
    """The left hand turned palm up in the air, open, with the box lying on its palm between
    the fingers: off the table, touching the hand, grasped by nothing."""
    forward = ARM_SIDES["left"]
    up = np.column_stack([[-forward, 0.0, 0.0], [0.0, -forward, 0.0], [0.0, 0.0, 1.0]])
    tcp = np.array([-0.25, 0.0, 0.20])
    _pose_arm(env, "left", tcp, up, gripper=1.0)
    mujoco.mj_forward(env.model, env.data)
    palm = env.data.site_xpos[env.model.site("left/tcp").id] - np.array(
        [0.0, 0.0, PALM_ABOVE_TCP])
    _place(env, "red_box", palm + np.array([0.0, 0.0, 0.0175 + 0.001]))


PROBES: dict[str, tuple[Probe, ...]] = {
    "peg_socket": (
        Probe("hold still", ""),
        Probe("grasp both and freeze", "grasp"),
        Probe("lift both, never insert", "align"),
        Probe("the expert", None),
        Probe("peg resting on the socket", "", peg_on_socket, exploit=True),
        Probe("closed hand pushing the socket", "", hand_on_socket, exploit=True),
    ),
    "transfer": (
        Probe("hold still", ""),
        Probe("grasp and freeze", "grasp"),
        Probe("lift, never hand over", "lift"),
        Probe("the expert", None),
        Probe("box on the left palm", "", box_on_palm, exploit=True),
    ),
}


def cut_step(task: str, phase: str) -> int:
    """The control step at which the expert of ``task`` has finished ``phase``."""
    seconds = 0.0
    for candidate in EXPERTS[task].phases:
        seconds += candidate.duration
        if candidate.name == phase:
            return round(seconds * CONTROL_HZ)
    raise ValueError(f"the {task} expert has no phase {phase!r}")


def play(task: str, probe: Probe, version: int, seed: int, steps: int = 1000) -> float:
    """The cumulative reward of ``probe`` on RoboIMI ``task`` of ``version`` over ``steps``
    control steps from ``reset(seed=seed)``."""
    env = RoboIMIEnv(task=task, obs_mode="state", version=version)
    try:
        obs, _ = env.reset(seed=seed)
        if probe.setup is not None:
            probe.setup(env)
            mujoco.mj_forward(env.model, env.data)
            obs = env._observation()
        expert = make_expert(task, version) if probe.cut != "" else None
        stop = steps if probe.cut is None else cut_step(task, probe.cut) if probe.cut else 0
        total = 0.0
        for step in range(steps):
            action = expert.act(obs) if expert is not None and step < stop \
                else env.hold_action()
            obs, reward, terminated, _, _ = env.step(action)
            total += reward
            if terminated:
                break
        return total
    finally:
        env.close()
