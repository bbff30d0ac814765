"""Envs that misbehave on purpose, for the hardening tests (``odd_envs:Flaky-v0`` from the
command line, with this folder on the path)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class FlakyEnv(gym.Env):
    """Raises in reset on seed 3."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    metadata = {"render_fps": 10}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed == 3:
            raise RuntimeError("the simulator would not start")
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 1.0, False, False, {}


class EndlessEnv(FlakyEnv):
    """Never ends an episode, and is registered without a step limit."""

    def reset(self, *, seed=None, options=None):
        gym.Env.reset(self, seed=seed)
        return np.zeros(2, np.float32), {}


if "Flaky-v0" not in gym.registry:
    gym.register("Flaky-v0", entry_point=FlakyEnv, max_episode_steps=5)
