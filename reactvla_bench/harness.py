"""One evaluation episode: the episode loop (docs/architecture.md, "Latency and execution").

Time is counted in control steps. In ``sync`` timing the simulation waits for the policy, as
every benchmark does. In simulated timing it does not: each call lets ``d`` control steps
pass before its chunk is ready, with ``d`` given by the run's latency model
(``latency.py``: fixed milliseconds or steps, a profile, the measured compute time, or a
multiple of it), and the run's executor (``executors/``) decides what the robot does
meanwhile and how chunks become commands: hold still (``hold``), keep running the old chunk
(``async``), ensemble (``ensemble``), blend (``blend``) or inpaint (``rtc``). At a step with
no command the robot is sent its suite's hold action (``Suite.hold_action``: position
control keeps its targets, delta end-effector control a zero motion). A slow policy so
loses control steps exactly as it would on a robot.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .errors import SettingError
from .executors import Executor, ExecutorSpec, parse_executor
from .executors.base import runs_of
from .latency import LatencyModel, parse_latency
from .motion import episode_commands, run_metrics
from .policies.base import PolicyTraits, TaskSpec, traits_of

TIMING_MODES = ("sync", "simulated")
# keys of reset's info that the harness passes on in TaskSpec.extras
TASK_EXTRAS = ("env_state_layout",)
# Steps after which an episode whose env sets no step limit of its own is stopped.
DEFAULT_STEP_CAP = 100_000


@dataclass(frozen=True)
class Timing:
    """How the simulation and the policy share time: an executor (``executor``, a spec such
    as ``async`` or ``blend:aggregate=latest_only``) and, for every executor but ``sync``,
    a latency model (``latency``, a spec such as ``ms:100`` or ``steps:2``; default the
    measured latency).

    The settings of earlier versions still work: ``mode="simulated"`` alone is the ``hold``
    executor, with ``continue_chunk`` the ``continue`` one, and ``latency_ms=X`` is
    ``latency="ms:X"``. After construction ``mode``, ``latency_ms`` and ``continue_chunk``
    describe the chosen timing in those terms (the results' columns)."""

    mode: str = "sync"
    latency_ms: float | None = None  # a fixed latency (latency="ms:X")
    continue_chunk: bool = False  # the continue executor
    warmup_calls: int = 3  # per episode, executed but left out of the latency statistics
    executor: str = ""  # "": sync, or hold / async in simulated mode
    latency: str = ""  # "": the fixed latency_ms, else the measured latency

    def __post_init__(self):
        if self.mode not in TIMING_MODES:
            raise SettingError("timing", f"must be one of {TIMING_MODES}, got {self.mode!r}")
        explicit = bool(self.executor)
        if self.latency_ms is not None:
            if self.mode != "simulated" and not explicit:
                raise SettingError("latency_ms", "applies to simulated timing only")
            if not math.isfinite(self.latency_ms) or self.latency_ms < 0:
                raise SettingError("latency_ms", f"must be a finite number >= 0, got "
                                                 f"{self.latency_ms}")
            if self.latency and parse_latency(self.latency).fixed_ms != self.latency_ms:
                raise SettingError("latency", f"and latency_ms={self.latency_ms:g} both set "
                                              "the latency; give one")
        if self.continue_chunk and self.mode != "simulated" and not explicit:
            raise SettingError("continue_chunk", "applies to simulated timing only")
        if self.warmup_calls < 0:
            raise SettingError("warmup_calls", f"must be >= 0, got {self.warmup_calls}")
        if explicit:
            spec = parse_executor(self.executor)
            if self.continue_chunk and spec.name != "continue":
                raise SettingError("continue_chunk", f"is the continue executor, not "
                                                     f"{spec.name}")
            if self.mode == "simulated" and not spec.simulated:
                raise SettingError("executor", f"{spec.name} makes the simulation wait "
                                               "(sync timing), not simulated timing")
        else:
            spec = parse_executor("sync" if self.mode == "sync" else
                                  "continue" if self.continue_chunk else "hold")
        model: LatencyModel | None = None
        if spec.simulated:
            model = parse_latency(self.latency or (f"ms:{self.latency_ms}"
                                                   if self.latency_ms is not None
                                                   else "measured"), spec.name)
        elif self.latency or self.latency_ms is not None:
            raise SettingError("latency", f"does not apply to the {spec.name} executor (the "
                                          "simulation waits for the policy); name one that "
                                          "does not wait: hold, async, ensemble, blend, rtc")
        set_ = object.__setattr__
        set_(self, "mode", "simulated" if spec.simulated else "sync")
        set_(self, "executor", spec.spec)
        set_(self, "latency", model.spec if model else "")
        set_(self, "latency_ms", model.fixed_ms if model else None)
        set_(self, "continue_chunk", spec.name == "continue")
        set_(self, "_executor", spec)
        set_(self, "_latency", model)

    @property
    def simulated(self) -> bool:
        return self.mode == "simulated"

    @property
    def executor_spec(self) -> ExecutorSpec:
        return self._executor  # type: ignore[attr-defined]

    @property
    def latency_model(self) -> LatencyModel | None:
        """None in sync timing."""
        return self._latency  # type: ignore[attr-defined]


_NUMBERS = (int, float, np.integer, np.floating)  # the reward terms counted


def count_terms(counts: dict[str, int], terms: dict[str, Any], steps: int = 1) -> None:
    """Add ``steps`` steps of ``terms`` to ``counts``: each term that is a number and on
    (> 0) counts them; a ``stage`` term counts them for the stage it is at (``stage 3``).
    Values that are not numbers (an array) are not counted."""
    for name, value in terms.items():
        if not isinstance(value, _NUMBERS) or not value > 0:
            continue
        key = f"{name} {int(value)}" if name == "stage" else name
        counts[key] = counts.get(key, 0) + steps


class PolicyFault(Exception):
    """The policy misbehaved: it raised, or returned a non-finite or misshapen chunk.

    "Raised" means any exception but ``KeyboardInterrupt`` (Ctrl-C, which stops the run):
    ``SystemExit`` (an argument or config parser's exit, a stray ``sys.exit``),
    ``GeneratorExit`` and a policy's own ``BaseException`` subclasses end only the episode.
    """


class ExecutorFault(Exception):
    """The executor raised: the episode ends with the error, the run goes on."""

    def __init__(self, executor: Executor, error: Exception):
        super().__init__(f"executor {executor.name!r} raised {type(error).__name__}: {error}")


class Recorder(Protocol):
    def on_reset(self, obs: dict, info: dict) -> None: ...

    def on_infer(self, step: int, latency_s: float) -> None: ...

    def on_step(self, step: int, obs: dict, action: np.ndarray, reward: float,
                info: dict) -> None: ...

    def close(self) -> None: ...


@dataclass
class EpisodeOutcome:
    cumulative_reward: float = 0.0
    max_reward: float | None = None  # highest per-step reward reached
    success: bool = False  # info["is_success"] at some step
    success_at_end: bool = False  # ... at the last step (goal-reaching envs' convention)
    steps: int = 0
    steps_to_success: int | None = None
    latencies_s: list[float] = field(default_factory=list)
    # a served policy (remote): the server's own compute time of each call, same order
    server_s: list[float] = field(default_factory=list)
    # ... from a batching server: requests in the forward pass, and the wait for it
    batch_sizes: list[int] = field(default_factory=list)
    queue_s: list[float] = field(default_factory=list)
    env_step_s: float = 0.0
    wall_s: float = 0.0
    steps_during_inference: int = 0
    steps_to_max_reward: int | None = None  # first step the episode's best reward was reached
    # steps during which each reward term was on (info["reward_terms"]): a term by name, a
    # staged reward ("stage") by each stage reached
    term_steps: dict[str, int] = field(default_factory=dict)
    error: str = ""
    env_reset_s: float = 0.0  # wall seconds of env.reset (the env's work, not the harness's)
    metrics_s: float = 0.0  # ... of the metrics after the episode (the harness's)
    delays: list[int] = field(default_factory=list)  # simulated timing: each call's, in steps
    chunk_horizon: int | None = None  # the longest chunk received
    # the executor's counters (Executor.stats) and the commands' (motion.run_metrics)
    executor_stats: dict[str, Any] = field(default_factory=dict)
    motion: dict[str, Any] = field(default_factory=dict)
    disturbance_step: int | None = None  # the step info["disturbance"] came at
    reaction_steps: int | None = None  # steps until the commands turned to the disturbance
    reacted: bool | None = None  # whether they did; None where the suite cannot tell


def check_chunk(chunk: Any, action_shape: tuple[int, ...],
                dtype: Any = np.float32) -> np.ndarray:
    """The policy's output as a (K, *action_shape) array of the action space's ``dtype``
    (float32 for continuous actions); PolicyFault if it is not one.

    A single action of shape ``action_shape`` is accepted as a chunk of one. Discrete
    actions (an integer dtype) must be whole numbers.
    """
    if isinstance(chunk, np.ndarray) and chunk.dtype == dtype:
        array = chunk  # the common case: no conversion
    elif np.dtype(dtype).kind in "iub":
        try:
            values = np.asarray(chunk, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise PolicyFault(f"policy returned a non-numeric action ({error})") from None
        if not np.all(np.isfinite(values)) or not np.all(values == np.round(values)):
            raise PolicyFault(f"policy returned {values.ravel()[:4].tolist()} for a discrete "
                              "action space, which takes whole numbers")
        array = values.astype(dtype)
    else:
        try:
            array = np.asarray(chunk, dtype=np.float32)
        except (TypeError, ValueError) as error:
            raise PolicyFault(f"policy returned a non-numeric action ({error})") from None
    if array.shape == action_shape:
        array = array[None]
    if array.shape[1:] != action_shape or array.shape[0] == 0:
        raise PolicyFault(f"policy returned shape {array.shape}, expected (K, "
                          f"{', '.join(map(str, action_shape))}) with K >= 1")
    # One reduction is cheaper than an elementwise test: the sum of squares of finite values
    # is finite unless it overflows (values above about 1e19), and then the exact test
    # decides. Right after a physics step the loop's Python and NumPy run from cold caches
    # (benchmarks/harness_overhead.py), where np.vdot, which flattens its arguments itself,
    # is the cheapest reduction measured.
    total = np.vdot(array, array)
    if not math.isfinite(total) and not np.isfinite(array).all():
        raise PolicyFault("policy returned non-finite actions (NaN or Inf)")
    return array


HoldAction = Callable[[Any, "np.ndarray | None"], np.ndarray]  # (env, last action) -> action


def run_episode(env: Any, policy: Any, env_id: str, seed: int, timing: Timing,
                recorder: Recorder | None = None, reset_options: dict | None = None, *,
                hold: HoldAction | None = None, traits: PolicyTraits | None = None,
                step_cap: int | None = None, executor: Executor | None = None,
                joints: Any = None, suite: Any = None) -> EpisodeOutcome:
    """Roll ``policy`` out for one episode of ``env`` from ``reset(seed=seed,
    options=reset_options)``. ``suite`` is ``env_id``'s (default: looked up now): it gives
    the hold action, the joints the motion metrics measure and the reaction time, unless
    ``hold`` (what the robot is sent at a step with no new command) or ``joints`` (the
    action indices of the boundary jump and the jerk) are given. ``traits`` are the
    policy's (default: read from it now); ``executor`` the one ``timing`` names, built once
    by the caller (default: built now). An env that has not ended the episode after
    ``step_cap`` steps (default ``DEFAULT_STEP_CAP``) is stopped there, with an error.

    Never raises for a policy's or env's misbehaviour, ``SystemExit`` included: the episode
    ends and ``error`` says why. Only ``KeyboardInterrupt`` (Ctrl-C) goes through.
    """
    if suite is None:
        from .registry import suite_for

        suite = suite_for(env_id)
    hold = hold or suite.hold_action
    if joints is None:
        joints = getattr(suite, "command_joints", lambda env_id: None)(env_id)
    if traits is None:
        traits = traits_of(policy)
    if executor is None:
        executor = timing.executor_spec.build()
    outcome = EpisodeOutcome()
    start = time.perf_counter()
    raw = env.unwrapped
    try:
        obs, info = env.reset(seed=seed, options=reset_options)
        outcome.env_reset_s = time.perf_counter() - start
    except KeyboardInterrupt:
        raise
    except BaseException as error:  # noqa: BLE001 - an env that cannot start is a row too
        outcome.error = f"env.reset raised {type(error).__name__}: {error}"
        if recorder is not None:
            recorder.close()
        outcome.wall_s = time.perf_counter() - start
        return outcome
    task = TaskSpec(
        env_id=env_id,
        instruction=info.get("instruction", getattr(raw, "instruction", "")),
        observation_space=env.observation_space,
        action_space=env.action_space,
        control_hz=float(getattr(raw, "control_hz", env.metadata.get("render_fps", 0))),
        seed=seed,
        # where an env says how its env_state is laid out, its policy is told too
        extras={key: info[key] for key in TASK_EXTRAS if key in info},
    )
    if recorder is not None:
        recorder.on_reset(obs, info)
    period = 1.0 / task.control_hz if task.control_hz else 0.0
    cap = step_cap or DEFAULT_STEP_CAP
    shape = env.action_space.shape
    # continuous actions travel as float32, whatever the space says; a dtype instance,
    # which check_chunk compares at less cost than a type
    space_dtype = env.action_space.dtype
    dtype = np.dtype(np.float32 if space_dtype is None else space_dtype)
    if dtype.kind == "f":
        dtype = np.dtype(np.float32)
    model = timing.latency_model
    # an env without a control rate has no time to lose: every delay is 0 steps
    delays = model.episode(seed, period) if model is not None and period > 0.0 else None

    # The loop below runs once per control step: its own cost is the harness overhead that
    # benchmarks/harness_overhead.py measures, so its common step, one of the executor's
    # run (its chunk's next action, one older), is a few lines beside the env step.
    latencies = outcome.latencies_s
    # A policy with an observation history sees every observation, not only those it
    # acts on (Diffusion Policy's n_obs steps are consecutive control steps).
    observe = traits.observe
    served, batched = traits.served, traits.batched

    def show(observation: dict) -> None:
        try:
            observe(observation)
        except KeyboardInterrupt:
            raise
        except BaseException as error:  # noqa: BLE001 - see PolicyFault
            raise PolicyFault(
                f"policy.observe raised {type(error).__name__}: {error}") from None

    clock = time.perf_counter
    env_step = env.step
    wants, call, receive, act = executor.wants, executor.infer, executor.receive, \
        executor.action
    called = "infer" if executor.needs is None else f"infer or policy.{executor.needs}"
    busy_until = 0  # the step at which the call in flight is ready
    applied: Any = None  # info["disturbance"] of the step it was applied at
    # the next call's delay as the executor plans with it: an estimate from the delays so
    # far, or with estimate=oracle the true one where the model knows it before the call
    expected = 0
    oracle = getattr(executor, "estimate", "max") == "oracle"
    called_delays = outcome.delays
    # what the steps sent, for the motion metrics (motion.episode_commands): (command, 0,
    # source, age) at a step the executor was asked about, (block, n, source, age) for the
    # n steps of a run, whose commands are block[:n]
    records: list[tuple[Any, int, int, float]] = []
    keep = records.append
    action: Any = None  # the last command sent: what a held step repeats
    # an executor's run (Executor.run): the next steps' commands, sent without asking it
    # step by step; where it has none, it is asked every step
    run = runs_of(executor)
    block: Any = ()
    at = left = 0
    longest = 0
    steps = during = 0
    env_time = total = 0.0
    best = -math.inf
    # the reward terms are counted by runs of equal steps (most steps repeat the one
    # before: a stage held), each run once it ends: a copy of its terms and its length
    seen: dict | None = None
    repeats = 0
    try:
        executor.reset()
        try:
            policy.reset(task)
        except KeyboardInterrupt:
            raise
        except BaseException as error:  # noqa: BLE001 - any policy fault is a row (PolicyFault)
            raise PolicyFault(f"policy.reset raised {type(error).__name__}: {error}") from None
        if observe is not None:
            show(obs)
        if delays is not None:
            expected = delays.expected() if oracle else delays.estimate()
        while True:
            if left > 0:
                action = block[at]
                at += 1
                left -= 1
            else:
                try:
                    start_call = steps >= busy_until and wants(steps, expected)
                except Exception as error:  # noqa: BLE001 - an executor's fault: this episode
                    raise ExecutorFault(executor, error) from None
                if start_call:
                    began = clock()
                    try:
                        output = call(policy, obs, steps, expected)
                    except KeyboardInterrupt:
                        raise
                    except BaseException as error:  # noqa: BLE001 - see PolicyFault
                        raise PolicyFault(
                            f"policy.{called} raised {type(error).__name__}: {error}") from None
                    latency = clock() - began
                    latencies.append(latency)
                    if served:
                        outcome.server_s.append(policy.last_compute_s)
                    if batched:
                        outcome.batch_sizes.append(policy.last_batch_size)
                        outcome.queue_s.append(policy.last_queue_s)
                    if recorder is not None:
                        recorder.on_infer(steps, latency)
                    chunk = check_chunk(output, shape, dtype)
                    if len(chunk) > longest:
                        longest = len(chunk)
                    delay = 0
                    if delays is not None:
                        delay = delays.delay(latency)
                        called_delays.append(delay)
                        expected = delays.expected() if oracle else delays.estimate()
                    busy_until = steps + delay
                    try:
                        receive(chunk, steps, delay)
                    except Exception as error:  # noqa: BLE001
                        raise ExecutorFault(executor, error) from None
                last = action
                try:
                    action = act(steps)
                except Exception as error:  # noqa: BLE001
                    raise ExecutorFault(executor, error) from None
                if action is None:  # no command for this step: the robot holds
                    action = hold(env, last)
                    keep((action, 0, -1, 0.0))
                else:  # chunks are not written to once returned (check_chunk)
                    source, age = executor.source, executor.age
                    keep((action, 0, source, age))
                    if run is not None:
                        try:
                            block = run(steps, expected)
                        except Exception as error:  # noqa: BLE001
                            raise ExecutorFault(executor, error) from None
                        left, at = (0 if block is None else len(block)), 0
                        if busy_until > steps:  # a call in flight: until it is ready
                            left = min(left, busy_until - 1 - steps)
                        if left:  # one step older each
                            keep((block, left, source, age + 1))
            if steps < busy_until:  # the policy is still thinking: the robot does not wait
                during += 1
            began = clock()
            obs, reward, terminated, truncated, info = env_step(action)
            env_time += clock() - began
            steps += 1
            reward = float(reward)
            total += reward
            if reward > best:
                best = reward
                outcome.steps_to_max_reward = steps
            terms = info.get("reward_terms")
            if terms:
                try:
                    fresh = terms != seen
                except Exception:  # noqa: BLE001 - values that do not compare (arrays)
                    fresh = True
                if fresh:  # copied: an env may reuse its dict from step to step
                    if repeats:
                        count_terms(outcome.term_steps, seen, repeats)
                    seen, repeats = dict(terms), 0
                repeats += 1
            if info.get("is_success") and not outcome.success:
                outcome.success = True
                outcome.steps_to_success = steps
            if "disturbance" in info and outcome.disturbance_step is None:
                outcome.disturbance_step = steps - 1  # applied before that step's physics
                applied = info["disturbance"]
            if "physics_error" in info:
                outcome.error = f"env: {info['physics_error']}"
            if recorder is not None:
                recorder.on_step(steps, obs, action, reward, info)
            if terminated or truncated:
                break
            if steps >= cap:
                outcome.error = (f"the env did not end the episode within {cap} steps "
                                 "(give it a step limit: max_steps)")
                break
            if observe is not None:
                show(obs)
        outcome.success_at_end = bool(steps and info.get("is_success"))
    except (PolicyFault, ExecutorFault) as fault:
        outcome.error = str(fault)
        outcome.success = False
    except KeyboardInterrupt:
        raise
    except BaseException as error:  # noqa: BLE001 - the env failing is recorded, not fatal
        outcome.error = f"env.step raised {type(error).__name__}: {error}"
        outcome.success = False
    outcome.steps_during_inference = during
    outcome.chunk_horizon = longest or None
    measuring = time.perf_counter()
    try:
        if repeats:  # the last run of reward terms
            count_terms(outcome.term_steps, seen, repeats)
        outcome.executor_stats = executor.stats() if hasattr(executor, "stats") else {}
        if left:  # the episode ended inside a run: its last left steps were not sent
            rows, n, source, age = records[-1]
            records[-1:] = [(rows, n - left, source, age)] if n > left else []
        # stacked once for the motion metrics and the reaction time (a list where the
        # commands are not arrays of one size)
        commands, runs = episode_commands(records)
        outcome.motion = run_metrics(commands, runs, period, joints)
        measures = getattr(suite, "reacts_to", None)
        if applied is not None and measures is not None and measures(applied):
            outcome.reaction_steps = suite.reaction_steps(env, applied, commands,
                                                          outcome.disturbance_step)
            # "never" needs the whole episode: one cut short by a fault may yet have
            outcome.reacted = True if outcome.reaction_steps is not None else (
                None if outcome.error else False)
    except Exception as error:  # noqa: BLE001 - a metric never costs the episode its row
        outcome.error = outcome.error or f"metrics raised {type(error).__name__}: {error}"
    outcome.metrics_s = time.perf_counter() - measuring
    outcome.steps = steps
    outcome.env_step_s = env_time
    outcome.cumulative_reward = total
    outcome.max_reward = best if steps else None
    if recorder is not None:
        recorder.close()
    outcome.wall_s = time.perf_counter() - start
    return outcome
