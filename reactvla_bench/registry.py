"""The registries: suites of environments and policies, both found through entry points.

Suites register under the entry-point group ``reactvla_bench.suites`` (``suites.py`` has the
contract); the suite of an env id is the first that owns it, and any other Gymnasium id
belongs to ``GymnasiumSuite``.

Policies register under ``reactvla_bench.policies``: the entry point's name is the policy
name, its object a factory called as ``factory(checkpoint=None, **overrides)`` that returns
a policy. A package outside this repo adds ``--policy mine`` with one line of its own
``pyproject.toml``::

    [project.entry-points."reactvla_bench.policies"]
    mine = "my_package.policy:MyPolicy"

``--policy my_package.policy:MyPolicy`` also works without any registration.
"""

from __future__ import annotations

import difflib
import importlib
import sys
import warnings
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

from .gymnasium_suite import GymnasiumSuite
from .suites import SUITE_GROUP, Suite

POLICY_GROUP = "reactvla_bench.policies"

# ------------------------------------------------------------------------------- suites

_suites: list[Suite] | None = None
_fallback = GymnasiumSuite()


def suites() -> list[Suite]:
    """Every installed suite, by its ``order`` and then its name, each registered with
    Gymnasium. A suite that fails to load is left out with a warning."""
    global _suites
    if _suites is None:
        loaded = []
        for point in entry_points(group=SUITE_GROUP):
            try:
                suite = point.load()()
                suite.register()
            except Exception as error:  # noqa: BLE001 - another package's fault
                warnings.warn(f"suite {point.name!r} ({point.value}) cannot be loaded: "
                              f"{type(error).__name__}: {error}", stacklevel=2)
                continue
            loaded.append(suite)
        _suites = sorted(loaded, key=lambda suite: (suite.order, suite.name))
    return _suites


def register_envs() -> None:
    """Register every suite's environment ids; safe to call more than once."""
    for suite in suites():
        suite.register()


def silence_out_of_date_warnings() -> None:
    """In the CLI's processes: Gymnasium warns that an id with a newer version is out of
    date (RoboIMI-*-v0 beside v1); asking for it by name is a choice there, and every result
    row records the id. Library users keep Gymnasium's warning."""
    import warnings

    warnings.filterwarnings("ignore", message=r".*The environment \S+ is out of date")


def suite_for(env_id: str) -> Suite:
    """The suite that owns ``env_id``; ``GymnasiumSuite`` for any other id."""
    for suite in suites():
        if suite.owns(env_id):
            return suite
    return _fallback


def env_ids() -> list[str]:
    """The environment ids the installed suites register."""
    return [env_id for suite in suites() for env_id in suite.env_ids()]


def ensure_registered(env_id: str) -> bool:
    """Whether ``env_id`` can be made: a suite's id, a registered Gymnasium id, or one an
    import registers (``module:Env-v0``, gymnasium-robotics' ids)."""
    import gymnasium as gym

    register_envs()
    if suite_for(env_id) is not _fallback and env_id in gym.registry:
        return True
    return _fallback.ensure_registered(env_id)


def is_schema_env(env_id: str) -> bool:
    """Whether the env speaks the reactvla-bench observation schema and takes ``obs_mode``."""
    return suite_for(env_id).schema


def make_expert_for(env_id: str) -> Any:
    """The scripted expert of ``env_id``, where its suite has one (RoboIMI's tasks)."""
    return suite_for(env_id).expert(env_id)


def layouts() -> dict[str, Any]:
    """Table name -> the ``Layout`` of every suite that has one."""
    found = {}
    for suite in suites():
        for layout in suite.layouts():
            found[layout.name] = layout
    return found


# ----------------------------------------------------------------------------- policies

class UnknownPolicyError(ValueError):
    """No policy is registered under the requested name."""


_runtime_policies: dict[str, Callable[..., Any]] = {}


def register_policy(name: str, factory: Callable[..., Any]) -> None:
    """Register ``factory`` under ``name`` for this process (entry points cover the rest)."""
    _runtime_policies[name] = factory


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=POLICY_GROUP)}


def policy_names() -> list[str]:
    """Every policy name known: installed entry points and runtime registrations."""
    return sorted(set(_entry_points()) | set(_runtime_policies))


def policy_factory(name: str) -> Callable[..., Any]:
    """The factory of policy ``name``, or of ``module:attribute``."""
    if name in _runtime_policies:
        return _runtime_policies[name]
    points = _entry_points()
    if name in points:
        return points[name].load()
    if ":" in name:
        module, _, attribute = name.partition(":")
        try:
            return getattr(importlib.import_module(module), attribute)
        except (ImportError, AttributeError) as error:
            hint = ""
            if isinstance(error, ModuleNotFoundError) and error.name == module \
                    and "" not in sys.path:
                hint = " (a module in the current folder needs PYTHONPATH=.)"
            raise UnknownPolicyError(f"cannot load policy {name!r}: {error}{hint}") from None
    match = difflib.get_close_matches(name, policy_names(), n=1, cutoff=0.4)
    hint = f" (did you mean {match[0]!r}?)" if match else ""
    raise UnknownPolicyError(
        f"unknown policy {name!r}{hint}; registered: {', '.join(policy_names())}"
    )


def make_policy(name: str, checkpoint: str | None = None, **overrides: Any):
    """Build policy ``name`` from ``checkpoint`` with hyperparameter ``overrides``."""
    return policy_factory(name)(checkpoint=checkpoint, **overrides)
