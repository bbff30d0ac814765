"""The executors that need nothing of the policy but its chunks: ``sync``, ``hold``,
``async``, ``ensemble`` (ACT's temporal ensembling) and ``blend`` (LeRobot asynchronous
inference's aggregation). ``rtc`` is in ``rtc.py``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .base import Executor, check_horizon


class HoldExecutor(Executor):
    """``hold``: the robot holds while the policy thinks; then it executes the chunk from
    its action ``d``, the one meant for the step it arrived at (the stale-action rule), for
    ``s`` steps (``s``: the execution horizon; absent, the rest of the chunk), and the next
    call starts. At zero latency this is ``sync``."""

    name = "hold"
    summary = "the robot holds while the policy thinks; then s actions of the chunk"

    def __init__(self, s: Any = None, horizon: Any = None, **options: Any):
        super().__init__(**options)
        self.s = check_horizon(self.name, s, horizon)

    def reset(self) -> None:
        super().reset()
        self._share: int | None = None  # s of the call in flight or last arrived

    def wants(self, t: int, expected_delay: int) -> bool:
        if self._pending is not None:
            self.settle(t)
            if self._pending is not None:
                return False
        chunk = self._chunk
        if chunk is not None and t - self._origin < len(chunk) and (
                self._share is None or t - self._arrived < self._share):
            return False
        if self.s is not None:
            self._share = self.horizon(self.s, expected_delay, 1 << 30)
            self._horizons.append(self._share)
        return True

    def feasible(self, previous: np.ndarray, previous_origin: int, origin: int,
                 t: int) -> bool:
        return True  # holding while the policy thinks is the design, not a shortfall

    def settle(self, t: int) -> None:
        """As ``Executor.settle``; a call whose chunk cannot give its ``s`` actions after
        the delay (d + s > H) is infeasible."""
        pending = self._pending
        if pending is not None and t >= pending[0]:
            super().settle(t)
            if self._share is not None and len(pending[2]) - (t - pending[1]) < self._share:
                self._infeasible += 1

    def action(self, t: int) -> np.ndarray | None:
        if self._pending is not None:
            self.settle(t)
            if self._pending is not None:
                return None
        return self.emit(t)

    def run(self, t: int, expected_delay: int) -> np.ndarray | None:
        # wants stays False while the chunk has the step and its share is not used up
        return self._rows_until(t, None if self._share is None else self._arrived + self._share)


class SyncExecutor(HoldExecutor):
    """``sync``: the simulation waits for the policy, as every benchmark does; latency does
    not apply."""

    name = "sync"
    summary = "the simulation waits for the policy (no latency)"
    simulated = False


class AsyncExecutor(Executor):
    """``async`` (naive asynchronous execution, the Kinetix benchmark's "naive" method): a
    call starts every ``s`` steps (``s`` counted from the current chunk's origin; ``"d"``:
    ``max(1, d_hat)``, the least that keeps up; absent: when no more than ``d_hat`` actions
    are left of the chunk, the cadence of version 1). The old chunk keeps running while the
    call computes (``old[:d]``), and the new chunk, computed from the observation of step
    ``t`` and ready at ``t + d``, starts at its action ``d``, the one meant for that step
    (``new[d:s]``). Where the old chunk runs out first (``d > H - s``, an infeasible call),
    the robot holds. At zero latency and absent ``s`` this is ``sync``."""

    name = "async"
    summary = "the old chunk runs on; the new one starts at the action meant for now"

    def __init__(self, s: Any = None, horizon: Any = None, **options: Any):
        super().__init__(**options)
        self.s = check_horizon(self.name, s, horizon)

    def reset(self) -> None:
        super().reset()
        self._due: tuple[int, int, int] | None = None  # (for the delay, step, s) of a call

    def wants(self, t: int, expected_delay: int) -> bool:
        if self._pending is not None:
            self.settle(t)
            if self._pending is not None:
                return False
        chunk = self._chunk
        if chunk is None:
            return True
        due = self._plan(chunk, expected_delay)
        if t >= due[1]:
            self._horizons.append(due[2])
            self._due = None
            return True
        return False

    def _plan(self, chunk: np.ndarray, expected_delay: int) -> tuple[int, int, int]:
        """(the estimate, the step of the next call, its s) for the newest ``chunk``, kept
        while the estimate stands."""
        due = self._due
        if due is not None and due[0] == expected_delay:
            return due
        start, span = self.cadence(chunk)
        s = min(self.horizon(self.s, expected_delay, span), span)
        self._due = (expected_delay, start + s, max(s, 0))
        return self._due

    def run(self, t: int, expected_delay: int) -> np.ndarray | None:
        # wants stays False until the next call's step (a call in flight: until it is ready)
        if self._chunk is None or self._pending is not None:
            return self._rows_until(t)
        return self._rows_until(t, self._plan(self._chunk, expected_delay)[1])

    def cadence(self, chunk: np.ndarray) -> tuple[int, int]:
        """(the step the execution horizon counts from, the steps the chunk covers from
        there): the chunk's origin and its length."""
        return self._origin, len(chunk)

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        super().accept(origin, chunk, t)
        self._due = None

    def action(self, t: int) -> np.ndarray | None:
        if self._pending is not None:
            self.settle(t)
        return self.emit(t)


class ContinueExecutor(AsyncExecutor):
    """``continue``: as ``async``, but the new chunk starts at its first action, whatever
    the delay (the ``--continue-chunk`` of earlier versions, kept so that their results
    resume and replay unchanged): after the delay the robot executes actions planned for
    d steps earlier. The one executor exempt from the stale-action rule (``stale``);
    comparisons leave it out."""

    name = "continue"
    summary = "as async, the new chunk from its first action (stale; --continue-chunk)"
    stale = True

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        self._chunk, self._origin, self._arrived = chunk, t, t  # index 0 runs at arrival
        self._lag, self._due = t - origin, None

    def emit(self, t: int) -> np.ndarray | None:
        action = super().emit(t)
        if action is not None:
            self.age += self._lag
        return action

    # async's runs hold: a run's actions age one step a step from the first one's age, lag
    # included (tests/test_executors.py plays it both ways)
    run = AsyncExecutor.run


# ACT's temporal ensembling: w_i = exp(-m i), i = 0 the oldest prediction, m = 0.01
# (tonyzhaozh/act, imitate_episodes.py: k = 0.01; exp_weights normalised to sum 1).
ACT_M = 0.01


class EnsembleExecutor(Executor):
    """``ensemble``: ACT's temporal ensembling. A call starts at every step at which none
    is in flight, and the command for step ``t`` is the weighted mean of every arrived
    chunk's action meant for ``t``, with weights ``exp(-m i)`` (``i = 0`` the oldest
    prediction, ``m`` = ACT's 0.01). At zero latency and chunks of one action this is
    ``sync``."""

    name = "ensemble"
    summary = "ACT's temporal ensembling: a call every free step, weights exp(-m i)"

    def __init__(self, m: float = ACT_M, **options: Any):
        super().__init__(**options)
        if not (isinstance(m, int | float) and math.isfinite(m)):
            raise ValueError(f"ensemble m must be a finite number, got {m!r}")
        self.m = float(m)
        # count -> the weights, as an array and as floats, made as they are needed
        self._weights: dict[int, tuple[np.ndarray, list[float]]] = {}

    def reset(self) -> None:
        super().reset()
        self._chunks: list[tuple[int, np.ndarray]] = []  # (origin, chunk), oldest first

    def wants(self, t: int, expected_delay: int) -> bool:
        if self._pending is not None:
            self.settle(t)
        return self._pending is None

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        super().accept(origin, chunk, t)
        self._chunks.append((origin, chunk))

    def action(self, t: int) -> np.ndarray | None:
        if self._pending is not None:
            self.settle(t)
        chunks = self._chunks
        # chunks whose last action is for an earlier step are done with (the oldest first;
        # a shorter chunk further on is skipped below)
        while chunks and t - chunks[0][0] >= len(chunks[0][1]):
            del chunks[0]
        if not chunks:
            return None
        if len(chunks) == 1:
            origin, chunk = chunks[0]
            self.source, self.age = origin, float(t - origin)
            return chunk[t - origin]
        live = [(t - origin, chunk) for origin, chunk in chunks if t - origin < len(chunk)]
        count = len(live)
        cached = self._weights.get(count)
        if cached is None:
            weights = ensemble_weights(count, self.m)
            cached = self._weights[count] = (weights, weights.tolist())
        weights, plain = cached
        self.source = t - live[-1][0]
        # the weighted mean of its predictions' ages (a few floats: plain Python)
        self.age = sum(w * age for w, (age, _) in zip(plain, live, strict=True))
        rows = np.array([chunk[age] for age, chunk in live])
        merged = weights @ rows.reshape(count, -1)  # actions of any shape, flattened
        return merged.reshape(rows.shape[1:]).astype(rows.dtype, copy=False)


def ensemble_weights(count: int, m: float = ACT_M) -> np.ndarray:
    """ACT's weights of ``count`` predictions for one step, the oldest first, summing to 1."""
    weights = np.exp(-m * np.arange(count))
    return weights / weights.sum()


# LeRobot asynchronous inference (src/lerobot/async_inference/configs.py): the aggregate
# functions that merge an incoming chunk's action with the queued one for the same step
# (default weighted_average), and the client's default chunk_size_threshold (robot_client.py
# sends an observation once qsize / chunk size <= threshold, the chunk size the largest
# received so far).
AGGREGATES = {
    "weighted_average": lambda old, new: 0.3 * old + 0.7 * new,
    "latest_only": lambda old, new: new,
    "average": lambda old, new: 0.5 * old + 0.5 * new,
    "conservative": lambda old, new: 0.7 * old + 0.3 * new,
}
LEROBOT_THRESHOLD = 0.5


class BlendExecutor(Executor):
    """``blend``: LeRobot's asynchronous inference. The queue holds an action per future
    step; a call starts once the queue holds no more than ``threshold`` of the longest
    chunk's length; when its chunk arrives (policy_server.py ``_aggregate_action_queues``),
    its actions for steps already executed are dropped, those for queued steps are merged
    with the queued ones by ``aggregate`` (``old``, ``new``), the rest are queued as they
    are, and queued actions the chunk does not cover are dropped (the queue becomes the
    chunk's). With ``latest_only`` and threshold 0 at zero latency this is ``sync``."""

    name = "blend"
    summary = "LeRobot async inference: queued steps merged by an aggregate function"

    def __init__(self, aggregate: str = "weighted_average", threshold: float = LEROBOT_THRESHOLD,
                 **options: Any):
        super().__init__(**options)
        if aggregate not in AGGREGATES:
            raise ValueError(f"blend aggregate must be one of {', '.join(AGGREGATES)}, got "
                             f"{aggregate!r}")
        if not (isinstance(threshold, int | float) and 0.0 <= threshold <= 1.0):
            raise ValueError(f"blend threshold must be in [0, 1], got {threshold!r}")
        self.aggregate, self.threshold = AGGREGATES[aggregate], float(threshold)

    def reset(self) -> None:
        super().reset()
        self._queue: dict[int, np.ndarray] = {}  # step -> action
        self._born: dict[int, tuple[int, float]] = {}  # step -> (newest origin, mean origin)
        self._size = 0  # the length of the chunks (the last one's)

    def wants(self, t: int, expected_delay: int) -> bool:
        if self._pending is not None:
            self.settle(t)
            if self._pending is not None:
                return False
        return not self._size or len(self._queue) <= self.threshold * self._size

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        self._size = max(self._size, len(chunk))
        old_queue, queue = self._queue, {}
        old_born, born = self._born, {}
        for j in range(max(t - origin, 0), len(chunk)):  # earlier ones: steps executed
            new, old = chunk[j], old_queue.get(origin + j)
            if old is None:
                queue[origin + j], born[origin + j] = new, (origin, float(origin))
            else:
                queue[origin + j] = self.aggregate(old, new).astype(new.dtype)
                # the merged action's origin, merged as the actions are (for its age)
                born[origin + j] = (origin, float(self.aggregate(old_born[origin + j][1],
                                                                 float(origin))))
        self._queue, self._born = queue, born

    def action(self, t: int) -> np.ndarray | None:
        if self._pending is not None:
            self.settle(t)
        action = self._queue.pop(t, None)
        if action is not None:
            source, mean = self._born.pop(t)
            self.source, self.age = source, t - mean
        return action
