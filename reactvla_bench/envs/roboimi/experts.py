"""Scripted experts for the RoboIMI tasks.

An expert is a sequence of timed phases. At the start of each phase it reads the privileged
object poses (``env_state``) and the measured joints, sets each arm's target tool-centre-point
(TCP) position, and then follows a minimum-jerk path to it, solving inverse kinematics every
control step (``kinematics.ArmKinematics``) to command the joint-space environment. Targets
are computed from where the objects really are at that moment, so a grasp that slipped a
few millimetres is corrected before the next motion: the expert is closed-loop at phase
boundaries, as a careful teleoperator would be.

Both grippers point straight down throughout, the fingers closing across the objects' long
axis. In v0 every object lies along x, so no wrist rotation is needed; in v1 objects lie at
a random yaw, so an expert made with ``turns=True`` turns each hand to its object's yaw
before a grasp, turns it back to the x axis as it carries the object, and lines the peg up
with the socket's measured axis. With ``turns=False`` the arithmetic is that of v0 exactly.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from .env import CONTROL_HZ, TASKS
from .kinematics import ArmKinematics

ARM_SIDES = {"left": +1.0, "right": -1.0}  # direction from each base towards the centre, in x
APPROACH_HEIGHT = 0.10  # metres above the grasp point to start the descent from
MIN_GRASP_HEIGHT = 0.028  # lowest TCP height: the fingertips stay 3 mm above the table
GRASP_BELOW_TOP = 0.012  # the TCP sits this far below an object's top face when grasping
OPEN, CLOSED = 1.0, 0.0

Targets = dict[str, np.ndarray]  # arm -> TCP position (3,)


def down_rotation(arm: str) -> np.ndarray:
    """TCP orientation pointing down, fingers closing along y, wrist camera towards the base."""
    forward = ARM_SIDES[arm]
    return np.column_stack([[-forward, 0.0, 0.0], [0.0, forward, 0.0], [0.0, 0.0, -1.0]])


def rz(yaw: float) -> np.ndarray:
    """Rotation by ``yaw`` about the vertical axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(quat: np.ndarray) -> float:
    """The yaw of a (w, x, y, z) quaternion, in (-pi, pi]."""
    w, x, y, z = quat
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def grasp_yaw(yaw: float) -> float:
    """The hand yaw that grasps an object lying at ``yaw``: the parallel jaw is symmetric
    under a half turn, so the nearest of yaw and yaw +- pi to zero."""
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


def min_jerk(fraction: float) -> float:
    """Minimum-jerk time scaling s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (Flash & Hogan, 1985)."""
    tau = min(max(fraction, 0.0), 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def grasp_height(object_z: float, half_height: float) -> float:
    """TCP height that grasps an object whose centre is at ``object_z``."""
    return max(object_z + half_height - GRASP_BELOW_TOP, MIN_GRASP_HEIGHT)


@dataclass
class Scene:
    """What a phase may look at when it sets its targets."""

    objects: dict[str, np.ndarray]  # name -> pose (7,): position, quaternion (w, x, y, z)
    tcp: Targets  # measured TCP positions
    command: Targets  # TCP positions the expert commanded last
    hand_yaw: dict[str, float]  # the yaw each hand was commanded to last
    turns: bool  # the objects lie at a yaw (v1): hands turn to them

    def position(self, name: str) -> np.ndarray:
        return self.objects[name][:3]

    def yaw(self, name: str) -> float:
        """The object's grasp yaw (0 where hands do not turn)."""
        return grasp_yaw(yaw_of(self.objects[name][3:])) if self.turns else 0.0

    def along(self, name: str, distance: float) -> np.ndarray:
        """The point ``distance`` from the object's centre along its long axis."""
        if not self.turns:
            return self.position(name) + np.array([distance, 0.0, 0.0])
        return self.position(name) + distance * rz(self.yaw(name))[:, 0]


@dataclass(frozen=True)
class Phase:
    """A timed segment: each arm moves to a target (None: hold) and sets its gripper, and,
    where ``yaws`` names it, turns its hand to a yaw."""

    name: str
    duration: float  # seconds
    targets: Callable[[Scene], Targets]
    grippers: dict[str, float]
    yaws: Callable[[Scene], dict[str, float]] | None = None


def carry(scene: Scene, arm: str, obj: str, goal: np.ndarray, yaw: float | None = None
          ) -> np.ndarray:
    """TCP target that moves held object ``obj`` so its centre reaches ``goal`` while the
    hand turns to ``yaw`` (None: keeps its yaw); the object turns about the TCP with it."""
    target = scene.tcp[arm] + (goal - scene.position(obj))
    if yaw is None or not scene.turns:
        return target
    offset = scene.position(obj) - scene.tcp[arm]
    return target + (offset - rz(yaw - scene.hand_yaw[arm]) @ offset)


class ScriptedExpert:
    """Base of the RoboIMI experts; follows the policy protocol (``reset``, ``infer``)."""

    task_name: str
    phases: tuple[Phase, ...]
    required_obs = ("state", "env_state")

    def __init__(self, turns: bool = False):
        self.turns = turns  # v1: the objects lie at a yaw
        task_cls = TASKS[self.task_name]
        self.model = mujoco.MjModel.from_xml_path(str(task_cls.xml_path()))
        self.objects = task_cls.objects
        self.kinematics = {arm: ArmKinematics(self.model, arm) for arm in ARM_SIDES}
        key = self.model.key("home")
        self._home_joints = {
            arm: key.qpos[self.kinematics[arm].qpos_adr].copy() for arm in ARM_SIDES
        }
        self.reset()

    def reset(self, task: object = None) -> None:
        self._step = 0
        self._phase = -1
        self._joints = {arm: q.copy() for arm, q in self._home_joints.items()}
        self._start: Targets = {}
        self._goal: Targets = {}
        self._command: Targets = {}
        self._gripper = {arm: OPEN for arm in ARM_SIDES}
        self._gripper_start = dict(self._gripper)
        self._yaw = {arm: 0.0 for arm in ARM_SIDES}
        self._yaw_start = dict(self._yaw)
        self._yaw_goal = dict(self._yaw)
        self._phase_start_step = 0

    # What ``act`` changes: ``snapshot`` and ``restore`` take the expert back to an earlier
    # step (the scripted policy re-plans from it when a new chunk overlaps the old one).
    _STATE = ("_step", "_phase", "_joints", "_start", "_goal", "_command", "_gripper",
              "_gripper_start", "_yaw", "_yaw_start", "_yaw_goal", "_phase_start_step")

    @property
    def step(self) -> int:
        """The step of the plan the next ``act`` is for."""
        return self._step

    def snapshot(self) -> dict:
        return {name: copy.deepcopy(getattr(self, name)) for name in self._STATE}

    def restore(self, state: dict) -> None:
        for name, value in state.items():
            setattr(self, name, copy.deepcopy(value))

    def _phase_at(self, step: int) -> int:
        elapsed = step / CONTROL_HZ
        for index, phase in enumerate(self.phases):
            elapsed -= phase.duration
            if elapsed < 0:
                return index
        return len(self.phases)  # past the script: hold

    def _measured_tcp(self, state: np.ndarray) -> Targets:
        joints = {"left": state[0:7], "right": state[8:15]}
        return {arm: self.kinematics[arm].forward(q)[0] for arm, q in joints.items()}

    def _begin_phase(self, index: int, obs: dict) -> None:
        tcp = self._measured_tcp(np.asarray(obs["state"], dtype=float))
        if not self._command:
            self._command = dict(tcp)
        poses = np.asarray(obs["env_state"], dtype=float).reshape(len(self.objects), 7)
        scene = Scene(dict(zip(self.objects, poses, strict=True)), tcp, dict(self._command),
                      dict(self._yaw), self.turns)
        self._phase = index
        self._phase_start_step = self._step
        self._start = dict(self._command)
        self._gripper_start = dict(self._gripper)
        self._goal = dict(self._start)
        self._yaw_start = dict(self._yaw)
        self._yaw_goal = dict(self._yaw)
        if index < len(self.phases):
            self._goal.update(self.phases[index].targets(scene))
            if self.turns and self.phases[index].yaws is not None:
                self._yaw_goal.update(self.phases[index].yaws(scene))

    def act(self, obs: dict) -> np.ndarray:
        """The next joint-space action (16,) for observation ``obs``."""
        index = self._phase_at(self._step)
        if index != self._phase:
            self._begin_phase(index, obs)
        action = np.empty(16)
        if index < len(self.phases):
            phase = self.phases[index]
            steps = max(round(phase.duration * CONTROL_HZ), 1)
            fraction = (self._step - self._phase_start_step + 1) / steps
        else:
            phase, fraction = None, 1.0
        s = min_jerk(fraction)
        for offset, arm in ((0, "left"), (8, "right")):
            self._command[arm] = self._start[arm] + s * (self._goal[arm] - self._start[arm])
            rotation = down_rotation(arm)
            if self.turns:
                start = self._yaw_start[arm]
                self._yaw[arm] = start + s * (self._yaw_goal[arm] - start)
                rotation = rz(self._yaw[arm]) @ rotation
            self._joints[arm] = self.kinematics[arm].solve(
                self._joints[arm], self._command[arm], rotation,
                posture=self._home_joints[arm],
            )
            if phase is not None and arm in phase.grippers:
                start = self._gripper_start[arm]
                self._gripper[arm] = start + min(fraction, 1.0) * (phase.grippers[arm] - start)
            action[offset : offset + 7] = self._joints[arm]
            action[offset + 7] = self._gripper[arm]
        self._step += 1
        return action.astype(np.float32)

    def infer(self, obs: dict) -> np.ndarray:
        """Policy protocol: an action chunk of one step, (1, 16)."""
        return self.act(obs)[None]


# --------------------------------------------------------------------------- Object Transfer

BOX_HALF = np.array([0.06, 0.0175, 0.0175])  # transfer.xml, red_box
BOX_GRIP_OFFSET = 0.035  # each hand holds its own end of the box, 3.5 cm from the centre
HANDOVER_POINT = np.array([0.0, 0.0, 0.25])  # where the box centre is brought for the hand-over


def _box_grip(scene: Scene, arm: str, lift: float = 0.0) -> np.ndarray:
    box = scene.position("red_box")
    x, y, _ = scene.along("red_box", -ARM_SIDES[arm] * BOX_GRIP_OFFSET)  # the arm's own end
    return np.array([x, y, grasp_height(box[2], BOX_HALF[2]) + lift])


class TransferExpert(ScriptedExpert):
    """Right arm picks the box by its right end and lifts it to the centre; the left arm
    grasps the left end from above; the right arm lets go and withdraws."""

    task_name = "transfer"
    phases = (
        Phase("approach", 1.0, lambda s: {
            "right": _box_grip(s, "right", APPROACH_HEIGHT),
            "left": HANDOVER_POINT + np.array([-0.15, 0.0, 0.12]),
        }, {"left": OPEN, "right": OPEN}, lambda s: {"right": s.yaw("red_box")}),
        Phase("descend", 0.6, lambda s: {"right": _box_grip(s, "right")}, {}),
        Phase("grasp", 0.4, lambda s: {}, {"right": CLOSED}),
        Phase("lift", 1.0, lambda s: {
            "right": carry(s, "right", "red_box", HANDOVER_POINT, yaw=0.0),
        }, {}, lambda s: {"right": 0.0}),
        Phase("left_approach", 0.6, lambda s: {"left": _box_grip(s, "left", APPROACH_HEIGHT)}, {},
              lambda s: {"left": s.yaw("red_box")}),
        Phase("left_descend", 0.6, lambda s: {"left": _box_grip(s, "left")}, {}),
        Phase("left_grasp", 0.4, lambda s: {}, {"left": CLOSED}),
        Phase("release", 0.3, lambda s: {}, {"right": OPEN}),
        Phase("withdraw", 0.8, lambda s: {
            "right": s.command["right"] + np.array([0.0, 0.0, 0.10]),
        }, {}),
    )


# ----------------------------------------------------------------------------- Peg-in-Socket

PEG_HALF = np.array([0.07, 0.011, 0.011])  # peg_socket.xml, red_peg
SOCKET_HALF = np.array([0.06, 0.025, 0.025])  # peg_socket.xml, blue_socket outer box
PEG_GRIP_OFFSET = 0.04  # the right hand holds the peg 4 cm right of its centre
SOCKET_GRIP_OFFSET = 0.03  # the left hand holds the socket's closed end, 3 cm left of centre
SOCKET_HOLD_POINT = np.array([-0.08, 0.0, 0.25])  # where the socket centre is held in the air
# Peg centre relative to the socket centre, along x, when the peg's tip touches the pin:
# the pin's free face is 1 cm left of the socket centre (peg_socket.xml), plus half the peg.
PEG_AT_PIN = -0.01 + PEG_HALF[0]
PRE_INSERT_GAP = 0.09  # peg tip 2 cm outside the socket mouth (mouth at +0.06) before insertion
INSERT_PUSH = 0.004  # command the peg 4 mm past the pin so the contact is held


def _peg_grip(scene: Scene, lift: float = 0.0) -> np.ndarray:
    peg = scene.position("red_peg")
    x, y, _ = scene.along("red_peg", PEG_GRIP_OFFSET)
    return np.array([x, y, grasp_height(peg[2], PEG_HALF[2]) + lift])


def _socket_grip(scene: Scene, lift: float = 0.0) -> np.ndarray:
    socket = scene.position("blue_socket")
    x, y, _ = scene.along("blue_socket", -SOCKET_GRIP_OFFSET)
    return np.array([x, y, grasp_height(socket[2], SOCKET_HALF[2]) + lift])


def _peg_turn(scene: Scene) -> float:
    """The right hand's yaw that turns the peg parallel to the socket's axis."""
    return scene.hand_yaw["right"] + scene.yaw("blue_socket") - scene.yaw("red_peg")


def _peg_in_line(scene: Scene, depth: float) -> np.ndarray:
    """Right TCP target putting the peg centre on the socket's axis, ``depth`` along it from
    the socket's centre, the peg turned parallel to that axis."""
    return carry(scene, "right", "red_peg", scene.along("blue_socket", depth),
                 yaw=_peg_turn(scene))


class PegSocketExpert(ScriptedExpert):
    """Both arms pick their objects at once; the left arm holds the socket up at the centre,
    the right arm lines the peg up with the socket's bore and pushes it in to the pin."""

    task_name = "peg_socket"
    phases = (
        Phase("approach", 1.0, lambda s: {
            "right": _peg_grip(s, APPROACH_HEIGHT), "left": _socket_grip(s, APPROACH_HEIGHT),
        }, {"left": OPEN, "right": OPEN},
            lambda s: {"right": s.yaw("red_peg"), "left": s.yaw("blue_socket")}),
        Phase("descend", 0.6, lambda s: {"right": _peg_grip(s), "left": _socket_grip(s)}, {}),
        Phase("grasp", 0.4, lambda s: {}, {"left": CLOSED, "right": CLOSED}),
        Phase("lift", 1.0, lambda s: {
            "left": carry(s, "left", "blue_socket", SOCKET_HOLD_POINT, yaw=0.0),
            "right": carry(s, "right", "red_peg", SOCKET_HOLD_POINT
                           + np.array([PEG_AT_PIN + PRE_INSERT_GAP, 0.0, 0.0]), yaw=0.0),
        }, {}, lambda s: {"left": 0.0, "right": 0.0}),
        Phase("align", 0.5, lambda s: {"right": _peg_in_line(s, PEG_AT_PIN + PRE_INSERT_GAP)}, {},
              lambda s: {"right": _peg_turn(s)}),
        Phase("insert", 1.0, lambda s: {"right": _peg_in_line(s, PEG_AT_PIN - INSERT_PUSH)}, {},
              lambda s: {"right": _peg_turn(s)}),
    )


EXPERTS: dict[str, type[ScriptedExpert]] = {
    "peg_socket": PegSocketExpert,
    "transfer": TransferExpert,
}


def make_expert(task: str, version: int = 0) -> ScriptedExpert:
    """The scripted expert of RoboIMI task ``task`` ("peg_socket" or "transfer") for the
    task's ``version`` (from v1 the objects lie at a yaw and the hands turn to them)."""
    return EXPERTS[task](turns=version >= 1)
