"""What the commands of an episode say about its execution (docs/architecture.md, "Latency
and execution"), computed once after the episode from what the harness recorded: the
commands sent, the origin of the chunk they came from (``source``, the step of the
observation the chunk was computed from), their age and whether the robot held, one record
per step the executor was asked about and one per run (``episode_commands``).

- ``hold_fraction``: steps with no command from the executor (the robot held), of all;
- ``effective_rate_hz``: chunks that had at least one action executed, per simulated second;
- ``action_age_mean``: the mean age, in control steps, of the executed actions (t - origin;
  for a merged action, the weighted mean of its predictions' ages);
- ``boundary_jump_mean`` / ``_max``: the distance ||a_t - a_{t-1}||_2 over the commanded
  joints at the steps where the command's chunk changes (a held step keeps its chunk's), the
  discontinuity RTC sets out to remove (Black et al. 2025, sec. 1);
- ``jerk_rms``: the root mean square, over steps and joints, of the commanded joints' third
  difference divided by the control period cubed (units of the command per s^3: rad/s^3 for
  joint targets).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

MOTION_METRICS = ("hold_steps", "hold_fraction", "effective_rate_hz", "action_age_mean",
                  "boundary_jump_mean", "boundary_jump_max", "jerk_rms")


def stack_commands(commands: Sequence[Any]) -> np.ndarray | None:
    """The commands of an episode as one (steps, n) array (n: an action's values, flat), or
    None for commands that are not arrays of one size (a dict action). The harness stacks
    once and hands the array to the motion metrics and to the suite's reaction time: one
    concatenation of the flat actions costs a fraction of ``np.asarray`` on the list."""
    if isinstance(commands, np.ndarray):
        return commands.reshape(len(commands), -1)
    steps = len(commands)
    if steps == 0:
        return None
    try:
        first = np.asarray(commands[0])
        if first.ndim == 1:
            flat = np.concatenate(commands)
        else:
            flat = np.concatenate([np.asarray(command).reshape(-1) for command in commands])
    except (TypeError, ValueError):
        return None  # not arrays, or not of one number of dimensions
    if flat.dtype == object or flat.size != steps * first.size:
        return None  # arrays of different sizes
    return flat.reshape(steps, -1)


def episode_commands(records: Sequence[tuple[Any, int, int, float]]) -> tuple[Any, tuple]:
    """The commands and runs of an episode from the harness's records, one per run of
    steps: ``(rows, n, source, age)``, ``n = 0`` for one command (``rows`` is the command),
    else the ``n`` commands ``rows[:n]`` of consecutive steps, all from the chunk of origin
    ``source``, the first at age ``age`` and each next one step older (an executor's run).
    Returns the commands (``stack_commands``'s array, or a list where they are not arrays
    of one size) and the runs ``(counts, sources, ages)`` of ``run_metrics``."""
    if not records:
        return [], ((), (), ())
    rows, counts, sources, ages = zip(*records, strict=True)
    # each record's number of steps: 1 for one command
    lengths = (1,) * len(counts) if not any(counts) else [n or 1 for n in counts]
    runs, steps = (lengths, sources, ages), sum(lengths)
    try:  # one concatenation of the flat commands: actions that are arrays of one size
        first = rows[0] if counts[0] == 0 else rows[0][0]
        # axis=None flattens each piece itself; a run is cut only where it was cut short
        flat = np.concatenate(rows if not any(counts) else
                              [command if n == 0 or n == len(command) else command[:n]
                               for command, n in zip(rows, counts, strict=True)], axis=None)
        if flat.dtype != object and flat.size == steps * np.size(first):
            return flat.reshape(steps, -1), runs
    except (AttributeError, TypeError, ValueError):
        pass  # commands that are not arrays (a dict action), or of different sizes
    commands: list[Any] = []
    for command, n in zip(rows, counts, strict=True):
        if n == 0:
            commands.append(command)
        else:
            commands.extend(command[:n])
    stacked = stack_commands(commands)
    return (commands if stacked is None else stacked), runs


def motion_metrics(commands: Sequence[Any] | np.ndarray, sources: Sequence[int],
                   ages: Sequence[float], period_s: float,
                   joints: Sequence[int] | None = None) -> dict[str, Any]:
    """The metrics above from per-step records: ``sources[t]`` is -1 where the robot held
    (``commands[t]`` is then the hold action), -2 where the executor does not say (one that
    sends its commands without ``Executor.emit``: the metrics of chunks are then None),
    ``ages[t]`` the executed action's age. ``commands``: a list of actions, or their
    ``stack_commands``. (``run_metrics`` with a run per step.)"""
    if isinstance(sources, np.ndarray):
        sources = sources.tolist()
    if len(sources) != len(ages):
        raise ValueError(f"{len(sources)} sources for {len(ages)} ages")
    return run_metrics(commands, ([1] * len(sources), sources, ages), period_s, joints)


def run_metrics(commands: Sequence[Any] | np.ndarray,
                runs: tuple[Sequence[int], Sequence[int], Sequence[float]], period_s: float,
                joints: Sequence[int] | None = None) -> dict[str, Any]:
    """The metrics above from runs of steps, ``runs = (counts, sources, ages)``: run ``i``
    is ``counts[i]`` >= 1 consecutive steps whose commands came from the chunk of origin
    ``sources[i]`` (-1: the robot held; -2: the executor does not say, one that sends
    without ``Executor.emit``: the metrics of chunks are then None), the first at age
    ``ages[i]``, each next one step older (a run of one step may have any age: a merged
    action's weighted one).
    ``commands``: one per step.

    The harness computes them after every episode, inside the overhead it is held to
    (``benchmarks/harness_overhead.py``): its records are runs (an executor's run is one),
    walked once in Python, and the commands take six NumPy calls, each of which costs
    more than a Python step."""
    steps = len(commands)
    out: dict[str, Any] = dict.fromkeys(MOTION_METRICS)
    out["hold_steps"] = 0
    if steps == 0:
        return out
    # one walk: the held steps, the executed steps' ages, the chunks executed from and the
    # steps at which the command's chunk changes (a held step keeps the chunk of the step
    # before it)
    hold_steps, age_sum, owner, change, t, known = 0, 0.0, -1, [], 0, True
    chunks: set[int] = set()
    for n, source, age in zip(*runs, strict=True):
        if source == -1:
            hold_steps += n
        elif source < -1:
            known = False
        else:
            # ages age, age + 1, ..., age + n - 1
            age_sum += age if n == 1 else n * age + n * (n - 1) / 2
            if source != owner:
                chunks.add(source)
                if owner >= 0:
                    change.append(t)
                owner = source
        t += n
    out["hold_steps"] = hold_steps
    out["hold_fraction"] = hold_steps / steps
    if not known:
        return out  # which chunk sent what is unknown
    if period_s > 0:  # chunks with at least one action executed, per simulated second
        out["effective_rate_hz"] = len(chunks) / (steps * period_s)
    if hold_steps < steps:
        out["action_age_mean"] = float(age_sum) / (steps - hold_steps)
    values = stack_commands(commands)
    if values is None:
        return out  # commands of a space that is not an array (a dict action): none
    if joints is not None:
        values = values.take(_index(tuple(joints)), axis=1)
    if steps < 2:
        return out
    # the first difference, in float64: the jumps are its rows at the changes, the jerk
    # its second difference
    first = np.subtract(values[1:], values[:-1], dtype=np.float64)
    if change:
        step = first.take([t - 1 for t in change], axis=0)
        jumps = [math.sqrt(x) for x in np.einsum("ij,ij->i", step, step).tolist()]
        out["boundary_jump_mean"] = sum(jumps) / len(jumps)
        out["boundary_jump_max"] = max(jumps)
    if steps >= 4 and period_s > 0:
        second = first[1:] - first[:-1]  # np.diff's, without its checks
        third = second[1:] - second[:-1]  # the jerk times the period cubed
        out["jerk_rms"] = math.sqrt(float(np.vdot(third, third)) / third.size) / period_s ** 3
    return out


@functools.lru_cache(maxsize=64)
def _index(joints: tuple[int, ...]) -> np.ndarray:
    """``joints`` as an index array, made once per tuple (a suite's are fixed)."""
    return np.array(joints, dtype=np.intp)
