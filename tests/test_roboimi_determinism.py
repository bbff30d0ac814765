"""Same seed and actions: the same episode, bit for bit. Different seeds: different starts."""

from __future__ import annotations

import numpy as np
from conftest import SMALL_IMAGES


def rollout(env, seed: int, actions: np.ndarray):
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for action in actions:
        obs, reward, *_ = env.step(action)
        observations.append(obs)
        rewards.append(reward)
    return observations, rewards


def assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    else:
        np.testing.assert_array_equal(a, b)


def test_same_seed_same_episode(roboimi_id, make_env):
    env_a = make_env(roboimi_id, obs_mode="all", image_size=SMALL_IMAGES)
    env_b = make_env(roboimi_id, obs_mode="all", image_size=SMALL_IMAGES)
    rng = np.random.default_rng(0)
    low, high = env_a.action_space.low, env_a.action_space.high
    actions = rng.uniform(low, high, size=(40, 16)).astype(np.float32)
    obs_a, rewards_a = rollout(env_a, 7, actions)
    obs_b, rewards_b = rollout(env_b, 7, actions)
    assert rewards_a == rewards_b
    for a, b in zip(obs_a, obs_b, strict=True):
        assert_same(a, b)
    # The same env, reset again with the same seed, repeats itself too.
    obs_c, rewards_c = rollout(env_a, 7, actions)
    assert rewards_c == rewards_a
    assert_same(obs_c[-1], obs_a[-1])


def test_different_seeds_place_objects_differently(roboimi_id, make_env):
    env = make_env(roboimi_id, obs_mode="state")
    starts = np.stack([env.reset(seed=seed)[0]["env_state"] for seed in range(20)])
    assert len({tuple(row) for row in starts.round(6)}) == 20
    task = env.unwrapped.task
    for i, name in enumerate(task.objects):
        xy = starts[:, 7 * i : 7 * i + 2]
        placement = task.placements[name]
        assert np.all((xy[:, 0] >= placement.x[0]) & (xy[:, 0] <= placement.x[1]))
        assert np.all((xy[:, 1] >= placement.y[0]) & (xy[:, 1] <= placement.y[1]))
        assert xy[:, 0].std() > 0.02 and xy[:, 1].std() > 0.02


def test_reset_without_seed_continues_the_generator(make_env):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="state")
    first = env.reset(seed=3)[0]["env_state"]
    second = env.reset()[0]["env_state"]
    assert not np.array_equal(first, second)
