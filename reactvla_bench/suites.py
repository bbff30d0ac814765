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
* its scripted expert, where it has one;
* its disturbances, where its envs have them (``disturbances``): seeded perturbations
  (what, when, how large) planned with each ``Episode`` from its seed alone, so that every
  executor and latency plays the same one on the same seed, recorded in the row
  (``Episode.fields``) and applied by the env from ``reset(options={"disturbance": ...})``.

Suites register under the entry-point group ``reactvla_bench.suites``, as policies do under
``reactvla_bench.policies``; a package adds one with a line of its ``pyproject.toml``::

    [project.entry-points."reactvla_bench.suites"]
    mine = "my_package.suite:MySuite"

The entry point names a class (or any callable) that returns the suite. This module defines
the contract with the defaults of a plain Gymnasium env, which a suite overrides where it
differs; ``registry`` finds the suite of an env id.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from .errors import SettingError

SUITE_GROUP = "reactvla_bench.suites"
DEFAULT_EPISODES = 100  # per run (per task for a suite of several tasks), unless told
# The disturbance of an episode is drawn from np.random.default_rng([seed, DISTURBANCE_SALT]):
# a stream of its own, so that it depends on the seed only (not on the executor, the
# latency, the policy or the env's own generator) and pairs across them.
DISTURBANCE_SALT = 31_0001
NO_DISTURBANCE = "none"  # PlanSettings.disturbance: play a dynamic env undisturbed


@dataclass(frozen=True)
class PlanSettings:
    """The settings of a run that decide its episodes (``Suite.plan``)."""

    env_id: str
    episodes: int | None = None  # per task; None: the suite's default
    seed: int | None = None  # None: the suite's first seed
    task_ids: tuple[int, ...] | None = None  # None: every task of the env
    max_steps: int | None = None  # None: the env's own step limit
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # None: the env's default disturbance (its first kind, where it has one); "none": no
    # disturbance; "KIND" or "KIND:quantity=lo..hi,...": that kind, with its ranges narrowed
    # (inside the registered ones); see ``Suite.plan_disturbance``
    disturbance: str | None = None


Range = tuple[float, float]


@dataclass(frozen=True)
class DisturbanceKind:
    """A kind of seeded disturbance that an env applies, with the ranges its realisations
    must lie in.

    A realisation is a JSON-able dict: ``{"kind": kind, "step": k, field: value, ...}``,
    ``step`` the control step (from 0, the first ``env.step`` after reset) at which it
    fires. ``ranges`` bounds named quantities of it: a field itself, or one that
    ``quantities`` derives from the fields (a displacement's norm, say). ``sample(rng,
    ranges)`` draws a realisation inside ``ranges`` (the registered ones, or narrower).
    """

    kind: str
    summary: str  # one line: what it does
    fields: tuple[str, ...]  # the realisation's fields besides "kind"
    ranges: dict[str, Range]  # quantity -> [lo, hi], inclusive
    sample: Callable[[Any, dict[str, Range]], dict[str, Any]]
    quantities: Callable[[dict[str, Any]], dict[str, float]] | None = None  # default: fields
    units: dict[str, str] = field(default_factory=dict)  # quantity -> unit, for describe

    def describe(self) -> str:
        """``kind: summary; quantity in [lo, hi] unit, ...``."""
        parts = [f"{name} in [{lo:g}, {hi:g}]" + (f" {self.units[name]}"
                                                   if name in self.units else "")
                 for name, (lo, hi) in self.ranges.items()]
        return f"{self.kind}: {self.summary}; " + ", ".join(parts)

    def check(self, realisation: Any) -> dict[str, Any]:
        """``realisation`` if it is one of this kind inside its ranges; else ValueError, in
        one line naming the field and the range."""
        if not isinstance(realisation, dict):
            raise ValueError(f"a {self.kind} disturbance is a dict, got "
                             f"{type(realisation).__name__}")
        if realisation.get("kind") != self.kind:
            raise ValueError(f"disturbance kind {realisation.get('kind')!r} is not {self.kind!r}")
        given = set(realisation) - {"kind"}
        missing = [name for name in self.fields if name not in given]
        unknown = sorted(given - set(self.fields))
        if missing or unknown:
            raise ValueError(f"a {self.kind} disturbance has the fields {list(self.fields)}"
                             + (f"; missing {missing}" if missing else "")
                             + (f"; unknown {unknown}" if unknown else ""))
        for name in self.fields:
            value = realisation[name]
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value):
                raise ValueError(f"disturbance {self.kind}: {name} must be a finite number, "
                                 f"got {value!r}")
        if isinstance(realisation["step"], float) and not realisation["step"].is_integer():
            raise ValueError(f"disturbance {self.kind}: step must be a whole number, got "
                             f"{realisation['step']!r}")
        values = (self.quantities(realisation) if self.quantities is not None
                  else {name: float(realisation[name]) for name in self.fields})
        for name, (lo, hi) in self.ranges.items():
            value = values[name]
            # a margin of 1e-9 for the rounding of drawn values to their stored precision
            if not lo - 1e-9 <= value <= hi + 1e-9:
                unit = f" {self.units[name]}" if name in self.units else ""
                raise ValueError(f"disturbance {self.kind}: {name} = {value:g}{unit} is "
                                 f"outside its range [{lo:g}, {hi:g}]")
        return realisation

    def narrowed(self, overrides: dict[str, Range]) -> dict[str, Range]:
        """The ranges with ``overrides`` in place of some; each must lie inside the
        registered one (SettingError otherwise)."""
        ranges = dict(self.ranges)
        for name, (lo, hi) in overrides.items():
            if name not in ranges:
                raise SettingError("disturbance", f"{self.kind} has the quantities "
                                                  f"{list(ranges)}, not {name!r}")
            low, high = ranges[name]
            if not low <= lo <= hi <= high:
                raise SettingError("disturbance", f"{self.kind}: {name}={lo:g}..{hi:g} must "
                                                  f"lie inside [{low:g}, {high:g}]")
            ranges[name] = (lo, hi)
        return ranges

    def draw(self, seed: int, ranges: dict[str, Range] | None = None) -> dict[str, Any]:
        """The realisation of the episode of ``seed``: from
        ``default_rng([seed, DISTURBANCE_SALT])`` only, checked."""
        rng = np.random.default_rng([int(seed), DISTURBANCE_SALT])
        realisation = {"kind": self.kind, **self.sample(rng, ranges or self.ranges)}
        return self.check(realisation)


def parse_disturbance(spec: str) -> tuple[str, dict[str, Range]]:
    """``KIND`` or ``KIND:quantity=lo..hi,...`` -> (kind, {quantity: (lo, hi)})."""
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    if not kind:
        raise SettingError("disturbance", f"names a kind first (KIND:quantity=lo..hi), got "
                                          f"{spec!r}")
    overrides: dict[str, Range] = {}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        name, eq, value = item.partition("=")
        lo, dots, hi = value.partition("..")
        try:
            bounds = (float(lo), float(hi) if dots else float(lo))
        except ValueError:
            bounds = None
        if not eq or bounds is None or not all(map(math.isfinite, bounds)) \
                or bounds[0] > bounds[1]:
            raise SettingError("disturbance", f"{item!r} is not quantity=lo..hi (lo <= hi)")
        overrides[name.strip()] = bounds
    return kind, overrides


def disturbance_text(realisation: dict[str, Any] | None) -> str | None:
    """The ``disturbance`` column: the realisation as JSON with sorted keys; None for none."""
    return json.dumps(realisation, sort_keys=True) if realisation else None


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
    # the realisation of the episode's seeded disturbance (``DisturbanceKind``): what, when
    # and how large, drawn at plan time from the seed alone; None: undisturbed
    disturbance: dict[str, Any] | None = None

    def fields(self) -> dict[str, Any]:
        """The result columns that, beside the run's settings, identify this episode."""
        return {"seed": self.seed, "task_id": self.task_id,
                "init_state_id": self.init_state_id, "protocol": self.protocol,
                "disturbance": disturbance_text(self.disturbance)}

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
        """Episode ``index`` of ``task``: seed ``seed + index`` (default seed 0), with its
        disturbance (``plan_disturbance``) in ``reset_options["disturbance"]``."""
        kwargs = dict(settings.env_kwargs)
        if task is not None:
            kwargs["task_id"] = task
        seed = (settings.seed or 0) + index
        disturbance = self.plan_disturbance(settings, task, index, seed)
        return Episode(index=index, seed=seed, env_kwargs=kwargs,
                       step_limit=self.step_limit(settings), task_id=task,
                       disturbance=disturbance,
                       reset_options=self.disturbance_options(settings, disturbance))

    # ------------------------------------------------------------------- disturbances

    def disturbances(self, env_id: str) -> dict[str, DisturbanceKind]:
        """The kinds of disturbance ``env_id`` applies, by name, its default first; none by
        default."""
        return {}

    def plan_disturbance(self, settings: PlanSettings, task: int | None, index: int,
                         seed: int) -> dict[str, Any] | None:
        """The realisation of the episode's disturbance, drawn from
        ``default_rng([seed, DISTURBANCE_SALT])`` only (``DisturbanceKind.draw``), so it is
        the same for every executor, latency and policy on the same seed. The kind is
        ``settings.disturbance``'s, else the env's default; None where the env has none
        or the run says "none"."""
        kinds = self.disturbances(settings.env_id)
        spec = settings.disturbance
        if spec is not None and spec.strip() == NO_DISTURBANCE:
            return None
        if spec is None:
            if not kinds:
                return None
            kind = next(iter(kinds.values()))
            return kind.draw(seed)
        name, overrides = parse_disturbance(spec)
        if name not in kinds:
            has = f"has {sorted(kinds)}" if kinds else "has none"
            raise SettingError("disturbance", f"{settings.env_id} {has}, not {name!r}")
        kind = kinds[name]
        return kind.draw(seed, kind.narrowed(overrides))

    def disturbance_options(self, settings: PlanSettings, disturbance: dict[str, Any] | None
                            ) -> dict[str, Any] | None:
        """The reset options that carry ``disturbance`` to the env: ``{"disturbance": it}``
        where the env has disturbances (None included, so that an undisturbed run says so
        to an env that would otherwise draw its own), else None."""
        if disturbance is None and not self.disturbances(settings.env_id):
            return None
        return {"disturbance": disturbance}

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

    def command_joints(self, env_id: str) -> tuple[int, ...] | None:
        """The action indices whose commands the motion metrics measure (the boundary
        jump, the jerk: ``motion.py``), joints rather than grippers; None: every index."""
        return None

    def reacts_to(self, disturbance: dict) -> bool:
        """Whether ``reaction_steps`` can tell when the commands turn to ``disturbance``
        (``info["disturbance"]``): by default, wherever a suite has its own
        ``reaction_steps``; where it cannot, the row's reaction is unknown, not "never"."""
        return type(self).reaction_steps is not Suite.reaction_steps

    def reaction_steps(self, env: gym.Env, disturbance: dict, commands: Any,
                       step: int) -> int | None:
        """Control steps from a disturbance (``info["disturbance"]``, applied before step
        ``step``) until the episode's ``commands`` turn to it; None if they never do. Asked
        only of the disturbances ``reacts_to`` accepts. ``commands``: a (steps, n) array of
        the flat commands (``motion.episode_commands``), or their list where they are not
        arrays of one size."""
        return None

    def expert(self, env_id: str) -> Any:
        """The scripted expert of ``env_id`` (``reset(task)``, ``act(obs)``)."""
        raise ValueError(f"environment {env_id!r} has no scripted expert")

