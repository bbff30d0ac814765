"""Paired comparison of two methods evaluated on the same seeds (``reactvla-bench compare``),
and the aggregate over tasks.

A method is the rows of one policy, optionally narrowed to the checkpoints whose path
matches a glob (``reactvla@ck/*/reactvla-state-*``): its training seeds, one checkpoint
each. Rows with an error are left out and counted. Per env:

- **units**: A's and B's episodes are paired by (replicate, seed), where the replicate is a
  checkpoint's rank among its method's checkpoints (sorted by path), so the i-th training
  seed of A meets the i-th of B on every evaluation seed. Only units both methods played
  count;
- **score difference**: the mean of A - B over the units with its 95 % paired bootstrap
  interval (percentile method, ``scipy.stats.bootstrap``); the score is the normalised
  return (%) where the rows record it (RoboIMI), else the cumulative reward;
- **McNemar's exact test** on success over the same units: b units where only A succeeds,
  c where only B does, p = the two-sided binomial test of b in b + c at 1/2
  (``scipy.stats.binomtest``); 1 where no unit is discordant;
- **probability of improvement** P(A > B) + 1/2 P(A = B) over the two methods' episode
  scores, the Mann-Whitney statistic U / (n m) as rliable computes it (Agarwal et al. 2021),
  with a bootstrap interval.

**Aggregate over tasks** (rliable's interquartile mean): per method, a score matrix of runs
by tasks, the tasks being the envs of the files (and the task ids of an env of several
tasks, 40 say), the runs its checkpoints (or its episodes, where it has a single
checkpoint: said in the output), each entry the run's mean score on the task (success in %
for a suite ranked by success, else the score above). The IQM is the 25 % trimmed mean of
all entries (``scipy.stats.trim_mean``); its interval resamples the runs within each task
(the stratified bootstrap), and so does that of the mean probability of improvement.
"""

from __future__ import annotations

import fnmatch
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from . import stats
from .leaderboard import md_escape, score_column
from .summary import kwargs_label, timing_label, training_label

RESAMPLES = 10_000


@dataclass(frozen=True)
class Selector:
    policy: str
    checkpoints: str | None = None  # a glob over the checkpoint path
    # the policy overrides its rows were run with, exactly ({}: none); None: any
    kwargs: dict | None = None

    @classmethod
    def parse(cls, text: str) -> Selector:
        policy, _, glob = text.partition("@")
        if not policy:
            raise ValueError(f"method {text!r}: name a policy, e.g. reactvla or reactvla@GLOB")
        return cls(policy, glob or None)

    def __str__(self) -> str:
        text = self.policy + (f"@{self.checkpoints}" if self.checkpoints else "")
        if self.kwargs is not None:
            text += " (" + (", ".join(f"{k}={v}" for k, v in self.kwargs.items())
                            or "no overrides") + ")"
        return text

    def matches(self, row: Mapping[str, str]) -> bool:
        if row["policy"] != self.policy:
            return False
        if self.kwargs is not None:
            try:
                if json.loads(row.get("policy_kwargs") or "{}") != self.kwargs:
                    return False
            except json.JSONDecodeError:
                return False
        return self.checkpoints is None or fnmatch.fnmatch(row.get("checkpoint") or "",
                                                           self.checkpoints)


def score_of(row: Mapping[str, str], column: str) -> float:
    """The row's score in the units of ``column`` (``leaderboard.score_column``): success and
    the normalised return in %, the cumulative reward as it is."""
    if column == "success":
        return 100.0 * int(row["success"])
    if column == "normalised_return":
        return 100.0 * float(row["normalised_return"])
    return float(row["cumulative_reward"])


SCORE_NAMES = {"success": "success (%)", "normalised_return": "normalised return (%)",
               "cumulative_reward": "cumulative reward"}


@dataclass
class Method:
    """The usable rows of one method on one env, by unit (replicate, seed, task)."""
    selector: Selector
    units: dict[tuple[int, int, str], Mapping[str, str]]
    checkpoints: list[str]
    errors: int


def method_rows(rows: Sequence[Mapping[str, str]], selector: Selector, env_id: str) -> Method:
    chosen = [row for row in rows if row["env_id"] == env_id and selector.matches(row)]
    settings = {(kwargs_label(row), timing_label(row), row.get("max_steps") or "",
                 row.get("protocol") or "") for row in chosen}
    if len(settings) > 1:
        listed = "; ".join(" / ".join(part or "-" for part in s) for s in sorted(settings))
        raise ValueError(f"{selector} on {env_id} matches rows of several settings ({listed}):"
                         f" narrow it with @GLOB or --a-kwargs/--b-kwargs, or split the files")
    checkpoints = sorted({row.get("checkpoint") or "" for row in chosen})
    rank = {path: i for i, path in enumerate(checkpoints)}
    units, errors = {}, 0
    for row in chosen:
        if row.get("error") or not row.get("cumulative_reward"):
            errors += 1
            continue
        units[(rank[row.get("checkpoint") or ""], int(row["seed"]), row.get("task_id") or "")] \
            = row
    return Method(selector, units, checkpoints, errors)


def bootstrap_interval(samples: tuple, statistic, value: float, seed: int,
                       batch: int | None = None) -> tuple[float, float]:
    """``stats.bootstrap_interval`` with this module's ``RESAMPLES`` (``--resamples``)."""
    return stats.bootstrap_interval(samples, statistic, value, seed, batch, RESAMPLES)


def paired_bootstrap(differences: np.ndarray, seed: int) -> tuple[float, float]:
    return stats.paired_bootstrap(differences, seed, RESAMPLES)


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> tuple[int, int, float]:
    """(b, c, two-sided exact p) of paired successes ``a`` and ``b``."""
    from scipy import stats

    only_a = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    only_b = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    if only_a + only_b == 0:
        return 0, 0, 1.0
    return only_a, only_b, float(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue)


def probability_of_improvement(x, y, axis: int = -1):
    """P(X > Y) + 1/2 P(X = Y) over all pairs of the two samples (vectorised over leading
    axes, as scipy's bootstrap calls it)."""
    x, y = np.moveaxis(np.asarray(x, float), axis, -1), np.moveaxis(np.asarray(y, float),
                                                                     axis, -1)
    greater = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    ties = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return greater + 0.5 * ties


def poi_interval(x: np.ndarray, y: np.ndarray, seed: int) -> tuple[float, float]:
    value = float(probability_of_improvement(x, y))
    if min(x.size, y.size) < 2:
        return value, value
    return bootstrap_interval((x, y), probability_of_improvement, value, seed, batch=200)


@dataclass
class Comparison:
    env_id: str
    score: str
    units: int
    a_mean: float
    b_mean: float
    difference: float
    difference_ci: tuple[float, float]
    a_successes: int
    b_successes: int
    discordant: tuple[int, int]
    mcnemar_p: float
    poi: float
    poi_ci: tuple[float, float]
    a_errors: int
    b_errors: int


def compare_env(rows: Sequence[Mapping[str, str]], a: Selector, b: Selector, env_id: str,
                seed: int = 0) -> Comparison | None:
    first, second = method_rows(rows, a, env_id), method_rows(rows, b, env_id)
    shared = sorted(set(first.units) & set(second.units))
    if not shared:
        return None
    rows_a = [first.units[u] for u in shared]
    rows_b = [second.units[u] for u in shared]
    column, _ = score_column(rows_a + rows_b)
    x = np.array([score_of(r, column) for r in rows_a])
    y = np.array([score_of(r, column) for r in rows_b])
    success_a = [bool(int(r["success"])) for r in rows_a]
    success_b = [bool(int(r["success"])) for r in rows_b]
    only_a, only_b, p = mcnemar_exact(success_a, success_b)
    return Comparison(
        env_id=env_id, score=SCORE_NAMES[column], units=len(shared),
        a_mean=float(x.mean()), b_mean=float(y.mean()), difference=float((x - y).mean()),
        difference_ci=paired_bootstrap(x - y, seed), a_successes=sum(success_a),
        b_successes=sum(success_b), discordant=(only_a, only_b), mcnemar_p=p,
        poi=float(probability_of_improvement(x, y)), poi_ci=poi_interval(x, y, seed),
        a_errors=first.errors, b_errors=second.errors)


# ------------------------------------------------------------------- aggregate over tasks

@dataclass
class Aggregated:
    selector: Selector
    tasks: int
    runs: str  # "checkpoints" or "episodes"
    iqm: float
    iqm_ci: tuple[float, float]


def task_scores(rows: Sequence[Mapping[str, str]], selector: Selector,
                envs: Sequence[str]) -> tuple[dict[str, np.ndarray], str]:
    """Per task (env, or env/task id), the runs' mean scores. On a task where the method has
    several checkpoints a run is a checkpoint, else an episode; the label says which."""
    chosen = [row for row in rows if row["env_id"] in envs and selector.matches(row)
              and not row.get("error") and row.get("cumulative_reward")]
    columns = {env: score_column([r for r in chosen if r["env_id"] == env])[0] for env in envs}
    by_task: dict[str, list[Mapping[str, str]]] = {}
    for row in chosen:
        task = row["env_id"] + (f"/{row['task_id']}" if row.get("task_id") else "")
        by_task.setdefault(task, []).append(row)
    scores, kinds = {}, set()
    for task, members in sorted(by_task.items()):
        by_checkpoint = len({row.get("checkpoint") or "" for row in members}) > 1
        kinds.add("checkpoints" if by_checkpoint else "episodes")
        runs: dict[str, list[float]] = {}
        for i, row in enumerate(members):
            run = (row.get("checkpoint") or "") if by_checkpoint else str(i)
            runs.setdefault(run, []).append(score_of(row, columns[row["env_id"]]))
        scores[task] = np.array([np.mean(v) for v in runs.values()])
    return scores, " and ".join(sorted(kinds))


def iqm(*samples, axis: int = -1):
    """The interquartile mean of every task's runs pooled (rliable's ``aggregate_iqm``)."""
    from scipy import stats

    return stats.trim_mean(np.concatenate([np.asarray(s, float) for s in samples], axis=axis),
                           0.25, axis=axis)


def aggregate_method(rows: Sequence[Mapping[str, str]], selector: Selector,
                     envs: Sequence[str], seed: int = 0) -> Aggregated | None:
    scores, runs = task_scores(rows, selector, envs)
    if not scores:
        return None
    samples = tuple(scores.values())
    value = float(iqm(*samples))
    if all(s.size >= 2 for s in samples):
        interval = bootstrap_interval(samples, iqm, value, seed, batch=500)
    else:
        interval = (math.nan, math.nan)
    return Aggregated(selector, len(samples), runs, value, interval)


def mean_poi(rows: Sequence[Mapping[str, str]], a: Selector, b: Selector,
             envs: Sequence[str], seed: int = 0) -> tuple[float, tuple[float, float]] | None:
    """rliable's average probability of improvement over the tasks both methods played,
    with its stratified bootstrap interval."""
    first, _ = task_scores(rows, a, envs)
    second, _ = task_scores(rows, b, envs)
    tasks = sorted(set(first) & set(second))
    if not tasks:
        return None
    pairs = [(first[t], second[t]) for t in tasks]
    value = float(np.mean([probability_of_improvement(x, y) for x, y in pairs]))
    flat = [s for pair in pairs for s in pair]
    if any(s.size < 2 for s in flat):
        return value, (math.nan, math.nan)

    def statistic(*samples, axis=-1):
        return np.mean([probability_of_improvement(samples[2 * i], samples[2 * i + 1], axis)
                        for i in range(len(tasks))], axis=0)

    return value, bootstrap_interval(tuple(flat), statistic, value, seed, batch=200)


# -------------------------------------------------------------------------------- output

def _interval(pair: tuple[float, float], digits: int = 1, sign: str = "") -> str:
    if any(math.isnan(v) for v in pair):
        return "--"
    return f"[{pair[0]:{sign}.{digits}f}, {pair[1]:{sign}.{digits}f}]"


def _p(value: float) -> str:
    return f"{value:.3g}" if value >= 1e-3 else f"{value:.1e}"


def report(rows: Sequence[Mapping[str, str]], a: Selector, b: Selector,
           envs: Sequence[str] | None = None, seed: int = 0) -> str:
    """The comparison as Markdown: a table over envs, then the aggregate over tasks. The
    env ids and method names, from the files, are escaped (``leaderboard.md_escape``)."""
    present = [e for e in dict.fromkeys(row["env_id"] for row in rows)
               if envs is None or e in envs]
    results = [c for c in (compare_env(rows, a, b, env, seed) for env in present) if c]
    if not results:
        raise ValueError(f"{a} and {b} share no evaluated episode (env, seed and replicate)"
                         + (f" on {', '.join(envs)}" if envs else ""))
    name_a, name_b = md_escape(str(a)), md_escape(str(b))
    lines = [f"### {name_a} against {name_b}", "",
             "| env | units | score | A | B | A - B [95% CI] | success A / B | "
             "McNemar b / c, p | P(A > B) [95% CI] |",
             "|---|---:|---|---:|---:|---|---|---|---|"]
    for c in results:
        lines.append(
            f"| {md_escape(c.env_id)} | {c.units} | {c.score} | {c.a_mean:.1f} | "
            f"{c.b_mean:.1f} | "
            f"{c.difference:+.1f} {_interval(c.difference_ci, sign='+')} | "
            f"{c.a_successes} / {c.b_successes} | {c.discordant[0]} / {c.discordant[1]}, "
            f"{_p(c.mcnemar_p)} | {c.poi:.2f} {_interval(c.poi_ci, 2)} |")
    errors = [(c.env_id, c.a_errors, c.b_errors) for c in results if c.a_errors or c.b_errors]
    for env_id, errors_a, errors_b in errors:
        lines.append(f"\n{md_escape(env_id)}: {errors_a} of A's and {errors_b} of B's episodes "
                     "ended in an error and are left out.")
    used = [c.env_id for c in results]
    lines += ["", f"Aggregate over {len(used)} env(s) ({md_escape(', '.join(used))}):", "",
              "| method | tasks | runs | IQM [95% CI] |", "|---|---:|---|---|"]
    for selector in (a, b):
        agg = aggregate_method(rows, selector, used, seed)
        if agg is not None:
            lines.append(f"| {md_escape(str(selector))} | {agg.tasks} | {agg.runs} | "
                         f"{agg.iqm:.1f} {_interval(agg.iqm_ci)} |")
    poi = mean_poi(rows, a, b, used, seed)
    if poi is not None:
        lines += ["", f"Mean probability of improvement P({name_a} > {name_b}) over the tasks: "
                      f"{poi[0]:.2f} {_interval(poi[1], 2)}"]
    # how far each side's checkpoints trained (the results' training column, newest row)
    for side, selector in (("A", a), ("B", b)):
        trained = training_label([row for row in rows if row["env_id"] in used
                                  and selector.matches(row)])
        if trained:
            lines += ["", f"Training of {side} ({md_escape(str(selector))}): "
                          f"{md_escape(trained)}"]
    return "\n".join(lines) + "\n"
