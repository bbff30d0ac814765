"""The settings of one ``run`` (docs/architecture.md, "Data flow").

``RunConfig`` is picklable: worker processes rebuild env and policy from it. It checks its
own values; its errors name the setting (``SettingError``), never a command-line flag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from .errors import SettingError
from .harness import DEFAULT_STEP_CAP, Timing

BACKENDS = ("local", "ray")
# The default episode time limit: generous enough never to stop an honest episode, only a
# stuck one. 1 s a control step is 50 times RoboIMI's control period (50 Hz) and 20 times
# that of a 20 Hz suite: a policy whose calls take that long (a large model on a CPU, with a
# chunk of one) still finishes; 5 minutes at least covers the setup inside a first episode
# (a new task's env, a policy's warm-up).
SECONDS_PER_STEP = 1.0
MIN_EPISODE_TIMEOUT_S = 300.0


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
    # episodes each worker plays at once, their policy calls batched (lockstep.py)
    batch_episodes: int = 1
    retry_errors: bool = False  # play again the episodes whose newest row holds an error
    replay_stale: bool = False  # play again the episodes written by another version
    # wall-clock seconds an episode may take before its worker is stopped and the episode
    # becomes an error row; None: the default for its step limit (episode_time_limit); 0: none
    episode_timeout: float | None = None
    # the episodes' seeded disturbance (suites.PlanSettings.disturbance): None, the env's
    # own; "none"; "KIND" or "KIND:quantity=lo..hi,..."
    disturbance: str | None = None

    def __post_init__(self):
        for name in ("episodes", "workers", "max_steps", "batch_episodes"):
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
        timeout = self.episode_timeout
        if timeout is not None and (not isinstance(timeout, int | float)
                                    or isinstance(timeout, bool) or not math.isfinite(timeout)
                                    or timeout < 0):
            raise SettingError("episode_timeout", f"must be a finite number of seconds >= 0 "
                                                  f"(0: no limit), got {timeout!r}")

    def episode_time_limit(self, step_limit: int | None) -> float | None:
        """The wall-clock seconds an episode of at most ``step_limit`` control steps (None:
        the harness's cap, ``DEFAULT_STEP_CAP``) may take, or None for no limit:
        ``episode_timeout`` where given, else ``SECONDS_PER_STEP`` a step and at least
        ``MIN_EPISODE_TIMEOUT_S``."""
        if self.episode_timeout is not None:
            return float(self.episode_timeout) or None
        return max(MIN_EPISODE_TIMEOUT_S, SECONDS_PER_STEP * (step_limit or DEFAULT_STEP_CAP))
