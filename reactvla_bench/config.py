"""The settings of one ``run`` (docs/architecture.md, "Data flow").

``RunConfig`` is picklable: worker processes rebuild env and policy from it. It checks its
own values; its errors name the setting (``SettingError``), never a command-line flag.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .errors import SettingError
from .harness import Timing

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class RunConfig:
    """Everything one ``run`` needs."""

    policy: str
    env_id: str
    out: str
    checkpoint: str | None = None
    episodes: int | None = None  # per task; None: the suite's default (RoboIMI 100)
    seed: int | None = None  # None: the suite's first seed (RoboIMI 0), then its rule
    task_ids: tuple[int, ...] | None = None  # envs of several tasks; None: every task
    workers: int = 1
    device: str = "cpu"
    max_steps: int | None = None  # None: the env's own step limit
    timing: Timing = field(default_factory=Timing)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    video_dir: str | None = None
    record_episodes: int | None = None  # record video/rerun of the first K episodes; None: all
    rerun_dir: str | None = None
    backend: str = "local"  # local: worker processes here; ray: Ray actors (ray_backend.py)
    ray_address: str | None = None  # backend ray: the cluster to join (None: a new local one)
    # load the policy once, behind a batching server in this process, for all the workers
    shared_policy: bool = False
    batch_wait_ms: float = 10.0  # shared_policy: how long a request waits for its batch
    retry_errors: bool = False  # play again the episodes whose newest row holds an error
    replay_stale: bool = False  # play again the episodes written by another version

    def __post_init__(self):
        for name in ("episodes", "workers", "max_steps"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool)
                                      or value < 1):
                raise SettingError(name, f"must be a whole number of at least 1, got {value!r}")
        if self.backend not in BACKENDS:
            raise SettingError("backend", f"must be one of {', '.join(BACKENDS)}, got "
                                          f"{self.backend!r}")
        if not self.batch_wait_ms >= 0:
            raise SettingError("batch_wait_ms", f"must be >= 0, got {self.batch_wait_ms!r}")
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise SettingError("seed", f"must be a whole number >= 0, got {self.seed!r}")
        if self.record_episodes is not None and self.record_episodes < 0:
            raise SettingError("record_episodes", f"must be >= 0, got {self.record_episodes}")
        if self.task_ids is not None:
            ids = tuple(self.task_ids)
            if not ids or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
                raise SettingError("task_ids", f"must be task indices, got {self.task_ids!r}")
            object.__setattr__(self, "task_ids", ids)
