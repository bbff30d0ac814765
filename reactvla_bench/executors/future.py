"""``future``: future-state-aware asynchronous execution, in the style of VLASH
(arXiv 2512.01031): the policy is not shown the state of the step it is called at but the
state the robot is expected to have when its chunk starts, ``d_hat`` steps later, so that
the chunk continues from where the old one leaves the robot instead of from where it was.

The prediction (``FutureExecutor.predict_state``) is a servo model: the state at step
``t + d_hat`` is the last command sent before it, the old chunk's action for step
``t + d_hat - 1``. That holds where the state and the action share a layout and the robot
reaches its commands, as RoboIMI's joint targets (its state is the joints' positions, its
action their targets); the tracking lag of the controller is ignored (the robot is taken to
be at the target it was sent). An env whose state is not its last command (an
end-effector delta action, say) is refused, in one line, at the first chunk.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .chunking import AsyncExecutor


class FutureExecutor(AsyncExecutor):
    """``future``: as ``async`` (a call every ``s`` steps, counted from the step of the
    call, default ``"d"``, ``max(1, d_hat)``), but at a call at step ``t`` with estimate
    ``d_hat`` the policy sees, in a copy of the observation, ``state`` replaced by the
    command scheduled for step ``t + d_hat - 1`` (the last the old chunk sends before the
    new one starts; the current state where none is scheduled or ``d_hat`` is 0), and the
    new chunk's origin is ``t + d_hat``: its action 0 is meant for step ``t + d_hat``. A
    chunk that arrives late (``d > d_hat``) loses its stale head by the common rule
    (``emit``); one that arrives early waits for its origin, the old chunk running on
    until then. Each chunk thus executes its actions ``0 .. s - 1``, where ``async``
    executes ``d .. d + s - 1``.

    Needs ``obs["state"]`` of the action's shape (ValueError at the first chunk
    otherwise), and a policy that reads the state from ``infer``'s observation: one with
    an observation history (``observe``, Diffusion Policy's ``n_obs`` 2) sees the real
    states through it and is refused by ``check_policy``."""

    name = "future"
    summary = "as async, the policy shown the state its chunk will start from"

    def __init__(self, s: Any = None, horizon: Any = None, **options: Any):
        if s is None and horizon is None:
            s = "d"
        super().__init__(s=s, horizon=horizon, **options)

    def check_policy(self, traits: Any, policy_name: str) -> None:
        super().check_policy(traits, policy_name)
        if getattr(traits, "observe", None) is not None:
            raise ValueError(
                f"executor {self.name!r} shows the policy a predicted state through infer's "
                f"observation; {policy_name!r} keeps an observation history (observe), "
                "which sees the real states, so it cannot be run with it")

    def reset(self) -> None:
        super().reset()
        self._called = 0  # the call step of the newest chunk (its origin less its lead)
        self._calling = 0  # ... of the chunk in flight
        self._lead = 0  # d_hat of the call in flight
        self._state_shape: tuple[int, ...] | None = None  # obs["state"]'s at the last call
        self.predicted: list[tuple[int, np.ndarray]] = []  # (call step, the state shown)

    def scheduled(self, step: int) -> np.ndarray | None:
        """The command the newest chunk sends at ``step`` (None: the robot holds)."""
        chunk = self._chunk
        if chunk is None:
            return None
        j = step - self._origin
        return chunk[j] if 0 <= j < len(chunk) else None

    def predict_state(self, state: Any, t: int, d_hat: int) -> Any:
        """The state expected at step ``t + d_hat`` (the servo model of the module's
        docstring): the command scheduled for ``t + d_hat - 1``, as ``state``'s dtype;
        ``state`` itself where none is (or ``d_hat`` is 0). A subclass gives another
        env's model here."""
        command = self.scheduled(t + d_hat - 1) if d_hat > 0 else None
        if command is None or np.shape(command) != np.shape(state):
            return state  # a shape that differs is refused at receive
        return np.array(command, dtype=np.asarray(state).dtype)

    def cadence(self, chunk: np.ndarray) -> tuple[int, int]:
        """As async's, counted from the call's step: the chunk covers its lead and its
        length from there."""
        return self._called, self._origin - self._called + len(chunk)

    def infer(self, policy: Any, obs: dict, t: int, expected_delay: int) -> Any:
        state = obs.get("state") if isinstance(obs, dict) else None
        self._state_shape = None if state is None else tuple(np.shape(state))
        if state is None:  # refused at receive, as the executor's own fault
            return policy.infer(obs)
        self._calling, self._lead = t, max(int(expected_delay), 0)
        shown = self.predict_state(state, t, self._lead)
        self.predicted.append((t, np.array(shown, copy=True)))
        if shown is not state:
            obs = {**obs, "state": shown}  # a copy: the env's observation is untouched
        return policy.infer(obs)

    def receive(self, chunk: np.ndarray, t: int, delay: int) -> None:
        if self._state_shape != tuple(chunk.shape[1:]):
            state = "none" if self._state_shape is None else self._state_shape
            raise ValueError(
                f"future needs obs['state'] of the action's shape (state and action in one "
                f"layout, as RoboIMI's joint targets); this env's state is {state}, its "
                f"action {tuple(chunk.shape[1:])}")
        origin = t + self._lead
        self._pending = (max(t + delay, origin), origin, chunk)

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        super().accept(origin, chunk, t)
        self._called = self._calling

    # async's runs hold (accept only records the call's step; a chunk waiting for its
    # origin is pending, which ends a run): tests/test_executors.py plays it both ways
    run = AsyncExecutor.run
