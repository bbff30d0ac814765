"""``reactvla-bench run`` as a library call: plan the episodes, skip those already in the
results file, play the rest and append a row for each as it finishes.

Episode ``i`` of a task always uses the seed its suite's plan gives it, whichever worker
plays it, so results do not depend on the number of workers; a rerun with the same ``out``
resumes. ``RunConfig`` and ``SetupError`` are re-exported here: with ``evaluate`` they are
the library's entry point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .config import RunConfig
from .errors import SettingError, SetupError
from .plan import Plan, plan_run
from .results import ResultsFile, latest_rows, provenance, resume_key
from .suites import Episode
from .workers import play

__all__ = ["PlanStatus", "RunConfig", "RunReport", "SettingError", "SetupError", "evaluate"]


# Provenance that makes a row of another version "stale": counted as done, but said so.
VERSION_COLUMNS = ("package_version", "git_commit", "mujoco_version")


@dataclass(frozen=True)
class PlanStatus:
    """What ``evaluate`` found before playing: told to ``on_plan``."""

    total: int  # planned episodes
    done: int  # of them, already in the file (and not to be played again)
    stale: int  # of the done ones, written by another version
    stale_versions: str  # e.g. "git_commit 4d89bbd, mujoco_version 3.10.0"
    retried: int  # error rows played again (retry_errors)


@dataclass
class RunReport:
    plan: Plan
    rows: list[dict[str, str]]  # the newest row of each planned episode, in plan order
    played: int  # episodes played by this call (the rest were already in the file)
    status: PlanStatus | None = None
    interrupted: bool = False

    @property
    def tasks(self) -> int:
        """The number of tasks the plan covers (1 for an env of one task)."""
        return len({episode.task_id for episode in self.plan.episodes})

    @property
    def missing(self) -> int:
        """Planned episodes with no row (an interrupted run, a failed write)."""
        return len(self.plan.episodes) - len(self.rows)

    @property
    def errors(self) -> list[dict[str, str]]:
        """The rows whose episode ended in an error."""
        return [row for row in self.rows if row.get("error")]


def _stale(row: dict[str, str], current: dict[str, str]) -> list[str]:
    return [f"{column} {row[column]}" for column in VERSION_COLUMNS
            if row.get(column) and current.get(column) and row[column] != current[column]]


def whole_sequences(planned: list[Episode], pending: list[Episode]) -> list[Episode]:
    """``pending`` with every episode of each sequence it touches, in the planned order: an
    episode of a sequence continues the random stream of those before it, so a sequence is
    played whole or not at all (its finished rows are written again, the same)."""
    touched = {episode.sequence for episode in pending if episode.sequence is not None}
    if not touched:
        return pending
    chosen = {id(episode) for episode in pending}
    return [episode for episode in planned
            if id(episode) in chosen or episode.sequence in touched]


def evaluate(config: RunConfig, on_row: Callable[[dict[str, Any]], None] | None = None,
             on_plan: Callable[[PlanStatus], None] | None = None) -> RunReport:
    """Play every planned episode of ``config`` not yet in ``config.out``, appending a row
    each.

    An episode counts as done when the file holds a row for it; the newest row wins.
    ``retry_errors`` plays again those whose newest row holds an error, ``replay_stale``
    those written by another package version, commit or MuJoCo. ``on_plan`` is told what
    was found once env and policy are built; ``on_row`` gets each new row as it is saved.
    """
    plan = plan_run(config)
    results = ResultsFile(config.out)
    newest = {resume_key(row): row for row in latest_rows(results.rows())}
    current = provenance(config.device)
    pending, stale_notes, stale, retried = [], set(), 0, 0
    for episode in plan.episodes:
        row = newest.get(episode.key)
        if row is None:
            pending.append(episode)
        elif config.retry_errors and row.get("error"):
            pending.append(episode)
            retried += 1
        elif notes := _stale(row, current):
            if config.replay_stale:
                pending.append(episode)
            else:
                stale += 1
                stale_notes.update(notes)
    pending = whole_sequences(plan.episodes, pending)
    status = PlanStatus(total=len(plan.episodes), done=len(plan.episodes) - len(pending),
                        stale=stale, stale_versions=", ".join(sorted(stale_notes)),
                        retried=retried)

    def ready() -> None:
        if on_plan is not None:
            on_plan(status)

    if pending:
        if config.batch_episodes > 1:  # one line now, before a worker starts
            from .lockstep import check_lockstep

            check_lockstep(config, pending)
        results.prepare()  # a file that cannot be written fails now, not after an episode
    played, interrupted = 0, False
    try:
        if config.backend == "ray":
            from .ray_backend import play_on_ray

            rows = play_on_ray(plan, pending, ready, config.ray_address)
        else:
            rows = play(plan, pending, ready)
        for row in rows:
            results.append(row)
            played += 1
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        interrupted = True
    order = {episode.key: position for position, episode in enumerate(plan.episodes)}
    rows = [row for row in latest_rows(results.rows()) if resume_key(row) in order]
    rows.sort(key=lambda row: order[resume_key(row)])
    return RunReport(plan=plan, rows=rows, played=played, status=status,
                     interrupted=interrupted)
