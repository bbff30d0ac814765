"""LIBERO's scripted expert: a closed-loop pick-and-place for tasks whose goal is ``(On A B)``.

``PickPlaceExpert`` is the state machine of ``benchmarks/libero_scripted_check.py`` turned
into a policy (``reset(task)``, ``act(obs)``; ``--policy scripted``): above A, down, close,
lift, over B, down, open, up. It reads the end effector from ``obs["state"]`` and A's and
B's positions from ``obs["env_state"]`` at every call, so a target that moves (the
``displace`` disturbance) is re-aimed at from the next observation on:

* before the grasp its goal follows A, and where A has moved more than ``REAIM_XY`` since
  the hand started down to it the hand rises above A's new place first;
* a grasp that came away empty (A still on the table, the hand well above it) opens the
  gripper and starts again, at most ``ATTEMPTS`` times.

Actions are the delta end-effector commands of robosuite's OSC_POSE controller: position
``clip((goal - eef) / POSITION_SCALE, -1, 1)``, no rotation, the gripper -1 open / +1 closed.

Chunks. ``act(obs, observed_at=t)`` (how ``ScriptedPolicy`` with ``chunk > 1`` calls it)
plans ahead from one observation: the first call for ``t`` takes the end effector from the
observation, each further one advances a model of the arm (``predict``), and the objects
stay where the observation saw them, so an old chunk aims where things were. ``snapshot``
and ``restore`` let the policy re-plan an overlap. The arm model is fitted to the installed
LIBERO (robosuite 1.4, OSC_POSE at 20 Hz, ``benchmarks/libero_reactivity.py --calibrate``):
a commanded delta moves the hand by about ``GAIN`` of it per step once under way, reached
with a first-order lag ``LAG``. It ignores contact, so a plan made far ahead (the plan-once
contrast, one chunk for the whole episode) drifts from the real hand.

The env-state layout (which slice of ``env_state`` is which object) is ``TaskSpec.extras
["env_state_layout"]`` where the harness passes it (``LiberoEnv.reset`` puts it in its info);
otherwise it is rebuilt from the task's BDDL file, found by the instruction: LIBERO's
``object-state`` holds 14 numbers per object (position 3, quaternion 4, position and
quaternion relative to the hand 3 + 4), in the order of the problem's objects.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from .disturbances import _benchmark, bddl_of, scene_of
from .protocols import SUITE_TASKS, SUITES

OPEN, CLOSE = -1.0, 1.0
POSITION_SCALE = 0.05  # m per unit action: robosuite OSC_POSE output_max for position
GRASP_OFFSET = np.array([0.0, 0.04, 0.01])  # A's origin -> the rim between the fingers
ABOVE = 0.12  # m over the grasp point before descending (libero_scripted_check.py)
LIFT = 0.15  # m the grasp is lifted; B's approach height
PLACE = 0.06  # m over B's grasp point where A is released
TOLERANCE = 0.005  # m: a move is done within this distance (libero_scripted_check.py)
MOVE_LIMIT = 60  # steps a move may take (libero_scripted_check.py)
DESCEND_LIMIT = 40  # steps of the descent: the hand reaches the rim in about 12 (closed loop,
# no delay) and stops there; a delayed loop needs longer (benchmarks/libero_reactivity.py)
CLOSE_STEPS, OPEN_STEPS, REST_STEPS = 15, 15, 20  # libero_scripted_check.py's holds
REAIM_XY = 0.02  # m: A moved this far (x, y) since the descent began sends the hand back up
LIFTED = 0.03  # m: A risen less than this, with the hand EMPTY_GAP over it: grasp missed
EMPTY_GAP = 0.08  # m
ATTEMPTS = 3  # grasps at most
# The arm model (our fit on the installed LIBERO, task 0, initial states 30..39): a
# constant command a moves the hand about 0.25 a POSITION_SCALE per step in steady state
# (0.23 measured for a = 0.5 along x, 0.265 for a = 1 along z), reaching it with a lag of
# about one step (0.4, 0.75, 0.85 of it after 1, 2, 3 steps).
GAIN = 0.25
LAG = 0.5

OBJECT_BLOCK = 14  # object-state numbers per object: pos 3, quat 4, to-eef pos 3, quat 4

# phase: (kind, gripper, limit)
PHASES = (
    ("above", OPEN, MOVE_LIMIT),
    ("descend", OPEN, DESCEND_LIMIT),
    ("close", CLOSE, CLOSE_STEPS),
    ("lift", CLOSE, MOVE_LIMIT),
    ("over", CLOSE, MOVE_LIMIT),
    ("lower", CLOSE, MOVE_LIMIT),
    ("release", OPEN, OPEN_STEPS),
    ("retreat", OPEN, MOVE_LIMIT),
    ("rest", OPEN, REST_STEPS),
    ("done", OPEN, None),
    ("reopen", OPEN, OPEN_STEPS),  # after an empty grasp: open, then "above" again
)
PHASE = {name: i for i, (name, _, _) in enumerate(PHASES)}
HOLDS = {"close", "release", "rest", "done", "reopen"}


def layout_from_objects(objects: tuple[str, ...]) -> dict[str, list[int]]:
    """The ``env_state`` layout of a scene with ``objects`` (in LIBERO's order)."""
    layout = {}
    for i, name in enumerate(objects):
        base = OBJECT_BLOCK * i
        for key, start, stop in (("pos", 0, 3), ("quat", 3, 7), ("to_robot0_eef_pos", 7, 10),
                                 ("to_robot0_eef_quat", 10, 14)):
            layout[f"{name}_{key}"] = [base + start, base + stop]
    return layout


def scene_for(env_id: str, instruction: str) -> tuple[tuple[str, str], dict[str, list[int]]]:
    """``((A, B), layout)`` of the task of ``env_id`` with ``instruction``."""
    if env_id not in SUITES:
        raise ValueError(f"the LIBERO expert plays the LIBERO ids {sorted(SUITES)}, not "
                         f"{env_id!r}")
    suite = SUITES[env_id]
    benchmark = _benchmark(suite)
    found = [i for i in range(SUITE_TASKS[suite])
             if benchmark.get_task(i).language == instruction]
    if len(found) != 1:
        raise ValueError(f"{env_id}: {len(found)} tasks have the instruction {instruction!r}; "
                         "pass the layout in TaskSpec.extras['env_state_layout']")
    goal, objects = scene_of(bddl_of(suite, found[0]))
    return goal, layout_from_objects(objects)


class PickPlaceExpert:
    """Closed-loop pick-and-place of A onto B for an ``(On A B)`` goal (module docstring)."""

    def __init__(self):
        self._scenes: dict[tuple[str, str], tuple[tuple[str, str], dict]] = {}
        self.source = self.target_object = None
        self._slices: dict[str, slice] = {}
        self._state: dict[str, Any] = {}

    # ------------------------------------------------------------------------ episode

    def reset(self, task: Any) -> None:
        key = (task.env_id, task.instruction)
        if key not in self._scenes:
            self._scenes[key] = scene_for(*key)
        (source, target), layout = self._scenes[key]
        given = (getattr(task, "extras", None) or {}).get("env_state_layout")
        if given is not None:
            layout = given
        self.source, self.target_object = source, target
        try:
            self._slices = {name: slice(*layout[f"{name}_pos"]) for name in (source, target)}
        except KeyError as missing:
            raise ValueError(f"the env_state layout has no {missing}") from None
        self._state = {
            "phase": PHASE["above"], "count": 0, "attempts": 1,
            "eef": None, "velocity": np.zeros(3), "objects": None,
            "synced": None,  # the observation step the plan was last synced at
            "fresh": False,  # whether this call's observation is current
            "grasp": None, "grasp_z": None, "goal": None,
            "aim": None,  # A's (x, y) when the descent began
        }

    def snapshot(self) -> dict:
        return copy.deepcopy(self._state)

    def restore(self, snapshot: dict) -> None:
        self._state = copy.deepcopy(snapshot)

    @property
    def phase(self) -> str:
        return PHASES[self._state["phase"]][0]

    @property
    def goal(self) -> np.ndarray | None:
        """Where the hand was last sent (m, world frame); None before the first call."""
        goal = self._state.get("goal")
        return None if goal is None else goal.copy()

    # -------------------------------------------------------------------------- acting

    def positions(self, obs: dict) -> dict[str, np.ndarray]:
        """A's and B's positions in ``obs["env_state"]``."""
        env_state = np.asarray(obs["env_state"], np.float64)
        return {name: env_state[s].copy() for name, s in self._slices.items()}

    def act(self, obs: dict, observed_at: int | None = None) -> np.ndarray:
        state = self._state
        fresh = observed_at is None or observed_at != state["synced"]
        if fresh:  # a new observation: the hand and the objects as it shows them
            state["eef"] = np.asarray(obs["state"][:3], np.float64).copy()
            state["objects"] = self.positions(obs)
            state["synced"] = observed_at
        state["fresh"] = fresh
        goal = self._goal()
        while self._finished(goal):
            self._advance()
            goal = self._goal()
        name, gripper, _ = PHASES[state["phase"]]
        action = np.zeros(7, np.float32)
        if goal is not None:
            action[:3] = np.clip((goal - state["eef"]) / POSITION_SCALE, -1.0, 1.0)
        action[6] = gripper
        state["goal"] = None if goal is None else goal.copy()
        state["count"] += 1
        self.predict(action)
        return action

    def predict(self, action: np.ndarray) -> None:
        """Advance the arm model one step under ``action``."""
        state = self._state
        command = GAIN * POSITION_SCALE * np.asarray(action[:3], np.float64)
        state["velocity"] = state["velocity"] + LAG * (command - state["velocity"])
        state["eef"] = state["eef"] + state["velocity"]

    # ---------------------------------------------------------------------- the machine

    def _goal(self) -> np.ndarray | None:
        """The current phase's goal for the hand; None for the phases that hold still."""
        state = self._state
        name = PHASES[state["phase"]][0]
        objects = state["objects"]
        source = objects[self.source] + GRASP_OFFSET
        target = objects[self.target_object] + GRASP_OFFSET
        if name == "above":
            return source + [0.0, 0.0, ABOVE]
        if name == "descend":
            return source
        if name == "lift":
            return state["grasp"] + [0.0, 0.0, LIFT]
        if name == "over":
            return target + [0.0, 0.0, LIFT]
        if name == "lower":
            return target + [0.0, 0.0, PLACE]
        if name == "retreat":
            return target + [0.0, 0.0, LIFT]
        return None

    def _finished(self, goal: np.ndarray | None) -> bool:
        """Whether the current phase is over (or must give way: A moved, A not held)."""
        state = self._state
        name, _, limit = PHASES[state["phase"]]
        eef = state["eef"]
        if name == "descend" and state["fresh"] and self._moved():
            return True  # A moved from under the hand: _advance sends it back up
        if name in ("over", "lower") and state["fresh"] and self._missed():
            return True
        if limit is None:
            return False
        if state["count"] >= limit:
            return True
        return goal is not None and np.linalg.norm(goal - eef) < TOLERANCE

    def _moved(self) -> bool:
        """A has moved more than ``REAIM_XY`` (x, y) since the hand started down to it (the
        hand's own tracking error does not count: under a delay it overshoots)."""
        state = self._state
        return bool(np.linalg.norm(state["objects"][self.source][:2] - state["aim"])
                    > REAIM_XY)

    def _missed(self) -> bool:
        """On a current observation: A has not risen with the hand (an empty grasp)."""
        state = self._state
        a = state["objects"][self.source]
        return (a[2] - state["grasp_z"] < LIFTED and state["eef"][2] - a[2] > EMPTY_GAP
                and state["attempts"] < ATTEMPTS)

    def _advance(self) -> None:
        state = self._state
        name = PHASES[state["phase"]][0]
        following = {"above": "descend", "descend": "close", "close": "lift", "lift": "over",
                     "over": "lower", "lower": "release", "release": "retreat",
                     "retreat": "rest", "rest": "done", "reopen": "above"}[name]
        if name == "descend" and state["fresh"] and self._moved():
            following = "above"  # re-aim: rise over A's new place first
        if name in ("over", "lower") and state["fresh"] and self._missed():
            following = "reopen"
            state["attempts"] += 1
        if following == "descend":  # where A was when the hand started down
            state["aim"] = state["objects"][self.source][:2].copy()
        if following == "close":  # the grasp: where the lift starts from, and A's height
            state["grasp"] = state["objects"][self.source] + GRASP_OFFSET
            state["grasp_z"] = float(state["objects"][self.source][2])
        state["phase"] = PHASE[following]
        state["count"] = 0
