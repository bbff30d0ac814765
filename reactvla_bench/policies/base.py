"""The policy protocol and its optional traits (docs/architecture.md, "The policy contract").

A policy is anything with ``reset(task)`` once per episode and ``infer(obs)`` returning the
``(K, action_dim)`` float32 numpy actions to execute before the next call: an action chunk,
``K = 1`` for a per-step policy. Returning host arrays means GPU work has finished when
``infer`` returns, so the harness's timer around it measures the true latency.

Everything else a policy may tell the harness is an optional attribute, a *trait*. The
traits are declared once, in ``TRAITS`` below, with their defaults and meanings, and read
through ``traits_of`` alone: no other module looks for an optional attribute of a policy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from ..envs.schema import OBS_KEYS


@dataclass(frozen=True)
class TaskSpec:
    """What a policy is told about the episode it is about to play."""

    env_id: str
    instruction: str
    observation_space: gym.Space
    action_space: gym.Space
    control_hz: float
    seed: int | None = None  # the episode's reset seed (replay uses it to find its demo)
    # what else the env's reset info says that a policy may read (harness.TASK_EXTRAS):
    # ``env_state_layout``, the observable name -> [start, stop) of ``obs["env_state"]``
    extras: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Policy(Protocol):
    def reset(self, task: TaskSpec) -> None: ...

    def infer(self, obs: dict) -> np.ndarray: ...


# attribute -> (default, meaning). The README's "Write your own policy" lists these.
TRAITS: dict[str, tuple[Any, str]] = {
    "required_obs": (("images", "state"),
                     "the observation keys the policy reads (of images, state, env_state); "
                     "the env is built with the cheapest obs_mode that gives them"),
    "env_kwargs": ({}, "gym.make arguments the policy needs, e.g. {'image_size': 224}; the "
                       "user's --env-kwargs win"),
    "observe": (None, "observe(obs): called with every observation (after reset and after "
                      "each step, before any infer on it), for a policy with an observation "
                      "history; infer alone sees an observation only every K steps"),
    "observes": (None, "False turns a defined observe() off (a model built without a "
                       "history); default: whether observe is defined"),
    "raw_obs": (False, "True: the policy reads any env's own observation (SB3) or none "
                       "(random), so it may run on envs outside the observation schema"),
    "check_spaces": (None, "check_spaces(observation_space, action_space, env_id): raises "
                           "ValueError when a checkpoint does not fit the env; called once "
                           "before any episode"),
    "num_parameters": (None, "an int, or a method returning one: the parameter count shown "
                             "in the results"),
    "last_compute_s": (None, "a served policy: the server's own compute time of the last "
                             "infer, recorded beside the end-to-end latency"),
    "close": (None, "close(): release what the policy holds (a connection, a device), "
                    "called once when the run is done with it"),
    "infer_guided": (None, "infer_guided(obs, prefix, weights, max_guidance, "
                           "guidance='capped'): a chunk, as long as infer's, whose first "
                           "actions follow prefix (the previous chunk's actions for the "
                           "steps from this observation on) under the per-step weights; "
                           "guidance 'capped' caps each sampling step's correction at 1 "
                           "(min(1, step length x weight)), 'pigdm' keeps RTC's published "
                           "weight (policies/common/guidance.py); what --executor rtc calls "
                           "(a policy that generates by flow or diffusion)"),
    "infer_samples": (None, "infer_samples(obs, n, weak=False): n chunks (n, K, action_dim), "
                            "each as long as infer's, from one forward pass of batch n with "
                            "independent noise; weak=True draws them from the weak policy "
                            "(weak_checkpoint=DIR) and leaves the observation history as it "
                            "was; what --executor bid calls (a policy that generates by flow "
                            "or diffusion)"),
    "fork": (None, "fork(): another session of this policy on the same weights (not "
                   "copied), with an episode state of its own; a batched server (serve "
                   "--max-batch) gives one to each client instead of loading a copy"),
    "infer_batch": (None, "infer_batch(requests): for [(session, obs)] pairs, sessions "
                          "forked from this policy, one entry a request in one forward "
                          "pass: the chunk its own infer would give, or the exception that "
                          "request alone raised (a row fails alone; raising fails them "
                          "all); default: each session's infer in turn (infer_each)"),
    "infer_guided_batch": (None, "infer_guided_batch(requests): infer_batch for guided "
                                 "inference: [(session, obs, Guide)] triples (a Guide holds "
                                 "infer_guided's prefix, weights, max_guidance and guidance), "
                                 "one entry a request, in one forward pass per guidance "
                                 "setting; default: each session's infer_guided in turn "
                                 "(guided_each)"),
    "last_batch_size": (None, "a served policy: how many requests shared the server's "
                              "forward pass of the last infer"),
    "last_queue_s": (None, "a served policy: how long the last infer waited on the server "
                           "for its batch to form"),
    "reference": (False, "True: a reference point (hold, random, scripted, replay), not a "
                         "method; leaderboards mark it and compare only the methods"),
}


def infer_each(requests: Sequence[tuple[Any, dict]]) -> list:
    """``infer_batch``'s default: each (session, obs) pair by the session's own infer, its
    row the chunk or the exception that infer raised. A session that raises fails alone and
    nothing is run twice: a stateful policy (one that counts its calls or keeps a history)
    sees each of its requests exactly once, whatever its neighbours sent."""
    rows: list = []
    for session, obs in requests:
        try:
            rows.append(session.infer(obs))
        except KeyboardInterrupt:
            raise
        except BaseException as error:  # noqa: BLE001 - this request's fault, told to it alone
            rows.append(error)
    return rows


@dataclass(frozen=True)
class Guide:
    """What one guided request asks besides its observation: ``infer_guided``'s arguments."""

    prefix: np.ndarray
    weights: np.ndarray
    max_guidance: float
    guidance: str = "capped"


def guided_each(requests: Sequence[tuple[Any, dict, Guide]]) -> list:
    """``infer_guided_batch``'s default: each (session, obs, guide) by the session's own
    ``infer_guided``, its row the chunk or the exception that call raised."""
    rows: list = []
    for session, obs, guide in requests:
        try:
            rows.append(session.infer_guided(obs, guide.prefix, guide.weights,
                                             guide.max_guidance, guide.guidance))
        except KeyboardInterrupt:
            raise
        except BaseException as error:  # noqa: BLE001 - this request's fault, told to it alone
            rows.append(error)
    return rows


def row_answer(row: Any) -> Any:
    """One row of ``infer_batch`` as ``infer`` gives it: the chunk, or its exception raised."""
    if isinstance(row, BaseException):
        raise row
    return row


@dataclass(frozen=True)
class PolicyTraits:
    """A policy's traits, read once (``traits_of``) and then used on the hot path."""

    required_obs: tuple[str, ...]
    env_kwargs: Mapping[str, Any]
    observe: Callable[[dict], None] | None  # None: the harness never calls it
    raw_obs: bool
    check_spaces: Callable[[gym.Space, gym.Space, str], None] | None
    num_parameters: int | None
    served: bool  # whether last_compute_s is reported after each infer
    close: Callable[[], None] | None  # None: nothing to release
    reference: bool = False  # a reference point, not a method
    infer_guided: Callable[..., Any] | None = None  # real-time chunking's guided inference
    infer_samples: Callable[..., Any] | None = None  # bidirectional decoding's n samples
    fork: Callable[[], Any] | None = None  # None: a batched server builds a copy per client
    infer_batch: Callable[[Sequence[tuple[Any, dict]]], list] = infer_each
    infer_guided_batch: Callable[[Sequence[tuple[Any, dict, Guide]]], list] = guided_each
    batched: bool = False  # whether last_batch_size and last_queue_s follow each infer


def traits_of(policy: Any) -> PolicyTraits:
    """The traits of ``policy``, each its declared value or the default of ``TRAITS``."""
    def trait(name: str) -> Any:
        return getattr(policy, name, TRAITS[name][0])

    keys = tuple(trait("required_obs"))
    unknown = set(keys) - set(OBS_KEYS)
    if unknown:
        raise ValueError(f"policy asks for unknown observation keys {sorted(unknown)}")
    observe = trait("observe")
    observes = trait("observes")
    if not callable(observe) or observes is False:
        observe = None
    count = trait("num_parameters")
    if callable(count):
        count = count()
    check = trait("check_spaces")
    close = trait("close")
    guided = trait("infer_guided")
    samples = trait("infer_samples")
    fork = trait("fork")
    batch = trait("infer_batch")
    guided_batch = trait("infer_guided_batch")
    return PolicyTraits(
        required_obs=keys,
        env_kwargs=dict(trait("env_kwargs") or {}),
        observe=observe,
        raw_obs=bool(trait("raw_obs")),
        check_spaces=check if callable(check) else None,
        num_parameters=None if count is None else int(count),
        served=hasattr(policy, "last_compute_s"),
        close=close if callable(close) else None,
        reference=bool(trait("reference")),
        infer_guided=guided if callable(guided) else None,
        infer_samples=samples if callable(samples) else None,
        fork=fork if callable(fork) else None,
        infer_batch=batch if callable(batch) else infer_each,
        infer_guided_batch=guided_batch if callable(guided_batch) else guided_each,
        batched=hasattr(policy, "last_batch_size"),
    )

