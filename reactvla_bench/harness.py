"""One evaluation episode: the harness loop of DESIGN.md, with its two timing modes.

``sync``: the simulation waits for the policy, as every benchmark does. ``simulated``: the
simulation keeps running while the policy thinks. Each ``infer`` call lets
``ceil(latency / control period)`` control steps pass before its chunk starts, with the
latency either fixed (deterministic) or the one just measured; meanwhile the robot holds its
last command, or, with ``continue_chunk``, keeps executing the previous chunk (inference is
then started that many steps before the chunk runs out, as asynchronous-inference
deployments do). A slow policy so loses control steps exactly as it would on a robot.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .policies.base import TaskSpec

TIMING_MODES = ("sync", "simulated")


@dataclass(frozen=True)
class Timing:
    mode: str = "sync"
    latency_ms: float | None = None  # simulated mode: fixed latency; None: the measured one
    continue_chunk: bool = False
    warmup_calls: int = 3  # per episode, executed but left out of the latency statistics

    def __post_init__(self):
        if self.mode not in TIMING_MODES:
            raise ValueError(f"timing mode must be one of {TIMING_MODES}, got {self.mode!r}")
        if self.latency_ms is not None and self.latency_ms < 0:
            raise ValueError(f"latency must be >= 0 ms, got {self.latency_ms}")
        if self.warmup_calls < 0:
            raise ValueError(f"warm-up calls must be >= 0, got {self.warmup_calls}")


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
    success: bool = False
    steps: int = 0
    steps_to_success: int | None = None
    latencies_s: list[float] = field(default_factory=list)
    env_step_s: float = 0.0
    wall_s: float = 0.0
    steps_during_inference: int = 0
    error: str = ""


def check_chunk(chunk: Any, action_shape: tuple[int, ...]) -> np.ndarray:
    """The policy's output as a float32 (K, action_dim) array; PolicyFault if it is not one.

    A single action of shape ``action_shape`` is accepted as a chunk of one.
    """
    try:
        array = np.asarray(chunk, dtype=np.float32)
    except (TypeError, ValueError) as error:
        raise PolicyFault(f"policy returned a non-numeric action ({error})") from None
    if array.shape == action_shape:
        array = array[None]
    if array.ndim != len(action_shape) + 1 or array.shape[1:] != action_shape \
            or array.shape[0] == 0:
        raise PolicyFault(f"policy returned shape {array.shape}, expected (K, "
                          f"{', '.join(map(str, action_shape))}) with K >= 1")
    if not np.all(np.isfinite(array)):
        raise PolicyFault("policy returned non-finite actions (NaN or Inf)")
    return array


def hold_command(env: Any) -> np.ndarray:
    """What the robot does before its first command: hold its current targets."""
    raw = getattr(env, "unwrapped", env)
    if hasattr(raw, "hold_action"):
        return np.asarray(raw.hold_action(), dtype=np.float32)
    return np.zeros(env.action_space.shape, dtype=np.float32)


def run_episode(env: Any, policy: Any, env_id: str, seed: int, timing: Timing,
                recorder: Recorder | None = None) -> EpisodeOutcome:
    """Roll ``policy`` out for one episode of ``env`` from ``reset(seed=seed)``.

    Never raises for a policy's misbehaviour: the episode ends and ``error`` says why.
    """
    outcome = EpisodeOutcome()
    start = time.perf_counter()
    raw = env.unwrapped
    obs, info = env.reset(seed=seed)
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
    shape = env.action_space.shape
    queue: deque[np.ndarray] = deque()
    last_action: np.ndarray | None = None
    done = False

    def step(action: np.ndarray) -> None:
        nonlocal obs, last_action, done
        began = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(action)
        outcome.env_step_s += time.perf_counter() - began
        outcome.steps += 1
        outcome.cumulative_reward += float(reward)
        outcome.max_reward = reward if outcome.max_reward is None \
            else max(outcome.max_reward, reward)
        if info.get("is_success") and not outcome.success:
            outcome.success = True
            outcome.steps_to_success = outcome.steps
        if "physics_error" in info:
            outcome.error = f"env: {info['physics_error']}"
        if recorder is not None:
            recorder.on_step(outcome.steps, obs, action, float(reward), info)
        last_action = action
        done = terminated or truncated

    def delay_steps(latency_s: float) -> int:
        if timing.mode != "simulated" or period == 0.0:
            return 0
        used = timing.latency_ms / 1000.0 if timing.latency_ms is not None else latency_s
        return math.ceil(used / period - 1e-9)

    try:
        try:
            policy.reset(task)
        except Exception as error:  # noqa: BLE001 - any policy fault becomes a row
            raise PolicyFault(f"policy.reset raised {type(error).__name__}: {error}") from None
        expected_delay = delay_steps(0.0)
        while not done:
            early = timing.mode == "simulated" and timing.continue_chunk
            if not queue or (early and len(queue) <= expected_delay):
                began = time.perf_counter()
                try:
                    chunk = policy.infer(obs)
                except Exception as error:  # noqa: BLE001
                    raise PolicyFault(
                        f"policy.infer raised {type(error).__name__}: {error}") from None
                latency = time.perf_counter() - began
                outcome.latencies_s.append(latency)
                if recorder is not None:
                    recorder.on_infer(outcome.steps, latency)
                chunk = check_chunk(chunk, shape)
                expected_delay = delay_steps(latency)
                for _ in range(expected_delay):
                    if done:
                        break
                    if timing.continue_chunk and queue:
                        step(queue.popleft())
                    else:
                        step(last_action if last_action is not None else hold_command(env))
                    outcome.steps_during_inference += 1
                queue.clear()
                queue.extend(chunk)
            if not done:
                step(queue.popleft())
    except PolicyFault as fault:
        outcome.error = str(fault)
        outcome.success = False
    except Exception as error:  # noqa: BLE001 - the env failing is recorded, not fatal
        outcome.error = f"env.step raised {type(error).__name__}: {error}"
        outcome.success = False
    if recorder is not None:
        recorder.close()
    outcome.wall_s = time.perf_counter() - start
    return outcome
