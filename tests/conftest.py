"""Shared fixtures: every test is parametrized over the registry, so a new env is tested
the moment it is registered."""

from __future__ import annotations

import gymnasium as gym
import pytest

import reactvla_bench
from reactvla_bench.registry import env_ids

ROBOIMI_IDS = [env_id for env_id in env_ids() if env_id.startswith("RoboIMI-")]
SMALL_IMAGES = 32  # pixels; keeps rendering tests fast on a CPU rasteriser


@pytest.fixture(params=ROBOIMI_IDS)
def roboimi_id(request) -> str:
    return request.param


@pytest.fixture
def make_env():
    """gym.make that closes every env it made at teardown."""
    made = []

    def factory(env_id: str, **kwargs):
        env = gym.make(env_id, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


assert reactvla_bench.__version__
