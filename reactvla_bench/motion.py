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
    its ``stack_commands``."""
    steps = len(commands)
    out: dict[str, Any] = dict.fromkeys(MOTION_METRICS)
    out["hold_steps"] = 0
    if steps == 0:
        return out
    source = np.asarray(sources, dtype=np.int64)
    held = source == -1
    hold_steps = int(np.count_nonzero(held))
    out["hold_steps"] = hold_steps
    out["hold_fraction"] = hold_steps / steps
    if source.min() < -1:
        return out  # which chunk sent what is unknown
    executed = ~held
    if period_s > 0:  # the chunks executed from: the sources but the hold's -1
        chunks = len(set(sources)) - (hold_steps > 0)
        out["effective_rate_hz"] = chunks / (steps * period_s)
    if hold_steps < steps:
        out["action_age_mean"] = float(
            np.asarray(ages, dtype=np.float64)[executed].sum() / (steps - hold_steps))
    values = stack_commands(commands)
    if values is None:
        return out  # commands of a space that is not an array (a dict action): none
    values = np.asarray(values if joints is None else values[:, list(joints)],
                        dtype=np.float64)
    # the chunk each step's command came from; a held step keeps the one before it (the
    # last executed step's source, carried forward; -1 before the first)
    index = np.where(executed, np.arange(steps), 0)
    np.maximum.accumulate(index, out=index)
    owner = np.where(executed[index], source[index], -1)
    change = np.flatnonzero((owner[1:] != owner[:-1]) & (owner[:-1] >= 0)) + 1
    if change.size:
        step = values[change] - values[change - 1]
        jumps = np.sqrt(np.einsum("ij,ij->i", step, step))
        out["boundary_jump_mean"] = float(jumps.sum()) / jumps.size
        out["boundary_jump_max"] = float(jumps.max())
    if steps >= 4 and period_s > 0:
        third = values[1:] - values[:-1]
        for _ in range(2):  # the third difference: the jerk times the period cubed
            third = third[1:] - third[:-1]
        out["jerk_rms"] = math.sqrt(float(np.vdot(third, third)) / third.size) / period_s ** 3
    return out
