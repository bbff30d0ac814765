"""The real ``reactvla-bench`` command, run in a subprocess."""

from __future__ import annotations

import subprocess
import sys

import h5py
import numpy as np

from reactvla_bench.demos import read_demo


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "reactvla_bench.cli", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_list_shows_the_registered_envs():
    out = cli("list")
    assert out.returncode == 0, out.stderr
    assert "RoboIMI-PegSocket-v0" in out.stdout and "RoboIMI-Transfer-v0" in out.stdout


def test_unknown_env_is_one_line_and_exit_2(tmp_path):
    out = cli("collect", "--env", "RoboIMI-PegSocket-v9", "--out", str(tmp_path / "x.hdf5"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert "RoboIMI-PegSocket-v1" in lines[0]  # the nearest valid name


def test_malformed_env_kwargs_is_one_line_and_exit_2(tmp_path):
    out = cli("collect", "--env", "RoboIMI-Transfer-v0", "--out", str(tmp_path / "x.hdf5"),
              "--env-kwargs", "obs_mode")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    out = cli("collect", "--env", "RoboIMI-Transfer-v0", "--out", str(tmp_path / "x.hdf5"),
              "--env-kwargs", "render_quality=ultra")
    assert out.returncode == 2 and "render_quality" in out.stderr
    assert "Traceback" not in out.stderr


def test_collect_into_a_file_that_holds_demos_resumes_it(tmp_path):
    """Collecting again into the same file never stores a seed twice; a file of another env's
    settings is refused with one line before anything is written to it."""
    from reactvla_bench.collect import collect

    path, small = tmp_path / "d.hdf5", {"max_episode_steps": 20, "image_size": 16}
    first = collect("RoboIMI-Transfer-v0", 2, path, keep_failed=True, env_kwargs=small,
                    progress=False)
    assert (first.kept, first.new) == (2, 2)
    again = collect("RoboIMI-Transfer-v0", 3, path, keep_failed=True, env_kwargs=small,
                    progress=False)
    assert (again.kept, again.new, again.attempted) == (3, 1, 3)
    with h5py.File(path) as file:
        data = file["data"]
        assert sorted(data) == ["demo_0", "demo_1", "demo_2"]
        assert sorted(int(data[name].attrs["seed"]) for name in data) == [0, 1, 2]
        assert data.attrs["total"] == 60
    out = cli("collect", "--env", "RoboIMI-Transfer-v0", "--episodes", "1", "--max-steps",
              "20", "--image-size", "24", "--keep-failed", "--out", str(path))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "already holds demos" in lines[0], out.stderr
    with h5py.File(path) as file:
        assert sorted(file["data"]) == ["demo_0", "demo_1", "demo_2"]


def test_collect_writes_the_robomimic_layout(tmp_path):
    path = tmp_path / "demos" / "new" / "demos.hdf5"  # folders that do not exist yet
    out = cli("collect", "--env", "RoboIMI-Transfer-v0", "--episodes", "2", "--seed", "5",
              "--max-steps", "250", "--image-size", "24", "--out", str(path))
    assert out.returncode == 0, out.stderr
    assert "kept 2 of 2" in out.stdout
    with h5py.File(path) as file:
        data = file["data"]
        assert data.attrs["env_id"] == "RoboIMI-Transfer-v0"
        assert "hand it over" in data.attrs["instruction"]
        assert sorted(data) == ["demo_0", "demo_1"]
        assert data.attrs["total"] == 500
        for key in ("top", "left_wrist", "right_wrist"):
            assert data["demo_0/obs"][key].shape == (250, 24, 24, 3)
        assert data["demo_0/obs/state"].shape == (250, 16)
        assert data["demo_0/actions"].shape == (250, 16)
    demo = read_demo(path, 1)
    assert demo["seed"] == 6 and demo["success"]
    assert demo["rewards"].max() == 4.0
    # The recorded actions replay to the same rewards: the file is a faithful record.
    import gymnasium as gym

    env = gym.make("RoboIMI-Transfer-v0", obs_mode="state", max_episode_steps=250)
    env.reset(seed=demo["seed"])
    rewards = [env.step(action)[1] for action in demo["actions"]]
    env.close()
    np.testing.assert_array_equal(rewards, demo["rewards"])
