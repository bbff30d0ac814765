"""The suite of any Gymnasium id that no other suite owns: gymnasium-robotics' Fetch and
Kitchen, a user's own env, ``module:Env-v0`` ids.

Its episodes are seeds ``seed + i`` under the env's registered step limit, its hold action
is the zero-order hold of ``suites.zero_order_hold`` (repeat the last command), its envs
keep their own observations (a policy needs ``raw_obs`` to run on them), and their results
go to the leaderboard's generic runs table.
"""

from __future__ import annotations

import contextlib
import importlib
import io

import gymnasium as gym

from .suites import Suite

# Packages whose import registers Gymnasium ids; tried, in order, for an id not yet known.
ENV_PROVIDERS = ("gymnasium_robotics",)


class GymnasiumSuite(Suite):
    name = "gymnasium"
    schema = False

    def owns(self, env_id: str) -> bool:
        return True  # the fallback: asked last

    def ensure_registered(self, env_id: str) -> bool:
        """Whether ``env_id`` can be made, importing what registers it: a module named in
        Gymnasium's ``module:Env-v0`` form, or an installed provider package."""
        if ":" in env_id:
            module, _, env_id = env_id.partition(":")
            try:
                importlib.import_module(module)
            except ImportError:
                return False
        if env_id in gym.registry:
            return True
        for module in ENV_PROVIDERS:
            try:
                # gymnasium-robotics prints a note on its Adroit v1 rewards at import
                with contextlib.redirect_stdout(io.StringIO()), \
                        contextlib.redirect_stderr(io.StringIO()):
                    gym.register_envs(importlib.import_module(module))
            except ImportError:
                continue
            if env_id in gym.registry:
                return True
        return False
