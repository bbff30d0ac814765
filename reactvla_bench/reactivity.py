"""The reactivity leaderboard (``leaderboard --table reactivity``): score against latency,
per method and executor, from the rows of ``reactvla-bench sweep``.

For each env, method (policy, checkpoint, overrides) and executor, a curve: the score at
each fixed latency point (``ms:L`` or ``steps:D`` rows; other latency models are left out)
with its 95 % interval. The score is the suite's headline: the success rate (%) for a
suite whose leaderboard ranks by success, else the normalised return R / (T r_max)
(%) where the rows record it (RoboIMI), else the mean cumulative reward. Then

- **AUC**: the normalised area under the curve, (1 / L_max) * integral of the score over
  [0, L_max], by the trapezoid rule: the mean score over the latency range, in the score's
  units. The points of a sweep share their seeds, so it is computed per seed and its
  interval is the Student t interval of the per-seed areas (only seeds played at every
  point count); a curve that misses one of the table's points, or whose points are not
  evenly spaced (where the trapezoids would weigh some latencies more), has no area ("--");
- **Δ vs REF**: the per-seed paired difference against the reference executor (``async``
  unless told; at the same execution horizon ``s`` where the spec names one) of the same
  method, averaged over the latency points both played, with its paired-bootstrap 95 %
  interval (2,000 resamples, seed 0);
- **Budget**: the largest latency at which the mean score stays at or above 90 % of the
  method's **sync** score (of its own 0-latency point where the rows hold no sync score):
  the first crossing below that line, interpolated linearly between the points around it
  (">L_max" where it never crosses; "--" with an anchor of 0), with a seed-bootstrap 95 %
  interval;
- **Sync**: the method's score when the simulation waits for it (the ``sync`` executor).
  A latency can beat it: the executed actions differ (the committed ReactVLA async rows
  scored 37.0 at 50 ms against 23.9 in sync), so it is a reference, not a ceiling. A method
  measured in sync alone (the hold policy, a baseline) is a row of its own with that score.

Rows of executor version 1 (before the stale-action rule, ``results.legacy_version``) are
curves of their own, their executor marked "(v1)". ``reactivity_cells`` is the long form:
a row per (method, executor, latency) with the execution metrics of ``motion.py``.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .leaderboard import (
    HIGHER,
    LOWER,
    Cell,
    Column,
    Estimate,
    Row,
    Table,
    _mean,
    plain_text,
    score_column,
    short_names,
)
from .stats import paired_bootstrap, wilson_interval
from .summary import aggregate, aggregate_key, is_reference

BUDGET_SHARE = 0.9  # the budget: the score stays at or above 90 % of the sync score
BOOTSTRAP = 2000  # resamples of the budget's and the paired differences' intervals
REFERENCE = "async"  # the executor the others are compared with, by default
# the columns that say how time was simulated, and their values for a sync row
SYNC_TIMING = {"timing_mode": "sync", "executor": "sync", "latency_model": "",
               "latency_ms_fixed": "", "continue_chunk": ""}


@dataclass
class Point:
    latency: float  # in ``Curve.unit``
    values: dict[Any, float]  # episode (``_episode``: its seed, or task, state, seed) -> score

    def estimate(self, success: bool) -> Estimate:
        values = list(self.values.values())
        if success:
            wins = sum(1 for v in values if v > 0)
            low, high = wilson_interval(wins, len(values))
            return Estimate(100.0 * wins / len(values), len(values), 100.0 * low, 100.0 * high)
        return _mean(values)  # type: ignore[return-value]


@dataclass
class Curve:
    env_id: str
    method: str  # policy, checkpoint and overrides: the label without the timing
    policy: str
    executor: str
    reference: bool
    unit: str  # "ms" or "steps"
    success: bool  # the score is a success rate
    points: list[Point] = field(default_factory=list)  # by latency

    def means(self) -> list[float]:
        return [p.estimate(self.success).value for p in self.points]

    def uniform(self) -> bool:
        """Whether the points are evenly spaced (an area over them weighs each alike)."""
        gaps = [b.latency - a.latency for a, b in zip(self.points, self.points[1:],
                                                       strict=False)]
        return bool(gaps) and max(gaps) - min(gaps) <= 1e-9 * max(1.0, max(gaps))

    def seeds(self) -> list[int]:
        """The seeds played at every point."""
        return sorted(set.intersection(*(set(p.values) for p in self.points)))

    def scores(self, seed: int) -> list[float]:
        scale = 100.0 if self.success else 1.0
        return [scale * float(p.values[seed] > 0) if self.success else p.values[seed]
                for p in self.points]

    def auc(self) -> Estimate | None:
        """The normalised area under the curve, per seed, and its t interval (see the
        module's docstring); None for fewer than two points or uneven spacing."""
        if len(self.points) < 2 or not self.uniform():
            return None
        span = self.points[-1].latency - self.points[0].latency
        areas = []
        for seed in self.seeds():
            ys = self.scores(seed)
            area = sum((b.latency - a.latency) * (ya + yb) / 2 for a, b, ya, yb in
                       zip(self.points, self.points[1:], ys, ys[1:], strict=False))
            areas.append(area / span)
        return _mean(areas) if areas else None

    def budget(self, anchor: float | None = None) -> tuple[float | None, bool]:
        """(the latency budget, whether the curve never crosses: then the last latency),
        anchored to ``anchor`` (the sync score) or, without one, the 0-latency point."""
        return crossing([p.latency for p in self.points], self.means(), anchor)

    def budget_interval(self, anchor: Mapping[int, float] | None,
                        seed: int = 0) -> tuple[float, float] | None:
        """The 95 % seed-bootstrap interval of the budget: the seeds played at every point
        (and in sync, for an anchor given per seed) resampled together."""
        seeds = self.seeds()
        if anchor is not None:
            seeds = [s for s in seeds if s in anchor]
        if len(seeds) < 2:
            return None
        scale = 100.0 if self.success else 1.0
        table = np.array([self.scores(s) for s in seeds])
        anchors = None if anchor is None else np.array(
            [scale * float(anchor[s] > 0) if self.success else anchor[s] for s in seeds])
        latencies = [p.latency for p in self.points]
        rng = np.random.default_rng(seed)
        draws = []
        for _ in range(BOOTSTRAP):
            pick = rng.integers(len(seeds), size=len(seeds))
            value, _ = crossing(latencies, list(table[pick].mean(axis=0)),
                                None if anchors is None else float(anchors[pick].mean()))
            if value is not None:
                draws.append(value)
        if len(draws) < BOOTSTRAP // 2:
            return None
        low, high = np.percentile(draws, [2.5, 97.5])
        return float(low), float(high)


def crossing(latencies: Sequence[float], means: Sequence[float],
             anchor: float | None) -> tuple[float | None, bool]:
    """Where ``means`` over ``latencies`` first falls below 90 % of ``anchor`` (of the
    0-latency mean without one), interpolated; (the last latency, True) where it never
    does; None without an anchor above 0."""
    if not latencies:
        return None, False
    if anchor is None:
        if latencies[0] != 0:
            return None, False
        anchor = means[0]
    if anchor <= 0:
        return None, False
    line = BUDGET_SHARE * anchor
    if means[0] < line:
        return float(latencies[0]), False
    for a, b, ya, yb in zip(latencies, latencies[1:], means, means[1:], strict=False):
        if yb < line:  # crosses between a and b (ya >= line)
            return a + (ya - line) / (ya - yb) * (b - a), False
    return float(latencies[-1]), True


def _point_of(row: Mapping[str, str]) -> tuple[str, float] | None:
    kind, _, value = (row.get("latency_model") or "").partition(":")
    if kind in ("ms", "steps") and value:
        return kind, float(value)
    return None


def _episode(row: Mapping[str, str]) -> int | tuple[int, int, int]:
    """What pairs a row with its twins at the other points: its seed, or where the suite
    has tasks or initial states, (task, initial state, seed): the tasks of one
    env are one method, and their seeds repeat."""
    task, state = row.get("task_id") or "", row.get("init_state_id") or ""
    if not task and not state:
        return int(row["seed"])
    return int(task or -1), int(state or -1), int(row["seed"])


def _group_key(row: Mapping[str, str]) -> tuple:
    """What makes a method: the settings ``aggregate`` groups by, but the timing (the
    curves' axis)."""
    return aggregate_key({**row, **SYNC_TIMING})


def _method_labels(rows: Sequence[Mapping[str, str]]) -> dict[tuple, str]:
    """Each method's label (by ``_group_key``) as the other tables write it, without the
    timing; methods whose labels would coincide are told apart as ``aggregate`` does (a
    dynamic task played with and without its disturbance, for instance)."""
    first: dict[tuple, Mapping[str, str]] = {}
    for row in rows:
        first.setdefault(_group_key(row), {**row, **SYNC_TIMING})
    keys = list(first)  # aggregate keeps the same keys, in the same first-seen order
    return dict(zip(keys, (agg.method for agg in aggregate([first[k] for k in keys])),
                    strict=True))


def curves(rows: Sequence[Mapping[str, str]]) -> tuple[list[Curve], dict[tuple, Estimate]]:
    """The curves of ``rows`` and the sync scores by (env, method)."""
    found, sync, _, _ = _curves(rows)
    return found, sync


def executor_label(row: Mapping[str, str]) -> str:
    """A row's executor as the tables name it: its spec, "(v1)" after a row of executor
    version 1."""
    executor = row.get("executor") or "hold"
    return executor + (" (v1)" if row.get("executor_version") == "1" else "")


def _curves(rows: Sequence[Mapping[str, str]]):
    """The curves, the sync scores by (env, method), (policy, reference) by (env, method)
    of every method, and the sync scores per seed by (env, method)."""
    groups: dict[tuple, list[Mapping[str, str]]] = {}
    for row in rows:
        groups.setdefault(_group_key(row), []).append(row)
    labels = _method_labels(rows)
    result, sync, who, per_seed = [], {}, {}, {}
    for key, members in groups.items():
        env_id = members[0]["env_id"]
        method = labels[key]
        column, success = score_column(members)
        chosen = members[0].get("_metric")  # reactivity_table's metric, where it is given
        if chosen == "success":
            column, success = "success", True
        elif chosen == "return":
            column, success = "normalised_return", False
        scale = 100.0 if column == "normalised_return" else 1.0
        reference = is_reference(members[0]["policy"], members)
        who[(env_id, method)] = (members[0]["policy"], reference)

        def value(row: Mapping[str, str], success: bool = success, column: str = column,
                  scale: float = scale) -> float:
            if success:
                return float(int(row["success"]))
            text = row.get(column) or ""
            return scale * float(text) if text else 0.0  # an error row scores nothing

        waited = [row for row in members if (row.get("timing_mode") or "sync") == "sync"]
        if waited:
            sync[(env_id, method)] = Point(0.0, {i: value(row) for i, row in
                                                 enumerate(waited)}).estimate(success)
            per_seed[(env_id, method)] = {_episode(row): value(row) for row in waited}
        by_executor: dict[tuple[str, str], dict[float, dict[int, float]]] = {}
        for row in members:
            executor = executor_label(row)
            found = _point_of(row)
            if found is None:
                continue
            unit, latency = found
            by_executor.setdefault((executor, unit), {}).setdefault(latency, {})[
                _episode(row)] = value(row)
        for (executor, unit), points in by_executor.items():
            result.append(Curve(env_id, method, members[0]["policy"], executor, reference,
                                unit, success,
                                [Point(latency, points[latency]) for latency in sorted(points)]))
    return result, sync, who, per_seed


def _unit_label(latency: float, unit: str) -> str:
    return f"{latency:g} ms" if unit == "ms" else f"{latency:g} st"


def reference_of(curve: Curve, found: Sequence[Curve], reference: str) -> Curve | None:
    """The curve of the reference executor for ``curve``: the same env, method and unit,
    the reference's name with the same execution horizon ``s`` where ``curve`` names one
    (``rtc:s=d`` against ``async:s=d``), else the reference's plain spec; None for the
    reference itself."""
    name, _, options = curve.executor.partition(":")
    if name == reference.partition(":")[0] and ":" not in reference:
        return None
    horizon = [o for o in options.split(",") if o.startswith(("s=", "horizon="))]
    suffix = " (v1)" if curve.executor.endswith(" (v1)") else ""
    wanted = [f"{reference}:{horizon[0].removesuffix(suffix)}{suffix}"] if horizon else []
    wanted.append(reference + suffix)
    peers = {c.executor: c for c in found if (c.env_id, c.method, c.unit) ==
             (curve.env_id, curve.method, curve.unit)}
    for spec in wanted:
        if spec in peers and peers[spec] is not curve:
            return peers[spec]
    return None


def paired_difference(curve: Curve, other: Curve, seed: int = 0) -> Estimate | None:
    """The mean over the shared latency points of the per-seed difference curve - other,
    with its paired-bootstrap 95 % interval."""
    mine = {p.latency: p for p in curve.points}
    theirs = {p.latency: p for p in other.points}
    shared = sorted(set(mine) & set(theirs))
    if not shared:
        return None
    seeds = sorted(set.intersection(*(set(mine[x].values) & set(theirs[x].values)
                                      for x in shared)))
    if not seeds:
        return None
    scale = 100.0 if curve.success else 1.0

    def score(point: Point, s: int) -> float:
        value = point.values[s]
        return scale * float(value > 0) if curve.success else value

    differences = np.array([np.mean([score(mine[x], s) - score(theirs[x], s)
                                     for x in shared]) for s in seeds])
    low, high = paired_bootstrap(differences, seed, BOOTSTRAP)
    return Estimate(float(differences.mean()), len(seeds), low, high)


def reactivity_table(rows: Sequence[Mapping[str, str]], reference: str = REFERENCE,
                     metric: str = "auto") -> Table:
    """The table of the module's docstring; ``metric`` "success" scores success wherever
    the rows record it, "return" the normalised return, "auto" the suite's headline."""
    if metric not in ("auto", "success", "return"):
        raise ValueError(f"--metric must be auto, success or return, got {metric!r}")
    if metric != "auto":
        rows = [{**row, "_metric": metric} for row in rows]
    found, sync, who, per_seed = _curves(rows)
    if not found:
        raise ValueError("no sweep rows: the reactivity table needs rows of fixed latencies "
                         "(reactvla-bench sweep --latency-ms ... or --delay-steps ...)")
    points = sorted({(c.unit, p.latency) for c in found for p in c.points},
                    key=lambda item: (item[0] != "ms", item[1]))
    success = all(c.success for c in found)
    what = "Success (%)" if success else ("Norm. return (%)" if all(
        score_column([r for r in rows if r["env_id"] == c.env_id])[0] == "normalised_return"
        for c in found) else "Reward")
    columns = [Column("Method", None), Column("Env", None, group=True),
               Column("Executor", None)]
    has_sync = bool(sync)
    columns += [Column("Sync", HIGHER, 1)] if has_sync else []
    columns += [Column(_unit_label(latency, unit), HIGHER, 1) for unit, latency in points]
    units = {c.unit for c in found}
    # methods measured in sync alone (the hold policy, a baseline): a row with their score
    curved = {(c.env_id, c.method) for c in found}
    waiting = [(env_id, method, estimate) for (env_id, method), estimate in sync.items()
               if (env_id, method) not in curved]
    sync_policies = {method: who[(env_id, method)][0] for env_id, method, _ in waiting}
    sync_references = {(env_id, method): who[(env_id, method)][1]
                       for env_id, method, _ in waiting}
    columns += [Column("AUC", HIGHER, 1), Column(f"Δ vs {reference}", HIGHER, 1),
                Column("Budget (ms)" if units == {"ms"} else "Budget", HIGHER, 0)]
    policies = {c.method: c.policy for c in found}
    policies.update(sync_policies)
    names = short_names(policies)
    table_rows = []
    for curve in sorted(found, key=lambda c: (c.env_id, c.reference, c.method, c.executor)):
        by_point = {(curve.unit, p.latency): p.estimate(curve.success) for p in curve.points}
        executor = curve.executor + (" (steps)" if curve.unit == "steps" and len(units) > 1
                                     else "")
        cells: list[Cell] = [curve.env_id, executor]
        anchor = sync.get((curve.env_id, curve.method))
        cells += [anchor] if has_sync else []
        cells += [by_point.get(point) for point in points]
        # areas compare only over the same range: a curve missing a point has none
        complete = all(point in by_point for point in points if point[0] == curve.unit)
        cells.append(curve.auc() if complete else None)
        peer = reference_of(curve, found, reference)
        cells.append(None if peer is None else paired_difference(curve, peer))
        budget, beyond = curve.budget(None if anchor is None else anchor.value)
        unit = "" if len(units) == 1 else " ms" if curve.unit == "ms" else " steps"
        if budget is None or beyond:
            cells.append(None if budget is None else f">{budget:g}{unit}")
        else:
            interval = curve.budget_interval(per_seed.get((curve.env_id, curve.method)))
            cells.append(Estimate(float(budget), len(curve.seeds()), *interval)
                         if interval else float(budget))
        # the legend maps the short name to the method; the executor has its own column
        table_rows.append(Row(names[curve.method], curve.method, curve.reference, cells))
    for env_id, method, estimate in waiting:
        cells = [env_id, "sync", estimate] + [None] * (len(columns) - 4)
        table_rows.append(Row(names[method], method, sync_references[(env_id, method)],
                              cells))
    notes = [f"Cells: {what.lower()} at each simulated latency (ms; 'st': control steps), "
             "95% intervals in the HTML and CSV formats (Wilson for success, Student t "
             "otherwise), every latency on the same seeds. AUC: the normalised area under "
             "the score-against-latency curve (the mean score over the latency range), per "
             "seed, with a t interval; none over unevenly spaced points. "
             f"Δ vs {reference}: the per-seed paired difference against the {reference} "
             "executor of the same method (at the same execution horizon s), averaged over "
             "the latency points, with a paired-bootstrap interval. Budget: the largest "
             "latency (ms or steps) at which the mean score stays at or above "
             f"{BUDGET_SHARE:.0%} of the method's sync score (its 0-latency score where it "
             "has no sync rows), interpolated linearly, with a seed-bootstrap interval. "
             "Sync: the score when the simulation waits for the policy."]
    if any(c.executor.endswith(" (v1)") for c in found):
        notes.append("Executors marked (v1) are rows of executor version 1, before the "
                     "stale-action rule: their hold and async rows ran stale actions where "
                     "d > H, their rtc rows are hard masking, and they planned with the "
                     "true delay.")
    return Table(f"Reactivity: {what.lower()} against simulated inference latency, per "
                 "method and executor.", columns, table_rows, notes)


def _numbers(rows: Sequence[Mapping[str, str]], column: str) -> list[float]:
    return [float(row[column]) for row in rows if row.get(column)]


def reactivity_cells(rows: Sequence[Mapping[str, str]], reference: str = REFERENCE) -> Table:
    """The long form of the reactivity table: a row per (method, executor, latency point)
    with the success rate (Wilson), the paired difference in success against the reference
    executor at the same point (and s), the time to success (the restricted mean of
    min(steps to success, steps played), a t interval), and the execution metrics of
    ``motion.py`` (means over the episodes), the reaction time (median over the episodes
    that reacted, and how many did not) and the share of episodes with an infeasible call."""
    found, _, _, _ = _curves(rows)
    if not found:
        raise ValueError("no sweep rows: the reactivity table needs rows of fixed latencies "
                         "(reactvla-bench sweep --latency-ms ... or --delay-steps ...)")
    cells_of: dict[tuple, list[Mapping[str, str]]] = {}
    methods = {c.method: c for c in found}
    labels = _method_labels(rows)
    for row in rows:
        point = _point_of(row)
        if point is None:
            continue
        key = (row["env_id"], labels[_group_key(row)], executor_label(row), point)
        cells_of.setdefault(key, []).append(row)
    columns = [Column("Method", None), Column("Env", None, group=True),
               Column("Executor", None), Column("Delay", None), Column("Success (%)", HIGHER, 1),
               Column(f"Δ vs {reference}", HIGHER, 1), Column("Steps to success", LOWER, 0),
               Column("Hold (%)", LOWER, 1), Column("Rate (Hz)", HIGHER, 1),
               Column("Age (steps)", LOWER, 1), Column("Jump", LOWER, 3),
               Column("Jerk", LOWER, 0), Column("Reaction (steps)", LOWER, 0),
               Column("Prefix err.", LOWER, 3), Column("Infeasible (%)", LOWER, 0)]
    names = short_names({c.method: c.policy for c in found})
    table_rows = []
    for (env_id, method, executor, (unit, latency)), members in sorted(cells_of.items()):
        curve = next((c for c in found if (c.env_id, c.method, c.executor, c.unit) ==
                      (env_id, method, executor, unit)), None)
        if curve is None or method not in methods:
            continue
        wins = sum(int(row["success"]) for row in members)
        low, high = wilson_interval(wins, len(members))
        success = Estimate(100.0 * wins / len(members), len(members), 100.0 * low,
                           100.0 * high)
        delta = None
        peer = reference_of(curve, found, reference)
        if peer is not None:
            mine = next(p for p in curve.points if p.latency == latency)
            theirs = next((p for p in peer.points if p.latency == latency), None)
            if theirs is not None:
                seeds = sorted(set(mine.values) & set(theirs.values))
                differences = np.array([100.0 * (float(mine.values[s] > 0) -
                                                 float(theirs.values[s] > 0))
                                        for s in seeds])
                if seeds:
                    delta = Estimate(float(differences.mean()), len(seeds),
                                     *paired_bootstrap(differences, 0, BOOTSTRAP))
        to_success = _mean([float(row["steps_to_success"] or row["steps"])
                            for row in members])
        reacted = _numbers(members, "reaction_steps")
        # "never": the suite measured it and the commands did not turn (reacted = 0); a
        # row that leaves it empty (a suite that cannot tell, an older row) is unknown
        missed = sum(1 for row in members if row.get("reacted") == "0")
        reaction: Cell = None
        if reacted or missed:
            reaction = (f"{float(np.median(reacted)):.0f}" if reacted else "--") + \
                (f" ({missed} never)" if missed else "")
        infeasible = 100.0 * sum(1 for row in members if (row.get("infeasible_calls") or
                                                          "0") != "0") / len(members)
        cells: list[Cell] = [
            env_id, executor, _unit_label(latency, unit), success, delta, to_success,
            _scaled(_numbers(members, "hold_fraction"), 100.0),
            _scaled(_numbers(members, "effective_rate_hz")),
            _scaled(_numbers(members, "action_age_mean")),
            _scaled(_numbers(members, "boundary_jump_mean")),
            _scaled(_numbers(members, "jerk_rms")), reaction,
            _scaled(_numbers(members, "prefix_error_mean")), infeasible]
        table_rows.append(Row(names[method], method, curve.reference, cells))
    notes = ["A row per method, executor and delay. Success with its Wilson interval; "
             f"Δ vs {reference}: the per-seed paired difference in success (points) against "
             f"the {reference} executor at the same delay and execution horizon, with a "
             "paired-bootstrap interval. Steps to success: the restricted mean of min(steps "
             "to success, steps played). Hold: the share of steps with no command; Rate: "
             "chunks executed per simulated second; Age: the executed actions' mean age in "
             "control steps; Jump: the command's mean jump where its chunk changes; Jerk: "
             "the RMS jerk of the commanded joints (per s^3); Reaction: the median control "
             "steps from the disturbance until the commands turn towards it (and the "
             "episodes where they never did), empty where the suite does not measure it; "
             "Prefix err.: the mean distance between a "
             "new chunk and the old one over the delay; Infeasible: the episodes with a "
             "call whose chunk could not cover its share (d > H - s)."]
    return Table("Reactivity, per cell: success, the paired difference against the "
                 "reference executor, and the execution metrics.", columns, table_rows, notes)


def _scaled(values: Sequence[float], scale: float = 1.0) -> Estimate | None:
    return _mean([scale * value for value in values]) if values else None


def plot(rows: Sequence[Mapping[str, str]], path: str | Path | io.BytesIO) -> None:
    """Score against latency, a panel per env and unit, a curve per (method, executor)
    with its 95 % band; a method keeps its colour, an executor its line style; a dotted
    line marks a method's sync score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    found, sync = curves(rows)
    if not found:
        raise ValueError("no sweep rows to plot")
    panels: dict[tuple[str, str], list[Curve]] = {}
    for curve in found:
        panels.setdefault((curve.env_id, curve.unit), []).append(curve)
    methods = list(dict.fromkeys(c.method for c in found))
    executors = list(dict.fromkeys(c.executor for c in found))
    styles = ["-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1))]
    markers = "osD^vP*X"
    columns = min(2, len(panels))
    grid_rows = math.ceil(len(panels) / columns)
    figure, axes = plt.subplots(grid_rows, columns, figsize=(6.5 * columns, 4.5 * grid_rows),
                                squeeze=False)
    flat = list(axes.ravel())
    for axis, ((env_id, unit), members) in zip(flat, sorted(panels.items()), strict=False):
        for curve in members:
            estimates = [p.estimate(curve.success) for p in curve.points]
            xs = [p.latency for p in curve.points]
            colour = f"C{methods.index(curve.method) % 10}"
            style = styles[executors.index(curve.executor) % len(styles)]
            marker = markers[executors.index(curve.executor) % len(markers)]
            axis.plot(xs, [e.value for e in estimates], color=colour, linestyle=style,
                      marker=marker, markersize=4,
                      label=f"{curve.method}{' (ref.)' if curve.reference else ''} "
                            f"[{curve.executor}]")
            if all(e.low is not None for e in estimates):
                axis.fill_between(xs, [e.low for e in estimates], [e.high for e in estimates],
                                  color=colour, alpha=0.12, linewidth=0)
        for method in dict.fromkeys(c.method for c in members):
            waited = sync.get((env_id, method))
            if waited is not None:  # the score when the simulation waits: a ceiling
                axis.axhline(waited.value, color=f"C{methods.index(method) % 10}",
                             linewidth=0.8, alpha=0.6, linestyle=(0, (1, 2)))
        plain_text([axis.set_title(env_id)])  # names from the files: no mathtext
        axis.set_xlabel("simulated inference latency (ms)" if unit == "ms"
                        else "simulated delay (control steps)")
        success = all(c.success for c in members)
        normalised = not success and all(c.points and max(c.means()) <= 100.0 for c in members)
        axis.set_ylabel("success (%)" if success else
                        "normalised return (%)" if normalised else "reward")
        if success or normalised:
            axis.set_ylim(-3, 103)
        axis.grid(True, alpha=0.3)
    for axis in flat[len(panels):]:
        axis.set_visible(False)
    handles = {label: handle for axis in flat
               for handle, label in zip(*axis.get_legend_handles_labels(), strict=True)}
    legend = figure.legend(handles.values(), handles.keys(), loc="lower center", fontsize=7,
                           ncol=min(3, len(handles)), frameon=False)
    plain_text(legend.get_texts())
    legend_rows = math.ceil(len(handles) / 3)
    figure.tight_layout(rect=(0, min(0.45, 0.035 * legend_rows / grid_rows + 0.02), 1, 1))
    figure.savefig(path, dpi=120, format="png" if isinstance(path, io.BytesIO) else None)
    plt.close(figure)


def plot_png(rows: Sequence[Mapping[str, str]]) -> bytes:
    buffer = io.BytesIO()
    plot(rows, buffer)
    return buffer.getvalue()
