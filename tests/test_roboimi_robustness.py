"""Malformed actions raise clear errors; random and extreme actions never crash the physics
(benchmarks/roboimi_robustness.py runs 200 full episodes)."""

from __future__ import annotations

import numpy as np
import pytest


def test_random_and_extreme_actions(roboimi_id, make_env):
    env = make_env(roboimi_id, obs_mode="state", max_episode_steps=150)
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(1)
    for episode in range(4):
        obs, _ = env.reset(seed=episode)
        done = False
        while not done:
            kind = rng.integers(3)
            if kind == 0:
                action = rng.uniform(low, high)
            else:  # bang-bang between the extremes of the action space
                action = np.where(rng.random(16) < 0.5, low, high)
            obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
            assert np.all(np.isfinite(obs["state"])) and np.all(np.isfinite(obs["env_state"]))
            assert 0.0 <= reward <= env.unwrapped.task.max_reward
            if terminated:
                assert "physics_error" in info
            done = terminated or truncated


@pytest.mark.parametrize("action, message", [
    (np.zeros(15), "shape"),
    (np.zeros((1, 16)), "shape"),
    (np.full(16, np.nan), "non-finite"),
    (np.r_[np.zeros(15), np.inf], "non-finite"),
])
def test_malformed_action_raises(make_env, action, message):
    env = make_env("RoboIMI-PegSocket-v0", obs_mode="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_out_of_range_action_is_clipped(make_env):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="state")
    env.reset(seed=0)
    env.step(np.full(16, 100.0, dtype=np.float32))
    np.testing.assert_allclose(env.unwrapped.data.ctrl, env.action_space.high, rtol=1e-6)


def test_divergence_ends_the_episode_with_physics_error(make_env):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="state")
    obs, _ = env.reset(seed=0)
    raw = env.unwrapped
    raw.data.qvel[:] = 1e12  # an impossible state: the integrator must blow up
    obs, reward, terminated, truncated, info = env.step(obs["state"])
    assert terminated and not truncated
    assert "diverged" in info["physics_error"]
    assert reward == 0.0
    assert np.all(np.isfinite(obs["state"]))
