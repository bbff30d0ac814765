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
from .results import ResultsFile, resume_key
from .workers import play

__all__ = ["RunConfig", "RunReport", "SettingError", "SetupError", "evaluate"]


@dataclass
class RunReport:
    plan: Plan
    rows: list[dict[str, str]]  # every row of this run's episodes in the file, in plan order
    played: int  # episodes played by this call (the rest were already in the file)
    interrupted: bool = False

    @property
    def tasks(self) -> int:
        """The number of tasks the plan covers (1 for an env of one task)."""
        return len({episode.task_id for episode in self.plan.episodes})


def evaluate(config: RunConfig, on_row: Callable[[dict[str, Any]], None] | None = None,
             on_plan: Callable[[int, int], None] | None = None) -> RunReport:
    """Play every planned episode of ``config`` not yet in ``config.out``, appending a row
    each.

    ``on_plan(total, already_done)`` is called once env and policy are built, with the
    planned episodes and those already in the file; ``on_row`` gets each new row as it is
    saved.
    """
    plan = plan_run(config)
    results = ResultsFile(config.out)
    done = results.finished_keys()
    pending = [episode for episode in plan.episodes if episode.key not in done]

    def ready() -> None:
        if on_plan is not None:
            on_plan(len(plan.episodes), len(plan.episodes) - len(pending))

    played, interrupted = 0, False
    try:
        for row in play(plan, pending, ready):
            results.append(row)
            played += 1
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        interrupted = True
    order = {episode.key: position for position, episode in enumerate(plan.episodes)}
    rows = [row for row in results.rows() if resume_key(row) in order]
    rows.sort(key=lambda row: order[resume_key(row)])
    return RunReport(plan=plan, rows=rows, played=played, interrupted=interrupted)
