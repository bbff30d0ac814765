"""LIBERO's ``displace`` disturbance and its closed-loop expert (issue 31, item 7).

The realisation's checks and the undisturbed plan need no LIBERO; the rest plays 60-step
episodes of LIBERO-Spatial task 0 and is skipped where LIBERO is absent (as
``test_libero_env.py``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from reactvla_bench.envs.libero_wrappers.disturbances import DISPLACE
from reactvla_bench.errors import SettingError
from reactvla_bench.registry import suite_for
from reactvla_bench.suites import PlanSettings

ENV = "LIBERO-Spatial-v0"
BOWL, PLATE = "akita_black_bowl_1", "plate_1"  # task 0's goal: (On bowl_1 plate_1)
STEPS = 60


def displace(**values) -> dict:
    return {"kind": "displace", "object": BOWL, "step": 15, "dx": 0.0, "dy": 0.045, **values}


# ------------------------------------------------------------------ no LIBERO needed

@pytest.mark.parametrize("values, names", [
    ({"step": 9}, ("step", "[10, 25]")),
    ({"step": 26}, ("step", "[10, 25]")),
    ({"dx": 0.0, "dy": 0.02}, ("magnitude", "[0.03, 0.05]")),
    ({"dx": 0.0, "dy": -0.06}, ("magnitude", "[0.03, 0.05]")),
    ({"dx": 0.01, "dy": 0.04}, ("off_axis", "[0, 0]")),  # 14 degrees: into the plate
    ({"object": 3}, ("object",)),
    ({"object": ""}, ("object",)),
    ({"dx": math.nan}, ("dx",)),
])
def test_a_realisation_outside_the_ranges_is_refused_in_one_line(values, names):
    with pytest.raises(ValueError) as refused:
        DISPLACE.check(displace(**values))
    message = str(refused.value)
    assert "\n" not in message
    for name in names:
        assert name in message, message


def test_a_realisation_without_its_object_is_refused():
    realisation = displace()
    del realisation["object"]
    with pytest.raises(ValueError, match=r"missing \['object'\]"):
        DISPLACE.check(realisation)


def test_the_libero_ids_are_undisturbed_unless_a_run_asks():
    """Existing runs stay as they were: no default disturbance, the reset options and
    the row's disturbance column of earlier versions."""
    suite = suite_for(ENV)
    assert "displace" in suite.disturbances(ENV)
    for spec in (None, "none"):
        episodes = suite.plan(PlanSettings(env_id=ENV, episodes=3, task_ids=(0,),
                                           disturbance=spec))
        assert [e.reset_options for e in episodes] == [{"init_state_id": i} for i in range(3)]
        assert all(e.disturbance is None and e.fields()["disturbance"] is None
                   for e in episodes)


def test_the_expert_backs_up_when_the_object_moves_not_when_the_hand_overshoots():
    """The descent's back-up rule on hand-made observations: the hand 3 cm off the bowl's
    grasp point (a delayed loop's overshoot) keeps descending; the bowl moved 3 cm since
    the descent began sends the hand back above it."""
    from types import SimpleNamespace

    from reactvla_bench.envs.libero_wrappers.experts import (
        ABOVE,
        GRASP_OFFSET,
        PickPlaceExpert,
        layout_from_objects,
    )

    layout = layout_from_objects((BOWL, PLATE))
    task = SimpleNamespace(env_id=ENV, instruction="put the bowl on the plate", extras={})
    expert = PickPlaceExpert()
    expert._scenes[(task.env_id, task.instruction)] = ((BOWL, PLATE), layout)  # no BDDL read
    expert.reset(task)
    bowl, plate = np.array([0.0, 0.1, 0.9]), np.array([0.2, -0.1, 0.9])

    def observe(hand, bowl_at, step):
        env_state = np.zeros(max(stop for _, stop in layout.values()))
        env_state[slice(*layout[f"{BOWL}_pos"])] = bowl_at
        env_state[slice(*layout[f"{PLATE}_pos"])] = plate
        expert.act({"state": np.r_[hand, np.zeros(5)], "env_state": env_state}, step)
        return expert.phase

    grasp = bowl + GRASP_OFFSET
    assert observe(grasp + [0.0, 0.0, ABOVE], bowl, 0) == "descend"  # over it: down
    assert observe(grasp + [0.03, 0.0, 0.05], bowl, 1) == "descend"  # overshoot: on down
    assert observe(grasp + [0.0, 0.0, 0.05], bowl + [0.0, 0.03, 0.0], 2) == "above"


# --------------------------------------------------------------------------- LIBERO

@pytest.fixture(scope="module")
def env(libero):
    # no passive checker: the refused resets above leave it no previous step to compare
    env = gym.make(ENV, task_id=0, obs_mode="state", max_steps=STEPS, disable_env_checker=True)
    yield env
    env.close()


def expert_for(info: dict, layout: bool = True):
    from reactvla_bench.envs.libero_wrappers.experts import PickPlaceExpert
    from reactvla_bench.policies.base import TaskSpec

    expert = PickPlaceExpert()
    extras = {"env_state_layout": info["env_state_layout"]} if layout else {}
    expert.reset(TaskSpec(env_id=ENV, instruction=info["instruction"], observation_space=None,
                          action_space=None, control_hz=20.0, extras=extras))
    return expert


def test_the_plan_draws_the_goals_object_from_the_seed_alone(libero):
    suite = suite_for(ENV)
    settings = PlanSettings(env_id=ENV, episodes=20, task_ids=(0,), disturbance="displace")
    first, again = suite.plan(settings), suite.plan(settings)
    assert [e.disturbance for e in first] == [e.disturbance for e in again]
    for episode in first:
        assert episode.disturbance["object"] == BOWL
        assert episode.reset_options == {"init_state_id": episode.init_state_id,
                                         "disturbance": episode.disturbance}
        DISPLACE.check(episode.disturbance)
    assert len({e.disturbance["step"] for e in first}) > 1
    assert {np.sign(e.disturbance["dy"]) for e in first} == {-1.0, 1.0}
    narrow = suite.plan(PlanSettings(env_id=ENV, episodes=5, task_ids=(0,),
                                     disturbance="displace:magnitude=0.04..0.05,step=20..20"))
    for episode in narrow:
        d = episode.disturbance
        assert d["step"] == 20 and d["dx"] == 0.0 and 0.04 - 1e-4 <= abs(d["dy"]) <= 0.05 + 1e-4
    with pytest.raises(SettingError, match="magnitude"):
        suite.plan(PlanSettings(env_id=ENV, episodes=1, task_ids=(0,),
                                disturbance="displace:magnitude=0.01..0.02"))


def test_the_env_refuses_a_realisation_outside_the_ranges_in_one_line(env):
    for bad, name in ((displace(step=40), "step"), (displace(dx=0.0, dy=0.1), "magnitude"),
                      (displace(object="teapot_1"), "teapot_1")):
        with pytest.raises(ValueError) as refused:
            env.reset(seed=1000, options={"init_state_id": 0, "disturbance": bad})
        assert "\n" not in str(refused.value) and name in str(refused.value)


def test_the_layout_is_libero_object_state_and_the_bddl_gives_it_too(env):
    from reactvla_bench.envs.libero_wrappers.disturbances import bddl_of, scene_of
    from reactvla_bench.envs.libero_wrappers.experts import layout_from_objects

    obs, info = env.reset(seed=1000, options={"init_state_id": 0})
    layout = info["env_state_layout"]
    (source, target), objects = scene_of(bddl_of("libero_spatial", 0))
    assert (source, target) == (BOWL, PLATE)
    assert layout == layout_from_objects(objects)
    inner = env.unwrapped._env.env
    raw = inner._get_observations()
    for name in objects:
        np.testing.assert_allclose(obs["env_state"][slice(*layout[f"{name}_pos"])],
                                   raw[f"{name}_pos"], atol=1e-6)


def play(env, disturbance, steps, layout=True):
    """A closed-loop episode of the expert: A's position and the expert's goal at every
    step (index t: after step t's observation, the goal of the action for step t), and
    the infos that carried a disturbance."""
    options = {"init_state_id": 0}
    if disturbance is not None:
        options["disturbance"] = disturbance
    obs, info = env.reset(seed=1000, options=options)
    expert = expert_for(info, layout)
    bowl = slice(*info["env_state_layout"][f"{BOWL}_pos"])
    positions, goals, fired, hand = [obs["env_state"][bowl].astype(np.float64)], [], [], None
    for t in range(steps):
        action = expert.act(obs)
        goals.append(expert.goal if expert.goal is not None else np.full(3, np.nan))
        obs, _, terminated, truncated, info = env.step(action)
        positions.append(obs["env_state"][bowl].astype(np.float64))
        if "disturbance" in info:
            fired.append((t, info["disturbance"]))
        hand = obs["state"][:3].astype(np.float64)
        if terminated or truncated:
            break
    return np.array(positions), np.array(goals), fired, hand


def test_the_object_moves_by_exactly_dx_dy_at_step_k_and_the_expert_follows(env):
    from reactvla_bench.envs.libero_wrappers.experts import GRASP_OFFSET

    d = displace()
    k = d["step"]
    moved, goals, fired, hand = play(env, d, STEPS)
    still, still_goals, none, _ = play(env, None, k + 2, layout=False)
    assert fired == [(k, d)] and none == []
    # up to step k the two episodes are the same; at step k the bowl jumps by (dx, dy)
    np.testing.assert_array_equal(moved[:k + 1], still[:k + 1])
    np.testing.assert_array_equal(goals[:k + 1], still_goals[:k + 1])
    jump = moved[k + 1] - moved[k]
    np.testing.assert_allclose(jump, [d["dx"], d["dy"], 0.0], atol=5e-4)
    np.testing.assert_allclose(still[k + 1] - still[k], 0.0, atol=5e-4)
    # at rest before and after (the robot is still far away)
    np.testing.assert_allclose(np.diff(moved[:k + 1], axis=0), 0.0, atol=5e-4)
    np.testing.assert_allclose(np.diff(moved[k + 1:k + 11], axis=0), 0.0, atol=5e-4)
    # the expert's goal follows from the first observation that shows it
    np.testing.assert_allclose(goals[k + 1, :2] - goals[k, :2], [d["dx"], d["dy"]], atol=5e-4)
    np.testing.assert_allclose(still_goals[k + 1, :2] - still_goals[k, :2], 0.0, atol=5e-4)
    # and the hand gets there: over the bowl's new grasp point after 60 steps
    assert np.linalg.norm(hand[:2] - (moved[-1] + GRASP_OFFSET)[:2]) < 0.01


def test_the_disturbance_pairs_across_executors_and_latencies(env):
    """Two executors at two latencies on one seed: the same planned realisation, applied
    at the same step, moving the bowl by the same amount; the row's disturbance_step."""
    from reactvla_bench.harness import Timing, run_episode
    from reactvla_bench.policies.simple.policies import ScriptedPolicy

    suite = suite_for(ENV)
    episode = suite.plan(PlanSettings(env_id=ENV, episodes=1, task_ids=(0,),
                                      disturbance="displace"))[0]
    planned = episode.disturbance
    layout = env.unwrapped.env_state_layout()
    bowl = slice(*layout[f"{BOWL}_pos"])

    class Watch(gym.Wrapper):
        def reset(self, **kwargs):
            self.fired, self.bowl = [], []
            obs, info = self.env.reset(**kwargs)
            self.bowl.append(obs["env_state"][bowl].copy())
            return obs, info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.bowl.append(obs["env_state"][bowl].copy())
            if "disturbance" in info:
                self.fired.append((len(self.bowl) - 2, info["disturbance"]))
            return obs, reward, terminated, truncated, info

    watched = Watch(env)
    seen = []
    for executor in ("hold:s=d", "async:s=d"):
        for latency in ("steps:0", "steps:3"):
            outcome = run_episode(watched, ScriptedPolicy(chunk=10), ENV, episode.seed,
                                  Timing(executor=executor, latency=latency),
                                  reset_options=episode.reset_options)
            assert not outcome.error, outcome.error
            assert outcome.reacted is None  # LIBERO cannot tell: unknown, not "never"
            k = planned["step"]
            jump = watched.bowl[k + 1] - watched.bowl[k]
            seen.append((outcome.disturbance_step, watched.fired, tuple(np.round(jump, 4))))
    assert all(s == seen[0] for s in seen), seen
    step, fired, jump = seen[0]
    assert step == planned["step"] and fired == [(planned["step"], planned)]
    np.testing.assert_allclose(jump, [planned["dx"], planned["dy"], 0.0], atol=5e-4)
