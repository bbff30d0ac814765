"""One evaluation episode: the episode loop (docs/architecture.md, "The episode loop"), with
its two timing modes.

``sync``: the simulation waits for the policy, as every benchmark does. ``simulated``: the
simulation keeps running while the policy thinks. Each ``infer`` call lets
``ceil(latency / control period)`` control steps pass before its chunk starts, with the
latency either fixed (deterministic) or the one just measured. Meanwhile the robot is sent
its suite's hold action (``Suite.hold_action``: position control keeps its targets,
delta end-effector control a zero motion), or, with ``continue_chunk``, keeps executing the
previous chunk (inference is then started that many steps before the chunk runs out, as
asynchronous-inference deployments do). A slow policy so loses control steps exactly as it
would on a robot.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .errors import SettingError
from .policies.base import PolicyTraits, TaskSpec, traits_of

TIMING_MODES = ("sync", "simulated")
# Steps after which an episode whose env sets no step limit of its own is stopped.
DEFAULT_STEP_CAP = 100_000


@dataclass(frozen=True)
class Timing:
    """How the simulation and the policy share time. ``latency_ms`` and ``continue_chunk``
    belong to simulated timing alone; setting either in sync mode is an error."""

    mode: str = "sync"
    latency_ms: float | None = None  # simulated mode: fixed latency; None: the measured one
    continue_chunk: bool = False
    warmup_calls: int = 3  # per episode, executed but left out of the latency statistics

    def __post_init__(self):
        if self.mode not in TIMING_MODES:
            raise SettingError("timing", f"must be one of {TIMING_MODES}, got {self.mode!r}")
        if self.latency_ms is not None:
            if self.mode != "simulated":
                raise SettingError("latency_ms", "applies to simulated timing only")
            if not math.isfinite(self.latency_ms) or self.latency_ms < 0:
                raise SettingError("latency_ms", f"must be a finite number >= 0, got "
                                                 f"{self.latency_ms}")
        if self.continue_chunk and self.mode != "simulated":
            raise SettingError("continue_chunk", "applies to simulated timing only")
        if self.warmup_calls < 0:
            raise SettingError("warmup_calls", f"must be >= 0, got {self.warmup_calls}")

    @property
    def simulated(self) -> bool:
        return self.mode == "simulated"


def count_terms(counts: dict[str, int], terms: dict[str, Any]) -> None:
    """Add one step of ``terms`` to ``counts``: each term that is on (> 0) counts a step;
    a ``stage`` term counts a step for the stage it is at (``stage 3``)."""
    for name, value in terms.items():
        if not value or not isinstance(value, int | float) or value <= 0:
            continue
        key = f"{name} {int(value)}" if name == "stage" else name
        counts[key] = counts.get(key, 0) + 1


class PolicyFault(Exception):
    """The policy misbehaved: it raised, or returned a non-finite or misshapen chunk."""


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
    env_step_s: float = 0.0
    wall_s: float = 0.0
    steps_during_inference: int = 0
    steps_to_max_reward: int | None = None  # first step the episode's best reward was reached
    # steps during which each reward term was on (info["reward_terms"]): a term by name, a
    # staged reward ("stage") by each stage reached
    term_steps: dict[str, int] = field(default_factory=dict)
    error: str = ""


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
    # One reduction is cheaper than an elementwise test; the sum of finite values is finite
    # unless it overflows, and then the exact test decides.
    if not math.isfinite(array.sum()) and not np.isfinite(array).all():
        raise PolicyFault("policy returned non-finite actions (NaN or Inf)")
    return array


HoldAction = Callable[[Any, "np.ndarray | None"], np.ndarray]  # (env, last action) -> action


def run_episode(env: Any, policy: Any, env_id: str, seed: int, timing: Timing,
                recorder: Recorder | None = None, reset_options: dict | None = None, *,
                hold: HoldAction | None = None, traits: PolicyTraits | None = None,
                step_cap: int | None = None) -> EpisodeOutcome:
    """Roll ``policy`` out for one episode of ``env`` from ``reset(seed=seed,
    options=reset_options)``. ``hold`` is what the robot is sent at a step with no new
    command (default: the hold action of ``env_id``'s suite); ``traits`` the policy's
    (default: read from it now). An env that has not ended the episode after ``step_cap``
    steps (default ``DEFAULT_STEP_CAP``) is stopped there, with an error.

    Never raises for a policy's misbehaviour: the episode ends and ``error`` says why.
    """
    if hold is None:
        from .registry import suite_for

        hold = suite_for(env_id).hold_action
    if traits is None:
        traits = traits_of(policy)
    outcome = EpisodeOutcome()
    start = time.perf_counter()
    raw = env.unwrapped
    try:
        obs, info = env.reset(seed=seed, options=reset_options)
    except Exception as error:  # noqa: BLE001 - an env that cannot start is a row too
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
    )
    if recorder is not None:
        recorder.on_reset(obs, info)
    period = 1.0 / task.control_hz if task.control_hz else 0.0
    cap = step_cap or DEFAULT_STEP_CAP
    shape = env.action_space.shape
    dtype = env.action_space.dtype if env.action_space.dtype is not None else np.float32
    if np.dtype(dtype).kind == "f":
        dtype = np.float32  # continuous actions travel as float32, whatever the space says
    simulated = timing.simulated and period > 0.0
    continue_chunk = simulated and timing.continue_chunk

    def delay_steps(latency_s: float) -> int:
        if not simulated:
            return 0
        used = timing.latency_ms / 1000.0 if timing.latency_ms is not None else latency_s
        return math.ceil(used / period - 1e-9)

    # This loop runs once per control step: its own cost is the harness overhead that
    # benchmarks/harness_overhead.py measures, so the counters are locals and the common
    # path (sync, chunk in hand) is a deque pop and the env step.
    latencies = outcome.latencies_s
    # A policy with an observation history sees every observation, not only those it
    # acts on (Diffusion Policy's n_obs steps are consecutive control steps).
    observe = traits.observe
    served = traits.served

    def show(observation: dict) -> None:
        try:
            observe(observation)
        except Exception as error:  # noqa: BLE001
            raise PolicyFault(
                f"policy.observe raised {type(error).__name__}: {error}") from None

    clock = time.perf_counter
    env_step = env.step
    chunk = np.empty((0, *shape), dtype=dtype)  # the chunk being executed...
    next_row = 0  # ...and the index of its next action
    previous: list[np.ndarray] = []  # continue_chunk: the older chunk's remainder, reversed
    delay_left = 0  # simulated: control steps still to pass before the new chunk starts
    last_action: np.ndarray | None = None
    done = False
    steps = during = 0
    env_time = total = 0.0
    best = -math.inf
    try:
        try:
            policy.reset(task)
        except Exception as error:  # noqa: BLE001 - any policy fault becomes a row
            raise PolicyFault(f"policy.reset raised {type(error).__name__}: {error}") from None
        if observe is not None:
            show(obs)
        expected_delay = delay_steps(0.0)
        while not done:
            if not delay_left and (next_row == len(chunk) or (
                    continue_chunk and len(chunk) - next_row <= expected_delay)):
                began = clock()
                try:
                    output = policy.infer(obs)
                except Exception as error:  # noqa: BLE001
                    raise PolicyFault(
                        f"policy.infer raised {type(error).__name__}: {error}") from None
                latency = clock() - began
                latencies.append(latency)
                if served:
                    outcome.server_s.append(policy.last_compute_s)
                if recorder is not None:
                    recorder.on_infer(steps, latency)
                if simulated:
                    expected_delay = delay_left = delay_steps(latency)
                    previous = list(chunk[next_row:][::-1]) if continue_chunk else []
                chunk, next_row = check_chunk(output, shape, dtype), 0
            if delay_left:  # the policy is still thinking: the robot does not wait
                delay_left -= 1
                during += 1
                action = previous.pop() if previous else hold(env, last_action)
            else:
                action = chunk[next_row]
                next_row += 1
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
                count_terms(outcome.term_steps, terms)
            if info.get("is_success") and not outcome.success:
                outcome.success = True
                outcome.steps_to_success = steps
            if "physics_error" in info:
                outcome.error = f"env: {info['physics_error']}"
            if recorder is not None:
                recorder.on_step(steps, obs, action, reward, info)
            last_action = action
            done = terminated or truncated
            if not done and steps >= cap:
                outcome.error = (f"the env did not end the episode within {cap} steps "
                                 "(give it a step limit: max_steps)")
                break
            if observe is not None and not done:
                show(obs)
        outcome.success_at_end = bool(steps and info.get("is_success"))
    except PolicyFault as fault:
        outcome.error = str(fault)
        outcome.success = False
    except Exception as error:  # noqa: BLE001 - the env failing is recorded, not fatal
        outcome.error = f"env.step raised {type(error).__name__}: {error}"
        outcome.success = False
    outcome.steps_during_inference = during
    outcome.steps = steps
    outcome.env_step_s = env_time
    outcome.cumulative_reward = total
    outcome.max_reward = best if steps else None
    if recorder is not None:
        recorder.close()
    outcome.wall_s = time.perf_counter() - start
    return outcome
