"""The scripted experts solve both tasks (a few seeds here; benchmarks/roboimi_experts.py
runs seeds 0..99)."""

from __future__ import annotations

import numpy as np
import pytest

from reactvla_bench.registry import make_expert_for


@pytest.mark.parametrize("seed", [0, 17, 42])
def test_expert_succeeds(roboimi_id, make_env, seed):
    env = make_env(roboimi_id, obs_mode="state", max_episode_steps=400)
    expert = make_expert_for(roboimi_id)
    obs, _ = env.reset(seed=seed)
    expert.reset()
    total, done = 0.0, False
    while not done:
        action = expert.act(obs)
        assert action.shape == (16,) and action.dtype == np.float32
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
    assert not terminated, info.get("physics_error")
    assert info["is_success"], f"seed {seed}: expert failed, cumulative reward {total}"
    # Holding the final state earns the top reward at every remaining step.
    assert reward == env.unwrapped.task.max_reward


def test_expert_follows_the_policy_protocol(make_env):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="state")
    expert = make_expert_for("RoboIMI-Transfer-v0")
    assert set(expert.required_obs) == {"state", "env_state"}
    obs, _ = env.reset(seed=0)
    expert.reset(None)
    chunk = expert.infer(obs)
    assert chunk.shape == (1, 16) and chunk.dtype == np.float32


def test_expert_reset_restarts_the_script(make_env):
    env = make_env("RoboIMI-PegSocket-v0", obs_mode="state")
    expert = make_expert_for("RoboIMI-PegSocket-v0")
    first = []
    for _ in range(2):
        obs, _ = env.reset(seed=4)
        expert.reset()
        actions = []
        for _ in range(60):
            action = expert.act(obs)
            obs, *_ = env.step(action)
            actions.append(action)
        first.append(np.stack(actions))
    np.testing.assert_array_equal(first[0], first[1])
