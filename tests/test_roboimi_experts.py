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


@pytest.mark.parametrize("env_id", ["RoboIMI-PegSocket-v1", "RoboIMI-Transfer-v1"])
def test_a_scripted_chunk_is_the_plan_from_its_observation_on(make_env, env_id):
    """The executors' contract: a call at step t returns the plan for t, t + 1, ...; a call
    before the previous chunk ran out re-plans the overlap (async, ensemble), and after
    held steps the plan resumes where it stopped (hold)."""
    from reactvla_bench.policies.base import TaskSpec
    from reactvla_bench.registry import make_policy

    env = make_env(env_id, obs_mode="state")
    obs, _ = env.reset(seed=3)
    task = TaskSpec(env_id, "", env.observation_space, env.action_space, 50.0, 3)

    def plan(calls: list[int]) -> list[np.ndarray]:
        """Chunks of calls at the given steps, every step observed, one observation."""
        policy = make_policy("scripted", chunk=10)
        policy.reset(task)
        chunks, step = [], 0
        for t in calls:
            while step < t:
                policy.observe(obs)
                step += 1
            if step == 0 and not chunks:
                policy.observe(obs)
            chunks.append(policy.infer(obs))
        return chunks

    whole = np.concatenate(plan([0, 10, 20]))  # sync: each chunk runs out
    early = plan([0, 7, 12])  # async: calls with 3 (then 5) actions still queued
    np.testing.assert_allclose(early[1], whole[7:17], atol=1e-6)
    np.testing.assert_allclose(early[2], whole[12:22], atol=1e-6)
    late = plan([0, 14])  # hold: 4 held steps, then the plan goes on from step 10
    np.testing.assert_allclose(late[1], whole[10:20], atol=1e-6)
