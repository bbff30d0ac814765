"""Shared fixtures: every test is parametrized over the registry, so a new env is tested
the moment it is registered."""

from __future__ import annotations

import importlib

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


@pytest.fixture(scope="module")
def libero():
    """The LIBERO package as the suite loads it; a test that needs it is skipped where it
    is not installed (``.ci/run`` installs it)."""
    from reactvla_bench.envs.libero_wrappers import loader

    try:
        return loader.libero()
    except ImportError as error:
        pytest.skip(str(error))


@pytest.fixture(scope="module")
def learned_checkpoints(tmp_path_factory):
    """Tiny checkpoints of the three learned policies, a few steps on two demos of
    RoboIMI-Transfer-v0 (the batching tests')."""
    pytest.importorskip("torch")
    from reactvla_bench.collect import collect

    folder = tmp_path_factory.mktemp("batching")
    demos = folder / "demos.hdf5"
    collect("RoboIMI-Transfer-v0", 2, demos, env_kwargs={"max_episode_steps": 60, "image_size": 32},
            keep_failed=True, progress=False)
    out = {}
    for policy in ("reactvla", "act", "diffusion"):
        module = importlib.import_module(f"reactvla_bench.policies.{policy}.training")
        out[policy] = module.train([str(demos)], str(folder / policy), config_name="tiny",
                                   steps=3, checkpoint_every=3, progress=False).checkpoint
    return out
