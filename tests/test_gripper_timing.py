"""benchmarks/gripper_timing.py: the mask hides the gripper readings from the policy alone, for
exactly the steps asked, and the closing steps are the real readings'."""

import sys
from pathlib import Path

import numpy as np
from gymnasium import spaces

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import gripper_timing  # noqa: E402

DIMS = [7, 15]


class FeedbackEnv:
    """The state is the last action (a joint-position target reached at once); reward 1."""

    action_space = spaces.Box(-2.0, 2.0, (16,), np.float32)

    def reset(self, seed=None):
        self.state = np.ones(16, np.float32)
        return {"state": self.state.copy()}, {}

    def step(self, action):
        self.state = np.asarray(action, np.float32).copy()
        return {"state": self.state.copy()}, 1.0, False, False, {}


class ClosesOnWhatItReads:
    """Commands each gripper 0.1 below the reading it is shown, in chunks of 4: a policy
    whose closing feeds on its own readings."""

    observes = True

    def __init__(self):
        self.observed, self.inferred = [], []

    def reset(self, task):
        self.observed.clear()
        self.inferred.clear()

    def observe(self, obs):
        self.observed.append(np.asarray(obs["state"])[DIMS].copy())

    def infer(self, obs):
        seen = np.asarray(obs["state"], np.float32)
        self.inferred.append(seen[DIMS].copy())
        action = seen.copy()
        action[DIMS] = seen[DIMS] - 0.1
        return np.repeat(action[None], 4, 0)


def demo():
    return {"seed": 3, "obs": {"state": np.ones((50, 16), np.float32)}}


def test_the_mask_shows_open_readings_for_the_first_n_steps_and_the_real_ones_after():
    policy, n = ClosesOnWhatItReads(), 8
    readings, reward = gripper_timing.rollout(policy, FeedbackEnv(), demo(), "Fake-v0", "",
                                              steps=16, dims=DIMS, mask_until=n)
    assert reward == 16.0 and readings.shape == (17, 2)
    # the physics: every chunk of 4 was computed from an open reading until step 8, so
    # the real readings sit at 0.9 there, then fall by 0.1 a chunk
    np.testing.assert_allclose(readings[1:9], 0.9, atol=1e-6)
    np.testing.assert_allclose(readings[9:13], 0.8, atol=1e-6)
    # what the policy was shown: open (1.0) for steps 0..7, the real reading from step 8 on
    shown = np.array(policy.observed)
    np.testing.assert_allclose(shown[:n], 1.0)
    np.testing.assert_allclose(shown[n:], readings[n: len(shown)], atol=1e-6)
    np.testing.assert_allclose(policy.inferred[:2], 1.0)
    np.testing.assert_allclose(policy.inferred[2], 0.9, atol=1e-6)


def test_without_the_mask_the_loop_closes_the_gripper():
    readings, _ = gripper_timing.rollout(ClosesOnWhatItReads(), FeedbackEnv(), demo(),
                                         "Fake-v0", "", steps=40, dims=DIMS, mask_until=0)
    # 0.9 after the first chunk, 0.1 lower each chunk of 4: 0.4 (below 0.45) from step 21
    assert gripper_timing.first_below(readings[:, 1], 0.45) == 21


def test_median_counts_never_as_later_than_every_step():
    assert gripper_timing.median([30, 10, None]) == "30"
    assert gripper_timing.median([30, None, None, 10]) == "never (2 of 4 closed)"
    assert gripper_timing.median([None, None]) == "never (0 of 2 closed)"


class SmallImagePolicy:
    required_obs = ("images", "state")
    env_kwargs = {"image_size": 96}


class StatePolicy:
    required_obs = ("state", "env_state")


def test_the_env_is_made_as_the_harness_makes_it_for_the_policy():
    # an image policy gets the frame size it was trained on and the pixels; a state policy
    # nothing rendered; the user's kwargs win over the policy's
    assert gripper_timing.env_kwargs_of(SmallImagePolicy(), {}) == {
        "image_size": 96, "obs_mode": "pixels"}
    assert gripper_timing.env_kwargs_of(StatePolicy(), {}) == {"obs_mode": "state"}
    assert gripper_timing.env_kwargs_of(SmallImagePolicy(), {"image_size": 64}) == {
        "image_size": 64, "obs_mode": "pixels"}
