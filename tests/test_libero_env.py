"""The LIBERO wrappers against LIBERO itself (``pip install 'reactvla-bench[libero]'``).

Frames are rendered at 64x64 here: parity does not depend on the size, and LIBERO's scenes
cost far more to rasterise on a CPU than RoboIMI's.
"""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from reactvla_bench.envs.libero_wrappers.env import (
    CAMERAS,
    libero_image,
    quat2axisangle,
)
from reactvla_bench.results import read_rows

SIZE = 64


def test_quat2axisangle_is_robosuites(libero):
    from robosuite.utils.transform_utils import quat2axisangle as reference

    rng = np.random.default_rng(0)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[:3] = [[0, 0, 0, 1], [0, 0, 0, -1], [1, 0, 0, 0]]  # identity both ways, 180 deg
    for quat in quats:
        np.testing.assert_allclose(quat2axisangle(quat), reference(quat.copy()), atol=1e-12)
    flipped = quat2axisangle(np.array([0.0, 0.0, 0.5, -np.sqrt(0.75)]))
    assert np.linalg.norm(flipped) > np.pi  # no antipodal flip, as OpenVLA, openpi, LeRobot


def raw_state(raw_obs: dict) -> np.ndarray:
    """The 8-D state as the reference scripts build it, from robosuite's own functions."""
    from robosuite.utils.transform_utils import quat2axisangle as robosuite_quat2axisangle

    return np.concatenate([raw_obs["robot0_eef_pos"],
                           robosuite_quat2axisangle(raw_obs["robot0_eef_quat"]),
                           raw_obs["robot0_gripper_qpos"]]).astype(np.float32)


# LIBERO-90 task 1 has a cabinet whose initial state is "close": a fixture placed by the
# generator, the case the reset fix is about.
@pytest.mark.parametrize("env_id, task_id", [("LIBERO-Spatial-v0", 0), ("LIBERO-Goal-v0", 4),
                                             ("LIBERO-90-v0", 1)])
def test_parity_with_the_raw_offscreen_env(libero, env_id, task_id):
    """Same seed, initial state and actions: the same images, state, reward and success."""
    ours = gym.make(env_id, task_id=task_id, obs_mode="all", image_size=SIZE)
    inner = ours.unwrapped
    raw = libero.OffScreenRenderEnv(bddl_file_name=inner.bddl_file, camera_heights=SIZE,
                                    camera_widths=SIZE)
    try:
        obs, info = ours.reset(seed=1000, options={"init_state_id": 3})
        raw.reset()  # the lerobot protocol (the default) is LeRobot's: built with a reset,
        raw.seed(1000)  # then seeded and reset for the episode
        raw.reset()
        raw_obs = raw.set_init_state(inner.init_states[3])
        for _ in range(10):  # OpenVLA's and LeRobot's get_libero_dummy_action, 10 times
            raw_obs, _, _, _ = raw.step([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
        actions = np.random.default_rng(1).uniform(-1, 1, size=(12, 7)).astype(np.float32)
        for t in range(len(actions) + 1):
            for camera, key in CAMERAS.items():
                np.testing.assert_array_equal(obs["images"][camera], raw_obs[key][::-1, ::-1])
            np.testing.assert_array_equal(obs["state"], raw_state(raw_obs))
            np.testing.assert_array_equal(obs["env_state"],
                                          raw_obs["object-state"].astype(np.float32))
            if t == len(actions):
                break
            obs, reward, terminated, truncated, info = ours.step(actions[t])
            raw_obs, raw_reward, raw_done, _ = raw.step(actions[t].astype(np.float64))
            assert reward == raw_reward
            assert terminated == raw_done == info["is_success"] == bool(raw.check_success())
            assert not truncated
        assert info["is_success"] is False  # random actions do not solve the task
    finally:
        ours.close()
        raw.close()


@pytest.mark.parametrize("env_id", ["LIBERO-Spatial-v0", "LIBERO-Object-v0", "LIBERO-Goal-v0",
                                    "LIBERO-Long-v0", "LIBERO-90-v0"])
def test_check_env(libero, env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, task_id=1, image_size=SIZE)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert set(obs["images"]) == {"agentview", "wrist"} and obs["state"].shape == (8,)
        assert info["instruction"] and env.unwrapped.instruction == info["instruction"]
    finally:
        env.close()


def test_sb3s_own_check_env_passes(libero):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    import warnings

    env = gym.make("LIBERO-Spatial-v0", task_id=2, obs_mode="all", image_size=SIZE)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its advice on nested dicts
            sb3_checker.check_env(env.unwrapped, warn=True)
    finally:
        env.close()


def test_the_same_seed_gives_the_same_scene_on_every_reset(libero):
    """LIBERO's samplers list grows with each hard reset; ours is cut back before each one,
    so the fixtures (a model field the initial states do not hold) land in the same place."""
    env = gym.make("LIBERO-90-v0", task_id=1, image_size=SIZE)
    try:
        model = lambda: env.unwrapped._simulator().env.sim.model  # noqa: E731
        first, _ = env.reset(seed=7, options={"init_state_id": 0})
        fixtures = model().body_pos.copy()
        env.reset(seed=8, options={"init_state_id": 5})
        for _ in range(2):
            again, _ = env.reset(seed=7, options={"init_state_id": 0})
            np.testing.assert_array_equal(model().body_pos, fixtures)
            for camera in CAMERAS:
                np.testing.assert_array_equal(again["images"][camera], first["images"][camera])
    finally:
        env.close()


@pytest.mark.parametrize("protocol", ["openvla-fixed", "lerobot"])
def test_a_reset_places_the_fixtures_as_the_reference_does(libero, protocol):
    """The samplers list is cut back to what the reference's env holds before its seeded
    reset, not emptied: after other resets, a reset with seed 7 puts every body where the
    reference puts it, with as many samplers. openvla-fixed: a freshly built
    OffScreenRenderEnv's first reset. lerobot: LeRobot 0.4.4's LiberoEnv, which resets
    its env once when it builds it (_make_envs_task), then seeds and resets."""
    env = gym.make("LIBERO-90-v0", task_id=1, image_size=SIZE, protocol=protocol)
    raw = None
    try:
        inner = env.unwrapped
        env.reset(seed=3, options={"init_state_id": 2})
        env.reset(seed=7, options={"init_state_id": 0})
        ours = inner._simulator().env
        raw = libero.OffScreenRenderEnv(bddl_file_name=inner.bddl_file, camera_heights=SIZE,
                                        camera_widths=SIZE)
        if protocol == "lerobot":
            raw.reset()
        raw.seed(7)
        raw.reset()
        assert len(ours.object_property_initializers) == len(
            raw.env.object_property_initializers) > 0
        np.testing.assert_array_equal(ours.sim.model.body_pos, raw.env.sim.model.body_pos)
    finally:
        env.close()
        if raw is not None:
            raw.close()


@pytest.mark.parametrize("protocol", ["lerobot", "openvla", "openvla-fixed"])
def test_the_env_takes_its_step_limit_from_the_protocol(libero, protocol):
    from reactvla_bench.envs.libero_wrappers.protocols import PROTOCOLS, SUITES

    for env_id, suite in SUITES.items():
        env = gym.make(env_id, task_id=0, protocol=protocol, obs_mode="state")
        try:
            assert env.unwrapped.max_steps == PROTOCOLS[protocol].max_steps[suite]
        finally:
            env.close()


def test_images_are_rotated_and_the_limit_truncates(libero):
    env = gym.make("LIBERO-Object-v0", task_id=2, image_size=SIZE, max_steps=3,
                   protocol="openvla")
    try:
        obs, _ = env.reset(seed=7, options={"init_state_id": 49})
        frame = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
        np.testing.assert_array_equal(libero_image(frame), frame[::-1, ::-1])
        flags = [env.step(np.zeros(7))[3] for _ in range(3)]
        assert flags == [False, False, True]
        with pytest.raises(ValueError, match="init_state_id must be an int in 0..49"):
            env.reset(options={"init_state_id": 50})
        with pytest.raises(ValueError, match=r"shape \(7,\)"):
            env.step(np.zeros(6))
        with pytest.raises(ValueError, match="non-finite"):
            env.step(np.array([0, 0, np.nan, 0, 0, 0, 0]))
    finally:
        env.close()


def test_bad_arguments_are_clear(libero):
    with pytest.raises(ValueError, match=r"task_id must be an int in 0..9"):
        gym.make("LIBERO-Spatial-v0", task_id=10)
    with pytest.raises(ValueError, match="unknown LIBERO protocol"):
        gym.make("LIBERO-Spatial-v0", protocol="other")


def test_an_unclosed_env_exits_without_egl_tracebacks(libero):
    code = ("import gymnasium as gym, numpy as np, reactvla_bench;"
            f"env = gym.make('LIBERO-Spatial-v0', image_size={SIZE});"
            "env.reset(seed=0); env.step(np.zeros(7)); print('done')")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=600, env={**os.environ, "MUJOCO_GL": "egl"})
    assert result.returncode == 0, result.stderr
    assert "done" in result.stdout
    assert "EGLError" not in result.stderr and "Traceback" not in result.stderr


def test_a_suite_runs_through_the_harness_and_the_leaderboard(libero, tmp_path):
    out = tmp_path / "libero.csv"
    base = [sys.executable, "-m", "reactvla_bench.cli"]
    run = subprocess.run(
        [*base, "run", "--policy", "random", "--env", "LIBERO-Spatial-v0", "--task-ids", "0,3",
         "--episodes", "2", "--max-steps", "4", "--workers", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    assert "LIBERO-Spatial-v0: 2 tasks, 4 episodes" in run.stdout
    rows = read_rows(out)
    assert sorted((r["task_id"], r["init_state_id"], r["seed"]) for r in rows) == [
        ("0", "0", "1000"), ("0", "1", "1001"), ("3", "0", "1000"), ("3", "1", "1001")]
    assert {r["protocol"] for r in rows} == {"lerobot"} and all(r["steps"] == "4" for r in rows)
    assert all(r["error"] == "" for r in rows)
    board = subprocess.run([*base, "leaderboard", str(out), "--table", "libero"],
                           capture_output=True, text=True, timeout=120)
    assert board.returncode == 0, board.stderr
    assert "| Spatial |" in board.stdout and "random [lerobot protocol]" in board.stdout


def test_reactvla_trains_on_libero_data_and_runs_on_the_suite(libero, tmp_path):
    """Training on a LIBERO-layout HDF5 file and evaluating the checkpoint on LIBERO."""
    from libero_data import write_libero_hdf5

    data, checkpoint, out = tmp_path / "libero.hdf5", tmp_path / "ck", tmp_path / "r.csv"
    write_libero_hdf5(data, demos=2, steps=24, size=32)
    base = [sys.executable, "-m", "reactvla_bench.cli"]
    train = subprocess.run(
        [*base, "train", "--policy", "reactvla", "--data", str(data), "--out", str(checkpoint),
         "--config", "tiny", "--steps", "2", "--config-kwargs",
         "cameras=['agentview','wrist']", "image_size=32"],
        capture_output=True, text=True, timeout=600)
    assert train.returncode == 0, train.stderr
    run = subprocess.run(
        [*base, "run", "--policy", "reactvla", "--checkpoint", str(checkpoint), "--env",
         "LIBERO-Spatial-v0", "--task-ids", "1", "--episodes", "1", "--max-steps", "6",
         "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    (row,) = read_rows(out)
    assert row["error"] == "" and row["steps"] == "6" and int(row["inference_calls"]) >= 1
    assert row["task_id"] == "1" and row["protocol"] == "lerobot"


def test_results_of_the_previous_version_resume_unchanged(libero, tmp_path):
    """A LIBERO file of 0.1.0 (tests/data/README.md): its rows are found on resume, and
    replaying its episodes gives the same values in every measured column."""
    import shutil

    from test_suites import ADDED_SINCE  # the columns written since 0.1.0

    from reactvla_bench.results import TIMING_COLUMNS

    previous = os.path.join(os.path.dirname(__file__), "data", "results_v0_1_0_libero.csv")
    path = tmp_path / "old.csv"
    shutil.copy(previous, path)
    base = [sys.executable, "-m", "reactvla_bench.cli", "run", "--policy", "random", "--env",
            "LIBERO-Spatial-v0", "--task-ids", "0,3", "--episodes", "2", "--max-steps", "5"]
    resumed = subprocess.run([*base, "--out", str(path)], capture_output=True, text=True,
                             timeout=900)
    assert resumed.returncode == 0, resumed.stderr
    assert "0 episodes played" in resumed.stdout and "4 already in the file" in resumed.stdout
    fresh = tmp_path / "fresh.csv"
    replayed = subprocess.run([*base, "--out", str(fresh)], capture_output=True, text=True,
                              timeout=900)
    assert replayed.returncode == 0, replayed.stderr
    volatile = TIMING_COLUMNS | {"git_commit", "host", "package_version", "torch_version",
                                 "python_version", "mujoco_version"} | ADDED_SINCE
    old, new = read_rows(previous), read_rows(fresh)
    assert len(old) == len(new) == 4
    for before, after in zip(old, new, strict=True):
        assert {k: v for k, v in after.items() if k not in volatile} == {
            k: v for k, v in before.items() if k not in volatile}


def test_openvla_streams_the_fixtures_as_openvlas_script_does(libero):
    """Five consecutive episodes of the openvla protocol on a LIBERO-90 kitchen task (task
    1: a cabinet placed by the generator) move the fixtures exactly as OpenVLA's
    run_libero_eval.py does for a task, written here with LIBERO and robosuite alone: one
    OffScreenRenderEnv, env.seed(0) once, then per episode reset, set_init_state(states[i])
    and 10 no-op steps. The fixtures also differ between episodes: a stream, not a replay."""
    suite = libero.benchmark.get_benchmark_dict()["libero_90"]()
    task = suite.get_task(1)
    bddl = os.path.join(libero.get_libero_path("bddl_files"), task.problem_folder,
                        task.bddl_file)
    states = suite.get_task_init_states(1)
    raw = libero.OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=SIZE,
                                    camera_widths=SIZE)
    reference = []
    try:
        raw.seed(0)
        for episode in range(5):
            raw.reset()
            raw.set_init_state(states[episode])
            for _ in range(10):
                raw.step([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
            reference.append(raw.env.sim.model.body_pos.copy())
    finally:
        raw.close()
    ours = gym.make("LIBERO-90-v0", task_id=1, protocol="openvla", image_size=SIZE)
    try:
        for episode in range(5):
            ours.reset(seed=0, options={"init_state_id": episode, "stream_position": episode})
            np.testing.assert_array_equal(
                ours.unwrapped._simulator().env.sim.model.body_pos, reference[episode])
        with pytest.raises(ValueError, match="must follow episode 6"):
            ours.reset(seed=0, options={"init_state_id": 7, "stream_position": 7})
    finally:
        ours.close()
    assert any(not np.array_equal(reference[0], other) for other in reference[1:])


def test_openvla_runs_end_to_end_with_its_sequences_whole(libero, tmp_path):
    """The openvla protocol through the harness, with two workers: each task's episodes in
    order in one env; resuming a half-played task plays its whole sequence again."""
    out = tmp_path / "r.csv"
    base = [sys.executable, "-m", "reactvla_bench.cli", "run", "--policy", "random", "--env",
            "LIBERO-90-v0", "--task-ids", "1,2", "--max-steps", "3", "--env-kwargs",
            "protocol=openvla", f"image_size={SIZE}", "--workers", "2", "--out", str(out)]
    first = subprocess.run([*base, "--episodes", "2"], capture_output=True, text=True,
                           timeout=900)
    assert first.returncode == 0, first.stderr
    rows = read_rows(out)
    assert sorted((row["task_id"], row["init_state_id"]) for row in rows) == [
        ("1", "0"), ("1", "1"), ("2", "0"), ("2", "1")]
    assert {row["seed"] for row in rows} == {"0"} and {row["error"] for row in rows} == {""}
    assert {row["protocol"] for row in rows} == {"openvla"}
    more = subprocess.run([*base, "--episodes", "3"], capture_output=True, text=True,
                          timeout=900)
    assert more.returncode == 0, more.stderr
    assert "6 episodes played" in more.stdout  # both tasks' streams again, from their first
    assert len(read_rows(out)) == 10


def test_the_resolution_is_the_protocols_unless_given(libero):
    for protocol, size in (("lerobot", 256), ("lerobot-360", 360), ("openvla", 256)):
        env = gym.make("LIBERO-Spatial-v0", task_id=0, protocol=protocol)
        try:
            assert env.observation_space["images"]["agentview"].shape == (size, size, 3)
        finally:
            env.close()
    env = gym.make("LIBERO-Spatial-v0", task_id=0, protocol="lerobot-360", image_size=SIZE)
    try:
        assert env.observation_space["images"]["wrist"].shape == (SIZE, SIZE, 3)
    finally:
        env.close()
