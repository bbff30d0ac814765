"""The executor contract: how the chunks a policy returns become one command per control
step while the simulation runs on (docs/architecture.md, "Latency and execution").

The harness owns time. At control step ``t``, when no call is in flight, it asks the
executor whether to start one (``wants``); if so it calls the policy through the executor
(``infer``), gets the call's delay ``d`` from the latency model and hands the chunk back
(``receive``): it was computed from the observation of step ``t`` (its action ``j`` is meant
for step ``t + j``; ``t`` is the chunk's origin) and is ready at step ``t + d``, before that
step's command is chosen. Then, every step, ``action(t)`` is the command; ``None`` sends the
suite's hold action. A chunk that is ready at ``t`` reaches the executor (``accept``) before
``wants(t)`` and ``action(t)`` are answered. Only one call is in flight at a time, as on a
robot with one accelerator.

``wants`` and ``infer`` are given the executor's estimate of the next call's delay, not the
delay itself: by default the maximum of the last ten measured delays (RTC's Algorithm 1,
arXiv 2506.07339, plans with the maximum over a queue of recent delays; the queue length is
ours), the exact next delay with the option ``estimate=oracle``.

**One stale-action rule** (executor version 2): a command is the action of the newest chunk
meant for the step being played, ``chunk[t - origin]``, sent through ``emit``; an action
whose step has passed is never sent, and where the newest chunk has none for ``t`` the robot
holds. Executors differ only in when they call and in how they merge (ensemble, blend) or
generate (rtc) chunks. ``continue`` is the one declared exception (``stale = True``), kept so
that results of earlier versions replay.

The execution horizon ``s`` (an option of ``hold``, ``async``, ``rtc`` and ``hard``) is the
number of actions of a chunk the robot executes per call: ``async`` calls every ``s`` steps
and executes ``old[:d] ++ new[d:s]`` (the Kinetix benchmark's ``execute_chunk``,
Physical-Intelligence/real-time-chunking-kinetix ``src/eval_flow.py``), ``hold`` holds ``d``
steps and executes ``new[d:d + s]``. ``s`` is a whole number, ``"d"`` (``max(1, d_hat)`` at
each call, the least that keeps up) or absent (the cadence of version 1: the next call
starts when ``d_hat`` actions are left). A call whose chunk cannot cover its share (``d >
H - s``) is counted in ``infeasible_calls``.

An executor is a class whose keyword arguments are its options; ``reset`` is called before
each episode. Executors register under the entry-point group ``reactvla_bench.executors``
(``reactvla_bench/executors/__init__.py``), as policies do.
"""

from __future__ import annotations

import itertools
from typing import Any, ClassVar

import numpy as np

# The semantics of the built-in executors, written in every simulated row (the results'
# ``executor_version``) and part of the resume key: 1 before the stale-action rule, the
# execution horizon and the delay estimate; 2 since.
EXECUTOR_VERSION = 2
ESTIMATES = ("max", "oracle")
DELAY_WINDOW = 10  # calls in the delay estimate's queue (our choice; RTC Algorithm 1's b)


def check_horizon(name: str, s: Any, horizon: Any = None) -> Any:
    """``s`` as an executor takes it (or its alias ``horizon``, not both): None, ``"d"`` or a
    whole number >= 1."""
    if s is not None and horizon is not None:
        raise ValueError(f"{name} takes s or its alias horizon, not both")
    s = horizon if s is None else s
    if s is None or s == "d":
        return s
    if not isinstance(s, int) or isinstance(s, bool) or s < 1:
        raise ValueError(f"{name} s (execution horizon) must be a whole number >= 1 or 'd', "
                         f"got {s!r}")
    return s


RUN_READS = ("wants", "action", "emit", "settle", "accept")  # what a run stands in for


def runs_of(executor: Any) -> Any:
    """The executor's ``run`` where the loop may use it, else None: where a class below
    the one that defines ``run`` changes one of ``RUN_READS``, the inherited run may no
    longer send what those would (a plug-in's ``wants`` with a pause, say), so that class
    is asked every step unless it declares ``run`` again. Read from the class: a wrapper
    that forwards attributes has no run of its own."""
    mro = type(executor).__mro__
    owner = next((cls for cls in mro if "run" in vars(cls)), None)
    if owner is None or vars(owner)["run"] is vars(Executor)["run"]:
        return None
    for name in RUN_READS:
        definer = next((cls for cls in mro if name in vars(cls)), None)
        if definer is not None and definer is not owner and issubclass(definer, owner):
            return None
    return executor.run


class Executor:
    """Base of the executors: options, the chunk in flight, the newest chunk and its
    emission under the stale-action rule, and the counters the results read (``stats``)."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""  # one line for ``reactvla-bench list``
    # False for ``sync`` alone: the simulation waits for the policy (no latency applies)
    simulated: ClassVar[bool] = True
    # the policy trait (policies/base.py TRAITS) the executor calls besides ``infer``
    # (rtc: "infer_guided")
    needs: ClassVar[str | None] = None
    # True for an executor that may send an action meant for an earlier step (continue)
    stale: ClassVar[bool] = False
    # What the last ``emit`` sent, read by the harness after each ``action``: the origin of
    # its chunk (-2: unknown, for an executor that does not send through ``emit``) and its
    # age in steps (t - origin).
    source: int = -2
    age: float = 0.0

    def __init__(self, estimate: str = "max", **options: Any):
        if options:
            raise TypeError(f"executor {self.name!r} takes no option "
                            f"{', '.join(sorted(options))}")
        if estimate not in ESTIMATES:
            raise ValueError(f"{self.name} estimate must be one of {', '.join(ESTIMATES)}, "
                             f"got {estimate!r}")
        self.estimate = estimate

    def check_policy(self, traits: Any, policy_name: str) -> None:
        """ValueError, one line, when the policy of ``traits`` (``traits_of``) cannot be
        run by this executor."""
        if self.needs and getattr(traits, self.needs, None) is None:
            raise ValueError(
                f"executor {self.name!r} needs a policy with {self.needs}() (one that "
                f"generates its chunks by flow or diffusion: reactvla, diffusion); "
                f"{policy_name!r} has none")

    def reset(self) -> None:
        self._pending: tuple[int, int, np.ndarray] | None = None  # (ready at, origin, chunk)
        self._chunk: np.ndarray | None = None  # the newest chunk that arrived
        self._origin = 0  # ... the step of its observation
        self._arrived = 0  # ... the step it arrived at
        self._infeasible = 0
        self._horizons: list[int] = []  # s of each call, as resolved
        # per arrival that found a chunk before it: (that chunk, its origin, the new one's
        # origin, the new chunk, the step it arrived at), measured after the episode (stats)
        self._arrivals: list[tuple[np.ndarray, int, int, np.ndarray, int]] = []

    # The three calls of the loop; see the module's docstring.
    def wants(self, t: int, expected_delay: int) -> bool:
        raise NotImplementedError

    def infer(self, policy: Any, obs: dict, t: int, expected_delay: int) -> Any:
        return policy.infer(obs)

    def receive(self, chunk: np.ndarray, t: int, delay: int) -> None:
        self._pending = (t + delay, t, chunk)

    def action(self, t: int) -> np.ndarray | None:
        raise NotImplementedError

    def settle(self, t: int) -> None:
        """Take the pending chunk once step ``t`` reaches its ready step (``accept``);
        ``wants`` and ``action`` call this first wherever a chunk is pending, so a chunk
        ready at ``t`` counts at ``t`` for both."""
        pending = self._pending
        if pending is not None and t >= pending[0]:
            self._pending = None
            if self._chunk is not None:
                self._arrivals.append((self._chunk, self._origin, pending[1], pending[2], t))
            self.accept(pending[1], pending[2], t)

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        """A chunk computed at step ``origin`` is ready, at step ``t``: by default it
        becomes the newest chunk."""
        self._chunk, self._origin, self._arrived = chunk, origin, t

    def emit(self, t: int) -> np.ndarray | None:
        """The stale-action rule: the newest chunk's action meant for step ``t``, None
        where it has none (the robot holds)."""
        chunk = self._chunk
        if chunk is None:
            return None
        j = t - self._origin
        if 0 <= j < len(chunk):
            self.source, self.age = self._origin, j
            return chunk[j]
        return None

    def run(self, t: int, expected_delay: int) -> np.ndarray | None:
        """Called right after ``action(t)`` returned a command: the commands of steps
        ``t + 1``, ``t + 2``, ... as the rows of one array (a view of the chunk), each the one
        ``action`` would return at its step, with ``wants`` False at each, provided no new
        chunk arrives in between (the harness ends the run at the step a call in flight is
        ready); each comes from the chunk of step ``t``'s command, one step older than the
        one before. The harness then sends them without asking ``wants`` and ``action``
        step by step: the loop's cost per step is what the harness overhead counts. The
        default, None, says nothing: the harness asks every step. A subclass that changes
        ``wants``, ``action``, ``emit``, ``settle`` or ``accept`` loses the run it inherits
        (``runs_of``) unless it declares one again."""
        return None

    def _rows_until(self, t: int, end: int | None = None) -> np.ndarray | None:
        """The newest chunk's actions for the steps ``t + 1`` .. ``end - 1`` (``emit``'s;
        no ``end``: to the chunk's last), None where there are none; the run stops at the
        step a pending chunk is ready."""
        pending, chunk = self._pending, self._chunk
        if chunk is None:
            return None
        stop = len(chunk)
        if end is not None:
            stop = min(stop, end - self._origin)
        if pending is not None:
            stop = min(stop, pending[0] - self._origin)
        start = t + 1 - self._origin
        return chunk[start:stop] if stop > start >= 1 else None

    # ------------------------------------------------------------------ the counters

    def _measure(self) -> tuple[int, list[float]]:
        """Of each arrival (after the episode, from ``_arrivals``: the loop only records):
        whether the chunk before it covered every step of its delay (the calls it did not,
        ``feasible``), and over the delay's steps the distance between the new chunk's
        actions and those the old one executed then (for rtc, how closely it follows the
        frozen prefix): the mean distance of each arrival with such steps. The distances
        of all arrivals come from one array (a few NumPy calls for the episode: the harness
        overhead counts them)."""
        short, news, olds, counts = 0, [], [], []
        # the default rule inline (no call per arrival), an executor's own where it has one
        feasible = None if type(self).feasible is Executor.feasible else self.feasible
        for previous, before, origin, chunk, t in self._arrivals:
            end = before + len(previous)
            if (end < t) if feasible is None else not feasible(previous, before, origin, t):
                short += 1
            first = origin if origin > before else before
            last = t if t < end else end
            if last > first:
                news.append(chunk[first - origin:last - origin])
                olds.append(previous[first - before:last - before])
                counts.append(last - first)
        if not counts:
            return short, []
        new, old = np.concatenate(news), np.concatenate(olds)
        if new.ndim != 2:  # chunks of scalars, or of actions that are not flat
            new, old = new.reshape(len(new), -1), old.reshape(len(old), -1)
        gap = np.subtract(new, old, dtype=np.float64)
        distances = np.sqrt(np.einsum("ij,ij->i", gap, gap))
        # the mean over each arrival's steps: the sums from each one's first row
        starts = [0, *itertools.accumulate(counts[:-1])]
        return short, (np.add.reduceat(distances, starts) / counts).tolist()

    def feasible(self, previous: np.ndarray, previous_origin: int, origin: int,
                 t: int) -> bool:
        """Whether the chunk before covered the steps until this one arrived at ``t``."""
        return previous_origin + len(previous) >= t

    def horizon(self, s: Any, d_hat: int, length: int) -> int:
        """The execution horizon of the next call, resolved and recorded."""
        if s is None:
            value = length - d_hat
        elif s == "d":
            value = max(1, d_hat)
        else:
            value = s
        return value

    def stats(self) -> dict[str, Any]:
        """The episode's executor counters: calls whose chunk could not cover its share,
        the mean execution horizon over the calls, the mean prefix distance."""
        horizons = self._horizons
        short, means = self._measure()
        return {"infeasible_calls": self._infeasible + short,
                "execute_horizon": sum(horizons) / len(horizons) if horizons else None,
                "prefix_error_mean": sum(means) / len(means) if means else None}
