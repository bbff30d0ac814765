"""Building the parts of a run: the policy, the env an episode needs, and the ``Player`` that
plays planned episodes with them (in a worker or in-process).
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import json
import re
from collections.abc import Iterable
from typing import Any

import gymnasium as gym

from .envs.schema import obs_mode_for
from .errors import SetupError
from .harness import EpisodeOutcome, run_episode
from .plan import Plan, make_row
from .policies.base import PolicyTraits, traits_of
from .recording import recorder_for
from .registry import ensure_registered, make_policy, policy_factory
from .suites import Episode


def policy_from(name: str, checkpoint: str | None, policy_kwargs: dict[str, Any],
                device: str) -> Any:
    """The policy ``name``, given ``device`` when its factory takes one; SetupError if it
    cannot be built."""
    factory = policy_factory(name)
    kwargs = dict(policy_kwargs)
    try:
        accepts_device = "device" in inspect.signature(factory).parameters
    except (TypeError, ValueError):
        accepts_device = False
    if accepts_device and "device" not in kwargs:
        kwargs["device"] = device
    try:
        return make_policy(name, checkpoint=checkpoint, **kwargs)
    except KeyboardInterrupt:
        raise
    except BaseException as error:  # noqa: BLE001 - one line; SystemExit too (a policy's
        # argument or config parser), which would otherwise end the run with status 0
        hint = unexpected_keyword_hint(error, factory)
        raise SetupError(f"cannot build policy {name!r}: "
                         f"{type(error).__name__}: {error}{hint}") from None


def unexpected_keyword_hint(error: Exception, function: Any) -> str:
    """For "got an unexpected keyword argument 'X'": the arguments ``function`` takes,
    and the nearest to X."""
    match = re.search(r"unexpected keyword argument '(\w+)'", str(error))
    if not isinstance(error, TypeError) or match is None:
        return ""
    try:
        parameters = inspect.signature(function).parameters
    except (TypeError, ValueError):
        return ""
    names = [n for n, p in parameters.items() if n not in ("self", "checkpoint")
             and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    close = difflib.get_close_matches(match.group(1), names, n=1, cutoff=0.5)
    suggestion = f"did you mean {close[0]!r}? " if close else ""
    return f" ({suggestion}it takes {', '.join(names) or 'no arguments'})"


def env_entry_point(env_id: str) -> Any:
    """The callable a Gymnasium id builds its env with, or None."""
    try:
        entry = gym.spec(env_id).entry_point
        if callable(entry):
            return entry
        module, _, attribute = str(entry).partition(":")
        return getattr(importlib.import_module(module), attribute)
    except Exception:  # noqa: BLE001 - only for a hint
        return None


def env_kwargs_for(plan: Plan, episode: Episode, traits: PolicyTraits) -> dict[str, Any]:
    """gym.make arguments of ``episode``: its own (the user's, plus its suite's), the step
    limit the user chose, what recordings need, and, on an env of the observation schema,
    what the policy asks for with an obs_mode that renders nothing more."""
    config = plan.config
    kwargs = dict(episode.env_kwargs)
    if config.max_steps is not None:
        kwargs.update(plan.suite.step_limit_kwargs(config.max_steps))
    if config.video_dir:
        kwargs.setdefault("render_mode", "rgb_array")
    if not plan.suite.schema:  # another package's env: its own observations
        return kwargs
    # the recording shows every camera
    return with_policy_needs(kwargs, traits, {"images", "state"} if config.rerun_dir else ())


def with_policy_needs(kwargs: dict[str, Any], traits: PolicyTraits,
                      extra_keys: Iterable[str] = ()) -> dict[str, Any]:
    """``kwargs`` (an env of the observation schema) completed with what the policy asks for:
    its ``env_kwargs`` (e.g. the image size), then an obs_mode that provides its
    ``required_obs`` and ``extra_keys`` and renders nothing more; what ``kwargs`` sets wins."""
    kwargs = dict(kwargs)
    for key, value in traits.env_kwargs.items():
        kwargs.setdefault(key, value)
    kwargs.setdefault("obs_mode", obs_mode_for(set(traits.required_obs) | set(extra_keys)))
    return kwargs


class Player:
    """A policy, and the env of the episodes it is playing, that play planned episodes.

    The env is built for the first episode and kept while the next episodes need the same
    gym.make arguments; an episode of another task gets a new one.
    """

    def __init__(self, plan: Plan):
        self.plan = plan
        config = plan.config
        if not ensure_registered(config.env_id):
            raise SetupError(f"unknown env id {config.env_id!r}")
        if plan.policy_server is not None:  # --shared-policy: the run's one policy
            from .policies.remote.policy import RemotePolicy, RemotePolicyError

            url, token = plan.policy_server
            try:
                self.policy = RemotePolicy(url=url, token=token)
            except RemotePolicyError as error:
                raise SetupError(f"the shared policy: {error}") from None
        else:
            self.policy = policy_from(config.policy, config.checkpoint, config.policy_kwargs,
                                      config.device)
        try:
            self.traits = traits_of(self.policy)
        except ValueError as error:
            raise SetupError(f"policy {config.policy!r}: {error}") from None
        if not plan.suite.schema and not self.traits.raw_obs:
            raise SetupError(
                f"policy {config.policy!r} reads the reactvla-bench observation schema "
                f"(images, state), which {config.env_id} does not give; use a policy that "
                "takes an env's own observations, such as --policy sb3")
        self.executor = config.timing.executor_spec.build()
        try:
            self.executor.check_policy(self.traits, config.policy)
        except ValueError as error:
            raise SetupError(str(error)) from None
        self.env: gym.Env | None = None
        self._env_key = ""
        if plan.episodes:  # a checkpoint that does not fit fails here, not in every row
            self._env_for(plan.episodes[0])

    def _env_for(self, episode: Episode) -> gym.Env:
        kwargs = env_kwargs_for(self.plan, episode, self.traits)
        key = json.dumps(kwargs, sort_keys=True, default=str)
        if self.env is not None and key == self._env_key:
            return self.env
        self._close_env()
        env_id = self.plan.config.env_id
        try:
            env = gym.make(env_id, **kwargs)
        except KeyboardInterrupt:
            raise
        except BaseException as error:  # noqa: BLE001 - SystemExit too, as for a policy
            hint = unexpected_keyword_hint(error, env_entry_point(env_id))
            raise SetupError(f"cannot build env {env_id!r}: "
                             f"{type(error).__name__}: {error}{hint}") from None
        if self.traits.check_spaces is not None:
            try:
                self.traits.check_spaces(env.observation_space, env.action_space, env_id)
            except ValueError as error:
                env.close()
                raise SetupError(str(error)) from None
        self.env, self._env_key = env, key
        return env

    def play(self, episode: Episode) -> dict[str, Any]:
        config = self.plan.config
        try:
            env = self._env_for(episode)
        except SetupError as error:  # another task's env: this episode fails, not the run
            return make_row(self.plan, episode, EpisodeOutcome(error=f"setup: {error}"),
                            self.traits.num_parameters, self.traits.reference)
        recorder = recorder_for(config, env, episode)
        outcome = run_episode(env, self.policy, config.env_id, episode.seed, config.timing,
                              recorder, episode.reset_options, suite=self.plan.suite,
                              traits=self.traits, step_cap=episode.step_limit,
                              executor=self.executor)
        return make_row(self.plan, episode, outcome, self.traits.num_parameters,
                        self.traits.reference)

    def close(self) -> None:
        """Close the env, then release the policy (its ``close`` trait)."""
        self._close_env()
        if self.traits.close is not None:
            try:
                self.traits.close()
            except KeyboardInterrupt:
                raise
            except BaseException:  # noqa: BLE001 - nothing left to lose at the end of a run
                pass

    def _close_env(self) -> None:
        if self.env is not None:
            env, self.env = self.env, None
            env.close()
