"""What the commands of an episode say about its execution (docs/architecture.md, "Latency
and execution"), computed once after the episode from what the harness recorded each step:
the command sent, the origin of the chunk it came from (``source``, the step of the
observation the chunk was computed from), its age and whether the robot held.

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


def motion_metrics(commands: Sequence[Any] | np.ndarray, sources: Sequence[int],
                   ages: Sequence[float], period_s: float,
                   joints: Sequence[int] | None = None) -> dict[str, Any]:
    """The metrics above from per-step records: ``sources[t]`` is -1 where the robot held
    (``commands[t]`` is then the hold action), -2 where the executor does not say (one that
    sends its commands without ``Executor.emit``: the metrics of chunks are then None),
    ``ages[t]`` the executed action's age. ``commands``: the list the harness recorded, or
    its ``stack_commands``.

    The harness computes them after every episode, inside the overhead it is held to
    (``benchmarks/harness_overhead.py``): the per-step records are walked once in Python
    and the commands take six NumPy calls, each of which costs more than a Python step."""
    steps = len(commands)
    out: dict[str, Any] = dict.fromkeys(MOTION_METRICS)
    out["hold_steps"] = 0
    if steps == 0:
        return out
    sources = sources.tolist() if isinstance(sources, np.ndarray) else list(sources)
    hold_steps = sources.count(-1)
    out["hold_steps"] = hold_steps
    out["hold_fraction"] = hold_steps / steps
    if min(sources) < -1:
        return out  # which chunk sent what is unknown
    if period_s > 0:  # the chunks executed from: the sources but the hold's -1
        chunks = len(set(sources)) - (hold_steps > 0)
        out["effective_rate_hz"] = chunks / (steps * period_s)
    # one walk: the executed steps' ages, and the steps at which the command's chunk
    # changes (a held step keeps the chunk of the step before it)
    age_sum, owner, change = 0.0, -1, []
    for t, (source, age) in enumerate(zip(sources, ages, strict=True)):
        if source != -1:
            age_sum += age
            if source != owner:
                if owner >= 0:
                    change.append(t)
                owner = source
    if hold_steps < steps:
        out["action_age_mean"] = float(age_sum) / (steps - hold_steps)
    values = stack_commands(commands)
    if values is None:
        return out  # commands of a space that is not an array (a dict action): none
    if joints is not None:
        values = values[:, list(joints)]
    if steps < 2:
        return out
    # the first difference, in float64: the jumps are its rows at the changes, the jerk
    # its second difference
    first = np.subtract(values[1:], values[:-1], dtype=np.float64)
    if change:
        step = first[[t - 1 for t in change]]
        jumps = [math.sqrt(x) for x in np.einsum("ij,ij->i", step, step).tolist()]
        out["boundary_jump_mean"] = sum(jumps) / len(jumps)
        out["boundary_jump_max"] = max(jumps)
    if steps >= 4 and period_s > 0:
        third = np.diff(first, n=2, axis=0)  # the jerk times the period cubed
        out["jerk_rms"] = math.sqrt(float(np.vdot(third, third)) / third.size) / period_s ** 3
    return out
