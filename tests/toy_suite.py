"""A throwaway suite, as another package would ship it: installed by the tests through a
dist-info with an entry point in ``reactvla_bench.suites`` (PYTHONPATH=tests)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from reactvla_bench.suites import Episode, Layout, Suite

HOLD = np.array([0.25, -0.75], dtype=np.float32)  # the suite's own hold action
ENVS = ("Toy-Dial-v0", "Toy-Slider-v0")


class ToyEnv(gym.Env):
    """Rewards 1 for every step whose action is exactly the toy suite's hold action, so
    an episode's cumulative reward counts the steps at which the suite held."""

    metadata = {"render_fps": 10}  # 100 ms control period
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, task_id: int = 0):
        self.task_id = task_id

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {
            "instruction": f"turn dial {self.task_id}"}

    def step(self, action):
        reward = float(np.array_equal(np.asarray(action, np.float32), HOLD))
        return np.zeros(2, np.float32), reward, False, False, {"is_success": False}


class ToySuite(Suite):
    name = "toy"

    def env_ids(self):
        return list(ENVS)

    def register(self):
        for env_id in ENVS:
            if env_id not in gym.registry:
                gym.register(id=env_id, entry_point="toy_suite:ToyEnv", max_episode_steps=12)

    def task_count(self, env_id):
        return 2

    default_episodes = 2

    def episode(self, settings, task, index):
        return Episode(index=index, seed=100 * (task + 1) + 7 * index,
                       env_kwargs={**settings.env_kwargs, "task_id": task},
                       step_limit=self.step_limit(settings), task_id=task,
                       init_state_id=index % 3, protocol="toy")

    def hold_action(self, env, last_action):
        return HOLD.copy()

    def layout(self):
        return Layout(name="toy", caption="Holds per toy env.",
                      columns=(("Dial Holds", ("Toy-Dial-v0",)),
                               ("Slider Holds", ("Toy-Slider-v0",))), metric="reward")
