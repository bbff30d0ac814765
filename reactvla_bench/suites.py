"""The suite contract (docs/architecture.md, "The suite contract").

A suite owns a family of environments and everything the harness must know about them that
is not in the env itself:

* its env ids, registered with Gymnasium by ``register``, and whether they speak the
  reactvla-bench observation schema (``schema``);
* its episode plan: from a run's settings (``PlanSettings``), the ``Episode`` values to play,
  each with its seed, task, initial state, protocol and step limit;
* its hold action: what the robot does at a control step where no new command has arrived
  (``--timing simulated`` while the policy thinks);
* its leaderboard layout (``Layout``): the task columns and the headline metric;
* its scripted expert, where it has one.

Suites register under the entry-point group ``reactvla_bench.suites``, as policies do under
``reactvla_bench.policies``; a package adds one with a line of its ``pyproject.toml``::

    [project.entry-points."reactvla_bench.suites"]
    mine = "my_package.suite:MySuite"

The entry point names a class (or any callable) that returns the suite. This module defines
the contract with the defaults of a plain Gymnasium env, which a suite overrides where it
differs; ``registry`` finds the suite of an env id.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from .errors import SettingError

SUITE_GROUP = "reactvla_bench.suites"
DEFAULT_EPISODES = 100  # per run (per task for a suite of several tasks), unless told


@dataclass(frozen=True)
class PlanSettings:
    """The settings of a run that decide its episodes (``Suite.plan``)."""

    env_id: str
    episodes: int | None = None  # per task; None: the suite's default
    seed: int | None = None  # None: the suite's first seed
    task_ids: tuple[int, ...] | None = None  # None: every task of the env
    max_steps: int | None = None  # None: the env's own step limit
    env_kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Episode:
    """One planned episode, made once per run by its suite's plan and never recomputed:
    workers play it, its row and recording are named after it, and ``key`` (set by the
    run's planner, ``plan.plan_run``) is what a resumed run finds it by."""

    index: int  # its number within its task: the ``episode`` column
    seed: int  # the reset seed
    env_kwargs: dict[str, Any]  # gym.make arguments: the run's, plus the suite's (task_id)
    step_limit: int | None = None  # control steps at most; None: unknown (the env decides)
    task_id: int | None = None  # suites of several tasks: the task's index
    init_state_id: int | None = None  # suites of fixed initial states: which one
    protocol: str | None = None  # suites of several evaluation protocols: which one
    reset_options: dict[str, Any] | None = None  # passed to env.reset(options=...)
    # Episodes of one sequence share an env's random stream (a suite whose reference
    # script seeds one env per task and resets it unseeded before each episode):
    # they are played in order, in one env, from the first; a run that must play any of a
    # sequence plays all of it again, and one worker plays it
    sequence: str | None = None
    key: tuple[str, ...] = ()  # the resume key (results.RESUME_KEY), set by the planner

    def fields(self) -> dict[str, Any]:
        """The result columns that, beside the run's settings, identify this episode."""
        return {"seed": self.seed, "task_id": self.task_id,
                "init_state_id": self.init_state_id, "protocol": self.protocol}

    def stem(self, env_id: str, policy: str) -> str:
        """A file name for this episode's recordings."""
        policy = policy.replace(":", ".")
        if self.task_id is None and self.init_state_id is None:
            return f"{env_id}_{policy}_seed{self.seed}"
        # one seed may serve several episodes: the task and the index name the file
        task = "" if self.task_id is None else f"_task{self.task_id}"
        return f"{env_id}{task}_{policy}_ep{self.index}_seed{self.seed}"


@dataclass(frozen=True)
class Layout:
    """A leaderboard table of one suite: a row per method, a column per task group."""

    name: str  # the table's name (``leaderboard --table NAME``)
    caption: str
    columns: tuple[tuple[str, tuple[str, ...]], ...]  # (title, the env ids it pools)
    metric: str = "reward"  # "reward": mean cumulative reward; "success": success rate (%)
    digits: int = 2  # decimals of the metric
    average: bool = False  # an "Average" column over the task columns
    params: bool = False  # a "Params" column (the policy's parameter count)
    title: str = ""  # a short name for plot panels ("RoboIMI")
    normalised: bool = False  # a column per task of the normalised return R / (T r_max)

    def __post_init__(self):
        if self.metric not in ("reward", "success"):
            raise ValueError(f"a layout's metric is 'reward' or 'success', got {self.metric!r}")

    def env_ids(self) -> set[str]:
        return {env_id for _, ids in self.columns for env_id in ids}


def zero_order_hold(env: gym.Env, last_action: np.ndarray | None) -> np.ndarray:
    """The default hold action: repeat the last command (a robot driver's zero-order hold);
    before the first command, the env's ``hold_action()`` where it has one, else zeros
    clipped into the action space."""
    if last_action is not None:
        return last_action
    raw = env.unwrapped
    if callable(getattr(raw, "hold_action", None)):
        return np.asarray(raw.hold_action(), dtype=np.float32)
    space = env.action_space
    zeros = np.zeros(space.shape, dtype=np.float32)
    if isinstance(space, gym.spaces.Box):
        zeros = np.clip(zeros, space.low, space.high).astype(np.float32)
    return zeros


class Suite:
    """The contract, with the defaults of a plain Gymnasium env: seeds ``seed + i``, one
    task, the env's own step limit, a zero-order hold, no layout and no expert."""

    name = ""  # short name: shown by ``list``
    order = 100  # suites are listed, and asked who owns an id, in this order
    schema = False  # whether the envs speak the reactvla-bench observation schema
    default_episodes = DEFAULT_EPISODES

    # ------------------------------------------------------------------- the environments

    def env_ids(self) -> list[str]:
        """The ids this suite registers."""
        return []

    def register(self) -> None:
        """Register the env ids with Gymnasium; called at ``import reactvla_bench``, so it
        must import nothing heavy. Safe to call more than once."""

    def owns(self, env_id: str) -> bool:
        return env_id in self.env_ids()

    def describe(self, env_id: str) -> str:
        """One line for ``reactvla-bench list``."""
        spec = gym.spec(env_id)
        horizon = (f"horizon {spec.max_episode_steps} steps" if spec.max_episode_steps
                   else "no step limit")
        return f"{horizon}, {spec.kwargs}"

    # ----------------------------------------------------------------------- the plan

    def task_count(self, env_id: str) -> int | None:
        """How many tasks the env has, for a suite of several tasks; None for one."""
        return None

    def tasks(self, settings: PlanSettings) -> list[int | None]:
        """The tasks a run covers: ``task_ids`` or every task; ``[None]`` for one task."""
        count = self.task_count(settings.env_id)
        if count is None:
            if settings.task_ids is not None:
                raise SettingError("task_ids", f"applies to envs of several tasks, not "
                                               f"{settings.env_id}")
            return [None]
        if settings.task_ids is None:
            return list(range(count))
        bad = [i for i in settings.task_ids if not 0 <= i < count]
        if bad or not settings.task_ids:
            raise SettingError("task_ids", f"must be in 0..{count - 1} for "
                                           f"{settings.env_id}, got {list(settings.task_ids)}")
        return list(settings.task_ids)

    def episodes_per_task(self, settings: PlanSettings) -> int:
        return self.default_episodes if settings.episodes is None else settings.episodes

    def step_limit(self, settings: PlanSettings) -> int | None:
        """The episodes' step limit: ``max_steps``, else one given in ``env_kwargs``, else
        the env's registered one (None: the env has none)."""
        if settings.max_steps is not None:
            return settings.max_steps
        given = self._given_step_limit(settings)
        return given if given is not None else self.default_step_limit(settings)

    def default_step_limit(self, settings: PlanSettings) -> int | None:
        """The step limit when the run sets none: the env's registered one."""
        try:
            return gym.spec(settings.env_id).max_episode_steps
        except gym.error.Error:
            return None

    def _given_step_limit(self, settings: PlanSettings) -> int | None:
        """A step limit in ``env_kwargs`` (under this suite's names for it), checked."""
        for name in self.step_limit_kwargs(1):
            if name in settings.env_kwargs:
                value = settings.env_kwargs[name]
                if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                    raise SettingError("env_kwargs", f"{name} must be a whole number >= 1, "
                                                     f"got {value!r}")
                return value
        return None

    def step_limit_kwargs(self, max_steps: int) -> dict[str, Any]:
        """The gym.make arguments that set a step limit the user chose."""
        return {"max_episode_steps": max_steps}

    def episode(self, settings: PlanSettings, task: int | None, index: int) -> Episode:
        """Episode ``index`` of ``task``: seed ``seed + index`` (default seed 0)."""
        kwargs = dict(settings.env_kwargs)
        if task is not None:
            kwargs["task_id"] = task
        return Episode(index=index, seed=(settings.seed or 0) + index, env_kwargs=kwargs,
                       step_limit=self.step_limit(settings), task_id=task)

    def plan(self, settings: PlanSettings) -> list[Episode]:
        """Every episode of a run, task by task, in the order they are handed out."""
        count = self.episodes_per_task(settings)
        return [self.episode(settings, task, index)
                for task in self.tasks(settings) for index in range(count)]

    # ------------------------------------------------------------------------ control

    def hold_action(self, env: gym.Env, last_action: np.ndarray | None) -> np.ndarray:
        """What the robot is sent at a control step with no new command."""
        return zero_order_hold(env, last_action)

    # --------------------------------------------------------------- results and experts

    def layout(self) -> Layout | None:
        """The suite's leaderboard table; None: its envs go to the generic runs table."""
        return None

    def layouts(self) -> list[Layout]:
        """Every leaderboard table of the suite (one per version of its envs, say); by
        default the one ``layout`` gives."""
        layout = self.layout()
        return [] if layout is None else [layout]

    def max_step_reward(self, env_id: str) -> float | None:
        """The highest reward one step can give (r_max), for the normalised return
        R / (T r_max); None where the env has no such bound."""
        return None

    def expert(self, env_id: str) -> Any:
        """The scripted expert of ``env_id`` (``reset(task)``, ``act(obs)``)."""
        raise ValueError(f"environment {env_id!r} has no scripted expert")

